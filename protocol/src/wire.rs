//! An observation on the wire, plain (version 1, or 3 for a held pass) or
//! signed (version 2, or 4 for a held pass), decoded and validated by one
//! function.
//!
//! - Version 1: `0x01 ‖ bincode(observation)` ([`crate::codec`]); version 3
//!   the same with its held time after it.
//! - Version 2: `0x02 ‖ bincode(observation) ‖ Ed25519 signature (64 bytes)`,
//!   the signature covering [`crate::signing::DOMAIN`] ‖ the plain
//!   encoding of the same observation ([`crate::signing`]); version 4 the
//!   same for a held pass (the body and the signed encoding version 3's).
//!
//! Decoding never panics and allocates nothing: the ids borrow from the payload.

use ontology::{ObservationError, ObservationRef};

use crate::codec::{Encode, FORMAT_VERSION, HELD_VERSION, MAX_PAYLOAD};

/// The wire version of a plain observation.
pub const PLAIN_VERSION: u8 = FORMAT_VERSION;
/// The zenoh encoding published with a plain observation.
pub const PLAIN_ENCODING: &str = crate::codec::ENCODING;
/// The wire version of a signed observation.
pub const SIGNED_VERSION: u8 = 2;
/// The wire version of a signed observation that carries a held time.
pub const SIGNED_HELD_VERSION: u8 = 4;
/// The zenoh encoding published with a signed observation.
pub const SIGNED_ENCODING: &str = "application/x-knowmesh-observation;v=2";
/// Bytes of a signature.
pub const SIGNATURE_LEN: usize = 64;

/// A decoded, validated payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Payload<'a> {
    /// Version 1 or 3.
    Plain(ObservationRef<'a>),
    /// Version 2 or 4: the observation and the signature it carries (not yet verified).
    Signed {
        observation: ObservationRef<'a>,
        signature: [u8; SIGNATURE_LEN],
    },
}

impl<'a> Payload<'a> {
    /// The observation, whichever the version.
    pub fn observation(&self) -> ObservationRef<'a> {
        match *self {
            Payload::Plain(o) | Payload::Signed { observation: o, .. } => o,
        }
    }

    /// The wire version.
    pub fn version(&self) -> u8 {
        let plain = crate::codec::version_of(&self.observation());
        match (self, plain) {
            (Payload::Plain(_), v) => v,
            (Payload::Signed { .. }, HELD_VERSION) => SIGNED_HELD_VERSION,
            (Payload::Signed { .. }, _) => SIGNED_VERSION,
        }
    }
}

/// The plain payload of an observation (version 1, or 3 for a held pass).
pub fn encode_plain(obs: ObservationRef<'_>) -> Vec<u8> {
    obs.encode()
}

/// Decodes and validates a payload of either version.
pub fn decode(payload: &[u8]) -> Result<Payload<'_>, ObservationError> {
    let (&version, _) = payload.split_first().ok_or(ObservationError::Empty)?;
    match version {
        SIGNED_VERSION | SIGNED_HELD_VERSION => {
            if payload.len() > MAX_PAYLOAD + SIGNATURE_LEN {
                return Err(ObservationError::TooLarge {
                    len: payload.len(),
                    max: MAX_PAYLOAD + SIGNATURE_LEN,
                });
            }
            if payload.len() < 2 + SIGNATURE_LEN {
                return Err(ObservationError::Decode(format!(
                    "signed payload of {} bytes is too short for its {SIGNATURE_LEN}-byte signature",
                    payload.len()
                )));
            }
            let (body, sig) = payload.split_at(payload.len() - SIGNATURE_LEN);
            let observation =
                crate::codec::decode_body(&body[1..], version == SIGNED_HELD_VERSION)?;
            observation.validate()?;
            let signature: [u8; SIGNATURE_LEN] = sig.try_into().expect("split at SIGNATURE_LEN");
            Ok(Payload::Signed {
                observation,
                signature,
            })
        }
        _ => crate::codec::decode_valid(payload).map(Payload::Plain),
    }
}

/// The signed payload (version 2, or 4 for a held pass) of `obs` with
/// `signature` (ours, or one received with it that we relay).
pub fn encode_signed(obs: ObservationRef<'_>, signature: &[u8; SIGNATURE_LEN]) -> Vec<u8> {
    let mut out = obs.encode();
    out[0] = if out[0] == HELD_VERSION {
        SIGNED_HELD_VERSION
    } else {
        SIGNED_VERSION
    };
    out.extend_from_slice(signature);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ontology::Observation;

    fn obs() -> Observation {
        Observation {
            robot: "r1".into(),
            seq: 3,
            origin: "a".into(),
            dest: "b".into(),
            started_at: 1,
            finished_at: 2_000_000_001,
            travel_time_s: 2.0,
            held_s: 0.0,
        }
    }

    #[test]
    fn both_versions_decode_through_one_path() {
        let o = obs();
        assert_eq!(decode(&o.encode()).unwrap(), Payload::Plain(o.view()));
        let signed = encode_signed(o.view(), &[7; SIGNATURE_LEN]);
        let p = decode(&signed).unwrap();
        assert_eq!(p.version(), SIGNED_VERSION);
        assert_eq!(p.observation(), o.view());
        assert!(matches!(p, Payload::Signed { signature, .. } if signature == [7; SIGNATURE_LEN]));
    }

    #[test]
    fn bad_payloads_of_either_version_are_refused_with_the_reason() {
        assert_eq!(decode(&[]), Err(ObservationError::Empty));
        assert_eq!(
            decode(&[9, 0, 0]),
            Err(ObservationError::UnknownVersion {
                found: 9,
                speaks: PLAIN_VERSION
            })
        );
        let signed = encode_signed(obs().view(), &[7; SIGNATURE_LEN]);
        assert!(matches!(
            decode(&signed[..40]),
            Err(ObservationError::Decode(_))
        ));
        let mut invalid = obs();
        invalid.travel_time_s = f64::NAN;
        let nan = encode_signed(invalid.view(), &[7; SIGNATURE_LEN]);
        assert!(matches!(decode(&nan), Err(ObservationError::TravelTime(_))));
        let huge = vec![SIGNED_VERSION; MAX_PAYLOAD + SIGNATURE_LEN + 1];
        assert!(matches!(
            decode(&huge),
            Err(ObservationError::TooLarge { .. })
        ));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(512))]
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200), v in 0u8..4) {
            let mut b = bytes;
            if let Some(first) = b.first_mut() { *first = v; }
            let _ = decode(&b);
        }
    }
}
