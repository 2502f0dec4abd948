//! ROS 2 type names and type hashes (REP-2011, `RIHS01_` + SHA-256 of the
//! type description) of the messages knowmesh speaks.
//!
//! The hashes are constants, not computed here: `tests/nav2_wire.rs` checks
//! them against an independent derivation (the `rosbags` library), and
//! `tests/nav2.rs` the odometry's.

/// Humble's rmw_zenoh writes this literal where later distributions write a hash.
pub const HUMBLE_HASH: &str = "TypeHashNotSupported";

/// One ROS type: its name (`pkg/kind/Name`), its DDS name
/// (`pkg::kind::dds_::Name_`, as rmw_zenoh writes it in keys and tokens)
/// and its type hash.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    pub name: &'static str,
    pub dds: &'static str,
    pub hash: &'static str,
}

/// `nav2_msgs/srv/DynamicEdges`: the DynamicEdgesScorer's `adjust_edges` service.
pub const DYNAMIC_EDGES: RosType = RosType {
    name: "nav2_msgs/srv/DynamicEdges",
    dds: "nav2_msgs::srv::dds_::DynamicEdges_",
    hash: "RIHS01_857b6e430a2aa89345e2b8bddc0a4956c425d526218ae43e636577de465da316",
};

/// `nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage`: the route
/// tracker's feedback topic.
pub const FEEDBACK_MESSAGE: RosType = RosType {
    name: "nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage",
    dds: "nav2_msgs::action::dds_::ComputeAndTrackRoute_FeedbackMessage_",
    hash: "RIHS01_b3fb06cc9ea9a2855e2a74b02752235e6a609a5539a74dea28ae0cc5abd8e0af",
};

/// `action_msgs/msg/GoalStatusArray`: every action's status topic.
pub const GOAL_STATUS_ARRAY: RosType = RosType {
    name: "action_msgs/msg/GoalStatusArray",
    dds: "action_msgs::msg::dds_::GoalStatusArray_",
    hash: "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e",
};

/// The action type, as zenoh-bridge-ros2dds names it in its tokens.
pub const COMPUTE_AND_TRACK_ROUTE: &str = "nav2_msgs/action/ComputeAndTrackRoute";

/// `nav_msgs/msg/Odometry`: the robot's odometry (Nav2's `odom_topic`,
/// `odom` by default).
pub const ODOMETRY: RosType = RosType {
    name: "nav_msgs/msg/Odometry",
    dds: "nav_msgs::msg::dds_::Odometry_",
    hash: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};
