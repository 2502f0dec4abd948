//! `knowmesh launch`: a fleet of agent processes on this machine.
//!
//! Each agent gets its own loopback port; every agent connects to the first
//! (the seed) and the seed to the second, multicast scouting is off, and
//! zenoh's gossip builds the full mesh. The launcher itself is not a zenoh
//! peer: it reads each agent's JSON events on its stdout, and stops them all
//! with SIGTERM once every one is done.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Deserialize;

/// Start a fleet of agents on loopback.
///
/// Waits until every agent has done its tasks, stops them, and prints a
/// per-agent summary: tasks done, actual path cost, observations made,
/// received, fetched, rejected.
///
/// Examples:
///   knowmesh launch                                  4 agents, map1, 5 tasks each
///   knowmesh launch --agents 8 --map map3 --tasks 20 --speedup 120
///   knowmesh launch --fleet deploy/fleet.toml --json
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
    /// Estimator for every agent (static, last, bilinear, fleet).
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
    report: Option<AgentReport>,
}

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
                .unwrap_or_else(|| "fleet".into()),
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
        ports: &[u16],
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
            .args(["-l", &format!("tcp/127.0.0.1:{}", ports[i])])
            .arg("--no-multicast-scouting");
        // Everyone connects to the first agent, and the first to the second:
        // gossip does the rest.
        let seed = if i == 0 { ports.get(1) } else { ports.first() };
        if let Some(p) = seed {
            cmd.args(["-e", &format!("tcp/127.0.0.1:{p}")]);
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

/// Starts every agent; their stdout lines arrive on the returned channel,
/// tagged with the agent's index.
fn spawn_agents(
    fleet: &Fleet,
    ports: &[u16],
    data_root: &Path,
) -> Result<(Vec<Running>, AgentLines)> {
    let exe = std::env::current_exe().context("cannot find the knowmesh executable")?;
    // Every agent gets the same epoch, so that their mission clocks agree.
    let epoch = knowmesh_agent::clock::unix_now_ns() + 500_000_000;
    let (tx, rx) = mpsc::channel::<(usize, String)>();
    let mut running = Vec::new();
    for (i, a) in fleet.agents.iter().enumerate() {
        let mut child = fleet
            .agent_command(&exe, i, ports, epoch, data_root)
            .spawn()
            .with_context(|| format!("cannot start agent {}", a.id))?;
        let out = child.stdout.take().expect("stdout is piped");
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send((i, line)).is_err() {
                    break;
                }
            }
        });
        running.push(Running {
            id: a.id.clone(),
            child,
            done: false,
            report: None,
        });
    }
    Ok((running, rx))
}

/// Agents' stdout lines, tagged with the agent's index.
type AgentLines = mpsc::Receiver<(usize, String)>;

fn stop_all(running: &[Running]) {
    for r in running {
        // SAFETY: kill(2) on our own child's pid; no memory is involved.
        unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
    }
}

/// Follows the agents' events until every one has exited: each is asked to
/// stop (SIGTERM) once all are done, or when `deadline` passes.
fn supervise(running: &mut [Running], rx: &AgentLines, deadline: Instant, quiet: bool) {
    let mut stopping = false;
    loop {
        if !stopping && running.iter().all(|r| r.done) {
            // Give the last pushes a moment to land, then stop everyone.
            std::thread::sleep(Duration::from_millis(500));
            stop_all(running);
            stopping = true;
        }
        if !stopping && Instant::now() > deadline {
            eprintln!("knowmesh launch: timed out; stopping the fleet");
            stop_all(running);
            stopping = true;
        }
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok((i, line)) => {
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
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                // An agent that died without an exit line counts as done (failed).
                for r in running.iter_mut() {
                    if let Ok(Some(status)) = r.child.try_wait() {
                        if !r.done {
                            eprintln!("knowmesh launch: agent {} exited early ({status})", r.id);
                            r.done = true;
                        }
                    }
                }
            }
        }
    }
}

/// Waits for every agent; returns their reports and whether any failed.
fn collect(running: &mut [Running]) -> Result<(Vec<AgentReport>, bool)> {
    let mut failed = false;
    let mut reports = Vec::with_capacity(running.len());
    for r in running.iter_mut() {
        let status = r.child.wait()?;
        failed |= !status.success() || r.report.is_none();
        reports.push(r.report.clone().unwrap_or(AgentReport {
            id: r.id.clone(),
            ..Default::default()
        }));
    }
    Ok((reports, failed))
}

pub fn run(args: LaunchArgs) -> Result<ExitCode> {
    let file = match &args.fleet {
        Some(p) => FleetFile::load(p)?,
        None => FleetFile::default(),
    };
    let fleet = Fleet::resolve(&args, file)?;
    let (data_root, _tmp) = match &args.data_root {
        Some(p) => (p.clone(), None),
        None => {
            let t = std::env::temp_dir().join(format!("knowmesh-launch-{}", std::process::id()));
            (t.clone(), Some(TempDir(t)))
        }
    };
    let ports = mesh::ports::listen_ports(fleet.agents.len())?;
    let started = Instant::now();
    let (mut running, rx) = spawn_agents(&fleet, &ports, &data_root)?;
    if !args.json {
        eprintln!(
            "launched {} agents on {} ({} tasks each, speedup {}x, namespace {}); waiting for them to finish",
            running.len(), fleet.map, fleet.tasks, fleet.speedup, fleet.namespace
        );
        eprintln!(
            "watch them with: knowmesh monitor --namespace {} -e tcp/127.0.0.1:{} --no-multicast-scouting",
            fleet.namespace, ports[0]
        );
    }
    let deadline = started + Duration::from_secs(args.timeout);
    supervise(&mut running, &rx, deadline, args.json);
    let (reports, failed) = collect(&mut running)?;
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        let out = serde_json::json!({
            "map": fleet.map,
            "namespace": fleet.namespace,
            "wall_s": wall,
            "sharing": fleet.sharing,
            "estimator": fleet.estimator,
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
