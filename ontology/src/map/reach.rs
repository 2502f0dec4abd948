//! Where robots can and cannot drive on a map that need not be strongly
//! connected (a route graph beside a real robot, [`super::Use::Nav2`]),
//! and what that means for what the fleet learns.

use super::{Map, NodeIdx};

/// Most node ids a note lists before "and N more".
const LISTED: usize = 6;

impl Map {
    /// What robots cannot drive on this map, and so what the fleet cannot
    /// learn there, one sentence each; empty for a strongly connected map.
    /// Every edge is still priced: an edge nobody drove has its estimate
    /// from its length.
    ///
    /// - nodes without any edge: no route starts or ends there;
    /// - dead ends (edges in, none out) and nodes with edges out but none
    ///   in: a robot drives their edges only on a route that ends, or
    ///   starts, there;
    /// - parts robots cannot drive both ways between (the strongly
    ///   connected components of the nodes that have edges): a robot learns
    ///   a part it cannot reach only from the peers that drive there.
    pub fn reach_notes(&self) -> Vec<String> {
        let n = self.node_count();
        let (mut ins, mut outs) = (vec![0usize; n], vec![0usize; n]);
        let mut touched = vec![false; n];
        for e in self.edges() {
            touched[e.origin as usize] = true;
            touched[e.dest as usize] = true;
            // A self-loop leads nowhere else.
            if e.origin != e.dest {
                outs[e.origin as usize] += 1;
                ins[e.dest as usize] += 1;
            }
        }
        let ids = |pick: &dyn Fn(usize) -> bool| -> Vec<&str> {
            (0..n)
                .filter(|&i| pick(i))
                .map(|i| self.nodes[i].id.as_str())
                .collect()
        };
        let mut notes = Vec::new();
        let isolated = ids(&|i| !touched[i]);
        if !isolated.is_empty() {
            notes.push(format!(
                "{} without any edge ({}): no route starts or ends there, so there is nothing to learn or push",
                count(isolated.len(), "node", "nodes"),
                listed(&isolated)
            ));
        }
        let dead_ends = ids(&|i| touched[i] && ins[i] > 0 && outs[i] == 0);
        if !dead_ends.is_empty() {
            notes.push(format!(
                "{} ({}): edges lead in, none out; the edges into {} are learned from the routes that end there",
                count(dead_ends.len(), "dead end", "dead ends"),
                listed(&dead_ends),
                them(dead_ends.len())
            ));
        }
        let sources = ids(&|i| touched[i] && outs[i] > 0 && ins[i] == 0);
        if !sources.is_empty() {
            notes.push(format!(
                "{} ({}) no edge leads into: the edges out of {} are learned from the routes that start there",
                count(sources.len(), "node", "nodes"),
                listed(&sources),
                them(sources.len())
            ));
        }
        let parts = self.strong_parts(&touched);
        if parts.len() > 1 {
            let largest = parts.iter().map(Vec::len).max().unwrap_or(0);
            let with_edges = touched.iter().filter(|&&t| t).count();
            notes.push(format!(
                "the edges form {} parts that robots cannot drive both ways between (the largest has {largest} of the {with_edges} nodes with edges): \
                 a robot learns a part it cannot reach only from the peers that drive there; every edge is still priced, from its length until one is driven",
                parts.len()
            ));
        }
        notes
    }

    /// The strongly connected components of the nodes marked in `among`
    /// (Kosaraju's algorithm, iterative: maps can be deep chains).
    fn strong_parts(&self, among: &[bool]) -> Vec<Vec<NodeIdx>> {
        let n = self.node_count();
        let mut back: Vec<Vec<NodeIdx>> = vec![Vec::new(); n];
        for e in self.edges() {
            back[e.dest as usize].push(e.origin);
        }
        // First pass: nodes in order of finishing a depth-first search.
        let mut order = Vec::with_capacity(n);
        let mut seen = vec![false; n];
        for start in 0..n {
            if seen[start] || !among[start] {
                continue;
            }
            seen[start] = true;
            let mut stack = vec![(start as NodeIdx, 0usize)];
            while let Some(&(v, next)) = stack.last() {
                if let Some(&e) = self.out_edges(v).get(next) {
                    if let Some(top) = stack.last_mut() {
                        top.1 += 1;
                    }
                    let w = self.edges[e as usize].dest;
                    if !seen[w as usize] {
                        seen[w as usize] = true;
                        stack.push((w, 0));
                    }
                } else {
                    order.push(v);
                    stack.pop();
                }
            }
        }
        // Second pass: on the reversed graph, latest finisher first.
        let mut part = vec![usize::MAX; n];
        let mut parts: Vec<Vec<NodeIdx>> = Vec::new();
        for &root in order.iter().rev() {
            if part[root as usize] != usize::MAX {
                continue;
            }
            let k = parts.len();
            part[root as usize] = k;
            let mut members = vec![root];
            let mut stack = vec![root];
            while let Some(v) = stack.pop() {
                for &w in &back[v as usize] {
                    if part[w as usize] == usize::MAX {
                        part[w as usize] = k;
                        members.push(w);
                        stack.push(w);
                    }
                }
            }
            parts.push(members);
        }
        parts
    }
}

fn count(k: usize, one: &str, many: &str) -> String {
    if k == 1 {
        format!("1 {one}")
    } else {
        format!("{k} {many}")
    }
}

fn them(k: usize) -> &'static str {
    if k == 1 {
        "it"
    } else {
        "them"
    }
}

fn listed(ids: &[&str]) -> String {
    if ids.len() <= LISTED {
        ids.join(", ")
    } else {
        format!(
            "{}, and {} more",
            ids[..LISTED].join(", "),
            ids.len() - LISTED
        )
    }
}
