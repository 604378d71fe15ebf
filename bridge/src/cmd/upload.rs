//! `upload_plan`: check a plan against the rig's limits once and keep it (or only its
//! violations) in the session under its id.

use super::{Context, error};
use crate::protocol::{ErrorCode, ServerMessage};
use scr_core::data::PlanScoring;

/// Whether a plan id is 1-64 characters of `[A-Za-z0-9_.-]` without `..` (ids name
/// recordings on disk, and a recording's name never holds `..`, so such a run could be listed
/// and never downloaded).
pub fn valid_plan_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id.chars().all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c))
        && !id.contains("..")
}

/// Checks and stores the plan; replies with its `validation`.
pub fn apply(
    ctx: &mut Context,
    plan_id: String,
    dt: f64,
    pressures: Vec<Vec<f64>>,
    scoring: Option<PlanScoring>,
) -> Vec<ServerMessage> {
    if let Err(refusal) = ctx.require_control("upload plans") {
        return vec![refusal];
    }
    if !valid_plan_id(&plan_id) {
        let shown: String = plan_id.chars().take(80).collect();
        return vec![error(
            ErrorCode::BadMessage,
            format!("plan id `{shown}` must be 1-64 characters of [A-Za-z0-9_.-] without `..`"),
        )];
    }
    let shared = ctx.shared;
    // A scoring that cannot apply to this rig's frames is refused with the plan: a recording
    // must not carry a score rule it cannot be scored by.
    if let Some(s) = &scoring {
        let frame = shared
            .config
            .frame
            .unwrap_or(scr_core::data::FrameShape::square(1, crate::camera::FRAME_SIDE));
        if let Err(why) = s.check(frame.len()) {
            ctx.plans.forget(Some(&plan_id));
            return vec![error(
                ErrorCode::BadMessage,
                format!("plan `{plan_id}` not stored: its scoring does not fit this rig: {why}"),
            )];
        }
    }
    let violations = ctx.plans.upload(
        &plan_id,
        dt,
        pressures,
        scoring,
        &shared.config.limits,
        &shared.config.rest,
    );
    vec![ServerMessage::Validation {
        plan_id,
        ok: violations.is_empty(),
        violations,
    }]
}

#[cfg(test)]
mod tests {
    #[test]
    fn plan_ids_are_safe_file_names() {
        for ok in ["p1", "von-1797000000", "a.b_c"] {
            assert!(super::valid_plan_id(ok), "{ok}");
        }
        for bad in ["", "..", "a..b", "a/b", "a b", &"x".repeat(65)] {
            assert!(!super::valid_plan_id(bad), "{bad}");
        }
    }
}
