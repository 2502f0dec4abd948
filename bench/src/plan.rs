//! Plan: estimate-and-plan through [`Brain::plan`] with the agents' default
//! estimator (`spatial`) and with `fleet` beside it, each fed some peers'
//! and our own observations first, on square grid maps of about 1k, 10k and
//! 100k nodes, corner to corner, against petgraph's `astar` with a zero
//! heuristic (Dijkstra to the goal, returning the path) on the same graph.
//!
//! What each side does:
//! - petgraph: `astar` over `f64` edge weights that are the brain's own
//!   estimates at the plan's time, as plain numbers (the same costs, so
//!   both find the same path); it computes no estimate.
//! - `plan` (same time): `Brain::plan` again at the time of the last plan,
//!   nothing new known: its per-edge costs are current, the plan is a
//!   search over numbers, then the path's estimates and calibrated ETA.
//! - `plan` (news): before each call (outside the timer) one new peer
//!   observation is accepted and the clock moves on a second; the call
//!   feeds the observation to the estimator and refreshes every edge's cost
//!   in one pass (an observation moves every edge's target through the
//!   fleet-wide level), then searches. petgraph's weights stay those of
//!   the first time: the refresh is work petgraph never does.
//! - `direct`: the planner with the estimator called per relaxation (no
//!   per-edge cost array), what `Brain::plan` did before costs were kept.
//!
//! petgraph and the two `plan` calls alternate call by call; medians of
//! many calls.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use estimator::synthetic::{grid_map, Rng};
use estimator::EstimatorKind;
use ontology::{EdgeIdx, Observation, NS_PER_S};
use petgraph::graph::{DiGraph, NodeIndex};
use store::{Retention, Store};

use crate::stats::{fmt_us, json_line, ratio, summarize};
use crate::Setup;
use knowmesh_agent::brain::{Brain, BrainConfig};

pub fn run(setup: &Setup) -> Result<()> {
    println!("corner-to-corner plan on a grid: Brain::plan vs petgraph::algo::astar with a zero heuristic (Dijkstra returning the path) on the brain's costs as f64 weights");
    println!("  same time: nothing new since the last plan; news: one new observation and a later time before each plan (its refresh of every edge's cost timed); direct: the estimator called per relaxation");
    println!(
        "{:>9} {:>8} {:>8} {:>12} {:>12} {:>8} {:>12} {:>8} {:>14}",
        "estimator",
        "nodes",
        "edges",
        "petgraph p50",
        "plan p50",
        "ratio",
        "news p50",
        "ratio",
        "direct (ratio)"
    );
    // The agents' default first, `fleet` beside it.
    for kind in [EstimatorKind::Spatial, EstimatorKind::Fleet] {
        for side in [32usize, 100, 316] {
            let calls = match (setup.quick, side) {
                (true, 316) => 15,
                (true, 100) => 60,
                (true, _) => 300,
                (false, 316) => 60,
                (false, 100) => 300,
                (false, _) => 2000,
            };
            let r = measure(kind, side, calls)?;
            println!(
                "{:>9} {:>8} {:>8} {:>12} {:>12} {:>7.2}x {:>12} {:>7.2}x {:>8} ({:.2}x)",
                kind.name(),
                r.nodes,
                r.edges,
                fmt_us(r.pg.p50),
                fmt_us(r.plan.p50),
                ratio(r.plan.p50, r.pg.p50),
                fmt_us(r.news.p50),
                ratio(r.news.p50, r.pg.p50),
                fmt_us(r.direct.p50),
                ratio(r.direct.p50, r.pg.p50)
            );
            json_line(
                setup,
                "plan",
                &serde_json::json!({ "estimator": kind.name(), "nodes": r.nodes,
                    "petgraph_p50_us": r.pg.p50, "petgraph_p99_us": r.pg.p99,
                    "plan_p50_us": r.plan.p50, "plan_p99_us": r.plan.p99,
                    "ratio_p50": ratio(r.plan.p50, r.pg.p50),
                    "news_p50_us": r.news.p50, "news_p99_us": r.news.p99,
                    "news_ratio_p50": ratio(r.news.p50, r.pg.p50),
                    "direct_p50_us": r.direct.p50,
                    "direct_ratio_p50": ratio(r.direct.p50, r.pg.p50) }),
            );
        }
    }
    println!("(target ratio <= 1.2 at every size)");
    Ok(())
}

struct Measured {
    nodes: usize,
    edges: usize,
    pg: crate::stats::Summary,
    /// `Brain::plan` again at the same time, nothing new.
    plan: crate::stats::Summary,
    /// `Brain::plan` after one new observation and at a later time.
    news: crate::stats::Summary,
    /// The same estimator and planner called directly: estimates inside the
    /// search, no per-edge cost array.
    direct: crate::stats::Summary,
}

/// A peer's observation of `e`, finished at `finished_at` (s).
fn peer_obs(brain: &Brain, rng: &mut Rng, i: usize, e: EdgeIdx, finished_at: u64) -> Observation {
    let (o, d) = brain.map().edge_ids(e);
    let prior = brain.prior(e).mean;
    Observation {
        robot: format!("peer{}", i % 4),
        seq: (i / 4) as u64 + 1,
        origin: o.to_string(),
        dest: d.to_string(),
        started_at: finished_at * NS_PER_S - NS_PER_S,
        finished_at: finished_at * NS_PER_S,
        travel_time_s: prior * (0.8 + 0.6 * rng.uniform()),
        held_s: 0.0,
    }
}

fn measure(kind: EstimatorKind, side: usize, calls: usize) -> Result<Measured> {
    let map = Arc::new(grid_map(side, side, 2.0).context("grid map")?);
    let estimator = estimator::EstimatorConfig {
        kind,
        ..Default::default()
    };
    let mut brain = Brain::new(
        BrainConfig::new("me", estimator.clone(), true),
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
        obs.push(peer_obs(
            &brain,
            &mut rng,
            i,
            e,
            1000 + i as u64 * 3600 / n_obs as u64,
        ));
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
    let (from, to) = (0u32, (map.node_count() - 1) as u32);
    let goal = NodeIndex::new(to as usize);
    // First plan outside the timing: it applies the queued observations.
    let first = brain.plan(from, to, now)?;
    anyhow::ensure!(!first.path.edges.is_empty(), "empty plan on the grid");
    // petgraph's weights: the brain's estimates at `now`, as numbers.
    let mut graph: DiGraph<(), f64> = DiGraph::with_capacity(map.node_count(), edges);
    for _ in 0..map.node_count() {
        graph.add_node(());
    }
    for (i, e) in map.edges().iter().enumerate() {
        graph.add_edge(
            NodeIndex::new(e.origin as usize),
            NodeIndex::new(e.dest as usize),
            brain.estimate(i as EdgeIdx, now).mean,
        );
    }
    let mut est = estimator::build(&estimator, map.clone(), "me")?;
    for o in brain.store().iter() {
        if let Some(e) = map.edge_idx(&o.origin, &o.dest) {
            est.observe(e, o.view());
        }
    }
    let mut planner = planner::Planner::new(&map);
    let mut samples = [(); 4].map(|_| Vec::with_capacity(calls));
    let [pg, plan, news, direct] = &mut samples;
    // Later times and new observations for the `news` calls.
    let mut later = now;
    let mut seq = n_obs;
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
        for which in [i % 3, (i + 1) % 3, (i + 2) % 3] {
            match which {
                0 => {
                    let t = Instant::now();
                    // A* with a zero heuristic: Dijkstra that stops at the
                    // goal and returns the path, as the planner does.
                    let d = petgraph::algo::astar(
                        &graph,
                        NodeIndex::new(0),
                        |n| n == goal,
                        |e| *e.weight(),
                        |_| 0.0,
                    );
                    std::hint::black_box(d.map(|(cost, path)| (cost, path.len())));
                    pg.push(t.elapsed().as_secs_f64() * 1e6);
                }
                1 => {
                    let t = Instant::now();
                    let p = brain.plan(from, to, later)?;
                    std::hint::black_box(p.path.total);
                    plan.push(t.elapsed().as_secs_f64() * 1e6);
                }
                _ => {
                    later += NS_PER_S;
                    let e = rng.below(edges) as EdgeIdx;
                    let o = peer_obs(&brain, &mut rng, seq, e, later / NS_PER_S - 1);
                    seq += 4;
                    brain.accept_observations(vec![o])?;
                    let t = Instant::now();
                    let p = brain.plan(from, to, later)?;
                    std::hint::black_box(p.path.total);
                    news.push(t.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
    }
    let [mut pg, mut plan, mut news, mut direct] = samples;
    Ok(Measured {
        nodes: map.node_count(),
        edges,
        pg: summarize(&mut pg),
        plan: summarize(&mut plan),
        news: summarize(&mut news),
        direct: summarize(&mut direct),
    })
}
