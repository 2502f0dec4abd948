//! Fetch: the pre-plan query of N peers (separate processes), each holding
//! K observations of the queried edges. knowmesh: [`Mesh::fetch_each`] on
//! `edge/**` with [`Brain::accept_raw_batch`] of each chunk of replies as it
//! arrives (as the agent's `node::fetch_and_store`), into a fresh store of the
//! asker, the peers serving from a real store with [`Mesh::serve_edges`].
//! Raw: a zenoh `get` (all targets, no consolidation) answered by trivial
//! queryables in the same peer processes with the same number and size of
//! replies, collected into memory. The two alternate, one each per round.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use mesh::session::FETCH_CHANNEL;
use mesh::Mesh;
use protocol::params::FetchParams;
use protocol::{keys, RawSample};
use store::{Retention, Store};
use zenoh::handlers::FifoChannel;
use zenoh::query::{ConsolidationMode, QueryTarget};

use crate::reports::Ready;
use crate::stats::{fmt_us, json_line, ratio, summarize};
use crate::{zenoh_args, Children, Setup};
use knowmesh_agent::brain::{Brain, BrainConfig, Source};

const TIMEOUT: Duration = Duration::from_secs(5);

pub fn run(setup: &Setup) -> Result<()> {
    println!("time to ask every peer and hold the answers (knowmesh: fetch + validate + store; raw: get + collect), same replies");
    println!(
        "{:>3} {:>6} {:>8} {:>10} {:>10} {:>10} {:>10} {:>8}",
        "N", "K", "replies", "raw p50", "raw p99", "km p50", "km p99", "ratio"
    );
    for n in [1usize, 4, 8] {
        for k in [10usize, 1000] {
            let rounds = match (setup.quick, k) {
                (true, 10) => 60,
                (true, _) => 15,
                (false, 10) => 300,
                (false, _) => 60,
            };
            let r = measure(setup, n, k, rounds)?;
            println!(
                "{n:>3} {k:>6} {:>8} {:>10} {:>10} {:>10} {:>10} {:>7.2}x{}",
                n * k,
                fmt_us(r.raw.p50),
                fmt_us(r.raw.p99),
                fmt_us(r.km.p50),
                fmt_us(r.km.p99),
                ratio(r.km.p50, r.raw.p50),
                if r.short > 0 {
                    format!("  ({} short answers)", r.short)
                } else {
                    String::new()
                }
            );
            json_line(
                setup,
                "fetch",
                &serde_json::json!({ "peers": n, "k": k, "raw_p50_us": r.raw.p50, "raw_p99_us": r.raw.p99,
                    "km_p50_us": r.km.p50, "km_p99_us": r.km.p99, "ratio_p50": ratio(r.km.p50, r.raw.p50), "short": r.short }),
            );
        }
    }
    println!("(target ratio <= 1.3)");
    Ok(())
}

struct Measured {
    raw: crate::stats::Summary,
    km: crate::stats::Summary,
    short: usize,
}

fn measure(setup: &Setup, n: usize, k: usize, rounds: usize) -> Result<Measured> {
    let port = crate::listen_ports(1)?[0];
    let mut children = spawn_peers(setup, n, k, port)?;
    let config = zenoh_args(setup, Some(port), &[], &[]).to_config()?;
    let rt = crate::runtime()?;
    let out = rt.block_on(async {
        let mesh = Mesh::open(config).await?;
        tokio::task::block_in_place(|| children.wait_all::<Ready>(Duration::from_secs(60)))?;
        let map = Arc::new(ontology::map::load("map1")?);
        // As an agent does when it starts (node.rs).
        knowmesh_agent::node::declare_map_keys(&mesh, &map).await;
        let asker = Asker::new(&mesh, map, n, k);
        asker.warm_up(n).await?;
        let measured = asker.rounds(rounds).await?;
        mesh.close(Duration::from_secs(2)).await;
        Ok::<_, anyhow::Error>(measured)
    });
    children.stop(Duration::from_secs(3));
    out
}

/// `n` peer processes, each serving `k` observations of every edge (and
/// the raw queryable with as many replies), listening on `port`.
fn spawn_peers(setup: &Setup, n: usize, k: usize, port: u16) -> Result<Children> {
    let mut children = Children::new();
    for i in 0..n {
        let args = vec![
            "serve".to_string(),
            "--id".into(),
            format!("p{i}"),
            "--k".into(),
            k.to_string(),
            "--epoch".into(),
            "0".into(),
        ];
        children.spawn(
            setup,
            &format!("p{i}"),
            &zenoh_args(setup, None, &[port], &[]),
            &args,
            &[],
        )?;
    }
    Ok(children)
}

/// The asking side: both ways of asking every peer, and what they should get.
struct Asker<'a> {
    mesh: &'a Mesh,
    map: Arc<ontology::Map>,
    estimator: estimator::EstimatorConfig,
    /// Everything the peers hold: since 0, until far ahead, limit K per edge.
    params: FetchParams,
    now: u64,
    /// Replies a full answer has: `n * k`.
    want: usize,
}

impl<'a> Asker<'a> {
    fn new(mesh: &'a Mesh, map: Arc<ontology::Map>, n: usize, k: usize) -> Self {
        Asker {
            mesh,
            map,
            estimator: estimator::EstimatorConfig::default(),
            params: FetchParams {
                since: Some(0),
                until: Some(u64::MAX / 2),
                limit: Some(k.max(1)),
                robot: None,
                have: None,
            },
            now: u64::MAX / 4,
            want: n * k,
        }
    }

    /// A brain with an empty store, as a fresh asker has.
    fn fresh(&self) -> Result<Brain> {
        Ok(Brain::new(
            BrainConfig::new("asker", self.estimator.clone(), true),
            self.map.clone(),
            Store::in_memory(Retention::default()),
        )?)
    }

    /// As the agent does (node::fetch_and_store): replies stored as they arrive.
    async fn km(&self, brain: &mut Brain) -> Result<usize> {
        let (mut n, mut failed) = (0, None);
        self.mesh
            .fetch_each(
                keys::EDGE_ALL,
                &self.params,
                TIMEOUT,
                mesh::FetchMode::Complete,
                |chunk| match brain.accept_raw_batch(chunk, self.now, Source::Fetch) {
                    Ok(k) => n += k,
                    Err(e) => failed = Some(e),
                },
            )
            .await?;
        if let Some(e) = failed {
            return Err(e.into());
        }
        Ok(n)
    }

    /// A zenoh `get` of every peer's trivial queryable, replies collected.
    async fn raw(&self) -> Result<usize> {
        let replies = self
            .mesh
            .session()
            .get("bench/rawq/**")
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(TIMEOUT)
            .with(FifoChannel::new(FETCH_CHANNEL))
            .await
            .map_err(|e| anyhow::anyhow!("raw get: {e}"))?;
        let mut got = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(s) = reply.result() {
                got.push(RawSample {
                    key: s.key_expr().as_str().to_string(),
                    payload: s.payload().to_bytes().into_owned(),
                });
            }
        }
        Ok(got.len())
    }

    /// Asks both ways until both see every one of the `n` peers' every reply.
    async fn warm_up(&self, n: usize) -> Result<()> {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let mut b = self.fresh()?;
            let (a, r) = (self.km(&mut b).await?, self.raw().await?);
            if a == self.want && r == self.want {
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!(
                    "warm-up: knowmesh fetch stored {a}, raw get got {r}, expected {} from {n} peers",
                    self.want
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// `rounds` of one ask each way, the first alternating.
    async fn rounds(&self, rounds: usize) -> Result<Measured> {
        let (mut raw_us, mut km_us, mut short) = (Vec::new(), Vec::new(), 0);
        for round in 0..rounds {
            for first in [round % 2 == 0, round % 2 != 0] {
                if first {
                    let mut b = self.fresh()?;
                    let t = Instant::now();
                    let got = self.km(&mut b).await?;
                    km_us.push(t.elapsed().as_secs_f64() * 1e6);
                    short += usize::from(got != self.want);
                } else {
                    let t = Instant::now();
                    let got = self.raw().await?;
                    raw_us.push(t.elapsed().as_secs_f64() * 1e6);
                    short += usize::from(got != self.want);
                }
            }
        }
        Ok(Measured {
            raw: summarize(&mut raw_us),
            km: summarize(&mut km_us),
            short,
        })
    }
}
