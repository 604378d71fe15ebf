//! `vent`: open every chamber now; while a plan streams it is an abort (ramp, then vent).
//! Any authenticated client may vent.

use super::Context;
use crate::protocol::ServerMessage;
use crate::stream::Command;

/// Vents (or stops the run and vents); no reply.
pub fn apply(ctx: &mut Context) -> Vec<ServerMessage> {
    tracing::warn!("session {}: vent requested", ctx.session);
    ctx.shared.executor.send(Command::Vent);
    vec![]
}
