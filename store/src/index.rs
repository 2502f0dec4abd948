//! The in-memory index every [`Store`](crate::Store) answers from.
//!
//! Robot ids and node ids are interned to `u32`; each edge keeps its
//! observations as compact [`Rec`]s in a deque sorted by
//! `(finished_at, robot, seq)`, so "newest n" is a walk from the back and a
//! time range is two binary searches. Observations mostly arrive in time
//! order, so insertion is usually a `push_back`; retention pops from the front.

use std::collections::VecDeque;

use ontology::ids::{table_bytes, Interner};
use ontology::{FastHashMap as HashMap, FastHashSet as HashSet, Observation, ObservationRef};
use protocol::params::in_ranges;

use crate::{Query, Retention};

/// `(robot, seq)` with the robot interned.
pub(crate) type Key = (u32, u64);

/// One stored observation, without its edge (the deque it sits in says that).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rec {
    pub seq: u64,
    pub started: u64,
    pub finished: u64,
    pub tt: f64,
    pub held: f64,
    pub robot: u32,
}

#[derive(Debug)]
struct EdgeLog {
    origin: u32,
    dest: u32,
    recs: VecDeque<Rec>,
}

/// Where an inserted observation sits: enough to find it again, and rebuild
/// it, for as long as it is stored (see [`Index::view_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Loc {
    edge: u32,
    rec: Rec,
}

/// What happened to one inserted observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// `(robot, seq)` was already stored.
    Known,
    /// New, and still stored after retention ran.
    Stored,
    /// New, but retention dropped it at once (older than everything kept).
    Dropped,
}

#[derive(Debug)]
pub(crate) struct Index {
    nodes: Interner,
    robots: Interner,
    edge_of: HashMap<(u32, u32), u32>,
    edges: Vec<EdgeLog>,
    known: HashSet<Key>,
    /// Stored observations per robot (to list robots that still have some).
    robot_counts: Vec<usize>,
    /// Highest seq ever inserted per robot, retained or not: `next_seq` must
    /// never hand out one of these again.
    max_seq: Vec<u64>,
    /// Newest `finished_at` ever inserted: "now" for the age policy, since
    /// the store never reads a clock.
    clock: u64,
    /// `clock` at the last full age sweep.
    swept_at: u64,
    retention: Retention,
}

impl Index {
    pub fn new(retention: Retention) -> Index {
        Index {
            nodes: Interner::default(),
            robots: Interner::default(),
            edge_of: HashMap::default(),
            edges: Vec::new(),
            known: HashSet::default(),
            robot_counts: Vec::new(),
            max_seq: Vec::new(),
            clock: 0,
            swept_at: 0,
            retention,
        }
    }

    pub fn len(&self) -> usize {
        self.known.len()
    }

    pub fn retention(&self) -> Retention {
        self.retention
    }

    pub fn robot_name(&self, r: u32) -> &str {
        self.robots.name(r)
    }

    pub fn contains(&self, robot: &str, seq: u64) -> bool {
        self.robots
            .get(robot)
            .is_some_and(|r| self.known.contains(&(r, seq)))
    }

    /// Highest seq ever inserted for `robot` (0 if none).
    pub fn max_seq(&self, robot: &str) -> u64 {
        self.robots
            .get(robot)
            .map_or(0, |r| self.max_seq[r as usize])
    }

    fn robot_id(&mut self, robot: &str) -> u32 {
        let r = self.robots.intern(robot);
        if r as usize == self.robot_counts.len() {
            self.robot_counts.push(0);
            self.max_seq.push(0);
        }
        r
    }

    fn edge_id(&mut self, origin: &str, dest: &str) -> u32 {
        let o = self.nodes.intern(origin);
        let d = self.nodes.intern(dest);
        let next = self.edges.len() as u32;
        let e = *self.edge_of.entry((o, d)).or_insert(next);
        if e == next {
            self.edges.push(EdgeLog {
                origin: o,
                dest: d,
                recs: VecDeque::new(),
            });
        }
        e
    }

    fn lookup_edge(&self, origin: &str, dest: &str) -> Option<u32> {
        let o = self.nodes.get(origin)?;
        let d = self.nodes.get(dest)?;
        self.edge_of.get(&(o, d)).copied()
    }

    /// Inserts one observation (fields assumed valid). Keys that retention
    /// removes (possibly including this one) are appended to `evicted`.
    pub fn insert(&mut self, obs: ObservationRef<'_>, evicted: &mut Vec<Key>) -> Outcome {
        self.insert_loc(obs, evicted).0
    }

    /// [`Self::insert`], also saying where the observation went (meaningful
    /// when it was stored).
    pub fn insert_loc(
        &mut self,
        obs: ObservationRef<'_>,
        evicted: &mut Vec<Key>,
    ) -> (Outcome, Loc) {
        let r = self.robot_id(obs.robot);
        let rec = Rec {
            seq: obs.seq,
            started: obs.started_at,
            finished: obs.finished_at,
            tt: obs.travel_time_s,
            held: obs.held_s,
            robot: r,
        };
        if !self.known.insert((r, obs.seq)) {
            return (
                Outcome::Known,
                Loc {
                    edge: u32::MAX,
                    rec,
                },
            );
        }
        let ms = &mut self.max_seq[r as usize];
        *ms = (*ms).max(obs.seq);
        self.robot_counts[r as usize] += 1;
        let e = self.edge_id(obs.origin, obs.dest);
        let robots = &self.robots;
        let recs = &mut self.edges[e as usize].recs;
        let in_order = recs
            .back()
            .is_none_or(|last| rec_order(robots, last, &rec).is_le());
        if in_order {
            recs.push_back(rec);
        } else {
            let at = place_from_back(robots, recs, &rec);
            recs.insert(at, rec);
        }
        self.clock = self.clock.max(obs.finished_at);
        let before = evicted.len();
        self.prune_edge(e, self.age_cutoff(), evicted);
        if let Some(max_age) = self.retention.max_age_ns {
            // Edges nobody drives any more age too: sweep them all whenever
            // the clock has moved on by an eighth of the window.
            if self.clock.saturating_sub(self.swept_at) >= (max_age / 8).max(1) {
                self.prune_all(self.age_cutoff(), evicted);
            }
        }
        // Retention may have taken it at once (older than all it keeps).
        let outcome = if evicted[before..].contains(&(r, obs.seq)) {
            Outcome::Dropped
        } else {
            Outcome::Stored
        };
        (outcome, Loc { edge: e, rec })
    }

    pub fn contains_key(&self, key: Key) -> bool {
        self.known.contains(&key)
    }

    /// The observation inserted at `loc`, if it is still stored there (not
    /// evicted since, nor replaced by another one with its robot and seq).
    pub fn view_at(&self, loc: &Loc) -> Option<ObservationRef<'_>> {
        if !self.known.contains(&(loc.rec.robot, loc.rec.seq)) {
            return None;
        }
        let log = self.edges.get(loc.edge as usize)?;
        let at = place_from_back(&self.robots, &log.recs, &loc.rec);
        log.recs
            .get(at)
            .filter(|r| **r == loc.rec)
            .map(|r| self.view(log, r))
    }

    fn age_cutoff(&self) -> Option<u64> {
        self.retention
            .max_age_ns
            .map(|a| self.clock.saturating_sub(a))
    }

    /// Applies retention to every edge, with ages measured from `now` (or the
    /// store's own clock if that is later).
    pub fn prune_all_at(&mut self, now: u64, evicted: &mut Vec<Key>) {
        let cutoff = self
            .retention
            .max_age_ns
            .map(|a| now.max(self.clock).saturating_sub(a));
        self.prune_all(cutoff, evicted);
    }

    fn prune_all(&mut self, cutoff: Option<u64>, evicted: &mut Vec<Key>) {
        for e in 0..self.edges.len() as u32 {
            self.prune_edge(e, cutoff, evicted);
        }
        self.swept_at = self.clock;
    }

    /// Drops the oldest observations of edge `e` beyond the per-edge bound,
    /// and every one finished before `cutoff`.
    fn prune_edge(&mut self, e: u32, cutoff: Option<u64>, evicted: &mut Vec<Key>) {
        let recs = &mut self.edges[e as usize].recs;
        let keep = self.retention.per_edge.unwrap_or(usize::MAX);
        while let Some(front) = recs.front() {
            let too_many = recs.len() > keep;
            let too_old = cutoff.is_some_and(|c| front.finished < c);
            if !(too_many || too_old) {
                break;
            }
            let key = (front.robot, front.seq);
            recs.pop_front();
            self.known.remove(&key);
            self.robot_counts[key.0 as usize] -= 1;
            evicted.push(key);
        }
    }

    fn materialize(&self, log: &EdgeLog, r: &Rec) -> Observation {
        self.view(log, r).to_owned()
    }

    fn view(&self, log: &EdgeLog, r: &Rec) -> ObservationRef<'_> {
        ObservationRef {
            robot: self.robots.name(r.robot),
            seq: r.seq,
            origin: self.nodes.name(log.origin),
            dest: self.nodes.name(log.dest),
            started_at: r.started,
            finished_at: r.finished,
            travel_time_s: r.tt,
            held_s: r.held,
        }
    }

    /// Edges (with at least one observation) in `(origin, dest)` order.
    fn sorted_edges(&self, keep: impl Fn(&EdgeLog) -> bool) -> Vec<&EdgeLog> {
        let mut v: Vec<&EdgeLog> = self
            .edges
            .iter()
            .filter(|l| !l.recs.is_empty() && keep(l))
            .collect();
        v.sort_by(|a, b| {
            (self.nodes.name(a.origin), self.nodes.name(a.dest))
                .cmp(&(self.nodes.name(b.origin), self.nodes.name(b.dest)))
        });
        v
    }

    pub fn edge_count(&self) -> usize {
        self.edges.iter().filter(|l| !l.recs.is_empty()).count()
    }

    pub fn count_edge(&self, origin: &str, dest: &str) -> usize {
        self.lookup_edge(origin, dest)
            .map_or(0, |e| self.edges[e as usize].recs.len())
    }

    pub fn query_matching(
        &self,
        edge_filter: impl Fn(&str, &str) -> bool,
        q: &Query,
    ) -> Vec<ObservationRef<'_>> {
        self.query_lacking(edge_filter, q, |_| None)
    }

    /// [`Self::query_matching`], leaving out what `held(robot)` covers:
    /// sorted, disjoint, inclusive seq ranges, asked once per robot, and
    /// checked before an observation is looked at further (a catch-up's
    /// answer is mostly what the asker holds).
    pub fn query_lacking<'h>(
        &self,
        edge_filter: impl Fn(&str, &str) -> bool,
        q: &Query,
        held: impl Fn(&str) -> Option<&'h [(u64, u64)]>,
    ) -> Vec<ObservationRef<'_>> {
        // Per robot number: not asked yet, or what `held` said.
        type Held<'h> = Option<&'h [(u64, u64)]>;
        let mut ranges: Vec<Option<Held<'h>>> = vec![None; self.robots.count()];
        let mut lacks = |r: &Rec| {
            let rs =
                *ranges[r.robot as usize].get_or_insert_with(|| held(self.robots.name(r.robot)));
            !rs.is_some_and(|rs| in_ranges(rs, r.seq))
        };
        let robot = match &q.robot {
            Some(name) => match self.robots.get(name) {
                Some(r) => Some(r),
                None => return Vec::new(),
            },
            None => None,
        };
        let logs: Vec<&EdgeLog> = match (&q.origin, &q.dest) {
            (Some(o), Some(d)) => match self.lookup_edge(o, d) {
                Some(e) if edge_filter(o, d) => vec![&self.edges[e as usize]],
                _ => Vec::new(),
            },
            _ => self.sorted_edges(|l| {
                let (o, d) = (self.nodes.name(l.origin), self.nodes.name(l.dest));
                q.origin.as_deref().is_none_or(|x| x == o)
                    && q.dest.as_deref().is_none_or(|x| x == d)
                    && edge_filter(o, d)
            }),
        };
        let limit = q.limit_per_edge.unwrap_or(usize::MAX);
        let mut out = Vec::new();
        for log in logs {
            let recs = &log.recs;
            let lo = q
                .since
                .map_or(0, |s| recs.partition_point(|r| r.finished < s));
            let hi = q
                .until
                .map_or(recs.len(), |u| recs.partition_point(|r| r.finished <= u));
            if lo >= hi {
                continue;
            }
            let start = out.len();
            let window = recs.range(lo..hi).rev();
            match robot {
                Some(rb) => out.extend(
                    window
                        .filter(|r| r.robot == rb)
                        .take(limit)
                        .filter(|r| lacks(r))
                        .map(|r| self.view(log, r)),
                ),
                None => out.extend(
                    window
                        .take(limit)
                        .filter(|r| lacks(r))
                        .map(|r| self.view(log, r)),
                ),
            }
            out[start..].reverse();
        }
        out
    }

    pub fn newest(
        &self,
        origin: &str,
        dest: &str,
        robot: Option<&str>,
        n: usize,
    ) -> Vec<Observation> {
        let Some(e) = self.lookup_edge(origin, dest) else {
            return Vec::new();
        };
        let log = &self.edges[e as usize];
        match robot {
            None => log
                .recs
                .iter()
                .rev()
                .take(n)
                .map(|r| self.materialize(log, r))
                .collect(),
            Some(name) => {
                let Some(rb) = self.robots.get(name) else {
                    return Vec::new();
                };
                log.recs
                    .iter()
                    .rev()
                    .filter(|r| r.robot == rb)
                    .take(n)
                    .map(|r| self.materialize(log, r))
                    .collect()
            }
        }
    }

    pub fn newest_per_edge(&self) -> Vec<Observation> {
        self.sorted_edges(|_| true)
            .into_iter()
            .filter_map(|l| l.recs.back().map(|r| self.materialize(l, r)))
            .collect()
    }

    pub fn newest_finished_at(&self, origin: &str, dest: &str) -> Option<u64> {
        let e = self.lookup_edge(origin, dest)?;
        self.edges[e as usize].recs.back().map(|r| r.finished)
    }

    pub fn iter(&self) -> impl Iterator<Item = Observation> + '_ {
        self.sorted_edges(|_| true)
            .into_iter()
            .flat_map(move |l| l.recs.iter().map(move |r| self.materialize(l, r)))
    }

    /// Every stored `(robot, seq)` finished at or after `since`, per robot
    /// (robots in id order, seqs in no particular order).
    pub fn held_seqs(&self, since: u64) -> Vec<(&str, Vec<u64>)> {
        let mut per: Vec<Vec<u64>> = vec![Vec::new(); self.robot_counts.len()];
        for log in &self.edges {
            let from = log.recs.partition_point(|r| r.finished < since);
            for r in log.recs.range(from..) {
                per[r.robot as usize].push(r.seq);
            }
        }
        let mut out: Vec<(&str, Vec<u64>)> = per
            .into_iter()
            .enumerate()
            .filter(|(_, v)| !v.is_empty())
            .map(|(r, v)| (self.robots.name(r as u32), v))
            .collect();
        out.sort_by(|a, b| a.0.cmp(b.0));
        out
    }

    pub fn robots(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .robot_counts
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(r, _)| self.robots.name(r as u32).to_string())
            .collect();
        v.sort();
        v
    }

    pub fn approx_heap_bytes(&self) -> usize {
        let recs: usize = self
            .edges
            .iter()
            .map(|l| l.recs.capacity() * std::mem::size_of::<Rec>())
            .sum();
        recs + self.edges.capacity() * std::mem::size_of::<EdgeLog>()
            + table_bytes(self.known.capacity(), std::mem::size_of::<Key>())
            + table_bytes(
                self.edge_of.capacity(),
                std::mem::size_of::<((u32, u32), u32)>(),
            )
            + (self.robot_counts.capacity() + self.max_seq.capacity()) * 8
            + self.nodes.heap_bytes()
            + self.robots.heap_bytes()
    }
}

/// Where `rec` belongs in `recs` (sorted by [`rec_order`]): the first
/// position whose record is not before it. Galloping from the back (1, 2, 4,
/// ... records back), then a binary search within the last step: a peer's
/// observation is at most seconds late, so its place is among an edge's
/// newest records, whose memory is warm, and the write-behind looks up what
/// it took seconds ago. A binary search over the whole edge touched a cold
/// cache line per step: in a fleet of 256 agents on one host, 8 % of the
/// host's CPU (BENCHMARKS.md, "Where an agent's CPU goes").
fn place_from_back(robots: &Interner, recs: &VecDeque<Rec>, rec: &Rec) -> usize {
    let before = |i: usize| rec_order(robots, &recs[i], rec).is_lt();
    // Every record at `hi` or after it is not before `rec`.
    let mut hi = recs.len();
    let mut step = 1;
    let mut lo = hi.saturating_sub(step);
    while lo > 0 && !before(lo) {
        hi = lo;
        step *= 2;
        lo = hi.saturating_sub(step);
    }
    // The place is in `lo..=hi`: `lo` is 0 or a record before `rec`.
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if before(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The order within one edge: `(finished_at, robot id string, seq)`.
fn rec_order(robots: &Interner, a: &Rec, b: &Rec) -> std::cmp::Ordering {
    a.finished
        .cmp(&b.finished)
        .then_with(|| {
            if a.robot == b.robot {
                std::cmp::Ordering::Equal
            } else {
                robots.name(a.robot).cmp(robots.name(b.robot))
            }
        })
        .then(a.seq.cmp(&b.seq))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Observation `i` of edge a -> b: robot `r{i % 5}`, finished at `10 i`
    /// (robots' own seqs count up with it).
    fn obs(i: u64) -> Observation {
        Observation {
            robot: format!("r{}", i % 5),
            seq: i / 5 + 1,
            origin: "a".into(),
            dest: "b".into(),
            started_at: 10 * i,
            finished_at: 10 * i + 5,
            travel_time_s: 1.0 + i as f64,
            held_s: 0.0,
        }
    }

    /// Inserts observations `order` in that order; checks that the edge ends
    /// sorted and that every one is found where its insert said it went.
    fn insert_and_find(order: &[u64]) {
        let mut index = Index::new(Retention::unbounded());
        let mut evicted = Vec::new();
        let mut locs = Vec::new();
        for &i in order {
            let o = obs(i);
            let (outcome, loc) = index.insert_loc(o.view(), &mut evicted);
            assert_eq!(outcome, Outcome::Stored, "observation {i}");
            locs.push((i, loc));
        }
        let mut sorted = order.to_vec();
        sorted.sort_unstable();
        let held: Vec<Observation> = index.iter().collect();
        let want: Vec<Observation> = sorted.iter().map(|&i| obs(i)).collect();
        assert_eq!(
            held, want,
            "the edge is not in (finished, robot, seq) order"
        );
        for (i, loc) in locs {
            assert_eq!(
                index.view_at(&loc).map(|v| v.to_owned()),
                Some(obs(i)),
                "observation {i} is not found where it was inserted"
            );
        }
    }

    #[test]
    fn late_observations_find_their_place_from_any_distance_back() {
        // Every distance from 1 to 299 back: observation k arrives after
        // every later one up to 300.
        for late in [
            1u64, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 100, 255, 256, 257, 299,
        ] {
            let mut order: Vec<u64> = (0..300).filter(|&i| i != 300 - 1 - late).collect();
            order.push(300 - 1 - late);
            insert_and_find(&order);
        }
        // Each delayed by its own amount, as pushes over a busy link.
        let mut delayed: Vec<(u64, u64)> = (0..400).map(|i| (i + (i * 7919) % 37, i)).collect();
        delayed.sort_unstable();
        insert_and_find(&delayed.iter().map(|&(_, i)| i).collect::<Vec<_>>());
        // Any order at all (a fetch's replies, a restart's reload).
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut shuffled: Vec<u64> = (0..500).collect();
        for k in (1..shuffled.len()).rev() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            shuffled.swap(k, (x % (k as u64 + 1)) as usize);
        }
        insert_and_find(&shuffled);
    }

    #[test]
    fn an_evicted_observation_is_no_longer_found() {
        let mut index = Index::new(Retention {
            per_edge: Some(3),
            max_age_ns: None,
        });
        let mut evicted = Vec::new();
        let locs: Vec<Loc> = [4u64, 2, 3, 1]
            .iter()
            .map(|&i| index.insert_loc(obs(i).view(), &mut evicted).1)
            .collect();
        // 1 came last but is the oldest: dropped at once, 2 to 4 kept.
        assert_eq!(evicted.len(), 1);
        assert_eq!(index.view_at(&locs[3]), None);
        for (loc, i) in locs[..3].iter().zip([4u64, 2, 3]) {
            assert_eq!(index.view_at(loc).map(|v| v.to_owned()), Some(obs(i)));
        }
    }
}
