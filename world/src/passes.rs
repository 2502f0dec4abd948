//! The odd-pass world: what happens to one pass and not to the floor
//! (a hold), and robots of different speeds on one floor (world.md, "Odd
//! passes"). Nothing here runs unless the scenario's `passes.odd` is on.
//!
//! A hold is drawn per traversal from its own counter streams, keyed like
//! the noise by `(seed, robot, traversal index)`: the k-th traversal of a
//! robot is held (or not) the same way in every arm of an experiment. A
//! held robot stands still, so it sees its hold: with `passes.holds_seen`
//! (the default) its observation carries the held time
//! ([`crate::World::seen_hold_s`]).

use crate::rng::{self, tag};
use crate::scenario::Passes;

/// The hold of traversal number `index` of the robot with key `key`, whose
/// hold-free travel time is `free_s`: zero, or a Pareto length in
/// `[hold_min_s, hold_max_s]` (seconds). Held with probability
/// `1 - exp(-holds_per_hour * free_s / 3600)`: the longer a robot is in
/// the aisles, the likelier it meets a person or a pallet.
#[inline]
pub(crate) fn hold_s(p: &Passes, seed: u64, key: u64, index: u64, free_s: f64) -> f64 {
    if !(p.odd && free_s.is_finite() && free_s > 0.0) {
        return 0.0;
    }
    let chance = -(-p.holds_per_hour * free_s / 3600.0).exp_m1();
    if rng::uniform(seed, tag::HOLD, key, index) >= chance {
        return 0.0;
    }
    // Pareto by inversion: P(H > h) = (hold_min / h)^tail, capped.
    let u = rng::uniform_open0(seed, tag::HOLD_LENGTH, key, index);
    (p.hold_min_s * u.powf(-1.0 / p.hold_tail)).min(p.hold_max_s)
}

/// The speed factor of robot `robot`: its entry of `robot_speeds` by its
/// place among the scenario's robot ids, else 1 (also for an id the
/// scenario does not list, such as a late joiner).
pub(crate) fn speed(p: &Passes, ids: &[String], robot: &str) -> f64 {
    if !p.odd {
        return 1.0;
    }
    ids.iter()
        .position(|id| id == robot)
        .and_then(|i| p.robot_speeds.get(i).copied())
        .unwrap_or(1.0)
}
