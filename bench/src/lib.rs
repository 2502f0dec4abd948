//! `knowmesh bench`: the mesh's performance, measured against raw zenoh (or
//! petgraph) in the same run, so that the ratio holds on a noisy machine.
//!
//! Every benchmark runs its baseline and knowmesh interleaved (alternating
//! batches), in separate processes where the real thing crosses processes:
//! child processes are this same binary in a hidden mode
//! (`knowmesh bench-peer ...`, see [`peer`]). Children talk to the bench
//! over zenoh on loopback (a fresh namespace per run) and over their
//! stdin/stdout, in the typed lines of [`reports`]: a child exits when its
//! stdin closes, the bench kills every child it started when it returns,
//! on error too ([`Children`]), and every child and router dies with the
//! bench however it ends (`knowmesh_fleet`'s tied children).
//!
//! Cross-process latencies use `CLOCK_MONOTONIC` ([`mono_ns`]), which every
//! process on one host shares: the sender stamps just before its put, the
//! receiver stamps once the sample is where it counts and sends the stamp
//! back; the way back is not timed.
//!
//! Not for: assertions. Nothing here passes or fails on a timing; the
//! figures are printed for a human (and BENCHMARKS.md).

pub mod fetch;
pub mod ingest;
pub mod peer;
pub mod plan;
pub mod propagation;
pub mod reports;
pub mod scale;
pub mod stats;

use std::io::Write;
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, ExitCode, Stdio};
use std::str::FromStr;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use knowmesh_fleet::output::{forward_lines, Output};
use knowmesh_fleet::signals;

use reports::PeerLine;

pub use peer::BenchPeerArgs;

/// One benchmark of the suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    Propagation,
    Fetch,
    Plan,
    Ingest,
    Scale,
    Experiment,
}

impl Which {
    pub const ALL: [Which; 6] = [
        Which::Propagation,
        Which::Fetch,
        Which::Plan,
        Which::Ingest,
        Which::Scale,
        Which::Experiment,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Which::Propagation => "propagation",
            Which::Fetch => "fetch",
            Which::Plan => "plan",
            Which::Ingest => "ingest",
            Which::Scale => "scale",
            Which::Experiment => "experiment",
        }
    }
}

impl FromStr for Which {
    type Err = String;
    fn from_str(s: &str) -> Result<Which, String> {
        Which::ALL
            .into_iter()
            .find(|w| w.name() == s)
            .ok_or_else(|| format!("unknown benchmark {s:?}; expected one of propagation, fetch, plan, ingest, scale, experiment"))
    }
}

/// Measure knowmesh against raw zenoh (and petgraph) in one run.
///
/// Prints, per benchmark, the baseline, knowmesh, and their ratio; no
/// figure is asserted. Use a release build: debug figures mean nothing.
///
/// Examples:
///   knowmesh bench --quick
///   knowmesh bench --only propagation,fetch
///   knowmesh bench --only scale --scale-agents 8,16,32,64 --scale-seconds 60
///   knowmesh bench --only scale --topology mesh,routed --scale-agents 64,128,256 --scale-seconds 30
#[derive(Args, Debug, Clone)]
#[command(verbatim_doc_comment)]
pub struct BenchArgs {
    /// Only these benchmarks (comma-separated): propagation, fetch, plan, ingest, scale, experiment.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<Which>,
    /// Fewer samples, scale with 8 and 16 agents for 10 s: a few minutes in all.
    #[arg(long)]
    pub quick: bool,
    /// Agent counts of the scale benchmark [default: 8,16,32,64; --quick: 8,16].
    #[arg(long, value_delimiter = ',')]
    pub scale_agents: Vec<usize>,
    /// Seconds each scale fleet produces observations [default: 60; --quick: 10].
    #[arg(long)]
    pub scale_seconds: Option<u64>,
    /// Scale: zenoh settings given to every agent, KEY:VALUE (repeatable),
    /// replacing the bench's tuned defaults (pass `none` for zenoh's defaults).
    #[arg(long = "scale-cfg", value_name = "KEY:VALUE")]
    pub scale_cfg: Vec<String>,
    /// Scale: ZENOH_RUNTIME for every agent, replacing the agents' own one
    /// rx thread (`none`: zenoh's default threads)
    #[arg(long, value_name = "RON")]
    pub scale_zenoh_runtime: Option<String>,
    /// Scale: also run each fleet with zenoh's defaults (no tuning), for a before/after.
    #[arg(long)]
    pub scale_compare: bool,
    /// Scale: how the agents reach each other (comma-separated): mesh (a full
    /// mesh of zenoh peers), routed (clients of zenohd routers, see --routers;
    /// zenohd from $KNOWMESH_ZENOHD or PATH) [default: mesh].
    #[arg(long, value_delimiter = ',')]
    pub topology: Vec<scale::Topology>,
    /// Scale, routed: router counts to run (comma-separated); agent i is a
    /// client of router i mod R, routers in a chain [default: 1,4].
    #[arg(long, value_delimiter = ',')]
    pub routers: Vec<usize>,
    /// Scale: skip full-mesh fleets larger than this [default: 128].
    #[arg(long, value_name = "N")]
    pub scale_mesh_max: Option<usize>,
    /// Scale: seconds between every member being ready and production
    /// ("go"), for start-up catch-ups to end first [default: 0].
    #[arg(long, value_name = "S")]
    pub scale_settle: Option<f64>,
    /// Scale: observations per second per agent [default: 2].
    #[arg(long, value_name = "PER_S")]
    pub scale_rate: Option<f64>,
    /// Scale: every member puts at the same instants ("go", then every
    /// period), so that zenoh batches the fleet's pushes together. By
    /// default member i of N puts i/N of a period later, as robots' passes
    /// end at unrelated times (the same phases in the raw fleets).
    #[arg(long)]
    pub scale_aligned: bool,
    /// Scale: also run each knowmesh fleet without the bench's timing
    /// subscriber, to measure what the measuring costs.
    #[arg(long)]
    pub scale_overhead: bool,
    /// Scale: do not run the raw zenoh fleet (the baseline) of each N and topology.
    #[arg(long)]
    pub scale_no_raw: bool,
    /// Print the results as JSON lines too (one per figure).
    #[arg(long)]
    pub json: bool,
}

/// The settings of one run.
#[derive(Debug, Clone)]
pub struct Setup {
    pub quick: bool,
    pub exe: PathBuf,
    pub namespace: String,
    pub json: bool,
}

pub fn run(args: BenchArgs) -> Result<ExitCode> {
    let which: Vec<Which> = if args.only.is_empty() {
        Which::ALL.to_vec()
    } else {
        args.only.clone()
    };
    if cfg!(debug_assertions) {
        eprintln!("knowmesh bench: this is a debug build; the figures are not meaningful (use cargo build --release)");
    }
    for &n in &args.scale_agents {
        if !(2..=scale::MAX_AGENTS).contains(&n) {
            bail!(
                "--scale-agents {n}: must be between 2 and {}",
                scale::MAX_AGENTS
            );
        }
    }
    if let Some(s) = args.scale_seconds {
        if !(1..=3600).contains(&s) {
            bail!("--scale-seconds {s}: must be between 1 and 3600");
        }
    }
    let setup = Setup {
        quick: args.quick,
        exe: std::env::current_exe().context("cannot find the knowmesh executable")?,
        namespace: format!(
            "knowmesh/bench-{}-{}",
            std::process::id(),
            knowmesh_agent::clock::unix_now_ns() % 1_000_000
        ),
        json: args.json,
    };
    println!("{}", stats::machine_line());
    let started = Instant::now();
    let mut failed = Vec::new();
    for w in which {
        println!("\n## {}", w.name());
        let t = Instant::now();
        let result = match w {
            Which::Propagation => propagation::run(&setup),
            Which::Fetch => fetch::run(&setup),
            Which::Plan => plan::run(&setup),
            Which::Ingest => ingest::run(&setup),
            Which::Scale => scale::run(&setup, &args),
            Which::Experiment => run_experiment(&setup),
        };
        match result {
            Ok(()) => println!("({} took {:.1} s)", w.name(), t.elapsed().as_secs_f64()),
            Err(e) => {
                println!("{} FAILED: {e:#}", w.name());
                failed.push(w.name());
            }
        }
    }
    println!("\nbench done in {:.1} s", started.elapsed().as_secs_f64());
    if failed.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("knowmesh bench: {} could not run", failed.join(", "));
        Ok(ExitCode::from(1))
    }
}

/// Wall time of the default `knowmesh experiment`, through the binary.
fn run_experiment(setup: &Setup) -> Result<()> {
    let tmp = tempfile_dir("experiment")?;
    let t = Instant::now();
    let mut cmd = Command::new(&setup.exe);
    cmd.arg("experiment")
        .current_dir(&tmp.0)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut child = signals::spawn_tied(&mut cmd, CHILD_DEATH_SIGNAL)
        .context("cannot start knowmesh experiment")?;
    let deadline = Instant::now() + Duration::from_secs(if setup.quick { 900 } else { 3600 });
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "knowmesh experiment did not finish within {:?}",
                deadline - t
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let wall = t.elapsed().as_secs_f64();
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    if !status.success() {
        let last = err.lines().last().unwrap_or("").to_string();
        bail!("knowmesh experiment failed ({status}): {last} -- not measured");
    }
    println!("default experiment grid: {wall:.1} s wall time");
    stats::json_line(setup, "experiment", &serde_json::json!({ "wall_s": wall }));
    Ok(())
}

/// Time now on `CLOCK_MONOTONIC`, in ns: the same clock in every process of
/// this host (std's `Instant` reads it too, but cannot be sent to another process).
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer we own.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A temporary directory removed on drop.
pub struct TempDir(pub PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh temporary directory for this process.
pub fn tempfile_dir(what: &str) -> Result<TempDir> {
    let p = std::env::temp_dir().join(format!(
        "knowmesh-bench-{}-{what}-{}",
        std::process::id(),
        knowmesh_agent::clock::unix_now_ns() % 1_000_000_000
    ));
    std::fs::create_dir_all(&p).with_context(|| format!("cannot create {}", p.display()))?;
    Ok(TempDir(p))
}

/// What a child of the bench gets when the bench dies without stopping it
/// (SIGKILL, or a signal it does not handle): it has nothing to flush.
pub const CHILD_DEATH_SIGNAL: libc::c_int = libc::SIGTERM;

/// One child process of the bench: its stdin (closed to stop it) and its
/// lines on stdout ([`reports`]).
pub struct ChildProc {
    pub name: String,
    pub child: Child,
    pub stdin: Option<ChildStdin>,
}

/// The children of one benchmark: SIGTERM then SIGKILL on drop, whatever
/// happened; tied to the bench ([`CHILD_DEATH_SIGNAL`]), so spawned from
/// the main thread.
pub struct Children {
    pub procs: Vec<ChildProc>,
    lines: mpsc::Receiver<Output>,
    tx: mpsc::Sender<Output>,
    /// Event lines that came while another event was awaited (a member
    /// that got ahead of the others), for the wait that asks for them.
    early: Vec<(usize, String)>,
}

impl Default for Children {
    fn default() -> Self {
        Children::new()
    }
}

impl Children {
    pub fn new() -> Children {
        let (tx, lines) = mpsc::channel();
        Children {
            procs: Vec::new(),
            lines,
            tx,
            early: Vec::new(),
        }
    }

    /// Starts `knowmesh bench-peer <zenoh flags> <mode args>` with these
    /// environment variables.
    pub fn spawn(
        &mut self,
        setup: &Setup,
        name: &str,
        zenoh: &mesh::ZenohArgs,
        args: &[String],
        env: &[(String, String)],
    ) -> Result<usize> {
        let mut cmd = Command::new(&setup.exe);
        cmd.arg("bench-peer").args(zenoh.to_args()).args(args);
        for (k, v) in env {
            cmd.env(k, v);
        }
        // Children log errors only: their warnings (e.g. scouting delays) are not results.
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "error");
        }
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        let mut child = signals::spawn_tied(&mut cmd, CHILD_DEATH_SIGNAL)
            .with_context(|| format!("cannot start bench peer {name}"))?;
        let out = child.stdout.take().context("child stdout")?;
        let stdin = child.stdin.take();
        let i = self.procs.len();
        forward_lines(out, i, self.tx.clone());
        self.procs.push(ChildProc {
            name: name.to_string(),
            child,
            stdin,
        });
        Ok(i)
    }

    pub fn pids(&self) -> Vec<u32> {
        self.procs.iter().map(|p| p.child.id()).collect()
    }

    /// Sends one line to child `i`.
    pub fn send(&mut self, i: usize, line: &str) -> Result<()> {
        let p = &mut self.procs[i];
        let stdin = p
            .stdin
            .as_mut()
            .with_context(|| format!("{}: stdin closed", p.name))?;
        writeln!(stdin, "{line}")
            .with_context(|| format!("{}: cannot write to its stdin (did it die?)", p.name))?;
        stdin.flush()?;
        Ok(())
    }

    /// Waits for every child to print its line of `M`; returns them in
    /// child order. A line of `M` that does not read as one (a field
    /// missing) is an error naming the child and the field.
    pub fn wait_all<M: PeerLine>(&mut self, timeout: Duration) -> Result<Vec<M>> {
        let event = M::EVENT;
        let deadline = Instant::now() + timeout;
        let mut got: Vec<Option<M>> = (0..self.procs.len()).map(|_| None).collect();
        for (i, line) in std::mem::take(&mut self.early) {
            match reports::from_line::<M>(&line) {
                Ok(Some(m)) => got[i] = Some(m),
                Ok(None) => self.early.push((i, line)),
                Err(e) => bail!("bench peer {}: its {event:?} line: {e}", self.procs[i].name),
            }
        }
        while got.iter().any(Option::is_none) {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let missing: Vec<&str> = got
                    .iter()
                    .zip(&self.procs)
                    .filter(|(g, _)| g.is_none())
                    .map(|(_, p)| p.name.as_str())
                    .collect();
                bail!(
                    "{} of {} bench peers did not report {event:?} within {timeout:?}: {}",
                    missing.len(),
                    got.len(),
                    missing.join(",")
                );
            }
            match self
                .lines
                .recv_timeout(left.min(Duration::from_millis(500)))
            {
                Ok(Output::Line(i, line)) => match reports::from_line::<M>(&line) {
                    Ok(Some(m)) => got[i] = Some(m),
                    Ok(None) if reports::is_event(&line) => self.early.push((i, line)),
                    Ok(None) => {}
                    Err(e) => bail!("bench peer {}: its {event:?} line: {e}", self.procs[i].name),
                },
                // An exit is noticed by the next timeout's check.
                Ok(Output::Eof(_)) => {}
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    for (p, g) in self.procs.iter_mut().zip(&got) {
                        if g.is_none() {
                            if let Ok(Some(status)) = p.child.try_wait() {
                                bail!(
                                    "bench peer {} exited ({status}) before reporting {event:?}",
                                    p.name
                                );
                            }
                        }
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => bail!("every bench peer is gone"),
            }
        }
        Ok(got.into_iter().flatten().collect())
    }

    /// Closes every stdin (children exit), waits a little, then kills.
    pub fn stop(&mut self, grace: Duration) {
        for p in &mut self.procs {
            p.stdin = None;
        }
        let deadline = Instant::now() + grace;
        for p in &mut self.procs {
            loop {
                match p.child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() >= deadline => {
                        let _ = p.child.kill();
                        let _ = p.child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        }
        self.procs.clear();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        if !self.procs.is_empty() {
            for p in &self.procs {
                // SIGTERM first: a zenoh peer closes its links cleanly.
                signals::send(p.child.id(), libc::SIGTERM);
            }
            self.stop(Duration::from_secs(3));
        }
    }
}

/// The zenoh flags of a bench process: loopback only, no multicast, this
/// run's namespace.
pub fn zenoh_args(
    setup: &Setup,
    listen: Option<u16>,
    connect: &[u16],
    cfg: &[String],
) -> mesh::ZenohArgs {
    mesh::ZenohArgs {
        listen: vec![format!("tcp/127.0.0.1:{}", listen.unwrap_or(0))],
        connect: connect
            .iter()
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .collect(),
        no_multicast_scouting: true,
        namespace: Some(setup.namespace.clone()),
        cfg: cfg.to_vec(),
        ..Default::default()
    }
}

pub use mesh::ports::listen_ports;

/// A multi-threaded runtime like the agent's.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(knowmesh_agent::runtime()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_that_comes_before_its_wait_is_kept_for_it() {
        // A member that ended its production early reports before the last
        // one has produced: its report must not be lost in the wait for
        // the others' "produced".
        let mut children = Children::new();
        for name in ["a0", "a1"] {
            let child = Command::new("sleep")
                .arg("60")
                .stdin(Stdio::piped())
                .spawn()
                .expect("sleep");
            children.procs.push(ChildProc {
                name: name.into(),
                child,
                stdin: None,
            });
        }
        let produced = |id: &str| reports::Produced {
            id: id.into(),
            made: 4,
            heap_in_use: 0,
            heap_free: 0,
        };
        let report = reports::Report {
            id: "a0".into(),
            made: 4,
            per_robot: Default::default(),
            joins: 0,
            leaves: 0,
            record_p50_us: 1.0,
            record_p99_us: 2.0,
            latency_us: Vec::new(),
            node: None,
        };
        let tx = children.tx.clone();
        let send = |i: usize, line: String| tx.send(Output::Line(i, line)).unwrap();
        send(0, reports::to_line(&produced("a0")));
        send(0, "a log line, not an event".into());
        send(0, reports::to_line(&report));
        send(1, reports::to_line(&produced("a1")));
        let got = children
            .wait_all::<reports::Produced>(Duration::from_secs(5))
            .unwrap();
        assert_eq!(got, [produced("a0"), produced("a1")]);
        send(
            1,
            reports::to_line(&reports::Report {
                id: "a1".into(),
                ..report.clone()
            }),
        );
        let got = children
            .wait_all::<reports::Report>(Duration::from_secs(5))
            .unwrap();
        assert_eq!(got[0], report, "a0's report, sent before a1 had produced");
        assert_eq!(got[1].id, "a1");
        assert!(children.early.is_empty(), "{:?}", children.early);
        children.stop(Duration::from_secs(1));
    }

    #[test]
    fn benchmark_names_parse_and_refuse() {
        for w in Which::ALL {
            assert_eq!(w.name().parse::<Which>().unwrap(), w);
        }
        let e = "speed".parse::<Which>().unwrap_err();
        assert!(e.contains("speed") && e.contains("propagation"), "{e}");
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = mono_ns();
        std::thread::sleep(Duration::from_millis(2));
        let b = mono_ns();
        assert!(a > 0 && b >= a + 1_000_000, "{a} {b}");
    }
}
