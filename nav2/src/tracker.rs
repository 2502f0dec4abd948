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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct OnEdge {
    edge_id: u16,
    start: u16,
    end: u16,
    since: MissionTime,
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

    /// The edge being driven: `(edge id, start, end, since)`.
    pub fn current(&self) -> Option<(u16, u16, u16, MissionTime)> {
        self.on.map(|o| (o.edge_id, o.start, o.end, o.since))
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
        if let Some(o) = self.on {
            if (o.edge_id, o.start, o.end) == ids {
                return out; // repeated while an operation triggers
            }
            if fb.last_node_id == o.end {
                self.on = None;
                out.push(Event::Completed(Completed {
                    edge_id: o.edge_id,
                    start: o.start,
                    end: o.end,
                    entered_at: o.since,
                    left_at: at,
                }));
            } else {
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
