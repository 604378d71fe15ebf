//! Who may hold a connection before it has said what it wants: at most
//! [`crate::config::BridgeConfig::max_connections`] connections not yet upgraded, at most
//! [`crate::config::BridgeConfig::max_connections_per_ip`] from one address, and a
//! connection over either cap takes the place of the one still reading its request head that
//! has sent nothing for longest (from the same address, for the per-address cap).
//!
//! A request head arrives whole in one packet from a browser or a script, within
//! milliseconds; only a slow or silent client keeps one open. So a flood of them (one byte a
//! second, renewed before the head deadline) is evicted by whoever comes next, the page, the
//! WebSocket upgrade with the token and a second window's e-stop included: there is always
//! room for a client that says what it wants. The one evicted is a head that has started and
//! stalls, the longest silent of them, not simply the oldest: a flood renews its connections
//! so fast that a new client's few milliseconds between its connect and its head could make
//! it the oldest, but a client that says all at once has sent nothing until its head is
//! there. Only connections past their head (file
//! transfers, bounded on their own) are never evicted; when every slot holds one, a new
//! connection gets 503.

use std::collections::{BTreeMap, HashMap};
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::oneshot;

use crate::control::lock;

/// The connection caps and who holds them.
#[derive(Debug)]
pub struct Admission {
    max_total: usize,
    max_per_ip: usize,
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    next: u64,
    /// Counted connections, by ticket id.
    live: HashMap<u64, IpAddr>,
    /// Those still reading their head, oldest first, with the way to close them and when
    /// they last sent a byte (`None`: nothing read yet).
    waiting: BTreeMap<u64, (oneshot::Sender<()>, Option<Instant>)>,
    per_ip: HashMap<IpAddr, usize>,
}

impl Inner {
    fn forget(&mut self, id: u64) {
        if let Some(ip) = self.live.remove(&id)
            && let Some(n) = self.per_ip.get_mut(&ip)
        {
            *n -= 1;
            if *n == 0 {
                self.per_ip.remove(&ip);
            }
        }
        self.waiting.remove(&id);
    }

    /// Closes the longest-waiting head (of `ip` only, if given); false if none waits.
    fn evict_oldest(&mut self, ip: Option<IpAddr>) -> bool {
        let Some(id) = self
            .waiting
            .iter()
            .filter(|(id, _)| ip.is_none_or(|ip| self.live.get(id) == Some(&ip)))
            // A head that has started and stalls goes first, the longest silent of them; one
            // that has sent nothing yet (a client between its connect and its head, which
            // comes whole) only when there is no other, the oldest.
            .min_by_key(|(id, (_, heard))| (heard.is_none(), *heard, **id))
            .map(|(id, _)| *id)
        else {
            return false;
        };
        if let Some((close, _)) = self.waiting.remove(&id) {
            let _ = close.send(());
        }
        self.forget(id);
        true
    }
}

/// A connection's place under the caps, given back when dropped.
#[derive(Debug)]
pub struct Ticket {
    id: u64,
    admission: Arc<Admission>,
    /// Resolves when a newer connection took this one's place: close it.
    pub evicted: oneshot::Receiver<()>,
}

impl Ticket {
    /// The head was read: the connection is no longer evicted for a newer one.
    pub fn head_read(&self) {
        lock(&self.admission.inner).waiting.remove(&self.id);
    }

    /// A handle that says when the connection sent bytes of its head.
    pub fn hearing(&self) -> Hearing {
        Hearing {
            id: self.id,
            admission: self.admission.clone(),
        }
    }
}

/// Tells the caps when a connection still reading its head sent a byte (see
/// [`Ticket::hearing`]).
#[derive(Debug, Clone)]
pub struct Hearing {
    id: u64,
    admission: Arc<Admission>,
}

impl Hearing {
    /// Bytes arrived now.
    pub fn heard(&self) {
        if let Some((_, t)) = lock(&self.admission.inner).waiting.get_mut(&self.id) {
            *t = Some(Instant::now());
        }
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        lock(&self.admission.inner).forget(self.id);
    }
}

impl Admission {
    /// Caps of `max_total` connections, `max_per_ip` from one address (loopback addresses
    /// share the total: a lab's page and anything else on the PC come from one address).
    pub fn new(max_total: usize, max_per_ip: usize) -> Arc<Self> {
        Arc::new(Self {
            max_total: max_total.max(1),
            max_per_ip: max_per_ip.max(1),
            inner: Mutex::default(),
        })
    }

    /// A place for a new connection from `ip`, evicting the longest-waiting head where a cap
    /// is reached; `None` when every place is past its head.
    pub fn admit(self: &Arc<Self>, ip: IpAddr) -> Option<Ticket> {
        let mut inner = lock(&self.inner);
        let per_ip = if ip.is_loopback() {
            self.max_total
        } else {
            self.max_per_ip
        };
        if inner.per_ip.get(&ip).copied().unwrap_or(0) >= per_ip && !inner.evict_oldest(Some(ip)) {
            return None;
        }
        if inner.live.len() >= self.max_total && !inner.evict_oldest(None) {
            return None;
        }
        let id = inner.next;
        inner.next += 1;
        let (close, evicted) = oneshot::channel();
        inner.live.insert(id, ip);
        inner.waiting.insert(id, (close, None));
        *inner.per_ip.entry(ip).or_default() += 1;
        drop(inner);
        Some(Ticket {
            id,
            admission: self.clone(),
            evicted,
        })
    }

    /// Connections counted now.
    pub fn len(&self) -> usize {
        lock(&self.inner).live.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> IpAddr {
        IpAddr::from([10, 0, 0, last])
    }

    #[test]
    fn the_longest_waiting_head_makes_room_and_transfers_never_do() {
        let a = Admission::new(3, 2);
        let mut t: Vec<Ticket> = (0..3).map(|i| a.admit(ip(i)).unwrap()).collect();
        t[1].head_read();
        // Full: the oldest waiting head (ticket 0) goes, not the transfer (ticket 1).
        let fourth = a.admit(ip(9)).unwrap();
        assert!(t[0].evicted.try_recv().is_ok(), "the oldest waiting head is closed");
        assert!(t[1].evicted.try_recv().is_err() && t[2].evicted.try_recv().is_err());
        assert_eq!(a.len(), 3);
        // Its drop later does not free a second place.
        drop(t.remove(0));
        assert_eq!(a.len(), 3);
        // Every place past its head: refused.
        t[1].head_read();
        fourth.head_read();
        assert!(a.admit(ip(8)).is_none());
        drop(fourth);
        assert!(a.admit(ip(8)).is_some());
    }

    #[test]
    fn one_address_over_its_cap_evicts_its_own_oldest_head_only() {
        let a = Admission::new(10, 2);
        let mut other = a.admit(ip(1)).unwrap();
        let mut first = a.admit(ip(2)).unwrap();
        let _second = a.admit(ip(2)).unwrap();
        let _third = a.admit(ip(2)).unwrap();
        assert!(first.evicted.try_recv().is_ok(), "its own oldest");
        assert!(other.evicted.try_recv().is_err(), "not another address's older one");
        assert_eq!(a.len(), 3);
        // Loopback shares the total cap.
        let lo: Vec<Ticket> = (0..7).map(|_| a.admit(IpAddr::from([127, 0, 0, 1])).unwrap()).collect();
        assert_eq!((a.len(), lo.len()), (10, 7));
    }

    /// A stalling head goes first, the longest silent of them; a connection that has sent
    /// nothing yet only when no head has started.
    #[test]
    fn a_stalling_head_makes_room_before_a_client_that_has_said_nothing_yet() {
        let a = Admission::new(3, 3);
        let mut t: Vec<Ticket> = (0..3).map(|i| a.admit(ip(i)).unwrap()).collect();
        t[2].hearing().heard();
        std::thread::sleep(std::time::Duration::from_millis(5));
        t[1].hearing().heard();
        // The oldest has said nothing: the longest silent of the started heads goes (2).
        let _n1 = a.admit(ip(8)).unwrap();
        assert!(t[2].evicted.try_recv().is_ok());
        assert!(t[0].evicted.try_recv().is_err() && t[1].evicted.try_recv().is_err());
        let _n2 = a.admit(ip(9)).unwrap();
        assert!(t[1].evicted.try_recv().is_ok(), "then the other started head");
        // Only clients that have said nothing are left: the oldest goes.
        let _n3 = a.admit(ip(10)).unwrap();
        assert!(t[0].evicted.try_recv().is_ok());
    }
}
