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

use serde::Deserialize;
use serde_json::{json, Map as JsonObject, Value};

use super::format::json_reason;
use super::nav2_file::{
    polyline, Feature, FeatureCollection, Geometry, Obj, Position, Properties, Written,
};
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
fn feature_name(i: usize, props: Option<&Properties>) -> String {
    match props.and_then(|p| p.id.as_ref()) {
        Some(id) => format!("feature #{i} (id {})", id.raw),
        None => format!("feature #{i}"),
    }
}

/// Builds a map for the simulator from a parsed GeoJSON value.
pub fn from_value(root: &Value, source: &str, name: &str) -> Result<Map, MapError> {
    graph_from_value(root, source, name, Use::Simulator).map(|g| g.map)
}

/// [`from_value`] for `rules`, keeping Nav2's ids: the file read as a
/// GeoJSON `FeatureCollection` of serde types, its nodes, then its edges,
/// then the map built and checked with the ids lined up.
pub fn graph_from_value(
    root: &Value,
    source: &str,
    name: &str,
    rules: Use,
) -> Result<Nav2Graph, MapError> {
    let bad = |what: &str, reason: String| MapError::invalid(source, what, reason);
    // Every JSON value reads (the types are as lenient as Nav2's loader).
    let collection = Obj::<FeatureCollection>::deserialize(root)
        .map_err(|e| bad("top level", e.to_string()))?
        .0
        .filter(FeatureCollection::is_feature_collection)
        .ok_or_else(|| bad("top level", "not a GeoJSON FeatureCollection".into()))?;
    let features = collection
        .features()
        .ok_or_else(|| bad("top level", "no \"features\" array".into()))?;
    let mut reader = Reader::new(source, rules);
    let edge_features = reader.read_nodes(features)?;
    let edges = reader.read_edges(edge_features)?;
    let zones = match collection.zones() {
        None => Vec::new(),
        Some(Ok(z)) => z.clone(),
        Some(Err(e)) => return Err(bad("knowmesh.zones", e.clone())),
    };
    reader.finish(name, edges, zones)
}

/// An edge feature, read once every node is known.
struct EdgeFeature<'f> {
    index: usize,
    props: &'f Properties,
    /// `None` for an edge without geometry (its length is then the
    /// straight distance).
    geometry: Option<&'f Geometry>,
}

/// The edges as read: one spec per node pair (parallel edges share one),
/// the Nav2 ids each spec stands for, and every Nav2 edge in file order.
struct Edges {
    specs: Vec<EdgeSpec>,
    spec_ids: Vec<Vec<u64>>,
    nav2: Vec<(u64, u64, u64)>,
}

/// A graph being read for one [`Use`]: its nodes so far, Nav2's ids of
/// them, and what the rules noted.
struct Reader<'a> {
    source: &'a str,
    rules: Use,
    /// [`Use::Nav2`]'s rules, else the simulator's.
    nav2: bool,
    notes: Vec<String>,
    nodes: Vec<Node>,
    /// Nav2 node id -> (feature index, node position in `nodes`).
    by_nav2: HashMap<u64, (usize, usize)>,
    /// Node id (knowmesh's) -> feature index.
    by_safe: HashMap<String, usize>,
}

impl<'a> Reader<'a> {
    fn new(source: &'a str, rules: Use) -> Reader<'a> {
        Reader {
            source,
            rules,
            nav2: rules == Use::Nav2,
            notes: Vec::new(),
            nodes: Vec::new(),
            by_nav2: HashMap::new(),
            by_safe: HashMap::new(),
        }
    }

    fn bad(&self, what: String, reason: String) -> MapError {
        MapError::invalid(self.source, what, reason)
    }

    /// Reads every node, in file order, and returns the edge features;
    /// notes (Nav2's rules) or refuses (the simulator's) the rest.
    fn read_nodes<'f>(
        &mut self,
        features: &'f [Obj<Feature>],
    ) -> Result<Vec<EdgeFeature<'f>>, MapError> {
        // Features Nav2 skips: neither a node nor an edge.
        let mut skipped: Vec<String> = Vec::new();
        let mut edges = Vec::new();
        for (i, f) in features.iter().enumerate() {
            let f = f.get();
            let props = f.and_then(Feature::properties);
            let what = || feature_name(i, props);
            let props = props.ok_or_else(|| self.bad(what(), "has no properties".into()))?;
            let geometry = f.and_then(|f| f.geometry.as_ref());
            // An edge may come without geometry (its length is then the
            // straight distance); a node needs its point.
            let (kind, geometry) = match geometry {
                None if props.startid.is_some() => ("LineString", None),
                None => return Err(self.bad(what(), "has no geometry".into())),
                Some(g) => (g.get().and_then(Geometry::kind).unwrap_or(""), g.get()),
            };
            match (kind, geometry) {
                ("Point", Some(g)) => self.read_node(i, props, g)?,
                ("LineString" | "MultiLineString", _) => edges.push(EdgeFeature {
                    index: i,
                    props,
                    geometry,
                }),
                ("", _) | (_, None) => return Err(self.bad(what(), "geometry has no type".into())),
                (other, _) if self.nav2 => skipped.push(format!("#{i} ({other})")),
                (other, _) => {
                    return Err(self.bad(
                        what(),
                        format!("geometry {other} is neither a node (Point) nor an edge (LineString, MultiLineString)"),
                    ))
                }
            }
        }
        if !skipped.is_empty() {
            self.notes.push(format!(
                "features {} are neither nodes (Point) nor edges (LineString, MultiLineString): Nav2 skips them, and so does knowmesh",
                skipped.join(", ")
            ));
        }
        if self.nav2 && edges.is_empty() {
            return Err(self.bad(
                "graph".into(),
                "has no edges (LineString or MultiLineString features): Nav2's route server refuses it too".into(),
            ));
        }
        Ok(edges)
    }

    /// Node feature `i`: its id, position and knowmesh's extras; a node id
    /// given twice keeps the last (Nav2's rules) or is refused.
    fn read_node(
        &mut self,
        i: usize,
        props: &Properties,
        geometry: &Geometry,
    ) -> Result<(), MapError> {
        let what = || feature_name(i, Some(props));
        let id = props.id.as_ref().and_then(|w| w.typed).ok_or_else(|| {
            self.bad(
                what(),
                "node has no non-negative integer properties.id".into(),
            )
        })?;
        let Position { x, y } = Position::of(geometry.coordinates.as_ref())
            .ok_or_else(|| self.bad(what(), "node coordinates are not [x, y] numbers".into()))?;
        let extra = props.knowmesh();
        let safe = match extra.and_then(|k| k.id.as_ref()) {
            None => format!("n{id}"),
            Some(w) => {
                let s = w.typed.as_deref().ok_or_else(|| {
                    self.bad(what(), "metadata.knowmesh.id is not a string".into())
                })?;
                check_id(s).map_err(|e| {
                    self.bad(
                        what(),
                        format!(
                            "unsafe node id {s:?}: {e} (use {:?} instead)",
                            sanitize_id(s)
                        ),
                    )
                })?;
                s.to_string()
            }
        };
        // Nav2 keeps the last node of an id (its id map is overwritten):
        // the edges and routes that name it mean that one.
        let replaces = match self.by_nav2.get(&id) {
            Some(&(j, k)) if self.nav2 => {
                self.notes.push(format!(
                    "node id {id} is given twice (features #{j} and #{i}): Nav2 keeps the last one for its edges and routes, \
                     and so does knowmesh; feature #{j} is left out"
                ));
                self.by_safe.remove(&self.nodes[k].id);
                Some(k)
            }
            Some(&(j, _)) => {
                return Err(self.bad(
                    what(),
                    format!("node id {id} is already used by feature #{j}"),
                ))
            }
            None => None,
        };
        if let Some(&j) = self.by_safe.get(&safe) {
            return Err(self.bad(
                what(),
                format!("node id {id} becomes {safe:?}, which feature #{j} already has"),
            ));
        }
        let node = Node {
            id: safe.clone(),
            x,
            y,
            kind: match extra.and_then(|k| k.kind.as_ref()) {
                None => NodeKind::Junction,
                Some(w) => w.typed.ok_or_else(|| {
                    self.bad(
                        what(),
                        format!(
                            "metadata.knowmesh.kind {} is not port, charger or junction",
                            w.raw
                        ),
                    )
                })?,
            },
            zone: opt_str(extra.and_then(|k| k.zone.as_ref()), "zone")
                .map_err(|r| self.bad(what(), r))?,
            region: opt_str(extra.and_then(|k| k.region.as_ref()), "region")
                .map_err(|r| self.bad(what(), r))?,
        };
        self.by_safe.insert(safe, i);
        match replaces {
            Some(k) => {
                self.by_nav2.insert(id, (i, k));
                self.nodes[k] = node;
            }
            None => {
                self.by_nav2.insert(id, (i, self.nodes.len()));
                self.nodes.push(node);
            }
        }
        Ok(())
    }

    /// Reads every edge, in file order: its end nodes, length and speed
    /// limit; parallel edges become one spec, the shorter length.
    fn read_edges(&mut self, features: Vec<EdgeFeature>) -> Result<Edges, MapError> {
        let mut edges = Edges {
            specs: Vec::with_capacity(features.len()),
            spec_ids: Vec::with_capacity(features.len()),
            nav2: Vec::with_capacity(features.len()),
        };
        // Node pair -> its spec in `specs` (parallel edges share one).
        let mut seen: HashMap<(usize, usize), usize> = HashMap::new();
        let nav2_node_ids: Vec<u64> = {
            let mut ids = vec![0; self.nodes.len()];
            for (&id, &(_, n)) in &self.by_nav2 {
                ids[n] = id;
            }
            ids
        };
        for EdgeFeature {
            index: i,
            props,
            geometry,
        } in features
        {
            let what = || feature_name(i, Some(props));
            let end = |key: &str, field: &Option<Written<u64>>| -> Result<usize, MapError> {
                let id = field.as_ref().and_then(|w| w.typed).ok_or_else(|| {
                    self.bad(
                        what(),
                        format!("edge has no non-negative integer properties.{key}"),
                    )
                })?;
                self.by_nav2.get(&id).map(|&(_, n)| n).ok_or_else(|| {
                    self.bad(what(), format!("{key} {id} is not a node of the graph"))
                })
            };
            let (o, d) = (end("startid", &props.startid)?, end("endid", &props.endid)?);
            // An edge without an id gets its feature's position (Nav2 requires ids).
            let nav2_id = props.id.as_ref().and_then(|w| w.typed).unwrap_or(i as u64);
            edges
                .nav2
                .push((nav2_id, nav2_node_ids[o], nav2_node_ids[d]));
            let extra = props.knowmesh();
            let polyline = polyline_length(geometry.and_then(|g| g.coordinates.as_ref()))
                .map_err(|r| self.bad(what(), format!("edge geometry: {r}")))?;
            let mut length = match extra.and_then(|k| k.length.as_ref()) {
                Some(w) => Some(w.typed.filter(|l| l.is_finite() && *l > 0.0).ok_or_else(
                    || {
                        self.bad(
                            what(),
                            format!(
                                "metadata.knowmesh.length {} is not a positive number",
                                w.raw
                            ),
                        )
                    },
                )?),
                None => polyline.filter(|&l| l > 0.0),
            };
            let (a, b) = (&self.nodes[o], &self.nodes[d]);
            let straight = euclid(a.x, a.y, b.x, b.y);
            if self.nav2 && length.is_none() && straight <= 0.0 {
                self.notes.push(format!(
                    "edge {nav2_id} ({} to {}) has no length (its nodes coincide): knowmesh gives it {NAV2_ZERO_LENGTH_M} m, \
                     so it is priced near 0 s, as Nav2's DistanceScorer prices it, until a robot drives it",
                    a.id, b.id
                ));
                length = Some(NAV2_ZERO_LENGTH_M);
            }
            let speed_limit = self.speed_limit(props, nav2_id, &what)?;
            let spec = EdgeSpec {
                origin: self.nodes[o].id.clone(),
                dest: self.nodes[d].id.clone(),
                length,
                zone: opt_str(extra.and_then(|k| k.zone.as_ref()), "zone")
                    .map_err(|r| self.bad(what(), r))?,
                speed_limit,
                bidirectional: false,
            };
            match seen.get(&(o, d)) {
                Some(&k) => {
                    // A parallel edge: one knowmesh edge for the pair, the shorter length.
                    let len = |s: &EdgeSpec| s.length.unwrap_or(straight);
                    if len(&spec) < len(&edges.specs[k]) {
                        edges.specs[k].length = spec.length.or(Some(straight));
                    }
                    edges.spec_ids[k].push(nav2_id);
                }
                None => {
                    seen.insert((o, d), edges.specs.len());
                    edges.spec_ids.push(vec![nav2_id]);
                    edges.specs.push(spec);
                }
            }
        }
        Ok(edges)
    }

    /// An edge's speed limit, m/s: knowmesh's exact one, else Nav2's
    /// percentage of [`NAV2_DEFAULT_SPEED`] (0: none). One that is not a
    /// percentage is noted (Nav2's rules) or refused.
    fn speed_limit(
        &mut self,
        props: &Properties,
        nav2_id: u64,
        what: &dyn Fn() -> String,
    ) -> Result<Option<f64>, MapError> {
        Ok(
            match (
                props.knowmesh().and_then(|k| k.speed_limit.as_ref()),
                props.metadata().and_then(|m| m.speed_limit.as_ref()),
            ) {
                (Some(w), _) => Some(w.typed.ok_or_else(|| {
                    self.bad(
                        what(),
                        "metadata.knowmesh.speed_limit is not a number".into(),
                    )
                })?),
                (None, Some(w)) => match w.typed.filter(|p| p.is_finite() && *p >= 0.0) {
                    Some(pct) => (pct > 0.0).then_some(pct / 100.0 * NAV2_DEFAULT_SPEED),
                    None if self.nav2 => {
                        self.notes.push(format!(
                        "edge {nav2_id}: metadata.speed_limit {} is not a percentage >= 0; knowmesh assumes no limit on it",
                        w.raw
                    ));
                        None
                    }
                    None => {
                        return Err(self.bad(
                            what(),
                            format!("metadata.speed_limit {} is not a percentage >= 0", w.raw),
                        ))
                    }
                },
                (None, None) => None,
            },
        )
    }

    /// The map of the nodes and edges read, checked for the rules, with
    /// Nav2's ids lined up with its own node and edge order.
    fn finish(self, name: &str, edges: Edges, zones: Vec<ZoneSpec>) -> Result<Nav2Graph, MapError> {
        let Reader {
            source,
            rules,
            nav2,
            mut notes,
            nodes,
            by_nav2,
            ..
        } = self;
        let node_names: Vec<String> = nodes.iter().map(|n| n.id.clone()).collect();
        let order: Vec<(String, String)> = edges
            .specs
            .iter()
            .map(|s| (s.origin.clone(), s.dest.clone()))
            .collect();
        let map =
            Map::new_for(name, source, nodes, edges.specs, rules)?.with_zones(source, zones)?;
        if nav2 {
            notes.extend(map.reach_notes());
        }
        // Map edges by node pair, to line the ids up with the map's own edge order.
        let mut edge_ids = vec![Vec::new(); map.edge_count()];
        for ((origin, dest), ids) in order.iter().zip(edges.spec_ids) {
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
            edges: edges.nav2,
            merged,
            notes,
        })
    }
}

/// A `metadata.knowmesh` string (`null` reads as absent).
fn opt_str(field: Option<&Written<String>>, key: &str) -> Result<Option<String>, String> {
    match field {
        None => Ok(None),
        Some(w) => w
            .typed
            .clone()
            .map(Some)
            .ok_or_else(|| format!("metadata.knowmesh.{key} {} is not a string", w.raw)),
    }
}

/// Length of a LineString's or MultiLineString's coordinates (each part on
/// its own, [`polyline`]), `None` when there are none.
fn polyline_length(coordinates: Option<&Value>) -> Result<Option<f64>, &'static str> {
    let Some(parts) = polyline(coordinates)? else {
        return Ok(None);
    };
    let mut total = 0.0;
    for pts in &parts {
        total += pts
            .windows(2)
            .map(|w| euclid(w[0].x, w[0].y, w[1].x, w[1].y))
            .sum::<f64>();
    }
    if !total.is_finite() {
        return Err("coordinates are not finite");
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
