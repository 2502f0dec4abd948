//! # knowmesh: the agent and the command line
//!
//! Every robot process is an *agent*: a zenoh peer that records each edge
//! its robot drives, publishes it on `edge/<origin>/<dest>`, serves its
//! ontology to peers, fetches what it misses before planning, estimates
//! every edge's travel time with a Kalman filter and plans with Dijkstra.
//!
//! - [`brain`]: store + estimator + planner, no transport (what the
//!   experiment measures is what the fleet runs);
//! - [`node`]: the zenoh node around a brain (presence, queryables,
//!   subscriber, status, commit-then-publish);
//! - [`sim`]: the simulated robot driving a node through its tasks;
//! - [`robot`]: the library API for a real robot's stack;
//! - [`cmd`]: the `knowmesh` subcommands.
//!
//! Not for: the protocol itself (the `mesh` crate), estimation, planning,
//! the world or the monitor's views, which live in their own crates.

pub mod bench;
pub mod brain;
pub mod clock;
pub mod cmd;
pub mod experiment;
pub mod node;
pub mod robot;
pub mod sim;
