//! `knowmesh nav2 --wire ros2dds` against a real ROS 2 stack: an rclpy
//! route server (real ROS 2 Kilted from PyPI, real Fast DDS, real generated
//! `nav2_msgs` types; `tests/ros2/route_server_node.py`, which never imports
//! knowmesh) behind zenoh's own ROS 2 DDS bridge (`zenoh-plugin-ros2dds`,
//! `tests/ros2/bridge/`). Each robot runs on a ROS domain of its own, with
//! discovery limited to localhost; the agents form a fleet mesh of their own.
//! Set up by `tests/ros2/setup.sh` (`.ci/run` runs it).

mod common;

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::standin::{
    edge_of, graph_edge_ids, nav2_graph, passes_of, Nav2Agent, StandIn, ARRIVAL_DELAY_S,
};
use common::*;
use serde_json::{json, Value};

/// Scripted seconds per wall second in the stand-in, and the agents' speedup.
const SPEEDUP: f64 = 20.0;
const TIME_SCALE: &str = "0.05";
/// The depot graph's route 0 -> 27 runs through edge 10010 (3 -> 5); the
/// best route avoiding it is 10 % longer.
const START: u16 = 0;
const GOAL: u16 = 27;
const SLOW_EDGE: u64 = 10010;

/// The real ROS 2 set-up: the venv's Python and the bridge binary.
struct Ros2 {
    python: PathBuf,
    bridge: PathBuf,
}

fn ros2(test: &str) -> Option<Ros2> {
    let python = std::env::var_os("KNOWMESH_ROS2_PY")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/root/.cache/knowmesh-ci/ros2-venv/bin/python"));
    let bridge = std::env::var_os("KNOWMESH_ROS2_BRIDGE").map(PathBuf::from);
    let has_rclpy = Command::new(&python)
        .args(["-c", "import rclpy, nav2_msgs.srv"])
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match bridge.filter(|b| b.is_file()) {
        Some(bridge) if has_rclpy => Some(Ros2 { python, bridge }),
        _ => {
            prerequisite_missing(
                test,
                "real ROS 2 (tests/ros2/setup.sh, then . $KNOWMESH_ROS2_VENV/knowmesh-ros2.env: \
                 KNOWMESH_ROS2_PY with rclpy and nav2_msgs, KNOWMESH_ROS2_BRIDGE)",
            );
            None
        }
    }
}

/// A ROS domain id no other test of this run uses.
fn domain(k: u32) -> u32 {
    1 + (std::process::id() * 7 + k * 13) % 200
}

/// The real route server for robot `id` on ROS domain `dom`, its bridge
/// listening on `port`, its robot's odometry at 2 scripted Hz (40 samples a
/// wall second at this time scale, as a robot base publishes).
fn real_server(r: &Ros2, id: &str, dom: u32, port: u16) -> StandIn {
    real_server_odom(r, id, dom, port, "2")
}

/// [`real_server`] with odometry at `odom_rate` scripted Hz.
fn real_server_odom(r: &Ros2, id: &str, dom: u32, port: u16, odom_rate: &str) -> StandIn {
    let mut cmd = Command::new(&r.python);
    cmd.arg(workspace_root().join("tests/ros2/route_server_node.py"))
        .arg("--graph")
        .arg(nav2_graph("depot_graph.geojson"))
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args([
            "--domain",
            &dom.to_string(),
            "--namespace",
            &format!("/{id}"),
        ])
        .args([
            "--time-scale",
            TIME_SCALE,
            "--start-node",
            &START.to_string(),
            "--odom-rate",
            odom_rate,
        ])
        .arg("--bridge")
        .arg(&r.bridge)
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("ROS_DOMAIN_ID", dom.to_string());
    StandIn::spawn(&format!("ros2-{id}"), cmd)
}

/// A real robot held mid-edge (a person in the aisle) for HOLD scripted
/// seconds: its odometry (a real rclpy publisher, Fast DDS, through the
/// bridge) gives the observation the hold as held_s, short of it by at
/// most two odometry intervals and the timer's lateness on a loaded host
/// (2 s here, mission seconds), never over it.
#[test]
fn real_ros2_a_robot_held_mid_edge_learns_the_hold_as_held_time() {
    let Some(r) = ros2("real_ros2_a_robot_held_mid_edge_learns_the_hold_as_held_time") else {
        return;
    };
    const HOLD: f64 = 10.0;
    let fleet = Fleet::new("ros2-held");
    let port = free_port();
    // 100 samples a wall second.
    let mut server = real_server_odom(&r, "r1", domain(4), port, "5");
    let mut agent = Nav2Agent::spawn(&fleet, "r1", port, fleet.seed_port, SPEEDUP, WIRE);
    wait_full_push(&mut server);
    // This stand-in starts a goal where the robot is (START): 0 -> 3 -> 5.
    let (goal, route) = server.navigate(None, 5);
    assert_eq!(
        route.last(),
        Some(&SLOW_EDGE),
        "the route ends with edge {SLOW_EDGE}: {route:?}"
    );
    let ok = server.cmd(json!({"cmd": "hold", "s": HOLD, "edge": SLOW_EDGE, "after_m": 1.0}));
    assert_eq!(ok["event"], "ok", "{ok}");
    let done = server.wait_goal(&goal, Duration::from_secs(120));
    assert_eq!(done["status"], "succeeded", "{done}");
    let g = goal.clone();
    let edge_done = server.wait(Duration::from_secs(60), |v| {
        v["event"] == "edge_done" && v["goal_id"] == g.as_str() && v["edge"] == SLOW_EDGE
    });
    assert!(
        (edge_done["held_s"].as_f64().unwrap() - HOLD).abs() < 1e-6,
        "{edge_done}"
    );
    let n = route.len();
    let got = agent.observations_until("the route's passes", Duration::from_secs(30), |o| {
        o.len() >= n
    });
    let obs = got[n - 1].clone();
    assert_eq!(edge_of(&obs), ("n3".into(), "n5".into()), "{obs}");
    assert!(
        got[..n - 1].iter().all(|o| o["held_s"] == 0.0),
        "the edges before were driven unheld: {got:?}"
    );
    let held = obs["held_s"].as_f64().unwrap();
    eprintln!("real ROS 2: held {HOLD} s, learned {obs}; the node's truth {edge_done}");
    assert!(
        (HOLD - 2.0..=HOLD + 1e-3).contains(&held),
        "held {held} s of a {HOLD} s hold: {obs}"
    );
    let exit = agent.stop();
    assert!(exit["link"]["odometry"].as_u64() > Some(0), "{exit}");
    assert_eq!(exit["link"]["held_passes"], 1, "{exit}");
    assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
}

/// `knowmesh nav2`'s flags for a Fast DDS robot behind the bridge.
const WIRE: &[&str] = &["--wire", "ros2dds", "--dds-rmw", "fastrtps"];

/// Each edge completed in the tracker's terms, from the node's own
/// publication stamps: `(start, end, seconds)`.
fn tracker_times(s: &StandIn, goal_id: &str) -> Vec<(u64, u64, f64)> {
    s.tracker_times(goal_id, SPEEDUP)
        .into_iter()
        .map(|d| (d.start, d.end, d.secs))
        .collect()
}

fn depot_edge_ids() -> BTreeSet<u16> {
    graph_edge_ids("depot_graph.geojson")
}

/// Waits until the real service stored a cost for every edge id.
fn wait_full_push(s: &mut StandIn) -> std::collections::BTreeMap<u16, f64> {
    let ids = depot_edge_ids();
    let costs = s.costs_until("every edge id stored", Duration::from_secs(90), |c| {
        c.keys().copied().collect::<BTreeSet<_>>() == ids
    });
    assert_eq!(
        costs.keys().copied().collect::<BTreeSet<_>>(),
        ids,
        "{}: every edge id stored",
        s.name
    );
    costs
}

#[test]
fn real_ros2_route_tracking_becomes_observations_with_the_nodes_times() {
    let Some(r) = ros2("real_ros2_route_tracking_becomes_observations_with_the_nodes_times") else {
        return;
    };
    let fleet = Fleet::new("ros2-learn");
    let port = free_port();
    let mut server = real_server(&r, "r1", domain(1), port);
    let mut agent = Nav2Agent::spawn(&fleet, "r1", port, fleet.seed_port, SPEEDUP, WIRE);
    wait_full_push(&mut server);
    let (goal, edges) = server.navigate(None, GOAL);
    let done = server.wait_goal(&goal, Duration::from_secs(120));
    assert_eq!(done["status"], "succeeded", "{done}");
    let want = tracker_times(&server, &goal);
    assert_eq!(want.len(), edges.len(), "{want:?}");
    let got = agent.observations_until("the completed edges", Duration::from_secs(30), |o| {
        o.len() >= want.len()
    });
    assert_eq!(
        got.len(),
        want.len(),
        "exactly the completed edges: {got:?}"
    );
    for (o, (s, e, secs)) in got.iter().zip(&want) {
        assert_eq!(edge_of(o), (format!("n{s}"), format!("n{e}")));
        // Arrival times through DDS, the bridge and zenoh: each end late by
        // the delivery's delay (in mission seconds: times the speedup).
        let tt = o["travel_time_s"].as_f64().unwrap();
        assert!(
            (tt - secs).abs() < ARRIVAL_DELAY_S * SPEEDUP,
            "{s}->{e}: recorded {tt} s, node {secs} s"
        );
    }
    let exit = agent.stop();
    assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
    assert!(exit["link"]["unacknowledged"].as_u64() >= Some(1), "{exit}");
}

#[test]
fn real_ros2_robots_learn_from_each_other_through_the_bridge() {
    let Some(r) = ros2("real_ros2_robots_learn_from_each_other_through_the_bridge") else {
        return;
    };
    let fleet = Fleet::new("ros2-decisive");
    let (pa, pb) = (free_port(), free_port());
    let mut a = real_server(&r, "ra", domain(2), pa);
    let mut b = real_server(&r, "rb", domain(3), pb);
    let mut agent_a = Nav2Agent::spawn(&fleet, "ra", pa, fleet.seed_port, SPEEDUP, WIRE);
    let mut agent_b = Nav2Agent::spawn(&fleet, "rb", pb, free_port(), SPEEDUP, WIRE);
    let nominal = wait_full_push(&mut b)[&(SLOW_EDGE as u16)];
    wait_full_push(&mut a);
    // B's route before: through the edge.
    let (goal, before) = b.navigate(None, GOAL);
    b.cmd(json!({"cmd": "cancel"}));
    b.wait_goal(&goal, Duration::from_secs(60));
    assert!(before.contains(&SLOW_EDGE), "{before:?}");
    // Back to the start, wherever the cancel found B: under load the first
    // goal can run on, even to its end, before the cancel lands.
    let (home, _) = b.navigate(None, START);
    let done = b.wait_goal(&home, Duration::from_secs(60));
    assert_eq!(done["status"], "succeeded", "B back to its start: {done}");
    for s in [&mut a, &mut b] {
        assert_eq!(
            s.cmd(json!({"cmd": "set_factor", "edge": SLOW_EDGE, "factor": 4.0}))["event"],
            "ok"
        );
    }
    let (goal_a, route_a) = a.navigate(None, GOAL);
    assert!(route_a.contains(&SLOW_EDGE), "{route_a:?}");
    agent_a.observations_until("A learned the slow edge", Duration::from_secs(120), |o| {
        o.iter().any(|o| edge_of(o) == ("n3".into(), "n5".into()))
    });
    let seen = Instant::now();
    let held = b.costs_until(
        "B's real server holds the slow cost",
        Duration::from_secs(60),
        |c| {
            c.get(&(SLOW_EDGE as u16))
                .is_some_and(|&x| x > 1.5 * nominal)
        },
    );
    let latency = seen.elapsed();
    let new_cost = held[&(SLOW_EDGE as u16)];
    assert!(
        new_cost > 1.5 * nominal,
        "B's real route server holds {new_cost} (nominal {nominal})"
    );
    a.wait_goal(&goal_a, Duration::from_secs(120));
    // B's cancelled first goal, or its way back, may have driven it: only
    // the goal routed after the slow cost was held must keep off it.
    let earlier = agent_b.observations();
    let before_goal_b = passes_of(&earlier, "n3", "n5");
    let (goal_b, after) = b.navigate(Some(START), GOAL);
    assert!(
        !after.is_empty() && !after.contains(&SLOW_EDGE),
        "B's real route server routes around it: {after:?}"
    );
    b.wait_goal(&goal_b, Duration::from_secs(120));
    // Every edge of the goal recorded, so that a pass of the slow edge
    // would be among them.
    let driven = tracker_times(&b, &goal_b).len();
    let all =
        agent_b.observations_beyond("B's observations of its second goal", earlier.len(), driven);
    assert_eq!(
        passes_of(&all, "n3", "n5"),
        before_goal_b,
        "B drove the slow edge in the goal routed around it ({before_goal_b} passes before it)"
    );
    eprintln!(
        "ros2 decisive: B's real route server held {:.1} s for edge {SLOW_EDGE} (nominal {:.1} s) \
         {latency:.2?} after A's agent recorded it; B's route before {before:?}, after {after:?}; \
         B drove it {before_goal_b} times before",
        new_cost * SPEEDUP,
        nominal * SPEEDUP
    );
    agent_a.stop();
    agent_b.stop();
}

#[test]
fn the_real_generators_type_hashes_equal_knowmeshs_constants() {
    let Some(r) = ros2("the_real_generators_type_hashes_equal_knowmeshs_constants") else {
        return;
    };
    let out = Command::new(&r.python)
        .arg(workspace_root().join("tests/ros2/type_hashes.py"))
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let hashes: Value = serde_json::from_slice(&out.stdout).unwrap();
    use knowmesh_nav2::types::{DYNAMIC_EDGES, FEEDBACK_MESSAGE, GOAL_STATUS_ARRAY};
    for t in [DYNAMIC_EDGES, FEEDBACK_MESSAGE, GOAL_STATUS_ARRAY] {
        let real = &hashes[t.name];
        // What the compiled type support reports, and the generated .json.
        assert_eq!(
            real["typesupport"].as_str(),
            Some(t.hash),
            "{}: {real}",
            t.name
        );
        assert_eq!(real["json"].as_str(), Some(t.hash), "{}: {real}", t.name);
    }
}
