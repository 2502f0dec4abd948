//! The zenoh node around a [`Brain`]: presence, the `edge/**` and
//! `agent/<id>/onto` queryables, the `edge/**` subscriber, status, and the
//! commit-then-publish of our own observations.
//!
//! This is the whole agent minus the robot: the simulated driver
//! ([`crate::sim`]) and a real robot's stack ([`crate::robot`]) both sit on it.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use anyhow::{Context, Result};
use mesh::Mesh;
use ontology::{EdgeIdx, Map, MissionTime, NodeIdx, Observation};
use protocol::keys;
use protocol::params::FetchParams;
use protocol::status::{AgentStatus, Position};
use store::{Retention, Store};
use tokio::task::JoinHandle;

use crate::brain::{Brain, BrainConfig, Plan, Source};
use crate::clock::{unix_now_ns, FleetClock};
use crate::port::{RobotPort, RobotReport};

/// How long a fetch waits for replies, at most.
pub const FETCH_TIMEOUT: Duration = Duration::from_secs(2);
/// Rows a SPARQL query on `agent/<id>/onto` may return.
pub const SPARQL_MAX_ROWS: usize = 10_000;

/// How to start a node.
pub struct NodeOptions {
    pub brain: BrainConfig,
    pub map: Arc<Map>,
    /// Where the durable store lives; `None` keeps it in memory.
    pub data_dir: Option<PathBuf>,
    pub retention: Retention,
    pub zenoh: zenoh::Config,
    pub clock: FleetClock,
}

/// What the robot is doing, for status reports: written only through the
/// robot port ([`crate::port::RobotPort`]).
#[derive(Debug, Clone)]
pub(crate) struct RobotView {
    pub(crate) position: Position,
    pub(crate) route: Route,
    pub(crate) report: RobotReport,
}

/// The route the robot follows, as status reports show it.
#[derive(Debug, Clone, Default)]
pub(crate) struct Route {
    /// Its goal.
    pub(crate) task: Option<String>,
    /// Its nodes, the goal last.
    pub(crate) path: Vec<String>,
    pub(crate) estimated_s: Option<f64>,
    /// The path's ETA interval (p10, p90), seconds after departure.
    pub(crate) eta: Option<(f64, f64)>,
}

/// Called with each of our own observations once it is committed, before it
/// is published (e.g. `knowmesh agent --log-observations` prints it).
pub type CommitHook = Arc<dyn Fn(&Observation) + Send + Sync>;

/// Called with each batch of peers' pushes once stored, and how many of
/// them were new (in zenoh's receive callback or the push task: it must be
/// quick and must not block).
pub type PushHook = Arc<dyn Fn(&[mesh::Push], usize) + Send + Sync>;

/// Optional behaviour of a node beyond [`NodeOptions`].
#[derive(Clone, Default)]
pub struct NodeExtras {
    pub on_commit: Option<CommitHook>,
    /// Sees peers' pushes as they are stored (a bench's timing, an app's
    /// "news arrived"), on the node's own subscriber: no second one.
    pub on_pushes: Option<PushHook>,
    /// Secure deployment: publish and serve signed observations, accept
    /// only peers' that verify (`knowmesh agent --signing-key --fleet-keys`).
    pub signing: Option<protocol::signing::Signing>,
}

/// How long after a peer (re-)joins we catch up with the mesh: joins come in
/// bursts when a partition heals, one fetch covers them all.
pub const JOIN_CATCH_UP_DELAY: Duration = Duration::from_millis(150);
/// Later catch-ups after a join, spaced by this (and twice this): links to
/// every re-joined peer come up one by one after a heal.
pub const JOIN_CATCH_UP_AGAIN: Duration = Duration::from_millis(700);
/// How long one catch-up fetch waits: a route to a peer whose link is still
/// being torn down after a heal answers only with zenoh's "Timeout", so a
/// short wait and another try beat one long wait.
pub const JOIN_CATCH_UP_TIMEOUT: Duration = Duration::from_secs(1);
/// A round keeps trying (every JOIN_CATCH_UP_AGAIN, backing off) while some
/// peer's answer was cut short or a fetch still brought something new, for
/// at most this long after the join.
pub const JOIN_CATCH_UP_PATIENCE: Duration = Duration::from_secs(12);
/// Longest wait between those further tries.
pub const JOIN_CATCH_UP_BACKOFF_MAX: Duration = Duration::from_secs(4);
/// The least time between two catch-up fetches, per agent alive: every fetch
/// asks every agent, so a fleet of N whose members each fetch every
/// N x this makes about 1/this fetches a second in all, and N x that
/// answers: linear in N, not N² (a fleet of 256 starting at once). A fleet
/// of ten waits at least 1 s between fetches; one of 256, 25.6 s.
pub const CATCH_UP_SPACING_PER_PEER: Duration = Duration::from_millis(100);
/// A catch-up asks for observations finished up to this long after the join
/// that caused it: routes to a re-joined peer come up over a few seconds
/// after its liveliness does, and what was pushed before they did is lost to
/// pushes. Later observations travel as pushes, so asking for them too would
/// bring the asker, from every peer, a copy of whatever pushes it is still
/// behind on.
pub const CATCH_UP_PAST_JOIN: Duration = Duration::from_secs(5);
/// The longest a catch-up fetch waits for answers, however large the fleet
/// (a fetch waits [`JOIN_CATCH_UP_TIMEOUT`], or half the spacing if longer:
/// on a busy host a fleet's answers take longer than a second, and a fetch
/// that gives up on them early is only asked again).
pub const CATCH_UP_TIMEOUT_MAX: Duration = Duration::from_secs(10);

/// How often the write-behind looks at peers' observations held in memory:
/// it writes them once they are `store::WRITE_BEHIND_AGE` old or
/// `store::WRITE_BEHIND_BATCH` many, synced to disk at least every
/// `store::WRITE_BEHIND_SYNC`. A crash loses at most those last seconds of
/// them (the peers still hold them, and the catch-up after the restart
/// brings them back).
pub const WRITE_BEHIND_PERIOD: Duration = Duration::from_secs(1);

/// A running agent node.
pub struct AgentNode {
    mesh: Mesh,
    brain: Arc<Mutex<Brain>>,
    view: Arc<Mutex<RobotView>>,
    clock: FleetClock,
    id: String,
    map: Arc<Map>,
    token: Option<zenoh::liveliness::LivelinessToken>,
    tasks: Vec<JoinHandle<()>>,
    extras: NodeExtras,
    /// Keeps the presence watcher (catch-up on join) alive.
    _presence: Option<zenoh::pubsub::Subscriber<()>>,
    /// Peers' pushes, stored as they arrive ([`ingest_pushes`]).
    pushes: Option<zenoh::pubsub::Subscriber<()>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere must not take the agent down with a poisoned lock.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl AgentNode {
    /// Opens the store, the zenoh session, and declares everything.
    pub async fn start(opts: NodeOptions) -> Result<AgentNode> {
        AgentNode::start_with(opts, NodeExtras::default()).await
    }

    /// Like [`Self::start`], with extras.
    pub async fn start_with(opts: NodeOptions, extras: NodeExtras) -> Result<AgentNode> {
        let store = open_store(opts.data_dir.as_deref(), opts.retention, opts.clock)?;
        let id = opts.brain.id.clone();
        let sharing = opts.brain.sharing;
        let mut brain = Brain::new(opts.brain, opts.map.clone(), store)?;
        if let Some(s) = extras.signing.clone() {
            brain.set_signing(s);
        }
        let start_node = brain.last_own_position();
        let brain = Arc::new(Mutex::new(brain));
        let mesh = Mesh::open(opts.zenoh).await?;
        let view = Arc::new(Mutex::new(RobotView::at(start_node.unwrap_or_default())));
        let mut tasks = serve(&mesh, &brain, &id, &opts.map).await?;

        // Tells the status task to report now (e.g. after a catch-up).
        let status_now = Arc::new(tokio::sync::Notify::new());
        let (mut presence, mut pushes) = (None, None);
        if sharing {
            // A route kept per edge key, here and towards our peers.
            declare_map_keys(&mesh, &opts.map).await;
            // Learn from peers' pushes (a flood must not starve the robot).
            let hook = extras.on_pushes.clone();
            let (sub, task) = ingest_pushes(&mesh, brain.clone(), opts.clock, move |b, n| {
                if let Some(h) = &hook {
                    h(b, n)
                }
            })
            .await?;
            pushes = Some(sub);
            tasks.push(task);
            // A peer that (re-)joins may hold what we missed while it was away
            // (a healed partition, its restart, our own late start): catch up.
            let (sub, task) =
                catch_up_on_joins(&mesh, &brain, &id, opts.clock, &status_now).await?;
            presence = Some(sub);
            tasks.push(task);
        }
        // Closures are instructions as well as knowledge: taken whether or
        // not this agent learns from its peers' observations.
        let sub = mesh.subscribe(keys::CLOSURE_ALL).await?;
        tasks.push(tokio::spawn(ingest_closures(
            sub,
            brain.clone(),
            opts.clock,
            status_now.clone(),
        )));
        tasks.push(spawn_write_behind(brain.clone(), opts.clock));
        let token = Some(mesh.declare_presence(&id).await?);
        let mut node = AgentNode {
            mesh,
            brain,
            view,
            clock: opts.clock,
            id,
            map: opts.map,
            token,
            tasks,
            extras,
            _presence: presence,
            pushes,
        };
        let status = node.spawn_status(status_now);
        node.tasks.push(status);
        Ok(node)
    }

    fn spawn_status(&self, now: Arc<tokio::sync::Notify>) -> JoinHandle<()> {
        let (mesh, brain, view, clock, id, map) = (
            self.mesh.clone(),
            self.brain.clone(),
            self.view.clone(),
            self.clock,
            self.id.clone(),
            self.map.clone(),
        );
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = now.notified() => {}
                }
                let status = status_of(&id, &map, &brain, &view, clock);
                if let Err(e) = mesh.publish_status(&status).await {
                    tracing::debug!("status: {e}");
                }
            }
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }
    pub fn map(&self) -> &Arc<Map> {
        &self.map
    }
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }
    pub fn clock(&self) -> FleetClock {
        self.clock
    }
    /// The brain, locked; keep the guard short.
    pub(crate) fn brain(&self) -> MutexGuard<'_, Brain> {
        lock(&self.brain)
    }
    /// What status reports say about the robot.
    pub(crate) fn view(&self) -> MutexGuard<'_, RobotView> {
        lock(&self.view)
    }

    /// The robot's handle on this agent: the one way a robot tells it what
    /// it did and reads what it knows.
    pub fn robot(&self) -> RobotPort<'_> {
        RobotPort { node: self }
    }

    /// What this agent did with the mesh so far.
    pub fn counters(&self) -> protocol::status::Counters {
        self.brain().counters().clone()
    }

    /// Peers' observations held, per peer robot.
    pub fn held_by_peer(&self) -> std::collections::BTreeMap<String, usize> {
        let brain = self.brain();
        let store = brain.store();
        store
            .robots()
            .into_iter()
            .filter(|r| r != &self.id)
            .map(|r| {
                let q = store::Query {
                    robot: Some(r.clone()),
                    ..Default::default()
                };
                let n = store.query(&q).len();
                (r, n)
            })
            .collect()
    }

    /// Fleet time now (UNIX time for a real robot).
    pub fn now(&self) -> MissionTime {
        self.clock.now()
    }

    /// The current status report.
    pub fn status(&self) -> AgentStatus {
        status_of(&self.id, &self.map, &self.brain, &self.view, self.clock)
    }

    /// Fetches what the brain says is missing (nothing when nothing is stale);
    /// returns how many new observations arrived.
    pub async fn fetch_missing(&self) -> Result<usize> {
        let now = self.now();
        let params = self.brain().fetch_params(now);
        match params {
            Some(p) => self.fetch(&p).await,
            None => Ok(0),
        }
    }

    /// Catches up on the recent window (late join, restart, healed
    /// partition), closures included.
    pub async fn catch_up(&self) -> Result<usize> {
        let closures = self.fetch_closures().await;
        if !self.brain().sharing() {
            return Ok(closures);
        }
        self.brain().reset_fetch_window();
        // Right after start the routing tables may not know the peers yet:
        // wait (briefly) to see one, and retry an empty answer a few times.
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        let mut peers = self.other_agents().await;
        while peers.is_empty() && std::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(100)).await;
            peers = self.other_agents().await;
        }
        let mut total = 0;
        for attempt in 0..4 {
            let now = self.now();
            let window = self.brain().config().fetch_window_ns;
            let p = FetchParams {
                since: Some(now.saturating_sub(window)),
                until: None,
                limit: Some(self.brain().config().fetch_limit),
                robot: None,
                have: None,
            };
            let n = self.fetch(&p).await?;
            total += n;
            if n > 0 || peers.is_empty() || attempt == 3 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
        Ok(total)
    }

    /// Asks the peers for the closures they hold; returns how many were new.
    pub async fn fetch_closures(&self) -> usize {
        fetch_closures_into(&self.mesh, &self.brain, self.clock).await
    }

    /// Publishes closures this agent issued (a failure is logged: peers
    /// still get them by fetch).
    pub(crate) async fn publish_closures(&self, issued: Vec<crate::brain::Issued>) {
        for (c, payload, encoding) in issued {
            if let Err(e) = self.mesh.publish_closure(&c.key(), payload, encoding).await {
                tracing::warn!("publishing closure {} {} of {}: {e}", c.by, c.seq, c.key());
            }
        }
    }

    /// Other agents alive now (by liveliness).
    pub async fn other_agents(&self) -> Vec<String> {
        let mut ids = self
            .mesh
            .alive_agents(Duration::from_millis(300))
            .await
            .unwrap_or_default();
        ids.retain(|i| i != &self.id);
        ids
    }

    async fn fetch(&self, params: &FetchParams) -> Result<usize> {
        fetch_into(&self.mesh, &self.brain, self.clock, params).await
    }

    /// Plans from `from` to `to` departing now.
    pub(crate) fn plan(&self, from: NodeIdx, to: NodeIdx) -> Result<Plan> {
        let now = self.now();
        Ok(self.brain().plan(from, to, now)?)
    }

    /// Records our robot's traversal of `edge`: commit to the store first,
    /// then publish on `edge/<o>/<d>` (robots call [`RobotPort::left`]).
    pub(crate) async fn record(
        &self,
        edge: EdgeIdx,
        started_at: MissionTime,
        finished_at: MissionTime,
        travel_time_s: f64,
        held_s: f64,
    ) -> Result<Observation> {
        // Seq under the lock, the disk sync outside it (peers' pushes and
        // queries go on meanwhile), visible once durable.
        let commit =
            self.brain()
                .begin_own(edge, started_at, finished_at, travel_time_s, held_s)?;
        let commit = tokio::task::spawn_blocking(move || commit.write().map(|()| commit))
            .await
            .map_err(|e| anyhow::anyhow!("own commit task: {e}"))??;
        let obs = self.brain().finish_own(edge, commit)?;
        if let Some(hook) = &self.extras.on_commit {
            hook(&obs);
        }
        // Never published unsigned in a signed fleet (own_payload logged why).
        let payload = self.brain().own_payload(&obs);
        let published = match payload {
            Some((bytes, encoding)) => {
                let key = keys::edge_key(&obs.origin, &obs.dest);
                self.mesh
                    .publish_edge(edge as usize, &key, bytes, encoding)
                    .await
            }
            None => Ok(()),
        };
        if let Err(e) = published {
            // Committed, so peers will still get it by fetch.
            tracing::warn!("publishing {} seq {} failed: {e}", obs.key(), obs.seq);
        }
        Ok(obs)
    }

    /// Publishes the current status now (outside the 1 s tick).
    pub async fn publish_status(&self) {
        let s = self.status();
        let _ = self.mesh.publish_status(&s).await;
    }

    /// Undeclares everything, flushes the store and closes the session.
    pub async fn shutdown(mut self) {
        // No push may reach the brain after the store's last flush.
        if let Some(sub) = self.pushes.take() {
            let _ = tokio::time::timeout(Duration::from_secs(2), sub.undeclare()).await;
        }
        for t in self.tasks.drain(..) {
            t.abort();
        }
        if let Err(e) = self.brain().store_mut().flush() {
            tracing::error!("flushing the store: {e}");
        }
        if let Some(token) = self.token.take() {
            let _ = tokio::time::timeout(Duration::from_secs(2), token.undeclare()).await;
        }
        self.mesh.close(Duration::from_secs(3)).await;
    }
}

impl RobotView {
    /// A robot standing at `node`, with nothing to do yet.
    fn at(node: String) -> RobotView {
        RobotView {
            position: Position::Node { node },
            route: Route::default(),
            report: RobotReport::default(),
        }
    }
}

/// The durable store in `dir` (created if missing), or one in memory.
/// Peers' observations reach its index at once and the disk in bulk
/// ([`WRITE_BEHIND_PERIOD`]): a redb commit per pushed sample would dominate
/// propagation. Our own observations are always committed first.
/// The store must count time as `clock` does ([`Store::claim_time_base`]):
/// a data dir is never read in another time base than it was written in.
fn open_store(
    dir: Option<&std::path::Path>,
    retention: Retention,
    clock: FleetClock,
) -> Result<Store> {
    let mut store = match dir {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create data directory {}", dir.display()))?;
            Store::open(dir, retention)
                .with_context(|| format!("cannot open the store in {}", dir.display()))?
        }
        None => Store::in_memory(retention),
    };
    store.claim_time_base(clock.base())?;
    store.set_write_behind(true);
    Ok(store)
}

/// Serves our ontology: every observation we know, own and peers', on
/// `edge/**` (signed or not, as the brain's signing says), and RDF on
/// `agent/<id>/onto`.
async fn serve(
    mesh: &Mesh,
    brain: &Arc<Mutex<Brain>>,
    id: &str,
    map: &Arc<Map>,
) -> Result<Vec<JoinHandle<()>>> {
    let b = brain.clone();
    let edges = mesh
        .serve_edges(move |matches, params| {
            let mut brain = lock(&b);
            brain.note_query_served();
            brain.answer_replies(matches, params)
        })
        .await?;
    let (b, m) = (brain.clone(), map.clone());
    let onto = mesh
        .serve_text(&keys::onto_key(id), move |query| {
            let brain = lock(&b);
            if query.trim().is_empty() {
                Ok((rdf::to_turtle(&m, brain.store()), "text/turtle"))
            } else {
                rdf::sparql_select(&m, brain.store(), query, SPARQL_MAX_ROWS)
                    .map(|json| (json, "application/sparql-results+json"))
                    .map_err(|e| e.to_string())
            }
        })
        .await?;
    let b = brain.clone();
    let closures = mesh
        .serve_closures(move || lock(&b).closure_replies())
        .await?;
    Ok(vec![edges, onto, closures])
}

/// Closures are kept this long after they end (to answer a peer that was
/// away), then forgotten.
pub const CLOSURES_KEPT_NS: u64 = 3600 * ontology::NS_PER_S;

/// Runs [`Brain::write_behind_tick`] every [`WRITE_BEHIND_PERIOD`]: peers'
/// observations held in memory to disk, the estimator fed once
/// [`crate::brain::PENDING_MAX`] observations wait for it, closures long
/// ended forgotten.
fn spawn_write_behind(brain: Arc<Mutex<Brain>>, clock: FleetClock) -> JoinHandle<()> {
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(WRITE_BEHIND_PERIOD);
        loop {
            tick.tick().await;
            lock(&brain).write_behind_tick(clock.now(), CLOSURES_KEPT_NS);
        }
    })
}

/// The subscriber on `closure/**`: takes peers' closures, openings and
/// stops as they come, and has the status report them at once.
async fn ingest_closures(
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    brain: Arc<Mutex<Brain>>,
    clock: FleetClock,
    report: Arc<tokio::sync::Notify>,
) {
    while let Ok(sample) = sub.recv_async().await {
        let payload = sample.payload().to_bytes();
        let key = sample.key_expr().as_str();
        match lock(&brain).accept_closure_raw(key, &payload, clock.now(), Source::Push) {
            Ok(true) => report.notify_one(),
            Ok(false) => {}
            Err(e) => tracing::error!("storing a peer's closure failed: {e}"),
        }
    }
}

/// One fetch of `closure/**` into the brain; returns how many were new.
async fn fetch_closures_into(mesh: &Mesh, brain: &Mutex<Brain>, clock: FleetClock) -> usize {
    let replies = match mesh.fetch_closures(FETCH_TIMEOUT).await {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!("fetching closures: {e}");
            return 0;
        }
    };
    let mut b = lock(brain);
    let now = clock.now();
    replies
        .iter()
        .filter(|(key, payload)| {
            b.accept_closure_raw(key, payload, now, Source::Fetch)
                .unwrap_or_else(|e| {
                    tracing::error!("storing a fetched closure failed: {e}");
                    false
                })
        })
        .count()
}

/// Watches presence and catches up with the mesh whenever another agent
/// (re-)joins; returns the presence subscriber (catch-ups stop when it is
/// dropped) and the catch-up task.
async fn catch_up_on_joins(
    mesh: &Mesh,
    brain: &Arc<Mutex<Brain>>,
    id: &str,
    clock: FleetClock,
    report: &Arc<tokio::sync::Notify>,
) -> Result<(zenoh::pubsub::Subscriber<()>, JoinHandle<()>)> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel::<mesh::Presence>();
    let me = id.to_string();
    let presence = mesh
        .watch_presence(move |p| {
            let (mesh::Presence::Joined(peer) | mesh::Presence::Left(peer)) = &p;
            if *peer != me {
                let _ = tx.send(p);
            }
        })
        .await?;
    let (b, m, report) = (brain.clone(), mesh.clone(), report.clone());
    let task = tokio::spawn(catch_up_rounds(rx, m, b, clock, report));
    Ok((presence, task))
}

/// The agents alive (by liveliness) and when the last catch-up fetch began:
/// how far apart catch-ups must be ([`CATCH_UP_SPACING_PER_PEER`]).
#[derive(Default)]
struct Pacing {
    alive: std::collections::HashSet<String>,
    last_fetch: Option<tokio::time::Instant>,
    /// When the latest join was seen.
    last_join: Option<tokio::time::Instant>,
    /// Seeded at random per process, so that a fleet's members, who all see
    /// a join at about the same moment, spread their fetches out.
    jitter: std::collections::hash_map::RandomState,
    draws: u64,
}

impl Pacing {
    /// Notes a presence change; returns the peer if it (re-)joined.
    fn note(&mut self, p: mesh::Presence) -> Option<String> {
        match p {
            mesh::Presence::Joined(peer) => {
                self.alive.insert(peer.clone());
                self.last_join = Some(tokio::time::Instant::now());
                Some(peer)
            }
            mesh::Presence::Left(peer) => {
                self.alive.remove(&peer);
                None
            }
        }
    }

    fn spacing(&self) -> Duration {
        CATCH_UP_SPACING_PER_PEER * self.alive.len().min(100_000) as u32
    }

    /// How long ago, in mission time, a catch-up's window should end: the
    /// latest join plus [`CATCH_UP_PAST_JOIN`], or None (up to now) while
    /// that is still to come.
    fn window_end_ago(&self) -> Option<Duration> {
        let since_join = self.last_join?.elapsed();
        since_join
            .checked_sub(CATCH_UP_PAST_JOIN)
            .filter(|d| !d.is_zero())
    }

    /// How long a catch-up fetch waits for its answers.
    fn timeout(&self) -> Duration {
        (self.spacing() / 2).clamp(JOIN_CATCH_UP_TIMEOUT, CATCH_UP_TIMEOUT_MAX)
    }

    /// A random share of the spacing, for a round's first fetch.
    fn jitter(&mut self) -> Duration {
        use std::hash::BuildHasher;
        self.draws += 1;
        let r = self.jitter.hash_one(self.draws) as f64 / u64::MAX as f64;
        self.spacing().mul_f64(r)
    }

    /// How long from now until a fetch may begin that is planned `delay`
    /// after the last one.
    fn wait(&self, delay: Duration) -> Duration {
        let delay = delay.max(self.spacing());
        match self.last_fetch {
            Some(t) => (t + delay).saturating_duration_since(tokio::time::Instant::now()),
            None => Duration::ZERO,
        }
    }
}

/// One catch-up round at a time. A join during a round starts its schedule
/// over (the next attempts cover the newcomer too) rather than a second
/// round beside it: many peers joining within seconds (a healed partition,
/// a fleet starting) cost one round of a dozen fetches, not one round each,
/// whose whole-window answers would saturate a small machine. Each round
/// fetches soon, then a few more times as the routes to every re-joined peer
/// come up (liveliness can run ahead of them); after that it keeps going,
/// backing off, while an answer was cut short (links flap for a few seconds
/// after a heal) or still brought something (replies of a catch-up are
/// [`mesh::FetchMode::Background`], dropped on a congested link). Fetches
/// are never closer together than the fleet's size allows
/// ([`CATCH_UP_SPACING_PER_PEER`]), and a round's first one is put off by a
/// random share of that spacing. A settled round skips the planned re-tries
/// that spacing would put past [`JOIN_CATCH_UP_PATIENCE`]: in a large fleet
/// they came tens of seconds after the start, each asking every agent,
/// while the routes they waited for were long up.
async fn catch_up_rounds(
    mut presence: tokio::sync::mpsc::UnboundedReceiver<mesh::Presence>,
    mesh: Mesh,
    brain: Arc<Mutex<Brain>>,
    clock: FleetClock,
    report: Arc<tokio::sync::Notify>,
) {
    let fetcher = CatchUp {
        mesh,
        brain,
        clock,
        report,
    };
    let mut pacing = Pacing::default();
    let Some(mut peer) = next_join(&mut presence, &mut pacing).await else {
        return;
    };
    loop {
        match catch_up_round(&fetcher, &mut presence, &mut pacing, &mut peer).await {
            RoundEnd::Rejoined => {}
            RoundEnd::Done => match next_join(&mut presence, &mut pacing).await {
                Some(p) => peer = p,
                None => return,
            },
            RoundEnd::PresenceGone => return,
        }
    }
}

/// How a catch-up round ended.
#[derive(Debug, PartialEq, Eq)]
enum RoundEnd {
    /// Its schedule ran out: wait for the next join.
    Done,
    /// A peer (re-)joined during a wait: start a round over for it.
    Rejoined,
    /// The presence subscriber is gone: catch-ups stop.
    PresenceGone,
}

/// One catch-up round for `peer` (and whoever joins before its first fetch):
/// a first fetch after a jittered delay, then what [`RetryPolicy`] says.
async fn catch_up_round(
    fetcher: &CatchUp,
    presence: &mut tokio::sync::mpsc::UnboundedReceiver<mesh::Presence>,
    pacing: &mut Pacing,
    peer: &mut String,
) -> RoundEnd {
    let first = JOIN_CATCH_UP_DELAY + pacing.jitter();
    tokio::time::sleep(first.max(pacing.wait(Duration::ZERO))).await;
    while let Ok(p) = presence.try_recv() {
        if let Some(p) = pacing.note(p) {
            *peer = p;
        }
    }
    let started = tokio::time::Instant::now();
    let mut retry = RetryPolicy::new();
    loop {
        let settled = fetcher.fetch(pacing, peer).await;
        let Some(delay) = retry.next(settled, started.elapsed(), |d| pacing.wait(d)) else {
            return RoundEnd::Done;
        };
        if let Some(end) = sleep_noting_presence(presence, pacing, peer, pacing.wait(delay)).await {
            return end;
        }
    }
}

/// Waits for the next join (noting leaves); None once presence is gone.
async fn next_join(
    presence: &mut tokio::sync::mpsc::UnboundedReceiver<mesh::Presence>,
    pacing: &mut Pacing,
) -> Option<String> {
    loop {
        if let Some(peer) = pacing.note(presence.recv().await?) {
            return Some(peer);
        }
    }
}

/// Sleeps `wait`, noting presence changes meanwhile; None when it slept
/// through, else why the round ends early (a join: `peer` is the newcomer).
async fn sleep_noting_presence(
    presence: &mut tokio::sync::mpsc::UnboundedReceiver<mesh::Presence>,
    pacing: &mut Pacing,
    peer: &mut String,
    wait: Duration,
) -> Option<RoundEnd> {
    let sleep = tokio::time::sleep(wait);
    tokio::pin!(sleep);
    loop {
        tokio::select! {
            _ = &mut sleep => return None,
            p = presence.recv() => match p {
                Some(p) => {
                    if let Some(p) = pacing.note(p) {
                        *peer = p;
                        return Some(RoundEnd::Rejoined);
                    }
                }
                None => return Some(RoundEnd::PresenceGone),
            },
        }
    }
}

/// What a catch-up fetch reads and tells: the mesh, the brain it stores
/// into, the fleet clock, and the fleet report it wakes.
struct CatchUp {
    mesh: Mesh,
    brain: Arc<Mutex<Brain>>,
    clock: FleetClock,
    report: Arc<tokio::sync::Notify>,
}

impl CatchUp {
    /// One catch-up fetch after `peer` joined; whether it settled: every
    /// answer complete and nothing new. A fetch that still brought
    /// something may have been cut short (background replies are dropped
    /// on a congested link): the round asks again for the rest.
    async fn fetch(&self, pacing: &mut Pacing, peer: &str) -> bool {
        pacing.last_fetch = Some(tokio::time::Instant::now());
        let (timeout, end_ago) = (pacing.timeout(), pacing.window_end_ago());
        match catch_up_window(&self.mesh, &self.brain, self.clock, timeout, end_ago).await {
            Ok((n, complete)) => {
                tracing::info!(
                    "{peer} joined: caught up with {n} observations (complete: {complete})"
                );
                if n > 0 {
                    // Tell the fleet (and its monitor) at once, not at the next tick.
                    self.report.notify_one();
                }
                complete && n == 0
            }
            Err(e) => {
                tracing::warn!("catching up after {peer} joined: {e}");
                false
            }
        }
    }
}

/// When a catch-up round fetches again: its retry policy, apart from the
/// fetches and the presence it reacts to (no I/O and no clock: the caller
/// says how far into the round it is and how long a fetch would wait).
#[derive(Debug)]
struct RetryPolicy {
    /// Fetches made in the round.
    attempt: usize,
    /// The last delay past the planned ones.
    backoff: Duration,
}

impl RetryPolicy {
    /// Each fetch's planned delay after the one before (the first: none).
    const PLANNED: [Duration; 4] = [
        Duration::ZERO,
        JOIN_CATCH_UP_AGAIN,
        JOIN_CATCH_UP_AGAIN,
        JOIN_CATCH_UP_AGAIN.saturating_mul(2),
    ];

    fn new() -> Self {
        RetryPolicy {
            attempt: 0,
            backoff: JOIN_CATCH_UP_AGAIN,
        }
    }

    /// After a fetch that `settled` (or not), `elapsed` into the round: the
    /// delay after it until the next fetch (to be stretched to the fleet's
    /// spacing), or None when the round is over. `wait(d)` is how long from
    /// now a fetch planned `d` after the last one would begin.
    ///
    /// The planned re-tries wait for routes that come up a few seconds
    /// after a join; once the fleet's spacing puts one past the patience,
    /// they are long up, and a settled fetch has heard every peer (a fleet
    /// of 256 starting at once: four fetches 25.6 s apart, the last ones in
    /// production), so a settled round drops it. Past the planned ones, a
    /// round that has not settled backs off until the patience runs out.
    fn next(
        &mut self,
        settled: bool,
        elapsed: Duration,
        wait: impl Fn(Duration) -> Duration,
    ) -> Option<Duration> {
        self.attempt += 1;
        match Self::PLANNED.get(self.attempt) {
            Some(d) if settled && retry_too_late(elapsed, wait(*d)) => None,
            Some(d) => Some(*d),
            None if !settled && elapsed < JOIN_CATCH_UP_PATIENCE => {
                self.backoff = (self.backoff * 2).min(JOIN_CATCH_UP_BACKOFF_MAX);
                Some(self.backoff)
            }
            None => None,
        }
    }
}

/// Whether a settled round's planned re-try, due `wait` from now and
/// `elapsed` into the round, comes later than [`JOIN_CATCH_UP_PATIENCE`].
fn retry_too_late(elapsed: Duration, wait: Duration) -> bool {
    elapsed + wait > JOIN_CATCH_UP_PATIENCE
}

/// One fetch into the brain: ask, validate, store, note the window done.
async fn fetch_into(
    mesh: &Mesh,
    brain: &Mutex<Brain>,
    clock: FleetClock,
    params: &FetchParams,
) -> Result<usize> {
    let (n, errors) = fetch_and_store(
        mesh,
        brain,
        clock,
        params,
        FETCH_TIMEOUT,
        mesh::FetchMode::Complete,
    )
    .await?;
    for e in &errors {
        tracing::warn!("a peer refused our fetch: {e}");
    }
    lock(brain).fetch_done(params);
    Ok(n)
}

/// Fetches `edge/**` with `params`, storing replies as they arrive (see
/// [`Mesh::fetch_each`]); returns how many were new and the error replies.
pub async fn fetch_and_store(
    mesh: &Mesh,
    brain: &Mutex<Brain>,
    clock: FleetClock,
    params: &FetchParams,
    timeout: Duration,
    mode: mesh::FetchMode,
) -> Result<(usize, Vec<String>)> {
    // Say what we hold, so that peers send only the rest (protocol: `have`).
    let mut asked = params.clone();
    if asked.have.is_none() {
        asked.have = Some(lock(brain).have(params.since.unwrap_or(0)));
    }
    let (mut new, mut failed) = (0, None);
    let errors = mesh
        .fetch_each(keys::EDGE_ALL, &asked, timeout, mode, |chunk| {
            if failed.is_some() {
                return;
            }
            let now = clock.now();
            match lock(brain).accept_raw_batch(chunk, now, Source::Fetch) {
                Ok(n) => new += n,
                Err(e) => failed = Some(e),
            }
        })
        .await?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    Ok((new, errors))
}

/// Re-asks the whole recent window (after a peer joined); returns how many
/// new observations arrived and whether every answer was complete (no peer,
/// or route to one, cut its answer short).
async fn catch_up_window(
    mesh: &Mesh,
    brain: &Mutex<Brain>,
    clock: FleetClock,
    timeout: Duration,
    end_ago: Option<Duration>,
) -> Result<(usize, bool)> {
    let params = {
        let mut b = lock(brain);
        b.reset_fetch_window();
        let now = clock.now();
        let c = b.config();
        FetchParams {
            since: Some(now.saturating_sub(c.fetch_window_ns)),
            // In fleet time, which may run faster than the wall clock.
            until: end_ago.map(|ago| clock.at(unix_now_ns().saturating_sub(ago.as_nanos() as u64))),
            limit: Some(c.fetch_limit),
            robot: None,
            have: None,
        }
    };
    let (n, errors) = fetch_and_store(
        mesh,
        brain,
        clock,
        &params,
        timeout,
        mesh::FetchMode::Background,
    )
    .await?;
    for e in &errors {
        tracing::warn!("a peer refused our catch-up fetch: {e}");
    }
    // A peer back from a partition or a restart may hold closures we missed.
    let closures = fetch_closures_into(mesh, brain, clock).await;
    if closures > 0 {
        tracing::info!("caught up with {closures} closures");
    }
    // Counted, but not as the window fetched up to: a catch-up's answers
    // may have been dropped, so the next fetch before a plan asks the whole
    // window again.
    lock(brain).fetch_done(&FetchParams {
        until: None,
        ..params
    });
    Ok((n, errors.is_empty()))
}

fn status_of(
    id: &str,
    map: &Map,
    brain: &Mutex<Brain>,
    view: &Mutex<RobotView>,
    clock: FleetClock,
) -> AgentStatus {
    let now = clock.now();
    let (counters, rejects, stored, estimator, sharing, offset, closed) = {
        let b = lock(brain);
        let closed: Vec<protocol::status::ClosedEdge> = b
            .closures()
            .closed_at(now)
            .into_iter()
            .map(|c| protocol::status::ClosedEdge {
                origin: c.origin.clone(),
                dest: c.dest.clone(),
                by: c.by.clone(),
                issuer: c.issuer,
                why: c.why.clone(),
                until: c.until,
            })
            .collect();
        (
            b.counters().clone(),
            b.rejects().clone(),
            b.store().len() as u64,
            b.config().estimator.kind.to_string(),
            b.sharing(),
            b.clock_offset_ns(),
            closed,
        )
    };
    let closed_count = closed.len() as u64;
    let closed: Vec<_> = closed
        .into_iter()
        .take(protocol::status::MAX_CLOSED_LISTED)
        .collect();
    let v = lock(view).clone();
    AgentStatus {
        id: id.to_string(),
        mission_time: now,
        map: map.name().to_string(),
        estimator,
        sharing,
        position: v.position,
        battery_soc: v.report.battery_soc,
        task: v.route.task,
        path: v.route.path,
        path_estimated_s: v.route.estimated_s,
        path_eta_p10_s: v.route.eta.map(|e| e.0),
        path_eta_p90_s: v.route.eta.map(|e| e.1),
        tasks_done: v.report.tasks_done,
        tasks_total: v.report.tasks_total,
        actual_cost_s: v.report.actual_cost_s,
        stored,
        counters,
        rejects,
        done: v.report.done,
        // In wall seconds, whatever the clock's speed.
        clock_offset_s: offset.map(|o| o as f64 / 1e9 / clock.speedup()),
        closed,
        closed_count,
        robot_link: v.report.link,
    }
}

/// Declares the map's edge keys to zenoh ([`Mesh::declare_edge_keys`]): an
/// optimisation, so a failure is logged and the agent goes on without it.
pub async fn declare_map_keys(mesh: &Mesh, map: &Map) {
    let edges = (0..map.edge_count()).map(|e| map.edge_ids(e as EdgeIdx));
    match mesh.declare_edge_keys(edges).await {
        Ok(n) => tracing::debug!("{n} edge keys declared to zenoh"),
        Err(e) => {
            tracing::warn!("declaring the map's edge keys: {e} (pushes are routed without them)")
        }
    }
}

/// Peers' pushes on `edge/**`, stored as they arrive. A push is stored in
/// zenoh's receive callback itself when none waits before it and the brain
/// is free, as on a fleet that is not flooding us: no thread is woken for
/// it, which was most of an agent's CPU per delivery (BENCHMARKS.md,
/// scale). Otherwise (the brain held by a plan or a disk write, or pushes
/// already waiting) it waits on a channel that a task empties in batches
/// (up to 4096 at a time, so that a flood cannot starve the robot). Either
/// way pushes are stored in the order they arrived, and `after(batch, new)`
/// is called once each batch is stored. Returns the subscriber (pushes stop
/// when it is dropped) and the task.
pub async fn ingest_pushes(
    mesh: &Mesh,
    brain: Arc<Mutex<Brain>>,
    clock: FleetClock,
    after: impl Fn(&[mesh::Push], usize) + Send + Sync + 'static,
) -> Result<(zenoh::pubsub::Subscriber<()>, JoinHandle<()>)> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::TryLockError;
    use zenoh::handlers::{FifoChannel, IntoHandler};

    let (queue, waiting) =
        IntoHandler::<mesh::Push>::into_handler(FifoChannel::new(mesh::session::PUSH_CHANNEL));
    // Pushes on the channel not yet stored: while any is, a newer one queues
    // behind it.
    let queued = Arc::new(AtomicUsize::new(0));
    let after = Arc::new(after);
    let (b, q, a) = (brain.clone(), queued.clone(), after.clone());
    let sub = mesh
        .subscribe_pushes_with(move |push| {
            if q.load(Ordering::Acquire) == 0 {
                let guard = match b.try_lock() {
                    Ok(g) => Some(g),
                    Err(TryLockError::Poisoned(p)) => Some(p.into_inner()),
                    Err(TryLockError::WouldBlock) => None,
                };
                if let Some(mut brain) = guard {
                    let batch = std::slice::from_ref(&push);
                    let result = brain.accept_raw_batch(batch, clock.now(), Source::Push);
                    drop(brain);
                    match result {
                        Ok(new) => a(batch, new),
                        Err(e) => tracing::error!("storing peers' observations failed: {e}"),
                    }
                    return;
                }
            }
            q.fetch_add(1, Ordering::AcqRel);
            // Blocks when the channel is full: zenoh's back-pressure.
            queue.call(push);
        })
        .await?;
    let task = tokio::spawn(async move {
        let mut batch = Vec::with_capacity(1024);
        while let Ok(sample) = waiting.recv_async().await {
            batch.push(sample);
            while batch.len() < 4096 {
                match waiting.try_recv() {
                    Ok(Some(s)) => batch.push(s),
                    _ => break,
                }
            }
            let now = clock.now();
            let result = {
                let mut brain = lock(&brain);
                let result = brain.accept_raw_batch(&batch, now, Source::Push);
                // Under the lock: once the brain is free, nothing stored
                // counts as queued.
                queued.fetch_sub(batch.len(), Ordering::AcqRel);
                result
            };
            match result {
                Ok(new) => after(&batch, new),
                Err(e) => tracing::error!("storing peers' observations failed: {e}"),
            }
            batch.clear();
            tokio::task::yield_now().await;
        }
    });
    Ok((sub, task))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joined(p: &mut Pacing, n: usize) {
        for i in 0..n {
            assert_eq!(
                p.note(mesh::Presence::Joined(format!("a{i}"))),
                Some(format!("a{i}"))
            );
        }
    }

    #[test]
    fn catch_up_spacing_grows_with_the_agents_alive_and_shrinks_as_they_leave() {
        let mut p = Pacing::default();
        assert_eq!(p.spacing(), Duration::ZERO);
        assert_eq!(p.timeout(), JOIN_CATCH_UP_TIMEOUT);
        joined(&mut p, 256);
        assert_eq!(
            p.timeout(),
            CATCH_UP_TIMEOUT_MAX.min(CATCH_UP_SPACING_PER_PEER * 128)
        );
        assert_eq!(p.spacing(), CATCH_UP_SPACING_PER_PEER * 256);
        // A re-join of a known agent does not count twice.
        p.note(mesh::Presence::Joined("a3".into()));
        assert_eq!(p.spacing(), CATCH_UP_SPACING_PER_PEER * 256);
        assert_eq!(p.note(mesh::Presence::Left("a3".into())), None);
        assert_eq!(p.spacing(), CATCH_UP_SPACING_PER_PEER * 255);
    }

    #[test]
    fn a_settled_round_keeps_its_re_tries_in_a_small_fleet_and_drops_them_in_a_large_one() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let _guard = rt.enter();
        for (agents, late) in [(6, false), (256, true)] {
            let mut p = Pacing::default();
            joined(&mut p, agents);
            p.last_fetch = Some(tokio::time::Instant::now());
            // The round's last planned re-try, after the first two.
            let elapsed = 2 * JOIN_CATCH_UP_AGAIN;
            let wait = p.wait(2 * JOIN_CATCH_UP_AGAIN);
            assert_eq!(
                retry_too_late(elapsed, wait),
                late,
                "{agents} agents: the re-try would begin {:?} into the round",
                elapsed + wait
            );
        }
    }

    /// A round's delays under `RetryPolicy`, each fetch settled or not as
    /// `settled` says, `step` apart, a fetch waiting `wait(d)` for a delay `d`.
    fn schedule(
        settled: impl Fn(usize) -> bool,
        step: Duration,
        wait: impl Fn(Duration) -> Duration,
    ) -> Vec<Duration> {
        let mut retry = RetryPolicy::new();
        let mut elapsed = Duration::ZERO;
        let mut delays = Vec::new();
        while let Some(d) = retry.next(settled(delays.len()), elapsed, &wait) {
            delays.push(d);
            elapsed += step;
            assert!(delays.len() < 100, "a round that never ends: {delays:?}");
        }
        delays
    }

    const AGAIN: Duration = JOIN_CATCH_UP_AGAIN;

    #[test]
    fn a_settled_round_makes_its_planned_re_tries_and_stops() {
        assert_eq!(schedule(|_| true, AGAIN, |d| d), [AGAIN, AGAIN, 2 * AGAIN]);
    }

    #[test]
    fn a_settled_round_drops_the_re_tries_the_spacing_puts_past_the_patience() {
        // A large fleet: every fetch waits 7 s, so the second re-try would
        // begin 14 s into the round, past the patience (12 s).
        let spaced = |d: Duration| d.max(Duration::from_secs(7));
        assert_eq!(schedule(|_| true, Duration::from_secs(7), spaced), [AGAIN]);
        // The first re-try alone is too late: the round is one fetch.
        let past = JOIN_CATCH_UP_PATIENCE + Duration::from_millis(1);
        assert_eq!(
            schedule(|_| true, Duration::ZERO, |_| past),
            Vec::<Duration>::new()
        );
        // One due at the patience exactly is still in time.
        assert_eq!(
            schedule(|_| true, Duration::ZERO, |_| JOIN_CATCH_UP_PATIENCE).len(),
            3
        );
    }

    #[test]
    fn a_round_that_never_settles_backs_off_until_the_patience_runs_out() {
        let step = Duration::from_secs(2);
        let delays = schedule(|_| false, step, |_| JOIN_CATCH_UP_PATIENCE);
        // The planned re-tries whatever their wait, then doubling from
        // JOIN_CATCH_UP_AGAIN up to the cap, while under the patience.
        let mut want = vec![AGAIN, AGAIN, 2 * AGAIN];
        let mut backoff = AGAIN;
        while step * (want.len() as u32) < JOIN_CATCH_UP_PATIENCE {
            backoff = (backoff * 2).min(JOIN_CATCH_UP_BACKOFF_MAX);
            want.push(backoff);
        }
        assert_eq!(delays, want);
        assert!(delays.contains(&JOIN_CATCH_UP_BACKOFF_MAX), "{delays:?}");
    }

    #[test]
    fn a_round_that_settles_late_stops_after_its_planned_re_tries() {
        // Unsettled at first (re-tries whatever the wait), settled from the
        // third fetch on: past the planned ones, no backoff.
        assert_eq!(
            schedule(|i| i >= 2, AGAIN, |d| d),
            [AGAIN, AGAIN, 2 * AGAIN]
        );
        // Settled only after the planned ones: the backoff stops there.
        assert_eq!(
            schedule(|i| i >= 5, AGAIN, |d| d),
            [AGAIN, AGAIN, 2 * AGAIN, 2 * AGAIN, 4 * AGAIN]
        );
    }

    #[test]
    fn catch_up_fetches_are_no_closer_than_the_spacing_and_jitter_stays_inside_it() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let _guard = rt.enter();
        let mut p = Pacing::default();
        // Nothing fetched yet: no wait.
        assert_eq!(p.wait(JOIN_CATCH_UP_AGAIN), Duration::ZERO);
        joined(&mut p, 4);
        let now = tokio::time::Instant::now();
        p.last_fetch = Some(now);
        // Waits are measured from the last fetch; the clock runs on while we check.
        let within = |wait: Duration, want: Duration| {
            let gone = now.elapsed();
            assert!(
                wait <= want && wait + gone >= want,
                "waits {wait:?}, want {want:?} ({gone:?} gone)"
            );
        };
        // A small fleet: the planned delay rules.
        within(p.wait(JOIN_CATCH_UP_AGAIN), JOIN_CATCH_UP_AGAIN);
        // A large one: the spacing does, whatever was planned.
        joined(&mut p, 200);
        let spacing = CATCH_UP_SPACING_PER_PEER * 200;
        within(p.wait(Duration::ZERO), spacing);
        within(p.wait(JOIN_CATCH_UP_AGAIN), spacing);
        // Long after the last fetch: no wait.
        p.last_fetch = now.checked_sub(spacing * 2);
        if p.last_fetch.is_some() {
            assert_eq!(p.wait(JOIN_CATCH_UP_AGAIN), Duration::ZERO);
        }
        // Just after a join, a catch-up asks up to now; long after, up to
        // CATCH_UP_PAST_JOIN after the join.
        assert_eq!(p.window_end_ago(), None);
        p.last_join = tokio::time::Instant::now().checked_sub(CATCH_UP_PAST_JOIN * 3);
        if p.last_join.is_some() {
            let ago = p.window_end_ago().expect("the window ends before now");
            assert!(
                ago >= CATCH_UP_PAST_JOIN * 2
                    && ago < CATCH_UP_PAST_JOIN * 2 + Duration::from_secs(5),
                "{ago:?}"
            );
        }
        let draws: Vec<Duration> = (0..50).map(|_| p.jitter()).collect();
        assert!(draws.iter().all(|d| *d < spacing), "{draws:?}");
        // Spread out, not one value: members must not fetch in step.
        let distinct: std::collections::HashSet<_> = draws.iter().collect();
        assert!(distinct.len() > 40, "{} distinct of 50", distinct.len());
    }
}
