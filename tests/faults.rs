//! Crashes: agents killed with SIGKILL at random moments while they drive
//! and commit at a high speedup, restarted on the same data directory.
//!
//! Checks, over the whole run: every observation an agent reported as
//! committed survives its crashes (unless retention dropped it for newer
//! ones), sequence numbers never repeat (no two different observations with
//! the same `(robot, seq)`), every restart opens its store, and at the end
//! the fleet converges: every agent holds the same observations, exactly
//! the union of what the fleet knows within retention.

mod common;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::{unique_namespace, unix_now_ns, BIN};
use serde_json::Value;

/// Observations kept per edge: equal to the agent's fetch limit, so that a
/// catch-up fetch can bring back everything a peer keeps.
const KEEP: usize = 50;
const AGENTS: usize = 3;
const KILLS_PER_AGENT: usize = 17;

/// A tiny deterministic PRNG (xorshift64*), seeded from `KNOWMESH_TEST_SEED`
/// or the clock, and printed (a failure shows it: rerun with it to replay
/// the same schedule of kills).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// One observation as an agent printed it (every payload field).
#[derive(Debug, Clone)]
struct Obs {
    robot: String,
    seq: u64,
    origin: String,
    dest: String,
    started_at: u64,
    finished_at: u64,
    travel_time_s: f64,
}

impl PartialEq for Obs {
    fn eq(&self, o: &Obs) -> bool {
        // serde_json parses floats to within an ulp or so, not exactly.
        (
            &self.robot,
            self.seq,
            &self.origin,
            &self.dest,
            self.started_at,
            self.finished_at,
        ) == (
            &o.robot,
            o.seq,
            &o.origin,
            &o.dest,
            o.started_at,
            o.finished_at,
        ) && (self.travel_time_s - o.travel_time_s).abs() <= 1e-12 * self.travel_time_s.abs()
    }
}

impl Obs {
    fn from_json(v: &Value) -> Obs {
        Obs {
            robot: v["robot"].as_str().unwrap().to_string(),
            seq: v["seq"].as_u64().unwrap(),
            origin: v["origin"].as_str().unwrap().to_string(),
            dest: v["dest"].as_str().unwrap().to_string(),
            started_at: v["started_at"].as_u64().unwrap(),
            finished_at: v["finished_at"].as_u64().unwrap(),
            travel_time_s: v["travel_time_s"].as_f64().unwrap(),
        }
    }
    fn from_observation(o: &ontology::Observation) -> Obs {
        Obs {
            robot: o.robot.clone(),
            seq: o.seq,
            origin: o.origin.clone(),
            dest: o.dest.clone(),
            started_at: o.started_at,
            finished_at: o.finished_at,
            travel_time_s: o.travel_time_s,
        }
    }
}

/// (agent index, generation, event)
type Event = (usize, u32, Value);

struct Fleet {
    namespace: String,
    epoch: u64,
    root: tempfile::TempDir,
    ids: Vec<String>,
    ports: Vec<u16>,
    children: Vec<Option<Child>>,
    generation: Vec<u32>,
    tx: mpsc::Sender<Event>,
}

impl Fleet {
    fn spawn(&mut self, i: usize, tasks: usize) {
        self.generation[i] += 1;
        let gen = self.generation[i];
        let id = self.ids[i].clone();
        let mut cmd = Command::new(BIN);
        cmd.args([
            "agent",
            "--id",
            &id,
            "--epoch",
            &self.epoch.to_string(),
            "--namespace",
            &self.namespace,
        ])
        .arg("--data-dir")
        .arg(self.root.path().join(&id))
        .args([
            "-l",
            &format!("tcp/127.0.0.1:{}", self.ports[i]),
            "--no-multicast-scouting",
        ])
        .args([
            "--map",
            "map1",
            "--speedup",
            "500",
            "--tasks",
            &tasks.to_string(),
        ])
        .args([
            "--keep-per-edge",
            &KEEP.to_string(),
            "--fetch-window",
            "100000000",
            "--log-observations",
        ])
        // A killed peer's link is declared dead sooner than the 10 s default.
        .args(["--cfg", "transport/link/tx/lease:3000"]);
        for (j, p) in self.ports.iter().enumerate() {
            if j != i {
                cmd.args(["-e", &format!("tcp/127.0.0.1:{p}")]);
            }
        }
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .stdin(Stdio::null());
        let mut child = cmd.spawn().expect("spawn knowmesh agent");
        let out = child.stdout.take().unwrap();
        let err = child.stderr.take().unwrap();
        let tx = self.tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    let _ = tx.send((i, gen, v));
                }
            }
        });
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                // Warnings of a crash-restart run are expected; errors are shown.
                if line.contains("ERROR") || line.contains("error:") || line.contains("panicked") {
                    eprintln!("[{id}#{gen}] {line}");
                }
            }
        });
        self.children[i] = Some(child);
    }

    fn kill(&mut self, i: usize) {
        if let Some(mut c) = self.children[i].take() {
            unsafe { libc::kill(c.id() as i32, libc::SIGKILL) };
            let _ = c.wait();
        }
    }

    /// Fails the test if an agent exited on its own (e.g. could not open its store).
    fn assert_alive(&mut self) {
        for (i, c) in self.children.iter_mut().enumerate() {
            if let Some(c) = c {
                if let Ok(Some(status)) = c.try_wait() {
                    panic!(
                        "agent {} (generation {}) exited on its own with {status}",
                        self.ids[i], self.generation[i]
                    );
                }
            }
        }
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        for c in self.children.iter_mut().flatten() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// What the test learnt from the agents' events.
#[derive(Default)]
struct Ledger {
    /// Every committed observation, by (robot, seq).
    committed: HashMap<(String, u64), Obs>,
    /// Last seq reported per robot, to check they only grow across restarts.
    last_seq: HashMap<String, u64>,
    /// Observation events per (agent, generation).
    per_generation: HashMap<(usize, u32), u64>,
    last_commit: HashMap<usize, Instant>,
    exits: HashMap<usize, Value>,
}

impl Ledger {
    fn take(&mut self, (i, gen, v): Event) {
        match v["event"].as_str() {
            Some("observation") => {
                let o = Obs::from_json(&v);
                let key = (o.robot.clone(), o.seq);
                if let Some(prev) = self.committed.get(&key) {
                    assert_eq!(
                        prev, &o,
                        "seq {} of {} was reused for a different observation",
                        o.seq, o.robot
                    );
                }
                let last = self.last_seq.entry(o.robot.clone()).or_insert(0);
                assert!(
                    o.seq > *last,
                    "{} committed seq {} after seq {} (a restart reused a seq)",
                    o.robot,
                    o.seq,
                    *last
                );
                *last = o.seq;
                self.committed.insert(key, o);
                *self.per_generation.entry((i, gen)).or_insert(0) += 1;
                self.last_commit.insert(i, Instant::now());
            }
            Some("exit") => {
                self.exits.insert(i, v);
            }
            _ => {}
        }
    }
}

fn drain(rx: &mpsc::Receiver<Event>, ledger: &mut Ledger, wait: Duration) {
    let deadline = Instant::now() + wait;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(e) => ledger.take(e),
            Err(_) => return,
        }
    }
}

/// The union the mesh serves, through a raw session in the test process.
fn union(rt: &tokio::runtime::Runtime, mesh: &mesh::Mesh) -> BTreeMap<(String, u64), Obs> {
    rt.block_on(async {
        let params = protocol::params::FetchParams {
            limit: Some(KEEP),
            ..Default::default()
        };
        let reply = mesh
            .fetch("edge/**", &params, Duration::from_secs(5))
            .await
            .expect("fetch");
        let mut out = BTreeMap::new();
        for s in &reply.samples {
            let o = protocol::codec::decode_owned_valid(&s.payload)
                .expect("agents serve valid observations");
            let o = Obs::from_observation(&o);
            if let Some(prev) = out.get(&(o.robot.clone(), o.seq)) {
                assert_eq!(
                    prev, &o,
                    "two agents serve different observations under the same (robot, seq)"
                );
            }
            out.insert((o.robot.clone(), o.seq), o);
        }
        out
    })
}

/// Latest `stored` figure of every agent's status.
fn statuses(
    rt: &tokio::runtime::Runtime,
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    stored: &mut HashMap<String, u64>,
) {
    rt.block_on(async {
        while let Ok(Some(s)) = sub.try_recv() {
            if let Ok(v) = serde_json::from_slice::<Value>(&s.payload().to_bytes()) {
                if let (Some(id), Some(n)) = (v["id"].as_str(), v["stored"].as_u64()) {
                    stored.insert(id.to_string(), n);
                }
            }
        }
    })
}

#[test]
fn agents_killed_while_writing_lose_nothing_and_converge() {
    let seed = match std::env::var("KNOWMESH_TEST_SEED") {
        Ok(v) => v.parse::<u64>().expect("KNOWMESH_TEST_SEED is a u64") | 1,
        Err(_) => unix_now_ns() | 1,
    };
    let mut rng = Rng(seed);
    eprintln!("faults: seed {seed} (KNOWMESH_TEST_SEED={seed} replays this schedule)");
    let (tx, rx) = mpsc::channel();
    let mut fleet = Fleet {
        namespace: unique_namespace("faults"),
        epoch: unix_now_ns(),
        root: tempfile::tempdir().unwrap(),
        ids: (1..=AGENTS).map(|i| format!("r{i}")).collect(),
        ports: common::ports(AGENTS),
        children: (0..AGENTS).map(|_| None).collect(),
        generation: vec![0; AGENTS],
        tx,
    };
    let mut ledger = Ledger::default();
    // Many tasks: the robots never finish while the chaos lasts.
    for i in 0..AGENTS {
        fleet.spawn(i, 100_000);
    }

    let started = Instant::now();
    let mut kills = 0;
    // Kills within 100 ms of the victim's last commit: while it commits
    // (every few tens of ms at this speedup), not while it idles.
    let mut kills_while_writing = 0;
    let mut remaining: Vec<usize> = (0..AGENTS)
        .flat_map(|i| std::iter::repeat_n(i, KILLS_PER_AGENT))
        .collect();
    while !remaining.is_empty() {
        let victim = remaining.swap_remove(rng.below(remaining.len() as u64) as usize);
        let gen = fleet.generation[victim];
        // Wait until the victim is writing (it committed in this generation), ...
        let deadline = Instant::now() + Duration::from_secs(60);
        while ledger
            .per_generation
            .get(&(victim, gen))
            .copied()
            .unwrap_or(0)
            == 0
        {
            assert!(
                Instant::now() < deadline,
                "agent {} generation {gen} committed nothing within 60 s",
                fleet.ids[victim]
            );
            drain(&rx, &mut ledger, Duration::from_millis(20));
            fleet.assert_alive();
        }
        // ... then kill it at a random moment while it drives and commits.
        drain(&rx, &mut ledger, Duration::from_millis(rng.below(400)));
        fleet.assert_alive();
        drain(&rx, &mut ledger, Duration::ZERO);
        let writing = ledger
            .last_commit
            .get(&victim)
            .is_some_and(|t| t.elapsed() < Duration::from_millis(100));
        fleet.kill(victim);
        kills += 1;
        if writing {
            kills_while_writing += 1;
        }
        // Restart on the same data directory, after a short random delay.
        std::thread::sleep(Duration::from_millis(rng.below(300)));
        fleet.spawn(victim, 100_000);
    }
    let chaos_s = started.elapsed().as_secs_f64();

    // Final round: stop the drivers (one last SIGKILL each) and restart every
    // agent with no tasks, to serve and catch up.
    for i in 0..AGENTS {
        fleet.kill(i);
        kills += 1;
    }
    drain(&rx, &mut ledger, Duration::from_millis(200));
    for i in 0..AGENTS {
        fleet.spawn(i, 0);
    }

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let zargs = mesh::ZenohArgs {
        namespace: Some(fleet.namespace.clone()),
        connect: fleet
            .ports
            .iter()
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .collect(),
        listen: vec!["tcp/127.0.0.1:0".into()],
        no_multicast_scouting: true,
        ..Default::default()
    };
    let probe = rt
        .block_on(mesh::Mesh::open(zargs.to_config().unwrap()))
        .unwrap();
    let sub = rt
        .block_on(probe.subscribe(protocol::keys::STATUS_ALL))
        .unwrap();

    // Converged: every agent's store holds as many observations as the union
    // the mesh serves (and every store is a part of that union).
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut stored = HashMap::new();
    let mut all;
    loop {
        drain(&rx, &mut ledger, Duration::from_millis(500));
        fleet.assert_alive();
        all = union(&rt, &probe);
        statuses(&rt, &sub, &mut stored);
        let converged = fleet
            .ids
            .iter()
            .all(|id| stored.get(id) == Some(&(all.len() as u64)));
        if converged {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the fleet did not converge within 60 s: union {} observations, stored {stored:?}",
            all.len()
        );
    }
    rt.block_on(probe.close(Duration::from_secs(2)));

    // Stop everyone cleanly; the exit events confirm what each store holds.
    for i in 0..AGENTS {
        if let Some(c) = &fleet.children[i] {
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    while ledger.exits.len() < AGENTS && Instant::now() < deadline {
        drain(&rx, &mut ledger, Duration::from_millis(200));
    }
    for i in 0..AGENTS {
        let exit = ledger
            .exits
            .get(&i)
            .unwrap_or_else(|| panic!("agent {} printed no exit event", fleet.ids[i]));
        assert_eq!(
            exit["stored"].as_u64(),
            Some(all.len() as u64),
            "agent {} holds the whole union: {exit}",
            fleet.ids[i]
        );
        let mut c = fleet.children[i].take().unwrap();
        let status = c.wait().unwrap();
        assert!(
            status.success(),
            "agent {} exited with {status}",
            fleet.ids[i]
        );
    }

    // Durability: every committed observation is still held, unless retention
    // dropped it for KEEP newer ones on its edge.
    let mut per_edge: HashMap<(String, String), Vec<u64>> = HashMap::new();
    for o in all.values() {
        per_edge
            .entry((o.origin.clone(), o.dest.clone()))
            .or_default()
            .push(o.finished_at);
    }
    let mut held = 0;
    let mut evicted = 0;
    for (key, o) in &ledger.committed {
        match all.get(key) {
            Some(served) => {
                assert_eq!(
                    served, o,
                    "the mesh serves {key:?} with other fields than were committed"
                );
                held += 1;
            }
            None => {
                let newer = per_edge
                    .get(&(o.origin.clone(), o.dest.clone()))
                    .map(|v| v.iter().filter(|&&t| t >= o.finished_at).count())
                    .unwrap_or(0);
                assert!(newer >= KEEP, "{key:?} was committed but is lost: only {newer} newer observations on its edge (retention keeps {KEEP})");
                evicted += 1;
            }
        }
    }
    // No seq repeats within what is served, and the ledger agrees with it.
    let robots: BTreeSet<&str> = all.keys().map(|(r, _)| r.as_str()).collect();
    assert_eq!(
        robots.len(),
        AGENTS,
        "every robot's observations are served: {robots:?}"
    );
    let chaos_kills = AGENTS * KILLS_PER_AGENT;
    // The claim is about agents killed while writing: most kills must land
    // in the middle of a stream of commits.
    assert!(
        kills_while_writing * 10 >= chaos_kills * 8,
        "only {kills_while_writing} of {chaos_kills} kills came within 100 ms of a commit (seed {seed})"
    );
    assert!(
        ledger.committed.len() > 100,
        "too few observations committed to mean anything: {} (seed {seed})",
        ledger.committed.len()
    );
    eprintln!(
        "faults: {kills} SIGKILLs ({kills_while_writing} while committing) in {chaos_s:.1} s of chaos; \
         {} observations committed and checked ({held} still held, {evicted} dropped by retention for newer ones); \
         converged on {} observations in every store",
        ledger.committed.len(),
        all.len()
    );
}

/// `knowmesh <args>`: its exit code, stdout and stderr.
fn knowmesh(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(BIN).args(args).output().expect("run knowmesh");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_data_dir_of_another_time_base_is_refused_in_one_line_and_an_old_one_is_migrated() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("r1");
    let d = dir.display().to_string();
    // A data dir as knowmesh wrote it before time bases: times counted from
    // that process's epoch, nothing recorded about it.
    let epoch: u64 = unix_now_ns() - 3_600_000_000_000;
    {
        let mut s = store::Store::open(&dir, store::Retention::default()).unwrap();
        for (k, (o, d)) in [("p1", "j_1_0"), ("j_1_0", "p1"), ("p1", "j_1_0")]
            .iter()
            .enumerate()
        {
            let t = (k as u64 + 1) * 20_000_000_000;
            s.record_own(ontology::Observation {
                robot: "r1".into(),
                seq: 0,
                origin: o.to_string(),
                dest: d.to_string(),
                started_at: t,
                finished_at: t + 5_000_000_000,
                travel_time_s: 5.0,
                held_s: 0.0,
            })
            .unwrap();
        }
    }
    let ns = unique_namespace("timebase");
    let agent = |extra: &[&str]| {
        let mut args = vec![
            "agent",
            "--id",
            "r1",
            "--data-dir",
            &d,
            "--namespace",
            &ns,
            "-l",
            "tcp/127.0.0.1:0",
            "--no-multicast-scouting",
            "--exit-when-done",
        ];
        args.extend_from_slice(extra);
        knowmesh(&args)
    };
    let errors = |err: &str| -> Vec<String> {
        err.lines()
            .filter(|l| l.starts_with("knowmesh: error:"))
            .map(str::to_string)
            .collect()
    };
    // Refused, in one line that says what to do, and nothing changed.
    let (code, _, err) = agent(&["--speedup", "1", "--tasks", "0"]);
    assert_eq!(code, Some(1), "{err}");
    let e = errors(&err);
    assert_eq!(e.len(), 1, "{err}");
    assert!(
        e[0].contains("recorded no time base") && e[0].contains("knowmesh store migrate"),
        "{}",
        e[0]
    );
    let (code, out, err) = knowmesh(&["store", "info", "--data-dir", &d]);
    assert_eq!(code, Some(0), "{err}");
    let info: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(info["observations"], 3, "{info}");
    assert!(
        info["time_base"]
            .as_str()
            .unwrap()
            .starts_with("not recorded"),
        "{info}"
    );

    // Migrated by the old process's epoch: its times become UNIX time.
    let e = epoch.to_string();
    let (code, out, err) = knowmesh(&["store", "migrate", "--data-dir", &d, "--epoch", &e]);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        out.contains("3 observations kept") && out.contains("UNIX time"),
        "{out}"
    );
    let (_, out, _) = knowmesh(&["store", "info", "--data-dir", &d]);
    let info: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(info["time_base"], "UNIX time", "{info}");
    assert_eq!(info["finished_at_last"], epoch + 65_000_000_000, "{info}");
    let (code, _, err) = knowmesh(&["store", "migrate", "--data-dir", &d, "--epoch", &e]);
    assert_eq!(code, Some(1), "a second migration is refused: {err}");
    assert!(errors(&err)[0].contains("nothing to migrate"), "{err}");

    // A simulated clock would misread it: refused, saying how to use it.
    let now = unix_now_ns().to_string();
    let (code, _, err) = agent(&["--speedup", "60", "--epoch", &now, "--tasks", "0"]);
    assert_eq!(code, Some(1), "{err}");
    let e = errors(&err);
    assert!(
        e.len() == 1 && e[0].contains("counts time in UNIX time") && e[0].contains("--speedup 1"),
        "{err}"
    );
    // In real time it opens, and goes on counting seqs and time.
    let scenario = root.path().join("fast.toml");
    std::fs::write(&scenario, "[scenario]\nv0 = 6.0\n").unwrap();
    let sc = scenario.display().to_string();
    let (code, out, err) = agent(&[
        "--speedup",
        "1",
        "--tasks",
        "1",
        "--scenario",
        &sc,
        "--log-observations",
    ]);
    assert_eq!(code, Some(0), "{err}");
    let lines: Vec<Value> = out
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let first = lines
        .iter()
        .find(|v| v["event"] == "observation")
        .unwrap_or_else(|| panic!("one task drove at least one edge: {out}"));
    assert_eq!(first["seq"], 4, "seqs go on: {first}");
    let started = first["started_at"].as_u64().unwrap();
    assert!(
        started > epoch + 65_000_000_000 && started <= unix_now_ns(),
        "in UNIX time, after the migrated ones: {first}"
    );
    let exit = lines.iter().find(|v| v["event"] == "exit").unwrap();
    assert!(exit["stored"].as_u64() > Some(3), "{exit}");
}
