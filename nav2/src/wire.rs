//! How a Nav2 robot's ROS graph looks on zenoh, for the two ways ROS 2 gets
//! there (the sources are cited in `tests/nav2/WIRE.md`):
//!
//! - **rmw_zenoh** (Jazzy >= 0.2.5, Kilted, Rolling; Humble writes
//!   [`HUMBLE_HASH`] for hashes): data keys
//!   `<domain>/<name without leading slash>/<DDS type>/<type hash>`, CDR
//!   payloads with a 33-byte [`Attachment`], graph discovery by liveliness
//!   tokens under `@ros2_lv/<domain>/...` with `/` written `%`.
//! - **zenoh-bridge-ros2dds**: keys `[<bridge namespace>/]<name>`, no type
//!   or hash, the same CDR payloads, no attachment; the bridge announces
//!   DDS entities with tokens `@/<bridge zid>/@ros2_lv/<kind>/<key>/<type>`,
//!   `/` written `§`.
//!
//! One [`Wire`] value answers every naming question for either; the rest of
//! the crate does not know which it speaks.

use crate::types::{
    RosType, DYNAMIC_EDGES, FEEDBACK_MESSAGE, GOAL_STATUS_ARRAY, HUMBLE_HASH, ODOMETRY,
};

/// Bytes of rmw_zenoh's attachment: sequence number, source time, gid.
pub const ATTACHMENT_LEN: usize = 33;

/// rmw_zenoh's QoS in a token, written relative to its defaults: services
/// and action feedback (keep last 10, reliable, volatile).
pub const QOS_DEFAULT_10: &str = "::,10:,:,:,,";
/// The action status topic (keep last 1, reliable, transient local).
pub const QOS_STATUS: &str = ":1:,1:,:,:,,";

/// Which zenoh naming the robot's ROS graph uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Wire {
    RmwZenoh {
        domain: u32,
    },
    /// `bridge_namespace`: the bridge's `namespace` setting, without slashes
    /// (empty for none); `server`: the RMW of the robot's DDS side, which
    /// decides how a service request must be framed.
    Ros2Dds {
        bridge_namespace: String,
        server: DdsRmw,
    },
}

/// The ROS middleware of a DDS robot behind zenoh-bridge-ros2dds.
///
/// The bridge (CycloneDDS inside) frames service requests and replies as
/// rmw_cyclonedds does: a 16-byte request header inside the payload. A
/// Fast DDS server reads that header as the start of the request and
/// drops it, and its replies (without the header) are dropped by the
/// bridge (ros2/rmw_cyclonedds#184; tests/ros2/BRIDGE.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DdsRmw {
    /// `rmw_cyclonedds_cpp`: requests as they are, replies come back.
    CycloneDds,
    /// `rmw_fastrtps_cpp` (ROS 2's default): the request's first 16 body
    /// bytes travel as the bridge's request header (its `rqh` attachment),
    /// so that the server reads the whole request; no reply can come back.
    FastRtps,
}

/// How one `adjust_edges` request goes on the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Framed {
    pub payload: Vec<u8>,
    pub attachment: Option<Vec<u8>>,
    /// Whether a reply can come back (else the push is sent, unacknowledged).
    pub answered: bool,
}

/// A ROS name made of a namespace and the route server's scorer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosNames {
    /// The robot's namespace, normalised: `""` for the root, else `/r1` or `/a/b`.
    pub namespace: String,
    /// The DynamicEdgesScorer plugin instance that knowmesh feeds.
    pub scorer: String,
    /// The name knowmesh's own node takes in the ROS graph.
    pub node: String,
    /// The robot's odometry topic, fully qualified (`/r1/odom`), or `None`
    /// when knowmesh does not read odometry ([`RosNames::with_odom`]).
    pub odom: Option<String>,
}

/// A namespace or name that ROS would refuse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("{what} {value:?}: {reason}")]
    Bad {
        what: &'static str,
        value: String,
        reason: &'static str,
    },
}

fn ros_token_ok(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

impl RosNames {
    /// Checks and normalises a namespace (`/`, `/r1`, `r1/`, `/a/b`) and a
    /// scorer name, as ROS 2 names: tokens of letters, digits and `_`, not
    /// starting with a digit.
    pub fn new(namespace: &str, scorer: &str, node: &str) -> Result<RosNames, NameError> {
        let parts: Vec<&str> = namespace.split('/').filter(|p| !p.is_empty()).collect();
        if let Some(bad) = parts.iter().find(|p| !ros_token_ok(p)) {
            return Err(NameError::Bad {
                what: "ROS namespace",
                value: namespace.to_string(),
                reason: if bad.is_empty() {
                    "empty part"
                } else {
                    "each part is letters, digits and '_', not starting with a digit"
                },
            });
        }
        for (what, v) in [("scorer name", scorer), ("ROS node name", node)] {
            if !ros_token_ok(v) {
                return Err(NameError::Bad {
                    what,
                    value: v.to_string(),
                    reason: "letters, digits and '_', not starting with a digit",
                });
            }
        }
        Ok(RosNames {
            namespace: parts.iter().map(|p| format!("/{p}")).collect(),
            scorer: scorer.to_string(),
            node: node.to_string(),
            odom: None,
        })
    }

    /// These names with the robot's odometry topic: relative to the
    /// namespace (`odom`, Nav2's `odom_topic` default, is `<ns>/odom`) or
    /// absolute (`/odom`); empty for none.
    pub fn with_odom(mut self, topic: &str) -> Result<RosNames, NameError> {
        if topic.is_empty() {
            self.odom = None;
            return Ok(self);
        }
        let bad = |reason| NameError::Bad {
            what: "odometry topic",
            value: topic.to_string(),
            reason,
        };
        let rel = topic.strip_prefix('/').unwrap_or(topic);
        if rel.is_empty() || rel.ends_with('/') {
            return Err(bad("a topic name, e.g. odom or /r1/odom"));
        }
        if rel.split('/').any(|p| !ros_token_ok(p)) {
            return Err(bad(
                "each part is letters, digits and '_', not starting with a digit",
            ));
        }
        self.odom = Some(if topic.starts_with('/') {
            topic.to_string()
        } else {
            format!("{}/{topic}", self.namespace)
        });
        Ok(self)
    }

    /// `<ns>/route_server/<scorer>/adjust_edges`, fully qualified.
    pub fn service(&self) -> String {
        format!(
            "{}/route_server/{}/adjust_edges",
            self.namespace, self.scorer
        )
    }

    /// `<ns>/compute_and_track_route/_action/feedback`.
    pub fn feedback(&self) -> String {
        format!(
            "{}/compute_and_track_route/_action/feedback",
            self.namespace
        )
    }

    /// `<ns>/compute_and_track_route/_action/status`.
    pub fn status(&self) -> String {
        format!("{}/compute_and_track_route/_action/status", self.namespace)
    }
}

/// rmw_zenoh's `mangle_name`: `/` becomes `%`; an empty name is `%`.
fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

impl Wire {
    fn data_key(&self, name: &str, ty: &RosType, hash: &str) -> String {
        let bare = name.trim_start_matches('/');
        match self {
            Wire::RmwZenoh { domain } => format!("{domain}/{bare}/{}/{hash}", ty.dds),
            Wire::Ros2Dds {
                bridge_namespace, ..
            } if bridge_namespace.is_empty() => bare.to_string(),
            Wire::Ros2Dds {
                bridge_namespace, ..
            } => format!("{bridge_namespace}/{bare}"),
        }
    }

    /// The key of the `adjust_edges` service, speaking type hash `hash`
    /// (the server's, as its token says: ours, or Humble's literal).
    pub fn service_key(&self, names: &RosNames, hash: &str) -> String {
        self.data_key(&names.service(), &DYNAMIC_EDGES, hash)
    }

    /// What to subscribe to for the feedback: any type hash (each sample's
    /// own is checked by [`Wire::hash_of_key`]).
    pub fn feedback_subscription(&self, names: &RosNames) -> String {
        self.data_key(&names.feedback(), &FEEDBACK_MESSAGE, "*")
    }

    /// What to subscribe to for the goal status: any type hash.
    pub fn status_subscription(&self, names: &RosNames) -> String {
        self.data_key(&names.status(), &GOAL_STATUS_ARRAY, "*")
    }

    /// What to subscribe to for the robot's odometry (any type hash), if
    /// it is read.
    pub fn odometry_subscription(&self, names: &RosNames) -> Option<String> {
        names
            .odom
            .as_ref()
            .map(|t| self.data_key(t, &ODOMETRY, "*"))
    }

    /// The type hash in a data key (rmw_zenoh), `None` on the bridge's wire,
    /// which carries none.
    pub fn hash_of_key<'k>(&self, key: &'k str) -> Option<&'k str> {
        match self {
            Wire::RmwZenoh { .. } => key.rsplit('/').next(),
            Wire::Ros2Dds { .. } => None,
        }
    }

    /// Whether a hash seen on the wire is one knowmesh can read as `ty`:
    /// its own, or Humble's literal (which says nothing, so it is trusted).
    pub fn hash_ok(hash: &str, ty: &RosType) -> bool {
        hash == ty.hash || hash == HUMBLE_HASH
    }

    /// Where servers' liveliness tokens appear.
    pub fn token_space(&self) -> String {
        match self {
            Wire::RmwZenoh { domain } => format!("@ros2_lv/{domain}/**"),
            Wire::Ros2Dds { .. } => "@/*/@ros2_lv/SS/**".into(),
        }
    }

    /// If `token` is the `adjust_edges` server's liveliness token, the type
    /// hash it speaks (`""` on the bridge's wire, which names the type
    /// instead: a token of another type is [`ServerToken::WrongType`]).
    pub fn server_token(&self, names: &RosNames, token: &str) -> Option<ServerToken> {
        match self {
            Wire::RmwZenoh { domain } => {
                // @ros2_lv/<domain>/<zid>/<nid>/<eid>/SS/<enclave>/<ns>/<node>/<topic>/<type>/<hash>/<qos>
                let p: Vec<&str> = token.split('/').collect();
                if p.len() < 13
                    || p[0] != "@ros2_lv"
                    || p[1] != domain.to_string()
                    || p[5] != "SS"
                    || p[9] != mangle(&names.service())
                {
                    return None;
                }
                if p[10] != DYNAMIC_EDGES.dds {
                    return Some(ServerToken::WrongType(p[10].to_string()));
                }
                Some(ServerToken::Hash(p[11].to_string()))
            }
            Wire::Ros2Dds { .. } => {
                // @/<zid>/@ros2_lv/SS/<key with § for />/<type with § for />
                let p: Vec<&str> = token.split('/').collect();
                if p.len() < 6 || p[0] != "@" || p[2] != "@ros2_lv" || p[3] != "SS" {
                    return None;
                }
                let key = p[4].replace('§', "/");
                if key != self.service_key(names, "") {
                    return None;
                }
                let ty = p[5].replace('§', "/");
                if ty != DYNAMIC_EDGES.name {
                    return Some(ServerToken::WrongType(ty));
                }
                Some(ServerToken::Hash(String::new()))
            }
        }
    }

    /// The liveliness tokens knowmesh declares so that ROS tools see it (a
    /// node with two subscriptions, three with odometry, and a client,
    /// last). rmw_zenoh only: the
    /// bridge's tokens announce DDS entities, which knowmesh is not.
    pub fn own_tokens(&self, names: &RosNames, zid: &str) -> Vec<String> {
        let Wire::RmwZenoh { domain } = self else {
            return Vec::new();
        };
        let node = format!(
            "@ros2_lv/{domain}/{zid}/0/{{eid}}/{{kind}}/%/{}/{}",
            mangle(&names.namespace),
            names.node
        );
        let entity = |eid: u32, kind: &str| {
            node.replace("{eid}", &eid.to_string())
                .replace("{kind}", kind)
        };
        let endpoint = |eid: u32, kind: &str, name: &str, ty: &RosType, qos: &str| {
            format!(
                "{}/{}/{}/{}/{qos}",
                entity(eid, kind),
                mangle(name),
                ty.dds,
                ty.hash
            )
        };
        let mut tokens = vec![
            entity(0, "NN"),
            endpoint(
                1,
                "MS",
                &names.feedback(),
                &FEEDBACK_MESSAGE,
                QOS_DEFAULT_10,
            ),
            endpoint(2, "MS", &names.status(), &GOAL_STATUS_ARRAY, QOS_STATUS),
        ];
        if let Some(odom) = &names.odom {
            tokens.push(endpoint(4, "MS", odom, &ODOMETRY, QOS_DEFAULT_10));
        }
        // The client last: its token names the gid of our requests.
        tokens.push(endpoint(
            3,
            "SC",
            &names.service(),
            &DYNAMIC_EDGES,
            QOS_DEFAULT_10,
        ));
        tokens
    }

    /// Which queryables a request goes to: rmw_zenoh's clients ask the
    /// complete ones (its servers declare themselves so); the bridge's
    /// service queryables are not declared complete.
    pub fn query_target(&self) -> zenoh::query::QueryTarget {
        match self {
            Wire::RmwZenoh { .. } => zenoh::query::QueryTarget::AllComplete,
            Wire::Ros2Dds { .. } => zenoh::query::QueryTarget::All,
        }
    }

    /// Whether this wire carries rmw_zenoh's attachments.
    pub fn has_attachments(&self) -> bool {
        matches!(self, Wire::RmwZenoh { .. })
    }

    /// A CDR request (`cdr`, with its encapsulation header) framed for this
    /// wire; `attachment` is rmw_zenoh's, used on that wire only.
    pub fn frame_request(&self, cdr: Vec<u8>, attachment: &Attachment) -> Framed {
        match self {
            Wire::RmwZenoh { .. } => Framed {
                payload: cdr,
                attachment: Some(attachment.encode().to_vec()),
                answered: true,
            },
            Wire::Ros2Dds {
                server: DdsRmw::CycloneDds,
                ..
            } => Framed {
                payload: cdr,
                attachment: None,
                answered: true,
            },
            Wire::Ros2Dds {
                server: DdsRmw::FastRtps,
                ..
            } => {
                let (head, body) = cdr.split_at(4.min(cdr.len()));
                let mut first = body[..16.min(body.len())].to_vec();
                first.resize(16, 0);
                // The bridge's CddsRequestHeader attachment: "rqh", the
                // 16 header bytes, 1 for little-endian.
                let mut rqh = b"rqh".to_vec();
                rqh.extend_from_slice(&first);
                rqh.push(1);
                let mut payload = head.to_vec();
                payload.extend_from_slice(body.get(16..).unwrap_or_default());
                Framed {
                    payload,
                    attachment: Some(rqh),
                    answered: false,
                }
            }
        }
    }
}

/// What a server's token says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ServerToken {
    /// The server speaks `nav2_msgs/srv/DynamicEdges` with this type hash
    /// (empty on the bridge's wire).
    Hash(String),
    /// The name is the service's, the type is another.
    WrongType(String),
}

/// rmw_zenoh's attachment on publications, requests and replies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    pub sequence_number: i64,
    /// Source time, ns since the UNIX epoch.
    pub source_timestamp: i64,
    pub gid: [u8; 16],
}

/// An attachment that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AttachmentError {
    #[error("no attachment (rmw_zenoh sends one with every message)")]
    Missing,
    #[error("attachment of {0} bytes is shorter than rmw_zenoh's {ATTACHMENT_LEN}")]
    Short(usize),
    #[error("attachment's gid length is {0}, not 16")]
    GidLength(u8),
    #[error("attachment has a negative {0}")]
    Negative(&'static str),
}

impl Attachment {
    /// Little-endian sequence number and time, then the gid as a zenoh-ext
    /// sequence (LEB128 length 16, then 16 bytes).
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp.to_le_bytes());
        out[16] = 16;
        out[17..].copy_from_slice(&self.gid);
        out
    }

    /// Reads an attachment as rmw_zenoh does (trailing bytes are ignored).
    pub fn decode(bytes: Option<&[u8]>) -> Result<Attachment, AttachmentError> {
        let b = bytes.ok_or(AttachmentError::Missing)?;
        if b.len() < ATTACHMENT_LEN {
            return Err(AttachmentError::Short(b.len()));
        }
        if b[16] != 16 {
            return Err(AttachmentError::GidLength(b[16]));
        }
        let int = |r: std::ops::Range<usize>| i64::from_le_bytes(b[r].try_into().expect("8 bytes"));
        let (sequence_number, source_timestamp) = (int(0..8), int(8..16));
        if sequence_number < 0 {
            return Err(AttachmentError::Negative("sequence number"));
        }
        if source_timestamp < 0 {
            return Err(AttachmentError::Negative("source timestamp"));
        }
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&b[17..33]);
        Ok(Attachment {
            sequence_number,
            source_timestamp,
            gid,
        })
    }
}

/// A 16-byte entity gid for one of our tokens: rmw_zenoh hashes the token
/// key; any stable 16 bytes serve (servers only echo it).
pub fn gid_of(token: &str) -> [u8; 16] {
    let d = ring::digest::digest(&ring::digest::SHA256, token.as_bytes());
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&d.as_ref()[..16]);
    gid
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> RosNames {
        RosNames::new("/r1", "KnowmeshTime", "knowmesh").unwrap()
    }

    #[test]
    fn keys_follow_each_wire() {
        let n = names();
        let rmw = Wire::RmwZenoh { domain: 0 };
        assert_eq!(
            rmw.service_key(&n, DYNAMIC_EDGES.hash),
            format!(
                "0/r1/route_server/KnowmeshTime/adjust_edges/nav2_msgs::srv::dds_::DynamicEdges_/{}",
                DYNAMIC_EDGES.hash
            )
        );
        assert_eq!(
            rmw.feedback_subscription(&n),
            "0/r1/compute_and_track_route/_action/feedback/nav2_msgs::action::dds_::ComputeAndTrackRoute_FeedbackMessage_/*"
        );
        let bridge = Wire::Ros2Dds {
            bridge_namespace: "bot".into(),
            server: DdsRmw::CycloneDds,
        };
        assert_eq!(
            bridge.service_key(&n, ""),
            "bot/r1/route_server/KnowmeshTime/adjust_edges"
        );
        assert_eq!(
            bridge.status_subscription(&n),
            "bot/r1/compute_and_track_route/_action/status"
        );
        let root = RosNames::new("/", "DynamicEdgesScorer", "knowmesh").unwrap();
        assert_eq!(
            Wire::Ros2Dds {
                bridge_namespace: String::new(),
                server: DdsRmw::CycloneDds,
            }
            .service_key(&root, ""),
            "route_server/DynamicEdgesScorer/adjust_edges"
        );
        assert_eq!(root.namespace, "");
    }

    #[test]
    fn server_tokens_are_recognised_with_their_hash() {
        let n = names();
        let rmw = Wire::RmwZenoh { domain: 0 };
        let token = |ty: &str, hash: &str| {
            format!("@ros2_lv/0/abcd/0/6/SS/%/%r1/route_server/%r1%route_server%KnowmeshTime%adjust_edges/{ty}/{hash}/::,10:,:,:,,")
        };
        assert_eq!(
            rmw.server_token(&n, &token(DYNAMIC_EDGES.dds, DYNAMIC_EDGES.hash)),
            Some(ServerToken::Hash(DYNAMIC_EDGES.hash.into()))
        );
        assert_eq!(
            rmw.server_token(&n, &token("std_srvs::srv::dds_::Empty_", "RIHS01_x")),
            Some(ServerToken::WrongType("std_srvs::srv::dds_::Empty_".into()))
        );
        // Another domain, scorer, or kind of entity is not our server.
        assert_eq!(
            Wire::RmwZenoh { domain: 7 }.server_token(&n, &token(DYNAMIC_EDGES.dds, "h")),
            None
        );
        assert_eq!(
            rmw.server_token(&n, &token(DYNAMIC_EDGES.dds, "h").replace("/SS/", "/SC/")),
            None
        );
        let bridge = Wire::Ros2Dds {
            bridge_namespace: "bot".into(),
            server: DdsRmw::CycloneDds,
        };
        let bt = "@/9f3e/@ros2_lv/SS/bot§r1§route_server§KnowmeshTime§adjust_edges/nav2_msgs§srv§DynamicEdges";
        assert_eq!(
            bridge.server_token(&n, bt),
            Some(ServerToken::Hash(String::new()))
        );
        assert_eq!(bridge.server_token(&n, &bt.replace("bot§", "")), None);
    }

    #[test]
    fn own_tokens_name_a_node_two_subscriptions_and_a_client() {
        let t = Wire::RmwZenoh { domain: 3 }.own_tokens(&names(), "z1");
        assert_eq!(t[0], "@ros2_lv/3/z1/0/0/NN/%/%r1/knowmesh");
        assert!(t[1].starts_with(
            "@ros2_lv/3/z1/0/1/MS/%/%r1/knowmesh/%r1%compute_and_track_route%_action%feedback/"
        ));
        assert!(t[2].ends_with(&format!("{}/{QOS_STATUS}", GOAL_STATUS_ARRAY.hash)));
        assert!(
            t[3].contains("/SC/") && t[3].contains("%r1%route_server%KnowmeshTime%adjust_edges")
        );
        assert_eq!(t.len(), 4, "no odometry topic: no token for it");
        assert!(Wire::Ros2Dds {
            bridge_namespace: String::new(),
            server: DdsRmw::FastRtps,
        }
        .own_tokens(&names(), "z")
        .is_empty());
    }

    #[test]
    fn attachments_round_trip_and_bad_ones_are_named() {
        let a = Attachment {
            sequence_number: 1,
            source_timestamp: 1_700_000_000_000_000_000,
            gid: core::array::from_fn(|i| i as u8),
        };
        let b = a.encode();
        // WIRE.md's worked example.
        let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
        assert_eq!(
            hex,
            "010000000000000000002a36fe9c971710000102030405060708090a0b0c0d0e0f"
        );
        assert_eq!(Attachment::decode(Some(&b)), Ok(a));
        let mut longer = b.to_vec();
        longer.push(9);
        assert_eq!(Attachment::decode(Some(&longer)), Ok(a));
        assert_eq!(Attachment::decode(None), Err(AttachmentError::Missing));
        assert_eq!(
            Attachment::decode(Some(&b[..20])),
            Err(AttachmentError::Short(20))
        );
        let mut neg = b;
        neg[15] = 0x80;
        assert!(Attachment::decode(Some(&neg)).is_err());
    }

    #[test]
    fn a_fast_dds_request_carries_its_first_16_body_bytes_as_the_bridges_header() {
        let cdr: Vec<u8> = (0u8..28).collect();
        let a = Attachment {
            sequence_number: 1,
            source_timestamp: 2,
            gid: [3; 16],
        };
        let fast = Wire::Ros2Dds {
            bridge_namespace: String::new(),
            server: DdsRmw::FastRtps,
        }
        .frame_request(cdr.clone(), &a);
        // What the bridge writes to DDS: header, the 16 attachment bytes, the rest.
        let rqh = fast.attachment.clone().unwrap();
        assert_eq!((&rqh[..3], rqh.len(), rqh[19]), (&b"rqh"[..], 20, 1));
        let mut on_dds = fast.payload[..4].to_vec();
        on_dds.extend_from_slice(&rqh[3..19]);
        on_dds.extend_from_slice(&fast.payload[4..]);
        assert_eq!(on_dds, cdr, "the server reads the request as sent");
        assert!(!fast.answered);
        let cyclone = Wire::Ros2Dds {
            bridge_namespace: String::new(),
            server: DdsRmw::CycloneDds,
        }
        .frame_request(cdr.clone(), &a);
        assert_eq!(
            (cyclone.payload, cyclone.attachment, cyclone.answered),
            (cdr.clone(), None, true)
        );
        let rmw = Wire::RmwZenoh { domain: 0 }.frame_request(cdr.clone(), &a);
        assert_eq!(rmw.attachment, Some(a.encode().to_vec()));
    }

    #[test]
    fn the_odometry_topic_is_resolved_in_the_namespace_and_keyed_on_each_wire() {
        let n = names().with_odom("odom").unwrap();
        assert_eq!(n.odom.as_deref(), Some("/r1/odom"));
        assert_eq!(
            Wire::RmwZenoh { domain: 0 }
                .odometry_subscription(&n)
                .unwrap(),
            "0/r1/odom/nav_msgs::msg::dds_::Odometry_/*"
        );
        let bridge = Wire::Ros2Dds {
            bridge_namespace: "bot".into(),
            server: DdsRmw::CycloneDds,
        };
        assert_eq!(bridge.odometry_subscription(&n).unwrap(), "bot/r1/odom");
        let abs = names().with_odom("/base/odometry").unwrap();
        assert_eq!(abs.odom.as_deref(), Some("/base/odometry"));
        let root = RosNames::new("/", "S", "n")
            .unwrap()
            .with_odom("odom")
            .unwrap();
        assert_eq!(root.odom.as_deref(), Some("/odom"));
        let off = names().with_odom("").unwrap();
        assert_eq!(
            Wire::RmwZenoh { domain: 0 }.odometry_subscription(&off),
            None
        );
        for bad in ["odom/", "/", "9odom", "od-om", "a//b", "~/odom"] {
            assert!(names().with_odom(bad).is_err(), "{bad}");
        }
        // No name at all, or one ending in '/', is told what a topic is.
        for bad in ["/", "odom/"] {
            let e = names().with_odom(bad).unwrap_err().to_string();
            assert!(e.contains("a topic name, e.g. odom"), "{bad}: {e}");
        }
        // Its subscription token comes before the client's, which stays last.
        let t = Wire::RmwZenoh { domain: 0 }.own_tokens(&n, "z");
        assert_eq!(t.len(), 5);
        assert!(t[3].contains("/MS/") && t[3].contains("%r1%odom/nav_msgs::msg::dds_::Odometry_/"));
        assert!(t[4].contains("/SC/"));
    }

    #[test]
    fn names_are_checked_as_ros_names() {
        assert!(RosNames::new("/r-1", "KnowmeshTime", "knowmesh").is_err());
        assert!(RosNames::new("/r1", "Knowmesh Time", "knowmesh").is_err());
        assert!(RosNames::new("/r1", "KnowmeshTime", "9lives").is_err());
        assert_eq!(RosNames::new("a/b/", "S", "n").unwrap().namespace, "/a/b");
    }
}
