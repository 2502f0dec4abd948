use super::*;
use proptest::prelude::*;
use protocol::codec::Encode as _;

pub(crate) fn status(id: &str, map: &str, position: Position, mission_s: u64) -> AgentStatus {
    AgentStatus {
        id: id.into(),
        mission_time: mission_s * NS_PER_S,
        map: map.into(),
        estimator: "fleet".into(),
        sharing: true,
        position,
        battery_soc: Some(0.8),
        task: Some("p3".into()),
        path: vec!["p1".into(), "j_1_0".into(), "p3".into()],
        path_estimated_s: Some(30.0),
        path_eta_p10_s: None,
        path_eta_p90_s: None,
        tasks_done: 2,
        tasks_total: 8,
        actual_cost_s: 60.0,
        stored: 10,
        counters: Counters {
            made: 4,
            received: 3,
            fetched: 2,
            rejected: 1,
            fetches: 5,
            queries_served: 6,
            closures: 0,
        },
        done: false,
        rejects: Default::default(),
        clock_offset_s: None,
        closed: Vec::new(),
        closed_count: 0,
        robot_link: None,
    }
}

fn at_node(node: &str) -> Position {
    Position::Node { node: node.into() }
}

pub(crate) fn obs(
    robot: &str,
    seq: u64,
    o: &str,
    d: &str,
    finished_s: u64,
    tt: f64,
) -> Observation {
    let finished_at = finished_s * NS_PER_S;
    Observation {
        robot: robot.into(),
        seq,
        origin: o.into(),
        dest: d.into(),
        started_at: finished_at - (tt * 1e9) as u64,
        finished_at,
        travel_time_s: tt,
        held_s: 0.0,
    }
}

fn map1() -> Arc<Map> {
    Arc::new(ontology::map::load("map1").unwrap())
}

fn first_edge(map: &Map) -> (String, String, f64) {
    let (o, d) = map.edge_ids(0);
    (o.to_string(), d.to_string(), heuristic_s(map, 0))
}

/// An observation as the feed hands it over: its key and plain payload.
fn sample(o: Observation, via: Via) -> Input {
    Input::Sample {
        key: o.key(),
        payload: o.encode(),
        via,
    }
}

fn joined(id: &str) -> Input {
    Input::Presence(Presence::Joined(id.into()))
}
fn left(id: &str) -> Input {
    Input::Presence(Presence::Left(id.into()))
}

#[test]
fn joins_and_leaves_are_reported_once() {
    let mut s = FleetState::new(None, Trust::Plain);
    assert_eq!(
        s.apply(0, joined("r1")),
        vec![Change::AgentJoined { id: "r1".into() }]
    );
    // Liveliness history and the alive_agents query both report r1: one join.
    assert!(s.apply(10, joined("r1")).is_empty());
    assert_eq!(s.agent("r1").unwrap().liveness, Liveness::Alive);
    assert_eq!(
        s.apply(20, left("r1")),
        vec![Change::AgentLeft { id: "r1".into() }]
    );
    assert!(s.apply(30, left("r1")).is_empty());
    assert!(
        s.apply(30, left("ghost")).is_empty(),
        "a never-seen agent does not leave"
    );
    assert_eq!(s.agent("r1").unwrap().state_label(), "left");
    // Coming back is a new join.
    assert_eq!(
        s.apply(40, joined("r1")),
        vec![Change::AgentJoined { id: "r1".into() }]
    );
    assert_eq!(s.agent("r1").unwrap().left_at_ms, None);
}

#[test]
fn an_agent_that_stops_reporting_is_marked_stale_and_recovers() {
    let mut s = FleetState::new(Some(map1()), Trust::Plain);
    s.apply(0, joined("r1"));
    s.apply(
        100,
        Input::Status(Box::new(status("r1", "map1", at_node("p1"), 1))),
    );
    let c = s.apply(3_000, Input::Tick);
    assert!(
        !c.iter().any(|c| matches!(c, Change::AgentStale { .. })),
        "{c:?}"
    );
    assert_eq!(s.summary().agents_alive, 1);
    let c = s.apply(3_200, Input::Tick);
    assert!(c.contains(&Change::AgentStale { id: "r1".into() }), "{c:?}");
    assert_eq!(s.agent("r1").unwrap().state_label(), "stale");
    assert_eq!((s.summary().agents_alive, s.summary().agents_stale), (0, 1));
    // Reported once, not at every tick.
    assert!(!s
        .apply(4_200, Input::Tick)
        .iter()
        .any(|c| matches!(c, Change::AgentStale { .. })));
    s.apply(
        4_300,
        Input::Status(Box::new(status("r1", "map1", at_node("p1"), 2))),
    );
    assert_eq!(s.agent("r1").unwrap().state_label(), "alive");
    // A left agent is left, not stale.
    s.apply(4_400, left("r1"));
    s.apply(20_000, Input::Tick);
    assert_eq!(s.agent("r1").unwrap().state_label(), "left");
}

#[test]
fn an_agent_that_joined_but_never_reported_goes_stale() {
    let mut s = FleetState::new(None, Trust::Plain);
    s.apply(0, joined("r2"));
    assert!(s
        .apply(2_000, Input::Tick)
        .iter()
        .all(|c| !matches!(c, Change::AgentStale { .. })));
    assert!(s
        .apply(3_500, Input::Tick)
        .contains(&Change::AgentStale { id: "r2".into() }));
}

#[test]
fn edge_slowdown_is_recent_mean_over_the_heuristic() {
    let map = map1();
    let (o, d, h) = first_edge(&map);
    let mut s = FleetState::new(Some(map.clone()), Trust::Plain);
    let c = s.apply(0, sample(obs("r1", 1, &o, &d, 100, 2.0 * h), Via::Push));
    match &c[..] {
        [Change::Observation {
            heuristic_s,
            slowdown,
            ..
        }] => {
            assert!((heuristic_s.unwrap() - h).abs() < 1e-9);
            assert!((slowdown.unwrap() - 2.0).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    s.apply(10, sample(obs("r2", 1, &o, &d, 110, 4.0 * h), Via::Push));
    let e = s.edge(&o, &d).unwrap();
    assert!((e.slowdown().unwrap() - 3.0).abs() < 1e-9);
    assert_eq!(e.recent[0].robot, "r2", "newest first");
    // The same (robot, seq) by fetch is not counted twice.
    assert!(s
        .apply(20, sample(obs("r2", 1, &o, &d, 110, 4.0 * h), Via::Fetch))
        .is_empty());
    assert_eq!(s.edge(&o, &d).unwrap().total, 2);
    assert_eq!(
        s.summary().slowest_edge.as_deref(),
        Some(format!("{o}->{d}").as_str())
    );
    // A pass held for most of its time shows what it drove: a person in the
    // aisle is not a slow floor.
    let mut held = obs("r3", 1, &o, &d, 120, 9.0 * h);
    held.held_s = 6.0 * h;
    s.apply(30, sample(held, Via::Push));
    let e = s.edge(&o, &d).unwrap();
    assert_eq!(e.recent[0].held_s, 6.0 * h);
    assert!(
        (e.slowdown().unwrap() - 3.0).abs() < 1e-9,
        "{:?}",
        e.slowdown()
    );
}

#[test]
fn an_edge_keeps_only_its_newest_observations() {
    let map = map1();
    let (o, d, h) = first_edge(&map);
    let mut s = FleetState::new(Some(map), Trust::Plain);
    for seq in 1..=8u64 {
        // Out of order: the old ones arrive last.
        let finished = 1000 - seq * 10;
        s.apply(seq, sample(obs("r1", seq, &o, &d, finished, h), Via::Fetch));
    }
    let e = s.edge(&o, &d).unwrap();
    assert_eq!(e.total, 8);
    assert_eq!(e.recent.len(), RECENT_PER_EDGE);
    let seqs: Vec<u64> = e.recent.iter().map(|s| s.seq).collect();
    assert_eq!(seqs, vec![1, 2, 3, 4, 5]);
}

#[test]
fn edges_outside_the_map_are_rejected() {
    let mut s = FleetState::new(Some(map1()), Trust::Plain);
    let c = s.apply(0, sample(obs("r1", 1, "nowhere", "p1", 10, 1.0), Via::Push));
    assert!(
        matches!(&c[..], [Change::Rejected { reason, .. }] if reason.contains("nowhere")),
        "{c:?}"
    );
    assert_eq!(s.summary().monitor_rejected, 1);
    assert_eq!(s.edges().count(), 0);
}

#[test]
fn the_map_comes_from_the_statuses_and_fills_in_the_heuristic() {
    let map = map1();
    let (o, d, h) = first_edge(&map);
    let mut s = FleetState::new(None, Trust::Plain);
    s.apply(0, sample(obs("r1", 1, &o, &d, 10, 2.0 * h), Via::Fetch));
    assert_eq!(
        s.edge(&o, &d).unwrap().slowdown(),
        None,
        "no map, no heuristic"
    );
    let c = s.apply(
        5,
        Input::Status(Box::new(status("r1", "map1", at_node("p1"), 1))),
    );
    assert!(
        matches!(&c[0], Change::Map { name, .. } if name == "map1"),
        "{c:?}"
    );
    assert!((s.edge(&o, &d).unwrap().slowdown().unwrap() - 2.0).abs() < 1e-9);
    assert!(s.map_snapshot().is_some());
}

#[test]
fn an_unknown_map_is_reported_once_and_edges_still_show() {
    let mut s = FleetState::new(None, Trust::Plain);
    let c = s.apply(
        0,
        Input::Status(Box::new(status("r1", "no_such_map", at_node("a"), 1))),
    );
    assert!(
        matches!(&c[0], Change::MapUnavailable { name, .. } if name == "no_such_map"),
        "{c:?}"
    );
    assert!(s.map_error().unwrap().contains("no_such_map"));
    let c = s.apply(
        1,
        Input::Status(Box::new(status("r1", "no_such_map", at_node("a"), 2))),
    );
    assert_eq!(c.len(), 1, "tried once: {c:?}");
    s.apply(2, sample(obs("r1", 1, "a", "b", 10, 3.0), Via::Push));
    assert_eq!(s.edge("a", "b").unwrap().heuristic_s, None);
    assert!(s.map_snapshot().is_none());
}

#[test]
fn rates_count_pushes_over_the_window_and_fetches_from_counters() {
    let map = map1();
    let (o, d, h) = first_edge(&map);
    let mut s = FleetState::new(Some(map), Trust::Plain);
    // A backfill by fetch is not traffic.
    for seq in 1..=50 {
        s.apply(
            0,
            sample(obs("old", seq, &o, &d, 1000 + seq, h), Via::Fetch),
        );
    }
    for i in 0..10u64 {
        s.apply(
            i * 500,
            sample(obs("r1", i + 1, &o, &d, 100 + i, h), Via::Push),
        );
    }
    s.apply(5_000, Input::Tick);
    assert!(
        (s.summary().obs_per_s - 2.0).abs() < 1e-9,
        "{:?}",
        s.summary()
    );
    assert_eq!(s.summary().observations, 60);
    // Ten seconds later the window is empty.
    s.apply(11_000, Input::Tick);
    assert_eq!(s.summary().obs_per_s, 0.0);

    let mut s = FleetState::new(None, Trust::Plain);
    let mut st = status("r1", "map1", at_node("p1"), 1);
    for k in 0..4u64 {
        st.counters.fetches = 10 + 3 * k;
        s.apply(k * 1000, Input::Status(Box::new(st.clone())));
        s.apply(k * 1000 + 1, Input::Tick);
    }
    assert!(
        (s.summary().fetches_per_s - 3.0).abs() < 1e-9,
        "{:?}",
        s.summary()
    );
    assert_eq!(s.summary().fetches, 19);
    assert_eq!(s.summary().rejected, 1);
}

#[test]
fn robots_are_drawn_at_their_node_or_along_their_edge() {
    let map = map1();
    let (o, d, h) = first_edge(&map);
    let mut s = FleetState::new(Some(map.clone()), Trust::Plain);
    s.apply(
        0,
        Input::Status(Box::new(status("r1", "map1", at_node(&o), 1))),
    );
    let n = map.node(map.node_idx(&o).unwrap());
    assert_eq!(s.agent("r1").unwrap().xy(&map), Some((n.x, n.y)));
    let since = 100 * NS_PER_S;
    let mut st = status(
        "r2",
        "map1",
        Position::Edge {
            origin: o.clone(),
            dest: d.clone(),
            since,
        },
        0,
    );
    st.mission_time = since + (h / 2.0 * 1e9) as u64;
    s.apply(0, Input::Status(Box::new(st)));
    let (x, y) = s.agent("r2").unwrap().xy(&map).unwrap();
    let m = map.node(map.node_idx(&d).unwrap());
    assert!(
        (x - (n.x + m.x) / 2.0).abs() < 1e-6 && (y - (n.y + m.y) / 2.0).abs() < 1e-6,
        "{x} {y}"
    );
    let snap = s.snapshot();
    assert_eq!(snap.agents.len(), 2);
    assert!(snap.agents.iter().all(|a| a.x.is_some()));
    let json = serde_json::to_value(&snap).unwrap();
    assert_eq!(json["agents"][0]["id"], "r1");
    assert_eq!(json["agents"][0]["state"], "unknown");
    assert!(
        json["agents"][0]["link"].is_null(),
        "a simulated robot has no robot link: {json}"
    );
}

#[test]
fn the_api_state_carries_a_nav2_agents_link_line() {
    let mut s = FleetState::new(None, Trust::Plain);
    let mut st = status("r1", "map1", Position::Node { node: "p1".into() }, 5);
    st.robot_link = Some(protocol::status::RobotLinkStatus {
        kind: "nav2".into(),
        state: protocol::status::LinkState::Waiting,
        detail: Some("no route server seen at /r1/route_server".into()),
        ..Default::default()
    });
    s.apply(0, Input::Status(Box::new(st)));
    let json = serde_json::to_value(s.snapshot()).unwrap();
    assert_eq!(
        json["agents"][0]["link"],
        "nav2 waiting (no route server seen at /r1/route_server), learned 0, cut 0"
    );
    assert_eq!(
        json["agents"][0]["status"]["robot_link"]["state"],
        "waiting"
    );
}

#[test]
fn a_nav2_agents_link_line_says_whether_its_holds_are_measured() {
    let line = |odometry: u64, held_passes: u64| line_lost(odometry, held_passes, 0);
    assert_eq!(
        line(250, 3),
        "nav2 connected, learned 12, cut 1, 3 held by odometry"
    );
    assert_eq!(
        line(0, 0),
        "nav2 connected, learned 12, cut 1, no odometry (holds count as driving)"
    );
    assert_eq!(
        line_lost(250, 3, 2),
        "nav2 connected, learned 12, cut 1, 2 feedback lost, 3 held by odometry",
        "feedback that never arrived is said"
    );
}

/// A nav2 agent's link line in the monitor's state.
fn line_lost(odometry: u64, held_passes: u64, feedback_lost: u64) -> serde_json::Value {
    let mut s = FleetState::new(None, Trust::Plain);
    let mut st = status("r1", "map1", Position::Node { node: "p1".into() }, 5);
    st.robot_link = Some(protocol::status::RobotLinkStatus {
        kind: "nav2".into(),
        state: protocol::status::LinkState::Connected,
        learned: 12,
        cut: 1,
        feedback_lost,
        odometry,
        held_passes,
        ..Default::default()
    });
    s.apply(0, Input::Status(Box::new(st)));
    serde_json::to_value(s.snapshot()).unwrap()["agents"][0]["link"].clone()
}

#[test]
fn the_api_state_says_which_agents_clock_is_off_its_peers() {
    let mut s = FleetState::new(None, Trust::Plain);
    for (id, off) in [("r1", Some(-1.52)), ("r2", Some(0.03)), ("r3", None)] {
        let mut st = status(id, "map1", Position::Node { node: "p1".into() }, 5);
        st.clock_offset_s = off;
        s.apply(0, Input::Status(Box::new(st)));
    }
    let json = serde_json::to_value(s.snapshot()).unwrap();
    let clocks: Vec<&serde_json::Value> = json["agents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| &a["clock"])
        .collect();
    assert_eq!(
        clocks,
        [
            &serde_json::json!("clock -1.5 s"),
            &serde_json::Value::Null,
            &serde_json::Value::Null
        ],
        "only a clock 0.5 s or more off is shown: {json}"
    );
    assert_eq!(json["agents"][0]["status"]["clock_offset_s"], -1.52);
}

#[test]
fn samples_go_through_the_protocols_receiver_and_say_what_was_verified() {
    use protocol::signing::{FleetKeys, SigningKey};
    let map = map1();
    let (o, d, h) = first_edge(&map);
    let k = SigningKey::from_seed("r1", [1; 32]);
    let mut fleet = FleetKeys::new();
    fleet.insert("r1", k.public_key());
    let signed = |seq: u64| k.sign(&obs("r1", seq, &o, &d, 10, h)).unwrap();
    let feed = |s: &mut FleetState, payload: Vec<u8>| {
        let key = format!("edge/{o}/{d}");
        s.apply(
            1,
            Input::Sample {
                key,
                payload,
                via: Via::Fetch,
            },
        )
    };
    let label = |c: &[Change]| match c {
        [Change::Observation { signature, .. }] => format!("{signature:?}"),
        [Change::Rejected { reason, .. }] => format!("rejected: {reason}"),
        other => format!("{other:?}"),
    };
    // Without the fleet's keys: signed observations are shown, marked unverified.
    let mut s = FleetState::new(Some(map.clone()), Trust::Unverified);
    assert_eq!(label(&feed(&mut s, signed(1))), "Unverified");
    assert_eq!(
        label(&feed(&mut s, obs("r1", 2, &o, &d, 10, h).encode())),
        "None"
    );
    assert_eq!(s.summary().unverified, 1);
    assert_eq!(s.summary().trust, "unverified");
    // With them: verified, and a forgery is refused and counted by reason.
    let mut s = FleetState::new(Some(map.clone()), Trust::Fleet(fleet));
    assert_eq!(label(&feed(&mut s, signed(1))), "Verified");
    let forged = SigningKey::from_seed("r9", [9; 32]).forge(&obs("r1", 3, &o, &d, 10, h));
    assert!(label(&feed(&mut s, forged)).starts_with("rejected: signature"));
    // Keys, payloads and edges outside the map: the receiver's own reasons.
    let mut s = FleetState::new(Some(map.clone()), Trust::Plain);
    let good = obs("r1", 1, &o, &d, 10, h).encode();
    for (key, payload) in [
        ("edge/a".to_string(), good.clone()),
        (format!("edge/{o}/nowhere"), good.clone()),
        (format!("edge/{o}/{d}"), vec![1u8, 0xff, 0xff]),
    ] {
        let c = s.apply(
            1,
            Input::Sample {
                key,
                payload,
                via: Via::Push,
            },
        );
        assert!(matches!(c.as_slice(), [Change::Rejected { .. }]), "{c:?}");
    }
    let rejects: Vec<(&str, u64)> = s.summary().monitor_rejects.iter().collect();
    assert_eq!(
        rejects,
        vec![("decode", 1), ("key", 1), ("key_mismatch", 1)]
    );
    assert_eq!(s.summary().monitor_rejected, 3);
}

#[test]
fn changes_print_as_tagged_json() {
    let v = serde_json::to_value(Change::AgentJoined { id: "r1".into() }).unwrap();
    assert_eq!(v, serde_json::json!({"event": "agent_joined", "id": "r1"}));
    let v = serde_json::to_value(Change::Status {
        status: Box::new(status("r1", "map1", at_node("p1"), 1)),
    })
    .unwrap();
    assert_eq!(v["event"], "status");
    assert_eq!(v["position"]["node"], "p1");
    assert_eq!(v["counters"]["fetches"], 5);
    let v = serde_json::to_value(Change::Observation {
        obs: obs("r1", 3, "a", "b", 10, 2.0),
        via: Via::Push,
        signature: Signature::None,
        heuristic_s: Some(1.0),
        slowdown: Some(2.0),
    })
    .unwrap();
    assert_eq!(
        (v["event"].as_str(), v["seq"].as_u64(), v["via"].as_str()),
        (Some("observation"), Some(3), Some("push"))
    );
    let v = serde_json::to_value(Change::Summary(Summary::default())).unwrap();
    assert_eq!(v["event"], "summary");
    assert!(v.get("obs_per_s").is_some());
}

fn arb_input() -> impl Strategy<Value = (u64, Input)> {
    let id = prop::sample::select(vec!["r1", "r2", "r3"]);
    let node = prop::sample::select(vec!["p1", "p2", "j_0_0", "zz"]);
    prop_oneof![
        (0u64..20_000, id.clone()).prop_map(|(t, i)| (t, joined(i))),
        (0u64..20_000, id.clone()).prop_map(|(t, i)| (t, left(i))),
        (0u64..20_000, id.clone(), node.clone())
            .prop_map(|(t, i, n)| (t, Input::Status(Box::new(status(i, "map1", at_node(n), t))))),
        (
            0u64..20_000,
            id,
            1u64..20,
            node.clone(),
            node,
            0.1f64..100.0
        )
            .prop_map(|(t, r, seq, o, d, tt)| (t, sample(obs(r, seq, o, d, 200, tt), Via::Push))),
        (0u64..20_000).prop_map(|t| (t, Input::Tick)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]
    #[test]
    fn any_input_sequence_keeps_the_state_consistent(inputs in prop::collection::vec(arb_input(), 0..60)) {
        let mut s = FleetState::new(Some(map1()), Trust::Plain);
        for (t, input) in inputs {
            s.apply(t, input);
            s.apply(t, Input::Tick);
            let sum = s.summary();
            let unknown = s.agents().filter(|a| a.state_label() == "unknown").count();
            prop_assert_eq!(sum.agents_alive + sum.agents_stale + sum.agents_left + unknown, s.agents().count());
            let kept: u64 = s.edges().map(|e| e.total).sum();
            prop_assert_eq!(kept, sum.observations);
            for e in s.edges() {
                prop_assert!(e.recent.len() <= RECENT_PER_EDGE);
                prop_assert!(e.recent.windows(2).all(|w| w[0].finished_at >= w[1].finished_at));
                prop_assert!(e.heuristic_s.is_some());
            }
        }
    }
}
