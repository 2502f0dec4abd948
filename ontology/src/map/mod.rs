//! Floor maps: nodes at positions in metres, directed edges between them.
//!
//! A [`Map`] is immutable once built and always valid: ids are key-safe and
//! unique, every edge joins two existing nodes, and lengths are finite and
//! positive. A map for the simulator ([`Use::Simulator`], the default) also
//! has every port reach every other port; a route graph beside a real robot
//! ([`Use::Nav2`]) need not, and [`Map::reach_notes`] says what cannot be
//! learned on it. Nodes and edges are addressed by dense indices
//! ([`NodeIdx`], [`EdgeIdx`]) so that estimators and planners use plain
//! arrays.
//!
//! Sources, all through [`load`]: three built-in maps ([`builtin`]), the
//! project's own TOML/JSON format ([`format`](mod@format)) and Nav2 GeoJSON route graphs
//! ([`nav2`]). Exports: [`to_toml`], [`to_json`], [`to_geojson`]; each reads
//! back to an equal map.
//!
//! Not for: path planning (the `planner` crate) or travel times (the world
//! and the estimators); a map only knows geometry and names.
//!
//! ```
//! let map = ontology::map::load("map1").unwrap();
//! let p1 = map.node_idx("p1").unwrap();
//! assert!(map.ports().contains(&p1));
//! let again = ontology::map::format::parse_toml(&ontology::map::to_toml(&map), "copy", "x").unwrap();
//! assert_eq!(again, map);
//! ```

pub mod builtin;
pub mod format;
pub mod nav2;
mod nav2_file;
mod reach;

use crate::FastHashMap as HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ids::{check_id, sanitize_id, IdError};

/// Dense index of a node in its [`Map`].
pub type NodeIdx = u32;
/// Dense index of a directed edge in its [`Map`].
pub type EdgeIdx = u32;

/// What a node is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum NodeKind {
    /// A place where tasks start and end (a pick or drop station).
    Port,
    /// A charging or battery-swap station.
    Charger,
    /// A plain waypoint: corridor crossing, aisle end.
    #[default]
    Junction,
}

/// A node of the floor map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Node {
    /// Key-safe id, unique in the map.
    pub id: String,
    /// Position in metres.
    pub x: f64,
    /// Position in metres.
    pub y: f64,
    /// Role of the node.
    #[serde(default)]
    pub kind: NodeKind,
    /// Floor zone, if the map names one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone: Option<String>,
    /// Region (for task generation), if the map names one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub region: Option<String>,
}

/// A directed edge as written in a map source (node ids, optional length).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeSpec {
    pub origin: String,
    pub dest: String,
    /// Length in metres; Euclidean distance between the nodes when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zone: Option<String>,
    /// Speed limit in m/s, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_limit: Option<f64>,
    /// Also add the reverse edge (a two-way corridor).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub bidirectional: bool,
}

/// A floor zone named by the map, with an optional base roughness
/// (the world draws one when absent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZoneSpec {
    /// Key-safe zone id.
    pub id: String,
    /// Base roughness `rho0 >= 1` of the floor in this zone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roughness: Option<f64>,
}

/// A directed edge of a built [`Map`].
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    pub origin: NodeIdx,
    pub dest: NodeIdx,
    /// Length in metres (finite, > 0).
    pub length: f64,
    /// Zone named by the map, if any (the world falls back to a 5 m grid).
    pub zone: Option<String>,
    /// Speed limit in m/s, if any.
    pub speed_limit: Option<f64>,
}

/// Why a map is refused. `file` names the file (or the built-in map) it
/// came from; `what` the node, edge, feature or line; `reason` what is wrong.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MapError {
    #[error("{file}: {what}: {reason}")]
    Invalid {
        file: String,
        what: String,
        reason: String,
    },
    #[error("{file}: cannot read: {reason}")]
    Io { file: String, reason: String },
    #[error("{file}: {reason}")]
    Parse { file: String, reason: String },
    #[error("unknown map {0:?} (built-in maps: map1, map2, map3; or give a file path)")]
    Unknown(String),
}

impl MapError {
    pub(crate) fn invalid(file: &str, what: impl Into<String>, reason: impl Into<String>) -> Self {
        MapError::Invalid {
            file: file.to_string(),
            what: what.into(),
            reason: reason.into(),
        }
    }
}

/// What a map is loaded for: each use checks what it needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Use {
    /// The simulator (`knowmesh agent`, `launch`, `experiment`, `plan`):
    /// robots are sent from port to port, so every port must reach every
    /// other one (every node, when the map names no ports).
    #[default]
    Simulator,
    /// A route graph beside a real robot (`knowmesh nav2`): what Nav2's
    /// route server loads, whatever the robot can or cannot drive. Isolated
    /// nodes, dead ends and parts that robots cannot drive between are
    /// kept; [`Map::reach_notes`] says what that costs, and
    /// [`nav2`](mod@nav2) what else it accepts for Nav2's sake.
    Nav2,
}

/// A validated floor map.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    name: String,
    nodes: Vec<Node>,
    edges: Vec<Edge>,
    node_index: HashMap<String, NodeIdx>,
    edge_index: HashMap<(NodeIdx, NodeIdx), EdgeIdx>,
    out_edges: Vec<Vec<EdgeIdx>>,
    zones: Vec<ZoneSpec>,
}

impl Map {
    /// Builds and validates a map for the simulator ([`Use::Simulator`]).
    /// `source` names where it came from, for errors.
    ///
    /// Refused: no nodes, unsafe or duplicate ids (node, zone, region), a
    /// position that is not finite, an edge to a missing node, a duplicate
    /// edge, a length or speed limit that is not finite and positive, a
    /// zero-length edge (coinciding nodes, or a self-loop, without an explicit
    /// length), and a port that cannot reach every other port and be reached
    /// from it. A map without ports treats every node as a port, so its whole
    /// graph must be strongly connected.
    pub fn new(
        name: &str,
        source: &str,
        nodes: Vec<Node>,
        edge_specs: Vec<EdgeSpec>,
    ) -> Result<Map, MapError> {
        Map::new_for(name, source, nodes, edge_specs, Use::Simulator)
    }

    /// [`Map::new`] for a use: [`Use::Nav2`] checks everything but the
    /// ports' connections.
    pub fn new_for(
        name: &str,
        source: &str,
        nodes: Vec<Node>,
        edge_specs: Vec<EdgeSpec>,
        rules: Use,
    ) -> Result<Map, MapError> {
        if nodes.is_empty() {
            return Err(MapError::invalid(source, "map", "has no nodes"));
        }
        let mut node_index = HashMap::with_capacity_and_hasher(nodes.len(), Default::default());
        for (i, n) in nodes.iter().enumerate() {
            check_id(&n.id).map_err(|e| id_err(source, "node", &n.id, e))?;
            if !(n.x.is_finite() && n.y.is_finite()) {
                return Err(MapError::invalid(
                    source,
                    format!("node {:?}", n.id),
                    "position is not finite",
                ));
            }
            if let Some(z) = &n.zone {
                check_id(z)
                    .map_err(|e| id_err(source, &format!("zone of node {:?}:", n.id), z, e))?;
            }
            if let Some(r) = &n.region {
                check_id(r)
                    .map_err(|e| id_err(source, &format!("region of node {:?}:", n.id), r, e))?;
            }
            if node_index.insert(n.id.clone(), i as NodeIdx).is_some() {
                return Err(MapError::invalid(
                    source,
                    format!("node {:?}", n.id),
                    "duplicate node id",
                ));
            }
        }
        let mut edges = Vec::with_capacity(edge_specs.len() * 2);
        let mut edge_index =
            HashMap::with_capacity_and_hasher(edge_specs.len() * 2, Default::default());
        for spec in &edge_specs {
            let what = || format!("edge {}->{}", spec.origin, spec.dest);
            let o = *node_index.get(&spec.origin).ok_or_else(|| {
                MapError::invalid(
                    source,
                    what(),
                    format!("origin node {:?} does not exist", spec.origin),
                )
            })?;
            let d = *node_index.get(&spec.dest).ok_or_else(|| {
                MapError::invalid(
                    source,
                    what(),
                    format!("destination node {:?} does not exist", spec.dest),
                )
            })?;
            let (a, b) = (&nodes[o as usize], &nodes[d as usize]);
            let length = match spec.length {
                Some(l) if !(l.is_finite() && l > 0.0) => {
                    return Err(MapError::invalid(
                        source,
                        what(),
                        format!("length {l} is not finite and positive"),
                    ))
                }
                Some(l) => l,
                // A self-loop (Nav2 graphs have them) is kept only with an
                // explicit length: it can never shorten a path, so it is harmless.
                None if o == d => {
                    return Err(MapError::invalid(
                        source,
                        what(),
                        "edge is a self-loop without a length; give it a length or drop it",
                    ))
                }
                None => {
                    let l = euclid(a.x, a.y, b.x, b.y);
                    if l <= 0.0 {
                        return Err(MapError::invalid(
                            source,
                            what(),
                            "nodes coincide, so the length is zero; give a length",
                        ));
                    }
                    l
                }
            };
            if let Some(v) = spec.speed_limit {
                if !(v.is_finite() && v > 0.0) {
                    return Err(MapError::invalid(
                        source,
                        what(),
                        format!("speed limit {v} is not finite and positive"),
                    ));
                }
            }
            if let Some(z) = &spec.zone {
                check_id(z).map_err(|e| id_err(source, &format!("zone of {}:", what()), z, e))?;
            }
            let mut push = |o: NodeIdx, d: NodeIdx| -> Result<(), MapError> {
                let idx = edges.len() as EdgeIdx;
                if edge_index.insert((o, d), idx).is_some() {
                    return Err(MapError::invalid(
                        source,
                        format!("edge {}->{}", nodes[o as usize].id, nodes[d as usize].id),
                        "duplicate edge (two edges with the same origin and destination)",
                    ));
                }
                edges.push(Edge {
                    origin: o,
                    dest: d,
                    length,
                    zone: spec.zone.clone(),
                    speed_limit: spec.speed_limit,
                });
                Ok(())
            };
            push(o, d)?;
            if spec.bidirectional && o != d {
                push(d, o)?;
            }
        }
        let mut out_edges = vec![Vec::new(); nodes.len()];
        for (i, e) in edges.iter().enumerate() {
            out_edges[e.origin as usize].push(i as EdgeIdx);
        }
        let map = Map {
            name: name.to_string(),
            nodes,
            edges,
            node_index,
            edge_index,
            out_edges,
            zones: Vec::new(),
        };
        if rules == Use::Simulator {
            map.check_ports_connected(source)?;
        }
        Ok(map)
    }

    /// Every port must reach every other port (else tasks could be impossible).
    fn check_ports_connected(&self, source: &str) -> Result<(), MapError> {
        let ports: Vec<NodeIdx> = self.ports();
        let Some(&first) = ports.first() else {
            return Ok(());
        };
        let fwd = self.reachable(first, false);
        let bwd = self.reachable(first, true);
        let (noun, why) = if self.has_ports() {
            ("port", "")
        } else {
            (
                "node",
                " (the map declares no ports, so every node is a task target)",
            )
        };
        for &p in &ports {
            let (id, first_id) = (&self.nodes[p as usize].id, &self.nodes[first as usize].id);
            let reason = match (fwd[p as usize], bwd[p as usize]) {
                (true, true) => continue,
                (false, _) => format!("unreachable: no path from {first_id:?} to it{why}"),
                (true, false) => format!("unreachable: no path from it to {first_id:?}{why}"),
            };
            return Err(MapError::invalid(source, format!("{noun} {id:?}"), reason));
        }
        Ok(())
    }

    fn reachable(&self, from: NodeIdx, reverse: bool) -> Vec<bool> {
        let mut next: Vec<Vec<NodeIdx>> = vec![Vec::new(); self.nodes.len()];
        for e in &self.edges {
            if reverse {
                next[e.dest as usize].push(e.origin);
            } else {
                next[e.origin as usize].push(e.dest);
            }
        }
        let mut seen = vec![false; self.nodes.len()];
        let mut stack = vec![from];
        seen[from as usize] = true;
        while let Some(n) = stack.pop() {
            for &m in &next[n as usize] {
                if !seen[m as usize] {
                    seen[m as usize] = true;
                    stack.push(m);
                }
            }
        }
        seen
    }

    /// Declares the map's named zones (with optional base roughness).
    pub fn with_zones(mut self, source: &str, zones: Vec<ZoneSpec>) -> Result<Map, MapError> {
        let mut seen = std::collections::HashSet::new();
        for z in &zones {
            check_id(&z.id).map_err(|e| id_err(source, "zone", &z.id, e))?;
            if !seen.insert(z.id.clone()) {
                return Err(MapError::invalid(
                    source,
                    format!("zone {:?}", z.id),
                    "duplicate zone id",
                ));
            }
            if let Some(r) = z.roughness {
                if !(r.is_finite() && r >= 1.0) {
                    return Err(MapError::invalid(
                        source,
                        format!("zone {:?}", z.id),
                        format!("roughness {r} must be finite and >= 1"),
                    ));
                }
            }
        }
        self.zones = zones;
        Ok(self)
    }

    /// Zones the map declares (edges and nodes may name others, which get drawn defaults).
    pub fn zones(&self) -> &[ZoneSpec] {
        &self.zones
    }

    /// The declared zone with this id, if any.
    pub fn zone(&self, id: &str) -> Option<&ZoneSpec> {
        self.zones.iter().find(|z| z.id == id)
    }

    /// The zone an edge belongs to by the map: the edge's own, else its origin node's.
    pub fn edge_zone(&self, e: EdgeIdx) -> Option<&str> {
        let edge = &self.edges[e as usize];
        edge.zone
            .as_deref()
            .or(self.nodes[edge.origin as usize].zone.as_deref())
    }

    /// The map's name (`map1`, or the file stem).
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }
    pub fn node(&self, i: NodeIdx) -> &Node {
        &self.nodes[i as usize]
    }
    pub fn edge(&self, e: EdgeIdx) -> &Edge {
        &self.edges[e as usize]
    }
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }
    pub fn edge_count(&self) -> usize {
        self.edges.len()
    }
    /// Index of the node with this id.
    pub fn node_idx(&self, id: &str) -> Option<NodeIdx> {
        self.node_index.get(id).copied()
    }
    /// Index of the edge between two node indices.
    pub fn edge_between(&self, o: NodeIdx, d: NodeIdx) -> Option<EdgeIdx> {
        self.edge_index.get(&(o, d)).copied()
    }
    /// Index of the edge between two node ids.
    pub fn edge_idx(&self, origin: &str, dest: &str) -> Option<EdgeIdx> {
        self.edge_between(self.node_idx(origin)?, self.node_idx(dest)?)
    }
    /// Edges leaving a node.
    pub fn out_edges(&self, n: NodeIdx) -> &[EdgeIdx] {
        &self.out_edges[n as usize]
    }
    /// Node ids of an edge.
    pub fn edge_ids(&self, e: EdgeIdx) -> (&str, &str) {
        let edge = &self.edges[e as usize];
        (
            &self.nodes[edge.origin as usize].id,
            &self.nodes[edge.dest as usize].id,
        )
    }
    /// Whether any node is declared a port.
    pub fn has_ports(&self) -> bool {
        self.nodes.iter().any(|n| n.kind == NodeKind::Port)
    }
    /// Ports, or every node when the map has none.
    pub fn ports(&self) -> Vec<NodeIdx> {
        let ports: Vec<NodeIdx> = (0..self.nodes.len() as NodeIdx)
            .filter(|&i| self.nodes[i as usize].kind == NodeKind::Port)
            .collect();
        if ports.is_empty() {
            (0..self.nodes.len() as NodeIdx).collect()
        } else {
            ports
        }
    }
    /// Chargers (nodes of kind `charger`), possibly none.
    pub fn chargers(&self) -> Vec<NodeIdx> {
        (0..self.nodes.len() as NodeIdx)
            .filter(|&i| self.nodes[i as usize].kind == NodeKind::Charger)
            .collect()
    }
    /// Regions named on nodes, sorted and without repeats (empty when the map names none).
    pub fn regions(&self) -> Vec<&str> {
        let mut r: Vec<&str> = self
            .nodes
            .iter()
            .filter_map(|n| n.region.as_deref())
            .collect();
        r.sort_unstable();
        r.dedup();
        r
    }
    /// Bounding box `(min_x, min_y, max_x, max_y)`.
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        self.nodes.iter().fold(
            (
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), n| (a.min(n.x), b.min(n.y), c.max(n.x), d.max(n.y)),
        )
    }
    /// Straight-line distance between two nodes, in metres.
    pub fn distance(&self, a: NodeIdx, b: NodeIdx) -> f64 {
        let (a, b) = (&self.nodes[a as usize], &self.nodes[b as usize]);
        euclid(a.x, a.y, b.x, b.y)
    }
    /// The map as edge specs (one per directed edge, explicit lengths), for export.
    pub fn edge_specs(&self) -> Vec<EdgeSpec> {
        self.edges
            .iter()
            .map(|e| EdgeSpec {
                origin: self.nodes[e.origin as usize].id.clone(),
                dest: self.nodes[e.dest as usize].id.clone(),
                length: Some(e.length),
                zone: e.zone.clone(),
                speed_limit: e.speed_limit,
                bidirectional: false,
            })
            .collect()
    }
}

/// Loads a map: a built-in name (`map1`, `map2`, `map3`, or just `1`..`3`),
/// or a file path read by its extension: `.toml` and `.json` in the
/// project's own format ([`format`](mod@format)), `.geojson` as a Nav2 route graph
/// ([`nav2`]); a `.json` file whose top level is a GeoJSON
/// `FeatureCollection` is read as Nav2 too.
pub fn load(spec: &str) -> Result<Map, MapError> {
    load_for(spec, Use::Simulator)
}

/// [`load`] by the rules of `rules`: a Nav2 graph file is checked for that
/// use ([`nav2::load_graph`]); built-in maps and the project's own format
/// are the simulator's, and always meet its rules.
pub fn load_for(spec: &str, rules: Use) -> Result<Map, MapError> {
    if let Some(name) = builtin::canonical(spec) {
        return builtin::load(name);
    }
    let path = Path::new(spec);
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("toml") => format::load_file(path),
        Some("geojson") => nav2::load_graph(path, rules).map(|g| g.map),
        Some("json") => {
            let text = read_text(path)?;
            let source = path.display().to_string();
            let name = file_stem(path);
            if nav2::looks_like_feature_collection(&text) {
                nav2::parse_graph(&text, &source, &name, rules).map(|g| g.map)
            } else {
                format::parse_json(&text, &source, &name)
            }
        }
        None if !path.exists() => Err(MapError::Unknown(spec.to_string())),
        _ => Err(MapError::Parse {
            file: spec.to_string(),
            reason: "unsupported file type: expected .toml, .json or .geojson".into(),
        }),
    }
}

pub use format::{to_json, to_toml};
pub use nav2::to_geojson;

/// Straight-line distance; the one formula used everywhere, so that lengths
/// computed on import and on export agree to the bit.
pub(crate) fn euclid(ax: f64, ay: f64, bx: f64, by: f64) -> f64 {
    let (dx, dy) = (bx - ax, by - ay);
    (dx * dx + dy * dy).sqrt()
}

pub(crate) fn read_text(path: &Path) -> Result<String, MapError> {
    std::fs::read_to_string(path).map_err(|e| MapError::Io {
        file: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// Default map name of a file: its stem.
pub(crate) fn file_stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

fn id_err(source: &str, what: &str, id: &str, e: IdError) -> MapError {
    let suggestion = sanitize_id(id);
    let hint = if check_id(&suggestion).is_ok() && suggestion != id {
        format!(" (use {suggestion:?} instead)")
    } else {
        String::new()
    };
    MapError::invalid(
        source,
        format!("{what} {id:?}"),
        format!("unsafe id: {e}{hint}"),
    )
}

#[cfg(test)]
mod tests;
