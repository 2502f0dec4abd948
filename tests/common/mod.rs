//! Helpers for multi-process tests: spawn real `knowmesh` agents on free
//! loopback ports, in a unique zenoh namespace, and read their JSON events.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub mod routers;
pub mod standin;

pub const BIN: &str = env!("CARGO_BIN_EXE_knowmesh");

/// Whether this runs under CI: `CI` set to anything but empty, `0`,
/// `false` or `no` (CI services set `true`, `1` or their name).
pub fn under_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| {
        let v = v.trim().to_ascii_lowercase();
        !(v.is_empty() || v == "0" || v == "false" || v == "no")
    })
}

/// A test's prerequisite is missing: under `CI=true` that fails the test,
/// elsewhere the test is skipped, loudly.
pub fn prerequisite_missing(test: &str, what: &str) {
    if under_ci() {
        panic!("{test}: prerequisite missing under CI=true: {what}");
    }
    // Straight to the process's stderr: libtest captures `eprintln!` of a
    // passing test, which would make the skip silent.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED {test}: prerequisite missing: {what}"
    );
}

/// Environment that moves a process's wall clock by `offset` (e.g. "+1.5s")
/// with libfaketime (Debian's `faketime`), its monotonic clock untouched;
/// `None` (the prerequisite reported) when libfaketime is not installed.
pub fn faketime_env(test: &str, offset: &str) -> Option<Vec<(String, String)>> {
    let lib = [
        "/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1",
        "/usr/lib/aarch64-linux-gnu/faketime/libfaketimeMT.so.1",
        "/usr/lib/faketime/libfaketimeMT.so.1",
    ]
    .into_iter()
    .find(|p| Path::new(p).is_file());
    let Some(lib) = lib else {
        prerequisite_missing(test, "libfaketime (Debian's `faketime` package)");
        return None;
    };
    Some(vec![
        ("LD_PRELOAD".into(), lib.into()),
        ("FAKETIME".into(), offset.into()),
        ("FAKETIME_DONT_FAKE_MONOTONIC".into(), "1".into()),
    ])
}

/// Runs `ip` (iproute2) for the network-namespace tests; panics with its
/// stderr when it fails.
pub fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `n` free loopback ports: the one source of ports of every test, from
/// `mesh::ports::listen_ports` as `knowmesh launch` chooses them (below the
/// kernel's ephemeral range, so an outgoing connection cannot take one
/// before its process listens), each reserved for this test process by a
/// lock file: never handed out twice on this host while it runs, in this
/// test binary or another knowmesh process.
pub fn ports(n: usize) -> Vec<u16> {
    mesh::ports::listen_ports(n).expect("free loopback ports")
}

/// One of [`ports`].
pub fn free_port() -> u16 {
    ports(1)[0]
}

/// A namespace no other test uses.
pub fn unique_namespace(test: &str) -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    format!(
        "knowmesh/test-{test}-{}-{}",
        std::process::id(),
        t % 1_000_000_000
    )
}

pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// A fleet under test: shared namespace, epoch, data root and seed port.
pub struct Fleet {
    pub namespace: String,
    pub epoch: u64,
    pub root: tempfile::TempDir,
    pub seed_port: u16,
    pub agents: Vec<Agent>,
}

pub struct Agent {
    pub id: String,
    pub port: u16,
    pub child: Child,
    pub events: mpsc::Receiver<serde_json::Value>,
    pub seen: Vec<serde_json::Value>,
}

impl Fleet {
    pub fn new(test: &str) -> Fleet {
        Fleet {
            namespace: unique_namespace(test),
            epoch: unix_now_ns(),
            root: tempfile::tempdir().unwrap(),
            seed_port: free_port(),
            agents: Vec::new(),
        }
    }

    pub fn data_dir(&self, id: &str) -> PathBuf {
        self.root.path().join(id)
    }

    /// Starts agent `id` with extra flags; the first agent listens on the seed port.
    pub fn spawn(&mut self, id: &str, extra: &[&str]) -> usize {
        let port =
            if self.agents.is_empty() && !self.agents.iter().any(|a| a.port == self.seed_port) {
                self.seed_port
            } else {
                free_port()
            };
        let port = if self.agents.iter().any(|a| a.port == port) {
            free_port()
        } else {
            port
        };
        let mut cmd = Command::new(BIN);
        cmd.args([
            "agent",
            "--id",
            id,
            "--epoch",
            &self.epoch.to_string(),
            "--namespace",
            &self.namespace,
        ])
        .arg("--data-dir")
        .arg(self.data_dir(id))
        .args([
            "-l",
            &format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting",
        ]);
        if port != self.seed_port {
            cmd.args(["-e", &format!("tcp/127.0.0.1:{}", self.seed_port)]);
        }
        cmd.args(extra);
        self.attach(id, port, cmd)
    }

    /// Spawns a prepared `knowmesh agent` command as agent `id` (listening on
    /// `port`), reading its JSON events and tagging its stderr.
    pub fn attach(&mut self, id: &str, port: u16, mut cmd: Command) -> usize {
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .stdin(Stdio::null());
        let mut child = cmd.spawn().expect("spawn knowmesh agent");
        let out = child.stdout.take().unwrap();
        let err = child.stderr.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                    let _ = tx.send(v);
                }
            }
        });
        let tag = id.to_string();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{tag}] {line}");
            }
        });
        self.agents.push(Agent {
            id: id.to_string(),
            port,
            child,
            events: rx,
            seen: Vec::new(),
        });
        self.agents.len() - 1
    }

    /// Waits until agent `i` printed an event named `event`; returns it.
    pub fn wait_event(&mut self, i: usize, event: &str, timeout: Duration) -> serde_json::Value {
        let a = &mut self.agents[i];
        if let Some(v) = a.seen.iter().find(|v| v["event"] == event) {
            return v.clone();
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match a.events.recv_timeout(left) {
                Ok(v) => {
                    a.seen.push(v.clone());
                    if v["event"] == event {
                        return v;
                    }
                }
                Err(_) => panic!(
                    "agent {} printed no {event:?} event within {timeout:?} (seen: {:?})",
                    a.id, a.seen
                ),
            }
        }
    }

    /// Moves every event agent `i` has printed and the reader has read so
    /// far into its `seen`.
    pub fn drain_events(&mut self, i: usize) {
        let a = &mut self.agents[i];
        while let Ok(v) = a.events.try_recv() {
            a.seen.push(v);
        }
    }

    /// The observations agent `i` logged (`--log-observations`) among its
    /// events read so far, as (robot, seq).
    pub fn logged(&self, i: usize) -> Held {
        self.agents[i]
            .seen
            .iter()
            .filter(|v| v["event"] == "observation")
            .map(|v| {
                (
                    v["robot"].as_str().expect("robot").to_string(),
                    v["seq"].as_u64().expect("seq"),
                )
            })
            .collect()
    }

    /// SIGTERM agent `i`, wait for its exit event and a zero exit status.
    pub fn stop(&mut self, i: usize) -> serde_json::Value {
        signal(&self.agents[i].child, libc::SIGTERM);
        let v = self.wait_event(i, "exit", Duration::from_secs(20));
        let status = wait_child(&mut self.agents[i].child, Duration::from_secs(20));
        assert!(
            status.success(),
            "agent {} exited with {status}",
            self.agents[i].id
        );
        v
    }

    /// SIGKILL agent `i`.
    pub fn kill(&mut self, i: usize) {
        signal(&self.agents[i].child, libc::SIGKILL);
        let _ = wait_child(&mut self.agents[i].child, Duration::from_secs(10));
    }

    /// Zenoh flags that join this fleet (for `knowmesh query`).
    pub fn client_flags(&self) -> Vec<String> {
        vec![
            "--namespace".into(),
            self.namespace.clone(),
            "-e".into(),
            format!("tcp/127.0.0.1:{}", self.seed_port),
            "-l".into(),
            "tcp/127.0.0.1:0".into(),
            "--no-multicast-scouting".into(),
        ]
    }

    /// `knowmesh query <selector> --json` against the fleet: observations as JSON.
    pub fn query(&self, selector: &str) -> Vec<serde_json::Value> {
        let out = Command::new(BIN)
            .args([
                "query",
                selector,
                "--json",
                "--settle",
                "1.5",
                "--timeout",
                "3",
            ])
            .args(self.client_flags())
            .output()
            .expect("run knowmesh query");
        assert!(
            out.status.success(),
            "knowmesh query failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        for a in &mut self.agents {
            let _ = a.child.kill();
            let _ = a.child.wait();
        }
    }
}

pub fn signal(child: &Child, sig: i32) {
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

pub fn wait_child(child: &mut Child, timeout: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

/// Observations by (robot, seq): what an agent holds, what robots made.
pub type Held = std::collections::BTreeSet<(String, u64)>;

/// A SPARQL SELECT of every observation in an agent's store (its ontology
/// on `agent/<id>/onto`), as robot and seq.
pub const HELD_SPARQL: &str = "PREFIX km: <https://knowmesh.dev/ontology#> \
     PREFIX rdfs: <http://www.w3.org/2000/01/rdf-schema#> \
     SELECT ?robot ?seq WHERE { ?o a km:Observation ; km:byRobot ?r ; km:seq ?seq . \
     ?r rdfs:label ?robot }";

/// The (robot, seq) rows of [`HELD_SPARQL`]'s SPARQL results JSON.
pub fn parse_held(json: &str) -> Held {
    let v: serde_json::Value = serde_json::from_str(json.trim())
        .unwrap_or_else(|e| panic!("SPARQL results JSON: {e}: {json}"));
    v["results"]["bindings"]
        .as_array()
        .unwrap_or_else(|| panic!("no bindings in {v}"))
        .iter()
        .map(|b| {
            (
                b["robot"]["value"].as_str().expect("robot").to_string(),
                b["seq"]["value"]
                    .as_str()
                    .and_then(|s| s.parse().ok())
                    .expect("seq"),
            )
        })
        .collect()
}

/// What agent `id` holds, asked through `mesh` (a session of the fleet).
pub async fn held_by(mesh: &mesh::Mesh, id: &str) -> Held {
    let answer = mesh
        .ask_text(
            &protocol::keys::onto_key(id),
            Some(HELD_SPARQL.to_string()),
            Duration::from_secs(5),
        )
        .await
        .unwrap_or_else(|e| panic!("asking {id} what it holds: {e}"))
        .unwrap_or_else(|e| panic!("{id} did not say what it holds: {e}"));
    parse_held(&answer)
}

/// `robot`'s observations 1..=n.
pub fn seqs(robot: &str, n: u64) -> Held {
    (1..=n).map(|s| (robot.to_string(), s)).collect()
}

/// The members of `held` made by one of `robots`.
pub fn of_robots(held: &Held, robots: &[&str]) -> Held {
    held.iter()
        .filter(|(r, _)| robots.contains(&r.as_str()))
        .cloned()
        .collect()
}

/// The agents' `agent/<id>/status` as a zenoh session of the test sees
/// them: what tests wait on instead of sleeping.
pub struct StatusWatch {
    rt: tokio::runtime::Runtime,
    mesh: Option<mesh::Mesh>,
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    /// The newest status of each agent.
    pub latest: std::collections::BTreeMap<String, serde_json::Value>,
}

impl StatusWatch {
    /// Joins the fleet (namespace and seed port) as a passive session.
    pub fn new(fleet: &Fleet) -> StatusWatch {
        StatusWatch::join(mesh::ZenohArgs {
            namespace: Some(fleet.namespace.clone()),
            connect: vec![format!("tcp/127.0.0.1:{}", fleet.seed_port)],
            no_multicast_scouting: true,
            ..Default::default()
        })
    }

    /// Joins with these zenoh flags (e.g. a secure fleet member's config).
    pub fn join(args: mesh::ZenohArgs) -> StatusWatch {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let mesh = rt
            .block_on(mesh::Mesh::open(args.to_config().unwrap()))
            .unwrap();
        let sub = rt
            .block_on(mesh.subscribe(protocol::keys::STATUS_ALL))
            .unwrap();
        StatusWatch {
            rt,
            mesh: Some(mesh),
            sub,
            latest: Default::default(),
        }
    }

    /// Reads statuses until `done(&latest)` holds, or panics after `timeout`
    /// naming what was wanted and the last statuses.
    pub fn wait(
        &mut self,
        what: &str,
        timeout: Duration,
        mut done: impl FnMut(&std::collections::BTreeMap<String, serde_json::Value>) -> bool,
    ) {
        let deadline = Instant::now() + timeout;
        loop {
            while let Ok(Some(s)) = self.sub.try_recv() {
                if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&s.payload().to_bytes())
                {
                    if let Some(id) = v["id"].as_str() {
                        self.latest.insert(id.to_string(), v);
                    }
                }
            }
            if done(&self.latest) {
                return;
            }
            let last: std::collections::BTreeMap<&String, serde_json::Value> = self
                .latest
                .iter()
                .map(|(k, v)| {
                    let mut seen = serde_json::json!({
                        "stored": v["stored"], "rejects": v["rejects"], "counters": v["counters"],
                    });
                    if let Some(l) = v.get("robot_link").filter(|l| !l.is_null()) {
                        // A nav2 agent: what its link learned, cut and lost.
                        seen["link"] = serde_json::json!({
                            "learned": l["learned"], "cut": l["cut"],
                            "feedback_lost": l["feedback_lost"],
                        });
                    }
                    (k, seen)
                })
                .collect();
            assert!(
                Instant::now() < deadline,
                "{what}: not within {timeout:?}; stored, rejects and counters as last reported: \
                 {last:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits until each of `ids` has reported `k` more statuses from now.
    pub fn wait_reports(&mut self, ids: &[&str], k: usize, timeout: Duration) {
        let mut seen: std::collections::BTreeMap<String, usize> = Default::default();
        let deadline = Instant::now() + timeout;
        while !ids
            .iter()
            .all(|id| seen.get(*id).copied().unwrap_or(0) >= k)
        {
            while let Ok(Some(s)) = self.sub.try_recv() {
                if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&s.payload().to_bytes())
                {
                    if let Some(id) = v["id"].as_str() {
                        *seen.entry(id.to_string()).or_default() += 1;
                        self.latest.insert(id.to_string(), v);
                    }
                }
            }
            assert!(
                Instant::now() < deadline,
                "{ids:?}: not {k} statuses each within {timeout:?}: {seen:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits until each of `ids` reports `stored == n`.
    pub fn wait_stored(&mut self, ids: &[&str], n: u64, timeout: Duration) {
        self.wait(&format!("{ids:?} each store {n}"), timeout, |latest| {
            ids.iter()
                .all(|id| latest.get(*id).and_then(|v| v["stored"].as_u64()) == Some(n))
        });
    }
}

impl Drop for StatusWatch {
    fn drop(&mut self) {
        if let Some(m) = self.mesh.take() {
            self.rt.block_on(m.close(Duration::from_secs(2)));
        }
    }
}

/// A child process printing JSON lines (e.g. `knowmesh monitor --json`),
/// read in the background; killed when dropped.
pub struct JsonLines {
    pub child: Child,
    lines: mpsc::Receiver<serde_json::Value>,
    /// Every line read so far.
    pub seen: Vec<serde_json::Value>,
}

impl JsonLines {
    /// Spawns `cmd` with stdout piped; stderr goes to the test's, tagged.
    pub fn spawn(tag: &str, mut cmd: Command) -> JsonLines {
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .stdin(Stdio::null());
        let mut child = cmd.spawn().expect("spawn knowmesh");
        let (out, err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                    let _ = tx.send(v);
                }
            }
        });
        let tag = tag.to_string();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{tag}] {line}");
            }
        });
        JsonLines {
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Reads lines until `done(&self.seen)` holds or `timeout` passes;
    /// returns whether it held.
    pub fn read_until(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&[serde_json::Value]) -> bool,
    ) -> bool {
        let deadline = Instant::now() + timeout;
        while !done(&self.seen) {
            let left = deadline.saturating_duration_since(Instant::now());
            match self
                .lines
                .recv_timeout(left.min(Duration::from_millis(200)))
            {
                Ok(v) => self.seen.push(v),
                Err(mpsc::RecvTimeoutError::Timeout) if Instant::now() < deadline => {}
                Err(_) => return done(&self.seen),
            }
        }
        true
    }

    /// Lines whose `event` is `event`.
    pub fn events(&self, event: &str) -> Vec<&serde_json::Value> {
        self.seen.iter().filter(|v| v["event"] == event).collect()
    }
}

impl Drop for JsonLines {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
