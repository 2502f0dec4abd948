//! The agent's brain: store, estimator and planner, with no transport.
//!
//! A [`Brain`] is what a robot knows and how it decides. The live agent
//! ([`crate::node`]) wires it to zenoh; the experiment wires it to an
//! in-process mesh or to zenoh on loopback; a real robot's stack drives it
//! through [`crate::robot`]. All of them call the same methods, so the
//! science measured by the experiment is the science the fleet runs.
//!
//! Observations reach the estimator in a deterministic order: new ones are
//! queued and applied, sorted by `(finished_at, robot, seq)`, just before
//! each estimate or plan, so that the arrival order over the network cannot
//! change a plan.

use std::sync::Arc;

use estimator::{Estimate, Estimator, EstimatorConfig, PathEta};
use ontology::ids::Interner;
use ontology::{EdgeIdx, Map, MissionTime, NodeIdx, Observation, ObservationRef, NS_PER_S};
use planner::{Path, PlanError, Planner};
use protocol::closure::{Action, Book as ClosureBook, Closure, Issuer};
use protocol::params::{FetchParams, Have};
use protocol::receive::{Receiver, Reject, Trust};
use protocol::signing::{Signing, SIGNATURE_LEN};
use protocol::status::Counters;
use protocol::{Replies, SampleView};
use store::Store;

/// Tunables of the brain; defaults are what `knowmesh agent` uses.
#[derive(Debug, Clone)]
pub struct BrainConfig {
    /// This agent's (and its robot's) id.
    pub id: String,
    pub estimator: EstimatorConfig,
    /// Learn from peers (Experiment II) or only from our own robot (Experiment I).
    pub sharing: bool,
    /// An edge whose newest known observation is older than this is stale (ns).
    pub stale_after_ns: u64,
    /// How far back a fetch reaches, at most (ns).
    pub fetch_window_ns: u64,
    /// Newest observations per edge asked of each peer.
    pub fetch_limit: usize,
    /// A fetch re-asks this much before the end of the previous one, for
    /// observations that were in flight (ns). Zero in a simulated run.
    pub fetch_overlap_ns: u64,
}

impl BrainConfig {
    pub fn new(id: &str, estimator: EstimatorConfig, sharing: bool) -> BrainConfig {
        BrainConfig {
            id: id.to_string(),
            estimator,
            sharing,
            stale_after_ns: 300 * NS_PER_S,
            fetch_window_ns: 3600 * NS_PER_S,
            fetch_limit: 50,
            fetch_overlap_ns: 5 * NS_PER_S,
        }
    }
}

/// Where a peer's observation came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Push,
    Fetch,
}

/// A plan: the path with its per-edge estimates and its ETA.
#[derive(Debug, Clone)]
pub struct Plan {
    pub path: Path,
    /// The estimate of each edge of the path, at departure.
    pub estimates: Vec<Estimate>,
    /// The path's ETA with its calibrated p10-p90 interval (seconds after departure).
    pub eta: PathEta,
    /// Mission time the plan was made for (ns).
    pub departure: MissionTime,
}

/// A brain that cannot start or record.
#[derive(Debug, thiserror::Error)]
pub enum BrainError {
    #[error(transparent)]
    Store(#[from] store::StoreError),
    #[error(transparent)]
    Estimator(#[from] estimator::EstimatorError),
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error("closure refused: {0}")]
    Closure(String),
    /// Every way from `from` to `to` is closed now.
    #[error("no open way from {from} to {to}: closed are {closed}")]
    Closed {
        from: String,
        to: String,
        closed: String,
    },
}

/// A record this agent issued, with its payload and zenoh encoding, to publish.
pub type Issued = (Closure, Vec<u8>, &'static str);

/// Stops on one edge within [`STOP_WINDOW_NS`] that close it for the fleet.
pub const STOPS_TO_CLOSE: usize = 2;
/// How close together stops must be to close an edge (ten minutes: one
/// blockage, not two unrelated holds an hour apart).
pub const STOP_WINDOW_NS: u64 = 600 * NS_PER_S;
/// How long a learned closure lasts unless a robot passes the edge first
/// (ten minutes: a pallet moved, a person gone; an operator closes for
/// longer).
pub const LEARNED_SPAN_NS: u64 = 600 * NS_PER_S;

/// Observations waiting for the estimator (it takes them in time order, at
/// the next estimate) are fed to it once this many are queued, by
/// [`Brain::learn_if_full`] (on the node's write-behind tick,
/// [`Brain::write_behind_tick`], not inside a push or a fetch): an agent that does not plan for hours (parked,
/// charging) keeps learning in bounded memory, and a big fetch is not held
/// up by the estimator's learning, which its plan does next anyway.
pub const PENDING_MAX: usize = 4096;

/// What an agent knows and how it decides.
pub struct Brain {
    config: BrainConfig,
    map: Arc<Map>,
    store: Store,
    estimator: Box<dyn Estimator>,
    planner: Planner,
    /// New observations for the estimator, without their ids' strings
    /// (robots numbered by `robots`, nodes by the map's edge).
    pending: Vec<Pending>,
    robots: Interner,
    counters: Counters,
    /// Decodes, checks and counts peers' input (plain, or signed once
    /// [`Self::set_signing`] is called).
    receiver: Receiver,
    /// `until` of the last fetch that completed.
    fetched_until: Option<MissionTime>,
    /// Secure deployment: sign our own observations, verify peers'.
    signing: Option<Signing>,
    /// Peers' signatures, by `(robot, seq)`, to relay their observations
    /// verifiably. In memory only: after a restart, peers' observations in
    /// the store are not served to others until seen again (their makers
    /// and other peers still serve them); our own are re-signed on demand.
    signatures: std::collections::HashMap<(String, u64), [u8; SIGNATURE_LEN]>,
    /// Which of a batch the store took (reused between batches).
    stored_scratch: Vec<bool>,
    /// Peers' clocks, from their pushes (numbered by `robots`).
    clocks: protocol::clocks::PeerClocks,
    /// Every closure and opening known ([`crate::closures`]), and each one's
    /// payload as it came, to serve it again (signed ones verifiably).
    closures: ClosureBook,
    closure_payloads: std::collections::HashMap<(String, u64), (Vec<u8>, &'static str)>,
    /// Every edge's cost for [`Self::plan`] (its estimate's mean), as of
    /// `costs_at`: a plan searches over these numbers.
    costs: Vec<f64>,
    /// `(fed, now)` the costs are of; `None` before the first plan.
    costs_at: Option<(u64, MissionTime)>,
    /// Batches of observations fed to the estimator: an estimate changes
    /// only with this and with `now` (estimates are pure in the edge, the
    /// time and what the estimator was fed).
    fed: u64,
}

/// A peer's sample that passed every check (borrowing its payload), with
/// its signature when signed.
type Checked<'a> = (ObservationRef<'a>, EdgeIdx, Option<[u8; SIGNATURE_LEN]>);

/// An observation queued for the estimator.
#[derive(Debug, Clone, Copy)]
struct Pending {
    edge: EdgeIdx,
    robot: u32,
    seq: u64,
    started_at: MissionTime,
    finished_at: MissionTime,
    travel_time_s: f64,
    held_s: f64,
}

impl Brain {
    /// A brain over `store`; everything already in the store is known.
    pub fn new(config: BrainConfig, map: Arc<Map>, store: Store) -> Result<Brain, BrainError> {
        config.estimator.validate()?;
        let estimator = estimator::build(&config.estimator, map.clone(), &config.id)?;
        let planner = Planner::new(&map);
        let mut brain = Brain {
            config,
            map,
            store,
            estimator,
            planner,
            pending: Vec::new(),
            robots: Interner::default(),
            counters: Counters::default(),
            receiver: Receiver::new(Trust::Plain),
            fetched_until: None,
            signing: None,
            signatures: std::collections::HashMap::new(),
            stored_scratch: Vec::new(),
            clocks: Default::default(),
            closures: ClosureBook::default(),
            closure_payloads: Default::default(),
            costs: Vec::new(),
            costs_at: None,
            fed: 0,
        };
        brain.load_closures();
        let known: Vec<Observation> = brain.store.iter().collect();
        for obs in known {
            if !brain.config.sharing && obs.robot != brain.config.id {
                continue;
            }
            if let Some(e) = brain.map.edge_idx(&obs.origin, &obs.dest) {
                brain.queue(e, obs.view());
            }
        }
        Ok(brain)
    }

    pub fn id(&self) -> &str {
        &self.config.id
    }
    pub fn config(&self) -> &BrainConfig {
        &self.config
    }
    pub fn map(&self) -> &Arc<Map> {
        &self.map
    }
    pub fn store(&self) -> &Store {
        &self.store
    }
    pub fn store_mut(&mut self) -> &mut Store {
        &mut self.store
    }
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    /// The closures and openings known.
    pub fn closures(&self) -> &ClosureBook {
        &self.closures
    }

    /// The closure that shuts `edge` at `t`, if any.
    pub fn closed(&self, edge: EdgeIdx, t: MissionTime) -> Option<&Closure> {
        let (o, d) = self.map.edge_ids(edge);
        self.closures.closing(o, d, t)
    }

    /// Every edge of the map closed at `t`, in edge order (one walk of the
    /// book, not a lookup per edge).
    pub fn closed_edges(&self, t: MissionTime) -> Vec<EdgeIdx> {
        let mut closed: Vec<EdgeIdx> = self
            .closures
            .closed_at(t)
            .iter()
            .filter_map(|c| self.map.edge_idx(&c.origin, &c.dest))
            .collect();
        closed.sort_unstable();
        closed.dedup();
        closed
    }

    /// The store's closures, back in the book after a restart.
    fn load_closures(&mut self) {
        let stored = match self.store.closures() {
            Ok(s) => s,
            Err(e) => {
                tracing::error!("reading the store's closures: {e}");
                return;
            }
        };
        for ((by, seq), payload) in stored {
            match protocol::closure::decode(&payload) {
                Ok(d) => {
                    let encoding = if d.signature.is_some() {
                        protocol::closure::SIGNED_ENCODING
                    } else {
                        protocol::closure::PLAIN_ENCODING
                    };
                    self.closure_payloads.insert((by, seq), (payload, encoding));
                    self.closures.insert(d.closure);
                }
                Err(e) => tracing::warn!("stored closure {by} {seq} skipped: {e}"),
            }
        }
    }

    /// Takes a closure or opening from the network: checks it as the
    /// protocol says, keeps it durably and in the book, or counts and logs
    /// the reject. Returns whether it was new.
    pub fn accept_closure_raw(
        &mut self,
        key: &str,
        payload: &[u8],
        now: MissionTime,
        source: Source,
    ) -> Result<bool, BrainError> {
        let decoded = match self
            .receiver
            .check_closure(key, payload, Some(&self.map), Some(now))
        {
            Ok(d) => d,
            Err(reject) => {
                self.reject(source, &reject);
                return Ok(false);
            }
        };
        let c = decoded.closure;
        if self.closures.contains(&c.by, c.seq) {
            return Ok(false);
        }
        let encoding = if decoded.signature.is_some() {
            protocol::closure::SIGNED_ENCODING
        } else {
            protocol::closure::PLAIN_ENCODING
        };
        self.store.put_closure(&c.by, c.seq, payload)?;
        self.closure_payloads
            .insert((c.by.clone(), c.seq), (payload.to_vec(), encoding));
        tracing::info!(
            "{} {}->{} by {} ({:?}, {}), until {}",
            match c.action {
                Action::Close => "closed",
                Action::Open => "opened",
                Action::Stop => "a robot stopped on",
            },
            c.origin,
            c.dest,
            c.by,
            c.issuer,
            c.why,
            c.until
        );
        self.closures.insert(c);
        self.counters.closures += 1;
        Ok(true)
    }

    /// A closure or opening by this agent's robot (learned from what it
    /// met): given the next seq, signed when signing is on, kept durably and
    /// in the book. Returns it with its payload and encoding to publish.
    pub fn issue_closure(
        &mut self,
        edge: EdgeIdx,
        action: Action,
        since: MissionTime,
        until: MissionTime,
        why: &str,
    ) -> Result<Issued, BrainError> {
        let (o, d) = self.map.edge_ids(edge);
        let seq = self.closures.last_seq(&self.config.id) + 1;
        let c = Closure {
            origin: o.to_string(),
            dest: d.to_string(),
            by: self.config.id.clone(),
            seq,
            issuer: Issuer::Robot,
            action,
            since,
            until,
            why: why.chars().take(protocol::closure::MAX_WHY).collect(),
        };
        c.validate()
            .map_err(|e| BrainError::Closure(e.to_string()))?;
        let (payload, encoding) = match &self.signing {
            Some(s) => (
                s.key
                    .sign_closure(&c)
                    .map_err(|e| BrainError::Closure(e.to_string()))?,
                protocol::closure::SIGNED_ENCODING,
            ),
            None => (c.encode(), protocol::closure::PLAIN_ENCODING),
        };
        self.store.put_closure(&c.by, c.seq, &payload)?;
        self.closure_payloads
            .insert((c.by.clone(), c.seq), (payload.clone(), encoding));
        self.closures.insert(c.clone());
        Ok((c, payload, encoding))
    }

    /// This agent's robot was stopped on `edge` at `t` (a goal aborted or
    /// rerouted there, `why`): the stop is issued (evidence for the fleet),
    /// and once [`STOPS_TO_CLOSE`] stops of the same cause on the edge fall
    /// within [`STOP_WINDOW_NS`] (by any robots, this one's included) the edge is
    /// closed for [`LEARNED_SPAN_NS`], unless it is the last way from its
    /// origin to its end: a learned closure never cuts a node off (its slow
    /// or cut passes still price it). Returns what to publish.
    pub fn robot_stopped(
        &mut self,
        edge: EdgeIdx,
        t: MissionTime,
        why: &str,
    ) -> Result<Vec<Issued>, BrainError> {
        let mut out = vec![self.issue_closure(edge, Action::Stop, t, t, why)?];
        let map = self.map.clone();
        let (o, d) = map.edge_ids(edge);
        // Stops of the same cause (two aborts, two reroutes): one
        // blockage, not a robot rerouted for a cheaper way after an abort.
        let stops = self
            .closures
            .stops(o, d, t.saturating_sub(STOP_WINDOW_NS), t)
            .iter()
            .filter(|c| c.why == why)
            .count();
        if stops >= STOPS_TO_CLOSE && self.closed(edge, t).is_none() {
            if self.last_way(edge, t) {
                // Said once per window (when the stops first reach the
                // count), not at every stop after.
                if stops > STOPS_TO_CLOSE {
                    return Ok(out);
                }
                tracing::warn!(
                    "{o}->{d}: {stops} robots stopped on it, but it is the last open way from \
                     {o} to {d}: not closed (its passes still price it)"
                );
            } else {
                let why = format!(
                    "{stops} stops ({why}) within {} min",
                    STOP_WINDOW_NS / 60 / NS_PER_S
                );
                out.push(self.issue_closure(edge, Action::Close, t, t + LEARNED_SPAN_NS, &why)?);
            }
        }
        Ok(out)
    }

    /// This agent's robot drove `edge`, finishing at `t`: a closure robots
    /// learned on it ends (an opening to publish; an operator's stays).
    pub fn robot_passed(
        &mut self,
        edge: EdgeIdx,
        t: MissionTime,
    ) -> Result<Option<Issued>, BrainError> {
        match self.closed(edge, t) {
            Some(c) if c.issuer == Issuer::Robot => {
                let why = format!("{} drove it", self.config.id);
                Ok(Some(self.issue_closure(edge, Action::Open, t, t, &why)?))
            }
            _ => Ok(None),
        }
    }

    /// Whether `edge` is the last open way from its origin to its end at
    /// `t` (closing it would cut the end off from the origin).
    pub fn last_way(&mut self, edge: EdgeIdx, t: MissionTime) -> bool {
        let (from, to) = (self.map.edge(edge).origin, self.map.edge(edge).dest);
        let closed = self.closed_edges(t);
        let map = &self.map;
        let reach = self.planner.dijkstra(from, to, |e| {
            if e == edge || closed.binary_search(&e).is_ok() {
                f64::INFINITY
            } else {
                map.edge(e).length.max(1e-3)
            }
        });
        reach.is_err()
    }

    /// Every closure and opening held, as `(key, payload, encoding)`: what
    /// this agent's `closure/**` queryable answers.
    pub fn closure_replies(&self) -> Vec<(String, Vec<u8>, &'static str)> {
        self.closures
            .records()
            .filter_map(|c| {
                self.closure_payloads
                    .get(&(c.by.clone(), c.seq))
                    .map(|(p, e)| (c.key(), p.clone(), *e))
            })
            .collect()
    }

    /// Forgets closures that ended more than `keep_ns` before `now` (and
    /// openings with nothing left to end), in memory and on disk.
    pub fn prune_closures(&mut self, now: MissionTime, keep_ns: u64) -> Result<usize, BrainError> {
        let gone = self.closures.prune(now, keep_ns);
        for k in &gone {
            self.closure_payloads.remove(k);
        }
        self.store.delete_closures(&gone)?;
        Ok(gone.len())
    }

    /// Our clock minus the median of our peers' (fleet ns), as their pushes
    /// show it ([`protocol::clocks`]); `None` until a peer pushed.
    pub fn clock_offset_ns(&self) -> Option<i64> {
        self.clocks.own_offset_ns()
    }

    /// Peers' clocks as their pushes show them.
    pub fn peer_clocks(&self) -> &protocol::clocks::PeerClocks {
        &self.clocks
    }

    /// Peers' inputs refused, by reason.
    pub fn rejects(&self) -> &protocol::receive::RejectCounts {
        self.receiver.counts()
    }
    pub fn sharing(&self) -> bool {
        self.config.sharing
    }

    /// Requires signed observations from now on: ours are signed with
    /// `signing.key`, peers' must verify against `signing.fleet`.
    pub fn set_signing(&mut self, signing: Signing) {
        self.receiver = Receiver::new(Trust::Fleet(signing.fleet.clone()));
        self.signing = Some(signing);
    }

    pub fn signing(&self) -> Option<&Signing> {
        self.signing.as_ref()
    }

    /// One of our own observations as it goes on the wire, with its zenoh
    /// encoding: plain (version 1, or 3 when held), or signed (version 2,
    /// or 4 when held) when signing is on; `None` when it cannot be signed
    /// (logged), as an unsigned one must never reach a signed fleet.
    pub fn own_payload(&self, obs: &Observation) -> Option<(Vec<u8>, &'static str)> {
        match &self.signing {
            Some(_) => self
                .sign_own(obs)
                .map(|p| (p, protocol::wire::SIGNED_ENCODING)),
            None => Some((
                protocol::wire::encode_plain(obs.view()),
                protocol::wire::PLAIN_ENCODING,
            )),
        }
    }

    /// The signed (version-2 or -4) payload of one of our own observations, when
    /// signing is on.
    pub fn sign_own(&self, obs: &Observation) -> Option<Vec<u8>> {
        let s = self.signing.as_ref()?;
        match s.key.sign(obs) {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::error!("cannot sign {} seq {}: {e}", obs.key(), obs.seq);
                None
            }
        }
    }

    /// Records a traversal by our own robot: allocates the next `seq`, commits
    /// the observation durably, then returns it for publishing.
    pub fn record_own(
        &mut self,
        edge: EdgeIdx,
        started_at: MissionTime,
        finished_at: MissionTime,
        travel_time_s: f64,
    ) -> Result<Observation, BrainError> {
        self.record_own_held(edge, started_at, finished_at, travel_time_s, 0.0)
    }

    /// [`Self::record_own`] of a pass the robot was held on for `held_s` of
    /// its travel time (stood still: a person, an e-stop, a pause; see
    /// [`Observation::held_s`]).
    pub fn record_own_held(
        &mut self,
        edge: EdgeIdx,
        started_at: MissionTime,
        finished_at: MissionTime,
        travel_time_s: f64,
        held_s: f64,
    ) -> Result<Observation, BrainError> {
        let obs = self.own_observation(edge, started_at, finished_at, travel_time_s, held_s);
        // Seq allocation and the observation commit together, in one durable write.
        let obs = self.store.record_own(obs)?;
        Ok(self.note_own(edge, obs))
    }

    /// Our robot's traversal of `edge`, its seq still to be allocated.
    fn own_observation(
        &self,
        edge: EdgeIdx,
        started_at: MissionTime,
        finished_at: MissionTime,
        travel_time_s: f64,
        held_s: f64,
    ) -> Observation {
        let (o, d) = self.map.edge_ids(edge);
        Observation {
            robot: self.config.id.clone(),
            seq: 0,
            origin: o.to_string(),
            dest: d.to_string(),
            started_at,
            finished_at,
            travel_time_s,
            held_s,
        }
    }

    /// Counts a stored own observation and queues it for the estimator.
    fn note_own(&mut self, edge: EdgeIdx, obs: Observation) -> Observation {
        self.counters.made += 1;
        self.queue(edge, obs.view());
        obs
    }

    /// Queues a stored observation for the estimator.
    fn queue(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>) {
        let robot = self.robots.intern(obs.robot);
        self.queue_as(edge, obs, robot);
    }

    /// [`Self::queue`] of an observation whose robot is numbered `robot`.
    fn queue_as(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>, robot: u32) {
        self.pending.push(Pending {
            edge,
            robot,
            seq: obs.seq,
            started_at: obs.started_at,
            finished_at: obs.finished_at,
            travel_time_s: obs.travel_time_s,
            held_s: obs.held_s,
        });
    }

    /// [`Self::record_own_held`] in the store's three steps (see
    /// [`Store::begin_own`]): the caller writes the returned commit to disk
    /// without holding the brain, then hands it to [`Self::finish_own`].
    pub fn begin_own(
        &mut self,
        edge: EdgeIdx,
        started_at: MissionTime,
        finished_at: MissionTime,
        travel_time_s: f64,
        held_s: f64,
    ) -> Result<store::OwnCommit, BrainError> {
        let obs = self.own_observation(edge, started_at, finished_at, travel_time_s, held_s);
        Ok(self.store.begin_own(obs)?)
    }

    /// Makes a written own observation visible (store, estimator, counters).
    pub fn finish_own(
        &mut self,
        edge: EdgeIdx,
        commit: store::OwnCommit,
    ) -> Result<Observation, BrainError> {
        let obs = self.store.finish_own(commit)?;
        Ok(self.note_own(edge, obs))
    }

    /// Takes a peer's already-validated observation. Returns whether it was new.
    pub fn accept(
        &mut self,
        obs: Observation,
        edge: EdgeIdx,
        source: Source,
    ) -> Result<bool, BrainError> {
        let robot = self.robots.intern(&obs.robot);
        Ok(self.accept_views(&[obs.view()], &[edge], &[robot], source)? == 1)
    }

    /// Takes a raw sample or reply from the network: validates it and stores
    /// it, or counts and logs the reject.
    pub fn accept_raw(
        &mut self,
        key: &str,
        payload: &[u8],
        now: MissionTime,
        source: Source,
    ) -> Result<bool, BrainError> {
        Ok(self.accept_raw_one(key, payload, now, source)? == 1)
    }

    /// One raw sample or reply, as [`Self::accept_raw_batch`] takes each of
    /// a batch, with nothing allocated: a push stored in zenoh's receive
    /// callback comes this way.
    fn accept_raw_one(
        &mut self,
        key: &str,
        payload: &[u8],
        now: MissionTime,
        source: Source,
    ) -> Result<usize, BrainError> {
        match self.check(key, payload, now) {
            Ok(None) => Ok(0),
            Ok(Some((obs, edge, sig))) => {
                let robot = self.note_checked(obs, sig, now, source);
                self.accept_views(&[obs], &[edge], &[robot], source)
            }
            Err(reject) => {
                self.reject(source, &reject);
                Ok(0)
            }
        }
    }

    /// What a checked peer's observation tells before it is stored: its
    /// signature, and (pushed) its sender's clock. Returns its robot as
    /// numbered by the brain.
    fn note_checked(
        &mut self,
        obs: ObservationRef<'_>,
        sig: Option<[u8; SIGNATURE_LEN]>,
        now: MissionTime,
        source: Source,
    ) -> u32 {
        self.keep_signature(obs, sig);
        let r = self.robots.intern(obs.robot);
        if source == Source::Push {
            // Pushed as soon as committed: its end is its sender's clock now.
            self.clocks.note(r, obs.finished_at, now);
        }
        r
    }

    /// Validates a peer's sample through the protocol's receiver.
    /// `Ok(None)`: our own observation coming back from a peer's store
    /// (expected in fetch replies), silently skipped. With signing on, the
    /// payload must be signed by the robot it names.
    fn check<'p>(
        &self,
        key: &str,
        payload: &'p [u8],
        now: MissionTime,
    ) -> Result<Option<Checked<'p>>, Reject> {
        let me = self.config.id.as_str();
        let received = self
            .receiver
            .check_peer(key, payload, &self.map, now, me, |seq| {
                self.store.contains(me, seq)
            })?;
        Ok(received.map(|r| {
            let edge = r.edge.expect("checked against the brain's map");
            (r.observation, edge, r.signature)
        }))
    }

    /// Remembers a verified peer's signature, to relay its observation.
    fn keep_signature(&mut self, obs: ObservationRef<'_>, sig: Option<[u8; SIGNATURE_LEN]>) {
        let Some(sig) = sig else { return };
        // Bounded by the store: once the cache outgrows it, forget the
        // signatures of observations the store no longer holds.
        if self.signatures.len() >= 2 * self.store.len() + 4096 {
            let store = &self.store;
            self.signatures.retain(|(r, s), _| store.contains(r, *s));
        }
        self.signatures
            .insert((obs.robot.to_string(), obs.seq), sig);
    }

    /// Takes many raw samples or replies in one store transaction, each
    /// decoded in place: nothing of a sample is copied but what the store
    /// keeps.
    pub fn accept_raw_batch<S: SampleView>(
        &mut self,
        replies: &[S],
        now: MissionTime,
        source: Source,
    ) -> Result<usize, BrainError> {
        if let [one] = replies {
            return self.accept_raw_one(one.key(), &one.payload(), now, source);
        }
        // Borrowed from the samples (a payload that arrived in pieces is
        // joined here), so that the checked observations can borrow them.
        let payloads: Vec<std::borrow::Cow<'_, [u8]>> =
            replies.iter().map(SampleView::payload).collect();
        let mut fresh = Vec::with_capacity(replies.len());
        let mut edges = Vec::with_capacity(replies.len());
        let mut robots = Vec::with_capacity(replies.len());
        for (r, payload) in replies.iter().zip(&payloads) {
            match self.check(r.key(), payload, now) {
                Ok(None) => {}
                Ok(Some((obs, edge, sig))) => {
                    robots.push(self.note_checked(obs, sig, now, source));
                    // Already held or repeated in the batch: the store says so.
                    fresh.push(obs);
                    edges.push(edge);
                }
                Err(reject) => self.reject(source, &reject),
            }
        }
        self.accept_views(&fresh, &edges, &robots, source)
    }

    /// Takes already-validated observations from a fetch (the in-process mesh).
    pub fn accept_observations(
        &mut self,
        observations: Vec<Observation>,
    ) -> Result<usize, BrainError> {
        let mut fresh = Vec::new();
        let mut edges = Vec::new();
        let mut robots = Vec::new();
        for obs in &observations {
            if obs.robot == self.config.id || self.store.contains(&obs.robot, obs.seq) {
                continue;
            }
            if let Some(e) = self.map.edge_idx(&obs.origin, &obs.dest) {
                fresh.push(obs.view());
                edges.push(e);
                robots.push(self.robots.intern(&obs.robot));
            }
        }
        self.accept_views(&fresh, &edges, &robots, Source::Fetch)
    }

    /// Stores checked peers' observations (`edges[i]` is the map edge of
    /// `obs[i]`, `robots[i]` its robot as the brain numbers them)
    /// in one transaction and queues what was new for the estimator.
    fn accept_views(
        &mut self,
        obs: &[ObservationRef<'_>],
        edges: &[EdgeIdx],
        robots: &[u32],
        source: Source,
    ) -> Result<usize, BrainError> {
        if !self.config.sharing || obs.is_empty() {
            return Ok(0);
        }
        // Replies from several peers repeat each other, and repeat what we
        // hold: only what the store took reaches the estimator.
        let mut stored = std::mem::take(&mut self.stored_scratch);
        let n = self.store.insert_views_marked(obs, &mut stored)?;
        self.count_new(source, n as u64);
        for (((&o, &e), &r), &new) in obs.iter().zip(edges).zip(robots).zip(&stored) {
            if new {
                self.queue_as(e, o, r);
            }
        }
        self.stored_scratch = stored;
        Ok(n)
    }

    /// The node's write-behind tick (every
    /// [`crate::node::WRITE_BEHIND_PERIOD`]): writes peers' observations held
    /// in memory to disk ([`Store::write_deferred_unless_busy`]), feeds the
    /// estimator a full queue ([`Self::learn_if_full`]) and forgets closures
    /// ended more than `keep_ns` before `now`. A failed step is logged and
    /// does not stop the others; the next tick tries again.
    pub fn write_behind_tick(&mut self, now: MissionTime, keep_ns: u64) {
        if let Err(e) = self.store.write_deferred_unless_busy() {
            tracing::error!("writing peers' observations to disk: {e}");
        }
        self.learn_if_full();
        if let Err(e) = self.prune_closures(now, keep_ns) {
            tracing::error!("forgetting ended closures: {e}");
        }
    }

    /// Feeds the estimator what waits for it once [`PENDING_MAX`]
    /// observations do; returns whether it did.
    pub fn learn_if_full(&mut self) -> bool {
        if self.pending.len() < PENDING_MAX {
            return false;
        }
        self.sync_estimator();
        true
    }

    /// Observations stored but not yet fed to the estimator.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    fn count_new(&mut self, source: Source, n: u64) {
        match source {
            Source::Push => self.counters.received += n,
            Source::Fetch => self.counters.fetched += n,
        }
    }

    /// Counts one query answered for a peer.
    pub fn note_query_served(&mut self) {
        self.counters.queries_served += 1;
    }

    /// The node where our robot's newest own observation ended (after a restart).
    pub fn last_own_position(&self) -> Option<String> {
        let q = store::Query {
            robot: Some(self.config.id.clone()),
            ..Default::default()
        };
        self.store
            .query(&q)
            .into_iter()
            .max_by_key(|o| (o.finished_at, o.seq))
            .map(|o| o.dest)
    }

    /// Counts and logs (rate-limited) a refused input.
    pub fn reject(&mut self, source: Source, reject: &Reject) {
        self.counters.rejected += 1;
        let label = match source {
            Source::Push => "push",
            Source::Fetch => "fetch",
        };
        self.receiver.reject(label, reject);
    }

    /// The fetch to make before planning at `now`, or `None` when nothing is
    /// stale (or sharing is off): `edge/**?since=..;until=now;limit=..`.
    pub fn fetch_params(&self, now: MissionTime) -> Option<FetchParams> {
        if !self.config.sharing {
            return None;
        }
        let stale = (0..self.map.edge_count() as EdgeIdx).any(|e| {
            let (o, d) = self.map.edge_ids(e);
            match self.store.newest_finished_at(o, d) {
                None => true,
                Some(t) => now.saturating_sub(t) > self.config.stale_after_ns,
            }
        });
        if !stale {
            return None;
        }
        let floor = now.saturating_sub(self.config.fetch_window_ns);
        let since = match self.fetched_until {
            Some(u) => u.saturating_sub(self.config.fetch_overlap_ns).max(floor),
            None => floor,
        };
        Some(FetchParams {
            since: Some(since),
            until: Some(now),
            limit: Some(self.config.fetch_limit),
            robot: None,
            have: None,
        })
    }

    /// Notes that a fetch with these parameters completed.
    pub fn fetch_done(&mut self, params: &FetchParams) {
        self.counters.fetches += 1;
        if let Some(u) = params.until {
            self.fetched_until = Some(self.fetched_until.map_or(u, |f| f.max(u)));
        }
    }

    /// Forgets the last fetch (after a partition heals, re-ask the whole window).
    pub fn reset_fetch_window(&mut self) {
        self.fetched_until = None;
    }

    /// Applies queued observations to the estimator, oldest first.
    fn sync_estimator(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        self.fed += 1;
        let mut pending = std::mem::take(&mut self.pending);
        // Keys repeat only when an evicted observation comes back, as the same
        // observation; and std's unstable sort is deterministic anyway.
        let robots = &self.robots;
        pending.sort_unstable_by(|a, b| {
            a.finished_at
                .cmp(&b.finished_at)
                .then_with(|| robots.name(a.robot).cmp(robots.name(b.robot)))
                .then(a.seq.cmp(&b.seq))
        });
        for p in &pending {
            let (origin, dest) = self.map.edge_ids(p.edge);
            let obs = ObservationRef {
                robot: robots.name(p.robot),
                seq: p.seq,
                origin,
                dest,
                started_at: p.started_at,
                finished_at: p.finished_at,
                travel_time_s: p.travel_time_s,
                held_s: p.held_s,
            };
            self.estimator.observe(p.edge, obs);
        }
        pending.clear();
        self.pending = pending;
    }

    /// Our robot's estimated travel time on `edge` departing at `now`.
    pub fn estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Estimate {
        self.sync_estimator();
        self.estimator.estimate(edge, now)
    }

    /// What the estimator has learned of how much neighbouring edges agree
    /// (`spatial`; empty for the others).
    pub fn strengths(&self) -> Vec<estimator::ClassStrength> {
        self.estimator.strengths()
    }

    /// How long a floor's slow spell lasts, as the estimator learned it (s;
    /// `spatial`, once it has seen enough).
    pub fn event_lifetime_s(&self) -> Option<f64> {
        self.estimator.event_lifetime_s()
    }

    /// The prior (distance heuristic) of an edge.
    pub fn prior(&self, edge: EdgeIdx) -> Estimate {
        self.estimator.prior(edge)
    }

    /// Plans with Dijkstra on every edge's estimated mean at `now`.
    ///
    /// The search reads per-edge costs kept in an array: they are refreshed
    /// in one pass over every edge ([`Estimator::estimate_means`]) when the
    /// estimator was fed since, or `now` differs from the last plan's (the
    /// estimates drift with time); otherwise the plan is a search over
    /// numbers. The same numbers as asking the estimator per relaxation,
    /// so the same plan.
    pub fn plan(
        &mut self,
        from: NodeIdx,
        to: NodeIdx,
        now: MissionTime,
    ) -> Result<Plan, BrainError> {
        self.sync_estimator();
        if !self.estimator.estimates_are_pure() {
            // Its answers depend on which edges were asked when: asked as
            // the search relaxes them, as it always was.
            return self.plan_on(from, to, now, |est, e| est.estimate_mean(e, now));
        }
        if self.costs_at != Some((self.fed, now)) {
            self.costs.resize(self.map.edge_count(), 0.0);
            self.estimator.estimate_means(now, &mut self.costs);
            self.costs_at = Some((self.fed, now));
        }
        let costs = std::mem::take(&mut self.costs);
        let plan = self.plan_on(from, to, now, |_, e| {
            costs.get(e as usize).copied().unwrap_or(f64::NAN)
        });
        self.costs = costs;
        plan
    }

    /// [`Self::plan`] as it was before costs were kept: the estimator asked
    /// for every edge the search relaxes (for the test that both agree).
    #[cfg(test)]
    fn plan_per_relaxation(
        &mut self,
        from: NodeIdx,
        to: NodeIdx,
        now: MissionTime,
    ) -> Result<Plan, BrainError> {
        self.plan_on(from, to, now, |est, e| est.estimate_mean(e, now))
    }

    /// Plans `from -> to` for a deadline: on each edge's `q`-quantile
    /// travel time (calibrated, log-normal) instead of its mean, so a path
    /// whose edges are uncertain costs more (`q` in [0.5, 1); 0.5 is
    /// [`Self::plan`]). The plan's `path.total` is the sum of those
    /// quantiles; its `estimates` and `eta` are the usual ones.
    pub fn plan_quantile(
        &mut self,
        from: NodeIdx,
        to: NodeIdx,
        now: MissionTime,
        q: f64,
    ) -> Result<Plan, BrainError> {
        self.plan_on(from, to, now, |est, e| {
            estimator::quantile(&est.estimate(e, now), q)
        })
    }

    /// Dijkstra on `cost(estimator, edge)`, then the path's estimates and ETA.
    fn plan_on(
        &mut self,
        from: NodeIdx,
        to: NodeIdx,
        now: MissionTime,
        mut cost: impl FnMut(&mut dyn Estimator, EdgeIdx) -> f64,
    ) -> Result<Plan, BrainError> {
        self.sync_estimator();
        // A closed edge is not planned through (infinite cost closes it);
        // the closed edges are looked up once, not per relaxation.
        let closed = self.closed_edges(now);
        let estimator = &mut *self.estimator;
        let (map, closures) = (&self.map, &self.closures);
        let open = |e: EdgeIdx| closed.is_empty() || closed.binary_search(&e).is_err();
        let path = match self.planner.dijkstra(from, to, |e| {
            if open(e) {
                cost(estimator, e)
            } else {
                f64::INFINITY
            }
        }) {
            Err(PlanError::Unreachable { .. }) if !closures.closed_at(now).is_empty() => {
                return Err(BrainError::Closed {
                    from: map.node(from).id.clone(),
                    to: map.node(to).id.clone(),
                    closed: closures
                        .closed_at(now)
                        .iter()
                        .map(|c| format!("{}->{} by {} ({})", c.origin, c.dest, c.by, c.why))
                        .collect::<Vec<_>>()
                        .join(", "),
                })
            }
            other => other?,
        };
        // Estimates are pure in (edge, now): asking again for the few path
        // edges is cheaper than a per-plan cache over every edge of the map.
        let estimates = path
            .edges
            .iter()
            .map(|&e| estimator.estimate(e, now))
            .collect();
        let eta = estimator.path_eta(&path.edges, now);
        Ok(Plan {
            path,
            estimates,
            eta,
            departure: now,
        })
    }

    /// Answers an `edge/**` query from the store, leaving out what the
    /// asker says it holds (`have`).
    pub fn answer(
        &self,
        matches: &dyn Fn(&str, &str) -> bool,
        params: &FetchParams,
    ) -> Vec<Observation> {
        self.answer_views(matches, params)
            .into_iter()
            .map(|o| o.to_owned())
            .collect()
    }

    fn answer_views(
        &self,
        matches: &dyn Fn(&str, &str) -> bool,
        params: &FetchParams,
    ) -> Vec<ObservationRef<'_>> {
        let q = store::Query::of_fetch(params);
        match &params.have {
            Some(have) => self
                .store
                .query_lacking(matches, &q, |robot| have.ranges(robot)),
            None => self.store.query_matching(matches, &q),
        }
    }

    /// What this store holds of observations finished at or after `since`,
    /// for a fetch's `have` (our own included: peers need not echo them).
    pub fn have(&self, since: MissionTime) -> Have {
        Have::from_seqs(self.store.held_seqs(since))
    }

    /// [`Self::answer`], encoded for the wire: plain payloads, or with
    /// signing on, signed ones: our own observations re-signed, peers' with
    /// the signature they came with; peers' observations whose signature we
    /// do not hold (stored before a restart) are left out.
    pub fn answer_replies(
        &self,
        matches: &dyn Fn(&str, &str) -> bool,
        params: &FetchParams,
    ) -> Replies {
        let found = self.answer_views(matches, params);
        if self.signing.is_none() {
            let mut replies = Replies::new();
            for obs in found {
                replies.push(obs);
            }
            return replies;
        }
        let mut replies = Replies::signed();
        for obs in found {
            let payload = if obs.robot == self.config.id {
                self.sign_own(&obs.to_owned())
            } else {
                self.signatures
                    .get(&(obs.robot.to_string(), obs.seq))
                    .map(|sig| protocol::wire::encode_signed(obs, sig))
            };
            if let Some(payload) = payload {
                replies.push_payload(obs.origin, obs.dest, payload);
            }
        }
        replies
    }
}

#[cfg(test)]
mod signing_tests {
    use super::*;
    use protocol::codec::Encode as _;
    use protocol::signing::{FleetKeys, SigningKey};

    fn brain(id: &str, keys: &[&SigningKey]) -> Brain {
        let map = Arc::new(ontology::map::load("map1").unwrap());
        let store = Store::in_memory(store::Retention::default());
        let mut b = Brain::new(
            BrainConfig::new(id, EstimatorConfig::default(), true),
            map,
            store,
        )
        .unwrap();
        let mut fleet = FleetKeys::new();
        for k in keys {
            fleet.insert(k.robot(), k.public_key());
        }
        let me = keys.iter().find(|k| k.robot() == id).unwrap();
        b.set_signing(Signing {
            key: (*me).clone(),
            fleet,
        });
        b
    }

    fn obs(b: &Brain, robot: &str, seq: u64) -> Observation {
        let (o, d) = b.map().edge_ids(0);
        Observation {
            robot: robot.into(),
            seq,
            origin: o.into(),
            dest: d.into(),
            started_at: 0,
            finished_at: NS_PER_S,
            travel_time_s: 1.0,
            held_s: 0.0,
        }
    }

    #[test]
    fn signed_fleet_accepts_only_verified_observations_and_relays_their_signatures() {
        let (k1, k2) = (
            SigningKey::from_seed("r1", [1; 32]),
            SigningKey::from_seed("r2", [2; 32]),
        );
        let mut b = brain("r1", &[&k1, &k2]);
        let now = 10 * NS_PER_S;
        let good = obs(&b, "r2", 1);
        let signed = k2.sign(&good).unwrap();
        assert!(b
            .accept_raw(&good.key(), &signed, now, Source::Push)
            .unwrap());
        // Unsigned, forged (r2 signing for r1's robot... and for r3) and tampered: refused, counted.
        let before = b.counters().rejected;
        assert!(!b
            .accept_raw(&good.key(), &obs(&b, "r2", 2).encode(), now, Source::Push)
            .unwrap());
        assert!(!b
            .accept_raw(&good.key(), &k2.forge(&obs(&b, "r1", 5)), now, Source::Push)
            .unwrap());
        assert!(!b
            .accept_raw(
                &good.key(),
                &k2.forge(&obs(&b, "r3", 1)),
                now,
                Source::Fetch
            )
            .unwrap());
        let mut tampered = k2.sign(&obs(&b, "r2", 3)).unwrap();
        tampered[6] ^= 1;
        assert!(!b
            .accept_raw(&good.key(), &tampered, now, Source::Fetch)
            .unwrap());
        assert_eq!(b.counters().rejected, before + 4);
        assert_eq!(b.store().len(), 1);
        // Served: the peer's observation with its own signature, ours re-signed.
        let own = b.record_own(0, 0, NS_PER_S, 1.0).unwrap();
        let replies = b.answer_replies(&|_, _| true, &FetchParams::default());
        assert_eq!(replies.encoding(), protocol::wire::SIGNED_ENCODING);
        let served: Vec<(String, Vec<u8>)> = replies
            .iter()
            .map(|(k, p)| (k.to_string(), p.to_vec()))
            .collect();
        assert_eq!(served.len(), 2);
        assert!(served.contains(&(good.key(), signed)));
        let fleet = &b.signing().unwrap().fleet;
        for (_, payload) in &served {
            fleet.verify(payload).unwrap();
        }
        assert!(served
            .iter()
            .any(|(_, p)| fleet.verify(p).unwrap().observation == own.view()));
    }

    #[test]
    fn peers_observations_without_a_signature_are_not_served() {
        let k1 = SigningKey::from_seed("r1", [1; 32]);
        let k2 = SigningKey::from_seed("r2", [2; 32]);
        let mut b = brain("r1", &[&k1, &k2]);
        // As after a restart: in the store, signature not in memory.
        let o = obs(&b, "r2", 1);
        let e = b.map().edge_idx(&o.origin, &o.dest).unwrap();
        b.accept(o, e, Source::Fetch).unwrap();
        assert!(b
            .answer_replies(&|_, _| true, &FetchParams::default())
            .is_empty());
        assert_eq!(b.answer(&|_, _| true, &FetchParams::default()).len(), 1);
    }
}

#[cfg(test)]
mod pending_tests {
    use super::*;

    #[test]
    fn an_agent_that_never_plans_keeps_its_estimator_queue_bounded() {
        let map = Arc::new(ontology::map::load("map1").unwrap());
        let store = Store::in_memory(store::Retention::unbounded());
        let mut b = Brain::new(
            BrainConfig::new("me", EstimatorConfig::default(), true),
            map.clone(),
            store,
        )
        .unwrap();
        let edges = map.edge_count();
        let total = 3 * PENDING_MAX + 17;
        for i in 0..total {
            let e = (i % edges) as EdgeIdx;
            let (o, d) = map.edge_ids(e);
            let obs = Observation {
                robot: "peer".into(),
                seq: i as u64 + 1,
                origin: o.into(),
                dest: d.into(),
                started_at: i as u64 * NS_PER_S,
                finished_at: (i as u64 + 5) * NS_PER_S,
                travel_time_s: 5.0,
                held_s: 0.0,
            };
            b.accept_observations(vec![obs]).unwrap();
            let (full, fed) = (b.pending.len() >= PENDING_MAX, b.fed);
            b.write_behind_tick(0, u64::MAX);
            assert_eq!(
                b.fed > fed,
                full,
                "the tick learns when, and only when, full"
            );
            assert!(
                b.pending.len() < PENDING_MAX,
                "queue grew to {}",
                b.pending.len()
            );
        }
        assert_eq!(b.store().len(), total);
        assert_eq!(b.pending(), total % PENDING_MAX);
    }

    #[test]
    fn a_big_fetch_is_stored_without_learning_and_learned_at_the_next_estimate() {
        let map = Arc::new(ontology::map::load("map1").unwrap());
        let store = Store::in_memory(store::Retention::unbounded());
        let mut b = Brain::new(
            BrainConfig::new("me", EstimatorConfig::default(), true),
            map.clone(),
            store,
        )
        .unwrap();
        let total = 2 * PENDING_MAX;
        let batch: Vec<Observation> = (0..total)
            .map(|i| {
                let (o, d) = map.edge_ids((i % map.edge_count()) as EdgeIdx);
                Observation {
                    robot: format!("peer{}", i % 8),
                    seq: i as u64 + 1,
                    origin: o.into(),
                    dest: d.into(),
                    started_at: i as u64 * NS_PER_S,
                    finished_at: (i as u64 + 5) * NS_PER_S,
                    travel_time_s: 5.0,
                    held_s: 0.0,
                }
            })
            .collect();
        assert_eq!(b.accept_observations(batch).unwrap(), total);
        assert_eq!(b.fed, 0, "the fetch fed nothing to the estimator");
        assert_eq!(b.pending(), total);
        b.estimate(0, (total as u64 + 10) * NS_PER_S);
        assert_eq!(
            (b.fed, b.pending()),
            (1, 0),
            "the estimate learned all at once"
        );
    }
}

#[cfg(test)]
mod closure_tests {
    use super::*;

    fn brain(id: &str) -> (Brain, Arc<Map>) {
        let map = Arc::new(ontology::map::load("map1").unwrap());
        let b = Brain::new(
            BrainConfig::new(id, EstimatorConfig::default(), true),
            map.clone(),
            Store::in_memory(store::Retention::unbounded()),
        )
        .unwrap();
        (b, map)
    }

    fn edge(map: &Map, o: &str, d: &str) -> EdgeIdx {
        map.edge_idx(o, d).unwrap()
    }

    const T: MissionTime = 1_797_000_000 * NS_PER_S;

    /// Hands `issued` to `peer` as the mesh would.
    fn tell(peer: &mut Brain, issued: &[Issued]) {
        for (c, payload, _) in issued {
            assert!(peer
                .accept_closure_raw(&c.key(), payload, T, Source::Push)
                .unwrap());
        }
    }

    /// A peer's observation of map1's first edge, ending at `finished_at`.
    fn pushed(map: &Map, robot: &str, seq: u64, finished_at: MissionTime) -> protocol::RawSample {
        let (o, d) = map.edge_ids(0);
        let obs = Observation {
            robot: robot.into(),
            seq,
            origin: o.into(),
            dest: d.into(),
            started_at: finished_at - 5 * NS_PER_S,
            finished_at,
            travel_time_s: 5.0,
            held_s: 0.0,
        };
        protocol::RawSample {
            key: obs.key(),
            payload: protocol::codec::Encode::encode(&obs),
        }
    }

    #[test]
    fn a_peers_clock_is_read_from_its_pushes_alone_or_in_a_batch_and_not_from_fetches() {
        let (mut b, map) = brain("me");
        // p1 is 2 s ahead of us, p2 3 s behind; fetched, p3 says nothing.
        let p1 = pushed(&map, "p1", 1, T + 2 * NS_PER_S);
        assert!(b.accept_raw(&p1.key, &p1.payload, T, Source::Push).unwrap());
        let batch = [
            pushed(&map, "p2", 1, T - 3 * NS_PER_S),
            pushed(&map, "p2", 2, T - 3 * NS_PER_S),
        ];
        assert_eq!(b.accept_raw_batch(&batch, T, Source::Push).unwrap(), 2);
        let p3 = pushed(&map, "p3", 1, T + 9 * NS_PER_S);
        assert!(b
            .accept_raw(&p3.key, &p3.payload, T, Source::Fetch)
            .unwrap());
        let clocks = b.peer_clocks();
        assert_eq!(clocks.peers(), 2, "only the pushers' clocks are read");
        let mut offsets: Vec<i64> = (0..8).filter_map(|r| clocks.offset_ns(r)).collect();
        offsets.sort_unstable();
        assert_eq!(
            offsets,
            [-3 * NS_PER_S as i64, 2 * NS_PER_S as i64],
            "p2 behind by 3 s, p1 ahead by 2 s"
        );
        assert_eq!(
            b.clock_offset_ns(),
            Some(NS_PER_S as i64 / 2),
            "ours is half a second ahead of the median of theirs"
        );
        // All four were stored, each once.
        assert_eq!(b.store().len(), 4);
        let again = pushed(&map, "p2", 2, T - 3 * NS_PER_S);
        assert!(!b
            .accept_raw(&again.key, &again.payload, T, Source::Push)
            .unwrap());
        // An already-checked observation (the in-process mesh's way): new
        // once, then held.
        let o = protocol::codec::decode_owned(&pushed(&map, "p4", 1, T).payload).unwrap();
        assert!(
            b.accept(o.clone(), 0, Source::Fetch).unwrap(),
            "p4's first is new"
        );
        assert!(!b.accept(o, 0, Source::Fetch).unwrap(), "and then held");
        assert_eq!(b.store().len(), 5);
    }

    #[test]
    fn two_stops_of_one_cause_close_an_edge_for_the_fleet_until_it_expires() {
        let (mut a, map) = brain("a");
        let (mut b, _) = brain("b");
        let e = edge(&map, "j_2_1", "j_3_1");
        let first = a.robot_stopped(e, T, "aborted").unwrap();
        assert_eq!(first.len(), 1, "one stop is evidence, not a closure");
        tell(&mut b, &first);
        // Another cause does not add up with it.
        let other = b.robot_stopped(e, T + NS_PER_S, "rerouted").unwrap();
        assert_eq!(other.len(), 1);
        // B stopped there by the same cause: closed, for every robot.
        let second = b.robot_stopped(e, T + 60 * NS_PER_S, "aborted").unwrap();
        assert_eq!(second.len(), 2, "{second:?}");
        let closure = &second[1].0;
        assert_eq!(
            (closure.action, closure.issuer, closure.until),
            (
                Action::Close,
                Issuer::Robot,
                T + 60 * NS_PER_S + LEARNED_SPAN_NS
            )
        );
        tell(&mut a, &second);
        for brain in [&a, &b] {
            assert!(brain.closed(e, T + 120 * NS_PER_S).is_some());
            assert!(
                brain
                    .closed(e, T + 60 * NS_PER_S + LEARNED_SPAN_NS)
                    .is_none(),
                "every learned closure expires"
            );
        }
        // Stops too far apart close nothing.
        let (mut c, _) = brain("c");
        let f = edge(&map, "j_3_1", "j_2_1");
        c.robot_stopped(f, T, "aborted").unwrap();
        let late = c
            .robot_stopped(f, T + STOP_WINDOW_NS + NS_PER_S, "aborted")
            .unwrap();
        assert_eq!(late.len(), 1);
    }

    #[test]
    fn planning_goes_around_a_closed_edge_and_a_pass_opens_what_robots_closed() {
        let (mut a, map) = brain("a");
        let e = edge(&map, "j_2_1", "j_3_1");
        let (from, to) = (
            map.node_idx("j_2_1").unwrap(),
            map.node_idx("j_3_1").unwrap(),
        );
        let direct = a.plan(from, to, T).unwrap();
        assert_eq!(
            direct.path.edges,
            vec![e],
            "the short way is the edge itself"
        );
        a.robot_stopped(e, T, "aborted").unwrap();
        a.robot_stopped(e, T + NS_PER_S, "aborted").unwrap();
        let around = a.plan(from, to, T + 2 * NS_PER_S).unwrap();
        assert!(!around.path.edges.contains(&e), "{:?}", around.path.edges);
        assert!(around.path.edges.len() > 1);
        // A robot drives it anyway (it was moved): open again.
        let opened = a.robot_passed(e, T + 3 * NS_PER_S).unwrap().unwrap();
        assert_eq!(opened.0.action, Action::Open);
        assert!(a.closed(e, T + 4 * NS_PER_S).is_none());
        assert_eq!(
            a.plan(from, to, T + 5 * NS_PER_S).unwrap().path.edges,
            vec![e]
        );
        // Nothing to open: no record.
        assert!(a.robot_passed(e, T + 6 * NS_PER_S).unwrap().is_none());
    }

    #[test]
    fn a_learned_closure_never_takes_the_last_way_and_an_operators_closure_is_not_passed_open() {
        let (mut a, map) = brain("a");
        let ops = |o: &str, d: &str, seq| Closure {
            origin: o.into(),
            dest: d.into(),
            by: "ops".into(),
            seq,
            issuer: Issuer::Operator,
            action: Action::Close,
            since: T,
            until: T + 3600 * NS_PER_S,
            why: "mopping".into(),
        };
        let shut = |a: &mut Brain, c: Closure| {
            assert!(a
                .accept_closure_raw(&c.key(), &c.encode(), T, Source::Push)
                .unwrap());
        };
        // p1 is reached from j_0_0 and from j_1_0; an operator shuts the first.
        shut(&mut a, ops("j_0_0", "p1", 1));
        let into_p1 = edge(&map, "j_1_0", "p1");
        assert!(a.last_way(into_p1, T + NS_PER_S));
        a.robot_stopped(into_p1, T + NS_PER_S, "aborted").unwrap();
        let out = a
            .robot_stopped(into_p1, T + 2 * NS_PER_S, "aborted")
            .unwrap();
        assert_eq!(out.len(), 1, "the stop only: the last way in stays open");
        assert!(a.closed(into_p1, T + 3 * NS_PER_S).is_none());
        // A robot driving an operator's closed aisle does not open it.
        let e = edge(&map, "j_2_1", "j_3_1");
        shut(&mut a, ops("j_2_1", "j_3_1", 2));
        assert!(a.robot_passed(e, T + NS_PER_S).unwrap().is_none());
        assert!(a.closed(e, T + 2 * NS_PER_S).is_some());
        // Every way out of p1 shut by operators: the plan says so, and why.
        shut(&mut a, ops("p1", "j_0_0", 3));
        shut(&mut a, ops("p1", "j_1_0", 4));
        let p1 = map.node_idx("p1").unwrap();
        let p4 = map.node_idx("p4").unwrap();
        let e = a.plan(p1, p4, T + NS_PER_S).unwrap_err().to_string();
        assert!(
            e.contains("no open way from p1 to p4") && e.contains("by ops"),
            "{e}"
        );
    }
}

#[cfg(test)]
mod cost_tests {
    use super::*;
    use estimator::synthetic::{grid_map, Rng};
    use estimator::EstimatorKind;

    /// `Brain::plan` searches over per-edge costs it keeps (refreshed when
    /// the estimator is fed or the time changes); it must plan exactly as
    /// the same brain asking the estimator per relaxation did. Two brains
    /// take the same random sequence of peers' and own observations
    /// (out of time order too) and plan between them at times that repeat,
    /// advance and go back, for every estimator kind: the plans (path,
    /// total, estimates, ETA) are equal to the bit, and so is every edge's
    /// kept cost to its estimate computed afresh.
    #[test]
    fn kept_costs_plan_as_estimates_asked_per_relaxation() {
        let map = Arc::new(grid_map(9, 7, 2.0).unwrap());
        let (nodes, edges) = (map.node_count(), map.edge_count());
        for kind in EstimatorKind::ALL {
            for seed in 1..=3u64 {
                let brain = || {
                    let config = EstimatorConfig {
                        kind,
                        ..Default::default()
                    };
                    Brain::new(
                        BrainConfig::new("me", config, true),
                        map.clone(),
                        Store::in_memory(store::Retention::unbounded()),
                    )
                    .unwrap()
                };
                let (mut kept, mut asked) = (brain(), brain());
                let mut rng = Rng::new(seed * 7 + kind as u64);
                let mut now = 4000 * NS_PER_S;
                let mut seq = 0u64;
                for step in 0..80 {
                    let news = rng.below(5);
                    for _ in 0..news.min(3) {
                        let e = rng.below(edges) as EdgeIdx;
                        let (o, d) = map.edge_ids(e);
                        let finished_at = now - rng.below(1800) as u64 * NS_PER_S;
                        let tt = kept.prior(e).mean * (0.5 + 2.5 * rng.uniform());
                        seq += 1;
                        let obs = Observation {
                            robot: format!("peer{}", seq % 3),
                            seq,
                            origin: o.into(),
                            dest: d.into(),
                            started_at: finished_at - NS_PER_S,
                            finished_at,
                            travel_time_s: tt,
                            held_s: 0.0,
                        };
                        for b in [&mut kept, &mut asked] {
                            b.accept_observations(vec![obs.clone()]).unwrap();
                        }
                    }
                    if news == 4 {
                        let e = rng.below(edges) as EdgeIdx;
                        let tt = kept.prior(e).mean * (0.7 + rng.uniform());
                        for b in [&mut kept, &mut asked] {
                            b.record_own(e, now - 2 * NS_PER_S, now - NS_PER_S, tt)
                                .unwrap();
                        }
                    }
                    match rng.below(4) {
                        0 => {}
                        1 | 2 => now += (1 + rng.below(900) as u64) * NS_PER_S,
                        _ => now -= rng.below(600) as u64 * NS_PER_S,
                    }
                    let from = rng.below(nodes) as NodeIdx;
                    let to = (from + 1 + rng.below(nodes - 1) as NodeIdx) % nodes as NodeIdx;
                    let (a, b) = (
                        kept.plan(from, to, now),
                        asked.plan_per_relaxation(from, to, now),
                    );
                    assert_eq!(
                        format!("{a:?}"),
                        format!("{b:?}"),
                        "{kind}, seed {seed}, step {step}"
                    );
                    // Only bilinear's answers depend on when an edge was
                    // first asked (the calibrator says what it wraps says).
                    assert_eq!(
                        kept.estimator.estimates_are_pure(),
                        kind != EstimatorKind::Bilinear,
                        "{kind}"
                    );
                    if !kept.estimator.estimates_are_pure() {
                        // Planned per relaxation: no costs kept.
                        assert_eq!(kept.costs_at, None, "{kind}");
                        continue;
                    }
                    assert_eq!(kept.costs_at, Some((kept.fed, now)));
                    for e in 0..edges as EdgeIdx {
                        let (c, fresh) = (kept.costs[e as usize], asked.estimate(e, now).mean);
                        assert_eq!(
                            c.to_bits(),
                            fresh.to_bits(),
                            "{kind}, seed {seed}, step {step}, edge {e}: kept {c}, afresh {fresh}"
                        );
                    }
                }
            }
        }
    }
}
