//! Closed edges on the mesh: an operator's `knowmesh close` reaches every
//! agent, the robots plan around it, `knowmesh open` ends it, and an agent
//! restarted on its data dir still holds what is closed.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use serde_json::Value;

/// The wet aisle's middle, both ways: the short way between the map's two
/// halves, which robots cross often.
const AISLE: [(&str, &str); 2] = [("j_2_1", "j_3_1"), ("j_3_1", "j_2_1")];

/// `knowmesh close|open <edge> ...` against the fleet; its JSON line.
fn operator(fleet: &Fleet, args: &[&str]) -> Value {
    let out = Command::new(BIN)
        .args(args)
        .args(fleet.client_flags())
        .output()
        .expect("run knowmesh");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "knowmesh {args:?}: {stderr}");
    let line = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(line.trim()).unwrap_or_else(|e| panic!("{e}: {line} {stderr}"))
}

/// Observations of the aisle's two edges, as the fleet serves them.
fn aisle_observations(fleet: &Fleet) -> Vec<Value> {
    AISLE
        .iter()
        .flat_map(|(o, d)| fleet.query(&format!("edge/{o}/{d}?since=0")))
        .collect()
}

/// Whether status `s` lists the aisle edge `o -> d` closed by `by`.
fn lists(s: &Value, o: &str, d: &str, by: &str) -> bool {
    s["closed"].as_array().is_some_and(|c| {
        c.iter()
            .any(|e| e["origin"] == o && e["dest"] == d && e["by"] == by)
    })
}

#[test]
fn an_operators_closure_reaches_every_agent_the_robots_go_around_it_and_open_ends_it() {
    let mut fleet = Fleet::new("closures");
    let ids = ["r1", "r2", "r3"];
    for id in ids {
        fleet.spawn(id, &["--map", "map1", "--tasks", "400"]);
    }
    let mut watch = StatusWatch::new(&fleet);
    // The robots use the aisle while it is open (a positive control for
    // what follows).
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        let seen = aisle_observations(&fleet).len();
        if seen >= 3 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "robots drove the wet aisle {seen} times in 90 s, not 3: the test would prove nothing"
        );
        std::thread::sleep(Duration::from_millis(500));
    }

    let mut since = 0;
    for (o, d) in AISLE {
        let edge = format!("{o}/{d}");
        let line = operator(
            &fleet,
            &[
                "close", &edge, "--for", "6h", "--why", "pallet", "--as", "ops",
            ],
        );
        assert_eq!(line["event"], "closed", "{line}");
        assert_eq!(
            line["agents_holding"],
            serde_json::json!(ids),
            "every agent holds it: {line}"
        );
        since = since.max(line["since"].as_u64().unwrap());
    }
    watch.wait(
        "every agent lists the aisle closed",
        Duration::from_secs(20),
        |l| {
            ids.iter().all(|id| {
                l.get(*id)
                    .is_some_and(|s| AISLE.iter().all(|(o, d)| lists(s, o, d, "ops")))
            })
        },
    );
    // The robots keep driving, around the aisle: each makes ten more
    // traversals, none of them entering it after the closure (one on it
    // when the closure came may finish it).
    let made = |l: &std::collections::BTreeMap<String, Value>, id: &str| {
        l.get(id)
            .and_then(|s| s["counters"]["made"].as_u64())
            .unwrap_or(0)
    };
    let before: Vec<u64> = ids.iter().map(|id| made(&watch.latest, id)).collect();
    watch.wait("ten more traversals each", Duration::from_secs(90), |l| {
        ids.iter().zip(&before).all(|(id, b)| made(l, id) >= b + 10)
    });
    let entered_after: Vec<Value> = aisle_observations(&fleet)
        .into_iter()
        .filter(|o| o["started_at"].as_u64().unwrap() > since)
        .collect();
    assert!(
        entered_after.is_empty(),
        "robots entered the closed aisle: {entered_after:?}"
    );

    // Opened (one way): it is no longer listed, and robots drive it again.
    let line = operator(&fleet, &["open", "j_2_1/j_3_1", "--as", "ops"]);
    assert_eq!(line["event"], "opened", "{line}");
    let opened_at = line["since"].as_u64().unwrap();
    watch.wait(
        "no agent lists j_2_1 -> j_3_1",
        Duration::from_secs(20),
        |l| {
            ids.iter().all(|id| {
                l.get(*id).is_some_and(|s| {
                    !lists(s, "j_2_1", "j_3_1", "ops") && lists(s, "j_3_1", "j_2_1", "ops")
                })
            })
        },
    );
    let deadline = Instant::now() + Duration::from_secs(90);
    while !fleet
        .query("edge/j_2_1/j_3_1?since=0")
        .iter()
        .any(|o| o["started_at"].as_u64().unwrap() > opened_at)
    {
        assert!(
            Instant::now() < deadline,
            "no robot drove j_2_1 -> j_3_1 within 90 s of its opening"
        );
        std::thread::sleep(Duration::from_millis(500));
    }

    // Durable: r3 alone, restarted on its data dir, still holds the other way closed.
    for i in 0..fleet.agents.len() {
        fleet.stop(i);
    }
    let mut alone = Fleet {
        namespace: format!("{}-alone", fleet.namespace),
        epoch: fleet.epoch,
        root: tempfile::tempdir().unwrap(),
        seed_port: free_port(),
        agents: Vec::new(),
    };
    let dir = fleet.data_dir("r3").display().to_string();
    let port = alone.seed_port;
    let mut cmd = Command::new(BIN);
    cmd.args(["agent", "--id", "r3", "--map", "map1", "--tasks", "400"])
        .args([
            "--epoch",
            &fleet.epoch.to_string(),
            "--namespace",
            &alone.namespace,
        ])
        .args(["--data-dir", &dir, "-l", &format!("tcp/127.0.0.1:{port}")])
        .arg("--no-multicast-scouting");
    alone.attach("r3", port, cmd);
    let mut watch = StatusWatch::new(&alone);
    watch.wait(
        "r3 lists the other way closed after its restart",
        Duration::from_secs(30),
        |l| {
            l.get("r3").is_some_and(|s| {
                lists(s, "j_3_1", "j_2_1", "ops") && !lists(s, "j_2_1", "j_3_1", "ops")
            })
        },
    );
}

/// Whether status `s` lists `o -> d` closed by a robot, as learned at a
/// blocked aisle.
fn lists_learned(s: &Value, o: &str, d: &str) -> bool {
    s["closed"].as_array().is_some_and(|c| {
        c.iter().any(|e| {
            e["origin"] == o
                && e["dest"] == d
                && e["issuer"] == "robot"
                && e["why"].as_str().is_some_and(|w| w.contains("blocked"))
        })
    })
}

#[test]
fn robots_that_meet_a_blocked_aisle_close_it_for_the_fleet_and_never_drive_it() {
    let mut fleet = Fleet::new("blocked");
    // The world shuts the aisle, both ways, for the whole run.
    let scenario = fleet.root.path().join("blocked.toml");
    std::fs::write(
        &scenario,
        "[scenario]\nseed = 1\n[[blocks.at]]\norigin = \"j_2_1\"\ndest = \"j_3_1\"\n\
         from_s = 0.0\nto_s = 1e7\n",
    )
    .unwrap();
    let ids = ["r1", "r2", "r3"];
    for id in ids {
        fleet.spawn(
            id,
            &[
                "--map",
                "map1",
                "--tasks",
                "400",
                "--scenario",
                scenario.to_str().unwrap(),
            ],
        );
    }
    let mut watch = StatusWatch::new(&fleet);
    // Robots crossing between the map's halves meet the aisle shut; two
    // stops close it, for every agent (an edge at a time: the stops were on
    // the way they tried).
    watch.wait(
        "every agent lists a learned closure of the blocked aisle",
        Duration::from_secs(120),
        |l| {
            ids.iter().all(|id| {
                l.get(*id)
                    .is_some_and(|s| AISLE.iter().any(|(o, d)| lists_learned(s, o, d)))
            })
        },
    );
    // The robots keep driving; none ever drove the shut aisle.
    let made = |l: &std::collections::BTreeMap<String, Value>, id: &str| {
        l.get(id)
            .and_then(|s| s["counters"]["made"].as_u64())
            .unwrap_or(0)
    };
    let before: Vec<u64> = ids.iter().map(|id| made(&watch.latest, id)).collect();
    watch.wait("five more traversals each", Duration::from_secs(90), |l| {
        ids.iter().zip(&before).all(|(id, b)| made(l, id) >= b + 5)
    });
    let driven = aisle_observations(&fleet);
    assert!(
        driven.is_empty(),
        "robots drove the blocked aisle: {driven:?}"
    );
}
