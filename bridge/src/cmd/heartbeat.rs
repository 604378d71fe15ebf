//! `heartbeat`: the controller is alive. A run stops at the first step after the
//! controller's last heartbeat is older than the bridge's heartbeat timeout.

use super::Context;
use crate::protocol::ServerMessage;

/// Records the controller's heartbeat (an observer's is accepted and ignored); no reply.
pub fn apply(ctx: &mut Context, _seq: u64) -> Vec<ServerMessage> {
    if ctx.shared.control.is(ctx.session) {
        ctx.shared.control.beat();
    }
    vec![]
}
