//! The robot port: the one way a robot of any kind drives its agent.
//!
//! The simulator ([`crate::sim`]), a real robot's stack
//! ([`crate::robot::RobotLink`]) and a Nav2 robot (`knowmesh nav2`) tell
//! their agent through a [`RobotPort`] what the robot did (entered an edge,
//! left it, stands at a node) and what it is doing (its route, battery,
//! tasks, the link to its stack), and read through it what the agent knows
//! (estimates, plans). The node's brain and status lie behind it: a robot
//! cannot move its position without the event that moves it, nor record a
//! traversal that does not last.
//!
//! ```no_run
//! # async fn demo(node: &knowmesh_agent::node::AgentNode) -> anyhow::Result<()> {
//! let port = node.robot();
//! let (from, to) = (0, 3);
//! let plan = port.plan(from, to).await?; // fetches what is missing first
//! for &edge in &plan.path.edges {
//!     let entered = node.now();
//!     port.entered(edge, entered);
//!     // ... the robot drives ...
//!     port.left(edge, entered, node.now()).await?; // committed, then published
//! }
//! # Ok(()) }
//! ```

use estimator::Estimate;
use ontology::{EdgeIdx, MissionTime, NodeIdx, Observation, NS_PER_S};
use protocol::status::{Position, RobotLinkStatus};

use crate::brain::Plan;
use crate::node::AgentNode;

/// What a robot reports of itself beyond where it is and where it goes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotReport {
    /// Battery state of charge in [0, 1], when known.
    pub battery_soc: Option<f64>,
    pub tasks_done: u64,
    pub tasks_total: u64,
    /// Sum of the travel times of its traversals, seconds.
    pub actual_cost_s: f64,
    /// True once its task list is done.
    pub done: bool,
    /// The link to a real robot's stack, as it is.
    pub link: Option<RobotLinkStatus>,
}

/// A traversal the port refuses to record.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error(
        "left edge {origin} -> {dest} at {left_at} ns, not after it was entered at \
         {entered_at} ns: a traversal lasts (a clock stepped back?); not recorded"
    )]
    NotAfter {
        origin: String,
        dest: String,
        entered_at: MissionTime,
        left_at: MissionTime,
    },
    #[error("edge {edge} is not in map {map}")]
    NoEdge { edge: EdgeIdx, map: String },
    #[error(
        "held {held_s} s on {origin} -> {dest}: a held time is at least 0 and less than \
         the pass's {travel_time_s} s"
    )]
    Held {
        origin: String,
        dest: String,
        held_s: f64,
        travel_time_s: f64,
    },
    #[error(transparent)]
    Record(#[from] anyhow::Error),
}

/// A robot's handle on its agent ([`AgentNode::robot`]).
#[derive(Clone, Copy)]
pub struct RobotPort<'a> {
    pub(crate) node: &'a AgentNode,
}

impl RobotPort<'_> {
    /// The robot entered `edge` at `at` (fleet time).
    pub fn entered(&self, edge: EdgeIdx, at: MissionTime) {
        let (o, d) = self.node.map().edge_ids(edge);
        self.node.view().position = Position::Edge {
            origin: o.to_string(),
            dest: d.to_string(),
            since: at,
        };
    }

    /// The robot left `edge`, entered at `entered_at`, at `left_at`: the
    /// traversal is committed to the store, then published, and returned;
    /// the robot stands at the edge's end. One that does not last is
    /// refused ([`PortError::NotAfter`]), and nothing changes.
    pub async fn left(
        &self,
        edge: EdgeIdx,
        entered_at: MissionTime,
        left_at: MissionTime,
    ) -> Result<Observation, PortError> {
        self.left_held(edge, entered_at, left_at, 0.0).await
    }

    /// [`Self::left`] of a pass on which the robot stood still for `held_s`
    /// seconds (a person in the aisle, an e-stop, an operator's pause, as
    /// its own motion showed): the fleet learns the floor from the rest.
    /// A held time that is not finite, is negative or is not less than the
    /// pass is refused ([`PortError::Held`]), and nothing changes.
    pub async fn left_held(
        &self,
        edge: EdgeIdx,
        entered_at: MissionTime,
        left_at: MissionTime,
        held_s: f64,
    ) -> Result<Observation, PortError> {
        let map = self.node.map();
        if edge as usize >= map.edge_count() {
            return Err(PortError::NoEdge {
                edge,
                map: map.name().to_string(),
            });
        }
        let (o, d) = map.edge_ids(edge);
        if left_at <= entered_at {
            return Err(PortError::NotAfter {
                origin: o.to_string(),
                dest: d.to_string(),
                entered_at,
                left_at,
            });
        }
        let travel_time_s = (left_at - entered_at) as f64 / NS_PER_S as f64;
        if !(held_s >= 0.0 && held_s < travel_time_s) {
            return Err(PortError::Held {
                origin: o.to_string(),
                dest: d.to_string(),
                held_s,
                travel_time_s,
            });
        }
        let obs = self
            .node
            .record(edge, entered_at, left_at, travel_time_s, held_s)
            .await?;
        // Driven whole: a closure robots learned on it is over.
        let passed = self
            .node
            .brain()
            .robot_passed(edge, left_at)
            .map_err(anyhow::Error::from)?;
        self.node
            .publish_closures(passed.into_iter().collect())
            .await;
        let mut v = self.node.view();
        v.position = Position::Node {
            node: d.to_string(),
        };
        v.report.actual_cost_s += travel_time_s;
        Ok(obs)
    }

    /// The robot was stopped on `edge` at `at` (its goal aborted or
    /// rerouted there, `why`): the fleet hears of it, and closes the edge
    /// for a while when robots keep being stopped there (see
    /// [`crate::brain::Brain::robot_stopped`]).
    pub async fn stopped(&self, edge: EdgeIdx, at: MissionTime, why: &str) -> anyhow::Result<()> {
        let issued = self.node.brain().robot_stopped(edge, at, why)?;
        self.node.publish_closures(issued).await;
        Ok(())
    }

    /// The edge closed at `at` (if any) and by what, as the agent knows.
    pub fn closed(&self, edge: EdgeIdx, at: MissionTime) -> Option<protocol::closure::Closure> {
        self.node.brain().closed(edge, at).cloned()
    }

    /// Every edge of the map closed at `at`, in edge order.
    pub fn closed_edges(&self, at: MissionTime) -> Vec<EdgeIdx> {
        self.node.brain().closed_edges(at)
    }

    /// The robot stands at `node` (its start, a goal reached, a stop).
    pub fn at_node(&self, node: NodeIdx) {
        self.node.view().position = Position::Node {
            node: self.node.map().node(node).id.clone(),
        };
    }

    /// Where the robot is, as its agent reports it.
    pub fn position(&self) -> Position {
        self.node.view().position.clone()
    }

    /// The robot follows `route` (node indices, the goal last), chosen by
    /// its own stack: shown without an estimate.
    pub fn follow(&self, route: &[NodeIdx]) {
        let map = self.node.map();
        let mut v = self.node.view();
        v.route.path = route.iter().map(|&n| map.node(n).id.clone()).collect();
        v.route.task = v.route.path.last().cloned();
        v.route.estimated_s = None;
        v.route.eta = None;
    }

    /// The robot follows `plan` to `goal`: shown with its estimated cost
    /// and its ETA interval.
    pub fn show_plan(&self, goal: NodeIdx, plan: &Plan) {
        let map = self.node.map();
        let mut v = self.node.view();
        v.route.task = Some(map.node(goal).id.clone());
        v.route.path = plan
            .path
            .nodes
            .iter()
            .map(|&n| map.node(n).id.clone())
            .collect();
        v.route.estimated_s = Some(plan.path.total);
        v.route.eta = Some((plan.eta.p10_s, plan.eta.p90_s));
    }

    /// The robot has no route (its tasks are done, or it stopped).
    pub fn clear_route(&self) {
        self.node.view().route = Default::default();
    }

    /// Updates what the robot reports of itself.
    pub fn report(&self, update: impl FnOnce(&mut RobotReport)) {
        update(&mut self.node.view().report);
    }

    /// What the robot reports of itself now.
    pub fn reported(&self) -> RobotReport {
        self.node.view().report.clone()
    }

    /// The agent's estimate of `edge` for this robot, departing at `at`.
    pub fn estimate(&self, edge: EdgeIdx, at: MissionTime) -> Estimate {
        self.node.brain().estimate(edge, at)
    }

    /// The agent's estimate of every edge of the map, departing at `at`,
    /// in edge order (one lock for all).
    pub fn estimate_all(&self, at: MissionTime) -> Vec<Estimate> {
        let n = self.node.map().edge_count();
        let mut brain = self.node.brain();
        (0..n as EdgeIdx).map(|e| brain.estimate(e, at)).collect()
    }

    /// A number that changes whenever the agent learns something (an
    /// observation made, pushed or fetched; a closure, an opening, a stop):
    /// estimates that were computed at the same version moved since only
    /// with time.
    pub fn knowledge_version(&self) -> u64 {
        let brain = self.node.brain();
        let c = brain.counters();
        c.made + c.received + c.fetched + brain.closures().len() as u64
    }

    /// Fetches what is missing from the mesh, then plans `from -> to`
    /// departing now and shows the plan.
    pub async fn plan(&self, from: NodeIdx, to: NodeIdx) -> anyhow::Result<Plan> {
        self.node.fetch_missing().await?;
        self.replan(from, to)
    }

    /// Plans `from -> to` departing now on what the agent holds (no fetch),
    /// and shows the plan.
    pub fn replan(&self, from: NodeIdx, to: NodeIdx) -> anyhow::Result<Plan> {
        let plan = self.node.plan(from, to)?;
        self.show_plan(to, &plan);
        Ok(plan)
    }
}
