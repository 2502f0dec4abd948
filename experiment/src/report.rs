//! What the experiment reports: CSVs, `summary.json` and the stdout tables.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::run::{PlanRecord, RunResult, TraversalRecord};
use crate::{Arm, ArmKind, ExperimentConfig, ExperimentError};

/// Sums over a set of plans and traversals, from which every figure follows.
#[derive(Debug, Clone, Default)]
struct Acc {
    plans: usize,
    est: f64,
    actual: f64,
    oracle: f64,
    regret: f64,
    eta: f64,
    away_plans: usize,
    actual_away: f64,
    regret_away: f64,
    eta_away: f64,
    trav: usize,
    ape: f64,
    se: f64,
    stale: usize,
    ape_stale: f64,
    se_stale: f64,
    trav_away: usize,
    ape_away: f64,
    int_plans: usize,
    int_covered: usize,
    int_width: f64,
    int_width_rel: f64,
    edge_int: usize,
    edge_covered: usize,
    on_time: usize,
    flip_plans: usize,
    flips: usize,
    odd_passes: usize,
}

fn ratio(sum: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| sum / n as f64)
}

impl Acc {
    fn add_plan(&mut self, p: &PlanRecord) {
        self.plans += 1;
        self.est += p.estimated_cost_s;
        self.actual += p.actual_cost_s;
        self.oracle += p.oracle_cost_s;
        self.regret += p.regret();
        self.eta += p.eta_error();
        self.on_time += p.on_time() as usize;
        if let Some(flipped) = p.single_pass_flip {
            self.flip_plans += 1;
            self.flips += flipped as usize;
        }
        if let (Some((lo, hi)), Some(inside)) = (p.eta_interval, p.covered()) {
            self.int_plans += 1;
            self.int_covered += inside as usize;
            self.int_width += hi - lo;
            if p.estimated_cost_s > 0.0 {
                self.int_width_rel += (hi - lo) / p.estimated_cost_s;
            }
        }
        if p.away {
            self.away_plans += 1;
            self.actual_away += p.actual_cost_s;
            self.regret_away += p.regret();
            self.eta_away += p.eta_error();
        }
    }
    fn add_traversal(&mut self, t: &TraversalRecord) {
        let err = t.estimate.mean - t.true_s;
        let ape = err.abs() / t.true_s;
        self.trav += 1;
        self.ape += ape;
        self.odd_passes += crate::run::is_odd_pass(t.true_s, t.hold_s) as usize;
        self.se += err * err;
        if t.stale {
            self.stale += 1;
            self.ape_stale += ape;
            self.se_stale += err * err;
        }
        if t.away {
            self.trav_away += 1;
            self.ape_away += ape;
        }
        if let Some((lo, hi)) = edge_interval(&t.estimate) {
            self.edge_int += 1;
            self.edge_covered += (lo <= t.true_s && t.true_s <= hi) as usize;
        }
    }
    fn figures(&self) -> Figures {
        Figures {
            plans: self.plans,
            traversals: self.trav,
            mean_estimated_cost: ratio(self.est, self.plans),
            mean_actual_cost: ratio(self.actual, self.plans),
            mean_oracle_cost: ratio(self.oracle, self.plans),
            mean_regret: ratio(self.regret, self.plans),
            eta_error: ratio(self.eta, self.plans),
            mape: ratio(self.ape, self.trav),
            rmse_s: ratio(self.se, self.trav).map(f64::sqrt),
            stale_traversals: self.stale,
            mape_stale: ratio(self.ape_stale, self.stale),
            rmse_stale_s: ratio(self.se_stale, self.stale).map(f64::sqrt),
            away_plans: self.away_plans,
            mean_actual_cost_away: ratio(self.actual_away, self.away_plans),
            mean_regret_away: ratio(self.regret_away, self.away_plans),
            eta_error_away: ratio(self.eta_away, self.away_plans),
            mape_away: ratio(self.ape_away, self.trav_away),
            interval_plans: self.int_plans,
            interval_coverage: ratio(self.int_covered as f64, self.int_plans),
            interval_width_s: ratio(self.int_width, self.int_plans),
            interval_width_rel: ratio(self.int_width_rel, self.int_plans),
            edge_interval_coverage: ratio(self.edge_covered as f64, self.edge_int),
            on_time: ratio(self.on_time as f64, self.plans),
            odd_passes: self.odd_passes,
            flip_plans: self.flip_plans,
            single_pass_flips: ratio(self.flips as f64, self.flip_plans),
        }
    }
}

/// The p10-p90 interval of one edge's estimate (log-normal around its
/// mean, with its variance); `None` when the estimate has no variance.
pub fn edge_interval(e: &estimator::Estimate) -> Option<(f64, f64)> {
    let lv = (e.variance / (e.mean * e.mean)).ln_1p();
    if !(lv.is_finite() && lv > 0.0 && e.mean > 0.0) {
        return None;
    }
    let k = (estimator::P10_Z * lv.sqrt()).exp();
    Some((e.mean / k, e.mean * k))
}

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

fn sd(values: &[f64]) -> Option<f64> {
    if values.len() < 2 {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    Some((values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

fn sd_of(per_seed: &[SeedFigures], f: impl Fn(&Figures) -> Option<f64>) -> Option<f64> {
    let v: Vec<f64> = per_seed.iter().filter_map(|s| f(&s.figures)).collect();
    if v.len() < per_seed.len() {
        return None;
    }
    sd(&v)
}

fn same_config(a: &Arm, b: &Arm) -> bool {
    a.kind == b.kind && a.regression == b.regression
}

fn reduction(off: Option<f64>, on: Option<f64>) -> Option<f64> {
    match (off, on) {
        (Some(off), Some(on)) if off > 0.0 => Some((off - on) / off),
        _ => None,
    }
}

/// Accumulates the fleet's (or the late joiner's) rows of some runs.
fn accumulate<'a>(
    runs: impl Iterator<Item = &'a RunResult>,
    late: bool,
    robot: Option<usize>,
) -> Acc {
    let mut acc = Acc::default();
    for r in runs {
        for p in r
            .plans
            .iter()
            .filter(|p| p.late_joiner == late && robot.is_none_or(|x| x == p.robot))
        {
            acc.add_plan(p);
        }
        for t in r
            .traversals
            .iter()
            .filter(|t| t.late_joiner == late && robot.is_none_or(|x| x == t.robot))
        {
            acc.add_traversal(t);
        }
    }
    acc
}

/// The figures of one arm's runs, seed by seed (`late`: the late joiner's plans).
fn per_seed<'a, I>(cfg: &ExperimentConfig, of_arm: impl Fn() -> I, late: bool) -> Vec<SeedFigures>
where
    I: Iterator<Item = &'a RunResult>,
{
    cfg.seeds
        .iter()
        .map(|&seed| SeedFigures {
            seed,
            figures: accumulate(of_arm().filter(|r| r.seed == seed), late, None).figures(),
        })
        .collect()
}

impl Summary {
    /// Builds every figure from the runs (in the order `run_experiment` returns them).
    pub fn build(
        cfg: &ExperimentConfig,
        runs: &[RunResult],
        transport: &'static str,
        wall_time_s: f64,
    ) -> Summary {
        let arms = arm_summaries(cfg, runs);
        let mut paper_table = Vec::new();
        let mut sharing_effect = Vec::new();
        for (m, entry) in cfg.maps.iter().enumerate() {
            for c in &paired_configs(cfg) {
                let find = |sharing: bool| {
                    arms.iter().find(|a| {
                        a.map == entry.label
                            && a.estimator == c.kind.name()
                            && a.regression == c.regression
                            && a.sharing == sharing
                    })
                };
                let (Some(off), Some(on)) = (find(false), find(true)) else {
                    continue;
                };
                sharing_effect.push(SharingEffect::of(&entry.label, c, off, on));
                if c.kind != ArmKind::Bound {
                    paper_table.extend(paper_rows(cfg, runs, m, &entry.label, c));
                }
            }
        }
        let room = room(cfg, &arms);
        let late_joiner = cfg.late_joiner.then(|| late_joiner(cfg, runs));
        Summary {
            seed: cfg.seeds.first().copied().unwrap_or_default(),
            seeds: cfg.seeds.clone(),
            transport,
            maps: cfg.maps.iter().map(|m| m.label.clone()).collect(),
            robots: cfg.robots.clone(),
            plans_per_robot: cfg.plans,
            stale_after_s: cfg.stale_after_s,
            plan_quantile: cfg.plan_quantile,
            deadline_factor: cfg.deadline_factor,
            zone_layout: cfg.scenario.floor.zone_layout.name(),
            odd_passes: cfg.scenario.passes.odd,
            wall_time_s,
            arms,
            paper_table,
            sharing_effect,
            room,
            late_joiner,
            odd_pass_world: None,
        }
    }

    /// The stdout report: the paper's table, then the honest figures.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "knowmesh experiment: {} map(s), {} robots, {} plans each, seeds {:?}, transport {}, {:.1} s\n",
            self.maps.len(),
            self.robots.len(),
            self.plans_per_robot,
            self.seeds,
            self.transport,
            self.wall_time_s
        );
        if self.odd_passes {
            let _ = writeln!(
                s,
                "The odd-pass world: holds (a person, an e-stop, a pallet, an operator's pause) on a small share of passes, a slow and a fast robot.\n"
            );
        }
        if let Some(q) = self.plan_quantile {
            let _ = writeln!(
                s,
                "Estimator arms plan on each edge's p{:.0} travel time (for deadlines), not its mean.\n",
                q * 100.0
            );
        }
        self.render_paper_table(&mut s);
        self.render_arms(&mut s);
        self.render_intervals(&mut s);
        self.render_flips(&mut s);
        self.render_sharing(&mut s);
        self.render_room(&mut s);
        self.render_late_joiner(&mut s);
        if let Some(odd) = &self.odd_pass_world {
            let _ = writeln!(s, "\n{}\n", "=".repeat(78));
            s.push_str(&odd.render());
        }
        s
    }

    fn render_flips(&self, s: &mut String) {
        if !self.odd_passes || self.arms.iter().all(|a| a.figures.flip_plans == 0) {
            return;
        }
        let _ = writeln!(
            s,
            "\nOdd passes (held for half their time or more) and the routes they flipped: plans whose route one odd pass changed that the next pass of its edge contradicted (%):"
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} {:>3} | {:>11} {:>9} {:>13}",
            "map", "estimator", "reg", "shr", "odd pass %", "plans", "flips %"
        );
        for a in self.arms.iter().filter(|a| a.figures.flip_plans > 0) {
            let f = &a.figures;
            let odd = ratio(f.odd_passes as f64, f.traversals);
            let _ = writeln!(
                s,
                "{} | {:>11} {:>9} {:>13}",
                arm_columns(a),
                pct(odd),
                f.flip_plans,
                pm(f.single_pass_flips, a.single_pass_flips_sd, 100.0),
            );
        }
    }

    fn render_paper_table(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "The paper's table: average total path cost (s) of a robot's plans, mean over seeds;"
        );
        let _ = writeln!(
            s,
            "'estimated' is what the paper compares, 'actual' is what the robot then drove."
        );
        let _ = writeln!(
            s,
            "{:<8} {:<6} {:<9} {:>3} | {:>9} {:>9} {:>7} | {:>9} {:>9} {:>7}",
            "map",
            "robot",
            "estimator",
            "reg",
            "est off",
            "est on",
            "red %",
            "act off",
            "act on",
            "red %"
        );
        for r in &self.paper_table {
            let _ = writeln!(
                s,
                "{:<8} {:<6} {:<9} {:>3} | {:>9.2} {:>9.2} {:>7.1} | {:>9.2} {:>9.2} {:>7.1}",
                r.map,
                r.robot,
                r.estimator,
                reg(r.regression),
                r.estimated_off,
                r.estimated_on,
                100.0 * r.estimated_reduction,
                r.actual_off,
                r.actual_on,
                100.0 * r.actual_reduction
            );
        }
    }

    fn render_arms(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "\nHonest figures per arm (mean ± sd across seeds; regret, ETA error, MAPE in %):"
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} {:>3} | {:>13} {:>13} {:>11} {:>11} {:>11} {:>8} {:>11} {:>9} {:>9}",
            "map",
            "estimator",
            "reg",
            "shr",
            "est cost",
            "actual cost",
            "regret",
            "regret away",
            "ETA err",
            "RMSE s",
            "MAPE",
            "MAPE away",
            "MAPE stale"
        );
        for a in &self.arms {
            let f = &a.figures;
            let _ = writeln!(
                s,
                "{} | {:>13} {:>13} {:>11} {:>11} {:>11} {:>8} {:>11} {:>9} {:>9}",
                arm_columns(a),
                pm(f.mean_estimated_cost, a.mean_estimated_cost_sd, 1.0),
                pm(f.mean_actual_cost, a.mean_actual_cost_sd, 1.0),
                pm(f.mean_regret, a.mean_regret_sd, 100.0),
                pm(f.mean_regret_away, a.mean_regret_away_sd, 100.0),
                pm(f.eta_error, a.eta_error_sd, 100.0),
                num(f.rmse_s),
                pm(f.mape, a.mape_sd, 100.0),
                pct(f.mape_away),
                pct(f.mape_stale),
            );
        }
        let mut seen = Vec::new();
        for a in self.arms.iter().filter(|a| a.nav2_equivalent.is_some()) {
            let arm = format!("{} {}", a.estimator, if a.sharing { "on" } else { "off" });
            if !seen.contains(&arm) {
                let _ = writeln!(
                    s,
                    "  {arm:<12} = in Nav2: {}",
                    a.nav2_equivalent.unwrap_or("")
                );
                seen.push(arm);
            }
        }
    }

    fn render_intervals(&self, s: &mut String) {
        if self.arms.iter().all(|a| a.figures.interval_plans == 0) {
            return;
        }
        let _ = writeln!(
            s,
            "\nETA intervals (p10-p90: share of actual arrivals inside, target 80 %; mean width) and deadlines (on time: arrived within {:.2}x the oracle's cost):",
            self.deadline_factor
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} {:>3} | {:>12} {:>9} {:>9} {:>12} {:>10}",
            "map",
            "estimator",
            "reg",
            "shr",
            "coverage %",
            "width s",
            "width %",
            "edge cov %",
            "on time %"
        );
        for a in &self.arms {
            let f = &a.figures;
            let _ = writeln!(
                s,
                "{} | {:>12} {:>9} {:>9} {:>12} {:>10}",
                arm_columns(a),
                pm(f.interval_coverage, a.interval_coverage_sd, 100.0),
                num(f.interval_width_s),
                pct(f.interval_width_rel),
                pct(f.edge_interval_coverage),
                pct(f.on_time),
            );
        }
        let learned: Vec<&ArmSummary> = self
            .arms
            .iter()
            .filter(|a| !a.neighbour_strengths.is_empty())
            .collect();
        if !learned.is_empty() {
            let _ = writeln!(
                s,
                "\nNeighbours learned by `spatial` (per class: pairs believed to share a floor, of the candidates; the class's share, where a pair starts whose segments were never compared, 0 = off):"
            );
            for a in learned {
                let parts: Vec<String> = a
                    .neighbour_strengths
                    .iter()
                    .map(|c| {
                        format!(
                            "{} {:.0}/{} ({:.2})",
                            c.class, c.shared, c.candidates, c.rho
                        )
                    })
                    .collect();
                let lifetime = a
                    .event_lifetime_s
                    .map_or("not learned".to_string(), |l| format!("{:.0} s", l));
                let _ = writeln!(
                    s,
                    "{:<8} {:<9} {:>3} | {} | slow spells last {lifetime}",
                    a.map,
                    a.estimator,
                    if a.sharing { "on" } else { "off" },
                    parts.join(", ")
                );
            }
        }
    }

    fn render_sharing(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "\nWhat sharing changes (actual-cost reduction: pooled, and per seed mean ± sd; in %):"
        );
        let _ = writeln!(
            s,
            "{:<8} {:<9} {:>3} | {:>7} {:>13} {:>7} {:>7} | {:>15} {:>15} {:>15} {:>15}",
            "map",
            "estimator",
            "reg",
            "act red",
            "per seed",
            "away",
            "est red",
            "regret off/on",
            "ETA off/on",
            "MAPE off/on",
            "stale off/on"
        );
        for e in &self.sharing_effect {
            let pair = |a: Option<f64>, b: Option<f64>| format!("{}/{}", pct(a), pct(b));
            let _ = writeln!(
                s,
                "{:<8} {:<9} {:>3} | {:>7} {:>13} {:>7} {:>7} | {:>15} {:>15} {:>15} {:>15}",
                e.map,
                e.estimator,
                reg(e.regression),
                pct(e.actual_cost_reduction),
                pm(
                    e.actual_cost_reduction_seed_mean,
                    e.actual_cost_reduction_seed_sd,
                    100.0
                ),
                pct(e.actual_cost_reduction_away),
                pct(e.estimated_cost_reduction),
                pair(e.mean_regret_off, e.mean_regret_on),
                pair(e.eta_error_off, e.eta_error_on),
                pair(e.mape_off, e.mape_on),
                pair(e.mape_stale_off, e.mape_stale_on),
            );
        }
    }

    fn render_room(&self, s: &mut String) {
        if !self.room.is_empty() {
            let _ = writeln!(
                s,
                "\nRoom (static above the oracle; no information can save more):"
            );
            for r in &self.room {
                let _ = writeln!(
                    s,
                    "{:<8} static {:.2} s, oracle {:.2} s: room {:.1} % (mean per-plan regret {:.1} %)",
                    r.map,
                    r.static_mean_actual_cost,
                    r.mean_oracle_cost,
                    100.0 * r.room,
                    100.0 * r.static_mean_regret
                );
            }
        }
    }

    fn render_late_joiner(&self, s: &mut String) {
        if let Some(l) = &self.late_joiner {
            let _ = writeln!(
                s,
                "\nLate joiner {} (joins half-way, empty store), its first {} plans:",
                l.robot, l.plans
            );
            let _ = writeln!(
                s,
                "{:<8} {:<9} {:>3} {:>3} | {:>9} {:>11} {:>11} {:>7}",
                "map", "estimator", "reg", "shr", "joined s", "regret %", "ETA err %", "MAPE %"
            );
            for a in &l.arms {
                let _ = writeln!(
                    s,
                    "{:<8} {:<9} {:>3} {:>3} | {:>9.0} {:>11} {:>11} {:>7}",
                    a.map,
                    a.estimator,
                    reg(a.regression),
                    if a.sharing { "on" } else { "off" },
                    a.joined_at_s,
                    pm(a.figures.mean_regret, a.mean_regret_sd, 100.0),
                    pm(a.figures.eta_error, a.eta_error_sd, 100.0),
                    pct(a.figures.mape),
                );
            }
        }
    }
}

/// Every arm of every map, with its figures and their spread across seeds.
fn arm_summaries(cfg: &ExperimentConfig, runs: &[RunResult]) -> Vec<ArmSummary> {
    let mut arms = Vec::new();
    for (m, entry) in cfg.maps.iter().enumerate() {
        for arm in &cfg.arms {
            let of_arm = || runs.iter().filter(move |r| r.map == m && r.arm == *arm);
            let per_seed = per_seed(cfg, of_arm, false);
            arms.push(ArmSummary {
                map: entry.label.clone(),
                estimator: arm.kind.name(),
                regression: arm.regression,
                sharing: arm.sharing,
                nav2_equivalent: nav2_equivalent(arm),
                fetched: of_arm().map(|r| r.fetched).sum(),
                figures: accumulate(of_arm(), false, None).figures(),
                mean_estimated_cost_sd: sd_of(&per_seed, |f| f.mean_estimated_cost),
                mean_actual_cost_sd: sd_of(&per_seed, |f| f.mean_actual_cost),
                mean_regret_sd: sd_of(&per_seed, |f| f.mean_regret),
                eta_error_sd: sd_of(&per_seed, |f| f.eta_error),
                mape_sd: sd_of(&per_seed, |f| f.mape),
                rmse_s_sd: sd_of(&per_seed, |f| f.rmse_s),
                mape_stale_sd: sd_of(&per_seed, |f| f.mape_stale),
                mean_regret_away_sd: sd_of(&per_seed, |f| f.mean_regret_away),
                interval_coverage_sd: sd_of(&per_seed, |f| f.interval_coverage),
                single_pass_flips_sd: sd_of(&per_seed, |f| f.single_pass_flips),
                neighbour_strengths: strengths(of_arm()),
                event_lifetime_s: {
                    let learned: Vec<f64> = of_arm()
                        .flat_map(|r| r.event_lifetimes_s.iter().flatten().copied())
                        .collect();
                    ratio(learned.iter().sum(), learned.len())
                },
                per_seed,
            });
        }
    }
    arms
}

/// An arm's first four columns: map, estimator, regression, sharing.
fn arm_columns(a: &ArmSummary) -> String {
    format!(
        "{:<8} {:<9} {:>3} {:>3}",
        a.map,
        a.estimator,
        reg(a.regression),
        if a.sharing { "on" } else { "off" }
    )
}

/// The learned neighbour strengths of some runs, per class, averaged over
/// robots and runs.
fn strengths<'a>(runs: impl Iterator<Item = &'a RunResult>) -> Vec<StrengthSummary> {
    let mut out: Vec<StrengthSummary> = Vec::new();
    let mut count = 0.0;
    for r in runs {
        for robot in &r.strengths {
            count += 1.0;
            for c in robot {
                match out.iter_mut().find(|s| s.class == c.class) {
                    Some(s) => {
                        s.shared += c.shared as f64;
                        s.comparisons += c.comparisons;
                        s.rho += c.rho;
                    }
                    None => out.push(StrengthSummary {
                        class: c.class,
                        candidates: c.candidates,
                        shared: c.shared as f64,
                        comparisons: c.comparisons,
                        rho: c.rho,
                    }),
                }
            }
        }
    }
    for s in &mut out {
        s.shared /= count;
        s.comparisons /= count;
        s.rho /= count;
    }
    out
}

/// The Nav2 set-up that plans as `arm` does, for a Nav2 user reading the
/// figures: the distance heuristic, one robot's last time per edge, and
/// the fleet's shared estimates.
pub fn nav2_equivalent(arm: &Arm) -> Option<&'static str> {
    use estimator::EstimatorKind as K;
    match (arm.kind, arm.sharing) {
        (ArmKind::Estimator(K::Static), _) => Some("DistanceScorer at the nominal speed"),
        (ArmKind::Estimator(K::Last), false) => {
            Some("TimeMarker + TimeScorer (this robot's last time)")
        }
        // `spatial` is knowmesh nav2's default estimator.
        (ArmKind::Estimator(K::Spatial), true) => Some("knowmesh nav2 on every robot"),
        (ArmKind::Estimator(K::Spatial), false) => Some("knowmesh nav2 on this robot alone"),
        (ArmKind::Estimator(K::Fleet), true) => {
            Some("knowmesh nav2 --estimator fleet on every robot")
        }
        _ => None,
    }
}

/// Configurations (estimator, regression) that ran with sharing both off and on.
fn paired_configs(cfg: &ExperimentConfig) -> Vec<Arm> {
    let mut configs: Vec<Arm> = Vec::new();
    for arm in &cfg.arms {
        let both = cfg
            .arms
            .iter()
            .any(|b| same_config(arm, b) && b.sharing != arm.sharing);
        if both && !configs.iter().any(|c| same_config(c, arm)) {
            configs.push(*arm);
        }
    }
    configs
}

impl SharingEffect {
    /// What turning sharing on changed for configuration `c` on one map.
    fn of(map: &str, c: &Arm, off: &ArmSummary, on: &ArmSummary) -> SharingEffect {
        let paired: Vec<f64> = off
            .per_seed
            .iter()
            .zip(&on.per_seed)
            .filter_map(|(a, b)| reduction(a.figures.mean_actual_cost, b.figures.mean_actual_cost))
            .collect();
        let (off, on) = (&off.figures, &on.figures);
        SharingEffect {
            map: map.to_string(),
            estimator: c.kind.name(),
            regression: c.regression,
            actual_cost_reduction: reduction(off.mean_actual_cost, on.mean_actual_cost),
            actual_cost_reduction_seed_mean: ratio(paired.iter().sum(), paired.len()),
            actual_cost_reduction_seed_sd: sd(&paired),
            actual_cost_reduction_away: reduction(
                off.mean_actual_cost_away,
                on.mean_actual_cost_away,
            ),
            estimated_cost_reduction: reduction(off.mean_estimated_cost, on.mean_estimated_cost),
            mean_regret_off: off.mean_regret,
            mean_regret_on: on.mean_regret,
            mape_off: off.mape,
            mape_on: on.mape,
            mape_stale_off: off.mape_stale,
            mape_stale_on: on.mape_stale,
            eta_error_off: off.eta_error,
            eta_error_on: on.eta_error,
        }
    }
}

/// The paper's table for configuration `c` on map `m`: one row per robot.
fn paper_rows(
    cfg: &ExperimentConfig,
    runs: &[RunResult],
    m: usize,
    label: &str,
    c: &Arm,
) -> Vec<PaperRow> {
    let mut rows = Vec::new();
    for (ri, robot) in cfg.robots.iter().enumerate() {
        let arm_runs = |sharing: bool| {
            let want = Arm { sharing, ..*c };
            accumulate(
                runs.iter().filter(move |r| r.map == m && r.arm == want),
                false,
                Some(ri),
            )
            .figures()
        };
        let (f_off, f_on) = (arm_runs(false), arm_runs(true));
        let v = |x: Option<f64>| x.unwrap_or(f64::NAN);
        rows.push(PaperRow {
            map: label.to_string(),
            robot: robot.clone(),
            estimator: c.kind.name(),
            regression: c.regression,
            estimated_off: v(f_off.mean_estimated_cost),
            estimated_on: v(f_on.mean_estimated_cost),
            estimated_reduction: v(reduction(
                f_off.mean_estimated_cost,
                f_on.mean_estimated_cost,
            )),
            actual_off: v(f_off.mean_actual_cost),
            actual_on: v(f_on.mean_actual_cost),
            actual_reduction: v(reduction(f_off.mean_actual_cost, f_on.mean_actual_cost)),
        });
    }
    rows
}

/// How far `static` (without sharing) is above the oracle, per map.
fn room(cfg: &ExperimentConfig, arms: &[ArmSummary]) -> Vec<Room> {
    cfg.maps
        .iter()
        .filter_map(|entry| {
            let a = arms
                .iter()
                .find(|a| a.map == entry.label && a.estimator == "static" && !a.sharing)?;
            let (act, orc) = (a.figures.mean_actual_cost?, a.figures.mean_oracle_cost?);
            Some(Room {
                map: entry.label.clone(),
                static_mean_actual_cost: act,
                mean_oracle_cost: orc,
                room: act / orc - 1.0,
                static_mean_regret: a.figures.mean_regret?,
            })
        })
        .collect()
}

/// The late joiner's first plans, per arm.
fn late_joiner(cfg: &ExperimentConfig, runs: &[RunResult]) -> LateJoiner {
    let mut late_arms = Vec::new();
    for (m, entry) in cfg.maps.iter().enumerate() {
        for arm in &cfg.arms {
            let of_arm = || runs.iter().filter(move |r| r.map == m && r.arm == *arm);
            let per_seed = per_seed(cfg, of_arm, true);
            let joins: Vec<f64> = of_arm()
                .filter_map(|r| r.late_join_at)
                .map(|t| t as f64 / 1e9)
                .collect();
            late_arms.push(LateArm {
                map: entry.label.clone(),
                estimator: arm.kind.name(),
                regression: arm.regression,
                sharing: arm.sharing,
                joined_at_s: ratio(joins.iter().sum(), joins.len()).unwrap_or(f64::NAN),
                figures: accumulate(of_arm(), true, None).figures(),
                mean_regret_sd: sd_of(&per_seed, |f| f.mean_regret),
                eta_error_sd: sd_of(&per_seed, |f| f.eta_error),
            });
        }
    }
    LateJoiner {
        robot: crate::run::late_joiner_id(&cfg.robots),
        plans: cfg.late_plans.min(cfg.plans),
        arms: late_arms,
    }
}

fn reg(r: Option<usize>) -> String {
    r.map_or("-".to_string(), |r| r.to_string())
}

fn pct(x: Option<f64>) -> String {
    x.map_or("n/a".to_string(), |x| format!("{:.1}", 100.0 * x))
}

fn num(x: Option<f64>) -> String {
    x.map_or("n/a".to_string(), |x| format!("{x:.2}"))
}

/// `mean±sd`, scaled (100 for percent).
fn pm(x: Option<f64>, sd: Option<f64>, scale: f64) -> String {
    match (x, sd) {
        (Some(x), Some(sd)) => format!("{:.2}±{:.2}", x * scale, sd * scale),
        (Some(x), None) => format!("{:.2}", x * scale),
        _ => "n/a".into(),
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ExperimentError + '_ {
    move |source| ExperimentError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Writes `plans.csv`, `traversals.csv`, `summary.json` and `path-costs.svg` into `dir`.
pub fn write_outputs(
    dir: &Path,
    cfg: &ExperimentConfig,
    runs: &[RunResult],
    summary: &Summary,
) -> Result<(), ExperimentError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let plans_path = dir.join("plans.csv");
    let trav_path = dir.join("traversals.csv");
    let (plans, traversals) = csv_text(cfg, runs);
    std::fs::write(&plans_path, plans).map_err(io_err(&plans_path))?;
    std::fs::write(&trav_path, traversals).map_err(io_err(&trav_path))?;
    let json_path = dir.join("summary.json");
    let mut f = std::fs::File::create(&json_path).map_err(io_err(&json_path))?;
    serde_json::to_writer_pretty(&mut f, summary).map_err(|e| io_err(&json_path)(e.into()))?;
    writeln!(f).map_err(io_err(&json_path))?;
    crate::plot::path_costs(&dir.join("path-costs.svg"), summary)?;
    Ok(())
}

/// The two CSVs. Runs in grid order; within a run, by robot then plan.
pub fn csv_text(cfg: &ExperimentConfig, runs: &[RunResult]) -> (String, String) {
    // The odd-pass world adds a column to each (the plain world's CSVs
    // stay as they were).
    let odd = cfg.scenario.passes.odd;
    let mut plans = String::from(
        "seed,map,estimator,regression,sharing,robot,late_joiner,plan,from,to,away,departure_s,estimated_cost_s,eta_p10_s,eta_p90_s,actual_cost_s,oracle_cost_s,deadline_s,regret,eta_error,edges,path",
    );
    plans.push_str(if odd { ",single_pass_flip\n" } else { "\n" });
    let mut trav = String::from(
        "seed,map,estimator,regression,sharing,robot,late_joiner,plan,step,origin,dest,start_s,est_mean_s,est_var_s2,true_s,stale,known_peer_obs,away",
    );
    trav.push_str(if odd { ",hold_s\n" } else { "\n" });
    let late_id = crate::run::late_joiner_id(&cfg.robots);
    for r in runs {
        let map = &cfg.maps[r.map].map;
        let label = &cfg.maps[r.map].label;
        let robot = |i: usize| cfg.robots.get(i).map_or(late_id.as_str(), |s| s.as_str());
        let head = format!(
            "{},{},{},{},{}",
            r.seed,
            label,
            r.arm.kind.name(),
            r.arm.regression.map(|x| x.to_string()).unwrap_or_default(),
            r.arm.sharing
        );
        let mut ps: Vec<&PlanRecord> = r.plans.iter().collect();
        ps.sort_by_key(|p| (p.robot, p.index));
        for p in ps {
            let path: Vec<&str> = p.nodes.iter().map(|&n| map.node(n).id.as_str()).collect();
            let (lo, hi) = p
                .eta_interval
                .map_or((String::new(), String::new()), |(lo, hi)| {
                    (lo.to_string(), hi.to_string())
                });
            let _ = write!(
                plans,
                "{head},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                robot(p.robot),
                p.late_joiner,
                p.index,
                map.node(p.from).id,
                map.node(p.to).id,
                p.away,
                p.departure as f64 / 1e9,
                p.estimated_cost_s,
                lo,
                hi,
                p.actual_cost_s,
                p.oracle_cost_s,
                p.deadline_s,
                p.regret(),
                p.eta_error(),
                p.nodes.len().saturating_sub(1),
                path.join(" ")
            );
            if odd {
                let flip = p
                    .single_pass_flip
                    .map(|f| f.to_string())
                    .unwrap_or_default();
                let _ = write!(plans, ",{flip}");
            }
            plans.push('\n');
        }
        let mut ts: Vec<&TraversalRecord> = r.traversals.iter().collect();
        ts.sort_by_key(|t| (t.robot, t.plan, t.step));
        for t in ts {
            let (o, d) = map.edge_ids(t.edge);
            let _ = write!(
                trav,
                "{head},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                robot(t.robot),
                t.late_joiner,
                t.plan,
                t.step,
                o,
                d,
                t.start as f64 / 1e9,
                t.estimate.mean,
                t.estimate.variance,
                t.true_s,
                t.stale,
                t.known_peer_obs,
                t.away
            );
            if odd {
                let _ = write!(trav, ",{}", t.hold_s);
            }
            trav.push('\n');
        }
    }
    (plans, trav)
}
