//! Cost of one `fleet` and one `spatial` update and estimate, and of one
//! `bilinear` estimate at n = 7 (cached, and with a full re-filter).
//! Targets: fleet <= 1 µs each, spatial <= 5 µs each (an update includes a
//! refresh of every pair each 16th), bilinear <= 20 µs.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use estimator::synthetic::{self, FleetSim};
use estimator::{build, EstimatorConfig, EstimatorKind, Observation};

fn bench(c: &mut Criterion) {
    let map = Arc::new(synthetic::grid_map(12, 10, 5.0).unwrap());
    let trs = synthetic::simulate(
        &map,
        &FleetSim {
            robots: 6,
            ..FleetSim::default()
        },
    );
    let end = trs.last().unwrap().obs.finished_at;

    let fleet_cfg = EstimatorConfig {
        kind: EstimatorKind::Fleet,
        ..Default::default()
    };
    let mut fleet = build(&fleet_cfg, map.clone(), "r0").unwrap();
    for tr in &trs {
        fleet.observe(tr.edge, tr.obs.view());
    }
    let mut seq = 1_000_000u64;
    // One observation mutated in place: the figure is the update, not an allocation.
    let mut o: Observation = trs[0].obs.clone();
    c.bench_function("fleet update", |b| {
        b.iter(|| {
            seq += 1;
            o.seq = seq;
            o.started_at = end + seq;
            fleet.observe(black_box((seq % 50) as u32), black_box(o.view()));
        })
    });
    let mut e = 0u32;
    let edges = map.edge_count() as u32;
    c.bench_function("fleet estimate", |b| {
        b.iter(|| {
            e = (e + 1) % edges;
            black_box(fleet.estimate(black_box(e), end))
        })
    });

    let spatial_cfg = EstimatorConfig {
        kind: EstimatorKind::Spatial,
        ..Default::default()
    };
    let mut spatial = build(&spatial_cfg, map.clone(), "r0").unwrap();
    for tr in &trs {
        spatial.observe(tr.edge, tr.obs.view());
    }
    c.bench_function("spatial update", |b| {
        b.iter(|| {
            seq += 1;
            o.seq = seq;
            o.started_at = end + seq;
            spatial.observe(black_box((seq % 50) as u32), black_box(o.view()));
        })
    });
    // Estimates read the pairs' correlations as of the last refresh (every
    // 16th update refreshes them); "spatial refresh + estimate" is an update
    // and an estimate.
    c.bench_function("spatial estimate", |b| {
        b.iter(|| {
            e = (e + 1) % edges;
            black_box(spatial.estimate(black_box(e), end))
        })
    });
    c.bench_function("spatial refresh + estimate", |b| {
        b.iter(|| {
            seq += 1;
            o.seq = seq;
            o.started_at = end + seq;
            spatial.observe(black_box((seq % 50) as u32), black_box(o.view()));
            black_box(spatial.estimate(black_box(e), end))
        })
    });

    let bil_cfg = EstimatorConfig {
        kind: EstimatorKind::Bilinear,
        regression: 7,
        ..Default::default()
    };
    let mut bil = build(&bil_cfg, map.clone(), "r0").unwrap();
    for tr in &trs {
        bil.observe(tr.edge, tr.obs.view());
    }
    let driven = trs[trs.len() / 2].edge;
    c.bench_function("bilinear n=7 estimate (cached)", |b| {
        b.iter(|| black_box(bil.estimate(black_box(driven), end)))
    });
    // A query before the edge's newest observation is filtered afresh every time.
    let newest = trs
        .iter()
        .filter(|t| t.edge == driven)
        .map(|t| t.obs.started_at)
        .max()
        .unwrap();
    c.bench_function("bilinear n=7 estimate (full re-filter)", |b| {
        b.iter(|| black_box(bil.estimate(black_box(driven), newest - 1)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
