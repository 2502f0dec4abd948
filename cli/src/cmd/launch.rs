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

/// The zenoh version knowmesh is built with (Cargo.lock; a unit test keeps
/// them equal). `zenohd` must be of the same minor version.
pub const ZENOH_VERSION: &str = "1.10.2";

/// How to get the router, for error messages.
pub fn zenohd_install_hint() -> String {
    format!(
        "install it with `cargo install --locked zenohd --version {ZENOH_VERSION}` \
         (then it is in ~/.cargo/bin), or set KNOWMESH_ZENOHD to its path"
    )
}

/// zenoh's router: `$KNOWMESH_ZENOHD`, else the first `zenohd` on `PATH`,
/// checked to be of knowmesh's zenoh minor version.
pub fn find_zenohd() -> Result<PathBuf> {
    let path = match std::env::var_os("KNOWMESH_ZENOHD") {
        Some(p) => {
            let p = PathBuf::from(p);
            if !p.is_file() {
                bail!(
                    "KNOWMESH_ZENOHD={}: no such file; {}",
                    p.display(),
                    zenohd_install_hint()
                );
            }
            p
        }
        None => std::env::var_os("PATH")
            .and_then(|paths| {
                std::env::split_paths(&paths)
                    .map(|d| d.join("zenohd"))
                    .find(|p| p.is_file())
            })
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "--topology routed needs zenoh's router, zenohd {ZENOH_VERSION}, which is not on PATH; {}",
                    zenohd_install_hint()
                )
            })?,
    };
    let out = Command::new(&path)
        .arg("--version")
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("{}: cannot run it", path.display()))?;
    let version = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let minor = ZENOH_VERSION
        .rsplit_once('.')
        .map_or(ZENOH_VERSION, |(m, _)| m);
    if !version.contains(&format!("v{minor}.")) {
        bail!(
            "{} says {version:?}: knowmesh speaks zenoh {ZENOH_VERSION}, so its router must be zenohd {minor}.x; {}",
            path.display(),
            zenohd_install_hint()
        );
    }
    Ok(path)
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
            }
            // A client of its site's router (deploy/routed.json5's shape).
            // Waiting for the router as deploy/routed.json5 does (a router
            // takes 100 handshakes at once; a big launch starts more).
            Links::Routed(routers) => {
                cmd.args(["--mode", "client"])
                    .args(["-e", &routers.endpoint(routers.site_of(i))])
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
    /// The sites' routers.
    Routed(Routers),
}

/// The routers of a routed launch, one per site; stopped on drop.
struct Routers {
    ports: Vec<u16>,
    children: Vec<Child>,
}

impl Routers {
    /// Starts `sites` zenohd routers on loopback, each connected to every
    /// router before it, and waits until each accepts connections.
    fn start(zenohd: &Path, sites: usize) -> Result<Routers> {
        let ports = mesh::ports::listen_ports(sites)?;
        let mut routers = Routers {
            ports: ports.clone(),
            children: Vec::new(),
        };
        for (k, port) in ports.iter().enumerate() {
            let mut cmd = Command::new(zenohd);
            // deploy/router.json5's settings, as flags: this binary may run
            // far from the workspace's deploy/ folder.
            cmd.args(["-l", &format!("tcp/127.0.0.1:{port}")])
                .arg("--no-multicast-scouting")
                .args(["--cfg", "transport/unicast/open_timeout:1000"]);
            for earlier in &ports[..k] {
                cmd.args(["-e", &format!("tcp/127.0.0.1:{earlier}")]);
            }
            if std::env::var_os("RUST_LOG").is_none() {
                cmd.env("RUST_LOG", "error");
            }
            cmd.stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit());
            let child = cmd
                .spawn()
                .with_context(|| format!("cannot start {}", zenohd.display()))?;
            routers.children.push(child);
            routers.wait_listening(k, Duration::from_secs(20))?;
        }
        Ok(routers)
    }

    /// Waits until router `k` accepts TCP connections.
    fn wait_listening(&mut self, k: usize, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], self.ports[k]));
        loop {
            if let Some(status) = self.children[k].try_wait()? {
                bail!(
                    "the router of site {} (zenohd on port {}) exited at start: {status}",
                    k + 1,
                    self.ports[k]
                );
            }
            if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!(
                    "the router of site {} (zenohd) does not listen on port {} after {timeout:?}",
                    k + 1,
                    self.ports[k]
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Agents are dealt out over the sites: r1 to site 1, r2 to site 2, ...
    fn site_of(&self, agent: usize) -> usize {
        agent % self.ports.len()
    }

    fn endpoint(&self, site: usize) -> String {
        format!("tcp/127.0.0.1:{}", self.ports[site])
    }

    /// SIGTERM, a moment to close links, then SIGKILL.
    fn stop(&mut self) {
        for c in &self.children {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        for c in &mut self.children {
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
    }
}

impl Drop for Routers {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts every agent; their stdout lines arrive on the returned channel,
/// tagged with the agent's index.
fn spawn_agents(
    fleet: &Fleet,
    links: &Links,
    data_root: &Path,
) -> Result<(Vec<Running>, AgentLines)> {
    let exe = std::env::current_exe().context("cannot find the knowmesh executable")?;
    // Every agent gets the same epoch, so that their mission clocks agree.
    let epoch = knowmesh_agent::clock::unix_now_ns() + 500_000_000;
    let (tx, rx) = mpsc::channel::<(usize, String)>();
    let mut running = Vec::new();
    for (i, a) in fleet.agents.iter().enumerate() {
        let mut child = fleet
            .agent_command(&exe, i, links, epoch, data_root)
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
        Topology::Routed => Some(find_zenohd()?),
        Topology::Mesh => None,
    };
    let (data_root, _tmp) = match &args.data_root {
        Some(p) => (p.clone(), None),
        None => {
            let t = std::env::temp_dir().join(format!("knowmesh-launch-{}", std::process::id()));
            (t.clone(), Some(TempDir(t)))
        }
    };
    let started = Instant::now();
    let links = match &zenohd {
        Some(z) => Links::Routed(Routers::start(z, sites)?),
        None => Links::Mesh(mesh::ports::listen_ports(fleet.agents.len())?),
    };
    let (mut running, rx) = spawn_agents(&fleet, &links, &data_root)?;
    // Who is where: each site's router and its agents (routed only).
    let site_list: Vec<serde_json::Value> = match &links {
        Links::Routed(r) => (0..sites)
            .map(|k| {
                let ids: Vec<&str> = (0..fleet.agents.len())
                    .filter(|&i| r.site_of(i) == k)
                    .map(|i| fleet.agents[i].id.as_str())
                    .collect();
                serde_json::json!({ "router": r.endpoint(k), "agents": ids })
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
            Links::Routed(r) => {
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
                    fleet.namespace,
                    r.endpoint(0)
                );
            }
        }
    }
    let deadline = started + Duration::from_secs(args.timeout);
    supervise(&mut running, &rx, deadline, args.json);
    let (reports, failed) = collect(&mut running)?;
    drop(links);
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        let out = serde_json::json!({
            "map": fleet.map,
            "namespace": fleet.namespace,
            "wall_s": wall,
            "sharing": fleet.sharing,
            "estimator": fleet.estimator,
            "topology": match args.topology { Topology::Mesh => "mesh", Topology::Routed => "routed" },
            "sites": site_list,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_router_version_is_the_lock_files_zenoh() {
        let lock =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.lock"))
                .unwrap();
        let at = lock
            .find("\nname = \"zenoh\"\n")
            .expect("zenoh in Cargo.lock");
        let version = lock[at..]
            .lines()
            .find_map(|l| l.strip_prefix("version = \""))
            .and_then(|v| v.strip_suffix('"'))
            .unwrap();
        assert_eq!(version, ZENOH_VERSION);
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
        let routers = Routers {
            ports: vec![17001, 17002],
            children: Vec::new(),
        };
        assert_eq!(
            (0..5).map(|i| routers.site_of(i)).collect::<Vec<_>>(),
            vec![0, 1, 0, 1, 0]
        );
        let links = Links::Routed(routers);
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
