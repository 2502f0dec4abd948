//! When to push which costs into Nav2's route server: a pure policy.
//!
//! Every edge's cost when the server first appears and whenever it comes
//! back (its costs live in its memory only), again every `full_every`, and
//! in between only the edges whose estimate moved by more than `threshold`
//! (relative), at most once per `min_gap`. A push counts only once the
//! server answered it; until then the same push is due again.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use crate::msgs::EdgeCost;

/// The policy's knobs.
#[derive(Debug, Clone, Copy)]
pub struct PushPolicy {
    pub full_every: Duration,
    /// Relative change of an edge's estimate that is worth a push.
    pub threshold: f64,
    /// Shortest time between two pushes of changed edges.
    pub min_gap: Duration,
}

impl Default for PushPolicy {
    fn default() -> Self {
        PushPolicy {
            full_every: Duration::from_secs(60),
            threshold: 0.05,
            min_gap: Duration::from_secs(1),
        }
    }
}

/// One request's worth of costs.
#[derive(Debug, Clone, PartialEq)]
pub struct Push {
    /// Every edge (after the server appeared, or the periodic one).
    pub full: bool,
    pub edges: Vec<EdgeCost>,
}

/// What the server holds, as far as its answers say.
#[derive(Debug)]
pub struct Pusher {
    policy: PushPolicy,
    held: HashMap<u16, f32>,
    last_full: Option<Instant>,
    last_push: Option<Instant>,
}

impl Pusher {
    pub fn new(policy: PushPolicy) -> Pusher {
        Pusher {
            policy,
            held: HashMap::new(),
            last_full: None,
            last_push: None,
        }
    }

    /// The server (re)appeared: it holds nothing of ours.
    pub fn server_appeared(&mut self) {
        self.held.clear();
        self.last_full = None;
    }

    /// The push due at `now` given the current `costs`, if any.
    pub fn due(&self, now: Instant, costs: &[EdgeCost]) -> Option<Push> {
        let full_due = self
            .last_full
            .is_none_or(|t| now.duration_since(t) >= self.policy.full_every);
        if full_due {
            return Some(Push {
                full: true,
                edges: costs.to_vec(),
            });
        }
        if self
            .last_push
            .is_some_and(|t| now.duration_since(t) < self.policy.min_gap)
        {
            return None;
        }
        let moved: Vec<EdgeCost> = costs
            .iter()
            .filter(|c| match self.held.get(&c.edgeid) {
                None => true,
                Some(&h) => {
                    let (h, c) = (h as f64, c.cost as f64);
                    (c - h).abs() > self.policy.threshold * h.abs().max(1e-3)
                }
            })
            .copied()
            .collect();
        (!moved.is_empty()).then_some(Push {
            full: false,
            edges: moved,
        })
    }

    /// The server answered `push` at `now`.
    pub fn delivered(&mut self, push: &Push, now: Instant) {
        for c in &push.edges {
            self.held.insert(c.edgeid, c.cost);
        }
        if push.full {
            self.last_full = Some(now);
        }
        self.last_push = Some(now);
    }

    /// Costs the server holds (as its answers say).
    pub fn held(&self) -> usize {
        self.held.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn costs(v: &[(u16, f32)]) -> Vec<EdgeCost> {
        v.iter()
            .map(|&(edgeid, cost)| EdgeCost { edgeid, cost })
            .collect()
    }

    #[test]
    fn full_on_appearance_deltas_between_and_full_again_when_due() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut p = Pusher::new(PushPolicy::default());
        let c = costs(&[(1, 10.0), (2, 20.0)]);
        let first = p.due(t0, &c).unwrap();
        assert!(first.full && first.edges.len() == 2);
        // Not answered: due again, the same.
        assert_eq!(p.due(t0 + s(1), &c), Some(first.clone()));
        p.delivered(&first, t0 + s(1));
        assert_eq!(p.due(t0 + s(5), &c), None, "nothing moved");
        // A small move is not worth a push; a large one is, alone.
        let c2 = costs(&[(1, 10.2), (2, 30.0)]);
        let d = p.due(t0 + s(5), &c2).unwrap();
        assert_eq!((d.full, &d.edges), (false, &costs(&[(2, 30.0)])));
        p.delivered(&d, t0 + s(5));
        // Rate-limited, then due.
        let c3 = costs(&[(1, 10.2), (2, 50.0)]);
        assert_eq!(p.due(t0 + s(5) + Duration::from_millis(500), &c3), None);
        assert!(p.due(t0 + s(7), &c3).is_some());
        // The periodic full push, and a full one after the server came back.
        assert!(p.due(t0 + s(62), &c3).unwrap().full);
        p.server_appeared();
        assert!(p.due(t0 + s(8), &c3).unwrap().full);
        assert_eq!(p.held(), 0);
    }
}
