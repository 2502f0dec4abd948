//! Messages a robot sent that never arrived, from the gaps in its
//! publisher's sequence numbers. Pure: fed numbers, it reads nothing.
//!
//! rmw_zenoh numbers every message of a publisher (its attachment's
//! `sequence_number`, one more per message) and publishes every topic but
//! TRANSIENT_LOCAL + KEEP_ALL ones with zenoh's `Drop` congestion control:
//! when the robot's host, this one or the network between them falls
//! behind, a message is dropped and nobody is told. A lost route-tracking
//! feedback cuts the edge the robot was on and hides the one it entered, so
//! neither is learned ([`crate::tracker`]); counted here, the loss is said
//! in the agent's status instead of passing in silence. On
//! zenoh-bridge-ros2dds, which carries no attachments, it cannot be seen.

/// The sequence numbers of one topic, as they arrive.
#[derive(Debug, Default, Clone)]
pub struct SeqGaps {
    /// The last message taken: its publisher's gid and number.
    last: Option<([u8; 16], i64)>,
    /// Messages missed, in all.
    pub lost: u64,
}

impl SeqGaps {
    /// Message `seq` of publisher `gid` arrived: returns how many of that
    /// publisher's messages just before it never came. A publisher's first
    /// message (a robot that started or restarted: a new gid), a repeat and
    /// one older than the last miss nothing.
    pub fn note(&mut self, gid: [u8; 16], seq: i64) -> u64 {
        let missed = match self.last {
            Some((g, last)) if g == gid => {
                if seq <= last {
                    return 0;
                }
                (seq - last - 1) as u64
            }
            _ => 0,
        };
        self.last = Some((gid, seq));
        self.lost = self.lost.saturating_add(missed);
        missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: [u8; 16] = [1; 16];
    const B: [u8; 16] = [2; 16];

    #[test]
    fn a_missing_number_is_a_lost_message_and_nothing_else_is() {
        let mut g = SeqGaps::default();
        // A publisher's first message, wherever it starts, misses nothing.
        assert_eq!(g.note(A, 7), 0);
        assert_eq!(g.note(A, 8), 0);
        // 9 and 10 never came.
        assert_eq!(g.note(A, 11), 2);
        // A repeat and an older one: nothing missed, nothing moved back.
        assert_eq!(g.note(A, 11), 0);
        assert_eq!(g.note(A, 5), 0);
        assert_eq!(g.note(A, 12), 0);
        // The robot restarted: a new publisher numbers from 1 again.
        assert_eq!(g.note(B, 1), 0);
        assert_eq!(g.note(B, 3), 1);
        assert_eq!(g.lost, 3, "2 of A's, 1 of B's");
    }

    #[test]
    fn wild_numbers_count_without_overflowing() {
        let mut g = SeqGaps::default();
        for gid in [A, B, [3; 16]] {
            g.note(gid, 0);
            assert_eq!(g.note(gid, i64::MAX), (i64::MAX - 1) as u64);
        }
        assert_eq!(g.lost, u64::MAX, "saturates");
    }
}
