//! `abort`: stop the running plan (ramp to rest within the rate limit, vent). Any
//! authenticated client may stop the rig; only the controller can start it.

use super::Context;
use crate::protocol::ServerMessage;
use crate::stream::Command;

/// Stops the run, whoever started it; no reply (the run's `completed` says it stopped).
pub fn apply(ctx: &mut Context) -> Vec<ServerMessage> {
    let who = if ctx.shared.control.is(ctx.session) {
        "abort requested"
    } else {
        "abort requested by an observer"
    };
    tracing::warn!("session {}: {who}", ctx.session);
    ctx.shared.executor.send(Command::Abort(who.into()));
    vec![]
}
