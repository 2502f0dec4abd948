//! Multi-process tests of the mesh: real `knowmesh agent` processes, real
//! zenoh sessions on loopback, a unique namespace and free ports each.

mod common;

use protocol::codec::Encode as _;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use common::*;

const FAST: &[&str] = &["--speedup", "400", "--map", "map1"];

fn args<'a>(tasks: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = FAST.to_vec();
    v.extend(["--tasks", tasks]);
    v.extend(extra);
    v
}

/// Rounds of the rogue publisher's eight payloads.
const ROUNDS: u64 = 20;

/// SPARQL `query` on agent `id`'s ontology (`knowmesh sparql`): its
/// results as JSON; the command must succeed.
fn sparql(fleet: &Fleet, id: &str, query: &str) -> serde_json::Value {
    let out = std::process::Command::new(BIN)
        .args(["sparql", id, query, "--settle", "1.5"])
        .args(fleet.client_flags())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("SPARQL results JSON")
}

fn u(v: &serde_json::Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("no {k} in {v}"))
}

#[test]
fn four_agents_end_with_every_observation() {
    let mut fleet = Fleet::new("four");
    for i in 1..=4 {
        fleet.spawn(&format!("r{i}"), &args("3", &[]));
    }
    let mut watch = StatusWatch::new(&fleet);
    let mut made = 0;
    for i in 0..4 {
        made += u(
            &fleet.wait_event(i, "done", Duration::from_secs(120)),
            "made",
        );
    }
    // Every agent holds every observation (pushes in flight have landed).
    watch.wait_stored(&["r1", "r2", "r3", "r4"], made, Duration::from_secs(60));
    // The union the mesh serves, through `knowmesh query`.
    let all = fleet.query("edge/**");
    let distinct: BTreeSet<(String, u64)> = all
        .iter()
        .map(|o| {
            (
                o["robot"].as_str().unwrap().to_string(),
                o["seq"].as_u64().unwrap(),
            )
        })
        .collect();
    // `have`: every agent leaves out what the asker says it holds (r1's
    // seqs 1..=max here), and still sends everything else.
    let r1_max = distinct
        .iter()
        .filter(|(r, _)| r == "r1")
        .map(|(_, s)| *s)
        .max()
        .expect("r1 made observations");
    let rest: BTreeSet<(String, u64)> = fleet
        .query(&format!("edge/**?have=r1:1-{r1_max}"))
        .iter()
        .map(|o| {
            (
                o["robot"].as_str().unwrap().to_string(),
                o["seq"].as_u64().unwrap(),
            )
        })
        .collect();
    let others: BTreeSet<(String, u64)> = distinct
        .iter()
        .filter(|(r, _)| r != "r1")
        .cloned()
        .collect();
    assert!(!others.is_empty());
    assert_eq!(rest, others, "have=r1:1-{r1_max} left out exactly r1's");
    // One agent's ontology through SPARQL on agent/<id>/onto, and as Turtle.
    let results = sparql(
        &fleet,
        "r2",
        "PREFIX km: <https://knowmesh.dev/ontology#> SELECT (COUNT(?o) AS ?n) WHERE { ?o a km:Observation }",
    );
    let n: u64 = results["results"]["bindings"][0]["n"]["value"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        n as usize,
        distinct.len(),
        "SPARQL count on r2 equals the observations made: {results}"
    );
    let refused = std::process::Command::new(BIN)
        .args([
            "sparql",
            "r2",
            "DELETE WHERE { ?s ?p ?o }",
            "--settle",
            "1.5",
        ])
        .args(fleet.client_flags())
        .output()
        .unwrap();
    assert!(!refused.status.success(), "SPARQL updates are refused");
    let exits: Vec<serde_json::Value> = (0..4).map(|i| fleet.stop(i)).collect();
    let made: u64 = exits.iter().map(|e| u(e, "made")).sum();
    assert!(made >= 4, "agents made only {made} observations");
    assert_eq!(
        distinct.len() as u64,
        made,
        "the mesh serves every observation made"
    );
    for e in &exits {
        assert_eq!(
            u(e, "stored"),
            made,
            "agent {} holds every observation: {e}",
            e["id"]
        );
        assert_eq!(u(e, "rejected"), 0);
        assert_eq!(u(e, "tasks_done"), 3);
    }
    // Sequence numbers: 1..n per robot, no gap, no repeat.
    let mut per_robot: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (r, s) in distinct {
        per_robot.entry(r).or_default().push(s);
    }
    for (r, seqs) in per_robot {
        assert_eq!(
            seqs,
            (1..=seqs.len() as u64).collect::<Vec<_>>(),
            "robot {r}"
        );
    }
}

/// Held passes travel with their held time: two agents in the odd-pass
/// world, held on most passes, each end holding every observation of both,
/// each with the held time its robot reported (through pushes and fetches,
/// as wire versions 3 and 1, into each store and out through SPARQL), and
/// nothing is rejected.
#[test]
fn held_passes_arrive_with_their_held_time() {
    let mut fleet = Fleet::new("held");
    let scenario = fleet.root.path().join("held.toml");
    std::fs::write(
        &scenario,
        "[scenario]\nseed = 4\n\n[passes]\nodd = true\nholds_per_hour = 1000.0\nhold_max_s = 60.0\n",
    )
    .unwrap();
    let scenario = scenario.to_str().unwrap().to_string();
    for id in ["r1", "r2"] {
        fleet.spawn(id, &args("3", &["--scenario", &scenario]));
    }
    let mut watch = StatusWatch::new(&fleet);
    let made: u64 = (0..2)
        .map(|i| {
            u(
                &fleet.wait_event(i, "done", Duration::from_secs(120)),
                "made",
            )
        })
        .sum();
    watch.wait_stored(&["r1", "r2"], made, Duration::from_secs(60));
    let q = "PREFIX km: <https://knowmesh.dev/ontology#> \
             PREFIX rdfs: <http://www.w3.org/2000/01/rdf-schema#> \
             SELECT ?name ?seq ?h WHERE { ?o a km:Observation ; km:byRobot ?r ; km:seq ?seq ; \
             km:held ?h . ?r rdfs:label ?name }";
    let held_in = |id: &str| -> BTreeMap<(String, u64), f64> {
        let v = sparql(&fleet, id, q);
        let value = |b: &serde_json::Value, k: &str| b[k]["value"].as_str().unwrap().to_string();
        v["results"]["bindings"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| {
                (
                    (value(b, "name"), value(b, "seq").parse().unwrap()),
                    value(b, "h").parse().unwrap(),
                )
            })
            .collect()
    };
    let (r1, r2) = (held_in("r1"), held_in("r2"));
    assert_eq!(r1.len() as u64, made, "r1 holds every observation: {r1:?}");
    assert_eq!(r1, r2, "both hold the same held times");
    for robot in ["r1", "r2"] {
        let held = r1
            .iter()
            .filter(|((r, _), h)| r == robot && **h > 0.0)
            .count();
        assert!(held > 0, "{robot} reported no held pass: {r1:?}");
    }
    // And through `knowmesh query`: the JSON names the held time.
    let served = fleet.query("edge/**");
    assert!(
        served
            .iter()
            .any(|o| o["held_s"].as_f64().is_some_and(|h| h > 0.0)),
        "no held_s in {served:?}"
    );
    for i in 0..2 {
        let exit = fleet.stop(i);
        assert_eq!(u(&exit, "rejected"), 0, "{exit}");
    }
}

#[test]
fn late_joiner_holds_recent_history_before_its_first_plan() {
    let mut fleet = Fleet::new("late");
    for i in 1..=3 {
        fleet.spawn(&format!("r{i}"), &args("3", &[]));
    }
    let mut made_before = 0;
    for i in 0..3 {
        made_before += u(
            &fleet.wait_event(i, "done", Duration::from_secs(120)),
            "made",
        );
    }
    let late = fleet.spawn("r4", &args("1", &[]));
    let done = fleet.wait_event(late, "done", Duration::from_secs(60));
    assert!(
        u(&done, "caught_up") >= made_before,
        "late joiner caught up {} of {made_before}: {done}",
        u(&done, "caught_up")
    );
    for i in 0..4 {
        fleet.stop(i);
    }
}

#[test]
fn killed_agent_is_still_served_and_resumes_its_sequence() {
    let mut fleet = Fleet::new("kill");
    fleet.spawn("r1", &args("2", &[]));
    let victim = fleet.spawn("r2", &args("2", &[]));
    let mut watch = StatusWatch::new(&fleet);
    let before = fleet.wait_event(victim, "done", Duration::from_secs(120));
    let r1_made = u(
        &fleet.wait_event(0, "done", Duration::from_secs(120)),
        "made",
    );
    let made_before = u(&before, "made");
    // r1 holds all of r2's observations before r2 dies.
    watch.wait_stored(
        &["r1", "r2"],
        r1_made + made_before,
        Duration::from_secs(60),
    );
    fleet.kill(victim);
    // Its observations are still served, by the others.
    let served: BTreeSet<u64> = fleet
        .query("edge/**?robot=r2")
        .iter()
        .map(|o| o["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(
        served.len() as u64,
        made_before,
        "r2's observations are served after it died"
    );
    // Restart on the same data directory: nothing lost, seq continues.
    let again = fleet.spawn("r2", &args("1", &[]));
    let done = fleet.wait_event(again, "done", Duration::from_secs(60));
    assert!(u(&done, "made") >= 1);
    let exit = fleet.stop(again);
    let after: Vec<u64> = {
        let mut v: Vec<u64> = fleet
            .query("edge/**?robot=r2")
            .iter()
            .map(|o| o["seq"].as_u64().unwrap())
            .collect();
        v.sort();
        v
    };
    let total = made_before + u(&exit, "made");
    assert_eq!(
        after,
        (1..=total).collect::<Vec<_>>(),
        "r2's seqs continue with no repeat"
    );
    fleet.stop(0);
}

#[test]
fn no_sharing_agents_never_learn_from_peers() {
    let mut fleet = Fleet::new("nosharing");
    for i in 1..=3 {
        fleet.spawn(&format!("r{i}"), &args("3", &["--no-sharing"]));
    }
    // A sharing agent beside them: once it holds everything, every push and
    // every answer the others could have learned from has crossed the mesh.
    let witness = fleet.spawn("r4", &args("3", &[]));
    let mut watch = StatusWatch::new(&fleet);
    let mut made = 0;
    for i in 0..4 {
        made += u(
            &fleet.wait_event(i, "done", Duration::from_secs(120)),
            "made",
        );
    }
    watch.wait_stored(&["r4"], made, Duration::from_secs(60));
    for i in 0..3 {
        let e = fleet.stop(i);
        assert_eq!(u(&e, "received"), 0, "{e}");
        assert_eq!(u(&e, "fetched"), 0, "{e}");
        assert_eq!(u(&e, "fetches"), 0, "{e}");
        assert_eq!(u(&e, "stored"), u(&e, "made"), "{e}");
    }
    fleet.stop(witness);
}

#[test]
fn rogue_publisher_is_rejected_and_agents_keep_driving() {
    use ontology::Observation;
    let mut fleet = Fleet::new("rogue");
    fleet.spawn("r1", &args("4", &[]));
    fleet.spawn("r2", &args("4", &[]));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let flags = fleet.client_flags();
    rt.block_on(async {
        let zargs = mesh::ZenohArgs {
            namespace: Some(flags[1].clone()),
            connect: vec![flags[3].clone()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            ..Default::default()
        };
        let rogue = mesh::Mesh::open(zargs.to_config().unwrap()).await.unwrap();
        // Connected to both agents before it speaks: their tokens seen, and
        // a link of its own to each (until gossip connects it to the agent
        // it did not dial, samples for that one are brokered by the other,
        // and the switch of routes under load can lose or double one).
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while rogue
            .alive_agents(Duration::from_millis(300))
            .await
            .unwrap()
            != ["r1", "r2"]
            || rogue.session().info().peers_zid().await.count() < 2
        {
            assert!(
                std::time::Instant::now() < deadline,
                "the rogue never saw both agents and linked to each"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let map = ontology::map::load("map1").unwrap();
        let (o, d) = map.edge_ids(0);
        let good = Observation {
            robot: "rogue".into(),
            seq: 1,
            origin: o.into(),
            dest: d.into(),
            started_at: 0,
            finished_at: 1_000_000_000,
            travel_time_s: 1.0,
            held_s: 0.0,
        };
        let key = good.key();
        let mut nan = good.clone();
        nan.travel_time_s = f64::NAN;
        let mut wrong_version = good.encode();
        wrong_version[0] = 99;
        let payloads: Vec<(String, Vec<u8>)> = vec![
            (key.clone(), b"garbage".to_vec()),
            (key.clone(), vec![]),
            (key.clone(), wrong_version),
            (key.clone(), nan.encode()),
            (
                "edge/nowhere/else".into(),
                Observation {
                    origin: "nowhere".into(),
                    dest: "else".into(),
                    ..good.clone()
                }
                .encode(),
            ),
            ("edge/x/y".into(), good.encode()), // key disagrees with payload
            (key.clone(), vec![1u8; 2_000_000]), // huge
            (
                key.clone(),
                Observation {
                    robot: "r1".into(),
                    seq: 999,
                    ..good.clone()
                }
                .encode(),
            ), // impersonation of r1
        ];
        for _ in 0..ROUNDS {
            for (k, p) in &payloads {
                // Blocking, not zenoh's default of dropping under congestion:
                // every sample reaches both agents, so each can be counted.
                rogue
                    .session()
                    .put(k, p.clone())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .unwrap();
            }
        }
        rogue.close(Duration::from_secs(2)).await;
    });
    let d1 = fleet.wait_event(0, "done", Duration::from_secs(120));
    let d2 = fleet.wait_event(1, "done", Duration::from_secs(120));
    let made = u(&d1, "made") + u(&d2, "made");
    // Per round, both agents refuse: two of unknown versions ("garbage"
    // starts with 'g'), two that do not decode (empty, 2 MB), a NaN travel
    // time, an edge not in the map, a key that disagrees with its payload.
    // r1 also refuses the observation claiming to be its own; r2 cannot
    // tell it from r1's without signatures (the secure deployment signs
    // them), so it stores it once and drops the repeats as duplicates.
    let n = ROUNDS;
    let both = [
        ("version", 2 * n),
        ("decode", 2 * n),
        ("invalid", n),
        ("unknown_edge", n),
        ("key_mismatch", n),
    ];
    let mut watch = StatusWatch::new(&fleet);
    watch.wait(
        "every invalid sample refused and counted",
        Duration::from_secs(60),
        |latest| {
            let r = |id: &str, reason: &str| {
                latest
                    .get(id)
                    .and_then(|v| v["rejects"][reason].as_u64())
                    .unwrap_or(0)
            };
            both.iter()
                .all(|&(reason, k)| r("r1", reason) == k && r("r2", reason) == k)
                && r("r1", "impersonation") >= n
        },
    );
    let e1 = fleet.stop(0);
    let e2 = fleet.stop(1);
    for (e, forged) in [(&e1, 0), (&e2, 1)] {
        assert_eq!(u(e, "tasks_done"), 4, "kept driving: {e}");
        assert_eq!(
            u(e, "stored"),
            made + forged,
            "stored none of the rogue's invalid input: {e}"
        );
        for &(reason, k) in &both {
            assert_eq!(e["rejects"][reason].as_u64(), Some(k), "{reason}: {e}");
        }
    }
    // r1 refused the forgery of its own id each time it came: pushed
    // (ROUNDS) and in r2's answers to r1's fetches.
    assert!(e1["rejects"]["impersonation"].as_u64() >= Some(n), "{e1}");
    assert_eq!(e2["rejects"].get("impersonation"), None, "{e2}");
}
