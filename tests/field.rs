//! A field trial on the real wall clock, as a warehouse meets it: robots
//! switched on at different times, one restarted with its data dir, hosts
//! whose clocks disagree. Four agents on the depot route graph: two
//! `knowmesh nav2` beside route-server stand-ins (tests/nav2/) that drive
//! in real time, two simulated robots at `--speedup 1`; switched on 0, 20,
//! 75 and 140 s apart; the first simulated one restarted mid-run; the first
//! Nav2 agent's host 1.5 s ahead and the first simulated one's 1.5 s behind
//! (libfaketime). Nobody is given an epoch: real time is UNIX time.
//! At 50 s an operator whose laptop is 1.5 s behind closes an aisle on the
//! robots' usual way (`knowmesh close`, both ways): the agents switched on
//! later and the restarted one hold it too, both Nav2 route servers are
//! pushed it, and no robot drives it once it reached them. From 60 s a
//! person stands 8 s in front of the first Nav2 robot, 1 m into the first
//! edge of its next goal from node 0: its odometry shows the stop, and the
//! fleet gets that pass with 8 s held, its driving time the unheld passes'.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::standin::{edge_of, nav2_graph, python, Driven, Nav2Agent, StandIn};
use common::*;
use serde_json::{json, Value};

/// When each agent is switched on, after the first.
const R2_AT: Duration = Duration::from_secs(20);
const R3_AT: Duration = Duration::from_secs(75);
const R4_AT: Duration = Duration::from_secs(140);
/// When r2 is restarted (stopped mid-edge, started again on its data dir).
const R2_RESTART_AT: Duration = Duration::from_secs(100);
/// The Nav2 robots take no new goal after this.
const DRIVE_UNTIL: Duration = Duration::from_secs(190);
/// The stand-ins' robots' speed (m/s), and the simulated ones'.
const SPEED: &str = "1.5";
/// When the operator closes the aisle (after r2 is on, before r3 and r4).
const CLOSE_AT: Duration = Duration::from_secs(50);
/// The aisle closed: nodes 10 and 15 of the depot graph, both ways, on the
/// shortest way between the Nav2 robots' targets (0 and 27: 33.4 m through
/// it, 36.9 m around it), and its two edges' Nav2 ids.
const AISLE: [(&str, &str); 2] = [("n10", "n15"), ("n15", "n10")];
const AISLE_IDS: [u64; 2] = [10035, 10034];
/// From when r1 is held, on which edge (0 -> 3, the first of every goal
/// from node 0, whichever way it goes round), and for how long (s).
const HOLD_AT: Duration = Duration::from_secs(60);
const HELD_EDGE: u64 = 10002;
const HOLD_S: f64 = 8.0;

/// A Nav2 robot: its stand-in and its agent, and the goals it was sent.
struct NavRobot {
    fake: StandIn,
    agent: Nav2Agent,
    goals: Vec<String>,
    /// Nodes it drives to in turn.
    targets: [u16; 2],
    /// A hold to arm on the next goal through its edge: `(edge, seconds)`.
    arm: Option<(u64, f64)>,
    /// The goal it was armed on.
    held_goal: Option<String>,
}

impl NavRobot {
    fn start(py: &Path, fleet: &Fleet, id: &str, mesh_port: u16, env: &[(String, String)]) -> Self {
        let ros_port = free_port();
        let depot = nav2_graph("depot_graph.geojson").display().to_string();
        let args: Vec<String> = [
            "--listen",
            &format!("tcp/127.0.0.1:{ros_port}"),
            "--namespace",
            &format!("/{id}"),
            "--time-scale",
            "1",
            "--speed",
            SPEED,
            "--start-node",
            "0",
            "--graph",
            &depot,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let mut fake = StandIn::fake(py, &format!("fake-{id}"), &args);
        let agent = Nav2Agent::spawn_with(fleet, id, ros_port, mesh_port, 1.0, &[], env);
        // Driving starts once the agent's costs reached the route server.
        fake.costs_until(
            &format!("{id}: a first push"),
            Duration::from_secs(60),
            |c| !c.is_empty(),
        );
        NavRobot {
            fake,
            agent,
            goals: Vec::new(),
            targets: [27, 0],
            arm: None,
            held_goal: None,
        }
    }

    /// Sends the next goal once the last one ended, until `drive`; returns
    /// whether the robot is still driving.
    fn drive(&mut self, drive: bool) -> bool {
        self.fake.drain();
        let busy = self.goals.last().is_some_and(|g| !self.fake.goal_ended(g));
        if busy {
            return true;
        }
        if !drive {
            return false;
        }
        let target = self.targets[self.goals.len() % 2];
        let (goal, route) = self.fake.navigate(None, target);
        if let Some((edge, secs)) = self.arm.filter(|(e, _)| route.contains(e)) {
            let ok = self
                .fake
                .cmd(json!({"cmd": "hold", "s": secs, "edge": edge, "after_m": 1.0}));
            assert_eq!(ok["event"], "ok", "{ok}");
            self.arm = None;
            self.held_goal = Some(goal.clone());
        }
        self.goals.push(goal);
        true
    }

    /// Every edge its goals completed, by the stand-in's stamps (wall s).
    fn driven(&self) -> Vec<Driven> {
        self.driven_by(0..self.goals.len())
    }

    /// The edges completed by its goals `goals` (indices, in the order sent).
    fn driven_by(&self, goals: std::ops::Range<usize>) -> Vec<Driven> {
        self.goals[goals]
            .iter()
            .flat_map(|g| self.fake.tracker_times(g, 1.0))
            .collect()
    }

    /// Waits until its route server holds the aisle closed.
    fn wait_aisle_closed(&mut self, id: &str) {
        self.fake.closed_until(
            &format!("{id}'s route server holds the aisle closed"),
            Duration::from_secs(30),
            |c| AISLE_IDS.iter().all(|e| c.contains(&(*e as u16))),
        );
    }
}

/// `knowmesh agent` of a simulated robot in real time, no epoch.
fn sim_agent(
    fleet: &mut Fleet,
    id: &str,
    port: u16,
    scenario: &Path,
    tasks: usize,
    env: &[(String, String)],
) -> usize {
    let depot = nav2_graph("depot_graph.geojson");
    let mut cmd = Command::new(BIN);
    cmd.args(["agent", "--id", id, "--speedup", "1", "--map"])
        .arg(&depot)
        .arg("--scenario")
        .arg(scenario)
        .args([
            "--tasks",
            &tasks.to_string(),
            "--namespace",
            &fleet.namespace,
        ])
        .arg("--data-dir")
        .arg(fleet.data_dir(id))
        .args([
            "-l",
            &format!("tcp/127.0.0.1:{port}"),
            "-e",
            &format!("tcp/127.0.0.1:{}", fleet.seed_port),
            "--no-multicast-scouting",
            "--log-observations",
        ])
        .envs(env.iter().map(|(k, v)| (k, v)));
    fleet.attach(id, port, cmd)
}

/// Reads what agent `i` printed so far, without waiting.
fn drain(fleet: &mut Fleet, i: usize) {
    let a = &mut fleet.agents[i];
    while let Ok(v) = a.events.try_recv() {
        a.seen.push(v);
    }
}

fn own_observations(lines: &[Value]) -> Vec<Value> {
    lines
        .iter()
        .filter(|v| v["event"] == "observation")
        .cloned()
        .collect()
}

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("{k} in {v}"))
}

/// The operator closes the aisle, both ways, from a host whose clock is
/// set by `env`; returns when the closure began, on that clock (UNIX ns).
fn close_aisle(fleet: &Fleet, env: &[(String, String)]) -> u64 {
    let mut since = 0;
    for (o, d) in AISLE {
        let out = Command::new(BIN)
            .args(["close", &format!("{o}/{d}"), "--for", "1h"])
            .args(["--why", "pallet", "--as", "ops"])
            .args(fleet.client_flags())
            .envs(env.iter().map(|(k, v)| (k, v)))
            .output()
            .expect("run knowmesh close");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "knowmesh close {o}/{d}: {stderr}");
        let line: Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim())
            .unwrap_or_else(|e| panic!("knowmesh close {o}/{d}: {e}: {stderr}"));
        assert_eq!(line["event"], "closed", "{line}");
        since = since.max(u(&line, "since"));
    }
    since
}

/// Whether status `s` lists every edge of the aisle closed by the operator.
fn lists_aisle(s: &Value) -> bool {
    AISLE.iter().all(|(o, d)| {
        s["closed"].as_array().is_some_and(|c| {
            c.iter()
                .any(|e| e["origin"] == *o && e["dest"] == *d && e["by"] == "ops")
        })
    })
}

fn on_aisle(o: &Value) -> bool {
    AISLE
        .iter()
        .any(|(a, b)| o["origin"] == *a && o["dest"] == *b)
}

#[test]
fn robots_switched_on_apart_restarted_and_on_skewed_clocks_share_every_observation() {
    let test = "robots_switched_on_apart_restarted_and_on_skewed_clocks_share_every_observation";
    let Some(py) = python(test) else {
        return;
    };
    let (Some(ahead), Some(behind)) = (faketime_env(test, "+1.5s"), faketime_env(test, "-1.5s"))
    else {
        return;
    };
    let mut fleet = Fleet::new("field");
    let scenario = fleet.root.path().join("scenario.toml");
    std::fs::write(&scenario, format!("[scenario]\nv0 = {SPEED}\n")).unwrap();
    let t0 = Instant::now();

    // r1 at 0 s: Nav2, its host 1.5 s ahead; the fleet's seed.
    let mut r1 = NavRobot::start(&py, &fleet, "r1", fleet.seed_port, &ahead);
    let mut watch = StatusWatch::new(&fleet);
    let (mut r2, mut r3, mut r4): (Option<usize>, Option<NavRobot>, Option<usize>) =
        (None, None, None);
    let r2_port = free_port();
    // r2's observations of its first run, kept when it restarts.
    let mut r2_first: Vec<Value> = Vec::new();
    // When the aisle was closed (the operator's clock), and how many goals
    // r1 was sent before its route server held it closed.
    let (mut closed_since, mut r1_open_goals): (Option<u64>, usize) = (None, 0);
    loop {
        let now = t0.elapsed();
        assert!(
            now < Duration::from_secs(420),
            "the trial did not end within 420 s"
        );
        if r2.is_none() && now >= R2_AT {
            r2 = Some(sim_agent(&mut fleet, "r2", r2_port, &scenario, 40, &behind));
        }
        if closed_since.is_none() && now >= CLOSE_AT {
            closed_since = Some(close_aisle(&fleet, &behind));
            r1.wait_aisle_closed("r1");
            r1_open_goals = r1.goals.len();
        }
        if r1.arm.is_none() && r1.held_goal.is_none() && now >= HOLD_AT {
            r1.arm = Some((HELD_EDGE, HOLD_S));
        }
        if r3.is_none() && now >= R3_AT {
            // Switched on after the closure: it learns it on joining, and
            // its route server holds it before its first goal.
            let mut r = NavRobot::start(&py, &fleet, "r3", free_port(), &[]);
            r.wait_aisle_closed("r3");
            r3 = Some(r);
        }
        if r4.is_none() && now >= R4_AT {
            let port = free_port();
            r4 = Some(sim_agent(&mut fleet, "r4", port, &scenario, 2, &[]));
        }
        if r2_first.is_empty() && now >= R2_RESTART_AT {
            let i = r2.expect("r2 runs");
            let exit = fleet.stop(i);
            drain(&mut fleet, i);
            r2_first = own_observations(&fleet.agents[i].seen);
            assert!(!r2_first.is_empty(), "r2 drove before its restart: {exit}");
            r2 = Some(sim_agent(&mut fleet, "r2", r2_port, &scenario, 3, &behind));
        }
        let driving = now < DRIVE_UNTIL;
        let mut busy = r1.drive(driving);
        if let Some(r3) = r3.as_mut() {
            busy |= r3.drive(driving);
        }
        let mut sims_done = true;
        for i in [r2, r4].into_iter().flatten() {
            drain(&mut fleet, i);
            sims_done &= fleet.agents[i].seen.iter().any(|v| v["event"] == "done");
        }
        if !driving && !busy && sims_done && r4.is_some() && !r2_first.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let (r2, mut r3, r4) = (r2.unwrap(), r3.unwrap(), r4.unwrap());
    eprintln!("field: driving ended {:?} after the start", t0.elapsed());

    // A Nav2 agent records a goal's last edge from the goal's end, which may
    // reach it after the stand-in said the goal ended: wait for one
    // observation per completed edge (the claim checked edge by edge below).
    for (id, robot) in [("r1", &mut r1), ("r3", &mut r3)] {
        let want = robot.driven().len();
        robot.agent.observations_until(
            &format!("{id}: one observation per edge its robot completed ({want})"),
            Duration::from_secs(30),
            |o| o.len() >= want,
        );
    }

    // Every observation any robot made, by (robot, seq).
    let r2_second = own_observations(&fleet.agents[r2].seen);
    let mut made: BTreeMap<&str, Vec<Value>> = BTreeMap::new();
    made.insert("r1", r1.agent.observations());
    made.insert("r2", [r2_first.clone(), r2_second.clone()].concat());
    made.insert("r3", r3.agent.observations());
    made.insert("r4", own_observations(&fleet.agents[r4].seen));
    for (id, obs) in &made {
        assert!(!obs.is_empty(), "{id} made no observation");
        let seqs: Vec<u64> = obs.iter().map(|o| u(o, "seq")).collect();
        assert_eq!(
            seqs,
            (1..=obs.len() as u64).collect::<Vec<_>>(),
            "{id}'s seqs run on from 1, across a restart"
        );
    }
    // The restart went on counting time where the first run left off.
    let last = r2_first.last().unwrap();
    let next = r2_second.first().expect("r2 drove after its restart");
    assert!(
        u(next, "started_at") > u(last, "finished_at"),
        "r2's times continue after its restart: {last} then {next}"
    );
    let total: usize = made.values().map(Vec::len).sum();
    let ids = ["r1", "r2", "r3", "r4"];
    watch.wait(
        &format!("every agent holds all {total} observations, none rejected"),
        Duration::from_secs(90),
        |latest| {
            ids.iter().all(|id| {
                latest.get(*id).is_some_and(|s| {
                    s["stored"].as_u64() == Some(total as u64)
                        && s["counters"]["rejected"] == 0
                        && s["rejects"].as_object().is_none_or(|m| m.is_empty())
                })
            })
        },
    );

    // The closure reached every agent, those switched on after it and the
    // restarted one too, and no robot drove the aisle once it reached it
    // (a route computed before may still go through).
    let since = closed_since.expect("the aisle was closed");
    watch.wait(
        "every agent lists the aisle closed by the operator",
        Duration::from_secs(30),
        |latest| {
            ids.iter()
                .all(|id| latest.get(*id).is_some_and(lists_aisle))
        },
    );
    let through = |d: &[Driven]| d.iter().filter(|d| AISLE_IDS.contains(&d.edge)).count();
    let (r1_before, r1_after) = (
        r1.driven_by(0..r1_open_goals),
        r1.driven_by(r1_open_goals..r1.goals.len()),
    );
    let sims_before = made["r2"]
        .iter()
        .filter(|o| on_aisle(o) && u(o, "started_at") <= since)
        .count();
    assert!(
        through(&r1_before) + sims_before > 0,
        "the robots drove the aisle before it was closed: the test would prove nothing"
    );
    assert!(
        !r1_after.is_empty() && !r3.driven().is_empty(),
        "r1 and r3 drove goals sent after the closure"
    );
    assert_eq!(
        (through(&r1_after), through(&r3.driven())),
        (0, 0),
        "no Nav2 robot drove the closed aisle in a goal sent after its route server held it"
    );
    eprintln!(
        "field: the aisle closed at {CLOSE_AT:?}: driven {} times before it (r1 {} of {} goals, r2 {}); \
         after it r1 drove {} goals, r3 {}, none through it",
        through(&r1_before) + sims_before,
        through(&r1_before),
        r1_open_goals,
        sims_before,
        r1.goals.len() - r1_open_goals,
        r3.goals.len()
    );
    for id in ["r2", "r4"] {
        let after: Vec<&Value> = made[id]
            .iter()
            .filter(|o| on_aisle(o) && u(o, "started_at") > since)
            .collect();
        assert!(after.is_empty(), "{id} entered the closed aisle: {after:?}");
    }

    // The person in front of r1: its odometry (stamped on the robot's
    // clock, 1.5 s off its agent's) shows the stop, and the pass carries it
    // as held time, short by at most two odometry intervals (20 Hz), its
    // driving time that of the edge's unheld passes; the fleet serves it so.
    let held_goal = r1.held_goal.clone().expect("r1 was held once");
    let held_edge = r1
        .fake
        .tracker_times(&held_goal, 1.0)
        .into_iter()
        .position(|d| d.edge == HELD_EDGE)
        .expect("r1 drove the held edge in the goal it was held in");
    let before_held: usize = r1
        .goals
        .iter()
        .take_while(|g| **g != held_goal)
        .map(|g| r1.fake.tracker_times(g, 1.0).len())
        .sum();
    let r1_obs = &made["r1"];
    let pass = &r1_obs[before_held + held_edge];
    let held_s = pass["held_s"].as_f64().unwrap();
    let driving = pass["travel_time_s"].as_f64().unwrap() - held_s;
    assert_eq!(edge_of(pass), ("n0".into(), "n3".into()), "{pass}");
    assert!(
        (HOLD_S - 0.1..=HOLD_S + 1e-3).contains(&held_s),
        "r1 stood {HOLD_S} s on n0 -> n3; its pass says {held_s} s held: {pass}"
    );
    let mut unheld: Vec<f64> = r1_obs
        .iter()
        .filter(|o| edge_of(o) == ("n0".into(), "n3".into()) && o["held_s"] == 0.0)
        .map(|o| o["travel_time_s"].as_f64().unwrap())
        .collect();
    unheld.sort_by(f64::total_cmp);
    assert!(!unheld.is_empty(), "r1 drove n0 -> n3 unheld too");
    // A goal from node 0 starts where the last one ended, anywhere within
    // the stand-in's 1 m boundary radius of the node: passes of the edge
    // differ by up to 1 m / 1.5 m/s; the held time adds two odometry
    // intervals.
    let median = unheld[unheld.len() / 2];
    let spread = 1.0 / SPEED.parse::<f64>().unwrap() + 0.1;
    assert!(
        (driving - median).abs() <= spread,
        "the held pass drove {driving:.3} s, the unheld ones {unheld:?} (within {spread:.2} s)"
    );
    assert_eq!(
        r1_obs
            .iter()
            .filter(|o| o["held_s"].as_f64() > Some(0.0))
            .count(),
        1,
        "r1 was held on one pass only"
    );
    let served: Vec<Value> = fleet
        .query("edge/n0/n3?robot=r1&since=0")
        .into_iter()
        .filter(|o| o["seq"] == pass["seq"])
        .collect();
    assert!(
        served.len() == 1 && served[0]["held_s"] == pass["held_s"],
        "the fleet serves r1's held pass with its held time: {served:?}"
    );
    eprintln!(
        "field: r1 held {HOLD_S} s on n0 -> n3: learned {held_s:.3} s held, driving \
         {driving:.3} s (unheld passes {unheld:?})"
    );

    // Pushes cross every pair of clocks: each agent took some by push (the
    // rest came by its catch-up), none refused as from the future.
    for id in ids {
        let got = watch.latest[id]["counters"]["received"].as_u64().unwrap();
        assert!(got > 0, "{id} received no push: {}", watch.latest[id]);
    }

    // The Nav2 agents' travel times are the stand-ins' own stamps.
    for (id, robot) in [("r1", &mut r1), ("r3", &mut r3)] {
        let want = robot.driven();
        let got = robot.agent.observations();
        assert_eq!(
            got.len(),
            want.len(),
            "{id}: one observation per edge its robot completed"
        );
        for (o, d) in got.iter().zip(&want) {
            assert_eq!(
                edge_of(o),
                (format!("n{}", d.start), format!("n{}", d.end)),
                "{id}: edge {}",
                d.edge
            );
            let tt = o["travel_time_s"].as_f64().unwrap();
            assert!(
                (tt - d.secs).abs() < 1e-3,
                "{id}: edge {} recorded {tt} s, its stand-in stamped {} s",
                d.edge,
                d.secs
            );
        }
    }

    // Each host sees how far its clock is from its peers'.
    watch.wait_reports(&ids, 2, Duration::from_secs(20));
    let offset = |id: &str| watch.latest[id]["clock_offset_s"].as_f64();
    let offsets: BTreeMap<&str, Option<f64>> = ids.iter().map(|id| (*id, offset(id))).collect();
    for (id, want) in [("r1", 1.5), ("r2", -1.5), ("r3", 0.0), ("r4", 0.0)] {
        let got = offsets[id].unwrap_or_else(|| panic!("{id} estimated no offset: {offsets:?}"));
        assert!(
            (got - want).abs() < 0.3,
            "{id}'s clock is {want:+} s off its peers', it says {got:+.3} s: {offsets:?}"
        );
    }
    eprintln!(
        "field: {total} observations ({}), clock offsets {offsets:?}",
        made.iter()
            .map(|(id, o)| format!("{id} {}", o.len()))
            .collect::<Vec<_>>()
            .join(", ")
    );

    for robot in [&mut r1, &mut r3] {
        let exit = robot.agent.stop();
        assert_eq!(exit["link"]["bad_input"], 0, "{exit}");
        assert_eq!(exit["link"]["cut"], 0, "no edge cut: {exit}");
    }
    let stores: BTreeSet<u64> = ids
        .iter()
        .map(|id| watch.latest[*id]["stored"].as_u64().unwrap())
        .collect();
    assert_eq!(stores, BTreeSet::from([total as u64]), "{}", json!(stores));
}
