//! The files: `plans.csv`, `traversals.csv`, `summary.json` and the plot.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use super::Summary;
use crate::run::{PlanRecord, RunResult, TraversalRecord};
use crate::{ExperimentConfig, ExperimentError};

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
