//! The library API for a real robot's stack (no simulator).
//!
//! A navigation stack tells the agent when its robot enters and leaves an
//! edge and asks it for plans; the agent times the traversal in UNIX time
//! (its length on the monotonic clock, so that a step of the system clock
//! mid-edge cannot distort it), commits it, publishes it on the same keys
//! as a simulated agent, and plans on the fleet's estimates.
//!
//! ```no_run
//! # async fn demo(opts: knowmesh_agent::node::NodeOptions) -> anyhow::Result<()> {
//! use knowmesh_agent::robot::RobotLink;
//! let link = RobotLink::start(opts).await?;
//! let plan = link.plan("p1", "p4").await?;          // fetches what is missing first
//! println!("ETA {:.0} s, p10-p90 {:.0}-{:.0} s", plan.eta.mean_s, plan.eta.p10_s, plan.eta.p90_s);
//! for w in plan.path.nodes.windows(2) {
//!     let (o, d) = (link.node_id(w[0]), link.node_id(w[1]));
//!     link.entered_edge(&o, &d)?;
//!     // ... the robot drives; a person steps into the aisle, it stands 4 s ...
//!     link.held(std::time::Duration::from_secs(4))?; // the pass's own, not the floor's
//!     link.left_edge(&o, &d).await?;                 // committed, then published
//! }
//! link.shutdown().await;
//! # Ok(()) }
//! ```

use std::sync::Mutex;
use std::time::Instant;

use anyhow::{anyhow, bail, Result};
use ontology::{EdgeIdx, MissionTime, NodeIdx, Observation};

use crate::brain::Plan;
use crate::node::{AgentNode, NodeOptions};

/// A real robot's link to the mesh.
pub struct RobotLink {
    node: AgentNode,
    /// The edge being driven, entered at that fleet time and that instant.
    current: Mutex<Option<Driving>>,
}

/// The edge a robot is on.
#[derive(Debug, Clone, Copy)]
struct Driving {
    edge: EdgeIdx,
    entered: MissionTime,
    at: Instant,
    /// Seconds it stood held on it so far ([`RobotLink::held`]).
    held_s: f64,
}

impl RobotLink {
    /// Starts the agent node (store, presence, queryables, subscriber).
    /// Its clock must be real time ([`crate::clock::FleetClock::real_time`]):
    /// a real robot drives in UNIX time, as every host of its fleet counts.
    pub async fn start(opts: NodeOptions) -> Result<RobotLink> {
        if !opts.clock.is_real_time() {
            bail!(
                "RobotLink drives a real robot, whose clock is real time \
                 (FleetClock::real_time()), not {}",
                opts.clock.base()
            );
        }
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
        let now = self.node.now();
        *self.current.lock().unwrap_or_else(|p| p.into_inner()) = Some(Driving {
            edge: e,
            entered: now,
            at: Instant::now(),
            held_s: 0.0,
        });
        self.node.robot().entered(e, now);
        Ok(())
    }

    /// The robot stood held for `time` on the edge it is driving: a person
    /// in the aisle, an e-stop, an operator's pause, as its own motion
    /// showed (not a slow floor: a robot crawling over a rough one is
    /// driving). Call it for each stop; they add up, and the observation
    /// of the pass carries their sum ([`Observation::held_s`]), so that
    /// the fleet learns the floor from the time the robot drove. A stop
    /// that would make the sum as long as the time since the edge was
    /// entered is refused, and the sum stays as it was.
    pub fn held(&self, time: std::time::Duration) -> Result<()> {
        let mut current = self.current.lock().unwrap_or_else(|p| p.into_inner());
        match current.as_mut() {
            Some(d) => {
                let held = d.held_s + time.as_secs_f64();
                let on_edge = d.at.elapsed().as_secs_f64();
                if held >= on_edge {
                    // Refused here, where the stack's count went wrong, and
                    // not at left_edge, which would lose the pass.
                    bail!(
                        "held for {held:.3} s in all on this edge, but only {on_edge:.3} s \
                         passed since it was entered: not counted"
                    );
                }
                d.held_s = held;
                Ok(())
            }
            None => Err(anyhow!(
                "held for {time:?} while on no edge: call entered_edge first"
            )),
        }
    }

    /// The robot reached `dest`: records the traversal (committed before
    /// this returns), publishes it, and returns it. A held time
    /// ([`Self::held`]) that is not less than the pass is refused, and
    /// nothing is recorded.
    pub async fn left_edge(&self, origin: &str, dest: &str) -> Result<Observation> {
        let e = self.edge(origin, dest)?;
        let entered = self
            .current
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        let (started, took, held_s) = match entered {
            Some(d) if d.edge == e => (d.entered, d.at.elapsed(), d.held_s),
            _ => return Err(anyhow!("left edge {origin} -> {dest} without entering it")),
        };
        let finished = started + (took.as_nanos() as MissionTime).max(1);
        Ok(self
            .node
            .robot()
            .left_held(e, started, finished, held_s)
            .await?)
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
        self.node.robot().plan(f, t).await
    }

    /// Stops cleanly: flush, undeclare, close.
    pub async fn shutdown(self) {
        self.node.shutdown().await;
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use estimator::EstimatorConfig;
    use store::Retention;

    use super::*;
    use crate::brain::BrainConfig;
    use crate::clock::FleetClock;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_real_robot_reports_edges_and_gets_plans() {
        let map = Arc::new(ontology::map::load("map1").unwrap());
        let zenoh = mesh::ZenohArgs {
            no_multicast_scouting: true,
            listen: vec!["tcp/127.0.0.1:0".into()],
            namespace: Some(format!("knowmesh/robot-test-{}", std::process::id())),
            ..Default::default()
        }
        .to_config()
        .unwrap();
        let opts = NodeOptions {
            brain: BrainConfig::new("real1", EstimatorConfig::default(), true),
            map: map.clone(),
            data_dir: None,
            retention: Retention::default(),
            zenoh,
            clock: FleetClock::new(crate::clock::unix_now_ns(), 60.0),
        };
        let e = RobotLink::start(opts)
            .await
            .err()
            .expect("a fast clock is refused");
        assert!(e.to_string().contains("real time"), "{e}");
        let opts = NodeOptions {
            brain: BrainConfig::new("real1", EstimatorConfig::default(), true),
            map: map.clone(),
            data_dir: None,
            retention: Retention::default(),
            zenoh: mesh::ZenohArgs {
                no_multicast_scouting: true,
                listen: vec!["tcp/127.0.0.1:0".into()],
                namespace: Some(format!("knowmesh/robot-test-{}", std::process::id())),
                ..Default::default()
            }
            .to_config()
            .unwrap(),
            clock: FleetClock::real_time(),
        };
        let link = RobotLink::start(opts).await.unwrap();
        let plan = link.plan("p1", "p4").await.unwrap();
        assert!(plan.path.edges.len() >= 2);
        let status = link.node().status();
        assert_eq!(status.task.as_deref(), Some("p4"));
        assert_eq!(status.path_estimated_s, Some(plan.path.total));
        assert_eq!(
            (status.path_eta_p10_s, status.path_eta_p90_s),
            (Some(plan.eta.p10_s), Some(plan.eta.p90_s)),
            "the status shows the plan's ETA interval"
        );
        assert!(
            plan.eta.p10_s > 0.0 && plan.eta.p10_s <= plan.eta.p90_s,
            "{:?}",
            plan.eta
        );
        let (o, d) = (
            link.node_id(plan.path.nodes[0]),
            link.node_id(plan.path.nodes[1]),
        );
        assert!(
            link.left_edge(&o, &d).await.is_err(),
            "leaving an edge never entered is refused"
        );
        assert!(link.entered_edge("p1", "nowhere").is_err());
        link.entered_edge(&o, &d).unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        let obs = link.left_edge(&o, &d).await.unwrap();
        assert_eq!(
            (obs.seq, obs.origin.as_str(), obs.dest.as_str()),
            (1, o.as_str(), d.as_str())
        );
        assert!(
            obs.travel_time_s >= 0.015,
            "measured on the monotonic clock: {}",
            obs.travel_time_s
        );
        let unix = crate::clock::unix_now_ns();
        assert!(
            obs.finished_at <= unix && unix - obs.finished_at < 60_000_000_000,
            "timed in UNIX time: finished at {} ns, now {unix}",
            obs.finished_at
        );
        assert_eq!(
            obs.finished_at - obs.started_at,
            (obs.travel_time_s * 1e9).round() as u64,
            "the times say the travel time"
        );
        assert_eq!(
            link.node().status().stored,
            1,
            "committed before left_edge returned"
        );
        // The next plan knows the edge: its estimate now reflects the traversal.
        let again = link.plan(&o, &d).await.unwrap();
        assert!(
            again.estimates[0].mean < plan.estimates[0].mean,
            "{:?} vs {:?}",
            again.estimates[0],
            plan.estimates[0]
        );
        // A held pass carries its held time; a stop longer than the time on
        // the edge is refused at once and not counted; held while on no
        // edge is refused.
        assert!(link.held(std::time::Duration::from_millis(5)).is_err());
        link.entered_edge(&d, &o).unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        link.held(std::time::Duration::from_millis(3)).unwrap();
        link.held(std::time::Duration::from_millis(2)).unwrap();
        let err = link
            .held(std::time::Duration::from_secs(60))
            .unwrap_err()
            .to_string();
        assert!(err.contains("held for 60.005 s in all"), "{err}");
        let held = link.left_edge(&d, &o).await.unwrap();
        assert_eq!(
            (held.seq, held.held_s),
            (2, 0.005),
            "the refused stop is not counted"
        );
        assert!(held.driving_s() > 0.0 && held.driving_s() < held.travel_time_s);
        assert_eq!(link.node().status().stored, 2);
        link.shutdown().await;
    }
}
