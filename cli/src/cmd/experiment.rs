//! `knowmesh experiment`: reproduce the paper's Experiments I and II.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use estimator::{EstimatorKind, REGRESSION_RANGE};
use world::Scenario;

use knowmesh_experiment::blocked::BlockedSummary;
use knowmesh_experiment::{
    Arm, ArmKind, ExperimentConfig, ExperimentError, MapEntry, Summary, Transport,
};

/// Reproduce the paper's Experiments I (no sharing) and II (sharing), with honest figures.
///
/// Every robot runs the agent's brain (ontology store, fetch, estimator,
/// Dijkstra) on a simulated mission clock; the world's truth decides what
/// each traversal really took. Prints the paper's table (average path cost,
/// sharing off against on) and next to it actual cost, regret against an
/// oracle, ETA error and MAPE, with the spread across seeds.
///
/// Examples:
///   knowmesh experiment --out /tmp/exp
///   knowmesh experiment --maps map1 --robots 3 --plans 20 --seeds 2 --estimators static,fleet
///   knowmesh experiment --maps shared/data/nav2/depot.geojson --late-joiner --transport zenoh
///   knowmesh experiment --odd-passes on --seed 101 --out /tmp/odd
///   knowmesh experiment --blocked --estimators spatial --out /tmp/blocked
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct ExperimentArgs {
    /// Built-in map names or map files (TOML, JSON, Nav2 GeoJSON), comma-separated or repeated;
    /// `corridor` is a small Nav2 graph with one obvious best path.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "map1,map2,map3,corridor")]
    pub maps: Vec<String>,
    /// Robots in the fleet [default: the scenario's, else 4].
    #[arg(long)]
    pub robots: Option<String>,
    /// Plans per robot.
    #[arg(long, default_value = "100")]
    pub plans: String,
    /// Regression numbers of bilinear: a range 4..7 (inclusive), a list 4,6 or one number.
    #[arg(long, default_value = "4..7")]
    pub regression: String,
    /// Arms: static, last, bilinear, fleet, spatial and the reference bound, comma-separated.
    #[arg(long, default_value = "static,last,bilinear,fleet,spatial,bound")]
    pub estimators: String,
    /// Scenario file (TOML) for the simulated world.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Floor zones of the world: map (the map's zones, else 5 m grid cells:
    /// neighbouring edges share a floor) or per-edge (every directed edge its
    /// own zone: no spatial structure, the control) [default: the scenario's].
    #[arg(long, value_name = "LAYOUT")]
    pub zone_layout: Option<String>,
    /// The odd-pass world (holds on a small share of passes, a slow and a
    /// fast robot; world.md; robots report the time they stood held unless
    /// the scenario says `passes.holds_seen = false`): off, on, or both (the plain world's figures
    /// first, the odd-pass world's after them and in `<out>/odd-passes/`)
    /// [default: both; with --blocked: off, and both is refused].
    #[arg(long, value_name = "off|on|both")]
    pub odd_passes: Option<String>,
    /// First world seed [default: the scenario's, else 1].
    #[arg(long)]
    pub seed: Option<String>,
    /// Number of seeds (seed, seed+1, ...).
    #[arg(long, default_value = "5")]
    pub seeds: String,
    /// How fetches travel: local (in process) or zenoh (real peers on loopback).
    #[arg(long, default_value = "local")]
    pub transport: String,
    /// One extra robot joins half-way with an empty store.
    #[arg(long)]
    pub late_joiner: bool,
    /// Plans of the late joiner that are measured.
    #[arg(long, default_value = "10")]
    pub late_plans: String,
    /// An edge the robot has not driven itself for this long is stale (seconds).
    #[arg(long, default_value = "1800")]
    pub stale_after: String,
    /// Worker threads over independent runs (local transport).
    #[arg(long, default_value = "2")]
    pub jobs: String,
    /// Plan for deadlines: every estimator arm plans on each edge's travel
    /// time at this quantile (0.5 to 0.99, e.g. 0.9) instead of its mean, so
    /// uncertain edges cost more [default: the mean].
    #[arg(long, value_name = "Q")]
    pub plan_quantile: Option<String>,
    /// A plan is on time when its robot arrives within this many times the
    /// best possible path's time (the oracle's, at departure).
    #[arg(long, default_value = "1.25", value_name = "FACTOR")]
    pub deadline: String,
    /// The blocked-aisle study instead: aisles shut for spells (this many an
    /// hour anywhere on the map; given alone, the scenario's `[blocks]`
    /// rate, else 4); each estimator arm runs with sharing on, its robots'
    /// stops and learned closures kept to each robot, then shared. Reports
    /// the time lost at blocked edges (local transport only; no `bound`).
    #[arg(long, value_name = "PER_HOUR", num_args = 0..=1, default_missing_value = "")]
    pub blocked: Option<String>,
    /// Write plans.csv, traversals.csv, summary.json and path-costs.svg here
    /// (with --blocked: blocked.csv and blocked.json).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

fn count(flag: &'static str, value: &str, min: u64) -> Result<u64, ExperimentError> {
    let n: u64 = value
        .trim()
        .parse()
        .map_err(|_| ExperimentError::flag(flag, value, "expected a whole number"))?;
    if n < min {
        return Err(ExperimentError::flag(
            flag,
            value,
            format!("must be at least {min}"),
        ));
    }
    Ok(n)
}

/// `4..7` (inclusive, as in the paper), `4..=7`, `4,6` or `5`.
pub fn parse_regression(value: &str) -> Result<Vec<usize>, ExperimentError> {
    let bad = |reason: &str| ExperimentError::flag("regression", value, reason.to_string());
    let num = |s: &str| {
        s.trim()
            .parse::<usize>()
            .map_err(|_| bad("expected a range like 4..7, a list like 4,6 or a number"))
    };
    let mut out: Vec<usize> = if let Some((a, b)) = value.split_once("..") {
        let (a, b) = (num(a)?, num(b.strip_prefix('=').unwrap_or(b))?);
        if a > b {
            return Err(bad("the range is empty (start after end)"));
        }
        (a..=b).collect()
    } else {
        value.split(',').map(num).collect::<Result<_, _>>()?
    };
    if let Some(r) = out.iter().find(|r| !REGRESSION_RANGE.contains(r)) {
        return Err(bad(&format!(
            "regression number {r} is out of range (valid: 4 to 7)"
        )));
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// The arms, in output order: each configuration sharing off, then on.
pub fn parse_arms(estimators: &str, regression: &[usize]) -> Result<Vec<Arm>, ExperimentError> {
    let mut kinds: Vec<ArmKind> = Vec::new();
    for name in estimators.split(',').map(str::trim) {
        let kind = if name == "bound" {
            ArmKind::Bound
        } else {
            ArmKind::Estimator(name.parse::<EstimatorKind>().map_err(|_| {
                ExperimentError::flag(
                    "estimators",
                    estimators,
                    format!(
                        "unknown estimator {name:?} (valid: static, last, bilinear, fleet, spatial, bound)"
                    ),
                )
            })?)
        };
        if !kinds.contains(&kind) {
            kinds.push(kind);
        }
    }
    let mut arms = Vec::new();
    for kind in kinds {
        let regs: Vec<Option<usize>> = match kind {
            ArmKind::Estimator(EstimatorKind::Bilinear) => {
                regression.iter().map(|&r| Some(r)).collect()
            }
            _ => vec![None],
        };
        for regression in regs {
            for sharing in [false, true] {
                arms.push(Arm {
                    kind,
                    regression,
                    sharing,
                    closures: false,
                });
            }
        }
    }
    Ok(arms)
}

/// Which worlds `--odd-passes` asks for, in output order: the plain world
/// (`false`), the odd-pass world (`true`).
pub fn parse_worlds(value: &str) -> Result<Vec<bool>, ExperimentError> {
    match value.trim() {
        "off" => Ok(vec![false]),
        "on" => Ok(vec![true]),
        "both" => Ok(vec![false, true]),
        _ => Err(ExperimentError::flag(
            "odd-passes",
            value,
            "expected off, on or both",
        )),
    }
}

/// The worlds this run asks for: `--odd-passes` (default both), or with
/// `--blocked` one world (default off: the blocked-aisle study reports one
/// world's time lost).
pub fn worlds(args: &ExperimentArgs) -> Result<Vec<bool>, ExperimentError> {
    let value = args.odd_passes.as_deref();
    if args.blocked.is_none() {
        return parse_worlds(value.unwrap_or("both"));
    }
    let worlds = parse_worlds(value.unwrap_or("off"))?;
    if worlds.len() > 1 {
        return Err(ExperimentError::flag(
            "odd-passes",
            value.unwrap_or_default(),
            "the blocked-aisle study runs in one world: off or on",
        ));
    }
    Ok(worlds)
}

/// Builds the grid from the flags, validating each.
pub fn config(args: &ExperimentArgs) -> Result<ExperimentConfig, ExperimentError> {
    if args.maps.is_empty() || args.maps.iter().any(|m| m.trim().is_empty()) {
        return Err(ExperimentError::flag(
            "maps",
            &args.maps.join(","),
            "name a built-in map (map1, map2, map3) or a map file",
        ));
    }
    let mut maps: Vec<MapEntry> = Vec::new();
    for spec in &args.maps {
        let map = knowmesh_experiment::maps::load(spec.trim())?;
        let mut label = map.name().to_string();
        if maps.iter().any(|m| m.label == label) {
            label = format!("{label}#{}", maps.len() + 1);
        }
        maps.push(MapEntry {
            label,
            map: Arc::new(map),
        });
    }
    let mut scenario = match &args.scenario {
        Some(path) => Scenario::load(path)?,
        None => Scenario::default(),
    };
    if let Some(layout) = &args.zone_layout {
        scenario.floor.zone_layout = layout
            .trim()
            .parse()
            .map_err(|e: String| ExperimentError::flag("zone-layout", layout, e))?;
    }
    let robots: Vec<String> = match &args.robots {
        Some(v) => {
            let n = count("robots", v, 1)? as usize;
            if let Some(ids) = &scenario.robot_ids {
                if ids.len() != n {
                    return Err(ExperimentError::flag(
                        "robots",
                        v,
                        format!("the scenario names {} robots", ids.len()),
                    ));
                }
                ids.clone()
            } else {
                (1..=n).map(|i| format!("r{i}")).collect()
            }
        }
        None if args.scenario.is_some() => scenario.robot_ids(),
        None => (1..=4).map(|i| format!("r{i}")).collect(),
    };
    let plans = count("plans", &args.plans, 1)? as usize;
    let regression = parse_regression(&args.regression)?;
    let mut arms = parse_arms(&args.estimators, &regression)?;
    if let Some(rate) = &args.blocked {
        let per_hour = if rate.trim().is_empty() {
            if scenario.blocks.per_hour > 0.0 {
                scenario.blocks.per_hour
            } else {
                4.0
            }
        } else {
            rate.trim()
                .parse::<f64>()
                .ok()
                .filter(|r| r.is_finite() && *r > 0.0 && *r <= 1000.0)
                .ok_or_else(|| {
                    ExperimentError::flag(
                        "blocked",
                        rate,
                        "expected spells per hour, above 0 and at most 1000",
                    )
                })?
        };
        scenario.blocks.per_hour = per_hour;
        scenario.validate()?;
        if args.transport != "local" {
            return Err(ExperimentError::flag(
                "transport",
                &args.transport,
                "the blocked-aisle study runs on the local transport only",
            ));
        }
        arms = arms
            .into_iter()
            .filter(|a| a.sharing && a.kind != ArmKind::Bound)
            .flat_map(|a| [false, true].map(|closures| Arm { closures, ..a }))
            .collect();
        if arms.is_empty() {
            return Err(ExperimentError::flag(
                "estimators",
                &args.estimators,
                "the blocked-aisle study needs an estimator (bound ignores closures)",
            ));
        }
    }
    let first = match &args.seed {
        Some(v) => count("seed", v, 0)?,
        None => scenario.seed,
    };
    let n_seeds = count("seeds", &args.seeds, 1)?;
    let seeds = (0..n_seeds)
        .map(|i| {
            first.checked_add(i).ok_or_else(|| {
                ExperimentError::flag("seed", &first.to_string(), "seed + seeds overflows")
            })
        })
        .collect::<Result<Vec<u64>, _>>()?;
    let transport = match args.transport.as_str() {
        "local" => Transport::Local,
        "zenoh" => Transport::Zenoh,
        other => {
            return Err(ExperimentError::flag(
                "transport",
                other,
                "expected local or zenoh",
            ))
        }
    };
    let late_plans = count("late-plans", &args.late_plans, 1)? as usize;
    let stale_after_s: f64 = args
        .stale_after
        .trim()
        .parse()
        .ok()
        .filter(|s: &f64| s.is_finite() && *s > 0.0)
        .ok_or_else(|| {
            ExperimentError::flag(
                "stale-after",
                &args.stale_after,
                "expected a positive number of seconds",
            )
        })?;
    let workers = count("jobs", &args.jobs, 1)? as usize;
    let plan_quantile = match &args.plan_quantile {
        None => None,
        Some(v) => Some(
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|q| (0.01..=0.99).contains(q))
                .ok_or_else(|| {
                    ExperimentError::flag(
                        "plan-quantile",
                        v,
                        "expected a quantile from 0.5 to 0.99",
                    )
                })?,
        ),
    };
    let deadline_factor = args
        .deadline
        .trim()
        .parse::<f64>()
        .ok()
        .filter(|f| f.is_finite() && *f >= 1.0)
        .ok_or_else(|| {
            ExperimentError::flag(
                "deadline",
                &args.deadline,
                "expected a factor of at least 1 on the best path's time",
            )
        })?;
    Ok(ExperimentConfig {
        maps,
        scenario,
        robots,
        plans,
        arms,
        seeds,
        transport,
        late_joiner: args.late_joiner,
        late_plans,
        stale_after_s,
        workers,
        plan_quantile,
        deadline_factor,
    })
}

pub fn run(args: ExperimentArgs) -> Result<ExitCode> {
    let cfg = config(&args)?;
    let worlds = worlds(&args)?;
    let runs_total = (worlds.len() * cfg.maps.len() * cfg.seeds.len() * cfg.arms.len()) as u64;
    let bar = indicatif::ProgressBar::new(runs_total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} experiment [{bar:30}] {pos}/{len} runs, {elapsed} ({eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut done = Vec::new();
    for odd in worlds {
        let mut cfg = cfg.clone();
        cfg.scenario.passes.odd = odd;
        let started = Instant::now();
        let runs = knowmesh_experiment::run_experiment(&cfg, &|| bar.inc(1))?;
        let wall = started.elapsed().as_secs_f64();
        let summary = Summary::build(&cfg, &runs, cfg.transport.name(), wall);
        done.push((cfg, runs, summary));
    }
    bar.finish_and_clear();
    if args.blocked.is_some() {
        let (cfg, runs, summary) = done.remove(0);
        let wall = summary.wall_time_s;
        let summary = BlockedSummary::build(&cfg, &runs);
        print!("{}", summary.render());
        println!("({} runs in {wall:.1} s)", runs.len());
        if let Some(dir) = &args.out {
            summary.write(dir, &cfg, &runs)?;
            println!("\nwrote {}/{{blocked.csv, blocked.json}}", dir.display());
        }
        return Ok(ExitCode::SUCCESS);
    }
    // The first world is the report's; a second (the odd-pass world, with
    // `both`) is rendered after it and written to `odd-passes/`.
    let second = (done.len() > 1).then(|| done.remove(1));
    let (cfg, runs, mut summary) = done.remove(0);
    summary.odd_pass_world = second.as_ref().map(|(_, _, s)| Box::new(s.clone()));
    print!("{}", summary.render());
    if let Some(dir) = &args.out {
        knowmesh_experiment::write_outputs(dir, &cfg, &runs, &summary)?;
        println!(
            "\nwrote {}/{{plans.csv, traversals.csv, summary.json, path-costs.svg}}",
            dir.display()
        );
        if let Some((cfg, runs, summary)) = &second {
            let dir = dir.join("odd-passes");
            knowmesh_experiment::write_outputs(&dir, cfg, runs, summary)?;
            println!(
                "wrote {}/{{plans.csv, traversals.csv, summary.json, path-costs.svg}} (the odd-pass world)",
                dir.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
