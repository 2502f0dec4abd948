//! The one fact the mesh shares: a robot drove an edge, and how long it took.
//!
//! Wire format (protocol.md): one format-version byte ([`FORMAT_VERSION`])
//! followed by the bincode (2.x, standard config, serde) encoding of
//! [`Observation`]. Decoding never panics and never allocates more than the
//! payload's own size allows ([`MAX_PAYLOAD`]).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ids::{check_id, IdError};

/// Current wire-format version, the first byte of every payload.
pub const FORMAT_VERSION: u8 = 1;
/// The zenoh encoding string published with every observation.
pub const ENCODING: &str = "application/x-knowmesh-observation;v=1";
/// Largest payload a receiver will even try to decode.
pub const MAX_PAYLOAD: usize = 1024;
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
}

/// Why an observation is refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ObservationError {
    #[error("empty payload")]
    Empty,
    #[error("payload of {0} bytes exceeds the {MAX_PAYLOAD}-byte limit")]
    TooLarge(usize),
    #[error("unknown format version {0} (this build speaks {FORMAT_VERSION})")]
    UnknownVersion(u8),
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
        }
    }

    /// Checks every field against the protocol's rules.
    pub fn validate(&self) -> Result<(), ObservationError> {
        self.view().validate()
    }

    /// The zenoh key (without namespace) this observation is published on.
    pub fn key(&self) -> String {
        self.view().key()
    }

    /// Encodes as version byte + bincode.
    pub fn encode(&self) -> Vec<u8> {
        self.view().encode()
    }

    /// Decodes a payload, without validating the fields (see [`Self::decode_valid`]).
    pub fn decode(bytes: &[u8]) -> Result<Observation, ObservationError> {
        // Borrowed first: the ids are copied once, at their exact size
        // (decoding `String`s directly zero-fills a buffer and copies into it).
        ObservationRef::decode(bytes).map(|o| o.to_owned())
    }

    /// Decodes and validates a payload.
    pub fn decode_valid(bytes: &[u8]) -> Result<Observation, ObservationError> {
        ObservationRef::decode_valid(bytes).map(|o| o.to_owned())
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
        Ok(())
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
        }
    }

    /// The zenoh key (without namespace) this observation is published on.
    pub fn key(&self) -> String {
        format!("edge/{}/{}", self.origin, self.dest)
    }

    /// Encodes as version byte + bincode.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        self.encode_into(&mut out);
        out
    }

    /// [`Self::encode`], appended to `out`.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        out.push(FORMAT_VERSION);
        // Encoding into a Vec cannot fail for this plain struct.
        bincode::serde::encode_into_std_write(self, out, bincode_config())
            .expect("encoding an Observation into a Vec cannot fail");
    }

    /// Decodes a payload in place (the ids borrow from `bytes`), without
    /// validating the fields (see [`Self::decode_valid`]).
    pub fn decode(bytes: &'a [u8]) -> Result<ObservationRef<'a>, ObservationError> {
        let (&version, body) = bytes.split_first().ok_or(ObservationError::Empty)?;
        if bytes.len() > MAX_PAYLOAD {
            return Err(ObservationError::TooLarge(bytes.len()));
        }
        if version != FORMAT_VERSION {
            return Err(ObservationError::UnknownVersion(version));
        }
        Self::decode_body(body)
    }

    /// Decodes the bincode body that follows the version byte (for a framing
    /// of its own, such as a signed payload's), without validating it.
    pub fn decode_body(body: &'a [u8]) -> Result<ObservationRef<'a>, ObservationError> {
        if body.len() >= MAX_PAYLOAD {
            return Err(ObservationError::TooLarge(body.len() + 1));
        }
        let (obs, used): (ObservationRef<'a>, usize) =
            bincode::serde::borrow_decode_from_slice(body, bincode_config())
                .map_err(|e| ObservationError::Decode(e.to_string()))?;
        if used != body.len() {
            return Err(ObservationError::Trailing {
                len: body.len() - used,
            });
        }
        Ok(obs)
    }

    /// Decodes and validates a payload in place.
    pub fn decode_valid(bytes: &'a [u8]) -> Result<ObservationRef<'a>, ObservationError> {
        let obs = Self::decode(bytes)?;
        obs.validate()?;
        Ok(obs)
    }
}

/// bincode configuration: standard varints, and a hard limit on what one
/// decode may allocate, so that a hostile length prefix cannot ask for
/// gigabytes.
fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn sample() -> Observation {
        Observation {
            robot: "r1".into(),
            seq: 7,
            origin: "a".into(),
            dest: "b".into(),
            started_at: 1_000_000_000,
            finished_at: 13_500_000_000,
            travel_time_s: 12.5,
        }
    }

    #[test]
    fn round_trips() {
        let o = sample();
        let bytes = o.encode();
        assert_eq!(bytes[0], FORMAT_VERSION);
        assert!(bytes.len() < 64, "{} bytes", bytes.len());
        assert_eq!(Observation::decode_valid(&bytes).unwrap(), o);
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
        ];
        for (obs, check) in cases {
            let err = obs.validate().unwrap_err();
            assert!(check(&err), "{obs:?} gave {err}");
            // The same error comes back through the wire (NaN != NaN, so compare the text).
            assert_eq!(
                Observation::decode_valid(&obs.encode())
                    .unwrap_err()
                    .to_string(),
                err.to_string()
            );
        }
    }

    #[test]
    fn refuses_bad_framing() {
        assert_eq!(Observation::decode(&[]), Err(ObservationError::Empty));
        let mut b = sample().encode();
        b[0] = 9;
        assert_eq!(
            Observation::decode(&b),
            Err(ObservationError::UnknownVersion(9))
        );
        let mut b = sample().encode();
        b.push(0);
        assert!(matches!(
            Observation::decode(&b),
            Err(ObservationError::Trailing { len: 1 })
        ));
        let big = vec![FORMAT_VERSION; MAX_PAYLOAD + 1];
        assert!(matches!(
            Observation::decode(&big),
            Err(ObservationError::TooLarge(_))
        ));
        // A length prefix claiming a huge string must not allocate it.
        let hostile = [FORMAT_VERSION, 0xfc, 0xff, 0xff, 0xff, 0x7f, b'a'];
        assert!(matches!(
            Observation::decode(&hostile),
            Err(ObservationError::Decode(_))
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = Observation::decode_valid(&bytes);
        }

        #[test]
        fn decoding_mutated_payloads_never_panics(pos in 0usize..40, val in any::<u8>(), cut in 0usize..40) {
            let mut b = sample().encode();
            let p = pos % b.len();
            b[p] = val;
            b.truncate(b.len().saturating_sub(cut % 4));
            let _ = Observation::decode_valid(&b);
        }

        #[test]
        fn valid_observations_round_trip(seq in 1u64.., start in 0u64..u64::MAX / 2, tt in 0.001f64..86_000.0,
                                         robot in "[a-zA-Z0-9_-]{1,64}", o in "[a-z0-9]{1,12}", d in "[a-z0-9]{1,12}") {
            let obs = Observation { robot, seq, origin: o, dest: d, started_at: start,
                finished_at: start + (tt * 1e9) as u64, travel_time_s: tt };
            prop_assert_eq!(Observation::decode_valid(&obs.encode()).unwrap(), obs);
        }
    }
}
