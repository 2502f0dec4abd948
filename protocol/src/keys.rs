//! The key space of the protocol (protocol.md), written once.
//!
//! Keys are written without the fleet namespace: zenoh's `namespace` setting
//! (default [`DEFAULT_NAMESPACE`]) prefixes them on the wire.

/// The fleet namespace used when none is configured.
pub const DEFAULT_NAMESPACE: &str = "knowmesh/default";
/// Every observation of every edge.
pub const EDGE_ALL: &str = "edge/**";
/// Every closure of every edge.
pub const CLOSURE_ALL: &str = "closure/**";
/// Every agent's liveliness token.
pub const AGENT_ALL: &str = "agent/*";
/// Every agent's status.
pub const STATUS_ALL: &str = "agent/*/status";

/// `edge/<origin>/<dest>`: where an observation of that edge is published.
pub fn edge_key(origin: &str, dest: &str) -> String {
    format!("edge/{origin}/{dest}")
}

/// `closure/<origin>/<dest>`: where a closure (or an opening) of that edge
/// is published.
pub fn closure_key(origin: &str, dest: &str) -> String {
    format!("closure/{origin}/{dest}")
}

/// `(origin, dest)` of a `closure/<o>/<d>` key.
pub fn parse_closure_key(key: &str) -> Option<(&str, &str)> {
    two_chunks(key.strip_prefix("closure/")?)
}

/// `agent/<id>`: the agent's liveliness token.
pub fn agent_token(id: &str) -> String {
    format!("agent/{id}")
}

/// `agent/<id>/status`: the agent's status, JSON, about once a second.
pub fn status_key(id: &str) -> String {
    format!("agent/{id}/status")
}

/// `agent/<id>/onto`: the agent's ontology as RDF (Turtle or SPARQL results).
pub fn onto_key(id: &str) -> String {
    format!("agent/{id}/onto")
}

/// `(origin, dest)` of an `edge/<o>/<d>` key, or `None` when the key has another shape.
pub fn parse_edge_key(key: &str) -> Option<(&str, &str)> {
    two_chunks(key.strip_prefix("edge/")?)
}

/// `<origin>/<dest>`: two non-empty chunks.
fn two_chunks(rest: &str) -> Option<(&str, &str)> {
    let (o, d) = rest.split_once('/')?;
    if o.is_empty() || d.is_empty() || d.contains('/') {
        return None;
    }
    Some((o, d))
}

/// The agent id of an `agent/<id>` or `agent/<id>/...` key.
pub fn parse_agent_key(key: &str) -> Option<&str> {
    let rest = key.strip_prefix("agent/")?;
    let id = rest.split('/').next()?;
    (!id.is_empty()).then_some(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_keys_round_trip() {
        assert_eq!(parse_edge_key(&edge_key("a", "b")), Some(("a", "b")));
        assert_eq!(parse_edge_key("edge/a"), None);
        assert_eq!(parse_edge_key("edge/a/b/c"), None);
        assert_eq!(parse_edge_key("edge//b"), None);
        assert_eq!(parse_edge_key("agent/a/b"), None);
    }

    #[test]
    fn closure_keys_round_trip() {
        assert_eq!(parse_closure_key(&closure_key("a", "b")), Some(("a", "b")));
        assert_eq!(parse_closure_key("closure/a"), None);
        assert_eq!(parse_closure_key("closure/a/b/c"), None);
        assert_eq!(parse_closure_key("edge/a/b"), None);
    }

    #[test]
    fn agent_keys() {
        assert_eq!(parse_agent_key(&agent_token("r1")), Some("r1"));
        assert_eq!(parse_agent_key(&status_key("r1")), Some("r1"));
        assert_eq!(parse_agent_key("agent/"), None);
    }
}
