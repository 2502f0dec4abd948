//! # rdf: the RDF view of an agent's knowledge
//!
//! The RDF view of what an agent knows: its map and its observations as
//! instance data of the knowmesh ontology (`rdf/knowmesh.ttl`, prefix
//! `km:` = [`NS`]), exported as Turtle ([`to_turtle`]) or queried with
//! SPARQL SELECT ([`sparql_select`], [`select_rows`]) through an in-memory
//! oxigraph store built for the one query.
//!
//! Instance IRIs, under [`ID_BASE`] and the map's name:
//! `<map>/node/<id>`, `<map>/edge/<origin>/<dest>`, `<map>/zone/<id>`,
//! `<map>/robot/<id>`, `<map>/obs/<robot>/<seq>`.
//!
//! Not for: the agent's own queries (use [`Store::query`], which is orders of
//! magnitude faster); this is for people and tools that speak RDF. Only
//! SELECT is answered: the view is read-only and rebuilt for every query.
//!
//! ```
//! use ontology::map::{Map, Node, EdgeSpec, NodeKind};
//! use store::{Retention, Store};
//! let node = |id: &str, x| Node { id: id.into(), x, y: 0.0, kind: NodeKind::Port, zone: None, region: None };
//! let edge = EdgeSpec { origin: "a".into(), dest: "b".into(), length: None, zone: None,
//!     speed_limit: None, bidirectional: true };
//! let map = Map::new("demo", "example", vec![node("a", 0.0), node("b", 5.0)], vec![edge]).unwrap();
//! let store = Store::in_memory(Retention::default());
//! let json = rdf::sparql_select(&map, &store,
//!     "PREFIX km: <https://knowmesh.dev/ontology#> SELECT ?e WHERE { ?e a km:Edge }", 100).unwrap();
//! assert!(json.contains("https://knowmesh.dev/id/demo/edge/a/b"));
//! ```

use std::collections::BTreeSet;
use std::fmt::Write as _;

use oxigraph::io::RdfFormat;
use oxigraph::model::Term;
use oxigraph::sparql::results::{QueryResultsFormat, QueryResultsSerializer};
use oxigraph::sparql::{Query, QueryResults, Update};
use thiserror::Error;

use ontology::map::{Map, NodeKind};
use store::Store;

/// The ontology's namespace (`km:`).
pub const NS: &str = "https://knowmesh.dev/ontology#";
/// Base of every instance IRI.
pub const ID_BASE: &str = "https://knowmesh.dev/id/";
/// The OWL ontology itself, in Turtle.
pub const SCHEMA_TTL: &str = include_str!("../knowmesh.ttl");

/// Why a SPARQL query was not answered.
#[derive(Debug, Error)]
pub enum RdfError {
    #[error("not a valid SPARQL query: {0}")]
    Syntax(String),
    #[error("only SELECT queries are answered, this is {kind} (the RDF view is read-only)")]
    NotSelect { kind: &'static str },
    #[error("cannot build the RDF view: {0}")]
    Load(String),
    #[error("the query failed: {0}")]
    Evaluation(String),
}

/// Percent-encodes everything but RFC 3986 unreserved characters, so any map
/// name is a safe IRI path segment (key-safe ids come through unchanged).
fn segment(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

/// Turtle string literal with the characters Turtle requires escaped.
fn string_literal(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn double(v: f64) -> String {
    // Rust's Display never uses an exponent and always round-trips; both
    // forms it prints ("2", "0.25") are valid xsd:double lexical forms.
    format!("\"{v}\"^^xsd:double")
}

/// IRIs of one map's instances.
struct Iris {
    base: String,
}

impl Iris {
    fn new(map: &Map) -> Iris {
        Iris {
            base: format!("{ID_BASE}{}/", segment(map.name())),
        }
    }
    fn node(&self, id: &str) -> String {
        format!("<{}node/{}>", self.base, segment(id))
    }
    fn edge(&self, o: &str, d: &str) -> String {
        format!("<{}edge/{}/{}>", self.base, segment(o), segment(d))
    }
    fn zone(&self, id: &str) -> String {
        format!("<{}zone/{}>", self.base, segment(id))
    }
    fn robot(&self, id: &str) -> String {
        format!("<{}robot/{}>", self.base, segment(id))
    }
    fn obs(&self, robot: &str, seq: u64) -> String {
        format!("<{}obs/{}/{seq}>", self.base, segment(robot))
    }
}

/// The map (nodes, edges, zones) and every stored observation as Turtle
/// instance data of the knowmesh ontology (the schema itself is
/// [`SCHEMA_TTL`]). Edges and nodes that only the store knows (observed on
/// another map version) are included with their ids, so no observation
/// dangles.
pub fn to_turtle(map: &Map, store: &Store) -> String {
    let iris = Iris::new(map);
    let mut t = String::with_capacity(4096 + store.len() * 400);
    let _ = writeln!(t, "@prefix km: <{NS}> .");
    t.push_str("@prefix rdfs: <http://www.w3.org/2000/01/rdf-schema#> .\n");
    t.push_str("@prefix xsd: <http://www.w3.org/2001/XMLSchema#> .\n\n");

    let mut zones: BTreeSet<&str> = map.zones().iter().map(|z| z.id.as_str()).collect();
    for n in map.nodes() {
        let class = match n.kind {
            NodeKind::Port => "km:Port",
            NodeKind::Charger => "km:Charger",
            NodeKind::Junction => "km:Junction",
        };
        let _ = write!(
            t,
            "{} a {class} ; rdfs:label {} ; km:x {} ; km:y {}",
            iris.node(&n.id),
            string_literal(&n.id),
            double(n.x),
            double(n.y)
        );
        if let Some(z) = &n.zone {
            zones.insert(z);
            let _ = write!(t, " ; km:inZone {}", iris.zone(z));
        }
        t.push_str(" .\n");
    }
    for e in 0..map.edge_count() as u32 {
        let (o, d) = map.edge_ids(e);
        let _ = write!(
            t,
            "{} a km:Edge ; km:origin {} ; km:destination {} ; km:length {}",
            iris.edge(o, d),
            iris.node(o),
            iris.node(d),
            double(map.edge(e).length)
        );
        if let Some(z) = map.edge_zone(e) {
            zones.insert(z);
            let _ = write!(t, " ; km:inZone {}", iris.zone(z));
        }
        t.push_str(" .\n");
    }
    for z in &zones {
        let _ = writeln!(
            t,
            "{} a km:Zone ; rdfs:label {} .",
            iris.zone(z),
            string_literal(z)
        );
    }

    let mut extra_nodes = BTreeSet::new();
    for obs in store.newest_per_edge() {
        if map.edge_idx(&obs.origin, &obs.dest).is_some() {
            continue;
        }
        let _ = writeln!(
            t,
            "{} a km:Edge ; km:origin {} ; km:destination {} .",
            iris.edge(&obs.origin, &obs.dest),
            iris.node(&obs.origin),
            iris.node(&obs.dest)
        );
        for n in [obs.origin, obs.dest] {
            if map.node_idx(&n).is_none() {
                extra_nodes.insert(n);
            }
        }
    }
    for n in &extra_nodes {
        let _ = writeln!(
            t,
            "{} a km:Node ; rdfs:label {} .",
            iris.node(n),
            string_literal(n)
        );
    }
    for r in store.robots() {
        let _ = writeln!(
            t,
            "{} a km:Robot ; rdfs:label {} .",
            iris.robot(&r),
            string_literal(&r)
        );
    }
    for o in store.iter() {
        let _ = writeln!(
            t,
            "{} a km:Observation ; km:ofEdge {} ; km:byRobot {} ; km:seq {} ; km:startedAt {} ; km:finishedAt {} ; km:timeStamped {} ; km:tt {} ; km:held {} .",
            iris.obs(&o.robot, o.seq),
            iris.edge(&o.origin, &o.dest),
            iris.robot(&o.robot),
            o.seq,
            o.started_at,
            o.finished_at,
            o.finished_at,
            double(o.travel_time_s),
            double(o.held_s)
        );
    }
    t
}

/// What kind of query this is, by its canonical serialization's first keyword.
fn query_kind(q: &Query) -> &'static str {
    let text = q.to_string();
    let mut words = text.split_whitespace();
    let mut first = words.next().unwrap_or("");
    if first.eq_ignore_ascii_case("BASE") {
        words.next();
        first = words.next().unwrap_or("");
    }
    match first.to_ascii_uppercase().as_str() {
        "SELECT" => "SELECT",
        "CONSTRUCT" => "a CONSTRUCT query",
        "ASK" => "an ASK query",
        "DESCRIBE" => "a DESCRIBE query",
        _ => "an unknown kind of query",
    }
}

fn parse_select(query: &str) -> Result<Query, RdfError> {
    let q = match Query::parse(query, None) {
        Ok(q) => q,
        Err(e) => {
            if Update::parse(query, None).is_ok() {
                return Err(RdfError::NotSelect { kind: "an update" });
            }
            return Err(RdfError::Syntax(e.to_string()));
        }
    };
    match query_kind(&q) {
        "SELECT" => Ok(q),
        kind => Err(RdfError::NotSelect { kind }),
    }
}

/// The schema, the map and the store's observations in a fresh in-memory
/// oxigraph store.
pub fn load(map: &Map, store: &Store) -> Result<oxigraph::store::Store, RdfError> {
    let graph = oxigraph::store::Store::new().map_err(|e| RdfError::Load(e.to_string()))?;
    graph
        .load_from_reader(RdfFormat::Turtle, SCHEMA_TTL.as_bytes())
        .map_err(|e| RdfError::Load(format!("schema: {e}")))?;
    graph
        .load_from_reader(RdfFormat::Turtle, to_turtle(map, store).as_bytes())
        .map_err(|e| RdfError::Load(format!("instance data: {e}")))?;
    Ok(graph)
}

fn run(
    map: &Map,
    store: &Store,
    query: &str,
) -> Result<oxigraph::sparql::QuerySolutionIter, RdfError> {
    let q = parse_select(query)?;
    let graph = load(map, store)?;
    match graph.query(q) {
        Ok(QueryResults::Solutions(s)) => Ok(s),
        Ok(_) => Err(RdfError::NotSelect {
            kind: "not a SELECT query",
        }),
        Err(e) => Err(RdfError::Evaluation(e.to_string())),
    }
}

/// Runs a SPARQL SELECT over the schema, the map and the store, and returns
/// at most `max_rows` rows as SPARQL 1.1 Query Results JSON, with one extra
/// top-level member, `"truncated"`, true when rows beyond `max_rows` were
/// left out (standard parsers ignore it). Anything but SELECT (updates,
/// CONSTRUCT, ASK, DESCRIBE) is refused with [`RdfError::NotSelect`].
pub fn sparql_select(
    map: &Map,
    store: &Store,
    query: &str,
    max_rows: usize,
) -> Result<String, RdfError> {
    let solutions = run(map, store, query)?;
    let eval = |e: &dyn std::fmt::Display| RdfError::Evaluation(e.to_string());
    let mut ser = QueryResultsSerializer::from_format(QueryResultsFormat::Json)
        .serialize_solutions_to_writer(Vec::new(), solutions.variables().to_vec())
        .map_err(|e| eval(&e))?;
    let mut truncated = false;
    for (i, solution) in solutions.enumerate() {
        let solution = solution.map_err(|e| eval(&e))?;
        if i >= max_rows {
            truncated = true;
            break;
        }
        ser.serialize(&solution).map_err(|e| eval(&e))?;
    }
    let bytes = ser.finish().map_err(|e| eval(&e))?;
    let mut json = String::from_utf8(bytes).map_err(|e| eval(&e))?;
    // The serializer always writes one JSON object: add our member first
    // (sparesults' own reader miscounts rows when it follows "results").
    if json.starts_with('{') {
        json.insert_str(1, &format!("\"truncated\":{truncated},"));
    }
    Ok(json)
}

/// A SELECT's rows as `(variable, value)` pairs in the query's variable
/// order (unbound variables left out); values are IRIs without brackets,
/// literals' lexical forms, blank nodes' ids. At most `max_rows` rows.
pub fn select_rows(
    map: &Map,
    store: &Store,
    query: &str,
    max_rows: usize,
) -> Result<Vec<Vec<(String, String)>>, RdfError> {
    let solutions = run(map, store, query)?;
    let vars = solutions.variables().to_vec();
    let mut rows = Vec::new();
    for solution in solutions.take(max_rows) {
        let solution = solution.map_err(|e| RdfError::Evaluation(e.to_string()))?;
        let row = vars
            .iter()
            .filter_map(|v| {
                let value = match solution.get(v)? {
                    Term::NamedNode(n) => n.as_str().to_string(),
                    Term::BlankNode(b) => b.as_str().to_string(),
                    Term::Literal(l) => l.value().to_string(),
                    #[allow(unreachable_patterns)]
                    other => other.to_string(),
                };
                Some((v.as_str().to_string(), value))
            })
            .collect();
        rows.push(row);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests;
