//! The ROS 2 messages knowmesh reads and writes, as plain serde structs,
//! encoded in CDR (`cdr-encoding`) with ROS 2's 4-byte encapsulation header.
//!
//! Field names, types and order are Nav2's and ROS 2's (`nav2_msgs`,
//! `action_msgs`, `nav_msgs`, `geometry_msgs`, `std_msgs`,
//! `builtin_interfaces`, `unique_identifier_msgs`): CDR has no field names,
//! so the order is the contract. Decoding never panics and is bounded by
//! [`MAX_PAYLOAD`].

use byteorder::{BigEndian, LittleEndian};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Largest ROS payload a receiver tries to decode (a feedback message with a
/// dense path of thousands of poses is well under it).
pub const MAX_PAYLOAD: usize = 4 << 20;

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `nav_msgs/Path`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub header: Header,
    pub poses: Vec<PoseStamped>,
}

/// `nav2_msgs/RouteNode`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RouteNode {
    pub nodeid: u16,
    pub position: Point,
}

/// `nav2_msgs/RouteEdge`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RouteEdge {
    pub edgeid: u16,
    pub start: Point,
    pub end: Point,
}

/// `nav2_msgs/Route`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Route {
    pub header: Header,
    pub route_cost: f32,
    pub nodes: Vec<RouteNode>,
    pub edges: Vec<RouteEdge>,
}

/// `unique_identifier_msgs/UUID`: a goal's id.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Uuid {
    pub uuid: [u8; 16],
}

/// `nav2_msgs/action/ComputeAndTrackRoute_Feedback`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Feedback {
    pub last_node_id: u16,
    pub next_node_id: u16,
    pub current_edge_id: u16,
    pub route: Route,
    pub path: Path,
    pub operations_triggered: Vec<String>,
    pub rerouted: bool,
}

/// `nav2_msgs/action/ComputeAndTrackRoute_FeedbackMessage`: what the
/// action's `feedback` topic carries.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FeedbackMessage {
    pub goal_id: Uuid,
    pub feedback: Feedback,
}

/// `action_msgs/GoalInfo`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalInfo {
    pub goal_id: Uuid,
    pub stamp: Time,
}

/// `action_msgs/GoalStatus`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    pub goal_info: GoalInfo,
    pub status: i8,
}

impl GoalStatus {
    pub const UNKNOWN: i8 = 0;
    pub const ACCEPTED: i8 = 1;
    pub const EXECUTING: i8 = 2;
    pub const CANCELING: i8 = 3;
    pub const SUCCEEDED: i8 = 4;
    pub const CANCELED: i8 = 5;
    pub const ABORTED: i8 = 6;
}

/// `action_msgs/GoalStatusArray`: what the action's `status` topic carries.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatusArray {
    pub status_list: Vec<GoalStatus>,
}

/// `nav2_msgs/EdgeCost`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EdgeCost {
    pub edgeid: u16,
    pub cost: f32,
}

/// `nav2_msgs/srv/DynamicEdges_Request`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DynamicEdgesRequest {
    pub closed_edges: Vec<u16>,
    pub opened_edges: Vec<u16>,
    pub adjust_edges: Vec<EdgeCost>,
}

/// `nav2_msgs/srv/DynamicEdges_Response`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct DynamicEdgesResponse {
    pub success: bool,
}

/// `geometry_msgs/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/Twist`: velocity in free space, linear (m/s) and angular
/// (rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// A 6x6 row-major covariance matrix (`float64[36]`): a fixed-size array,
/// so in CDR its 36 doubles with no length before them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Covariance {
        Covariance([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Covariance, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Covariance, A::Error> {
                let mut out = [0.0; 36];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = a
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(out))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

/// `geometry_msgs/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance,
}

/// `nav_msgs/Odometry`: the robot's pose (in `header.frame_id`) and its
/// twist (in `child_frame_id`, the robot's own frame), measured at
/// `header.stamp`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

impl Time {
    /// The stamp as UNIX nanoseconds (a negative one is 0).
    pub fn unix_ns(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }
}

/// A ROS payload that cannot be read.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CdrError {
    #[error("payload of {0} bytes is shorter than the 4-byte CDR encapsulation header")]
    Short(usize),
    #[error("payload of {0} bytes exceeds the {MAX_PAYLOAD}-byte limit")]
    TooLarge(usize),
    #[error("encapsulation {0:02x}{1:02x} is not plain CDR (00 00 or 00 01)")]
    Encapsulation(u8, u8),
    #[error("does not decode: {0}")]
    Decode(String),
    #[error("{0} bytes left over after the message")]
    Trailing(usize),
}

/// The encapsulation header of little-endian plain CDR.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Encodes a message: encapsulation header, then little-endian CDR.
pub fn encode<T: Serialize>(msg: &T) -> Vec<u8> {
    let body =
        cdr_encoding::to_vec::<T, LittleEndian>(msg).expect("plain message structs always encode");
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&body);
    out
}

/// Decodes a message of either byte order. Up to 3 trailing bytes are
/// allowed (writers may pad the payload to a multiple of 4).
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError::Short(payload.len()));
    }
    if payload.len() > MAX_PAYLOAD {
        return Err(CdrError::TooLarge(payload.len()));
    }
    let body = &payload[4..];
    let (msg, used) = match (payload[0], payload[1]) {
        (0, 1) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (0, 0) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (a, b) => return Err(CdrError::Encapsulation(a, b)),
    }
    .map_err(|e| CdrError::Decode(e.to_string()))?;
    match body.len().saturating_sub(used) {
        0..=3 => Ok(msg),
        n => Err(CdrError::Trailing(n)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    #[test]
    fn requests_and_responses_have_their_documented_layout() {
        // WIRE.md's worked example (closed [18], adjust [(10, 5.0)]).
        let req = DynamicEdgesRequest {
            closed_edges: vec![18],
            opened_edges: vec![],
            adjust_edges: vec![EdgeCost {
                edgeid: 10,
                cost: 5.0,
            }],
        };
        assert_eq!(
            hex(&encode(&req)),
            "00010000010000001200000000000000010000000a0000000000a040"
        );
        assert_eq!(decode::<DynamicEdgesRequest>(&encode(&req)).unwrap(), req);
        let ok = DynamicEdgesResponse { success: true };
        assert_eq!(hex(&encode(&ok)), "0001000001");
        assert_eq!(
            decode::<DynamicEdgesResponse>(&[0, 1, 0, 0, 1, 0, 0, 0]),
            Ok(ok)
        );
    }

    #[test]
    fn bad_payloads_are_errors_never_panics() {
        assert_eq!(
            decode::<DynamicEdgesResponse>(&[0, 1]),
            Err(CdrError::Short(2))
        );
        assert!(matches!(
            decode::<DynamicEdgesResponse>(&[0, 2, 0, 0, 1]),
            Err(CdrError::Encapsulation(0, 2))
        ));
        // A sequence claiming 2^32 - 1 elements in a few bytes.
        let huge = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 1, 2];
        assert!(decode::<DynamicEdgesRequest>(&huge).is_err());
        assert!(matches!(
            decode::<DynamicEdgesResponse>(&[0, 1, 0, 0, 1, 0, 0, 0, 0, 0]),
            Err(CdrError::Trailing(5))
        ));
    }

    #[test]
    fn big_endian_payloads_decode_too() {
        // closed [], opened [], adjust [(10, 5.0)], big-endian.
        let be = [
            0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 10, 0, 0, 0x40, 0xa0, 0, 0,
        ];
        let req: DynamicEdgesRequest = decode(&be).unwrap();
        assert_eq!(
            req.adjust_edges,
            vec![EdgeCost {
                edgeid: 10,
                cost: 5.0
            }]
        );
    }

    #[test]
    fn odometry_round_trips_and_has_its_fixed_size_layout() {
        let mut odo = Odometry {
            header: Header {
                stamp: Time { sec: 7, nanosec: 5 },
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            ..Default::default()
        };
        odo.twist.twist.linear.x = 0.5;
        odo.pose.covariance.0[35] = 0.25;
        let b = encode(&odo);
        // Header: 4 + 4 + 4 + "odom\0" = 17 bytes, padded to 20; child
        // frame 4 + 10 = 34, padded to 40 (doubles align to 8); then pose
        // (7 doubles and 36) and twist (6 and 36): no length before either
        // matrix.
        assert_eq!(b.len(), 4 + 40 + 8 * (7 + 36 + 6 + 36));
        assert_eq!(decode::<Odometry>(&b).unwrap(), odo);
        assert_eq!(odo.header.stamp.unix_ns(), 7_000_000_005);
        // One double short: an error.
        assert!(decode::<Odometry>(&b[..b.len() - 8]).is_err());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..600)) {
            let mut b = bytes;
            if b.len() >= 2 { b[0] = 0; b[1] &= 1; }
            let _ = decode::<FeedbackMessage>(&b);
            let _ = decode::<GoalStatusArray>(&b);
            let _ = decode::<DynamicEdgesResponse>(&b);
            let _ = decode::<Odometry>(&b);
        }
    }
}
