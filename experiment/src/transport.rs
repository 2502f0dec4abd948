//! How a fetch reaches the peers: in process, or over zenoh on loopback.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use mesh::{Mesh, ZenohArgs};
use ontology::MissionTime;
use protocol::keys;
use protocol::params::FetchParams;
use tokio::runtime::Runtime;

use crate::ExperimentError;
use knowmesh_agent::brain::{Brain, Source};

/// A fetch a sharing robot makes before each plan.
pub(crate) trait Fetcher {
    /// Robot `me` asks every peer with `params` and accepts the replies.
    fn fetch(
        &mut self,
        me: usize,
        brains: &[Arc<Mutex<Brain>>],
        params: &FetchParams,
        now: MissionTime,
    ) -> Result<usize, ExperimentError>;
    /// Ends the transport (closes sessions).
    fn close(&mut self) {}
}

fn lock(m: &Mutex<Brain>) -> MutexGuard<'_, Brain> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn brain_err(source: knowmesh_agent::brain::BrainError) -> ExperimentError {
    ExperimentError::Brain {
        arm: "fetch".into(),
        source,
    }
}

/// The in-process mesh: each peer brain answers from its store.
pub(crate) struct LocalMesh;

impl Fetcher for LocalMesh {
    fn fetch(
        &mut self,
        me: usize,
        brains: &[Arc<Mutex<Brain>>],
        params: &FetchParams,
        _now: MissionTime,
    ) -> Result<usize, ExperimentError> {
        let all = |_: &str, _: &str| true;
        let mut replies = Vec::new();
        for (j, peer) in brains.iter().enumerate() {
            if j != me {
                replies.extend(lock(peer).answer(&all, params));
            }
        }
        lock(&brains[me])
            .accept_observations(replies)
            .map_err(brain_err)
    }
}

/// Every robot a zenoh peer on its own loopback port, connected to robot 0.
pub(crate) struct ZenohMesh<'rt> {
    rt: &'rt Runtime,
    meshes: Vec<Mesh>,
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

const FETCH_TIMEOUT: Duration = Duration::from_secs(10);
const READY_TIMEOUT: Duration = Duration::from_secs(20);

fn zerr(e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Zenoh(e.to_string())
}

/// A namespace no other run (of this or another process) uses.
fn unique_namespace() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static RUN: AtomicU64 = AtomicU64::new(0);
    let n = RUN.fetch_add(1, Ordering::Relaxed);
    format!(
        "knowmesh/experiment/p{}/n{}/t{}",
        std::process::id(),
        n,
        knowmesh_agent::clock::unix_now_ns()
    )
}

impl<'rt> ZenohMesh<'rt> {
    /// Opens one session per robot, serves `edge/**` from its brain, and
    /// waits until every session sees every robot's presence token.
    pub(crate) fn open(
        rt: &'rt Runtime,
        ids: &[String],
        brains: &[Arc<Mutex<Brain>>],
    ) -> Result<ZenohMesh<'rt>, ExperimentError> {
        let ns = unique_namespace();
        let ports = mesh::ports::listen_ports(ids.len()).map_err(zerr)?;
        let hub = format!("tcp/127.0.0.1:{}", ports[0]);
        let mut out = ZenohMesh {
            rt,
            meshes: Vec::new(),
            tokens: Vec::new(),
            tasks: Vec::new(),
        };
        rt.block_on(async {
            for (i, id) in ids.iter().enumerate() {
                let args = ZenohArgs {
                    listen: vec![format!("tcp/127.0.0.1:{}", ports[i])],
                    connect: if i == 0 { Vec::new() } else { vec![hub.clone()] },
                    no_multicast_scouting: true,
                    mode: Some("peer".into()),
                    cfg: vec!["scouting/gossip/enabled:true".into()],
                    namespace: Some(ns.clone()),
                    ..ZenohArgs::default()
                };
                let config = args.to_config().map_err(zerr)?;
                let mesh = Mesh::open(config).await.map_err(zerr)?;
                let b = brains[i].clone();
                // The queryable is declared before the presence token, so a
                // peer that sees the token also knows the queryable.
                let task = mesh.serve_edges(move |matches, params| lock(&b).answer_replies(matches, params)).await.map_err(zerr)?;
                out.tasks.push(task);
                out.tokens.push(mesh.declare_presence(id).await.map_err(zerr)?);
                out.meshes.push(mesh);
            }
            let deadline = Instant::now() + READY_TIMEOUT;
            for (i, mesh) in out.meshes.iter().enumerate() {
                // Whether a session lists its own token does not matter.
                let want: Vec<&String> = ids.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, id)| id).collect();
                loop {
                    let seen = mesh.alive_agents(Duration::from_millis(300)).await.map_err(zerr)?;
                    if want.iter().all(|id| seen.contains(id)) {
                        break;
                    }
                    if Instant::now() > deadline {
                        return Err(ExperimentError::Zenoh(format!(
                            "peers did not all see each other within {READY_TIMEOUT:?} (saw {seen:?}, want {want:?})"
                        )));
                    }
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
            Ok(())
        })?;
        Ok(out)
    }
}

impl Fetcher for ZenohMesh<'_> {
    fn fetch(
        &mut self,
        me: usize,
        brains: &[Arc<Mutex<Brain>>],
        params: &FetchParams,
        now: MissionTime,
    ) -> Result<usize, ExperimentError> {
        let reply = self
            .rt
            .block_on(self.meshes[me].fetch(keys::EDGE_ALL, params, FETCH_TIMEOUT))
            .map_err(zerr)?;
        if let Some(e) = reply.errors.first() {
            return Err(ExperimentError::Zenoh(format!(
                "a peer refused the fetch: {e}"
            )));
        }
        lock(&brains[me])
            .accept_raw_batch(&reply.samples, now, Source::Fetch)
            .map_err(brain_err)
    }

    fn close(&mut self) {
        self.tokens.clear();
        for t in self.tasks.drain(..) {
            t.abort();
        }
        let meshes = std::mem::take(&mut self.meshes);
        self.rt.block_on(async {
            for m in meshes {
                m.close(Duration::from_secs(2)).await;
            }
        });
    }
}

impl Drop for ZenohMesh<'_> {
    fn drop(&mut self) {
        if !self.meshes.is_empty() {
            self.close();
        }
    }
}
