//! The library API for a real robot's stack (no simulator).
//!
//! A navigation stack tells the agent when its robot enters and leaves an
//! edge and asks it for plans; the agent measures the traversal on the
//! mission clock, commits it, publishes it on the same keys as a simulated
//! agent, and plans on the fleet's estimates.
//!
//! ```no_run
//! # async fn demo(opts: knowmesh::node::NodeOptions) -> anyhow::Result<()> {
//! use knowmesh::robot::RobotLink;
//! let link = RobotLink::start(opts).await?;
//! let plan = link.plan("p1", "p4").await?;          // fetches what is missing first
//! for w in plan.path.nodes.windows(2) {
//!     let (o, d) = (link.node_id(w[0]), link.node_id(w[1]));
//!     link.entered_edge(&o, &d)?;
//!     // ... the robot drives ...
//!     link.left_edge(&o, &d).await?;                 // committed, then published
//! }
//! link.shutdown().await;
//! # Ok(()) }
//! ```

use std::sync::Mutex;

use anyhow::{anyhow, Result};
use ontology::{EdgeIdx, MissionTime, NodeIdx, Observation};

use crate::brain::Plan;
use crate::node::{AgentNode, NodeOptions};

/// A real robot's link to the mesh.
pub struct RobotLink {
    node: AgentNode,
    current: Mutex<Option<(EdgeIdx, MissionTime)>>,
}

impl RobotLink {
    /// Starts the agent node (store, presence, queryables, subscriber).
    pub async fn start(opts: NodeOptions) -> Result<RobotLink> {
        let node = AgentNode::start(opts).await?;
        node.catch_up().await?;
        Ok(RobotLink {
            node,
            current: Mutex::new(None),
        })
    }

    /// The node underneath (status, brain, mesh).
    pub fn node(&self) -> &AgentNode {
        &self.node
    }

    /// The id of a node index (for walking a plan).
    pub fn node_id(&self, n: NodeIdx) -> String {
        self.node.map().node(n).id.clone()
    }

    fn edge(&self, origin: &str, dest: &str) -> Result<EdgeIdx> {
        self.node.map().edge_idx(origin, dest).ok_or_else(|| {
            anyhow!(
                "no edge {origin} -> {dest} in map {}",
                self.node.map().name()
            )
        })
    }

    /// The robot started driving `origin -> dest` now.
    pub fn entered_edge(&self, origin: &str, dest: &str) -> Result<()> {
        let e = self.edge(origin, dest)?;
        *self.current.lock().unwrap_or_else(|p| p.into_inner()) = Some((e, self.node.now()));
        self.node.view().position = mesh::status::Position::Edge {
            origin: origin.into(),
            dest: dest.into(),
            since: self.node.now(),
        };
        Ok(())
    }

    /// The robot reached `dest`: records the traversal (committed before
    /// this returns), publishes it, and returns it.
    pub async fn left_edge(&self, origin: &str, dest: &str) -> Result<Observation> {
        let e = self.edge(origin, dest)?;
        let entered = self
            .current
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        let started = match entered {
            Some((ce, t)) if ce == e => t,
            _ => return Err(anyhow!("left edge {origin} -> {dest} without entering it")),
        };
        let finished = self.node.now().max(started + 1);
        let tt = Observation::measured_s(started, finished);
        let obs = self.node.record(e, started, finished, tt).await?;
        self.node.view().position = mesh::status::Position::Node { node: dest.into() };
        Ok(obs)
    }

    /// Fetches what is missing, then plans `from -> to` departing now.
    pub async fn plan(&self, from: &str, to: &str) -> Result<Plan> {
        let map = self.node.map().clone();
        let f = map
            .node_idx(from)
            .ok_or_else(|| anyhow!("no node {from:?} in map {}", map.name()))?;
        let t = map
            .node_idx(to)
            .ok_or_else(|| anyhow!("no node {to:?} in map {}", map.name()))?;
        self.node.fetch_missing().await?;
        self.node.plan(f, t)
    }

    /// Stops cleanly: flush, undeclare, close.
    pub async fn shutdown(self) {
        self.node.shutdown().await;
    }
}
