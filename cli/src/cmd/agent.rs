//! `knowmesh agent`: one agent process.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Args;
use estimator::{EstimatorConfig, EstimatorKind};
use mesh::ZenohArgs;
use store::Retention;
use tokio::sync::watch;

use knowmesh_agent::brain::BrainConfig;
use knowmesh_agent::clock::{unix_now_ns, FleetClock};
use knowmesh_agent::node::{AgentNode, NodeExtras, NodeOptions};
use knowmesh_agent::sim::{self, SimOptions};

/// Run one agent.
///
/// The agent joins the mesh as a zenoh peer, declares `agent/<id>`, serves
/// its observations on `edge/**` and its ontology on `agent/<id>/onto`, and
/// drives a simulated robot through --tasks tasks on a simulated clock
/// (--speedup, 60 by default; 1 is real time, UNIX time). It prints
/// one JSON line on stdout when its tasks are done ({"event":"done",...})
/// and one when it exits ({"event":"exit",...}). SIGINT/SIGTERM stop it
/// cleanly (exit 0).
///
/// Example, two agents on one machine:
///   knowmesh agent --id r1 -l tcp/127.0.0.1:7501 --no-multicast-scouting
///   knowmesh agent --id r2 -l tcp/127.0.0.1:7502 -e tcp/127.0.0.1:7501 --no-multicast-scouting
#[derive(Args, Debug, Clone)]
#[command(verbatim_doc_comment)]
pub struct AgentArgs {
    #[command(flatten)]
    pub core: AgentCore,
    /// Built-in map name (map1, map2, map3) or a map file (.toml, .json, Nav2 .geojson).
    #[arg(long, default_value = "map1")]
    pub map: String,
    /// Scenario file (TOML) for the simulated world; defaults throughout when absent.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Number of tasks (ports to reach).
    #[arg(long, default_value_t = 5)]
    pub tasks: usize,
    /// Replan mid-path when the rest of the path looks this many times slower than planned (0 disables).
    #[arg(long, default_value_t = 1.3)]
    pub replan_ratio: f64,
    /// Exit when the tasks are done instead of staying up to serve peers.
    #[arg(long)]
    pub exit_when_done: bool,
}

/// A simulated robot's seconds per wall second, unless --speedup says.
pub const SIM_SPEEDUP: f64 = 60.0;

/// What every agent process takes, whatever drives its robot (`knowmesh
/// agent`'s simulator, `knowmesh nav2`'s Nav2 robot).
#[derive(Args, Debug, Clone)]
pub struct AgentCore {
    /// Agent (and robot) id: letters, digits, '_' and '-'.
    #[arg(long)]
    pub id: String,
    /// Directory of the durable store [default: ./knowmesh-data/<id>].
    #[arg(long, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    /// Keep the store in memory only (nothing survives a restart).
    #[arg(long, conflicts_with = "data_dir")]
    pub in_memory: bool,
    /// Travel-time estimator: static, last, bilinear, fleet, or spatial (fleet whose edges inform
    /// their neighbours and whose floors change at once; the best in the experiment).
    #[arg(long, default_value = "spatial")]
    pub estimator: String,
    /// Regression number of the bilinear estimator (4 to 7).
    #[arg(long, default_value_t = 4)]
    pub regression: usize,
    /// Do not learn from peers: no subscription, no fetch (the paper's Experiment I).
    #[arg(long)]
    pub no_sharing: bool,
    /// Simulated seconds per wall second, at most 527 (the clock, in UNIX
    /// nanoseconds, must last a year of running); 1 is real time, UNIX time,
    /// shared by every host whenever each agent started [default: 60 for a
    /// simulated robot; a real robot is always 1].
    #[arg(long)]
    pub speedup: Option<f64>,
    /// Epoch of a simulated clock, UNIX time in nanoseconds (`date +%s%N`):
    /// at a speedup other than 1, every agent of the fleet must get the same
    /// one (`knowmesh launch` does); at speedup 1 it only places the
    /// simulated world's origin [default: now].
    #[arg(long)]
    pub epoch: Option<u64>,
    /// Newest observations kept per edge.
    #[arg(long, default_value_t = 1000)]
    pub keep_per_edge: usize,
    /// How far back (fleet seconds) a fetch or a catch-up reaches.
    #[arg(long, default_value_t = 3600.0, value_name = "SECONDS")]
    pub fetch_window: f64,
    /// Print one JSON line ({"event":"observation",...}) for each own
    /// observation, once it is committed to the store (before it is published).
    #[arg(long)]
    pub log_observations: bool,
    /// This robot's signing key (written by `knowmesh certs`): publish signed
    /// observations and accept only peers' that verify with --fleet-keys.
    #[arg(long, value_name = "FILE", requires = "fleet_keys")]
    pub signing_key: Option<PathBuf>,
    /// The fleet's public keys (`fleet-keys`, written by `knowmesh certs`).
    #[arg(long, value_name = "FILE", requires = "signing_key")]
    pub fleet_keys: Option<PathBuf>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// What drives an agent's robot, which decides its clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotKind {
    /// The world simulator: a simulated clock, fast unless --speedup 1.
    Simulated,
    /// A real robot (`knowmesh nav2`): UNIX time, no epoch or speedup.
    Real { command: &'static str },
}

impl AgentCore {
    /// Checks the flags that clap cannot, before anything starts; returns
    /// the clock they give for a robot of `kind`.
    pub fn check(&self, kind: RobotKind) -> Result<FleetClock> {
        ontology::ids::check_id(&self.id)
            .map_err(|e| anyhow::anyhow!("--id {:?}: {e}", self.id))?;
        let now = unix_now_ns();
        let clock = match kind {
            RobotKind::Real { command } => match (self.speedup, self.epoch) {
                (None | Some(1.0), None) => FleetClock::real_time(),
                (None | Some(1.0), Some(e)) => bail!(
                    "--epoch {e}: {command} times a real robot in UNIX time, the same on every \
                     host whenever each agent started; an epoch is for a simulated clock \
                     (with --speedup)"
                ),
                (Some(s), None) => bail!(
                    "--speedup {s}: {command} drives a real robot in real time; a faster clock \
                     is only for a stand-in robot that drives faster than real time (tests), \
                     and needs the fleet's --epoch"
                ),
                (Some(s), Some(e)) => FleetClock::checked(e, s, now)?,
            },
            RobotKind::Simulated => {
                let speedup = self.speedup.unwrap_or(SIM_SPEEDUP);
                FleetClock::checked(self.epoch.unwrap_or(now), speedup, now)?
            }
        };
        if !(self.fetch_window.is_finite() && self.fetch_window > 0.0 && self.fetch_window <= 1e9) {
            bail!(
                "--fetch-window {}: must be a positive number of seconds up to 1000000000",
                self.fetch_window
            );
        }
        if self.keep_per_edge == 0 {
            bail!("--keep-per-edge 0: must keep at least one observation per edge");
        }
        Ok(clock)
    }

    /// Says in one line, once every flag is checked, that a simulated clock
    /// started without --epoch counts from this agent's own start.
    pub fn warn_unshared_epoch(&self, clock: FleetClock) {
        if self.epoch.is_none() && !clock.is_real_time() {
            tracing::warn!(
                "{}: a simulated clock at --speedup {} from this agent's start (--epoch {}): its \
                 peers must get the same --epoch, or they misread each other's times \
                 (knowmesh launch gives one to every agent)",
                self.id,
                clock.speedup(),
                clock.epoch_unix_ns()
            );
        }
    }

    /// The node's options and extras on `map`, every flag checked (the
    /// signing keys loaded) before any session opens.
    pub fn node_options(
        &self,
        map: Arc<ontology::Map>,
        clock: FleetClock,
    ) -> Result<(NodeOptions, NodeExtras)> {
        let estimator = estimator_config(&self.estimator, self.regression)?;
        let zenoh = self.zenoh.to_config()?;
        let signing = match (&self.signing_key, &self.fleet_keys) {
            (Some(key), Some(fleet)) => Some(
                protocol::signing::Signing::load(key, fleet, &self.id)
                    .context("--signing-key/--fleet-keys")?,
            ),
            (None, None) => None,
            _ => bail!("--signing-key and --fleet-keys go together: give both or neither"),
        };
        let data_dir = (!self.in_memory).then(|| {
            self.data_dir
                .clone()
                .unwrap_or_else(|| PathBuf::from("knowmesh-data").join(&self.id))
        });
        let opts = NodeOptions {
            brain: BrainConfig {
                fetch_window_ns: (self.fetch_window * ontology::NS_PER_S as f64) as u64,
                ..BrainConfig::new(&self.id, estimator, !self.no_sharing)
            },
            map,
            data_dir,
            retention: Retention {
                per_edge: Some(self.keep_per_edge),
                ..Retention::default()
            },
            zenoh,
            clock,
        };
        let mut extras = NodeExtras {
            signing,
            ..NodeExtras::default()
        };
        if self.log_observations {
            extras.on_commit = Some(Arc::new(|obs: &ontology::Observation| {
                let line = serde_json::json!({
                    "event": "observation",
                    "robot": obs.robot,
                    "seq": obs.seq,
                    "origin": obs.origin,
                    "dest": obs.dest,
                    "started_at": obs.started_at,
                    "finished_at": obs.finished_at,
                    "travel_time_s": obs.travel_time_s,
                    "held_s": obs.held_s,
                });
                print_line(&line.to_string());
            }));
        }
        Ok((opts, extras))
    }
}

/// Checks the flags that clap cannot, before anything starts; returns the
/// clock they give.
pub fn check(args: &AgentArgs) -> Result<FleetClock> {
    let clock = args.core.check(RobotKind::Simulated)?;
    if !(args.replan_ratio == 0.0 || (args.replan_ratio.is_finite() && args.replan_ratio >= 1.0)) {
        bail!(
            "--replan-ratio {}: must be 0 (off) or at least 1",
            args.replan_ratio
        );
    }
    if args.tasks > 1_000_000 {
        bail!("--tasks {}: at most 1000000 tasks", args.tasks);
    }
    Ok(clock)
}

/// The estimator configuration the flags ask for.
pub fn estimator_config(name: &str, regression: usize) -> Result<EstimatorConfig> {
    let kind: EstimatorKind = name
        .parse()
        .map_err(|e| anyhow::anyhow!("--estimator {name:?}: {e}"))?;
    let config = EstimatorConfig {
        kind,
        regression,
        ..EstimatorConfig::default()
    };
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("--regression {regression}: {e}"))?;
    Ok(config)
}

/// Loads the scenario (or the default) and builds the world on `map`.
pub fn load_world(map: Arc<ontology::Map>, scenario: Option<&PathBuf>) -> Result<world::World> {
    let scenario = match scenario {
        Some(p) => world::Scenario::load(p)?,
        None => world::Scenario::default(),
    };
    Ok(world::World::new(map, scenario)?)
}

pub fn run(args: AgentArgs) -> Result<ExitCode> {
    let clock = check(&args)?;
    let map = Arc::new(super::load_map(&args.map)?);
    let world = load_world(map.clone(), args.scenario.as_ref())?;
    let (opts, extras) = args.core.node_options(map, clock)?;
    let sim_opts = SimOptions {
        tasks: args.tasks,
        replan_ratio: (args.replan_ratio > 0.0).then_some(args.replan_ratio),
    };
    super::runtime()?.block_on(async move {
        let (stop_tx, stop_rx) = watch::channel(false);
        tokio::spawn(async move {
            wait_for_signal().await;
            let _ = stop_tx.send(true);
        });
        let node = AgentNode::start_with(opts, extras)
            .await
            .context("starting the agent")?;
        tracing::info!(id = node.id(), "agent up");
        args.core.warn_unshared_epoch(clock);
        let summary = sim::drive(&node, &world, &sim_opts, stop_rx.clone()).await;
        let summary = match summary {
            Ok(s) => s,
            Err(e) => {
                node.shutdown().await;
                return Err(e);
            }
        };
        let status = node.status();
        if !summary.interrupted {
            print_event("done", &node, &summary);
            if !args.exit_when_done {
                let mut stop = stop_rx;
                while !*stop.borrow() {
                    if stop.changed().await.is_err() {
                        break;
                    }
                }
            }
        }
        let _ = status;
        print_event("exit", &node, &summary);
        node.shutdown().await;
        Ok(ExitCode::SUCCESS)
    })
}

fn print_event(event: &str, node: &AgentNode, summary: &sim::DriveSummary) {
    let status = node.status();
    let line = serde_json::json!({
        "event": event,
        "id": status.id,
        "tasks_done": summary.tasks_done,
        "tasks_total": summary.tasks_total,
        "actual_cost_s": summary.actual_cost_s,
        "estimated_cost_s": summary.estimated_cost_s,
        "traversals": summary.traversals,
        "replans": summary.replans,
        "swaps": summary.swaps,
        "caught_up": summary.caught_up,
        "blocked": summary.blocked,
        "skipped": summary.skipped,
        "stored": status.stored,
        "made": status.counters.made,
        "received": status.counters.received,
        "fetched": status.counters.fetched,
        "rejected": status.counters.rejected,
        "rejects": status.rejects,
        "closures": status.counters.closures,
        "fetches": status.counters.fetches,
        "queries_served": status.counters.queries_served,
    });
    print_line(&line.to_string());
}

/// One JSON line on stdout. A closed stdout (the launcher that read it
/// died) must not take the agent down: the line is dropped, not a panic.
pub fn print_line(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}").and_then(|()| out.flush());
}

/// Resolves on SIGINT or SIGTERM.
pub async fn wait_for_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) {
        (Ok(mut int), Ok(mut term)) => {
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
        }
        _ => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
