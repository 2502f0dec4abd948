//! Route-server stand-ins (tests/nav2/CONTROL.md) and `knowmesh nav2`
//! agents beside them, for the Nav2 tests.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::{workspace_root, BIN};

/// The Python that runs the stand-ins: `KNOWMESH_NAV2_PYTHON`, else the CI
/// venv, else `python3`, if it has `zenoh` and `rosbags`. Missing: fails the
/// test under `CI=true`, else skips it loudly (returns `None`).
pub fn python(test: &str) -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("KNOWMESH_NAV2_PYTHON").map(PathBuf::from),
        Some(PathBuf::from(
            "/root/.cache/knowmesh-ci/nav2-venv/bin/python",
        )),
        Some(PathBuf::from("python3")),
    ];
    for p in candidates.into_iter().flatten() {
        let ok = Command::new(&p)
            .args(["-c", "import zenoh, rosbags"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            return Some(p);
        }
    }
    super::prerequisite_missing(
        test,
        "a Python with eclipse-zenoh and rosbags (tests/nav2/setup-venv.sh DIR, then \
         KNOWMESH_NAV2_PYTHON=DIR/bin/python)",
    );
    None
}

/// A Nav2 graph shipped with the project's data.
pub fn nav2_graph(name: &str) -> PathBuf {
    workspace_root().join("../shared/data/nav2").join(name)
}

/// A route-server stand-in process, driven through its stdin.
pub struct StandIn {
    pub name: String,
    child: Child,
    stdin: ChildStdin,
    events: mpsc::Receiver<Value>,
    /// Every event read so far, in order.
    pub seen: Vec<Value>,
}

impl StandIn {
    /// Starts `tests/nav2/fake_route_server.py` with `args` (see CONTROL.md)
    /// and waits for its `ready` event.
    pub fn fake(python: &Path, name: &str, args: &[String]) -> StandIn {
        let script = workspace_root().join("tests/nav2/fake_route_server.py");
        let mut cmd = Command::new(python);
        cmd.arg(script).args(args);
        StandIn::spawn(name, cmd)
    }

    /// Starts a prepared stand-in command and waits for `ready`.
    pub fn spawn(name: &str, mut cmd: Command) -> StandIn {
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("start the route-server stand-in");
        let stdin = child.stdin.take().unwrap();
        let (out, err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    let _ = tx.send(v);
                }
            }
        });
        let tag = name.to_string();
        let verbose = std::env::var_os("KNOWMESH_TEST_STANDIN_LOG").is_some();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if verbose {
                    eprintln!("[{tag}] {line}");
                }
            }
        });
        let mut s = StandIn {
            name: name.to_string(),
            child,
            stdin,
            events: rx,
            seen: Vec::new(),
        };
        s.wait(Duration::from_secs(60), |v| v["event"] == "ready");
        s
    }

    fn next(&mut self, deadline: Instant) -> Option<Value> {
        let left = deadline.saturating_duration_since(Instant::now());
        let v = self.events.recv_timeout(left).ok()?;
        self.seen.push(v.clone());
        Some(v)
    }

    /// Waits for an event (from now on) that `pred` accepts; panics naming
    /// what was seen when none comes within `timeout`.
    pub fn wait(&mut self, timeout: Duration, mut pred: impl FnMut(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            match self.next(deadline) {
                Some(v) if pred(&v) => return v,
                Some(_) => {}
                None => panic!(
                    "{}: no matching event within {timeout:?}; last events: {:?}",
                    self.name,
                    &self.seen[self.seen.len().saturating_sub(8)..]
                ),
            }
        }
    }

    /// Sends one command and returns its reply (`ok` or `error`).
    pub fn cmd(&mut self, command: Value) -> Value {
        let name = command["cmd"].clone();
        writeln!(self.stdin, "{command}").expect("write to the stand-in");
        self.stdin.flush().unwrap();
        self.wait(Duration::from_secs(30), |v| {
            (v["event"] == "ok" || v["event"] == "error") && v["cmd"] == name
        })
    }

    /// The costs the scorer holds, by edge id.
    pub fn costs(&mut self) -> std::collections::BTreeMap<u16, f64> {
        let r = self.cmd(json!({"cmd": "costs"}));
        r["costs"]
            .as_object()
            .map(|m| {
                m.iter()
                    .map(|(k, v)| (k.parse().unwrap(), v.as_f64().unwrap()))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Polls the costs until `pred` holds (or `timeout`); returns them.
    pub fn costs_until(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&std::collections::BTreeMap<u16, f64>) -> bool,
    ) -> std::collections::BTreeMap<u16, f64> {
        let deadline = Instant::now() + timeout;
        loop {
            let c = self.costs();
            if pred(&c) || Instant::now() > deadline {
                return c;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Events named `event` seen so far.
    pub fn events(&self, event: &str) -> Vec<&Value> {
        self.seen.iter().filter(|v| v["event"] == event).collect()
    }

    /// Sends `navigate` to `goal` (from `start`, when given) and returns
    /// the route event's edges.
    pub fn navigate(&mut self, start: Option<u16>, goal: u16) -> (String, Vec<u64>) {
        let mut c = json!({"cmd": "navigate", "goal": goal});
        if let Some(s) = start {
            c["start"] = json!(s);
        }
        let ok = self.cmd(c);
        assert_eq!(ok["event"], "ok", "{}: navigate refused: {ok}", self.name);
        let goal_id = ok["goal_id"].as_str().unwrap().to_string();
        let gid = goal_id.clone();
        let route = self.wait(Duration::from_secs(30), |v| {
            v["event"] == "route" && v["goal_id"] == gid.as_str()
        });
        let edges = route["edges"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e.as_u64().unwrap())
            .collect();
        (goal_id, edges)
    }

    /// Waits until goal `goal_id` ends; returns its `goal_done` event.
    pub fn wait_goal(&mut self, goal_id: &str, timeout: Duration) -> Value {
        if let Some(v) = self
            .seen
            .iter()
            .find(|v| v["event"] == "goal_done" && v["goal_id"] == goal_id)
        {
            return v.clone();
        }
        self.wait(timeout, |v| {
            v["event"] == "goal_done" && v["goal_id"] == goal_id
        })
    }
}

impl Drop for StandIn {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "{}", json!({"cmd": "quit"}));
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `knowmesh nav2 <args>` as a command (stdout and stderr handled by the caller).
pub fn nav2_command(args: &[String]) -> Command {
    let mut cmd = Command::new(BIN);
    cmd.arg("nav2").args(args);
    cmd
}
