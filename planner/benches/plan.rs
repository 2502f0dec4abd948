//! Estimate-and-plan on square grid maps (4-neighbour, two-way, 1 m spacing)
//! of about 1k, 10k and 100k nodes, corner to corner, next to petgraph's own
//! `dijkstra` on the same graph with the same static `f64` weights.
//!
//! Variants: costs read from a `Vec<f64>` indexed by edge (the shape of an
//! estimator's cache), costs computed per call as `exp(u + w) * len / v0`
//! (what the `fleet` estimator does), and A* on the cached costs. After the
//! criterion groups it prints the ratio of each variant to petgraph per
//! size; the target is <= 1.5 at 10k nodes.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion};
use ontology::map::{EdgeSpec, Map, Node, NodeKind};
use petgraph::graph::{DiGraph, NodeIndex};
use planner::Planner;

/// Nominal speed, m/s: every cost is >= len / V0, so V0 is a valid A* bound.
const V0: f64 = 0.5;

/// splitmix64: a fixed, dependency-free source of per-edge noise.
struct Rng(u64);
impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

struct Fixture {
    side: usize,
    map: Map,
    planner: Planner,
    /// Cached estimate per edge, seconds.
    costs: Vec<f64>,
    /// Inputs of the fleet-like computed cost.
    lens: Vec<f64>,
    u: Vec<f64>,
    w: Vec<f64>,
    graph: DiGraph<(), f64>,
}

impl Fixture {
    fn new(side: usize) -> Fixture {
        let id = |r: usize, c: usize| format!("r{r}c{c}");
        let mut nodes = Vec::with_capacity(side * side);
        let mut specs = Vec::with_capacity(2 * side * side);
        for r in 0..side {
            for c in 0..side {
                nodes.push(Node {
                    id: id(r, c),
                    x: c as f64,
                    y: r as f64,
                    kind: NodeKind::Junction,
                    zone: None,
                    region: None,
                });
                let mut edge = |r2: usize, c2: usize| {
                    specs.push(EdgeSpec {
                        origin: id(r, c),
                        dest: id(r2, c2),
                        length: Some(1.0),
                        zone: None,
                        speed_limit: None,
                        bidirectional: true,
                    })
                };
                if c + 1 < side {
                    edge(r, c + 1);
                }
                if r + 1 < side {
                    edge(r + 1, c);
                }
            }
        }
        let map = Map::new("grid", "bench", nodes, specs).expect("grid map is valid");
        let mut rng = Rng(side as u64);
        let lens: Vec<f64> = map.edges().iter().map(|e| e.length).collect();
        let costs: Vec<f64> = lens
            .iter()
            .map(|l| l / V0 * (1.0 + 2.0 * rng.unit()))
            .collect();
        let u: Vec<f64> = lens.iter().map(|_| 0.3 * rng.unit()).collect();
        let w: Vec<f64> = lens.iter().map(|_| 0.3 * rng.unit()).collect();
        let mut graph = DiGraph::with_capacity(map.node_count(), map.edge_count());
        for _ in 0..map.node_count() {
            graph.add_node(());
        }
        for (e, c) in map.edges().iter().zip(&costs) {
            graph.add_edge(
                NodeIndex::new(e.origin as usize),
                NodeIndex::new(e.dest as usize),
                *c,
            );
        }
        let planner = Planner::new(&map);
        Fixture {
            side,
            map,
            planner,
            costs,
            lens,
            u,
            w,
            graph,
        }
    }

    fn goal(&self) -> u32 {
        (self.map.node_count() - 1) as u32
    }

    fn petgraph(&self) -> f64 {
        let goal = NodeIndex::new(self.goal() as usize);
        let d =
            petgraph::algo::dijkstra(&self.graph, NodeIndex::new(0), Some(goal), |e| *e.weight());
        d[&goal]
    }

    fn dijkstra_table(&mut self) -> f64 {
        let (goal, costs) = (self.goal(), &self.costs);
        self.planner
            .dijkstra(0, goal, |e| costs[e as usize])
            .expect("grid is connected")
            .total
    }

    fn dijkstra_fleet(&mut self) -> f64 {
        let goal = self.goal();
        let (lens, u, w) = (&self.lens, &self.u, &self.w);
        self.planner
            .dijkstra(0, goal, |e| {
                let e = e as usize;
                (u[e] + w[e]).exp() * lens[e] / V0
            })
            .expect("grid is connected")
            .total
    }

    fn astar_table(&mut self) -> f64 {
        let (goal, costs) = (self.goal(), &self.costs);
        self.planner
            .astar(0, goal, V0, |e| costs[e as usize])
            .expect("grid is connected")
            .total
    }
}

/// The variants, in the order of the ratio table; 0 is the baseline.
const VARIANTS: [&str; 4] = [
    "petgraph",
    "dijkstra_table",
    "dijkstra_fleet",
    "astar_table",
];

fn run(fx: &mut Fixture, variant: usize) -> f64 {
    match variant {
        0 => fx.petgraph(),
        1 => fx.dijkstra_table(),
        2 => fx.dijkstra_fleet(),
        _ => fx.astar_table(),
    }
}

/// Mean time per call of each variant, best of five rounds; the variants
/// take turns within a round so that load from other work on a shared
/// machine hits them alike.
fn time_per_call(fx: &mut Fixture, budget: Duration) -> Vec<Duration> {
    let calls: Vec<u32> = (0..VARIANTS.len())
        .map(|v| {
            let start = Instant::now();
            black_box(run(fx, v));
            let one = start.elapsed().max(Duration::from_nanos(1));
            ((budget.as_secs_f64() / 5.0) / one.as_secs_f64()).clamp(1.0, 1e6) as u32
        })
        .collect();
    let mut best = vec![Duration::MAX; VARIANTS.len()];
    for _ in 0..5 {
        for (v, &n) in calls.iter().enumerate() {
            let t = Instant::now();
            for _ in 0..n {
                black_box(run(fx, v));
            }
            best[v] = best[v].min(t.elapsed() / n);
        }
    }
    best
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    let mut fixtures: Vec<Fixture> = [32, 100, 316].into_iter().map(Fixture::new).collect();
    for fx in &mut fixtures {
        // Same answer from every variant on the cached costs, else the
        // comparison is meaningless.
        let (p, d, a) = (fx.petgraph(), fx.dijkstra_table(), fx.astar_table());
        assert!(
            (p - d).abs() <= 1e-9 * p && (p - a).abs() <= 1e-9 * p,
            "petgraph {p}, dijkstra {d}, astar {a}"
        );
        let n = fx.map.node_count();
        let mut group = criterion.benchmark_group(format!("plan_grid_{n}"));
        if n > 50_000 {
            group.sample_size(20);
        }
        group.bench_function(BenchmarkId::from_parameter("petgraph_dijkstra"), |b| {
            b.iter(|| black_box(fx.petgraph()))
        });
        group.bench_function(BenchmarkId::from_parameter("dijkstra_table"), |b| {
            b.iter(|| black_box(fx.dijkstra_table()))
        });
        group.bench_function(BenchmarkId::from_parameter("dijkstra_fleet"), |b| {
            b.iter(|| black_box(fx.dijkstra_fleet()))
        });
        group.bench_function(BenchmarkId::from_parameter("astar_table"), |b| {
            b.iter(|| black_box(fx.astar_table()))
        });
        group.finish();
    }
    criterion.final_summary();

    println!("\nratio to petgraph::algo::dijkstra (lower is better; target <= 1.5 at 10k nodes)");
    print!("{:>8}", "nodes");
    for name in VARIANTS {
        print!(" {name:>18}");
    }
    println!();
    let budget = Duration::from_millis(600);
    for fx in &mut fixtures {
        let times = time_per_call(fx, budget);
        print!("{:>8}", fx.side * fx.side);
        for (v, t) in times.iter().enumerate() {
            let us = format!("{:.0} us", t.as_secs_f64() * 1e6);
            if v == 0 {
                print!(" {us:>18}");
            } else {
                let ratio = t.as_secs_f64() / times[0].as_secs_f64();
                print!(" {:>18}", format!("{ratio:.2}x ({us})"));
            }
        }
        println!();
    }
}
