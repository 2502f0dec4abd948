//! Tests of maps: validation, the three sources, export round trips, and the
//! properties the built-in maps promise.

use std::collections::{BinaryHeap, HashSet};
use std::path::PathBuf;

use proptest::prelude::*;

use super::*;

// ---- helpers ----------------------------------------------------------------

fn node(id: &str, x: f64, y: f64, kind: NodeKind) -> Node {
    Node {
        id: id.into(),
        x,
        y,
        kind,
        zone: None,
        region: None,
    }
}

fn edge(o: &str, d: &str, bidirectional: bool) -> EdgeSpec {
    EdgeSpec {
        origin: o.into(),
        dest: d.into(),
        length: None,
        zone: None,
        speed_limit: None,
        bidirectional,
    }
}

/// Two ports and a junction in a triangle of two-way corridors.
fn triangle() -> (Vec<Node>, Vec<EdgeSpec>) {
    (
        vec![
            node("p1", 0.0, 0.0, NodeKind::Port),
            node("p2", 4.0, 0.0, NodeKind::Port),
            node("j1", 2.0, 2.0, NodeKind::Junction),
        ],
        vec![
            edge("p1", "p2", true),
            edge("p1", "j1", true),
            edge("j1", "p2", true),
        ],
    )
}

fn invalid(r: Result<Map, MapError>) -> (String, String, String) {
    match r {
        Err(MapError::Invalid { file, what, reason }) => (file, what, reason),
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

fn parse_err(r: Result<Map, MapError>) -> String {
    match r {
        Err(e @ MapError::Parse { .. }) => e.to_string(),
        other => panic!("expected a Parse error, got {other:?}"),
    }
}

#[derive(PartialEq)]
struct Item(f64, NodeIdx);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        o.0.total_cmp(&self.0)
    }
}

/// Cheapest path from `a` to `b` avoiding `removed` edges: (cost, edges).
fn shortest(
    map: &Map,
    a: NodeIdx,
    b: NodeIdx,
    removed: &HashSet<EdgeIdx>,
    cost: &dyn Fn(EdgeIdx) -> f64,
) -> Option<(f64, Vec<EdgeIdx>)> {
    let n = map.node_count();
    let mut dist = vec![f64::INFINITY; n];
    let mut prev: Vec<Option<EdgeIdx>> = vec![None; n];
    let mut heap = BinaryHeap::new();
    dist[a as usize] = 0.0;
    heap.push(Item(0.0, a));
    while let Some(Item(d, u)) = heap.pop() {
        if d > dist[u as usize] {
            continue;
        }
        for &e in map.out_edges(u) {
            if removed.contains(&e) {
                continue;
            }
            let v = map.edge(e).dest;
            let nd = d + cost(e);
            if nd < dist[v as usize] {
                dist[v as usize] = nd;
                prev[v as usize] = Some(e);
                heap.push(Item(nd, v));
            }
        }
    }
    if !dist[b as usize].is_finite() {
        return None;
    }
    let mut path = Vec::new();
    let mut at = b;
    while at != a {
        let e = prev[at as usize]?;
        path.push(e);
        at = map.edge(e).origin;
    }
    path.reverse();
    Some((dist[b as usize], path))
}

fn port_pairs(map: &Map) -> Vec<(NodeIdx, NodeIdx)> {
    let ports = map.ports();
    ports
        .iter()
        .flat_map(|&a| ports.iter().filter(move |&&b| b != a).map(move |&b| (a, b)))
        .collect()
}

fn nav2_file(name: &str) -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/nav2/"
    ))
    .join(name)
}

// ---- Map::new validation ------------------------------------------------------

#[test]
fn builds_a_valid_map_with_euclidean_lengths() {
    let (nodes, edges) = triangle();
    let map = Map::new("t", "test", nodes, edges).unwrap();
    assert_eq!((map.node_count(), map.edge_count()), (3, 6));
    let e = map.edge_idx("p1", "j1").unwrap();
    assert!((map.edge(e).length - 8f64.sqrt()).abs() < 1e-12);
    assert_eq!(map.edge_ids(e), ("p1", "j1"));
    assert_eq!(map.ports().len(), 2);
    assert_eq!(map.bounds(), (0.0, 0.0, 4.0, 2.0));
}

#[test]
fn refuses_an_empty_map() {
    let (_, what, reason) = invalid(Map::new("e", "empty.toml", vec![], vec![]));
    assert_eq!(what, "map");
    assert!(reason.contains("no nodes"), "{reason}");
}

#[test]
fn refuses_duplicate_node_ids() {
    let (mut nodes, edges) = triangle();
    nodes.push(node("j1", 9.0, 9.0, NodeKind::Junction));
    let (file, what, reason) = invalid(Map::new("t", "dup.toml", nodes, edges));
    assert_eq!(file, "dup.toml");
    assert!(what.contains("\"j1\""), "{what}");
    assert!(reason.contains("duplicate node id"), "{reason}");
}

#[test]
fn refuses_an_edge_to_a_missing_node() {
    let (nodes, mut edges) = triangle();
    edges.push(edge("j1", "ghost", false));
    let (_, what, reason) = invalid(Map::new("t", "test", nodes, edges));
    assert_eq!(what, "edge j1->ghost");
    assert!(
        reason.contains("destination node \"ghost\" does not exist"),
        "{reason}"
    );
    let (nodes, mut edges) = triangle();
    edges.push(edge("ghost", "j1", false));
    let (_, _, reason) = invalid(Map::new("t", "test", nodes, edges));
    assert!(reason.contains("origin node \"ghost\""), "{reason}");
}

#[test]
fn refuses_unsafe_ids_and_suggests_a_safe_one() {
    let (mut nodes, edges) = triangle();
    nodes[2].id = "dock 3/a".into();
    let (_, what, reason) = invalid(Map::new("t", "test", nodes, edges));
    assert!(what.contains("dock 3/a"), "{what}");
    assert!(
        reason.contains("unsafe id") && reason.contains("\"dock_3_a\""),
        "{reason}"
    );

    let (mut nodes, edges) = triangle();
    nodes[0].zone = Some("wet floor".into());
    let (_, what, reason) = invalid(Map::new("t", "test", nodes, edges));
    assert!(what.contains("zone of node \"p1\""), "{what}");
    assert!(reason.contains("\"wet_floor\""), "{reason}");

    let (mut nodes, edges) = triangle();
    nodes[0].region = Some("".into());
    let (_, what, _) = invalid(Map::new("t", "test", nodes, edges));
    assert!(what.contains("region of node \"p1\""), "{what}");

    let (nodes, mut edges) = triangle();
    edges[0].zone = Some("a*b".into());
    let (_, what, _) = invalid(Map::new("t", "test", nodes, edges));
    assert!(what.contains("zone of edge p1->p2"), "{what}");
}

#[test]
fn refuses_non_positive_or_non_finite_lengths() {
    for bad in [-1.0, 0.0, f64::NAN, f64::INFINITY] {
        let (nodes, mut edges) = triangle();
        edges[1].length = Some(bad);
        let (_, what, reason) = invalid(Map::new("t", "test", nodes, edges));
        assert_eq!(what, "edge p1->j1");
        assert!(
            reason.contains("not finite and positive"),
            "{bad}: {reason}"
        );
    }
}

#[test]
fn refuses_positions_that_are_not_finite() {
    // TOML can spell them.
    let text = "nodes = [ { id = \"a\", x = nan, y = 0.0 }, { id = \"b\", x = 1.0, y = inf } ]\n";
    let (_, what, reason) = invalid(format::parse_toml(text, "nan.toml", "n"));
    assert_eq!(what, "node \"a\"");
    assert!(reason.contains("not finite"), "{reason}");
}

#[test]
fn refuses_coinciding_nodes_without_a_length() {
    let (mut nodes, edges) = triangle();
    nodes[2].x = 0.0;
    nodes[2].y = 0.0;
    let (_, _, reason) = invalid(Map::new("t", "test", nodes, edges));
    assert!(reason.contains("coincide"), "{reason}");
}

#[test]
fn keeps_a_self_loop_only_with_a_length() {
    let (nodes, mut edges) = triangle();
    edges.push(edge("j1", "j1", true));
    let (_, _, reason) = invalid(Map::new("t", "test", nodes.clone(), edges.clone()));
    assert!(reason.contains("self-loop"), "{reason}");
    edges.last_mut().unwrap().length = Some(2.0);
    let map = Map::new("t", "test", nodes, edges).unwrap();
    // One directed edge, even when written bidirectional.
    assert_eq!(map.edge_count(), 7);
    assert!(map.edge_idx("j1", "j1").is_some());
}

#[test]
fn refuses_duplicate_edges() {
    let (nodes, mut edges) = triangle();
    edges.push(edge("p2", "p1", false));
    let (_, what, reason) = invalid(Map::new("t", "test", nodes, edges));
    assert_eq!(what, "edge p2->p1");
    assert!(reason.contains("duplicate edge"), "{reason}");
}

#[test]
fn refuses_bad_speed_limits() {
    for bad in [0.0, -0.5, f64::NAN] {
        let (nodes, mut edges) = triangle();
        edges[0].speed_limit = Some(bad);
        let (_, _, reason) = invalid(Map::new("t", "test", nodes, edges));
        assert!(reason.contains("speed limit"), "{reason}");
    }
}

#[test]
fn refuses_an_unreachable_port() {
    // p3 can be reached but cannot get back: tasks from it would be impossible.
    let (mut nodes, mut edges) = triangle();
    nodes.push(node("p3", 6.0, 0.0, NodeKind::Port));
    edges.push(edge("p2", "p3", false));
    let (file, what, reason) = invalid(Map::new("t", "oneway.toml", nodes, edges));
    assert_eq!(file, "oneway.toml");
    assert_eq!(what, "port \"p3\"");
    assert!(reason.contains("no path from it to \"p1\""), "{reason}");

    let (mut nodes, edges) = triangle();
    nodes.push(node("p4", 6.0, 0.0, NodeKind::Port));
    let (_, what, reason) = invalid(Map::new("t", "island.toml", nodes, edges));
    assert_eq!(what, "port \"p4\"");
    assert!(reason.contains("no path from \"p1\" to it"), "{reason}");
}

#[test]
fn an_unreachable_junction_is_fine_when_ports_are_connected() {
    let (mut nodes, mut edges) = triangle();
    nodes.push(node("dead_end", 6.0, 0.0, NodeKind::Junction));
    edges.push(edge("p2", "dead_end", false));
    assert!(Map::new("t", "test", nodes, edges).is_ok());
}

#[test]
fn a_map_without_ports_must_be_strongly_connected() {
    let nodes = vec![
        node("a", 0.0, 0.0, NodeKind::Junction),
        node("b", 1.0, 0.0, NodeKind::Junction),
    ];
    let (_, what, reason) = invalid(Map::new(
        "t",
        "test",
        nodes.clone(),
        vec![edge("a", "b", false)],
    ));
    assert_eq!(what, "node \"b\"");
    assert!(
        reason.contains("unreachable") && reason.contains("no ports"),
        "{reason}"
    );
    assert!(Map::new("t", "test", nodes, vec![edge("a", "b", true)]).is_ok());
}

#[test]
fn refuses_bad_zones() {
    let (nodes, edges) = triangle();
    let map = Map::new("t", "test", nodes, edges).unwrap();
    let z = |id: &str, r: Option<f64>| ZoneSpec {
        id: id.into(),
        roughness: r,
    };
    let (_, what, reason) = invalid(
        map.clone()
            .with_zones("z.toml", vec![z("wet", None), z("wet", Some(1.2))]),
    );
    assert_eq!(what, "zone \"wet\"");
    assert!(reason.contains("duplicate zone"), "{reason}");
    let (_, _, reason) = invalid(map.clone().with_zones("z.toml", vec![z("wet", Some(0.9))]));
    assert!(reason.contains(">= 1"), "{reason}");
    let (_, _, reason) = invalid(map.clone().with_zones("z.toml", vec![z("we t", None)]));
    assert!(reason.contains("unsafe id"), "{reason}");
    let map = map.with_zones("z.toml", vec![z("wet", Some(1.5))]).unwrap();
    assert_eq!(map.zone("wet").and_then(|z| z.roughness), Some(1.5));
}

#[test]
fn edge_zone_falls_back_to_the_origin_nodes_zone() {
    let (mut nodes, mut edges) = triangle();
    nodes[0].zone = Some("dock".into());
    edges[0].zone = Some("wet".into());
    let map = Map::new("t", "test", nodes, edges).unwrap();
    assert_eq!(
        map.edge_zone(map.edge_idx("p1", "p2").unwrap()),
        Some("wet")
    );
    assert_eq!(
        map.edge_zone(map.edge_idx("p1", "j1").unwrap()),
        Some("dock")
    );
    assert_eq!(map.edge_zone(map.edge_idx("j1", "p2").unwrap()), None);
}

// ---- own format ---------------------------------------------------------------

const TINY_TOML: &str = r#"
name = "tiny"
zones = [ { id = "wet", roughness = 1.5 } ]

[[nodes]]
id = "p1"
x = 0
y = 0
kind = "port"

[[nodes]]
id = "p2"
x = 4.0
y = 0.0
kind = "port"
region = "west"

[[nodes]]
id = "j1"
x = 2.0
y = 2.0
zone = "dock"

[[edges]]
origin = "p1"
dest = "p2"
bidirectional = true
zone = "wet"

[[edges]]
origin = "p1"
dest = "j1"
length = 3.5
speed_limit = 0.3

[[edges]]
origin = "j1"
dest = "p2"
bidirectional = true

[[edges]]
origin = "p2"
dest = "p1"
length = 10.0
"#;

#[test]
fn reads_the_toml_table_form() {
    let err = format::parse_toml(TINY_TOML, "tiny.toml", "stem");
    // The last edge duplicates p2->p1 from the bidirectional first one.
    let (file, what, _) = invalid(err);
    assert_eq!((file.as_str(), what.as_str()), ("tiny.toml", "edge p2->p1"));

    let text = TINY_TOML.rsplit_once("[[edges]]").unwrap().0;
    let map = format::parse_toml(text, "tiny.toml", "stem").unwrap();
    assert_eq!(map.name(), "tiny");
    assert_eq!((map.node_count(), map.edge_count()), (3, 5));
    let e = map.edge(map.edge_idx("p1", "j1").unwrap());
    assert_eq!((e.length, e.speed_limit), (3.5, Some(0.3)));
    assert_eq!(
        map.edge(map.edge_idx("p2", "p1").unwrap()).zone.as_deref(),
        Some("wet")
    );
    assert_eq!(
        map.node(map.node_idx("j1").unwrap()).zone.as_deref(),
        Some("dock")
    );
    assert_eq!(map.regions(), vec!["west"]);
    assert_eq!(
        map.zones(),
        &[ZoneSpec {
            id: "wet".into(),
            roughness: Some(1.5)
        }]
    );
}

#[test]
fn name_defaults_to_the_given_stem() {
    let text = "nodes = [ { id = \"a\", x = 0.0, y = 0.0 } ]\n";
    assert_eq!(format::parse_toml(text, "f.toml", "f").unwrap().name(), "f");
}

#[test]
fn toml_refuses_unknown_fields_naming_field_and_line() {
    let text =
        "name = \"x\"\nnodes = [\n  { id = \"a\", x = 0.0, y = 0.0, colour = \"red\" },\n]\n";
    let msg = parse_err(format::parse_toml(text, "bad.toml", "bad"));
    assert!(msg.starts_with("bad.toml: line 3, column"), "{msg}");
    assert!(msg.contains("colour"), "{msg}");

    let msg = parse_err(format::parse_toml("nmae = \"x\"\n", "bad.toml", "bad"));
    assert!(msg.contains("nmae") && msg.contains("line 1"), "{msg}");

    let text = "edges = [ { origin = \"a\", dest = \"b\", lenght = 2.0 } ]\nnodes = []\n";
    let msg = parse_err(format::parse_toml(text, "bad.toml", "bad"));
    assert!(msg.contains("lenght"), "{msg}");
}

#[test]
fn toml_syntax_errors_give_line_and_column() {
    let text = "name = \"x\"\n\nnodes = [ { id = \"a\", x = , y = 0.0 } ]\n";
    let msg = parse_err(format::parse_toml(text, "syntax.toml", "s"));
    assert!(msg.starts_with("syntax.toml: line 3, column"), "{msg}");
}

#[test]
fn toml_refuses_an_unknown_node_kind() {
    let text = "nodes = [ { id = \"a\", x = 0.0, y = 0.0, kind = \"dock\" } ]\n";
    let msg = parse_err(format::parse_toml(text, "k.toml", "k"));
    assert!(msg.contains("dock") && msg.contains("port"), "{msg}");
}

#[test]
fn json_uses_the_same_schema() {
    let text = r#"{
  "name": "tiny",
  "zones": [{"id": "wet", "roughness": 1.5}],
  "nodes": [
    {"id": "p1", "x": 0, "y": 0, "kind": "port"},
    {"id": "p2", "x": 4, "y": 0, "kind": "port"},
    {"id": "j1", "x": 2, "y": 2}
  ],
  "edges": [
    {"origin": "p1", "dest": "p2", "bidirectional": true, "zone": "wet"},
    {"origin": "p1", "dest": "j1", "bidirectional": true},
    {"origin": "j1", "dest": "p2", "bidirectional": true}
  ]
}"#;
    let map = format::parse_json(text, "tiny.json", "stem").unwrap();
    let toml_text = r#"
name = "tiny"
zones = [ { id = "wet", roughness = 1.5 } ]
nodes = [
  { id = "p1", x = 0.0, y = 0.0, kind = "port" },
  { id = "p2", x = 4.0, y = 0.0, kind = "port" },
  { id = "j1", x = 2.0, y = 2.0 },
]
edges = [
  { origin = "p1", dest = "p2", bidirectional = true, zone = "wet" },
  { origin = "p1", dest = "j1", bidirectional = true },
  { origin = "j1", dest = "p2", bidirectional = true },
]
"#;
    assert_eq!(
        map,
        format::parse_toml(toml_text, "tiny.toml", "stem").unwrap()
    );
}

#[test]
fn json_refuses_unknown_fields_naming_field_and_line() {
    let text = "{\n  \"nodes\": [\n    {\"id\": \"a\", \"x\": 0, \"y\": 0, \"colour\": 1}\n  ]\n}";
    let msg = parse_err(format::parse_json(text, "bad.json", "bad"));
    assert!(msg.starts_with("bad.json: line 3, column"), "{msg}");
    assert!(msg.contains("colour"), "{msg}");
    let msg = parse_err(format::parse_json("{\"nodes\": [", "trunc.json", "t"));
    assert!(msg.contains("line 1"), "{msg}");
}

#[test]
fn validation_errors_from_files_name_the_file() {
    let text = "nodes = [ { id = \"a b\", x = 0.0, y = 0.0 } ]\n";
    let (file, what, reason) = invalid(format::parse_toml(text, "maps/x.toml", "x"));
    assert_eq!(file, "maps/x.toml");
    assert!(what.contains("\"a b\""));
    assert!(reason.contains("\"a_b\""), "{reason}");
}

// ---- Nav2 ---------------------------------------------------------------------

#[test]
fn loads_the_real_aws_graph() {
    let map = nav2::load_file(&nav2_file("aws_graph.geojson")).unwrap();
    assert_eq!(map.name(), "aws_graph");
    assert_eq!((map.node_count(), map.edge_count()), (40, 84));
    assert!(!map.has_ports());
    assert_eq!(map.ports().len(), 40);
    // Edge 40 runs from node 21 (1.0, 6.65) to node 20 (1.0, 3.65).
    let e = map.edge(map.edge_idx("n21", "n20").unwrap());
    assert!((e.length - 3.0).abs() < 1e-9, "{}", e.length);
    // Edge 112 is a self-loop from node 31 out to (-4, 0.65) and back.
    let l = map.edge(map.edge_idx("n31", "n31").unwrap()).length;
    assert!((l - 2.0 * 13f64.sqrt()).abs() < 1e-9, "{l}");
    // Edge 123 is a LineString written with MultiLineString nesting.
    assert!((map.edge(map.edge_idx("n20", "n4").unwrap()).length - 5.0).abs() < 1e-9);
    for e in map.edges() {
        if e.origin != e.dest {
            let straight = map.distance(e.origin, e.dest);
            assert!((e.length - straight).abs() < 1e-9);
        }
    }
}

#[test]
fn loads_the_real_depot_graph() {
    let map = load(nav2_file("depot_graph.geojson").to_str().unwrap()).unwrap();
    assert_eq!(map.name(), "depot_graph");
    assert_eq!((map.node_count(), map.edge_count()), (34, 78));
    // Nodes 6 and 33 sit on the same spot; both are kept, each with its edges.
    assert_eq!(
        map.distance(map.node_idx("n6").unwrap(), map.node_idx("n33").unwrap()),
        0.0
    );
    assert!(map.edge_idx("n33", "n4").is_some() && map.edge_idx("n6", "n4").is_some());
}

#[test]
fn a_json_feature_collection_is_read_as_nav2() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("aws.json");
    std::fs::copy(nav2_file("aws_graph.geojson"), &path).unwrap();
    let map = load(path.to_str().unwrap()).unwrap();
    assert_eq!((map.name(), map.edge_count()), ("aws", 84));
}

/// A Nav2 graph text from nodes `(id, x, y)` and edges `(startid, endid)`.
fn nav2_text(nodes: &[(u64, f64, f64)], edges: &[(u64, u64)]) -> String {
    let mut features: Vec<String> = nodes
        .iter()
        .map(|(id, x, y)| {
            format!(r#"{{"type":"Feature","properties":{{"id":{id}}},"geometry":{{"type":"Point","coordinates":[{x},{y}]}}}}"#)
        })
        .collect();
    for (k, (s, e)) in edges.iter().enumerate() {
        features.push(format!(
            r#"{{"type":"Feature","properties":{{"id":{},"startid":{s},"endid":{e}}},"geometry":null}}"#,
            100 + k
        ));
    }
    format!(
        "{{\"type\":\"FeatureCollection\",\"features\":[\n{}\n]}}",
        features.join(",\n")
    )
}

const SQUARE: [(u64, f64, f64); 3] = [(0, 0.0, 0.0), (1, 3.0, 0.0), (2, 3.0, 4.0)];
const RING: [(u64, u64); 3] = [(0, 1), (1, 2), (2, 0)];

#[test]
fn nav2_edges_without_geometry_are_straight() {
    let map = nav2::parse(&nav2_text(&SQUARE, &RING), "g.geojson", "g").unwrap();
    assert_eq!(map.edge(map.edge_idx("n2", "n0").unwrap()).length, 5.0);
    assert_eq!(map.edge_idx("n1", "n0"), None, "Nav2 edges are directed");
}

#[test]
fn nav2_refuses_an_edge_to_a_missing_node() {
    let (file, what, reason) = invalid(nav2::parse(
        &nav2_text(&SQUARE, &[(0, 1), (1, 7)]),
        "g.geojson",
        "g",
    ));
    assert_eq!(file, "g.geojson");
    assert_eq!(what, "feature #4 (id 101)");
    assert!(reason.contains("endid 7 is not a node"), "{reason}");
}

/// For the simulator; Nav2's rules keep the last (`nav2_rules_take_what_nav2_takes_and_say_so`).
#[test]
fn nav2_refuses_duplicate_node_ids() {
    let nodes = [(0, 0.0, 0.0), (1, 3.0, 0.0), (1, 3.0, 4.0)];
    let (_, what, reason) = invalid(nav2::parse(&nav2_text(&nodes, &[]), "g.geojson", "g"));
    assert_eq!(what, "feature #2 (id 1)");
    assert!(reason.contains("already used by feature #1"), "{reason}");
}

/// What Nav2's own test graph `error_codes.geojson` is made of: a one-way
/// edge into a dead end, and nodes without any edge.
fn dead_end_and_isolated() -> String {
    let nodes = [
        (1, 1.0, 0.0),
        (399, 399.0, 0.0),
        (400, 400.0, 0.0),
        (401, 401.0, 0.0),
    ];
    nav2_text(&nodes, &[(1, 399)])
}

#[test]
fn the_simulator_refuses_what_nav2_loads_with_the_old_message() {
    let (_, what, reason) = invalid(nav2::parse(&dead_end_and_isolated(), "g", "g"));
    assert_eq!(what, "node \"n399\"");
    assert_eq!(
        reason,
        "unreachable: no path from it to \"n1\" (the map declares no ports, so every node is a task target)"
    );
}

#[test]
fn nav2_rules_keep_isolated_nodes_and_dead_ends_and_say_what_cannot_be_learned() {
    let g = nav2::parse_graph(&dead_end_and_isolated(), "g", "g", Use::Nav2).unwrap();
    assert_eq!((g.map.node_count(), g.map.edge_count()), (4, 1));
    let notes = g.notes.join("\n");
    assert!(
        notes.contains("2 nodes without any edge (n400, n401)"),
        "{notes}"
    );
    assert!(notes.contains("1 dead end (n399)"), "{notes}");
    assert!(notes.contains("1 node (n1) no edge leads into"), "{notes}");
    assert!(notes.contains("2 parts"), "{notes}");
    assert!(notes.contains("every edge is still priced"), "{notes}");
    // Every node keeps its Nav2 id, the edge its own.
    assert_eq!(g.node(400).map(|n| g.map.node(n).id.as_str()), Some("n400"));
    assert_eq!(g.edge(100, 1, 399), g.map.edge_idx("n1", "n399"));
}

#[test]
fn loading_by_use_reads_a_graph_file_by_that_uses_rules() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["g.geojson", "g.json"] {
        let path = dir.path().join(name);
        std::fs::write(&path, dead_end_and_isolated()).unwrap();
        let spec = path.to_str().unwrap();
        assert!(load(spec).is_err(), "{name}: the simulator refuses it");
        let map = load_for(spec, Use::Nav2).unwrap();
        assert_eq!(map.node_count(), 4, "{name}");
    }
    // Built-in maps are the same whatever the use.
    assert_eq!(load_for("map1", Use::Nav2).unwrap(), load("map1").unwrap());
}

#[test]
fn nav2_rules_report_parts_that_robots_cannot_drive_between() {
    // Two rings, joined one way: 0-1-2 -> 3-4-5.
    let nodes: Vec<(u64, f64, f64)> = (0..6).map(|i| (i, i as f64, (i % 2) as f64)).collect();
    let edges = [(0, 1), (1, 2), (2, 0), (2, 3), (3, 4), (4, 5), (5, 3)];
    let text = nav2_text(&nodes, &edges);
    assert!(
        nav2::parse(&text, "g", "g").is_err(),
        "the simulator refuses it"
    );
    let g = nav2::parse_graph(&text, "g", "g", Use::Nav2).unwrap();
    assert_eq!(g.notes.len(), 1, "{:?}", g.notes);
    assert!(
        g.notes[0].contains("2 parts") && g.notes[0].contains("the largest has 3 of the 6"),
        "{:?}",
        g.notes
    );
    // A strongly connected graph, as the shipped ones are, has no notes.
    for file in ["aws_graph.geojson", "depot_graph.geojson"] {
        let g = nav2::load_graph(&nav2_file(file), Use::Nav2).unwrap();
        assert_eq!(g.notes, Vec::<String>::new(), "{file}");
    }
}

#[test]
fn nav2_rules_take_what_nav2_takes_and_say_so() {
    // Node 1 twice (Nav2 keeps the last), a Polygon (Nav2 skips it), an
    // edge between coinciding nodes, a speed limit that is not a number.
    let nodes = [(0, 0.0, 0.0), (1, 9.0, 9.0), (1, 3.0, 0.0), (2, 3.0, 0.0)];
    let text = nav2_text(&nodes, &[(0, 1), (1, 2), (2, 0)])
        .replace(
            r#""id":101,"startid":1,"endid":2}"#,
            r#""id":101,"startid":1,"endid":2,"metadata":{"speed_limit":"fast"}}"#,
        )
        .replacen(
            "\"features\":[\n",
            "\"features\":[\n{\"type\":\"Feature\",\"properties\":{\"id\":7},\"geometry\":{\"type\":\"Polygon\",\"coordinates\":[]}},\n",
            1,
        );
    let (_, what, reason) = invalid(nav2::parse(&text, "g", "g"));
    assert_eq!(what, "feature #0 (id 7)", "the simulator refuses: {reason}");
    let g = nav2::parse_graph(&text, "g", "g", Use::Nav2).unwrap();
    let notes = g.notes.join("\n");
    assert!(
        notes.contains("node id 1 is given twice (features #2 and #3)"),
        "{notes}"
    );
    assert!(notes.contains("features #0 (Polygon)"), "{notes}");
    assert!(
        notes.contains("edge 101 (n1 to n2) has no length"),
        "{notes}"
    );
    assert!(notes.contains("speed_limit \"fast\""), "{notes}");
    assert_eq!(g.map.node_count(), 3);
    let n1 = g.map.node(g.map.node_idx("n1").unwrap());
    assert_eq!((n1.x, n1.y), (3.0, 0.0), "the last node 1 is kept");
    let e = g.map.edge(g.map.edge_idx("n1", "n2").unwrap());
    assert_eq!((e.length, e.speed_limit), (nav2::NAV2_ZERO_LENGTH_M, None));
    // A graph without edges is refused, as Nav2 refuses it.
    let (_, what, reason) =
        invalid(nav2::parse_graph(&nav2_text(&SQUARE, &[]), "g", "g", Use::Nav2).map(|g| g.map));
    assert_eq!(what, "graph");
    assert!(reason.contains("has no edges"), "{reason}");
}

#[test]
fn nav2_parallel_edges_become_one_edge_standing_for_both_ids() {
    // 0->1 twice (ids 100 and 103), the second one longer through a detour.
    let text = nav2_text(&SQUARE, &[(0, 1), (1, 2), (2, 0), (0, 1)]).replace(
        r#""id":103,"startid":0,"endid":1}},"geometry":null"#,
        r#""id":103,"startid":0,"endid":1}},"geometry":{"type":"LineString","coordinates":[[0,0],[0,2],[3,2],[3,0]]}"#,
    );
    let g = nav2::parse_graph(&text, "g", "g", Use::Simulator).unwrap();
    assert_eq!(g.map.edge_count(), 3, "one knowmesh edge for the pair");
    let e = g.map.edge_idx("n0", "n1").unwrap();
    assert_eq!(g.edge_ids[e as usize], vec![100, 103]);
    assert_eq!(g.map.edge(e).length, 3.0, "the shorter of the two");
    assert_eq!(g.merged, vec![vec![100, 103]]);
    assert_eq!(g.edge(103, 0, 1), Some(e));
    assert_eq!(
        g.edge(103, 1, 2),
        None,
        "an id names an edge with its nodes"
    );
    // The text as Nav2 sees it: four edges.
    assert_eq!(g.edges.len(), 4);
}

#[test]
fn nav2_ids_map_both_ways_on_the_shipped_graphs() {
    for file in ["aws_graph.geojson", "depot_graph.geojson"] {
        let g = nav2::load_graph(&nav2_file(file), Use::Simulator).unwrap();
        assert_eq!(g.node_ids.len(), g.map.node_count());
        for (k, &id) in g.node_ids.iter().enumerate() {
            assert_eq!(g.node(id), Some(k as u32), "{file}: node {id}");
            assert_eq!(g.map.node(k as u32).id, format!("n{id}"));
        }
        for &(id, a, b) in &g.edges {
            let e = g
                .edge(id, a, b)
                .unwrap_or_else(|| panic!("{file}: edge {id}"));
            let (o, d) = g.map.edge_ids(e);
            assert_eq!((o, d), (format!("n{a}").as_str(), format!("n{b}").as_str()));
        }
        assert!(g.merged.is_empty(), "{file} has no parallel edges");
    }
    // depot_graph.geojson reuses edge ids for different node pairs.
    let depot = nav2::load_graph(&nav2_file("depot_graph.geojson"), Use::Simulator).unwrap();
    assert!(!depot.repeated_ids().is_empty());
    let aws = nav2::load_graph(&nav2_file("aws_graph.geojson"), Use::Simulator).unwrap();
    assert!(aws.repeated_ids().is_empty());
}

#[test]
fn nav2_refuses_colliding_and_unsafe_names() {
    let named = |id: u64, name: &str| {
        format!(
            r#"{{"type":"Feature","properties":{{"id":{id},"metadata":{{"knowmesh":{{"id":"{name}"}}}}}},"geometry":{{"type":"Point","coordinates":[9,9]}}}}"#
        )
    };
    let base = nav2_text(&SQUARE, &RING);
    let with = |f: String| base.replacen("\"features\":[\n", &format!("\"features\":[\n{f},\n"), 1);
    // Feature 0 is named "n1", which node 1 (feature 2) also becomes.
    let (_, what, reason) = invalid(nav2::parse(&with(named(9, "n1")), "g", "g"));
    assert_eq!(what, "feature #2 (id 1)");
    assert!(
        reason.contains("becomes \"n1\"") && reason.contains("feature #0"),
        "{reason}"
    );
    let (_, what, reason) = invalid(nav2::parse(&with(named(9, "dock 1")), "g", "g"));
    assert_eq!(what, "feature #0 (id 9)");
    assert!(
        reason.contains("unsafe node id") && reason.contains("\"dock_1\""),
        "{reason}"
    );
}

#[test]
fn nav2_refuses_malformed_features() {
    let cases = [
        (
            r#"{"type":"Feature","properties":{"id":"a"},"geometry":{"type":"Point","coordinates":[0,0]}}"#,
            "integer properties.id",
        ),
        (
            r#"{"type":"Feature","properties":{"id":-3},"geometry":{"type":"Point","coordinates":[0,0]}}"#,
            "integer properties.id",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5},"geometry":{"type":"Point","coordinates":[0]}}"#,
            "[x, y]",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5},"geometry":{"type":"Polygon","coordinates":[]}}"#,
            "Polygon",
        ),
        (r#"{"type":"Feature","properties":{"id":5}}"#, "no geometry"),
        (
            r#"{"type":"Feature","geometry":{"type":"Point","coordinates":[0,0]}}"#,
            "no properties",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"startid":0},"geometry":null}"#,
            "properties.endid",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"startid":0,"endid":1},"geometry":{"type":"LineString","coordinates":[[0,"x"],[1,1]]}}"#,
            "[x, y]",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"startid":0,"endid":1,"metadata":{"speed_limit":-5}},"geometry":null}"#,
            "percentage",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"startid":0,"endid":1,"metadata":{"speed_limit":"fast"}},"geometry":null}"#,
            "percentage",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"metadata":{"knowmesh":{"kind":"dock"}}},"geometry":{"type":"Point","coordinates":[0,0]}}"#,
            "not port, charger or junction",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"metadata":{"knowmesh":{"zone":7}}},"geometry":{"type":"Point","coordinates":[0,0]}}"#,
            "knowmesh.zone 7 is not a string",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"startid":0,"endid":1,"metadata":{"knowmesh":{"length":"long"}}},"geometry":null}"#,
            "knowmesh.length",
        ),
        (
            r#"{"type":"Feature","properties":{"id":5,"startid":0,"endid":1,"metadata":{"knowmesh":{"length":-2.0}}},"geometry":null}"#,
            "knowmesh.length",
        ),
    ];
    for (feature, expected) in cases {
        let text = format!(
            "{{\"type\":\"FeatureCollection\",\"features\":[\n{}\n]}}",
            {
                let ring = nav2_text(&SQUARE, &[(1, 2), (2, 0)]);
                let inner = ring
                    .split_once("[\n")
                    .unwrap()
                    .1
                    .rsplit_once("\n]")
                    .unwrap()
                    .0
                    .to_string();
                format!("{inner},\n{feature}")
            }
        );
        let (_, what, reason) = invalid(nav2::parse(&text, "g", "g"));
        assert!(what.starts_with("feature #5"), "{expected}: {what}");
        assert!(reason.contains(expected), "{expected}: {reason}");
    }
}

#[test]
fn nav2_refuses_what_is_not_a_graph() {
    let (_, what, _) = invalid(nav2::parse("{\"type\":\"Feature\"}", "g", "g"));
    assert_eq!(what, "top level");
    let (_, _, reason) = invalid(nav2::parse("{\"type\":\"FeatureCollection\"}", "g", "g"));
    assert!(reason.contains("features"), "{reason}");
    let msg = parse_err(nav2::parse(
        "{\n\"type\": \"FeatureCollection\",\n\"features\": [,]}",
        "g.geojson",
        "g",
    ));
    assert!(msg.starts_with("g.geojson: line 3, column"), "{msg}");
}

/// For the simulator; Nav2's rules take it (`nav2_rules_report_parts_...`).
#[test]
fn nav2_refuses_a_disconnected_graph() {
    let (_, what, reason) = invalid(nav2::parse(
        &nav2_text(&SQUARE, &[(0, 1), (1, 2)]),
        "g",
        "g",
    ));
    assert!(what.contains("\"n1\""), "{what}");
    assert!(reason.contains("unreachable"), "{reason}");
}

#[test]
fn nav2_geometry_and_speed_limits() {
    let text = r#"{"type":"FeatureCollection","features":[
{"type":"Feature","properties":{"id":0},"geometry":{"type":"Point","coordinates":[0,0]}},
{"type":"Feature","properties":{"id":1},"geometry":{"type":"Point","coordinates":[4,0]}},
{"type":"Feature","properties":{"id":2,"startid":0,"endid":1,"cost":99,"metadata":{"speed_limit":50}},
 "geometry":{"type":"MultiLineString","coordinates":[[[0,0],[0,3],[4,3]],[[4,3],[4,0]]]}},
{"type":"Feature","properties":{"id":3,"startid":1,"endid":0,"metadata":{"speed_limit":0,"note":"free-form"}},
 "geometry":{"type":"LineString","coordinates":[[4,0],[0,0]]}}
]}"#;
    let map = nav2::parse(text, "g", "g").unwrap();
    let there = map.edge(map.edge_idx("n0", "n1").unwrap());
    assert_eq!(
        there.length, 10.0,
        "polyline length, each part on its own; cost ignored"
    );
    assert_eq!(there.speed_limit, Some(0.25), "50 % of Nav2's 0.5 m/s");
    let back = map.edge(map.edge_idx("n1", "n0").unwrap());
    assert_eq!((back.length, back.speed_limit), (4.0, None));
}

// ---- load() -------------------------------------------------------------------

#[test]
fn load_dispatches_on_names_and_extensions() {
    assert_eq!(load("map2").unwrap().name(), "map2");
    assert_eq!(load("3").unwrap().name(), "map3");
    assert!(matches!(load("map9"), Err(MapError::Unknown(s)) if s == "map9"));
    assert!(
        matches!(load("/nonexistent/x.toml"), Err(MapError::Io { file, .. }) if file == "/nonexistent/x.toml")
    );
    assert!(
        matches!(load("plan.xml"), Err(MapError::Parse { reason, .. }) if reason.contains(".geojson"))
    );

    let dir = tempfile::tempdir().unwrap();
    let map1 = builtin::load("map1").unwrap();
    let toml_path = dir.path().join("floor.toml");
    std::fs::write(
        &toml_path,
        to_toml(&map1).replacen("name = \"map1\"\n", "", 1),
    )
    .unwrap();
    let loaded = load(toml_path.to_str().unwrap()).unwrap();
    assert_eq!(loaded.name(), "floor", "name defaults to the file stem");
    assert_eq!(loaded.edges(), map1.edges());
    let json_path = dir.path().join("floor.json");
    std::fs::write(&json_path, to_json(&map1)).unwrap();
    assert_eq!(load(json_path.to_str().unwrap()).unwrap(), map1);
    let geo_path = dir.path().join("floor.geojson");
    std::fs::write(&geo_path, to_geojson(&map1)).unwrap();
    assert_eq!(
        load(geo_path.to_str().unwrap()).unwrap().edges(),
        map1.edges()
    );
}

// ---- round trips --------------------------------------------------------------

fn all_maps() -> Vec<Map> {
    let mut maps: Vec<Map> = builtin::NAMES
        .iter()
        .map(|n| builtin::load(n).unwrap())
        .collect();
    for f in ["aws_graph.geojson", "depot_graph.geojson"] {
        maps.push(nav2::load_file(&nav2_file(f)).unwrap());
    }
    maps
}

#[test]
fn exports_read_back_to_the_same_map() {
    for map in all_maps() {
        let n = map.name().to_string();
        assert_eq!(
            format::parse_toml(&to_toml(&map), "t", "x").unwrap(),
            map,
            "{n} via TOML"
        );
        assert_eq!(
            format::parse_json(&to_json(&map), "j", "x").unwrap(),
            map,
            "{n} via JSON"
        );
        assert_eq!(
            nav2::parse(&to_geojson(&map), "g", &n).unwrap(),
            map,
            "{n} via GeoJSON"
        );
    }
}

#[test]
fn geojson_export_is_plain_nav2() {
    let map = builtin::load("map1").unwrap();
    let v: serde_json::Value = serde_json::from_str(&to_geojson(&map)).unwrap();
    let features = v["features"].as_array().unwrap();
    assert_eq!(features.len(), map.node_count() + map.edge_count());
    let mut ids = HashSet::new();
    for f in features {
        let p = &f["properties"];
        assert!(
            p["id"].is_u64() && ids.insert(p["id"].as_u64().unwrap()),
            "unique integer ids"
        );
        match f["geometry"]["type"].as_str().unwrap() {
            "Point" => assert_eq!(f["geometry"]["coordinates"].as_array().unwrap().len(), 2),
            "LineString" => assert!(p["startid"].is_u64() && p["endid"].is_u64()),
            other => panic!("unexpected geometry {other}"),
        }
    }
    // The Nav2 graph keeps its own numbering on export.
    let aws = nav2::load_file(&nav2_file("aws_graph.geojson")).unwrap();
    let text = to_geojson(&aws);
    assert!(text.contains(r#""startid": 21,"#) && !text.contains(r#""knowmesh":{"id""#));
}

#[test]
fn exports_keep_non_straight_lengths_and_speed_limits() {
    let (nodes, mut edges) = triangle();
    edges[1].length = Some(7.25);
    edges[2].speed_limit = Some(0.3);
    edges[0].zone = Some("wet".into());
    let map = Map::new("t", "test", nodes, edges)
        .unwrap()
        .with_zones(
            "test",
            vec![ZoneSpec {
                id: "wet".into(),
                roughness: Some(1.4),
            }],
        )
        .unwrap();
    let text = to_toml(&map);
    assert!(
        text.contains("length = 7.25") && text.contains("speed_limit = 0.3"),
        "{text}"
    );
    let geo = to_geojson(&map);
    assert!(
        geo.contains(r#""speed_limit":60.0"#),
        "Nav2 percentage: {geo}"
    );
    assert_eq!(nav2::parse(&geo, "g", "t").unwrap(), map);
    assert_eq!(format::parse_toml(&text, "t", "t").unwrap(), map);
}

fn arb_map() -> impl Strategy<Value = Map> {
    (3usize..10).prop_flat_map(|n| {
        let positions = prop::collection::vec((-20i32..20, -20i32..20), n);
        let extra = prop::collection::vec(
            (
                0..n,
                0..n,
                prop::option::of(1u32..100),
                prop::option::of(1u32..20),
                any::<bool>(),
            ),
            0..n * 2,
        );
        let kinds = prop::collection::vec(0u8..3, n);
        (positions, extra, kinds).prop_map(move |(positions, extra, kinds)| {
            let mut nodes: Vec<Node> = Vec::new();
            for (i, &(x, y)) in positions.iter().enumerate() {
                let kind =
                    [NodeKind::Port, NodeKind::Charger, NodeKind::Junction][kinds[i] as usize];
                let mut nd = node(
                    &format!("v{i}"),
                    x as f64 * 0.5,
                    y as f64 * 0.25 + i as f64 * 100.0,
                    kind,
                );
                nd.region = (i % 2 == 0).then(|| "east".to_string());
                nodes.push(nd);
            }
            // A ring keeps every port reachable; extras add lengths, limits, zones, self-loops.
            let mut seen = HashSet::new();
            let mut specs = Vec::new();
            for i in 0..n {
                let j = (i + 1) % n;
                seen.insert((i, j));
                specs.push(edge(&format!("v{i}"), &format!("v{j}"), false));
            }
            for (o, d, len, speed, zoned) in extra {
                if !seen.insert((o, d)) {
                    continue;
                }
                let mut s = edge(&format!("v{o}"), &format!("v{d}"), false);
                s.length = len.map(|l| l as f64 / 8.0).or((o == d).then_some(1.0));
                s.speed_limit = speed.map(|v| v as f64 / 16.0);
                s.zone = zoned.then(|| "z1".to_string());
                specs.push(s);
            }
            Map::new("random", "proptest", nodes, specs)
                .and_then(|m| {
                    m.with_zones(
                        "proptest",
                        vec![ZoneSpec {
                            id: "z1".into(),
                            roughness: Some(1.25),
                        }],
                    )
                })
                .expect("generated map is valid")
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn random_maps_round_trip_through_every_format(map in arb_map()) {
        prop_assert_eq!(&format::parse_toml(&to_toml(&map), "t", "x").unwrap(), &map);
        prop_assert_eq!(&format::parse_json(&to_json(&map), "j", "x").unwrap(), &map);
        prop_assert_eq!(&nav2::parse(&to_geojson(&map), "g", "random").unwrap(), &map);
    }

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
        let _ = format::parse_toml(&text, "t", "t");
        let _ = format::parse_json(&text, "j", "j");
        let _ = nav2::parse(&text, "g", "g");
    }
}

// ---- built-in maps ------------------------------------------------------------

#[test]
fn builtin_maps_have_the_promised_sizes() {
    let sizes = [(30, 40), (60, 80), (120, usize::MAX)];
    for (name, (lo, hi)) in builtin::NAMES.iter().zip(sizes) {
        let map = builtin::load(name).unwrap();
        assert_eq!(map.name(), *name);
        let n = map.node_count();
        assert!((lo..=hi).contains(&n), "{name}: {n} nodes");
        let ports = map.ports();
        assert!(
            map.has_ports() && ports.len() >= 6,
            "{name}: {} ports",
            ports.len()
        );
        assert!((1..=2).contains(&map.chargers().len()), "{name}");
        for &p in &ports {
            assert!(
                map.node(p).id.starts_with('p'),
                "{name}: port {}",
                map.node(p).id
            );
        }
        for e in map.edges() {
            assert_eq!(
                e.length,
                map.distance(e.origin, e.dest),
                "{name}: lengths come from positions"
            );
        }
        let d = builtin::describe(name).unwrap();
        assert!(!d.contains('\n'), "{name}: one line");
        assert!(
            d.contains(&format!("{n} nodes")),
            "{name}: description {d:?} is stale"
        );
        assert!(
            d.contains(&format!("{} ports", ports.len())),
            "{name}: description {d:?} is stale"
        );
    }
    let map3 = builtin::load("map3").unwrap();
    let (x0, y0, x1, y1) = map3.bounds();
    assert!(
        (45.0..=55.0).contains(&(x1 - x0)) && (22.0..=28.0).contains(&(y1 - y0)),
        "{:?}",
        map3.bounds()
    );
    let regions = map3.regions();
    assert_eq!(regions.len(), 4, "{regions:?}");
    for r in regions {
        let ports = map3
            .ports()
            .into_iter()
            .filter(|&p| map3.node(p).region.as_deref() == Some(r))
            .count();
        assert!(ports >= 2, "region {r} has {ports} ports");
    }
    assert!(map3.nodes().iter().all(|n| n.region.is_some()));
}

#[test]
fn builtin_names_and_aliases() {
    assert_eq!(builtin::canonical("1"), Some("map1"));
    assert_eq!(builtin::canonical("map3"), Some("map3"));
    assert_eq!(builtin::canonical("4"), None);
    assert!(matches!(builtin::load("map4"), Err(MapError::Unknown(_))));
    assert_eq!(builtin::describe("nope"), None);
    assert!(builtin::source_text("map1").unwrap().contains("wet_aisle"));
}

#[test]
fn builtin_ports_all_reach_each_other() {
    for name in builtin::NAMES {
        let map = builtin::load(name).unwrap();
        for (a, b) in port_pairs(&map) {
            assert!(
                shortest(&map, a, b, &HashSet::new(), &|e| map.edge(e).length).is_some(),
                "{name}: {} -> {}",
                map.node(a).id,
                map.node(b).id
            );
        }
    }
}

#[test]
fn builtin_maps_offer_a_second_route_between_most_port_pairs() {
    for name in builtin::NAMES {
        let map = builtin::load(name).unwrap();
        let pairs = port_pairs(&map);
        let mut second = 0;
        for &(a, b) in &pairs {
            let (_, path) = shortest(&map, a, b, &HashSet::new(), &|e| map.edge(e).length).unwrap();
            // Close the corridors of the shortest route, in both directions.
            let mut removed: HashSet<EdgeIdx> = path.iter().copied().collect();
            for &e in &path {
                let ed = map.edge(e);
                removed.extend(map.edge_between(ed.dest, ed.origin));
            }
            if shortest(&map, a, b, &removed, &|e| map.edge(e).length).is_some() {
                second += 1;
            }
        }
        let share = second as f64 / pairs.len() as f64;
        assert!(
            share >= 0.7,
            "{name}: only {second} of {} port pairs have a second route",
            pairs.len()
        );
    }
}

#[test]
fn map1_rough_zone_lies_on_short_routes_and_misleads_distance() {
    let map = builtin::load("map1").unwrap();
    let wet = map
        .zones()
        .iter()
        .find(|z| z.roughness.is_some_and(|r| r >= 1.3))
        .expect("a rough zone");
    let rough = wet.roughness.unwrap();
    let in_wet = |e: EdgeIdx| map.edge_zone(e) == Some(wet.id.as_str());
    let (mut on_short, mut misled) = (0, 0);
    for (a, b) in port_pairs(&map) {
        let (_, path) = shortest(&map, a, b, &HashSet::new(), &|e| map.edge(e).length).unwrap();
        if path.iter().any(|&e| in_wet(e)) {
            on_short += 1;
            let cost = |e: EdgeIdx| map.edge(e).length * if in_wet(e) { rough } else { 1.0 };
            let (_, informed) = shortest(&map, a, b, &HashSet::new(), &cost).unwrap();
            if informed != path {
                misled += 1;
            }
        }
    }
    assert!(on_short >= 1, "the rough zone is on no shortest route");
    // Knowing the roughness changes the best route for some pair: distance misleads.
    assert!(
        misled >= 1,
        "the rough zone never changes a route ({on_short} routes cross it)"
    );
}
