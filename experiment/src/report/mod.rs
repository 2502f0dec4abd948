//! What the experiment reports: CSVs, `summary.json` and the stdout tables.
//!
//! By job: [`aggregate`] builds the figures from the runs, [`render`] the
//! stdout tables, [`write`] the files (CSVs, `summary.json`, the plot).

mod aggregate;
mod render;
mod write;

use serde::Serialize;

pub(crate) use write::write_csv;
pub use write::write_outputs;

/// The figures of one set of plans (costs in seconds, ratios as fractions).
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    pub plans: usize,
    pub traversals: usize,
    pub mean_estimated_cost: Option<f64>,
    pub mean_actual_cost: Option<f64>,
    pub mean_oracle_cost: Option<f64>,
    pub mean_regret: Option<f64>,
    pub eta_error: Option<f64>,
    pub mape: Option<f64>,
    pub rmse_s: Option<f64>,
    pub stale_traversals: usize,
    pub mape_stale: Option<f64>,
    pub rmse_stale_s: Option<f64>,
    pub away_plans: usize,
    pub mean_actual_cost_away: Option<f64>,
    pub mean_regret_away: Option<f64>,
    pub eta_error_away: Option<f64>,
    pub mape_away: Option<f64>,
    /// Plans whose ETA came with a p10-p90 interval.
    pub interval_plans: usize,
    /// Share of those plans whose actual cost fell inside it (target 0.8).
    pub interval_coverage: Option<f64>,
    /// Mean `p90 − p10`, seconds.
    pub interval_width_s: Option<f64>,
    /// Mean `(p90 − p10) / estimated cost`.
    pub interval_width_rel: Option<f64>,
    /// Share of traversals whose true time fell inside the p10-p90 interval
    /// of the edge's own estimate (log-normal with its variance).
    pub edge_interval_coverage: Option<f64>,
    /// Share of plans whose robot arrived by the deadline (the deadline
    /// factor times the oracle's cost).
    pub on_time: Option<f64>,
    /// Traversals that were odd passes (held for at least half their
    /// hold-free time; the odd-pass world only).
    pub odd_passes: usize,
    /// Plans checked for single-pass flips (the odd-pass world's estimator
    /// arms, every plan after a robot's first).
    pub flip_plans: usize,
    /// Share of those whose route one odd pass changed that the next pass
    /// of its edge contradicted: the route the robot would have taken with
    /// that edge at its estimate before the pass was known differs.
    pub single_pass_flips: Option<f64>,
}

/// Figures of one seed, for the spread.
#[derive(Debug, Clone, Serialize)]
pub struct SeedFigures {
    pub seed: u64,
    #[serde(flatten)]
    pub figures: Figures,
}

/// One arm on one map, pooled over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct ArmSummary {
    pub map: String,
    pub estimator: &'static str,
    pub regression: Option<usize>,
    pub sharing: bool,
    /// What a Nav2 fleet runs that plans like this arm (null: none).
    pub nav2_equivalent: Option<&'static str>,
    /// Observations the robots took from their fetches, all seeds (0
    /// without sharing), over the run's transport.
    pub fetched: u64,
    #[serde(flatten)]
    pub figures: Figures,
    /// Sample standard deviation across seeds (null with one seed).
    pub mean_estimated_cost_sd: Option<f64>,
    pub mean_actual_cost_sd: Option<f64>,
    pub mean_regret_sd: Option<f64>,
    pub eta_error_sd: Option<f64>,
    pub mape_sd: Option<f64>,
    pub rmse_s_sd: Option<f64>,
    pub mape_stale_sd: Option<f64>,
    pub mean_regret_away_sd: Option<f64>,
    pub interval_coverage_sd: Option<f64>,
    pub single_pass_flips_sd: Option<f64>,
    /// What `spatial` learned of how neighbours agree, per class, mean over
    /// robots and seeds at the end of the runs (empty for other arms).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub neighbour_strengths: Vec<StrengthSummary>,
    /// How long a floor's slow spell lasts as `spatial` learned it (s),
    /// mean over the robots and seeds that learned one (null otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub event_lifetime_s: Option<f64>,
    pub per_seed: Vec<SeedFigures>,
}

/// One class of neighbours: how strongly they were learned to agree.
#[derive(Debug, Clone, Serialize)]
pub struct StrengthSummary {
    /// `reverse` (the other direction of an edge), or the distance bin
    /// (`<0.5`: midpoints under half a median edge length apart, ...).
    pub class: &'static str,
    /// Candidate pairs of the class in the map.
    pub candidates: usize,
    /// Pairs a robot believed to share one floor, mean over robots and seeds.
    pub shared: f64,
    /// Residual pairs a robot compared, mean.
    pub comparisons: f64,
    /// The class's share of pairs on one floor, where a pair starts whose
    /// segments were never compared (0 = off), mean.
    pub rho: f64,
}

/// The paper's table: average total path cost per map, robot and arm.
#[derive(Debug, Clone, Serialize)]
pub struct PaperRow {
    pub map: String,
    pub robot: String,
    pub estimator: &'static str,
    pub regression: Option<usize>,
    pub estimated_off: f64,
    pub estimated_on: f64,
    /// `(off - on) / off`.
    pub estimated_reduction: f64,
    pub actual_off: f64,
    pub actual_on: f64,
    pub actual_reduction: f64,
}

/// What sharing changes for one estimator on one map.
#[derive(Debug, Clone, Serialize)]
pub struct SharingEffect {
    pub map: String,
    pub estimator: &'static str,
    pub regression: Option<usize>,
    /// `(off - on) / off` of the mean actual cost, pooled.
    pub actual_cost_reduction: Option<f64>,
    /// The same per seed (paired: same world, same tasks), mean and sd.
    pub actual_cost_reduction_seed_mean: Option<f64>,
    pub actual_cost_reduction_seed_sd: Option<f64>,
    pub actual_cost_reduction_away: Option<f64>,
    pub estimated_cost_reduction: Option<f64>,
    pub mean_regret_off: Option<f64>,
    pub mean_regret_on: Option<f64>,
    pub mape_off: Option<f64>,
    pub mape_on: Option<f64>,
    pub mape_stale_off: Option<f64>,
    pub mape_stale_on: Option<f64>,
    pub eta_error_off: Option<f64>,
    pub eta_error_on: Option<f64>,
}

/// How far the distance heuristic is above the oracle: more than sharing can save.
#[derive(Debug, Clone, Serialize)]
pub struct Room {
    pub map: String,
    pub static_mean_actual_cost: f64,
    pub mean_oracle_cost: f64,
    /// `static actual / oracle - 1`, ratio of the means.
    pub room: f64,
    /// Mean per-plan regret of `static`.
    pub static_mean_regret: f64,
}

/// The late joiner on one map and arm: its first plans.
#[derive(Debug, Clone, Serialize)]
pub struct LateArm {
    pub map: String,
    pub estimator: &'static str,
    pub regression: Option<usize>,
    pub sharing: bool,
    /// Mean mission time it joined at, over seeds (s).
    pub joined_at_s: f64,
    #[serde(flatten)]
    pub figures: Figures,
    pub mean_regret_sd: Option<f64>,
    pub eta_error_sd: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LateJoiner {
    pub robot: String,
    /// Plans it makes and is measured on.
    pub plans: usize,
    pub arms: Vec<LateArm>,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The first seed (all seeds in `seeds`).
    pub seed: u64,
    pub seeds: Vec<u64>,
    pub transport: &'static str,
    pub maps: Vec<String>,
    pub robots: Vec<String>,
    pub plans_per_robot: usize,
    pub stale_after_s: f64,
    /// Estimator arms planned on this travel-time quantile (`None`: the mean).
    pub plan_quantile: Option<f64>,
    /// A plan is on time within this many times the oracle's cost.
    pub deadline_factor: f64,
    /// How the world groups edges into floor zones: `map` or `per_edge` (the control).
    pub zone_layout: &'static str,
    /// Whether this is the odd-pass world (holds, a slow and a fast robot).
    pub odd_passes: bool,
    /// Whether its robots see their holds and report them (`held_s`).
    pub holds_seen: bool,
    pub wall_time_s: f64,
    pub arms: Vec<ArmSummary>,
    pub paper_table: Vec<PaperRow>,
    pub sharing_effect: Vec<SharingEffect>,
    pub room: Vec<Room>,
    pub late_joiner: Option<LateJoiner>,
    /// The same grid in the odd-pass world, when both worlds ran (its
    /// CSVs are in `odd-passes/`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub odd_pass_world: Option<Box<Summary>>,
}
