//! The fleet as the monitor sees it: a pure state model fed by [`Input`]s.
//!
//! No zenoh, no clock, no terminal here: every input carries the monitor's
//! own time (`at_ms`, milliseconds since the monitor started), so that the
//! model is deterministic and every rule (joins, leaves, staleness, edge
//! slowdown, rates) is tested without a network.

use std::collections::{BTreeMap, HashSet, VecDeque};
use std::sync::Arc;

use mesh::Presence;
use ontology::{Map, Observation, NS_PER_S};
use protocol::receive::{Receiver, RejectCounts, Trust};
use protocol::status::{AgentStatus, Counters, Position, RobotLinkStatus};
use serde::Serialize;

/// An agent whose newest status is older than this is marked stale.
pub const STALE_AFTER_MS: u64 = 3_000;
/// Speed of the distance heuristic (m/s): the time an edge "should" take is
/// its length at this speed (or at its speed limit when lower).
pub const NOMINAL_SPEED_MPS: f64 = 0.5;
/// Newest observations kept per edge.
pub const RECENT_PER_EDGE: usize = 5;
/// Window over which rates are measured.
pub const RATE_WINDOW_MS: u64 = 5_000;
/// `(robot, seq)` pairs remembered for de-duplication before the set is reset
/// (a bound on memory; a reset may count a replayed observation twice).
pub const MAX_SEEN: usize = 200_000;
/// Agents tracked at most (joined ones beyond this are ignored).
pub const MAX_AGENTS: usize = 4_096;
/// Edges tracked at most when no map is known (with a map: the map's edges).
pub const MAX_EDGES_WITHOUT_MAP: usize = 100_000;

/// How an observation reached the monitor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Via {
    /// Published on `edge/<o>/<d>` as the robot finished the edge.
    Push,
    /// A reply to the monitor's own `edge/**` fetch.
    Fetch,
}

/// One thing that happened, as the zenoh feed (or a test) reports it.
#[derive(Debug, Clone)]
pub enum Input {
    /// An agent's liveliness token appeared or disappeared.
    Presence(Presence),
    /// An `agent/<id>/status` report.
    Status(Box<AgentStatus>),
    /// A sample or reply of `edge/<o>/<d>`, as it arrived: the state's
    /// [`Receiver`] decodes and checks it, as an agent's would.
    Sample {
        key: String,
        payload: Vec<u8>,
        via: Via,
    },
    /// A sample the feed could not decode (a status that is not one).
    Rejected { source: String, reason: String },
    /// Time passes (about once a second): staleness and the summary.
    Tick,
}

/// What changed, as printed by `--json` (one line each).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Change {
    AgentJoined {
        id: String,
    },
    AgentLeft {
        id: String,
    },
    /// No status from this agent for more than [`STALE_AFTER_MS`].
    AgentStale {
        id: String,
    },
    Status {
        #[serde(flatten)]
        status: Box<AgentStatus>,
    },
    Observation {
        #[serde(flatten)]
        obs: Observation,
        via: Via,
        /// `none` (plain), `verified` (signed, checked against the fleet's
        /// keys) or `unverified` (signed, no keys given to check it).
        signature: Signature,
        heuristic_s: Option<f64>,
        slowdown: Option<f64>,
    },
    Rejected {
        source: String,
        reason: String,
    },
    /// The fleet's map was loaded (the heuristic is known from now on).
    Map {
        name: String,
        nodes: usize,
        edges: usize,
    },
    /// The map named by the statuses could not be loaded: edges are shown without the heuristic.
    MapUnavailable {
        name: String,
        reason: String,
    },
    Summary(Summary),
}

/// What the monitor knows of an observation's signature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Signature {
    /// A plain (version-1 or -3) observation.
    None,
    /// Signed, and verified against the fleet's keys.
    Verified,
    /// Signed, but the monitor was given no fleet keys to verify it.
    Unverified,
}

/// Whether an agent's liveliness token is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Liveness {
    Alive,
    Left,
    /// A status arrived but no token was seen (yet).
    Unknown,
}

/// One agent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AgentView {
    pub id: String,
    pub liveness: Liveness,
    pub stale: bool,
    pub joined_at_ms: Option<u64>,
    pub left_at_ms: Option<u64>,
    pub last_status_ms: Option<u64>,
    /// First seen (token or status), monitor time.
    pub seen_at_ms: u64,
    pub status: Option<AgentStatus>,
}

impl AgentView {
    fn new(id: &str, at_ms: u64) -> AgentView {
        AgentView {
            id: id.to_string(),
            liveness: Liveness::Unknown,
            stale: false,
            joined_at_ms: None,
            left_at_ms: None,
            last_status_ms: None,
            seen_at_ms: at_ms,
            status: None,
        }
    }

    /// "alive", "stale", "left" or "unknown": what the views show.
    pub fn state_label(&self) -> &'static str {
        match (self.liveness, self.stale) {
            (Liveness::Left, _) => "left",
            (_, true) => "stale",
            (Liveness::Alive, false) => "alive",
            (Liveness::Unknown, false) => "unknown",
        }
    }

    fn should_be_stale(&self, now_ms: u64) -> bool {
        if self.liveness == Liveness::Left {
            return false;
        }
        let since = self
            .last_status_ms
            .or(self.joined_at_ms)
            .unwrap_or(self.seen_at_ms);
        now_ms.saturating_sub(since) > STALE_AFTER_MS
    }

    /// Where the robot is drawn on the map: its node, or a point along its
    /// current edge (progress estimated from the heuristic), in metres.
    pub fn xy(&self, map: &Map) -> Option<(f64, f64)> {
        let status = self.status.as_ref()?;
        match &status.position {
            Position::Node { node } => {
                let n = map.node(map.node_idx(node)?);
                Some((n.x, n.y))
            }
            Position::Edge {
                origin,
                dest,
                since,
            } => {
                let (oi, di) = (map.node_idx(origin)?, map.node_idx(dest)?);
                let (o, d) = (map.node(oi), map.node(di));
                let f = match map.edge_between(oi, di).map(|e| heuristic_s(map, e)) {
                    Some(h) if h > 0.0 => {
                        let elapsed =
                            status.mission_time.saturating_sub(*since) as f64 / NS_PER_S as f64;
                        (elapsed / h).clamp(0.05, 0.95)
                    }
                    _ => 0.5,
                };
                Some((o.x + f * (d.x - o.x), o.y + f * (d.y - o.y)))
            }
        }
    }
}

/// One observation as an edge remembers it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Seen {
    pub robot: String,
    pub seq: u64,
    /// Mission time the traversal ended (ns).
    pub finished_at: u64,
    pub travel_time_s: f64,
    /// Of it, the seconds the robot stood held (a person, an e-stop): the
    /// pass's own, not the floor's.
    pub held_s: f64,
    /// Monitor time it arrived.
    pub received_ms: u64,
    pub via: Via,
}

/// One directed edge and what the fleet saw of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EdgeView {
    pub origin: String,
    pub dest: String,
    /// Newest first (by `finished_at`), at most [`RECENT_PER_EDGE`].
    pub recent: Vec<Seen>,
    /// Distinct observations seen of this edge.
    pub total: u64,
    /// Length at [`NOMINAL_SPEED_MPS`], when the map is known.
    pub heuristic_s: Option<f64>,
}

impl EdgeView {
    fn new(origin: &str, dest: &str, heuristic_s: Option<f64>) -> EdgeView {
        EdgeView {
            origin: origin.into(),
            dest: dest.into(),
            recent: Vec::new(),
            total: 0,
            heuristic_s,
        }
    }

    /// Mean of the recent times driven (travel time less held time: a
    /// person in the aisle is not a slow floor), seconds.
    pub fn recent_mean_s(&self) -> Option<f64> {
        if self.recent.is_empty() {
            return None;
        }
        let driven = |s: &Seen| s.travel_time_s - s.held_s;
        Some(self.recent.iter().map(driven).sum::<f64>() / self.recent.len() as f64)
    }

    /// How far the fleet's recent knowledge is from the heuristic: mean recent
    /// time driven over the heuristic time (1 = as the distance says; a slow
    /// zone shows as 2, 3...).
    pub fn slowdown(&self) -> Option<f64> {
        match (self.recent_mean_s(), self.heuristic_s) {
            (Some(m), Some(h)) if h > 0.0 => Some(m / h),
            _ => None,
        }
    }

    fn insert(&mut self, obs: &Observation, via: Via, at_ms: u64) {
        self.total += 1;
        let seen = Seen {
            robot: obs.robot.clone(),
            seq: obs.seq,
            finished_at: obs.finished_at,
            travel_time_s: obs.travel_time_s,
            held_s: obs.held_s,
            received_ms: at_ms,
            via,
        };
        let pos = self
            .recent
            .iter()
            .position(|s| s.finished_at < seen.finished_at)
            .unwrap_or(self.recent.len());
        if pos < RECENT_PER_EDGE {
            self.recent.insert(pos, seen);
            self.recent.truncate(RECENT_PER_EDGE);
        }
    }
}

/// Mesh-wide figures, once a second in `--json` and in the mesh view.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Summary {
    pub agents_alive: usize,
    pub agents_stale: usize,
    pub agents_left: usize,
    /// Distinct observations the monitor has seen.
    pub observations: u64,
    /// New observations pushed per second, over the last few seconds.
    pub obs_per_s: f64,
    /// Sums of the agents' counters (newest status of each agent, left ones included).
    pub made: u64,
    pub received: u64,
    pub fetched: u64,
    pub fetches: u64,
    pub fetches_per_s: f64,
    pub queries_served: u64,
    /// Inputs the agents refused.
    pub rejected: u64,
    /// Samples the monitor itself refused.
    pub monitor_rejected: u64,
    /// The same, by reason (the protocol's reject labels).
    pub monitor_rejects: RejectCounts,
    /// How the monitor treats signatures: `plain`, `fleet-keys` or `unverified`.
    pub trust: &'static str,
    /// Signed observations seen that were not verified (no fleet keys given).
    pub unverified: u64,
    pub edges_observed: usize,
    /// The edge whose recent travel times are furthest above the heuristic.
    pub slowest_edge: Option<String>,
    pub slowest_slowdown: Option<f64>,
}

/// Node of `/api/map`.
#[derive(Debug, Clone, Serialize)]
pub struct MapNode {
    pub id: String,
    pub x: f64,
    pub y: f64,
    pub kind: ontology::NodeKind,
}

/// Edge of `/api/map`.
#[derive(Debug, Clone, Serialize)]
pub struct MapEdge {
    pub origin: String,
    pub dest: String,
    pub length: f64,
    pub heuristic_s: f64,
}

/// The map as the web page draws it.
#[derive(Debug, Clone, Serialize)]
pub struct MapSnapshot {
    pub name: String,
    /// `[min_x, min_y, max_x, max_y]`, metres.
    pub bounds: [f64; 4],
    pub nodes: Vec<MapNode>,
    pub edges: Vec<MapEdge>,
}

/// One agent in `/api/state`.
#[derive(Debug, Clone, Serialize)]
pub struct AgentSnapshot {
    pub state: &'static str,
    /// Drawing position in metres, when the map and the position are known.
    pub x: Option<f64>,
    pub y: Option<f64>,
    /// How the link to the robot's own stack is doing, in a line
    /// ([`link_line`]), for agents beside a real robot (`knowmesh nav2`).
    pub link: Option<String>,
    /// "clock +2.1 s" when its clock is off its peers' ([`clock_text`]).
    pub clock: Option<String>,
    #[serde(flatten)]
    pub view: AgentView,
}

/// One edge in `/api/state`.
#[derive(Debug, Clone, Serialize)]
pub struct EdgeSnapshot {
    pub slowdown: Option<f64>,
    pub recent_mean_s: Option<f64>,
    #[serde(flatten)]
    pub view: EdgeView,
}

/// Everything the faces show, as JSON (`/api/state`).
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    pub t_ms: u64,
    pub map: Option<String>,
    pub map_error: Option<String>,
    pub agents: Vec<AgentSnapshot>,
    pub edges: Vec<EdgeSnapshot>,
    /// Edges closed now, as the agents report them ([`FleetState::closed`]).
    pub closed: Vec<ClosedView>,
    pub summary: Summary,
}

/// An edge closed now, with the agents that report it so.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClosedView {
    #[serde(flatten)]
    pub edge: protocol::status::ClosedEdge,
    /// Agents whose newest status lists it.
    pub held_by: Vec<String>,
}

/// "p1>j_1_0 by ops until 14:03:07 UTC (pallet)": a closed edge.
pub fn closed_line(c: &ClosedView) -> String {
    let secs_of_day = (c.edge.until / 1_000_000_000) % 86_400;
    let why = if c.edge.why.is_empty() {
        String::new()
    } else {
        format!(" ({})", c.edge.why)
    };
    format!(
        "{}>{} by {}{} until {:02}:{:02}:{:02} UTC{why}",
        c.edge.origin,
        c.edge.dest,
        c.edge.by,
        match c.edge.issuer {
            protocol::closure::Issuer::Operator => "",
            protocol::closure::Issuer::Robot => " (learned)",
        },
        secs_of_day / 3600,
        secs_of_day / 60 % 60,
        secs_of_day % 60
    )
}

/// The fleet as seen so far.
#[derive(Debug, Default)]
pub struct FleetState {
    now_ms: u64,
    map: Option<Arc<Map>>,
    /// The map was given on the command line: statuses do not replace it.
    map_fixed: bool,
    map_tried: Option<String>,
    map_error: Option<String>,
    agents: BTreeMap<String, AgentView>,
    edges: BTreeMap<(String, String), EdgeView>,
    seen: HashSet<(String, u64)>,
    observations: u64,
    pushes: VecDeque<u64>,
    fetch_history: VecDeque<(u64, u64)>,
    monitor_rejected: u64,
    /// Decodes and checks peers' observations, as an agent does.
    receiver: Receiver,
    unverified: u64,
    summary: Summary,
}

/// A robot link's state in one line, as the faces show it (short enough for
/// an 80-column terminal): `nav2 pushing, pushed 14:03:07 UTC (3 ok, 0
/// unanswered), learned 12, cut 1`.
/// The state's reason, when it has one, follows in parentheses.
pub fn link_line(l: &RobotLinkStatus) -> String {
    let mut line = format!("{} {}", l.kind, l.state);
    if let Some(detail) = &l.detail {
        line.push_str(&format!(" ({detail})"));
    }
    if let Some(ms) = l.last_push_unix_ms {
        let secs_of_day = (ms / 1000) % 86_400;
        line.push_str(&format!(
            ", pushed {:02}:{:02}:{:02} UTC ({} ok, {} unanswered)",
            secs_of_day / 3600,
            secs_of_day / 60 % 60,
            secs_of_day % 60,
            l.pushes,
            l.push_failures
        ));
    } else if l.unacknowledged > 0 {
        line.push_str(&format!(
            ", {} pushes sent, none can be answered",
            l.unacknowledged
        ));
    } else if l.push_failures > 0 {
        line.push_str(&format!(", {} pushes unanswered", l.push_failures));
    }
    line.push_str(&format!(", learned {}, cut {}", l.learned, l.cut));
    if l.feedback_lost > 0 {
        line.push_str(&format!(", {} feedback lost", l.feedback_lost));
    }
    if l.odometry > 0 {
        line.push_str(&format!(", {} held by odometry", l.held_passes));
    } else if l.learned > 0 {
        line.push_str(", no odometry (holds count as driving)");
    }
    if l.bad_input > 0 {
        line.push_str(&format!(", {} bad ROS messages", l.bad_input));
    }
    if l.clock_skew > 0 {
        let off = l
            .clock_skew_s
            .map(|o| format!(" {o:+.1} s"))
            .unwrap_or_default();
        line.push_str(&format!(
            ", robot clock{off} off ({} by arrival)",
            l.clock_skew
        ));
    }
    line
}

/// An agent's clock offset from its peers' is shown from this far off (s):
/// hosts kept by chrony or NTP agree within milliseconds, and the estimate
/// carries the transport's delay.
pub const CLOCK_SHOWN_FROM_S: f64 = 0.5;

/// "clock +2.1 s" for an agent whose clock is [`CLOCK_SHOWN_FROM_S`] or
/// more off its peers' (its own estimate, `AgentStatus::clock_offset_s`).
pub fn clock_text(s: &AgentStatus) -> Option<String> {
    s.clock_offset_s
        .filter(|o| o.abs() >= CLOCK_SHOWN_FROM_S)
        .map(|o| format!("clock {o:+.1} s"))
}

/// Distance-heuristic time of edge `e`: length at the nominal speed (or the
/// edge's speed limit when lower).
pub fn heuristic_s(map: &Map, e: ontology::EdgeIdx) -> f64 {
    let edge = map.edge(e);
    let v = edge
        .speed_limit
        .map_or(NOMINAL_SPEED_MPS, |l| l.min(NOMINAL_SPEED_MPS));
    edge.length / v
}

impl FleetState {
    /// An empty state; `map` fixes the map (else it is taken from the
    /// statuses); `trust` says how observations' signatures are treated.
    pub fn new(map: Option<Arc<Map>>, trust: Trust) -> FleetState {
        FleetState {
            map_fixed: map.is_some(),
            map,
            receiver: Receiver::new(trust),
            ..Default::default()
        }
    }

    pub fn now_ms(&self) -> u64 {
        self.now_ms
    }
    pub fn map(&self) -> Option<&Arc<Map>> {
        self.map.as_ref()
    }
    pub fn map_error(&self) -> Option<&str> {
        self.map_error.as_deref()
    }
    /// Agents by id.
    pub fn agents(&self) -> impl Iterator<Item = &AgentView> {
        self.agents.values()
    }

    /// Edges closed now, as the newest statuses of the agents not gone say
    /// (each agent lists what it holds; one closure is shown once, with who
    /// holds it).
    pub fn closed(&self) -> Vec<ClosedView> {
        let mut by_key: BTreeMap<(String, String, String), ClosedView> = BTreeMap::new();
        for a in self.agents.values().filter(|a| a.state_label() != "left") {
            let Some(st) = &a.status else { continue };
            for c in &st.closed {
                by_key
                    .entry((c.origin.clone(), c.dest.clone(), c.by.clone()))
                    .or_insert_with(|| ClosedView {
                        edge: c.clone(),
                        held_by: Vec::new(),
                    })
                    .held_by
                    .push(a.id.clone());
            }
        }
        by_key.into_values().collect()
    }
    pub fn agent(&self, id: &str) -> Option<&AgentView> {
        self.agents.get(id)
    }
    /// Observed edges, by (origin, dest).
    pub fn edges(&self) -> impl Iterator<Item = &EdgeView> {
        self.edges.values()
    }
    pub fn edge(&self, origin: &str, dest: &str) -> Option<&EdgeView> {
        self.edges.get(&(origin.to_string(), dest.to_string()))
    }
    /// Observed edges, slowest (vs the heuristic) first, then by count.
    pub fn edges_by_slowdown(&self) -> Vec<&EdgeView> {
        let mut v: Vec<&EdgeView> = self.edges.values().collect();
        v.sort_by(|a, b| {
            let (sa, sb) = (
                a.slowdown().unwrap_or(f64::NEG_INFINITY),
                b.slowdown().unwrap_or(f64::NEG_INFINITY),
            );
            sb.total_cmp(&sa).then(b.total.cmp(&a.total))
        });
        v
    }
    /// The summary as of the last input.
    pub fn summary(&self) -> &Summary {
        &self.summary
    }

    /// Applies one input at monitor time `at_ms`; returns what changed.
    /// Time never goes backwards: an earlier `at_ms` counts as the latest seen.
    pub fn apply(&mut self, at_ms: u64, input: Input) -> Vec<Change> {
        self.now_ms = self.now_ms.max(at_ms);
        let now = self.now_ms;
        let mut out = Vec::new();
        match input {
            Input::Presence(Presence::Joined(id)) => {
                if let Some(a) = self.agent_mut(&id, now) {
                    if a.liveness != Liveness::Alive {
                        a.liveness = Liveness::Alive;
                        a.joined_at_ms = Some(now);
                        a.left_at_ms = None;
                        a.stale = a.should_be_stale(now);
                        out.push(Change::AgentJoined { id });
                    }
                }
            }
            Input::Presence(Presence::Left(id)) => {
                if let Some(a) = self.agents.get_mut(&id) {
                    if a.liveness != Liveness::Left {
                        a.liveness = Liveness::Left;
                        a.left_at_ms = Some(now);
                        a.stale = false;
                        out.push(Change::AgentLeft { id });
                    }
                }
            }
            Input::Status(status) => {
                self.maybe_load_map(&status.map, &mut out);
                if let Some(a) = self.agent_mut(&status.id, now) {
                    a.last_status_ms = Some(now);
                    a.stale = false;
                    a.status = Some((*status).clone());
                    out.push(Change::Status { status });
                }
            }
            Input::Sample { key, payload, via } => self.receive(&key, &payload, via, now, &mut out),
            Input::Rejected { source, reason } => {
                self.monitor_rejected += 1;
                out.push(Change::Rejected { source, reason });
            }
            Input::Tick => {
                for a in self.agents.values_mut() {
                    let stale = a.should_be_stale(now);
                    if stale && !a.stale {
                        out.push(Change::AgentStale { id: a.id.clone() });
                    }
                    a.stale = stale;
                }
                self.refresh_summary();
                let fetches = self.summary.fetches;
                self.fetch_history.push_back((now, fetches));
                while self.fetch_history.len() > 2
                    && self
                        .fetch_history
                        .front()
                        .is_some_and(|(t, _)| now - t > RATE_WINDOW_MS)
                {
                    self.fetch_history.pop_front();
                }
                self.refresh_summary();
                out.push(Change::Summary(self.summary.clone()));
                return out;
            }
        }
        self.refresh_summary();
        out
    }

    fn agent_mut(&mut self, id: &str, now: u64) -> Option<&mut AgentView> {
        if !self.agents.contains_key(id) {
            if self.agents.len() >= MAX_AGENTS {
                return None;
            }
            self.agents.insert(id.to_string(), AgentView::new(id, now));
        }
        self.agents.get_mut(id)
    }

    fn maybe_load_map(&mut self, name: &str, out: &mut Vec<Change>) {
        if self.map_fixed || self.map_tried.as_deref() == Some(name) {
            return;
        }
        if self.map.as_ref().is_some_and(|m| m.name() == name) {
            return;
        }
        self.map_tried = Some(name.to_string());
        match ontology::map::load(name) {
            Ok(map) => {
                out.push(Change::Map {
                    name: map.name().to_string(),
                    nodes: map.node_count(),
                    edges: map.edge_count(),
                });
                self.set_map(Arc::new(map));
            }
            Err(e) => {
                let reason = e.to_string();
                self.map_error = Some(format!("map {name:?}: {reason}"));
                out.push(Change::MapUnavailable {
                    name: name.to_string(),
                    reason,
                });
            }
        }
    }

    fn set_map(&mut self, map: Arc<Map>) {
        for edge in self.edges.values_mut() {
            edge.heuristic_s = map
                .edge_idx(&edge.origin, &edge.dest)
                .map(|e| heuristic_s(&map, e));
        }
        self.map_error = None;
        self.map = Some(map);
    }

    /// Checks a sample through the receiver (against the map once it is
    /// known) and takes what passes.
    fn receive(&mut self, key: &str, payload: &[u8], via: Via, now: u64, out: &mut Vec<Change>) {
        let source = match via {
            Via::Push => "push",
            Via::Fetch => "fetch",
        };
        let checked = self.receiver.check(key, payload, self.map.as_deref(), None);
        let received = match checked {
            Ok(r) => r,
            Err(reject) => {
                self.receiver.reject(source, &reject);
                self.monitor_rejected += 1;
                out.push(Change::Rejected {
                    source: source.into(),
                    reason: reject.to_string(),
                });
                return;
            }
        };
        let signature = match (received.signature, received.verified) {
            (None, _) => Signature::None,
            (Some(_), true) => Signature::Verified,
            (Some(_), false) => Signature::Unverified,
        };
        let heuristic = match (&self.map, received.edge) {
            (Some(map), Some(e)) => Some(heuristic_s(map, e)),
            _ => None,
        };
        let obs = received.observation.to_owned();
        self.observe(obs, via, signature, heuristic, now, out);
    }

    fn observe(
        &mut self,
        obs: Observation,
        via: Via,
        signature: Signature,
        heuristic: Option<f64>,
        now: u64,
        out: &mut Vec<Change>,
    ) {
        let id = (obs.robot.clone(), obs.seq);
        if self.seen.contains(&id) {
            return;
        }
        if self.seen.len() >= MAX_SEEN {
            self.seen.clear();
        }
        let key = (obs.origin.clone(), obs.dest.clone());
        if !self.edges.contains_key(&key) {
            if self.map.is_none() && self.edges.len() >= MAX_EDGES_WITHOUT_MAP {
                return;
            }
            self.edges.insert(
                key.clone(),
                EdgeView::new(&obs.origin, &obs.dest, heuristic),
            );
        }
        self.seen.insert(id);
        self.observations += 1;
        if signature == Signature::Unverified {
            self.unverified += 1;
        }
        if via == Via::Push {
            self.pushes.push_back(now);
        }
        let edge = self.edges.get_mut(&key).expect("inserted above");
        edge.insert(&obs, via, now);
        let slowdown = edge.slowdown();
        out.push(Change::Observation {
            obs,
            via,
            signature,
            heuristic_s: heuristic,
            slowdown,
        });
    }

    fn refresh_summary(&mut self) {
        let now = self.now_ms;
        while self
            .pushes
            .front()
            .is_some_and(|t| now - t > RATE_WINDOW_MS)
        {
            self.pushes.pop_front();
        }
        let mut s = Summary {
            observations: self.observations,
            monitor_rejected: self.monitor_rejected,
            monitor_rejects: self.receiver.counts().clone(),
            trust: self.receiver.trust().name(),
            unverified: self.unverified,
            ..Default::default()
        };
        let mut total = Counters::default();
        for a in self.agents.values() {
            match a.state_label() {
                "alive" => s.agents_alive += 1,
                "stale" => s.agents_stale += 1,
                "left" => s.agents_left += 1,
                _ => {}
            }
            if let Some(st) = &a.status {
                let c = &st.counters;
                total.made += c.made;
                total.received += c.received;
                total.fetched += c.fetched;
                total.rejected += c.rejected;
                total.fetches += c.fetches;
                total.queries_served += c.queries_served;
            }
        }
        s.made = total.made;
        s.received = total.received;
        s.fetched = total.fetched;
        s.rejected = total.rejected;
        s.fetches = total.fetches;
        s.queries_served = total.queries_served;
        // Rates over what the window holds, but over no less than a second
        // (a burst in the first instant is not a rate of thousands).
        let span_s = (now.min(RATE_WINDOW_MS) as f64 / 1000.0).max(1.0);
        s.obs_per_s = self.pushes.len() as f64 / span_s;
        if let (Some(&(t0, f0)), Some(&(t1, f1))) =
            (self.fetch_history.front(), self.fetch_history.back())
        {
            if t1 > t0 {
                s.fetches_per_s = f1.saturating_sub(f0) as f64 / ((t1 - t0) as f64 / 1000.0);
            }
        }
        s.edges_observed = self.edges.len();
        if let Some(e) = self
            .edges_by_slowdown()
            .into_iter()
            .find(|e| e.slowdown().is_some())
        {
            s.slowest_edge = Some(format!("{}->{}", e.origin, e.dest));
            s.slowest_slowdown = e.slowdown();
        }
        self.summary = s;
    }

    /// Everything, for `/api/state`.
    pub fn snapshot(&self) -> Snapshot {
        let agents = self
            .agents
            .values()
            .map(|a| {
                let xy = self.map.as_ref().and_then(|m| a.xy(m));
                AgentSnapshot {
                    state: a.state_label(),
                    x: xy.map(|p| p.0),
                    y: xy.map(|p| p.1),
                    link: a
                        .status
                        .as_ref()
                        .and_then(|s| s.robot_link.as_ref())
                        .map(link_line),
                    clock: a.status.as_ref().and_then(clock_text),
                    view: a.clone(),
                }
            })
            .collect();
        let edges = self
            .edges
            .values()
            .map(|e| EdgeSnapshot {
                slowdown: e.slowdown(),
                recent_mean_s: e.recent_mean_s(),
                view: e.clone(),
            })
            .collect();
        Snapshot {
            t_ms: self.now_ms,
            map: self.map.as_ref().map(|m| m.name().to_string()),
            map_error: self.map_error.clone(),
            agents,
            edges,
            closed: self.closed(),
            summary: self.summary.clone(),
        }
    }

    /// The map, for `/api/map` (`None` while unknown).
    pub fn map_snapshot(&self) -> Option<MapSnapshot> {
        let map = self.map.as_ref()?;
        let (a, b, c, d) = map.bounds();
        Some(MapSnapshot {
            name: map.name().to_string(),
            bounds: [a, b, c, d],
            nodes: map
                .nodes()
                .iter()
                .map(|n| MapNode {
                    id: n.id.clone(),
                    x: n.x,
                    y: n.y,
                    kind: n.kind,
                })
                .collect(),
            edges: (0..map.edge_count() as u32)
                .map(|e| {
                    let (o, d) = map.edge_ids(e);
                    MapEdge {
                        origin: o.to_string(),
                        dest: d.to_string(),
                        length: map.edge(e).length,
                        heuristic_s: heuristic_s(map, e),
                    }
                })
                .collect(),
        })
    }
}

#[cfg(test)]
pub(crate) mod tests;
