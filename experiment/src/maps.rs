//! Maps of the experiment's grid beyond the built-in three.
//!
//! `corridor` is a small Nav2 route graph (GeoJSON, node ids and directed
//! edges as Nav2 writes them) with one obvious best path: a 15 m aisle and
//! a loop around a rack 2.3 times longer than the aisle between its ends,
//! two docks off the aisle. Sharing has little to win on it; what it shows
//! is whether sharing costs anything where nothing is to be won.

use ontology::map::{self, Map, MapError};

/// The built-in name of the corridor graph.
pub const CORRIDOR: &str = "corridor";

const CORRIDOR_GEOJSON: &str = include_str!("../maps/corridor_graph.geojson");

/// The small Nav2 graph with one obvious best path.
pub fn corridor() -> Result<Map, MapError> {
    map::nav2::parse(CORRIDOR_GEOJSON, "corridor_graph.geojson", CORRIDOR)
}

/// A map of the grid: [`CORRIDOR`], else what [`ontology::map::load`] loads
/// (a built-in name or a file).
pub fn load(spec: &str) -> Result<Map, MapError> {
    if spec == CORRIDOR {
        corridor()
    } else {
        map::load(spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The aisle is the best path between its ends, by far.
    #[test]
    fn the_corridor_has_one_obvious_best_path() {
        let m = corridor().unwrap();
        assert_eq!((m.node_count(), m.edge_count()), (11, 22));
        assert_eq!(m.name(), CORRIDOR);
        let (a, b) = (m.node_idx("n1").unwrap(), m.node_idx("n4").unwrap());
        let mut planner = planner::Planner::new(&m);
        let aisle = planner.dijkstra(a, b, |e| m.edge(e).length).unwrap();
        assert!((aisle.total - 9.0).abs() < 1e-9, "{aisle:?}");
        let loop_m = planner
            .dijkstra(a, b, |e| {
                let edge = m.edge(e);
                let on_aisle = m.node(edge.origin).y == 0.0 && m.node(edge.dest).y == 0.0;
                if on_aisle {
                    1e6
                } else {
                    edge.length
                }
            })
            .unwrap();
        assert!(
            (loop_m.total / aisle.total - 21.0 / 9.0).abs() < 1e-9,
            "{loop_m:?}"
        );
    }
}
