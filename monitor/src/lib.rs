//! # monitor: watch a knowmesh fleet through zenoh
//!
//! `knowmesh monitor` joins the mesh as a passive zenoh session (no
//! liveliness token, no queryable: nothing an agent would take for a peer),
//! fetches what the fleet knows at start, then follows presence, statuses and
//! observations. A pure state model ([`state::FleetState`], fed by
//! [`state::Input`]s, no zenoh in it) holds the fleet; three faces show it:
//! a terminal UI ([`tui`]), NDJSON on stdout ([`run`] with [`Face::Json`]) and
//! a web page with a live SVG map ([`web`]).
//!
//! Not for: speaking the protocol (that is the `mesh` crate, used here as
//! is), estimating travel times (the fleet's own estimators do that; the
//! monitor compares what was observed with the plain distance heuristic), or
//! controlling robots: the monitor only watches.
//!
//! ```no_run
//! # async fn demo() -> Result<(), monitor::MonitorError> {
//! let zenoh = mesh::ZenohArgs { no_multicast_scouting: true, ..Default::default() }.to_config().unwrap();
//! monitor::run(monitor::MonitorOptions {
//!     duration: Some(std::time::Duration::from_secs(5)),
//!     ..monitor::MonitorOptions::new(zenoh, monitor::Face::Json)
//! }).await
//! # }
//! ```

pub mod feed;
pub mod state;
pub mod tui;
pub mod web;

use std::io::{IsTerminal, Write};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use mesh::{Mesh, MeshError};
use ontology::Map;
use protocol::receive::Trust;
use serde::Serialize;
use thiserror::Error;
use tokio::sync::{mpsc, watch};

pub use state::{Change, FleetState, Input, Snapshot, Summary, Via};

/// How the monitor shows the fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Face {
    /// The terminal UI (needs a terminal).
    Tui,
    /// One JSON object per change on stdout, and a summary once a second.
    Json,
    /// A web page served on this address.
    Web(SocketAddr),
}

/// How to run the monitor.
pub struct MonitorOptions {
    pub zenoh: zenoh::Config,
    pub face: Face,
    /// Stop after this long (`None`: until quit or a signal).
    pub duration: Option<Duration>,
    /// The fleet's map; `None` takes it from the agents' statuses.
    pub map: Option<Arc<Map>>,
    /// Newest observations per edge asked for at start.
    pub fetch_limit: usize,
    /// Shown in the terminal title bar and the start event (e.g. the namespace).
    pub title: String,
    /// How observations' signatures are treated: a monitor joined to a
    /// secure fleet without its keys decodes signed observations and marks
    /// them unverified.
    pub trust: Trust,
}

impl MonitorOptions {
    /// Defaults: no deadline, map from statuses, 5 observations per edge at
    /// start, signatures decoded but not verified.
    pub fn new(zenoh: zenoh::Config, face: Face) -> MonitorOptions {
        MonitorOptions {
            zenoh,
            face,
            duration: None,
            map: None,
            fetch_limit: 5,
            title: "knowmesh".into(),
            trust: Trust::Unverified,
        }
    }
}

/// Why the monitor could not run.
#[derive(Debug, Error)]
pub enum MonitorError {
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("stdout is not a terminal: the terminal UI needs one; use --json for a stream of JSON lines or --web <addr> for a web page")]
    NotATerminal,
    #[error("cannot serve the web page on {addr}: {source}")]
    Web {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("terminal: {0}")]
    Terminal(std::io::Error),
}

/// Locks a mutex, ignoring poisoning (a panicked face must not take the others down).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

#[derive(Serialize)]
struct Line<'a, T: Serialize> {
    #[serde(flatten)]
    body: &'a T,
    /// Seconds since the monitor started.
    t: f64,
}

/// Writes NDJSON; remembers a closed stdout (e.g. `| head`) so the monitor stops.
struct JsonOut {
    out: std::io::Stdout,
    closed: bool,
}

impl JsonOut {
    fn line<T: Serialize>(&mut self, at_ms: u64, body: &T) {
        if self.closed {
            return;
        }
        let Ok(text) = serde_json::to_string(&Line {
            body,
            t: at_ms as f64 / 1000.0,
        }) else {
            return;
        };
        let mut lock = self.out.lock();
        if writeln!(lock, "{text}").and_then(|_| lock.flush()).is_err() {
            self.closed = true;
        }
    }
}

#[derive(Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
enum Meta<'a> {
    Start {
        title: &'a str,
        unix_ms: u64,
        zid: String,
        face: &'a str,
        /// `fleet-keys` (signatures verified), `unverified` or `plain`.
        trust: &'a str,
    },
    Exit {
        reason: &'a str,
    },
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// SIGINT and SIGTERM, registered once (a listener made after a signal would miss it).
struct Signals {
    int: Option<tokio::signal::unix::Signal>,
    term: Option<tokio::signal::unix::Signal>,
}

impl Signals {
    fn new() -> Signals {
        use tokio::signal::unix::{signal, SignalKind};
        Signals {
            int: signal(SignalKind::interrupt()).ok(),
            term: signal(SignalKind::terminate()).ok(),
        }
    }
    async fn recv(&mut self) -> &'static str {
        async fn one(s: &mut Option<tokio::signal::unix::Signal>) {
            match s {
                Some(s) => {
                    s.recv().await;
                }
                None => std::future::pending().await,
            }
        }
        tokio::select! {
            _ = one(&mut self.int) => "interrupted",
            _ = one(&mut self.term) => "terminated",
        }
    }
}

/// Runs the monitor until the duration ends, a signal (SIGINT, SIGTERM), or
/// a quit key in the terminal UI.
pub async fn run(opts: MonitorOptions) -> Result<(), MonitorError> {
    if opts.face == Face::Tui && !std::io::stdout().is_terminal() {
        return Err(MonitorError::NotATerminal);
    }
    let start = Instant::now();
    // Bind first: a bad address fails before joining the mesh.
    let listener = match opts.face {
        Face::Web(addr) => Some(
            web::bind(addr)
                .await
                .map_err(|source| MonitorError::Web { addr, source })?,
        ),
        _ => None,
    };
    let mut signals = Signals::new();
    let mesh = Mesh::open(opts.zenoh).await?;
    let (tx, mut rx) = mpsc::channel(feed::INPUT_CHANNEL);
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut json = (opts.face == Face::Json).then(|| JsonOut {
        out: std::io::stdout(),
        closed: false,
    });
    let face_name = match opts.face {
        Face::Tui => "tui",
        Face::Json => "json",
        Face::Web(_) => "web",
    };
    if let Some(j) = json.as_mut() {
        let zid = mesh.session().zid().to_string();
        j.line(
            0,
            &Meta::Start {
                title: &opts.title,
                unix_ms: unix_ms(),
                zid,
                face: face_name,
                trust: opts.trust.name(),
            },
        );
    }
    let map_known = opts.map.is_some();
    let shared = Arc::new(Mutex::new(FleetState::new(opts.map, opts.trust)));
    let feed = feed::start(&mesh, start, tx, opts.fetch_limit, map_known).await?;

    let mut face_task: Option<tokio::task::JoinHandle<Result<(), MonitorError>>> =
        match (opts.face, listener) {
            (Face::Web(_), Some((listener, local))) => {
                eprintln!("knowmesh monitor: serving http://{local}/ (Ctrl-C stops)");
                let (sh, stop) = (shared.clone(), stop_rx.clone());
                Some(tokio::spawn(async move {
                    web::serve(listener, sh, stop)
                        .await
                        .map_err(|source| MonitorError::Web {
                            addr: local,
                            source,
                        })
                }))
            }
            (Face::Tui, _) => {
                let (sh, stop, title) = (shared.clone(), stop_rx.clone(), opts.title.clone());
                Some(tokio::spawn(async move {
                    tui::run(sh, title, stop)
                        .await
                        .map_err(MonitorError::Terminal)
                }))
            }
            _ => None,
        };

    let deadline = opts
        .duration
        .map(|d| tokio::time::Instant::from_std(start + d));
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let ms = || start.elapsed().as_millis() as u64;
    let mut face_result = Ok(());
    let reason = loop {
        let input = tokio::select! {
            Some(stamped) = rx.recv() => Some(stamped),
            _ = tick.tick() => Some((ms(), Input::Tick)),
            _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => break "duration",
            why = signals.recv() => break why,
            r = async { match face_task.as_mut() { Some(h) => h.await, None => std::future::pending().await } } => {
                face_task = None;
                face_result = r.unwrap_or(Ok(()));
                break "quit";
            }
        };
        if let Some((at, input)) = input {
            let changes = lock(&shared).apply(at, input);
            if let Some(j) = json.as_mut() {
                for c in &changes {
                    j.line(at, c);
                }
                if j.closed {
                    break "stdout closed";
                }
            }
        }
    };
    let _ = stop_tx.send(true);
    if let Some(h) = face_task {
        if let Ok(Err(e)) = h.await {
            face_result = Err(e);
        }
    }
    if let Some(j) = json.as_mut() {
        let summary = Change::Summary(lock(&shared).summary().clone());
        j.line(ms(), &summary);
        j.line(ms(), &Meta::Exit { reason });
    }
    drop(feed);
    mesh.close(Duration::from_secs(2)).await;
    face_result
}
