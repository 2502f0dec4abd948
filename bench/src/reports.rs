//! What a `knowmesh bench-peer` child tells the bench: one JSON line on its
//! stdout per message, `{"event": <name>, ...}`. Each message is one type
//! here, which the child serializes ([`to_line`]) and the bench reads back
//! ([`from_line`]): a line that lacks a field is an error naming the
//! field, never a zero.

use std::collections::BTreeMap;

use protocol::status::Counters;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};

/// One kind of line a bench peer prints.
pub trait PeerLine: Serialize + DeserializeOwned {
    /// Its `event`.
    const EVENT: &'static str;
}

/// `m` as its line: its fields and `"event": M::EVENT`.
pub fn to_line<M: PeerLine>(m: &M) -> String {
    let mut v = serde_json::to_value(m).expect("a bench line serializes");
    if let Some(o) = v.as_object_mut() {
        o.insert("event".into(), M::EVENT.into());
    }
    v.to_string()
}

/// The message of a line, `None` when the line is another event's or no
/// JSON object at all (a child's stray output); `Err` (naming the field)
/// when it is this event's but does not read as `M`.
pub fn from_line<M: PeerLine>(line: &str) -> Result<Option<M>, serde_json::Error> {
    let Ok(serde_json::Value::Object(mut o)) = serde_json::from_str(line) else {
        return Ok(None);
    };
    if o.get("event").and_then(|e| e.as_str()) != Some(M::EVENT) {
        return Ok(None);
    }
    o.remove("event");
    M::deserialize(serde_json::Value::Object(o)).map(Some)
}

/// Whether `line` is an event line of any kind (a JSON object with an
/// `event`), not a log line.
pub fn is_event(line: &str) -> bool {
    matches!(
        serde_json::from_str::<serde_json::Value>(line),
        Ok(serde_json::Value::Object(o)) if o.get("event").is_some_and(|e| e.is_string())
    )
}

/// A child is set up, and what it set up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "kebab-case")]
pub enum Ready {
    /// The propagation benchmark's receiver.
    Echo,
    /// A fetch benchmark peer, holding `k` observations of `payload_bytes` each.
    Serve { k: usize, payload_bytes: usize },
    /// A scale member (knowmesh), with the others it saw (peers or, routed,
    /// members by liveliness).
    Scale { id: String, peers: usize },
    /// A scale member (raw zenoh), likewise.
    RawScale { id: String, peers: usize },
}

impl PeerLine for Ready {
    const EVENT: &'static str = "ready";
}

impl Ready {
    /// The other members a scale member saw when it got ready.
    pub fn peers(&self) -> Option<usize> {
        match self {
            Ready::Scale { peers, .. } | Ready::RawScale { peers, .. } => Some(*peers),
            Ready::Echo | Ready::Serve { .. } => None,
        }
    }
}

/// A scale member has made its observations; its heap then (glibc's
/// `mallinfo2`, zeros elsewhere).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Produced {
    pub id: String,
    pub made: u64,
    /// Bytes of malloc's heap in use.
    pub heap_in_use: u64,
    /// Bytes free but kept by malloc.
    pub heap_free: u64,
}

impl PeerLine for Produced {
    const EVENT: &'static str = "produced";
}

/// A scale member's account, 3 s after production ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub id: String,
    /// Observations it made.
    pub made: u64,
    /// Other members' observations it holds (knowmesh: in its store; raw:
    /// received), by member id; a member it holds none of may be absent.
    pub per_robot: BTreeMap<String, u64>,
    /// Joins and leaves of other members it saw by liveliness (routed only;
    /// 0 in a mesh).
    pub joins: u64,
    pub leaves: u64,
    /// How long recording one observation took (knowmesh: the robot port's
    /// commit and publish; raw: the put), µs.
    pub record_p50_us: f64,
    pub record_p99_us: f64,
    /// Propagation of every push it received, µs (at most a million).
    pub latency_us: Vec<u32>,
    /// What a knowmesh node adds; `null` from a raw zenoh member, and
    /// never left out.
    #[serde(deserialize_with = "present")]
    pub node: Option<NodeReport>,
}

impl PeerLine for Report {
    const EVENT: &'static str = "report";
}

/// A knowmesh member's node: its counters and one catch-up fetch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeReport {
    /// The node's counters when it was told "go" (start-up catch-ups) and
    /// when production and its drain ended.
    pub at_go: Counters,
    pub at_end: Counters,
    /// Observations one catch-up fetch after production brought.
    pub repaired: u64,
    /// [`Report::per_robot`] after that fetch.
    pub per_robot_repaired: BTreeMap<String, u64>,
}

/// An `Option` that must be there (as `null` for `None`): serde lets a
/// missing `Option` field pass as `None` unless it is read through a
/// function.
fn present<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(node: Option<NodeReport>) -> Report {
        Report {
            id: "a1".into(),
            made: 20,
            per_robot: [("a0".to_string(), 19)].into(),
            joins: 1,
            leaves: 0,
            record_p50_us: 210.0,
            record_p99_us: 900.5,
            latency_us: vec![150, 170],
            node,
        }
    }

    #[test]
    fn lines_read_back_as_written() {
        let node = NodeReport {
            at_go: Counters {
                fetches: 2,
                ..Counters::default()
            },
            at_end: Counters {
                received: 19,
                fetches: 3,
                ..Counters::default()
            },
            repaired: 1,
            per_robot_repaired: [("a0".to_string(), 20)].into(),
        };
        for r in [report(Some(node)), report(None)] {
            let line = to_line(&r);
            assert!(line.contains(r#""event":"report""#), "{line}");
            assert_eq!(from_line::<Report>(&line).unwrap(), Some(r));
        }
        let ready = Ready::Scale {
            id: "a1".into(),
            peers: 7,
        };
        let line = to_line(&ready);
        assert!(line.contains(r#""mode":"scale""#), "{line}");
        assert_eq!(from_line::<Ready>(&line).unwrap(), Some(ready));
        assert_eq!(
            from_line::<Ready>(&to_line(&Ready::RawScale {
                id: "a2".into(),
                peers: 3
            }))
            .unwrap()
            .and_then(|r| r.peers()),
            Some(3)
        );
    }

    #[test]
    fn other_events_and_stray_output_are_not_this_message() {
        let produced = to_line(&Produced {
            id: "a1".into(),
            made: 20,
            heap_in_use: 1 << 20,
            heap_free: 0,
        });
        assert_eq!(from_line::<Report>(&produced).unwrap(), None);
        assert_eq!(from_line::<Report>("a log line").unwrap(), None);
        assert_eq!(from_line::<Report>("[1, 2]").unwrap(), None);
    }

    #[test]
    fn a_missing_field_is_an_error_naming_it() {
        for field in ["made", "per_robot", "latency_us", "node"] {
            let mut v: serde_json::Value = serde_json::from_str(&to_line(&report(None))).unwrap();
            v.as_object_mut().unwrap().remove(field);
            let e = from_line::<Report>(&v.to_string()).unwrap_err().to_string();
            assert!(
                e.contains(&format!("missing field `{field}`")),
                "{field}: {e}"
            );
        }
        let e = from_line::<Produced>(r#"{"event":"produced","id":"a1","made":3,"heap_free":0}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("heap_in_use"), "{e}");
    }
}
