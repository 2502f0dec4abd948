//! What the nanoseconds of an observation mean: a fleet's time base.
//!
//! Every time on the wire and in a store (`started_at`, `finished_at`,
//! `since`, `until`) counts nanoseconds in one [`TimeBase`]. A real fleet
//! counts UNIX time, so hosts started at different times, and an agent
//! restarted with its data dir, agree without any flag. A simulated fleet
//! (`knowmesh launch`, the experiment, the bench) runs a sped-up clock
//! from an epoch that all its agents share; at speedup 1 its clock is UNIX
//! time too.

use std::fmt;

/// How a fleet's timestamps count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeBase {
    /// UNIX time: nanoseconds since 1970-01-01 UTC, as each host's system
    /// clock (kept by chrony or NTP) reads it.
    Unix,
    /// A simulated clock: `epoch + (unix - epoch) * speedup`, so that an
    /// hour of work takes a minute at speedup 60. Only agents given the same
    /// epoch and speedup share it.
    Simulated { epoch_unix_ns: u64, speedup: f64 },
}

impl TimeBase {
    /// The base of a clock that runs `speedup` times the wall clock from
    /// `epoch_unix_ns`: UNIX time at speedup 1, whatever the epoch.
    pub fn of_clock(epoch_unix_ns: u64, speedup: f64) -> TimeBase {
        if speedup == 1.0 {
            TimeBase::Unix
        } else {
            TimeBase::Simulated {
                epoch_unix_ns,
                speedup,
            }
        }
    }
}

impl fmt::Display for TimeBase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TimeBase::Unix => write!(f, "UNIX time"),
            TimeBase::Simulated {
                epoch_unix_ns,
                speedup,
            } => write!(
                f,
                "a simulated clock (--epoch {epoch_unix_ns} --speedup {speedup})"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clock_at_speedup_one_counts_unix_time_whatever_its_epoch() {
        assert_eq!(TimeBase::of_clock(5, 1.0), TimeBase::Unix);
        assert_eq!(
            TimeBase::of_clock(5, 60.0),
            TimeBase::Simulated {
                epoch_unix_ns: 5,
                speedup: 60.0
            }
        );
        assert_eq!(
            TimeBase::of_clock(5, 60.0).to_string(),
            "a simulated clock (--epoch 5 --speedup 60)"
        );
    }
}
