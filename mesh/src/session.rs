//! The mesh over a zenoh session: publish, serve, fetch, presence, status.
//!
//! Everything here follows the zenoh 1.10 field notes: queries are served
//! from a channel in a spawned task and replied to with `.await`; fetches use
//! `QueryTarget::All`, no consolidation, a timeout and a large reply channel;
//! `close()` runs under a timeout.

use std::sync::Arc;
use std::time::Duration;

use protocol::params::{FetchParams, ParamError};
use protocol::status::AgentStatus;
use protocol::wire::PLAIN_ENCODING;
use protocol::{keys, RawSample, Replies, SampleView};
use thiserror::Error;
use zenoh::handlers::{FifoChannel, FifoChannelHandler, IntoHandler};
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{ConsolidationMode, Query, QueryTarget};
use zenoh::sample::{Locality, Sample, SampleFields, SampleKind};
use zenoh::Session;

/// How an observation's push meets a full queue: it waits (zenoh's `Block`,
/// on every hop, routers included) instead of being dropped. Pushes are
/// knowledge, small and few; under zenoh's default `Drop`, a large routed
/// fleet lost some at its routers, and none with `Block` (BENCHMARKS.md,
/// "Where routed fleets stop"). A queue blocked longer
/// than zenoh's `wait_before_close` closes its link, and the catch-up after
/// the re-join brings the rest. Statuses and catch-up traffic keep `Drop`.
pub const PUSH_CONGESTION: CongestionControl = CongestionControl::Block;

/// Capacity of the reply channel of a fetch (zenoh's default of 256 deadlocks
/// a session answering its own query with more replies).
pub const FETCH_CHANNEL: usize = 1 << 16;
/// Most replies [`Mesh::fetch_each`] hands over at once.
pub const FETCH_CHUNK: usize = 1024;
/// Capacity of the subscriber channel for `edge/**` pushes.
pub const PUSH_CHANNEL: usize = 1 << 14;
/// Queries waiting to be served.
pub const QUERY_CHANNEL: usize = 1024;

/// How a fetch's query and its replies travel (zenoh gives replies the
/// query's priority and congestion control).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FetchMode {
    /// Zenoh's default for queries: `Data` priority, and a full link queue
    /// blocks (for at most zenoh's `wait_before_close`) rather than drop:
    /// every reply arrives, or the fetch times out. For a user's question
    /// and a robot's fetch before it plans.
    #[default]
    Complete,
    /// Repair traffic, a catch-up after a join: below pushes in priority
    /// (`DataLow`), and dropped rather than blocking on a congested link.
    /// A fleet catching up after a join must neither delay fresh pushes nor
    /// stall a slow member until zenoh closes its link (which makes it
    /// re-join, and every agent catch up again). What a dropped reply held
    /// is asked for again by the next fetch (`have` ranges).
    Background,
}

/// A mesh operation that failed.
#[derive(Debug, Error)]
pub enum MeshError {
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
    #[error("zenoh {op} on {key}: {reason}")]
    Zenoh {
        op: &'static str,
        key: String,
        reason: String,
    },
}

fn zerr(op: &'static str, key: &str, e: impl std::fmt::Display) -> MeshError {
    MeshError::Zenoh {
        op,
        key: key.to_string(),
        reason: e.to_string(),
    }
}

/// A reply to a fetch, as zenoh delivered it (read in place through
/// [`SampleView`]).
#[derive(Debug)]
#[repr(transparent)]
pub struct Reply(pub Sample);

impl SampleView for Reply {
    fn key(&self) -> &str {
        self.0.key_expr().as_str()
    }
    fn payload(&self) -> std::borrow::Cow<'_, [u8]> {
        // Borrowed when the payload arrived in one piece, as small ones do.
        self.0.payload().to_bytes()
    }
}

/// A push received on `edge/**`, holding nothing of zenoh's receive buffers.
///
/// zenoh decodes a sample in place: its payload (and its encoding's schema)
/// are slices of the link's rx buffer (8 KiB, `LEAN_LINKS`), which lives as
/// long as the sample does, and while it is held the link allocates a fresh,
/// zeroed buffer for its next batch. A push travels alone in its batch, so
/// every push waiting on the subscriber's channel held 8 KiB; an agent that
/// fell behind for a moment kept its heap that much larger. A `Push` copies
/// the payload out in the subscriber's callback (46 bytes for an
/// observation) and lets the buffer go back to its link at once.
#[derive(Debug, Clone)]
pub struct Push {
    key: KeyExpr<'static>,
    payload: Vec<u8>,
    timestamp: Option<zenoh::time::Timestamp>,
}

impl Push {
    /// The key the push was published on.
    pub fn key_expr(&self) -> &KeyExpr<'static> {
        &self.key
    }

    /// The payload, as sent.
    pub fn payload(&self) -> &[u8] {
        &self.payload
    }

    /// When its publisher put it (its session's HLC), if stamped.
    pub fn timestamp(&self) -> Option<&zenoh::time::Timestamp> {
        self.timestamp.as_ref()
    }
}

impl From<Sample> for Push {
    fn from(sample: Sample) -> Self {
        let SampleFields {
            key_expr,
            payload,
            timestamp,
            ..
        } = sample.into();
        Push {
            key: key_expr,
            payload: payload.to_bytes().into_owned(),
            timestamp,
        }
    }
}

impl SampleView for Push {
    fn key(&self) -> &str {
        self.key.as_str()
    }
    fn payload(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.payload)
    }
}

/// What a fetch brought back.
#[derive(Debug, Default)]
pub struct FetchReply {
    /// Every `Ok` reply, unvalidated.
    pub samples: Vec<RawSample>,
    /// Error replies (a peer refused our parameters), as text.
    pub errors: Vec<String>,
}

/// A change of presence seen on `agent/*` liveliness.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Presence {
    Joined(String),
    Left(String),
}

/// Declared publishers, one per edge key this session has published on:
/// a declared publisher keeps its route, a bare `put` resolves it each time.
/// `by_slot` is the same publishers by the caller's edge index (see
/// [`Mesh::publish_on`]): one vector slot read instead of a key built and hashed.
type Publishers = Arc<std::sync::Mutex<PublisherCache>>;

#[derive(Default)]
struct PublisherCache {
    by_key: std::collections::HashMap<String, Arc<zenoh::pubsub::Publisher<'static>>>,
    by_slot: Vec<Option<Arc<zenoh::pubsub::Publisher<'static>>>>,
    /// `status/<id>`'s, declared at the first status.
    status: Option<Arc<zenoh::pubsub::Publisher<'static>>>,
}

/// Most edge publishers a session keeps declared (a map has a few hundred edges).
const MAX_PUBLISHERS: usize = 4096;

/// zenoh-link-tcp's SO_LINGER, fixed when zenoh compiles (`.cargo/config.toml`).
pub const TCP_LINGER_TIMEOUT: Option<&str> = option_env!("TCP_LINGER_TIMEOUT");

/// Why this build may stall on lost links, if it may: zenoh's default 10 s
/// SO_LINGER blocks a runtime thread in close(2) whenever a link to an
/// unreachable peer closes.
pub fn linger_warning() -> Option<String> {
    match TCP_LINGER_TIMEOUT {
        Some("0") => None,
        other => Some(format!(
            "this binary was built with TCP_LINGER_TIMEOUT={}: closing a link to an \
             unreachable peer can stall zenoh for that many seconds; build from the \
             knowmesh workspace (its .cargo/config.toml sets 0), not with `cargo install`",
            other.unwrap_or("10 (zenoh's default)")
        )),
    }
}

/// Most edge keys [`Mesh::declare_edge_keys`] declares (one resource each).
pub const MAX_DECLARED_KEYS: usize = 4096;

/// A zenoh session speaking the knowmesh protocol.
#[derive(Clone)]
pub struct Mesh {
    session: Session,
    publishers: Publishers,
    /// Declared edge keys: each stays declared while its handle is held.
    declared: Arc<std::sync::Mutex<std::collections::HashMap<String, KeyExpr<'static>>>>,
}

impl Mesh {
    /// Opens a zenoh session with this config (see [`crate::ZenohArgs`]).
    pub async fn open(config: zenoh::Config) -> Result<Mesh, MeshError> {
        if let Some(warning) = linger_warning() {
            tracing::warn!("{warning}");
        }
        let session = zenoh::open(config)
            .await
            .map_err(|e| MeshError::Open(e.to_string()))?;
        Ok(Mesh {
            session,
            publishers: Publishers::default(),
            declared: Arc::default(),
        })
    }

    /// The underlying zenoh session.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Publishes `payload`, an observation as `protocol` encoded it, on its
    /// edge `key` with its wire `encoding` (plain or signed), through that
    /// key's declared publisher, found by `slot`: a small number the caller
    /// gives each edge (its map edge index), so that the hot path of an
    /// agent's own observations looks nothing up by name. A slot that held
    /// another key's publisher is simply re-filled. The one way an agent
    /// publishes what it learned.
    pub async fn publish_edge(
        &self,
        slot: usize,
        key: &str,
        payload: Vec<u8>,
        encoding: &'static str,
    ) -> Result<(), MeshError> {
        let cached = self
            .publishers
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .by_slot
            .get(slot)
            .cloned()
            .flatten();
        let publisher = match cached {
            Some(p) if p.key_expr().as_str() == key => p,
            _ => {
                let p = self.publisher(key).await?;
                if slot < MAX_PUBLISHERS {
                    let mut cache = self.publishers.lock().unwrap_or_else(|p| p.into_inner());
                    if cache.by_slot.len() <= slot {
                        cache.by_slot.resize(slot + 1, None);
                    }
                    cache.by_slot[slot] = Some(p.clone());
                }
                p
            }
        };
        let put = publisher.put(payload);
        // The publisher was declared with the plain encoding.
        let put = if encoding == PLAIN_ENCODING {
            put
        } else {
            put.encoding(encoding)
        };
        put.await
            .map_err(|e| zerr("put", publisher.key_expr().as_str(), e))
    }

    /// The declared publisher of an edge key (declared on first use).
    async fn publisher(
        &self,
        key: &str,
    ) -> Result<Arc<zenoh::pubsub::Publisher<'static>>, MeshError> {
        if let Some(p) = self
            .publishers
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .by_key
            .get(key)
        {
            return Ok(p.clone());
        }
        let p = Arc::new(
            self.session
                .declare_publisher(key.to_string())
                .encoding(PLAIN_ENCODING)
                .congestion_control(PUSH_CONGESTION)
                .await
                .map_err(|e| zerr("declare publisher", key, e))?,
        );
        let mut cache = self.publishers.lock().unwrap_or_else(|p| p.into_inner());
        if cache.by_key.len() >= MAX_PUBLISHERS {
            cache.by_key.clear();
            cache.by_slot.clear();
        }
        cache.by_key.insert(key.to_string(), p.clone());
        Ok(p)
    }

    /// Declares the edge keys of a map in this session's routing tables, so
    /// that zenoh keeps a route for each. A push on a key zenoh has no
    /// resource for is matched against every subscription (`edge/**` is a
    /// wildcard) on each sample, here and in the sending peer; a declared key
    /// is matched once (`knowmesh bench --only propagation` shows the
    /// difference). Returns how many keys are declared in all (at most
    /// [`MAX_DECLARED_KEYS`]; the rest are routed as before).
    pub async fn declare_edge_keys<'a, I>(&self, edges: I) -> Result<usize, MeshError>
    where
        I: IntoIterator<Item = (&'a str, &'a str)>,
    {
        let mut fresh = Vec::new();
        {
            let declared = self.declared.lock().unwrap_or_else(|p| p.into_inner());
            for (o, d) in edges {
                if declared.len() + fresh.len() >= MAX_DECLARED_KEYS {
                    break;
                }
                let key = keys::edge_key(o, d);
                if !declared.contains_key(&key) {
                    fresh.push(key);
                }
            }
        }
        for key in fresh {
            // Dropping the handle would undeclare it: the mesh keeps it.
            let declared = self
                .session
                .declare_keyexpr(key.clone())
                .await
                .map_err(|e| zerr("declare key expression", &key, e))?;
            self.declared
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert(key, declared);
        }
        Ok(self
            .declared
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .len())
    }

    /// Publishes raw bytes on a key (tools and tests that speak for themselves).
    pub async fn put_raw(&self, key: &str, payload: Vec<u8>) -> Result<(), MeshError> {
        self.session
            .put(key, payload)
            .await
            .map_err(|e| zerr("put", key, e))
    }

    /// Publishes an agent's status on `agent/<id>/status`.
    ///
    /// Through a declared publisher, kept: an agent reports every second
    /// for as long as it runs, and a put on an undeclared key matches the
    /// key against every subscription each time (a fifth of an idle
    /// agent's CPU in a routed fleet of 64, BENCHMARKS.md).
    pub async fn publish_status(&self, status: &AgentStatus) -> Result<(), MeshError> {
        let key = keys::status_key(&status.id);
        let cached = self
            .publishers
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .status
            .clone();
        let publisher = match cached {
            Some(p) if p.key_expr().as_str() == key => p,
            _ => {
                let p = Arc::new(
                    self.session
                        .declare_publisher(key.clone())
                        .encoding("application/json")
                        .await
                        .map_err(|e| zerr("declare publisher", &key, e))?,
                );
                self.publishers
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .status = Some(p.clone());
                p
            }
        };
        publisher
            .put(status.to_json())
            .await
            .map_err(|e| zerr("put", &key, e))
    }

    /// Declares the liveliness token `agent/<id>`: alive while it is held.
    pub async fn declare_presence(&self, id: &str) -> Result<LivelinessToken, MeshError> {
        let key = keys::agent_token(id);
        self.session
            .liveliness()
            .declare_token(&key)
            .await
            .map_err(|e| zerr("liveliness token", &key, e))
    }

    /// Agents alive now, by liveliness query.
    pub async fn alive_agents(&self, timeout: Duration) -> Result<Vec<String>, MeshError> {
        let replies = self
            .session
            .liveliness()
            .get(keys::AGENT_ALL)
            .timeout(timeout)
            .await
            .map_err(|e| zerr("liveliness get", keys::AGENT_ALL, e))?;
        let mut ids = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(s) = reply.result() {
                if let Some(id) = keys::parse_agent_key(s.key_expr().as_str()) {
                    ids.push(id.to_string());
                }
            }
        }
        ids.sort();
        ids.dedup();
        Ok(ids)
    }

    /// Watches presence: calls `on_change` for every agent that joins (including
    /// those already alive) or leaves, until the returned subscriber is dropped.
    pub async fn watch_presence(
        &self,
        on_change: impl Fn(Presence) + Send + Sync + 'static,
    ) -> Result<zenoh::pubsub::Subscriber<()>, MeshError> {
        self.session
            .liveliness()
            .declare_subscriber(keys::AGENT_ALL)
            .history(true)
            .callback(move |s| {
                if let Some(id) = keys::parse_agent_key(s.key_expr().as_str()) {
                    on_change(match s.kind() {
                        SampleKind::Put => Presence::Joined(id.to_string()),
                        SampleKind::Delete => Presence::Left(id.to_string()),
                    })
                }
            })
            .await
            .map_err(|e| zerr("liveliness subscriber", keys::AGENT_ALL, e))
    }

    /// Subscribes to a key expression (remote publications only); samples
    /// arrive on the returned channel.
    /// The subscriber lives as long as the returned handle.
    pub async fn subscribe(
        &self,
        key_expr: &str,
    ) -> Result<
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
        MeshError,
    > {
        self.session
            .declare_subscriber(key_expr.to_string())
            // Our own puts are already in our store.
            .allowed_origin(Locality::Remote)
            .with(FifoChannel::new(PUSH_CHANNEL))
            .await
            .map_err(|e| zerr("subscriber", key_expr, e))
    }

    /// Subscribes to peers' pushes on `edge/**` (remote publications only),
    /// each copied out of zenoh's receive buffer as it arrives ([`Push`]).
    /// A delete arrives with an empty payload, which the receiver refuses.
    pub async fn subscribe_pushes(
        &self,
    ) -> Result<zenoh::pubsub::Subscriber<FifoChannelHandler<Push>>, MeshError> {
        let (callback, receiver) =
            IntoHandler::<Push>::into_handler(FifoChannel::new(PUSH_CHANNEL));
        self.session
            .declare_subscriber(keys::EDGE_ALL)
            .allowed_origin(Locality::Remote)
            .with((
                move |sample: Sample| callback.call(Push::from(sample)),
                receiver,
            ))
            .await
            .map_err(|e| zerr("subscriber", keys::EDGE_ALL, e))
    }

    /// Subscribes to peers' pushes on `edge/**` (remote publications only),
    /// handing each, copied out of zenoh's receive buffer ([`Push`]), to `f`
    /// in zenoh's receive callback: `f` must be quick and must not await.
    /// The subscription lasts as long as the returned subscriber.
    pub async fn subscribe_pushes_with(
        &self,
        f: impl Fn(Push) + Send + Sync + 'static,
    ) -> Result<zenoh::pubsub::Subscriber<()>, MeshError> {
        self.session
            .declare_subscriber(keys::EDGE_ALL)
            .allowed_origin(Locality::Remote)
            .callback(move |sample: Sample| f(Push::from(sample)))
            .await
            .map_err(|e| zerr("subscriber", keys::EDGE_ALL, e))
    }

    /// Serves `edge/**` from `answer`, which returns the encoded replies
    /// (plain or signed) matching an edge filter and parameters. Queries are
    /// taken from a channel by a spawned task and replied to with `.await`
    /// (never inside a callback). Returns the task; it ends when the session
    /// closes.
    pub async fn serve_edges<F>(&self, answer: F) -> Result<tokio::task::JoinHandle<()>, MeshError>
    where
        F: Fn(&dyn Fn(&str, &str) -> bool, &FetchParams) -> Replies + Send + Sync + 'static,
    {
        let queryable = self
            .session
            .declare_queryable(keys::EDGE_ALL)
            .with(FifoChannel::new(QUERY_CHANNEL))
            .await
            .map_err(|e| zerr("queryable", keys::EDGE_ALL, e))?;
        let answer = Arc::new(answer);
        Ok(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                serve_one(&query, answer.as_ref()).await;
            }
        }))
    }

    /// Publishes a closure or an opening of an edge (`protocol::closure`, as
    /// encoded) on its `closure/<o>/<d>` key, waiting on a full queue as
    /// pushes do: an operator's closure is knowledge too.
    pub async fn publish_closure(
        &self,
        key: &str,
        payload: Vec<u8>,
        encoding: &'static str,
    ) -> Result<(), MeshError> {
        self.session
            .put(key, payload)
            .encoding(encoding)
            .congestion_control(PUSH_CONGESTION)
            .await
            .map_err(|e| zerr("put", key, e))
    }

    /// Serves `closure/**` from `answer`, which returns every closure held
    /// as `(key, payload, encoding)`; each reply whose key the query asks
    /// for is sent. Returns the task; it ends when the session closes.
    pub async fn serve_closures<F>(
        &self,
        answer: F,
    ) -> Result<tokio::task::JoinHandle<()>, MeshError>
    where
        F: Fn() -> Vec<(String, Vec<u8>, &'static str)> + Send + Sync + 'static,
    {
        let queryable = self
            .session
            .declare_queryable(keys::CLOSURE_ALL)
            .with(FifoChannel::new(64))
            .await
            .map_err(|e| zerr("queryable", keys::CLOSURE_ALL, e))?;
        Ok(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let asked: KeyExpr<'static> = query.key_expr().clone();
                for (key, payload, encoding) in answer() {
                    let Ok(k) = KeyExpr::try_from(key) else {
                        continue;
                    };
                    if !asked.intersects(&k) {
                        continue;
                    }
                    if let Err(e) = query.reply(k, payload).encoding(encoding).await {
                        tracing::debug!("closure reply failed: {e}");
                    }
                }
            }
        }))
    }

    /// Asks every peer for the closures it holds (`closure/**`), waiting
    /// at most `timeout`: `(key, payload)` of every reply.
    pub async fn fetch_closures(
        &self,
        timeout: Duration,
    ) -> Result<Vec<(String, Vec<u8>)>, MeshError> {
        let replies = self
            .session
            .get(keys::CLOSURE_ALL)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
            .with(FifoChannel::new(FETCH_CHANNEL))
            .await
            .map_err(|e| zerr("get", keys::CLOSURE_ALL, e))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(s) = reply.result() {
                out.push((
                    s.key_expr().as_str().to_string(),
                    s.payload().to_bytes().into_owned(),
                ));
            }
        }
        Ok(out)
    }

    /// Serves a text queryable (e.g. `agent/<id>/onto`): `answer` gets the
    /// query payload as text (empty when none) and returns the reply body and
    /// its encoding, or an error message.
    pub async fn serve_text<F>(
        &self,
        key: &str,
        answer: F,
    ) -> Result<tokio::task::JoinHandle<()>, MeshError>
    where
        F: Fn(&str) -> Result<(String, &'static str), String> + Send + Sync + 'static,
    {
        let queryable = self
            .session
            .declare_queryable(key.to_string())
            .with(FifoChannel::new(64))
            .await
            .map_err(|e| zerr("queryable", key, e))?;
        let key = key.to_string();
        Ok(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let text = query
                    .payload()
                    .map(|p| String::from_utf8_lossy(&p.to_bytes()).into_owned())
                    .unwrap_or_default();
                let result = match answer(&text) {
                    Ok((body, encoding)) => query.reply(&key, body).encoding(encoding).await,
                    Err(msg) => query.reply_err(msg).await,
                };
                if let Err(e) = result {
                    tracing::debug!("reply on {key} failed: {e}");
                }
            }
        }))
    }

    /// One fetch: `get` on `key_expr?params`, every target, no consolidation,
    /// bounded by `timeout`; returns every reply. Retries once, shortly, when
    /// nothing at all answered and peers are expected (routing tables of a
    /// fresh session may not know them yet).
    pub async fn fetch(
        &self,
        key_expr: &str,
        params: &FetchParams,
        timeout: Duration,
    ) -> Result<FetchReply, MeshError> {
        let mut samples = Vec::new();
        let errors = self
            .fetch_each(key_expr, params, timeout, FetchMode::Complete, |chunk| {
                samples.extend(chunk.iter().map(|r| RawSample {
                    key: r.key().to_string(),
                    payload: r.payload().into_owned(),
                }))
            })
            .await?;
        Ok(FetchReply { samples, errors })
    }

    /// [`Self::fetch`], handing the `Ok` replies to `each` in chunks as they
    /// arrive (whatever has queued up, at most [`FETCH_CHUNK`]), so that
    /// validating and storing them overlaps with peers still answering.
    /// Returns the error replies (a peer refused our parameters), as text.
    pub async fn fetch_each(
        &self,
        key_expr: &str,
        params: &FetchParams,
        timeout: Duration,
        mode: FetchMode,
        mut each: impl FnMut(&[Reply]),
    ) -> Result<Vec<String>, MeshError> {
        let p = params.to_selector_params();
        let selector = if p.is_empty() {
            key_expr.to_string()
        } else {
            format!("{key_expr}?{p}")
        };
        let get = self
            .session
            .get(&selector)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            // Our own store needs no asking (and answering ourselves inside
            // `get` is how sessions deadlock).
            .allowed_destination(Locality::Remote)
            .timeout(timeout);
        let get = match mode {
            FetchMode::Complete => get,
            FetchMode::Background => get
                .priority(Priority::DataLow)
                .congestion_control(CongestionControl::Drop),
        };
        let replies = get
            .with(FifoChannel::new(FETCH_CHANNEL))
            .await
            .map_err(|e| zerr("get", &selector, e))?;
        let mut errors = Vec::new();
        let mut chunk = Vec::with_capacity(FETCH_CHUNK);
        let mut take = |reply: zenoh::query::Reply, chunk: &mut Vec<Reply>| match reply
            .into_result()
        {
            Ok(s) => chunk.push(Reply(s)),
            Err(e) => errors.push(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
        };
        while let Ok(first) = replies.recv_async().await {
            take(first, &mut chunk);
            while chunk.len() < FETCH_CHUNK {
                match replies.try_recv() {
                    Ok(Some(r)) => take(r, &mut chunk),
                    _ => break,
                }
            }
            if !chunk.is_empty() {
                each(&chunk);
                chunk.clear();
            }
        }
        Ok(errors)
    }

    /// A text query (e.g. SPARQL on `agent/<id>/onto`); returns the first reply.
    pub async fn ask_text(
        &self,
        key: &str,
        body: Option<String>,
        timeout: Duration,
    ) -> Result<Result<String, String>, MeshError> {
        let mut get = self.session.get(key).timeout(timeout);
        if let Some(b) = body {
            get = get.payload(b);
        }
        let replies = get.await.map_err(|e| zerr("get", key, e))?;
        match replies.recv_async().await {
            Ok(reply) => Ok(match reply.result() {
                Ok(s) => Ok(String::from_utf8_lossy(&s.payload().to_bytes()).into_owned()),
                Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
            }),
            Err(_) => Ok(Err(format!(
                "no agent answered on {key} within {timeout:?}"
            ))),
        }
    }

    /// Number of zenoh peers this session is connected to.
    pub async fn peer_count(&self) -> usize {
        self.session.info().peers_zid().await.count()
    }

    /// Closes the session, waiting at most `timeout` (a bad link can make
    /// `close()` take 10 s).
    pub async fn close(self, timeout: Duration) {
        match tokio::time::timeout(timeout, self.session.close()).await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => tracing::warn!("closing the zenoh session: {e}"),
            Err(_) => tracing::warn!("closing the zenoh session timed out after {timeout:?}"),
        }
    }
}

async fn serve_one<F>(query: &Query, answer: &F)
where
    F: Fn(&dyn Fn(&str, &str) -> bool, &FetchParams) -> Replies,
{
    let params = match FetchParams::parse(query.parameters().as_str()) {
        Ok(p) => p,
        Err(e) => {
            reply_err(query, &e).await;
            return;
        }
    };
    let asked: KeyExpr<'static> = query.key_expr().clone();
    let matches = |o: &str, d: &str| -> bool {
        match KeyExpr::try_from(keys::edge_key(o, d)) {
            Ok(k) => asked.intersects(&k),
            Err(_) => false,
        }
    };
    let replies = answer(&matches, &params);
    // Built once per query, and once per edge: replies come grouped by edge.
    let encoding = zenoh::bytes::Encoding::from(replies.encoding());
    for (key, payloads) in replies.into_groups() {
        let Ok(k) = KeyExpr::try_from(key) else {
            continue;
        };
        for payload in payloads {
            if let Err(e) = query
                .reply(k.clone(), payload)
                .encoding(encoding.clone())
                .await
            {
                tracing::debug!("reply to {} failed: {e}", query.selector());
                return;
            }
        }
    }
}

async fn reply_err(query: &Query, e: &ParamError) {
    if let Err(err) = query.reply_err(e.to_string()).await {
        tracing::debug!("error reply failed: {err}");
    }
}

#[cfg(test)]
mod linger_tests {
    use super::*;

    #[test]
    fn the_workspace_builds_zenoh_without_tcp_linger() {
        // .cargo/config.toml sets it for every crate of the build, zenoh-link-tcp included.
        assert_eq!(TCP_LINGER_TIMEOUT, Some("0"));
        assert!(linger_warning().is_none());
    }
}

#[cfg(test)]
mod push_tests {
    use super::*;
    use zenoh::sample::SampleBuilder;

    fn key() -> KeyExpr<'static> {
        KeyExpr::try_from("edge/n1/n2".to_string()).unwrap()
    }

    #[test]
    fn a_push_keeps_the_key_and_a_copy_of_the_payload() {
        let payload = vec![1u8, 2, 3, 46];
        let sample: Sample = SampleBuilder::put(key(), payload.clone()).into();
        let push = Push::from(sample);
        assert_eq!(push.key_expr().as_str(), "edge/n1/n2");
        assert_eq!(SampleView::key(&push), "edge/n1/n2");
        assert_eq!(push.payload(), &payload[..]);
        assert_eq!(&*SampleView::payload(&push), &payload[..]);
    }

    #[test]
    fn a_delete_becomes_an_empty_push_for_the_receiver_to_refuse() {
        let sample: Sample = SampleBuilder::delete(key()).into();
        let push = Push::from(sample);
        assert_eq!(push.key_expr().as_str(), "edge/n1/n2");
        assert!(push.payload().is_empty());
    }
}
