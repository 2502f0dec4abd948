//! Which clock times a robot's message: its own source stamp, or its
//! arrival here. Pure: fed UNIX nanoseconds, it reads no clock.
//!
//! A stamp is trusted within `max_skew` of the message's arrival (hosts
//! kept by chrony or NTP agree within milliseconds; the transport adds a
//! few more). Beyond, the robot's clock is off: the message is timed by its
//! arrival, counted, and the offset kept for the agent's status. A clock
//! once found off must come back within half the bound to be trusted
//! again, so that an offset near the bound cannot switch the time source
//! back and forth within one edge.

use std::time::Duration;

/// The stamp check of one robot link.
#[derive(Debug, Clone)]
pub struct StampCheck {
    max_skew_ns: u128,
    /// The last stamp was off: messages are timed by arrival.
    off: bool,
    /// Messages timed by arrival because their stamp was off.
    pub skewed: u64,
    /// The last such offset, stamp minus arrival, seconds.
    pub last_offset_s: Option<f64>,
    warned: bool,
}

/// What the check made of one message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timed {
    /// Its stamp is trusted: the time it was sent (UNIX ns).
    ByStamp(u64),
    /// Its stamp lay `offset_s` off its arrival: the time it arrived.
    /// `first` is true the first time the robot's clock is found off (warn
    /// once).
    ByArrival { at: u64, offset_s: f64, first: bool },
}

impl Timed {
    /// The time the message is taken at (UNIX ns).
    pub fn at(self) -> u64 {
        match self {
            Timed::ByStamp(t) | Timed::ByArrival { at: t, .. } => t,
        }
    }
}

impl StampCheck {
    pub fn new(max_skew: Duration) -> StampCheck {
        StampCheck {
            max_skew_ns: max_skew.as_nanos(),
            off: false,
            skewed: 0,
            last_offset_s: None,
            warned: false,
        }
    }

    /// A message stamped `stamp` that arrived at `arrived` (UNIX ns).
    pub fn time(&mut self, stamp: u64, arrived: u64) -> Timed {
        let offset_ns = stamp as i128 - arrived as i128;
        let bound = if self.off {
            self.max_skew_ns / 2
        } else {
            self.max_skew_ns
        };
        if offset_ns.unsigned_abs() <= bound {
            self.off = false;
            return Timed::ByStamp(stamp);
        }
        self.off = true;
        let offset_s = offset_ns as f64 / 1e9;
        self.skewed += 1;
        self.last_offset_s = Some(offset_s);
        let first = !self.warned;
        self.warned = true;
        Timed::ByArrival {
            at: arrived,
            offset_s,
            first,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 1_797_000_000_000_000_000;
    const MS: u64 = 1_000_000;

    #[test]
    fn a_stamp_within_the_bound_is_the_time_and_one_beyond_it_is_replaced_by_the_arrival() {
        let mut c = StampCheck::new(Duration::from_secs(5));
        // 0.3 s behind, 4.9 s ahead: trusted, to the nanosecond.
        assert_eq!(c.time(T - 300 * MS, T), Timed::ByStamp(T - 300 * MS));
        assert_eq!(c.time(T + 4_900 * MS, T), Timed::ByStamp(T + 4_900 * MS));
        assert_eq!((c.skewed, c.last_offset_s), (0, None));
        // 40 s behind: timed by arrival, counted, said once.
        let t = c.time(T - 40_000 * MS, T);
        assert_eq!(
            t,
            Timed::ByArrival {
                at: T,
                offset_s: -40.0,
                first: true
            }
        );
        assert_eq!(t.at(), T);
        let t = c.time(T + 1_000 * MS - 40_000 * MS, T + 1_000 * MS);
        assert!(matches!(t, Timed::ByArrival { first: false, .. }), "{t:?}");
        assert_eq!((c.skewed, c.last_offset_s), (2, Some(-40.0)));
    }

    #[test]
    fn a_clock_found_off_is_trusted_again_only_well_inside_the_bound() {
        let mut c = StampCheck::new(Duration::from_secs(5));
        assert!(matches!(c.time(T + 5_100 * MS, T), Timed::ByArrival { .. }));
        // Just inside the bound again: still off (no switching within an edge).
        assert!(matches!(c.time(T + 4_900 * MS, T), Timed::ByArrival { .. }));
        assert!(matches!(c.time(T + 2_600 * MS, T), Timed::ByArrival { .. }));
        // Within half of it: trusted, and the bound is whole again.
        assert_eq!(c.time(T + 2_400 * MS, T), Timed::ByStamp(T + 2_400 * MS));
        assert_eq!(c.time(T + 4_900 * MS, T), Timed::ByStamp(T + 4_900 * MS));
        assert_eq!(c.skewed, 3);
    }
}
