//! The figures: sums over plans and traversals, their spread across seeds,
//! and every table of [`Summary`] built from the runs.

use super::{
    ArmSummary, Figures, LateArm, LateJoiner, PaperRow, Room, SeedFigures, SharingEffect,
    StrengthSummary, Summary,
};
use crate::run::{PlanRecord, RunResult, TraversalRecord};
use crate::{Arm, ArmKind, ExperimentConfig};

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

pub(super) fn ratio(sum: f64, n: usize) -> Option<f64> {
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
        let (sharing_effect, paper_table) = sharing_and_paper_table(cfg, runs, &arms);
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
            holds_seen: cfg.scenario.passes.odd && cfg.scenario.passes.holds_seen,
            wall_time_s,
            arms,
            paper_table,
            sharing_effect,
            room,
            late_joiner,
            odd_pass_world: None,
        }
    }
}

/// What sharing changes for every configuration that ran both ways, per
/// map, and the paper's table of those configurations (no `bound`).
fn sharing_and_paper_table(
    cfg: &ExperimentConfig,
    runs: &[RunResult],
    arms: &[ArmSummary],
) -> (Vec<SharingEffect>, Vec<PaperRow>) {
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
    (sharing_effect, paper_table)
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
