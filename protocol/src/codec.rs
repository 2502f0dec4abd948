//! An observation's version-1 encoding: one format-version byte
//! ([`FORMAT_VERSION`]) followed by the bincode (2.x, standard config,
//! serde) encoding of its fields. What a plain push carries, a signed one
//! wraps ([`crate::wire`]), and a store keeps on disk.
//!
//! Decoding never panics and never allocates more than the payload's own
//! size allows ([`MAX_PAYLOAD`]); it borrows the ids from the payload.
//!
//! ```
//! use ontology::Observation;
//! use protocol::codec::{self, Encode};
//! let obs = Observation { robot: "r1".into(), seq: 1, origin: "a".into(), dest: "b".into(),
//!     started_at: 0, finished_at: 2_000_000_000, travel_time_s: 2.0 };
//! let bytes = obs.encode();
//! assert_eq!(codec::decode_valid(&bytes).unwrap(), obs.view());
//! ```

use ontology::{Observation, ObservationError, ObservationRef};

/// Current wire-format version, the first byte of every payload.
pub const FORMAT_VERSION: u8 = 1;
/// The zenoh encoding string published with every plain observation.
pub const ENCODING: &str = "application/x-knowmesh-observation;v=1";
/// Largest payload a receiver will even try to decode.
pub const MAX_PAYLOAD: usize = 1024;

/// Encodes an observation as version byte + bincode.
pub trait Encode {
    /// The version-1 payload.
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
        out.push(FORMAT_VERSION);
        // Encoding into a Vec cannot fail for this plain struct.
        bincode::serde::encode_into_std_write(self, out, bincode_config())
            .expect("encoding an Observation into a Vec cannot fail");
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
    if version != FORMAT_VERSION {
        return Err(ObservationError::UnknownVersion {
            found: version,
            speaks: FORMAT_VERSION,
        });
    }
    decode_body(body)
}

/// Decodes the bincode body that follows the version byte (for a framing of
/// its own, such as a signed payload's), without validating it.
pub fn decode_body(body: &[u8]) -> Result<ObservationRef<'_>, ObservationError> {
    if body.len() >= MAX_PAYLOAD {
        return Err(ObservationError::TooLarge {
            len: body.len() + 1,
            max: MAX_PAYLOAD,
        });
    }
    let (obs, used): (ObservationRef<'_>, usize) =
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
        }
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
                                         robot in "[a-zA-Z0-9_-]{1,64}", o in "[a-z0-9]{1,12}", d in "[a-z0-9]{1,12}") {
            let obs = Observation { robot, seq, origin: o, dest: d, started_at: start,
                finished_at: start + (tt * 1e9) as u64, travel_time_s: tt };
            prop_assert_eq!(decode_owned_valid(&obs.encode()).unwrap(), obs);
        }
    }
}
