//! `validate`: the verdict of a plan uploaded in this session (the check ran on upload;
//! the limits do not change while the bridge runs).

use super::{Context, unknown_plan};
use crate::plans::Stored;
use crate::protocol::ServerMessage;

/// Replies with the plan's `validation`.
pub fn apply(ctx: &mut Context, plan_id: String) -> Vec<ServerMessage> {
    if let Err(refusal) = ctx.require_control("validate plans") {
        return vec![refusal];
    }
    let violations = match ctx.plans.get(&plan_id) {
        Some(Stored::Valid(..)) => vec![],
        Some(Stored::Rejected(v)) => v.clone(),
        None => return vec![unknown_plan(&plan_id)],
    };
    vec![ServerMessage::Validation {
        plan_id,
        ok: violations.is_empty(),
        violations,
    }]
}
