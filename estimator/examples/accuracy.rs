//! Accuracy of the four estimators on a synthetic fleet with battery drift,
//! changing floors and a spill: MAPE (and RMSE, and MAPE on edges the robot
//! had not driven for 30 minutes) of the estimate made at departure against
//! the true travel time, with sharing off and on.
//!
//! `cargo run -p estimator --example accuracy [-- SEEDS]`

use std::sync::Arc;

use estimator::synthetic::{self, FleetSim};
use estimator::{EstimatorConfig, EstimatorKind};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seeds: u64 = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let map = Arc::new(synthetic::grid_map(8, 6, 5.0)?);
    let mut arms: Vec<(String, EstimatorConfig)> = Vec::new();
    for kind in EstimatorKind::ALL {
        if kind == EstimatorKind::Bilinear {
            for n in 4..=7 {
                arms.push((format!("bilinear n={n}"), EstimatorConfig { kind, regression: n, ..Default::default() }));
            }
        } else {
            arms.push((kind.to_string(), EstimatorConfig { kind, ..Default::default() }));
        }
    }
    arms.push(("fleet+zones".into(), EstimatorConfig { zone_tying: true, ..Default::default() }));

    println!("synthetic fleet: {} nodes, {} edges, 6 robots, 4 h, battery drift 30 %, spill x3, {seeds} seeds", map.node_count(), map.edge_count());
    println!("noise floor (sigma = 0.05): MAPE ~ 4 %\n");
    println!("{:<14} {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}", "estimator", "MAPE off", "RMSE off", "away off", "MAPE on", "RMSE on", "away on");
    for (name, config) in &arms {
        let mut row = [0.0; 6];
        for seed in 1..=seeds {
            let sim = FleetSim { robots: 6, seed, ..FleetSim::default() };
            let trs = synthetic::simulate(&map, &sim);
            for (i, sharing) in [false, true].into_iter().enumerate() {
                let s = synthetic::score(&map, &trs, sim.robots, config, sharing, 1800.0)?;
                assert!(s.all_sane, "{name} returned a non-finite estimate");
                row[3 * i] += s.mape / seeds as f64;
                row[3 * i + 1] += s.rmse / seeds as f64;
                row[3 * i + 2] += s.mape_away / seeds as f64;
            }
        }
        println!(
            "{:<14} {:>8.1}% {:>8.2}s {:>8.1}%   {:>8.1}% {:>8.2}s {:>8.1}%",
            name, row[0], row[1], row[2], row[3], row[4], row[5]
        );
    }
    Ok(())
}
