//! Peers' clocks, as a receiver sees them from what it already gets.
//!
//! A robot publishes each observation as soon as it is committed, so a
//! push's `finished_at` is its sender's clock at sending, give or take the
//! commit. Its arrival, on the receiver's clock, is later by the transport:
//! `finished_at - arrival` is the sender's clock offset minus a delay that
//! is never negative. The largest of a peer's recent samples is the best
//! estimate of its offset; the median over peers says where the fleet's
//! clocks are, and so how far off the receiver's own is.

/// Samples kept per peer.
pub const WINDOW: usize = 16;

/// Recent offset samples of each peer, indexed by a small robot number (a
/// receiver's interner).
#[derive(Debug, Clone, Default)]
pub struct PeerClocks {
    peers: Vec<Option<Window>>,
}

#[derive(Debug, Clone, Copy)]
struct Window {
    samples: [i64; WINDOW],
    len: usize,
    next: usize,
}

impl Window {
    fn new() -> Window {
        Window {
            samples: [0; WINDOW],
            len: 0,
            next: 0,
        }
    }

    fn push(&mut self, s: i64) {
        self.samples[self.next] = s;
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
    }

    fn max(&self) -> i64 {
        self.samples[..self.len].iter().copied().max().unwrap_or(0)
    }
}

impl PeerClocks {
    /// A push of peer `robot` that was sent at `sent_at` on its clock and
    /// arrived at `arrived_at` on ours (ns of the same time base).
    pub fn note(&mut self, robot: u32, sent_at: u64, arrived_at: u64) {
        let i = robot as usize;
        if self.peers.len() <= i {
            self.peers.resize(i + 1, None);
        }
        let sample =
            (sent_at as i128 - arrived_at as i128).clamp(i64::MIN as i128, i64::MAX as i128);
        self.peers[i]
            .get_or_insert_with(Window::new)
            .push(sample as i64);
    }

    /// Forgets a peer (a robot number reused for another peer).
    pub fn forget(&mut self, robot: u32) {
        if let Some(w) = self.peers.get_mut(robot as usize) {
            *w = None;
        }
    }

    /// Peer `robot`'s clock minus ours, ns, once it was heard.
    pub fn offset_ns(&self, robot: u32) -> Option<i64> {
        self.peers.get(robot as usize)?.as_ref().map(Window::max)
    }

    /// How many peers were heard.
    pub fn peers(&self) -> usize {
        self.peers.iter().flatten().count()
    }

    /// Our clock minus the median of the peers' clocks, ns (`None` before
    /// any peer was heard): a clock ahead of the fleet's is positive.
    pub fn own_offset_ns(&self) -> Option<i64> {
        let mut o: Vec<i64> = self.peers.iter().flatten().map(Window::max).collect();
        if o.is_empty() {
            return None;
        }
        o.sort_unstable();
        let n = o.len();
        let median = if n % 2 == 1 {
            o[n / 2]
        } else {
            ((o[n / 2 - 1] as i128 + o[n / 2] as i128) / 2) as i64
        };
        Some(median.saturating_neg())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const T: u64 = 1_797_000_000 * S;

    #[test]
    fn a_peers_offset_is_its_least_delayed_sample() {
        let mut c = PeerClocks::default();
        assert_eq!((c.offset_ns(0), c.own_offset_ns()), (None, None));
        // Peer 0 runs 1.5 s ahead; its pushes arrive 2 to 40 ms after sending.
        for (k, delay_ms) in [40u64, 2, 15, 7].iter().enumerate() {
            let sent = T + k as u64 * S + 3 * S / 2;
            c.note(0, sent, T + k as u64 * S + delay_ms * 1_000_000);
        }
        assert_eq!(c.offset_ns(0), Some(1_498_000_000));
        assert_eq!(c.own_offset_ns(), Some(-1_498_000_000), "ours is behind it");
    }

    #[test]
    fn our_offset_is_against_the_median_of_the_fleet_so_one_odd_peer_does_not_move_it() {
        let mut c = PeerClocks::default();
        // Three peers agree with us to a millisecond; one is 70 s ahead.
        for (r, off) in [
            (0u32, 0i64),
            (1, 1_000_000),
            (2, -1_000_000),
            (3, 70 * S as i64),
        ] {
            c.note(r, (T as i64 + off) as u64, T);
        }
        assert_eq!(c.peers(), 4);
        assert_eq!(c.offset_ns(3), Some(70 * S as i64));
        assert_eq!(c.own_offset_ns(), Some(-500_000), "the median of 4");
        // Only the newest WINDOW samples count: a clock stepped back is
        // seen once its old samples are gone.
        for k in 0..WINDOW as u64 {
            c.note(3, T + k * S, T + k * S);
        }
        assert_eq!(c.offset_ns(3), Some(0));
        c.forget(3);
        assert_eq!((c.offset_ns(3), c.peers()), (None, 3));
    }
}
