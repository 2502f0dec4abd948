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

pub fn run(args: LaunchArgs) -> Result<ExitCode> {
    let fleet = match &args.fleet {
        Some(p) => FleetFile::load(p)?,
        None => FleetFile::default(),
    };
    let d = &fleet.fleet;
    let map = args
        .map
        .clone()
        .or(d.map.clone())
        .unwrap_or_else(|| "map1".into());
    let tasks = args.tasks.or(d.tasks).unwrap_or(5);
    let speedup = args.speedup.or(d.speedup).unwrap_or(60.0);
    let estimator = args
        .estimator
        .clone()
        .or(d.estimator.clone())
        .unwrap_or_else(|| "fleet".into());
    let sharing = !args.no_sharing && d.sharing.unwrap_or(true);
    let scenario = args.scenario.clone().or(d.scenario.clone());
    let mut agents: Vec<FleetAgent> = fleet.agents.clone();
    if let Some(n) = args.agents.or(if agents.is_empty() {
        Some(d.agents.unwrap_or(4))
    } else {
        None
    }) {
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
    // Fail early, in the launcher, on what every agent would refuse.
    super::load_map(&map)?;
    super::agent::estimator_config(&estimator, 4)?;
    if let Some(s) = &scenario {
        world::Scenario::load(s)?;
    }
    let namespace = args
        .namespace
        .clone()
        .or(d.namespace.clone())
        .unwrap_or_else(|| {
            format!(
                "knowmesh/launch-{}-{}",
                std::process::id(),
                knowmesh_agent::clock::unix_now_ns() % 1_000_000
            )
        });
    let (data_root, _tmp) = match &args.data_root {
        Some(p) => (p.clone(), None),
        None => {
            let t = std::env::temp_dir().join(format!("knowmesh-launch-{}", std::process::id()));
            (t.clone(), Some(TempDir(t)))
        }
    };
    let exe = std::env::current_exe().context("cannot find the knowmesh executable")?;
    let ports = mesh::ports::listen_ports(agents.len())?;
    let epoch = knowmesh_agent::clock::unix_now_ns() + 500_000_000;
    let (tx, rx) = mpsc::channel::<(usize, String)>();
    let mut running = Vec::new();
    let started = Instant::now();
    for (i, a) in agents.iter().enumerate() {
        let mut cmd = Command::new(&exe);
        cmd.arg("agent")
            .args(["--id", &a.id, "--map", &map])
            .args(["--tasks", &a.tasks.unwrap_or(tasks).to_string()])
            .args(["--speedup", &speedup.to_string()])
            .args(["--estimator", a.estimator.as_deref().unwrap_or(&estimator)])
            .args(["--epoch", &epoch.to_string()])
            .arg("--data-dir")
            .arg(data_root.join(&a.id))
            .args(["--namespace", &namespace])
            .args(["-l", &format!("tcp/127.0.0.1:{}", ports[i])])
            .arg("--no-multicast-scouting");
        let seed = if i == 0 { ports.get(1) } else { ports.first() };
        if let Some(p) = seed {
            cmd.args(["-e", &format!("tcp/127.0.0.1:{p}")]);
        }
        if let Some(c) = &d.zenoh_config {
            cmd.arg("--config").arg(c);
        }
        if let Some(s) = &scenario {
            cmd.arg("--scenario").arg(s);
        }
        if !(sharing && a.sharing.unwrap_or(true)) {
            cmd.arg("--no-sharing");
        }
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .stdin(Stdio::null());
        let mut child = cmd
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
    drop(tx);
    if !args.json {
        eprintln!(
            "launched {} agents on {map} ({tasks} tasks each, speedup {speedup}x, namespace {namespace}); waiting for them to finish",
            running.len()
        );
        eprintln!(
            "watch them with: knowmesh monitor --namespace {namespace} -e tcp/127.0.0.1:{} --no-multicast-scouting",
            ports[0]
        );
    }
    let deadline = started + Duration::from_secs(args.timeout);
    let mut stopping = false;
    loop {
        if !stopping && running.iter().all(|r| r.done) {
            // Give the last pushes a moment to land, then stop everyone.
            std::thread::sleep(Duration::from_millis(500));
            for r in &running {
                unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
            }
            stopping = true;
        }
        if Instant::now() > deadline && !stopping {
            eprintln!(
                "knowmesh launch: timed out after {} s; stopping the fleet",
                args.timeout
            );
            for r in &running {
                unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
            }
            stopping = true;
        }
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok((i, line)) => {
                let v: serde_json::Value = match serde_json::from_str(&line) {
                    Ok(v) => v,
                    Err(_) => continue,
                };
                match v.get("event").and_then(|e| e.as_str()) {
                    Some("done") => {
                        running[i].done = true;
                        if !args.json {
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
    let mut failed = false;
    for r in running.iter_mut() {
        let status = r.child.wait()?;
        if !status.success() || r.report.is_none() {
            failed = true;
        }
    }
    let reports: Vec<AgentReport> = running
        .iter()
        .map(|r| {
            r.report.clone().unwrap_or(AgentReport {
                id: r.id.clone(),
                ..Default::default()
            })
        })
        .collect();
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        let out = serde_json::json!({ "map": map, "namespace": namespace, "wall_s": wall, "sharing": sharing, "estimator": estimator, "agents": reports });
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
