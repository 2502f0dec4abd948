//! The three built-in floor maps, stand-ins for the paper's three maps.
//!
//! Labyrinth-like warehouse floors (racks, aisles 3 to 3.5 m apart,
//! cross-aisles, ports on the corridors) with at least two distinct routes
//! between most port pairs, so that planning matters:
//! - `map1`, small: a worn, wet cross-aisle (zone `wet_aisle`, roughness 1.5)
//!   is the short way between the floor's two halves, so that a robot that
//!   has never driven it is misled by distance;
//! - `map2`, medium, with two one-way aisles;
//! - `map3`, a large warehouse (49 m x 24.5 m) with four regions named on
//!   its nodes.
//!
//! The maps are TOML files in `ontology/maps/`, embedded in the binary; each
//! starts with a plan of the floor. `gen_maps.py` there writes them.

use super::{format, Map, MapError};

/// Names of the built-in maps.
pub const NAMES: [&str; 3] = ["map1", "map2", "map3"];

const SOURCES: [&str; 3] = [
    include_str!("../../maps/map1.toml"),
    include_str!("../../maps/map2.toml"),
    include_str!("../../maps/map3.toml"),
];

const DESCRIPTIONS: [&str; 3] = [
    "small labyrinth floor (15 m x 8.5 m, 32 nodes, 7 ports); a wet, rough cross-aisle is the short way between its halves",
    "medium labyrinth floor (24 m x 15 m, 66 nodes, 10 ports, 2 chargers) with two one-way aisles",
    "large warehouse (49 m x 24.5 m, 138 nodes, 16 ports, 2 chargers) in four regions: receiving, storage_west, storage_east, shipping",
];

/// The built-in name `name` stands for: `map1`..`map3`, or `1`..`3`.
pub fn canonical(name: &str) -> Option<&'static str> {
    NAMES
        .iter()
        .enumerate()
        .find(|(i, n)| **n == name || name == (i + 1).to_string())
        .map(|(_, n)| *n)
}

fn index(name: &str) -> Result<usize, MapError> {
    let canon = canonical(name).ok_or_else(|| MapError::Unknown(name.to_string()))?;
    Ok(NAMES.iter().position(|n| *n == canon).unwrap_or(0))
}

/// Loads a built-in map by name (`map1`, `map2`, `map3`, or `1`..`3`).
pub fn load(name: &str) -> Result<Map, MapError> {
    let i = index(name)?;
    let source = format!("built-in {}", NAMES[i]);
    format::parse_toml(SOURCES[i], &source, NAMES[i])
}

/// One line saying what a built-in map is, or `None` for an unknown name.
pub fn describe(name: &str) -> Option<&'static str> {
    index(name).ok().map(|i| DESCRIPTIONS[i])
}

/// The embedded TOML text of a built-in map (to copy and edit).
pub fn source_text(name: &str) -> Option<&'static str> {
    index(name).ok().map(|i| SOURCES[i])
}
