//! `execute`: stream a valid plan of this session. The run belongs to this session: it
//! stops at the next step once the session no longer controls the rig.

use super::{Context, error, unknown_plan};
use crate::plans::Stored;
use crate::protocol::{ErrorCode, RigState, RunStart, ServerMessage};
use crate::stream::Run;

/// Starts the run, or says why not. No reply on success: telemetry and `completed` follow.
pub fn apply(ctx: &mut Context, plan_id: String, start: RunStart) -> Vec<ServerMessage> {
    if let Err(refusal) = ctx.require_control("execute plans") {
        return vec![refusal];
    }
    let (pressures, scoring) = match ctx.plans.get(&plan_id) {
        Some(Stored::Valid(p, s)) => (p.clone(), s.clone()),
        Some(Stored::Rejected(violations)) => {
            let n = violations.len();
            return vec![
                ServerMessage::Validation {
                    plan_id: plan_id.clone(),
                    ok: false,
                    violations: violations.clone(),
                },
                error(
                    ErrorCode::PlanRejected,
                    format!("plan `{plan_id}` violates the rig's limits ({n} violations); nothing was sent"),
                ),
            ];
        }
        None => return vec![unknown_plan(&plan_id)],
    };
    // Fresh heartbeat and pong clocks for the run: the client may have been idle before.
    ctx.shared.control.beat();
    ctx.shared.control.pong();
    let run = Run {
        plan_id,
        pressures,
        scoring,
        owner: ctx.session,
        start,
    };
    match ctx.shared.executor.execute(run) {
        Ok(()) => vec![],
        Err(RigState::Disconnected) => vec![error(
            ErrorCode::RigFailure,
            "the rig is disconnected; restart the bridge",
        )],
        Err(_) => vec![error(ErrorCode::Busy, "a plan is already streaming")],
    }
}
