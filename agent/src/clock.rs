//! Mission time: the fleet's shared clock.
//!
//! Live agents read zenoh's HLC (wall time, kept monotonic and causal
//! across peers) and scale it: `mission = (hlc - epoch) * speedup`, so a
//! simulated fleet can do an hour of work in a minute. Every agent of a
//! fleet is given the same epoch at launch, so their mission times agree.

use std::time::Duration;

use ontology::MissionTime;

/// A live mission clock.
#[derive(Debug, Clone, Copy)]
pub struct MissionClock {
    /// UNIX time (ns) at which mission time is zero.
    pub epoch_unix_ns: u64,
    /// Mission seconds per wall second.
    pub speedup: f64,
}

impl MissionClock {
    pub fn new(epoch_unix_ns: u64, speedup: f64) -> MissionClock {
        MissionClock {
            epoch_unix_ns,
            speedup,
        }
    }

    /// Mission time at UNIX time `unix_ns` (zero before the epoch).
    pub fn mission_at(&self, unix_ns: u64) -> MissionTime {
        (unix_ns.saturating_sub(self.epoch_unix_ns) as f64 * self.speedup) as MissionTime
    }

    /// Wall-clock duration of a mission-time span.
    pub fn wall(&self, mission_ns: u64) -> Duration {
        Duration::from_nanos((mission_ns as f64 / self.speedup) as u64)
    }
}

/// How long before now a mission epoch may lie (ten years): older is a
/// mistake of units (milliseconds or seconds given for nanoseconds).
pub const MAX_EPOCH_AGE_NS: u64 = 10 * YEAR_NS;
/// How far after now a mission epoch may lie (a minute: hosts' clocks and a
/// launcher's head start), since mission time stays 0 until the epoch.
pub const MAX_EPOCH_AHEAD_NS: u64 = 60 * 1_000_000_000;
/// The mission clock must not overflow within this much wall time of running.
pub const RUN_FOR_NS: u64 = YEAR_NS;
const YEAR_NS: u64 = 365 * 86_400 * 1_000_000_000;

/// A mission clock that would go wrong, named by the flag that set it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error(
        "{flag} {epoch}: the mission epoch is UNIX time in nanoseconds, and that is {ago}; \
         e.g. {flag} {now} (now), or leave it out"
    )]
    Epoch {
        flag: &'static str,
        epoch: u64,
        now: u64,
        ago: String,
    },
    #[error(
        "{flag} {speedup}: mission seconds per wall second, a positive number; {why}; \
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
/// that a mission clock started now runs [`RUN_FOR_NS`] without overflowing.
pub fn check_speedup(speedup: f64, flag: &'static str) -> Result<(), ClockError> {
    check_rate(speedup, 0, flag)
}

fn check_rate(speedup: f64, epoch_age_ns: u64, flag: &'static str) -> Result<(), ClockError> {
    let err = |why: String| ClockError::Speedup { flag, speedup, why };
    if !(speedup.is_finite() && speedup > 0.0) {
        return Err(err("this is not one".into()));
    }
    // Mission time is u64 nanoseconds: (age of the epoch + the run) * speedup must fit.
    let lasts = u64::MAX as f64 / speedup - epoch_age_ns as f64;
    if lasts < RUN_FOR_NS as f64 {
        let max = u64::MAX as f64 / (epoch_age_ns + RUN_FOR_NS) as f64;
        return Err(err(format!(
            "at that rate the mission clock (u64 nanoseconds) overflows after {} of running; \
             at most {max:.0} keeps a year",
            span(lasts.max(0.0))
        )));
    }
    Ok(())
}

impl MissionClock {
    /// A mission clock from flags, refused with one line naming the flag,
    /// its unit and a valid example when the epoch is far from `now_unix_ns`
    /// (more than [`MAX_EPOCH_AGE_NS`] before, [`MAX_EPOCH_AHEAD_NS`] after)
    /// or when the speedup would overflow the clock within [`RUN_FOR_NS`].
    pub fn checked(
        epoch_unix_ns: u64,
        speedup: f64,
        now_unix_ns: u64,
    ) -> Result<MissionClock, ClockError> {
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
        check_rate(speedup, age, "--speedup")?;
        Ok(MissionClock::new(epoch_unix_ns, speedup))
    }
}

/// UNIX time now, in ns, from the system clock (used to pick an epoch).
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
            let e = MissionClock::checked(epoch, 60.0, NOW)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(&format!("--epoch {epoch}: ")), "{e}");
            assert!(
                e.contains("nanoseconds") && e.contains(&format!("--epoch {NOW}")),
                "{e}"
            );
        }
        let e = MissionClock::checked(NOW / 1_000_000, 60.0, NOW)
            .unwrap_err()
            .to_string();
        assert!(e.contains("that is 57.0 years before now"), "{e}");
        // Now, a launcher's head start, and a fleet epoch of last month are fine.
        for epoch in [NOW, NOW + 500_000_000, NOW - 30 * 86_400 * 1_000_000_000] {
            assert!(MissionClock::checked(epoch, 60.0, NOW).is_ok());
        }
    }

    #[test]
    fn a_speedup_that_overflows_the_clock_within_a_year_is_refused() {
        for bad in [0.0, -5.0, f64::NAN, f64::INFINITY, 1e6] {
            let e = MissionClock::checked(NOW, bad, NOW)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("--speedup "), "{e}");
            assert!(e.contains("mission seconds per wall second"), "{e}");
        }
        let e = check_speedup(1e6, "--speedup").unwrap_err().to_string();
        assert!(
            e.contains("overflows after 5.1 hours") && e.contains("at most 585"),
            "{e}"
        );
        assert!(check_speedup(584.0, "--speedup").is_ok());
        assert!(check_speedup(600.0, "--speedup").is_err());
        // An old epoch leaves less room.
        let old = NOW - 5 * 365 * 86_400 * 1_000_000_000;
        assert!(MissionClock::checked(old, 400.0, NOW).is_err());
        assert!(MissionClock::checked(old, 90.0, NOW).is_ok());
    }

    #[test]
    fn scales_and_clamps() {
        let c = MissionClock::new(1_000, 60.0);
        assert_eq!(c.mission_at(500), 0);
        assert_eq!(c.mission_at(2_000), 60_000);
        assert_eq!(c.wall(60_000_000_000), Duration::from_secs(1));
    }
}
