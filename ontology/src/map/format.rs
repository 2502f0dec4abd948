//! The project's own map file format: TOML or JSON, one schema.
//!
//! Top level:
//! - `name` (optional): the map's name; the file stem when absent.
//! - `zones` (optional): `{ id, roughness? }`, floor zones with a base
//!   roughness `>= 1` (the world draws one when absent).
//! - `nodes`: `{ id, x, y, kind?, zone?, region? }`; `x`, `y` in metres,
//!   `kind` one of `port`, `charger`, `junction` (the default).
//! - `edges`: `{ origin, dest, length?, zone?, speed_limit?, bidirectional? }`;
//!   `length` in metres defaults to the straight distance between the nodes,
//!   `speed_limit` is in m/s, `bidirectional = true` also adds the reverse
//!   edge (a two-way corridor).
//!
//! Ids (nodes, zones, regions) must be key-safe (letters, digits, `_`, `-`;
//! see [`crate::ids`]): an unsafe id is refused with the sanitized id it could
//! use instead. Unknown fields are refused, naming the field, so that a typo
//! (`lenght`) never passes silently. Parse errors give the file, line and
//! column; validation errors the file and the node or edge (see [`Map::new`]).
//!
//! In TOML the arrays may be written as `[[nodes]]` tables or, more compactly,
//! as one inline table a line (the built-in maps do that):
//!
//! ```
//! let text = r#"
//! name = "tiny"
//! zones = [ { id = "wet", roughness = 1.5 } ]
//!
//! nodes = [
//!   { id = "p1", x = 0.0, y = 0.0, kind = "port" },
//!   { id = "p2", x = 4.0, y = 0.0, kind = "port" },
//!   { id = "j1", x = 2.0, y = 2.0 },
//! ]
//!
//! edges = [
//!   { origin = "p1", dest = "p2", bidirectional = true, zone = "wet" },
//!   { origin = "p1", dest = "j1", bidirectional = true },
//!   { origin = "j1", dest = "p2", bidirectional = true, speed_limit = 0.3 },
//! ]
//! "#;
//! let map = ontology::map::format::parse_toml(text, "tiny.toml", "tiny").unwrap();
//! assert_eq!((map.node_count(), map.edge_count()), (3, 6));
//! assert_eq!(map.edge(map.edge_idx("p1", "p2").unwrap()).length, 4.0);
//! assert_eq!(map.zones()[0].roughness, Some(1.5));
//! ```
//!
//! The same map in JSON:
//! `{"name": "tiny", "zones": [{"id": "wet", "roughness": 1.5}],
//!   "nodes": [{"id": "p1", "x": 0, "y": 0, "kind": "port"}, ...],
//!   "edges": [{"origin": "p1", "dest": "p2", "bidirectional": true}, ...]}`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{file_stem, read_text, EdgeSpec, Map, MapError, Node, NodeKind, ZoneSpec};

/// A map file as written, before validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub zones: Vec<ZoneSpec>,
    #[serde(default)]
    pub nodes: Vec<Node>,
    #[serde(default)]
    pub edges: Vec<EdgeSpec>,
}

impl MapFile {
    /// Validates the file into a [`Map`]; `source` names it in errors.
    pub fn build(self, source: &str, default_name: &str) -> Result<Map, MapError> {
        let name = self.name.unwrap_or_else(|| default_name.to_string());
        Map::new(&name, source, self.nodes, self.edges)?.with_zones(source, self.zones)
    }

    /// The file that [`MapFile::build`] turns back into `map`: lengths only
    /// where they differ from the straight distance, and a pair of opposite
    /// edges with the same attributes, one after the other, as one
    /// bidirectional edge (edge order is kept, so the rebuilt map is equal).
    pub fn from_map(map: &Map) -> MapFile {
        let mut edges = Vec::with_capacity(map.edge_count());
        let all = map.edges();
        let mut i = 0;
        while i < all.len() {
            let e = &all[i];
            let straight = map.distance(e.origin, e.dest);
            let length = (e.length != straight || e.origin == e.dest).then_some(e.length);
            let pair = all.get(i + 1).is_some_and(|r| {
                r.origin == e.dest
                    && r.dest == e.origin
                    && r.origin != r.dest
                    && r.length == e.length
                    && r.zone == e.zone
                    && r.speed_limit == e.speed_limit
            });
            edges.push(EdgeSpec {
                origin: map.node(e.origin).id.clone(),
                dest: map.node(e.dest).id.clone(),
                length,
                zone: e.zone.clone(),
                speed_limit: e.speed_limit,
                bidirectional: pair,
            });
            i += if pair { 2 } else { 1 };
        }
        MapFile {
            name: Some(map.name().to_string()),
            zones: map.zones().to_vec(),
            nodes: map.nodes().to_vec(),
            edges,
        }
    }
}

/// Parses and validates a TOML map. `source` names the text in errors.
pub fn parse_toml(text: &str, source: &str, default_name: &str) -> Result<Map, MapError> {
    let file: MapFile = toml::from_str(text).map_err(|e| {
        let at = e
            .span()
            .map(|s| {
                let (line, col) = line_col(text, s.start);
                format!("line {line}, column {col}: ")
            })
            .unwrap_or_default();
        MapError::Parse {
            file: source.to_string(),
            reason: format!("{at}{}", e.message().trim_end().replace('\n', "; ")),
        }
    })?;
    file.build(source, default_name)
}

/// Parses and validates a JSON map. `source` names the text in errors.
pub fn parse_json(text: &str, source: &str, default_name: &str) -> Result<Map, MapError> {
    let file: MapFile = serde_json::from_str(text).map_err(|e| MapError::Parse {
        file: source.to_string(),
        reason: json_reason(&e),
    })?;
    file.build(source, default_name)
}

/// Reads a `.toml` or `.json` map file (by extension; anything else is read as TOML).
pub fn load_file(path: &Path) -> Result<Map, MapError> {
    let text = read_text(path)?;
    let source = path.display().to_string();
    let name = file_stem(path);
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if is_json {
        parse_json(&text, &source, &name)
    } else {
        parse_toml(&text, &source, &name)
    }
}

/// The map in the TOML format, one node or edge a line, as the built-in maps are written.
pub fn to_toml(map: &Map) -> String {
    let file = MapFile::from_map(map);
    let mut out = String::new();
    out.push_str(&format!("name = {}\n", toml_str(map.name())));
    if !file.zones.is_empty() {
        out.push_str("\nzones = [\n");
        for z in &file.zones {
            let mut parts = vec![format!("id = {}", toml_str(&z.id))];
            if let Some(r) = z.roughness {
                parts.push(format!("roughness = {}", toml_f64(r)));
            }
            out.push_str(&inline(&parts));
        }
        out.push_str("]\n");
    }
    out.push_str("\nnodes = [\n");
    for n in &file.nodes {
        let mut parts = vec![
            format!("id = {}", toml_str(&n.id)),
            format!("x = {}", toml_f64(n.x)),
            format!("y = {}", toml_f64(n.y)),
        ];
        if n.kind != NodeKind::Junction {
            let kind = match n.kind {
                NodeKind::Port => "port",
                NodeKind::Charger => "charger",
                NodeKind::Junction => "junction",
            };
            parts.push(format!("kind = {}", toml_str(kind)));
        }
        if let Some(z) = &n.zone {
            parts.push(format!("zone = {}", toml_str(z)));
        }
        if let Some(r) = &n.region {
            parts.push(format!("region = {}", toml_str(r)));
        }
        out.push_str(&inline(&parts));
    }
    out.push_str("]\n\nedges = [\n");
    for e in &file.edges {
        let mut parts = vec![
            format!("origin = {}", toml_str(&e.origin)),
            format!("dest = {}", toml_str(&e.dest)),
        ];
        if e.bidirectional {
            parts.push("bidirectional = true".into());
        }
        if let Some(l) = e.length {
            parts.push(format!("length = {}", toml_f64(l)));
        }
        if let Some(z) = &e.zone {
            parts.push(format!("zone = {}", toml_str(z)));
        }
        if let Some(v) = e.speed_limit {
            parts.push(format!("speed_limit = {}", toml_f64(v)));
        }
        out.push_str(&inline(&parts));
    }
    out.push_str("]\n");
    out
}

/// The map in the JSON format (pretty-printed).
pub fn to_json(map: &Map) -> String {
    // A MapFile holds only strings, finite floats and bools: serializing cannot fail.
    serde_json::to_string_pretty(&MapFile::from_map(map)).unwrap_or_default() + "\n"
}

fn inline(parts: &[String]) -> String {
    format!("  {{ {} }},\n", parts.join(", "))
}

fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

fn toml_f64(v: f64) -> String {
    toml::Value::Float(v).to_string()
}

/// 1-based line and column (in characters) of a byte offset.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

pub(crate) fn json_reason(e: &serde_json::Error) -> String {
    // serde_json's Display already ends with "at line L column C"; put the place first.
    let msg = e.to_string();
    let msg = msg
        .rsplit_once(" at line ")
        .map_or(msg.as_str(), |(m, _)| m)
        .to_string();
    format!("line {}, column {}: {msg}", e.line(), e.column())
}
