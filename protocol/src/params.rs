//! Selector parameters of an `edge/**` query: `since`, `until`, `limit`,
//! `robot`, `have`.
//!
//! `edge/**?since=<ns>;until=<ns>;limit=<n per edge>;robot=<id>;have=<held>`.
//! `have` lists the seqs the asker already holds, per robot
//! (`r1:1-40+42-57,r2:1-12`), and the answer leaves them out: a catch-up of
//! a peer that misses nothing costs one empty answer instead of the whole
//! window. A peer that does not know `have` ignores it and sends everything
//! (duplicates are dropped on arrival), so it is a saving, never a change
//! of meaning. Unknown
//! parameters are ignored; malformed ones are an error (the queryable
//! replies with it rather than staying silent). Parsing is pure and total:
//! it never panics and never allocates more than its input.

use std::collections::BTreeMap;

use ontology::ids::check_id;
use thiserror::Error;

/// Largest `limit` accepted (newest n per edge).
pub const MAX_LIMIT: usize = 100_000;

/// Parsed parameters of a fetch.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FetchParams {
    /// Only observations finished at or after this mission time (ns).
    pub since: Option<u64>,
    /// Only observations finished at or before this mission time (ns).
    pub until: Option<u64>,
    /// Newest `limit` per edge.
    pub limit: Option<usize>,
    /// Only this robot's observations.
    pub robot: Option<String>,
    /// Leave out what the asker already holds.
    pub have: Option<Have>,
}

/// Most seq ranges a `have` may carry (summed over robots). A summary that
/// would be longer keeps its longest ranges: claiming less than is held only
/// costs duplicates, never a missing observation.
pub const MAX_HAVE_RANGES: usize = 2048;

/// The seqs an asker holds: per robot, sorted disjoint inclusive ranges.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Have {
    robots: BTreeMap<String, Vec<(u64, u64)>>,
}

impl Have {
    /// From each robot's seqs (any order, repeats allowed), at most
    /// [`MAX_HAVE_RANGES`] ranges in all (the shortest ones are dropped first).
    pub fn from_seqs<'a>(per_robot: impl IntoIterator<Item = (&'a str, Vec<u64>)>) -> Have {
        let mut robots: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
        for (robot, mut seqs) in per_robot {
            if seqs.is_empty() || check_id(robot).is_err() {
                continue;
            }
            seqs.sort_unstable();
            let ranges = robots.entry(robot.to_string()).or_default();
            for s in seqs {
                push_seq_range(ranges, s, s);
            }
        }
        let mut have = Have { robots };
        have.cap(MAX_HAVE_RANGES);
        have
    }

    /// Keeps the `max` longest ranges (ties: the newest).
    fn cap(&mut self, max: usize) {
        let total = self.range_count();
        if total <= max {
            return;
        }
        let mut lens: Vec<u64> = self
            .robots
            .values()
            .flat_map(|rs| rs.iter().map(|(lo, hi)| hi - lo))
            .collect();
        lens.sort_unstable_by(|a, b| b.cmp(a));
        let threshold = lens[max - 1];
        // Ranges longer than the threshold all stay; ranges of exactly the
        // threshold length stay while the budget lasts, newest first.
        let mut at_threshold = max - lens[..max].iter().filter(|&&l| l > threshold).count();
        for rs in self.robots.values_mut() {
            let mut keep = Vec::with_capacity(rs.len());
            for &(lo, hi) in rs.iter().rev() {
                let l = hi - lo;
                if l > threshold || (l == threshold && at_threshold > 0) {
                    if l == threshold {
                        at_threshold -= 1;
                    }
                    keep.push((lo, hi));
                }
            }
            keep.reverse();
            *rs = keep;
        }
        self.robots.retain(|_, rs| !rs.is_empty());
    }

    /// The seq ranges held of `robot` (sorted, disjoint, inclusive).
    pub fn ranges(&self, robot: &str) -> Option<&[(u64, u64)]> {
        self.robots.get(robot).map(Vec::as_slice)
    }

    /// Whether `robot`'s `seq` is held.
    pub fn contains(&self, robot: &str, seq: u64) -> bool {
        self.ranges(robot).is_some_and(|rs| in_ranges(rs, seq))
    }

    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// Ranges over all robots.
    pub fn range_count(&self) -> usize {
        self.robots.values().map(Vec::len).sum()
    }

    /// `r1:1-40+42-57,r2:1-12` (a single seq is written alone: `r3:7`).
    pub fn to_param(&self) -> String {
        let mut out = String::new();
        for (robot, rs) in &self.robots {
            if !out.is_empty() {
                out.push(',');
            }
            out.push_str(robot);
            out.push(':');
            for (i, &(lo, hi)) in rs.iter().enumerate() {
                if i > 0 {
                    out.push('+');
                }
                if lo == hi {
                    out.push_str(&lo.to_string());
                } else {
                    out.push_str(&format!("{lo}-{hi}"));
                }
            }
        }
        out
    }

    /// The inverse of [`Have::to_param`]. Ranges may come in any order and
    /// overlap (they are merged); an empty value holds nothing.
    pub fn parse(value: &str) -> Result<Have, ParamError> {
        let mut robots: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
        let mut count = 0usize;
        for entry in value.split(',').filter(|e| !e.is_empty()) {
            let (robot, ranges) = entry
                .split_once(':')
                .ok_or_else(|| bad("have", entry, "expected <robot>:<seq ranges>"))?;
            check_id(robot).map_err(|_| bad("have", robot, "not a key-safe robot id"))?;
            let mut parsed = Vec::new();
            for r in ranges.split('+') {
                count += 1;
                if count > 2 * MAX_HAVE_RANGES {
                    return Err(bad("have", value, "too many seq ranges"));
                }
                let (lo, hi) = match r.split_once('-') {
                    Some((lo, hi)) => (parse_seq(lo)?, parse_seq(hi)?),
                    None => {
                        let s = parse_seq(r)?;
                        (s, s)
                    }
                };
                if lo == 0 || lo > hi {
                    return Err(bad("have", r, "a seq range is lo-hi with 1 <= lo <= hi"));
                }
                parsed.push((lo, hi));
            }
            let rs = robots.entry(robot.to_string()).or_default();
            rs.extend(parsed);
        }
        for rs in robots.values_mut() {
            rs.sort_unstable();
            let mut merged: Vec<(u64, u64)> = Vec::with_capacity(rs.len());
            for &(lo, hi) in rs.iter() {
                push_seq_range(&mut merged, lo, hi);
            }
            *rs = merged;
        }
        Ok(Have { robots })
    }
}

/// Appends `lo..=hi` (with `lo` >= every earlier `lo`) to sorted ranges,
/// merging it with the last one when they touch or overlap.
fn push_seq_range(ranges: &mut Vec<(u64, u64)>, lo: u64, hi: u64) {
    match ranges.last_mut() {
        Some(last) if lo <= last.1.saturating_add(1) => last.1 = last.1.max(hi),
        _ => ranges.push((lo, hi)),
    }
}

fn parse_seq(value: &str) -> Result<u64, ParamError> {
    if value.is_empty() || value.len() > 20 || !value.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad("have", value, "expected a seq (a positive integer)"));
    }
    value
        .parse()
        .map_err(|_| bad("have", value, "seq out of range"))
}

/// A malformed selector parameter.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ParamError {
    #[error("parameter {name}={value:?}: {reason}")]
    Bad {
        name: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("since {since} is after until {until}")]
    EmptyRange { since: u64, until: u64 },
}

impl FetchParams {
    /// Parses zenoh selector parameters (`a=1;b=2`; `&` is accepted too).
    pub fn parse(params: &str) -> Result<FetchParams, ParamError> {
        let mut out = FetchParams::default();
        for pair in params.split([';', '&']).filter(|p| !p.is_empty()) {
            let (name, value) = pair.split_once('=').unwrap_or((pair, ""));
            match name {
                "since" => out.since = Some(parse_u64("since", value)?),
                "until" => out.until = Some(parse_u64("until", value)?),
                "limit" => {
                    let n = parse_u64("limit", value)?;
                    if n == 0 || n > MAX_LIMIT as u64 {
                        return Err(bad("limit", value, "must be between 1 and 100000"));
                    }
                    out.limit = Some(n as usize);
                }
                "robot" => {
                    check_id(value).map_err(|_| bad("robot", value, "not a key-safe robot id"))?;
                    out.robot = Some(value.to_string());
                }
                "have" => out.have = Some(Have::parse(value)?),
                _ => {} // unknown parameters are ignored (protocol.md)
            }
        }
        if let (Some(since), Some(until)) = (out.since, out.until) {
            if since > until {
                return Err(ParamError::EmptyRange { since, until });
            }
        }
        Ok(out)
    }

    /// Formats as selector parameters, the inverse of [`FetchParams::parse`].
    pub fn to_selector_params(&self) -> String {
        let mut parts = Vec::new();
        if let Some(s) = self.since {
            parts.push(format!("since={s}"));
        }
        if let Some(u) = self.until {
            parts.push(format!("until={u}"));
        }
        if let Some(l) = self.limit {
            parts.push(format!("limit={l}"));
        }
        if let Some(r) = &self.robot {
            parts.push(format!("robot={r}"));
        }
        if let Some(h) = self.have.as_ref().filter(|h| !h.is_empty()) {
            parts.push(format!("have={}", h.to_param()));
        }
        parts.join(";")
    }

    /// Whether the asker lacks `robot`'s `seq` (so the answer should carry it).
    pub fn wants(&self, robot: &str, seq: u64) -> bool {
        !self.have.as_ref().is_some_and(|h| h.contains(robot, seq))
    }
}

fn bad(name: &'static str, value: &str, reason: &'static str) -> ParamError {
    ParamError::Bad {
        name,
        value: value.chars().take(64).collect(),
        reason,
    }
}

fn parse_u64(name: &'static str, value: &str) -> Result<u64, ParamError> {
    if value.is_empty() || value.len() > 20 || !value.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad(
            name,
            value,
            "expected a non-negative integer (ns of mission time)",
        ));
    }
    value
        .parse()
        .map_err(|_| bad(name, value, "integer out of range"))
}

/// Whether `seq` falls in one of `ranges` (sorted, disjoint, inclusive):
/// what a fetch's asker holds of one robot.
pub fn in_ranges(ranges: &[(u64, u64)], seq: u64) -> bool {
    let i = ranges.partition_point(|&(_, hi)| hi < seq);
    ranges.get(i).is_some_and(|&(lo, _)| lo <= seq)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_all_parameters() {
        let p = FetchParams::parse("since=10;until=20;limit=5;robot=r1;_time=[now()..]").unwrap();
        assert_eq!(
            p,
            FetchParams {
                since: Some(10),
                until: Some(20),
                limit: Some(5),
                robot: Some("r1".into()),
                have: None,
            }
        );
        assert_eq!(FetchParams::parse(&p.to_selector_params()).unwrap(), p);
        assert_eq!(FetchParams::parse("").unwrap(), FetchParams::default());
    }

    #[test]
    fn refuses_malformed_parameters() {
        for bad in [
            "since=-1",
            "since=abc",
            "since=",
            "until=1e9",
            "limit=0",
            "limit=100001",
            "robot=a/b",
            "robot=",
            "since=99999999999999999999",
            "since=5;until=4",
            "have=r1",
            "have=r1:0",
            "have=r1:5-3",
            "have=r1:1-",
            "have=r1:x",
            "have=a/b:1",
            "have=r1:1++3",
        ] {
            assert!(FetchParams::parse(bad).is_err(), "{bad} was accepted");
        }
    }

    #[test]
    fn have_merges_ranges_and_round_trips() {
        let h = Have::from_seqs([("r2", vec![3, 1, 2, 2, 7]), ("r1", vec![10])]);
        assert_eq!(h.to_param(), "r1:10,r2:1-3+7");
        assert_eq!(Have::parse(&h.to_param()).unwrap(), h);
        assert!(h.contains("r2", 2) && h.contains("r2", 7) && h.contains("r1", 10));
        assert!(!h.contains("r2", 4) && !h.contains("r2", 8) && !h.contains("r3", 1));
        // Overlapping and unordered ranges are merged.
        assert_eq!(
            Have::parse("r1:5-9+1-3+4,r1:20").unwrap().to_param(),
            "r1:1-9+20"
        );
        let p = FetchParams::parse("since=1;have=r1:1-4").unwrap();
        assert!(!p.wants("r1", 4) && p.wants("r1", 5) && p.wants("r2", 1));
        assert_eq!(FetchParams::parse(&p.to_selector_params()).unwrap(), p);
        // An empty summary is left out of the selector.
        let empty = FetchParams {
            have: Some(Have::default()),
            ..FetchParams::default()
        };
        assert_eq!(empty.to_selector_params(), "");
    }

    #[test]
    fn a_fragmented_have_keeps_its_longest_ranges() {
        // Every other seq held: MAX_HAVE_RANGES * 2 one-seq ranges, plus one long range.
        let mut seqs: Vec<u64> = (0..2 * MAX_HAVE_RANGES as u64).map(|i| 2 * i + 1).collect();
        seqs.extend(100_000..100_500);
        let h = Have::from_seqs([("r1", seqs)]);
        assert_eq!(h.range_count(), MAX_HAVE_RANGES);
        assert!(h.contains("r1", 100_250), "the long range was dropped");
        // The newest short ranges were kept, the oldest dropped: never a claim beyond what is held.
        assert!(!h.contains("r1", 1) && h.contains("r1", 2 * (2 * MAX_HAVE_RANGES as u64 - 1) + 1));
        assert!(!h.contains("r1", 2));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2048))]
        #[test]
        fn have_holds_exactly_the_seqs_it_was_made_of(
            per in proptest::collection::btree_map("[a-z][a-z0-9_-]{0,6}", proptest::collection::vec(1u64..300, 0..60), 0..6),
            probe in 1u64..320,
        ) {
            let h = Have::from_seqs(per.iter().map(|(r, v)| (r.as_str(), v.clone())));
            for (r, v) in &per {
                prop_assert_eq!(h.contains(r, probe), v.contains(&probe));
                for s in v {
                    prop_assert!(h.contains(r, *s));
                }
            }
            prop_assert_eq!(Have::parse(&h.to_param()).unwrap(), h);
        }

        #[test]
        fn parsing_have_shaped_text_never_panics(s in "[a-z0-9:+,-]{0,80}") {
            let _ = Have::parse(&s);
        }

        #[test]
        fn parsing_arbitrary_text_never_panics(s in ".{0,200}") {
            let _ = FetchParams::parse(&s);
        }

        #[test]
        fn parsing_parameter_shaped_text_never_panics(
            parts in proptest::collection::vec(("(since|until|limit|robot|x)", "[0-9a-z=;&-]{0,24}"), 0..8)) {
            let s: Vec<String> = parts.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let _ = FetchParams::parse(&s.join(";"));
        }
    }

    /// Over the cap, the shortest ranges go first (ties: the oldest), so a
    /// long old range outlives short new ones.
    #[test]
    fn the_cap_drops_the_shortest_ranges_not_the_oldest() {
        let mut seqs: Vec<u64> = (1000..=1500).collect();
        for k in 0..MAX_HAVE_RANGES as u64 + 1 {
            let s = 2000 + 3 * k;
            seqs.extend([s, s + 1]);
        }
        let have = Have::from_seqs([("a", seqs)]);
        assert_eq!(have.range_count(), MAX_HAVE_RANGES);
        assert!(have.contains("a", 1200), "the long old range stays");
        assert!(
            !have.contains("a", 2000) && !have.contains("a", 2003),
            "the two oldest pairs go"
        );
        assert!(have.contains("a", 2006));
        // One over the cap: the oldest of equals goes.
        let seqs: Vec<u64> = (0..MAX_HAVE_RANGES as u64 + 1)
            .flat_map(|k| [3 * k, 3 * k + 1])
            .collect();
        let have = Have::from_seqs([("b", seqs)]);
        assert_eq!(have.range_count(), MAX_HAVE_RANGES);
        assert!(!have.contains("b", 0) && have.contains("b", 3));
    }

    /// A `have` may carry up to twice the cap of ranges (an asker's own
    /// cap, plus slack), not one more.
    #[test]
    fn have_takes_twice_the_cap_of_ranges_and_no_more() {
        let ranges = |n: usize| -> String {
            let seqs: Vec<String> = (0..n as u64).map(|i| (3 * i + 1).to_string()).collect();
            format!("a:{}", seqs.join("+"))
        };
        let ok = Have::parse(&ranges(2 * MAX_HAVE_RANGES)).unwrap();
        assert_eq!(ok.range_count(), 2 * MAX_HAVE_RANGES);
        assert!(Have::parse(&ranges(2 * MAX_HAVE_RANGES + 1)).is_err());
    }

    /// A seq or a time: digits only, at most 20 of them, within u64.
    #[test]
    fn numbers_are_digits_within_u64() {
        for (value, ok) in [
            ("18446744073709551615", true),
            ("00000000000000000001", true),
            ("000000000000000000001", false),
            ("18446744073709551616", false),
            ("", false),
            ("12a", false),
            ("+5", false),
        ] {
            assert_eq!(parse_seq(value).is_ok(), ok, "seq {value:?}");
            assert_eq!(parse_u64("since", value).is_ok(), ok, "since {value:?}");
        }
    }

    #[test]
    fn the_largest_limit_and_an_instant_window_are_valid() {
        let p = FetchParams::parse("since=5;until=5;limit=100000").unwrap();
        assert_eq!(
            (p.since, p.until, p.limit),
            (Some(5), Some(5), Some(MAX_LIMIT))
        );
        assert!(FetchParams::parse("limit=100001").is_err());
        assert!(FetchParams::parse("since=6;until=5").is_err());
    }
}
