//! The zenoh side: turns the mesh into [`Input`]s for the state model.
//!
//! The monitor is a passive session: it subscribes (`agent/*/status`,
//! `edge/**`), watches liveliness (`agent/*`) and sends `edge/**` queries,
//! but declares no liveliness token and no queryable, so no agent mistakes
//! it for a peer agent. At start it asks (alive agents, newest observations
//! per edge) instead of only listening, so that it shows the fleet at once.

use std::time::{Duration, Instant};

use mesh::{Mesh, MeshError, Presence};
use protocol::keys;
use protocol::params::FetchParams;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use protocol::status::AgentStatus;

use crate::state::{Input, Via};

/// An input stamped with the monitor time it arrived (ms since start).
pub type Stamped = (u64, Input);

/// How long the initial fetch waits for replies.
pub const FETCH_TIMEOUT: Duration = Duration::from_secs(2);
/// Capacity of the input channel; presence callbacks drop (and count) beyond it.
pub const INPUT_CHANNEL: usize = 1 << 14;

/// The running feed: dropping it stops the subscriptions.
pub struct Feed {
    _presence: zenoh::pubsub::Subscriber<()>,
    tasks: Vec<JoinHandle<()>>,
}

impl Drop for Feed {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

fn ms_since(start: Instant) -> u64 {
    start.elapsed().as_millis() as u64
}

/// How long the initial fetch waits for a first status when the map is not
/// known yet (statuses name the map, and with it the heuristic that every
/// observation printed is compared with); agents report once a second.
pub const FIRST_STATUS_WAIT: Duration = Duration::from_millis(1200);

/// Starts feeding `tx`: subscriptions first (nothing published meanwhile is
/// missed), then the initial liveliness query and fetch of `edge/**` with
/// `limit` per edge, in the background. Unless `map_known`, the fetch waits
/// (at most [`FIRST_STATUS_WAIT`]) for a first status, which names the map.
pub async fn start(
    mesh: &Mesh,
    start: Instant,
    tx: mpsc::Sender<Stamped>,
    limit: usize,
    map_known: bool,
) -> Result<Feed, MeshError> {
    let mut tasks = Vec::new();
    let (first_status, mut first_status_rx) = tokio::sync::watch::channel(map_known);

    let statuses = mesh.subscribe(keys::STATUS_ALL).await?;
    let t = tx.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(s) = statuses.recv_async().await {
            let key = s.key_expr().as_str().to_string();
            let input = match AgentStatus::decode(&key, &s.payload().to_bytes()) {
                Ok(st) => Input::Status(Box::new(st)),
                Err(reason) => Input::Rejected {
                    source: "status".into(),
                    reason: reason.to_string(),
                },
            };
            let is_status = matches!(input, Input::Status(_));
            if t.send((ms_since(start), input)).await.is_err() {
                break;
            }
            // After the send: the status (and its map) is ahead of the fetch's replies.
            if is_status {
                first_status.send_replace(true);
            }
        }
    }));

    let edges = mesh.subscribe_pushes().await?;
    let t = tx.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(s) = edges.recv_async().await {
            let input = Input::Sample {
                key: s.key_expr().as_str().to_string(),
                payload: s.payload().to_vec(),
                via: Via::Push,
            };
            if t.send((ms_since(start), input)).await.is_err() {
                break;
            }
        }
    }));

    let t = tx.clone();
    let presence = mesh
        .watch_presence(move |p| {
            // A zenoh callback must not block: a full channel drops the
            // change (the next liveliness query or status repairs it).
            if t.try_send((ms_since(start), Input::Presence(p))).is_err() {
                tracing::warn!("monitor input channel full: a presence change was dropped");
            }
        })
        .await?;

    let m = mesh.clone();
    tasks.push(tokio::spawn(async move {
        let _ =
            tokio::time::timeout(FIRST_STATUS_WAIT, first_status_rx.wait_for(|seen| *seen)).await;
        initial_fetch(&m, start, &tx, limit).await
    }));
    Ok(Feed {
        _presence: presence,
        tasks,
    })
}

/// Who is alive, then the newest observations of every edge. Right after
/// the session opens the routing tables may not know the peers: wait for
/// an agent to be seen, and retry an empty answer a few times.
async fn initial_fetch(mesh: &Mesh, start: Instant, tx: &mpsc::Sender<Stamped>, limit: usize) {
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut alive = Vec::new();
    while Instant::now() < deadline {
        alive = mesh
            .alive_agents(Duration::from_millis(300))
            .await
            .unwrap_or_default();
        if !alive.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    for id in &alive {
        if tx
            .send((
                ms_since(start),
                Input::Presence(Presence::Joined(id.clone())),
            ))
            .await
            .is_err()
        {
            return;
        }
    }
    let params = FetchParams {
        limit: Some(limit),
        ..Default::default()
    };
    for attempt in 0..4 {
        match mesh.fetch(keys::EDGE_ALL, &params, FETCH_TIMEOUT).await {
            Ok(reply) => {
                for e in reply.errors {
                    tracing::warn!("an agent refused the monitor's fetch: {e}");
                }
                let n = reply.samples.len();
                for s in reply.samples {
                    let input = Input::Sample {
                        key: s.key,
                        payload: s.payload,
                        via: Via::Fetch,
                    };
                    if tx.send((ms_since(start), input)).await.is_err() {
                        return;
                    }
                }
                tracing::info!(
                    "initial fetch: {n} observations from {} agents",
                    alive.len()
                );
                if n > 0 || alive.is_empty() {
                    return;
                }
            }
            Err(e) => tracing::warn!("initial fetch (attempt {}): {e}", attempt + 1),
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
}
