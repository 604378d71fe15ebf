//! The bridge's commands, one file each, in the shape of mini-redis: a decoded
//! [`ClientMessage`] goes to its command's `apply`, which acts and returns the replies for
//! its session. Adding a message costs its variant in [`crate::protocol`], one file here
//! and one match arm in [`apply`].
//!
//! Who may do what: the controlling client uploads, validates, executes and amends; any
//! authenticated client may abort and vent (an emergency stop from a second window).

pub mod abort;
pub mod amend;
pub mod execute;
pub mod heartbeat;
pub mod upload;
pub mod validate;
pub mod vent;

use crate::plans::PlanStore;
use crate::protocol::{ClientMessage, ErrorCode, ServerMessage};
use crate::state::Shared;

/// What a command may touch: the shared state and its own session.
pub struct Context<'a> {
    /// The bridge.
    pub shared: &'a Shared,
    /// The session's id (see [`crate::control::Control`]).
    pub session: u64,
    /// The session's uploaded plans.
    pub plans: &'a mut PlanStore,
}

impl Context<'_> {
    /// `Ok` if this session controls the rig now (control can be lost while connected:
    /// missed heartbeats revoke it), else the `not_controller` refusal naming `what`.
    // The refusal is the reply itself, built once per refused command: boxing it buys nothing.
    #[allow(clippy::result_large_err)]
    pub fn require_control(&self, what: &str) -> Result<(), ServerMessage> {
        if self.shared.control.is(self.session) {
            Ok(())
        } else {
            Err(error(
                ErrorCode::NotController,
                format!(
                    "only the controlling client may {what} (observers may abort and vent; a controller whose heartbeats stopped lost control and must reconnect)"
                ),
            ))
        }
    }
}

/// Runs one message of an authenticated session; returns its replies.
pub fn apply(msg: ClientMessage, ctx: &mut Context) -> Vec<ServerMessage> {
    match msg {
        ClientMessage::Hello { .. } => vec![error(
            ErrorCode::BadMessage,
            "already authenticated; `hello` comes once",
        )],
        ClientMessage::Heartbeat { seq } => heartbeat::apply(ctx, seq),
        ClientMessage::UploadPlan {
            plan_id,
            dt,
            pressures,
            scoring,
        } => upload::apply(ctx, plan_id, dt, pressures, scoring.map(|s| *s)),
        ClientMessage::Validate { plan_id } => validate::apply(ctx, plan_id),
        ClientMessage::Execute { plan_id, start } => execute::apply(ctx, plan_id, start),
        ClientMessage::Amend {
            plan_id,
            from_step,
            pressures,
        } => amend::apply(ctx, plan_id, from_step, pressures),
        ClientMessage::Abort {} => abort::apply(ctx),
        ClientMessage::Vent {} => vent::apply(ctx),
    }
}

/// An `error` reply.
pub fn error(code: ErrorCode, message: impl Into<String>) -> ServerMessage {
    ServerMessage::Error {
        code,
        message: message.into(),
    }
}

/// The `unknown_plan` reply.
pub fn unknown_plan(plan_id: &str) -> ServerMessage {
    error(
        ErrorCode::UnknownPlan,
        format!("no plan `{plan_id}` was uploaded in this session"),
    )
}
