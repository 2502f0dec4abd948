//! An observation's plain encoding: one format-version byte followed by the
//! bincode (2.x, standard config, serde) encoding of its fields. What a
//! plain push carries, a signed one wraps ([`crate::wire`]), and a store
//! keeps on disk.
//!
//! - Version 1 ([`FORMAT_VERSION`]): robot, seq, origin, dest, started_at,
//!   finished_at, travel_time_s. An observation that was not held
//!   (`held_s` 0) is always written so, so that every build since the
//!   first reads it.
//! - Version 3 ([`HELD_VERSION`]): the same, then `held_s` (a bincode
//!   `f64`, 8 bytes). Only a held pass is written so; a build older than
//!   the held time refuses it as an unknown version (counted; every other
//!   observation it reads as before), where a silent misreading would
//!   teach it a hold as floor. A store that may hold such passes is schema
//!   3, which an older build refuses to open rather than lose them.
//!
//! Decoding never panics and never allocates more than the payload's own
//! size allows ([`MAX_PAYLOAD`]); it borrows the ids from the payload.
//!
//! ```
//! use ontology::Observation;
//! use protocol::codec::{self, Encode};
//! let obs = Observation { robot: "r1".into(), seq: 1, origin: "a".into(), dest: "b".into(),
//!     started_at: 0, finished_at: 2_000_000_000, travel_time_s: 2.0, held_s: 0.0 };
//! let bytes = obs.encode();
//! assert_eq!(codec::decode_valid(&bytes).unwrap(), obs.view());
//! ```

use ontology::{Observation, ObservationError, ObservationRef};

/// The plain format's version, the first byte of an observation that was
/// not held.
pub const FORMAT_VERSION: u8 = 1;
/// The first byte of a plain observation that carries a held time.
pub const HELD_VERSION: u8 = 3;
/// The zenoh encoding string published with every plain observation
/// (versions 1 and 3: the first byte tells them apart).
pub const ENCODING: &str = "application/x-knowmesh-observation;v=1";

/// Version 1's fields, for encoding and decoding what has no held time.
#[derive(serde::Serialize, serde::Deserialize)]
struct V1<'a> {
    robot: &'a str,
    seq: u64,
    origin: &'a str,
    dest: &'a str,
    started_at: ontology::MissionTime,
    finished_at: ontology::MissionTime,
    travel_time_s: f64,
}

impl<'a> V1<'a> {
    fn of(o: &ObservationRef<'a>) -> V1<'a> {
        V1 {
            robot: o.robot,
            seq: o.seq,
            origin: o.origin,
            dest: o.dest,
            started_at: o.started_at,
            finished_at: o.finished_at,
            travel_time_s: o.travel_time_s,
        }
    }

    fn held(self, held_s: f64) -> ObservationRef<'a> {
        ObservationRef {
            robot: self.robot,
            seq: self.seq,
            origin: self.origin,
            dest: self.dest,
            started_at: self.started_at,
            finished_at: self.finished_at,
            travel_time_s: self.travel_time_s,
            held_s,
        }
    }
}

/// The version byte `obs` is encoded with: 1, or 3 for a held pass.
pub fn version_of(obs: &ObservationRef<'_>) -> u8 {
    if obs.held_s == 0.0 {
        FORMAT_VERSION
    } else {
        HELD_VERSION
    }
}
/// Largest payload a receiver will even try to decode.
pub const MAX_PAYLOAD: usize = 1024;

/// Encodes an observation as version byte + bincode.
pub trait Encode {
    /// The plain payload (version 1, or 3 for a held pass).
    fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64);
        self.encode_into(&mut out);
        out
    }

    /// [`Self::encode`], appended to `out`.
    fn encode_into(&self, out: &mut Vec<u8>);
}

impl Encode for ObservationRef<'_> {
    fn encode_into(&self, out: &mut Vec<u8>) {
        let version = version_of(self);
        out.push(version);
        // Encoding into a Vec cannot fail for this plain struct.
        bincode::serde::encode_into_std_write(V1::of(self), out, bincode_config())
            .expect("encoding an Observation into a Vec cannot fail");
        if version == HELD_VERSION {
            bincode::serde::encode_into_std_write(self.held_s, out, bincode_config())
                .expect("encoding an f64 into a Vec cannot fail");
        }
    }
}

impl Encode for Observation {
    fn encode_into(&self, out: &mut Vec<u8>) {
        self.view().encode_into(out)
    }
}

/// Decodes a payload in place (the ids borrow from `bytes`), without
/// validating the fields (see [`decode_valid`]).
pub fn decode(bytes: &[u8]) -> Result<ObservationRef<'_>, ObservationError> {
    let (&version, body) = bytes.split_first().ok_or(ObservationError::Empty)?;
    if bytes.len() > MAX_PAYLOAD {
        return Err(ObservationError::TooLarge {
            len: bytes.len(),
            max: MAX_PAYLOAD,
        });
    }
    if version != FORMAT_VERSION && version != HELD_VERSION {
        return Err(ObservationError::UnknownVersion {
            found: version,
            speaks: FORMAT_VERSION,
        });
    }
    decode_body(body, version == HELD_VERSION)
}

/// Decodes the bincode body that follows the version byte (for a framing of
/// its own, such as a signed payload's), without validating it; `held`:
/// whether the body carries a held time (version 3's body).
pub fn decode_body(body: &[u8], held: bool) -> Result<ObservationRef<'_>, ObservationError> {
    if body.len() >= MAX_PAYLOAD {
        return Err(ObservationError::TooLarge {
            len: body.len() + 1,
            max: MAX_PAYLOAD,
        });
    }
    let decode_err = |e: bincode::error::DecodeError| ObservationError::Decode(e.to_string());
    let (v1, mut used): (V1<'_>, usize) =
        bincode::serde::borrow_decode_from_slice(body, bincode_config()).map_err(decode_err)?;
    let held_s = if held {
        let (h, n): (f64, usize) =
            bincode::serde::decode_from_slice(&body[used..], bincode_config())
                .map_err(decode_err)?;
        used += n;
        if h == 0.0 {
            // One observation, one encoding: what a signature covers.
            return Err(ObservationError::Decode(
                "a held time of 0 in a held-pass payload (that is version 1's)".into(),
            ));
        }
        h
    } else {
        0.0
    };
    if used != body.len() {
        return Err(ObservationError::Trailing {
            len: body.len() - used,
        });
    }
    Ok(v1.held(held_s))
}

/// Decodes and validates a payload in place.
pub fn decode_valid(bytes: &[u8]) -> Result<ObservationRef<'_>, ObservationError> {
    let obs = decode(bytes)?;
    obs.validate()?;
    Ok(obs)
}

/// [`decode`], owned. Borrowed first: the ids are copied once, at their
/// exact size (decoding `String`s directly zero-fills a buffer and copies
/// into it).
pub fn decode_owned(bytes: &[u8]) -> Result<Observation, ObservationError> {
    decode(bytes).map(|o| o.to_owned())
}

/// [`decode_valid`], owned.
pub fn decode_owned_valid(bytes: &[u8]) -> Result<Observation, ObservationError> {
    decode_valid(bytes).map(|o| o.to_owned())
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

    fn sample() -> Observation {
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

    /// A pass nobody held goes as version 1, byte for byte what builds
    /// before the held time wrote; a held one as version 3, its held time
    /// after the same fields.
    #[test]
    fn a_held_pass_is_version_3_and_only_a_held_one() {
        let plain = sample().encode();
        assert_eq!(plain[0], FORMAT_VERSION);
        // Version 1 as it always was: the seven fields alone.
        let v1 = bincode::serde::encode_to_vec(
            (
                "r1",
                7u64,
                "a",
                "b",
                1_000_000_000u64,
                13_500_000_000u64,
                12.5f64,
            ),
            bincode::config::standard(),
        )
        .unwrap();
        assert_eq!(&plain[1..], &v1[..]);
        let held = Observation {
            held_s: 9.25,
            ..sample()
        };
        let bytes = held.encode();
        assert_eq!(bytes[0], HELD_VERSION);
        assert_eq!(&bytes[1..plain.len()], &plain[1..]);
        assert_eq!(&bytes[plain.len()..], &9.25f64.to_le_bytes());
        assert_eq!(decode_owned_valid(&bytes).unwrap(), held);
        // Cut, or with a byte too many, it is refused.
        assert!(matches!(
            decode_owned(&bytes[..bytes.len() - 1]),
            Err(ObservationError::Decode(_))
        ));
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(
            decode_owned(&long),
            Err(ObservationError::Trailing { len: 1 })
        ));
        // A version-1 payload relabelled 3 has no held time to read.
        let mut relabelled = plain.clone();
        relabelled[0] = HELD_VERSION;
        assert!(decode_owned(&relabelled).is_err());
        // Version 3 with a held time of 0 is not how anyone writes it.
        let mut zero = plain.clone();
        zero[0] = HELD_VERSION;
        zero.extend_from_slice(&0f64.to_le_bytes());
        assert!(matches!(
            decode_owned(&zero),
            Err(ObservationError::Decode(_))
        ));
        // A held time beyond the pass is caught by validation, through the wire.
        let over = Observation {
            held_s: 13.0,
            ..sample()
        };
        assert!(matches!(
            decode_owned_valid(&over.encode()),
            Err(ObservationError::Held { .. })
        ));
    }

    #[test]
    fn round_trips() {
        let o = sample();
        let bytes = o.encode();
        assert_eq!(bytes[0], FORMAT_VERSION);
        assert!(bytes.len() < 64, "{} bytes", bytes.len());
        assert_eq!(decode_owned_valid(&bytes).unwrap(), o);
    }

    #[test]
    fn an_invalid_observation_comes_back_through_the_wire_with_its_error() {
        for obs in [
            Observation {
                robot: "".into(),
                ..sample()
            },
            Observation { seq: 0, ..sample() },
            Observation {
                travel_time_s: f64::NAN,
                ..sample()
            },
            Observation {
                started_at: 5,
                finished_at: 4,
                ..sample()
            },
        ] {
            let err = obs.validate().unwrap_err();
            // NaN != NaN, so compare the text.
            assert_eq!(
                decode_owned_valid(&obs.encode()).unwrap_err().to_string(),
                err.to_string()
            );
        }
    }

    #[test]
    fn refuses_bad_framing() {
        assert_eq!(decode_owned(&[]), Err(ObservationError::Empty));
        let mut b = sample().encode();
        b[0] = 9;
        assert_eq!(
            decode_owned(&b),
            Err(ObservationError::UnknownVersion {
                found: 9,
                speaks: FORMAT_VERSION
            })
        );
        let mut b = sample().encode();
        b.push(0);
        assert!(matches!(
            decode_owned(&b),
            Err(ObservationError::Trailing { len: 1 })
        ));
        let big = vec![FORMAT_VERSION; MAX_PAYLOAD + 1];
        assert!(matches!(
            decode_owned(&big),
            Err(ObservationError::TooLarge { .. })
        ));
        // A length prefix claiming a huge string must not allocate it.
        let hostile = [FORMAT_VERSION, 0xfc, 0xff, 0xff, 0xff, 0x7f, b'a'];
        assert!(matches!(
            decode_owned(&hostile),
            Err(ObservationError::Decode(_))
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode_owned_valid(&bytes);
        }

        #[test]
        fn decoding_mutated_payloads_never_panics(pos in 0usize..40, val in any::<u8>(), cut in 0usize..40) {
            let mut b = sample().encode();
            let p = pos % b.len();
            b[p] = val;
            b.truncate(b.len().saturating_sub(cut % 4));
            let _ = decode_owned_valid(&b);
        }

        #[test]
        fn valid_observations_round_trip(seq in 1u64.., start in 0u64..u64::MAX / 2, tt in 0.001f64..86_000.0,
                                         robot in "[a-zA-Z0-9_-]{1,64}", o in "[a-z0-9]{1,12}", d in "[a-z0-9]{1,12}",
                                         held_share in 0.0f64..0.999) {
            let obs = Observation { robot, seq, origin: o, dest: d, started_at: start,
                finished_at: start + (tt * 1e9) as u64, travel_time_s: tt, held_s: 0.0 };
            prop_assert_eq!(decode_owned_valid(&obs.encode()).unwrap(), obs.clone());
            let held = Observation { held_s: tt * held_share, ..obs };
            prop_assert_eq!(decode_owned_valid(&held.encode()).unwrap(), held);
        }
    }
}
