use std::collections::{BTreeSet, HashSet};

use oxigraph::io::RdfParser;
use oxigraph::model::{NamedNodeRef, Quad, Subject, Term};
use proptest::prelude::*;

use super::*;
use ontology::map::{EdgeSpec, Node, ZoneSpec};
use ontology::{Observation, NS_PER_S};
use store::{Query, Retention};

const RDFS_LABEL: &str = "http://www.w3.org/2000/01/rdf-schema#label";
const RDFS_COMMENT: &str = "http://www.w3.org/2000/01/rdf-schema#comment";
const RDF_TYPE: &str = "http://www.w3.org/1999/02/22-rdf-syntax-ns#type";

fn parse(turtle: &str) -> Vec<Quad> {
    RdfParser::from_format(RdfFormat::Turtle)
        .for_slice(turtle.as_bytes())
        .collect::<Result<Vec<_>, _>>()
        .unwrap_or_else(|e| panic!("does not parse: {e}\n{turtle}"))
}

fn test_map() -> Map {
    let node = |id: &str, x: f64, kind, zone: Option<&str>| Node {
        id: id.into(),
        x,
        y: 1.5,
        kind,
        zone: zone.map(Into::into),
        region: None,
    };
    let edge = |o: &str, d: &str, zone: Option<&str>, bidirectional| EdgeSpec {
        origin: o.into(),
        dest: d.into(),
        length: None,
        zone: zone.map(Into::into),
        speed_limit: None,
        bidirectional,
    };
    Map::new(
        "test map",
        "test",
        vec![
            node("a", 0.0, NodeKind::Port, Some("z1")),
            node("b", 4.0, NodeKind::Junction, None),
            node("c", 8.0, NodeKind::Charger, None),
            node("d", 8.0e-7, NodeKind::Port, None),
        ],
        vec![
            edge("a", "b", Some("z2"), true),
            edge("b", "c", None, false),
            edge("c", "d", None, true),
            edge("d", "a", None, true),
        ],
    )
    .unwrap()
    .with_zones(
        "test",
        vec![
            ZoneSpec {
                id: "z1".into(),
                roughness: Some(1.2),
            },
            ZoneSpec {
                id: "z3".into(),
                roughness: None,
            },
        ],
    )
    .unwrap()
}

fn obs(robot: &str, seq: u64, o: &str, d: &str, finished_s: u64) -> Observation {
    let finished_at = finished_s * NS_PER_S;
    Observation {
        robot: robot.into(),
        seq,
        origin: o.into(),
        dest: d.into(),
        started_at: finished_at - NS_PER_S / 4,
        finished_at,
        travel_time_s: 0.25,
        held_s: 0.0,
    }
}

#[test]
fn schema_parses_and_documents_every_term() {
    let quads = parse(SCHEMA_TTL);
    let subjects: BTreeSet<String> = quads
        .iter()
        .filter_map(|q| match &q.subject {
            Subject::NamedNode(n) if n.as_str().starts_with(NS) => Some(n.as_str().to_string()),
            _ => None,
        })
        .collect();
    for term in [
        "Node",
        "Edge",
        "Port",
        "Charger",
        "Junction",
        "Zone",
        "Robot",
        "Observation",
        "origin",
        "destination",
        "inZone",
        "ofEdge",
        "byRobot",
        "tt",
        "timeStamped",
        "startedAt",
        "finishedAt",
        "seq",
        "x",
        "y",
        "length",
    ] {
        assert!(
            subjects.contains(&format!("{NS}{term}")),
            "km:{term} not declared"
        );
    }
    for s in &subjects {
        for p in [RDFS_LABEL, RDFS_COMMENT, RDF_TYPE] {
            assert!(
                quads.iter().any(
                    |q| matches!(&q.subject, Subject::NamedNode(n) if n.as_str() == s)
                        && q.predicate.as_str() == p
                ),
                "{s} has no {p}"
            );
        }
    }
}

#[test]
fn turtle_export_reparses_with_expected_triples() {
    let map = test_map();
    let mut store = Store::in_memory(Retention::default());
    store.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    store.insert(obs("r1", 2, "b", "c", 20)).unwrap();
    store.insert(obs("r2", 1, "a", "b", 12)).unwrap();
    // An edge the map does not have, between a known and an unknown node.
    store.insert(obs("r2", 2, "a", "zz", 30)).unwrap();
    let quads = parse(&to_turtle(&map, &store));

    let nodes = map.node_count();
    let node_zones = map.nodes().iter().filter(|n| n.zone.is_some()).count();
    let edge_zones = (0..map.edge_count() as u32)
        .filter(|&e| map.edge_zone(e).is_some())
        .count();
    let zones = 3; // z1 (declared, used), z2 (used by edges), z3 (declared only)
    let robots = 2;
    let extra_edges = 1;
    let extra_nodes = 1;
    // Nodes: type, label, x, y (+ zone).
    let expected = nodes * 4
        + node_zones
        + map.edge_count() * 4
        + edge_zones
        + zones * 2
        + extra_edges * 3
        + extra_nodes * 2
        + robots * 2
        + store.len() * 9; // type, edge, robot, seq, started, finished, stamped, tt, held
    assert_eq!(quads.len(), expected);

    let typed = |class: &str| {
        quads
            .iter()
            .filter(|q| q.predicate.as_str() == RDF_TYPE && matches!(&q.object, Term::NamedNode(n) if n.as_str() == format!("{NS}{class}")))
            .count()
    };
    assert_eq!(typed("Port"), 2);
    assert_eq!(typed("Charger"), 1);
    assert_eq!(typed("Junction"), 1);
    assert_eq!(typed("Node"), 1);
    assert_eq!(typed("Edge"), map.edge_count() + 1);
    assert_eq!(typed("Zone"), 3);
    assert_eq!(typed("Robot"), 2);
    assert_eq!(typed("Observation"), 4);
    // The map name is not key-safe; its IRI segment is percent-encoded.
    let obs_iri = NamedNodeRef::new("https://knowmesh.dev/id/test%20map/obs/r1/2").unwrap();
    assert!(quads
        .iter()
        .any(|q| q.subject == Subject::NamedNode(obs_iri.into_owned())));
}

#[test]
fn refuses_everything_but_select() {
    let map = test_map();
    let store = Store::in_memory(Retention::default());
    let cases = [
        ("INSERT DATA { <http://x> <http://y> <http://z> }", "update"),
        ("DELETE WHERE { ?s ?p ?o }", "update"),
        ("CONSTRUCT WHERE { ?s ?p ?o }", "CONSTRUCT"),
        ("ASK { ?s ?p ?o }", "ASK"),
        ("DESCRIBE <http://x>", "DESCRIBE"),
        (
            "BASE <http://example.com/> CONSTRUCT { ?s ?p ?o } WHERE { ?s ?p ?o }",
            "CONSTRUCT",
        ),
    ];
    for (q, kind) in cases {
        let err = sparql_select(&map, &store, q, 10).unwrap_err();
        assert!(matches!(err, RdfError::NotSelect { .. }), "{q}: {err}");
        assert!(err.to_string().contains(kind), "{q}: {err}");
        assert!(err.to_string().contains("only SELECT"), "{err}");
    }
    let err = sparql_select(&map, &store, "SELEKT ?x WHERE {}", 10).unwrap_err();
    assert!(matches!(err, RdfError::Syntax(_)), "{err}");
    // BASE before SELECT is still a SELECT.
    sparql_select(
        &map,
        &store,
        "BASE <http://example.com/> SELECT ?s WHERE { ?s ?p ?o }",
        1,
    )
    .unwrap();
}

#[test]
fn caps_rows_and_says_so() {
    let map = test_map();
    let mut store = Store::in_memory(Retention::default());
    for seq in 1..=5 {
        store.insert(obs("r1", seq, "a", "b", 10 + seq)).unwrap();
    }
    let q = "PREFIX km: <https://knowmesh.dev/ontology#> SELECT ?o ?tt WHERE { ?o a km:Observation ; km:tt ?tt } ORDER BY ?o";
    let capped: serde_json::Value =
        serde_json::from_str(&sparql_select(&map, &store, q, 3).unwrap()).unwrap();
    assert_eq!(capped["head"]["vars"], serde_json::json!(["o", "tt"]));
    assert_eq!(capped["results"]["bindings"].as_array().unwrap().len(), 3);
    assert_eq!(capped["truncated"], true);
    let first = &capped["results"]["bindings"][0];
    assert_eq!(first["o"]["type"], "uri");
    assert_eq!(
        first["tt"]["datatype"],
        "http://www.w3.org/2001/XMLSchema#double"
    );
    let all: serde_json::Value =
        serde_json::from_str(&sparql_select(&map, &store, q, 5).unwrap()).unwrap();
    assert_eq!(all["results"]["bindings"].as_array().unwrap().len(), 5);
    assert_eq!(all["truncated"], false);
    // The JSON is still standard SPARQL results for a standard parser.
    let json = sparql_select(&map, &store, q, 3).unwrap();
    let parsed = oxigraph::sparql::QueryResults::read(
        std::io::Cursor::new(json.into_bytes()),
        QueryResultsFormat::Json,
    )
    .unwrap();
    let QueryResults::Solutions(s) = parsed else {
        panic!("not solutions")
    };
    assert_eq!(s.count(), 3);
    assert_eq!(select_rows(&map, &store, q, 2).unwrap().len(), 2);
}

fn sparql_for(q: &Query) -> String {
    let mut filters = String::new();
    if let Some(s) = q.since {
        filters.push_str(&format!("FILTER(?t >= {s}) "));
    }
    if let Some(u) = q.until {
        filters.push_str(&format!("FILTER(?t <= {u}) "));
    }
    let bind = |var: &str, v: &Option<String>| {
        v.as_ref()
            .map(|x| format!("FILTER(?{var} = \"{x}\") "))
            .unwrap_or_default()
    };
    format!(
        "PREFIX km: <https://knowmesh.dev/ontology#> PREFIX rdfs: <http://www.w3.org/2000/01/rdf-schema#>
         SELECT ?robot ?seq WHERE {{
           ?obs km:ofEdge ?e ; km:byRobot ?r ; km:seq ?seq ; km:finishedAt ?t .
           ?r rdfs:label ?robot . ?e km:origin ?on ; km:destination ?dn .
           ?on rdfs:label ?origin . ?dn rdfs:label ?dest .
           {filters} {} {} {}
         }}",
        bind("origin", &q.origin),
        bind("dest", &q.dest),
        bind("robot", &q.robot)
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn sparql_agrees_with_typed_queries(
        all in proptest::collection::vec(("r[1-3]", 1u64..20, 0usize..6, 1u64..60), 0..40),
        since in proptest::option::of(1u64..60),
        until in proptest::option::of(1u64..60),
        edge in 0usize..6,
        robot in proptest::option::of("r[1-3]"),
        any_edge in any::<bool>(),
    ) {
        let map = test_map();
        let edges: Vec<(String, String)> = (0..map.edge_count() as u32)
            .map(|e| { let (o, d) = map.edge_ids(e); (o.to_string(), d.to_string()) })
            .collect();
        let mut store = Store::in_memory(Retention::unbounded());
        for (r, seq, e, t) in &all {
            let (o, d) = &edges[e % edges.len()];
            store.insert(obs(r, *seq, o, d, *t)).unwrap();
        }
        let (o, d) = &edges[edge % edges.len()];
        let q = Query {
            origin: (!any_edge).then(|| o.clone()),
            dest: (!any_edge).then(|| d.clone()),
            since: since.map(|s| s * NS_PER_S),
            until: until.map(|u| u * NS_PER_S),
            robot,
            limit_per_edge: None,
        };
        let typed: HashSet<(String, u64)> = store.query(&q).into_iter().map(|o| (o.robot, o.seq)).collect();
        let rows = select_rows(&map, &store, &sparql_for(&q), usize::MAX).unwrap();
        let from_sparql: HashSet<(String, u64)> = rows
            .into_iter()
            .map(|row| (row[0].1.clone(), row[1].1.parse::<u64>().unwrap()))
            .collect();
        prop_assert_eq!(typed, from_sparql);
    }
}

/// A held pass's held time is in the graph, and SPARQL reads what the floor
/// took from it (`km:tt - km:held`).
#[test]
fn a_held_pass_says_how_long_it_was_held() {
    let map = test_map();
    let mut store = Store::in_memory(Retention::default());
    store.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    let mut held = obs("r1", 2, "a", "b", 30);
    held.travel_time_s = 4.0;
    held.held_s = 2.5;
    store.insert(held.clone()).unwrap();
    let q = "PREFIX km: <https://knowmesh.dev/ontology#> \
             SELECT ?seq ((?tt - ?h) AS ?driving) WHERE { ?o km:seq ?seq ; km:tt ?tt ; km:held ?h } ORDER BY ?seq";
    let rows = select_rows(&map, &store, q, 10).unwrap();
    let text = format!("{rows:?}");
    assert_eq!(rows.len(), 2, "{text}");
    let plain = obs("r1", 1, "a", "b", 10).travel_time_s;
    let r: serde_json::Value =
        serde_json::from_str(&sparql_select(&map, &store, q, 10).unwrap()).unwrap();
    let driving: Vec<f64> = r["results"]["bindings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["driving"]["value"].as_str().unwrap().parse().unwrap())
        .collect();
    assert_eq!(driving, vec![plain, 1.5], "{text}");
}
