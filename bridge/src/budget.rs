//! What a session may hold of a message on its way in. A WebSocket message is held whole by
//! the socket's reader until its last byte arrives, and the reader keeps that much room
//! after: 32 token holders each sending a 4 MB message at once cost the bridge +95 MB, and
//! 66 MB stayed held. But only the controller sends large messages (plans, amendments):
//! every other message (`hello`, `validate`, `abort`, `vent`, `heartbeat`) is a few hundred
//! bytes. So each session's socket is read through [`Metered`], which counts the bytes read
//! since the session's last whole message: a session not in control that reaches
//! [`OBSERVER_BYTES`] gets a read error naming the limit, and its session ends before it
//! holds more. The controller may send up to the protocol's 4 MB.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::task::{Context, Poll};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// The most a session not in control may hold of an unfinished message: above the socket
/// reader's 128 KiB chunk (a burst of small messages never reaches it) and far above any
/// message such a session may send.
pub const OBSERVER_BYTES: usize = 256 * 1024;

/// One session's count of bytes read since its last whole message.
#[derive(Debug, Default)]
pub struct Share {
    mine: AtomicUsize,
    controls: AtomicBool,
}

impl Share {
    /// A fresh count, not in control.
    pub fn new() -> Arc<Self> {
        Arc::default()
    }

    /// A whole message (or control frame) was taken from the socket.
    pub fn message_done(&self) {
        self.mine.store(0, Ordering::SeqCst);
    }

    /// [`Self::message_done`], passing the socket's next item through (for a `select!` arm).
    pub fn taken<T>(&self, item: T) -> T {
        self.message_done();
        item
    }

    /// Whether the session controls the rig (and may send large messages).
    pub fn set_controls(&self, controls: bool) {
        self.controls.store(controls, Ordering::SeqCst);
    }

    fn over(&self) -> bool {
        !self.controls.load(Ordering::SeqCst) && self.mine.load(Ordering::SeqCst) >= OBSERVER_BYTES
    }
}

/// A socket read under a session's [`Share`] (writes pass through).
#[derive(Debug)]
pub struct Metered<S> {
    inner: S,
    share: Arc<Share>,
}

impl<S> Metered<S> {
    /// `inner`, read under `share`.
    pub fn new(inner: S, share: Arc<Share>) -> Self {
        Self { inner, share }
    }

    /// The socket itself (reads from it are not counted).
    pub fn inner_mut(&mut self) -> &mut S {
        &mut self.inner
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for Metered<S> {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let me = self.get_mut();
        if me.share.over() {
            let why = format!(
                "a message over {} KiB from a client not in control (only the controller sends plans)",
                OBSERVER_BYTES / 1024
            );
            return Poll::Ready(Err(io::Error::new(io::ErrorKind::InvalidData, why)));
        }
        let before = buf.filled().len();
        let r = Pin::new(&mut me.inner).poll_read(cx, buf);
        let n = buf.filled().len() - before;
        me.share.mine.fetch_add(n, Ordering::SeqCst);
        r
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Metered<S> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, data: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write(cx, data)
    }
    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }
    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[tokio::test]
    async fn a_session_not_in_control_is_stopped_at_its_limit_and_the_controller_is_not() {
        let mut buf = vec![0u8; 16 * 1024];
        for controls in [false, true] {
            let share = Share::new();
            share.set_controls(controls);
            let (mut tx, rx) = tokio::io::duplex(1 << 20);
            let mut m = Metered::new(rx, share.clone());
            tx.write_all(&vec![1u8; 600 * 1024]).await.unwrap();
            drop(tx);
            let mut got = 0;
            let end = loop {
                match m.read(&mut buf).await {
                    Ok(0) => break Ok(()),
                    Ok(n) => got += n,
                    Err(e) => break Err(e),
                }
                // Whole small messages reset the count.
                if got == 32 * 1024 {
                    share.message_done();
                }
            };
            if controls {
                assert!(end.is_ok() && got == 600 * 1024, "the controller reads all: {got}");
            } else {
                let e = end.unwrap_err();
                assert!(
                    e.to_string().contains("256 KiB") && got < (256 + 32 + 16) * 1024,
                    "{e}: {got}"
                );
            }
        }
    }
}
