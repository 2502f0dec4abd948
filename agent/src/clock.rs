//! The fleet's clock: what an agent stamps its observations with.
//!
//! A real robot's agent counts UNIX time, read from its host's system
//! clock (kept by chrony or NTP): every host of a fleet shares it, whenever
//! each process started, and a restarted agent goes on counting where its
//! data dir left off. A simulated fleet runs faster than the wall clock:
//! `t = epoch + (unix - epoch) * speedup`, with one epoch given to every
//! agent (`knowmesh launch` does). At speedup 1 that is UNIX time whatever
//! the epoch, which then only places the simulated world's origin
//! ([`FleetClock::world_s`]).
//!
//! Why the system clock, and not zenoh's hybrid logical clock: a robot's
//! own stamps (ROS messages) are system-clock UNIX time, and travel times
//! are differences on one host. An HLC moves forward to the fastest peer's
//! clock (up to its 500 ms delta, refusing beyond), which would put another
//! host's clock error into our measured travel times. Observations are
//! ordered and de-duplicated by `(robot, seq)`, so nothing needs an HLC's
//! causality.

use std::time::Duration;

use ontology::{MissionTime, TimeBase};

/// An agent's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FleetClock {
    /// UNIX time (ns) from which a simulated clock runs fast, and where the
    /// simulated world's time is zero.
    epoch_unix_ns: u64,
    /// Fleet seconds per wall second (1 for a real robot).
    speedup: f64,
}

/// How long before now an epoch may lie (ten years): older is a mistake of
/// units (milliseconds or seconds given for nanoseconds).
pub const MAX_EPOCH_AGE_NS: u64 = 10 * YEAR_NS;
/// How far after now an epoch may lie (a minute: hosts' clocks and a
/// launcher's head start).
pub const MAX_EPOCH_AHEAD_NS: u64 = 60 * 1_000_000_000;
/// The clock must not overflow within this much wall time of running.
pub const RUN_FOR_NS: u64 = YEAR_NS;
const YEAR_NS: u64 = 365 * 86_400 * 1_000_000_000;

/// A clock that would go wrong, named by the flag that set it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error(
        "{flag} {epoch}: the epoch is UNIX time in nanoseconds, and that is {ago}; \
         e.g. {flag} {now} (now), or leave it out"
    )]
    Epoch {
        flag: &'static str,
        epoch: u64,
        now: u64,
        ago: String,
    },
    #[error(
        "{flag} {speedup}: simulated seconds per wall second, a positive number; {why}; \
         e.g. {flag} 60"
    )]
    Speedup {
        flag: &'static str,
        speedup: f64,
        why: String,
    },
}

/// A span of time in words: "5.2 hours", "56.0 years".
fn span(ns: f64) -> String {
    let s = ns / 1e9;
    match s {
        s if s < 120.0 => format!("{s:.1} s"),
        s if s < 7200.0 => format!("{:.1} minutes", s / 60.0),
        s if s < 2.0 * 86_400.0 => format!("{:.1} hours", s / 3600.0),
        s if s < 730.0 * 86_400.0 => format!("{:.1} days", s / 86_400.0),
        s => format!("{:.1} years", s / (365.0 * 86_400.0)),
    }
}

/// Checks a speedup on its own (no epoch yet): positive, finite, and such
/// that a clock started now runs [`RUN_FOR_NS`] without overflowing.
pub fn check_speedup(speedup: f64, flag: &'static str) -> Result<(), ClockError> {
    check_rate(speedup, unix_now_ns(), 0, flag)
}

fn check_rate(
    speedup: f64,
    epoch_unix_ns: u64,
    epoch_age_ns: u64,
    flag: &'static str,
) -> Result<(), ClockError> {
    let err = |why: String| ClockError::Speedup { flag, speedup, why };
    if !(speedup.is_finite() && speedup > 0.0) {
        return Err(err("this is not one".into()));
    }
    // Times are u64 nanoseconds: epoch + (age of the epoch + the run) * speedup must fit.
    let room = (u64::MAX - epoch_unix_ns) as f64;
    let lasts = room / speedup - epoch_age_ns as f64;
    if lasts < RUN_FOR_NS as f64 {
        let max = room / (epoch_age_ns + RUN_FOR_NS) as f64;
        return Err(err(format!(
            "at that rate the clock (u64 nanoseconds) overflows after {} of running; \
             at most {max:.0} keeps a year",
            span(lasts.max(0.0))
        )));
    }
    Ok(())
}

impl FleetClock {
    /// A real robot's clock: UNIX time. The simulated world, if any, starts
    /// now.
    pub fn real_time() -> FleetClock {
        FleetClock::new(unix_now_ns(), 1.0)
    }

    /// A clock running `speedup` times the wall clock from `epoch_unix_ns`
    /// (unchecked: see [`Self::checked`]).
    pub fn new(epoch_unix_ns: u64, speedup: f64) -> FleetClock {
        FleetClock {
            epoch_unix_ns,
            speedup,
        }
    }

    /// A clock from flags, refused with one line naming the flag, its unit
    /// and a valid example when the epoch is far from `now_unix_ns` (more
    /// than [`MAX_EPOCH_AGE_NS`] before, [`MAX_EPOCH_AHEAD_NS`] after) or when
    /// the speedup would overflow the clock within [`RUN_FOR_NS`].
    pub fn checked(
        epoch_unix_ns: u64,
        speedup: f64,
        now_unix_ns: u64,
    ) -> Result<FleetClock, ClockError> {
        let far = |ago: String| ClockError::Epoch {
            flag: "--epoch",
            epoch: epoch_unix_ns,
            now: now_unix_ns,
            ago,
        };
        if epoch_unix_ns > now_unix_ns.saturating_add(MAX_EPOCH_AHEAD_NS) {
            let ahead = span((epoch_unix_ns - now_unix_ns) as f64);
            return Err(far(format!("{ahead} after now")));
        }
        let age = now_unix_ns.saturating_sub(epoch_unix_ns);
        if age > MAX_EPOCH_AGE_NS {
            return Err(far(format!("{} before now", span(age as f64))));
        }
        check_rate(speedup, epoch_unix_ns, age, "--speedup")?;
        Ok(FleetClock::new(epoch_unix_ns, speedup))
    }

    /// What this clock's times count in: UNIX time at speedup 1.
    pub fn base(&self) -> TimeBase {
        TimeBase::of_clock(self.epoch_unix_ns, self.speedup)
    }

    /// Whether this is a real-time clock (UNIX time).
    pub fn is_real_time(&self) -> bool {
        self.speedup == 1.0
    }

    pub fn epoch_unix_ns(&self) -> u64 {
        self.epoch_unix_ns
    }

    /// Fleet seconds per wall second.
    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    /// Fleet time at UNIX time `unix_ns`.
    pub fn at(&self, unix_ns: u64) -> MissionTime {
        if self.is_real_time() {
            return unix_ns;
        }
        // In integers around the epoch: an f64 of UNIX nanoseconds is only
        // good to 256 ns.
        let elapsed = unix_ns as i128 - self.epoch_unix_ns as i128;
        let scaled = (elapsed as f64 * self.speedup) as i128;
        (self.epoch_unix_ns as i128 + scaled).clamp(0, u64::MAX as i128) as MissionTime
    }

    /// Fleet time now, from the system clock.
    pub fn now(&self) -> MissionTime {
        self.at(unix_now_ns())
    }

    /// Wall-clock duration of a span of fleet time.
    pub fn wall(&self, span_ns: u64) -> Duration {
        Duration::from_nanos((span_ns as f64 / self.speedup) as u64)
    }

    /// The simulated world's time at fleet time `t`: seconds since the
    /// epoch (0 before it).
    pub fn world_s(&self, t: MissionTime) -> f64 {
        t.saturating_sub(self.epoch_unix_ns) as f64 / 1e9
    }

    /// Fleet time `t` as world seconds, the inverse of [`Self::world_s`].
    pub fn from_world_s(&self, s: f64) -> MissionTime {
        self.epoch_unix_ns + (s.max(0.0) * 1e9) as MissionTime
    }
}

/// UNIX time now, in ns, from the system clock.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_797_000_000_000_000_000; // December 2026

    #[test]
    fn an_epoch_in_other_units_or_far_away_is_refused_naming_the_flag() {
        // Milliseconds, seconds, zero, and an hour ahead.
        for epoch in [
            NOW / 1_000_000,
            NOW / 1_000_000_000,
            0,
            NOW + 3_600_000_000_000,
        ] {
            let e = FleetClock::checked(epoch, 60.0, NOW)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(&format!("--epoch {epoch}: ")), "{e}");
            assert!(
                e.contains("nanoseconds") && e.contains(&format!("--epoch {NOW}")),
                "{e}"
            );
        }
        let e = FleetClock::checked(NOW / 1_000_000, 60.0, NOW)
            .unwrap_err()
            .to_string();
        assert!(e.contains("that is 57.0 years before now"), "{e}");
        // Now, a launcher's head start, and a fleet epoch of last month are fine.
        for epoch in [NOW, NOW + 500_000_000, NOW - 30 * 86_400 * 1_000_000_000] {
            assert!(FleetClock::checked(epoch, 60.0, NOW).is_ok());
        }
    }

    #[test]
    fn a_speedup_that_overflows_the_clock_within_a_year_is_refused() {
        for bad in [0.0, -5.0, f64::NAN, f64::INFINITY, 1e6] {
            let e = FleetClock::checked(NOW, bad, NOW).unwrap_err().to_string();
            assert!(e.starts_with("--speedup "), "{e}");
            assert!(e.contains("simulated seconds per wall second"), "{e}");
        }
        // (u64::MAX - NOW) / a year of ns = 527.9.
        let e = check_rate(1e6, NOW, 0, "--speedup")
            .unwrap_err()
            .to_string();
        assert!(e.contains("at most 528 keeps a year"), "{e}");
        assert!(check_rate(527.0, NOW, 0, "--speedup").is_ok());
        assert!(check_rate(529.0, NOW, 0, "--speedup").is_err());
        // An old epoch leaves less room.
        let old = NOW - 5 * 365 * 86_400 * 1_000_000_000;
        assert!(FleetClock::checked(old, 100.0, NOW).is_err());
        assert!(FleetClock::checked(old, 80.0, NOW).is_ok());
    }

    #[test]
    fn real_time_is_unix_time_whatever_the_epoch_and_a_fast_clock_runs_from_its_epoch() {
        let s = 1_000_000_000;
        // Two real-time agents started 75 s apart read the same time.
        let (a, b) = (
            FleetClock::new(NOW, 1.0),
            FleetClock::new(NOW + 75 * s, 1.0),
        );
        for t in [NOW - 3600 * s, NOW, NOW + 80 * s] {
            assert_eq!((a.at(t), b.at(t)), (t, t));
        }
        assert_eq!((a.base(), b.base()), (TimeBase::Unix, TimeBase::Unix));
        assert!(FleetClock::real_time().is_real_time());
        // A simulated clock: the epoch is its fixed point.
        let c = FleetClock::new(NOW, 60.0);
        assert_eq!(c.at(NOW), NOW);
        assert_eq!(c.at(NOW + s), NOW + 60 * s);
        assert_eq!(c.at(NOW - s), NOW - 60 * s, "a launcher's head start");
        assert_eq!(c.wall(60 * s), Duration::from_secs(1));
        assert_eq!(c.world_s(c.at(NOW + 2 * s)), 120.0);
        assert_eq!(c.world_s(NOW - s), 0.0);
        assert_eq!(c.from_world_s(120.0), NOW + 120 * s);
        assert_eq!(
            c.base(),
            TimeBase::Simulated {
                epoch_unix_ns: NOW,
                speedup: 60.0
            }
        );
    }
}
