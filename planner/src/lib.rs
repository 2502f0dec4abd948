//! Route planning on estimated travel times, and the drive commands that
//! carry a route out.
//!
//! This is the decision layer (L1) and the middle layer (L0.1) of the paper:
//! [`Planner::dijkstra`] finds the cheapest path when each edge costs what
//! a cost callback says (an estimator fills it in: the planner neither knows
//! nor cares how), [`Planner::astar`] finds a path of the same cost faster
//! given the robot's top speed, and [`drive_commands`] breaks the path into
//! `GO-<angle>-<distance>` steps for the wheel controller.
//!
//! ```
//! use ontology::map::{EdgeSpec, Map, Node, NodeKind};
//! use planner::{drive_commands, Planner};
//!
//! let node = |id: &str, x, y| Node { id: id.into(), x, y, kind: NodeKind::Port, zone: None, region: None };
//! let edge = |o: &str, d: &str| EdgeSpec { origin: o.into(), dest: d.into(), length: None, zone: None, speed_limit: None, bidirectional: true };
//! let map = Map::new("l", "doc", vec![node("a", 0.0, 0.0), node("b", 2.0, 0.0), node("c", 2.0, 1.0)],
//!                    vec![edge("a", "b"), edge("b", "c")]).unwrap();
//! let mut planner = Planner::new(&map);
//! // Estimated seconds per edge; here a flat 0.5 m/s.
//! let path = planner.dijkstra(0, 2, |e| map.edge(e).length / 0.5).unwrap();
//! assert_eq!(path.total, 6.0);
//! let steps: Vec<String> = drive_commands(&map, &path, None).iter().map(|c| c.to_string()).collect();
//! assert_eq!(steps, ["GO-0-2.00", "GO-90-1.00"]);
//! ```
//!
//! # Not for
//!
//! Estimating costs (the `estimator` crate), true costs (an oracle is this
//! same Dijkstra fed the world's truth, which the experiment does),
//! multi-robot deconfliction, or motion control below the `GO-` step. The
//! crate depends on the map type only, never on the world or an estimator.
//!
//! # Why a search of our own, not petgraph's
//!
//! petgraph's `dijkstra` returns distances only, with no predecessors, so no
//! path; its `astar` returns the nodes of a path but neither the edge
//! indices nor the per-edge costs, which we would have to ask the callback
//! for a second time (and an estimator's callback is the expensive part);
//! both keep their scores in a `HashMap` allocated per call. So the planner
//! builds a CSR adjacency once from the [`Map`](ontology::map::Map) and runs
//! its own binary-heap search over it, with per-node state in arrays that
//! are reused across calls (stamped with a generation counter instead of
//! being cleared), an early exit when the goal is settled, and the cost
//! callback asked lazily: only for edges relaxed, at most once per edge per
//! search. petgraph's graph types would add nothing over three arrays, so it
//! is only a dev-dependency: the reference in tests and the baseline in the
//! `plan` benchmark.

mod drive;
mod report;
mod search;

pub use drive::{drive_commands, parse_go, DriveCommand, DriveParseError};
pub use report::format_plan;
pub use search::{Path, PlanError, Planner};
