//! # knowmesh-nav2: a knowmesh agent beside a ROS 2 Nav2 robot
//!
//! `knowmesh nav2` is an agent (the same brain, store, mesh, estimator and
//! catch-up as `knowmesh agent`) whose robot is a Nav2 robot planning with
//! the Route Server. Over a zenoh session of its own on the robot's ROS
//! graph (rmw_zenoh, or zenoh-bridge-ros2dds for DDS robots), it
//! - learns: every edge the route tracker reports completed
//!   (`compute_and_track_route` feedback and goal status, [`tracker`])
//!   becomes an observation, shared with the fleet, with the time the
//!   robot stood held on it, from its odometry (`nav_msgs/Odometry`);
//! - teaches: the fleet's travel-time estimate of every edge goes into the
//!   route server's DynamicEdgesScorer (`adjust_edges`, [`push`]), so Nav2
//!   plans on what the whole fleet has seen.
//!
//! - [`msgs`]: the ROS messages, plain serde structs in CDR;
//! - [`types`]: their names and type hashes;
//! - [`wire`]: keys, liveliness tokens and attachments of either wire;
//! - [`graph`]: the route graph with Nav2's ids both ways;
//! - [`tracker`]: feedback, status and odometry to completed edges and
//!   their held time (pure);
//! - [`push`]: when to push which costs (pure);
//! - [`stamps`]: whether a message is timed by its stamp or its arrival (pure);
//! - [`gaps`]: feedback messages the robot sent that never arrived (pure);
//! - [`link`]: the ROS session that does all of it, through the agent's
//!   robot port (`knowmesh_agent::port`).
//!
//! Not for: Nav2's planning itself (the route server plans; knowmesh only
//! supplies edge costs), nor the fleet mesh (`knowmesh-agent` and `mesh`).

pub mod gaps;
pub mod graph;
pub mod link;
pub mod msgs;
pub mod push;
pub mod stamps;
pub mod tracker;
pub mod types;
pub mod wire;

pub use graph::Graph;
pub use link::{run, LinkOptions, LinkReport};
pub use push::PushPolicy;
pub use wire::{DdsRmw, RosNames, Wire};
