//! Propagation: an agent's observation, from just before its put to the
//! moment it is in a peer's store (another process), against raw zenoh over
//! the same link: first on the agent's key shape (per-edge keys declared on
//! both sides, declared publishers with the pushes' congestion control, a
//! wildcard subscriber, payloads of the observation's size: the
//! like-for-like baseline and the headline), then on one exact key with 64
//! bytes (what zenoh costs for the simplest shape). A sample whose ack does
//! not come within a second counts as a failure at that second, in its
//! path's percentiles and in its count of lost acks. One-way times on
//! `CLOCK_MONOTONIC` (see [`crate::mono_ns`]); the paths alternate in
//! batches so that machine noise hits all of them. The sender's own commit
//! (its disk sync) precedes the put and is outside the timer; `ingest`
//! reports it as its own row.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Result};
use mesh::Mesh;
use ontology::EdgeIdx;
use store::{Retention, Store};
use tokio::sync::mpsc;

use crate::reports::Ready;
use crate::stats::{fmt_us, json_line, ratio, summarize};
use crate::{mono_ns, tempfile_dir, zenoh_args, Children, Setup};
use knowmesh_agent::brain::{Brain, BrainConfig};
use knowmesh_agent::clock::{unix_now_ns, FleetClock};

/// Raw payload size, bytes.
pub const RAW_PAYLOAD: usize = 64;
const ACK_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Path {
    Raw,
    Knowmesh,
    /// Raw zenoh on the agent's key shape: per-edge keys on declared
    /// publishers, a wildcard subscriber, payloads of the observation's size.
    Shaped,
}

pub fn run(setup: &Setup) -> Result<()> {
    let (batches, per_batch) = if setup.quick { (20, 25) } else { (60, 50) };
    println!(
        "one-way time from just before the put to the peer process (raw: received; knowmesh: in its store), {} samples per path, alternating batches of {per_batch}",
        batches * per_batch
    );
    println!(
        "(the sender's own commit comes before its put, outside the timer: see ingest's `own commit` rows)"
    );
    println!(
        "{:<34} {:>10} {:>10} {:>18}",
        "path", "p50", "p99", "knowmesh / this"
    );
    for durable in [true, false] {
        let name = if durable {
            "knowmesh, into a durable store"
        } else {
            "knowmesh, into a store in memory"
        };
        let r = measure(setup, durable, batches, per_batch)?;
        println!(
            "{:<34} {:>10} {:>10} {:>18}{}",
            name,
            fmt_us(r.km.p50),
            fmt_us(r.km.p99),
            "",
            lost_note(r.lost.km)
        );
        // The headline: raw zenoh doing what the agent's link does (per-edge
        // declared keys, a wildcard subscriber, payloads of the observation's size).
        println!(
            "{:<34} {:>10} {:>10} {:>17.2}x{}",
            "  raw zenoh, the agent's key shape",
            fmt_us(r.shaped.p50),
            fmt_us(r.shaped.p99),
            ratio(r.km.p50, r.shaped.p50),
            lost_note(r.lost.shaped)
        );
        println!(
            "{:<34} {:>10} {:>10} {:>17.2}x{}",
            format!("  raw zenoh, one key, {RAW_PAYLOAD} B"),
            fmt_us(r.raw.p50),
            fmt_us(r.raw.p99),
            ratio(r.km.p50, r.raw.p50),
            lost_note(r.lost.raw)
        );
        json_line(
            setup,
            "propagation",
            &serde_json::json!({ "durable": durable,
                "km_p50_us": r.km.p50, "km_p99_us": r.km.p99,
                "shaped_p50_us": r.shaped.p50, "shaped_p99_us": r.shaped.p99,
                "ratio_p50_like_for_like": ratio(r.km.p50, r.shaped.p50),
                "one_key_p50_us": r.raw.p50, "one_key_p99_us": r.raw.p99,
                "ratio_p50_one_key": ratio(r.km.p50, r.raw.p50),
                "observation_bytes": r.obs_bytes,
                "lost": r.lost.km + r.lost.shaped + r.lost.raw,
                "km_lost": r.lost.km, "shaped_lost": r.lost.shaped, "one_key_lost": r.lost.raw }),
        );
    }
    println!(
        "(target: knowmesh / the agent's key shape <= 1.2 at p50; the one-key row shows what zenoh costs for that shape)"
    );
    Ok(())
}

struct Result2 {
    raw: crate::stats::Summary,
    km: crate::stats::Summary,
    shaped: crate::stats::Summary,
    lost: Lost,
    obs_bytes: usize,
}

/// Samples whose ack did not come within [`ACK_TIMEOUT`], per path.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
struct Lost {
    raw: usize,
    km: usize,
    shaped: usize,
}

impl Lost {
    fn add(&mut self, path: Path) {
        match path {
            Path::Raw => self.raw += 1,
            Path::Knowmesh => self.km += 1,
            Path::Shaped => self.shaped += 1,
        }
    }
}

/// ", n lost" for a row whose path lost acks.
fn lost_note(n: usize) -> String {
    if n > 0 {
        format!(
            "  ({n} acks lost: at {} ms in the percentiles)",
            ACK_TIMEOUT.as_millis()
        )
    } else {
        String::new()
    }
}

fn measure(setup: &Setup, durable: bool, batches: usize, per_batch: usize) -> Result<Result2> {
    let port = crate::listen_ports(1)?[0];
    let epoch = unix_now_ns().saturating_sub(3600 * 1_000_000_000);
    let tmp = tempfile_dir("prop")?;
    let mut children = spawn_echo(setup, durable, epoch, &tmp.0, port)?;
    children.wait_all::<Ready>(Duration::from_secs(30))?;

    let config = zenoh_args(setup, Some(port), &[], &[]).to_config()?;
    let rt = crate::runtime()?;
    let out = rt.block_on(async move {
        let mesh = Mesh::open(config).await?;
        let (_acks, mut rx) = ack_subscriber(&mesh).await?;
        let mut p = Prober::new(&mesh, epoch).await?;
        p.warm_up(&mut rx).await?;
        let samples = p.batches(&mut rx, batches, per_batch).await?;
        let obs_bytes = p.obs_bytes;
        drop(p);
        mesh.close(Duration::from_secs(2)).await;
        Ok::<_, anyhow::Error>(samples.summary(obs_bytes))
    });
    children.stop(Duration::from_secs(3));
    drop(tmp);
    out
}

/// The peer process that acknowledges every sample (its store durable
/// under `tmp` or in memory), listening on `port`.
fn spawn_echo(
    setup: &Setup,
    durable: bool,
    epoch: u64,
    tmp: &std::path::Path,
    port: u16,
) -> Result<Children> {
    let mut children = Children::new();
    let mut args = vec!["echo".to_string(), "--epoch".into(), epoch.to_string()];
    if durable {
        args.push("--data-dir".into());
        args.push(tmp.join("echo").display().to_string());
    }
    children.spawn(
        setup,
        "echo",
        &zenoh_args(setup, None, &[port], &[]),
        &args,
        &[],
    )?;
    Ok(children)
}

/// An ack: the path's letter, the sample's sequence number, when it arrived (ns).
type Ack = (char, u64, u64);

/// The echo's acks (`<path> <seq> <mono ns>`), parsed, on a channel; the
/// subscriber must live as long as they are wanted.
async fn ack_subscriber(
    mesh: &Mesh,
) -> Result<(zenoh::pubsub::Subscriber<()>, mpsc::UnboundedReceiver<Ack>)> {
    let (tx, rx) = mpsc::unbounded_channel::<Ack>();
    let acks = mesh
        .session()
        .declare_subscriber("bench/ack")
        .callback(move |s| {
            let text = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
            if let Some(ack) = parse_ack(&text) {
                let _ = tx.send(ack);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("ack subscriber: {e}"))?;
    Ok((acks, rx))
}

/// `<path> <seq> <ns>`; None for anything else.
fn parse_ack(text: &str) -> Option<Ack> {
    let mut it = text.split(' ');
    let (k, seq, t) = (it.next()?, it.next()?, it.next()?);
    Some((k.chars().next()?, seq.parse().ok()?, t.parse().ok()?))
}

/// One-way times per path (µs), and the samples no ack came for.
#[derive(Default)]
struct Samples {
    raw: Vec<f64>,
    km: Vec<f64>,
    shaped: Vec<f64>,
    lost: Lost,
}

impl Samples {
    /// A sample whose ack never came is a failure, not a hole: it enters
    /// its path's percentiles at the ack timeout (at least that long), and
    /// is counted.
    fn add(&mut self, path: Path, ns: Option<u64>) {
        let us = match ns {
            Some(ns) => ns as f64 / 1000.0,
            None => {
                self.lost.add(path);
                ACK_TIMEOUT.as_secs_f64() * 1e6
            }
        };
        match path {
            Path::Raw => self.raw.push(us),
            Path::Knowmesh => self.km.push(us),
            Path::Shaped => self.shaped.push(us),
        }
    }

    fn summary(mut self, obs_bytes: usize) -> Result2 {
        Result2 {
            raw: summarize(&mut self.raw),
            km: summarize(&mut self.km),
            shaped: summarize(&mut self.shaped),
            lost: self.lost,
            obs_bytes,
        }
    }
}

/// Batch `b`'s order of the paths: each goes first, second and third in turn.
fn batch_order(b: usize) -> [Path; 3] {
    match b % 3 {
        0 => [Path::Raw, Path::Knowmesh, Path::Shaped],
        1 => [Path::Knowmesh, Path::Shaped, Path::Raw],
        _ => [Path::Shaped, Path::Raw, Path::Knowmesh],
    }
}

struct Prober<'a> {
    shaped: Vec<zenoh::pubsub::Publisher<'static>>,
    /// The shaped path's keys, declared for as long as the prober lives.
    _raw_keys: Vec<zenoh::key_expr::KeyExpr<'static>>,
    mesh: &'a Mesh,
    brain: Mutex<Brain>,
    clock: FleetClock,
    raw_seq: u64,
    edges: usize,
    obs_bytes: usize,
}

impl<'a> Prober<'a> {
    /// The sender: a brain with an empty store on map1 (its keys declared,
    /// as an agent does when it starts) and a raw publisher per edge, doing
    /// what the agent's do: its keys declared, the pushes' congestion
    /// control and encoding.
    async fn new(mesh: &'a Mesh, epoch: u64) -> Result<Prober<'a>> {
        let map = Arc::new(ontology::map::load("map1")?);
        let estimator = estimator::EstimatorConfig::default();
        let brain = Mutex::new(Brain::new(
            BrainConfig::new("src", estimator, true),
            map.clone(),
            Store::in_memory(Retention::default()),
        )?);
        // As an agent does when it starts (node.rs).
        knowmesh_agent::node::declare_map_keys(mesh, &map).await;
        let raw_keys = crate::peer::declare_raw_keys(mesh, &map).await?;
        let mut shaped = Vec::with_capacity(map.edge_count());
        for e in 0..map.edge_count() {
            let (o, d) = map.edge_ids(e as EdgeIdx);
            shaped.push(
                mesh.session()
                    .declare_publisher(crate::peer::raw_key(o, d))
                    .encoding(protocol::wire::PLAIN_ENCODING)
                    .congestion_control(mesh::session::PUSH_CONGESTION)
                    .await
                    .map_err(|e| anyhow::anyhow!("raw publisher: {e}"))?,
            );
        }
        Ok(Prober {
            shaped,
            _raw_keys: raw_keys,
            mesh,
            brain,
            clock: FleetClock::new(epoch, 1.0),
            raw_seq: 0,
            edges: map.edge_count().max(1),
            obs_bytes: 0,
        })
    }

    /// Warms up every path (routing must know the subscribers first): up
    /// to 20 acked samples each, of at most 200; an error if none came.
    async fn warm_up(&mut self, rx: &mut mpsc::UnboundedReceiver<Ack>) -> Result<()> {
        for path in [Path::Raw, Path::Knowmesh, Path::Shaped] {
            let mut ok = 0;
            for _ in 0..200 {
                if self.probe(path, rx).await?.is_some() {
                    ok += 1;
                    if ok >= 20 {
                        break;
                    }
                }
            }
            if ok == 0 {
                bail!("no {path:?} sample reached the peer process during warm-up");
            }
        }
        Ok(())
    }

    /// `batches` of `per_batch` samples on each path, in [`batch_order`].
    async fn batches(
        &mut self,
        rx: &mut mpsc::UnboundedReceiver<Ack>,
        batches: usize,
        per_batch: usize,
    ) -> Result<Samples> {
        let mut samples = Samples::default();
        for b in 0..batches {
            for path in batch_order(b) {
                for _ in 0..per_batch {
                    samples.add(path, self.probe(path, rx).await?);
                }
            }
        }
        Ok(samples)
    }

    /// One sample over a path: Some(one-way ns), or None when no ack came in time.
    async fn probe(
        &mut self,
        path: Path,
        rx: &mut mpsc::UnboundedReceiver<Ack>,
    ) -> Result<Option<u64>> {
        while rx.try_recv().is_ok() {}
        let (want, seq, t0) = match path {
            Path::Raw => {
                self.raw_seq += 1;
                let mut payload = vec![0u8; RAW_PAYLOAD];
                payload[..8].copy_from_slice(&self.raw_seq.to_le_bytes());
                let t0 = mono_ns();
                self.mesh.put_raw("bench/raw", payload).await?;
                ('r', self.raw_seq, t0)
            }
            Path::Shaped => {
                self.raw_seq += 1;
                let mut payload = vec![0u8; self.obs_bytes.max(8)];
                payload[..8].copy_from_slice(&self.raw_seq.to_le_bytes());
                let publisher = &self.shaped[self.raw_seq as usize % self.shaped.len()];
                let t0 = mono_ns();
                publisher
                    .put(payload)
                    .await
                    .map_err(|e| anyhow::anyhow!("raw put: {e}"))?;
                ('w', self.raw_seq, t0)
            }
            Path::Knowmesh => {
                let now = self.clock.now();
                let (obs, slot) = {
                    let mut b = self.brain.lock().unwrap_or_else(|p| p.into_inner());
                    let edge = b.counters().made as usize % self.edges;
                    let obs =
                        b.record_own(edge as EdgeIdx, now.saturating_sub(5_000_000_000), now, 5.0)?;
                    (obs, edge)
                };
                let payload = protocol::wire::encode_plain(obs.view());
                self.obs_bytes = payload.len();
                let key = protocol::keys::edge_key(&obs.origin, &obs.dest);
                let t0 = mono_ns();
                self.mesh
                    .publish_edge(slot, &key, payload, protocol::wire::PLAIN_ENCODING)
                    .await?;
                ('k', obs.seq, t0)
            }
        };
        let deadline = tokio::time::Instant::now() + ACK_TIMEOUT;
        loop {
            match tokio::time::timeout_at(deadline, rx.recv()).await {
                Ok(Some((c, s, t1))) if c == want && s == seq => {
                    return Ok(Some(t1.saturating_sub(t0)))
                }
                Ok(Some(_)) => continue,
                Ok(None) => bail!("ack channel closed"),
                Err(_) => return Ok(None),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ack_is_a_letter_a_sequence_number_and_a_time() {
        assert_eq!(parse_ack("k 7 123456"), Some(('k', 7, 123456)));
        assert_eq!(parse_ack("r 7"), None);
        assert_eq!(parse_ack("r x 1"), None);
        assert_eq!(parse_ack(" 7 1"), None);
    }

    #[test]
    fn every_path_takes_every_place_in_the_batch_order() {
        for path in [Path::Raw, Path::Knowmesh, Path::Shaped] {
            let mut places: Vec<usize> = (0..3)
                .map(|b| batch_order(b).iter().position(|p| *p == path).unwrap())
                .collect();
            places.sort_unstable();
            assert_eq!(places, [0, 1, 2], "{path:?}");
        }
        assert_eq!(batch_order(3), batch_order(0));
    }

    #[test]
    fn samples_go_to_their_path_in_microseconds_and_missing_acks_count_lost() {
        let mut s = Samples::default();
        s.add(Path::Raw, Some(1500));
        s.add(Path::Knowmesh, Some(2000));
        s.add(Path::Shaped, None);
        assert_eq!(
            (s.raw, s.km, s.shaped, s.lost),
            (
                vec![1.5],
                vec![2.0],
                vec![1e6],
                Lost {
                    raw: 0,
                    km: 0,
                    shaped: 1
                }
            ),
            "a lost ack is a failure at the 1 s timeout"
        );
    }
}
