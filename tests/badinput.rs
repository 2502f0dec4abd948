//! Bad input: hostile payloads and parameters (property tests with a
//! counting allocator), a flood of observations at two agents, and a table of
//! wrong command lines, files and configs run against the real binary.

mod common;

use protocol::codec::Encode as _;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use proptest::prelude::*;

/// Counts the heap bytes this thread holds, and their peak, while a
/// measurement runs on it (other tests' threads do not count).
struct Counting;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            let _ = LIVE.try_with(|live| {
                let now = live.get() + l.size() as isize;
                live.set(now);
                let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
            });
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        let _ = LIVE.try_with(|live| live.set(live.get() - l.size() as isize));
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Peak heap growth (bytes) of this thread while running `f`.
fn peak_during<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let out = f();
    (out, (PEAK.with(Cell::get) - base).max(0) as usize)
}

const ALLOC_BOUND: usize = 64 * 1024;
const CASES: u32 = 20_000;

fn map1() -> &'static ontology::Map {
    static M: std::sync::OnceLock<ontology::Map> = std::sync::OnceLock::new();
    M.get_or_init(|| ontology::map::load("map1").unwrap())
}

/// Bytes that look like an observation: version byte, then varints and
/// length prefixes that may be huge.
fn hostile_payload() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..300),
        (
            any::<u8>(),
            proptest::collection::vec(
                prop_oneof![
                    Just(0xfcu8),
                    Just(0xfd),
                    Just(0xfe),
                    Just(0xff),
                    any::<u8>()
                ],
                0..40
            )
        )
            .prop_map(|(v, mut rest)| {
                rest.insert(0, v % 3);
                rest
            }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn decoding_hostile_payloads_is_total_and_bounded(bytes in hostile_payload()) {
        let (_, peak) = peak_during(|| protocol::codec::decode_owned_valid(&bytes));
        prop_assert!(peak < ALLOC_BOUND, "decoding {} bytes allocated {peak} bytes", bytes.len());
    }

    #[test]
    fn parsing_selector_parameters_is_total_and_bounded(s in prop_oneof![
        ".{0,300}",
        proptest::collection::vec(("(since|until|limit|robot|_time|x)", "[0-9a-zA-Z=;&_-]{0,30}"), 0..10)
            .prop_map(|v| v.into_iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(";")),
    ]) {
        let (_, peak) = peak_during(|| protocol::params::FetchParams::parse(&s));
        prop_assert!(peak < ALLOC_BOUND.max(4 * s.len()), "parsing {} bytes allocated {peak}", s.len());
    }

    #[test]
    fn checking_arbitrary_samples_never_panics(key in prop_oneof![
        "edge/[a-z0-9_]{0,8}/[a-z0-9_]{0,8}", ".{0,80}", Just("edge/p1/j_1_0".to_string())
    ], payload in hostile_payload(), now in any::<u64>()) {
        let map = map1();
        // Unverified decodes both wire versions: the widest path a receiver has.
        let rx = protocol::Receiver::new(protocol::Trust::Unverified);
        let (_, peak) = peak_during(|| rx.check_peer(&key, &payload, map, now, "r1", |_| false).map(|_| ()));
        prop_assert!(peak < ALLOC_BOUND, "checking allocated {peak}");
    }
}

#[test]
fn a_hostile_length_prefix_allocates_nothing_big() {
    // version 1, then a string length of 2^62 (bincode varint 0xff + u64).
    let mut p = vec![1u8, 0xff];
    p.extend_from_slice(&(1u64 << 62).to_le_bytes());
    p.extend_from_slice(b"abc");
    let (r, peak) = peak_during(|| protocol::codec::decode_owned_valid(&p));
    assert!(r.is_err());
    assert!(peak < ALLOC_BOUND, "allocated {peak} bytes");
}

// ---- the command line -----------------------------------------------------

struct Case {
    args: Vec<String>,
    /// What the one error line must mention.
    fragment: &'static str,
    /// clap's own usage errors: exit 2, several lines.
    clap: bool,
}

fn run(args: &[String]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .env("KNOWMESH_NAMESPACE", "knowmesh/badinput-none")
        .output()
        .expect("run knowmesh")
}

#[test]
fn every_bad_input_gets_one_clear_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let bad_map = d("bad_map.toml", "this is = = not toml");
    let bad_map_json = d("bad_map.json", "{\"nodes\": 3}");
    let dup_map = d(
        "dup.toml",
        "[[nodes]]\nid='a'\nx=0\ny=0\n[[nodes]]\nid='a'\nx=1\ny=1\n",
    );
    let bad_scenario = d("bad_scenario.toml", "[nonsense]\nfoo = 1\n");
    let bad_zenoh = d(
        "bad_zenoh.json5",
        "{ mode: 'peer', listen: { endpoints: [ }",
    );
    let wrong_zenoh = d("wrong_key.json5", "{ mode: 'nonsense' }");
    let bad_fleet = d("bad_fleet.toml", "[fleet]\nagents = 'many'\n");
    let not_a_store = dir.path().join("store_dir");
    std::fs::create_dir_all(&not_a_store).unwrap();
    std::fs::write(
        not_a_store.join("store.redb"),
        b"definitely not a redb file",
    )
    .unwrap();
    let store = not_a_store.display().to_string();
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let agent = |extra: &[&str]| {
        let mut v = s(&[
            "agent",
            "--id",
            "r1",
            "--in-memory",
            "--exit-when-done",
            "--tasks",
            "1",
            "--no-multicast-scouting",
            "-l",
            "tcp/127.0.0.1:0",
        ]);
        v.extend(s(extra));
        v
    };
    let ok = |args: Vec<String>, fragment: &'static str| Case {
        args,
        fragment,
        clap: false,
    };
    let clap = |args: Vec<String>, fragment: &'static str| Case {
        args,
        fragment,
        clap: true,
    };
    let cases = vec![
        ok(s(&["agent", "--id", "a/b", "--in-memory"]), "--id"),
        ok(s(&["agent", "--id", "", "--in-memory"]), "--id"),
        ok(agent(&["--speedup", "0"]), "--speedup"),
        ok(agent(&["--speedup=-5"]), "--speedup"),
        ok(agent(&["--speedup", "NaN"]), "--speedup"),
        ok(agent(&["--replan-ratio", "0.5"]), "--replan-ratio"),
        ok(agent(&["--keep-per-edge", "0"]), "--keep-per-edge"),
        ok(agent(&["--fetch-window", "0"]), "--fetch-window"),
        ok(agent(&["--estimator", "oracle"]), "--estimator"),
        ok(
            agent(&["--regression", "99", "--estimator", "bilinear"]),
            "--regression",
        ),
        ok(agent(&["--map", "map9"]), "map9"),
        ok(agent(&["--map", &bad_map]), "bad_map.toml"),
        ok(agent(&["--map", &bad_map_json]), "bad_map.json"),
        ok(agent(&["--map", &dup_map]), "dup.toml"),
        ok(agent(&["--scenario", &bad_scenario]), "bad_scenario.toml"),
        ok(
            agent(&["--scenario", "/nonexistent/scenario.toml"]),
            "scenario.toml",
        ),
        ok(agent(&["-c", &bad_zenoh]), "bad_zenoh.json5"),
        ok(agent(&["-c", &wrong_zenoh]), "wrong_key.json5"),
        ok(agent(&["-c", "/nonexistent/zenoh.json5"]), "zenoh.json5"),
        ok(agent(&["--cfg", "novalue"]), "--cfg"),
        ok(agent(&["--cfg", "nonsense/key:1"]), "--cfg"),
        ok(agent(&["-e", "nonsense"]), "--connect"),
        ok(
            s(&[
                "agent",
                "--id",
                "r1",
                "--data-dir",
                &store,
                "--no-multicast-scouting",
                "-l",
                "tcp/127.0.0.1:0",
            ]),
            "store.redb",
        ),
        ok(
            s(&["plan", "--map", "map1", "--from", "p1", "--to", "nowhere"]),
            "nowhere",
        ),
        ok(
            s(&["plan", "--map", "map1", "--from", "zz", "--to", "p2"]),
            "zz",
        ),
        ok(
            s(&[
                "plan",
                "--map",
                "map1",
                "--from",
                "p1",
                "--to",
                "p2",
                "--estimator",
                "oracle",
            ]),
            "oracle",
        ),
        ok(s(&["map", "check", &bad_map]), "bad_map.toml"),
        ok(s(&["map", "check", "/nonexistent/map.toml"]), "map.toml"),
        ok(
            s(&[
                "world",
                "sample",
                "--map",
                "map1",
                "--robot",
                "r1",
                "--edge",
                "nowhere/else",
            ]),
            "nowhere",
        ),
        ok(
            s(&[
                "world",
                "sample",
                "--map",
                "map1",
                "--scenario",
                &bad_scenario,
                "--robot",
                "r1",
                "--edge",
                "p1/j_1_0",
            ]),
            "bad_scenario.toml",
        ),
        ok(s(&["launch", "--agents", "0"]), "--agents"),
        ok(s(&["launch", "--fleet", &bad_fleet]), "bad_fleet.toml"),
        ok(s(&["launch", "--map", "map9", "--agents", "1"]), "map9"),
        ok(s(&["query", "nothing/here"]), "nothing/here"),
        ok(s(&["query", "edge/**?limit=0"]), "limit"),
        ok(s(&["query", "edge/**?since=9;until=1"]), "since"),
        ok(s(&["query", "edge/**", "--timeout=-1"]), "--timeout"),
        ok(s(&["sparql", "a/b"]), "a/b"),
        clap(
            s(&["agent", "--id", "r1", "--no-such-flag"]),
            "--no-such-flag",
        ),
        clap(s(&["agent", "--id", "r1", "--tasks", "many"]), "--tasks"),
        clap(s(&["agent"]), "--id"),
        clap(s(&["no-such-command"]), "no-such-command"),
        clap(s(&["agent", "--id", "r1", "--mode", "router"]), "--mode"),
    ];
    let mut failures = Vec::new();
    for c in &cases {
        let out = run(&c.args);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        let code = out.status.code();
        let problem = if err.contains("panicked") || err.contains("RUST_BACKTRACE") {
            Some("panicked")
        } else if c.clap {
            (code != Some(2)).then_some("clap usage errors exit with 2")
        } else if code == Some(0) || code.is_none() {
            Some("exit code 0 or killed")
        } else if lines.len() != 1 || !lines[0].starts_with("knowmesh: error: ") {
            Some("stderr is not exactly one `knowmesh: error:` line")
        } else {
            None
        };
        let problem = problem.or_else(|| {
            (!err.contains(c.fragment)).then_some("the error does not name the culprit")
        });
        if let Some(p) = problem {
            failures.push(format!(
                "knowmesh {}: {p} (exit {code:?}):\n{err}",
                c.args.join(" ")
            ));
        }
    }
    eprintln!(
        "badinput: {} bad command lines, files and configs tried, {} wrong",
        cases.len(),
        failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

// ---- the flood ------------------------------------------------------------

/// An agent's resident memory (MB); fails the test if it cannot be read
/// (a gone agent must not read as 0 MB, a pass).
fn vm_rss_mb(pid: u32) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_else(|e| panic!("agent pid {pid}: /proc/{pid}/status: {e} (is it gone?)"));
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or_else(|| panic!("agent pid {pid}: no VmRSS line in /proc/{pid}/status"))
}

#[test]
fn a_flood_is_survived_rejected_and_bounded() {
    const KEEP: usize = 20;
    let mut fleet = Fleet::new("flood");
    let extra = [
        "--speedup",
        "200",
        "--map",
        "map1",
        "--tasks",
        "6",
        "--keep-per-edge",
        "20",
    ];
    fleet.spawn("r1", &extra);
    fleet.spawn("r2", &extra);
    let pids: Vec<u32> = fleet.agents.iter().map(|a| a.child.id()).collect();
    // Each agent's memory once it is up and driving, before the flood.
    let mut watch = StatusWatch::new(&fleet);
    watch.wait("both agents driving", Duration::from_secs(60), |l| {
        ["r1", "r2"].iter().all(|id| {
            l.get(*id)
                .is_some_and(|v| v["counters"]["made"].as_u64() >= Some(1))
        })
    });
    drop(watch);
    let before_rss: Vec<f64> = pids.iter().map(|&p| vm_rss_mb(p)).collect();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let flags = fleet.client_flags();
    let (sent_valid, sent_invalid, peak_rss, secs) = rt.block_on(async {
        let zargs = mesh::ZenohArgs {
            namespace: Some(flags[1].clone()),
            connect: vec![
                flags[3].clone(),
                format!("tcp/127.0.0.1:{}", fleet.agents[1].port),
            ],
            listen: vec!["tcp/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            ..Default::default()
        };
        let flood = mesh::Mesh::open(zargs.to_config().unwrap()).await.unwrap();
        // Connected to both agents before the clock starts.
        let deadline = Instant::now() + Duration::from_secs(30);
        while flood
            .alive_agents(Duration::from_millis(300))
            .await
            .unwrap()
            != ["r1", "r2"]
        {
            assert!(Instant::now() < deadline, "the flood never saw both agents");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let map = map1();
        let edges: Vec<(String, String)> = (0..map.edge_count() as u32)
            .map(|e| {
                let (o, d) = map.edge_ids(e);
                (o.to_string(), d.to_string())
            })
            .collect();
        // About 100k a second for 4 seconds, one in four invalid (an unknown
        // version byte), 10 robots on every edge. Encoded before the clock
        // starts and sent through one declared publisher per edge key, so
        // that the flood's rate is zenoh's, not this debug build's encoder.
        const RATE: u64 = 100_000;
        const SECS: u64 = 4;
        let mut publishers = Vec::with_capacity(edges.len());
        for (o, d) in &edges {
            let key = protocol::keys::edge_key(o, d);
            publishers.push(flood.session().declare_publisher(key).await.unwrap());
        }
        let (mut valid, mut invalid) = (0u64, 0u64);
        let mut peak = vec![0f64; pids.len()];
        let payloads: Vec<(usize, zenoh::bytes::ZBytes)> = (1..=RATE * SECS)
            .map(|seq| {
                let mut e = (seq as usize) % edges.len();
                let (o, d) = &edges[e];
                let mut obs = ontology::Observation {
                    robot: format!("flood{}", seq % 10 + 1),
                    seq,
                    origin: o.clone(),
                    dest: d.clone(),
                    started_at: 0,
                    finished_at: 1_000_000_000,
                    travel_time_s: 1.0,
                    held_s: 0.0,
                };
                if !seq.is_multiple_of(4) {
                    valid += 1;
                    return (e, obs.encode().into());
                }
                invalid += 1;
                // Four kinds of invalid, in turn.
                let p = match (seq / 4) % 4 {
                    0 => {
                        let mut p = obs.encode();
                        p[0] = 77; // unknown version
                        p
                    }
                    1 => {
                        let p = obs.encode();
                        p[..p.len() / 2].to_vec() // truncated
                    }
                    2 => {
                        obs.travel_time_s = f64::NAN;
                        obs.encode()
                    }
                    _ => {
                        e = (e + 1) % edges.len(); // on another edge's key
                        obs.encode()
                    }
                };
                (e, p.into())
            })
            .collect();
        let started = Instant::now();
        let mut last_rss = Instant::now();
        for (i, chunk) in payloads.chunks(1000).enumerate() {
            for (e, payload) in chunk {
                let _ = publishers[*e].put(payload.clone()).await;
            }
            if last_rss.elapsed() > Duration::from_millis(250) {
                last_rss = Instant::now();
                for (k, &p) in pids.iter().enumerate() {
                    peak[k] = peak[k].max(vm_rss_mb(p));
                }
            }
            // On schedule: chunk i ends at (i + 1) ms * 1000 / (RATE / 1000).
            let due = Duration::from_micros((i as u64 + 1) * 1000 * 1_000_000 / RATE);
            if let Some(rest) = due.checked_sub(started.elapsed()) {
                tokio::time::sleep(rest).await;
            }
        }
        let secs = started.elapsed().as_secs_f64();
        flood.close(Duration::from_secs(2)).await;
        (valid, invalid, peak, secs)
    });
    let d1 = fleet.wait_event(0, "done", Duration::from_secs(180));
    let d2 = fleet.wait_event(1, "done", Duration::from_secs(180));
    let after_rss: Vec<f64> = pids.iter().map(|&p| vm_rss_mb(p)).collect();
    // Every invalid one was refused: none is in any store (seq % 4 == 0 are
    // the invalid ones), while valid flood observations are.
    let stored = fleet.query("edge/**");
    let flood: Vec<&serde_json::Value> = stored
        .iter()
        .filter(|o| o["robot"].as_str().is_some_and(|r| r.starts_with("flood")))
        .collect();
    assert!(!flood.is_empty(), "no valid flood observation was stored");
    let accepted_invalid: Vec<_> = flood
        .iter()
        .filter(|o| o["seq"].as_u64().is_some_and(|s| s % 4 == 0))
        .collect();
    assert!(
        accepted_invalid.is_empty(),
        "invalid observations were stored: {accepted_invalid:?}"
    );
    let e1 = fleet.stop(0);
    let e2 = fleet.stop(1);
    let rate = (sent_valid + sent_invalid) as f64 / secs;
    assert!(
        rate >= FLOOD_MIN_RATE,
        "the flood was {rate:.0} puts a second, under {FLOOD_MIN_RATE}: it proves little"
    );
    let edges = map1().edge_count() as u64;
    let invalid_kinds = ["version", "decode", "invalid", "key_mismatch"];
    for (d, e) in [(&d1, &e1), (&d2, &e2)] {
        assert_eq!(
            d["tasks_done"], d["tasks_total"],
            "kept driving under the flood: {d}"
        );
        // zenoh drops part of a flood at the sender (congestion control
        // Drop, its default for data), so not every invalid one arrives.
        // Every one that arrived is refused and counted under its own reason,
        // and nothing under any other; the four kinds were sent in equal
        // numbers, interleaved, so each is a quarter of what was refused (a
        // kind refused without being counted would fall short of it).
        let rejects = &e["rejects"];
        let by = |r: &str| rejects[r].as_u64().unwrap_or(0);
        let rejected: u64 = invalid_kinds.iter().map(|r| by(r)).sum();
        assert_eq!(
            rejected,
            e["rejected"].as_u64().unwrap(),
            "only the four kinds sent: {e}"
        );
        assert!(
            rejected > 0 && rejected <= sent_invalid,
            "{rejected} of {sent_invalid}: {e}"
        );
        for r in invalid_kinds {
            let share = by(r) as f64 / rejected as f64;
            assert!(
                (0.23..=0.27).contains(&share),
                "{r}: {share:.3} of the rejects, a quarter sent: {e}"
            );
        }
        // Retention keeps KEEP per edge, and the flood filled every edge.
        assert_eq!(
            e["stored"].as_u64(),
            Some(edges * KEEP as u64),
            "exactly {KEEP} on each of the {edges} edges: {e}"
        );
        eprintln!(
            "flood: agent {} rejected {rejected} of {sent_invalid} invalid sent ({rejects}), stored {}",
            e["id"], e["stored"]
        );
    }
    let growth = |v: &[f64]| -> f64 {
        v.iter()
            .zip(&before_rss)
            .map(|(a, b)| a - b)
            .fold(f64::MIN, f64::max)
    };
    eprintln!(
        "flood: {} puts in {secs:.1} s ({rate:.0}/s, {sent_invalid} invalid); agents' VmRSS {before_rss:.0?} MB before, peak {peak_rss:.0?} MB during, {after_rss:.0?} MB after",
        sent_valid + sent_invalid
    );
    // Bounded: the store is full at KEEP per edge, the push channel and the
    // estimator's queue are bounded; a flood costs an agent its channel's
    // worth, not its rate.
    assert!(
        growth(&peak_rss) < FLOOD_RSS_GROWTH_MB && growth(&after_rss) < FLOOD_RSS_GROWTH_MB,
        "memory bounded: {before_rss:.0?} MB before, {peak_rss:.0?} during, {after_rss:.0?} after"
    );
}

/// The flood aims at 100k puts a second; at least a quarter of that must
/// have been sent for the test to claim it survived a flood.
const FLOOD_MIN_RATE: f64 = 25_000.0;

/// Most an agent's resident memory may grow under the flood (MB): measured
/// about 7 MB over 28 MB before (a dev build); twice that, with room for noise.
const FLOOD_RSS_GROWTH_MB: f64 = 16.0;
