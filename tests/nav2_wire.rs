//! knowmesh's ROS messages and type hashes against an independent
//! implementation: `rosbags` (tests/nav2/oracle.py), never knowmesh's code.

mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use common::standin::python;
use common::workspace_root;
use knowmesh_nav2::msgs::*;
use knowmesh_nav2::types::{DYNAMIC_EDGES, FEEDBACK_MESSAGE, GOAL_STATUS_ARRAY, ODOMETRY};
use serde_json::{json, Value};

fn header(sec: i32, frame: &str) -> Header {
    Header {
        stamp: Time {
            sec,
            nanosec: 250_000_000,
        },
        frame_id: frame.into(),
    }
}

/// A feedback message as the tracker sends it mid-route: a three-node
/// route and a dense path of several poses.
fn feedback() -> FeedbackMessage {
    let p = |x: f64, y: f64| Point { x, y, z: 0.0 };
    let poses = (0..7)
        .map(|i| PoseStamped {
            header: header(0, ""),
            pose: Pose {
                position: p(0.5 * i as f64, 0.25 * i as f64),
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.38268343,
                    w: 0.92387953,
                },
            },
        })
        .collect();
    FeedbackMessage {
        goal_id: Uuid {
            uuid: core::array::from_fn(|i| (i * 17) as u8),
        },
        feedback: Feedback {
            last_node_id: 3,
            next_node_id: 5,
            current_edge_id: 10010,
            route: Route {
                header: header(1_797_000_000, "map"),
                route_cost: 33.75,
                nodes: vec![
                    RouteNode {
                        nodeid: 0,
                        position: p(0.62, 12.88),
                    },
                    RouteNode {
                        nodeid: 3,
                        position: p(7.65, 7.92),
                    },
                    RouteNode {
                        nodeid: 5,
                        position: p(13.8, 6.91),
                    },
                ],
                edges: vec![
                    RouteEdge {
                        edgeid: 10002,
                        start: p(0.62, 12.88),
                        end: p(7.65, 7.92),
                    },
                    RouteEdge {
                        edgeid: 10010,
                        start: p(7.65, 7.92),
                        end: p(13.8, 6.91),
                    },
                ],
            },
            path: Path {
                header: header(1_797_000_001, "map"),
                poses,
            },
            operations_triggered: vec!["AdjustSpeedLimit".into(), "ReroutingService".into()],
            rerouted: false,
        },
    }
}

fn statuses() -> GoalStatusArray {
    let info = |b: u8, sec| GoalInfo {
        goal_id: Uuid { uuid: [b; 16] },
        stamp: Time { sec, nanosec: 7 },
    };
    GoalStatusArray {
        status_list: vec![
            GoalStatus {
                goal_info: info(1, 10),
                status: GoalStatus::ABORTED,
            },
            GoalStatus {
                goal_info: info(2, 11),
                status: GoalStatus::EXECUTING,
            },
        ],
    }
}

/// A robot's odometry: a pose, a twist and both covariances, all fields set.
fn odometry() -> Odometry {
    let mut odo = Odometry {
        header: header(1_797_000_123, "odom"),
        child_frame_id: "r1/base_link".into(),
        ..Default::default()
    };
    odo.pose.pose.position.x = 7.65;
    odo.pose.pose.position.y = -7.92;
    odo.pose.pose.orientation.z = 0.38268343;
    odo.pose.pose.orientation.w = 0.92387953;
    odo.pose.covariance = Covariance(core::array::from_fn(|i| i as f64 * 0.5));
    odo.twist.twist.linear.x = 0.5;
    odo.twist.twist.linear.y = -0.01;
    odo.twist.twist.angular.z = 0.25;
    odo.twist.covariance = Covariance(core::array::from_fn(|i| 1.0 / (i as f64 + 1.0)));
    odo
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[test]
fn cdr_bytes_and_type_hashes_equal_rosbags() {
    let Some(py) = python("cdr_bytes_and_type_hashes_equal_rosbags") else {
        return;
    };
    let request = DynamicEdgesRequest {
        closed_edges: vec![10006, 7],
        opened_edges: vec![3],
        adjust_edges: vec![
            EdgeCost {
                edgeid: 10010,
                cost: 38.25,
            },
            EdgeCost {
                edgeid: 10014,
                cost: 0.125,
            },
        ],
    };
    let ours: Vec<(&str, Value, Vec<u8>)> = vec![
        (
            "nav2_msgs/msg/ComputeAndTrackRoute_FeedbackMessage",
            json!(feedback()),
            encode(&feedback()),
        ),
        (
            "action_msgs/msg/GoalStatusArray",
            json!(statuses()),
            encode(&statuses()),
        ),
        (
            "nav2_msgs/msg/DynamicEdges_Request",
            json!(request),
            encode(&request),
        ),
        (
            "nav_msgs/msg/Odometry",
            json!(odometry()),
            encode(&odometry()),
        ),
        (
            "nav2_msgs/msg/DynamicEdges_Response",
            json!(DynamicEdgesResponse { success: true }),
            encode(&DynamicEdgesResponse { success: true }),
        ),
    ];
    let input = json!({
        "messages": ours.iter().map(|(t, m, _)| json!({"type": t, "msg": m})).collect::<Vec<_>>()
    });
    let mut child = Command::new(py)
        .arg(workspace_root().join("tests/nav2/oracle.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("run the rosbags oracle");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "oracle failed");
    let theirs: Value = serde_json::from_slice(&out.stdout).unwrap();
    for (i, (ty, _, bytes)) in ours.iter().enumerate() {
        assert_eq!(
            hex(bytes),
            theirs["cdr"][i].as_str().unwrap(),
            "{ty}: CDR bytes differ"
        );
        // And they decode back to the same message.
    }
    assert_eq!(decode::<FeedbackMessage>(&ours[0].2).unwrap(), feedback());
    assert_eq!(decode::<GoalStatusArray>(&ours[1].2).unwrap(), statuses());
    assert_eq!(decode::<Odometry>(&ours[3].2).unwrap(), odometry());
    for t in [DYNAMIC_EDGES, FEEDBACK_MESSAGE, GOAL_STATUS_ARRAY, ODOMETRY] {
        assert_eq!(
            theirs["hashes"][t.name].as_str(),
            Some(t.hash),
            "{}: knowmesh's constant differs from rosbags' derivation",
            t.name
        );
    }
}
