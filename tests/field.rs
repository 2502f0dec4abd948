//! A field trial on the real wall clock, as a warehouse meets it: robots
//! switched on at different times, one restarted with its data dir, hosts
//! whose clocks disagree. Four agents on the depot route graph: two
//! `knowmesh nav2` beside route-server stand-ins (tests/nav2/) that drive
//! in real time, two simulated robots at `--speedup 1`; switched on 0, 20,
//! 75 and 140 s apart; the first simulated one restarted mid-run; the first
//! Nav2 agent's host 1.5 s ahead and the first simulated one's 1.5 s behind
//! (libfaketime). Nobody is given an epoch: real time is UNIX time.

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

/// A Nav2 robot: its stand-in and its agent, and the goals it was sent.
struct NavRobot {
    fake: StandIn,
    agent: Nav2Agent,
    goals: Vec<String>,
    /// Nodes it drives to in turn.
    targets: [u16; 2],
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
        let (goal, _) = self.fake.navigate(None, target);
        self.goals.push(goal);
        true
    }

    /// Every edge its goals completed, by the stand-in's stamps (wall s).
    fn driven(&self) -> Vec<Driven> {
        self.goals
            .iter()
            .flat_map(|g| self.fake.tracker_times(g, 1.0))
            .collect()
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
    loop {
        let now = t0.elapsed();
        assert!(
            now < Duration::from_secs(420),
            "the trial did not end within 420 s"
        );
        if r2.is_none() && now >= R2_AT {
            r2 = Some(sim_agent(&mut fleet, "r2", r2_port, &scenario, 40, &behind));
        }
        if r3.is_none() && now >= R3_AT {
            r3 = Some(NavRobot::start(&py, &fleet, "r3", free_port(), &[]));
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
