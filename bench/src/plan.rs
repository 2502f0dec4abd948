//! Plan: estimate-and-plan through [`Brain::plan`] (the `fleet` estimator,
//! fed some peers' and our own observations first) on square grid maps of
//! about 1k, 10k and 100k nodes, corner to corner, against petgraph's
//! `astar` with a zero heuristic (Dijkstra to the goal, returning the path)
//! and static `f64` weights (each edge's prior) on the same graph.
//! The two alternate call by call; medians of many calls.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use estimator::synthetic::{grid_map, Rng};
use ontology::{EdgeIdx, Observation, NS_PER_S};
use petgraph::graph::{DiGraph, NodeIndex};
use store::{Retention, Store};

use crate::stats::{fmt_us, json_line, ratio, summarize};
use crate::Setup;
use knowmesh_agent::brain::{Brain, BrainConfig};

pub fn run(setup: &Setup) -> Result<()> {
    println!("corner-to-corner plan on a grid: Brain::plan (fleet estimates, computed during the search) vs petgraph::algo::astar with a zero heuristic (Dijkstra returning the path, static f64 weights)");
    println!(
        "{:>8} {:>8} {:>12} {:>12} {:>12} {:>12} {:>8} {:>14}",
        "nodes",
        "edges",
        "petgraph p50",
        "petgraph p99",
        "plan p50",
        "plan p99",
        "ratio",
        "direct (ratio)"
    );
    for side in [32usize, 100, 316] {
        let calls = match (setup.quick, side) {
            (true, 316) => 15,
            (true, 100) => 60,
            (true, _) => 300,
            (false, 316) => 60,
            (false, 100) => 300,
            (false, _) => 2000,
        };
        let r = measure(side, calls)?;
        println!(
            "{:>8} {:>8} {:>12} {:>12} {:>12} {:>12} {:>7.2}x {:>8} ({:.2}x)",
            r.nodes,
            r.edges,
            fmt_us(r.pg.p50),
            fmt_us(r.pg.p99),
            fmt_us(r.plan.p50),
            fmt_us(r.plan.p99),
            ratio(r.plan.p50, r.pg.p50),
            fmt_us(r.direct.p50),
            ratio(r.direct.p50, r.pg.p50)
        );
        json_line(
            setup,
            "plan",
            &serde_json::json!({ "nodes": r.nodes, "petgraph_p50_us": r.pg.p50, "plan_p50_us": r.plan.p50,
                "petgraph_p99_us": r.pg.p99, "plan_p99_us": r.plan.p99, "ratio_p50": ratio(r.plan.p50, r.pg.p50), "direct_p50_us": r.direct.p50 }),
        );
    }
    println!("(target ratio <= 1.5 at 10k nodes)");
    Ok(())
}

struct Measured {
    nodes: usize,
    edges: usize,
    pg: crate::stats::Summary,
    plan: crate::stats::Summary,
    /// The same estimator and planner called directly: estimates inside the
    /// search, no per-call cache of every edge's estimate.
    direct: crate::stats::Summary,
}

fn measure(side: usize, calls: usize) -> Result<Measured> {
    let map = Arc::new(grid_map(side, side, 2.0).context("grid map")?);
    // `fleet`, as the table says: `spatial` (the agents' default) costs more
    // per estimate, BENCHMARKS.md gives its figures beside.
    let estimator = estimator::EstimatorConfig {
        kind: estimator::EstimatorKind::Fleet,
        ..Default::default()
    };
    let mut brain = Brain::new(
        BrainConfig::new("me", estimator, true),
        map.clone(),
        Store::in_memory(Retention::default()),
    )?;
    // Some knowledge: observations of about a tenth of the edges by four
    // peers and ourselves, over the last hour.
    let mut rng = Rng::new(side as u64);
    let edges = map.edge_count();
    let n_obs = (edges / 10).clamp(100, 20_000);
    let mut obs = Vec::with_capacity(n_obs);
    for i in 0..n_obs {
        let e = rng.below(edges) as EdgeIdx;
        let (o, d) = map.edge_ids(e);
        let prior = brain.prior(e).mean;
        let finished_at = (1000 + i as u64 * 3600 / n_obs as u64) * NS_PER_S;
        obs.push(Observation {
            robot: format!("peer{}", i % 4),
            seq: (i / 4) as u64 + 1,
            origin: o.to_string(),
            dest: d.to_string(),
            started_at: finished_at - NS_PER_S,
            finished_at,
            travel_time_s: prior * (0.8 + 0.6 * rng.uniform()),
        });
    }
    brain.accept_observations(obs)?;
    let now = 5000 * NS_PER_S;
    for i in 0..20 {
        let e = rng.below(edges) as EdgeIdx;
        brain.record_own(
            e,
            now - (100 - i) * NS_PER_S,
            now - (99 - i) * NS_PER_S,
            brain.prior(e).mean,
        )?;
    }
    let mut graph: DiGraph<(), f64> = DiGraph::with_capacity(map.node_count(), edges);
    for _ in 0..map.node_count() {
        graph.add_node(());
    }
    for (i, e) in map.edges().iter().enumerate() {
        graph.add_edge(
            NodeIndex::new(e.origin as usize),
            NodeIndex::new(e.dest as usize),
            brain.prior(i as EdgeIdx).mean,
        );
    }
    let (from, to) = (0u32, (map.node_count() - 1) as u32);
    let goal = NodeIndex::new(to as usize);
    // First plan outside the timing: it applies the queued observations.
    let first = brain.plan(from, to, now)?;
    anyhow::ensure!(!first.path.edges.is_empty(), "empty plan on the grid");
    let mut est = estimator::build(
        &estimator::EstimatorConfig {
            kind: estimator::EstimatorKind::Fleet,
            ..Default::default()
        },
        map.clone(),
        "me",
    )?;
    for o in brain.store().iter() {
        if let Some(e) = map.edge_idx(&o.origin, &o.dest) {
            est.observe(e, o.view());
        }
    }
    let mut planner = planner::Planner::new(&map);
    let (mut pg, mut plan, mut direct) = (
        Vec::with_capacity(calls),
        Vec::with_capacity(calls),
        Vec::with_capacity(calls),
    );
    for i in 0..calls {
        let t = Instant::now();
        let p = planner.dijkstra(from, to, |e| est.estimate_mean(e, now))?;
        std::hint::black_box(
            p.edges
                .iter()
                .map(|&e| est.estimate(e, now).mean)
                .sum::<f64>(),
        );
        direct.push(t.elapsed().as_secs_f64() * 1e6);
        for which in [i % 2 == 0, i % 2 != 0] {
            let t = Instant::now();
            if which {
                // A* with a zero heuristic: Dijkstra that stops at the goal and
                // returns the path, as the planner does.
                let d = petgraph::algo::astar(
                    &graph,
                    NodeIndex::new(0),
                    |n| n == goal,
                    |e| *e.weight(),
                    |_| 0.0,
                );
                std::hint::black_box(d.map(|(cost, path)| (cost, path.len())));
                pg.push(t.elapsed().as_secs_f64() * 1e6);
            } else {
                let p = brain.plan(from, to, now)?;
                std::hint::black_box(p.path.total);
                plan.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
    Ok(Measured {
        nodes: map.node_count(),
        edges,
        pg: summarize(&mut pg),
        plan: summarize(&mut plan),
        direct: summarize(&mut direct),
    })
}
