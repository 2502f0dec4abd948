//! # The paper's Experiments I and II, on a simulated mission clock
//!
//! Runs a fleet of [`Brain`](knowmesh_agent::brain::Brain)s (the same store, fetch,
//! estimator and planner code a live agent runs) over the simulated world
//! (`world` crate), once per *run*: one map, one world seed and one *arm*
//! (estimator, regression number, sharing off or on). Time is a discrete
//! event clock: every robot has its next event time (the end of the edge it
//! drives, the end of a battery swap), events are processed in time order,
//! ties by robot index, so a run never depends on the machine.
//!
//! Knowledge reaches a robot only through the fetch it makes before each
//! plan (`edge/**?since=<last fetch>;until=<now>`, no push), either from an
//! in-process mesh ([`Transport::Local`]: each peer brain answers from its
//! store) or from real zenoh peers on loopback ([`Transport::Zenoh`]). The
//! simulation is sequential, so every observation finished before `now` is
//! in its maker's store and both transports give the same set: identical
//! numbers.
//!
//! Common random numbers: every arm of a (map, seed) sees the same world,
//! the same task sequence per robot and the same noise draw per (robot,
//! traversal index).
//!
//! Definitions (also written to `summary.json`):
//! - *actual cost* of a plan: the sum of the true travel times of its edges
//!   as the robot drives them (battery-swap waits excluded);
//! - *oracle cost*: Dijkstra on [`World::expected_time`](world::World::expected_time) of this robot's body
//!   at departure, on every edge, frozen at departure time (noise-free);
//! - *regret*: `actual / oracle - 1` per plan, averaged over plans (it can
//!   be negative: the oracle does not know the noise draws or what happens
//!   to the floor and battery during the trip);
//! - *ETA error*: `|estimated - actual| / actual` per plan;
//! - *stale* traversal: the robot itself had not finished a traversal of
//!   this (directed) edge within `stale_after` (default 30 min) before the
//!   plan's departure, or never;
//! - *away* plan: it starts or ends outside the robot's home region;
//! - the `bound` arm plans on `L(e) / v0 / (kappa * g(now))` (the robot's
//!   own true mechanical and battery factors now) times the true floor
//!   factor of the edge at the start of the newest observation of that edge
//!   in the robot's store (own, plus peers' when sharing); an edge with no
//!   observation gets floor factor 1 (the static prior times the robot's
//!   own true factors). No noise. It is no agent capability.
//!
//! Not for: live fleets (`knowmesh_agent::sim` drives a live node), estimation or
//! planning themselves (their crates), or tuning the world.

pub mod blocked;
mod plot;
mod report;
mod run;
mod transport;

use std::sync::Arc;

use estimator::EstimatorKind;
use ontology::Map;
use world::Scenario;

pub use report::{write_outputs, Summary};
pub use run::{run_experiment, BlockTally, PlanRecord, RunResult, TraversalRecord};

/// What a robot plans with in one arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmKind {
    /// One of the four estimators, through the brain.
    Estimator(EstimatorKind),
    /// The reference: the world's truth as of the newest observation seen.
    Bound,
}

impl ArmKind {
    pub fn name(self) -> &'static str {
        match self {
            ArmKind::Estimator(k) => k.name(),
            ArmKind::Bound => "bound",
        }
    }
}

/// One arm of the experiment: what the robots plan with and whether they share.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arm {
    pub kind: ArmKind,
    /// Regression number (bilinear only).
    pub regression: Option<usize>,
    pub sharing: bool,
    /// Robots' stops and the closures learned from them reach every robot
    /// (before each plan, as observations do); otherwise each robot keeps
    /// its own. Matters only in a world with blocked aisles.
    pub closures: bool,
}

impl Arm {
    /// `bilinear/4/on`, `fleet/-/off`: for messages.
    pub fn label(&self) -> String {
        format!(
            "{}{} sharing {}",
            self.kind.name(),
            self.regression
                .map(|r| format!(" reg {r}"))
                .unwrap_or_default(),
            if self.sharing { "on" } else { "off" }
        ) + if self.closures {
            ", closures shared"
        } else {
            ""
        }
    }
}

/// How fetches travel between the robots of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// In process: a fetch calls each peer brain's `answer`.
    Local,
    /// Every robot a zenoh peer on loopback, multicast off.
    Zenoh,
}

impl Transport {
    pub fn name(self) -> &'static str {
        match self {
            Transport::Local => "local",
            Transport::Zenoh => "zenoh",
        }
    }
}

/// A map of the grid, with the label used in outputs.
#[derive(Debug, Clone)]
pub struct MapEntry {
    pub label: String,
    pub map: Arc<Map>,
}

/// The whole grid to run.
#[derive(Debug, Clone)]
pub struct ExperimentConfig {
    pub maps: Vec<MapEntry>,
    /// The scenario; its seed and robot count are overridden per run.
    pub scenario: Scenario,
    /// Robot ids of the fleet (without the late joiner).
    pub robots: Vec<String>,
    /// Plans per robot.
    pub plans: usize,
    /// Arms, in output order.
    pub arms: Vec<Arm>,
    /// World seeds, in output order.
    pub seeds: Vec<u64>,
    pub transport: Transport,
    /// Add one robot half-way with an empty store.
    pub late_joiner: bool,
    /// Plans the late joiner makes (and is measured on).
    pub late_plans: usize,
    /// An edge the robot has not itself driven for this long is stale (s).
    pub stale_after_s: f64,
    /// Worker threads over independent runs (local transport).
    pub workers: usize,
    /// Estimator arms plan on each edge's travel-time quantile `q` (for
    /// deadlines) instead of its mean; `None`: the mean.
    pub plan_quantile: Option<f64>,
    /// A plan is on time when its actual cost is at most this many times
    /// the oracle's (the best path on the truth at departure).
    pub deadline_factor: f64,
}

/// Why the experiment cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("--{flag} {value:?}: {reason}")]
    Flag {
        flag: &'static str,
        value: String,
        reason: String,
    },
    #[error(transparent)]
    Map(#[from] ontology::map::MapError),
    #[error(transparent)]
    World(#[from] world::WorldError),
    #[error("{arm}: {source}")]
    Brain {
        arm: String,
        #[source]
        source: knowmesh_agent::brain::BrainError,
    },
    #[error("zenoh transport: {0}")]
    Zenoh(String),
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("plot {path}: {reason}")]
    Plot { path: String, reason: String },
}

impl ExperimentError {
    pub fn flag(flag: &'static str, value: &str, reason: impl Into<String>) -> ExperimentError {
        ExperimentError::Flag {
            flag,
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}
