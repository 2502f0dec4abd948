//! Closed edges: facts on the mesh beside the observations.
//!
//! Travel times say how slow an edge is; a [`Closure`] says it is shut
//! (a pallet in an aisle, a door closed for the night, a floor being
//! mopped), by whom, why, and from when until when: every closure expires.
//! An opening is a record of its own ([`Action::Open`]): at its time it ends
//! the closures of its edge that began before it; an operator's opening
//! ends any, a robot's only those a robot learned (an operator's word
//! outranks a robot's pass).
//!
//! A record is identified by `(by, seq)`, as an observation is by
//! `(robot, seq)`: the same one arriving by push, by a catch-up and after a
//! restart counts once. It is published on `closure/<origin>/<dest>`
//! ([`crate::keys::closure_key`]) and served on `closure/**`.
//!
//! Wire: version 1 is `0x01 ‖ bincode(closure)`; version 2 (a secure fleet)
//! appends an Ed25519 signature over [`DOMAIN`] ‖ the version-1 bytes, by
//! the key of `by` (a robot's, or an operator's for an operator's record).
//!
//! ```
//! use protocol::closure::{Action, Book, Closure, Issuer};
//! let s = 1_000_000_000u64;
//! let shut = Closure { origin: "a".into(), dest: "b".into(), by: "ops".into(), seq: 1,
//!     issuer: Issuer::Operator, action: Action::Close, since: 10 * s, until: 600 * s,
//!     why: "pallet".into() };
//! let mut book = Book::default();
//! assert!(book.insert(shut.clone()));
//! assert!(book.closed("a", "b", 20 * s) && !book.closed("a", "b", 700 * s));
//! let open = Closure { seq: 2, action: Action::Open, since: 30 * s, until: 30 * s, ..shut };
//! book.insert(open);
//! assert!(!book.closed("a", "b", 40 * s));
//! ```

use std::collections::{BTreeMap, BTreeSet};

use ontology::ids::{check_id, IdError};
use ontology::MissionTime;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Signatures over a closure cover this, then its version-1 bytes: a
/// signature can never pass for another kind of record's.
pub const DOMAIN: &[u8] = b"knowmesh/closure/v2\0";
/// The first byte of a plain closure.
pub const PLAIN_VERSION: u8 = 1;
/// The first byte of a signed closure.
pub const SIGNED_VERSION: u8 = 2;
/// The zenoh encodings of the two.
pub const PLAIN_ENCODING: &str = "application/x-knowmesh-closure;v=1";
pub const SIGNED_ENCODING: &str = "application/x-knowmesh-closure;v=2";
/// Longest closure accepted: a week (a closure is for a spell, not for
/// ever; a permanent change is a new map).
pub const MAX_SPAN_NS: u64 = 7 * 86_400 * 1_000_000_000;
/// Longest reason kept, in bytes.
pub const MAX_WHY: usize = 200;
/// Largest payload a receiver will try to decode.
pub const MAX_PAYLOAD: usize = 512;
const SIGNATURE_LEN: usize = 64;

/// Who issues a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Issuer {
    /// A person (`knowmesh close`, `knowmesh open`); in a secure fleet,
    /// only with an operator's key.
    Operator,
    /// An agent, from what its robot met.
    Robot,
}

/// What a record does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// The edge is closed from `since` until `until`.
    Close,
    /// At `since`, the edge opens: the closures that began before end.
    Open,
    /// At `since`, a robot was stopped on the edge (a goal aborted or
    /// rerouted there): evidence, not a closure. Stops by two robots, or
    /// two by one, within a short window close the edge for the fleet
    /// ([`Book::stops`]).
    Stop,
}

/// One closure or opening of an edge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Closure {
    pub origin: String,
    pub dest: String,
    /// Who says so: an agent's id, or an operator's.
    pub by: String,
    /// `by`'s sequence number for closures, from 1, never reused.
    pub seq: u64,
    pub issuer: Issuer,
    pub action: Action,
    /// Fleet time (ns) from which it holds.
    pub since: MissionTime,
    /// Fleet time (ns) until which a closure holds (an opening: `since`).
    pub until: MissionTime,
    /// Why, in a line: an operator's words, or what the robots met.
    pub why: String,
}

/// Why a closure is refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ClosureError {
    #[error("empty payload")]
    Empty,
    #[error("closure payload of {0} bytes exceeds the {MAX_PAYLOAD}-byte limit")]
    TooLarge(usize),
    #[error("unknown closure format version {0}")]
    UnknownVersion(u8),
    #[error("closure does not decode: {0}")]
    Decode(String),
    #[error("bad {field} id: {error}")]
    Id { field: &'static str, error: IdError },
    #[error("seq must start at 1")]
    ZeroSeq,
    #[error("ends at {until} ns, before it begins at {since} ns")]
    TimeOrder { since: u64, until: u64 },
    #[error("lasts {0:.0} s: at most a week (a permanent change is a new map)")]
    TooLong(f64),
    #[error("an opening or a stop lasts no time (until must equal since)")]
    OpeningSpan,
    #[error("reason of {0} bytes: at most {MAX_WHY}")]
    Why(usize),
}

impl Closure {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), ClosureError> {
        for (field, id) in [
            ("origin", &self.origin),
            ("dest", &self.dest),
            ("issuer", &self.by),
        ] {
            check_id(id).map_err(|error| ClosureError::Id { field, error })?;
        }
        if self.seq == 0 {
            return Err(ClosureError::ZeroSeq);
        }
        if self.until < self.since {
            return Err(ClosureError::TimeOrder {
                since: self.since,
                until: self.until,
            });
        }
        if self.until - self.since > MAX_SPAN_NS {
            return Err(ClosureError::TooLong(
                (self.until - self.since) as f64 / 1e9,
            ));
        }
        if self.action != Action::Close && self.until != self.since {
            return Err(ClosureError::OpeningSpan);
        }
        if self.why.len() > MAX_WHY {
            return Err(ClosureError::Why(self.why.len()));
        }
        Ok(())
    }

    /// The zenoh key it is published on.
    pub fn key(&self) -> String {
        crate::keys::closure_key(&self.origin, &self.dest)
    }

    /// The version-1 payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = vec![PLAIN_VERSION];
        bincode::serde::encode_into_std_write(self, &mut out, bincode_config())
            .expect("encoding a Closure into a Vec cannot fail");
        out
    }

    /// What a signature covers.
    pub fn signed_message(&self) -> Vec<u8> {
        [DOMAIN, &self.encode()].concat()
    }

    /// The version-2 payload: the version-1 body and `signature`.
    pub fn encode_signed(&self, signature: &[u8; 64]) -> Vec<u8> {
        let mut out = self.encode();
        out[0] = SIGNED_VERSION;
        out.extend_from_slice(signature);
        out
    }

    /// Whether this record ends `closure` (an opening after it began, by
    /// an operator, or by a robot for a robot's closure).
    fn ends(&self, closure: &Closure) -> bool {
        self.action == Action::Open
            && closure.action == Action::Close
            && self.since >= closure.since
            && (self.issuer == Issuer::Operator || closure.issuer == Issuer::Robot)
    }
}

/// A decoded closure, with the signature it came with (version 2).
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub closure: Closure,
    pub signature: Option<[u8; 64]>,
}

/// Decodes and validates a payload of either version (the signature is
/// not checked here: see `crate::signing`).
pub fn decode(payload: &[u8]) -> Result<Decoded, ClosureError> {
    let (&version, _) = payload.split_first().ok_or(ClosureError::Empty)?;
    if payload.len() > MAX_PAYLOAD + SIGNATURE_LEN {
        return Err(ClosureError::TooLarge(payload.len()));
    }
    let (body, signature) = match version {
        PLAIN_VERSION => (&payload[1..], None),
        SIGNED_VERSION if payload.len() > 1 + SIGNATURE_LEN => {
            let (body, sig) = payload.split_at(payload.len() - SIGNATURE_LEN);
            let sig: [u8; 64] = sig.try_into().expect("split at the signature");
            (&body[1..], Some(sig))
        }
        SIGNED_VERSION => {
            return Err(ClosureError::Decode(
                "signed closure too short for its signature".into(),
            ))
        }
        v => return Err(ClosureError::UnknownVersion(v)),
    };
    let (closure, used): (Closure, usize) =
        bincode::serde::decode_from_slice(body, bincode_config())
            .map_err(|e| ClosureError::Decode(e.to_string()))?;
    if used != body.len() {
        return Err(ClosureError::Decode(format!(
            "{} trailing bytes",
            body.len() - used
        )));
    }
    closure.validate()?;
    Ok(Decoded { closure, signature })
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD>()
}

/// Every closure and opening a process knows, by edge: whether an edge is
/// closed at a time, and what is new. Pure: fed records and times.
#[derive(Debug, Clone, Default)]
pub struct Book {
    by_edge: BTreeMap<(String, String), Vec<Closure>>,
    known: BTreeSet<(String, u64)>,
}

impl Book {
    /// Takes a (validated) record; false if `(by, seq)` is known already.
    pub fn insert(&mut self, c: Closure) -> bool {
        if !self.known.insert((c.by.clone(), c.seq)) {
            return false;
        }
        self.by_edge
            .entry((c.origin.clone(), c.dest.clone()))
            .or_default()
            .push(c);
        true
    }

    /// Whether `(by, seq)` is known.
    pub fn contains(&self, by: &str, seq: u64) -> bool {
        self.known.contains(&(by.to_string(), seq))
    }

    /// The closure that shuts `origin -> dest` at `t`, if one does (the one
    /// that lasts longest when several do).
    pub fn closing(&self, origin: &str, dest: &str, t: MissionTime) -> Option<&Closure> {
        if self.by_edge.is_empty() {
            return None; // the usual case: no key to build
        }
        let records = self.by_edge.get(&(origin.to_string(), dest.to_string()))?;
        records
            .iter()
            .filter(|c| c.action == Action::Close && c.since <= t && t < c.until)
            .filter(|c| !records.iter().any(|o| o.ends(c) && o.since <= t))
            .max_by_key(|c| c.until)
    }

    /// The stops on `origin -> dest` from `from` to `to` (inclusive).
    pub fn stops(
        &self,
        origin: &str,
        dest: &str,
        from: MissionTime,
        to: MissionTime,
    ) -> Vec<&Closure> {
        self.by_edge
            .get(&(origin.to_string(), dest.to_string()))
            .map(|records| {
                records
                    .iter()
                    .filter(|c| c.action == Action::Stop && from <= c.since && c.since <= to)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Whether `origin -> dest` is closed at `t`.
    pub fn closed(&self, origin: &str, dest: &str, t: MissionTime) -> bool {
        self.closing(origin, dest, t).is_some()
    }

    /// Every edge closed at `t`, with the closure that shuts it.
    pub fn closed_at(&self, t: MissionTime) -> Vec<&Closure> {
        self.by_edge
            .keys()
            .filter_map(|(o, d)| self.closing(o, d, t))
            .collect()
    }

    /// Every record, edge by edge (what a queryable serves).
    pub fn records(&self) -> impl Iterator<Item = &Closure> {
        self.by_edge.values().flatten()
    }

    /// How many records are held.
    pub fn len(&self) -> usize {
        self.known.len()
    }

    pub fn is_empty(&self) -> bool {
        self.known.is_empty()
    }

    /// The highest seq `by` issued that is held (to continue after a
    /// restart without a store).
    pub fn last_seq(&self, by: &str) -> u64 {
        self.known
            .range((by.to_string(), 0)..=(by.to_string(), u64::MAX))
            .map(|(_, s)| *s)
            .max()
            .unwrap_or(0)
    }

    /// Forgets what no longer matters at `now`: closures that ended more
    /// than `keep_ns` ago, and openings with no closure left to end.
    /// Returns the `(by, seq)` forgotten (to delete from a durable store).
    pub fn prune(&mut self, now: MissionTime, keep_ns: u64) -> Vec<(String, u64)> {
        let mut gone = Vec::new();
        for records in self.by_edge.values_mut() {
            let horizon = now.saturating_sub(keep_ns);
            let live_since: Vec<(MissionTime, Issuer)> = records
                .iter()
                .filter(|c| c.action == Action::Close && c.until >= horizon)
                .map(|c| (c.since, c.issuer))
                .collect();
            records.retain(|c| {
                let keep = match c.action {
                    Action::Close | Action::Stop => c.until >= horizon,
                    Action::Open => {
                        live_since.iter().any(|&(since, issuer)| {
                            c.since >= since
                                && (c.issuer == Issuer::Operator || issuer == Issuer::Robot)
                        }) || c.since >= horizon
                    }
                };
                if !keep {
                    gone.push((c.by.clone(), c.seq));
                }
                keep
            });
        }
        self.by_edge.retain(|_, v| !v.is_empty());
        for k in &gone {
            self.known.remove(k);
        }
        gone
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const S: u64 = 1_000_000_000;

    fn close(by: &str, seq: u64, issuer: Issuer, since_s: u64, until_s: u64) -> Closure {
        Closure {
            origin: "a".into(),
            dest: "b".into(),
            by: by.into(),
            seq,
            issuer,
            action: Action::Close,
            since: since_s * S,
            until: until_s * S,
            why: "pallet".into(),
        }
    }

    fn open(by: &str, seq: u64, issuer: Issuer, at_s: u64) -> Closure {
        Closure {
            action: Action::Open,
            since: at_s * S,
            until: at_s * S,
            why: String::new(),
            ..close(by, seq, issuer, 0, 0)
        }
    }

    #[test]
    fn a_closure_shuts_its_edge_for_its_span_and_no_other() {
        let mut b = Book::default();
        assert!(b.insert(close("ops", 1, Issuer::Operator, 10, 100)));
        assert!(
            !b.insert(close("ops", 1, Issuer::Operator, 10, 100)),
            "once"
        );
        assert!(!b.closed("a", "b", 9 * S));
        assert!(b.closed("a", "b", 10 * S) && b.closed("a", "b", 99 * S));
        assert!(!b.closed("a", "b", 100 * S), "every closure expires");
        assert!(!b.closed("b", "a", 50 * S), "only its own edge");
        assert_eq!(b.closed_at(50 * S).len(), 1);
    }

    #[test]
    fn a_robot_opens_what_robots_closed_and_only_an_operator_opens_an_operators() {
        let mut b = Book::default();
        b.insert(close("r1", 1, Issuer::Robot, 10, 100));
        b.insert(close("ops", 1, Issuer::Operator, 20, 200));
        b.insert(open("r2", 1, Issuer::Robot, 30));
        assert!(b.closed("a", "b", 40 * S), "the operator's still holds");
        assert_eq!(b.closing("a", "b", 40 * S).unwrap().by, "ops");
        b.insert(open("ops", 2, Issuer::Operator, 50));
        assert!(!b.closed("a", "b", 60 * S));
        // An opening ends what began before it, not what comes after.
        b.insert(close("r3", 1, Issuer::Robot, 70, 90));
        assert!(b.closed("a", "b", 80 * S));
        // Before the opening, the closures held.
        assert!(b.closed("a", "b", 45 * S));
    }

    #[test]
    fn stops_are_evidence_not_closures() {
        let mut b = Book::default();
        let stop = |by: &str, seq, at_s| Closure {
            action: Action::Stop,
            why: "aborted".into(),
            ..open(by, seq, Issuer::Robot, at_s)
        };
        b.insert(stop("r1", 1, 10));
        b.insert(stop("r2", 1, 40));
        assert!(
            !b.closed("a", "b", 40 * S),
            "a stop closes nothing by itself"
        );
        assert_eq!(b.stops("a", "b", 0, 100 * S).len(), 2);
        assert_eq!(b.stops("a", "b", 20 * S, 100 * S).len(), 1);
        assert!(b.stops("b", "a", 0, 100 * S).is_empty());
    }

    #[test]
    fn pruning_keeps_what_still_matters() {
        let mut b = Book::default();
        b.insert(close("r1", 1, Issuer::Robot, 10, 100));
        b.insert(open("r2", 1, Issuer::Robot, 30));
        b.insert(close("r1", 2, Issuer::Robot, 500, 900));
        let gone = b.prune(600 * S, 60 * S);
        assert_eq!(
            gone,
            vec![("r1".to_string(), 1), ("r2".to_string(), 1)],
            "the ended closure and the opening it alone needed"
        );
        assert!(b.closed("a", "b", 600 * S));
        assert_eq!(b.last_seq("r1"), 2);
    }

    #[test]
    fn bad_records_are_refused_naming_what_is_wrong() {
        let ok = close("r1", 1, Issuer::Robot, 10, 100);
        assert_eq!(ok.validate(), Ok(()));
        let cases = [
            (
                Closure {
                    seq: 0,
                    ..ok.clone()
                },
                "seq",
            ),
            (
                Closure {
                    until: 5 * S,
                    ..ok.clone()
                },
                "before it begins",
            ),
            (
                Closure {
                    until: 10 * S + MAX_SPAN_NS + 1,
                    ..ok.clone()
                },
                "at most a week",
            ),
            (
                Closure {
                    origin: "a/b".into(),
                    ..ok.clone()
                },
                "bad origin id",
            ),
            (
                Closure {
                    why: "x".repeat(MAX_WHY + 1),
                    ..ok.clone()
                },
                "reason of",
            ),
            (
                Closure {
                    action: Action::Open,
                    ..ok.clone()
                },
                "an opening or a stop lasts no time",
            ),
        ];
        for (c, says) in cases {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(says), "{c:?}: {e}");
            assert_eq!(decode(&c.encode()).unwrap_err().to_string(), e);
        }
        assert_eq!(decode(&[]), Err(ClosureError::Empty));
        assert_eq!(decode(&[7, 1]), Err(ClosureError::UnknownVersion(7)));
    }

    #[test]
    fn closures_round_trip_plain_and_signed() {
        let c = close("r1", 3, Issuer::Robot, 10, 100);
        let d = decode(&c.encode()).unwrap();
        assert_eq!((d.closure, d.signature), (c.clone(), None));
        let sig = [7u8; 64];
        let d = decode(&c.encode_signed(&sig)).unwrap();
        assert_eq!((d.closure, d.signature), (c, Some(sig)));
    }

    proptest! {
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = decode(&bytes);
        }
    }
}
