//! Nav2 GeoJSON route graphs (the `nav2_route` package's graph files).
//!
//! A graph is a GeoJSON `FeatureCollection`:
//! - a node is a `Point` feature with an integer `properties.id` and
//!   `coordinates` `[x, y]` in metres; it becomes node `n<id>` (always
//!   key-safe), a junction;
//! - an edge is a `LineString` or `MultiLineString` feature with
//!   `properties.startid` and `endid` (node ids), and optionally `id`,
//!   `cost` and free-form `metadata`. Every edge is directed.
//!
//! Mapping to a [`Map`]:
//! - length: the polyline length of the edge's geometry (each part of a
//!   `MultiLineString` on its own), else the straight distance. `cost` is
//!   Nav2's planning cost, not a length, and is ignored.
//! - speed limit: Nav2's `metadata.speed_limit` is a percentage of the robot's
//!   maximum speed (what its `AdjustSpeedLimit` route operation reads; 0 means
//!   no limit); it becomes `pct / 100 *` [`NAV2_DEFAULT_SPEED`] m/s.
//! - a [`Map`] names an edge by its two nodes; [`Nav2Graph`] keeps Nav2's
//!   ids beside it, both ways. Repeated edge ids, which `depot_graph.geojson`
//!   has, are accepted (each id then stands for several edges). Two edges
//!   with the same `startid` and `endid` (parallel edges, which some shipped
//!   graphs have) become one knowmesh edge, the shorter length, standing for
//!   both Nav2 ids; [`Nav2Graph::merged`] lists them.
//! - self-loops (`aws_graph.geojson` has one, edge 112 around node 31) are
//!   kept with their polyline length: they never shorten a path.
//! - rules by use ([`Use`]): for the simulator ([`load_file`], [`parse`],
//!   what `knowmesh agent` and `map::load` read) a graph without ports
//!   treats every node as a port, so it must be strongly connected (both
//!   shipped graphs are). Beside a real robot ([`Use::Nav2`], what
//!   `knowmesh nav2` reads) it takes what Nav2's own loader takes, and
//!   [`Nav2Graph::notes`] says what it could not learn or push:
//!   - any connectivity: isolated nodes, dead ends, parts robots cannot
//!     drive between ([`Map::reach_notes`]);
//!   - a node id given twice: Nav2 keeps the last node for its id (its
//!     edges and routes name that one), and so does knowmesh;
//!   - features that are neither nodes nor edges (a `Polygon`): skipped,
//!     as Nav2 skips them;
//!   - an edge of zero length (coinciding nodes): [`NAV2_ZERO_LENGTH_M`];
//!   - a `metadata.speed_limit` that is not a percentage: no limit.
//!
//!   A graph without edges is refused, as Nav2 refuses it.
//!
//! What [`to_geojson`] adds for a lossless round trip lives under a
//! `knowmesh` key, which Nav2 ignores: in a node's `metadata` its `id` (when it
//! is not `n<int>`), `kind`, `zone` and `region`; in an edge's `metadata` its
//! `zone`, `length` (when it is not the straight distance) and exact
//! `speed_limit` in m/s; at the top level the declared `zones`. On import a
//! `knowmesh.id` must be key-safe and must not collide with another node's id.

use std::collections::HashMap;
use std::path::Path;

use serde_json::{json, Map as JsonObject, Value};

use super::format::json_reason;
use super::{
    euclid, file_stem, read_text, EdgeIdx, EdgeSpec, Map, MapError, Node, NodeKind, Use, ZoneSpec,
};
use crate::ids::{check_id, sanitize_id};

/// Nav2's default speed (m/s) when an edge has no speed tag; a percentage
/// speed limit is taken relative to it.
pub const NAV2_DEFAULT_SPEED: f64 = 0.5;

/// The length ([`Use::Nav2`]) of an edge whose geometry and nodes give it
/// none (its nodes coincide: a lift, a door, a floor change). A
/// [`Map`]'s lengths are positive; Nav2's DistanceScorer prices such an
/// edge at 0, and this prices it at nearly that until a robot drives it.
pub const NAV2_ZERO_LENGTH_M: f64 = 0.01;

/// A Nav2 route graph as a knowmesh [`Map`], with Nav2's own ids kept both
/// ways: what a process that talks to Nav2 (whose messages name nodes and
/// edges by these ids) needs beside the map.
#[derive(Debug, Clone)]
pub struct Nav2Graph {
    pub map: Map,
    /// Nav2 id of each map node, by [`super::NodeIdx`].
    pub node_ids: Vec<u64>,
    /// Nav2 ids each map edge stands for, by [`EdgeIdx`] (several when
    /// parallel edges were merged), in file order.
    pub edge_ids: Vec<Vec<u64>>,
    /// Every Nav2 edge: `(id, start id, end id)`, in file order.
    pub edges: Vec<(u64, u64, u64)>,
    /// Parallel edges merged into one map edge: their Nav2 ids, per edge.
    pub merged: Vec<Vec<u64>>,
    /// What the graph's rules ([`Use::Nav2`]) let through and knowmesh
    /// cannot learn or push as Nav2 would, one sentence each (nothing for
    /// [`Use::Simulator`], which refuses instead).
    pub notes: Vec<String>,
}

impl Nav2Graph {
    /// The map node of a Nav2 node id.
    pub fn node(&self, nav2_id: u64) -> Option<super::NodeIdx> {
        self.node_ids
            .iter()
            .position(|&i| i == nav2_id)
            .map(|i| i as super::NodeIdx)
    }

    /// The map edge of a Nav2 edge, by its id and end nodes (ids repeat, so
    /// the nodes decide).
    pub fn edge(&self, nav2_id: u64, start: u64, end: u64) -> Option<EdgeIdx> {
        let e = self.map.edge_between(self.node(start)?, self.node(end)?)?;
        self.edge_ids[e as usize].contains(&nav2_id).then_some(e)
    }

    /// Nav2 edge ids used by more than one edge of the graph (not merged
    /// parallel edges: different node pairs).
    pub fn repeated_ids(&self) -> Vec<u64> {
        let mut pairs: HashMap<u64, Vec<(u64, u64)>> = HashMap::new();
        for &(id, a, b) in &self.edges {
            let v = pairs.entry(id).or_default();
            if !v.contains(&(a, b)) {
                v.push((a, b));
            }
        }
        let mut out: Vec<u64> = pairs
            .into_iter()
            .filter(|(_, v)| v.len() > 1)
            .map(|(id, _)| id)
            .collect();
        out.sort_unstable();
        out
    }
}

/// Reads a Nav2 GeoJSON graph file for the simulator; the map is named
/// after the file stem.
pub fn load_file(path: &Path) -> Result<Map, MapError> {
    load_graph(path, Use::Simulator).map(|g| g.map)
}

/// Reads a Nav2 GeoJSON graph file with its Nav2 ids, checked for `rules`.
pub fn load_graph(path: &Path, rules: Use) -> Result<Nav2Graph, MapError> {
    let text = read_text(path)?;
    parse_graph(&text, &path.display().to_string(), &file_stem(path), rules)
}

/// Whether a JSON text's top level is a GeoJSON `FeatureCollection` (cheap
/// check used to route `.json` files; malformed text answers false).
pub fn looks_like_feature_collection(text: &str) -> bool {
    serde_json::from_str::<Value>(text)
        .ok()
        .and_then(|v| {
            v.get("type")
                .and_then(Value::as_str)
                .map(|t| t == "FeatureCollection")
        })
        .unwrap_or(false)
}

/// Parses and validates a Nav2 graph for the simulator. `source` names the
/// text in errors.
pub fn parse(text: &str, source: &str, name: &str) -> Result<Map, MapError> {
    parse_graph(text, source, name, Use::Simulator).map(|g| g.map)
}

/// [`parse`] for `rules`, keeping Nav2's ids.
pub fn parse_graph(
    text: &str,
    source: &str,
    name: &str,
    rules: Use,
) -> Result<Nav2Graph, MapError> {
    let root: Value = serde_json::from_str(text).map_err(|e| MapError::Parse {
        file: source.to_string(),
        reason: json_reason(&e),
    })?;
    graph_from_value(&root, source, name, rules)
}

/// One feature, for error messages: its position in `features` and its Nav2 id.
fn feature_name(i: usize, props: Option<&JsonObject<String, Value>>) -> String {
    match props.and_then(|p| p.get("id")) {
        Some(id) => format!("feature #{i} (id {id})"),
        None => format!("feature #{i}"),
    }
}

/// Builds a map for the simulator from a parsed GeoJSON value.
pub fn from_value(root: &Value, source: &str, name: &str) -> Result<Map, MapError> {
    graph_from_value(root, source, name, Use::Simulator).map(|g| g.map)
}

/// [`from_value`] for `rules`, keeping Nav2's ids.
pub fn graph_from_value(
    root: &Value,
    source: &str,
    name: &str,
    rules: Use,
) -> Result<Nav2Graph, MapError> {
    let bad = |what: String, reason: String| MapError::invalid(source, what, reason);
    let nav2 = rules == Use::Nav2;
    let mut notes: Vec<String> = Vec::new();
    // Features Nav2 skips: neither a node nor an edge.
    let mut skipped: Vec<String> = Vec::new();
    if root.get("type").and_then(Value::as_str) != Some("FeatureCollection") {
        return Err(bad(
            "top level".into(),
            "not a GeoJSON FeatureCollection".into(),
        ));
    }
    let features = root
        .get("features")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("top level".into(), "no \"features\" array".into()))?;

    let mut nodes: Vec<Node> = Vec::new();
    // Nav2 node id -> (feature index, node position in `nodes`).
    let mut by_nav2: HashMap<u64, (usize, usize)> = HashMap::new();
    let mut by_safe: HashMap<String, usize> = HashMap::new();
    let mut edge_features: Vec<(usize, &JsonObject<String, Value>, &Value)> = Vec::new();

    for (i, f) in features.iter().enumerate() {
        let props = f.get("properties").and_then(Value::as_object);
        let what = || feature_name(i, props);
        let props = props.ok_or_else(|| bad(what(), "has no properties".into()))?;
        // An edge may come without geometry (its length is then the straight
        // distance); a node needs its point.
        let geometry = f.get("geometry").unwrap_or(&Value::Null);
        let kind = match geometry.get("type").and_then(Value::as_str) {
            None if geometry.is_null() && props.contains_key("startid") => "LineString",
            None if geometry.is_null() => return Err(bad(what(), "has no geometry".into())),
            kind => kind.unwrap_or(""),
        };
        match kind {
            "Point" => {
                let id = props
                    .get("id")
                    .and_then(Value::as_u64)
                    .ok_or_else(|| bad(what(), "node has no non-negative integer properties.id".into()))?;
                let (x, y) = point(geometry.get("coordinates"))
                    .ok_or_else(|| bad(what(), "node coordinates are not [x, y] numbers".into()))?;
                let extra = knowmesh(props);
                let safe = match extra.and_then(|k| k.get("id")) {
                    None => format!("n{id}"),
                    Some(v) => {
                        let s = v
                            .as_str()
                            .ok_or_else(|| bad(what(), "metadata.knowmesh.id is not a string".into()))?;
                        check_id(s).map_err(|e| {
                            bad(
                                what(),
                                format!("unsafe node id {s:?}: {e} (use {:?} instead)", sanitize_id(s)),
                            )
                        })?;
                        s.to_string()
                    }
                };
                // Nav2 keeps the last node of an id (its id map is
                // overwritten): the edges and routes that name it mean that one.
                let replaces = match by_nav2.get(&id) {
                    Some(&(j, k)) if nav2 => {
                        notes.push(format!(
                            "node id {id} is given twice (features #{j} and #{i}): Nav2 keeps the last one for its edges and routes, \
                             and so does knowmesh; feature #{j} is left out"
                        ));
                        by_safe.remove(&nodes[k].id);
                        Some(k)
                    }
                    Some(&(j, _)) => {
                        return Err(bad(what(), format!("node id {id} is already used by feature #{j}")))
                    }
                    None => None,
                };
                if let Some(&j) = by_safe.get(&safe) {
                    return Err(bad(
                        what(),
                        format!("node id {id} becomes {safe:?}, which feature #{j} already has"),
                    ));
                }
                let node = Node {
                    id: safe.clone(),
                    x,
                    y,
                    kind: match extra.and_then(|k| k.get("kind")) {
                        None => NodeKind::Junction,
                        Some(v) => serde_json::from_value(v.clone()).map_err(|_| {
                            bad(what(), format!("metadata.knowmesh.kind {v} is not port, charger or junction"))
                        })?,
                    },
                    zone: opt_str(extra, "zone").map_err(|r| bad(what(), r))?,
                    region: opt_str(extra, "region").map_err(|r| bad(what(), r))?,
                };
                by_safe.insert(safe, i);
                match replaces {
                    Some(k) => {
                        by_nav2.insert(id, (i, k));
                        nodes[k] = node;
                    }
                    None => {
                        by_nav2.insert(id, (i, nodes.len()));
                        nodes.push(node);
                    }
                }
            }
            "LineString" | "MultiLineString" => edge_features.push((i, props, geometry)),
            "" => return Err(bad(what(), "geometry has no type".into())),
            other if nav2 => skipped.push(format!("#{i} ({other})")),
            other => {
                return Err(bad(
                    what(),
                    format!("geometry {other} is neither a node (Point) nor an edge (LineString, MultiLineString)"),
                ))
            }
        }
    }
    if !skipped.is_empty() {
        notes.push(format!(
            "features {} are neither nodes (Point) nor edges (LineString, MultiLineString): Nav2 skips them, and so does knowmesh",
            skipped.join(", ")
        ));
    }
    if nav2 && edge_features.is_empty() {
        return Err(bad(
            "graph".into(),
            "has no edges (LineString or MultiLineString features): Nav2's route server refuses it too".into(),
        ));
    }

    let mut specs: Vec<EdgeSpec> = Vec::with_capacity(edge_features.len());
    // Node pair -> its spec in `specs` (parallel edges share one).
    let mut seen: HashMap<(usize, usize), usize> = HashMap::new();
    let mut spec_ids: Vec<Vec<u64>> = Vec::with_capacity(edge_features.len());
    let mut nav2_edges = Vec::with_capacity(edge_features.len());
    let nav2_node_ids: Vec<u64> = {
        let mut ids = vec![0; nodes.len()];
        for (&id, &(_, n)) in &by_nav2 {
            ids[n] = id;
        }
        ids
    };
    for (i, props, geometry) in edge_features {
        let what = || feature_name(i, Some(props));
        let end = |key: &str| -> Result<usize, MapError> {
            let id = props.get(key).and_then(Value::as_u64).ok_or_else(|| {
                bad(
                    what(),
                    format!("edge has no non-negative integer properties.{key}"),
                )
            })?;
            by_nav2
                .get(&id)
                .map(|&(_, n)| n)
                .ok_or_else(|| bad(what(), format!("{key} {id} is not a node of the graph")))
        };
        let (o, d) = (end("startid")?, end("endid")?);
        // An edge without an id gets its feature's position (Nav2 requires ids).
        let nav2_id = props.get("id").and_then(Value::as_u64).unwrap_or(i as u64);
        nav2_edges.push((nav2_id, nav2_node_ids[o], nav2_node_ids[d]));
        let extra = knowmesh(props);
        let polyline = polyline_length(geometry.get("coordinates"))
            .map_err(|r| bad(what(), format!("edge geometry: {r}")))?;
        let mut length = match extra.and_then(|k| k.get("length")) {
            Some(v) => Some(
                v.as_f64()
                    .filter(|l| l.is_finite() && *l > 0.0)
                    .ok_or_else(|| {
                        bad(
                            what(),
                            format!("metadata.knowmesh.length {v} is not a positive number"),
                        )
                    })?,
            ),
            None => polyline.filter(|&l| l > 0.0),
        };
        let straight = euclid(nodes[o].x, nodes[o].y, nodes[d].x, nodes[d].y);
        if nav2 && length.is_none() && straight <= 0.0 {
            notes.push(format!(
                "edge {nav2_id} ({} to {}) has no length (its nodes coincide): knowmesh gives it {NAV2_ZERO_LENGTH_M} m, \
                 so it is priced near 0 s, as Nav2's DistanceScorer prices it, until a robot drives it",
                nodes[o].id, nodes[d].id
            ));
            length = Some(NAV2_ZERO_LENGTH_M);
        }
        let metadata = props.get("metadata").and_then(Value::as_object);
        let speed_limit = match (
            extra.and_then(|k| k.get("speed_limit")),
            metadata.and_then(|m| m.get("speed_limit")),
        ) {
            (Some(v), _) => Some(v.as_f64().ok_or_else(|| {
                bad(
                    what(),
                    "metadata.knowmesh.speed_limit is not a number".into(),
                )
            })?),
            (None, Some(v)) => match v.as_f64().filter(|p| p.is_finite() && *p >= 0.0) {
                Some(pct) => (pct > 0.0).then_some(pct / 100.0 * NAV2_DEFAULT_SPEED),
                None if nav2 => {
                    notes.push(format!(
                        "edge {nav2_id}: metadata.speed_limit {v} is not a percentage >= 0; knowmesh assumes no limit on it"
                    ));
                    None
                }
                None => {
                    return Err(bad(
                        what(),
                        format!("metadata.speed_limit {v} is not a percentage >= 0"),
                    ))
                }
            },
            (None, None) => None,
        };
        let spec = EdgeSpec {
            origin: nodes[o].id.clone(),
            dest: nodes[d].id.clone(),
            length,
            zone: opt_str(extra, "zone").map_err(|r| bad(what(), r))?,
            speed_limit,
            bidirectional: false,
        };
        match seen.get(&(o, d)) {
            Some(&k) => {
                // A parallel edge: one knowmesh edge for the pair, the shorter length.
                let len = |s: &EdgeSpec| s.length.unwrap_or(straight);
                if len(&spec) < len(&specs[k]) {
                    specs[k].length = spec.length.or(Some(straight));
                }
                spec_ids[k].push(nav2_id);
            }
            None => {
                seen.insert((o, d), specs.len());
                spec_ids.push(vec![nav2_id]);
                specs.push(spec);
            }
        }
    }

    let zones: Vec<ZoneSpec> = match root.get("knowmesh").and_then(|k| k.get("zones")) {
        None => Vec::new(),
        Some(z) => serde_json::from_value(z.clone())
            .map_err(|e| bad("knowmesh.zones".into(), e.to_string()))?,
    };
    let node_names: Vec<String> = nodes.iter().map(|n| n.id.clone()).collect();
    let order: Vec<(String, String)> = specs
        .iter()
        .map(|s| (s.origin.clone(), s.dest.clone()))
        .collect();
    let map = Map::new_for(name, source, nodes, specs, rules)?.with_zones(source, zones)?;
    if nav2 {
        notes.extend(map.reach_notes());
    }
    // Map edges by node pair, to line the ids up with the map's own edge order.
    let mut edge_ids = vec![Vec::new(); map.edge_count()];
    for ((origin, dest), ids) in order.iter().zip(spec_ids) {
        if let Some(e) = map.edge_idx(origin, dest) {
            edge_ids[e as usize] = ids;
        }
    }
    let merged = edge_ids.iter().filter(|v| v.len() > 1).cloned().collect();
    let mut node_ids = vec![0; map.node_count()];
    for (&id, &(_, n)) in &by_nav2 {
        if let Some(k) = map.node_idx(&node_names[n]) {
            node_ids[k as usize] = id;
        }
    }
    Ok(Nav2Graph {
        map,
        node_ids,
        edge_ids,
        edges: nav2_edges,
        merged,
        notes,
    })
}

fn knowmesh(props: &JsonObject<String, Value>) -> Option<&JsonObject<String, Value>> {
    props.get("metadata")?.get("knowmesh")?.as_object()
}

fn opt_str(extra: Option<&JsonObject<String, Value>>, key: &str) -> Result<Option<String>, String> {
    match extra.and_then(|k| k.get(key)) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) => Ok(Some(s.clone())),
        Some(v) => Err(format!("metadata.knowmesh.{key} {v} is not a string")),
    }
}

fn point(v: Option<&Value>) -> Option<(f64, f64)> {
    let a = v?.as_array()?;
    if a.len() < 2 {
        return None;
    }
    Some((a[0].as_f64()?, a[1].as_f64()?))
}

/// Length of a LineString's or MultiLineString's coordinates, `None` when
/// there are none. Accepts either nesting for either type: real files mix
/// them (`aws_graph.geojson` has a `LineString` with `MultiLineString`
/// coordinates).
fn polyline_length(v: Option<&Value>) -> Result<Option<f64>, String> {
    let Some(v) = v.filter(|v| !v.is_null()) else {
        return Ok(None);
    };
    let a = v.as_array().ok_or("coordinates are not an array")?;
    let Some(first) = a.first() else {
        return Ok(None);
    };
    let is_point = |p: &Value| {
        p.as_array()
            .is_some_and(|c| c.first().is_some_and(Value::is_number))
    };
    let parts: Vec<&Vec<Value>> = if is_point(first) {
        vec![a]
    } else {
        a.iter()
            .map(|part| {
                part.as_array()
                    .ok_or("coordinates are neither points nor lists of points")
            })
            .collect::<Result<_, _>>()?
    };
    let mut total = 0.0;
    for part in parts {
        let pts: Vec<(f64, f64)> = part
            .iter()
            .map(|p| point(Some(p)).ok_or("a coordinate is not an [x, y] pair of numbers"))
            .collect::<Result<_, _>>()?;
        total += pts
            .windows(2)
            .map(|w| euclid(w[0].0, w[0].1, w[1].0, w[1].1))
            .sum::<f64>();
    }
    if !total.is_finite() {
        return Err("coordinates are not finite".into());
    }
    Ok(Some(total))
}

/// Nav2 integer ids for a map's nodes: the map's own when every id is
/// `n<int>` (a graph that came from Nav2 keeps its numbering), else indices.
fn nav2_ids(map: &Map) -> (Vec<u64>, bool) {
    let parsed: Option<Vec<u64>> = map
        .nodes()
        .iter()
        .map(|n| {
            let k: u64 = n.id.strip_prefix('n')?.parse().ok()?;
            (format!("n{k}") == n.id).then_some(k)
        })
        .collect();
    match parsed {
        Some(ids) => (ids, true),
        None => ((0..map.node_count() as u64).collect(), false),
    }
}

/// The map as a Nav2 GeoJSON route graph, which [`parse`] reads back to an
/// equal map (given the same name). Node ids that are not `n<int>`, kinds,
/// zones, regions, non-straight lengths and exact speed limits ride along in
/// `metadata.knowmesh`; speed limits also go in Nav2's own
/// `metadata.speed_limit` (a percentage of [`NAV2_DEFAULT_SPEED`]).
pub fn to_geojson(map: &Map) -> String {
    let (ids, native) = nav2_ids(map);
    let mut features = Vec::with_capacity(map.node_count() + map.edge_count());
    for (n, &id) in map.nodes().iter().zip(&ids) {
        let mut extra = JsonObject::new();
        if !native && n.id != format!("n{id}") {
            extra.insert("id".into(), json!(n.id));
        }
        if n.kind != NodeKind::Junction {
            extra.insert(
                "kind".into(),
                serde_json::to_value(n.kind).unwrap_or(Value::Null),
            );
        }
        if let Some(z) = &n.zone {
            extra.insert("zone".into(), json!(z));
        }
        if let Some(r) = &n.region {
            extra.insert("region".into(), json!(r));
        }
        let metadata = if extra.is_empty() {
            String::new()
        } else {
            format!(r#", "metadata": {}"#, json!({ "knowmesh": extra }))
        };
        features.push(format!(
            r#"{{ "type": "Feature", "properties": {{ "id": {id}, "frame": "map"{metadata} }}, "geometry": {{ "type": "Point", "coordinates": {} }} }}"#,
            json!([n.x, n.y])
        ));
    }
    let first_edge_id = ids.iter().max().map_or(0, |m| m.saturating_add(1));
    for (k, e) in map.edges().iter().enumerate() {
        let (a, b) = (map.node(e.origin), map.node(e.dest));
        let mut extra = JsonObject::new();
        let mut metadata = JsonObject::new();
        if let Some(z) = &e.zone {
            extra.insert("zone".into(), json!(z));
        }
        if e.length != euclid(a.x, a.y, b.x, b.y) {
            extra.insert("length".into(), json!(e.length));
        }
        if let Some(v) = e.speed_limit {
            metadata.insert("speed_limit".into(), json!(v / NAV2_DEFAULT_SPEED * 100.0));
            extra.insert("speed_limit".into(), json!(v));
        }
        if !extra.is_empty() {
            metadata.insert("knowmesh".into(), Value::Object(extra));
        }
        let metadata = if metadata.is_empty() {
            String::new()
        } else {
            format!(r#", "metadata": {}"#, Value::Object(metadata))
        };
        features.push(format!(
            r#"{{ "type": "Feature", "properties": {{ "id": {}, "startid": {}, "endid": {}{metadata} }}, "geometry": {{ "type": "LineString", "coordinates": {} }} }}"#,
            first_edge_id.saturating_add(k as u64),
            ids[e.origin as usize],
            ids[e.dest as usize],
            json!([[a.x, a.y], [b.x, b.y]])
        ));
    }
    // Laid out as Nav2's own files are: one feature a line.
    let mut out = String::from("{\n\"type\": \"FeatureCollection\",\n");
    out.push_str(&format!("\"name\": {},\n", json!(map.name())));
    if !map.zones().is_empty() {
        out.push_str(&format!(
            "\"knowmesh\": {},\n",
            json!({ "zones": map.zones() })
        ));
    }
    out.push_str("\"features\": [\n");
    out.push_str(&features.join(",\n"));
    out.push_str("\n]\n}\n");
    out
}
