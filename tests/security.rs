//! The secure deployment, end to end: `knowmesh certs` writes the fleet,
//! real agents run on TLS with mutual authentication, access control and
//! signed observations; outsiders (no certificate, or one from another CA)
//! can neither read nor inject; a fleet member cannot speak for another robot.

mod common;

use protocol::codec::Encode as _;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use mesh::{Mesh, ZenohArgs};
use ontology::Observation;
use protocol::signing::SigningKey;

const FAST: &[&str] = &["--speedup", "400", "--map", "map1"];

fn u(v: &serde_json::Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("no {k} in {v}"))
}

/// `knowmesh certs` into `dir`.
fn certs(dir: &Path, agents: &str, namespace: &str) {
    certs_with(dir, agents, &[], namespace)
}

/// `knowmesh certs` into `dir`, with extra flags (e.g. `--operators`).
fn certs_with(dir: &Path, agents: &str, extra: &[&str], namespace: &str) {
    let out = Command::new(BIN)
        .args(["certs", "--agents", agents, "--namespace", namespace])
        .args(extra)
        .arg("--fleet")
        .arg(dir)
        .output()
        .expect("run knowmesh certs");
    assert!(
        out.status.success(),
        "knowmesh certs failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("--signing-key"),
        "prints how to start an agent"
    );
}

/// A secure fleet under test: `Fleet` for the bookkeeping, spawned on TLS.
struct Secure {
    fleet: Fleet,
    certs: PathBuf,
}

impl Secure {
    fn new(test: &str, agents: &str) -> Secure {
        Secure::with(test, agents, &[])
    }

    fn with(test: &str, agents: &str, extra: &[&str]) -> Secure {
        let fleet = Fleet::new(test);
        let certs_dir = fleet.root.path().join("certs");
        certs_with(&certs_dir, agents, extra, &fleet.namespace);
        Secure {
            fleet,
            certs: certs_dir,
        }
    }

    fn file(&self, name: &str) -> PathBuf {
        self.certs.join(name)
    }

    /// Starts agent `id` with its certificate, config and signing key; the
    /// first agent listens on the seed port, the others connect to it.
    fn spawn(&mut self, id: &str, tasks: &str) -> usize {
        let seed = self.fleet.seed_port;
        self.spawn_connecting(id, tasks, seed)
    }

    /// Like [`Self::spawn`], connecting to agent port `to`.
    fn spawn_connecting(&mut self, id: &str, tasks: &str, to: u16) -> usize {
        self.spawn_with(id, tasks, to, &[])
    }

    /// Like [`Self::spawn_connecting`], with extra flags.
    fn spawn_with(&mut self, id: &str, tasks: &str, to: u16, extra: &[&str]) -> usize {
        let f = &mut self.fleet;
        let first = f.agents.is_empty();
        let port = if first { f.seed_port } else { free_port() };
        let mut cmd = Command::new(BIN);
        cmd.args([
            "agent",
            "--id",
            id,
            "--epoch",
            &f.epoch.to_string(),
            "--tasks",
            tasks,
        ])
        .args(FAST)
        .arg("--data-dir")
        .arg(f.data_dir(id))
        .arg("--config")
        .arg(self.certs.join(format!("{id}.json5")))
        .arg("--signing-key")
        .arg(self.certs.join(format!("{id}.signing")))
        .arg("--fleet-keys")
        .arg(self.certs.join("fleet-keys"))
        .args(["-l", &format!("tls/127.0.0.1:{port}")])
        .args(extra);
        if !first {
            cmd.args(["-e", &format!("tls/127.0.0.1:{to}")]);
        }
        f.attach(id, port, cmd)
    }

    /// A status watcher joined with `member`'s certificate and config,
    /// linked to every agent started so far: a status then never depends
    /// on gossip finding the agent, or on a peer brokering it (CI saw an
    /// agent's status never reach a watcher that knew only the seed).
    fn watch(&self, member: &str) -> StatusWatch {
        let mut connect = vec![self.seed("tls")];
        connect.extend(
            self.fleet
                .agents
                .iter()
                .filter(|a| a.port != self.fleet.seed_port)
                .map(|a| format!("tls/127.0.0.1:{}", a.port)),
        );
        StatusWatch::join(ZenohArgs {
            config: Some(self.file(&format!("{member}.json5"))),
            namespace: Some(self.fleet.namespace.clone()),
            connect,
            listen: vec!["tls/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            cfg: vec!["connect/exit_on_failure:false".into()],
            ..Default::default()
        })
    }

    fn seed(&self, scheme: &str) -> String {
        format!("{scheme}/127.0.0.1:{}", self.fleet.seed_port)
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A raw zenoh session in the fleet's namespace: `config` (a file) or
/// zenoh's defaults, connecting to `connect`, plus `cfg` settings.
async fn session(
    namespace: &str,
    config: Option<PathBuf>,
    connect: String,
    listen: &str,
    cfg: &[String],
) -> Mesh {
    let mut cfg = cfg.to_vec();
    // Outsiders' links fail: keep retrying in the background, never block open.
    cfg.push("connect/exit_on_failure:false".into());
    cfg.push("connect/timeout_ms:1000".into());
    let args = ZenohArgs {
        config,
        namespace: Some(namespace.to_string()),
        connect: vec![connect],
        listen: vec![listen.to_string()],
        no_multicast_scouting: true,
        cfg,
        ..Default::default()
    };
    Mesh::open(args.to_config().unwrap()).await.unwrap()
}

/// Counts samples arriving on `key_expr` in the background.
async fn count_samples(
    m: &Mesh,
    key_expr: &str,
) -> (
    zenoh::pubsub::Subscriber<()>,
    std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    let n = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let c = n.clone();
    let sub = m
        .session()
        .declare_subscriber(key_expr.to_string())
        // Only what comes from the network (not the session's own puts).
        .allowed_origin(zenoh::sample::Locality::Remote)
        .callback(move |_| {
            c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .await
        .unwrap();
    (sub, n)
}

/// Times the member publishes a forgery, an unsigned and an honest observation.
const FORGERIES: u64 = 5;

/// The next `k` statuses of each of `ids` on `sub`; returns the newest of each.
async fn next_reports(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    ids: &[&str],
    k: usize,
) -> BTreeMap<String, protocol::status::AgentStatus> {
    while let Ok(Some(_)) = sub.try_recv() {}
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut latest = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    while !ids
        .iter()
        .all(|id| seen.get(*id).copied().unwrap_or(0) >= k)
    {
        let sample = tokio::time::timeout_at(deadline, sub.recv_async())
            .await
            .unwrap_or_else(|_| panic!("{ids:?}: not {k} statuses each within 30 s: {seen:?}"))
            .unwrap();
        if let Some(st) = protocol::status::AgentStatus::from_json(&sample.payload().to_bytes()) {
            *seen.entry(st.id.clone()).or_default() += 1;
            latest.insert(st.id.clone(), st);
        }
    }
    latest
}

fn observation(robot: &str, seq: u64) -> Observation {
    let map = ontology::map::load("map1").unwrap();
    let (o, d) = map.edge_ids(0);
    Observation {
        robot: robot.into(),
        seq,
        origin: o.into(),
        dest: d.into(),
        started_at: 0,
        finished_at: 1_000_000_000,
        travel_time_s: 1.0,
        held_s: 0.0,
    }
}

#[test]
fn secure_fleet_shares_signed_observations_and_relays_their_signatures() {
    let mut s = Secure::new("secure-share", "r1,r2,r3");
    let r1 = s.spawn("r1", "2");
    let r2 = s.spawn("r2", "2");
    let mut watch = s.watch("r3");
    let m1 = u(
        &s.fleet.wait_event(r1, "done", Duration::from_secs(120)),
        "made",
    );
    let m2 = u(
        &s.fleet.wait_event(r2, "done", Duration::from_secs(120)),
        "made",
    );
    // r2 holds r1's observations before r1 leaves.
    watch.wait_stored(&["r1", "r2"], m1 + m2, Duration::from_secs(60));
    let e1 = s.fleet.stop(r1);
    // r3 joins after r1 left: r1's observations reach it only relayed by r2,
    // with r1's signature.
    let r2_port = s.fleet.agents[r2].port;
    let r3 = s.spawn_connecting("r3", "1", r2_port);
    let d3 = s.fleet.wait_event(r3, "done", Duration::from_secs(60));
    let m3 = u(&d3, "made");
    watch.wait_stored(&["r2", "r3"], m1 + m2 + m3, Duration::from_secs(60));
    drop(watch);
    let e2 = s.fleet.stop(r2);
    let e3 = s.fleet.stop(r3);
    assert_eq!(
        (u(&e1, "made"), u(&e2, "made"), u(&e3, "made")),
        (m1, m2, m3)
    );
    assert!(
        m1 >= 1 && m2 >= 1 && m3 >= 1,
        "every agent drove: {e1} {e2} {e3}"
    );
    assert!(
        u(&d3, "caught_up") >= m1 + m2,
        "r3 caught up with r1's (relayed) and r2's observations: {d3}"
    );
    assert_eq!(u(&e1, "stored"), m1 + m2, "{e1}");
    for e in [&e2, &e3] {
        assert_eq!(
            u(e, "stored"),
            m1 + m2 + m3,
            "agent {} holds every observation: {e}",
            e["id"]
        );
    }
    for e in [&e1, &e2, &e3] {
        assert_eq!(u(e, "rejected"), 0, "{e}");
    }
}

#[test]
fn outsiders_see_and_inject_nothing_and_members_cannot_speak_for_others() {
    // r2's certificate and key are held by the test's own session (a fleet
    // member), r1 and r3 run as agents.
    let mut s = Secure::new("secure-outsiders", "r1,r2,r3");
    let other = s.fleet.root.path().join("other-fleet");
    certs(&other, "r1,r2", &s.fleet.namespace);
    let ns = s.fleet.namespace.clone();
    let rt = runtime();

    let (r1, r3) = (0, 1);
    let (outsider_seen, member_seen, injected) = rt.block_on(async {
        let ca = s.file("ca.pem").display().to_string();
        let outsiders = vec![
            // Plain tcp to a TLS listener.
            (
                "tcp",
                session(&ns, None, s.seed("tcp"), "tcp/127.0.0.1:0", &[]).await,
            ),
            // TLS that trusts the fleet CA but shows no certificate.
            (
                "tls without a certificate",
                session(
                    &ns,
                    None,
                    s.seed("tls"),
                    "tcp/127.0.0.1:0",
                    &[format!(
                        "transport/link/tls/root_ca_certificate:{}",
                        serde_json::json!(ca)
                    )],
                )
                .await,
            ),
            // A certificate of another fleet's CA, with a fleet member's name.
            (
                "another CA",
                session(
                    &ns,
                    Some(other.join("r1.json5")),
                    s.seed("tls"),
                    "tls/127.0.0.1:0",
                    &[],
                )
                .await,
            ),
        ];
        let member = session(
            &ns,
            Some(s.file("r2.json5")),
            s.seed("tls"),
            "tls/127.0.0.1:0",
            &[],
        )
        .await;
        let mut counters = Vec::new();
        for (name, m) in &outsiders {
            counters.push((*name, count_samples(m, "**").await));
        }
        // Everything the fleet says: observations and status.
        let member_count = count_samples(&member, "**").await;
        let status = member.subscribe(protocol::keys::STATUS_ALL).await.unwrap();
        // The fleet starts once everyone listens (its pushes are over in a second).
        assert_eq!(s.spawn("r1", "3"), r1);
        assert_eq!(s.spawn("r3", "3"), r3);

        // While the fleet drives, outsiders try to read and to inject.
        let other_key = SigningKey::load(&other.join("r1.signing")).unwrap();
        let mut outsider_fetched = BTreeMap::new();
        for round in 0..10u64 {
            for (name, m) in &outsiders {
                m.put_raw(
                    &observation("r9", 1 + round).key(),
                    observation("r9", 1 + round).encode(),
                )
                .await
                .unwrap();
                m.put_raw(
                    &observation("r1", 900 + round).key(),
                    other_key.sign(&observation("r1", 900 + round)).unwrap(),
                )
                .await
                .unwrap();
                if round % 3 == 0 {
                    let got = m
                        .fetch("edge/**", &Default::default(), Duration::from_millis(500))
                        .await
                        .unwrap();
                    *outsider_fetched.entry(*name).or_insert(0) += got.samples.len();
                    let alive = m.alive_agents(Duration::from_millis(300)).await.unwrap();
                    assert!(alive.is_empty(), "{name} sees agents alive: {alive:?}");
                }
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
        for (name, n) in &outsider_fetched {
            assert_eq!(*n, 0, "{name} fetched observations of the fleet");
        }
        // The member sees the fleet (so the outsiders' nothing means something).
        let got = member
            .fetch("edge/**", &Default::default(), Duration::from_secs(2))
            .await
            .unwrap();
        assert!(
            !got.samples.is_empty(),
            "a fleet member fetches the fleet's observations"
        );
        // Nothing of the outsiders reached the agents: no reject counted in
        // the statuses each agent publishes after their last attempt.
        let latest = next_reports(&status, &["r1", "r3"], 2).await;
        assert_eq!(
            latest.keys().cloned().collect::<Vec<_>>(),
            vec!["r1", "r3"],
            "the member gets both agents' status"
        );
        for st in latest.values() {
            assert_eq!(
                st.counters.rejected, 0,
                "{}: an outsider's put got through",
                st.id
            );
        }

        let member_seen = member_count.1.load(std::sync::atomic::Ordering::Relaxed);

        // Access control: even between fleet members, only the fleet's keys
        // flow (another member, with r3's certificate, puts on both).
        let member3 = session(
            &ns,
            Some(s.file("r3.json5")),
            s.seed("tls"),
            "tls/127.0.0.1:0",
            &[],
        )
        .await;
        let (_outside_sub, outside_seen) = count_samples(&member, "elsewhere/**").await;
        let (_status_sub, status_seen) = count_samples(&member, "agent/r9/status").await;
        let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
        // Both puts, in turn, over the same link, until five of the allowed
        // one arrived: the forbidden ones before them would have too.
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while load(&status_seen) < 5 {
            assert!(
                std::time::Instant::now() < deadline,
                "members exchange puts on agent/**"
            );
            member3
                .put_raw("elsewhere/x", b"secret".to_vec())
                .await
                .unwrap();
            member3
                .put_raw("agent/r9/status", b"{}".to_vec())
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert_eq!(
            load(&outside_seen),
            0,
            "access control stops puts outside edge/** and agent/**"
        );
        member3.close(Duration::from_secs(2)).await;
        // The member (r2) signs an observation claiming robot r1 with its
        // own key, and publishes an unsigned one: both refused. Its own
        // signed observation is accepted.
        let r2_key = SigningKey::load(&s.file("r2.signing")).unwrap();
        let forged = r2_key.forge(&observation("r1", 999));
        let unsigned = observation("r2", 2);
        let honest = observation("r2", 1);
        // Blocking puts (not zenoh's default of dropping under congestion):
        // each reaches both agents, so each refusal can be counted.
        let block = |key: String, payload: Vec<u8>| {
            member
                .session()
                .put(key, payload)
                .congestion_control(zenoh::qos::CongestionControl::Block)
        };
        for _ in 0..FORGERIES {
            block(observation("r1", 999).key(), forged.clone())
                .await
                .unwrap();
            block(unsigned.key(), unsigned.encode()).await.unwrap();
            block(honest.key(), r2_key.sign(&honest).unwrap())
                .await
                .unwrap();
        }
        let outsider_seen: Vec<(&str, u64)> = counters
            .iter()
            .map(|(n, (_, c))| (*n, c.load(std::sync::atomic::Ordering::Relaxed)))
            .collect();
        for (_, m) in outsiders {
            m.close(Duration::from_secs(2)).await;
        }
        member.close(Duration::from_secs(2)).await;
        (outsider_seen, member_seen, 1u64)
    });

    for (name, n) in &outsider_seen {
        assert_eq!(*n, 0, "{name} received samples of the fleet");
    }
    assert!(
        member_seen > 0,
        "a fleet member receives the fleet's pushes"
    );
    let d1 = s.fleet.wait_event(r1, "done", Duration::from_secs(120));
    let d3 = s.fleet.wait_event(r3, "done", Duration::from_secs(120));
    let made = u(&d1, "made") + u(&d3, "made");
    // Both hold the fleet's observations and r2's signed one, and refused
    // every forged and every unsigned one.
    let mut watch = s.watch("r2");
    watch.wait(
        "every forgery refused, the fleet's own stored",
        Duration::from_secs(60),
        |latest| {
            ["r1", "r3"].iter().all(|id| {
                latest.get(*id).is_some_and(|v| {
                    v["stored"].as_u64() == Some(made + injected)
                        && v["rejects"]["signature"].as_u64() == Some(2 * FORGERIES)
                })
            })
        },
    );
    drop(watch);
    let e1 = s.fleet.stop(r1);
    let e3 = s.fleet.stop(r3);
    for e in [&e1, &e3] {
        assert_eq!(
            u(e, "stored"),
            made + injected,
            "only the fleet's and r2's own signed observation are stored: {e}"
        );
        assert_eq!(
            e["rejects"]["signature"].as_u64(),
            Some(2 * FORGERIES),
            "each forged and each unsigned observation refused: {e}"
        );
        assert_eq!(u(e, "rejected"), 2 * FORGERIES, "and nothing else: {e}");
    }
}

#[test]
fn signing_flags_are_checked_before_joining() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("fleet");
    certs(&dir, "r1,r2", "knowmesh/flags");
    let run = |args: &[&str]| {
        let out = Command::new(BIN)
            .args([
                "agent",
                "--in-memory",
                "--tasks",
                "1",
                "--no-multicast-scouting",
                "-l",
                "tcp/127.0.0.1:0",
            ])
            .args(args)
            .output()
            .unwrap();
        assert!(
            !out.status.success(),
            "agent {args:?} should refuse to start"
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let key = |id: &str| dir.join(format!("{id}.signing")).display().to_string();
    let fleet_keys = dir.join("fleet-keys").display().to_string();
    let e = run(&["--id", "r1", "--signing-key", &key("r1")]);
    assert!(e.contains("--fleet-keys"), "{e}");
    let e = run(&["--id", "r1", "--fleet-keys", &fleet_keys]);
    assert!(e.contains("--signing-key"), "{e}");
    let e = run(&[
        "--id",
        "r2",
        "--signing-key",
        &key("r1"),
        "--fleet-keys",
        &fleet_keys,
    ]);
    assert!(e.contains("r1.signing") && e.contains("not r2"), "{e}");
    // Refuses to overwrite a fleet.
    let out = Command::new(BIN)
        .args(["certs", "--agents", "r1"])
        .arg("--fleet")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--force"));
    let out = Command::new(BIN)
        .args(["certs", "--agents", "r1,bad id"])
        .arg("--fleet")
        .arg(tmp.path().join("f2"))
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("bad id"));
}

/// `(robot, seq)` of every `observation` line.
fn observations(lines: &[serde_json::Value]) -> BTreeSet<(String, u64)> {
    lines
        .iter()
        .filter(|v| v["event"] == "observation")
        .map(|v| (v["robot"].as_str().unwrap_or("").to_string(), u(v, "seq")))
        .collect()
}

#[test]
fn tools_joined_to_a_secure_fleet_see_what_its_agents_see() {
    let mut s = Secure::new("secure-tools", "r1,r2,r3");
    let other = s.fleet.root.path().join("other-fleet");
    certs(&other, "r1", &s.fleet.namespace);
    let seed = s.fleet.seed_port;
    let r1 = s.spawn_with("r1", "3", seed, &["--log-observations"]);
    let r2 = s.spawn_with("r2", "3", seed, &["--log-observations"]);
    let d1 = s.fleet.wait_event(r1, "done", Duration::from_secs(120));
    let d2 = s.fleet.wait_event(r2, "done", Duration::from_secs(120));
    // What the agents made, each line printed once committed.
    let mut made = BTreeSet::new();
    for i in [r1, r2] {
        made.extend(observations(&s.fleet.agents[i].seen));
    }
    assert_eq!(
        made.len() as u64,
        u(&d1, "made") + u(&d2, "made"),
        "every committed observation was logged"
    );
    let n = made.len() as u64;

    // Three monitors, started together: a member with the fleet's keys, a
    // member without them, and an outsider with another CA's certificate.
    let monitor = |config: &Path, keys: bool| {
        let mut cmd = Command::new(BIN);
        cmd.args(["monitor", "--json", "--limit", "100000"])
            .arg("--config")
            .arg(config)
            .args(["-e", &s.seed("tls"), "-l", "tls/127.0.0.1:0"])
            .args(["--cfg", "connect/exit_on_failure:false"]);
        if keys {
            cmd.arg("--fleet-keys").arg(s.file("fleet-keys"));
        }
        cmd
    };
    let mut verified = JsonLines::spawn("monitor+keys", monitor(&s.file("r3.json5"), true));
    let mut unverified = JsonLines::spawn("monitor", monitor(&s.file("r3.json5"), false));
    let mut outsider = JsonLines::spawn("outsider", monitor(&other.join("r1.json5"), false));
    // The member's monitor sees every observation, and both agents report
    // holding all of them.
    let full = |lines: &[serde_json::Value]| {
        let stored: BTreeMap<&str, u64> = lines
            .iter()
            .filter(|v| v["event"] == "status")
            .map(|v| (v["id"].as_str().unwrap_or(""), u(v, "stored")))
            .collect();
        observations(lines) == made && stored.get("r1") == Some(&n) && stored.get("r2") == Some(&n)
    };
    assert!(
        verified.read_until(Duration::from_secs(60), full),
        "the monitor with the fleet's keys saw {} of the {n} observations",
        observations(&verified.seen).len()
    );
    assert!(
        unverified.read_until(Duration::from_secs(30), |l| observations(l) == made),
        "the monitor without keys saw {} of the {n} observations",
        observations(&unverified.seen).len()
    );
    // And says what it could verify: each line, and the summary.
    for (m, want, trust) in [
        (&mut verified, "verified", "fleet-keys"),
        (&mut unverified, "unverified", "unverified"),
    ] {
        for o in m.events("observation") {
            assert_eq!(o["signature"], want, "{o}");
        }
        let unverified_count = if want == "verified" { 0 } else { n };
        let summed = |l: &[serde_json::Value]| {
            l.iter()
                .rev()
                .find(|v| v["event"] == "summary")
                .is_some_and(|v| {
                    v["trust"] == trust
                        && u(v, "observations") == n
                        && u(v, "unverified") == unverified_count
                })
        };
        assert!(
            m.read_until(Duration::from_secs(10), summed),
            "a summary with trust {trust} and {unverified_count} unverified: {:?}",
            m.events("summary").last()
        );
        let last = *m.events("summary").last().unwrap();
        assert_eq!(u(last, "monitor_rejected"), 0, "{last}");
        assert_eq!(u(last, "observations"), n, "{last}");
    }
    // The outsider ran the whole time and saw nothing of the fleet.
    outsider.read_until(Duration::from_millis(200), |_| false);
    for event in ["observation", "status", "agent_joined"] {
        assert!(
            outsider.events(event).is_empty(),
            "the outsider's monitor saw {event}: {:?}",
            outsider.events(event)
        );
    }

    // `knowmesh query` decodes and verifies every one of them.
    let query = |keys: bool| {
        let mut cmd = Command::new(BIN);
        cmd.args(["query", "edge/**?limit=100000", "--json", "--settle", "1"])
            .arg("--config")
            .arg(s.file("r3.json5"))
            .args(["-e", &s.seed("tls"), "-l", "tls/127.0.0.1:0"]);
        if keys {
            cmd.arg("--fleet-keys").arg(s.file("fleet-keys"));
        }
        let out = cmd.output().expect("run knowmesh query");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let rows: BTreeSet<(String, u64)> = observations(
            &String::from_utf8_lossy(&out.stdout)
                .lines()
                .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                .map(|mut v| {
                    v["event"] = "observation".into();
                    v
                })
                .collect::<Vec<_>>(),
        );
        (rows, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    for (keys, says) in [
        (true, format!("{n} signed, every signature verified")),
        (
            false,
            format!("{n} signed, {n} not verified (give --fleet-keys"),
        ),
    ] {
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        let (rows, stderr) = loop {
            let (rows, stderr) = query(keys);
            assert!(stderr.contains(" 0 refused"), "{stderr}");
            if rows == made || std::time::Instant::now() > deadline {
                break (rows, stderr);
            }
        };
        assert_eq!(
            rows, made,
            "query (fleet keys: {keys}) decoded every observation: {stderr}"
        );
        assert!(stderr.contains(&says), "{stderr}");
    }
    s.fleet.stop(r1);
    s.fleet.stop(r2);
}

/// Whether status `s` lists `o -> d` closed by `by`.
fn lists_closed(s: &serde_json::Value, o: &str, d: &str, by: &str) -> bool {
    s["closed"].as_array().is_some_and(|c| {
        c.iter()
            .any(|e| e["origin"] == o && e["dest"] == d && e["by"] == by)
    })
}

#[test]
fn an_operators_closure_reaches_a_secure_fleet_and_a_member_cannot_close_as_an_operator() {
    let mut s = Secure::with("secure-closure", "r1,r2", &["--operators", "ops"]);
    s.spawn("r1", "400");
    s.spawn("r2", "400");
    let mut watch = s.watch("r1");
    watch.wait_reports(&["r1", "r2"], 2, Duration::from_secs(60));
    // The operator, with its own certificate and signing key.
    let seed = s.seed("tls");
    let out = Command::new(BIN)
        .args([
            "close",
            "j_2_1/j_3_1",
            "--for",
            "6h",
            "--why",
            "pallet",
            "--as",
            "ops",
        ])
        .arg("--signing-key")
        .arg(s.file("ops.signing"))
        .arg("--config")
        .arg(s.file("ops.json5"))
        .args([
            "--namespace",
            &s.fleet.namespace,
            "-e",
            &seed,
            "-l",
            "tls/127.0.0.1:0",
        ])
        .args([
            "--no-multicast-scouting",
            "--cfg",
            "connect/exit_on_failure:false",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "knowmesh close: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        line["agents_holding"],
        serde_json::json!(["r1", "r2"]),
        "{line}"
    );
    watch.wait(
        "both agents list the operator's closure",
        Duration::from_secs(20),
        |l| {
            ["r1", "r2"].iter().all(|id| {
                l.get(*id)
                    .is_some_and(|st| lists_closed(st, "j_2_1", "j_3_1", "ops"))
            })
        },
    );

    // A member (r2's key and certificate) tries to close as an operator,
    // and unsigned: refused and counted; as itself, a robot: taken (the
    // positive control of the same path).
    let key = SigningKey::load(&s.file("r2.signing")).unwrap();
    let now = watch.latest["r1"]["mission_time"].as_u64().unwrap();
    let closure = |issuer, seq, o: &str, d: &str| protocol::closure::Closure {
        origin: o.into(),
        dest: d.into(),
        by: "r2".into(),
        seq,
        issuer,
        action: protocol::closure::Action::Close,
        since: now,
        until: now + 3_600_000_000_000,
        why: "forged".into(),
    };
    let as_operator = closure(
        protocol::closure::Issuer::Operator,
        1_000_001,
        "j_3_1",
        "j_2_1",
    );
    let unsigned = closure(
        protocol::closure::Issuer::Robot,
        1_000_002,
        "j_1_1",
        "j_2_1",
    );
    let honest = closure(
        protocol::closure::Issuer::Robot,
        1_000_003,
        "j_2_1",
        "j_1_1",
    );
    // After the forged ones, on the same session and links: once r1 has
    // taken it, it has had the two before it.
    let marker = closure(
        protocol::closure::Issuer::Robot,
        1_000_004,
        "j_1_1",
        "j_1_0",
    );
    let rt = runtime();
    let m = rt.block_on(session(
        &s.fleet.namespace,
        Some(s.file("r2.json5")),
        seed.clone(),
        "tls/127.0.0.1:0",
        &[],
    ));
    let enc = protocol::closure::SIGNED_ENCODING;
    // The honest one until r1 takes it: the session reaches r1.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        rt.block_on(m.publish_closure(&honest.key(), key.sign_closure(&honest).unwrap(), enc))
            .unwrap();
        watch.wait_reports(&["r1"], 1, Duration::from_secs(20));
        if lists_closed(&watch.latest["r1"], "j_2_1", "j_1_1", "r2") {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "r1 never took r2's honest closure: {}",
            watch.latest["r1"]
        );
    }
    let rejected_before = u(&watch.latest["r1"]["counters"], "rejected");
    let signature_before = watch.latest["r1"]["rejects"]["signature"]
        .as_u64()
        .unwrap_or(0);
    rt.block_on(async {
        m.publish_closure(
            &as_operator.key(),
            key.sign_closure(&as_operator).unwrap(),
            enc,
        )
        .await
        .unwrap();
        m.publish_closure(
            &unsigned.key(),
            unsigned.encode(),
            protocol::closure::PLAIN_ENCODING,
        )
        .await
        .unwrap();
        m.publish_closure(&marker.key(), key.sign_closure(&marker).unwrap(), enc)
            .await
            .unwrap();
    });
    watch.wait(
        "r1 takes the one after the forged ones",
        Duration::from_secs(20),
        |l| {
            l.get("r1")
                .is_some_and(|st| lists_closed(st, "j_1_1", "j_1_0", "r2"))
        },
    );
    rt.block_on(m.close(Duration::from_secs(3)));
    let r1 = &watch.latest["r1"];
    assert!(
        !lists_closed(r1, "j_3_1", "j_2_1", "r2"),
        "the forged operator's closure: {r1}"
    );
    assert!(
        !lists_closed(r1, "j_1_1", "j_2_1", "r2"),
        "the unsigned one: {r1}"
    );
    assert_eq!(
        u(&r1["counters"], "rejected") - rejected_before,
        2,
        "both counted: {}",
        r1["rejects"]
    );
    assert_eq!(
        r1["rejects"]["signature"].as_u64().unwrap_or(0) - signature_before,
        2,
        "both refused for their signature: {}",
        r1["rejects"]
    );
}
