//! Route-server stand-ins (tests/nav2/CONTROL.md) and `knowmesh nav2`
//! agents beside them, for the Nav2 tests.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::{signal, wait_child, workspace_root, Fleet, BIN};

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

/// How late, in wall seconds, a ROS message may reach its agent on a
/// loaded 2-core host (DDS, the bridge, zenoh, a Python stand-in and the
/// agent sharing two cores with a build): what an edge timed by arrival
/// may be off by, at each end.
pub const ARRIVAL_DELAY_S: f64 = 0.25;

/// Edge ids of a Nav2 graph shipped with the project (one cost each).
pub fn graph_edge_ids(name: &str) -> std::collections::BTreeSet<u16> {
    let text = std::fs::read_to_string(nav2_graph(name)).unwrap();
    let g: Value = serde_json::from_str(&text).unwrap();
    g["features"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["properties"].get("startid").is_some())
        .map(|f| f["properties"]["id"].as_u64().unwrap() as u16)
        .collect()
}

/// An observation line's edge, as `(origin, dest)`.
pub fn edge_of(obs: &Value) -> (String, String) {
    (
        obs["origin"].as_str().unwrap().to_string(),
        obs["dest"].as_str().unwrap().to_string(),
    )
}

/// How many of `obs` are passes of `origin -> dest`.
pub fn passes_of(obs: &[Value], origin: &str, dest: &str) -> usize {
    obs.iter()
        .filter(|o| o["origin"] == origin && o["dest"] == dest)
        .count()
}

/// An edge a stand-in's robot completed in the tracker's terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Driven {
    pub edge: u64,
    pub start: u64,
    pub end: u64,
    /// From the feedback that entered it to the next one, by the
    /// stand-in's own stamps, in the agent's seconds (wall seconds times the
    /// agent's speedup).
    pub secs: f64,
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
        StandIn::fake_with(python, name, args, &[])
    }

    /// [`Self::fake`] with environment variables set (libfaketime's, to
    /// move the robot's clock).
    pub fn fake_with(
        python: &Path,
        name: &str,
        args: &[String],
        env: &[(String, String)],
    ) -> StandIn {
        let script = workspace_root().join("tests/nav2/fake_route_server.py");
        let mut cmd = Command::new(python);
        cmd.arg(script).args(args);
        cmd.envs(env.iter().map(|(k, v)| (k, v)));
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

    /// The edge ids the scorer holds closed.
    pub fn closed(&mut self) -> std::collections::BTreeSet<u16> {
        let r = self.cmd(json!({"cmd": "costs"}));
        r["closed"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_u64())
                    .map(|v| v as u16)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Polls the closed edge ids until `pred` holds; panics naming what it
    /// saw at `timeout`. Returns how long it took.
    pub fn closed_until(
        &mut self,
        what: &str,
        timeout: Duration,
        mut pred: impl FnMut(&std::collections::BTreeSet<u16>) -> bool,
    ) -> Duration {
        let start = Instant::now();
        loop {
            let c = self.closed();
            if pred(&c) {
                return start.elapsed();
            }
            assert!(
                start.elapsed() < timeout,
                "{}: {what}: not within {timeout:?}; closed: {c:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Polls the costs until `pred` holds; returns them. Fails the test at
    /// `timeout`, naming `what` and the costs it saw.
    pub fn costs_until(
        &mut self,
        what: &str,
        timeout: Duration,
        mut pred: impl FnMut(&std::collections::BTreeMap<u16, f64>) -> bool,
    ) -> std::collections::BTreeMap<u16, f64> {
        let deadline = Instant::now() + timeout;
        loop {
            let c = self.costs();
            if pred(&c) {
                return c;
            }
            assert!(
                Instant::now() < deadline,
                "{}: {what}: not within {timeout:?}; the costs held: {c:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Reads every event that has arrived, without waiting.
    pub fn drain(&mut self) {
        while let Ok(v) = self.events.try_recv() {
            self.seen.push(v);
        }
    }

    /// Whether goal `goal_id` ended (among the events read so far).
    pub fn goal_ended(&self, goal_id: &str) -> bool {
        self.seen
            .iter()
            .any(|v| v["event"] == "goal_done" && v["goal_id"] == goal_id)
    }

    /// The edges goal `goal_id` completed in the tracker's terms: between
    /// the feedback that entered it and the next one, neither a reroute, as
    /// the stand-in stamped them, times `speedup` (the agent's clock).
    pub fn tracker_times(&self, goal_id: &str, speedup: f64) -> Vec<Driven> {
        let fb: Vec<&Value> = self
            .events("feedback")
            .into_iter()
            .filter(|v| v["goal_id"] == goal_id)
            .collect();
        let u = |v: &Value, k: &str| v[k].as_u64().unwrap();
        fb.windows(2)
            .filter(|w| w[0]["rerouted"] == false && w[1]["rerouted"] == false)
            .filter(|w| !(u(w[0], "edge") == 0 && u(w[0], "next") == 0))
            .map(|w| Driven {
                edge: u(w[0], "edge"),
                start: u(w[0], "last"),
                end: u(w[0], "next"),
                secs: (u(w[1], "stamp_ns") - u(w[0], "stamp_ns")) as f64 * speedup / 1e9,
            })
            .collect()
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

/// A `knowmesh nav2` process, its stdout lines stamped as they arrive.
pub struct Nav2Agent {
    pub id: String,
    pub child: Child,
    lines: mpsc::Receiver<(Instant, Value)>,
    /// Every line read so far, with when it arrived.
    pub seen: Vec<(Instant, Value)>,
    /// Its stderr, line by line.
    pub log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Nav2Agent {
    /// `knowmesh nav2 --id <id>` in `fleet`, its ROS session to `ros_port`
    /// (namespace `/<id>`), listening on `mesh_port` (the fleet's seed, or
    /// connecting to it), at `speedup` (1: real time, as deployed; more for
    /// a stand-in that drives faster, with the fleet's epoch), on the depot
    /// graph unless `extra`
    /// names one, logging its observations.
    pub fn spawn(
        fleet: &Fleet,
        id: &str,
        ros_port: u16,
        mesh_port: u16,
        speedup: f64,
        extra: &[&str],
    ) -> Nav2Agent {
        Nav2Agent::spawn_with(fleet, id, ros_port, mesh_port, speedup, extra, &[])
    }

    /// [`Self::spawn`] with environment variables set (libfaketime's, to
    /// move its clock).
    pub fn spawn_with(
        fleet: &Fleet,
        id: &str,
        ros_port: u16,
        mesh_port: u16,
        speedup: f64,
        extra: &[&str],
        env: &[(String, String)],
    ) -> Nav2Agent {
        let mut args: Vec<String> = vec![
            "--id".into(),
            id.into(),
            "--ros-connect".into(),
            format!("tcp/127.0.0.1:{ros_port}"),
            "--ros-namespace".into(),
            format!("/{id}"),
            "--namespace".into(),
            fleet.namespace.clone(),
            "--data-dir".into(),
            fleet.data_dir(id).display().to_string(),
            "-l".into(),
            format!("tcp/127.0.0.1:{mesh_port}"),
            "--no-multicast-scouting".into(),
            "--log-observations".into(),
        ];
        if mesh_port != fleet.seed_port {
            args.extend(["-e".into(), format!("tcp/127.0.0.1:{}", fleet.seed_port)]);
        }
        if speedup != 1.0 {
            // A stand-in driving faster than real time; real time (UNIX
            // time, no epoch) is what a real robot's agent runs.
            args.extend([
                "--speedup".into(),
                speedup.to_string(),
                "--epoch".into(),
                fleet.epoch.to_string(),
            ]);
        }
        if !extra.contains(&"--graph") {
            args.extend([
                "--graph".into(),
                nav2_graph("depot_graph.geojson").display().to_string(),
            ]);
        }
        args.extend(extra.iter().map(|s| s.to_string()));
        let mut cmd = nav2_command(&args);
        cmd.envs(env.iter().map(|(k, v)| (k, v)));
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .stdin(Stdio::null());
        let mut child = cmd.spawn().expect("start knowmesh nav2");
        let (out, err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    let _ = tx.send((Instant::now(), v));
                }
            }
        });
        let tag = id.to_string();
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let l = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{tag}] {line}");
                l.lock().unwrap().push(line);
            }
        });
        Nav2Agent {
            id: id.into(),
            child,
            lines: rx,
            seen: Vec::new(),
            log,
        }
    }

    /// Reads lines until `pred` accepts one (from the start); returns it
    /// with when it arrived.
    pub fn wait(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&Value) -> bool,
    ) -> (Instant, Value) {
        if let Some(hit) = self.seen.iter().find(|(_, v)| pred(v)) {
            return hit.clone();
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if pred(&line.1) {
                        return line;
                    }
                }
                Err(_) => panic!(
                    "{}: no matching line within {timeout:?}; seen: {:?}",
                    self.id,
                    self.seen.iter().map(|(_, v)| v).collect::<Vec<_>>()
                ),
            }
        }
    }

    /// Polls the observations until `pred` holds: `Ok` with them, or `Err`
    /// with what arrived by `timeout` (for a caller that adds context).
    pub fn try_observations_until(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&[Value]) -> bool,
    ) -> Result<Vec<Value>, Vec<Value>> {
        let deadline = Instant::now() + timeout;
        loop {
            let o = self.observations();
            if pred(&o) {
                return Ok(o);
            }
            if Instant::now() > deadline {
                return Err(o);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Polls the observations until `pred` holds; returns them. Fails the
    /// test at `timeout`, naming `what` and what arrived.
    pub fn observations_until(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl FnMut(&[Value]) -> bool,
    ) -> Vec<Value> {
        self.try_observations_until(timeout, pred)
            .unwrap_or_else(|o| panic!("{what}: not within {timeout:?}; observations: {o:?}"))
    }

    /// When the first line `pred` accepts arrived.
    pub fn arrived(&self, mut pred: impl FnMut(&Value) -> bool) -> Option<Instant> {
        self.seen.iter().find(|(_, v)| pred(v)).map(|(t, _)| *t)
    }

    /// Its observations once `more` beyond the first `had` are recorded (a
    /// goal's completed edges, so that a pass of any of them would be among
    /// them). Fails the test after 30 s, naming `what`.
    pub fn observations_beyond(&mut self, what: &str, had: usize, more: usize) -> Vec<Value> {
        self.observations_until(what, Duration::from_secs(30), |o| o.len() >= had + more)
    }

    /// Its observations so far (without waiting).
    pub fn observations(&mut self) -> Vec<Value> {
        while let Ok(line) = self.lines.try_recv() {
            self.seen.push(line);
        }
        self.seen
            .iter()
            .filter(|(_, v)| v["event"] == "observation")
            .map(|(_, v)| v.clone())
            .collect()
    }

    pub fn stop(&mut self) -> Value {
        signal(&self.child, libc::SIGTERM);
        let (_, exit) = self.wait(Duration::from_secs(30), |v| v["event"] == "exit");
        let status = wait_child(&mut self.child, Duration::from_secs(20));
        assert!(status.success(), "{} exited with {status}", self.id);
        exit
    }
}

impl Drop for Nav2Agent {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
