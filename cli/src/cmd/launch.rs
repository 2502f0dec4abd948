//! `knowmesh launch`: a fleet of agent processes on this machine.
//!
//! `--topology mesh` (the default): each agent gets its own loopback port;
//! every agent connects to the first (the seed) and the seed to the second,
//! multicast scouting is off, and zenoh's gossip builds the full mesh.
//!
//! `--topology routed --sites K`: the launcher starts K zenoh routers (the
//! real `zenohd`, from `$KNOWMESH_ZENOHD` or `PATH`), one per site, each
//! connected to the sites before it, and deals the agents out over the
//! sites as clients of their site's router (`deploy/README.md`, "Across
//! networks"). The routers are stopped once the agents have exited.
//!
//! The launcher itself is not a zenoh peer: it reads each agent's JSON
//! events on its stdout, and stops them all with SIGTERM once every one is
//! done.
//!
//! SIGTERM, SIGINT and SIGHUP to the launcher stop the fleet the same way:
//! each agent is asked to stop, the launcher waits for every one to flush
//! its store and exit, then stops the routers, prints the summary and exits
//! with the fleet's status. A second signal kills what is left. Every child
//! dies with the launcher however it ends, SIGKILL included
//! ([`knowmesh_fleet::signals::tie_to_this_process`]; an agent at once, a
//! router after SIGTERM).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use knowmesh_fleet::output::{forward_lines, Output};
use knowmesh_fleet::routers::{self, RouterOptions, Routers};
use knowmesh_fleet::signals;
use knowmesh_fleet::zenohd::Zenohd;
use serde::Deserialize;

/// Start a fleet of agents on loopback.
///
/// Waits until every agent has done its tasks, stops them, and prints a
/// per-agent summary: tasks done, actual path cost, observations made,
/// received, fetched, rejected.
///
/// SIGTERM, SIGINT (Ctrl-C) or SIGHUP stop the fleet early, the same way:
/// every agent flushes and exits, then the launcher, with the fleet's
/// status; a second signal kills the agents. Agents never outlive the
/// launcher, even one killed with SIGKILL.
///
/// Examples:
///   knowmesh launch                                  4 agents, map1, 5 tasks each
///   knowmesh launch --agents 8 --map map3 --tasks 20 --speedup 120
///   knowmesh launch --fleet deploy/fleet.toml --json
///   knowmesh launch --topology routed --sites 3 --agents 9   3 zenohd routers, agents as their clients
#[derive(Args, Debug, Clone)]
#[command(verbatim_doc_comment)]
pub struct LaunchArgs {
    /// Number of agents (ids r1..rN).
    #[arg(long)]
    pub agents: Option<usize>,
    /// Built-in map name or map file.
    #[arg(long)]
    pub map: Option<String>,
    /// Tasks per agent.
    #[arg(long)]
    pub tasks: Option<usize>,
    /// Mission seconds per wall second.
    #[arg(long)]
    pub speedup: Option<f64>,
    /// Estimator for every agent (static, last, bilinear, fleet, spatial) [default: spatial].
    #[arg(long)]
    pub estimator: Option<String>,
    /// Scenario file for the simulated world.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Agents do not share (Experiment I).
    #[arg(long)]
    pub no_sharing: bool,
    /// Fleet file (TOML) describing agents, map, scenario and zenoh config; flags override it.
    #[arg(long, value_name = "FILE")]
    pub fleet: Option<PathBuf>,
    /// Where agents keep their stores [default: a fresh temporary directory, removed afterwards].
    #[arg(long, value_name = "DIR")]
    pub data_root: Option<PathBuf>,
    /// Zenoh namespace of this fleet [default: a fresh one per launch].
    #[arg(long)]
    pub namespace: Option<String>,
    /// Give up after this many wall seconds.
    #[arg(long, default_value_t = 600)]
    pub timeout: u64,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// mesh: every agent a peer of every other (full mesh on loopback);
    /// routed: agents as clients of zenoh routers (`zenohd`, started here).
    #[arg(long, value_enum, default_value_t = Topology::Mesh)]
    pub topology: Topology,
    /// Routed: number of sites, one zenohd router each, connected to each
    /// other; agents are dealt out over the sites [default: 1].
    #[arg(long, value_name = "K")]
    pub sites: Option<usize>,
}

/// How the launched agents are connected.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topology {
    Mesh,
    Routed,
}

/// `deploy/fleet.toml`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetFile {
    #[serde(default)]
    pub fleet: FleetDefaults,
    #[serde(default)]
    pub agents: Vec<FleetAgent>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetDefaults {
    pub map: Option<String>,
    pub scenario: Option<PathBuf>,
    pub zenoh_config: Option<PathBuf>,
    pub tasks: Option<usize>,
    pub speedup: Option<f64>,
    pub estimator: Option<String>,
    pub sharing: Option<bool>,
    pub agents: Option<usize>,
    pub namespace: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetAgent {
    pub id: String,
    pub estimator: Option<String>,
    pub tasks: Option<usize>,
    pub sharing: Option<bool>,
}

impl FleetFile {
    pub fn load(path: &Path) -> Result<FleetFile> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("fleet file {}: cannot read", path.display()))?;
        let fleet: FleetFile = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("fleet file {}: {}", path.display(), e.message()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let mut fleet = fleet;
        // Paths in a fleet file are relative to the file.
        for p in [&mut fleet.fleet.scenario, &mut fleet.fleet.zenoh_config]
            .into_iter()
            .flatten()
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        Ok(fleet)
    }
}

/// One agent's final line.
#[derive(Debug, Clone, Default, Deserialize, serde::Serialize)]
pub struct AgentReport {
    pub id: String,
    pub tasks_done: u64,
    pub tasks_total: u64,
    pub actual_cost_s: f64,
    pub estimated_cost_s: f64,
    pub traversals: u64,
    pub stored: u64,
    pub made: u64,
    pub received: u64,
    pub fetched: u64,
    pub rejected: u64,
}

struct Running {
    id: String,
    child: Child,
    done: bool,
    /// Its stdout has closed: every line it printed has been read.
    eof: bool,
    report: Option<AgentReport>,
}

/// What the launcher's supervising loop hears.
enum Event {
    /// A line an agent printed on its stdout, tagged with its index.
    Line(usize, String),
    /// Agent `i`'s stdout closed.
    Eof(usize),
    /// One of [`signals::STOP_SIGNALS`] reached the launcher.
    Signal(libc::c_int),
}

impl From<Output> for Event {
    fn from(o: Output) -> Event {
        match o {
            Output::Line(i, line) => Event::Line(i, line),
            Output::Eof(i) => Event::Eof(i),
        }
    }
}

/// The first stop signal the launcher received, 0 for none: checked while
/// routers start and agents are spawned, before the supervising loop runs.
static STOP_REQUESTED: AtomicI32 = AtomicI32::new(0);

/// What an agent gets when the launcher dies without stopping it (SIGKILL):
/// it ends at once. Asked to stop, it would end writing its exit line to
/// the launcher's pipe, which died with the launcher, and panic; and it
/// loses nothing by not flushing, as its own observations are committed
/// before they are published, and peers' are on the peers' disks.
const AGENT_DEATH_SIGNAL: libc::c_int = libc::SIGKILL;

/// What a router gets when the launcher dies without stopping it: it has
/// no handler to run and nothing to flush.
const ROUTER_DEATH_SIGNAL: libc::c_int = libc::SIGTERM;

/// A stop signal this soon after the first is the same request, not a
/// second one that kills the fleet: one request can arrive twice (to the
/// launcher and to its process group), and a person's second Ctrl-C takes
/// longer.
const SAME_REQUEST: Duration = Duration::from_secs(1);

/// How long agents asked to stop have to flush and exit before the
/// launcher kills them (an agent closes its zenoh session within 5 s).
const STOP_GRACE: Duration = Duration::from_secs(30);

/// What every agent of this launch gets: the flags, then the fleet file, then the defaults.
struct Fleet {
    map: String,
    tasks: usize,
    speedup: f64,
    estimator: String,
    sharing: bool,
    scenario: Option<PathBuf>,
    zenoh_config: Option<PathBuf>,
    agents: Vec<FleetAgent>,
    namespace: String,
}

impl Fleet {
    /// Resolves the settings and checks, in the launcher, what every agent
    /// would refuse (so that a typo fails once, before anything starts).
    fn resolve(args: &LaunchArgs, file: FleetFile) -> Result<Fleet> {
        let d = file.fleet;
        let mut agents = file.agents;
        let count = args
            .agents
            .or(agents.is_empty().then(|| d.agents.unwrap_or(4)));
        if let Some(n) = count {
            if n == 0 || n > 256 {
                bail!("--agents {n}: must be between 1 and 256");
            }
            agents = (1..=n)
                .map(|i| FleetAgent {
                    id: format!("r{i}"),
                    estimator: None,
                    tasks: None,
                    sharing: None,
                })
                .collect();
        }
        let fleet = Fleet {
            map: args.map.clone().or(d.map).unwrap_or_else(|| "map1".into()),
            tasks: args.tasks.or(d.tasks).unwrap_or(5),
            speedup: args.speedup.or(d.speedup).unwrap_or(60.0),
            estimator: args
                .estimator
                .clone()
                .or(d.estimator)
                .unwrap_or_else(|| "spatial".into()),
            sharing: !args.no_sharing && d.sharing.unwrap_or(true),
            scenario: args.scenario.clone().or(d.scenario),
            zenoh_config: d.zenoh_config,
            agents,
            namespace: args.namespace.clone().or(d.namespace).unwrap_or_else(|| {
                format!(
                    "knowmesh/launch-{}-{}",
                    std::process::id(),
                    knowmesh_agent::clock::unix_now_ns() % 1_000_000
                )
            }),
        };
        super::load_map(&fleet.map)?;
        super::agent::estimator_config(&fleet.estimator, 4)?;
        for a in &fleet.agents {
            ontology::ids::check_id(&a.id)
                .map_err(|e| anyhow::anyhow!("agent id {:?}: {e}", a.id))?;
            if let Some(e) = &a.estimator {
                super::agent::estimator_config(e, 4).with_context(|| format!("agent {}", a.id))?;
            }
        }
        knowmesh_agent::clock::check_speedup(fleet.speedup, "--speedup")?;
        if let Some(s) = &fleet.scenario {
            world::Scenario::load(s)?;
        }
        Ok(fleet)
    }

    /// The `knowmesh agent` command line of agent `i`.
    fn agent_command(
        &self,
        exe: &Path,
        i: usize,
        links: &Links,
        epoch: u64,
        data_root: &Path,
    ) -> Command {
        let a = &self.agents[i];
        let mut cmd = Command::new(exe);
        cmd.arg("agent")
            .args(["--id", &a.id, "--map", &self.map])
            .args(["--tasks", &a.tasks.unwrap_or(self.tasks).to_string()])
            .args(["--speedup", &self.speedup.to_string()])
            .args([
                "--estimator",
                a.estimator.as_deref().unwrap_or(&self.estimator),
            ])
            .args(["--epoch", &epoch.to_string()])
            .arg("--data-dir")
            .arg(data_root.join(&a.id))
            .args(["--namespace", &self.namespace])
            .arg("--no-multicast-scouting");
        match links {
            Links::Mesh(ports) => {
                cmd.args(["-l", &format!("tcp/127.0.0.1:{}", ports[i])]);
                // Everyone connects to the first agent, and the first to the
                // second: gossip does the rest.
                let seed = if i == 0 { ports.get(1) } else { ports.first() };
                if let Some(p) = seed {
                    cmd.args(["-e", &format!("tcp/127.0.0.1:{p}")]);
                }
                // The agents start together, so at open no seed listens yet:
                // zenoh would wait its scouting delay (0.5 s) for one, then
                // warn "Scouting delay elapsed before start conditions are
                // met" for every agent. Nothing is lost by not waiting: the
                // seeds' connectors retry in the background, and an agent
                // catches up with each peer that joins.
                cmd.args(["--cfg", "open/return_conditions/connect_scouted:false"]);
            }
            // A client of its site's router (deploy/routed.json5's shape).
            // Waiting for the router as deploy/routed.json5 does (a router
            // takes 100 handshakes at once; a big launch starts more).
            Links::Routed(endpoints) => {
                cmd.args(["--mode", "client"])
                    .args(["-e", &endpoints[routers::site_of(i, endpoints.len())]])
                    .args(["--cfg", "connect/timeout_ms:-1"]);
            }
        }
        if let Some(c) = &self.zenoh_config {
            cmd.arg("--config").arg(c);
        }
        if let Some(s) = &self.scenario {
            cmd.arg("--scenario").arg(s);
        }
        if !(self.sharing && a.sharing.unwrap_or(true)) {
            cmd.arg("--no-sharing");
        }
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .stdin(Stdio::null());
        cmd
    }
}

/// How the agents of a launch reach each other.
enum Links {
    /// Their own listening ports, in agent order.
    Mesh(Vec<u16>),
    /// The endpoints of the sites' routers, in site order.
    Routed(Vec<String>),
}

/// Starts `sites` zenohd routers on loopback, each connected to every
/// router before it, each waited for until it accepts connections; a stop
/// signal meanwhile gives up.
fn start_routers(zenohd: &Path, sites: usize) -> Result<Routers> {
    let ports = mesh::ports::listen_ports(sites)?;
    let opts = RouterOptions {
        death_signal: Some(ROUTER_DEATH_SIGNAL),
        interrupted: Some(stop_requested_while),
        ..RouterOptions::new(routers::Links::ToEveryEarlier)
    };
    Ok(Routers::start(zenohd, &ports, &opts)?)
}

/// Why a router's start is given up: a stop signal came.
fn stop_requested_while(router: &str) -> Option<String> {
    let sig = STOP_REQUESTED.load(Ordering::Relaxed);
    (sig != 0).then(|| {
        format!(
            "{} while {router} was starting: stopped before any agent started",
            signals::name(sig)
        )
    })
}

/// Stops the routers; false when one had exited on its own before (said
/// on stderr): the fleet lost a site on the way.
fn stop_routers(routers: &mut Routers) -> bool {
    let gone = routers.stop();
    for (k, status) in &gone {
        eprintln!(
            "knowmesh launch: the router of site {} (zenohd) had exited before the end ({status})",
            k + 1
        );
    }
    gone.is_empty()
}

/// Starts every agent (from this, the main, thread: see
/// [`signals::tie_to_this_process`]); their stdout lines and its end
/// arrive on `tx`. Stops starting more once a stop signal came.
fn spawn_agents(
    fleet: &Fleet,
    links: &Links,
    data_root: &Path,
    tx: &mpsc::Sender<Event>,
) -> Result<Vec<Running>> {
    let exe = std::env::current_exe().context("cannot find the knowmesh executable")?;
    // Every agent gets the same epoch, so that their mission clocks agree.
    let epoch = knowmesh_agent::clock::unix_now_ns() + 500_000_000;
    let mut running = Vec::new();
    for (i, a) in fleet.agents.iter().enumerate() {
        if STOP_REQUESTED.load(Ordering::Relaxed) != 0 {
            break;
        }
        let mut cmd = fleet.agent_command(&exe, i, links, epoch, data_root);
        let mut child = match signals::spawn_tied(&mut cmd, AGENT_DEATH_SIGNAL) {
            Ok(c) => c,
            Err(e) => {
                // Those already started are stopped, not left behind.
                stop_all(&mut running, libc::SIGTERM);
                for r in &mut running {
                    let _ = r.child.wait();
                }
                return Err(e).with_context(|| format!("cannot start agent {}", a.id));
            }
        };
        let out = child.stdout.take().expect("stdout is piped");
        forward_lines(out, i, tx.clone());
        running.push(Running {
            id: a.id.clone(),
            child,
            done: false,
            eof: false,
            report: None,
        });
    }
    Ok(running)
}

/// Sends `sig` to every agent that has not exited yet (one reaped could
/// have its pid reused by now).
fn stop_all(running: &mut [Running], sig: libc::c_int) {
    for r in running.iter_mut() {
        if matches!(r.child.try_wait(), Ok(None)) {
            signals::send(r.child.id(), sig);
        }
    }
}

/// The signal that asks an agent to stop for the one the launcher got: an
/// agent stops cleanly on SIGINT and SIGTERM, and SIGHUP would kill it.
fn agent_signal(sig: libc::c_int) -> libc::c_int {
    if sig == libc::SIGINT {
        libc::SIGINT
    } else {
        libc::SIGTERM
    }
}

/// Follows the agents' events until every one has closed its stdout: each
/// is asked to stop (SIGTERM) once all are done, when `deadline` passes,
/// or when the launcher gets a stop signal (passed on). Agents still
/// running [`STOP_GRACE`] after that, or after a second stop signal (at
/// least [`SAME_REQUEST`] after the first), are killed. Returns the stop
/// signal the launcher got, if any.
fn supervise(
    running: &mut [Running],
    rx: &mpsc::Receiver<Event>,
    deadline: Instant,
    quiet: bool,
) -> Option<libc::c_int> {
    // When the agents were asked to stop, and by which signal of ours.
    let mut stopping: Option<Instant> = None;
    let mut stopped_by: Option<(libc::c_int, Instant)> = None;
    let mut killed = false;
    // A signal that came while agents were starting waits on the channel.
    let mut pending = None;
    while !running.iter().all(|r| r.eof) {
        if let Some(sig) = pending.take() {
            if stopped_by.is_none() {
                eprintln!(
                    "knowmesh launch: {}: stopping the fleet (a second signal kills it)",
                    signals::name(sig)
                );
                stop_all(running, agent_signal(sig));
                stopped_by = Some((sig, Instant::now()));
                stopping.get_or_insert_with(Instant::now);
            } else if stopped_by.is_some_and(|(_, at)| at.elapsed() < SAME_REQUEST) {
                // The same request delivered twice: GNU timeout signals the
                // launcher and then its whole process group, the launcher
                // included.
            } else if !killed {
                eprintln!(
                    "knowmesh launch: {} while stopping: killing the agents still running",
                    signals::name(sig)
                );
                stop_all(running, libc::SIGKILL);
                killed = true;
            }
        }
        if stopping.is_none() && running.iter().all(|r| r.done) {
            // Give the last pushes a moment to land, then stop everyone.
            std::thread::sleep(Duration::from_millis(500));
            stop_all(running, libc::SIGTERM);
            stopping = Some(Instant::now());
        }
        if stopping.is_none() && Instant::now() > deadline {
            eprintln!("knowmesh launch: timed out; stopping the fleet");
            stop_all(running, libc::SIGTERM);
            stopping = Some(Instant::now());
        }
        if let Some(since) = stopping {
            if !killed && since.elapsed() > STOP_GRACE {
                let late: Vec<&str> = running
                    .iter()
                    .filter(|r| !r.eof)
                    .map(|r| r.id.as_str())
                    .collect();
                eprintln!(
                    "knowmesh launch: {} did not stop within {STOP_GRACE:?}; killing them",
                    late.join(", ")
                );
                stop_all(running, libc::SIGKILL);
                killed = true;
            }
        }
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(Event::Signal(sig)) => pending = Some(sig),
            Ok(Event::Eof(i)) => running[i].eof = true,
            Ok(Event::Line(i, line)) => {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                    continue;
                };
                match v.get("event").and_then(|e| e.as_str()) {
                    Some("done") => {
                        running[i].done = true;
                        if !quiet {
                            let n = running.iter().filter(|r| r.done).count();
                            eprintln!("  {} done ({n}/{})", running[i].id, running.len());
                        }
                    }
                    Some("exit") => running[i].report = serde_json::from_value(v).ok(),
                    _ => {}
                }
            }
            // The signal thread holds a sender for the launcher's whole life.
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                // An agent that died without an exit line counts as done (failed).
                for r in running.iter_mut() {
                    if let Ok(Some(status)) = r.child.try_wait() {
                        if !r.done && stopping.is_none() {
                            eprintln!("knowmesh launch: agent {} exited early ({status})", r.id);
                        }
                        r.done = true;
                    }
                }
            }
        }
    }
    // A signal before any agent started leaves nothing to stop, but is still why.
    stopped_by.map(|(sig, _)| sig).or_else(|| {
        let sig = STOP_REQUESTED.load(Ordering::Relaxed);
        (sig != 0).then_some(sig)
    })
}

/// Waits for every agent; returns their reports and how many exited
/// cleanly (status 0, after their exit line).
fn collect(running: &mut [Running]) -> Result<(Vec<AgentReport>, usize)> {
    let mut clean = 0;
    let mut reports = Vec::with_capacity(running.len());
    for r in running.iter_mut() {
        let status = r.child.wait()?;
        if status.success() && r.report.is_some() {
            clean += 1;
        }
        reports.push(r.report.clone().unwrap_or(AgentReport {
            id: r.id.clone(),
            ..Default::default()
        }));
    }
    Ok((reports, clean))
}

pub fn run(args: LaunchArgs) -> Result<ExitCode> {
    // First, before any thread exists: stop signals are the supervising
    // loop's events from here on, never the end of the launcher.
    let (tx, rx) = mpsc::channel::<Event>();
    let signal_tx = tx.clone();
    signals::receive_stop_signals(move |sig| {
        let _ = STOP_REQUESTED.compare_exchange(0, sig, Ordering::Relaxed, Ordering::Relaxed);
        let _ = signal_tx.send(Event::Signal(sig));
    })
    .context("cannot receive stop signals")?;
    let file = match &args.fleet {
        Some(p) => FleetFile::load(p)?,
        None => FleetFile::default(),
    };
    let fleet = Fleet::resolve(&args, file)?;
    let sites = match (args.topology, args.sites) {
        (Topology::Mesh, Some(_)) => bail!("--sites: only with --topology routed"),
        (Topology::Mesh, None) => 0,
        (Topology::Routed, k) => {
            let k = k.unwrap_or(1);
            if k == 0 || k > 64 || k > fleet.agents.len() {
                bail!(
                    "--sites {k}: must be between 1 and the number of agents ({}), at most 64",
                    fleet.agents.len()
                );
            }
            k
        }
    };
    // Checked before anything starts: the router is not ours to build.
    let zenohd = match args.topology {
        Topology::Routed => Some(Zenohd::find().context("--topology routed")?),
        Topology::Mesh => None,
    };
    let (data_root, _tmp) = match &args.data_root {
        Some(p) => (p.clone(), None),
        None => {
            let t = fresh_data_root()?;
            (t.clone(), Some(TempDir(t)))
        }
    };
    let started = Instant::now();
    let mut routers = match &zenohd {
        Some(z) => Some(start_routers(z.path(), sites)?),
        None => None,
    };
    let links = match &routers {
        Some(r) => Links::Routed((0..sites).map(|k| r.endpoint(k)).collect()),
        None => Links::Mesh(mesh::ports::listen_ports(fleet.agents.len())?),
    };
    let mut running = spawn_agents(&fleet, &links, &data_root, &tx)?;
    drop(tx);
    // Who is where: each site's router and its agents (routed only).
    let site_list: Vec<serde_json::Value> = match &links {
        Links::Routed(endpoints) => endpoints
            .iter()
            .enumerate()
            .map(|(k, endpoint)| {
                let ids: Vec<&str> = (0..fleet.agents.len())
                    .filter(|&i| routers::site_of(i, endpoints.len()) == k)
                    .map(|i| fleet.agents[i].id.as_str())
                    .collect();
                serde_json::json!({ "router": endpoint, "agents": ids })
            })
            .collect(),
        Links::Mesh(_) => Vec::new(),
    };
    if !args.json {
        eprintln!(
            "launched {} agents on {} ({} tasks each, speedup {}x, namespace {}); waiting for them to finish",
            running.len(), fleet.map, fleet.tasks, fleet.speedup, fleet.namespace
        );
        match &links {
            Links::Mesh(ports) => eprintln!(
                "watch them with: knowmesh monitor --namespace {} -e tcp/127.0.0.1:{} --no-multicast-scouting",
                fleet.namespace, ports[0]
            ),
            Links::Routed(endpoints) => {
                for (k, site) in site_list.iter().enumerate() {
                    eprintln!(
                        "  site {}: zenohd on {}, agents {}",
                        k + 1,
                        site["router"].as_str().unwrap_or(""),
                        site["agents"]
                            .as_array()
                            .map(|a| a.iter().filter_map(|v| v.as_str()).collect::<Vec<_>>().join(","))
                            .unwrap_or_default()
                    );
                }
                eprintln!(
                    "watch the whole fleet from site 1 with: knowmesh monitor --namespace {} --mode client -e {} --no-multicast-scouting",
                    fleet.namespace, endpoints[0]
                );
            }
        }
    }
    let deadline = started + Duration::from_secs(args.timeout);
    let stopped_by = supervise(&mut running, &rx, deadline, args.json);
    let (reports, clean) = collect(&mut running)?;
    // The routers last: the agents' final pushes and closes go through them.
    let routers_ok = routers.as_mut().is_none_or(stop_routers);
    // Agents never started (a signal came first) count as failed.
    let failed = clean < fleet.agents.len() || !routers_ok;
    let wall = started.elapsed().as_secs_f64();
    if let Some(sig) = stopped_by {
        eprintln!(
            "knowmesh launch: stopped by {}: {clean} of {} agents flushed and exited cleanly",
            signals::name(sig),
            fleet.agents.len()
        );
    }
    if args.json {
        let out = serde_json::json!({
            "map": fleet.map,
            "namespace": fleet.namespace,
            "wall_s": wall,
            "sharing": fleet.sharing,
            "estimator": fleet.estimator,
            "topology": match args.topology { Topology::Mesh => "mesh", Topology::Routed => "routed" },
            "sites": site_list,
            "stopped_by": stopped_by.map(signals::name),
            "agents": reports,
        });
        println!("{out}");
    } else {
        print_table(&reports, wall);
    }
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn print_table(reports: &[AgentReport], wall: f64) {
    println!(
        "{:<8} {:>6} {:>12} {:>12} {:>6} {:>8} {:>8} {:>8} {:>7}",
        "agent",
        "tasks",
        "actual_s",
        "estimated_s",
        "made",
        "received",
        "fetched",
        "rejected",
        "stored"
    );
    for r in reports {
        println!(
            "{:<8} {:>3}/{:<2} {:>12.1} {:>12.1} {:>6} {:>8} {:>8} {:>8} {:>7}",
            r.id,
            r.tasks_done,
            r.tasks_total,
            r.actual_cost_s,
            r.estimated_cost_s,
            r.made,
            r.received,
            r.fetched,
            r.rejected,
            r.stored
        );
    }
    println!("fleet done in {wall:.1} s wall time");
}

/// Removes a temporary directory when dropped.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A new directory for a launch's data dirs, in the system's temp dir: its
/// own, never one that a launcher killed before it could clean up left
/// behind (a later process may have the same pid; its stores would hold
/// another fleet's time base).
fn fresh_data_root() -> Result<std::path::PathBuf> {
    let tmp = std::env::temp_dir();
    for attempt in 0u32..64 {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let dir = tmp.join(format!(
            "knowmesh-launch-{}-{:x}",
            std::process::id(),
            nanos.wrapping_add(attempt)
        ));
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e).with_context(|| format!("creating {}", dir.display()));
            }
        }
    }
    bail!(
        "no fresh directory for the fleet's data under {}",
        tmp.display()
    )
}
#[cfg(test)]
mod tests {
    use super::*;

    /// Each launch gets a data root of its own, never an existing one (a
    /// launcher killed before cleaning up leaves its root behind, and a
    /// later process may have its pid).
    #[test]
    fn every_launch_gets_a_fresh_data_root() {
        let a = fresh_data_root().unwrap();
        let b = fresh_data_root().unwrap();
        assert_ne!(a, b);
        assert!(a.is_dir() && b.is_dir());
        assert!(std::fs::read_dir(&a).unwrap().next().is_none(), "empty");
        for d in [a, b] {
            std::fs::remove_dir(d).unwrap();
        }
    }

    #[test]
    fn mesh_agents_do_not_wait_for_seeds_that_start_with_them() {
        let args = LaunchArgs {
            agents: Some(2),
            map: None,
            tasks: None,
            speedup: None,
            estimator: None,
            scenario: None,
            no_sharing: false,
            fleet: None,
            data_root: None,
            namespace: Some("knowmesh/t".into()),
            timeout: 10,
            json: true,
            topology: Topology::Mesh,
            sites: None,
        };
        let fleet = Fleet::resolve(&args, FleetFile::default()).unwrap();
        let links = Links::Mesh(vec![17001, 17002]);
        for i in 0..2 {
            let cmd = fleet.agent_command(Path::new("knowmesh"), i, &links, 1, Path::new("/tmp"));
            let joined = cmd
                .get_args()
                .map(|a| a.to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join(" ");
            assert!(
                joined.contains("--cfg open/return_conditions/connect_scouted:false"),
                "{joined}"
            );
        }
    }

    #[test]
    fn routed_agents_are_clients_of_their_sites_router() {
        let args = LaunchArgs {
            agents: Some(5),
            map: None,
            tasks: None,
            speedup: None,
            estimator: None,
            scenario: None,
            no_sharing: false,
            fleet: None,
            data_root: None,
            namespace: Some("knowmesh/t".into()),
            timeout: 10,
            json: true,
            topology: Topology::Routed,
            sites: Some(2),
        };
        let fleet = Fleet::resolve(&args, FleetFile::default()).unwrap();
        assert_eq!(
            (0..5).map(|i| routers::site_of(i, 2)).collect::<Vec<_>>(),
            vec![0, 1, 0, 1, 0]
        );
        let links = Links::Routed(vec![
            "tcp/127.0.0.1:17001".into(),
            "tcp/127.0.0.1:17002".into(),
        ]);
        let cmd = fleet.agent_command(Path::new("knowmesh"), 3, &links, 1, Path::new("/tmp"));
        let a: Vec<String> = cmd
            .get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let joined = a.join(" ");
        assert!(
            joined.contains("--mode client -e tcp/127.0.0.1:17002"),
            "{joined}"
        );
        assert!(
            !a.iter().any(|x| x == "-l"),
            "a client listens on nothing: {joined}"
        );
    }
}
