//! When to push which costs into Nav2's route server: a pure policy.
//!
//! Every edge's cost when the server first appears and whenever it comes
//! back (its costs live in its memory only), again every `full_every`, and
//! in between only the edges whose estimate moved by more than `threshold`
//! (relative), at most once per `min_gap`. Closed edges go with them: all
//! of them in a full push (`closed_edges`: the server's closures live in
//! its memory too), and in between the ones newly closed, and the ones no
//! longer closed as `opened_edges`. A push counts only once the server
//! answered it; until then the same push is due again.

use std::collections::{BTreeSet, HashMap};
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
    /// With no new knowledge, estimates move only as time passes: the
    /// costs are looked at again after this long (closures expire too).
    pub recheck: Duration,
}

impl Default for PushPolicy {
    fn default() -> Self {
        PushPolicy {
            full_every: Duration::from_secs(60),
            threshold: 0.05,
            min_gap: Duration::from_secs(1),
            recheck: Duration::from_secs(5),
        }
    }
}

/// One request's worth of costs and closures.
#[derive(Debug, Clone, PartialEq)]
pub struct Push {
    /// Every edge (after the server appeared, or the periodic one).
    pub full: bool,
    pub edges: Vec<EdgeCost>,
    /// Edge ids to close (`closed_edges`).
    pub closed: Vec<u16>,
    /// Edge ids to open again (`opened_edges`).
    pub opened: Vec<u16>,
}

/// What the server holds, as far as its answers say.
#[derive(Debug)]
pub struct Pusher {
    policy: PushPolicy,
    held: HashMap<u16, f32>,
    held_closed: BTreeSet<u16>,
    last_full: Option<Instant>,
    last_push: Option<Instant>,
    /// When the costs were last looked at, and the knowledge version then.
    last_check: Option<(Instant, u64)>,
}

impl Pusher {
    pub fn new(policy: PushPolicy) -> Pusher {
        Pusher {
            policy,
            held: HashMap::new(),
            held_closed: BTreeSet::new(),
            last_full: None,
            last_push: None,
            last_check: None,
        }
    }

    /// Whether the costs are worth computing at `now` (they cost every
    /// edge's estimate under the brain's lock): a full push is due; or the
    /// gap since the last push has passed and the fleet's knowledge changed
    /// (`version`) since they were last looked at, or `recheck` has passed.
    pub fn worth_checking(&self, now: Instant, version: u64) -> bool {
        if self.full_due(now) {
            return true;
        }
        if self
            .last_push
            .is_some_and(|t| now.duration_since(t) < self.policy.min_gap)
        {
            return false;
        }
        self.last_check
            .is_none_or(|(t, v)| v != version || now.duration_since(t) >= self.policy.recheck)
    }

    /// The costs were looked at `now`, with the knowledge at `version`.
    pub fn checked(&mut self, now: Instant, version: u64) {
        self.last_check = Some((now, version));
    }

    /// Whether the next push is a full one (every cost, at the policy's
    /// period or to a server that holds nothing of ours).
    pub fn full_due(&self, now: Instant) -> bool {
        self.last_full
            .is_none_or(|t| now.duration_since(t) >= self.policy.full_every)
    }

    /// The server (re)appeared: it holds nothing of ours.
    pub fn server_appeared(&mut self) {
        self.held.clear();
        self.held_closed.clear();
        self.last_full = None;
    }

    /// The push due at `now` given the current `costs` and the edge ids
    /// `closed` now, if any.
    pub fn due(&self, now: Instant, costs: &[EdgeCost], closed: &BTreeSet<u16>) -> Option<Push> {
        let full_due = self.full_due(now);
        let opened: Vec<u16> = self.held_closed.difference(closed).copied().collect();
        if full_due {
            return Some(Push {
                full: true,
                edges: costs.to_vec(),
                closed: closed.iter().copied().collect(),
                opened,
            });
        }
        if self
            .last_push
            .is_some_and(|t| now.duration_since(t) < self.policy.min_gap)
        {
            return None;
        }
        let newly_closed: Vec<u16> = closed.difference(&self.held_closed).copied().collect();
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
        (!(moved.is_empty() && newly_closed.is_empty() && opened.is_empty())).then_some(Push {
            full: false,
            edges: moved,
            closed: newly_closed,
            opened,
        })
    }

    /// The server answered `push` at `now`.
    pub fn delivered(&mut self, push: &Push, now: Instant) {
        for c in &push.edges {
            self.held.insert(c.edgeid, c.cost);
        }
        self.held_closed.extend(push.closed.iter().copied());
        for id in &push.opened {
            self.held_closed.remove(id);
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
        let none = BTreeSet::new();
        let c = costs(&[(1, 10.0), (2, 20.0)]);
        let first = p.due(t0, &c, &none).unwrap();
        assert!(first.full && first.edges.len() == 2);
        // Not answered: due again, the same.
        assert_eq!(p.due(t0 + s(1), &c, &none), Some(first.clone()));
        p.delivered(&first, t0 + s(1));
        assert_eq!(p.due(t0 + s(5), &c, &none), None, "nothing moved");
        // A small move is not worth a push; a large one is, alone.
        let c2 = costs(&[(1, 10.2), (2, 30.0)]);
        let d = p.due(t0 + s(5), &c2, &none).unwrap();
        assert_eq!((d.full, &d.edges), (false, &costs(&[(2, 30.0)])));
        assert!(d.closed.is_empty() && d.opened.is_empty());
        p.delivered(&d, t0 + s(5));
        // Rate-limited, then due.
        let c3 = costs(&[(1, 10.2), (2, 50.0)]);
        assert_eq!(
            p.due(t0 + s(5) + Duration::from_millis(500), &c3, &none),
            None
        );
        assert!(p.due(t0 + s(7), &c3, &none).is_some());
        // The periodic full push, and a full one after the server came back.
        assert!(p.due(t0 + s(62), &c3, &none).unwrap().full);
        p.server_appeared();
        assert!(p.due(t0 + s(8), &c3, &none).unwrap().full);
        assert_eq!(p.held(), 0);
    }

    #[test]
    fn closures_go_at_once_and_whole_again_when_the_server_comes_back() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut p = Pusher::new(PushPolicy::default());
        let c = costs(&[(1, 10.0), (2, 20.0), (3, 30.0)]);
        let first = p.due(t0, &c, &BTreeSet::new()).unwrap();
        p.delivered(&first, t0);
        // Edge 2 closes: pushed at once, though no cost moved.
        let closed: BTreeSet<u16> = [2].into();
        let d = p.due(t0 + s(2), &c, &closed).unwrap();
        assert_eq!(
            (d.full, d.edges.len(), &d.closed, &d.opened),
            (false, 0, &vec![2], &vec![])
        );
        // Not answered: due again; answered: nothing more.
        assert_eq!(p.due(t0 + s(3), &c, &closed), Some(d.clone()));
        p.delivered(&d, t0 + s(3));
        assert_eq!(p.due(t0 + s(5), &c, &closed), None);
        // The server restarts: its closures are gone, the full push has them.
        p.server_appeared();
        let full = p.due(t0 + s(6), &c, &closed).unwrap();
        assert!(full.full && full.closed == vec![2] && full.opened.is_empty());
        p.delivered(&full, t0 + s(6));
        // It expires or a robot passes it: opened.
        let d = p.due(t0 + s(8), &c, &BTreeSet::new()).unwrap();
        assert_eq!((&d.closed, &d.opened), (&vec![], &vec![2]));
        p.delivered(&d, t0 + s(8));
        assert_eq!(p.due(t0 + s(10), &c, &BTreeSet::new()), None);
    }

    #[test]
    fn costs_are_looked_at_when_a_push_could_follow_and_something_may_have_moved() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut p = Pusher::new(PushPolicy::default());
        let c = costs(&[(1, 10.0)]);
        let none = BTreeSet::new();
        assert!(p.worth_checking(t0, 7), "the first full push");
        let first = p.due(t0, &c, &none).unwrap();
        p.checked(t0, 7);
        p.delivered(&first, t0);
        // Within the gap after a push: never.
        assert!(!p.worth_checking(t0 + Duration::from_millis(500), 8));
        // After it: when the knowledge changed, or the recheck passed.
        assert!(!p.worth_checking(t0 + s(2), 7), "nothing new, 2 s after");
        assert!(p.worth_checking(t0 + s(2), 8), "a new observation");
        p.checked(t0 + s(2), 8);
        assert!(!p.worth_checking(t0 + s(3), 8));
        assert!(p.worth_checking(t0 + s(7), 8), "5 s since the last look");
        // A full push due overrides both.
        assert!(p.worth_checking(t0 + s(60), 8));
        // The server came back: at once.
        p.checked(t0 + s(8), 8);
        p.server_appeared();
        assert!(p.worth_checking(t0 + s(8), 8));
    }

    /// The gap and the threshold are bounds the push may reach: a push
    /// exactly `min_gap` after the last, of a move of exactly `threshold`
    /// (not counted: it must be more), and what the server holds is counted.
    #[test]
    fn the_gap_and_the_threshold_are_inclusive_and_exclusive_as_documented() {
        let t0 = Instant::now();
        let policy = PushPolicy {
            threshold: 0.25,
            ..PushPolicy::default()
        };
        let mut p = Pusher::new(policy);
        let none = BTreeSet::new();
        let first = p.due(t0, &costs(&[(1, 8.0), (2, 8.0)]), &none).unwrap();
        p.delivered(&first, t0);
        assert_eq!(p.held(), 2);
        p.checked(t0, 1);
        let at_gap = t0 + policy.min_gap;
        assert!(
            p.worth_checking(at_gap, 2),
            "exactly the gap after the last push"
        );
        // Edge 1 moved by exactly a quarter (not pushed), edge 2 by more.
        let d = p
            .due(at_gap, &costs(&[(1, 10.0), (2, 10.5)]), &none)
            .unwrap();
        assert_eq!(d.edges, costs(&[(2, 10.5)]));
    }
}
