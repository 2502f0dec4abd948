//! Home regions and the seeded task sequences.
//!
//! A robot's start port is drawn uniformly from the task ports; its home
//! region is that port's region (the map's region name, or when the map
//! names no regions, the quadrant of the bounding box). Each task then goes
//! to a port of the home region with probability `home_fraction` and to any
//! port otherwise, never to the port the robot is already at. Task `i` uses
//! draws number `i`, so a shorter sequence is a prefix of a longer one.

use std::fmt;

use ontology::{Map, NodeIdx};

use crate::rng::{self, tag};

/// A region of the floor, for task generation.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Region {
    /// A region the map names (empty for nodes without one on a map that names some).
    Named(String),
    /// A quadrant of the map's bounding box, split at its centre.
    Quadrant { east: bool, north: bool },
}

impl fmt::Display for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Region::Named(n) if n.is_empty() => write!(f, "(no region)"),
            Region::Named(n) => write!(f, "{n}"),
            Region::Quadrant { east, north } => write!(
                f,
                "quadrant {}{}",
                if *north { "N" } else { "S" },
                if *east { "E" } else { "W" }
            ),
        }
    }
}

/// Regions of every node, as dense ids, plus the task ports.
#[derive(Debug, Clone)]
pub(crate) struct TaskPlan {
    regions: Vec<Region>,
    region_of_node: Vec<u32>,
    ports: Vec<NodeIdx>,
    seed: u64,
    home_fraction: f64,
}

impl TaskPlan {
    pub(crate) fn new(map: &Map, ports: Vec<NodeIdx>, seed: u64, home_fraction: f64) -> TaskPlan {
        let named = map.nodes().iter().any(|n| n.region.is_some());
        let (min_x, min_y, max_x, max_y) = map.bounds();
        let (cx, cy) = (0.5 * (min_x + max_x), 0.5 * (min_y + max_y));
        let mut regions: Vec<Region> = Vec::new();
        let region_of_node = map
            .nodes()
            .iter()
            .map(|n| {
                let r = if named {
                    Region::Named(n.region.clone().unwrap_or_default())
                } else {
                    Region::Quadrant {
                        east: n.x >= cx,
                        north: n.y >= cy,
                    }
                };
                match regions.iter().position(|x| *x == r) {
                    Some(i) => i as u32,
                    None => {
                        regions.push(r);
                        regions.len() as u32 - 1
                    }
                }
            })
            .collect();
        TaskPlan {
            regions,
            region_of_node,
            ports,
            seed,
            home_fraction,
        }
    }

    pub(crate) fn ports(&self) -> &[NodeIdx] {
        &self.ports
    }

    pub(crate) fn start_port(&self, robot_key: u64) -> NodeIdx {
        let u = rng::uniform(self.seed, tag::START, robot_key, 0);
        self.ports[pick(u, self.ports.len())]
    }

    fn home_id(&self, robot_key: u64) -> u32 {
        self.region_of_node[self.start_port(robot_key) as usize]
    }

    pub(crate) fn home_region(&self, robot_key: u64) -> Region {
        self.regions[self.home_id(robot_key) as usize].clone()
    }

    pub(crate) fn region_of(&self, node: NodeIdx) -> Option<&Region> {
        let id = *self.region_of_node.get(node as usize)?;
        Some(&self.regions[id as usize])
    }

    pub(crate) fn is_home(&self, robot_key: u64, node: NodeIdx) -> bool {
        self.region_of_node.get(node as usize) == Some(&self.home_id(robot_key))
    }

    pub(crate) fn tasks(&self, robot_key: u64, n: usize) -> Vec<NodeIdx> {
        let home = self.home_id(robot_key);
        let mut at = self.start_port(robot_key);
        let mut out = Vec::with_capacity(n);
        for i in 1..=n as u64 {
            let want_home = rng::uniform(self.seed, tag::HOME, robot_key, i) < self.home_fraction;
            let in_home = |p: NodeIdx| self.region_of_node[p as usize] == home;
            let home_count = self
                .ports
                .iter()
                .filter(|&&p| p != at && in_home(p))
                .count();
            // A home region with no other port falls back to anywhere.
            let only_home = want_home && home_count > 0;
            let eligible = |p: NodeIdx| p != at && (!only_home || in_home(p));
            let count = if only_home {
                home_count
            } else {
                self.ports.iter().filter(|&&p| p != at).count()
            };
            let k = pick(rng::uniform(self.seed, tag::PICK, robot_key, i), count);
            let next = self
                .ports
                .iter()
                .copied()
                .filter(|&p| eligible(p))
                .nth(k)
                .expect("k < count of eligible ports");
            out.push(next);
            at = next;
        }
        out
    }
}

/// Index in `0..n` from a uniform draw in `[0, 1)`.
#[inline]
fn pick(u: f64, n: usize) -> usize {
    ((u * n as f64) as usize).min(n.saturating_sub(1))
}
