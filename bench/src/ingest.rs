//! Ingest: how many peers' observations a second an agent's store accepts
//! through [`Brain::accept_raw_batch`] (decode, validate against key, map
//! and clock, de-duplicate, insert in one transaction), durable (redb in a
//! temporary directory), durable written behind as agents do (in the index
//! at once, on disk in bulk; the time includes every write) and in memory;
//! and the commit latency of our own observations (durable, immediate commits).

use protocol::codec::Encode as _;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use ontology::{EdgeIdx, Observation, NS_PER_S};
use protocol::RawSample;
use store::{Retention, Store};

use crate::stats::{fmt_us, json_line, summarize};
use crate::{tempfile_dir, Setup};
use knowmesh_agent::brain::{Brain, BrainConfig, Source};

pub fn run(setup: &Setup) -> Result<()> {
    let total = if setup.quick { 40_000 } else { 200_000 };
    let map = Arc::new(ontology::map::load("map1")?);
    let samples = peer_samples(&map, total);
    let decode_only = {
        let t = Instant::now();
        let mut ok = 0usize;
        for s in &samples {
            ok += usize::from(protocol::codec::decode_owned_valid(&s.payload).is_ok());
        }
        std::hint::black_box(ok);
        total as f64 / t.elapsed().as_secs_f64()
    };
    println!("peers' observations accepted per second (accept_raw_batch: decode, validate, de-duplicate, insert), {total} observations of 8 robots on map1");
    println!("{:<12} {:>8} {:>14}", "store", "batch", "obs/s");
    println!(
        "{:<12} {:>8} {:>14.0}   (decode_valid only, the floor)",
        "-", "-", decode_only
    );
    for (name, durable, behind) in [
        ("in memory", false, false),
        ("durable", true, false),
        ("behind", true, true),
    ] {
        // Batch 1 is a lone push (the latency path); durable, it would be one
        // transaction per observation, which agents never do (write-behind).
        let batches: &[usize] = if durable && !behind {
            &[64, 1024, 4096]
        } else {
            &[1, 64, 1024, 4096]
        };
        for &batch in batches {
            let tmp = tempfile_dir("ingest")?;
            let store = if durable {
                let mut s = Store::open(&tmp.0, Retention::default())?;
                s.set_write_behind(behind);
                s
            } else {
                Store::in_memory(Retention::default())
            };
            let estimator = estimator::EstimatorConfig::default();
            let mut brain =
                Brain::new(BrainConfig::new("me", estimator, true), map.clone(), store)?;
            let now = 10_000_000 * NS_PER_S;
            let t = Instant::now();
            let mut stored = 0;
            for chunk in samples.chunks(batch) {
                stored += brain.accept_raw_batch(chunk, now, Source::Push)?;
            }
            // Written behind: the last of them reach the disk too.
            brain.store_mut().write_deferred()?;
            let rate = total as f64 / t.elapsed().as_secs_f64();
            println!("{name:<12} {batch:>8} {rate:>14.0}   ({stored} new, the rest evicted by retention or repeated)");
            json_line(
                setup,
                "ingest",
                &serde_json::json!({ "durable": durable, "write_behind": behind, "batch": batch, "obs_per_s": rate }),
            );
        }
    }
    println!("(behind: durable, written behind as agents store peers' observations: in bulk every {} or at the next flush)", store::WRITE_BEHIND_MAX);

    // Own observations: Brain::record_own (one immediate commit, holding the
    // brain), the agent's split path (the brain held only around the commit),
    // insert_own alone, and the store's single-commit record_own.
    let n = if setup.quick { 100 } else { 400 };
    println!("\nown-observation commit latency, durable store, {n} observations each");
    println!("{:<44} {:>10} {:>10}", "call", "p50", "p99");
    let tmp = tempfile_dir("own")?;
    let estimator = estimator::EstimatorConfig::default();
    let mut brain = Brain::new(
        BrainConfig::new("me", estimator, true),
        map.clone(),
        Store::open(&tmp.0.join("brain"), Retention::default())?,
    )?;
    let mut store = Store::open(&tmp.0.join("store"), Retention::default())?;
    // The agent's path (node.rs): begin and finish hold the brain, the
    // disk sync in between does not.
    let mut split = Brain::new(
        BrainConfig::new("me", estimator::EstimatorConfig::default(), true),
        map.clone(),
        Store::open(&tmp.0.join("split"), Retention::default())?,
    )?;
    let (mut brain_us, mut insert_us, mut record_us) = (Vec::new(), Vec::new(), Vec::new());
    let (mut split_us, mut held_us) = (Vec::new(), Vec::new());
    let edges = map.edge_count().max(1);
    for i in 0..n {
        let e = (i % edges) as EdgeIdx;
        let fin = (1000 + i as u64) * NS_PER_S;
        let t = Instant::now();
        brain.record_own(e, fin - 5 * NS_PER_S, fin, 5.0)?;
        brain_us.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let commit = split.begin_own(e, fin - 5 * NS_PER_S, fin, 5.0, 0.0)?;
        let held = t.elapsed();
        commit.write()?;
        let t2 = Instant::now();
        split.finish_own(e, commit)?;
        held_us.push((held + t2.elapsed()).as_secs_f64() * 1e6);
        split_us.push(t.elapsed().as_secs_f64() * 1e6);
        let (o, d) = map.edge_ids(e);
        let obs = Observation {
            robot: "me".into(),
            seq: 2 * i as u64 + 1,
            origin: o.into(),
            dest: d.into(),
            started_at: fin - 5 * NS_PER_S,
            finished_at: fin,
            travel_time_s: 5.0,
            held_s: 0.0,
        };
        let t = Instant::now();
        store.insert_own(obs.clone())?;
        insert_us.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        store.record_own(obs)?;
        record_us.push(t.elapsed().as_secs_f64() * 1e6);
    }
    for (name, v) in [
        ("Brain::record_own (one commit)", &mut brain_us),
        ("agent: begin_own + write + finish_own", &mut split_us),
        ("  of which the brain is held", &mut held_us),
        ("Store::insert_own", &mut insert_us),
        ("Store::record_own (one commit)", &mut record_us),
    ] {
        let s = summarize(v);
        println!("{name:<44} {:>10} {:>10}", fmt_us(s.p50), fmt_us(s.p99));
        json_line(
            setup,
            "ingest_own",
            &serde_json::json!({ "call": name, "p50_us": s.p50, "p99_us": s.p99 }),
        );
    }
    Ok(())
}

/// `total` encoded observations by eight robots, as peers push them.
fn peer_samples(map: &ontology::Map, total: usize) -> Vec<RawSample> {
    let edges = map.edge_count().max(1);
    (0..total)
        .map(|i| {
            let (o, d) = map.edge_ids((i * 7 % edges) as EdgeIdx);
            let fin = (1000 + i as u64) * NS_PER_S;
            let obs = Observation {
                robot: format!("r{}", i % 8),
                seq: (i / 8) as u64 + 1,
                origin: o.into(),
                dest: d.into(),
                started_at: fin - 4 * NS_PER_S,
                finished_at: fin,
                travel_time_s: 4.0 + (i % 5) as f64 * 0.1,
                held_s: 0.0,
            };
            RawSample {
                key: obs.key(),
                payload: obs.encode(),
            }
        })
        .collect()
}
