//! Blocked aisles: spells during which an aisle (both directions of an
//! edge) cannot be driven: the scenario's scheduled ones, then those drawn
//! once, at construction, from counter streams of the seed (the same spells
//! for every arm of a run).

use ontology::{EdgeIdx, Map};

use crate::rng::{self, tag};
use crate::scenario::Blocks;

/// One spell: the aisle is shut while `from_s <= t < to_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockSpell {
    /// The directed edge drawn; its reverse (if the map has one) is shut too.
    pub edge: EdgeIdx,
    pub from_s: f64,
    pub to_s: f64,
}

/// Every spell, and per directed edge the spells that shut it.
#[derive(Debug, Clone, Default)]
pub(crate) struct BlockTable {
    spells: Vec<BlockSpell>,
    /// Indices into `spells`, per directed edge, by start.
    of_edge: Vec<Vec<u32>>,
}

impl BlockTable {
    pub(crate) fn new(map: &Map, blocks: &Blocks, seed: u64, horizon_s: f64) -> BlockTable {
        let mut table = BlockTable {
            spells: Vec::new(),
            of_edge: vec![Vec::new(); map.edge_count()],
        };
        // The aisles: one directed edge of each pair (the lower index), and
        // one-way edges.
        let aisles: Vec<EdgeIdx> = (0..map.edge_count() as EdgeIdx)
            .filter(|&e| reverse(map, e).is_none_or(|r| e < r))
            .collect();
        for sb in &blocks.at {
            // Checked against the map by the scenario.
            if let Some(edge) = map.edge_idx(&sb.origin, &sb.dest) {
                table.push(map, edge, sb.from_s, sb.to_s);
            }
        }
        if blocks.per_hour <= 0.0 || aisles.is_empty() {
            return table;
        }
        let mean_gap_s = 3600.0 / blocks.per_hour;
        let mut t = 0.0;
        for i in 0u64.. {
            t += rng::exponential(mean_gap_s, seed, tag::BLOCK_GAP, 0, i);
            if t >= horizon_s {
                break;
            }
            let pick = rng::uniform(seed, tag::BLOCK_AISLE, 0, i);
            let edge = aisles[((pick * aisles.len() as f64) as usize).min(aisles.len() - 1)];
            let u = rng::uniform(seed, tag::BLOCK_SPAN, 0, i);
            let span = blocks.min_s + (blocks.max_s - blocks.min_s) * u;
            table.push(map, edge, t, t + span);
        }
        table
    }

    fn push(&mut self, map: &Map, edge: EdgeIdx, from_s: f64, to_s: f64) {
        let k = self.spells.len() as u32;
        self.spells.push(BlockSpell { edge, from_s, to_s });
        self.of_edge[edge as usize].push(k);
        if let Some(r) = reverse(map, edge) {
            self.of_edge[r as usize].push(k);
        }
    }

    /// Whether `e` is shut at `t_s`.
    #[inline]
    pub(crate) fn blocked(&self, e: EdgeIdx, t_s: f64) -> bool {
        self.of_edge[e as usize].iter().any(|&k| {
            let s = &self.spells[k as usize];
            s.from_s <= t_s && t_s < s.to_s
        })
    }

    /// When the spell shutting `e` at `t_s` ends (the latest, if several).
    pub(crate) fn blocked_until(&self, e: EdgeIdx, t_s: f64) -> Option<f64> {
        self.of_edge[e as usize]
            .iter()
            .map(|&k| &self.spells[k as usize])
            .filter(|s| s.from_s <= t_s && t_s < s.to_s)
            .map(|s| s.to_s)
            .reduce(f64::max)
    }

    pub(crate) fn spells(&self) -> &[BlockSpell] {
        &self.spells
    }
}

fn reverse(map: &Map, e: EdgeIdx) -> Option<EdgeIdx> {
    let (o, d) = map.edge_ids(e);
    map.edge_idx(d, o)
}
