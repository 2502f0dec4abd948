//! The blocked-aisle study (`knowmesh experiment --blocked`): what robots
//! lose at blocked edges when each keeps what it met to itself, against a
//! fleet that shares its stops and the closures learned from them.
//!
//! The world shuts aisles for spells (`[blocks]` of the scenario). A robot
//! that reaches a blocked edge loses `detect_s` and is back at the edge's
//! origin; the stop is its brain's (two stops of one cause on an edge within
//! 10 min close it for 10 min, never the last way to a node), and it plans
//! again. Both arms share observations; they differ only in whether stops
//! and closures reach the other robots (before each plan, as observations
//! do: a robot mid-path does not hear of a closure ahead).

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::run::RunResult;
use crate::{ExperimentConfig, ExperimentError};

/// Mean and sample standard deviation over seeds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Spread {
    pub mean: f64,
    pub sd: f64,
}

impl Spread {
    fn of(xs: &[f64]) -> Spread {
        let n = xs.len() as f64;
        if xs.is_empty() {
            return Spread::default();
        }
        let mean = xs.iter().sum::<f64>() / n;
        let sd = if xs.len() > 1 {
            (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Spread { mean, sd }
    }
}

/// One arm on one map, over every seed.
#[derive(Debug, Clone, Serialize)]
pub struct BlockedRow {
    pub map: String,
    pub estimator: String,
    pub closures_shared: bool,
    pub seeds: usize,
    pub plans: usize,
    /// Times robots found an edge blocked and turned back.
    pub stops: u64,
    /// Time lost at blocked edges, seconds, all seeds.
    pub lost_s: f64,
    /// Time lost at blocked edges per plan, seconds (per-seed spread).
    pub lost_per_plan_s: Spread,
    /// Driving time per plan, seconds (detours included).
    pub drive_per_plan_s: Spread,
    /// Driving plus time lost, per plan, seconds.
    pub total_per_plan_s: Spread,
    pub closures_learned: u64,
    pub openings: u64,
    pub tasks_given_up: u64,
    /// When the fleet finished, hours of mission time (mean over seeds).
    pub makespan_h: f64,
}

/// What sharing closures changes for one estimator on one map.
#[derive(Debug, Clone, Serialize)]
pub struct ClosureEffect {
    pub map: String,
    pub estimator: String,
    /// Time lost at blocked edges, shared against own: `1 - shared / own`, %.
    pub lost_reduction_pct: Option<f64>,
    /// The same per seed (mean ± sd over seeds with a loss in the own arm).
    pub lost_reduction_per_seed_pct: Spread,
    /// Per-plan driving plus loss, `1 - shared / own`, %.
    pub total_reduction_pct: Option<f64>,
}

/// The study's figures.
#[derive(Debug, Clone, Serialize)]
pub struct BlockedSummary {
    pub spells_per_hour: f64,
    pub spell_min_s: f64,
    pub spell_max_s: f64,
    pub detect_s: f64,
    pub robots: usize,
    pub plans_per_robot: usize,
    pub rows: Vec<BlockedRow>,
    pub effects: Vec<ClosureEffect>,
}

fn per_plan(runs: &[&RunResult], f: impl Fn(&RunResult) -> f64) -> Spread {
    let xs: Vec<f64> = runs
        .iter()
        .filter(|r| !r.plans.is_empty())
        .map(|r| f(r) / r.plans.len() as f64)
        .collect();
    Spread::of(&xs)
}

impl BlockedSummary {
    pub fn build(cfg: &ExperimentConfig, runs: &[RunResult]) -> BlockedSummary {
        let b = &cfg.scenario.blocks;
        let mut rows = Vec::new();
        let mut effects = Vec::new();
        for (m, entry) in cfg.maps.iter().enumerate() {
            for arm in &cfg.arms {
                let rs: Vec<&RunResult> = runs
                    .iter()
                    .filter(|r| r.map == m && r.arm == *arm)
                    .collect();
                let plans: usize = rs.iter().map(|r| r.plans.len()).sum();
                let drive = |r: &RunResult| r.plans.iter().map(|p| p.actual_cost_s).sum::<f64>();
                rows.push(BlockedRow {
                    map: entry.label.clone(),
                    estimator: arm.kind.name().to_string()
                        + &arm
                            .regression
                            .map(|r| format!(" reg {r}"))
                            .unwrap_or_default(),
                    closures_shared: arm.closures,
                    seeds: rs.len(),
                    plans,
                    stops: rs.iter().map(|r| r.blocks.stops).sum(),
                    lost_s: rs.iter().map(|r| r.blocks.lost_s).sum(),
                    lost_per_plan_s: per_plan(&rs, |r| r.blocks.lost_s),
                    drive_per_plan_s: per_plan(&rs, drive),
                    total_per_plan_s: per_plan(&rs, |r| drive(r) + r.blocks.lost_s),
                    closures_learned: rs.iter().map(|r| r.blocks.closures).sum(),
                    openings: rs.iter().map(|r| r.blocks.openings).sum(),
                    tasks_given_up: rs.iter().map(|r| r.blocks.skipped).sum(),
                    makespan_h: rs.iter().map(|r| r.blocks.makespan_s).sum::<f64>()
                        / rs.len().max(1) as f64
                        / 3600.0,
                });
            }
            // Own against shared, per configuration.
            for own in cfg.arms.iter().filter(|a| !a.closures) {
                let shared = crate::Arm {
                    closures: true,
                    ..*own
                };
                if !cfg.arms.contains(&shared) {
                    continue;
                }
                let of = |arm: &crate::Arm| -> Vec<&RunResult> {
                    runs.iter()
                        .filter(|r| r.map == m && r.arm == *arm)
                        .collect()
                };
                let (o, s) = (of(own), of(&shared));
                let total = |rs: &[&RunResult]| -> (f64, f64) {
                    let lost: f64 = rs.iter().map(|r| r.blocks.lost_s).sum();
                    let all: f64 = rs
                        .iter()
                        .map(|r| {
                            r.blocks.lost_s + r.plans.iter().map(|p| p.actual_cost_s).sum::<f64>()
                        })
                        .sum();
                    (lost, all)
                };
                let ((ol, oa), (sl, sa)) = (total(&o), total(&s));
                let per_seed: Vec<f64> = o
                    .iter()
                    .filter_map(|ro| {
                        let rs = s.iter().find(|r| r.seed == ro.seed)?;
                        (ro.blocks.lost_s > 0.0)
                            .then(|| 100.0 * (1.0 - rs.blocks.lost_s / ro.blocks.lost_s))
                    })
                    .collect();
                effects.push(ClosureEffect {
                    map: entry.label.clone(),
                    estimator: own.kind.name().to_string(),
                    lost_reduction_pct: (ol > 0.0).then(|| 100.0 * (1.0 - sl / ol)),
                    lost_reduction_per_seed_pct: Spread::of(&per_seed),
                    total_reduction_pct: (oa > 0.0).then(|| 100.0 * (1.0 - sa / oa)),
                });
            }
        }
        BlockedSummary {
            spells_per_hour: b.per_hour,
            spell_min_s: b.min_s,
            spell_max_s: b.max_s,
            detect_s: b.detect_s,
            robots: cfg.robots.len(),
            plans_per_robot: cfg.plans,
            rows,
            effects,
        }
    }

    /// The stdout tables.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Blocked aisles: {} spells an hour anywhere on the map, each {:.0}-{:.0} s; a robot \
             loses {:.0} s at a blocked edge.\n{} robots x {} plans; both arms share observations.",
            self.spells_per_hour,
            self.spell_min_s,
            self.spell_max_s,
            self.detect_s,
            self.robots,
            self.plans_per_robot
        );
        let _ = writeln!(
            s,
            "\n{:<14} {:<10} {:<8} {:>6} {:>7} {:>9} {:>16} {:>16} {:>8} {:>7}",
            "map",
            "estimator",
            "closures",
            "plans",
            "stops",
            "lost s",
            "lost s/plan",
            "drive+lost/plan",
            "learned",
            "gave up"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:<14} {:<10} {:<8} {:>6} {:>7} {:>9.0} {:>16} {:>16} {:>8} {:>7}",
                r.map,
                r.estimator,
                if r.closures_shared { "shared" } else { "own" },
                r.plans,
                r.stops,
                r.lost_s,
                format!(
                    "{:.2} ± {:.2}",
                    r.lost_per_plan_s.mean, r.lost_per_plan_s.sd
                ),
                format!(
                    "{:.1} ± {:.1}",
                    r.total_per_plan_s.mean, r.total_per_plan_s.sd
                ),
                r.closures_learned,
                r.tasks_given_up
            );
        }
        let _ = writeln!(
            s,
            "\nWhat sharing closures changes (1 - shared / own, %): time lost at blocked edges \
             (pooled; per seed mean ± sd), and driving plus lost time:"
        );
        for e in &self.effects {
            let pct = |x: Option<f64>| x.map_or("n/a".to_string(), |v| format!("{v:+.1}"));
            let _ = writeln!(
                s,
                "  {:<14} {:<10} lost {:>7} ({:+.1} ± {:.1})   total {:>6}",
                e.map,
                e.estimator,
                pct(e.lost_reduction_pct),
                e.lost_reduction_per_seed_pct.mean,
                e.lost_reduction_per_seed_pct.sd,
                pct(e.total_reduction_pct)
            );
        }
        s
    }

    /// `blocked.json` and `blocked.csv` (one row per run) in `dir`.
    pub fn write(
        &self,
        dir: &Path,
        cfg: &ExperimentConfig,
        runs: &[RunResult],
    ) -> Result<(), ExperimentError> {
        let io = |p: &Path| {
            let p = p.display().to_string();
            move |source| ExperimentError::Io {
                path: p.clone(),
                source,
            }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let json = dir.join("blocked.json");
        let mut f = std::fs::File::create(&json).map_err(io(&json))?;
        serde_json::to_writer_pretty(&mut f, self).map_err(|e| io(&json)(e.into()))?;
        writeln!(f).map_err(io(&json))?;
        let header = [
            "seed",
            "map",
            "estimator",
            "closures",
            "plans",
            "stops",
            "lost_s",
            "drive_s",
            "closures_learned",
            "openings",
            "tasks_given_up",
            "makespan_s",
        ];
        let rows = runs
            .iter()
            .map(|r| {
                let drive: f64 = r.plans.iter().map(|p| p.actual_cost_s).sum();
                vec![
                    r.seed.to_string(),
                    cfg.maps[r.map].label.clone(),
                    r.arm.kind.name().to_string(),
                    (if r.arm.closures { "shared" } else { "own" }).to_string(),
                    r.plans.len().to_string(),
                    r.blocks.stops.to_string(),
                    format!("{:.3}", r.blocks.lost_s),
                    format!("{drive:.3}"),
                    r.blocks.closures.to_string(),
                    r.blocks.openings.to_string(),
                    r.blocks.skipped.to_string(),
                    format!("{:.1}", r.blocks.makespan_s),
                ]
            })
            .collect();
        crate::report::write_csv(&dir.join("blocked.csv"), &header, rows)
    }
}
