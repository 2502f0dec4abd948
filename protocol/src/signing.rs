//! Signed observations: a fleet member cannot publish under another robot's id.
//!
//! Mutual TLS tells a peer *that* it talks to a fleet member, but zenoh does
//! not expose the sender's certificate on a sample, and observations are
//! relayed (every peer serves every observation it knows). So the secure
//! deployment signs each observation with its robot's key, and receivers
//! check the signature against the fleet's public keys (`fleet-keys`, written
//! by `knowmesh certs`), whoever relayed it.
//!
//! The signed payload is wire version 2, or 4 for a held pass
//! ([`crate::wire`]); the signature covers [`DOMAIN`] ‖ the plain encoding
//! of the observation (version 1, or 3 with its held time). The scheme
//! is Ed25519 (RFC 8032), from `ring` (see [`ed25519`]).
//!
//! Not for: transport security (zenoh's TLS does that) or key distribution
//! (files written by `knowmesh certs`, copied with the certificates).

use std::collections::BTreeMap;
use std::path::Path;

use crate::codec::{self, Encode};
use ontology::{Observation, ObservationError, ObservationRef};
use thiserror::Error;

use crate::closure::{Closure, Issuer};
use crate::receive::Reject;
use crate::wire::{self, Payload};
pub use crate::wire::{
    encode_signed, SIGNATURE_LEN, SIGNED_ENCODING, SIGNED_HELD_VERSION, SIGNED_VERSION,
};

/// Signatures cover this tag first, so that they mean nothing elsewhere.
pub const DOMAIN: &[u8] = b"knowmesh/observation/v2\0";

/// A key or key file that cannot be used.
#[derive(Debug, Error)]
pub enum KeyError {
    #[error("{path}: cannot read: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: line {line}: {reason}")]
    Parse {
        path: String,
        line: usize,
        reason: String,
    },
    #[error("signing key of {key_robot} cannot sign an observation of {robot}")]
    WrongRobot { key_robot: String, robot: String },
}

/// Why a (supposedly) signed observation was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SignatureError {
    #[error("unsigned observation (version {0}) where the fleet requires signatures")]
    Unsigned(u8),
    #[error("{0}")]
    Payload(ObservationError),
    #[error("robot {0} has no key in the fleet's keys")]
    UnknownRobot(String),
    #[error("signature of robot {robot}'s observation seq {seq} does not verify")]
    BadSignature { robot: String, seq: u64 },
}

impl SignatureError {
    /// The receiver's reject for this error (counted with the other rejects).
    pub fn to_reject(&self) -> Reject {
        match self {
            SignatureError::Payload(e) => Reject::Payload(e.clone()),
            other => Reject::Signature(other.to_string()),
        }
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex<const N: usize>(s: &str) -> Option<[u8; N]> {
    if s.len() != 2 * N || !s.is_ascii() {
        return None;
    }
    let mut out = [0u8; N];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

fn read(path: &Path) -> Result<String, KeyError> {
    std::fs::read_to_string(path).map_err(|e| KeyError::Read {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// One robot's private signing key.
#[derive(Clone)]
pub struct SigningKey {
    robot: String,
    seed: [u8; 32],
    public: [u8; 32],
}

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the seed.
        write!(
            f,
            "SigningKey({}, public {})",
            self.robot,
            hex(&self.public)
        )
    }
}

impl SigningKey {
    /// The key of `robot` from a 32-byte Ed25519 seed.
    pub fn from_seed(robot: &str, seed: [u8; 32]) -> SigningKey {
        let public = ed25519::public_key(&seed);
        SigningKey {
            robot: robot.to_string(),
            seed,
            public,
        }
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    pub fn public_key(&self) -> [u8; 32] {
        self.public
    }

    /// The key file's text: `knowmesh-signing-key <robot> <seed hex>`.
    pub fn to_text(&self) -> String {
        format!(
            "# knowmesh signing key: keep private\nknowmesh-signing-key {} {}\n",
            self.robot,
            hex(&self.seed)
        )
    }

    /// Parses a key file (see [`Self::to_text`]); `shown` names it in errors.
    pub fn parse(text: &str, shown: &str) -> Result<SigningKey, KeyError> {
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |reason: &str| KeyError::Parse {
                path: shown.to_string(),
                line: n + 1,
                reason: reason.to_string(),
            };
            let parts: Vec<&str> = line.split_whitespace().collect();
            if parts.len() != 3 || parts[0] != "knowmesh-signing-key" {
                return Err(err(
                    "expected `knowmesh-signing-key <robot> <64 hex digits>`",
                ));
            }
            ontology::ids::check_id(parts[1])
                .map_err(|e| err(&format!("robot id {:?}: {e}", parts[1])))?;
            let seed = unhex::<32>(parts[2]).ok_or_else(|| err("the key is not 64 hex digits"))?;
            return Ok(SigningKey::from_seed(parts[1], seed));
        }
        Err(KeyError::Parse {
            path: shown.to_string(),
            line: 1,
            reason: "no key in the file".into(),
        })
    }

    pub fn load(path: &Path) -> Result<SigningKey, KeyError> {
        SigningKey::parse(&read(path)?, &path.display().to_string())
    }

    /// The signature of `obs` (deterministic: the same observation always
    /// gets the same signature).
    pub fn signature(&self, obs: &Observation) -> Result<[u8; SIGNATURE_LEN], KeyError> {
        if obs.robot != self.robot {
            return Err(KeyError::WrongRobot {
                key_robot: self.robot.clone(),
                robot: obs.robot.clone(),
            });
        }
        Ok(ed25519::sign(
            &signed_message(&obs.encode()),
            &self.seed,
            &self.public,
        ))
    }

    /// The signed payload (version 2, or 4 for a held pass) of our own `obs`.
    pub fn sign(&self, obs: &Observation) -> Result<Vec<u8>, KeyError> {
        Ok(encode_signed(obs.view(), &self.signature(obs)?))
    }

    /// The version-2 payload of a closure (or opening) this key's owner
    /// issues: a robot's, or an operator's (`knowmesh certs --operators`).
    pub fn sign_closure(&self, c: &Closure) -> Result<Vec<u8>, KeyError> {
        if c.by != self.robot {
            return Err(KeyError::WrongRobot {
                key_robot: self.robot.clone(),
                robot: c.by.clone(),
            });
        }
        let sig = ed25519::sign(&c.signed_message(), &self.seed, &self.public);
        Ok(c.encode_signed(&sig))
    }

    /// Signs an observation of *any* robot with this key: for tests of
    /// impersonation only (receivers must refuse the result).
    pub fn forge(&self, obs: &Observation) -> Vec<u8> {
        let sig = ed25519::sign(&signed_message(&obs.encode()), &self.seed, &self.public);
        encode_signed(obs.view(), &sig)
    }
}

/// What a signature covers: [`DOMAIN`] ‖ the plain encoding (version 1 or 3).
fn signed_message(plain: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(DOMAIN.len() + plain.len());
    m.extend_from_slice(DOMAIN);
    m.extend_from_slice(plain);
    m
}

/// A verified observation with its signature (to relay it), borrowing its
/// ids from the payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verified<'a> {
    pub observation: ObservationRef<'a>,
    pub signature: [u8; SIGNATURE_LEN],
}

/// The fleet's public keys, by robot id: who may sign what. Operators
/// (people, `knowmesh close`) have keys too: they sign closures, never
/// observations.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FleetKeys {
    keys: BTreeMap<String, [u8; 32]>,
    operators: std::collections::BTreeSet<String>,
}

impl FleetKeys {
    pub fn new() -> FleetKeys {
        FleetKeys::default()
    }

    pub fn insert(&mut self, robot: &str, public: [u8; 32]) {
        self.keys.insert(robot.to_string(), public);
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    pub fn robots(&self) -> impl Iterator<Item = &str> {
        self.keys
            .keys()
            .filter(|k| !self.operators.contains(*k))
            .map(String::as_str)
    }

    /// An operator's key: it signs closures and openings, not observations.
    pub fn insert_operator(&mut self, id: &str, public: [u8; 32]) {
        self.keys.insert(id.to_string(), public);
        self.operators.insert(id.to_string());
    }

    /// Whether `id` is one of the fleet's operators.
    pub fn is_operator(&self, id: &str) -> bool {
        self.operators.contains(id)
    }

    /// The file's text: one `<robot> <public key hex>` line per robot, and
    /// `<operator> <public key hex> operator` per operator.
    pub fn to_text(&self) -> String {
        let mut t = String::from(
            "# knowmesh fleet keys: robot or operator id, Ed25519 public key (hex)[, operator]\n",
        );
        for (r, k) in &self.keys {
            let role = if self.operators.contains(r) {
                " operator"
            } else {
                ""
            };
            t.push_str(&format!("{r} {}{role}\n", hex(k)));
        }
        t
    }

    /// Parses a fleet-keys file; `shown` names it in errors.
    pub fn parse(text: &str, shown: &str) -> Result<FleetKeys, KeyError> {
        let mut out = FleetKeys::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |reason: String| KeyError::Parse {
                path: shown.to_string(),
                line: n + 1,
                reason,
            };
            let parts: Vec<&str> = line.split_whitespace().collect();
            let operator = match parts.as_slice() {
                [_, _] => false,
                [_, _, "operator"] => true,
                _ => return Err(err(
                    "expected `<robot> <64 hex digits>` or `<operator> <64 hex digits> operator`"
                        .into(),
                )),
            };
            ontology::ids::check_id(parts[0])
                .map_err(|e| err(format!("robot id {:?}: {e}", parts[0])))?;
            let key = unhex::<32>(parts[1])
                .ok_or_else(|| err(format!("key of {} is not 64 hex digits", parts[0])))?;
            if out.keys.insert(parts[0].to_string(), key).is_some() {
                return Err(err(format!("robot {} is listed twice", parts[0])));
            }
            if operator {
                out.operators.insert(parts[0].to_string());
            }
        }
        if out.is_empty() {
            return Err(KeyError::Parse {
                path: shown.to_string(),
                line: 1,
                reason: "no keys in the file".into(),
            });
        }
        Ok(out)
    }

    pub fn load(path: &Path) -> Result<FleetKeys, KeyError> {
        FleetKeys::parse(&read(path)?, &path.display().to_string())
    }

    /// Decodes a signed payload (version 2 or 4) and checks its signature against the key
    /// of the robot it names. Never panics; allocates at most the payload's size.
    pub fn verify<'a>(&self, payload: &'a [u8]) -> Result<Verified<'a>, SignatureError> {
        match wire::decode(payload).map_err(SignatureError::Payload)? {
            Payload::Plain(o) => Err(SignatureError::Unsigned(codec::version_of(&o))),
            Payload::Signed {
                observation,
                signature,
            } => self
                .verify_signature(observation, &signature)
                .map(|()| Verified {
                    observation,
                    signature,
                }),
        }
    }

    /// Checks `signature` of a decoded observation against the key of the
    /// robot it names.
    pub fn verify_signature(
        &self,
        observation: ObservationRef<'_>,
        signature: &[u8; SIGNATURE_LEN],
    ) -> Result<(), SignatureError> {
        let key = self
            .keys
            .get(observation.robot)
            .filter(|_| !self.operators.contains(observation.robot))
            .ok_or_else(|| SignatureError::UnknownRobot(observation.robot.to_string()))?;
        if !ed25519::verify(&signed_message(&observation.encode()), signature, key) {
            return Err(SignatureError::BadSignature {
                robot: observation.robot.to_string(),
                seq: observation.seq,
            });
        }
        Ok(())
    }
}

impl FleetKeys {
    /// Checks a closure's signature against the key of who issued it: an
    /// operator's record must be signed by an operator, a robot's by that
    /// robot. Says why not, in a line.
    pub fn verify_closure(&self, c: &Closure, signature: Option<&[u8; 64]>) -> Result<(), String> {
        let Some(signature) = signature else {
            return Err(format!(
                "unsigned closure of {}->{} by {} where the fleet requires signatures",
                c.origin, c.dest, c.by
            ));
        };
        let key = self
            .keys
            .get(&c.by)
            .ok_or_else(|| format!("closure by {}, who is not in the fleet's keys", c.by))?;
        let operator = self.operators.contains(&c.by);
        match (c.issuer, operator) {
            (Issuer::Operator, false) => {
                return Err(format!(
                    "an operator's closure of {}->{} by {}, who is not an operator",
                    c.origin, c.dest, c.by
                ))
            }
            (Issuer::Robot, true) => {
                return Err(format!(
                    "a robot's closure of {}->{} by {}, who is an operator",
                    c.origin, c.dest, c.by
                ))
            }
            _ => {}
        }
        if !ed25519::verify(&c.signed_message(), signature, key) {
            return Err(format!(
                "the signature of {}'s closure {} of {}->{} does not verify",
                c.by, c.seq, c.origin, c.dest
            ));
        }
        Ok(())
    }
}

/// What a node signs with and checks against.
#[derive(Debug, Clone)]
pub struct Signing {
    pub key: SigningKey,
    pub fleet: FleetKeys,
}

impl Signing {
    /// Loads `--signing-key` and `--fleet-keys`; the key must be for `robot`
    /// and listed, with the same public key, in the fleet's keys.
    pub fn load(signing_key: &Path, fleet_keys: &Path, robot: &str) -> Result<Signing, KeyError> {
        let key = SigningKey::load(signing_key)?;
        let fleet = FleetKeys::load(fleet_keys)?;
        let shown = signing_key.display().to_string();
        if key.robot() != robot {
            return Err(KeyError::Parse {
                path: shown,
                line: 1,
                reason: format!("the key is for robot {}, not {robot}", key.robot()),
            });
        }
        if fleet.keys.get(robot) != Some(&key.public_key()) {
            return Err(KeyError::Parse {
                path: fleet_keys.display().to_string(),
                line: 1,
                reason: format!("no matching public key for robot {robot} (was the key made by another `knowmesh certs` run?)"),
            });
        }
        Ok(Signing { key, fleet })
    }
}

/// Ed25519 (RFC 8032) through `ring`, the same library zenoh's TLS uses.
pub mod ed25519 {
    use ring::signature::{Ed25519KeyPair, KeyPair, UnparsedPublicKey, ED25519};

    /// The public key of a 32-byte seed.
    pub fn public_key(seed: &[u8; 32]) -> [u8; 32] {
        let pair =
            Ed25519KeyPair::from_seed_unchecked(seed).expect("any 32-byte seed is an Ed25519 key");
        let mut out = [0u8; 32];
        out.copy_from_slice(pair.public_key().as_ref());
        out
    }

    /// Signs `msg` with the key of `seed` (`public` is checked against it).
    pub fn sign(msg: &[u8], seed: &[u8; 32], public: &[u8; 32]) -> [u8; 64] {
        let pair = Ed25519KeyPair::from_seed_and_public_key(seed, public).unwrap_or_else(|_| {
            Ed25519KeyPair::from_seed_unchecked(seed).expect("any 32-byte seed is an Ed25519 key")
        });
        let mut out = [0u8; 64];
        out.copy_from_slice(pair.sign(msg).as_ref());
        out
    }

    /// Whether `sig` is `public`'s signature of `msg`.
    pub fn verify(msg: &[u8], sig: &[u8; 64], public: &[u8; 32]) -> bool {
        UnparsedPublicKey::new(&ED25519, public)
            .verify(msg, sig)
            .is_ok()
    }

    /// A fresh random seed from the operating system.
    pub fn random_seed() -> Option<[u8; 32]> {
        use ring::rand::SecureRandom;
        let mut seed = [0u8; 32];
        ring::rand::SystemRandom::new().fill(&mut seed).ok()?;
        Some(seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unhex_vec(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn ed25519_matches_rfc8032_test_1() {
        let seed: [u8; 32] =
            unhex_vec("9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60")
                .try_into()
                .unwrap();
        let public = ed25519::public_key(&seed);
        assert_eq!(
            hex(&public),
            "d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a"
        );
        let sig = ed25519::sign(b"", &seed, &public);
        assert_eq!(
            hex(&sig),
            "e5564300c360ac729086e2cc806e828a84877f1eb8e5d974d873e065224901555fb8821590a33bacc61e39701cf9b46bd25bf5f0595bbe24655141438e7a100b"
        );
        assert!(ed25519::verify(b"", &sig, &public));
        assert!(!ed25519::verify(b"x", &sig, &public));
    }

    fn obs(robot: &str) -> Observation {
        Observation {
            robot: robot.into(),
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
    fn signed_observations_verify_and_forgeries_do_not() {
        let r1 = SigningKey::from_seed("r1", [1; 32]);
        let r2 = SigningKey::from_seed("r2", [2; 32]);
        let mut fleet = FleetKeys::new();
        fleet.insert("r1", r1.public_key());
        fleet.insert("r2", r2.public_key());
        let fleet = FleetKeys::parse(&fleet.to_text(), "fleet-keys").unwrap();

        let good = r1.sign(&obs("r1")).unwrap();
        assert_eq!(good[0], SIGNED_VERSION);
        let v = fleet.verify(&good).unwrap();
        assert_eq!(v.observation, obs("r1").view());
        assert_eq!(
            encode_signed(v.observation, &v.signature),
            good,
            "relayed payloads are identical"
        );

        // r2 cannot sign for r1, neither through the API nor by forging.
        assert!(matches!(
            r2.sign(&obs("r1")),
            Err(KeyError::WrongRobot { .. })
        ));
        let forged = r2.forge(&obs("r1"));
        assert!(matches!(
            fleet.verify(&forged),
            Err(SignatureError::BadSignature { .. })
        ));
        // Any change of a signed observation breaks its signature.
        let mut tampered = good.clone();
        tampered[5] ^= 1;
        assert!(fleet.verify(&tampered).is_err());
        // Unsigned, truncated and unknown robots.
        assert_eq!(
            fleet.verify(&obs("r1").encode()),
            Err(SignatureError::Unsigned(1))
        );
        assert!(matches!(
            fleet.verify(&good[..40]),
            Err(SignatureError::Payload(_))
        ));
        let r3 = SigningKey::from_seed("r3", [3; 32]);
        assert_eq!(
            fleet.verify(&r3.sign(&obs("r3")).unwrap()),
            Err(SignatureError::UnknownRobot("r3".into()))
        );
        // Receivers count these under their own label; a garbled payload stays a decode error.
        assert_eq!(
            fleet.verify(&forged).unwrap_err().to_reject().label(),
            "signature"
        );
        assert_eq!(SignatureError::Unsigned(1).to_reject().label(), "signature");
        assert_eq!(fleet.verify(&[]).unwrap_err().to_reject().label(), "decode");
    }

    #[test]
    fn key_files_round_trip_and_bad_ones_name_the_line() {
        let k = SigningKey::from_seed("r1", [7; 32]);
        let back = SigningKey::parse(&k.to_text(), "r1.key").unwrap();
        assert_eq!(back.public_key(), k.public_key());
        assert!(
            !format!("{k:?}").contains(&hex(&[7; 32])),
            "Debug must not print the seed"
        );
        let e = SigningKey::parse("knowmesh-signing-key r1 zz", "r1.key").unwrap_err();
        assert!(e.to_string().contains("r1.key: line 1"), "{e}");
        let e = FleetKeys::parse("r1 00\n", "fleet-keys").unwrap_err();
        assert!(
            e.to_string().contains("fleet-keys: line 1") && e.to_string().contains("r1"),
            "{e}"
        );
        let e = FleetKeys::parse("# nothing\n", "fleet-keys").unwrap_err();
        assert!(e.to_string().contains("no keys"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn verifying_arbitrary_payloads_never_panics(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200)) {
            let mut fleet = FleetKeys::new();
            fleet.insert("r1", SigningKey::from_seed("r1", [1; 32]).public_key());
            let mut b = bytes;
            if let Some(first) = b.first_mut() { *first = SIGNED_VERSION; }
            let _ = fleet.verify(&b);
        }
    }

    #[test]
    fn a_key_file_loads_back_and_its_debug_hides_the_seed() {
        let k = SigningKey::from_seed("r7", [9; 32]);
        let path = std::env::temp_dir().join(format!("km-key-{}.signing", std::process::id()));
        std::fs::write(&path, k.to_text()).unwrap();
        let back = SigningKey::load(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!((back.robot(), back.public_key()), ("r7", k.public_key()));
        let shown = format!("{k:?}");
        assert!(
            shown.contains("r7") && shown.contains(&hex(&k.public_key())),
            "{shown}"
        );
        assert!(
            !shown.contains(&hex(&[9u8; 32])),
            "the seed is printed: {shown}"
        );
        let missing = SigningKey::load(std::path::Path::new("/nonexistent/k.signing"));
        assert!(matches!(missing, Err(KeyError::Read { .. })), "{missing:?}");
    }

    #[test]
    fn a_key_line_needs_its_word_and_three_fields() {
        let seed = "ab".repeat(32);
        for line in [
            format!("knowmesh-signing-kez r1 {seed}"),
            format!("knowmesh-signing-key r1 {seed} extra"),
            format!("knowmesh-signing-key {seed}"),
        ] {
            assert!(
                matches!(SigningKey::parse(&line, "t"), Err(KeyError::Parse { .. })),
                "{line}"
            );
        }
        assert!(SigningKey::parse(&format!("knowmesh-signing-key r1 {seed}"), "t").is_ok());
    }

    #[test]
    fn a_signed_closure_verifies_and_only_its_issuer_signs_it() {
        use crate::closure::{Action, Closure, Issuer};
        let ops = SigningKey::from_seed("ops", [3; 32]);
        let c = Closure {
            origin: "a".into(),
            dest: "b".into(),
            by: "ops".into(),
            seq: 1,
            issuer: Issuer::Operator,
            action: Action::Close,
            since: 1,
            until: 2,
            why: "pallet".into(),
        };
        let payload = ops.sign_closure(&c).unwrap();
        let decoded = crate::closure::decode(&payload).unwrap();
        assert_eq!(decoded.closure, c);
        let mut keys = FleetKeys::new();
        keys.insert_operator("ops", ops.public_key());
        assert_eq!(keys.verify_closure(&c, decoded.signature.as_ref()), Ok(()));
        let other = SigningKey::from_seed("r1", [4; 32]);
        assert!(matches!(
            other.sign_closure(&c),
            Err(KeyError::WrongRobot { .. })
        ));
    }

    fn an_obs(robot: &str, travel_time_s: f64) -> Observation {
        Observation {
            robot: robot.into(),
            seq: 3,
            origin: "a".into(),
            dest: "b".into(),
            started_at: 1_000_000_000,
            finished_at: 3_000_000_000,
            travel_time_s,
            held_s: 0.0,
        }
    }

    /// A held pass is signed as version 4 over its plain (version-3)
    /// encoding: it verifies, and its held time cannot be changed without
    /// breaking the signature.
    #[test]
    fn a_held_pass_is_signed_with_its_held_time() {
        let k = SigningKey::from_seed("r1", [5; 32]);
        let mut keys = FleetKeys::new();
        keys.insert("r1", k.public_key());
        let o = Observation {
            held_s: 1.25,
            ..an_obs("r1", 2.0)
        };
        let payload = k.sign(&o).unwrap();
        assert_eq!(payload[0], SIGNED_HELD_VERSION);
        let v = keys.verify(&payload).unwrap();
        assert_eq!(v.observation, o.view());
        let message = [DOMAIN, o.encode().as_slice()].concat();
        assert!(ed25519::verify(&message, &v.signature, &k.public_key()));
        // The held time is the 8 bytes before the signature.
        let mut tampered = payload.clone();
        let at = tampered.len() - SIGNATURE_LEN - 8;
        tampered[at..at + 8].copy_from_slice(&0.5f64.to_le_bytes());
        assert!(matches!(
            keys.verify(&tampered),
            Err(SignatureError::BadSignature { .. })
        ));
        // Relabelled version 2, the same bytes do not decode as one observation.
        let mut relabelled = payload.clone();
        relabelled[0] = SIGNED_VERSION;
        assert!(keys.verify(&relabelled).is_err());
        // Relayed as received, it is the same payload.
        assert_eq!(encode_signed(v.observation, &v.signature), payload);
    }

    /// A signature covers DOMAIN and the plain encoding of its own
    /// observation: moved to another observation it does not verify.
    #[test]
    fn a_signature_binds_its_observation_under_the_domain() {
        let k = SigningKey::from_seed("r1", [5; 32]);
        let mut keys = FleetKeys::new();
        keys.insert("r1", k.public_key());
        let o = an_obs("r1", 2.0);
        let sig = k.signature(&o).unwrap();
        let v1 = o.encode();
        let message = [DOMAIN, v1.as_slice()].concat();
        assert!(
            ed25519::verify(&message, &sig, &k.public_key()),
            "the scheme protocol.md gives"
        );
        assert!(keys.verify(&k.sign(&o).unwrap()).is_ok());
        let moved = encode_signed(an_obs("r1", 9.0).view(), &sig);
        assert!(matches!(
            keys.verify(&moved),
            Err(SignatureError::BadSignature { .. })
        ));
    }

    #[test]
    fn fleet_keys_with_operators_round_trip_through_their_file() {
        let (r1, ops) = (
            SigningKey::from_seed("r1", [1; 32]),
            SigningKey::from_seed("ops", [2; 32]),
        );
        let mut keys = FleetKeys::new();
        keys.insert("r1", r1.public_key());
        keys.insert_operator("ops", ops.public_key());
        let path = std::env::temp_dir().join(format!("km-fleet-{}.keys", std::process::id()));
        std::fs::write(&path, keys.to_text()).unwrap();
        let back = FleetKeys::load(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(
            back.robots().collect::<Vec<_>>(),
            ["r1"],
            "robots, not operators"
        );
        assert!(back.is_operator("ops") && !back.is_operator("r1"));
        // An operator's key signs no observation.
        let forged = ops.sign(&an_obs("ops", 2.0)).unwrap();
        assert!(matches!(
            back.verify(&forged),
            Err(SignatureError::UnknownRobot(_))
        ));
    }

    #[test]
    fn a_closure_verifies_only_as_its_issuer_may_sign_it() {
        use crate::closure::{Action, Closure, Issuer};
        let (r1, ops) = (
            SigningKey::from_seed("r1", [1; 32]),
            SigningKey::from_seed("ops", [2; 32]),
        );
        let mut keys = FleetKeys::new();
        keys.insert("r1", r1.public_key());
        keys.insert_operator("ops", ops.public_key());
        let closure = |by: &str, issuer: Issuer| Closure {
            origin: "a".into(),
            dest: "b".into(),
            by: by.into(),
            seq: 1,
            issuer,
            action: Action::Close,
            since: 1,
            until: 2,
            why: "pallet".into(),
        };
        let verify = |key: &SigningKey, c: &Closure| {
            let d = crate::closure::decode(&key.sign_closure(c).unwrap()).unwrap();
            keys.verify_closure(&d.closure, d.signature.as_ref())
        };
        assert_eq!(verify(&ops, &closure("ops", Issuer::Operator)), Ok(()));
        assert_eq!(verify(&r1, &closure("r1", Issuer::Robot)), Ok(()));
        assert!(
            verify(&r1, &closure("r1", Issuer::Operator)).is_err(),
            "a robot is no operator"
        );
        assert!(
            verify(&ops, &closure("ops", Issuer::Robot)).is_err(),
            "an operator is no robot"
        );
        let c = closure("ops", Issuer::Operator);
        assert!(keys.verify_closure(&c, None).is_err(), "unsigned");
        let d = crate::closure::decode(&ops.sign_closure(&c).unwrap()).unwrap();
        let mut changed = d.closure.clone();
        changed.why = "moved".into();
        assert!(
            keys.verify_closure(&changed, d.signature.as_ref()).is_err(),
            "tampered"
        );
    }

    #[test]
    fn signing_loads_a_robots_own_listed_key_only() {
        let dir = std::env::temp_dir().join(format!("km-signing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (k, other) = (
            SigningKey::from_seed("r1", [1; 32]),
            SigningKey::from_seed("r1", [8; 32]),
        );
        let (key_file, fleet_file) = (dir.join("r1.signing"), dir.join("fleet.keys"));
        std::fs::write(&key_file, k.to_text()).unwrap();
        let mut keys = FleetKeys::new();
        keys.insert("r1", k.public_key());
        std::fs::write(&fleet_file, keys.to_text()).unwrap();
        assert!(Signing::load(&key_file, &fleet_file, "r1").is_ok());
        assert!(
            Signing::load(&key_file, &fleet_file, "r2").is_err(),
            "another robot's key"
        );
        std::fs::write(&key_file, other.to_text()).unwrap();
        assert!(
            Signing::load(&key_file, &fleet_file, "r1").is_err(),
            "not the listed key"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn random_seeds_are_fresh() {
        let (a, b) = (
            ed25519::random_seed().unwrap(),
            ed25519::random_seed().unwrap(),
        );
        assert_ne!(a, b);
        assert!(a != [0; 32] && a != [1; 32]);
    }
}
