//! What a receiver does with a peer's sample or reply (protocol.md, "What a
//! receiver does with bad input"), written once for every receiver: an
//! agent's brain, the monitor, `knowmesh query`.
//!
//! A [`Receiver`] decodes a payload of either wire version ([`crate::wire`]),
//! treats its signature as its [`Trust`] says, checks the observation
//! against the key, the receiver's map and clock, and counts what it refuses
//! by reason ([`RejectCounts`]), logging at a rate limit ([`RejectLog`]).
//!
//! ```
//! use protocol::receive::{Receiver, Trust};
//! use protocol::codec::Encode;
//! use ontology::Observation;
//! let obs = Observation { robot: "r2".into(), seq: 1, origin: "a".into(), dest: "b".into(),
//!     started_at: 0, finished_at: 1_000_000_000, travel_time_s: 1.0, held_s: 0.0 };
//! let mut rx = Receiver::new(Trust::Plain);
//! assert_eq!(rx.check("edge/a/b", &obs.encode(), None, None).unwrap().observation, obs.view());
//! let refused = rx.check("edge/a/c", &obs.encode(), None, None).unwrap_err();
//! rx.reject("push", &refused);
//! assert_eq!(rx.counts().get("key_mismatch"), 1);
//! ```

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ontology::{EdgeIdx, Map, MissionTime, ObservationError, ObservationRef};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::keys::parse_edge_key;
use crate::signing::FleetKeys;
use crate::wire::{self, Payload, SIGNATURE_LEN};

/// How far in the future of our own clock an observation may end (ns):
/// hosts kept by chrony or NTP agree within milliseconds; a minute is generous.
pub const MAX_FUTURE_NS: u64 = 60 * 1_000_000_000;

/// Why a peer's sample was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Reject {
    #[error("{0}")]
    Payload(#[from] ObservationError),
    #[error("key {key:?} is not edge/<origin>/<dest>")]
    BadKey { key: String },
    #[error("key edge/{key_origin}/{key_dest} disagrees with payload edge {origin}->{dest}")]
    KeyMismatch {
        key_origin: String,
        key_dest: String,
        origin: String,
        dest: String,
    },
    #[error("edge {origin}->{dest} is not in this map")]
    UnknownEdge { origin: String, dest: String },
    #[error(
        "{robot}'s observation ends at {finished_at} ns, {ahead_s:.1} s in the future of this \
         receiver's clock: one of the two clocks is off (keep them with chrony or NTP), or the \
         two agents count time differently (simulated agents need one --epoch)"
    )]
    Future {
        robot: String,
        finished_at: u64,
        ahead_s: f64,
    },
    #[error("observation claims to be by this agent ({robot}) but came from the network")]
    Impersonation { robot: String },
    /// Unsigned where signatures are required, or not signed by the robot
    /// it names (secure deployment, see [`crate::signing`]).
    #[error("signature: {0}")]
    Signature(String),
    /// A closure that does not decode or breaks its rules.
    #[error("closure: {0}")]
    Closure(#[from] crate::closure::ClosureError),
}

impl Reject {
    /// A short stable label, for counters and logs.
    pub fn label(&self) -> &'static str {
        match self {
            Reject::Payload(ObservationError::UnknownVersion { .. }) => "version",
            Reject::Payload(
                ObservationError::Empty
                | ObservationError::TooLarge { .. }
                | ObservationError::Decode(_)
                | ObservationError::Trailing { .. },
            ) => "decode",
            Reject::Payload(_) => "invalid",
            Reject::BadKey { .. } => "key",
            Reject::KeyMismatch { .. } => "key_mismatch",
            Reject::UnknownEdge { .. } => "unknown_edge",
            Reject::Future { .. } => "future",
            Reject::Impersonation { .. } => "impersonation",
            Reject::Signature(_) => "signature",
            Reject::Closure(_) => "closure",
        }
    }
}

/// How a receiver treats signatures.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Trust {
    /// A plain fleet: plain payloads (versions 1 and 3); a signed one is
    /// refused (its version is not this fleet's).
    Plain,
    /// A secure fleet: signed payloads (versions 2 and 4) only, each
    /// verified against the fleet's public keys.
    Fleet(FleetKeys),
    /// A tool joined to a fleet without its keys: both versions are decoded
    /// and checked, signatures are not verified, and each signed observation
    /// says so ([`Received::verified`] is false).
    Unverified,
}

impl Trust {
    /// A short name for logs and the monitor: `plain`, `fleet-keys`, `unverified`.
    pub fn name(&self) -> &'static str {
        match self {
            Trust::Plain => "plain",
            Trust::Fleet(_) => "fleet-keys",
            Trust::Unverified => "unverified",
        }
    }
}

/// A peer's observation that passed every check, borrowing its ids from the payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<'a> {
    pub observation: ObservationRef<'a>,
    /// Its edge in the receiver's map (when checked against one).
    pub edge: Option<EdgeIdx>,
    /// The signature it came with (version 2 or 4), to relay it.
    pub signature: Option<[u8; SIGNATURE_LEN]>,
    /// Whether that signature was verified against the fleet's keys
    /// (false for a plain observation, and for a signed one under
    /// [`Trust::Unverified`]).
    pub verified: bool,
}

/// What a receiver refused, by [`Reject::label`] (serialized as a map of
/// reason to count, as the agent's status carries it).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct RejectCounts {
    by_reason: BTreeMap<String, u64>,
}

impl RejectCounts {
    pub fn add(&mut self, reject: &Reject) {
        let label = reject.label();
        match self.by_reason.get_mut(label) {
            Some(n) => *n += 1,
            None => {
                self.by_reason.insert(label.to_string(), 1);
            }
        }
    }
    /// Refused for this reason (a [`Reject::label`]).
    pub fn get(&self, label: &str) -> u64 {
        self.by_reason.get(label).copied().unwrap_or(0)
    }
    pub fn total(&self) -> u64 {
        self.by_reason.values().sum()
    }
    /// Every reason with its count, in label order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, u64)> + '_ {
        self.by_reason.iter().map(|(k, v)| (k.as_str(), *v))
    }
}

/// Decodes, checks and counts peers' observations.
#[derive(Debug)]
pub struct Receiver {
    trust: Trust,
    counts: RejectCounts,
    log: RejectLog,
}

impl Default for Receiver {
    /// A plain fleet's receiver.
    fn default() -> Self {
        Receiver::new(Trust::Plain)
    }
}

impl Receiver {
    pub fn new(trust: Trust) -> Receiver {
        Receiver {
            trust,
            counts: RejectCounts::default(),
            log: RejectLog::default(),
        }
    }

    pub fn trust(&self) -> &Trust {
        &self.trust
    }

    /// Decodes and checks one sample or reply of `edge/<o>/<d>`: the
    /// payload's version and signature as [`Trust`] says, its fields, that
    /// its edge is the key's, and when given, that the edge is in `map` and
    /// that it does not end far in the future of `now`. Counts nothing (see
    /// [`Self::reject`]).
    pub fn check<'a>(
        &self,
        key: &str,
        payload: &'a [u8],
        map: Option<&Map>,
        now: Option<MissionTime>,
    ) -> Result<Received<'a>, Reject> {
        let (ko, kd) = parse_edge_key(key).ok_or_else(|| Reject::BadKey {
            key: key.chars().take(128).collect(),
        })?;
        let (observation, signature, verified) = self.open(payload)?;
        if observation.origin != ko || observation.dest != kd {
            return Err(Reject::KeyMismatch {
                key_origin: ko.to_string(),
                key_dest: kd.to_string(),
                origin: observation.origin.to_string(),
                dest: observation.dest.to_string(),
            });
        }
        let edge = match map {
            Some(map) => Some(
                map.edge_idx(observation.origin, observation.dest)
                    .ok_or_else(|| Reject::UnknownEdge {
                        origin: observation.origin.to_string(),
                        dest: observation.dest.to_string(),
                    })?,
            ),
            None => None,
        };
        if let Some(now) = now {
            if observation.finished_at > now.saturating_add(MAX_FUTURE_NS) {
                return Err(Reject::Future {
                    robot: observation.robot.to_string(),
                    finished_at: observation.finished_at,
                    ahead_s: (observation.finished_at - now) as f64 / 1e9,
                });
            }
        }
        Ok(Received {
            observation,
            edge,
            signature,
            verified,
        })
    }

    /// [`Self::check`] for an agent whose robot is `me`: an observation of
    /// our own robot that we hold (echoed in a peer's fetch reply) is
    /// `Ok(None)`, skipped silently; one we do not hold is impersonation,
    /// since nobody else may speak for our robot.
    pub fn check_peer<'a>(
        &self,
        key: &str,
        payload: &'a [u8],
        map: &Map,
        now: MissionTime,
        me: &str,
        own_held: impl Fn(u64) -> bool,
    ) -> Result<Option<Received<'a>>, Reject> {
        let received = self.check(key, payload, Some(map), Some(now))?;
        let obs = received.observation;
        if obs.robot == me {
            if own_held(obs.seq) {
                return Ok(None);
            }
            return Err(Reject::Impersonation {
                robot: obs.robot.to_string(),
            });
        }
        Ok(Some(received))
    }

    /// Decodes and checks one sample or reply of `closure/<o>/<d>`: its
    /// version and signature as [`Trust`] says (an operator's record signed
    /// by an operator, a robot's by that robot), its fields, that its edge
    /// is the key's, and when given, that the edge is in `map` and that it
    /// does not begin far in the future of `now`. Counts nothing.
    pub fn check_closure(
        &self,
        key: &str,
        payload: &[u8],
        map: Option<&Map>,
        now: Option<MissionTime>,
    ) -> Result<crate::closure::Decoded, Reject> {
        let (ko, kd) = crate::keys::parse_closure_key(key).ok_or_else(|| Reject::BadKey {
            key: key.chars().take(128).collect(),
        })?;
        let decoded = crate::closure::decode(payload)?;
        let c = &decoded.closure;
        match &self.trust {
            Trust::Plain if decoded.signature.is_some() => {
                return Err(Reject::Closure(
                    crate::closure::ClosureError::UnknownVersion(crate::closure::SIGNED_VERSION),
                ))
            }
            Trust::Fleet(keys) => keys
                .verify_closure(c, decoded.signature.as_ref())
                .map_err(Reject::Signature)?,
            Trust::Plain | Trust::Unverified => {}
        }
        if c.origin != ko || c.dest != kd {
            return Err(Reject::KeyMismatch {
                key_origin: ko.to_string(),
                key_dest: kd.to_string(),
                origin: c.origin.clone(),
                dest: c.dest.clone(),
            });
        }
        if let Some(map) = map {
            if map.edge_idx(&c.origin, &c.dest).is_none() {
                return Err(Reject::UnknownEdge {
                    origin: c.origin.clone(),
                    dest: c.dest.clone(),
                });
            }
        }
        if let Some(now) = now {
            if c.since > now.saturating_add(MAX_FUTURE_NS) {
                return Err(Reject::Future {
                    robot: c.by.clone(),
                    finished_at: c.since,
                    ahead_s: (c.since - now) as f64 / 1e9,
                });
            }
        }
        Ok(decoded)
    }

    /// The observation of a payload, its signature, and whether that was verified.
    fn open<'a>(
        &self,
        payload: &'a [u8],
    ) -> Result<(ObservationRef<'a>, Option<[u8; SIGNATURE_LEN]>, bool), Reject> {
        let decoded = wire::decode(payload)?;
        match (&self.trust, decoded) {
            (Trust::Plain, Payload::Plain(o)) => Ok((o, None, false)),
            (Trust::Plain, signed @ Payload::Signed { .. }) => {
                Err(Reject::Payload(ObservationError::UnknownVersion {
                    found: signed.version(),
                    speaks: wire::PLAIN_VERSION,
                }))
            }
            (Trust::Fleet(_), plain @ Payload::Plain(_)) => Err(Reject::Signature(format!(
                "unsigned observation (version {}) where the fleet requires signatures",
                plain.version()
            ))),
            (
                Trust::Fleet(keys),
                Payload::Signed {
                    observation,
                    signature,
                },
            ) => {
                keys.verify_signature(observation, &signature)
                    .map_err(|e| e.to_reject())?;
                Ok((observation, Some(signature), true))
            }
            (Trust::Unverified, Payload::Plain(o)) => Ok((o, None, false)),
            (
                Trust::Unverified,
                Payload::Signed {
                    observation,
                    signature,
                },
            ) => Ok((observation, Some(signature), false)),
        }
    }

    /// Counts a refused input from `source` ("push", "fetch", ...) and logs
    /// it, at most once a second with a count of the rest.
    pub fn reject(&mut self, source: &str, reject: &Reject) {
        self.counts.add(reject);
        self.log.record(source, reject);
    }

    /// What this receiver refused so far, by reason.
    pub fn counts(&self) -> &RejectCounts {
        &self.counts
    }

    /// Inputs refused so far.
    pub fn rejected(&self) -> u64 {
        self.counts.total()
    }
}

/// Logs rejects at most once per interval, with a count of those suppressed.
#[derive(Debug)]
pub struct RejectLog {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl Default for RejectLog {
    fn default() -> Self {
        RejectLog::new(Duration::from_secs(1))
    }
}

impl RejectLog {
    pub fn new(interval: Duration) -> Self {
        RejectLog {
            interval,
            last: None,
            suppressed: 0,
        }
    }

    /// Records one reject from `source` and maybe logs it: at most one
    /// line per interval, which says how many it stood for. Returns the
    /// rejects suppressed since the last line when it logged, `None` when
    /// this one was suppressed.
    pub fn record(&mut self, source: &str, reject: &Reject) -> Option<u64> {
        self.record_at(Instant::now(), source, reject)
    }

    fn record_at(&mut self, now: Instant, source: &str, reject: &Reject) -> Option<u64> {
        match self.last {
            Some(t) if now.duration_since(t) < self.interval => {
                self.suppressed += 1;
                None
            }
            _ => {
                if self.suppressed > 0 {
                    tracing::warn!(
                        source,
                        reason = reject.label(),
                        suppressed = self.suppressed,
                        "rejected peer input: {reject} (and {} more since the last report)",
                        self.suppressed
                    );
                } else {
                    tracing::warn!(
                        source,
                        reason = reject.label(),
                        "rejected peer input: {reject}"
                    );
                }
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::Encode as _;
    use crate::signing::SigningKey;
    use ontology::Observation;

    fn obs(robot: &str) -> Observation {
        let map = ontology::map::load("map1").unwrap();
        let (o, d) = map.edge_ids(0);
        Observation {
            robot: robot.into(),
            seq: 1,
            origin: o.into(),
            dest: d.into(),
            started_at: 0,
            finished_at: 1_000_000_000,
            travel_time_s: 1.0,
            held_s: 0.0,
        }
    }

    fn fleet(keys: &[&SigningKey]) -> FleetKeys {
        let mut f = FleetKeys::new();
        for k in keys {
            f.insert(k.robot(), k.public_key());
        }
        f
    }

    #[test]
    fn each_trust_takes_what_it_should_and_says_whether_it_verified() {
        let map = ontology::map::load("map1").unwrap();
        let k2 = SigningKey::from_seed("r2", [2; 32]);
        let o = obs("r2");
        let (plain, signed) = (o.encode(), k2.sign(&o).unwrap());
        let key = o.key();
        let check = |t: Trust, p: &[u8]| -> Result<(bool, bool), &'static str> {
            Receiver::new(t)
                .check(&key, p, Some(&map), Some(0))
                .map(|r| (r.signature.is_some(), r.verified))
                .map_err(|e| e.label())
        };
        assert_eq!(check(Trust::Plain, &plain), Ok((false, false)));
        assert_eq!(check(Trust::Plain, &signed), Err("version"));
        assert_eq!(
            check(Trust::Fleet(fleet(&[&k2])), &signed),
            Ok((true, true))
        );
        assert_eq!(check(Trust::Fleet(fleet(&[&k2])), &plain), Err("signature"));
        assert_eq!(check(Trust::Fleet(fleet(&[])), &signed), Err("signature"));
        assert_eq!(check(Trust::Unverified, &plain), Ok((false, false)));
        assert_eq!(check(Trust::Unverified, &signed), Ok((true, false)));
        // A forgery decodes for a tool without keys (marked unverified), never for the fleet.
        let forged = k2.forge(&obs("r3"));
        let forged_key = obs("r3").key();
        assert!(Receiver::new(Trust::Fleet(fleet(&[&k2])))
            .check(&forged_key, &forged, None, None)
            .is_err());
        assert!(
            !Receiver::new(Trust::Unverified)
                .check(&forged_key, &forged, None, None)
                .unwrap()
                .verified
        );
    }

    #[test]
    fn key_map_clock_and_own_robot_are_checked_and_counted_by_reason() {
        let map = ontology::map::load("map1").unwrap();
        let mut rx = Receiver::new(Trust::Plain);
        let o = obs("r2");
        let p = o.encode();
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            ("edge/x", p.clone(), "key"),
            ("edge/a/b", p.clone(), "key_mismatch"),
            ("edge/a/b", vec![], "decode"),
        ];
        for (k, payload, want) in &cases {
            let e = rx.check(k, payload, Some(&map), Some(0)).unwrap_err();
            assert_eq!(e.label(), *want);
            rx.reject("push", &e);
        }
        let mut far = o.clone();
        (far.origin, far.dest) = ("nowhere".into(), "else".into());
        let e = rx
            .check(&far.key(), &far.encode(), Some(&map), None)
            .unwrap_err();
        assert_eq!(e.label(), "unknown_edge");
        assert!(rx.check(&far.key(), &far.encode(), None, None).is_ok());
        assert!(rx.check(&o.key(), &p, Some(&map), Some(0)).is_ok());
        let mut future = o.clone();
        future.finished_at = 2 * MAX_FUTURE_NS;
        future.travel_time_s = future.finished_at as f64 / 1e9;
        let e = rx
            .check(&future.key(), &future.encode(), Some(&map), Some(0))
            .unwrap_err();
        assert_eq!(e.label(), "future");
        rx.reject("fetch", &e);
        // Our own robot: an echo we hold is skipped, anything else is impersonation.
        let mine = obs("me").encode();
        assert_eq!(
            rx.check_peer(&o.key(), &mine, &map, 0, "me", |_| true),
            Ok(None)
        );
        let e = rx
            .check_peer(&o.key(), &mine, &map, 0, "me", |_| false)
            .unwrap_err();
        assert_eq!(e.label(), "impersonation");
        rx.reject("push", &e);
        assert_eq!(rx.rejected(), 5);
        let counted: Vec<(&str, u64)> = rx.counts().iter().collect();
        assert_eq!(
            counted,
            vec![
                ("decode", 1),
                ("future", 1),
                ("impersonation", 1),
                ("key", 1),
                ("key_mismatch", 1)
            ]
        );
    }

    #[test]
    fn one_log_line_a_second_says_how_many_it_stands_for() {
        let mut log = RejectLog::new(Duration::from_secs(1));
        let r = Reject::BadKey { key: "x".into() };
        let t0 = Instant::now();
        assert_eq!(
            log.record_at(t0, "push", &r),
            Some(0),
            "the first is logged"
        );
        assert_eq!(
            log.record_at(t0 + Duration::from_millis(10), "push", &r),
            None
        );
        assert_eq!(
            log.record_at(t0 + Duration::from_millis(999), "push", &r),
            None
        );
        assert_eq!(
            log.record_at(t0 + Duration::from_secs(1), "push", &r),
            Some(2),
            "a second later: logged, with the two it stood for"
        );
        assert_eq!(
            log.record_at(t0 + Duration::from_millis(1500), "push", &r),
            None
        );
        assert_eq!(
            log.record_at(t0 + Duration::from_secs(3), "push", &r),
            Some(1)
        );
        // On the real clock: a fresh log logs the first, not the next.
        let mut log = RejectLog::new(Duration::from_secs(3600));
        assert_eq!(
            (log.record("push", &r), log.record("push", &r)),
            (Some(0), None)
        );
    }

    #[test]
    fn counts_add_up_by_reason_and_trusts_have_names() {
        let mut c = RejectCounts::default();
        let r = Reject::BadKey { key: "x".into() };
        for _ in 0..3 {
            c.add(&r);
        }
        assert_eq!((c.get("key"), c.get("decode"), c.total()), (3, 0, 3));
        assert_eq!(
            [
                Trust::Plain.name(),
                Trust::Fleet(FleetKeys::new()).name(),
                Trust::Unverified.name()
            ],
            ["plain", "fleet-keys", "unverified"]
        );
    }

    /// An observation may end up to a minute ahead of the receiver's
    /// clock, not a nanosecond more; the reject says by how much.
    #[test]
    fn the_future_begins_a_minute_ahead() {
        let map = ontology::map::load("map1").unwrap();
        let rx = Receiver::new(Trust::Plain);
        let now = 1_000 * 1_000_000_000u64;
        let ending = |at: u64| {
            let mut o = obs("r2");
            o.finished_at = at;
            o.started_at = at - 1_000_000_000;
            rx.check(&o.key(), &o.encode(), Some(&map), Some(now))
                .map(|_| ())
        };
        assert_eq!(MAX_FUTURE_NS, 60_000_000_000);
        assert!(ending(now + MAX_FUTURE_NS).is_ok());
        match ending(now + MAX_FUTURE_NS + 1) {
            Err(Reject::Future {
                robot,
                finished_at,
                ahead_s,
            }) => {
                assert_eq!(
                    (robot.as_str(), finished_at),
                    ("r2", now + MAX_FUTURE_NS + 1)
                );
                assert!((ahead_s - 60.000000001).abs() < 1e-9, "{ahead_s}");
            }
            other => panic!("{other:?}"),
        }
    }

    /// A closure's checks: a signed one is not plain, its edge is its
    /// key's (both ends), it is on the map, and it begins at most a minute
    /// ahead; the reject names the issuer and by how much.
    #[test]
    fn a_closures_key_edge_and_time_are_checked() {
        use crate::closure::{Action, Closure, Issuer};
        let map = ontology::map::load("map1").unwrap();
        let (o, d) = map.edge_ids(0);
        let now = 1_000 * 1_000_000_000u64;
        let c = Closure {
            origin: o.into(),
            dest: d.into(),
            by: "ops".into(),
            seq: 1,
            issuer: Issuer::Operator,
            action: Action::Close,
            since: now,
            until: now + 600 * 1_000_000_000,
            why: "pallet".into(),
        };
        let plain = Receiver::new(Trust::Plain);
        let check = |rx: &Receiver, key: &str, c: &Closure| {
            rx.check_closure(key, &c.encode(), Some(&map), Some(now))
        };
        assert!(check(&plain, &c.key(), &c).is_ok());
        let signed = SigningKey::from_seed("ops", [7; 32])
            .sign_closure(&c)
            .unwrap();
        assert_eq!(
            plain
                .check_closure(&c.key(), &signed, Some(&map), Some(now))
                .unwrap_err()
                .label(),
            "closure",
            "a signed closure is not a plain one"
        );
        assert!(Receiver::new(Trust::Unverified)
            .check_closure(&c.key(), &signed, Some(&map), Some(now))
            .unwrap()
            .signature
            .is_some());
        // The key names another edge: by its origin, by its end.
        let (o2, d2) = map.edge_ids(1);
        for key in [format!("closure/{o2}/{d}"), format!("closure/{o}/{d2}")] {
            if key == c.key() {
                continue;
            }
            assert_eq!(
                check(&plain, &key, &c).unwrap_err().label(),
                "key_mismatch",
                "{key}"
            );
        }
        let mut far = c.clone();
        (far.origin, far.dest) = ("nowhere".into(), "else".into());
        assert_eq!(
            check(&plain, &far.key(), &far).unwrap_err().label(),
            "unknown_edge"
        );
        let mut ahead = c.clone();
        ahead.since = now + MAX_FUTURE_NS;
        ahead.until = ahead.since + 1;
        assert!(
            check(&plain, &ahead.key(), &ahead).is_ok(),
            "a minute ahead is fine"
        );
        ahead.since += 2_000_000_000;
        ahead.until = ahead.since + 1;
        match check(&plain, &ahead.key(), &ahead) {
            Err(Reject::Future {
                robot,
                finished_at,
                ahead_s,
            }) => {
                assert_eq!(
                    (robot.as_str(), finished_at),
                    ("ops", now + MAX_FUTURE_NS + 2_000_000_000)
                );
                assert!((ahead_s - 62.0).abs() < 1e-9, "{ahead_s}");
            }
            other => panic!("{other:?}"),
        }
    }
}
