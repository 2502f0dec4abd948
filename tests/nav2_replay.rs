//! A recording of what a Nav2 route server puts on zenoh (rmw_zenoh's wire),
//! replayed against `knowmesh nav2`.
//!
//! `tests/ros2/record_rmw_zenoh.py` records a route server's liveliness
//! tokens, its feedback and status samples with their attachments (decoded
//! by rosbags), and one `adjust_edges` round trip. This test plays that
//! server back: the same tokens, the same samples (attachment times moved to
//! now, intervals kept), and a service that answers as the recorded one did
//! (and drops a request without an attachment, as rmw_zenoh does). knowmesh
//! must learn exactly the edges the recorded feedback completes, timed by
//! its attachments, and its push must be answered.
//!
//! The committed recording (`tests/nav2/recordings/`) was made from the fake
//! route server. A user with ROS 2 and rmw_zenoh records a real one and runs
//! `KNOWMESH_REPLAY=rec.jsonl KNOWMESH_REPLAY_GRAPH=graph.geojson cargo test -p knowmesh --test nav2_replay`.

mod common;

use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::standin::{nav2_command, nav2_graph};
use common::*;
use serde_json::Value;

fn hex(s: &str) -> Vec<u8> {
    (0..s.len() / 2)
        .map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).unwrap())
        .collect()
}

/// One recorded publication, in order.
struct Sample {
    key: String,
    payload: Vec<u8>,
    attachment: Vec<u8>,
    /// The attachment's source time (ns).
    stamp: u64,
    decoded: Value,
}

/// The edges the recorded feedback completes, by Nav2's tracker as
/// nav2.md and tests/nav2/CONTROL.md describe it (written from those, not
/// from knowmesh's tracker): from a feedback that enters an edge to the next
/// one, neither a reroute, of the same goal, starting where that edge ends,
/// with no cancel or abort of the goal between them. `(start, end, seconds)`.
fn completed_edges(samples: &[Sample]) -> Vec<(u64, u64, f64)> {
    let mut out = Vec::new();
    let mut prev: Option<(&Value, u64)> = None;
    for s in samples {
        if s.key.contains("/_action/status/") {
            let ended = s.decoded["status_list"]
                .as_array()
                .into_iter()
                .flatten()
                .any(|g| {
                    prev.is_some_and(|(p, _)| g["goal_info"]["goal_id"] == p["goal_id"])
                        && matches!(g["status"].as_i64(), Some(3 | 5 | 6))
                });
            if ended {
                prev = None;
            }
            continue;
        }
        let fb = &s.decoded["feedback"];
        let ids = |f: &Value| {
            (
                f["last_node_id"].as_u64().unwrap(),
                f["next_node_id"].as_u64().unwrap(),
                f["current_edge_id"].as_u64().unwrap(),
            )
        };
        if let Some((p, t)) = prev {
            let pf = &p["feedback"];
            if ids(pf) == ids(fb) && p["goal_id"] == s.decoded["goal_id"] {
                continue; // a repeat
            }
            let (last, next, edge) = ids(pf);
            let completion = edge == 0 && next == 0;
            if p["goal_id"] == s.decoded["goal_id"]
                && pf["rerouted"] == false
                && fb["rerouted"] == false
                && !completion
                && ids(fb).0 == next
            {
                out.push((last, next, (s.stamp - t) as f64 / 1e9));
            }
        }
        prev = Some((&s.decoded, s.stamp));
    }
    out
}

#[test]
fn a_recorded_route_server_replayed_is_learned_from_and_answers_pushes() {
    let recording = std::env::var_os("KNOWMESH_REPLAY")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            workspace_root().join("tests/nav2/recordings/fake-route-server-depot.jsonl")
        });
    let graph = std::env::var_os("KNOWMESH_REPLAY_GRAPH")
        .map(PathBuf::from)
        .unwrap_or_else(|| nav2_graph("depot_graph.geojson"));
    let lines: Vec<Value> = std::fs::read_to_string(&recording)
        .unwrap_or_else(|e| panic!("{}: {e}", recording.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let meta = &lines[0]["args"];
    let (domain, namespace, scorer) = (
        meta["domain"].as_u64().unwrap(),
        meta["namespace"].as_str().unwrap().to_string(),
        meta["scorer"].as_str().unwrap().to_string(),
    );
    let tokens: Vec<String> = lines
        .iter()
        .filter(|r| r["kind"] == "token" && r["op"] != "delete")
        .map(|r| r["key"].as_str().unwrap().to_string())
        .collect();
    let samples: Vec<Sample> = lines
        .iter()
        .filter(|r| r["kind"] == "sample")
        .map(|r| Sample {
            key: r["key"].as_str().unwrap().to_string(),
            payload: hex(r["payload_hex"].as_str().unwrap()),
            attachment: hex(r["attachment_hex"].as_str().unwrap()),
            stamp: r["attachment"]["source_timestamp_ns"].as_u64().unwrap(),
            decoded: r["decoded"].clone(),
        })
        .collect();
    assert!(
        samples.iter().all(|s| !s.decoded.is_null()),
        "the recording has no decoded payloads: record with rosbags installed"
    );
    let service = lines
        .iter()
        .find(|r| r["kind"] == "query" && r["variant"] == "with_attachment")
        .map(|r| r["key"].as_str().unwrap().to_string())
        .expect("a recorded adjust_edges query");
    let reply_payload = hex(lines
        .iter()
        .find(|r| r["kind"] == "reply")
        .expect("a recorded reply")["payload_hex"]
        .as_str()
        .unwrap());
    let want = completed_edges(&samples);
    assert!(!want.is_empty(), "the recording completes no edge");

    // The replayer: the recorded server's session, listening for the agent.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let port = free_port();
    let session = rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        zenoh::open(c).await.unwrap()
    });
    let answered = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let (_queryable, _tokens) = rt.block_on(async {
        let (a, d, reply) = (answered.clone(), dropped.clone(), reply_payload.clone());
        let q = session
            .declare_queryable(service.clone())
            .complete(true)
            .callback(move |query| {
                // As rmw_zenoh's server: no attachment, no reply at all.
                let Some(att) = query.attachment().map(|a| a.to_bytes().into_owned()) else {
                    d.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    return;
                };
                if att.len() < 33 {
                    d.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    return;
                }
                // The reply echoes the request's sequence number and gid, with its own time.
                let mut echo = att[..33].to_vec();
                echo[8..16].copy_from_slice(&(unix_now_ns() as i64).to_le_bytes());
                let (key, payload) = (query.key_expr().clone(), reply.clone());
                a.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tokio::spawn(async move {
                    let _ = query.reply(key, payload).attachment(echo).await;
                });
            })
            .await
            .unwrap();
        let mut toks = Vec::new();
        for t in &tokens {
            toks.push(session.liveliness().declare_token(t.clone()).await.unwrap());
        }
        (q, toks)
    });

    // The agent beside it, in real time (UNIX time, as deployed).
    let fleet = Fleet::new("nav2-replay");
    let mut cmd = nav2_command(&[
        "--id".into(),
        "r1".into(),
        "--graph".into(),
        graph.display().to_string(),
        "--ros-connect".into(),
        format!("tcp/127.0.0.1:{port}"),
        "--ros-namespace".into(),
        namespace.clone(),
        "--ros-domain".into(),
        domain.to_string(),
        "--scorer".into(),
        scorer,
        // The replay sends the recording faster than it was recorded, its
        // stamps moved to now: they run ahead of their arrival by design.
        "--max-stamp-skew".into(),
        "3600".into(),
        "--in-memory".into(),
        "--namespace".into(),
        fleet.namespace.clone(),
        "-l".into(),
        format!("tcp/127.0.0.1:{}", fleet.seed_port),
        "--no-multicast-scouting".into(),
        "--log-observations".into(),
    ]);
    let mut agent = JsonLines::spawn("replay-agent", {
        cmd.stderr(Stdio::inherit());
        cmd
    });
    // Answered: the agent found the server by its token and pushed.
    let deadline = Instant::now() + Duration::from_secs(60);
    while answered.load(std::sync::atomic::Ordering::Relaxed) == 0 {
        assert!(
            Instant::now() < deadline,
            "the agent's push never reached the replayed server"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // The samples, in order, their attachment times moved to now.
    let base = unix_now_ns();
    let first = samples[0].stamp;
    rt.block_on(async {
        for s in &samples {
            let mut att = s.attachment.clone();
            let moved = base + (s.stamp - first);
            att[8..16].copy_from_slice(&(moved as i64).to_le_bytes());
            session
                .put(s.key.clone(), s.payload.clone())
                .attachment(att)
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    });
    let learned = |l: &[Value]| l.iter().filter(|v| v["event"] == "observation").count();
    assert!(
        agent.read_until(Duration::from_secs(30), |l| learned(l) >= want.len()),
        "learned {} of the recording's {} completed edges",
        learned(&agent.seen),
        want.len()
    );
    let got: Vec<&Value> = agent.events("observation");
    assert_eq!(got.len(), want.len(), "{got:?}");
    for (o, (start, end, secs)) in got.iter().zip(&want) {
        assert_eq!(
            (o["origin"].as_str().unwrap(), o["dest"].as_str().unwrap()),
            (format!("n{start}").as_str(), format!("n{end}").as_str())
        );
        let tt = o["travel_time_s"].as_f64().unwrap();
        assert!(
            (tt - secs).abs() < 1e-6,
            "{start}->{end}: {tt} s, recorded {secs} s"
        );
    }
    signal(&agent.child, libc::SIGTERM);
    assert!(agent.read_until(Duration::from_secs(30), |l| l
        .iter()
        .any(|v| v["event"] == "exit")));
    let exit = agent.events("exit")[0].clone();
    assert!(exit["link"]["pushes"].as_u64() >= Some(1), "{exit}");
    assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
    assert_eq!(
        dropped.load(std::sync::atomic::Ordering::Relaxed),
        0,
        "every push had an attachment"
    );
    rt.block_on(async { session.close().await }).unwrap();
}
