//! `agent/<id>/status`: what an agent reports about once a second (JSON).

use serde::{Deserialize, Serialize};

/// Where the robot is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Position {
    /// Standing at a node.
    Node { node: String },
    /// Driving an edge, started at mission time `since` (ns).
    Edge {
        origin: String,
        dest: String,
        since: u64,
    },
}

/// Counters an agent keeps about its share of the mesh.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Observations this agent's robot made.
    pub made: u64,
    /// Peers' observations received by push and stored (new ones only).
    pub received: u64,
    /// Peers' observations obtained by fetch queries and stored (new ones only).
    pub fetched: u64,
    /// Samples and replies refused (undecodable, invalid, not in the map...).
    pub rejected: u64,
    /// Fetch queries sent.
    pub fetches: u64,
    /// Queries this agent answered.
    pub queries_served: u64,
    /// Closures and openings of edges taken from peers (new ones only).
    #[serde(default)]
    pub closures: u64,
}

/// An edge closed now, as an agent's status reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedEdge {
    pub origin: String,
    pub dest: String,
    /// Who closed it (an operator or a robot), and why.
    pub by: String,
    pub issuer: crate::closure::Issuer,
    pub why: String,
    /// Until when (fleet time, ns).
    pub until: u64,
}

/// Edges listed at most in one status (the rest are counted in
/// `closed_count`).
pub const MAX_CLOSED_LISTED: usize = 64;

/// The JSON payload of `agent/<id>/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentStatus {
    pub id: String,
    /// Mission time of this report (ns).
    pub mission_time: u64,
    pub map: String,
    pub estimator: String,
    pub sharing: bool,
    pub position: Position,
    /// Battery state of charge in [0, 1], when the robot is simulated.
    pub battery_soc: Option<f64>,
    /// Current task: the port the robot is heading to.
    pub task: Option<String>,
    /// Planned path (node ids) of the current task.
    pub path: Vec<String>,
    /// Estimated cost of the planned path, seconds.
    pub path_estimated_s: Option<f64>,
    /// The planned path's ETA interval: the robot's driving time to the
    /// goal (its edges' travel times; waits such as a battery swap not
    /// included) is at least `p10` and at most `p90` seconds, 9 times in 10
    /// each (calibrated against its own past trips).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_eta_p10_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_eta_p90_s: Option<f64>,
    pub tasks_done: u64,
    pub tasks_total: u64,
    /// Sum of the actual travel times of completed tasks, seconds.
    pub actual_cost_s: f64,
    /// Observations in the agent's store.
    pub stored: u64,
    pub counters: Counters,
    /// Inputs refused, by reason (the receiver's labels: `decode`,
    /// `version`, `invalid`, `key`, `key_mismatch`, `unknown_edge`,
    /// `future`, `impersonation`, `signature`).
    #[serde(default)]
    pub rejects: crate::receive::RejectCounts,
    /// True once the agent has finished its task list.
    pub done: bool,
    /// Edges closed now, as this agent knows (at most [`MAX_CLOSED_LISTED`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub closed: Vec<ClosedEdge>,
    /// How many edges are closed now (the list may be cut short).
    #[serde(default)]
    pub closed_count: u64,
    /// This agent's clock minus the median of its peers' clocks, wall
    /// seconds, as estimated from their pushes (`crate::clocks`); `None`
    /// until a peer was heard. A host whose clock is off shows here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_offset_s: Option<f64>,
    /// The link to a real robot's stack, when the robot is one (`knowmesh nav2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_link: Option<RobotLinkStatus>,
}

/// Where an agent's link to a robot's navigation stack stands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    /// No route server seen.
    #[default]
    Waiting,
    Connected,
    /// A push is on its way.
    Pushing,
    /// The server speaks another type (another ROS distribution or Nav2
    /// version): nothing is pushed.
    WrongHash,
    /// The robot's routes are not this agent's graph: nothing is learned
    /// or pushed.
    WrongGraph,
}

impl LinkState {
    /// Whether the link can push (a working link), as opposed to one that
    /// waits or one that refused its server or its robot.
    pub fn is_working(self) -> bool {
        matches!(self, LinkState::Connected | LinkState::Pushing)
    }
    /// Whether the link stopped for a cause an operator must fix.
    pub fn is_refused(self) -> bool {
        matches!(self, LinkState::WrongHash | LinkState::WrongGraph)
    }
}

impl std::fmt::Display for LinkState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LinkState::Waiting => "waiting",
            LinkState::Connected => "connected",
            LinkState::Pushing => "pushing",
            LinkState::WrongHash => "wrong hash",
            LinkState::WrongGraph => "wrong graph",
        })
    }
}

/// How an agent's link to a real robot's navigation stack is doing.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotLinkStatus {
    /// What the robot runs: `nav2`.
    pub kind: String,
    pub state: LinkState,
    /// Why, for the states that need one, in a line.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// UNIX time (ms) of the last push the server answered.
    #[serde(default)]
    pub last_push_unix_ms: Option<u64>,
    /// Pushes answered, and the edge costs they carried.
    pub pushes: u64,
    pub edges_pushed: u64,
    /// Pushes that got no answer (retried).
    pub push_failures: u64,
    /// Pushes sent where no answer can come back (a Fast DDS robot behind
    /// zenoh-bridge-ros2dds): repeated by the periodic full push.
    #[serde(default)]
    pub unacknowledged: u64,
    /// Edges the robot completed and the agent recorded.
    pub learned: u64,
    /// Edges cut short (reroute, cancel, abort, new goal): not observations.
    pub cut: u64,
    /// ROS messages refused (undecodable, no attachment, ids not in the graph).
    pub bad_input: u64,
    /// Route-tracking feedback messages the robot sent that never arrived
    /// (gaps in rmw_zenoh's sequence numbers: it publishes with zenoh's
    /// `Drop`, so an overloaded host or network loses some). Each cuts the
    /// edge the robot was on and hides the one it entered: up to two
    /// passes not learned. Not seen through zenoh-bridge-ros2dds.
    #[serde(default)]
    pub feedback_lost: u64,
    /// ROS messages whose source stamp lay further than the link's bound
    /// from their arrival (the robot's clock is off): timed by arrival.
    #[serde(default)]
    pub clock_skew: u64,
    /// The last such offset, stamp minus arrival, in seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_skew_s: Option<f64>,
    /// The robot's odometry samples taken (0: none arrive, or the link reads
    /// none): without them, the time a robot stands held is not measured
    /// and counts as driving.
    #[serde(default)]
    pub odometry: u64,
    /// Edges learned with a held time measured from the odometry.
    #[serde(default)]
    pub held_passes: u64,
}

impl AgentStatus {
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }
    pub fn from_json(bytes: &[u8]) -> Option<AgentStatus> {
        if bytes.len() > 64 * 1024 {
            return None;
        }
        serde_json::from_slice(bytes).ok()
    }
}

/// Why a status sample was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StatusError {
    #[error("{key}: not a status (JSON) payload")]
    NotJson { key: String },
    #[error("key {key:?} disagrees with status id {id:?}")]
    KeyMismatch { key: String, id: String },
}

impl AgentStatus {
    /// Decodes an `agent/<id>/status` sample: JSON whose id agrees with the key.
    pub fn decode(key: &str, payload: &[u8]) -> Result<AgentStatus, StatusError> {
        let shown = || key.chars().take(128).collect::<String>();
        let status =
            AgentStatus::from_json(payload).ok_or_else(|| StatusError::NotJson { key: shown() })?;
        if crate::keys::status_key(&status.id) != key {
            return Err(StatusError::KeyMismatch {
                key: shown(),
                id: status.id,
            });
        }
        Ok(status)
    }
}
