//! From Nav2's route tracking to completed edges: a pure state machine fed
//! with `compute_and_track_route` feedback and goal status, each stamped
//! with the time it was sent (or received).
//!
//! Nav2's route tracker (`nav2_route/src/route_tracker.cpp`) publishes
//! feedback at the start of a goal (`rerouted`, no edge), at every node
//! reached (naming the edge it enters), again with unchanged ids while
//! operations trigger, and at completion (no edge, `next = 0`,
//! `last = goal`). So the robot drove edge `k` from the feedback that names
//! it to the one that names the next, or completes. An edge is only
//! completed when the next feedback starts where it ended; one cut short
//! by a reroute, a new goal, a cancel or an abort, one whose end was never
//! seen, or one whose entry was not seen (the agent started, or the goal's
//! start was lost, while the robot was on it), is no observation.
//!
//! Held time: fed the robot's odometry ([`EdgeTracker::odometry`]), the
//! tracker also adds up the time the robot stood still on the edge it is
//! driving ([`StopRules`]), which the completed edge carries as
//! [`Completed::held_ns`]: the fleet learns the floor from the rest of the
//! pass. Without odometry the held time is 0.
//!
//! Not for: deciding which clock a stamp is trusted on (`crate::stamps`),
//! or talking to zenoh (`crate::link`).

use ontology::MissionTime;

use crate::msgs::{Feedback, GoalStatus, GoalStatusArray, Uuid};

/// An edge the robot completed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Completed {
    pub edge_id: u16,
    pub start: u16,
    pub end: u16,
    pub entered_at: MissionTime,
    pub left_at: MissionTime,
    /// How long (ns) the robot stood still on it, as its odometry showed:
    /// always less than `left_at - entered_at` (0 without odometry).
    pub held_ns: u64,
    /// A held time the odometry gave that cannot be (see
    /// [`HeldRefused`]): reported as 0 instead, and said here.
    pub held_refused: Option<HeldRefused>,
}

/// Why the held time the odometry gave for a pass was not believed.
///
/// The pass is then reported with held 0, as without odometry: the
/// odometry contradicts the route tracker (a frozen or stale publisher,
/// another robot's topic), and neither clamping it nor dropping the pass is
/// better. Clamped, a pass "held" almost whole would leave a driving time
/// near 0 and teach the fleet a floor far faster than any robot drives;
/// dropped, a robot with bad odometry would teach nothing at all. Reported
/// whole, the pass is what knowmesh learned before it read odometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeldRefused {
    /// The robot stood still for the whole pass (`held_ns`: what was
    /// measured), or longer than it took: it cannot have driven the edge.
    NotLessThanTravel { held_ns: u64 },
    /// Odometry said the robot stood still and never once moved on the
    /// edge it completed (`held_ns`: what was measured).
    NeverMoved { held_ns: u64 },
}

/// When odometry says the robot stands still, and which stops count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRules {
    /// Slower than this (m/s, `hypot` of the twist's linear x and y) is
    /// standing still.
    pub still_speed: f64,
    /// Turning slower than this (rad/s, `|angular.z|`): a robot rotating in
    /// place is driving.
    pub still_turn: f64,
    /// A stop shorter than this (ns) is part of driving, not a hold.
    pub min_stop: u64,
    /// Two samples further apart than this (ns): what the robot did in
    /// between is unknown, and is not counted as stopped.
    pub max_gap: u64,
}

/// 0.02 m/s: a robot slower than this moves 2 cm a second, which no
/// controller does while driving a route (wheel odometry of a standing
/// robot reads 0 or millimetres a second of noise).
pub const STILL_SPEED: f64 = 0.02;
/// 0.05 rad/s (3 degrees a second): turning faster is driving (a robot
/// aligning with its next edge), slower is gyro and encoder noise.
pub const STILL_TURN: f64 = 0.05;
/// 1 s: shorter stops are part of driving (a controller's hesitation, a
/// turn in place that reverses, a speed limit taking hold); the holds the
/// fleet must not learn as a slow floor (a person in the aisle, an
/// e-stop, an operator's pause) last seconds or minutes.
pub const MIN_STOP_NS: u64 = 1_000_000_000;
/// 1 s: odometry comes at 20-50 Hz from Nav2 robots (diff-drive controllers,
/// simulators); a gap of a second is 20 or more samples lost, in which the
/// robot may have driven.
pub const MAX_GAP_NS: u64 = 1_000_000_000;

impl Default for StopRules {
    fn default() -> StopRules {
        StopRules {
            still_speed: STILL_SPEED,
            still_turn: STILL_TURN,
            min_stop: MIN_STOP_NS,
            max_gap: MAX_GAP_NS,
        }
    }
}

impl StopRules {
    /// Whether a twist (linear x and y, m/s; angular z, rad/s) is standing
    /// still. Not finite is not still.
    pub fn still(&self, vx: f64, vy: f64, wz: f64) -> bool {
        vx.hypot(vy) < self.still_speed && wz.abs() < self.still_turn
    }
}

/// The robot's stops, from its odometry samples.
#[derive(Debug, Default)]
struct Stops {
    /// The last sample: when, and whether the robot stood still.
    last: Option<(MissionTime, bool)>,
    /// The stop going on: from the first still sample to the last one of
    /// an unbroken run.
    run: Option<(MissionTime, MissionTime)>,
}

/// What one odometry sample did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sample {
    /// Taken.
    Taken,
    /// Not after the last one (a duplicate or out of order): ignored.
    Stale,
}

/// Why an edge the robot was on is not an observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cut {
    /// The route was recomputed while the robot was on it.
    Reroute,
    /// A new goal took over.
    NewGoal,
    /// The goal was canceled.
    Canceled,
    /// The goal was aborted (or preempted).
    Aborted,
    /// The next feedback did not start where this edge ends (a lost message).
    Gap,
    /// The robot entered it before the tracker watched (the agent started
    /// mid-goal or mid-edge): when is unknown.
    EnteredUnseen,
}

/// What one input changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// The robot entered an edge (`at`: when).
    Entered {
        edge_id: u16,
        start: u16,
        end: u16,
        at: MissionTime,
    },
    /// The robot completed an edge: an observation.
    Completed(Completed),
    /// The robot left an edge (`start -> end`) it had not driven whole.
    Cut {
        edge_id: u16,
        start: u16,
        end: u16,
        why: Cut,
    },
    /// The goal completed (the robot is at `node`).
    Arrived { node: u16 },
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct OnEdge {
    edge_id: u16,
    start: u16,
    end: u16,
    since: MissionTime,
    /// Stops of at least the minimum that ended since the robot entered
    /// it (whole: clipped to the pass when it completes).
    stops: Vec<(MissionTime, MissionTime)>,
    /// Odometry showed the robot driving since it entered.
    moved: bool,
}

/// The tracker's state: the goal being followed and the edge being driven.
#[derive(Debug, Default)]
pub struct EdgeTracker {
    goal: Option<Uuid>,
    on: Option<OnEdge>,
    /// An edge entered before a reroute that continues along it, or before
    /// the tracker watched: its repeats must not start it afresh mid-edge.
    partial: Option<(u16, u16, u16)>,
    /// Edges entered before this time were entered before the tracker
    /// watched.
    watching_since: MissionTime,
    rules: StopRules,
    stops: Stops,
}

impl EdgeTracker {
    pub fn new() -> EdgeTracker {
        EdgeTracker::default()
    }

    /// A tracker that started watching at `t`: an edge entered before then
    /// is [`Cut::EnteredUnseen`], never a traversal timed from a clamped or
    /// guessed start.
    pub fn watching_since(t: MissionTime) -> EdgeTracker {
        EdgeTracker {
            watching_since: t,
            ..EdgeTracker::default()
        }
    }

    /// This tracker with other stop rules.
    pub fn with_rules(mut self, rules: StopRules) -> EdgeTracker {
        self.rules = rules;
        self
    }

    /// The stop rules it counts held time by.
    pub fn rules(&self) -> StopRules {
        self.rules
    }

    /// The edge being driven: `(edge id, start, end, since)`.
    pub fn current(&self) -> Option<(u16, u16, u16, MissionTime)> {
        self.on
            .as_ref()
            .map(|o| (o.edge_id, o.start, o.end, o.since))
    }

    /// One odometry sample, measured at `at`: whether the robot stood
    /// still then (see [`StopRules::still`]).
    ///
    /// The interval since the previous sample is a stop when the robot
    /// stood still at both of its ends (what it did in between is not
    /// seen: this never counts a sample interval of driving as held, and
    /// undercounts a stop by at most two intervals); driving otherwise; and
    /// unknown, ending any stop, when it is longer than
    /// [`StopRules::max_gap`]. A stop counts once it lasted
    /// [`StopRules::min_stop`], for the part of it after the robot entered
    /// the edge. Odometry that arrives after the feedback ending an edge is
    /// not counted for that edge.
    pub fn odometry(&mut self, at: MissionTime, still: bool) -> Sample {
        let rules = self.rules;
        let st = &mut self.stops;
        if let Some((t0, still0)) = st.last {
            if at <= t0 {
                return Sample::Stale;
            }
            let known = at - t0 <= rules.max_gap;
            if known && still0 && still {
                let run = st.run.get_or_insert((t0, at));
                run.1 = at;
            } else {
                // The stop (if any) ended at the last still sample.
                if let Some(run) = st.run.take() {
                    if run.1 - run.0 >= rules.min_stop {
                        if let Some(o) = self.on.as_mut() {
                            if run.1 > o.since {
                                o.stops.push(run);
                            }
                        }
                    }
                }
                if known {
                    if let Some(o) = self.on.as_mut() {
                        if at > o.since {
                            o.moved = true;
                        }
                    }
                }
            }
        }
        st.last = Some((at, still));
        Sample::Taken
    }

    /// The held time of the pass `o` left at `left_at`, and why a measured
    /// one was not believed.
    fn held(&self, o: &OnEdge, left_at: MissionTime) -> (u64, Option<HeldRefused>) {
        let ongoing = self.stops.run.filter(|r| r.1 - r.0 >= self.rules.min_stop);
        let held: u64 = o
            .stops
            .iter()
            .chain(ongoing.iter())
            .map(|&(a, b)| b.min(left_at).saturating_sub(a.max(o.since)))
            .sum();
        let travel = left_at.saturating_sub(o.since);
        if held == 0 {
            (0, None)
        } else if held >= travel {
            (0, Some(HeldRefused::NotLessThanTravel { held_ns: held }))
        } else if !o.moved {
            (0, Some(HeldRefused::NeverMoved { held_ns: held }))
        } else {
            (held, None)
        }
    }

    /// The goal being followed.
    pub fn goal(&self) -> Option<Uuid> {
        self.goal
    }

    fn cut(&mut self, why: Cut, out: &mut Vec<Event>) {
        if let Some(o) = self.on.take() {
            out.push(Event::Cut {
                edge_id: o.edge_id,
                start: o.start,
                end: o.end,
                why,
            });
        }
    }

    /// One feedback message of goal `goal`, sent at `at`.
    pub fn feedback(&mut self, goal: Uuid, fb: &Feedback, at: MissionTime) -> Vec<Event> {
        let mut out = Vec::new();
        let ids = (fb.current_edge_id, fb.last_node_id, fb.next_node_id);
        let completion = fb.current_edge_id == 0 && fb.next_node_id == 0;
        if self.goal != Some(goal) {
            if self.goal.is_some() {
                self.cut(Cut::NewGoal, &mut out);
            }
            self.goal = Some(goal);
            self.partial = None;
            if !fb.rerouted && !completion {
                // A goal starts with a rerouted feedback; without it, this
                // may repeat a node reached before we watched.
                return self.unseen(ids, out);
            }
        }
        if fb.rerouted {
            // A new route: whatever the robot was on was not driven as planned.
            self.cut(Cut::Reroute, &mut out);
            self.partial = (fb.current_edge_id != 0).then_some(ids);
            return out;
        }
        if let Some(o) = self.on.take() {
            if (o.edge_id, o.start, o.end) == ids {
                self.on = Some(o);
                return out; // repeated while an operation triggers
            }
            if fb.last_node_id == o.end {
                let (held_ns, held_refused) = self.held(&o, at);
                out.push(Event::Completed(Completed {
                    edge_id: o.edge_id,
                    start: o.start,
                    end: o.end,
                    entered_at: o.since,
                    left_at: at,
                    held_ns,
                    held_refused,
                }));
            } else {
                self.on = Some(o);
                self.cut(Cut::Gap, &mut out);
            }
        }
        if completion {
            // Completion: the goal node reached.
            self.partial = None;
            out.push(Event::Arrived {
                node: fb.last_node_id,
            });
            return out;
        }
        if self.partial == Some(ids) {
            return out; // still on the edge a reroute cut
        }
        // A node reached: the robot enters the edge this feedback names
        // (an edge id 0, where a graph has one, is an edge like any other).
        if at < self.watching_since {
            return self.unseen(ids, out);
        }
        self.partial = None;
        self.on = Some(OnEdge {
            edge_id: fb.current_edge_id,
            start: fb.last_node_id,
            end: fb.next_node_id,
            since: at,
            stops: Vec::new(),
            moved: false,
        });
        out.push(Event::Entered {
            edge_id: fb.current_edge_id,
            start: fb.last_node_id,
            end: fb.next_node_id,
            at,
        });
        out
    }

    /// The robot is on an edge whose entry we did not see: cut it, and let
    /// its repeats not start it afresh.
    fn unseen(&mut self, ids: (u16, u16, u16), mut out: Vec<Event>) -> Vec<Event> {
        self.partial = Some(ids);
        out.push(Event::Cut {
            edge_id: ids.0,
            start: ids.1,
            end: ids.2,
            why: Cut::EnteredUnseen,
        });
        out
    }

    /// One goal status message: a cancel or an abort of the followed goal
    /// cuts the edge it was on.
    pub fn status(&mut self, array: &GoalStatusArray) -> Vec<Event> {
        let mut out = Vec::new();
        let Some(goal) = self.goal else {
            return out;
        };
        for s in &array.status_list {
            if s.goal_info.goal_id != goal {
                continue;
            }
            match s.status {
                GoalStatus::CANCELING | GoalStatus::CANCELED => self.cut(Cut::Canceled, &mut out),
                GoalStatus::ABORTED => self.cut(Cut::Aborted, &mut out),
                _ => {}
            }
            if matches!(
                s.status,
                GoalStatus::CANCELED | GoalStatus::ABORTED | GoalStatus::SUCCEEDED
            ) {
                self.partial = None;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::GoalInfo;

    const G1: Uuid = Uuid { uuid: [1; 16] };
    const G2: Uuid = Uuid { uuid: [2; 16] };

    fn fb(rerouted: bool, last: u16, next: u16, edge: u16) -> Feedback {
        Feedback {
            last_node_id: last,
            next_node_id: next,
            current_edge_id: edge,
            rerouted,
            ..Default::default()
        }
    }

    const S: u64 = 1_000_000_000;
    const MS: u64 = 1_000_000;

    /// Feeds odometry every `step` ns over `[from, to)`, still where
    /// `still(t)`.
    fn odo(t: &mut EdgeTracker, from: u64, to: u64, step: u64, still: impl Fn(u64) -> bool) {
        let mut at = from;
        while at < to {
            t.odometry(at, still(at));
            at += step;
        }
    }

    /// The completed edges with their held time: `(edge, held ns, refused)`.
    fn held(events: &[Event]) -> Vec<(u16, u64, Option<HeldRefused>)> {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Completed(c) => Some((c.edge_id, c.held_ns, c.held_refused)),
                _ => None,
            })
            .collect()
    }

    /// A goal on edge 10 from `enter` to `leave` (ns), odometry at 20 Hz
    /// standing still where `still(t)`: the completed edge.
    fn pass(enter: u64, leave: u64, still: impl Fn(u64) -> bool) -> (u64, Option<HeldRefused>) {
        pass_by(StopRules::default(), enter, leave, still)
    }

    /// [`pass`], the tracker counting by `rules`.
    fn pass_by(
        rules: StopRules,
        enter: u64,
        leave: u64,
        still: impl Fn(u64) -> bool,
    ) -> (u64, Option<HeldRefused>) {
        let mut t = EdgeTracker::new().with_rules(rules);
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        odo(&mut t, 0, enter, 50 * MS, &still);
        t.feedback(G1, &fb(false, 1, 2, 10), enter);
        odo(&mut t, enter, leave, 50 * MS, &still);
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), leave);
        let h = held(&ev);
        assert_eq!(h.len(), 1, "{ev:?}");
        (h[0].1, h[0].2)
    }

    #[test]
    fn a_stop_mid_edge_is_held_time_within_two_sample_intervals() {
        // Entered at 1 s, still from 4 s to 9 s, left at 15 s.
        let (h, refused) = pass(S, 15 * S, |t| (4 * S..9 * S).contains(&t));
        assert_eq!(refused, None);
        // Still samples at 4.00 .. 8.95 s: the stop is 4.95 s, short of
        // the true 5 s by one interval (at most two).
        assert_eq!(h, 4_950 * MS);
        // No odometry at all: held 0, as before odometry was read.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), S);
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), 9 * S);
        assert_eq!(held(&ev), vec![(10, 0, None)]);
    }

    #[test]
    fn a_stop_shorter_than_the_minimum_is_driving() {
        // 0.9 s still: part of driving.
        let (h, _) = pass(S, 15 * S, |t| (4 * S..4 * S + 900 * MS).contains(&t));
        assert_eq!(h, 0);
        // Two short stops do not add up to a long one.
        let (h, _) = pass(S, 15 * S, |t| {
            (4 * S..4 * S + 800 * MS).contains(&t) || (5 * S..5 * S + 800 * MS).contains(&t)
        });
        assert_eq!(h, 0);
        // Just at the minimum (21 still samples, 50 ms apart): counts.
        let (h, _) = pass(S, 15 * S, |t| (4 * S..=5 * S).contains(&t));
        assert_eq!(h, S);
    }

    #[test]
    fn a_gap_in_odometry_is_unknown_never_stopped() {
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), 0);
        odo(&mut t, 0, 3 * S, 50 * MS, |_| false);
        // Still at 3 s, then nothing for 4 s, still again at 7 s for 0.5 s:
        // the gap ends the stop; neither piece lasts the minimum.
        t.odometry(3 * S, true);
        t.odometry(3 * S + 500 * MS, true);
        t.odometry(7 * S + 500 * MS, true);
        odo(&mut t, 7 * S + 550 * MS, 8 * S, 50 * MS, |_| true);
        odo(&mut t, 8 * S, 12 * S, 50 * MS, |_| false);
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), 12 * S);
        assert_eq!(held(&ev), vec![(10, 0, None)]);
        // A gap just over the bound while still: the stop is cut in two,
        // each piece counted when it lasts the minimum.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), 0);
        odo(&mut t, 0, S, 50 * MS, |_| false);
        odo(&mut t, S, 3 * S + 1, 50 * MS, |_| true); // 1 .. 3 s still
        t.odometry(4 * S + 1, true); // 1 s + 1 ns later: unknown
        odo(&mut t, 4 * S + 50 * MS, 6 * S, 50 * MS, |_| true);
        odo(&mut t, 6 * S, 8 * S, 50 * MS, |_| false);
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), 8 * S);
        let h = held(&ev)[0].1;
        // 1.00 .. 3.00 (2 s) and 4.00 .. 5.95 (1.95 s); never the gap.
        assert_eq!(h, 2 * S + 1_950 * MS - 1);
    }

    #[test]
    fn rotating_in_place_is_driving() {
        let r = StopRules::default();
        assert!(r.still(0.0, 0.0, 0.0));
        assert!(r.still(0.01, -0.01, 0.04));
        assert!(!r.still(0.0, 0.0, 0.5), "turning in place");
        assert!(!r.still(0.0, 0.0, -0.06));
        assert!(!r.still(0.015, 0.015, 0.0), "hypot of x and y");
        assert!(!r.still(f64::NAN, 0.0, 0.0));
        // A robot turning in place 5 s mid-edge held nothing.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), 0);
        let mut at = 0;
        while at < 10 * S {
            let turning = (2 * S..7 * S).contains(&at);
            let (vx, wz) = if turning { (0.0, 0.8) } else { (0.5, 0.0) };
            t.odometry(at, r.still(vx, 0.0, wz));
            at += 50 * MS;
        }
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), 10 * S);
        assert_eq!(held(&ev), vec![(10, 0, None)]);
    }

    #[test]
    fn a_stop_before_entering_counts_only_from_the_entry() {
        // Still from 0 to 6 s (waiting at the start node), entered at 5 s,
        // then driving to 12 s: 1 s of the stop is on the edge... just the
        // minimum's worth of the stop, which lasted 6 s: 0.95 s counted.
        let (h, r) = pass(5 * S, 12 * S, |t| t < 6 * S);
        assert_eq!((h, r), (950 * MS, None));
        // A stop that ended before the entry: nothing.
        let (h, _) = pass(5 * S, 12 * S, |t| t < 4 * S);
        assert_eq!(h, 0);
        // A stop going on when the edge completes counts up to the
        // completion, and the next edge gets only its own part.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), 0);
        let still = |t: u64| (6 * S..10 * S).contains(&t);
        odo(&mut t, 0, 8 * S + 1, 50 * MS, still);
        let mut ev = t.feedback(G1, &fb(false, 2, 3, 11), 8 * S);
        odo(&mut t, 8 * S + 50 * MS, 14 * S, 50 * MS, still);
        ev.extend(t.feedback(G1, &fb(false, 3, 0, 0), 14 * S));
        assert_eq!(
            held(&ev),
            vec![(10, 2 * S, None), (11, 1_950 * MS, None)],
            "6 .. 8 s on edge 10, 8 .. 9.95 s on edge 11"
        );
    }

    #[test]
    fn the_stop_rules_bounds_are_driving_and_a_tracker_counts_by_the_rules_given() {
        let r = StopRules::default();
        // Slower than the bounds is still; at them, the robot drives.
        assert!(r.still(STILL_SPEED * 0.99, 0.0, 0.0));
        assert!(!r.still(STILL_SPEED, 0.0, 0.0));
        assert!(r.still(0.0, 0.0, -STILL_TURN * 0.99));
        assert!(!r.still(0.0, 0.0, STILL_TURN));
        assert!(!r.still(0.0, 0.0, -STILL_TURN));
        // A 0.5 s stop: driving by the default's 1 s minimum, held time
        // for a tracker given a 0.4 s one.
        let short = StopRules {
            min_stop: 400 * MS,
            ..r
        };
        assert_eq!(EdgeTracker::new().with_rules(short).rules(), short);
        let stop = |t: u64| (4 * S..4 * S + 550 * MS).contains(&t);
        assert_eq!(pass(S, 15 * S, stop), (0, None));
        assert_eq!(pass_by(short, S, 15 * S, stop), (500 * MS, None));
    }

    #[test]
    fn a_short_stop_going_on_at_the_completion_is_driving() {
        // Driving, then still for the last 0.35 s before the feedback that
        // completes the edge (the robot slowing onto its node).
        let (h, r) = pass(S, 9 * S, |t| t >= 8_600 * MS);
        assert_eq!((h, r), (0, None));
    }

    #[test]
    fn motion_seen_only_at_the_instant_of_entry_is_not_driving_the_edge() {
        // Moving up to the entry at 1 s, then no odometry for 1.1 s (unknown),
        // then standing until the exit at 9 s: never seen driving on it.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        odo(&mut t, 0, S, 50 * MS, |_| false);
        t.feedback(G1, &fb(false, 1, 2, 10), S);
        t.odometry(S, false);
        odo(&mut t, 2_100 * MS, 9 * S, 50 * MS, |_| true);
        let h = held(&t.feedback(G1, &fb(false, 2, 0, 0), 9 * S));
        assert!(
            matches!(h[..], [(10, 0, Some(HeldRefused::NeverMoved { .. }))]),
            "{h:?}"
        );
    }

    #[test]
    fn held_is_never_the_whole_pass() {
        // Still from before the entry to after the exit (its odometry came
        // before the feedback that ends the pass): a frozen odometry, or
        // the wrong robot's. Held 0, and why.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), S);
        odo(&mut t, 0, 10 * S, 50 * MS, |_| true);
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), 9 * S);
        let h = held(&ev);
        assert_eq!(h[0].1, 0);
        assert!(
            matches!(h[0].2, Some(HeldRefused::NotLessThanTravel { held_ns }) if held_ns == 8 * S),
            "{h:?}"
        );
        // Still from the entry to the last sample before the exit, never
        // driving: not less than the pass by a sample, but never moved.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), S);
        odo(&mut t, S, 9 * S, 50 * MS, |_| true);
        let ev = t.feedback(G1, &fb(false, 2, 0, 0), 9 * S);
        let h = held(&ev);
        assert_eq!(h[0].1, 0);
        assert!(
            matches!(h[0].2, Some(HeldRefused::NeverMoved { held_ns }) if held_ns == 7_950 * MS),
            "{h:?}"
        );
        // Driving but for one sample interval: believed, and less.
        let (h, r) = pass(S, 9 * S, |t| (S..8_900 * MS).contains(&t));
        assert_eq!(r, None);
        assert!(h > 0 && h < 8 * S, "{h}");
    }

    #[test]
    fn stale_samples_are_ignored_and_a_cut_edge_keeps_nothing() {
        let mut t = EdgeTracker::new();
        assert_eq!(t.odometry(5 * S, true), Sample::Taken);
        assert_eq!(t.odometry(5 * S, true), Sample::Stale);
        assert_eq!(t.odometry(4 * S, false), Sample::Stale);
        // A stop on a cut edge is not carried to the next edge.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), 0);
        odo(&mut t, 0, 4 * S, 50 * MS, |t| (S..3 * S).contains(&t));
        t.status(&status(G1, GoalStatus::ABORTED));
        t.feedback(G2, &fb(true, 0, 2, 0), 5 * S);
        t.feedback(G2, &fb(false, 2, 3, 11), 6 * S);
        odo(&mut t, 6 * S, 9 * S, 50 * MS, |_| false);
        let ev = t.feedback(G2, &fb(false, 3, 0, 0), 9 * S);
        assert_eq!(held(&ev), vec![(11, 0, None)]);
    }

    fn completed(events: &[Event]) -> Vec<(u16, MissionTime, MissionTime)> {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Completed(c) => Some((c.edge_id, c.entered_at, c.left_at)),
                _ => None,
            })
            .collect()
    }

    /// Whether `ev` cuts edge `edge` for `why`.
    fn cut_of(ev: &[Event], edge: u16, why: Cut) -> bool {
        ev.iter().any(
            |e| matches!(e, Event::Cut { edge_id, why: w, .. } if *edge_id == edge && *w == why),
        )
    }

    fn status(goal: Uuid, s: i8) -> GoalStatusArray {
        GoalStatusArray {
            status_list: vec![GoalStatus {
                goal_info: GoalInfo {
                    goal_id: goal,
                    ..Default::default()
                },
                status: s,
            }],
        }
    }

    #[test]
    fn a_route_driven_to_the_end_gives_every_edge_once() {
        // Route 1 -(10)-> 2 -(11)-> 3 -(12)-> 4, with operation repeats.
        let mut t = EdgeTracker::new();
        let mut ev = Vec::new();
        ev.extend(t.feedback(G1, &fb(true, 0, 1, 0), 0)); // start: going to node 1
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 5));
        assert_eq!((t.current(), t.goal()), (Some((10, 1, 2, 5)), Some(G1)));
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 6)); // operation repeat
        ev.extend(t.feedback(G1, &fb(false, 2, 3, 11), 15));
        ev.extend(t.feedback(G1, &fb(false, 3, 4, 12), 27));
        ev.extend(t.feedback(G1, &fb(false, 3, 4, 12), 28));
        ev.extend(t.feedback(G1, &fb(false, 4, 0, 0), 40)); // completion
        ev.extend(t.status(&status(G1, GoalStatus::SUCCEEDED)));
        assert_eq!(
            completed(&ev),
            vec![(10, 5, 15), (11, 15, 27), (12, 27, 40)]
        );
        assert!(ev.contains(&Event::Arrived { node: 4 }));
        assert!(
            !ev.iter().any(|e| matches!(e, Event::Cut { .. })),
            "a clean route cuts nothing: {ev:?}"
        );
        assert_eq!(t.current(), None);
    }

    #[test]
    fn node_zero_and_edge_ids_reused_are_not_completion() {
        // Graphs may have node 0: an edge ending at node 0 is an edge.
        let mut t = EdgeTracker::new();
        let mut ev = t.feedback(G1, &fb(true, 0, 5, 0), 0);
        ev.extend(t.feedback(G1, &fb(false, 5, 0, 7), 1));
        ev.extend(t.feedback(G1, &fb(false, 0, 3, 8), 4));
        ev.extend(t.feedback(G1, &fb(false, 3, 0, 0), 9));
        assert_eq!(completed(&ev), vec![(7, 1, 4), (8, 4, 9)]);
    }

    #[test]
    fn cancel_abort_and_a_new_goal_cut_the_edge_being_driven() {
        for (how, s) in [
            (Cut::Canceled, GoalStatus::CANCELED),
            (Cut::Aborted, GoalStatus::ABORTED),
        ] {
            let mut t = EdgeTracker::new();
            let mut ev = t.feedback(G1, &fb(true, 0, 1, 0), 0);
            ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 5));
            ev.extend(t.status(&status(G1, s)));
            assert!(completed(&ev).is_empty());
            assert!(cut_of(&ev, 10, how));
        }
        // A status of another goal changes nothing.
        let mut t = EdgeTracker::new();
        t.feedback(G1, &fb(true, 0, 1, 0), 0);
        t.feedback(G1, &fb(false, 1, 2, 10), 5);
        assert!(t.status(&status(G2, GoalStatus::ABORTED)).is_empty());
        // Preemption: a new goal's feedback arrives while on edge 10.
        let ev = t.feedback(G2, &fb(true, 0, 2, 0), 8);
        assert!(cut_of(&ev, 10, Cut::NewGoal));
        let ev = t.feedback(G2, &fb(false, 2, 3, 11), 12);
        assert!(
            completed(&ev).is_empty(),
            "the robot drove to node 2 off the route"
        );
    }

    #[test]
    fn a_mid_edge_reroute_cuts_that_edge_and_tracking_resumes_at_the_next_node() {
        let mut t = EdgeTracker::new();
        let mut ev = t.feedback(G1, &fb(true, 0, 1, 0), 0);
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 5));
        // Rerouted part-way along edge 10, continuing along it.
        ev.extend(t.feedback(G1, &fb(true, 1, 2, 10), 8));
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 9)); // repeats of the cut edge
        ev.extend(t.feedback(G1, &fb(false, 2, 5, 13), 15));
        ev.extend(t.feedback(G1, &fb(false, 5, 0, 0), 22));
        assert_eq!(completed(&ev), vec![(13, 15, 22)], "edge 10 was cut");
        assert!(cut_of(&ev, 10, Cut::Reroute));
    }

    #[test]
    fn a_lost_node_feedback_is_a_gap_not_an_observation() {
        let mut t = EdgeTracker::new();
        let mut ev = t.feedback(G1, &fb(true, 0, 1, 0), 0);
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 5));
        // The feedback entering edge 11 (2 -> 3) was lost.
        ev.extend(t.feedback(G1, &fb(false, 3, 4, 12), 27));
        ev.extend(t.feedback(G1, &fb(false, 4, 0, 0), 40));
        assert_eq!(completed(&ev), vec![(12, 27, 40)]);
        assert!(cut_of(&ev, 10, Cut::Gap));
    }

    #[test]
    fn an_edge_entered_before_the_tracker_watched_is_cut_never_timed_from_a_guess() {
        // The agent starts while the robot is on edge 10 of a goal: the
        // first feedback it sees repeats the node reached before.
        let mut t = EdgeTracker::watching_since(100);
        let mut ev = t.feedback(G1, &fb(false, 1, 2, 10), 103);
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 104)); // its repeats
        ev.extend(t.feedback(G1, &fb(false, 2, 3, 11), 110));
        ev.extend(t.feedback(G1, &fb(false, 3, 0, 0), 118));
        assert_eq!(
            completed(&ev),
            vec![(11, 110, 118)],
            "edge 10's start is unknown"
        );
        assert_eq!(
            ev.iter()
                .filter(|e| matches!(
                    e,
                    Event::Cut {
                        why: Cut::EnteredUnseen,
                        ..
                    }
                ))
                .count(),
            1
        );
        // A goal that started, as stamped, before the tracker watched (a
        // feedback delayed or stamped by a clock behind ours): its first
        // edge is cut, the next one timed.
        let mut t = EdgeTracker::watching_since(100);
        let mut ev = t.feedback(G2, &fb(true, 0, 1, 0), 90);
        ev.extend(t.feedback(G2, &fb(false, 1, 2, 10), 95));
        ev.extend(t.feedback(G2, &fb(false, 2, 3, 11), 105));
        ev.extend(t.feedback(G2, &fb(false, 3, 0, 0), 112));
        assert_eq!(completed(&ev), vec![(11, 105, 112)]);
        assert!(cut_of(&ev, 10, Cut::EnteredUnseen));
        // A goal whose start the tracker saw is timed from its first node.
        let mut t = EdgeTracker::watching_since(100);
        let mut ev = t.feedback(G1, &fb(true, 0, 1, 0), 101);
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 103));
        ev.extend(t.feedback(G1, &fb(false, 2, 0, 0), 109));
        assert_eq!(completed(&ev), vec![(10, 103, 109)]);
    }

    /// A node reached at the very moment the tracker started watching is
    /// seen: the edge it enters is timed from then.
    #[test]
    fn an_edge_entered_as_watching_began_is_timed() {
        let mut t = EdgeTracker::watching_since(100);
        let mut ev = t.feedback(G1, &fb(true, 0, 1, 0), 100);
        ev.extend(t.feedback(G1, &fb(false, 1, 2, 10), 100));
        ev.extend(t.feedback(G1, &fb(false, 2, 0, 0), 130));
        assert_eq!(completed(&ev), vec![(10, 100, 130)]);
    }
}
