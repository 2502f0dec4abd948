//! # knowmesh-agent: the agent, as a library
//!
//! Every robot process is an *agent*: a zenoh peer that records each edge
//! its robot drives, publishes it on `edge/<origin>/<dest>`, serves its
//! ontology to peers, fetches what it misses before planning, estimates
//! every edge's travel time with a Kalman filter and plans with Dijkstra.
//!
//! - [`brain`]: store + estimator + planner + the protocol's receiver, no
//!   transport (what the experiment measures is what the fleet runs);
//! - [`node`]: the zenoh node around a brain (presence, queryables,
//!   subscriber, status, commit-then-publish, catch-up);
//! - [`sim`]: the simulated robot driving a node through its tasks;
//! - [`robot`]: the API for a real robot's stack;
//! - [`clock`]: the fleet's mission clock.
//!
//! A robot's own stack links this crate and nothing of knowmesh's command
//! line, plots, web page or terminal UI.
//!
//! Not for: the protocol itself (the `protocol` crate), zenoh sessions
//! (`mesh`), estimation, planning or the world, which live in their own crates.

pub mod brain;
pub mod clock;
pub mod node;
pub mod port;
pub mod robot;
pub mod sim;

/// A multi-threaded tokio runtime with two workers (zenoh panics on a
/// current-thread one), for a process that runs an agent.
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
}
