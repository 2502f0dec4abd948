//! `knowmesh launch` under signals: SIGTERM, SIGINT and SIGHUP stop the
//! fleet cleanly (every agent flushes and exits, then the launcher, with
//! the fleet's status), and a launcher killed outright (SIGKILL) leaves no
//! agent or router behind. Agents are found as the launcher's children in
//! `/proc`, and followed by pid and start time (a pid can be reused).

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;

/// Tasks enough that no agent finishes before the signal.
const LONG_RUN: &[&str] = &["--tasks", "1000", "--speedup", "20", "--timeout", "300"];

/// A process, as `/proc/<pid>/stat` names it: its pid and start time.
#[derive(Debug, Clone, PartialEq)]
struct Proc {
    pid: u32,
    start: u64,
    cmdline: String,
}

/// `/proc/<pid>/stat` after the command name: state, ppid, ... (the name
/// may hold spaces and parentheses, so split after its last ')').
fn stat_fields(pid: u32) -> Option<Vec<String>> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 1..];
    Some(rest.split_whitespace().map(str::to_string).collect())
}

/// The live (not zombie) children of `parent`.
fn children(parent: u32) -> Vec<Proc> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Some(f) = stat_fields(pid) else { continue };
        // Fields from the state on: state (3rd in stat(5)), ppid (4th), ...,
        // starttime (22nd).
        if f.len() > 19 && f[1] == parent.to_string() && f[0] != "Z" {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
                .unwrap_or_default();
            out.push(Proc {
                pid,
                start: f[19].parse().unwrap_or(0),
                cmdline,
            });
        }
    }
    out
}

/// Whether `p` still runs: same pid and start time, and not a zombie
/// (an orphan nobody reaped is dead all the same).
fn alive(p: &Proc) -> bool {
    stat_fields(p.pid).is_some_and(|f| {
        f.len() > 19 && f[19].parse::<u64>().ok() == Some(p.start) && f[0] != "Z" && f[0] != "X"
    })
}

/// Waits until none of `procs` runs; panics naming those left.
fn wait_all_gone(procs: &[Proc], timeout: Duration, why: &str) {
    let deadline = Instant::now() + timeout;
    loop {
        let left: Vec<&Proc> = procs.iter().filter(|p| alive(p)).collect();
        if left.is_empty() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{why}: still running after {timeout:?}: {left:#?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A running `knowmesh launch --json`, its stderr kept and echoed.
struct Launch {
    child: Child,
    stderr: Arc<Mutex<Vec<String>>>,
    /// Says when the stderr reader has read to the end of the pipe.
    stderr_end: std::sync::mpsc::Receiver<()>,
    namespace: String,
}

impl Launch {
    fn start(test: &str, extra: &[&str], env: &[(&str, &str)]) -> Launch {
        Launch::spawn(test, extra, env, false)
    }

    /// [`Launch::start`], the launcher leading a process group of its own
    /// (as under `timeout`, a shell's job control or a process manager).
    fn start_in_group(test: &str) -> Launch {
        Launch::spawn(test, &[], &[], true)
    }

    fn spawn(test: &str, extra: &[&str], env: &[(&str, &str)], group: bool) -> Launch {
        let namespace = unique_namespace(test);
        let mut cmd = Command::new(BIN);
        if group {
            std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        }
        let mut child = cmd
            .args([
                "launch",
                "--agents",
                "2",
                "--json",
                "--namespace",
                &namespace,
            ])
            .args(LONG_RUN)
            .args(extra)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn knowmesh launch");
        let err = child.stderr.take().unwrap();
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let kept = stderr.clone();
        let tag = test.to_string();
        let (end_tx, stderr_end) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{tag}] {line}");
                kept.lock().unwrap().push(line);
            }
            let _ = end_tx.send(());
        });
        Launch {
            child,
            stderr,
            stderr_end,
            namespace,
        }
    }

    /// Waits until the launcher runs `agents` agents (and `routers`
    /// routers) and every agent publishes its status: up, with its signal
    /// handlers in place. Returns the children.
    fn wait_up(&mut self, agents: usize, routers: usize, timeout: Duration) -> Vec<Proc> {
        let deadline = Instant::now() + timeout;
        let pid = self.child.id();
        let procs = loop {
            let procs = children(pid);
            let n_agents = procs.iter().filter(|p| is_agent(p)).count();
            let n_routers = procs
                .iter()
                .filter(|p| p.cmdline.contains("zenohd"))
                .count();
            if n_agents == agents && n_routers == routers {
                break procs;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!(
                    "the launcher exited at start ({status}): {:?}",
                    self.stderr.lock().unwrap()
                );
            }
            assert!(
                Instant::now() < deadline,
                "the launcher did not start {agents} agents and {routers} routers within {timeout:?}: {procs:#?}"
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        // Join the fleet where the first agent (mesh) or router (routed) listens.
        let (mode, endpoint) = match procs.iter().find(|p| p.cmdline.contains("zenohd")) {
            Some(router) => ("client", flag(&router.cmdline, "-l")),
            None => (
                "peer",
                procs
                    .iter()
                    .filter(|p| is_agent(p))
                    .find_map(|p| flag(&p.cmdline, "-l")),
            ),
        };
        let endpoint = endpoint.expect("a listen endpoint on a child's command line");
        let mut watch = StatusWatch::join(mesh::ZenohArgs {
            namespace: Some(self.namespace.clone()),
            connect: vec![endpoint],
            mode: Some(mode.into()),
            no_multicast_scouting: true,
            ..Default::default()
        });
        let ids: Vec<String> = (1..=agents).map(|i| format!("r{i}")).collect();
        watch.wait(
            "every agent of the launch publishes its status",
            deadline.saturating_duration_since(Instant::now()),
            |latest| ids.iter().all(|id| latest.contains_key(id)),
        );
        procs
    }

    fn signal(&self, sig: i32) {
        signal(&self.child, sig);
    }

    /// Waits for the launcher to exit; its status and its JSON summary (if any).
    fn finish(mut self, timeout: Duration) -> (ExitStatus, Option<serde_json::Value>, String) {
        let status = wait_child(&mut self.child, timeout);
        let mut out = String::new();
        if let Some(mut o) = self.child.stdout.take() {
            use std::io::Read;
            let _ = o.read_to_string(&mut out);
        }
        // The stderr reader reads to the end of the pipe (closed once the
        // launcher and everything it started have exited).
        let ended = self
            .stderr_end
            .recv_timeout(Duration::from_secs(20))
            .is_ok();
        let err = self.stderr.lock().unwrap().join("\n");
        assert!(
            ended,
            "the launcher's stderr was still open 20 s after it exited ({status}); read so far: {err}"
        );
        (status, serde_json::from_str(out.trim()).ok(), err)
    }
}

fn is_agent(p: &Proc) -> bool {
    p.cmdline.contains(" agent ")
}

/// The value after `name` on a command line.
fn flag(cmdline: &str, name: &str) -> Option<String> {
    let words: Vec<&str> = cmdline.split_whitespace().collect();
    words
        .iter()
        .position(|w| *w == name)
        .and_then(|i| words.get(i + 1))
        .map(|s| s.to_string())
}

/// A stop signal: every agent flushes and exits, the launcher reports
/// each one's exit line and exits with the fleet's status (0), and its
/// temporary data directory is gone.
fn stops_cleanly_on(test: &str, sig: i32, sig_name: &str) {
    stops_cleanly(Launch::start(test, &[], &[]), |l| l.signal(sig), sig_name);
}

fn stops_cleanly(mut launch: Launch, send: impl FnOnce(&Launch), sig_name: &str) {
    let pid = launch.child.id();
    let procs = launch.wait_up(2, 0, Duration::from_secs(90));
    send(&launch);
    let (status, summary, stderr) = launch.finish(Duration::from_secs(60));
    wait_all_gone(
        &procs,
        Duration::from_secs(10),
        "agents after the launcher exited",
    );
    assert_eq!(
        status.code(),
        Some(0),
        "the launcher exits with the fleet's status after {sig_name} ({status}): {stderr}"
    );
    assert!(
        stderr.contains(&format!("{sig_name}: stopping the fleet")),
        "{stderr}"
    );
    assert!(
        stderr.contains("2 of 2 agents flushed and exited cleanly"),
        "{stderr}"
    );
    let summary = summary.unwrap_or_else(|| panic!("no JSON summary; stderr: {stderr}"));
    assert_eq!(summary["stopped_by"], sig_name, "{summary}");
    let agents = summary["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 2, "{summary}");
    for a in agents {
        // Its exit line came: it stopped through its own shutdown.
        assert_eq!(a["tasks_total"], 1000, "{a}");
        assert!(a["tasks_done"].as_u64().unwrap() < 1000, "{a}");
    }
    // Its data dirs (knowmesh-launch-<pid>-<nonce> in the temp dir) are gone.
    let prefix = format!("knowmesh-launch-{pid}-");
    let left: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "{left:?} outlived the launch");
}

#[test]
fn launch_stops_its_fleet_cleanly_on_sigterm() {
    stops_cleanly_on("launch_sigterm", libc::SIGTERM, "SIGTERM");
}

#[test]
fn launch_stops_its_fleet_cleanly_on_sigint() {
    stops_cleanly_on("launch_sigint", libc::SIGINT, "SIGINT");
}

#[test]
fn launch_stops_its_fleet_cleanly_on_sighup() {
    stops_cleanly_on("launch_sighup", libc::SIGHUP, "SIGHUP");
}

/// One request delivered twice, as GNU `timeout` delivers it (to the
/// launcher, then to its whole process group): a clean stop, not the
/// second signal that kills the fleet. The agents are in groups of their
/// own, so the group's signal reaches the launcher only.
#[test]
fn a_stop_request_sent_to_the_launcher_and_its_group_stops_the_fleet_once() {
    let launch = Launch::start_in_group("launch_group_sigterm");
    stops_cleanly(
        launch,
        |l| {
            let pid = l.child.id() as i32;
            // SAFETY: kill(2) on our child and on the group it leads.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
                libc::kill(-pid, libc::SIGTERM);
            }
        },
        "SIGTERM",
    );
}

#[test]
fn a_launcher_killed_outright_leaves_no_agent_behind() {
    let data = tempfile::tempdir().unwrap();
    let root = data.path().display().to_string();
    let mut launch = Launch::start("launch_sigkill", &["--data-root", &root], &[]);
    let procs = launch.wait_up(2, 0, Duration::from_secs(90));
    launch.signal(libc::SIGKILL);
    let (status, _, _) = launch.finish(Duration::from_secs(10));
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&status),
        Some(libc::SIGKILL)
    );
    wait_all_gone(
        &procs,
        Duration::from_secs(30),
        "agents of a launcher killed by SIGKILL",
    );
}

/// A newcomer's first `launch`: no warning, from zenoh or knowmesh, on
/// stderr (nothing but the launcher's own lines).
#[test]
fn a_first_launch_prints_no_warning() {
    let out = Command::new(BIN)
        .args([
            "launch",
            "--agents",
            "4",
            "--tasks",
            "2",
            "--speedup",
            "300",
        ])
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let noise: Vec<&str> = stderr
        .lines()
        .filter(|l| {
            !(l.starts_with("launched ")
                || l.starts_with("watch them with: ")
                || l.trim_start().starts_with('r') && l.contains(" done ("))
        })
        .collect();
    assert!(noise.is_empty(), "a plain launch printed: {noise:#?}");
}

/// The routed shape: the router is stopped after the agents on SIGTERM,
/// and dies with a launcher killed outright.
#[test]
fn a_routed_launch_takes_its_router_down_on_sigterm_and_sigkill() {
    let Some(zenohd) = routers::zenohd_for("a_routed_launch_takes_its_router_down") else {
        return;
    };
    let zenohd = zenohd.display().to_string();
    for (sig, name) in [(libc::SIGTERM, "SIGTERM"), (libc::SIGKILL, "SIGKILL")] {
        let mut launch = Launch::start(
            "launch_routed_signal",
            &["--topology", "routed"],
            &[("KNOWMESH_ZENOHD", &zenohd)],
        );
        let procs = launch.wait_up(2, 1, Duration::from_secs(90));
        launch.signal(sig);
        let (status, summary, stderr) = launch.finish(Duration::from_secs(60));
        wait_all_gone(
            &procs,
            Duration::from_secs(30),
            &format!("agents and router of a routed launch after {name}"),
        );
        if sig == libc::SIGTERM {
            assert_eq!(status.code(), Some(0), "{stderr}");
            assert_eq!(summary.unwrap()["stopped_by"], name);
        }
    }
}
