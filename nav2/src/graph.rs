//! The robot's route graph, as knowmesh and Nav2 both see it: the
//! knowmesh [`Map`] the fleet shares, and Nav2's uint16
//! node and edge ids, both ways.

use std::collections::BTreeMap;
use std::path::Path;

use ontology::map::nav2::{load_graph, Nav2Graph};
use ontology::map::Use;
use ontology::{EdgeIdx, Map};

use crate::msgs::{EdgeCost, Point, Route};

/// How far a route message's node position may be from the graph's (Nav2
/// keeps coordinates as 32-bit floats).
pub const POSITION_TOLERANCE_M: f64 = 0.05;

/// A graph that knowmesh cannot use with Nav2.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    #[error(transparent)]
    Map(#[from] ontology::MapError),
    #[error("{file}: {what} id {id} does not fit Nav2's uint16 ids (at most 65535)")]
    Id {
        file: String,
        what: &'static str,
        id: u64,
    },
}

/// A route whose edges are not this graph's: the robot runs another graph.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct WrongGraph(pub String);

/// The graph, with its Nav2 ids.
#[derive(Debug)]
pub struct Graph {
    nav2: Nav2Graph,
    /// Map edges each Nav2 edge id stands for (several where ids repeat).
    by_id: BTreeMap<u16, Vec<EdgeIdx>>,
}

impl Graph {
    /// Loads a Nav2 GeoJSON route graph by Nav2's rules ([`Use::Nav2`]:
    /// any graph its route server loads) and checks that its ids are the
    /// uint16s that Nav2's messages carry.
    pub fn load(path: &Path) -> Result<Graph, GraphError> {
        Graph::new(load_graph(path, Use::Nav2)?, &path.display().to_string())
    }

    pub fn new(nav2: Nav2Graph, file: &str) -> Result<Graph, GraphError> {
        let fits = |what: &'static str, id: u64| {
            u16::try_from(id).map_err(|_| GraphError::Id {
                file: file.to_string(),
                what,
                id,
            })
        };
        for &n in &nav2.node_ids {
            fits("node", n)?;
        }
        let mut by_id: BTreeMap<u16, Vec<EdgeIdx>> = BTreeMap::new();
        for (e, ids) in nav2.edge_ids.iter().enumerate() {
            for &id in ids {
                by_id
                    .entry(fits("edge", id)?)
                    .or_default()
                    .push(e as EdgeIdx);
            }
        }
        Ok(Graph { nav2, by_id })
    }

    pub fn map(&self) -> &Map {
        &self.nav2.map
    }

    pub fn into_map(self) -> Map {
        self.nav2.map
    }

    /// The map edge of Nav2 edge `id` from node `start` to `end`.
    pub fn edge(&self, id: u16, start: u16, end: u16) -> Option<EdgeIdx> {
        self.nav2.edge(id as u64, start as u64, end as u64)
    }

    /// The map node of Nav2 node `id`.
    pub fn node_id(&self, id: u16) -> Option<&str> {
        let n = self.nav2.node(id as u64)?;
        Some(self.nav2.map.node(n).id.as_str())
    }

    /// Warnings worth printing at start: what the graph's rules let through
    /// that knowmesh cannot learn or push as Nav2 would ([`Nav2Graph::notes`]:
    /// isolated nodes, dead ends, parts robots cannot drive between, ...),
    /// repeated ids, merged parallel edges, and an edge id 0 (which Nav2's
    /// feedback also uses for "none").
    pub fn warnings(&self) -> Vec<String> {
        let mut out = self.nav2.notes.clone();
        let repeated = self.nav2.repeated_ids();
        if !repeated.is_empty() {
            out.push(format!(
                "edge ids {repeated:?} are each used by several edges: Nav2 scores an id once, \
                 so each gets the largest of their estimates"
            ));
        }
        for ids in &self.nav2.merged {
            out.push(format!(
                "edges {ids:?} join the same two nodes: knowmesh learns them as one edge and \
                 pushes its estimate to each"
            ));
        }
        if self.by_id.contains_key(&0) {
            out.push(
                "the graph has an edge with id 0, which Nav2's feedback also uses for \
                 \"no edge\": completions at the end of that edge may be missed"
                    .into(),
            );
        }
        out
    }

    /// Checks that a route's nodes and edges are this graph's: ids known,
    /// positions where the graph has them.
    pub fn check_route(&self, route: &Route) -> Result<(), WrongGraph> {
        let map = &self.nav2.map;
        let near = |p: &Point, n: ontology::NodeIdx| {
            let node = map.node(n);
            (p.x - node.x).hypot(p.y - node.y) <= POSITION_TOLERANCE_M
        };
        for rn in &route.nodes {
            let n = self.nav2.node(rn.nodeid as u64).ok_or_else(|| {
                WrongGraph(format!(
                    "the route names node {}, which the graph does not have",
                    rn.nodeid
                ))
            })?;
            if !near(&rn.position, n) {
                let node = map.node(n);
                return Err(WrongGraph(format!(
                    "the route puts node {} at ({:.2}, {:.2}), the graph at ({:.2}, {:.2})",
                    rn.nodeid, rn.position.x, rn.position.y, node.x, node.y
                )));
            }
        }
        for re in &route.edges {
            let candidates = self.by_id.get(&re.edgeid).ok_or_else(|| {
                WrongGraph(format!(
                    "the route names edge {}, which the graph does not have",
                    re.edgeid
                ))
            })?;
            let fits = candidates.iter().any(|&e| {
                let edge = map.edge(e);
                near(&re.start, edge.origin) && near(&re.end, edge.dest)
            });
            if !fits {
                return Err(WrongGraph(format!(
                    "the route's edge {} runs from ({:.2}, {:.2}) to ({:.2}, {:.2}), \
                     which no edge {} of the graph does",
                    re.edgeid, re.start.x, re.start.y, re.end.x, re.end.y, re.edgeid
                )));
            }
        }
        Ok(())
    }

    /// Every Nav2 edge id with its cost: `cost(e)` of the map edge it
    /// stands for, the largest where an id stands for several.
    /// The Nav2 ids of `edges` (map edges): each of theirs, and an id
    /// shared by several edges as soon as one of them is given.
    pub fn ids_of(&self, edges: &[EdgeIdx]) -> std::collections::BTreeSet<u16> {
        self.by_id
            .iter()
            .filter(|(_, es)| es.iter().any(|e| edges.contains(e)))
            .map(|(&id, _)| id)
            .collect()
    }

    pub fn costs(&self, mut cost: impl FnMut(EdgeIdx) -> f64) -> Vec<EdgeCost> {
        let mut per_edge: Vec<Option<f64>> = vec![None; self.nav2.map.edge_count()];
        let mut of = |e: EdgeIdx| *per_edge[e as usize].get_or_insert_with(|| cost(e));
        self.by_id
            .iter()
            .map(|(&id, edges)| EdgeCost {
                edgeid: id,
                cost: edges.iter().map(|&e| of(e)).fold(f64::MIN, f64::max) as f32,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{RouteEdge, RouteNode};

    fn depot() -> Graph {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/nav2/depot_graph.geojson");
        Graph::load(&p).unwrap()
    }

    fn point(g: &Graph, nav2: u16) -> Point {
        let n = g.map().node_idx(g.node_id(nav2).unwrap()).unwrap();
        let node = g.map().node(n);
        Point {
            x: node.x,
            y: node.y,
            z: 0.0,
        }
    }

    #[test]
    fn repeated_ids_get_the_largest_estimate_and_a_warning() {
        let g = depot();
        assert!(g.warnings().iter().any(|w| w.contains("largest")));
        let costs = g.costs(|e| e as f64);
        let ids: Vec<u16> = costs.iter().map(|c| c.edgeid).collect();
        assert!(ids.windows(2).all(|w| w[0] < w[1]), "one cost per id");
        for c in &costs {
            let max = g.by_id[&c.edgeid].iter().max().unwrap();
            assert_eq!(c.cost, *max as f32);
        }
    }

    #[test]
    fn routes_of_another_graph_are_refused_with_what_differs() {
        let g = depot();
        let (&id, edges) = g.by_id.iter().next().unwrap();
        let e = g.map().edge(edges[0]);
        let at = |n: ontology::NodeIdx| {
            let node = g.map().node(n);
            Point {
                x: node.x,
                y: node.y,
                z: 0.0,
            }
        };
        let good = Route {
            edges: vec![RouteEdge {
                edgeid: id,
                start: at(e.origin),
                end: at(e.dest),
            }],
            ..Default::default()
        };
        assert_eq!(g.check_route(&good), Ok(()));
        let mut unknown = good.clone();
        unknown.edges[0].edgeid = 60_000;
        assert!(g
            .check_route(&unknown)
            .unwrap_err()
            .0
            .contains("edge 60000"));
        let mut moved = good.clone();
        moved.edges[0].end.x += 3.0;
        assert!(g.check_route(&moved).is_err());
        let node = Route {
            nodes: vec![RouteNode {
                nodeid: 0,
                position: Point {
                    x: 99.0,
                    ..point(&g, 0)
                },
            }],
            ..Default::default()
        };
        assert!(g.check_route(&node).unwrap_err().0.contains("node 0"));
    }
}
