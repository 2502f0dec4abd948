//! Shortest paths on estimated edge costs: Dijkstra and A* over a CSR
//! adjacency built once from a [`Map`], with a search workspace reused
//! across calls.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use ontology::map::{EdgeIdx, Map, NodeIdx};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A planned route: the nodes visited, the edges driven and what each edge
/// was estimated to cost when the plan was made.
///
/// Invariants of every path a [`Planner`] returns: `nodes.len() ==
/// edges.len() + 1` (a plan from a node to itself is `nodes == [from]` and
/// no edges), edge `i` leads from `nodes[i]` to `nodes[i + 1]`,
/// `edge_costs[i]` is exactly the value the cost callback gave for
/// `edges[i]`, and `total` is their sum, added up in path order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub nodes: Vec<NodeIdx>,
    pub edges: Vec<EdgeIdx>,
    /// Estimated cost of each edge (seconds, for the estimators of this project).
    pub edge_costs: Vec<f64>,
    /// Estimated cost of the whole path.
    pub total: f64,
}

impl Path {
    /// Number of edges.
    pub fn len(&self) -> usize {
        self.edges.len()
    }
    /// True when the plan drives no edge (start and goal coincide).
    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }
}

/// Why no plan was made. Messages name nodes by their map ids.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    #[error("node index {node} is out of range: the map has {node_count} nodes")]
    NodeOutOfRange { node: NodeIdx, node_count: usize },
    #[error("no path from {from} to {to}: every route is missing or runs through a closed (infinite-cost) edge")]
    Unreachable { from: String, to: String },
    #[error(
        "edge {origin}->{dest} (index {edge}) has estimated cost {cost}; \
         costs must be >= 0 (give infinity to close an edge)"
    )]
    BadCost {
        edge: EdgeIdx,
        origin: String,
        dest: String,
        cost: f64,
    },
    #[error("max speed {0} m/s for the A* heuristic is not finite and positive")]
    BadMaxSpeed(f64),
    #[error(
        "edge {origin}->{dest} (index {edge}) has estimated cost {cost} s, below the A* \
         lower bound {bound} s for the given max speed; pass a higher max speed or plan with dijkstra"
    )]
    Inadmissible {
        edge: EdgeIdx,
        origin: String,
        dest: String,
        cost: f64,
        bound: f64,
    },
}

/// Per-node search state, stamped with the generation of the search that
/// wrote it so that a new search need not clear the arrays.
#[derive(Debug, Clone, Copy)]
struct Slot {
    /// Best known cost from the start (valid when `seen == gen`).
    g: f64,
    /// Heuristic to the goal (0 for Dijkstra).
    h: f64,
    /// Cost of `pred_edge`, as the callback gave it.
    pred_cost: f64,
    pred_edge: EdgeIdx,
    seen: u32,
    closed: u32,
}

const NO_EDGE: EdgeIdx = EdgeIdx::MAX;

impl Default for Slot {
    fn default() -> Self {
        Slot {
            g: f64::INFINITY,
            h: 0.0,
            pred_cost: 0.0,
            pred_edge: NO_EDGE,
            seen: 0,
            closed: 0,
        }
    }
}

/// Heap entry ordered so that `BinaryHeap` (a max-heap) pops the smallest `f`.
#[derive(Debug, Clone, Copy)]
struct Entry {
    f: f64,
    node: NodeIdx,
}

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        // Priorities are never NaN (costs are checked), so total_cmp is the
        // usual order; reversed for a min-heap.
        other.f.total_cmp(&self.f)
    }
}

#[derive(Debug, Clone, Default)]
struct Workspace {
    gen: u32,
    slots: Vec<Slot>,
    heap: BinaryHeap<Entry>,
}

impl Workspace {
    /// Starts a new search; on wrap-around of the counter the stamps are
    /// cleared once, so stale slots can never look current.
    fn next_gen(&mut self) -> u32 {
        if self.gen == u32::MAX {
            self.slots.iter_mut().for_each(|s| *s = Slot::default());
            self.gen = 0;
        }
        self.gen += 1;
        self.heap.clear();
        self.gen
    }
}

/// Shortest-path planner for one map.
///
/// Holds what the search needs from the map (adjacency in CSR form, node
/// positions and ids for the heuristic and error messages), not a borrow of
/// it, plus a workspace reused by every call: plans are `&mut self`.
#[derive(Debug, Clone)]
pub struct Planner {
    ids: Vec<String>,
    pos: Vec<(f64, f64)>,
    /// `targets[offsets[n]..offsets[n + 1]]` are the heads of `n`'s out-edges.
    offsets: Vec<u32>,
    targets: Vec<NodeIdx>,
    edge_of: Vec<EdgeIdx>,
    /// `(origin, dest)` of every edge, by edge index.
    ends: Vec<(NodeIdx, NodeIdx)>,
    /// `min(1, min over edges of length / straight-line distance)`: scales
    /// the A* heuristic so it stays consistent on maps whose given edge
    /// lengths are shorter than the straight line between their nodes.
    min_stretch: f64,
    ws: Workspace,
}

impl Planner {
    /// Builds the adjacency once; plans on the same map reuse it.
    pub fn new(map: &Map) -> Planner {
        let n = map.node_count();
        let ids = map.nodes().iter().map(|n| n.id.clone()).collect();
        let pos = map.nodes().iter().map(|n| (n.x, n.y)).collect();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut targets = Vec::with_capacity(map.edge_count());
        let mut edge_of = Vec::with_capacity(map.edge_count());
        offsets.push(0);
        for u in 0..n as NodeIdx {
            for &e in map.out_edges(u) {
                targets.push(map.edge(e).dest);
                edge_of.push(e);
            }
            offsets.push(targets.len() as u32);
        }
        let ends = map.edges().iter().map(|e| (e.origin, e.dest)).collect();
        let min_stretch = map
            .edges()
            .iter()
            .filter_map(|e| {
                let d = map.distance(e.origin, e.dest);
                (d > 0.0).then(|| e.length / d)
            })
            .fold(1.0_f64, f64::min);
        Planner {
            ids,
            pos,
            offsets,
            targets,
            edge_of,
            ends,
            min_stretch,
            ws: Workspace {
                gen: 0,
                slots: vec![Slot::default(); n],
                heap: BinaryHeap::new(),
            },
        }
    }

    pub fn node_count(&self) -> usize {
        self.ids.len()
    }

    pub fn edge_count(&self) -> usize {
        self.ends.len()
    }

    /// Cheapest path from `from` to `to` by Dijkstra's algorithm.
    ///
    /// `cost(e)` is the estimated cost of edge `e`; it is called lazily, only
    /// for edges the search relaxes, and at most once per edge per call.
    /// Infinite cost closes the edge; NaN or negative cost is an error.
    pub fn dijkstra(
        &mut self,
        from: NodeIdx,
        to: NodeIdx,
        cost: impl FnMut(EdgeIdx) -> f64,
    ) -> Result<Path, PlanError> {
        self.check_node(from)?;
        self.check_node(to)?;
        self.search::<false, _>(from, Some(to), 0.0, cost)?;
        self.path_to(from, to)
    }

    /// Cheapest path by A*, with the straight-line distance to the goal at
    /// `max_speed` (m/s) as heuristic. Gives the same total as
    /// [`Planner::dijkstra`] while exploring fewer nodes, provided every edge
    /// costs at least `length / max_speed`; a cost that would break that
    /// guarantee is reported as [`PlanError::Inadmissible`] rather than
    /// silently yielding a worse path. The heuristic is only as good as
    /// `max_speed` is tight: with estimates well above `length / max_speed`
    /// A* settles nearly as many nodes as Dijkstra and pays for the square
    /// roots (see the `plan` benchmark).
    pub fn astar(
        &mut self,
        from: NodeIdx,
        to: NodeIdx,
        max_speed: f64,
        cost: impl FnMut(EdgeIdx) -> f64,
    ) -> Result<Path, PlanError> {
        self.check_node(from)?;
        self.check_node(to)?;
        if !(max_speed.is_finite() && max_speed > 0.0) {
            return Err(PlanError::BadMaxSpeed(max_speed));
        }
        self.search::<true, _>(from, Some(to), self.min_stretch / max_speed, cost)?;
        self.path_to(from, to)
    }

    /// Cost of the cheapest path from `from` to every node
    /// (`f64::INFINITY` where none exists), indexed by [`NodeIdx`].
    pub fn plan_all_from(
        &mut self,
        from: NodeIdx,
        cost: impl FnMut(EdgeIdx) -> f64,
    ) -> Result<Vec<f64>, PlanError> {
        self.check_node(from)?;
        self.search::<false, _>(from, None, 0.0, cost)?;
        let gen = self.ws.gen;
        Ok(self
            .ws
            .slots
            .iter()
            .map(|s| if s.closed == gen { s.g } else { f64::INFINITY })
            .collect())
    }

    fn check_node(&self, node: NodeIdx) -> Result<(), PlanError> {
        if (node as usize) < self.ids.len() {
            Ok(())
        } else {
            Err(PlanError::NodeOutOfRange {
                node,
                node_count: self.ids.len(),
            })
        }
    }

    /// Straight-line distance from `n` to `goal`, times `scale`.
    #[inline]
    fn heuristic(&self, n: NodeIdx, goal: NodeIdx, scale: f64) -> f64 {
        let (a, b) = (self.pos[n as usize], self.pos[goal as usize]);
        ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt() * scale
    }

    fn edge_error(&self, edge: EdgeIdx, cost: f64, bound: Option<f64>) -> PlanError {
        let (o, d) = self.ends[edge as usize];
        let (origin, dest) = (self.ids[o as usize].clone(), self.ids[d as usize].clone());
        match bound {
            None => PlanError::BadCost {
                edge,
                origin,
                dest,
                cost,
            },
            Some(bound) => PlanError::Inadmissible {
                edge,
                origin,
                dest,
                cost,
                bound,
            },
        }
    }

    /// The search itself. `ASTAR` selects the heuristic at compile time so
    /// that Dijkstra pays nothing for it. Stops when `goal` is settled.
    fn search<const ASTAR: bool, C: FnMut(EdgeIdx) -> f64>(
        &mut self,
        from: NodeIdx,
        goal: Option<NodeIdx>,
        scale: f64,
        mut cost: C,
    ) -> Result<(), PlanError> {
        let gen = self.ws.next_gen();
        let h0 = match (ASTAR, goal) {
            (true, Some(g)) => self.heuristic(from, g, scale),
            _ => 0.0,
        };
        self.ws.slots[from as usize] = Slot {
            g: 0.0,
            h: h0,
            pred_cost: 0.0,
            pred_edge: NO_EDGE,
            seen: gen,
            closed: 0,
        };
        self.ws.heap.push(Entry { f: h0, node: from });
        while let Some(Entry { node: u, .. }) = self.ws.heap.pop() {
            let su = self.ws.slots[u as usize];
            if su.closed == gen {
                continue; // stale entry: u was settled through a cheaper one
            }
            self.ws.slots[u as usize].closed = gen;
            if goal == Some(u) {
                return Ok(());
            }
            let (lo, hi) = (
                self.offsets[u as usize] as usize,
                self.offsets[u as usize + 1] as usize,
            );
            for i in lo..hi {
                let v = self.targets[i];
                let sv = self.ws.slots[v as usize];
                let v_seen = sv.seen == gen;
                if v_seen && sv.closed == gen {
                    continue; // settled: no need to ask for this edge's cost
                }
                let e = self.edge_of[i];
                let c = cost(e);
                if c.is_nan() || c < 0.0 {
                    return Err(self.edge_error(e, c, None));
                }
                let g = su.g + c;
                if !g.is_finite() {
                    continue; // closed edge (or a sum past f64 range): no route this way
                }
                let hv = match (ASTAR, goal, v_seen) {
                    (true, Some(_), true) => sv.h,
                    (true, Some(t), false) => self.heuristic(v, t, scale),
                    _ => 0.0,
                };
                if ASTAR {
                    // Consistency, h(u) <= c + h(v), is what lets A* settle
                    // each node once; the tolerance absorbs rounding in sqrt.
                    let bound = su.h - hv;
                    if c < bound - 1e-9 * su.h.max(1.0) {
                        return Err(self.edge_error(e, c, Some(bound)));
                    }
                }
                if !v_seen || g < sv.g {
                    self.ws.slots[v as usize] = Slot {
                        g,
                        h: hv,
                        pred_cost: c,
                        pred_edge: e,
                        seen: gen,
                        closed: 0,
                    };
                    self.ws.heap.push(Entry { f: g + hv, node: v });
                }
            }
        }
        Ok(())
    }

    /// Reads the path to `to` out of the workspace of the last search.
    fn path_to(&self, from: NodeIdx, to: NodeIdx) -> Result<Path, PlanError> {
        let gen = self.ws.gen;
        let goal = self.ws.slots[to as usize];
        if goal.closed != gen {
            return Err(PlanError::Unreachable {
                from: self.ids[from as usize].clone(),
                to: self.ids[to as usize].clone(),
            });
        }
        let mut edges = Vec::new();
        let mut edge_costs = Vec::new();
        let mut n = to;
        while n != from {
            let s = self.ws.slots[n as usize];
            edges.push(s.pred_edge);
            edge_costs.push(s.pred_cost);
            n = self.ends[s.pred_edge as usize].0;
        }
        edges.reverse();
        edge_costs.reverse();
        let mut nodes = Vec::with_capacity(edges.len() + 1);
        nodes.push(from);
        nodes.extend(edges.iter().map(|&e| self.ends[e as usize].1));
        Ok(Path {
            nodes,
            edges,
            edge_costs,
            total: goal.g,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ontology::map::{EdgeSpec, Node, NodeKind};
    use proptest::prelude::*;

    const VMAX: f64 = 2.0;

    fn node(id: &str, x: f64, y: f64, kind: NodeKind) -> Node {
        Node {
            id: id.to_string(),
            x,
            y,
            kind,
            zone: None,
            region: None,
        }
    }

    fn spec(o: &str, d: &str, length: Option<f64>, bidirectional: bool) -> EdgeSpec {
        EdgeSpec {
            origin: o.into(),
            dest: d.into(),
            length,
            zone: None,
            speed_limit: None,
            bidirectional,
        }
    }

    /// A random small map plus a cost table indexed by edge.
    #[derive(Debug, Clone)]
    struct Case {
        map: Map,
        costs: Vec<f64>,
    }

    /// Nodes at random positions (one port, so Map::new accepts any
    /// connectivity), random directed edges whose given length may be
    /// shorter or longer than the straight line, and costs
    /// `length / VMAX * factor` with `factor >= 1`, some edges closed.
    fn case() -> impl Strategy<Value = Case> {
        (2usize..9).prop_flat_map(|n| {
            let positions = prop::collection::vec((0.0..10.0f64, 0.0..10.0f64), n);
            let edges = prop::collection::vec(
                (
                    0..n,
                    0..n,
                    0.5..1.5f64,
                    1.0..4.0f64,
                    prop::bool::weighted(0.1),
                ),
                0..(n * 3),
            );
            (positions, edges).prop_map(move |(positions, edges)| {
                let nodes: Vec<Node> = positions
                    .iter()
                    .enumerate()
                    .map(|(i, &(x, y))| {
                        node(
                            &format!("n{i}"),
                            x,
                            y,
                            if i == 0 {
                                NodeKind::Port
                            } else {
                                NodeKind::Junction
                            },
                        )
                    })
                    .collect();
                let mut seen = std::collections::HashSet::new();
                let mut specs = Vec::new();
                let mut costs = Vec::new();
                for (o, d, stretch, factor, closed) in edges {
                    if o == d || !seen.insert((o, d)) {
                        continue;
                    }
                    let (a, b) = (positions[o], positions[d]);
                    let straight = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
                    let length = (straight * stretch).max(0.01);
                    specs.push(spec(
                        &format!("n{o}"),
                        &format!("n{d}"),
                        Some(length),
                        false,
                    ));
                    costs.push(if closed {
                        f64::INFINITY
                    } else {
                        length / VMAX * factor
                    });
                }
                let map =
                    Map::new("random", "proptest", nodes, specs).expect("generated map is valid");
                Case { map, costs }
            })
        })
    }

    /// Bellman-Ford over the finite-cost edges: the reference answer.
    fn brute_force(map: &Map, costs: &[f64], from: NodeIdx) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; map.node_count()];
        dist[from as usize] = 0.0;
        for _ in 0..map.node_count() {
            for (i, e) in map.edges().iter().enumerate() {
                let via = dist[e.origin as usize] + costs[i];
                if via < dist[e.dest as usize] {
                    dist[e.dest as usize] = via;
                }
            }
        }
        dist
    }

    /// Equal up to rounding; an infinity equals only itself (a tolerance
    /// scaled by an infinite value would accept anything).
    fn close(a: f64, b: f64) -> bool {
        if a.is_infinite() || b.is_infinite() {
            return a == b;
        }
        (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn close_tells_infinity_from_a_cost() {
        assert!(close(1.0, 1.0 + 1e-12) && close(f64::INFINITY, f64::INFINITY));
        assert!(!close(f64::INFINITY, 3.0) && !close(3.0, f64::INFINITY));
    }

    fn check_path(
        map: &Map,
        costs: &[f64],
        path: &Path,
        from: NodeIdx,
        to: NodeIdx,
    ) -> Result<(), TestCaseError> {
        prop_assert_eq!(path.nodes.len(), path.edges.len() + 1);
        prop_assert_eq!(path.edge_costs.len(), path.edges.len());
        prop_assert_eq!(path.nodes[0], from);
        prop_assert_eq!(*path.nodes.last().unwrap(), to);
        for (i, &e) in path.edges.iter().enumerate() {
            let edge = map.edge(e);
            prop_assert_eq!(edge.origin, path.nodes[i]);
            prop_assert_eq!(edge.dest, path.nodes[i + 1]);
            prop_assert_eq!(path.edge_costs[i], costs[e as usize]);
            prop_assert!(
                path.edge_costs[i].is_finite(),
                "path drives closed edge {}",
                e
            );
        }
        prop_assert_eq!(path.edge_costs.iter().sum::<f64>(), path.total);
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn plans_match_brute_force(case in case()) {
            let Case { map, costs } = case;
            let mut planner = Planner::new(&map);
            // One planner for every pair: exercises workspace reuse.
            for from in 0..map.node_count() as NodeIdx {
                let reference = brute_force(&map, &costs, from);
                let all = planner.plan_all_from(from, |e| costs[e as usize]).unwrap();
                for to in 0..map.node_count() as NodeIdx {
                    let want = reference[to as usize];
                    prop_assert!(close(all[to as usize], want) || (all[to as usize].is_infinite() && want.is_infinite()));
                    let mut calls = vec![0u32; map.edge_count()];
                    let d = planner.dijkstra(from, to, |e| { calls[e as usize] += 1; costs[e as usize] });
                    prop_assert!(calls.iter().all(|&c| c <= 1), "dijkstra asked twice for an edge: {:?}", calls);
                    let mut calls = vec![0u32; map.edge_count()];
                    let a = planner.astar(from, to, VMAX, |e| { calls[e as usize] += 1; costs[e as usize] });
                    prop_assert!(calls.iter().all(|&c| c <= 1), "astar asked twice for an edge: {:?}", calls);
                    if want.is_infinite() {
                        let unreachable = PlanError::Unreachable { from: format!("n{from}"), to: format!("n{to}") };
                        prop_assert_eq!(d, Err(unreachable.clone()));
                        prop_assert_eq!(a, Err(unreachable));
                    } else {
                        let (d, a) = (d.unwrap(), a.unwrap());
                        check_path(&map, &costs, &d, from, to)?;
                        check_path(&map, &costs, &a, from, to)?;
                        prop_assert!(close(d.total, want), "dijkstra {} != brute force {}", d.total, want);
                        prop_assert!(close(a.total, want), "astar {} != brute force {}", a.total, want);
                    }
                }
            }
        }

        #[test]
        fn plan_all_from_matches_petgraph(case in case()) {
            let Case { map, costs } = case;
            let mut g = petgraph::graph::DiGraph::<(), f64>::new();
            let ids: Vec<_> = (0..map.node_count()).map(|_| g.add_node(())).collect();
            for (i, e) in map.edges().iter().enumerate() {
                if costs[i].is_finite() {
                    g.add_edge(ids[e.origin as usize], ids[e.dest as usize], costs[i]);
                }
            }
            let reference = petgraph::algo::dijkstra(&g, ids[0], None, |e| *e.weight());
            let ours = Planner::new(&map).plan_all_from(0, |e| costs[e as usize]).unwrap();
            for (n, &d) in ours.iter().enumerate() {
                match reference.get(&ids[n]) {
                    Some(&want) => prop_assert!(close(d, want), "node {}: {} != petgraph {}", n, d, want),
                    None => prop_assert!(d.is_infinite()),
                }
            }
        }
    }

    /// a -> b -> d is short; a -> c -> d is long. Two-way edges.
    fn diamond() -> Map {
        let nodes = vec![
            node("a", 0.0, 0.0, NodeKind::Port),
            node("b", 1.0, 1.0, NodeKind::Junction),
            node("c", 1.0, -1.0, NodeKind::Junction),
            node("d", 2.0, 0.0, NodeKind::Port),
        ];
        let edges = vec![
            spec("a", "b", None, true),
            spec("b", "d", None, true),
            spec("a", "c", None, true),
            spec("c", "d", None, true),
        ];
        Map::new("diamond", "test", nodes, edges).unwrap()
    }

    #[test]
    fn closed_edge_is_avoided() {
        let map = diamond();
        let mut p = Planner::new(&map);
        let ab = map.edge_idx("a", "b").unwrap();
        let open = p.dijkstra(0, 3, |e| map.edge(e).length).unwrap();
        assert_eq!(open.len(), 2);
        assert!(!open.is_empty());
        // Tie a-b-d vs a-c-d broken by closing a->b: the path must go via c.
        let path = p
            .dijkstra(0, 3, |e| {
                if e == ab {
                    f64::INFINITY
                } else {
                    map.edge(e).length
                }
            })
            .unwrap();
        assert!(!path.edges.contains(&ab));
        assert_eq!(path.nodes, vec![0, map.node_idx("c").unwrap(), 3]);
        let path = p
            .astar(0, 3, 1.0, |e| {
                if e == ab {
                    f64::INFINITY
                } else {
                    map.edge(e).length
                }
            })
            .unwrap();
        assert!(!path.edges.contains(&ab));
    }

    #[test]
    fn all_routes_closed_is_unreachable_naming_ids() {
        let map = diamond();
        let mut p = Planner::new(&map);
        let err = p.dijkstra(0, 3, |_| f64::INFINITY).unwrap_err();
        assert_eq!(
            err,
            PlanError::Unreachable {
                from: "a".into(),
                to: "d".into()
            }
        );
        assert!(err.to_string().contains("from a to d"), "{err}");
    }

    #[test]
    fn bad_costs_name_the_edge() {
        let map = diamond();
        let mut p = Planner::new(&map);
        for bad in [f64::NAN, -1.0] {
            match p.dijkstra(0, 3, |_| bad) {
                Err(PlanError::BadCost {
                    edge,
                    origin,
                    dest,
                    cost,
                }) => {
                    assert_eq!(map.edge_ids(edge), (origin.as_str(), dest.as_str()));
                    assert_eq!(origin, "a");
                    assert!(cost.is_nan() || cost == bad);
                }
                other => panic!("expected BadCost, got {other:?}"),
            }
        }
        let msg = p.astar(0, 3, 1.0, |_| -2.0).unwrap_err().to_string();
        assert!(msg.contains("a->") && msg.contains("-2"), "{msg}");
    }

    #[test]
    fn out_of_range_and_bad_speed_are_errors() {
        let map = diamond();
        let mut p = Planner::new(&map);
        assert_eq!(
            p.dijkstra(0, 4, |_| 1.0),
            Err(PlanError::NodeOutOfRange {
                node: 4,
                node_count: 4
            })
        );
        assert_eq!(
            p.astar(9, 0, 1.0, |_| 1.0),
            Err(PlanError::NodeOutOfRange {
                node: 9,
                node_count: 4
            })
        );
        assert!(p.plan_all_from(7, |_| 1.0).is_err());
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                p.astar(0, 3, v, |_| 1.0),
                Err(PlanError::BadMaxSpeed(_))
            ));
        }
    }

    #[test]
    fn same_start_and_goal_is_an_empty_plan() {
        let map = diamond();
        let mut p = Planner::new(&map);
        let mut calls = 0;
        let path = p
            .dijkstra(2, 2, |_| {
                calls += 1;
                1.0
            })
            .unwrap();
        assert_eq!(
            path,
            Path {
                nodes: vec![2],
                edges: vec![],
                edge_costs: vec![],
                total: 0.0
            }
        );
        assert!(path.is_empty());
        assert_eq!(calls, 0);
        assert_eq!(p.astar(1, 1, 1.0, |_| 1.0).unwrap().total, 0.0);
    }

    #[test]
    fn cost_below_the_speed_bound_is_reported_by_astar() {
        let map = diamond();
        let mut p = Planner::new(&map);
        // Costs of length / 10 while claiming a max speed of 1 m/s.
        let err = p
            .astar(0, 3, 1.0, |e| map.edge(e).length / 10.0)
            .unwrap_err();
        assert!(matches!(err, PlanError::Inadmissible { .. }), "{err:?}");
        // Dijkstra has no such requirement.
        assert!(p.dijkstra(0, 3, |e| map.edge(e).length / 10.0).is_ok());
    }

    /// A long corridor with a side branch going the other way, along the
    /// x axis or the y axis: A* asks for no branch edge past the first,
    /// Dijkstra for all of them.
    fn astar_explores_less_than_dijkstra_along(axis: fn(f64) -> (f64, f64)) {
        let at = |id: String, t: f64| {
            let (x, y) = axis(t);
            node(&id, x, y, NodeKind::Junction)
        };
        let mut nodes = vec![node("s", 0.0, 0.0, NodeKind::Port)];
        let mut edges = Vec::new();
        for i in 1..=10 {
            let prev = |side: &str| {
                if i == 1 {
                    "s".to_string()
                } else {
                    format!("{side}{}", i - 1)
                }
            };
            nodes.push(at(format!("m{i}"), i as f64));
            edges.push(spec(&prev("m"), &format!("m{i}"), None, false));
            nodes.push(at(format!("b{i}"), -(i as f64)));
            edges.push(spec(&prev("b"), &format!("b{i}"), None, false));
        }
        let map = Map::new("line", "test", nodes, edges).unwrap();
        let goal = map.node_idx("m10").unwrap();
        let mut p = Planner::new(&map);
        let (mut n_d, mut n_a) = (0, 0);
        let d = p
            .dijkstra(0, goal, |e| {
                n_d += 1;
                map.edge(e).length
            })
            .unwrap();
        let a = p
            .astar(0, goal, 1.0, |e| {
                n_a += 1;
                map.edge(e).length
            })
            .unwrap();
        assert_eq!(d.total, a.total);
        // From the start both ways are asked for; then only the corridor.
        assert_eq!(
            (n_a, n_d),
            (11, 20),
            "astar asks for the corridor and the branch's first edge"
        );
    }

    #[test]
    fn astar_explores_less_than_dijkstra_on_a_line() {
        astar_explores_less_than_dijkstra_along(|t| (t, 0.0));
        astar_explores_less_than_dijkstra_along(|t| (0.0, t));
    }

    /// A cost below the speed bound on the very first edge is reported too
    /// (the start's own heuristic is the bound's first term).
    #[test]
    fn a_first_edge_below_the_speed_bound_is_reported() {
        let map = diamond();
        let mut p = Planner::new(&map);
        let (ab, bd) = (
            map.edge_idx("a", "b").unwrap(),
            map.edge_idx("b", "d").unwrap(),
        );
        let err = p
            .astar(0, 3, 1.0, |e| {
                if e == ab {
                    0.1 * map.edge(e).length
                } else {
                    10.0 * map.edge(e).length
                }
            })
            .unwrap_err();
        assert!(
            matches!(err, PlanError::Inadmissible { edge, .. } if edge == ab),
            "{err:?} (b->d is {bd})"
        );
    }

    /// A cost under the speed bound by rounding only (relative 1e-9 of the
    /// heuristic) is not an error; a real shortfall is.
    #[test]
    fn rounding_below_the_speed_bound_is_tolerated() {
        let nodes = vec![
            node("a", 0.0, 0.0, NodeKind::Port),
            node("b", 1000.0, 0.0, NodeKind::Port),
        ];
        let map = Map::new("far", "test", nodes, vec![spec("a", "b", None, true)]).unwrap();
        let mut p = Planner::new(&map);
        assert!(
            p.astar(0, 1, 1.0, |_| 1000.0 - 5e-7).is_ok(),
            "within rounding"
        );
        assert!(
            p.astar(0, 1, 1.0, |_| 1000.0 - 5e-6).is_err(),
            "below the bound"
        );
    }

    /// A free edge (cost 0) is a cost, not an error.
    #[test]
    fn a_zero_cost_edge_is_planned_through() {
        let map = diamond();
        let mut p = Planner::new(&map);
        let ab = map.edge_idx("a", "b").unwrap();
        let path = p
            .dijkstra(0, 3, |e| if e == ab { 0.0 } else { map.edge(e).length })
            .unwrap();
        assert_eq!(path.edges[0], ab);
        assert_eq!(path.total, map.edge(map.edge_idx("b", "d").unwrap()).length);
        assert_eq!(
            (p.node_count(), p.edge_count()),
            (4, 8),
            "the diamond, both ways"
        );
    }

    #[test]
    fn generation_wrap_around_forgets_old_searches() {
        let map = diamond();
        let mut p = Planner::new(&map);
        let before = p.dijkstra(0, 3, |e| map.edge(e).length).unwrap();
        p.ws.gen = u32::MAX - 1;
        for _ in 0..3 {
            assert_eq!(
                p.dijkstra(0, 3, |e| map.edge(e).length).unwrap().total,
                before.total
            );
            // After the first search at the new generation, a fully closed
            // graph must still be unreachable, not served from stale slots.
            assert!(p.dijkstra(0, 3, |_| f64::INFINITY).is_err());
        }
    }
}
