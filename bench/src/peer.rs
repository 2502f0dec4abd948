//! `knowmesh bench-peer`: the child processes of `knowmesh bench` (hidden).
//!
//! Each mode joins the bench's zenoh namespace on loopback, prints
//! [`Ready`] on stdout when it is set up (the lines it prints are the types
//! of [`crate::reports`]), and exits when its stdin closes (so a bench that
//! dies takes its children with it).
//!
//! - `echo`: the receiving end of the propagation benchmark. A real
//!   [`Brain`] and store fed by the same subscriber-to-store loop as
//!   [`knowmesh_agent::node`]; once a batch is in the store, every sample of it is
//!   acknowledged on `bench/ack` with the `CLOCK_MONOTONIC` time it got
//!   there. Next to it, raw zenoh subscribers acknowledge `bench/raw`
//!   samples and `bench/rawk/**` ones (the agent's key shape) on receipt.
//! - `serve`: one peer of the fetch benchmark, holding K observations in a
//!   real store served by [`Mesh::serve_edges`], and a trivial queryable on
//!   `bench/rawq/**` replying the same K payloads.
//! - `scale`: a real [`AgentNode`] (durable store, presence, queryables,
//!   status) that records two observations a second on map1 edges instead
//!   of driving a simulated robot.
//! - `raw-scale`: the scale benchmark's baseline: a plain zenoh session that
//!   puts payloads of an observation's size on the same edge keys at the
//!   same rate, and counts and times what its `edge/**` subscriber gets.

use protocol::codec::Encode as _;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use mesh::session::QUERY_CHANNEL;
use mesh::{Mesh, ZenohArgs};
use ontology::{EdgeIdx, Map, Observation, NS_PER_S};
use protocol::keys;
use store::{Retention, Store};
use tokio::sync::mpsc;
use zenoh::handlers::FifoChannel;

use crate::mono_ns;
use crate::reports::{self, NodeReport, PeerLine, Produced, Ready, Report};
use knowmesh_agent::brain::{Brain, BrainConfig};
use knowmesh_agent::clock::FleetClock;
use knowmesh_agent::node::{AgentNode, NodeExtras, NodeOptions};

/// Child process of `knowmesh bench` (not for direct use).
#[derive(Args, Debug, Clone)]
pub struct BenchPeerArgs {
    #[command(subcommand)]
    pub mode: PeerMode,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

#[derive(Subcommand, Debug, Clone)]
pub enum PeerMode {
    /// Acknowledge pushes once stored (knowmesh) or received (raw).
    Echo {
        /// Mission epoch (UNIX ns), the bench's.
        #[arg(long)]
        epoch: u64,
        /// Durable store in this directory; in memory when absent.
        #[arg(long)]
        data_dir: Option<PathBuf>,
    },
    /// Hold K observations and serve them, knowmesh and raw.
    Serve {
        #[arg(long)]
        id: String,
        #[arg(long)]
        k: usize,
        #[arg(long)]
        epoch: u64,
    },
    /// A real agent node producing two observations a second once told "go".
    Scale {
        #[arg(long)]
        id: String,
        #[arg(long)]
        epoch: u64,
        #[arg(long)]
        data_dir: PathBuf,
        #[command(flatten)]
        production: Production,
        /// No timing of pushes (the bench's own): to measure what it costs.
        #[arg(long)]
        untimed: bool,
    },
    /// Raw zenoh at the rate of `scale`: put on edge keys, count and time what arrives.
    RawScale {
        #[arg(long)]
        id: String,
        #[command(flatten)]
        production: Production,
        /// The puts' congestion control: `block`, as the agents' pushes
        /// (the like-for-like baseline), or `drop`, zenoh's default.
        #[arg(long, value_enum, default_value_t = Congestion::Block)]
        congestion: Congestion,
    },
}

/// A raw fleet's congestion control.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Congestion {
    Block,
    Drop,
}

impl Congestion {
    fn zenoh(self) -> zenoh::qos::CongestionControl {
        match self {
            Congestion::Block => zenoh::qos::CongestionControl::Block,
            Congestion::Drop => zenoh::qos::CongestionControl::Drop,
        }
    }
}

/// The raw shaped path's key of edge `o -> d` (the agent's key shape under
/// a prefix of its own).
pub fn raw_key(o: &str, d: &str) -> String {
    format!("bench/rawk/{o}/{d}")
}

/// Declares the raw shaped path's key of every edge of `map` to zenoh, as
/// an agent declares its edge keys (`declare_map_keys`); the declarations
/// last as long as what is returned.
pub async fn declare_raw_keys(
    mesh: &Mesh,
    map: &Map,
) -> Result<Vec<zenoh::key_expr::KeyExpr<'static>>> {
    let mut out = Vec::with_capacity(map.edge_count());
    for e in 0..map.edge_count() {
        let (o, d) = map.edge_ids(e as EdgeIdx);
        out.push(
            mesh.session()
                .declare_keyexpr(raw_key(o, d))
                .await
                .map_err(|e| anyhow::anyhow!("raw key: {e}"))?,
        );
    }
    Ok(out)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Lines from stdin; the receiver closes on EOF.
fn stdin_lines() -> mpsc::UnboundedReceiver<String> {
    let (tx, rx) = mpsc::unbounded_channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// One line for the bench, on stdout.
fn emit<M: PeerLine>(m: &M) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{}", reports::to_line(m));
    let _ = out.flush();
}

fn map1() -> Result<Arc<Map>> {
    Ok(Arc::new(ontology::map::load("map1")?))
}

pub fn run(args: BenchPeerArgs) -> Result<ExitCode> {
    let config = args.zenoh.to_config()?;
    knowmesh_agent::runtime()?.block_on(async move {
        match args.mode {
            PeerMode::Echo { epoch, data_dir } => echo(config, epoch, data_dir).await,
            PeerMode::Serve { id, k, epoch } => serve(config, &id, k, epoch).await,
            PeerMode::Scale {
                id,
                epoch,
                data_dir,
                production,
                untimed,
            } => scale(config, &id, epoch, data_dir, &production, untimed).await,
            PeerMode::RawScale {
                id,
                production,
                congestion,
            } => raw_scale(config, &id, &production, congestion).await,
        }
    })?;
    Ok(ExitCode::SUCCESS)
}

async fn echo(config: zenoh::Config, epoch: u64, data_dir: Option<PathBuf>) -> Result<()> {
    let map = map1()?;
    let store = match &data_dir {
        Some(d) => Store::open(d, Retention::default())
            .with_context(|| format!("store in {}", d.display()))?,
        None => Store::in_memory(Retention::default()),
    };
    // As in node.rs: peers' observations are written behind, in bulk.
    let mut store = store;
    store.set_write_behind(true);
    let estimator = estimator::EstimatorConfig::default();
    let brain = Arc::new(Mutex::new(Brain::new(
        BrainConfig::new("echo", estimator, true),
        map,
        store,
    )?));
    let flusher = brain.clone();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(knowmesh_agent::node::WRITE_BEHIND_PERIOD);
        loop {
            tick.tick().await;
            let _ = lock(&flusher).store_mut().write_deferred_unless_busy();
        }
    });
    let clock = FleetClock::new(epoch, 1.0);
    let mesh = Mesh::open(config).await?;

    // The knowmesh path: node.rs's subscriber-to-store, then the ack.
    let map = lock(&brain).map().clone();
    knowmesh_agent::node::declare_map_keys(&mesh, &map).await;
    // The stamp is taken as soon as the batch is stored; the ack travels
    // back untimed, through a task of its own.
    // Both paths ack through this one task, so that nothing but the path
    // itself differs between them.
    let (ack_tx, mut ack_rx) = tokio::sync::mpsc::unbounded_channel::<(char, u64, u64)>();
    let raw_ack = ack_tx.clone();
    let shaped_ack = ack_tx.clone();
    let (knowmesh_sub, knowmesh) =
        knowmesh_agent::node::ingest_pushes(&mesh, brain.clone(), clock, move |batch, new| {
            let t1 = mono_ns();
            // Only a stored sample counts as arrived (a refused one is never acked).
            if new > 0 {
                for r in batch {
                    if let Ok(o) = protocol::codec::decode_owned(&protocol::SampleView::payload(r))
                    {
                        let _ = ack_tx.send(('k', o.seq, t1));
                    }
                }
            }
        })
        .await?;
    let m = mesh.clone();
    let acker = tokio::spawn(async move {
        while let Some((path, seq, t1)) = ack_rx.recv().await {
            let _ = m
                .put_raw("bench/ack", format!("{path} {seq} {t1}").into_bytes())
                .await;
        }
    });

    // The raw path: a plain subscriber, ack on receipt, in zenoh's receive
    // callback as the knowmesh path stores (when its brain is free).
    let _raw = mesh
        .session()
        .declare_subscriber("bench/raw")
        .callback(move |s| {
            let t1 = mono_ns();
            let _ = raw_ack.send(('r', payload_seq(&s.payload().to_bytes()), t1));
        })
        .await
        .map_err(|e| anyhow::anyhow!("raw subscriber: {e}"))?;

    // Raw again, on the agent's key shape: its keys declared, a wildcard
    // subscriber, remote origin only, puts on per-edge keys (what zenoh
    // alone costs for it).
    let _raw_keys = declare_raw_keys(&mesh, &map).await?;
    let _shaped = mesh
        .session()
        .declare_subscriber("bench/rawk/**")
        .allowed_origin(zenoh::sample::Locality::Remote)
        .callback(move |s| {
            let t1 = mono_ns();
            let _ = shaped_ack.send(('w', payload_seq(&s.payload().to_bytes()), t1));
        })
        .await
        .map_err(|e| anyhow::anyhow!("raw subscriber: {e}"))?;

    emit(&Ready::Echo);
    let mut stdin = stdin_lines();
    while stdin.recv().await.is_some() {}
    drop(knowmesh_sub);
    knowmesh.abort();
    acker.abort();
    lock(&brain).store_mut().flush().ok();
    mesh.close(Duration::from_secs(2)).await;
    Ok(())
}

/// The probe's sequence number: a raw payload's first 8 bytes.
fn payload_seq(bytes: &[u8]) -> u64 {
    bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .unwrap_or(0)
}

/// K observations by `robot`, round-robin over the map's edges, ending in
/// the mission-time window [1000 s, 1000 s + K s].
pub fn observations(map: &Map, robot: &str, k: usize) -> Vec<Observation> {
    let edges = map.edge_count().max(1);
    (0..k)
        .map(|i| {
            let (o, d) = map.edge_ids((i % edges) as EdgeIdx);
            let finished_at = (1000 + i as u64) * NS_PER_S;
            Observation {
                robot: robot.to_string(),
                seq: i as u64 + 1,
                origin: o.to_string(),
                dest: d.to_string(),
                started_at: finished_at - 5 * NS_PER_S,
                finished_at,
                travel_time_s: 5.0 + (i % 7) as f64 * 0.25,
                held_s: 0.0,
            }
        })
        .collect()
}

async fn serve(config: zenoh::Config, id: &str, k: usize, epoch: u64) -> Result<()> {
    let _ = epoch;
    let map = map1()?;
    let mut store = Store::in_memory(Retention::unbounded());
    let obs = observations(&map, id, k);
    store.insert_batch(obs.clone())?;
    let estimator = estimator::EstimatorConfig::default();
    let mesh = Mesh::open(config).await?;
    // As an agent does when it starts (node.rs).
    knowmesh_agent::node::declare_map_keys(&mesh, &map).await;
    let brain = Arc::new(Mutex::new(Brain::new(
        BrainConfig::new(id, estimator, true),
        map,
        store,
    )?));
    // knowmesh: exactly what node.rs serves.
    let b = brain.clone();
    let served = mesh
        .serve_edges(move |matches, params| {
            let mut brain = lock(&b);
            brain.note_query_served();
            brain.answer_replies(matches, params)
        })
        .await?;
    // raw: the same number of replies, the same payloads and encoding, keys
    // of the same shape; keys and payloads built once, here, and only
    // reference-counted per reply (knowmesh queries its store and encodes
    // each answer per query: raw does no work knowmesh skips).
    let encoding = zenoh::bytes::Encoding::from(protocol::wire::PLAIN_ENCODING);
    let mut replies: Vec<(zenoh::key_expr::KeyExpr<'static>, zenoh::bytes::ZBytes)> = Vec::new();
    for o in &obs {
        let key = zenoh::key_expr::KeyExpr::try_from(format!("bench/rawq/{}/{}", o.origin, o.dest))
            .map_err(|e| anyhow::anyhow!("raw key: {e}"))?;
        replies.push((key, o.encode().into()));
    }
    let replies = Arc::new(replies);
    let queryable = mesh
        .session()
        .declare_queryable("bench/rawq/**")
        .with(FifoChannel::new(QUERY_CHANNEL))
        .await
        .map_err(|e| anyhow::anyhow!("raw queryable: {e}"))?;
    let raw = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            for (key, payload) in replies.iter() {
                let reply = query
                    .reply(key.clone(), payload.clone())
                    .encoding(encoding.clone());
                if reply.await.is_err() {
                    break;
                }
            }
        }
    });
    let size = obs.first().map(|o| o.encode().len()).unwrap_or(0);
    emit(&Ready::Serve {
        k,
        payload_bytes: size,
    });
    let mut stdin = stdin_lines();
    while stdin.recv().await.is_some() {}
    served.abort();
    raw.abort();
    mesh.close(Duration::from_secs(2)).await;
    Ok(())
}

/// What a `scale` or `raw-scale` peer is told to do.
#[derive(clap::Args, Debug, Clone)]
pub struct Production {
    /// Other members expected (ready once this many zenoh peers are
    /// connected, or after --ready-timeout).
    #[arg(long)]
    peers: usize,
    /// Seconds of production after "go".
    #[arg(long)]
    seconds: u64,
    /// Observations per second.
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// When in the period this member puts, as a fraction of it (0 puts
    /// at "go"): the bench spreads a fleet's members evenly over the
    /// period, as robots' passes end at unrelated times.
    #[arg(long, default_value_t = 0.0)]
    phase: f64,
    #[arg(long, default_value_t = 90)]
    ready_timeout: u64,
    /// Ready once this many others are seen by liveliness (`agent/*`)
    /// instead of zenoh peers: for clients of routers, which have no peers.
    #[arg(long)]
    routed: bool,
}

impl Production {
    /// Time between two puts.
    fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate.clamp(0.01, 1000.0))
    }

    /// Time from "go" to the first put: `phase` of a period.
    fn first_put(&self) -> Duration {
        self.period().mul_f64(self.phase.clamp(0.0, 1.0))
    }

    /// The production's puts, starting now: the first [`Self::first_put`]
    /// after now, then every [`Self::period`], until `seconds` have passed.
    fn puts(&self) -> Puts {
        let now = tokio::time::Instant::now();
        let mut tick = tokio::time::interval_at(now + self.first_put(), self.period());
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        Puts {
            tick,
            end: now + Duration::from_secs(self.seconds),
        }
    }
}

/// A member's production ticks ([`Production::puts`]).
struct Puts {
    tick: tokio::time::Interval,
    end: tokio::time::Instant,
}

impl Puts {
    /// Waits for the next put; `false` once the end comes first (or at
    /// once). So every member makes `seconds × rate` puts, whatever its
    /// phase, and ends production at the end, together with the fleet: a
    /// member that ended a period early would report before the last one
    /// had produced.
    async fn next(&mut self) -> bool {
        tokio::select! {
            biased;
            _ = tokio::time::sleep_until(self.end) => false,
            _ = self.tick.tick() => true,
        }
    }
}

/// The other fleet members alive now, by id, and how many joins and
/// leaves were seen in all (more than the fleet's size: presence flapped).
#[derive(Default)]
struct Seen {
    alive: std::collections::HashSet<String>,
    joins: u64,
    leaves: u64,
}

type Members = Arc<Mutex<Seen>>;

/// Other fleet members seen by liveliness (`agent/*` tokens), counted as
/// they join: how a client of a router, which has no zenoh peers, knows that
/// the fleet is up. Counts while the returned subscriber lives.
async fn count_members(mesh: &Mesh, me: &str) -> Result<(zenoh::pubsub::Subscriber<()>, Members)> {
    let seen: Members = Arc::default();
    let s = seen.clone();
    let me = me.to_string();
    let sub = mesh
        .watch_presence(move |p| match p {
            mesh::Presence::Joined(id) if id != me => {
                let mut s = lock(&s);
                s.joins += 1;
                s.alive.insert(id);
            }
            mesh::Presence::Left(id) => {
                let mut s = lock(&s);
                s.leaves += 1;
                s.alive.remove(&id);
            }
            _ => {}
        })
        .await?;
    Ok((sub, seen))
}

/// How many joins and leaves were seen in all; none when not counted.
fn churn(members: Option<&Members>) -> (u64, u64) {
    members.map_or((0, 0), |m| {
        // One guard: two in one expression would deadlock.
        let m = lock(m);
        (m.joins, m.leaves)
    })
}

/// Waits until `production.peers` others are there (zenoh peers, or fleet
/// members by liveliness when routed), or the ready timeout; returns how many.
async fn wait_for_fleet(
    mesh: &Mesh,
    members: Option<&Mutex<Seen>>,
    production: &Production,
) -> usize {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(production.ready_timeout);
    loop {
        let seen = match members {
            Some(m) => lock(m).alive.len(),
            None => mesh.peer_count().await,
        };
        if seen >= production.peers || tokio::time::Instant::now() >= deadline {
            return seen;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Waits for "go" on stdin; false on EOF (stop).
async fn wait_for_go(stdin: &mut mpsc::UnboundedReceiver<String>) -> bool {
    loop {
        match stdin.recv().await {
            Some(l) if l.trim() == "go" => return true,
            Some(_) => continue,
            None => return false,
        }
    }
}

/// After production: lets the last pushes land (3 s, or until stdin closes).
async fn drain(stdin: &mut mpsc::UnboundedReceiver<String>) {
    let drain = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(drain) => break,
            l = stdin.recv() => if l.is_none() { break },
        }
    }
}

/// Propagation as a receiver sees it: from a sample's put (the publisher's
/// HLC timestamp; one host, one clock) to its arrival in this process, µs.
fn push_latency(latencies: &Mutex<Vec<u32>>, s: &zenoh::sample::Sample) {
    record_latency(latencies, s.timestamp())
}

/// [`push_latency`] of a put stamped `ts`, taken now.
fn record_latency(latencies: &Mutex<Vec<u32>>, ts: Option<&zenoh::time::Timestamp>) {
    if let Some(ts) = ts {
        let sent = ts.get_time().to_duration().as_nanos() as u64;
        let now = knowmesh_agent::clock::unix_now_ns();
        let us = now.saturating_sub(sent) / 1000;
        let mut v = lock(latencies);
        if v.len() < 1_000_000 {
            v.push(us.min(u32::MAX as u64) as u32);
        }
    }
}

async fn scale(
    config: zenoh::Config,
    id: &str,
    epoch: u64,
    data_dir: PathBuf,
    production: &Production,
    untimed: bool,
) -> Result<()> {
    let map = map1()?;
    let estimator = estimator::EstimatorConfig::default();
    let opts = NodeOptions {
        brain: BrainConfig::new(id, estimator, true),
        map: map.clone(),
        data_dir: Some(data_dir),
        retention: Retention::default(),
        zenoh: config,
        clock: FleetClock::new(epoch, 1.0),
    };
    // Propagation as seen here: each push timed from its put to its being
    // stored, on the node's own subscriber (the raw member times in its one
    // callback too); `--untimed` leaves it out.
    let latencies: Arc<Mutex<Vec<u32>>> = Arc::new(Mutex::new(Vec::with_capacity(16_384)));
    let l = latencies.clone();
    let extras = NodeExtras {
        on_pushes: (!untimed).then(|| -> knowmesh_agent::node::PushHook {
            Arc::new(move |batch: &[mesh::Push], _new| {
                for p in batch {
                    record_latency(&l, p.timestamp());
                }
            })
        }),
        ..NodeExtras::default()
    };
    let node = AgentNode::start_with(opts, extras).await?;
    let members = if production.routed {
        Some(count_members(node.mesh(), id).await?)
    } else {
        None
    };

    let mut stdin = stdin_lines();
    let seen = wait_for_fleet(
        node.mesh(),
        members.as_ref().map(|(_, m)| m.as_ref()),
        production,
    )
    .await;
    emit(&Ready::Scale {
        id: id.to_string(),
        peers: seen,
    });
    let go = wait_for_go(&mut stdin).await;
    // What the node did before production (start-up catch-ups), to tell
    // production's own traffic apart.
    let at_go = node.counters();
    let mut made = 0u64;
    let mut publish_us: Vec<f64> = Vec::new();
    if go {
        let edges = map.edge_count().max(1);
        let offset = id.bytes().map(|b| b as usize).sum::<usize>();
        let mut puts = production.puts();
        while puts.next().await {
            let e = ((offset + made as usize) % edges) as EdgeIdx;
            let now = node.now();
            let t = std::time::Instant::now();
            node.robot()
                .left(e, now.saturating_sub(5 * NS_PER_S), now)
                .await?;
            publish_us.push(t.elapsed().as_secs_f64() * 1e6);
            made += 1;
        }
        let (heap_in_use, heap_free) = heap_bytes();
        emit(&Produced {
            id: id.to_string(),
            made,
            heap_in_use,
            heap_free,
        });
        drain(&mut stdin).await;
    }
    // Peers' observations held, per peer.
    let held = || -> BTreeMap<String, u64> {
        node.held_by_peer()
            .into_iter()
            .map(|(r, n)| (r, n as u64))
            .collect()
    };
    let (per_robot, counters) = (held(), node.counters());
    // What pushes missed, a robot gets before it plans: one catch-up fetch
    // (peers send only what it lacks), the fleet's staggered 20 ms apart.
    let mut repaired = 0;
    if go {
        let i: u64 = id
            .trim_start_matches(|c: char| !c.is_ascii_digit())
            .parse()
            .unwrap_or(0);
        tokio::time::sleep(Duration::from_millis(20 * i)).await;
        match node.catch_up().await {
            Ok(n) => repaired = n,
            Err(e) => tracing::warn!("{id}: catch-up after production: {e}"),
        }
    }
    let per_robot_repaired = held();
    let lat = std::mem::take(&mut *lock(&latencies));
    let commit = crate::stats::summarize(&mut publish_us);
    let (joins, leaves) = churn(members.as_ref().map(|(_, m)| m));
    emit(&Report {
        id: id.to_string(),
        made,
        per_robot,
        joins,
        leaves,
        record_p50_us: commit.p50,
        record_p99_us: commit.p99,
        latency_us: lat,
        node: Some(NodeReport {
            at_go,
            at_end: counters,
            repaired: repaired as u64,
            per_robot_repaired,
        }),
    });
    // Stay up (serving) until the bench closes our stdin.
    while stdin.recv().await.is_some() {}
    drop(members);
    node.shutdown().await;
    Ok(())
}

/// The bytes an agent `id` puts for an observation of edge `o -> d`: a
/// real observation in the plain wire format, with UNIX-time stamps and a
/// seq below 251 (one varint byte, as a bench run's are).
pub fn observation_bytes(id: &str, o: &str, d: &str) -> usize {
    let start = 1_800_000_000 * NS_PER_S;
    let obs = Observation {
        robot: id.to_string(),
        seq: 100,
        origin: o.to_string(),
        dest: d.to_string(),
        started_at: start,
        finished_at: start + 7 * NS_PER_S,
        travel_time_s: 7.0,
        held_s: 0.0,
    };
    protocol::wire::encode_plain(obs.view()).len()
}

/// A raw payload of `len` bytes (an observation's, [`observation_bytes`]):
/// the seq, then the sender's id, zero-padded.
fn raw_payload(id: &str, seq: u64, len: usize) -> Vec<u8> {
    let n = id.len().min(255).min(len.saturating_sub(9));
    let mut p = Vec::with_capacity(len.max(9 + n));
    p.extend_from_slice(&seq.to_le_bytes());
    p.push(n as u8);
    p.extend_from_slice(&id.as_bytes()[..n]);
    p.resize(len.max(9 + n), 0);
    p
}

/// The sender's id of a [`raw_payload`].
fn raw_sender(p: &[u8]) -> Option<&str> {
    let n = *p.get(8)? as usize;
    std::str::from_utf8(p.get(9..9 + n)?).ok()
}

/// The raw baseline of `scale`: one zenoh session, no knowmesh. Declared
/// publishers on the map's edge keys (as an agent's), one `edge/**`
/// subscriber that counts what each sender's puts brought and times them as
/// `scale`'s timing hook does, a liveliness token (`agent/<id>`) so
/// that routed fleets can wait for each other. Its keys declared as an
/// agent's are; payloads of the size of this member's observation of each
/// edge; puts with `congestion`.
async fn raw_scale(
    config: zenoh::Config,
    id: &str,
    production: &Production,
    congestion: Congestion,
) -> Result<()> {
    let map = map1()?;
    let mesh = Mesh::open(config).await?;
    knowmesh_agent::node::declare_map_keys(&mesh, &map).await;
    let sizes: Vec<usize> = (0..map.edge_count())
        .map(|e| {
            let (o, d) = map.edge_ids(e as EdgeIdx);
            observation_bytes(id, o, d)
        })
        .collect();
    let latencies: Arc<Mutex<Vec<u32>>> = Arc::new(Mutex::new(Vec::with_capacity(16_384)));
    let counts: Arc<Mutex<std::collections::HashMap<String, u64>>> = Arc::default();
    let (l, c) = (latencies.clone(), counts.clone());
    let _sub = mesh
        .session()
        .declare_subscriber(keys::EDGE_ALL)
        .allowed_origin(zenoh::sample::Locality::Remote)
        .callback(move |s| {
            push_latency(&l, &s);
            if let Some(sender) = raw_sender(&s.payload().to_bytes()) {
                *lock(&c).entry(sender.to_string()).or_insert(0) += 1;
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("raw subscriber: {e}"))?;
    let _token = mesh.declare_presence(id).await?;
    let members = if production.routed {
        Some(count_members(&mesh, id).await?)
    } else {
        None
    };
    let mut stdin = stdin_lines();
    let seen = wait_for_fleet(&mesh, members.as_ref().map(|(_, m)| m.as_ref()), production).await;
    emit(&Ready::RawScale {
        id: id.to_string(),
        peers: seen,
    });
    let go = wait_for_go(&mut stdin).await;
    let mut made = 0u64;
    let mut publish_us: Vec<f64> = Vec::new();
    if go {
        let edges = map.edge_count().max(1);
        let offset = id.bytes().map(|b| b as usize).sum::<usize>();
        let mut publishers: Vec<Option<zenoh::pubsub::Publisher<'static>>> =
            (0..edges).map(|_| None).collect();
        let mut puts = production.puts();
        while puts.next().await {
            let e = (offset + made as usize) % edges;
            let t = std::time::Instant::now();
            if publishers[e].is_none() {
                let (o, d) = map.edge_ids(e as EdgeIdx);
                publishers[e] = Some(
                    mesh.session()
                        .declare_publisher(keys::edge_key(o, d))
                        .encoding(protocol::wire::PLAIN_ENCODING)
                        .congestion_control(congestion.zenoh())
                        .await
                        .map_err(|e| anyhow::anyhow!("raw publisher: {e}"))?,
                );
            }
            if let Some(p) = &publishers[e] {
                p.put(raw_payload(id, made + 1, sizes[e]))
                    .await
                    .map_err(|e| anyhow::anyhow!("raw put: {e}"))?;
            }
            publish_us.push(t.elapsed().as_secs_f64() * 1e6);
            made += 1;
        }
        let (heap_in_use, heap_free) = heap_bytes();
        emit(&Produced {
            id: id.to_string(),
            made,
            heap_in_use,
            heap_free,
        });
        drain(&mut stdin).await;
    }
    let per_robot: BTreeMap<String, u64> =
        lock(&counts).iter().map(|(k, v)| (k.clone(), *v)).collect();
    let lat = std::mem::take(&mut *lock(&latencies));
    let put = crate::stats::summarize(&mut publish_us);
    let (joins, leaves) = churn(members.as_ref().map(|(_, m)| m));
    emit(&Report {
        id: id.to_string(),
        made,
        per_robot,
        joins,
        leaves,
        record_p50_us: put.p50,
        record_p99_us: put.p99,
        latency_us: lat,
        node: None,
    });
    while stdin.recv().await.is_some() {}
    drop(members);
    mesh.close(Duration::from_secs(2)).await;
    Ok(())
}

/// The malloc heap's bytes in use and free (held by the allocator, not
/// returned to the system), from glibc's `mallinfo2`; zeros elsewhere.
fn heap_bytes() -> (u64, u64) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallinfo2 only reads the allocator's counters.
        let m = unsafe { libc::mallinfo2() };
        // In use: small blocks, mmapped blocks; free: the rest of the arenas.
        ((m.uordblks + m.hblkhd) as u64, m.fordblks as u64)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        (0, 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn production(rate: f64, phase: f64) -> Production {
        Production {
            peers: 1,
            seconds: 1,
            rate,
            phase,
            ready_timeout: 1,
            routed: false,
        }
    }

    #[test]
    fn a_member_puts_its_phase_of_a_period_after_go_then_every_period() {
        let p = production(2.0, 0.25);
        assert_eq!(p.period(), Duration::from_millis(500));
        assert_eq!(p.first_put(), Duration::from_millis(125));
        // Phase 0 puts at go, as every member did before phases; a phase
        // out of range is held to the period.
        assert_eq!(production(2.0, 0.0).first_put(), Duration::ZERO);
        assert_eq!(production(4.0, 7.0).first_put(), Duration::from_millis(250));
    }

    #[test]
    fn raw_payloads_are_an_observations_size_and_name_their_sender() {
        // What an agent puts: a real observation, encoded by the agent's own
        // path (a brain recording it), in the plain wire format.
        let map = map1().unwrap();
        let mut brain = Brain::new(
            BrainConfig::new("a17", estimator::EstimatorConfig::default(), true),
            map.clone(),
            Store::in_memory(Retention::default()),
        )
        .unwrap();
        let start = 1_800_000_000 * NS_PER_S;
        for _ in 0..3 {
            let obs = brain
                .record_own(3, start, start + 7 * NS_PER_S, 7.0)
                .unwrap();
            let put = protocol::wire::encode_plain(obs.view()).len();
            let (o, d) = map.edge_ids(3);
            assert_eq!(observation_bytes("a17", o, d), put, "edge {o} -> {d}");
        }
        let p = raw_payload("a17", 42, observation_bytes("a17", "p1", "j_1_0"));
        assert_eq!(p.len(), observation_bytes("a17", "p1", "j_1_0"));
        assert_eq!(payload_seq(&p), 42);
        assert_eq!(raw_sender(&p), Some("a17"));
        assert_eq!(raw_sender(&[1, 2]), None);
        // Too short for the id: the id is cut, the length is kept.
        assert_eq!(raw_payload("a17", 1, 10).len(), 10);
    }
}
