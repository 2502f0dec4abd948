//! The one fact the mesh shares: a robot drove an edge, and how long it took.
//!
//! What it is and when it is valid; how it goes on the wire is the
//! `protocol` crate's (`protocol::codec`).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ids::{check_id, IdError};

/// Longest travel time accepted (one day), in seconds.
pub const MAX_TRAVEL_TIME_S: f64 = 86_400.0;

/// A time in nanoseconds, in the fleet's [`TimeBase`](crate::TimeBase):
/// UNIX time in a real fleet, a simulated clock in a simulated one or an
/// experiment.
pub type MissionTime = u64;

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// One traversal of one edge by one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Id of the agent whose robot traversed the edge.
    pub robot: String,
    /// Per-robot sequence number, from 1, never reused, survives restarts.
    pub seq: u64,
    /// Node the traversal started from.
    pub origin: String,
    /// Node the traversal ended at.
    pub dest: String,
    /// Mission time when the traversal began (ns).
    pub started_at: MissionTime,
    /// Mission time when the traversal ended (ns).
    pub finished_at: MissionTime,
    /// Measured travel time in seconds (`finished_at - started_at`).
    pub travel_time_s: f64,
    /// Of the travel time, the seconds the robot stood still while it was
    /// *held*: a person in the aisle, an e-stop, an operator's pause, as
    /// the robot's own motion showed it. What belongs to the pass and not
    /// to the floor. 0 when nothing held it, or when the robot does not
    /// measure it (then the whole pass speaks for the floor). Less than the
    /// travel time: a held robot still drove the edge.
    #[serde(default)]
    pub held_s: f64,
}

/// An [`Observation`] borrowing its ids: as it lies in a payload, or in a
/// store's index. The same fields in the same order, so the same bincode
/// encoding; what a receiver validates and stores without copying a string,
/// and what an estimator is fed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservationRef<'a> {
    pub robot: &'a str,
    pub seq: u64,
    pub origin: &'a str,
    pub dest: &'a str,
    pub started_at: MissionTime,
    pub finished_at: MissionTime,
    pub travel_time_s: f64,
    #[serde(default)]
    pub held_s: f64,
}

/// Why an observation is refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ObservationError {
    #[error("empty payload")]
    Empty,
    #[error("payload of {len} bytes exceeds the {max}-byte limit")]
    TooLarge { len: usize, max: usize },
    #[error("unknown format version {found} (this build speaks {speaks})")]
    UnknownVersion { found: u8, speaks: u8 },
    #[error("payload does not decode: {0}")]
    Decode(String),
    #[error("{len} trailing bytes after the observation")]
    Trailing { len: usize },
    #[error("bad robot id: {0}")]
    Robot(IdError),
    #[error("bad origin id: {0}")]
    Origin(IdError),
    #[error("bad destination id: {0}")]
    Dest(IdError),
    #[error("seq must start at 1")]
    ZeroSeq,
    #[error("travel time {0} s is not finite and positive")]
    TravelTime(f64),
    #[error("travel time {0} s is absurd (over a day)")]
    Absurd(f64),
    #[error("finished_at {finished} is before started_at {started}")]
    TimeOrder { started: u64, finished: u64 },
    #[error("held time {held} s must be at least 0 and less than the travel time {travel} s")]
    Held { held: f64, travel: f64 },
}

impl Observation {
    /// This observation, borrowed.
    pub fn view(&self) -> ObservationRef<'_> {
        ObservationRef {
            robot: &self.robot,
            seq: self.seq,
            origin: &self.origin,
            dest: &self.dest,
            started_at: self.started_at,
            finished_at: self.finished_at,
            travel_time_s: self.travel_time_s,
            held_s: self.held_s,
        }
    }

    /// Checks every field against the protocol's rules.
    pub fn validate(&self) -> Result<(), ObservationError> {
        self.view().validate()
    }

    /// The seconds the robot drove (travel time less held time).
    pub fn driving_s(&self) -> f64 {
        self.view().driving_s()
    }

    /// The zenoh key (without namespace) this observation is published on.
    pub fn key(&self) -> String {
        self.view().key()
    }

    /// Travel time from the two timestamps, in seconds.
    pub fn measured_s(started_at: MissionTime, finished_at: MissionTime) -> f64 {
        finished_at.saturating_sub(started_at) as f64 / NS_PER_S as f64
    }
}

impl<'a> ObservationRef<'a> {
    /// Checks every field against the protocol's rules.
    pub fn validate(&self) -> Result<(), ObservationError> {
        check_id(self.robot).map_err(ObservationError::Robot)?;
        check_id(self.origin).map_err(ObservationError::Origin)?;
        check_id(self.dest).map_err(ObservationError::Dest)?;
        if self.seq == 0 {
            return Err(ObservationError::ZeroSeq);
        }
        let tt = self.travel_time_s;
        if !tt.is_finite() || tt <= 0.0 {
            return Err(ObservationError::TravelTime(tt));
        }
        if tt > MAX_TRAVEL_TIME_S {
            return Err(ObservationError::Absurd(tt));
        }
        if self.finished_at < self.started_at {
            return Err(ObservationError::TimeOrder {
                started: self.started_at,
                finished: self.finished_at,
            });
        }
        let held = self.held_s;
        // `!(held >= 0)` also refuses NaN; a held pass still drove a little.
        if !(held >= 0.0 && held < tt) {
            return Err(ObservationError::Held { held, travel: tt });
        }
        Ok(())
    }

    /// The seconds the robot drove: the travel time less the time it was
    /// held. What an estimator learns the floor from.
    pub fn driving_s(&self) -> f64 {
        self.travel_time_s - self.held_s
    }

    /// The owned observation.
    pub fn to_owned(&self) -> Observation {
        Observation {
            robot: self.robot.to_owned(),
            seq: self.seq,
            origin: self.origin.to_owned(),
            dest: self.dest.to_owned(),
            started_at: self.started_at,
            finished_at: self.finished_at,
            travel_time_s: self.travel_time_s,
            held_s: self.held_s,
        }
    }

    /// The zenoh key (without namespace) this observation is published on.
    pub fn key(&self) -> String {
        format!("edge/{}/{}", self.origin, self.dest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn sample() -> Observation {
        Observation {
            robot: "r1".into(),
            seq: 7,
            origin: "a".into(),
            dest: "b".into(),
            started_at: 1_000_000_000,
            finished_at: 13_500_000_000,
            travel_time_s: 12.5,
            held_s: 0.0,
        }
    }

    #[test]
    fn refuses_bad_fields() {
        type Check = fn(&ObservationError) -> bool;
        let cases: Vec<(Observation, Check)> = vec![
            (
                Observation {
                    robot: "".into(),
                    ..sample()
                },
                |e| matches!(e, ObservationError::Robot(_)),
            ),
            (
                Observation {
                    origin: "a/b".into(),
                    ..sample()
                },
                |e| matches!(e, ObservationError::Origin(_)),
            ),
            (
                Observation {
                    dest: "*".into(),
                    ..sample()
                },
                |e| matches!(e, ObservationError::Dest(_)),
            ),
            (Observation { seq: 0, ..sample() }, |e| {
                matches!(e, ObservationError::ZeroSeq)
            }),
            (
                Observation {
                    travel_time_s: f64::NAN,
                    ..sample()
                },
                |e| matches!(e, ObservationError::TravelTime(_)),
            ),
            (
                Observation {
                    travel_time_s: f64::INFINITY,
                    ..sample()
                },
                |e| matches!(e, ObservationError::TravelTime(_)),
            ),
            (
                Observation {
                    travel_time_s: -1.0,
                    ..sample()
                },
                |e| matches!(e, ObservationError::TravelTime(_)),
            ),
            (
                Observation {
                    travel_time_s: 0.0,
                    ..sample()
                },
                |e| matches!(e, ObservationError::TravelTime(_)),
            ),
            (
                Observation {
                    travel_time_s: 90_000.0,
                    ..sample()
                },
                |e| matches!(e, ObservationError::Absurd(_)),
            ),
            (
                Observation {
                    started_at: 5,
                    finished_at: 4,
                    ..sample()
                },
                |e| matches!(e, ObservationError::TimeOrder { .. }),
            ),
            (
                Observation {
                    held_s: -0.5,
                    ..sample()
                },
                |e| matches!(e, ObservationError::Held { .. }),
            ),
            (
                Observation {
                    held_s: f64::NAN,
                    ..sample()
                },
                |e| matches!(e, ObservationError::Held { .. }),
            ),
            (
                Observation {
                    held_s: 12.5,
                    ..sample()
                },
                |e| matches!(e, ObservationError::Held { .. }),
            ),
        ];
        for (obs, check) in cases {
            let err = obs.validate().unwrap_err();
            assert!(check(&err), "{obs:?} gave {err}");
        }
    }

    /// A held pass is valid while the robot drove some of it, and the floor
    /// took the rest.
    #[test]
    fn a_held_pass_drove_the_rest() {
        let held = Observation {
            held_s: 10.0,
            ..sample()
        };
        assert_eq!(held.validate(), Ok(()));
        assert_eq!(held.driving_s(), 2.5);
        assert_eq!(sample().driving_s(), sample().travel_time_s);
    }
}
