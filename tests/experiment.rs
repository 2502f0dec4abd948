//! Tests of `knowmesh experiment`: each spawns the real binary on a small grid.

use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_knowmesh");

/// A small grid: one map, three robots, a few plans, one seed.
const SMALL: &[&str] = &[
    "experiment",
    "--maps",
    "map1",
    "--robots",
    "3",
    "--plans",
    "12",
    "--seeds",
    "1",
    "--seed",
    "7",
    "--estimators",
    "static,fleet,spatial,bilinear,bound",
    "--regression",
    "4",
];

fn run(args: &[&str], out: Option<&Path>) -> Output {
    let mut cmd = Command::new(BIN);
    cmd.args(args);
    if let Some(dir) = out {
        cmd.arg("--out").arg(dir);
    }
    cmd.output().expect("spawn knowmesh")
}

fn run_ok(args: &[&str], out: &Path) {
    let o = run(args, Some(out));
    assert!(
        o.status.success(),
        "knowmesh {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn read(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// Rows of a CSV as header-keyed maps (no field holds a comma).
fn csv(text: &str) -> Vec<HashMap<String, String>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    lines
        .map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            assert_eq!(fields.len(), header.len(), "row {l:?}");
            header
                .iter()
                .map(|h| h.to_string())
                .zip(fields.iter().map(|f| f.to_string()))
                .collect()
        })
        .collect()
}

fn num(row: &HashMap<String, String>, col: &str) -> f64 {
    row[col]
        .parse()
        .unwrap_or_else(|_| panic!("{col} = {:?}", row[col]))
}

/// Absolute percentage error of a traversal's estimate.
fn ape(r: &HashMap<String, String>) -> f64 {
    (num(r, "est_mean_s") - num(r, "true_s")).abs() / num(r, "true_s")
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&read(dir, "summary.json")).expect("summary.json parses")
}

#[test]
fn same_arguments_give_identical_csvs() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run_ok(SMALL, a.path());
    // Different worker count: results must not depend on thread timing.
    let mut args = SMALL.to_vec();
    args.extend(["--jobs", "1"]);
    run_ok(&args, b.path());
    for file in ["plans.csv", "traversals.csv"] {
        let (x, y) = (read(a.path(), file), read(b.path(), file));
        assert!(x.lines().count() > 10, "{file} has rows");
        assert!(x == y, "{file} differs between two runs");
    }
    let svg = read(a.path(), "path-costs.svg");
    assert!(svg.contains("<svg"), "an SVG plot is written");
}

#[test]
fn local_and_zenoh_transports_agree() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let base = [
        "experiment",
        "--maps",
        "map1",
        "--robots",
        "3",
        "--plans",
        "10",
        "--seeds",
        "1",
        "--seed",
        "3",
        "--estimators",
        "last,fleet",
    ];
    let mut local = base.to_vec();
    local.extend(["--transport", "local"]);
    let mut zenoh = base.to_vec();
    zenoh.extend(["--transport", "zenoh"]);
    run_ok(&local, a.path());
    run_ok(&zenoh, b.path());
    for file in ["plans.csv", "traversals.csv"] {
        assert!(
            read(a.path(), file) == read(b.path(), file),
            "{file} differs between local and zenoh"
        );
    }
    let (sa, sb) = (summary(a.path()), summary(b.path()));
    assert_eq!(sa["transport"], "local");
    assert_eq!(sb["transport"], "zenoh");
    assert_eq!(sa["arms"], sb["arms"]);
    // Sharing fetched over zenoh what it fetched in process, and that was
    // not nothing; without sharing nothing was fetched.
    for (arm_a, arm_b) in sa["arms"]
        .as_array()
        .unwrap()
        .iter()
        .zip(sb["arms"].as_array().unwrap())
    {
        let (fa, fb) = (
            arm_a["fetched"].as_u64().unwrap(),
            arm_b["fetched"].as_u64().unwrap(),
        );
        assert_eq!(fa, fb, "fetched in process and over zenoh: {arm_b}");
        if arm_b["sharing"] == true {
            assert!(fb > 0, "a sharing arm fetched nothing over zenoh: {arm_b}");
        } else {
            assert_eq!(fb, 0, "an arm without sharing fetched: {arm_b}");
        }
    }
}

#[test]
fn without_sharing_no_peer_observation_reaches_a_robot() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = SMALL.to_vec();
    args.push("--late-joiner");
    run_ok(&args, dir.path());
    let rows = csv(&read(dir.path(), "traversals.csv"));
    let off: Vec<_> = rows.iter().filter(|r| r["sharing"] == "false").collect();
    let on: Vec<_> = rows.iter().filter(|r| r["sharing"] == "true").collect();
    assert!(!off.is_empty() && !on.is_empty());
    assert!(
        off.iter().all(|r| r["known_peer_obs"] == "0"),
        "a sharing-off robot knew a peer's observation"
    );
    assert!(
        on.iter().any(|r| num(r, "known_peer_obs") > 0.0),
        "sharing on never brought a peer's observation"
    );
    // The late joiner catches up on its first plan only when sharing.
    let late_first = |sharing: &str| {
        rows.iter()
            .filter(|r| r["late_joiner"] == "true" && r["sharing"] == sharing && r["plan"] == "0")
            .map(|r| num(r, "known_peer_obs"))
            .fold(0.0, f64::max)
    };
    assert_eq!(late_first("false"), 0.0);
    assert!(late_first("true") > 0.0);
    let s = summary(dir.path());
    let late = &s["late_joiner"];
    assert!(
        late["arms"].as_array().is_some_and(|a| !a.is_empty()),
        "late_joiner figures: {late}"
    );
    assert!(late["arms"][0]["plans"].as_u64().unwrap() > 0);
}

fn close(a: f64, b: f64, what: &str) {
    let scale = a.abs().max(b.abs()).max(1e-12);
    assert!(
        (a - b).abs() / scale < 1e-9,
        "{what}: recomputed {a}, summary {b}"
    );
}

#[test]
fn summary_figures_recompute_from_the_csvs() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(SMALL, dir.path());
    let plans = csv(&read(dir.path(), "plans.csv"));
    let trav = csv(&read(dir.path(), "traversals.csv"));
    let s = summary(dir.path());
    let arms = s["arms"].as_array().unwrap();
    assert_eq!(
        arms.len(),
        10,
        "static, fleet, spatial, bilinear 4, bound, each off and on"
    );
    for arm in arms {
        let same = |r: &&HashMap<String, String>| {
            r["map"] == arm["map"].as_str().unwrap()
                && r["estimator"] == arm["estimator"].as_str().unwrap()
                && r["regression"]
                    == arm["regression"]
                        .as_u64()
                        .map(|x| x.to_string())
                        .unwrap_or_default()
                && r["sharing"] == arm["sharing"].as_bool().unwrap().to_string()
                && r["late_joiner"] == "false"
        };
        let ps: Vec<_> = plans.iter().filter(same).collect();
        let ts: Vec<_> = trav.iter().filter(same).collect();
        assert_eq!(ps.len() as u64, arm["plans"].as_u64().unwrap());
        assert_eq!(ps.len(), 3 * 12);
        let n = ps.len() as f64;
        let actual: f64 = ps.iter().map(|r| num(r, "actual_cost_s")).sum::<f64>() / n;
        let regret: f64 = ps
            .iter()
            .map(|r| num(r, "actual_cost_s") / num(r, "oracle_cost_s") - 1.0)
            .sum::<f64>()
            / n;
        let eta: f64 = ps
            .iter()
            .map(|r| {
                (num(r, "estimated_cost_s") - num(r, "actual_cost_s")).abs()
                    / num(r, "actual_cost_s")
            })
            .sum::<f64>()
            / n;
        let mape: f64 = ts.iter().map(|r| ape(r)).sum::<f64>() / ts.len() as f64;
        let stale: Vec<_> = ts.iter().filter(|r| r["stale"] == "true").collect();
        let label = format!(
            "{} {} {}",
            arm["estimator"], arm["regression"], arm["sharing"]
        );
        close(
            actual,
            arm["mean_actual_cost"].as_f64().unwrap(),
            &format!("{label} mean_actual_cost"),
        );
        close(
            regret,
            arm["mean_regret"].as_f64().unwrap(),
            &format!("{label} mean_regret"),
        );
        close(
            eta,
            arm["eta_error"].as_f64().unwrap(),
            &format!("{label} eta_error"),
        );
        close(
            mape,
            arm["mape"].as_f64().unwrap(),
            &format!("{label} mape"),
        );
        if !stale.is_empty() {
            let m = stale.iter().map(|r| ape(r)).sum::<f64>() / stale.len() as f64;
            close(
                m,
                arm["mape_stale"].as_f64().unwrap(),
                &format!("{label} mape_stale"),
            );
        }
        // The ETA intervals: every estimator arm gives one per plan, the
        // bound none; coverage is the share of actual costs inside.
        let with: Vec<_> = ps.iter().filter(|r| !r["eta_p10_s"].is_empty()).collect();
        if arm["estimator"] == "bound" {
            assert!(with.is_empty(), "{label}: the bound gives no interval");
            assert!(arm["interval_coverage"].is_null(), "{label}");
        } else {
            assert_eq!(with.len(), ps.len(), "{label}: an interval for every plan");
            let inside = with
                .iter()
                .filter(|r| {
                    let a = num(r, "actual_cost_s");
                    num(r, "eta_p10_s") <= a && a <= num(r, "eta_p90_s")
                })
                .count();
            close(
                inside as f64 / with.len() as f64,
                arm["interval_coverage"].as_f64().unwrap(),
                &format!("{label} interval_coverage"),
            );
            assert!(
                with.iter()
                    .all(|r| num(r, "eta_p10_s") <= num(r, "eta_p90_s")),
                "{label}: p10 <= p90"
            );
        }
        // Deadlines: 1.25 times the oracle's cost by default; on time is
        // the share of plans that arrived by it.
        for p in &ps {
            close(
                num(p, "deadline_s"),
                1.25 * num(p, "oracle_cost_s"),
                "deadline = 1.25 x oracle",
            );
        }
        let on_time = ps
            .iter()
            .filter(|r| num(r, "actual_cost_s") <= num(r, "deadline_s"))
            .count();
        close(
            on_time as f64 / n,
            arm["on_time"].as_f64().unwrap(),
            &format!("{label} on_time"),
        );
        // Every plan's actual cost is the sum of its traversals' true times.
        for p in &ps {
            let sum: f64 = ts
                .iter()
                .filter(|t| t["robot"] == p["robot"] && t["plan"] == p["plan"])
                .map(|t| num(t, "true_s"))
                .sum();
            close(
                sum,
                num(p, "actual_cost_s"),
                "plan actual = sum of traversals",
            );
        }
    }
}

#[test]
fn planning_on_a_quantile_changes_paths_and_keeps_the_mean_eta() {
    let (mean, q90) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run_ok(SMALL, mean.path());
    let mut args = SMALL.to_vec();
    args.extend(["--plan-quantile", "0.9"]);
    run_ok(&args, q90.path());
    let key = |r: &HashMap<String, String>| {
        format!(
            "{} {} {} {}",
            r["estimator"], r["sharing"], r["robot"], r["plan"]
        )
    };
    let paths = |dir: &Path| -> HashMap<String, String> {
        csv(&read(dir, "plans.csv"))
            .into_iter()
            .filter(|r| r["estimator"] == "fleet")
            .map(|r| (key(&r), r["path"].clone()))
            .collect()
    };
    let (a, b) = (paths(mean.path()), paths(q90.path()));
    assert!(
        a.iter().any(|(k, p)| b.get(k) != Some(p)),
        "planning on p90 chose the same paths as planning on the mean"
    );
    // The estimated cost stays the mean ETA: the sum of the path's estimates.
    let plans = csv(&read(q90.path(), "plans.csv"));
    let trav = csv(&read(q90.path(), "traversals.csv"));
    for p in plans
        .iter()
        .filter(|r| r["estimator"] == "fleet" && r["late_joiner"] == "false")
    {
        let sum: f64 = trav
            .iter()
            .filter(|t| key(t) == key(p))
            .map(|t| num(t, "est_mean_s"))
            .sum();
        close(
            sum,
            num(p, "estimated_cost_s"),
            "estimated cost = sum of edge means",
        );
    }
    assert_eq!(summary(q90.path())["plan_quantile"].as_f64(), Some(0.9));
}

#[test]
fn bad_flags_give_one_line_errors() {
    let cases: &[(&[&str], &str)] = &[
        (&["--plan-quantile", "1.5"], "--plan-quantile"),
        (&["--plan-quantile", "x"], "--plan-quantile"),
        (&["--deadline", "0.5"], "--deadline"),
        (&["--maps", "nosuchmap"], "nosuchmap"),
        (&["--regression", "4..x"], "--regression"),
        (&["--regression", "7..4"], "--regression"),
        (&["--regression", "3..7"], "out of range"),
        (&["--estimators", "static,kalman"], "kalman"),
        (&["--plans", "0"], "--plans"),
        (&["--robots", "0"], "--robots"),
        (&["--robots", "many"], "--robots"),
        (&["--seeds", "0"], "--seeds"),
        (&["--transport", "carrier-pigeon"], "--transport"),
        (&["--blocked", "0"], "--blocked"),
        (&["--blocked", "often"], "--blocked"),
        (&["--blocked", "--transport", "zenoh"], "--transport"),
        (&["--blocked", "--estimators", "bound"], "--estimators"),
        (
            &["--scenario", "/nonexistent/scenario.toml"],
            "scenario.toml",
        ),
    ];
    for (flags, needle) in cases {
        let mut args = vec!["experiment"];
        args.extend_from_slice(flags);
        let o = run(&args, None);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{flags:?} was accepted");
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{flags:?}: not one line: {err}"
        );
        assert!(
            err.contains(needle),
            "{flags:?}: {err} does not name {needle}"
        );
        assert!(o.stdout.is_empty(), "{flags:?}: printed results");
    }
}

/// The no-structure control: `--zone-layout per-edge` gives every directed
/// edge its own floor, so the same seeds drive through different travel
/// times; a layout that does not exist is refused, naming the flag.
#[test]
fn the_per_edge_control_changes_the_floor_and_a_bad_layout_is_refused() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run_ok(SMALL, a.path());
    let mut args = SMALL.to_vec();
    args.extend(["--zone-layout", "per-edge"]);
    run_ok(&args, b.path());
    let (x, y) = (
        read(a.path(), "traversals.csv"),
        read(b.path(), "traversals.csv"),
    );
    assert!(y.lines().count() > 10, "the control run drives");
    assert_ne!(x, y, "per-edge floors give other travel times");
    let mut bad = SMALL.to_vec();
    bad.extend(["--zone-layout", "zones"]);
    let o = run(&bad, None);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "an unknown layout is refused");
    assert!(
        err.contains("--zone-layout") && err.contains("per_edge"),
        "the error names the flag and the valid layouts: {err}"
    );
}

#[test]
fn plan_prints_the_eta_with_its_interval() {
    let o = run(
        &[
            "plan",
            "--map",
            "map1",
            "--from",
            "p1",
            "--to",
            "p4",
            "--estimator",
            "spatial",
        ],
        None,
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "knowmesh plan failed: {out}");
    let line = out
        .lines()
        .find(|l| l.starts_with("ETA "))
        .unwrap_or_else(|| panic!("no ETA line in:\n{out}"));
    let nums: Vec<f64> = line
        .split([' ', ','])
        .filter_map(|w| w.parse().ok())
        .collect();
    let [eta, lo, hi] = nums[..3] else {
        panic!("ETA line {line:?}")
    };
    let total: f64 = out
        .lines()
        .find(|l| l.trim_start().starts_with("total"))
        .and_then(|l| l.split_whitespace().nth(2)?.parse().ok())
        .unwrap_or_else(|| panic!("no total in:\n{out}"));
    assert!(
        (eta - total).abs() < 0.051,
        "ETA {eta} is the path's total {total}"
    );
    assert!(0.0 < lo && lo < hi, "p10 {lo} < p90 {hi}: {line}");
}

/// The blocked-aisle study: every stop at a blocked edge costs the
/// scenario's `detect_s`; with stops and learned closures shared, robots
/// that have not met a shut aisle plan around it, so the fleet stops less.
#[test]
fn shared_closures_cut_the_time_lost_at_blocked_aisles() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        &[
            "experiment",
            "--blocked",
            "6",
            "--estimators",
            "spatial",
            "--maps",
            "map2",
            "--seeds",
            "3",
            "--plans",
            "60",
        ],
        dir.path(),
    );
    let rows = csv(&read(dir.path(), "blocked.csv"));
    assert_eq!(rows.len(), 6, "3 seeds x (own, shared)");
    for r in &rows {
        assert_eq!(
            num(r, "lost_s"),
            30.0 * num(r, "stops"),
            "30 s a stop: {r:?}"
        );
        assert_eq!(num(r, "plans"), 4.0 * 60.0, "every plan ends: {r:?}");
    }
    let pooled = |arm: &str, col: &str| -> f64 {
        rows.iter()
            .filter(|r| r["closures"] == arm)
            .map(|r| num(r, col))
            .sum()
    };
    let (own, shared) = (pooled("own", "stops"), pooled("shared", "stops"));
    assert!(
        own >= 10.0,
        "robots met blocked aisles {own} times: the test would prove little"
    );
    assert!(
        pooled("own", "closures_learned") > 0.0,
        "no closure was learned"
    );
    assert!(shared < own, "shared closures: {shared} stops, own: {own}");
    let json: Value = serde_json::from_str(&read(dir.path(), "blocked.json")).unwrap();
    let row = |shared: bool| {
        json["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["closures_shared"] == shared)
            .unwrap()
            .clone()
    };
    assert_eq!(row(false)["stops"].as_f64().unwrap(), own, "summary = CSV");
    assert_eq!(
        row(true)["stops"].as_f64().unwrap(),
        shared,
        "summary = CSV"
    );
}
