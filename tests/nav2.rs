//! `knowmesh nav2` against route-server stand-ins (tests/nav2/CONTROL.md):
//! the fake route server, written from Nav2's and rmw_zenoh's documents
//! with `eclipse-zenoh` and `rosbags`, never from knowmesh's code. Real
//! processes, real zenoh: each robot's stand-in listens as the robot's ROS
//! session, its `knowmesh nav2` connects to it, and the agents form a fleet
//! mesh of their own.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant};

use common::standin::{
    edge_of, graph_edge_ids, nav2_graph, passes_of, python, Nav2Agent, StandIn, ARRIVAL_DELAY_S,
};
use common::*;
use serde_json::{json, Value};

/// Scripted seconds per wall second in the stand-ins, and the agents'
/// matching speedup: mission seconds are the script's seconds.
const SPEEDUP: f64 = 50.0;
const TIME_SCALE: &str = "0.02";

/// The depot graph's route 0 -> 27 runs through edge 10010 (3 -> 5, 6.2 m);
/// the best route avoiding it is 10 % longer.
const START: u16 = 0;
const GOAL: u16 = 27;
const SLOW_EDGE: u64 = 10010;

/// A fake route server for robot `id` on the depot graph, listening on `port`,
/// its robot's odometry at [`ODOM_RATE`] unless `extra` says otherwise.
fn fake(py: &Path, id: &str, port: u16, extra: &[&str]) -> StandIn {
    let mut args: Vec<String> = vec![
        "--listen".into(),
        format!("tcp/127.0.0.1:{port}"),
        "--namespace".into(),
        format!("/{id}"),
        "--time-scale".into(),
        TIME_SCALE.into(),
        "--start-node".into(),
        START.to_string(),
    ];
    if !extra.contains(&"--graph") {
        args.extend([
            "--graph".into(),
            nav2_graph("depot_graph.geojson").display().to_string(),
        ]);
    }
    if !extra.contains(&"--odom-rate") {
        args.extend(["--odom-rate".into(), ODOM_RATE.to_string()]);
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    StandIn::fake(py, &format!("fake-{id}"), &args)
}

/// Edge ids of the depot graph (one cost each).
fn depot_edge_ids() -> BTreeSet<u16> {
    graph_edge_ids("depot_graph.geojson")
}

/// The edges goal `goal_id` completed, in mission seconds:
/// `(edge id, start, end, seconds)` in order.
fn tracker_times(fake: &StandIn, goal_id: &str) -> Vec<(u64, u64, u64, f64)> {
    fake.tracker_times(goal_id, SPEEDUP)
        .into_iter()
        .map(|d| (d.edge, d.start, d.end, d.secs))
        .collect()
}

/// One robot with its fake route server and its agent.
struct Robot {
    fake: StandIn,
    agent: Nav2Agent,
}

fn robot(
    py: &Path,
    fleet: &Fleet,
    id: &str,
    mesh_port: u16,
    fake_args: &[&str],
    agent_args: &[&str],
) -> Robot {
    let ros_port = free_port();
    let fake = fake(py, id, ros_port, fake_args);
    let agent = Nav2Agent::spawn(fleet, id, ros_port, mesh_port, SPEEDUP, agent_args);
    Robot { fake, agent }
}

/// Waits until the robot's route server holds a cost for every edge id.
fn wait_full_push(r: &mut Robot) -> std::collections::BTreeMap<u16, f64> {
    let ids = depot_edge_ids();
    let costs = r
        .fake
        .costs_until("every edge id got a cost", Duration::from_secs(60), |c| {
            c.keys().copied().collect::<BTreeSet<_>>() == ids
        });
    assert_eq!(
        costs.keys().copied().collect::<BTreeSet<_>>(),
        ids,
        "{}: every edge id got a cost",
        r.fake.name
    );
    assert!(costs.values().all(|&c| c > 0.0), "{:?}", costs);
    costs
}

/// rmw_zenoh publishes route-tracking feedback with zenoh's `Drop`: under
/// congestion a message is lost and nobody is told. The link sees the gap
/// in its sequence numbers and says so (`feedback_lost`), learns every
/// edge it saw whole, and never times the two the lost message hid: the
/// one the robot was on (cut) and the one it entered.
#[test]
fn a_lost_feedback_message_is_counted_and_hides_only_the_two_edges_around_it() {
    let Some(py) =
        python("a_lost_feedback_message_is_counted_and_hides_only_the_two_edges_around_it")
    else {
        return;
    };
    let fleet = Fleet::new("nav2-lost-feedback");
    let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &[], &[]);
    wait_full_push(&mut r);
    let mut watch = StatusWatch::new(&fleet);
    // A goal's feedback: its start (rerouted), entering edge 0, edge 1,
    // edge 2, ...: the one entering edge 2 is lost.
    let ok = r.fake.cmd(json!({"cmd": "drop_feedback", "after": 3}));
    assert_eq!(ok["event"], "ok", "{ok}");
    let (goal, _) = r.fake.navigate(Some(START), GOAL);
    let done = r.fake.wait_goal(&goal, Duration::from_secs(60));
    assert_eq!(done["status"], "succeeded", "{done}");
    let driven = tracker_times(&r.fake, &goal);
    assert!(driven.len() >= 5, "a route long enough: {driven:?}");
    let want: Vec<(String, String)> = driven
        .iter()
        .enumerate()
        .filter(|(i, _)| ![1, 2].contains(i))
        .map(|(_, d)| (format!("n{}", d.1), format!("n{}", d.2)))
        .collect();
    watch.wait(
        "r1's link counts the lost feedback",
        Duration::from_secs(30),
        |l| {
            l.get("r1")
                .is_some_and(|v| v["robot_link"]["feedback_lost"] == 1)
        },
    );
    let status = watch.latest["r1"]["robot_link"].clone();
    let got = r
        .agent
        .observations_until("the edges seen whole", Duration::from_secs(30), |o| {
            o.len() >= want.len()
        });
    let got: Vec<(String, String)> = got.iter().map(edge_of).collect();
    assert_eq!(
        got, want,
        "every edge learned but the one the robot was on when the message was lost and the \
         one it entered"
    );
    let exit = r.agent.stop();
    assert_eq!(
        (
            &exit["link"]["feedback_lost"],
            &exit["link"]["cut"],
            &exit["link"]["learned"]
        ),
        (&json!(1), &json!(1), &json!(want.len())),
        "one message lost, one edge cut, the rest learned: {exit} (status {status})"
    );
    assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
}

#[test]
fn completed_edges_become_observations_and_cut_ones_never() {
    let Some(py) = python("completed_edges_become_observations_and_cut_ones_never") else {
        return;
    };
    let fleet = Fleet::new("nav2-learn");
    let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &[], &[]);
    wait_full_push(&mut r);

    // A route driven to the end, then three cut on their third edge: by a
    // cancel, an abort, and a reroute (which goes on to the goal).
    let mut goals = Vec::new();
    let (goal, edges) = r.fake.navigate(None, GOAL);
    let done = r.fake.wait_goal(&goal, Duration::from_secs(60));
    assert_eq!(done["status"], "succeeded");
    assert_eq!(
        tracker_times(&r.fake, &goal).len(),
        edges.len(),
        "every edge completed"
    );
    goals.push(goal);
    for how in ["cancel", "abort", "reroute"] {
        let (goal, edges) = r.fake.navigate(Some(START), GOAL);
        let third = edges[2];
        r.fake.wait(Duration::from_secs(30), |v| {
            v["event"] == "feedback" && v["goal_id"] == goal.as_str() && v["edge"] == third
        });
        // On the third edge now (it takes a few hundred ms): cut it.
        let reply = r.fake.cmd(json!({"cmd": how}));
        assert_eq!(reply["event"], "ok", "{how}: {reply}");
        let done = r.fake.wait_goal(&goal, Duration::from_secs(60));
        let want = match how {
            "cancel" => "canceled",
            "abort" => "aborted",
            _ => "succeeded",
        };
        assert_eq!(done["status"], want, "{how}: {done}");
        if how != "reroute" {
            // Stopped on the third edge: the two before it were completed.
            assert_eq!(tracker_times(&r.fake, &goal).len(), 2, "{how}");
        }
        goals.push(goal);
    }
    // A last goal: its first observation means every earlier one was taken
    // (the link handles feedback in order).
    let want: Vec<(u64, u64, u64, f64)> = goals
        .iter()
        .flat_map(|g| tracker_times(&r.fake, g))
        .collect();
    let n = want.len();
    let (barrier, _) = r.fake.navigate(Some(START), GOAL);
    r.fake.wait_goal(&barrier, Duration::from_secs(60));
    let deadline = Instant::now() + Duration::from_secs(60);
    while r.agent.observations().len() <= n && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let got = r.agent.observations();
    let barrier_first = tracker_times(&r.fake, &barrier);
    let (_, s0, e0, _) = barrier_first
        .first()
        .copied()
        .expect("the barrier's first edge");
    assert!(
        got.len() > n,
        "the barrier goal's first edge arrived: {} of {}",
        got.len(),
        n + 1
    );
    assert_eq!(
        edge_of(&got[n]),
        (format!("n{s0}"), format!("n{e0}")),
        "exactly the {n} edges completed before it came first: {got:?}"
    );
    for (o, (edge, start, end, secs)) in got.iter().zip(&want) {
        assert_eq!(
            edge_of(o),
            (format!("n{start}"), format!("n{end}")),
            "edge {edge}: {got:?}"
        );
        let tt = o["travel_time_s"].as_f64().unwrap();
        // Both ends are the stand-in's own attachment stamps: equal to the ns.
        assert!(
            (tt - secs).abs() < 1e-6,
            "edge {edge}: recorded {tt} s, tracker {secs} s"
        );
    }
    let exit = r.agent.stop();
    assert_eq!(exit["link"]["cut"], 3, "one edge cut by each: {exit}");
    assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
}

#[test]
fn a_robot_learns_a_slow_edge_and_another_robots_route_avoids_it() {
    let Some(py) = python("a_robot_learns_a_slow_edge_and_another_robots_route_avoids_it") else {
        return;
    };
    let fleet = Fleet::new("nav2-decisive");
    let mut a = robot(&py, &fleet, "ra", fleet.seed_port, &[], &[]);
    let mut b = robot(&py, &fleet, "rb", free_port(), &[], &[]);
    let mut c = robot(&py, &fleet, "rc", free_port(), &[], &[]);
    let mut watch = StatusWatch::new(&fleet);
    let b_before = wait_full_push(&mut b);
    let nominal = b_before[&(SLOW_EDGE as u16)];
    wait_full_push(&mut a);
    wait_full_push(&mut c);

    // B's route before: through the edge (cancelled at once, before it).
    let (goal, before) = b.fake.navigate(None, GOAL);
    b.fake.cmd(json!({"cmd": "cancel"}));
    b.fake.wait_goal(&goal, Duration::from_secs(30));
    assert!(
        before.contains(&SLOW_EDGE),
        "B's first route uses edge {SLOW_EDGE}: {before:?}"
    );

    // The edge becomes four times slower, for every robot; only A drives it.
    for r in [&mut a, &mut b, &mut c] {
        let ok = r
            .fake
            .cmd(json!({"cmd": "set_factor", "edge": SLOW_EDGE, "factor": 4.0}));
        assert_eq!(ok["event"], "ok", "{ok}");
    }
    let (goal_a, route_a) = a.fake.navigate(None, GOAL);
    assert!(route_a.contains(&SLOW_EDGE), "A drives it: {route_a:?}");
    let (seen_at, obs) = a.agent.wait(Duration::from_secs(60), |v| {
        v["event"] == "observation" && v["origin"] == "n3" && v["dest"] == "n5"
    });
    let slow_s = obs["travel_time_s"].as_f64().unwrap();
    // B's route server holds the new cost, pushed by B's agent, which never drove it.
    let held = b.fake.costs_until(
        "B's server holds the slow cost",
        Duration::from_secs(30),
        |c| {
            c.get(&(SLOW_EDGE as u16))
                .is_some_and(|&x| x > 1.5 * nominal)
        },
    );
    let latency = seen_at.elapsed();
    let new_cost = held[&(SLOW_EDGE as u16)];
    assert!(
        new_cost > 1.5 * nominal,
        "B's server holds {new_cost} (nominal {nominal})"
    );
    a.fake.wait_goal(&goal_a, Duration::from_secs(60));
    // Should B's first goal have reached the edge before its cancel did,
    // only the goal routed after the slow cost was held must keep off it.
    let earlier = b.agent.observations();
    let before_goal_b = passes_of(&earlier, "n3", "n5");
    let (goal_b, after) = b.fake.navigate(Some(START), GOAL);
    assert!(
        !after.is_empty() && !after.contains(&SLOW_EDGE),
        "B's route avoids edge {SLOW_EDGE}: {after:?}"
    );
    b.fake.wait_goal(&goal_b, Duration::from_secs(60));
    // Every edge of the goal recorded, so that a pass of the slow edge
    // would be among them.
    let driven = tracker_times(&b.fake, &goal_b).len();
    let all = learned_beyond(
        &mut b,
        &mut watch,
        "B's observations of its second goal",
        earlier.len(),
        driven,
    );
    assert_eq!(
        passes_of(&all, "n3", "n5"),
        before_goal_b,
        "B drove the slow edge in the goal routed around it ({before_goal_b} passes before it)"
    );
    // C's server has it too: the whole fleet learned.
    let c_cost = c.fake.costs_until(
        "C's server holds the slow cost",
        Duration::from_secs(30),
        |c| {
            c.get(&(SLOW_EDGE as u16))
                .is_some_and(|&x| x > 1.5 * nominal)
        },
    )[&(SLOW_EDGE as u16)];
    assert!(
        c_cost > 1.5 * nominal,
        "C's route server holds {c_cost} for edge {SLOW_EDGE} (nominal {nominal}): C never \
         drove it, the fleet told it"
    );
    // And only that edge: B's other edges stay near what they were.
    let b_after = b.fake.costs();
    let mut moved: Vec<(u16, f64)> = b_before
        .iter()
        .filter(|(id, _)| **id != SLOW_EDGE as u16)
        .map(|(id, was)| (*id, b_after[id] / was))
        .collect();
    moved.sort_by(|x, y| (x.1 - 1.0).abs().total_cmp(&(y.1 - 1.0).abs()));
    let median = moved[moved.len() / 2].1;
    eprintln!(
        "decisive: B's other {} edges moved by a factor of {median:.3} (median), {:?} (most)",
        moved.len(),
        moved.last()
    );
    eprintln!(
        "decisive: A took {slow_s:.1} s on edge {SLOW_EDGE} (nominal {:.1} s); B's route server \
         held {:.1} s ({new_cost:.3} wall s) {latency:.2?} after A's agent recorded it; C's {:.1} s; \
         B's route before {before:?}, after {after:?}",
        nominal * SPEEDUP,
        new_cost * SPEEDUP,
        c_cost * SPEEDUP
    );
    for r in [&mut a, &mut b, &mut c] {
        let exit = r.agent.stop();
        assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
    }
}

/// Midpoints of the depot graph's edges, by id (an id some edges share
/// has the midpoint of each).
fn depot_midpoints() -> BTreeMap<u16, Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(nav2_graph("depot_graph.geojson")).unwrap();
    let g: Value = serde_json::from_str(&text).unwrap();
    let mut mids: BTreeMap<u16, Vec<(f64, f64)>> = BTreeMap::new();
    for f in g["features"].as_array().unwrap() {
        if f["properties"].get("startid").is_none() {
            continue;
        }
        let c = f["geometry"]["coordinates"].as_array().unwrap();
        let xy = |p: &Value| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        let ((x0, y0), (x1, y1)) = (xy(&c[0]), xy(&c[c.len() - 1]));
        let id = f["properties"]["id"].as_u64().unwrap() as u16;
        mids.entry(id)
            .or_default()
            .push(((x0 + x1) / 2.0, (y0 + y1) / 2.0));
    }
    mids
}

/// The half of the depot graph's edge ids farthest from `edge` (an id
/// some edges share: by the nearest of them).
fn far_half(edge: u16) -> BTreeSet<u16> {
    let mids = depot_midpoints();
    let (x, y) = mids[&edge][0];
    let mut by_distance: Vec<(f64, u16)> = mids
        .iter()
        .map(|(id, ms)| {
            let d = ms
                .iter()
                .map(|(mx, my)| (mx - x).hypot(my - y))
                .fold(f64::INFINITY, f64::min);
            (d, *id)
        })
        .collect();
    by_distance.sort_by(|a, b| b.0.total_cmp(&a.0));
    by_distance[..mids.len() / 2].iter().map(|p| p.1).collect()
}

/// The ends of the depot edges of id `id` (some ids are shared), as
/// observations name them.
fn edges_of_id(id: u16) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(nav2_graph("depot_graph.geojson")).unwrap();
    let g: Value = serde_json::from_str(&text).unwrap();
    g["features"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["properties"]["id"] == id && f["properties"].get("startid").is_some())
        .map(|f| {
            let p = &f["properties"];
            (format!("n{}", p["startid"]), format!("n{}", p["endid"]))
        })
        .collect()
}

/// What `r`'s route server holds once its agent stores the fleet's
/// observations of the `driven` passes its robots drove, and has made two
/// full pushes since. Every pass is learned but those that a route-tracking
/// feedback lost on the way hid: rmw_zenoh (and the stand-in) publish
/// feedback with zenoh's `Drop`, and this host runs two tests at a time,
/// each with two or three robots at 50 times real time. A lost message cuts the edge the robot was on and hides
/// the one it entered, so at most two passes for each message a link counts
/// lost (`feedback_lost`); a pass missing with none counted fails.
fn held_once_stored(r: &mut Robot, watch: &mut StatusWatch, driven: u64) -> BTreeMap<u16, f64> {
    let id = r.agent.id.clone();
    let count = |l: &BTreeMap<String, Value>, f: &dyn Fn(&Value) -> &Value| -> u64 {
        l.values().map(|v| f(v).as_u64().unwrap_or(0)).sum()
    };
    watch.wait(
        &format!("{id} stores the fleet's observations of {driven} passes"),
        Duration::from_secs(60),
        |l| {
            let made = count(l, &|v| &v["counters"]["made"]);
            let lost = count(l, &|v| &v["robot_link"]["feedback_lost"]);
            let learned = made == driven || (made < driven && driven - made <= 2 * lost);
            learned && l.get(&id).and_then(|v| v["stored"].as_u64()) == Some(made)
        },
    );
    let lost = count(&watch.latest, &|v| &v["robot_link"]["feedback_lost"]);
    if lost > 0 {
        eprintln!(
            "{id}: the fleet's links lost {lost} route-tracking feedback message(s) on the way \
             (zenoh's Drop): {} of {driven} passes learned",
            count(&watch.latest, &|v| &v["counters"]["made"])
        );
    }
    let pushes = |l: &BTreeMap<String, Value>| l[&id]["robot_link"]["pushes"].as_u64().unwrap();
    let p0 = pushes(&watch.latest);
    watch.wait(
        &format!("{id} pushes twice more after storing them"),
        Duration::from_secs(30),
        |l| pushes(l) >= p0 + 2,
    );
    r.fake.costs()
}

/// `r`'s own observations once it learned the `driven` passes beyond its
/// first `had`, but those a lost feedback hid (see [`held_once_stored`]).
fn learned_beyond(
    r: &mut Robot,
    watch: &mut StatusWatch,
    what: &str,
    had: usize,
    driven: usize,
) -> Vec<Value> {
    let id = r.agent.id.clone();
    let need = (had + driven) as u64;
    let counts = |l: &BTreeMap<String, Value>| {
        l.get(&id).map(|v| {
            let u = |x: &Value| x.as_u64().unwrap_or(0);
            (
                u(&v["counters"]["made"]),
                u(&v["robot_link"]["feedback_lost"]),
            )
        })
    };
    watch.wait(what, Duration::from_secs(30), |l| {
        counts(l)
            .is_some_and(|(made, lost)| made == need || (made < need && need - made <= 2 * lost))
    });
    let (made, lost) = counts(&watch.latest).unwrap();
    if lost > 0 {
        eprintln!(
            "{id}: its link lost {lost} route-tracking feedback message(s) on the way \
             (zenoh's Drop): {made} of {need} passes learned"
        );
    }
    r.agent
        .observations_until(what, Duration::from_secs(30), |o| o.len() as u64 >= made)
}

/// Every edge of `r`'s stand-in driven `factor` times slower.
fn slow_everywhere(r: &mut Robot, factor: f64) {
    for e in depot_edge_ids() {
        let ok = r
            .fake
            .cmd(json!({"cmd": "set_factor", "edge": e, "factor": factor}));
        assert_eq!(ok["event"], "ok", "{ok}");
    }
}

/// Drives `r` from `start` to `goal`; returns the edges it completed.
fn drive(r: &mut Robot, start: u16, goal: u16) -> Vec<u64> {
    let (goal, route) = r.fake.navigate(Some(start), goal);
    let done = r.fake.wait_goal(&goal, Duration::from_secs(60));
    assert_eq!(done["status"], "succeeded", "{done}");
    let driven: Vec<u64> = tracker_times(&r.fake, &goal).iter().map(|d| d.0).collect();
    assert_eq!(
        driven, route,
        "{}: every edge of the route completed",
        r.fake.name
    );
    driven
}

/// One odd pass: robot A held up on edge SLOW_EDGE (3 -> 5) for 8 times
/// its time (a person in the aisle), in a goal of that edge alone, after
/// `history` goals START -> GOAL (through it) at `factor` times nominal;
/// B's route server before and after, and the fleet.
fn odd_pass(py: &Path, estimator: &str, history: usize, factor: f64) -> OddPass {
    let fleet = Fleet::new(&format!("nav2-odd-{estimator}-{history}"));
    let args = ["--estimator", estimator, "--push-every", "1"];
    let mut a = robot(py, &fleet, "ra", fleet.seed_port, &[], &args);
    let mut b = robot(py, &fleet, "rb", free_port(), &[], &args);
    wait_full_push(&mut a);
    wait_full_push(&mut b);
    let mut watch = StatusWatch::new(&fleet);
    slow_everywhere(&mut a, factor);
    let mut driven = Vec::new();
    for _ in 0..history {
        driven.extend(drive(&mut a, START, GOAL));
    }
    assert!(
        driven.contains(&SLOW_EDGE),
        "the history drove edge {SLOW_EDGE}"
    );
    let before = held_once_stored(&mut b, &mut watch, driven.len() as u64);
    // What A learned of its history (all of it, unless a feedback was lost).
    let had = a.agent.observations().len();
    let ok = a
        .fake
        .cmd(json!({"cmd": "set_factor", "edge": SLOW_EDGE, "factor": 8.0 * factor}));
    assert_eq!(ok["event"], "ok", "{ok}");
    let odd = drive(&mut a, 3, 5);
    assert_eq!(odd, [SLOW_EDGE], "the odd goal is edge {SLOW_EDGE} alone");
    driven.extend(odd);
    let ok = a
        .fake
        .cmd(json!({"cmd": "set_factor", "edge": SLOW_EDGE, "factor": factor}));
    assert_eq!(ok["event"], "ok", "{ok}");
    let n = driven.len();
    let odd_s =
        a.agent
            .observations_until("A recorded the odd pass", Duration::from_secs(30), |o| {
                o.len() == had + 1
            })[had]["travel_time_s"]
            .as_f64()
            .unwrap();
    let after = held_once_stored(&mut b, &mut watch, n as u64);
    OddPass {
        fleet,
        a,
        b,
        watch,
        driven: n,
        odd_s,
        before,
        after,
    }
}

struct OddPass {
    fleet: Fleet,
    a: Robot,
    b: Robot,
    watch: StatusWatch,
    driven: usize,
    /// What A recorded for the odd pass (wall s).
    odd_s: f64,
    before: BTreeMap<u16, f64>,
    after: BTreeMap<u16, f64>,
}

/// The far edge that moved most between `before` and `after`: its id and
/// the relative change.
fn most_moved(
    far: &BTreeSet<u16>,
    before: &BTreeMap<u16, f64>,
    after: &BTreeMap<u16, f64>,
) -> (u16, f64) {
    far.iter()
        .map(|id| (*id, after[id] / before[id] - 1.0))
        .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
        .unwrap()
}

/// One odd pass does not re-price the fleet: robot A held up 8 times its
/// nominal time on one edge moves none of the half of the graph farthest
/// from it by more than 10 % on robot B's route server, on a fresh fleet
/// (one normal pass of the edge, in A's first goal, then the odd one) and
/// after a short history (two goals at 1.2 times nominal); with the default estimator and with `fleet`. And
/// a real slowdown of the whole fleet (both robots 1.5 times slower on
/// every edge) still reaches edges nobody drove.
#[test]
fn one_odd_pass_moves_no_far_edge_on_another_robots_route_server() {
    let Some(py) = python("one_odd_pass_moves_no_far_edge_on_another_robots_route_server") else {
        return;
    };
    let far = far_half(SLOW_EDGE as u16);
    for estimator in ["spatial", "fleet"] {
        for (history, factor) in [(1, 1.0), (2, 1.2)] {
            let mut run = odd_pass(&py, estimator, history, factor);
            let nominal = run.before[&(SLOW_EDGE as u16)];
            let (id, moved) = most_moved(&far, &run.before, &run.after);
            eprintln!(
                "odd pass ({estimator}, {history} goals at {factor} x before): A took {:.2} s \
                 on edge {SLOW_EDGE} (B's server held {nominal:.3} s); of the {} far edges, \
                 {id} moved most on B's server: {:+.1} %; the edge itself {:+.1} %",
                run.odd_s,
                far.len(),
                100.0 * moved,
                100.0 * (run.after[&(SLOW_EDGE as u16)] / nominal - 1.0)
            );
            assert!(
                moved.abs() <= 0.10,
                "{estimator}, {history} goals at {factor} x then one odd pass: far edge {id} \
                 moved by {:+.1} % on B's route server (at most 10 %)",
                100.0 * moved
            );
            if history > 1 {
                // Then the whole fleet slows down: both robots, every edge.
                slow_everywhere(&mut run.a, 1.5);
                slow_everywhere(&mut run.b, 1.5);
                let base = run.after.clone();
                let mut driven = run.driven;
                for _ in 0..3 {
                    driven += drive(&mut run.a, START, GOAL).len();
                    driven += drive(&mut run.b, START, GOAL).len();
                }
                let slow = held_once_stored(&mut run.b, &mut run.watch, driven as u64);
                let drove: BTreeSet<(String, String)> = run
                    .a
                    .agent
                    .observations()
                    .iter()
                    .chain(run.b.agent.observations().iter())
                    .map(edge_of)
                    .collect();
                let unseen: Vec<u16> = far
                    .iter()
                    .copied()
                    .filter(|id| edges_of_id(*id).iter().all(|e| !drove.contains(e)))
                    .collect();
                let mut rises: Vec<f64> = unseen.iter().map(|id| slow[id] / base[id]).collect();
                rises.sort_by(f64::total_cmp);
                let median = rises[rises.len() / 2];
                eprintln!(
                    "fleet slowdown ({estimator}): the {} far edges nobody drove rose by \
                     {:+.1} % (median), {:+.1} % (least), {:+.1} % (most) on B's server",
                    unseen.len(),
                    100.0 * (median - 1.0),
                    100.0 * (rises[0] - 1.0),
                    100.0 * (rises[rises.len() - 1] - 1.0)
                );
                // Every robot 1.5 x slower on every edge: the fleet's level
                // rises towards it (from 10 pseudo-passes of a nominal floor).
                assert!(
                    median > 1.15,
                    "{estimator}: a whole fleet 1.5 x slower: the far edges nobody drove rose by \
                     more than 15 % on B's route server (median); they rose {:+.1} %",
                    100.0 * (median - 1.0)
                );
                if estimator == "fleet" {
                    // `fleet` moves every unseen edge by the fleet's level.
                    assert!(
                        rises[0] > 1.15,
                        "fleet: every far edge nobody drove rose by more than 15 %; the least \
                         {:+.1} %",
                        100.0 * (rises[0] - 1.0)
                    );
                }
            }
            let _ = &run.fleet;
            for r in [&mut run.a, &mut run.b] {
                let exit = r.agent.stop();
                assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
            }
        }
    }
}

/// A robot whose clock is `offset` off its agent's host (libfaketime on
/// its stand-in), driving one goal in real time; returns the stand-in, the
/// agent, and the monitor.
fn skewed_robot(
    py: &Path,
    fleet: &Fleet,
    test: &str,
    offset: &str,
) -> Option<(StandIn, Nav2Agent, JsonLines, String)> {
    let env = faketime_env(test, offset)?;
    let ros_port = free_port();
    let args: Vec<String> = [
        "--listen",
        &format!("tcp/127.0.0.1:{ros_port}"),
        "--namespace",
        "/r1",
        "--time-scale",
        "1",
        "--speed",
        "3",
        "--start-node",
        &START.to_string(),
        "--graph",
        &nav2_graph("depot_graph.geojson").display().to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut fake = StandIn::fake_with(py, &format!("fake-r1{offset}"), &args, &env);
    // Real time, as deployed: no --speedup, no --epoch.
    let agent = Nav2Agent::spawn(fleet, "r1", ros_port, fleet.seed_port, 1.0, &[]);
    let m = monitor(fleet);
    fake.costs_until("a first push", Duration::from_secs(60), |c| !c.is_empty());
    let (goal, _) = fake.navigate(None, GOAL);
    fake.wait_goal(&goal, Duration::from_secs(90));
    Some((fake, agent, m, goal))
}

#[test]
fn a_robot_whose_clock_is_far_off_is_timed_by_arrival_and_the_monitor_says_so() {
    let test = "a_robot_whose_clock_is_far_off_is_timed_by_arrival_and_the_monitor_says_so";
    let Some(py) = python(test) else {
        return;
    };
    let fleet = Fleet::new("nav2-skew");
    let Some((fake, mut agent, mut m, goal)) = skewed_robot(&py, &fleet, test, "-40s") else {
        return;
    };
    let want = fake.tracker_times(&goal, 1.0);
    let got = agent.try_observations_until(Duration::from_secs(20), |o| o.len() >= want.len());
    let got = got.unwrap_or_else(|o| o);
    if got.len() != want.len() {
        let exit = agent.stop();
        panic!(
            "every edge learned: {} of {}; the agent's link at exit: {}; the robot's feedback: \
             {:?}; learned: {got:?}",
            got.len(),
            want.len(),
            exit["link"],
            fake.events("feedback")
        );
    }
    // The first feedback of the goal, as stamped (40 s behind) and as it
    // arrived here (now, on the agent's clock).
    let stamped = fake.events("feedback")[0]["stamp_ns"].as_u64().unwrap();
    for (o, d) in got.iter().zip(&want) {
        assert_eq!(edge_of(o), (format!("n{}", d.start), format!("n{}", d.end)));
        // Not from the stamps: 40 s later, by arrival.
        let behind = o["started_at"].as_u64().unwrap() as f64 / 1e9 - stamped as f64 / 1e9;
        assert!(
            (39.0..120.0).contains(&behind),
            "{:?}: timed by arrival, not by a stamp 40 s behind: {o}",
            edge_of(o)
        );
        // By arrival: each end late by the delivery's delay, which on a
        // loaded 2-core host is up to a few hundred ms.
        let tt = o["travel_time_s"].as_f64().unwrap();
        assert!(
            (tt - d.secs).abs() < ARRIVAL_DELAY_S,
            "edge {}: {tt} s against {} s stamped",
            d.edge,
            d.secs
        );
    }
    // The delays cancel along the route (each arrival ends one edge and
    // starts the next): the whole goal is timed as its two ends' delays allow.
    let (got_s, want_s): (f64, f64) = (
        got.iter()
            .map(|o| o["travel_time_s"].as_f64().unwrap())
            .sum(),
        want.iter().map(|d| d.secs).sum(),
    );
    assert!(
        (got_s - want_s).abs() < ARRIVAL_DELAY_S,
        "the goal took {got_s} s by arrival, {want_s} s by its stamps"
    );
    let link = link_until(&mut m, "r1", Duration::from_secs(20), |l| {
        l["clock_skew"].as_u64() >= Some(want.len() as u64)
    });
    let off = link["clock_skew_s"].as_f64().unwrap();
    assert!((off + 40.0).abs() < 0.5, "the offset shown: {link}");
    let log = agent.log.lock().unwrap().join("\n");
    assert_eq!(
        log.matches("the robot's stamps are").count(),
        1,
        "warned once: {log}"
    );
    assert!(
        log.contains("-40.0 s off") && log.contains("chrony or NTP"),
        "{log}"
    );
    drop(log);
    agent.stop();
}

#[test]
fn a_robot_whose_clock_is_a_little_off_is_timed_by_its_own_stamps() {
    let test = "a_robot_whose_clock_is_a_little_off_is_timed_by_its_own_stamps";
    let Some(py) = python(test) else {
        return;
    };
    let fleet = Fleet::new("nav2-near");
    let Some((fake, mut agent, mut m, goal)) = skewed_robot(&py, &fleet, test, "-0.3s") else {
        return;
    };
    let want = fake.tracker_times(&goal, 1.0);
    let got = agent.observations_until("every edge learned", Duration::from_secs(20), |o| {
        o.len() >= want.len()
    });
    assert_eq!(
        got.len(),
        want.len(),
        "no more than the edges driven: {got:?}"
    );
    for (o, d) in got.iter().zip(&want) {
        let tt = o["travel_time_s"].as_f64().unwrap();
        assert!(
            (tt - d.secs).abs() < 1e-6,
            "edge {}: recorded {tt} s, stamped {} s",
            d.edge,
            d.secs
        );
    }
    let link = link_until(&mut m, "r1", Duration::from_secs(20), |l| {
        l["learned"].as_u64() >= Some(want.len() as u64)
    });
    assert_eq!(link["clock_skew"], 0, "{link}");
    agent.stop();
}

/// Drives `r` from START towards GOAL and aborts the goal once the robot
/// is on `edge`; returns when the abort is done.
fn abort_on(r: &mut Robot, edge: u64) {
    let (goal, route) = r.fake.navigate(Some(START), GOAL);
    assert!(
        route.contains(&edge),
        "{}: the route uses edge {edge}: {route:?}",
        r.fake.name
    );
    r.fake.wait(Duration::from_secs(30), |v| {
        v["event"] == "feedback" && v["goal_id"] == goal.as_str() && v["edge"] == edge
    });
    let reply = r.fake.cmd(json!({"cmd": "abort"}));
    assert_eq!(reply["event"], "ok", "{reply}");
    let done = r.fake.wait_goal(&goal, Duration::from_secs(30));
    assert_eq!(done["status"], "aborted", "{done}");
}

#[test]
fn a_robot_stopped_twice_on_an_edge_closes_it_on_every_route_server_until_it_expires() {
    let Some(py) =
        python("a_robot_stopped_twice_on_an_edge_closes_it_on_every_route_server_until_it_expires")
    else {
        return;
    };
    let fleet = Fleet::new("nav2-closure");
    let mut a = robot(&py, &fleet, "ra", fleet.seed_port, &[], &[]);
    let mut b = robot(&py, &fleet, "rb", free_port(), &[], &[]);
    wait_full_push(&mut a);
    wait_full_push(&mut b);
    let mut watch = StatusWatch::new(&fleet);
    let edge = SLOW_EDGE as u16;
    assert!(b.fake.closed().is_empty());
    // Held up on the edge twice: the first is evidence only.
    abort_on(&mut a, SLOW_EDGE);
    // B's agent has taken A's stop (its one closure record so far), and
    // closed nothing.
    watch.wait("rb took ra's stop", Duration::from_secs(20), |l| {
        l.get("rb")
            .is_some_and(|st| st["counters"]["closures"].as_u64() == Some(1))
    });
    assert_eq!(
        watch.latest["rb"]["closed_count"], 0,
        "one stop closes nothing in B's agent: {}",
        watch.latest["rb"]
    );
    assert!(
        b.fake.closed().is_empty(),
        "one stop closes nothing on B's route server: {:?}",
        b.fake.closed()
    );
    abort_on(&mut a, SLOW_EDGE);
    let took = b.fake.closed_until(
        "B's route server has the edge closed",
        Duration::from_secs(2),
        |c| c.contains(&edge),
    );
    a.fake
        .closed_until("A's too", Duration::from_secs(2), |c| c.contains(&edge));
    // B's route server restarts: its closures are gone, and come back.
    let ok = b.fake.cmd(json!({"cmd": "restart", "down_s": 1.0}));
    assert_eq!(ok["event"], "ok", "{ok}");
    b.fake
        .wait(Duration::from_secs(30), |v| v["event"] == "ready");
    b.fake.closed_until(
        "the restarted server has the closure back",
        Duration::from_secs(10),
        |c| c.contains(&edge),
    );
    // A learned closure lasts ten minutes of the fleet's clock (here 50x
    // faster than the wall's: 12 s), then every server is told it is open.
    b.fake.closed_until(
        "the closure expired and was opened",
        Duration::from_secs(30),
        |c| !c.contains(&edge),
    );
    eprintln!("nav2 closure: on B's route server {took:?} after A's second abort");
    for r in [&mut a, &mut b] {
        let exit = r.agent.stop();
        assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
    }
}

/// `knowmesh monitor --json` on the fleet: the agents' status as the fleet sees it.
fn monitor(fleet: &Fleet) -> JsonLines {
    let mut cmd = std::process::Command::new(BIN);
    cmd.args(["monitor", "--json"]).args(fleet.client_flags());
    JsonLines::spawn("monitor", cmd)
}

/// Waits until the monitor shows a status of agent `id`, reported after
/// this call, whose robot link satisfies `pred`; returns that link status.
fn link_until(
    m: &mut JsonLines,
    id: &str,
    timeout: Duration,
    mut pred: impl FnMut(&Value) -> bool,
) -> Value {
    // Statuses already read say what was, not what is now.
    let from = m.seen.len();
    let mut found = None;
    let ok = m.read_until(timeout, |lines| {
        found = lines[from..]
            .iter()
            .filter(|v| v["event"] == "status" && v["id"] == id)
            .map(|v| v["robot_link"].clone())
            .find(|l| pred(l));
        found.is_some()
    });
    let last = m.seen[from..]
        .iter()
        .rev()
        .find(|v| v["event"] == "status" && v["id"] == id)
        .cloned();
    assert!(
        ok,
        "{id}: the link never reached the state wanted within {timeout:?}; last status since \
         the wait began: {last:?}"
    );
    found.unwrap()
}

/// zenoh's gossip off: a peer links only to the endpoints it is given, and
/// in peer-to-peer routing it forwards nothing between its peers.
const NO_GOSSIP: [&str; 2] = ["--cfg", "scouting/gossip/enabled:false"];

#[test]
fn a_full_push_carries_what_the_fetch_before_it_brought() {
    let Some(py) = python("a_full_push_carries_what_the_fetch_before_it_brought") else {
        return;
    };
    // A line: A - C - B. A's pushes reach C and never B, so once B's
    // catch-ups after joining are over, B learns A's observations only by
    // fetching them from C, and B fetches only before a full push (a Nav2
    // agent never plans; the threshold keeps it from pushing in between).
    let fleet = Fleet::new("nav2-full-fetch");
    let mut c = robot(&py, &fleet, "rc", fleet.seed_port, &[], &NO_GOSSIP);
    let mut a = robot(&py, &fleet, "ra", free_port(), &[], &NO_GOSSIP);
    let ros_port = free_port();
    let b_fake = fake(&py, "rb", ros_port, &[]);
    let b_args = [
        &NO_GOSSIP[..],
        &["--push-every", "10", "--push-threshold", "10"],
    ]
    .concat();
    let info = [("RUST_LOG".to_string(), "knowmesh_agent=info".to_string())];
    let b_agent =
        Nav2Agent::spawn_with(&fleet, "rb", ros_port, free_port(), SPEEDUP, &b_args, &info);
    let mut b = Robot {
        fake: b_fake,
        agent: b_agent,
    };
    let nominal = wait_full_push(&mut b)[&(SLOW_EDGE as u16)];
    wait_full_push(&mut a);
    let c_nominal = wait_full_push(&mut c)[&(SLOW_EDGE as u16)];
    // A round of catch-ups after a join lasts at most this long after its
    // first fetch; B's began when it started.
    std::thread::sleep(knowmesh_agent::node::JOIN_CATCH_UP_PATIENCE + Duration::from_secs(2));
    let mark = b.agent.log.lock().unwrap().len();
    let mut m = monitor(&fleet);

    let ok = a
        .fake
        .cmd(json!({"cmd": "set_factor", "edge": SLOW_EDGE, "factor": 4.0}));
    assert_eq!(ok["event"], "ok", "{ok}");
    let (goal, route) = a.fake.navigate(None, GOAL);
    assert!(route.contains(&SLOW_EDGE), "A drives it: {route:?}");
    a.fake.wait_goal(&goal, Duration::from_secs(60));
    // C holds every pass of A's (its last ones may still be on their way
    // when the goal ends), so B's fetch can bring them all.
    let n = route.len() as u64;
    let stored = m.read_until(Duration::from_secs(30), |lines| {
        lines
            .iter()
            .any(|v| v["event"] == "status" && v["id"] == "rc" && v["stored"].as_u64() >= Some(n))
    });
    assert!(stored, "C stored A's {n} observations by push");
    // C holds it (by push from A, passed on to its own route server).
    c.fake.costs_until(
        "C's server holds the slow cost",
        Duration::from_secs(30),
        |m| {
            m.get(&(SLOW_EDGE as u16))
                .is_some_and(|&x| x > 1.5 * c_nominal)
        },
    );
    // B's next full push: the fetch before it brings A's pass from C, and
    // its costs are computed after that fetch, so it carries the slow cost
    // (computed before the fetch, it carried the old one, and the fetched
    // pass waited a whole period for the push after).
    b.fake.drain();
    let full = depot_edge_ids().len() as u64;
    b.fake.wait(Duration::from_secs(30), |v| {
        v["event"] == "adjust_edges" && v["edges"] == full
    });
    let held = b.fake.costs()[&(SLOW_EDGE as u16)];
    let exit = b.agent.stop();
    assert_eq!(exit["received"], 0, "B got nothing by push: {exit}");
    let caught: Vec<String> = b.agent.log.lock().unwrap()[mark..]
        .iter()
        .filter(|l| l.contains("caught up with") && !l.contains("caught up with 0 "))
        .cloned()
        .collect();
    assert!(
        caught.is_empty(),
        "no catch-up brought B anything: {caught:?}"
    );
    assert!(
        exit["fetched"].as_u64() >= Some(route.len() as u64),
        "B fetched A's {} observations: {exit}",
        route.len()
    );
    assert!(
        held > 1.5 * nominal,
        "B's first full push after A's pass reached C carries it: {held} (nominal {nominal})"
    );
    for r in [&mut a, &mut c] {
        r.agent.stop();
    }
}

#[test]
fn a_restarted_route_server_gets_every_cost_again_and_the_status_says_so() {
    let Some(py) = python("a_restarted_route_server_gets_every_cost_again_and_the_status_says_so")
    else {
        return;
    };
    let fleet = Fleet::new("nav2-restart");
    let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &[], &[]);
    let mut m = monitor(&fleet);
    wait_full_push(&mut r);
    link_until(&mut m, "r1", Duration::from_secs(30), |l| {
        l["state"] == "connected" && l["pushes"].as_u64() >= Some(1)
    });
    // ROS tools see knowmesh as a node with two subscriptions and a client.
    let graph = r.fake.cmd(json!({"cmd": "graph"}));
    let tokens: Vec<&str> = graph["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let ours = |kind: &str, topic: &str| {
        tokens.iter().any(|t| {
            t.starts_with("@ros2_lv/0/")
                && t.contains(&format!("/{kind}/%/%r1/knowmesh_r1"))
                && t.contains(topic)
        })
    };
    assert!(ours("NN", ""), "node token: {tokens:?}");
    assert!(
        ours("MS", "%r1%compute_and_track_route%_action%feedback"),
        "{tokens:?}"
    );
    assert!(
        ours("MS", "%r1%compute_and_track_route%_action%status"),
        "{tokens:?}"
    );
    assert!(
        ours("SC", "%r1%route_server%KnowmeshTime%adjust_edges"),
        "{tokens:?}"
    );
    for mode in ["lifecycle", "process"] {
        let ok = r
            .fake
            .cmd(json!({"cmd": "restart", "down_s": 3.0, "mode": mode}));
        assert_eq!(ok["event"], "ok", "{ok}");
        assert!(
            r.fake.costs().is_empty(),
            "{mode}: the restarted server forgot every cost"
        );
        link_until(&mut m, "r1", Duration::from_secs(20), |l| {
            l["state"] == "waiting"
        });
        r.fake
            .wait(Duration::from_secs(30), |v| v["event"] == "ready");
        // Back: every cost again, without anyone asking.
        wait_full_push(&mut r);
        link_until(&mut m, "r1", Duration::from_secs(30), |l| {
            l["state"] == "connected"
        });
    }
    let exit = r.agent.stop();
    assert!(exit["link"]["pushes"].as_u64() >= Some(3), "{exit}");
}

#[test]
fn a_route_server_of_another_type_hash_gets_nothing_and_the_status_says_why() {
    let Some(py) =
        python("a_route_server_of_another_type_hash_gets_nothing_and_the_status_says_why")
    else {
        return;
    };
    let fleet = Fleet::new("nav2-hash");
    let other = "RIHS01_0000000000000000000000000000000000000000000000000000000000000001";
    let mut r = robot(
        &py,
        &fleet,
        "r1",
        fleet.seed_port,
        &["--type-hash-override", other],
        &[],
    );
    let mut m = monitor(&fleet);
    let link = link_until(&mut m, "r1", Duration::from_secs(30), |l| {
        l["state"] == "wrong_hash"
    });
    let why = link["detail"].as_str().unwrap();
    assert!(
        why.contains(other) && why.contains(knowmesh_nav2::types::DYNAMIC_EDGES.hash),
        "{why}"
    );
    // Several push rounds later, nothing reached the server.
    link_until(&mut m, "r1", Duration::from_secs(10), |l| {
        l["state"] == "wrong_hash" && l["pushes"] == 0
    });
    let reply = r.fake.cmd(json!({"cmd": "costs"}));
    assert_eq!(
        (reply["requests"].as_u64(), reply["rejected"].as_u64()),
        (Some(0), Some(0)),
        "{reply}"
    );
    assert!(r.fake.events("adjust_edges").is_empty());
    r.agent.stop();
}

#[test]
fn a_robot_on_another_graph_is_refused_with_a_clear_message() {
    let Some(py) = python("a_robot_on_another_graph_is_refused_with_a_clear_message") else {
        return;
    };
    let fleet = Fleet::new("nav2-graph");
    let aws = nav2_graph("aws_graph.geojson").display().to_string();
    let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &[], &["--graph", &aws]);
    let mut m = monitor(&fleet);
    link_until(&mut m, "r1", Duration::from_secs(30), |l| {
        l["state"] == "connected"
    });
    let (goal, _) = r.fake.navigate(None, GOAL);
    r.fake.wait_goal(&goal, Duration::from_secs(60));
    let link = link_until(&mut m, "r1", Duration::from_secs(20), |l| {
        l["state"] == "wrong_graph"
    });
    // Another graph: node ids the graph lacks, or nodes elsewhere.
    let detail = link["detail"].as_str().unwrap();
    assert!(
        detail.starts_with("the route ") && detail.contains("the graph"),
        "{link}"
    );
    assert!(
        r.agent.observations().is_empty(),
        "nothing learned from another graph"
    );
    let log = r.agent.log.lock().unwrap().join("\n");
    assert!(
        log.contains("not this agent's graph") && log.contains("graph_filepath"),
        "one clear message"
    );
    assert_eq!(
        log.matches("not this agent's graph").count(),
        1,
        "said once"
    );
    drop(log);
    r.agent.stop();
}

#[test]
fn the_bridge_wire_works_end_to_end() {
    let Some(py) = python("the_bridge_wire_works_end_to_end") else {
        return;
    };
    let fleet = Fleet::new("nav2-bridge");
    // The fake plays the bridge in front of a server that answers (as an
    // rmw_cyclonedds robot does).
    let wire = ["--wire", "ros2dds", "--bridge-namespace", "bot"];
    let agent_wire = [&wire[..], &["--dds-rmw", "cyclonedds"]].concat();
    let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &wire, &agent_wire);
    wait_full_push(&mut r);
    let (goal, edges) = r.fake.navigate(None, GOAL);
    r.fake.wait_goal(&goal, Duration::from_secs(60));
    let want = tracker_times(&r.fake, &goal);
    assert_eq!(want.len(), edges.len());
    let deadline = Instant::now() + Duration::from_secs(20);
    while r.agent.observations().len() < want.len() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let got = r.agent.observations();
    assert_eq!(got.len(), want.len(), "{got:?}");
    for (o, (edge, start, end, secs)) in got.iter().zip(&want) {
        assert_eq!(
            edge_of(o),
            (format!("n{start}"), format!("n{end}")),
            "edge {edge}"
        );
        // No attachment on this wire: arrival times, each end late by the
        // delivery's delay (in mission seconds: times the speedup).
        let tt = o["travel_time_s"].as_f64().unwrap();
        assert!(
            (tt - secs).abs() < ARRIVAL_DELAY_S * SPEEDUP,
            "edge {edge}: {tt} s against {secs} s"
        );
        // The robot never stopped on an edge.
        assert_eq!(o["held_s"], 0.0, "edge {edge}: {o}");
    }
    let exit = r.agent.stop();
    // Odometry came over the bridge's key too.
    assert!(exit["link"]["odometry"].as_u64() > Some(0), "{exit}");
    assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
}

#[test]
fn an_unanswered_push_is_retried_and_not_counted_as_delivered() {
    let Some(py) = python("an_unanswered_push_is_retried_and_not_counted_as_delivered") else {
        return;
    };
    let fleet = Fleet::new("nav2-retry");
    let ros_port = free_port();
    let mut f = fake(&py, "r1", ros_port, &[]);
    assert_eq!(
        f.cmd(json!({"cmd": "drop_requests", "count": 2}))["event"],
        "ok"
    );
    let mut agent = Nav2Agent::spawn(&fleet, "r1", ros_port, fleet.seed_port, SPEEDUP, &[]);
    let mut m = monitor(&fleet);
    f.wait(Duration::from_secs(30), |v| {
        v["event"] == "request_dropped" && v["left"] == 0
    });
    let link = link_until(&mut m, "r1", Duration::from_secs(30), |l| l["pushes"] == 1);
    assert_eq!(
        link["push_failures"], 2,
        "two unanswered, then delivered: {link}"
    );
    let mut r = Robot { fake: f, agent };
    wait_full_push(&mut r);
    agent = r.agent;
    agent.stop();
}

#[test]
fn bad_ros_payloads_are_counted_and_never_become_observations() {
    let Some(py) = python("bad_ros_payloads_are_counted_and_never_become_observations") else {
        return;
    };
    let fleet = Fleet::new("nav2-bad");
    let ros_port = free_port();
    let mut r = {
        let fake = fake(&py, "r1", ros_port, &[]);
        let agent = Nav2Agent::spawn(&fleet, "r1", ros_port, fleet.seed_port, SPEEDUP, &[]);
        Robot { fake, agent }
    };
    let mut m = monitor(&fleet);
    wait_full_push(&mut r);
    // A rogue ROS publisher on the feedback key: no attachment, an
    // undecodable payload, and a valid one naming an edge the graph lacks.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let key = format!(
        "0/r1/compute_and_track_route/_action/feedback/{}/{}",
        knowmesh_nav2::types::FEEDBACK_MESSAGE.dds,
        knowmesh_nav2::types::FEEDBACK_MESSAGE.hash
    );
    rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5(
            "connect/endpoints",
            &format!("[\"tcp/127.0.0.1:{ros_port}\"]"),
        )
        .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        let s = zenoh::open(c).await.unwrap();
        let att = |seq: i64| {
            knowmesh_nav2::wire::Attachment {
                sequence_number: seq,
                source_timestamp: unix_now_ns() as i64,
                gid: [9; 16],
            }
            .encode()
            .to_vec()
        };
        let mut fb = knowmesh_nav2::msgs::FeedbackMessage::default();
        fb.goal_id.uuid = [7; 16];
        fb.feedback.current_edge_id = 60_000;
        fb.feedback.last_node_id = 1;
        fb.feedback.next_node_id = 2;
        let valid = knowmesh_nav2::msgs::encode(&fb);
        // Let the publisher's route reach the agent's subscription first.
        let deadline = Instant::now() + Duration::from_secs(10);
        while s.info().peers_zid().await.count() < 2 && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        s.put(&key, valid.clone()).await.unwrap();
        s.put(&key, vec![0, 1, 0, 0, 0xff])
            .attachment(att(1))
            .await
            .unwrap();
        s.put(&key, valid).attachment(att(2)).await.unwrap();
        // And odometry that does not decode (a double short).
        let odom_key = format!(
            "0/r1/odom/{}/{}",
            knowmesh_nav2::types::ODOMETRY.dds,
            knowmesh_nav2::types::ODOMETRY.hash
        );
        let odo = knowmesh_nav2::msgs::encode(&knowmesh_nav2::msgs::Odometry::default());
        s.put(&odom_key, odo[..odo.len() - 8].to_vec())
            .attachment(att(3))
            .await
            .unwrap();
        s.close().await.unwrap();
    });
    let link = link_until(&mut m, "r1", Duration::from_secs(30), |l| {
        l["bad_input"] == 4
    });
    assert_eq!(link["state"], "connected", "still running: {link}");
    // And it goes on learning.
    let (goal, edges) = r.fake.navigate(None, GOAL);
    r.fake.wait_goal(&goal, Duration::from_secs(60));
    let deadline = Instant::now() + Duration::from_secs(20);
    while r.agent.observations().len() < edges.len() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(r.agent.observations().len(), edges.len());
    let exit = r.agent.stop();
    assert_eq!(exit["link"]["bad_input"], 4, "{exit}");
    // The stand-in's own odometry was taken all along.
    assert!(exit["link"]["odometry"].as_u64() > Some(0), "{exit}");
}

/// A Nav2 graph text: nodes `(id, x, y)`, edges `(id, startid, endid)`.
fn graph_text(nodes: &[(u64, f64, f64)], edges: &[(u64, u64, u64)]) -> String {
    let mut f: Vec<Value> = nodes
        .iter()
        .map(|&(id, x, y)| json!({"type": "Feature", "properties": {"id": id}, "geometry": {"type": "Point", "coordinates": [x, y]}}))
        .collect();
    f.extend(edges.iter().map(|&(id, a, b)| {
        json!({"type": "Feature", "properties": {"id": id, "startid": a, "endid": b}, "geometry": null})
    }));
    json!({"type": "FeatureCollection", "features": f}).to_string()
}

#[test]
fn a_graph_with_parallel_edges_is_accepted_and_explained() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lanes.geojson");
    // Two lanes from node 1 to node 2 (ids 11 and 12), one way back.
    let nodes = [(1, 0.0, 0.0), (2, 4.0, 0.0)];
    std::fs::write(
        &path,
        graph_text(&nodes, &[(11, 1, 2), (12, 1, 2), (13, 2, 1)]),
    )
    .unwrap();
    let out = std::process::Command::new(BIN)
        .args(["map", "check"])
        .arg(&path)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("2 directed edges"),
        "one knowmesh edge for the two lanes: {stdout}"
    );
    assert!(
        stdout.contains("edges [11, 12] join the same two nodes"),
        "{stdout}"
    );
}

#[test]
fn bad_nav2_flags_are_refused_in_one_line_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.geojson");
    std::fs::write(
        &big,
        graph_text(
            &[(1, 0.0, 0.0), (70000, 4.0, 0.0)],
            &[(5, 1, 70000), (6, 70000, 1)],
        ),
    )
    .unwrap();
    let depot = nav2_graph("depot_graph.geojson").display().to_string();
    let big = big.display().to_string();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--graph", "/nonexistent/g.geojson"],
            "/nonexistent/g.geojson",
        ),
        (vec!["--graph", &big], "70000 does not fit Nav2's uint16"),
        (
            vec!["--graph", &depot, "--ros-namespace", "/r-1"],
            "ROS namespace \"/r-1\"",
        ),
        (
            vec!["--graph", &depot, "--scorer", "Knowmesh Time"],
            "scorer name",
        ),
        (
            vec!["--graph", &depot, "--push-every", "0"],
            "--push-every 0",
        ),
        (
            vec!["--graph", &depot, "--push-threshold", "NaN"],
            "--push-threshold NaN",
        ),
        (
            vec!["--graph", &depot, "--ros-domain", "500"],
            "--ros-domain 500",
        ),
        (
            vec!["--graph", &depot, "--speedup", "1000"],
            "--speedup 1000",
        ),
        (
            vec!["--graph", &depot, "--epoch", "1797000000000"],
            "--epoch 1797000000000",
        ),
        (
            vec!["--graph", &depot, "--epoch", "1797000000000000000"],
            "times a real robot in UNIX time",
        ),
        (
            vec!["--graph", &depot, "--speedup", "20"],
            "needs the fleet's --epoch",
        ),
        (
            vec!["--graph", &depot, "--max-stamp-skew", "0"],
            "--max-stamp-skew 0",
        ),
        (
            vec!["--graph", &depot, "--odom-topic", "odom/"],
            "--odom-topic: odometry topic \"odom/\"",
        ),
        (
            vec!["--graph", &depot, "--odom-topic", "wheel odom"],
            "odometry topic \"wheel odom\"",
        ),
    ];
    for (args, says) in cases {
        let out = std::process::Command::new(BIN)
            .args(["nav2", "--id", "r1", "--in-memory"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        let line = err
            .lines()
            .find(|l| l.starts_with("knowmesh: error:"))
            .unwrap_or("");
        assert!(line.contains(says), "{args:?}: want {says:?} in {err}");
        assert_eq!(
            err.lines()
                .filter(|l| l.starts_with("knowmesh: error:"))
                .count(),
            1,
            "{err}"
        );
    }
    // And clap's own refusals (exit 2).
    let out = std::process::Command::new(BIN)
        .args(["nav2", "--id", "r1", "--graph", &depot, "--wire", "dds"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// The stand-in's odometry rate in these tests, scripted Hz: at SPEEDUP
/// 50, 250 samples a wall second, what a fast robot base publishes (the
/// stand-in's default 20 would be 1000, a flood no robot sends: one run
/// under it missed two completed edges on a loaded host). The link's stop
/// accounting undercounts a stop by at most two sample intervals
/// ([`held_tolerance_s`]), and 0.2 s intervals are well inside its 1 s
/// gap bound.
const ODOM_RATE: f64 = 5.0;

/// How far below a true hold the measured held time may lie: a stop is
/// counted between its first and its last still sample (each end at most
/// one interval inside the hold), plus rounding of the stamps.
fn held_tolerance_s() -> f64 {
    2.0 / ODOM_RATE + 1e-3
}

/// Each end of a pass is stamped when the stand-in publishes its feedback,
/// which on a loaded 2-core host may lag the scripted instant by up to
/// this many wall seconds: two passes of one edge differ by up to twice
/// that, in mission seconds times the speedup.
const FEEDBACK_LAG_S: f64 = 0.02;

/// An observation's `(travel_time_s, held_s)`.
fn times(o: &Value) -> (f64, f64) {
    (
        o["travel_time_s"].as_f64().unwrap(),
        o["held_s"].as_f64().unwrap(),
    )
}

/// Drives `r` along edge SLOW_EDGE alone (3 -> 5), held `hold_s` scripted
/// seconds once it is a metre into it (seconds after the feedback that
/// enters it); returns the stand-in's `edge_done` of it (its truth:
/// `true_s`, `held_s`).
fn held_pass(r: &mut Robot, hold_s: f64) -> Value {
    let (goal, route) = r.fake.navigate(Some(3), 5);
    assert_eq!(route, [SLOW_EDGE], "the goal is edge {SLOW_EDGE} alone");
    let g = goal.clone();
    let ok = r
        .fake
        .cmd(json!({"cmd": "hold", "s": hold_s, "edge": SLOW_EDGE, "after_m": 1.0}));
    assert_eq!(ok["event"], "ok", "{ok}");
    let done = r.fake.wait_goal(&goal, Duration::from_secs(60));
    assert_eq!(done["status"], "succeeded", "{done}");
    // The robot reaches the node after the goal completes (boundary radius).
    let edge_done = r.fake.wait(Duration::from_secs(30), |v| {
        v["event"] == "edge_done" && v["goal_id"] == g.as_str() && v["edge"] == SLOW_EDGE
    });
    let truth = edge_done["held_s"].as_f64().unwrap();
    assert!(
        (truth - hold_s).abs() < 1e-6,
        "the stand-in held it {truth} s: {edge_done}"
    );
    edge_done
}

/// A robot held mid-edge (a person in the aisle) for HOLD scripted
/// seconds: its observation carries the hold as held_s, short of it by at
/// most two odometry intervals, and its driving time is the unheld pass's.
#[test]
fn a_robot_held_mid_edge_learns_the_hold_as_held_time() {
    let Some(py) = python("a_robot_held_mid_edge_learns_the_hold_as_held_time") else {
        return;
    };
    const HOLD: f64 = 10.0;
    let fleet = Fleet::new("nav2-held");
    let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &[], &[]);
    wait_full_push(&mut r);
    assert_eq!(drive(&mut r, 3, 5), [SLOW_EDGE]);
    let free = r
        .agent
        .observations_until("the unheld pass", Duration::from_secs(30), |o| o.len() == 1)[0]
        .clone();
    let (unheld, free_held) = times(&free);
    assert_eq!(free_held, 0.0, "the robot never stopped: {free}");
    let truth = held_pass(&mut r, HOLD);
    let obs = r
        .agent
        .observations_until("the held pass", Duration::from_secs(30), |o| o.len() == 2)[1]
        .clone();
    assert_eq!(edge_of(&obs), ("n3".into(), "n5".into()), "{obs}");
    let (travel, held) = times(&obs);
    let driving = travel - held;
    let lag = 2.0 * FEEDBACK_LAG_S * SPEEDUP;
    eprintln!(
        "held: the robot stood {HOLD} s on edge {SLOW_EDGE}; learned held {held:.3} s of \
         {travel:.3} s, driving {driving:.3} s; the unheld pass took {unheld:.3} s; the \
         stand-in's truth {truth}"
    );
    assert!(
        held <= HOLD + 1e-3 && held >= HOLD - held_tolerance_s(),
        "held {held} s of a {HOLD} s hold (odometry at {ODOM_RATE} Hz: at most {} s short)",
        held_tolerance_s()
    );
    assert!(
        (driving - unheld).abs() <= lag + held_tolerance_s(),
        "driving {driving} s (travel {travel} s - held {held} s) against the unheld pass's \
         {unheld} s: within {} s",
        lag + held_tolerance_s()
    );
    // The agent's live status says so too (what the monitor shows).
    StatusWatch::new(&fleet).wait(
        "r1's status counts its odometry and the one held pass",
        Duration::from_secs(20),
        |l| {
            l.get("r1").is_some_and(|s| {
                s["robot_link"]["odometry"].as_u64() > Some(0)
                    && s["robot_link"]["held_passes"] == 1
            })
        },
    );
    let exit = r.agent.stop();
    let link = &exit["link"];
    assert!(link["odometry"].as_u64() > Some(0), "{exit}");
    assert_eq!(link["held_passes"], 1, "{exit}");
    assert_eq!(link["held_refused"], 0, "{exit}");
    assert_eq!(link["bad_input"], 0, "{exit}");
}

/// Robot A's route server's cost of SLOW_EDGE before and after one pass of
/// it held 7 times its nominal time (so 8 times nominal in all), with the
/// agent's odometry on or off: `(before, after)`, wall seconds.
fn held_pass_cost(py: &Path, odometry: bool) -> (f64, f64, Value) {
    let fleet = Fleet::new(&format!("nav2-held-cost-{odometry}"));
    let mut args = vec!["--push-every", "1"];
    if !odometry {
        args.extend(["--odom-topic", ""]);
    }
    let mut a = robot(py, &fleet, "ra", fleet.seed_port, &[], &args);
    let before = wait_full_push(&mut a)[&(SLOW_EDGE as u16)];
    let mut watch = StatusWatch::new(&fleet);
    // The cost is the robot's seconds (wall here); the script's are SPEEDUP times more.
    held_pass(&mut a, 7.0 * before * SPEEDUP);
    let after = held_once_stored(&mut a, &mut watch, 1)[&(SLOW_EDGE as u16)];
    let obs = a.agent.observations()[0].clone();
    a.agent.stop();
    (before, after, obs)
}

/// A pass held long enough to take 8 times the edge's nominal time (one
/// pass, on a fresh fleet, default estimator): with odometry, the edge's
/// cost pushed to the route server stays within 10 % of its nominal cost
/// (the pass's driving time was nominal); without, where the whole pass
/// speaks for the floor, the same pass more than doubles it; and the rise
/// with odometry is under a quarter of the rise without.
#[test]
fn a_held_pass_barely_moves_the_edges_pushed_cost_where_without_odometry_it_rises() {
    let Some(py) =
        python("a_held_pass_barely_moves_the_edges_pushed_cost_where_without_odometry_it_rises")
    else {
        return;
    };
    let (b_on, a_on, obs_on) = held_pass_cost(&py, true);
    let (b_off, a_off, obs_off) = held_pass_cost(&py, false);
    let (rise_on, rise_off) = (a_on / b_on - 1.0, a_off / b_off - 1.0);
    eprintln!(
        "held pass, 8 x nominal: with odometry the cost went {b_on:.3} -> {a_on:.3} s \
         ({:+.1} %; learned {obs_on}); without, {b_off:.3} -> {a_off:.3} s ({:+.1} %; learned \
         {obs_off})",
        100.0 * rise_on,
        100.0 * rise_off
    );
    assert!(times(&obs_on).1 > 0.0 && times(&obs_off).1 == 0.0);
    assert!(
        rise_off > 1.0,
        "without odometry the held pass more than doubles the cost: it rose {:+.1} %",
        100.0 * rise_off
    );
    assert!(
        rise_on.abs() <= 0.10,
        "with odometry the cost moved {:+.1} % (at most 10 %)",
        100.0 * rise_on
    );
    assert!(
        rise_on < 0.25 * rise_off,
        "with odometry the cost rose {:+.1} %, without {:+.1} %: under a quarter of it",
        100.0 * rise_on,
        100.0 * rise_off
    );
}

/// With odometry off (`--odom-topic ''`), or on while the robot publishes
/// none, the link learns as before: a held pass is learned whole, held 0.
#[test]
fn without_odometry_the_link_learns_whole_passes_with_held_zero() {
    let Some(py) = python("without_odometry_the_link_learns_whole_passes_with_held_zero") else {
        return;
    };
    const HOLD: f64 = 10.0;
    for (name, fake_args, agent_args) in [
        ("off", vec![], vec!["--odom-topic", ""]),
        ("none published", vec!["--odom-rate", "0"], vec![]),
    ] {
        let fleet = Fleet::new(&format!("nav2-no-odom-{}", name.len()));
        let mut r = robot(&py, &fleet, "r1", fleet.seed_port, &fake_args, &agent_args);
        wait_full_push(&mut r);
        let truth = held_pass(&mut r, HOLD);
        let obs = r
            .agent
            .observations_until(name, Duration::from_secs(30), |o| o.len() == 1)[0]
            .clone();
        let (travel, held) = times(&obs);
        assert_eq!(held, 0.0, "{name}: {obs}");
        let driven = truth["true_s"].as_f64().unwrap() - HOLD;
        assert!(
            travel > HOLD + 0.5 * driven,
            "{name}: the whole pass, hold included, is learned: {obs} ({truth})"
        );
        let exit = r.agent.stop();
        // Reading odometry that never came, it says so once an edge
        // completes, naming the topic and the flag; turned off, nothing.
        let warned = || {
            r.agent
                .log
                .lock()
                .unwrap()
                .iter()
                .filter(|l| l.contains("no odometry has arrived on /r1/odom"))
                .filter(|l| l.contains("--odom-topic"))
                .count()
        };
        let want = usize::from(name != "off");
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while warned() < want && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(
            warned(),
            want,
            "{name}: warned of no odometry {want} time(s)"
        );
        assert_eq!(exit["link"]["odometry"], 0, "{name}: {exit}");
        assert_eq!(exit["link"]["learned"], 1, "{name}: {exit}");
        assert_eq!(exit["link"]["held_passes"], 0, "{name}: {exit}");
        assert_eq!(exit["link"]["bad_input"], 0, "{name}: {exit}");
    }
}
