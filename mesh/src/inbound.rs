//! What a receiver does with a peer's sample or reply (protocol.md, "What a
//! receiver does with bad input"): decode, check against the key, the map and
//! the clock, and count what it refuses, logging at a rate limit.

use std::time::{Duration, Instant};

use ontology::{EdgeIdx, Map, ObservationError, ObservationRef};
use thiserror::Error;

use crate::keys::parse_edge_key;

/// How far in the future of our own clock an observation may end (ns):
/// clocks of a fleet agree within milliseconds with zenoh's HLC; a minute is generous.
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
    #[error("edge {origin}->{dest} is not in this agent's map")]
    UnknownEdge { origin: String, dest: String },
    #[error(
        "observation ends at {finished_at} ns, {ahead_s:.1} s in the future of this agent's clock"
    )]
    Future { finished_at: u64, ahead_s: f64 },
    #[error("observation claims to be by this agent ({robot}) but came from the network")]
    Impersonation { robot: String },
    /// Unsigned, or not signed by the robot it names (secure deployment, see
    /// [`crate::signing`]).
    #[error("signature: {0}")]
    Signature(String),
}

impl Reject {
    /// A short stable label, for counters and logs.
    pub fn label(&self) -> &'static str {
        match self {
            Reject::Payload(ObservationError::UnknownVersion(_)) => "version",
            Reject::Payload(
                ObservationError::Empty
                | ObservationError::TooLarge(_)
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
        }
    }
}

/// Checks one sample (or query reply) of `edge/<o>/<d>`.
///
/// `me` is this agent's robot id: nobody else may publish under it.
pub fn check_sample<'a>(
    key: &str,
    payload: &'a [u8],
    map: &Map,
    now: u64,
    me: Option<&str>,
) -> Result<(ObservationRef<'a>, EdgeIdx), Reject> {
    let (ko, kd) = parse_key(key)?;
    let obs = ObservationRef::decode_valid(payload)?;
    check_parts((ko, kd), obs, map, now, me).map(|edge| (obs, edge))
}

/// [`check_sample`] of an observation already decoded (and validated), such
/// as the content of a verified signed payload: returns its map edge.
pub fn check_decoded(
    key: &str,
    obs: ObservationRef<'_>,
    map: &Map,
    now: u64,
    me: Option<&str>,
) -> Result<EdgeIdx, Reject> {
    check_parts(parse_key(key)?, obs, map, now, me)
}

fn parse_key(key: &str) -> Result<(&str, &str), Reject> {
    parse_edge_key(key).ok_or_else(|| Reject::BadKey {
        key: key.chars().take(128).collect(),
    })
}

fn check_parts(
    (ko, kd): (&str, &str),
    obs: ObservationRef<'_>,
    map: &Map,
    now: u64,
    me: Option<&str>,
) -> Result<EdgeIdx, Reject> {
    if obs.origin != ko || obs.dest != kd {
        return Err(Reject::KeyMismatch {
            key_origin: ko.to_string(),
            key_dest: kd.to_string(),
            origin: obs.origin.to_string(),
            dest: obs.dest.to_string(),
        });
    }
    let edge = map
        .edge_idx(obs.origin, obs.dest)
        .ok_or_else(|| Reject::UnknownEdge {
            origin: obs.origin.to_string(),
            dest: obs.dest.to_string(),
        })?;
    if obs.finished_at > now.saturating_add(MAX_FUTURE_NS) {
        return Err(Reject::Future {
            finished_at: obs.finished_at,
            ahead_s: (obs.finished_at - now) as f64 / 1e9,
        });
    }
    if me == Some(obs.robot) {
        return Err(Reject::Impersonation {
            robot: obs.robot.to_string(),
        });
    }
    Ok(edge)
}

/// Counts rejects and logs them at most once per interval, with a summary.
#[derive(Debug)]
pub struct RejectLog {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
    total: u64,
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
            total: 0,
        }
    }

    /// Records one reject from `source` ("push", "fetch") and maybe logs it.
    pub fn record(&mut self, source: &str, reject: &Reject) {
        self.total += 1;
        let now = Instant::now();
        match self.last {
            Some(t) if now.duration_since(t) < self.interval => self.suppressed += 1,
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
                self.suppressed = 0;
            }
        }
    }

    /// Rejects recorded so far.
    pub fn total(&self) -> u64 {
        self.total
    }
}
