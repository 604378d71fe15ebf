//! `amend`: replace the running plan's setpoints from a step on (closed-loop re-planning).
//! The streaming thread applies it between two steps, so the splice is atomic: it is
//! checked like a plan (the first new setpoint against the step before it), and refused,
//! the running plan untouched, when its first step is already due or past.

use super::{Context, error};
use crate::protocol::{ErrorCode, ServerMessage};
use crate::stream::AmendRefusal;

/// Amends the running plan; replies `amended`, or why not.
pub fn apply(ctx: &mut Context, plan_id: String, from_step: usize, pressures: Vec<Vec<f64>>) -> Vec<ServerMessage> {
    if let Err(refusal) = ctx.require_control("amend plans") {
        return vec![refusal];
    }
    // The answer comes from the streaming thread before its next step (<= 20 ms): a short
    // blocking wait, declared to the runtime.
    let executor = &ctx.shared.executor;
    let answer = tokio::task::block_in_place(|| executor.amend(plan_id.clone(), from_step, pressures));
    match answer {
        Ok((steps, next)) => vec![ServerMessage::Amended {
            plan_id,
            from_step,
            steps,
            next_step: Some(next),
        }],
        Err(AmendRefusal::NotRunning) => vec![error(
            ErrorCode::UnknownPlan,
            format!("plan `{plan_id}` is not streaming: only the running plan can be amended"),
        )],
        Err(AmendRefusal::Late { next }) => vec![error(
            ErrorCode::AmendLate,
            format!(
                "step {from_step} is due or past (the stream sends step {next} next); the running plan is unchanged"
            ),
        )],
        Err(AmendRefusal::Rejected(violations)) => {
            let n = violations.len();
            vec![
                ServerMessage::Validation {
                    plan_id: plan_id.clone(),
                    ok: false,
                    violations,
                },
                error(
                    ErrorCode::PlanRejected,
                    format!(
                        "the amendment of `{plan_id}` from step {from_step} violates the rig's limits ({n} violations, steps counted from {from_step}); the running plan is unchanged"
                    ),
                ),
            ]
        }
    }
}
