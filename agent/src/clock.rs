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

    #[test]
    fn scales_and_clamps() {
        let c = MissionClock::new(1_000, 60.0);
        assert_eq!(c.mission_at(500), 0);
        assert_eq!(c.mission_at(2_000), 60_000);
        assert_eq!(c.wall(60_000_000_000), Duration::from_secs(1));
    }
}
