//! The hot calls of the experiment: `expected_time` and `traverse` (called
//! millions of times per run) and `floor_factor` alone.

use std::sync::Arc;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use ontology::map::{EdgeSpec, Map, Node, NodeKind};
use world::{Scenario, World};

/// A 12 x 10 grid, 4 m apart, no named zones (every zone a grid cell).
fn grid_map() -> Map {
    let mut nodes = Vec::new();
    let mut edges = Vec::new();
    for i in 0..12 {
        for j in 0..10 {
            let kind = if i == 0 || i == 11 {
                NodeKind::Port
            } else {
                NodeKind::Junction
            };
            nodes.push(Node {
                id: format!("n{i}_{j}"),
                x: 4.0 * i as f64,
                y: 4.0 * j as f64,
                kind,
                zone: None,
                region: None,
            });
            let mut link = |o: String| {
                edges.push(EdgeSpec {
                    origin: o,
                    dest: format!("n{i}_{j}"),
                    length: None,
                    zone: None,
                    speed_limit: None,
                    bidirectional: true,
                })
            };
            if i > 0 {
                link(format!("n{}_{j}", i - 1));
            }
            if j > 0 {
                link(format!("n{i}_{}", j - 1));
            }
        }
    }
    Map::new("bench", "bench", nodes, edges).unwrap()
}

fn bench(c: &mut Criterion) {
    let w = World::new(Arc::new(grid_map()), Scenario::default()).unwrap();
    let n_edges = w.map().edge_count() as u32;
    let body = w.body("r1");
    let mut k = 0u32;
    c.bench_function("expected_time", |b| {
        b.iter(|| {
            k = k.wrapping_add(7919);
            let e = k % n_edges;
            black_box(w.expected_time(&body, e, (k % 150_000) as f64 * 1.1))
        })
    });
    let mut moving = w.body("r2");
    c.bench_function("traverse", |b| {
        b.iter(|| {
            k = k.wrapping_add(7919);
            let e = k % n_edges;
            let x = w.traverse(&mut moving, e, (k % 150_000) as f64 * 1.1);
            if x.needs_swap {
                w.swap_battery(&mut moving, 0.0);
            }
            black_box(x)
        })
    });
    c.bench_function("floor_factor_far_future", |b| {
        b.iter(|| {
            k = k.wrapping_add(7919);
            black_box(w.floor_factor(k % n_edges, 1e12 + k as f64))
        })
    });
    c.bench_function("world_new", |b| {
        b.iter(|| World::new(Arc::new(grid_map()), Scenario::default()).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
