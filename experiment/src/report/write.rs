//! The files: `plans.csv`, `traversals.csv`, `summary.json` and the plot.

use std::io::Write as _;
use std::path::Path;

use ontology::Map;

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
    let odd = cfg.scenario.passes.odd;
    write_csv(
        &dir.join("plans.csv"),
        &plan_header(odd),
        plan_rows(cfg, runs),
    )?;
    write_csv(
        &dir.join("traversals.csv"),
        &traversal_header(odd),
        traversal_rows(cfg, runs),
    )?;
    let json_path = dir.join("summary.json");
    let mut f = std::fs::File::create(&json_path).map_err(io_err(&json_path))?;
    serde_json::to_writer_pretty(&mut f, summary).map_err(|e| io_err(&json_path)(e.into()))?;
    writeln!(f).map_err(io_err(&json_path))?;
    crate::plot::path_costs(&dir.join("path-costs.svg"), summary)?;
    Ok(())
}

/// One CSV file: the header, then the rows (quoted only where a field
/// needs it; `\n` ends each record).
pub(crate) fn write_csv(
    path: &Path,
    header: &[&str],
    rows: Vec<Vec<String>>,
) -> Result<(), ExperimentError> {
    let err = |e: csv::Error| io_err(path)(e.into());
    let mut w = csv::Writer::from_path(path).map_err(err)?;
    w.write_record(header).map_err(err)?;
    for row in &rows {
        w.write_record(row).map_err(err)?;
    }
    w.flush().map_err(io_err(path))
}

/// Columns of every plan. The odd-pass world adds one (the plain world's
/// CSVs stay as they were).
fn plan_header(odd: bool) -> Vec<&'static str> {
    let mut h = vec![
        "seed",
        "map",
        "estimator",
        "regression",
        "sharing",
        "robot",
        "late_joiner",
        "plan",
        "from",
        "to",
        "away",
        "departure_s",
        "estimated_cost_s",
        "eta_p10_s",
        "eta_p90_s",
        "actual_cost_s",
        "oracle_cost_s",
        "deadline_s",
        "regret",
        "eta_error",
        "edges",
        "path",
    ];
    if odd {
        h.push("single_pass_flip");
    }
    h
}

/// Columns of every traversal; the odd-pass world adds one.
fn traversal_header(odd: bool) -> Vec<&'static str> {
    let mut h = vec![
        "seed",
        "map",
        "estimator",
        "regression",
        "sharing",
        "robot",
        "late_joiner",
        "plan",
        "step",
        "origin",
        "dest",
        "start_s",
        "est_mean_s",
        "est_var_s2",
        "true_s",
        "stale",
        "known_peer_obs",
        "away",
    ];
    if odd {
        h.push("hold_s");
    }
    h
}

/// What a run's rows share: its map, its first five columns, its robots' names.
struct RunColumns<'a> {
    map: &'a Map,
    head: [String; 5],
    robots: &'a [String],
    late_id: &'a str,
}

impl<'a> RunColumns<'a> {
    fn of(cfg: &'a ExperimentConfig, r: &RunResult, late_id: &'a str) -> Self {
        RunColumns {
            map: &cfg.maps[r.map].map,
            head: [
                r.seed.to_string(),
                cfg.maps[r.map].label.clone(),
                r.arm.kind.name().to_string(),
                r.arm.regression.map(|x| x.to_string()).unwrap_or_default(),
                r.arm.sharing.to_string(),
            ],
            robots: &cfg.robots,
            late_id,
        }
    }

    /// Robot `i`'s name (past the fleet: the late joiner).
    fn robot(&self, i: usize) -> String {
        self.robots
            .get(i)
            .map_or(self.late_id, |s| s.as_str())
            .to_string()
    }

    /// The five run columns followed by `rest`.
    fn row(&self, rest: impl IntoIterator<Item = String>) -> Vec<String> {
        self.head.iter().cloned().chain(rest).collect()
    }
}

/// Every plan's row. Runs in grid order; within a run, by robot then plan.
fn plan_rows(cfg: &ExperimentConfig, runs: &[RunResult]) -> Vec<Vec<String>> {
    let odd = cfg.scenario.passes.odd;
    let late_id = crate::run::late_joiner_id(&cfg.robots);
    let mut rows = Vec::new();
    for r in runs {
        let run = RunColumns::of(cfg, r, &late_id);
        let mut ps: Vec<&PlanRecord> = r.plans.iter().collect();
        ps.sort_by_key(|p| (p.robot, p.index));
        rows.extend(ps.into_iter().map(|p| plan_row(&run, p, odd)));
    }
    rows
}

fn plan_row(run: &RunColumns, p: &PlanRecord, odd: bool) -> Vec<String> {
    let map = run.map;
    let path: Vec<&str> = p.nodes.iter().map(|&n| map.node(n).id.as_str()).collect();
    let (lo, hi) = p
        .eta_interval
        .map_or((String::new(), String::new()), |(lo, hi)| {
            (lo.to_string(), hi.to_string())
        });
    let mut row = run.row([
        run.robot(p.robot),
        p.late_joiner.to_string(),
        p.index.to_string(),
        map.node(p.from).id.clone(),
        map.node(p.to).id.clone(),
        p.away.to_string(),
        (p.departure as f64 / 1e9).to_string(),
        p.estimated_cost_s.to_string(),
        lo,
        hi,
        p.actual_cost_s.to_string(),
        p.oracle_cost_s.to_string(),
        p.deadline_s.to_string(),
        p.regret().to_string(),
        p.eta_error().to_string(),
        p.nodes.len().saturating_sub(1).to_string(),
        path.join(" "),
    ]);
    if odd {
        row.push(
            p.single_pass_flip
                .map(|f| f.to_string())
                .unwrap_or_default(),
        );
    }
    row
}

/// Every traversal's row. Runs in grid order; within a run, by robot, plan, step.
fn traversal_rows(cfg: &ExperimentConfig, runs: &[RunResult]) -> Vec<Vec<String>> {
    let odd = cfg.scenario.passes.odd;
    let late_id = crate::run::late_joiner_id(&cfg.robots);
    let mut rows = Vec::new();
    for r in runs {
        let run = RunColumns::of(cfg, r, &late_id);
        let mut ts: Vec<&TraversalRecord> = r.traversals.iter().collect();
        ts.sort_by_key(|t| (t.robot, t.plan, t.step));
        rows.extend(ts.into_iter().map(|t| traversal_row(&run, t, odd)));
    }
    rows
}

fn traversal_row(run: &RunColumns, t: &TraversalRecord, odd: bool) -> Vec<String> {
    let (o, d) = run.map.edge_ids(t.edge);
    let mut row = run.row([
        run.robot(t.robot),
        t.late_joiner.to_string(),
        t.plan.to_string(),
        t.step.to_string(),
        o.to_string(),
        d.to_string(),
        (t.start as f64 / 1e9).to_string(),
        t.estimate.mean.to_string(),
        t.estimate.variance.to_string(),
        t.true_s.to_string(),
        t.stale.to_string(),
        t.known_peer_obs.to_string(),
        t.away.to_string(),
    ]);
    if odd {
        row.push(t.hold_s.to_string());
    }
    row
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_are_the_columns_the_csvs_always_had() {
        assert_eq!(
            plan_header(false).join(","),
            "seed,map,estimator,regression,sharing,robot,late_joiner,plan,from,to,away,departure_s,estimated_cost_s,eta_p10_s,eta_p90_s,actual_cost_s,oracle_cost_s,deadline_s,regret,eta_error,edges,path"
        );
        assert_eq!(plan_header(true).last(), Some(&"single_pass_flip"));
        assert_eq!(
            traversal_header(false).join(","),
            "seed,map,estimator,regression,sharing,robot,late_joiner,plan,step,origin,dest,start_s,est_mean_s,est_var_s2,true_s,stale,known_peer_obs,away"
        );
        assert_eq!(traversal_header(true).last(), Some(&"hold_s"));
    }

    #[test]
    fn a_csv_is_fields_joined_by_commas_and_lines_by_newlines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let rows = vec![
            vec!["p1 j_1_0 p2".to_string(), String::new(), "0.5".to_string()],
            vec!["1".to_string(), "true".to_string(), "-1e-7".to_string()],
        ];
        write_csv(&path, &["a", "b", "c"], rows).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "a,b,c\np1 j_1_0 p2,,0.5\n1,true,-1e-7\n"
        );
    }

    #[test]
    fn a_row_of_another_length_is_an_error_not_a_ragged_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let rows = vec![vec!["1".to_string()]];
        assert!(write_csv(&path, &["a", "b"], rows).is_err());
    }
}
