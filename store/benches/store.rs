//! Store performance targets (see the store's brief):
//! - >= 500k in-memory inserts/s;
//! - newest 10 of one edge <= 5 µs in a store of 1 million observations;
//! - durable own-observation insert <= 2 ms median;
//! - <= 150 bytes per stored observation in memory.
//!
//! Run: `cargo bench -p ontology --bench store -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use ontology::{Observation, NS_PER_S};
use store::{Query, Retention, Store};

const EDGES: usize = 1000;
const ROBOTS: usize = 20;

/// A fleet's worth of observations in (mostly) time order: `n` traversals
/// spread over `EDGES` edges and `ROBOTS` robots, seqs from `first_seq`.
fn fleet_observations(n: usize, first_seq: u64) -> Vec<Observation> {
    let mut x: u64 = 0x2545_f491_4f6c_dd1d ^ first_seq;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    (0..n)
        .map(|i| {
            let r = next() as usize % ROBOTS;
            let e = next() as usize % EDGES;
            let seq = first_seq + i as u64;
            // Slight jitter so some arrive out of order.
            let finished_at = 1_000 * NS_PER_S + (seq * 10 + next() % 15) * NS_PER_S / 10;
            let tt = 2.0 + (next() % 1000) as f64 / 100.0;
            Observation {
                robot: format!("robot-{r:02}"),
                seq,
                origin: format!("n{e}"),
                dest: format!("n{}", (e + 1) % EDGES),
                started_at: finished_at - (tt * 1e9) as u64,
                finished_at,
                travel_time_s: tt,
                held_s: 0.0,
            }
        })
        .collect()
}

fn in_memory_insert(c: &mut Criterion) {
    let n = 100_000;
    let data = fleet_observations(n, 1);
    let mut g = c.benchmark_group("in_memory");
    g.throughput(Throughput::Elements(n as u64));
    g.sample_size(10);
    g.bench_function("insert_100k", |b| {
        b.iter_batched(
            || data.clone(),
            |batch| {
                let mut s = Store::in_memory(Retention::default());
                for o in batch {
                    s.insert(o).unwrap();
                }
                s
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn million_store_queries(c: &mut Criterion) {
    let n = 1_000_000;
    let data = fleet_observations(n, 1);
    let mut s = Store::in_memory(Retention::unbounded());
    let t = Instant::now();
    for o in data {
        s.insert(o).unwrap();
    }
    let secs = t.elapsed().as_secs_f64();
    println!(
        "store of {} observations over {} edges: built at {:.0} inserts/s, {:.1} bytes per observation in memory",
        s.len(),
        s.edge_count(),
        s.len() as f64 / secs,
        s.approx_heap_bytes() as f64 / s.len() as f64
    );
    let mut g = c.benchmark_group("million");
    g.bench_function("newest_10_of_one_edge", |b| {
        let mut e = 0usize;
        b.iter(|| {
            e = (e + 7) % EDGES;
            let (o, d) = (format!("n{e}"), format!("n{}", (e + 1) % EDGES));
            black_box(s.newest(&o, &d, 10))
        })
    });
    g.bench_function("query_edge_since_limit_10", |b| {
        let q = Query {
            since: Some(900_000 * NS_PER_S),
            limit_per_edge: Some(10),
            ..Query::edge("n17", "n18")
        };
        b.iter(|| black_box(s.query(&q)))
    });
    g.bench_function("newest_finished_at", |b| {
        b.iter(|| black_box(s.newest_finished_at("n17", "n18")))
    });
    g.finish();
}

fn durable(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    let mut g = c.benchmark_group("durable");

    // Own observations: one immediate commit each.
    let mut own_seq = 0u64;
    let mut own = move || {
        own_seq += 1;
        Observation {
            robot: "me".into(),
            seq: own_seq,
            origin: "n1".into(),
            dest: "n2".into(),
            started_at: own_seq * NS_PER_S,
            finished_at: own_seq * NS_PER_S + 3 * NS_PER_S,
            travel_time_s: 3.0,
            held_s: 0.0,
        }
    };
    let mut lat: Vec<f64> = (0..300)
        .map(|_| {
            let o = own();
            let t = Instant::now();
            s.insert_own(o).unwrap();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    lat.sort_by(|a, b| a.total_cmp(b));
    println!(
        "durable insert_own latency over {} commits: median {:.3} ms, p90 {:.3} ms, max {:.3} ms",
        lat.len(),
        lat[lat.len() / 2],
        lat[lat.len() * 9 / 10],
        lat[lat.len() - 1]
    );
    g.bench_function("insert_own", |b| b.iter(|| s.insert_own(own()).unwrap()));

    let batch = 1000;
    let mut first = 10_000_000u64;
    g.throughput(Throughput::Elements(batch as u64));
    g.bench_function("insert_batch_1000", |b| {
        b.iter_batched(
            || {
                first += batch as u64;
                fleet_observations(batch, first)
            },
            |obs| s.insert_batch(obs).unwrap(),
            BatchSize::SmallInput,
        )
    });
    g.finish();
    println!(
        "durable store after the benchmark: {} observations",
        s.len()
    );
}

criterion_group!(benches, in_memory_insert, million_store_queries, durable);
criterion_main!(benches);
