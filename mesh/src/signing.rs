//! Signed observations: a fleet member cannot publish under another robot's id.
//!
//! Mutual TLS tells a peer *that* it talks to a fleet member, but zenoh does
//! not expose the sender's certificate on a sample, and observations are
//! relayed (every peer serves every observation it knows). So the secure
//! deployment signs each observation with its robot's key, and receivers
//! check the signature against the fleet's public keys (`fleet-keys`, written
//! by `knowmesh certs`), whoever relayed it.
//!
//! Wire format, version 2 (protocol.md's version byte, next after 1):
//! `0x02 ‖ bincode(observation) ‖ ed25519 signature (64 bytes)`, the
//! signature covering [`DOMAIN`] ‖ the version-1 encoding of the observation.
//! The signature scheme is Ed25519 (RFC 8032), implemented in [`ed25519`]
//! (a port of TweetNaCl's) because the workspace has no signature crate;
//! swapping in `ring` or `ed25519-dalek` changes nothing else.
//!
//! Not for: transport security (zenoh's TLS does that) or key distribution
//! (files written by `knowmesh certs`, copied with the certificates).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use ontology::observation::FORMAT_VERSION;
use ontology::{Observation, ObservationError};
use thiserror::Error;

use crate::inbound::Reject;
use crate::params::FetchParams;
use crate::{keys, Mesh, MeshError};

/// The wire version of a signed observation.
pub const SIGNED_VERSION: u8 = 2;
/// The zenoh encoding published with a signed observation.
pub const SIGNED_ENCODING: &str = "application/x-knowmesh-observation;v=2";
/// Signatures cover this tag first, so that they mean nothing elsewhere.
pub const DOMAIN: &[u8] = b"knowmesh/observation/v2\0";
/// Bytes of a signature.
pub const SIGNATURE_LEN: usize = 64;

/// A key or key file that cannot be used.
#[derive(Debug, Error)]
pub enum KeyError {
    #[error("{path}: cannot read: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: line {line}: {reason}")]
    Parse { path: String, line: usize, reason: String },
    #[error("signing key of {key_robot} cannot sign an observation of {robot}")]
    WrongRobot { key_robot: String, robot: String },
}

/// Why a (supposedly) signed observation was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SignatureError {
    #[error("unsigned observation (version {0}) where the fleet requires signatures")]
    Unsigned(u8),
    #[error("signed payload of {0} bytes is too short")]
    Truncated(usize),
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
            other => Reject::Payload(ObservationError::Decode(format!("signature: {other}"))),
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
    std::fs::read_to_string(path).map_err(|e| KeyError::Read { path: path.display().to_string(), reason: e.to_string() })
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
        write!(f, "SigningKey({}, public {})", self.robot, hex(&self.public))
    }
}

impl SigningKey {
    /// The key of `robot` from a 32-byte Ed25519 seed.
    pub fn from_seed(robot: &str, seed: [u8; 32]) -> SigningKey {
        let public = ed25519::public_key(&seed);
        SigningKey { robot: robot.to_string(), seed, public }
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    pub fn public_key(&self) -> [u8; 32] {
        self.public
    }

    /// The key file's text: `knowmesh-signing-key <robot> <seed hex>`.
    pub fn to_text(&self) -> String {
        format!("# knowmesh signing key: keep private\nknowmesh-signing-key {} {}\n", self.robot, hex(&self.seed))
    }

    /// Parses a key file (see [`Self::to_text`]); `shown` names it in errors.
    pub fn parse(text: &str, shown: &str) -> Result<SigningKey, KeyError> {
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |reason: &str| KeyError::Parse { path: shown.to_string(), line: n + 1, reason: reason.to_string() };
            let parts: Vec<&str> = line.split_whitespace().collect();
            if parts.len() != 3 || parts[0] != "knowmesh-signing-key" {
                return Err(err("expected `knowmesh-signing-key <robot> <64 hex digits>`"));
            }
            ontology::ids::check_id(parts[1]).map_err(|e| err(&format!("robot id {:?}: {e}", parts[1])))?;
            let seed = unhex::<32>(parts[2]).ok_or_else(|| err("the key is not 64 hex digits"))?;
            return Ok(SigningKey::from_seed(parts[1], seed));
        }
        Err(KeyError::Parse { path: shown.to_string(), line: 1, reason: "no key in the file".into() })
    }

    pub fn load(path: &Path) -> Result<SigningKey, KeyError> {
        SigningKey::parse(&read(path)?, &path.display().to_string())
    }

    /// The signature of `obs` (deterministic: the same observation always
    /// gets the same signature).
    pub fn signature(&self, obs: &Observation) -> Result<[u8; SIGNATURE_LEN], KeyError> {
        if obs.robot != self.robot {
            return Err(KeyError::WrongRobot { key_robot: self.robot.clone(), robot: obs.robot.clone() });
        }
        Ok(ed25519::sign(&signed_message(&obs.encode()), &self.seed, &self.public))
    }

    /// The version-2 payload of our own `obs`.
    pub fn sign(&self, obs: &Observation) -> Result<Vec<u8>, KeyError> {
        Ok(encode_signed(obs, &self.signature(obs)?))
    }

    /// Signs an observation of *any* robot with this key: for tests of
    /// impersonation only (receivers must refuse the result).
    pub fn forge(&self, obs: &Observation) -> Vec<u8> {
        let sig = ed25519::sign(&signed_message(&obs.encode()), &self.seed, &self.public);
        encode_signed(obs, &sig)
    }
}

fn signed_message(v1: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(DOMAIN.len() + v1.len());
    m.extend_from_slice(DOMAIN);
    m.extend_from_slice(v1);
    m
}

/// The version-2 payload of `obs` with a signature (ours, or one received
/// with it that we relay).
pub fn encode_signed(obs: &Observation, signature: &[u8; SIGNATURE_LEN]) -> Vec<u8> {
    let mut out = obs.encode();
    out[0] = SIGNED_VERSION;
    out.extend_from_slice(signature);
    out
}

/// A verified observation with its signature (to relay it).
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    pub observation: Observation,
    pub signature: [u8; SIGNATURE_LEN],
}

/// The fleet's public keys, by robot id: who may sign what.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FleetKeys {
    keys: BTreeMap<String, [u8; 32]>,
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
        self.keys.keys().map(String::as_str)
    }

    /// The file's text: one `<robot> <public key hex>` line per robot.
    pub fn to_text(&self) -> String {
        let mut t = String::from("# knowmesh fleet keys: robot id, Ed25519 public key (hex)\n");
        for (r, k) in &self.keys {
            t.push_str(&format!("{r} {}\n", hex(k)));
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
            let err = |reason: String| KeyError::Parse { path: shown.to_string(), line: n + 1, reason };
            let parts: Vec<&str> = line.split_whitespace().collect();
            if parts.len() != 2 {
                return Err(err("expected `<robot> <64 hex digits>`".into()));
            }
            ontology::ids::check_id(parts[0]).map_err(|e| err(format!("robot id {:?}: {e}", parts[0])))?;
            let key = unhex::<32>(parts[1]).ok_or_else(|| err(format!("key of {} is not 64 hex digits", parts[0])))?;
            if out.keys.insert(parts[0].to_string(), key).is_some() {
                return Err(err(format!("robot {} is listed twice", parts[0])));
            }
        }
        if out.is_empty() {
            return Err(KeyError::Parse { path: shown.to_string(), line: 1, reason: "no keys in the file".into() });
        }
        Ok(out)
    }

    pub fn load(path: &Path) -> Result<FleetKeys, KeyError> {
        FleetKeys::parse(&read(path)?, &path.display().to_string())
    }

    /// Decodes a version-2 payload and checks its signature against the key
    /// of the robot it names. Never panics; allocates at most the payload's size.
    pub fn verify(&self, payload: &[u8]) -> Result<Verified, SignatureError> {
        let version = *payload.first().ok_or(SignatureError::Payload(ObservationError::Empty))?;
        if version != SIGNED_VERSION {
            return Err(SignatureError::Unsigned(version));
        }
        if payload.len() < 2 + SIGNATURE_LEN {
            return Err(SignatureError::Truncated(payload.len()));
        }
        let (body, sig) = payload.split_at(payload.len() - SIGNATURE_LEN);
        let mut v1 = body.to_vec();
        v1[0] = FORMAT_VERSION;
        let observation = Observation::decode_valid(&v1).map_err(SignatureError::Payload)?;
        let key = self.keys.get(&observation.robot).ok_or_else(|| SignatureError::UnknownRobot(observation.robot.clone()))?;
        let signature: [u8; SIGNATURE_LEN] = sig.try_into().expect("split at SIGNATURE_LEN");
        if !ed25519::verify(&signed_message(&v1), &signature, key) {
            return Err(SignatureError::BadSignature { robot: observation.robot, seq: observation.seq });
        }
        Ok(Verified { observation, signature })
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
            return Err(KeyError::Parse { path: shown, line: 1, reason: format!("the key is for robot {}, not {robot}", key.robot()) });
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

/// Publishes a pre-encoded (signed) observation on `key`.
pub async fn publish_signed(mesh: &Mesh, key: &str, payload: Vec<u8>) -> Result<(), MeshError> {
    mesh.session()
        .put(key, payload)
        .encoding(SIGNED_ENCODING)
        .await
        .map_err(|e| MeshError::Zenoh { op: "put", key: key.to_string(), reason: e.to_string() })
}

/// Serves `edge/**` like [`Mesh::serve_edges`], with payloads the caller
/// encodes (signed): `answer` returns `(key, payload)` pairs.
pub async fn serve_signed_edges<F>(mesh: &Mesh, answer: F) -> Result<tokio::task::JoinHandle<()>, MeshError>
where
    F: Fn(&dyn Fn(&str, &str) -> bool, &FetchParams) -> Vec<(String, Vec<u8>)> + Send + Sync + 'static,
{
    use zenoh::handlers::FifoChannel;
    use zenoh::key_expr::KeyExpr;
    let queryable = mesh
        .session()
        .declare_queryable(keys::EDGE_ALL)
        .with(FifoChannel::new(crate::session::QUERY_CHANNEL))
        .await
        .map_err(|e| MeshError::Zenoh { op: "queryable", key: keys::EDGE_ALL.into(), reason: e.to_string() })?;
    let answer = Arc::new(answer);
    Ok(tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let params = match FetchParams::parse(query.parameters().as_str()) {
                Ok(p) => p,
                Err(e) => {
                    let _ = query.reply_err(e.to_string()).await;
                    continue;
                }
            };
            let asked: KeyExpr<'static> = query.key_expr().clone();
            let matches = |o: &str, d: &str| -> bool {
                match KeyExpr::try_from(keys::edge_key(o, d)) {
                    Ok(k) => asked.intersects(&k),
                    Err(_) => false,
                }
            };
            for (key, payload) in answer(&matches, &params) {
                if let Err(e) = query.reply(key, payload).encoding(SIGNED_ENCODING).await {
                    tracing::debug!("reply to {} failed: {e}", query.selector());
                    break;
                }
            }
        }
    }))
}

/// Ed25519 (RFC 8032), after TweetNaCl (public domain): 16 limbs of 16 bits
/// in `i64`, constant-time ladder. Slow but small; the curve constants are
/// derived at first use rather than typed in.
pub mod ed25519 {
    use std::sync::OnceLock;

    type Gf = [i64; 16];

    const fn gf(n: i64) -> Gf {
        let mut g = [0i64; 16];
        g[0] = n;
        g
    }
    const GF0: Gf = gf(0);
    const GF1: Gf = gf(1);

    struct Curve {
        d: Gf,
        d2: Gf,
        i: Gf,
        x: Gf,
        y: Gf,
    }

    fn curve() -> &'static Curve {
        static C: OnceLock<Curve> = OnceLock::new();
        C.get_or_init(|| {
            // d = -121665 / 121666
            let d = mul(&sub(&GF0, &gf(121665)), &inv(&gf(121666)));
            let d2 = add(&d, &d);
            // sqrt(-1) = 2^((p-1)/4), (p-1)/4 = 2^253 - 5
            let mut e = [0xffu8; 32];
            e[0] = 0xfb;
            e[31] = 0x1f;
            let i = pow(&gf(2), &e);
            // The base point: y = 4/5, x the even root.
            let y = mul(&gf(4), &inv(&gf(5)));
            let mut yb = pack25519(&y);
            yb[31] |= 0x80; // unpackneg negates: ask for odd to get even
            let partial = Curve { d, d2, i, x: GF0, y };
            let p = unpackneg_with(&partial, &yb).expect("the base point decodes");
            Curve { x: p[0], ..partial }
        })
    }

    fn car(o: &mut Gf) {
        for i in 0..16 {
            o[i] += 1 << 16;
            let c = o[i] >> 16;
            if i < 15 {
                o[i + 1] += c - 1;
            } else {
                o[0] += 38 * (c - 1);
            }
            o[i] -= c << 16;
        }
    }

    fn sel(p: &mut Gf, q: &mut Gf, b: i64) {
        let c = !(b - 1);
        for i in 0..16 {
            let t = c & (p[i] ^ q[i]);
            p[i] ^= t;
            q[i] ^= t;
        }
    }

    fn pack25519(n: &Gf) -> [u8; 32] {
        let mut t = *n;
        car(&mut t);
        car(&mut t);
        car(&mut t);
        let mut m = GF0;
        for _ in 0..2 {
            m[0] = t[0] - 0xffed;
            for i in 1..15 {
                m[i] = t[i] - 0xffff - ((m[i - 1] >> 16) & 1);
                m[i - 1] &= 0xffff;
            }
            m[15] = t[15] - 0x7fff - ((m[14] >> 16) & 1);
            let b = (m[15] >> 16) & 1;
            m[14] &= 0xffff;
            sel(&mut t, &mut m, 1 - b);
        }
        let mut o = [0u8; 32];
        for i in 0..16 {
            o[2 * i] = (t[i] & 0xff) as u8;
            o[2 * i + 1] = ((t[i] >> 8) & 0xff) as u8;
        }
        o
    }

    fn neq(a: &Gf, b: &Gf) -> bool {
        pack25519(a) != pack25519(b)
    }

    fn par(a: &Gf) -> u8 {
        pack25519(a)[0] & 1
    }

    fn unpack25519(n: &[u8; 32]) -> Gf {
        let mut o = GF0;
        for i in 0..16 {
            o[i] = n[2 * i] as i64 + ((n[2 * i + 1] as i64) << 8);
        }
        o[15] &= 0x7fff;
        o
    }

    fn add(a: &Gf, b: &Gf) -> Gf {
        let mut o = GF0;
        for i in 0..16 {
            o[i] = a[i] + b[i];
        }
        o
    }

    fn sub(a: &Gf, b: &Gf) -> Gf {
        let mut o = GF0;
        for i in 0..16 {
            o[i] = a[i] - b[i];
        }
        o
    }

    fn mul(a: &Gf, b: &Gf) -> Gf {
        let mut t = [0i64; 31];
        for i in 0..16 {
            for j in 0..16 {
                t[i + j] += a[i] * b[j];
            }
        }
        for i in 0..15 {
            t[i] += 38 * t[i + 16];
        }
        let mut o = GF0;
        o.copy_from_slice(&t[..16]);
        car(&mut o);
        car(&mut o);
        o
    }

    fn sq(a: &Gf) -> Gf {
        mul(a, a)
    }

    /// `base^e`, `e` little-endian.
    fn pow(base: &Gf, e: &[u8; 32]) -> Gf {
        let mut c = GF1;
        for bit in (0..256).rev() {
            c = sq(&c);
            if (e[bit / 8] >> (bit % 8)) & 1 == 1 {
                c = mul(&c, base);
            }
        }
        c
    }

    fn inv(i: &Gf) -> Gf {
        let mut c = *i;
        for a in (0..=253).rev() {
            c = sq(&c);
            if a != 2 && a != 4 {
                c = mul(&c, i);
            }
        }
        c
    }

    fn pow2523(i: &Gf) -> Gf {
        let mut c = *i;
        for a in (0..=250).rev() {
            c = sq(&c);
            if a != 1 {
                c = mul(&c, i);
            }
        }
        c
    }

    type Point = [Gf; 4];

    fn padd(p: &mut Point, q: &Point, k: &Curve) {
        let a = mul(&sub(&p[1], &p[0]), &sub(&q[1], &q[0]));
        let b = mul(&add(&p[0], &p[1]), &add(&q[0], &q[1]));
        let c = mul(&mul(&p[3], &q[3]), &k.d2);
        let d = mul(&p[2], &q[2]);
        let d = add(&d, &d);
        let e = sub(&b, &a);
        let f = sub(&d, &c);
        let g = add(&d, &c);
        let h = add(&b, &a);
        p[0] = mul(&e, &f);
        p[1] = mul(&h, &g);
        p[2] = mul(&g, &f);
        p[3] = mul(&e, &h);
    }

    fn cswap(p: &mut Point, q: &mut Point, b: u8) {
        for i in 0..4 {
            sel(&mut p[i], &mut q[i], b as i64);
        }
    }

    fn pack(p: &Point) -> [u8; 32] {
        let zi = inv(&p[2]);
        let tx = mul(&p[0], &zi);
        let ty = mul(&p[1], &zi);
        let mut r = pack25519(&ty);
        r[31] ^= par(&tx) << 7;
        r
    }

    fn scalarmult(q: &mut Point, s: &[u8; 32], k: &Curve) -> Point {
        let mut p: Point = [GF0, GF1, GF1, GF0];
        for i in (0..256).rev() {
            let b = (s[i / 8] >> (i & 7)) & 1;
            cswap(&mut p, q, b);
            let pc = p;
            padd(q, &pc, k);
            let pc = p;
            padd(&mut p, &pc, k);
            cswap(&mut p, q, b);
        }
        p
    }

    fn scalarbase(s: &[u8; 32]) -> Point {
        let k = curve();
        let mut q: Point = [k.x, k.y, GF1, mul(&k.x, &k.y)];
        scalarmult(&mut q, s, k)
    }

    const L: [i64; 32] = [
        0xed, 0xd3, 0xf5, 0x5c, 0x1a, 0x63, 0x12, 0x58, 0xd6, 0x9c, 0xf7, 0xa2, 0xde, 0xf9, 0xde, 0x14, 0, 0, 0, 0, 0, 0, 0, 0,
        0, 0, 0, 0, 0, 0, 0, 0x10,
    ];

    fn mod_l(x: &mut [i64; 64]) -> [u8; 32] {
        for i in (32..64).rev() {
            let mut carry = 0;
            let mut j = i - 32;
            while j < i - 12 {
                x[j] += carry - 16 * x[i] * L[j - (i - 32)];
                carry = (x[j] + 128) >> 8;
                x[j] -= carry << 8;
                j += 1;
            }
            x[j] += carry;
            x[i] = 0;
        }
        let mut carry = 0;
        for j in 0..32 {
            x[j] += carry - (x[31] >> 4) * L[j];
            carry = x[j] >> 8;
            x[j] &= 255;
        }
        for j in 0..32 {
            x[j] -= carry * L[j];
        }
        let mut r = [0u8; 32];
        for i in 0..32 {
            x[i + 1] += x[i] >> 8;
            r[i] = (x[i] & 255) as u8;
        }
        r
    }

    fn reduce(h: &[u8; 64]) -> [u8; 32] {
        let mut x = [0i64; 64];
        for i in 0..64 {
            x[i] = h[i] as i64;
        }
        mod_l(&mut x)
    }

    fn unpackneg_with(k: &Curve, p: &[u8; 32]) -> Option<Point> {
        let mut r: Point = [GF0, GF0, GF1, GF0];
        r[1] = unpack25519(p);
        let num = sq(&r[1]);
        let den = mul(&num, &k.d);
        let num = sub(&num, &r[2]);
        let den = add(&r[2], &den);
        let den2 = sq(&den);
        let den4 = sq(&den2);
        let den6 = mul(&den4, &den2);
        let mut t = mul(&mul(&den6, &num), &den);
        t = pow2523(&t);
        t = mul(&mul(&mul(&t, &num), &den), &den);
        r[0] = mul(&t, &den);
        let chk = mul(&sq(&r[0]), &den);
        if neq(&chk, &num) {
            r[0] = mul(&r[0], &k.i);
        }
        let chk = mul(&sq(&r[0]), &den);
        if neq(&chk, &num) {
            return None;
        }
        if par(&r[0]) == (p[31] >> 7) {
            r[0] = sub(&GF0, &r[0]);
        }
        r[3] = mul(&r[0], &r[1]);
        Some(r)
    }

    fn clamp(seed: &[u8; 32]) -> [u8; 64] {
        let mut d = super::sha512::digest(seed);
        d[0] &= 248;
        d[31] &= 127;
        d[31] |= 64;
        d
    }

    fn first32(b: &[u8; 64]) -> [u8; 32] {
        b[..32].try_into().expect("32 of 64")
    }

    /// The public key of a 32-byte seed.
    pub fn public_key(seed: &[u8; 32]) -> [u8; 32] {
        pack(&scalarbase(&first32(&clamp(seed))))
    }

    /// The signature of `msg` (deterministic).
    pub fn sign(msg: &[u8], seed: &[u8; 32], public: &[u8; 32]) -> [u8; 64] {
        let d = clamp(seed);
        let mut buf = Vec::with_capacity(64 + msg.len());
        buf.extend_from_slice(&d[32..]);
        buf.extend_from_slice(msg);
        let r = reduce(&super::sha512::digest(&buf));
        let big_r = pack(&scalarbase(&r));
        buf.clear();
        buf.extend_from_slice(&big_r);
        buf.extend_from_slice(public);
        buf.extend_from_slice(msg);
        let h = reduce(&super::sha512::digest(&buf));
        let mut x = [0i64; 64];
        for i in 0..32 {
            x[i] = r[i] as i64;
        }
        for i in 0..32 {
            for j in 0..32 {
                x[i + j] += h[i] as i64 * d[j] as i64;
            }
        }
        let s = mod_l(&mut x);
        let mut sig = [0u8; 64];
        sig[..32].copy_from_slice(&big_r);
        sig[32..].copy_from_slice(&s);
        sig
    }

    /// Whether `sig` is `public`'s signature of `msg`.
    pub fn verify(msg: &[u8], sig: &[u8; 64], public: &[u8; 32]) -> bool {
        let k = curve();
        // S must be below L (no malleable signatures): its top 4 bits clear
        // is the cheap part of that check; the rest is caught by the equation.
        if sig[63] & 0xe0 != 0 {
            return false;
        }
        let Some(mut q) = unpackneg_with(k, public) else { return false };
        let mut buf = Vec::with_capacity(64 + msg.len());
        buf.extend_from_slice(&sig[..32]);
        buf.extend_from_slice(public);
        buf.extend_from_slice(msg);
        let h = reduce(&super::sha512::digest(&buf));
        let mut p = scalarmult(&mut q, &h, k);
        let s: [u8; 32] = sig[32..].try_into().expect("32 of 64");
        let q = scalarbase(&s);
        padd(&mut p, &q, k);
        pack(&p) == sig[..32]
    }

    #[cfg(test)]
    pub(super) fn check_constants() {
        let k = curve();
        // d * 121666 = -121665, i^2 = -1, 5y = 4, the base point is on the curve.
        assert!(!neq(&mul(&k.d, &gf(121666)), &sub(&GF0, &gf(121665))));
        assert!(!neq(&sq(&k.i), &sub(&GF0, &GF1)));
        assert!(!neq(&mul(&k.y, &gf(5)), &gf(4)));
        let (x2, y2) = (sq(&k.x), sq(&k.y));
        let lhs = sub(&y2, &x2);
        let rhs = add(&GF1, &mul(&mul(&k.d, &x2), &y2));
        assert!(!neq(&lhs, &rhs));
        assert_eq!(par(&k.x), 0);
    }
}

/// SHA-512 (FIPS 180-4), for Ed25519.
mod sha512 {
    const K: [u64; 80] = [
        0x428a2f98d728ae22, 0x7137449123ef65cd, 0xb5c0fbcfec4d3b2f, 0xe9b5dba58189dbbc, 0x3956c25bf348b538, 0x59f111f1b605d019,
        0x923f82a4af194f9b, 0xab1c5ed5da6d8118, 0xd807aa98a3030242, 0x12835b0145706fbe, 0x243185be4ee4b28c, 0x550c7dc3d5ffb4e2,
        0x72be5d74f27b896f, 0x80deb1fe3b1696b1, 0x9bdc06a725c71235, 0xc19bf174cf692694, 0xe49b69c19ef14ad2, 0xefbe4786384f25e3,
        0x0fc19dc68b8cd5b5, 0x240ca1cc77ac9c65, 0x2de92c6f592b0275, 0x4a7484aa6ea6e483, 0x5cb0a9dcbd41fbd4, 0x76f988da831153b5,
        0x983e5152ee66dfab, 0xa831c66d2db43210, 0xb00327c898fb213f, 0xbf597fc7beef0ee4, 0xc6e00bf33da88fc2, 0xd5a79147930aa725,
        0x06ca6351e003826f, 0x142929670a0e6e70, 0x27b70a8546d22ffc, 0x2e1b21385c26c926, 0x4d2c6dfc5ac42aed, 0x53380d139d95b3df,
        0x650a73548baf63de, 0x766a0abb3c77b2a8, 0x81c2c92e47edaee6, 0x92722c851482353b, 0xa2bfe8a14cf10364, 0xa81a664bbc423001,
        0xc24b8b70d0f89791, 0xc76c51a30654be30, 0xd192e819d6ef5218, 0xd69906245565a910, 0xf40e35855771202a, 0x106aa07032bbd1b8,
        0x19a4c116b8d2d0c8, 0x1e376c085141ab53, 0x2748774cdf8eeb99, 0x34b0bcb5e19b48a8, 0x391c0cb3c5c95a63, 0x4ed8aa4ae3418acb,
        0x5b9cca4f7763e373, 0x682e6ff3d6b2b8a3, 0x748f82ee5defb2fc, 0x78a5636f43172f60, 0x84c87814a1f0ab72, 0x8cc702081a6439ec,
        0x90befffa23631e28, 0xa4506cebde82bde9, 0xbef9a3f7b2c67915, 0xc67178f2e372532b, 0xca273eceea26619c, 0xd186b8c721c0c207,
        0xeada7dd6cde0eb1e, 0xf57d4f7fee6ed178, 0x06f067aa72176fba, 0x0a637dc5a2c898a6, 0x113f9804bef90dae, 0x1b710b35131c471b,
        0x28db77f523047d84, 0x32caab7b40c72493, 0x3c9ebe0a15c9bebc, 0x431d67c49c100d4c, 0x4cc5d4becb3e42b6, 0x597f299cfc657e2a,
        0x5fcb6fab3ad6faec, 0x6c44198c4a475817,
    ];
    const H0: [u64; 8] = [
        0x6a09e667f3bcc908, 0xbb67ae8584caa73b, 0x3c6ef372fe94f82b, 0xa54ff53a5f1d36f1, 0x510e527fade682d1, 0x9b05688c2b3e6c1f,
        0x1f83d9abfb41bd6b, 0x5be0cd19137e2179,
    ];

    fn block(h: &mut [u64; 8], b: &[u8]) {
        let mut w = [0u64; 80];
        for t in 0..16 {
            w[t] = u64::from_be_bytes(b[8 * t..8 * t + 8].try_into().expect("8 bytes"));
        }
        for t in 16..80 {
            let s0 = w[t - 15].rotate_right(1) ^ w[t - 15].rotate_right(8) ^ (w[t - 15] >> 7);
            let s1 = w[t - 2].rotate_right(19) ^ w[t - 2].rotate_right(61) ^ (w[t - 2] >> 6);
            w[t] = w[t - 16].wrapping_add(s0).wrapping_add(w[t - 7]).wrapping_add(s1);
        }
        let [mut a, mut b_, mut c, mut d, mut e, mut f, mut g, mut hh] = *h;
        for t in 0..80 {
            let s1 = e.rotate_right(14) ^ e.rotate_right(18) ^ e.rotate_right(41);
            let ch = (e & f) ^ (!e & g);
            let t1 = hh.wrapping_add(s1).wrapping_add(ch).wrapping_add(K[t]).wrapping_add(w[t]);
            let s0 = a.rotate_right(28) ^ a.rotate_right(34) ^ a.rotate_right(39);
            let maj = (a & b_) ^ (a & c) ^ (b_ & c);
            let t2 = s0.wrapping_add(maj);
            hh = g;
            g = f;
            f = e;
            e = d.wrapping_add(t1);
            d = c;
            c = b_;
            b_ = a;
            a = t1.wrapping_add(t2);
        }
        for (x, y) in h.iter_mut().zip([a, b_, c, d, e, f, g, hh]) {
            *x = x.wrapping_add(y);
        }
    }

    pub fn digest(msg: &[u8]) -> [u8; 64] {
        let mut h = H0;
        let mut chunks = msg.chunks_exact(128);
        for c in &mut chunks {
            block(&mut h, c);
        }
        let rest = chunks.remainder();
        let mut tail = Vec::with_capacity(256);
        tail.extend_from_slice(rest);
        tail.push(0x80);
        while tail.len() % 128 != 112 {
            tail.push(0);
        }
        tail.extend_from_slice(&((msg.len() as u128) * 8).to_be_bytes());
        for c in tail.chunks_exact(128) {
            block(&mut h, c);
        }
        let mut out = [0u8; 64];
        for (i, x) in h.iter().enumerate() {
            out[8 * i..8 * i + 8].copy_from_slice(&x.to_be_bytes());
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unhex_vec(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
    }

    #[test]
    fn sha512_matches_fips_vectors() {
        assert_eq!(
            hex(&sha512::digest(b"abc")),
            "ddaf35a193617abacc417349ae20413112e6fa4e89a97ea20a9eeee64b55d39a2192992a274fc1a836ba3c23a3feebbd454d4423643ce80e2a9ac94fa54ca49f"
        );
        assert_eq!(
            hex(&sha512::digest(b"")),
            "cf83e1357eefb8bdf1542850d66d8007d620e4050b5715dc83f4a921d36ce9ce47d0d13c5d85f2b0ff8318d2877eec2f63b931bd47417a81a538327af927da3e"
        );
    }

    #[test]
    fn curve_constants_hold() {
        ed25519::check_constants();
    }

    #[test]
    fn ed25519_matches_rfc8032_test_1() {
        let seed: [u8; 32] = unhex_vec("9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60").try_into().unwrap();
        let public = ed25519::public_key(&seed);
        assert_eq!(hex(&public), "d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a");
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
        assert_eq!(v.observation, obs("r1"));
        assert_eq!(encode_signed(&v.observation, &v.signature), good, "relayed payloads are identical");

        // r2 cannot sign for r1, neither through the API nor by forging.
        assert!(matches!(r2.sign(&obs("r1")), Err(KeyError::WrongRobot { .. })));
        let forged = r2.forge(&obs("r1"));
        assert!(matches!(fleet.verify(&forged), Err(SignatureError::BadSignature { .. })));
        // Any change of a signed observation breaks its signature.
        let mut tampered = good.clone();
        tampered[5] ^= 1;
        assert!(fleet.verify(&tampered).is_err());
        // Unsigned, truncated and unknown robots.
        assert_eq!(fleet.verify(&obs("r1").encode()), Err(SignatureError::Unsigned(1)));
        assert!(matches!(fleet.verify(&good[..40]), Err(SignatureError::Truncated(_) | SignatureError::Payload(_))));
        let r3 = SigningKey::from_seed("r3", [3; 32]);
        assert_eq!(fleet.verify(&r3.sign(&obs("r3")).unwrap()), Err(SignatureError::UnknownRobot("r3".into())));
    }

    #[test]
    fn key_files_round_trip_and_bad_ones_name_the_line() {
        let k = SigningKey::from_seed("r1", [7; 32]);
        let back = SigningKey::parse(&k.to_text(), "r1.key").unwrap();
        assert_eq!(back.public_key(), k.public_key());
        assert!(!format!("{k:?}").contains(&hex(&[7; 32])), "Debug must not print the seed");
        let e = SigningKey::parse("knowmesh-signing-key r1 zz", "r1.key").unwrap_err();
        assert!(e.to_string().contains("r1.key: line 1"), "{e}");
        let e = FleetKeys::parse("r1 00\n", "fleet-keys").unwrap_err();
        assert!(e.to_string().contains("fleet-keys: line 1") && e.to_string().contains("r1"), "{e}");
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
}
