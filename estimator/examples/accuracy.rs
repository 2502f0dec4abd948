//! Accuracy of the four estimators: MAPE (and RMSE, and MAPE on edges the
//! robot had not driven for 30 minutes) of the estimate made at departure
//! against the true travel time, with sharing off and on.
//!
//! Two kinds of series: the crate's own synthetic fleet (a grid whose zones
//! are the map's, battery drift, changing floors and a x3 spill), and the
//! `world` crate's simulator on built-in maps, robots driving their
//! world-drawn tasks along randomly perturbed shortest routes.
//!
//! `cargo run -p estimator --example accuracy [-- SEEDS]`

use std::collections::BinaryHeap;
use std::sync::Arc;

use estimator::synthetic::{self, FleetSim, Rng, Traversal};
use estimator::{EstimatorConfig, EstimatorKind, Map, Observation};
use ontology::{EdgeIdx, NodeIdx, NS_PER_S};

type Series = Vec<(Vec<Traversal>, usize)>;

fn arms() -> Vec<(String, EstimatorConfig)> {
    let mut arms = Vec::new();
    for kind in EstimatorKind::ALL {
        if kind == EstimatorKind::Bilinear {
            for n in 4..=7 {
                arms.push((
                    format!("bilinear n={n}"),
                    EstimatorConfig {
                        kind,
                        regression: n,
                        ..Default::default()
                    },
                ));
            }
        } else {
            arms.push((
                kind.to_string(),
                EstimatorConfig {
                    kind,
                    ..Default::default()
                },
            ));
        }
    }
    arms.push((
        "fleet+zones".into(),
        EstimatorConfig {
            zone_tying: true,
            ..Default::default()
        },
    ));
    arms
}

/// Scores every arm on every series and prints the averages.
fn table(map: &Arc<Map>, series: &Series) -> Result<(), Box<dyn std::error::Error>> {
    println!(
        "{:<14} {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}",
        "estimator", "MAPE off", "RMSE off", "away off", "MAPE on", "RMSE on", "away on"
    );
    for (name, config) in &arms() {
        let mut row = [0.0; 6];
        for (trs, robots) in series {
            for (i, sharing) in [false, true].into_iter().enumerate() {
                let s = synthetic::score(map, trs, *robots, config, sharing, 1800.0)?;
                assert!(s.all_sane, "{name} returned a non-finite estimate");
                let k = series.len() as f64;
                row[3 * i] += s.mape / k;
                row[3 * i + 1] += s.rmse / k;
                row[3 * i + 2] += s.mape_away / k;
            }
        }
        println!(
            "{:<14} {:>8.1}% {:>8.2}s {:>8.1}%   {:>8.1}% {:>8.2}s {:>8.1}%",
            name, row[0], row[1], row[2], row[3], row[4], row[5]
        );
    }
    Ok(())
}

/// Shortest route by length, every edge weight multiplied by U[1, 2) so that
/// robots do not all drive the same corridors.
fn route(map: &Map, from: NodeIdx, to: NodeIdx, rng: &mut Rng) -> Vec<EdgeIdx> {
    let w: Vec<f64> = map
        .edges()
        .iter()
        .map(|e| e.length * (1.0 + rng.uniform()))
        .collect();
    let mut dist = vec![f64::INFINITY; map.node_count()];
    let mut via: Vec<Option<EdgeIdx>> = vec![None; map.node_count()];
    let mut heap = BinaryHeap::new();
    dist[from as usize] = 0.0;
    // Non-negative f64 order as bits, reversed for a min-heap.
    heap.push((std::cmp::Reverse(0u64), from));
    while let Some((std::cmp::Reverse(dk), n)) = heap.pop() {
        let d = f64::from_bits(dk);
        if d > dist[n as usize] {
            continue;
        }
        for &e in map.out_edges(n) {
            let m = map.edge(e).dest;
            let nd = d + w[e as usize];
            if nd < dist[m as usize] {
                dist[m as usize] = nd;
                via[m as usize] = Some(e);
                heap.push((std::cmp::Reverse(nd.to_bits()), m));
            }
        }
    }
    let mut path = Vec::new();
    let mut n = to;
    while n != from {
        let Some(e) = via[n as usize] else {
            return Vec::new();
        };
        path.push(e);
        n = map.edge(e).origin;
    }
    path.reverse();
    path
}

/// Traversals of `robots` robots in the world simulator for `duration_s`.
fn world_series(
    map: &Arc<Map>,
    seed: u64,
    robots: usize,
    duration_s: f64,
) -> Result<Vec<Traversal>, Box<dyn std::error::Error>> {
    let text = format!("[scenario]\nseed = {seed}\nrobots = {robots}\ntasks_per_robot = 400\n");
    let scenario = world::Scenario::from_toml_str(&text, "accuracy example")?;
    let world = world::World::new(map.clone(), scenario)?;
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    for (r, id) in world.robot_ids().iter().enumerate() {
        let mut body = world.body(id);
        let mut at = world.start_port(id);
        let mut t = 0.0;
        let mut seq = 0;
        'tasks: for port in world.tasks(id, 400) {
            for e in route(map, at, port, &mut rng) {
                if t >= duration_s {
                    break 'tasks;
                }
                let tr = world.traverse(&mut body, e, t);
                let x = tr.travel_time_s.clamp(1e-3, 86_400.0);
                seq += 1;
                let (o, d) = map.edge_ids(e);
                let started_at = (t * NS_PER_S as f64) as u64;
                out.push(Traversal {
                    robot: r,
                    edge: e,
                    obs: Observation {
                        robot: synthetic::robot_id(r),
                        seq,
                        origin: o.into(),
                        dest: d.into(),
                        started_at,
                        finished_at: started_at + (x * NS_PER_S as f64) as u64,
                        travel_time_s: x,
                        held_s: world.seen_hold_s(tr.hold_s),
                    },
                });
                t += x;
                if tr.needs_swap {
                    t += world.swap_battery(&mut body, t);
                }
            }
            at = port;
        }
    }
    out.sort_by_key(|tr| (tr.obs.started_at, tr.robot));
    Ok(out)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seeds: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(3);

    let map = Arc::new(synthetic::grid_map(8, 6, 5.0)?);
    let series: Series = (1..=seeds)
        .map(|seed| {
            (
                synthetic::simulate(
                    &map,
                    &FleetSim {
                        robots: 6,
                        seed,
                        ..FleetSim::default()
                    },
                ),
                6,
            )
        })
        .collect();
    let n: usize = series.iter().map(|s| s.0.len()).sum();
    println!(
        "synthetic fleet: {} nodes, {} edges, 6 robots, 4 h, battery drift 30 %, spill x3, {seeds} seeds, {n} traversals",
        map.node_count(),
        map.edge_count()
    );
    println!("noise floor (sigma = 0.05): MAPE ~ 4 %");
    table(&map, &series)?;

    for name in ["map1", "map3"] {
        let map = Arc::new(ontology::map::builtin::load(name)?);
        let series = (1..=seeds)
            .map(|seed| world_series(&map, seed, 6, 4.0 * 3600.0).map(|s| (s, 6)))
            .collect::<Result<Series, _>>()?;
        let n: usize = series.iter().map(|s| s.0.len()).sum();
        println!(
            "\nworld crate, {name}: {} nodes, {} edges, 6 robots, 4 h, {seeds} seeds, {n} traversals",
            map.node_count(),
            map.edge_count()
        );
        table(&map, &series)?;
    }
    Ok(())
}
