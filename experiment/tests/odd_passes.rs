//! The odd-pass world through the experiment's library: the plain world's
//! CSVs do not depend on the pass constants, the odd-pass world's carry
//! its holds and single-pass flips.

use std::sync::Arc;

use estimator::EstimatorKind;
use knowmesh_experiment::{
    is_odd_pass, maps, run_experiment, write_outputs, Arm, ArmKind, ExperimentConfig, MapEntry,
    Summary, Transport,
};
use world::Scenario;

fn config(scenario: Scenario) -> ExperimentConfig {
    let arms = [false, true]
        .into_iter()
        .map(|sharing| Arm {
            kind: ArmKind::Estimator(EstimatorKind::Spatial),
            regression: None,
            sharing,
            closures: false,
        })
        .collect();
    ExperimentConfig {
        maps: vec![MapEntry {
            label: "corridor".into(),
            map: Arc::new(maps::corridor().unwrap()),
        }],
        scenario,
        robots: vec!["r1".into(), "r2".into(), "r3".into()],
        plans: 40,
        arms,
        seeds: vec![3],
        transport: Transport::Local,
        late_joiner: false,
        late_plans: 10,
        stale_after_s: 1800.0,
        workers: 2,
        plan_quantile: None,
        deadline_factor: 1.25,
    }
}

/// Runs the grid and returns its CSVs and summary.json.
fn outputs(cfg: &ExperimentConfig) -> (String, String, serde_json::Value) {
    let runs = run_experiment(cfg, &|| {}).unwrap();
    let summary = Summary::build(cfg, &runs, "local", 0.0);
    let dir = tempfile::tempdir().unwrap();
    write_outputs(dir.path(), cfg, &runs, &summary).unwrap();
    let read = |f: &str| std::fs::read_to_string(dir.path().join(f)).unwrap();
    let json = serde_json::from_str(&read("summary.json")).unwrap();
    (read("plans.csv"), read("traversals.csv"), json)
}

#[test]
fn the_plain_world_does_not_depend_on_the_pass_constants() {
    let plain = outputs(&config(Scenario::default()));
    let mut other = Scenario::default();
    other.passes.holds_per_hour = 600.0;
    other.passes.robot_speeds = vec![0.3, 3.0, 0.5];
    let off = outputs(&config(other));
    assert!(
        plain.0 == off.0 && plain.1 == off.1,
        "plans.csv and traversals.csv differ"
    );
    assert_eq!(plain.2["odd_passes"], false);
    assert_eq!(plain.2["holds_seen"], false, "no holds to see");
    assert!(!plain.0.lines().next().unwrap().contains("single_pass_flip"));
}

#[test]
fn the_odd_pass_world_records_its_holds_and_flips() {
    let mut s = Scenario::default();
    s.passes.odd = true;
    // Many holds, so that a short run has odd passes to show.
    s.passes.holds_per_hour = 120.0;
    let (plans, traversals, json) = outputs(&config(s));
    assert_eq!(json["odd_passes"], true);
    assert_eq!(
        json["holds_seen"], true,
        "robots see their holds by default"
    );
    let header: Vec<&str> = traversals.lines().next().unwrap().split(',').collect();
    let (hold, truth) = (
        header.iter().position(|&h| h == "hold_s").unwrap(),
        header.iter().position(|&h| h == "true_s").unwrap(),
    );
    let rows: Vec<Vec<f64>> = traversals
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            vec![f[truth].parse().unwrap(), f[hold].parse().unwrap()]
        })
        .collect();
    let odd = rows.iter().filter(|r| is_odd_pass(r[0], r[1])).count();
    assert!(odd > 0, "no odd pass in {} traversals", rows.len());
    assert!(rows.iter().all(|r| r[1] >= 0.0 && r[1] < r[0]));
    // Every plan but a robot's first is checked for a single-pass flip.
    let flips: Vec<&str> = plans
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap())
        .collect();
    assert_eq!(flips.iter().filter(|f| f.is_empty()).count(), 2 * 3);
    assert!(flips.iter().all(|f| ["", "true", "false"].contains(f)));
    for arm in json["arms"].as_array().unwrap() {
        assert!(arm["odd_passes"].as_u64().unwrap() > 0, "{arm}");
        assert_eq!(
            arm["flip_plans"],
            3 * 39,
            "three robots, every plan but the first"
        );
    }
}

/// A robot that sees its holds (it stood still) reports them, and the fleet
/// learns the floor from the rest: routes flipped by one odd pass that the
/// next pass contradicted fall by more than half against robots that report
/// their travel time alone. Holds are frequent here, so that a short run
/// has flips to count; `fleet` and `spatial`, sharing on.
#[test]
fn seen_holds_flip_fewer_routes() {
    let flips = |seen: bool| {
        let mut s = Scenario::default();
        s.passes.odd = true;
        s.passes.holds_per_hour = 60.0;
        s.passes.holds_seen = seen;
        let mut cfg = config(s);
        cfg.maps = vec![MapEntry {
            label: "map2".into(),
            map: Arc::new(maps::load("map2").unwrap()),
        }];
        cfg.arms = [EstimatorKind::Fleet, EstimatorKind::Spatial]
            .into_iter()
            .map(|k| Arm {
                kind: ArmKind::Estimator(k),
                regression: None,
                sharing: true,
                closures: false,
            })
            .collect();
        cfg.seeds = vec![1, 2];
        let (plans, _, _) = outputs(&cfg);
        plans
            .lines()
            .skip(1)
            .filter(|l| l.ends_with(",true"))
            .count()
    };
    let (unseen, seen) = (flips(false), flips(true));
    eprintln!("single-pass flips: holds unseen {unseen}, seen {seen}");
    assert!(unseen >= 10, "too few flips to compare: {unseen}");
    assert!(2 * seen < unseen, "seen {seen} against unseen {unseen}");
}
