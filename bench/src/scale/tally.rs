//! What a fleet's [`Report`]s add up to: deliveries (who holds whose
//! observations), propagation times, and the knowmesh nodes' own counters.

use crate::reports::Report;

/// The members' reports, added up.
#[derive(Debug, Clone, PartialEq)]
pub struct Tally {
    /// Observations made, all members.
    pub made: u64,
    /// Deliveries there should be: each member's observations to every
    /// other member.
    pub want: u64,
    /// Deliveries there were, by push (3 s after production).
    pub got: u64,
    /// Deliveries once each member made one catch-up fetch (knowmesh only: 0 for raw).
    pub got_repaired: u64,
    /// Every push's propagation, µs, all members.
    pub latencies_us: Vec<f64>,
    /// The slowest member's p99 of recording one observation.
    pub record_p99_us: f64,
    /// Joins and leaves each member saw, mean.
    pub joins: f64,
    pub leaves: f64,
    /// knowmesh's nodes, mean per member (0 for raw members).
    pub node: NodeMeans,
}

/// knowmesh nodes' counters, mean per member: before "go" (start-up
/// catch-ups) and during production.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeMeans {
    pub fetches_start: f64,
    pub fetches_prod: f64,
    pub served_prod: f64,
    /// Peers' observations stored during production, by push and by fetch.
    pub received_prod: f64,
    pub fetched_prod: f64,
    /// Observations the catch-up fetch after production brought.
    pub repaired: f64,
}

impl Tally {
    pub fn of(reports: &[Report]) -> Tally {
        let (mut want, mut got, mut got_repaired) = (0u64, 0u64, 0u64);
        for r in reports {
            for other in reports.iter().filter(|o| o.id != r.id) {
                want += other.made;
                // More than it made would be another run's: never counted.
                let held = |per_robot: &std::collections::BTreeMap<String, u64>| {
                    per_robot
                        .get(&other.id)
                        .copied()
                        .unwrap_or(0)
                        .min(other.made)
                };
                got += held(&r.per_robot);
                if let Some(node) = &r.node {
                    got_repaired += held(&node.per_robot_repaired);
                }
            }
        }
        let n = reports.len().max(1) as f64;
        let mean = |f: &dyn Fn(&Report) -> f64| reports.iter().map(f).sum::<f64>() / n;
        let node_mean = |f: &dyn Fn(&crate::reports::NodeReport) -> f64| {
            mean(&|r: &Report| r.node.as_ref().map_or(0.0, f))
        };
        Tally {
            made: reports.iter().map(|r| r.made).sum(),
            want,
            got,
            got_repaired,
            latencies_us: reports
                .iter()
                .flat_map(|r| r.latency_us.iter().map(|&us| f64::from(us)))
                .collect(),
            record_p99_us: reports.iter().map(|r| r.record_p99_us).fold(0.0, f64::max),
            joins: mean(&|r| r.joins as f64),
            leaves: mean(&|r| r.leaves as f64),
            node: NodeMeans {
                fetches_start: node_mean(&|n| n.at_go.fetches as f64),
                fetches_prod: node_mean(&|n| n.at_end.fetches as f64 - n.at_go.fetches as f64),
                served_prod: node_mean(&|n| {
                    n.at_end.queries_served as f64 - n.at_go.queries_served as f64
                }),
                received_prod: node_mean(&|n| n.at_end.received as f64 - n.at_go.received as f64),
                fetched_prod: node_mean(&|n| n.at_end.fetched as f64 - n.at_go.fetched as f64),
                repaired: node_mean(&|n| n.repaired as f64),
            },
        }
    }

    /// `got` as a share of the deliveries wanted (0 when none were).
    pub fn share(&self, got: u64) -> f64 {
        if self.want == 0 {
            0.0
        } else {
            got as f64 / self.want as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reports::NodeReport;
    use protocol::status::Counters;

    fn member(id: &str, made: u64, holds: &[(&str, u64)], node: Option<NodeReport>) -> Report {
        Report {
            id: id.into(),
            made,
            per_robot: holds.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            joins: 2,
            leaves: 0,
            record_p50_us: 100.0,
            record_p99_us: made as f64,
            latency_us: vec![made as u32],
            node,
        }
    }

    #[test]
    fn deliveries_count_each_members_observations_at_every_other() {
        let node = |repaired: &[(&str, u64)]| NodeReport {
            at_go: Counters {
                fetches: 1,
                ..Counters::default()
            },
            at_end: Counters {
                fetches: 4,
                received: 9,
                ..Counters::default()
            },
            repaired: 2,
            per_robot_repaired: repaired.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        };
        // a holds 8 of b's 10, b holds all of a's 5 and 99 of a stranger's;
        // a holds more of b than b made after its fetch: capped.
        let reports = [
            member("a", 5, &[("b", 8)], Some(node(&[("b", 12)]))),
            member("b", 10, &[("a", 5), ("z", 99)], Some(node(&[("a", 5)]))),
        ];
        let t = Tally::of(&reports);
        assert_eq!((t.made, t.want, t.got, t.got_repaired), (15, 15, 13, 15));
        assert!((t.share(t.got) - 13.0 / 15.0).abs() < 1e-12);
        assert_eq!(t.latencies_us, [5.0, 10.0]);
        assert_eq!(t.record_p99_us, 10.0);
        assert_eq!(
            t.node,
            NodeMeans {
                fetches_start: 1.0,
                fetches_prod: 3.0,
                served_prod: 0.0,
                received_prod: 9.0,
                fetched_prod: 0.0,
                repaired: 2.0,
            }
        );
        assert_eq!(t.joins, 2.0);
    }

    #[test]
    fn raw_members_have_no_node_figures() {
        let t = Tally::of(&[member("a", 3, &[("b", 3)], None), member("b", 3, &[], None)]);
        assert_eq!((t.want, t.got, t.got_repaired), (6, 3, 0));
        assert_eq!(t.node, NodeMeans::default());
        assert_eq!(Tally::of(&[]).share(0), 0.0);
    }
}
