//! `spatial`: `fleet` whose edges inform their neighbours, with strengths
//! learned from the data.
//!
//! **Candidates**, from the map's geometry alone (no zone names, nothing of
//! the simulator): an edge's reverse, and the [`MAX_NEIGHBOURS`] edges whose
//! midpoints are nearest to its own within [`REACH`] median edge lengths.
//! Each pair (kept symmetric) falls in a *class*: the reverse, or a distance
//! bin [`BIN`] median lengths wide.
//!
//! **What is learned.** Every observation's residual `z = y − w(r) − level(e)`
//! (what it says of the floor beyond the edge's long-run level, the robot's
//! factor taken out) is compared with the newest residual of the same edge
//! and of each neighbour, when the two started at most `neighbour_window_s`
//! apart. From the differences:
//! - two histograms of `|difference|`: one edge's own residuals (how one
//!   floor differs from itself over the window: noise and drift), and an
//!   edge's against an unrelated edge's, a few probes per observation (how
//!   two floors differ). The first is kept by the time between the two
//!   residuals ([`GAPS`]: a floor differs from itself less over a minute than
//!   over ten, when it may have changed in between), so a close comparison
//!   weighs more than a distant one;
//! - per pair, *evidence*: the sum of `ln(p_one(d) / p_two(d))` over its
//!   comparisons, each capped to `±EVIDENCE_CAP`, counted only when one of
//!   the two floors is away from its level (beyond [`EVENTFUL`] times the
//!   median one-floor difference). Two quiet floors agree whether they are
//!   one or two, and a pair stays quiet for long: counting those comparisons
//!   would pile up evidence for one floor where there are two;
//! - per class, the share of its pairs on one floor: the uncentred
//!   correlation of the class's paired residuals over the same edge's
//!   (`c_self`), shrunk towards zero with [`CLASS_PRIOR`] pseudo-pairs.
//!
//! A pair's probability of one floor starts from its class's share and adds
//! its own evidence in log-odds, and its *mates'*: the pairs of the same two
//! segments the other way round (`(a', b)`, `(a, b')`, `(a', b')`, `'` the
//! reverse edge), weighted by the reverse class's share (how surely an edge
//! and its reverse lie on one floor). Traffic one way round an aisle
//! teaches the other way, and a pair never compared itself is judged by
//! what its segments showed; where reverses do not share a floor, the
//! weight falls to about zero. (Votes of third edges confidently on one
//! floor with both ends, floors being shared transitively, were tried and
//! changed no figure of the experiment by more than 0.1 point: not kept.)
//! Its correlation is
//! [`RHO_MAX`] times that probability, zero below [`RHO_MIN`]; recomputed for
//! every pair after each [`REFRESH_EVERY`] observations (when learning, so
//! that answers depend only on what was observed, not on when estimates
//! were asked for). On a floor where
//! neighbours do not agree, the class shares fall to about zero, evidence
//! turns negative, and neighbours add nothing (the experiment's per-edge
//! control: regret within 0.3 points of `fleet`'s, MAPE lower by what the
//! filters below gain). A map so
//! small that every edge is a candidate of every other has no unrelated
//! edge to learn the two-floors histogram from: no comparison then counts
//! as evidence, and the class shares alone decide.
//!
//! **Its filters** are `fleet`'s, one per edge, each fed with its own edge's
//! observations, with one change: an update weighs "the floor went on as
//! the OU predicts" against "it changed since the edge's last update to a
//! fresh draw `N(level, s²)`" (prior
//! probability `1 − exp(−Δ/τ)`, `τ` the reversion time), by how well each
//! predicts the observation, and merges the two by moments. A floor in this
//! world (and in a building) jumps: a spill, a pallet, cleaning; `fleet`'s
//! Gaussian filter, observed often, has a small gain and takes several
//! passes to follow a jump; this one follows it from the first, and stays
//! put on noise. (Weighing the same two hypotheses against what the
//! neighbours say, at estimate time, was tried: no figure moved beyond
//! noise on 20 development seeds; not kept.)
//!
//! And a floor above its level returns to it at the pace its *events* end
//! (a residual beyond [`EVENTFUL`] times the one-floor spread is one): of
//! each event followed by another pass of the same edge `Δ` later, whether
//! it was still on is a Bernoulli with probability `exp(−Δ/τ)`, and the
//! likeliest `τ` of [`TAUS`] is used once [`MIN_EVENTS`] were seen. A spill
//! is cleaned and a pallet moved sooner than a floor wears (in the world,
//! a bad floor lasts 20 minutes on average and the reversion time is 45);
//! below its level a floor is in its ordinary state and returns at the
//! configured reversion time. (Fitting both sides by least squares learned
//! times of 5 to 15 minutes for both, as the floors' drift and the noise
//! revert fast too, and was worse on aws_graph: not kept. Counting a pass
//! as still on down to half the threshold learned 19 to 33 minutes, nearer
//! the world's 20, and was worse on map3: a floor after its spell is below
//! its level, not at it, so a quicker return from above fits better.)
//!
//! **A pass or a floor.** Some passes are slow for reasons of their own (a
//! person in the aisle, an e-stop, a pallet being moved, an operator's
//! pause: a *hold*), and one pass cannot say whether the floor changed or
//! the pass was held. An event's *first pass* (beyond [`ONSET_FACTOR`]
//! times the event threshold, after a quiet pass of its edge, and with no
//! neighbour on its floor in an event already: that one confirms it) is
//! the pass's own with probability `r = ρ h(z) / (ρ h(z) + c f(z))`: `ρ` the
//! rate of such passes, `h` how a hold's excess `z` is spread (exponential,
//! [`HOLD_RATE`]: a minute on a short edge is larger than any floor), `c`
//! the chance that the floor changed since it was last seen quiet (by its
//! edge or a neighbour on its floor, at the reversion time), `f` how far
//! floors change, as the first passes that lasted showed ([`JUMPS`], after a
//! half-normal prior of the stationary sd). `ρ` is learned with `τ` above:
//! a first pass lasts at the next pass of its floor (its edge's, or a
//! neighbour's, which shows a floor's change with the chance that they share
//! one) with probability `(1 − r) exp(−Δ/τ)`; [`ODD_PRIOR`] pseudo-passes
//! hold it at 0 until the data say otherwise, so a world without holds
//! learns none. `fleet.rs` merges the edge's update with "the pass says
//! nothing" in proportion `r` (its robot factor and its share of the levels
//! likewise), keeps both, and weighs them again when a neighbour's quiet
//! pass follows (`r' = r / (r + (1 − r)(1 − shows))`); the edge's own next
//! pass settles its wide belief. What a pass teaches of the floor (the
//! histograms, the pairs' evidence, the event lifetimes) is weighed by
//! `1 − r` too. Where holds are floor-sized (a few seconds on a short edge)
//! and floors change far more often than passes are held, as in the
//! experiment's odd-pass world, `r` stays small: one pass cannot tell them
//! apart, and the floor is followed from its first pass as before.
//!
//! **How neighbours are used**, at estimate time only. With stationary
//! variance `s²` and an observed neighbour `j` at `(m_j, P_j)`, the floor of
//! `e` given `j`'s is `N(level_e + rho (m_j − level_j), s² (1 − rho²) + rho² P_j)`
//! (Gaussian conditioning under the stationary correlation). Each such
//! conditional already holds the stationary prior `N(level_e, s²)`, as does
//! `e`'s own filter; in information form, each neighbour adds only what it
//! brings beyond that prior (`1/v − 1/s²`), the sum capped where the least
//! `s² (1 − rho²)` puts it (the part of `e`'s floor that no neighbour sees
//! is common to all of them). Exact for `rho = 0` (nothing changes) and for
//! neighbours on one floor with `e` up to the cap. An edge's long-run level
//! shrinks towards what its neighbours' levels say
//! ([`Neighbours::level_deviation`]) instead of the fleet's mean.
//! Cost: O(neighbours²) per estimate (each neighbour's own level asks its
//! neighbours), O(neighbours) once `fleet.rs` has kept the neighbours'
//! targets and factors since the last observation (as the edges of one plan
//! do); O(neighbours) per observation, and O(pairs) per refresh, every
//! [`REFRESH_EVERY`] observations.

use std::collections::HashMap;

use ontology::{EdgeIdx, Map};

/// Most neighbours an edge picks by distance, besides its reverse.
pub(crate) const MAX_NEIGHBOURS: usize = 8;
/// Neighbours lie within this many median edge lengths, midpoint to midpoint.
pub(crate) const REACH: f64 = 2.0;
/// Width of a distance class, median edge lengths.
pub(crate) const BIN: f64 = 0.5;
/// Classes: the reverse, then `REACH / BIN` distance bins.
const CLASSES: usize = 1 + (REACH / BIN) as usize;
/// Pseudo-pairs of zero correlation in a class's correlation.
pub(crate) const CLASS_PRIOR: f64 = 10.0;
/// Pseudo-pairs of perfect agreement in `c_self` (conservative: a larger
/// `c_self` gives smaller `rho`).
const SELF_PRIOR: f64 = 10.0;
/// Largest floor correlation of two different edges.
pub(crate) const RHO_MAX: f64 = 0.99;
/// A class's share of pairs on one floor is kept within `[PRIOR_MIN, 1 − PRIOR_MIN]`.
const PRIOR_MIN: f64 = 0.01;
/// A floor correlation below this is taken as zero.
pub(crate) const RHO_MIN: f64 = 0.05;

/// Sums for the uncentred correlation of paired residuals.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Stats {
    sxy: f64,
    sxx: f64,
    syy: f64,
    n: f64,
}

impl Stats {
    /// Adds a pair with weight `w` (how surely both are the floor's).
    fn add(&mut self, x: f64, y: f64, w: f64) {
        self.sxy += w * x * y;
        self.sxx += w * x * x;
        self.syy += w * y * y;
        self.n += w;
    }
    fn corr(&self) -> f64 {
        let d = (self.sxx * self.syy).sqrt();
        if d > 0.0 && d.is_finite() {
            (self.sxy / d).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
    /// The correlation shrunk towards `towards` with `k` pseudo-pairs.
    fn shrunk(&self, towards: f64, k: f64) -> f64 {
        (self.n * self.corr() + k * towards) / (self.n + k)
    }
}

/// A candidate pair of neighbouring edges.
#[derive(Debug, Clone, Copy)]
struct Pair {
    class: u8,
    s: Stats,
    /// Log-likelihood ratio of "one floor" against "two floors", summed
    /// over the pair's comparisons.
    evidence: f64,
}

/// Observations learned between two refreshes of the pairs' correlations.
pub(crate) const REFRESH_EVERY: u32 = 16;
/// Upper bounds of the bins of `|difference|` of two residuals (log units).
const BINS: [f64; 11] = [0.02, 0.04, 0.07, 0.1, 0.15, 0.2, 0.3, 0.45, 0.7, 1.0, 1.5];
/// Differences of each kind needed before a comparison counts as evidence.
const MIN_DIFFS: f64 = 30.0;
/// A residual farther from its level than this many times the median
/// difference of one edge's residuals is an event.
const EVENTFUL: f64 = 3.0;
/// A comparison's evidence is within `±EVIDENCE_CAP` (log-odds).
const EVIDENCE_CAP: f64 = 2.3;

/// Upper bounds of the bins of the time between two compared residuals (s),
/// the last open: a bin's one-floor histogram is used once it has
/// [`MIN_DIFFS`], the pooled one before.
const GAPS: [f64; 3] = [60.0, 200.0, f64::INFINITY];

fn gap_bin(gap: f64) -> usize {
    let gap = gap.abs();
    GAPS.iter().position(|&g| gap < g).unwrap_or(GAPS.len() - 1)
}

/// Candidate lifetimes (s) of a floor's event above its level.
const TAUS: [f64; 10] = [
    300.0, 450.0, 600.0, 900.0, 1200.0, 1800.0, 2700.0, 4000.0, 6000.0, 9000.0,
];
/// Events followed by another pass before their learned lifetime is used
/// (fewer than [`MIN_DIFFS`]: events are rare, and the lifetime is needed
/// early).
const MIN_EVENTS: f64 = 10.0;
/// Two residuals of one edge further apart than this (s) are not used to
/// learn how long events last.
const EVENT_SPAN_S: f64 = 4.0 * 3600.0;

/// Candidate rates, per pass, of passes that are their own and not the
/// floor's (a hold: a person, an e-stop, a pallet, an operator's pause).
const ODD_RATES: [f64; 9] = [0.0, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1];
/// Pseudo passes, none its own: no rate is believed on a handful.
const ODD_PRIOR: f64 = 200.0;
/// A pass begins an event, for telling a pass from a floor, only beyond
/// this many times the event threshold: just above it, noise alone ends
/// half such "events" at the next pass.
const ONSET_FACTOR: f64 = 2.0;
/// How a hold's excess is spread: exponential at this rate, in log units
/// (broad: a minute's hold on a short edge is larger than any floor).
const HOLD_RATE: f64 = 1.0;
/// Upper bounds of the size classes (log units above the level) of the
/// first passes that lasted: how far floors change, as seen; the last is
/// where every larger one is counted.
const JUMPS: [f64; 9] = [0.3, 0.6, 0.9, 1.2, 1.5, 1.9, 2.4, 3.0, 4.0];
/// Pseudo first passes spread as the filters' floor (a half-normal of the
/// stationary sd) in the sizes floors change by.
const JUMP_PRIOR: f64 = 5.0;

/// An event's first pass, until the next pass of its floor (its edge's,
/// or a neighbour's on its floor) says whether it lasted.
#[derive(Debug, Clone, Copy)]
struct Onset {
    /// Its residual.
    z: f64,
    /// The chance then that its floor had changed since last seen quiet.
    changed: f64,
    /// Its start (s).
    t: f64,
    /// How likely it was taken for the pass's own.
    odd: f64,
    /// Whether a neighbour's pass has already said.
    resolved: bool,
}

/// The chance that an event's first pass of size `z` was the pass's own,
/// when passes are their own at rate `rate` and the floor changed since it
/// was last seen quiet with probability `changed`: a hold's excess spread
/// as [`HOLD_RATE`], a floor's change as `jump(z)` (a density).
pub(crate) fn odd_given(z: f64, changed: f64, rate: f64, jump: impl Fn(f64) -> f64) -> f64 {
    if rate <= 0.0 {
        return 0.0;
    }
    let hold = rate * HOLD_RATE * (-HOLD_RATE * z.max(0.0)).exp();
    let r = hold / (hold + changed * jump(z));
    if r.is_finite() {
        r
    } else {
        1.0
    }
}

/// The density at `z` of the sizes counted in `jumps` (per class of [`JUMPS`]).
fn jump_density(jumps: &[f64; JUMPS.len()], z: f64) -> f64 {
    let c = jump_class(z);
    let width = JUMPS[c] - if c == 0 { 0.0 } else { JUMPS[c - 1] };
    jumps[c] / jumps.iter().sum::<f64>() / width
}

/// [`JUMP_PRIOR`] pseudo first passes spread over [`JUMPS`] as a
/// half-normal of sd `floor_sd`.
fn prior_jumps(floor_sd: f64) -> [f64; JUMPS.len()] {
    let tail = |z: f64| erfc(z / (floor_sd * std::f64::consts::SQRT_2));
    std::array::from_fn(|c| {
        let lo = if c == 0 { 0.0 } else { JUMPS[c - 1] };
        let hi = if c + 1 == JUMPS.len() {
            f64::INFINITY
        } else {
            JUMPS[c]
        };
        let mass = tail(lo) - if hi.is_finite() { tail(hi) } else { 0.0 };
        // Every class keeps a little: a floor may change by more than seen.
        JUMP_PRIOR * mass.max(1e-4)
    })
}

/// Minus the log-likelihood, per candidate rate, of [`ODD_PRIOR`] pseudo
/// passes none of which was its own.
fn odd_prior() -> [f64; ODD_RATES.len()] {
    ODD_RATES.map(|rate| -ODD_PRIOR * (1.0 - rate).ln())
}

fn jump_class(z: f64) -> usize {
    JUMPS.iter().position(|&b| z < b).unwrap_or(JUMPS.len() - 1)
}

/// The complementary error function (Abramowitz and Stegun 7.1.26,
/// absolute error under 1.5e-7), for `x >= 0`.
fn erfc(x: f64) -> f64 {
    let x = x.max(0.0);
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    poly * (-x * x).exp()
}

/// How differences of two residuals are distributed: a histogram of `|d|`.
#[derive(Debug, Clone, Default)]
struct Diffs {
    counts: [f64; BINS.len() + 1],
    n: f64,
}

impl Diffs {
    fn bin(d: f64) -> usize {
        let d = d.abs();
        BINS.iter().position(|&b| d < b).unwrap_or(BINS.len())
    }
    /// Adds a difference with weight `w`.
    fn push(&mut self, d: f64, w: f64) {
        self.counts[Self::bin(d)] += w;
        self.n += w;
    }
    /// The median `|d|` (the upper bound of the bin holding it).
    fn median_abs(&self) -> f64 {
        let mut seen = 0.0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= self.n / 2.0 {
                return BINS.get(i).copied().unwrap_or(2.0 * BINS[BINS.len() - 1]);
            }
        }
        BINS[BINS.len() - 1]
    }
    /// The bin's probability, with one pseudo-count per bin.
    fn p(&self, bin: usize) -> f64 {
        (self.counts[bin] + 1.0) / (self.n + self.counts.len() as f64)
    }
}

/// What a class of neighbours has shown, for reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassStrength {
    /// `reverse`, or the distance bin's upper bound in median edge lengths.
    pub class: &'static str,
    /// Candidate pairs of the class in the map.
    pub candidates: usize,
    /// Those believed to share one floor (probability over one half).
    pub shared: usize,
    /// Residual pairs compared.
    pub comparisons: f64,
    /// The class's share of pairs on one floor: what a pair starts from
    /// whose segments were never compared (neither way round).
    pub rho: f64,
}

const CLASS_NAMES: [&str; CLASSES] = ["reverse", "<0.5", "<1.0", "<1.5", "<2.0"];

/// The neighbours of every edge and what their residuals showed.
pub(crate) struct Neighbours {
    /// Per edge: (neighbour, pair index).
    links: Vec<Vec<(u32, u32)>>,
    pairs: Vec<Pair>,
    classes: [Stats; CLASSES],
    self_s: Stats,
    /// Differences of one edge's residuals (one floor), and of an edge's and
    /// an unrelated edge's (two floors).
    same: Diffs,
    null: Diffs,
    /// The one-floor differences by the time between the two residuals
    /// (upper bounds [`GAPS`]): a floor differs from itself less over a
    /// minute than over ten.
    same_by_gap: [Diffs; GAPS.len()],
    /// How long a floor's event above its level lasts (a spill, a pallet),
    /// and how many of its first passes were the pass's own (a hold):
    /// minus the log-likelihood that an edge's event was still one (or
    /// over) at its next pass `Δ` later, with probability `exp(−Δ/τ)` of
    /// lasting for a pass inside an event (per candidate of [`TAUS`]), and
    /// `(1 − r) exp(−Δ/τ)` for an event's first pass, `r` = [`odd_given`]
    /// its size and a rate of passes of their own (per candidate of
    /// [`ODD_RATES`] too); and how many such passes.
    event_nll: [f64; TAUS.len()],
    onset_nll: [[f64; ODD_RATES.len()]; TAUS.len()],
    onset_n: f64,
    event_n: f64,
    /// The likeliest candidate as of the last refresh, once there are
    /// [`MIN_EVENTS`] passes.
    event_s: Option<f64>,
    /// The likeliest rate of passes of their own, as of the last refresh
    /// (0 before [`MIN_EVENTS`] first passes were followed).
    odd_rate: f64,
    /// How far floors change: the first passes that lasted (mostly
    /// floors) per size class of [`JUMPS`], after [`JUMP_PRIOR`] pseudo ones.
    jumps: [f64; JUMPS.len()],
    /// Time constant of a floor's changes (s): it changed since it was
    /// last seen quiet `Δ` before with probability `1 − exp(−Δ/τ)`.
    change_s: f64,
    /// Per edge: its newest residual when that was an event's first pass
    /// (the pass before it quiet, or none recent).
    onset: Vec<Option<Onset>>,
    /// Per edge: how likely its newest residual was the pass's own.
    odd_w: Vec<f64>,
    /// Picks the unrelated edge of the next comparison (a counter).
    probe: u64,
    /// Per edge: the newest residual and its start (s).
    last: Vec<Option<(f64, f64)>>,
    /// Per pair `(a, b)`: the pairs of the same two segments the other way
    /// round, `(a', b)`, `(a, b')`, `(a', b')` (`'` the reverse edge), where
    /// they are candidates too.
    mates: Rows,
    /// Per pair: the floor correlation used, as of the last [`Self::refresh`].
    rho: Vec<f64>,
    /// Per pair: whether its evidence ever moved off zero. A pair whose
    /// evidence and mates' all stayed at zero has its class's correlation,
    /// computed once per refresh instead of once per pair.
    evidenced: Vec<bool>,
    /// Observations learned since the last refresh.
    since_refresh: u32,
    window_s: f64,
}

/// The candidate pairs of edges and which pairs each edge is in.
#[derive(Default)]
struct PairSet {
    pairs: Vec<Pair>,
    /// `(min, max)` of the two edges to the pair's index.
    pair_of: HashMap<(u32, u32), u32>,
    /// Per edge: `(the other edge, the pair)`.
    links: Vec<Vec<(u32, u32)>>,
}

impl PairSet {
    /// Adds the pair `a`, `b` of `class`, unless it is one already.
    fn link(&mut self, a: u32, b: u32, class: u8) {
        let key = (a.min(b), a.max(b));
        if self.pair_of.contains_key(&key) {
            return;
        }
        let p = self.pairs.len() as u32;
        self.pairs.push(Pair {
            class,
            s: Stats::default(),
            evidence: 0.0,
        });
        self.pair_of.insert(key, p);
        self.links[a as usize].push((b, p));
        self.links[b as usize].push((a, p));
    }
}

/// Every edge's midpoint.
fn midpoints(map: &Map) -> Vec<(f64, f64)> {
    map.edges()
        .iter()
        .map(|e| {
            let (a, b) = (map.node(e.origin), map.node(e.dest));
            ((a.x + b.x) / 2.0, (a.y + b.y) / 2.0)
        })
        .collect()
}

/// The median of the edges' straight lengths (1 if none has one).
fn median_length(map: &Map) -> f64 {
    let mut lengths: Vec<f64> = map
        .edges()
        .iter()
        .map(|e| {
            let (a, b) = (map.node(e.origin), map.node(e.dest));
            (a.x - b.x).hypot(a.y - b.y)
        })
        .filter(|l| l.is_finite() && *l > 0.0)
        .collect();
    lengths.sort_by(f64::total_cmp);
    lengths.get(lengths.len() / 2).copied().unwrap_or(1.0)
}

/// Midpoints bucketed in square cells `reach` wide: every midpoint within
/// `reach` of a point lies in the 3×3 cells around the point's.
struct Cells<'a> {
    mid: &'a [(f64, f64)],
    reach: f64,
    grid: HashMap<(i64, i64), Vec<u32>>,
}

impl<'a> Cells<'a> {
    fn new(mid: &'a [(f64, f64)], reach: f64) -> Cells<'a> {
        let mut cells = Cells {
            mid,
            reach,
            grid: HashMap::new(),
        };
        for (i, &p) in mid.iter().enumerate() {
            if p.0.is_finite() && p.1.is_finite() {
                cells.grid.entry(cells.cell(p)).or_default().push(i as u32);
            }
        }
        cells
    }

    fn cell(&self, p: (f64, f64)) -> (i64, i64) {
        (
            (p.0 / self.reach).floor() as i64,
            (p.1 / self.reach).floor() as i64,
        )
    }

    /// The edges whose midpoint lies within `reach` of `e`'s, but `e` and
    /// `skip`, nearest first (ties by index), with their distances.
    fn near(&self, e: u32, skip: Option<EdgeIdx>) -> Vec<(f64, u32)> {
        let p = self.mid[e as usize];
        let (cx, cy) = self.cell(p);
        let mut near: Vec<(f64, u32)> = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for &j in self.grid.get(&(cx + dx, cy + dy)).map_or(&[][..], |v| v) {
                    if j == e || Some(j as EdgeIdx) == skip {
                        continue;
                    }
                    let q = self.mid[j as usize];
                    let d = (p.0 - q.0).hypot(p.1 - q.1);
                    if d <= self.reach {
                        near.push((d, j));
                    }
                }
            }
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        near
    }
}

/// The candidate pairs: each edge with its reverse (class 0), and with its
/// [`MAX_NEIGHBOURS`] nearest edges within [`REACH`] median lengths (a
/// class per [`BIN`] of distance), in the edges' order.
fn candidate_pairs(map: &Map, mid: &[(f64, f64)], median: f64) -> PairSet {
    let mut set = PairSet {
        links: vec![Vec::new(); map.edge_count()],
        ..PairSet::default()
    };
    let cells = Cells::new(mid, REACH * median);
    for (e, edge) in map.edges().iter().enumerate() {
        let e = e as u32;
        let reverse = map.edge_between(edge.dest, edge.origin);
        if let Some(r) = reverse.filter(|&r| r != e as EdgeIdx) {
            set.link(e, r, 0);
        }
        let p = mid[e as usize];
        if !(p.0.is_finite() && p.1.is_finite()) {
            continue;
        }
        for (d, j) in cells.near(e, reverse).into_iter().take(MAX_NEIGHBOURS) {
            let bin = 1 + ((d / (BIN * median)) as usize).min(CLASSES - 2);
            set.link(e, j, bin as u8);
        }
    }
    set
}

/// The mates of every pair: an edge and its reverse lie on one strip of
/// floor (where the reverse class says so), so what the pairs of the same
/// two segments show counts for each of them.
fn mates(map: &Map, set: &PairSet) -> Rows {
    let reverse: Vec<Option<EdgeIdx>> = map
        .edges()
        .iter()
        .enumerate()
        .map(|(e, edge)| {
            map.edge_between(edge.dest, edge.origin)
                .filter(|&r| r as usize != e)
        })
        .collect();
    let mut mates: Vec<Vec<u32>> = vec![Vec::new(); set.pairs.len()];
    for (&(a, b), &p) in &set.pair_of {
        if set.pairs[p as usize].class == 0 {
            continue;
        }
        let (ra, rb) = (reverse[a as usize], reverse[b as usize]);
        for (x, y) in [(ra, Some(b)), (Some(a), rb), (ra, rb)] {
            let (Some(x), Some(y)) = (x, y) else { continue };
            if x == y {
                continue;
            }
            if let Some(&q) = set.pair_of.get(&(x.min(y), x.max(y))) {
                if q != p && !mates[p as usize].contains(&q) {
                    mates[p as usize].push(q);
                }
            }
        }
    }
    Rows::new(&mates)
}

/// Rows of indices in one array (compressed rows): what a `Vec<Vec<u32>>`
/// holds, without a heap block and a pointer to chase per row.
struct Rows {
    /// Row `i` is `items[start[i]..start[i + 1]]`.
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Rows {
    fn new(rows: &[Vec<u32>]) -> Rows {
        let mut start = Vec::with_capacity(rows.len() + 1);
        let mut items = Vec::with_capacity(rows.iter().map(Vec::len).sum());
        start.push(0);
        for row in rows {
            items.extend_from_slice(row);
            start.push(items.len() as u32);
        }
        Rows { start, items }
    }

    fn row(&self, i: usize) -> &[u32] {
        &self.items[self.start[i] as usize..self.start[i + 1] as usize]
    }
}

impl Neighbours {
    pub(crate) fn new(map: &Map, window_s: f64, floor_sd: f64, change_s: f64) -> Neighbours {
        let n = map.edge_count();
        let mid = midpoints(map);
        let set = candidate_pairs(map, &mid, median_length(map));
        let mates = mates(map, &set);
        let PairSet { pairs, links, .. } = set;
        Neighbours {
            links,
            mates,
            classes: [Stats::default(); CLASSES],
            self_s: Stats::default(),
            same: Diffs::default(),
            same_by_gap: Default::default(),
            event_nll: [0.0; TAUS.len()],
            onset_nll: [odd_prior(); TAUS.len()],
            onset_n: 0.0,
            event_n: 0.0,
            event_s: None,
            odd_rate: 0.0,
            jumps: prior_jumps(floor_sd),
            change_s,
            onset: vec![None; n],
            odd_w: vec![0.0; n],
            null: Diffs::default(),
            probe: 0,
            last: vec![None; n],
            rho: vec![0.0; pairs.len()],
            evidenced: vec![false; pairs.len()],
            since_refresh: 0,
            pairs,
            window_s,
        }
    }

    /// The share of edge `edge`'s newest pass taken for the pass's own.
    #[cfg(test)]
    pub(crate) fn newest_odd(&self, edge: usize) -> f64 {
        self.odd_w[edge]
    }

    /// Records residual `z` of an observation of `edge` started at `t`;
    /// returns how likely the pass was its own, not the floor's (a hold):
    /// 0 unless it is an event's first pass and such passes were seen to
    /// end at once. What the pass teaches of the floor (how neighbours
    /// agree, how one floor differs from itself, how long events last) is
    /// weighed by how surely it is the floor's.
    ///
    /// Also returns the neighbours whose event's first pass this pass
    /// contradicts (it is quiet, a little later, on their floor), each with
    /// how likely that first pass now is the pass's own.
    pub(crate) fn learn(&mut self, edge: usize, z: f64, t: f64) -> (f64, Vec<(usize, f64)>) {
        if !z.is_finite() || edge >= self.last.len() {
            return (0.0, Vec::new());
        }
        let window_s = self.window_s;
        let near = |other: Option<(f64, f64)>| other.filter(|&(_, t0)| (t - t0).abs() <= window_s);
        let quiet = EVENTFUL * self.same.median_abs();
        let learning = self.same.n >= MIN_DIFFS;
        // This pass begins an event: well above the level (just above the
        // threshold, noise alone ends half such "events" at the next pass),
        // after a quiet pass of its edge (or none within the span), and no
        // neighbour on its floor in an event lately (then it confirms one).
        let confirms = self
            .correlated(&self.links[edge])
            .filter(|&(_, rho)| rho > 0.5 * RHO_MAX)
            .any(|(j, _)| near(self.last[j]).is_some_and(|(zj, _)| zj > quiet));
        let onset = (learning && z > ONSET_FACTOR * quiet && !confirms)
            .then(|| match self.last[edge] {
                Some((z0, t0)) if (t - t0).abs() <= EVENT_SPAN_S && z0 > quiet => None,
                _ => {
                    let changed = self.changed_since_quiet(edge, t, quiet);
                    Some(Onset {
                        z,
                        changed,
                        t,
                        odd: odd_given(z, changed, self.odd_rate, |x| self.jump_density(x)),
                        resolved: false,
                    })
                }
            })
            .flatten();
        let odd = onset.map_or(0.0, |o| o.odd);
        let mine = 1.0 - odd;
        // The first passes of events on this floor that this pass follows
        // a little later: it says whether they lasted.
        let mut contradicted = Vec::new();
        if learning {
            let followed: Vec<(usize, f64)> = self
                .correlated(&self.links[edge])
                .filter(|&(_, rho)| rho > 0.5 * RHO_MAX)
                .filter(|&(j, _)| {
                    self.onset[j]
                        .is_some_and(|o| !o.resolved && t > o.t && t - o.t <= self.window_s)
                })
                .collect();
            let lasts = z > quiet;
            let lifetime = self.event_s.unwrap_or(self.change_s);
            for (j, rho) in followed {
                let Some(o) = self.onset[j].as_mut() else {
                    continue;
                };
                o.resolved = true;
                let o = *o;
                // On one floor with probability `rho / RHO_MAX`: a floor that
                // changed shows here too, unless its event ended meanwhile.
                let shows = rho / RHO_MAX * (-(t - o.t) / lifetime).exp();
                self.learn_onset(o, shows, lasts, mine);
                if !lasts && o.odd > 0.0 {
                    contradicted.push((j, o.odd / (o.odd + (1.0 - o.odd) * (1.0 - shows))));
                }
            }
        }
        if let Some((z0, t0)) = near(self.last[edge]) {
            let w = mine * (1.0 - self.odd_w[edge]);
            self.self_s.add(z0, z, w);
            self.same.push(z - z0, w);
            self.same_by_gap[gap_bin(t - t0)].push(z - z0, w);
        }
        // An unrelated edge (not a candidate), for the two-floors scale.
        let n = self.last.len() as u64;
        for _ in 0..4 {
            self.probe = self
                .probe
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let j = ((self.probe >> 33) % n.max(1)) as usize;
            if j == edge || self.links[edge].iter().any(|&(k, _)| k as usize == j) {
                continue;
            }
            if let Some((zj, _)) = near(self.last[j]) {
                self.null.push(z - zj, mine * (1.0 - self.odd_w[j]));
                break;
            }
        }
        // An event above the level: still one at this pass, or over?
        if let Some((z0, t0)) = self.last[edge] {
            let gap = t - t0;
            if gap > 0.0 && gap <= EVENT_SPAN_S && z0 > quiet && learning {
                let lasts = z > quiet;
                let nll = |p: f64| {
                    let p = p.clamp(1e-6, 1.0 - 1e-6);
                    -mine * if lasts { p.ln() } else { (1.0 - p).ln() }
                };
                match self.onset[edge] {
                    // A neighbour's pass has said already.
                    Some(o) if o.resolved => {}
                    Some(o) => {
                        let r = ODD_RATES
                            .map(|rate| odd_given(o.z, o.changed, rate, |x| self.jump_density(x)));
                        for (row, tau) in self.onset_nll.iter_mut().zip(TAUS) {
                            let p = (-gap / tau).exp();
                            for (x, r) in row.iter_mut().zip(r) {
                                *x += nll((1.0 - r) * p);
                            }
                        }
                        self.onset_n += mine;
                        if lasts {
                            self.jumps[jump_class(o.z)] += mine;
                        }
                    }
                    None => {
                        for (x, tau) in self.event_nll.iter_mut().zip(TAUS) {
                            *x += nll((-gap / tau).exp());
                        }
                    }
                }
                self.event_n += mine;
            }
        }
        self.since_refresh += 1;
        let compared: Vec<(u32, f64, f64, f64)> = self.links[edge]
            .iter()
            .filter_map(|&(j, p)| {
                near(self.last[j as usize])
                    .map(|(zj, tj)| (p, zj, t - tj, mine * (1.0 - self.odd_w[j as usize])))
            })
            .collect();
        // Only a comparison in which one floor is away from its level says
        // whether the two move together: two quiet floors agree whether
        // they are one or two, and a pair stays quiet for long.
        let evidence: Vec<f64> = match self.llr_fn() {
            Some(f) => compared
                .iter()
                .map(|&(_, zj, gap, w)| {
                    if z.abs().max(zj.abs()) > quiet {
                        w * f(z - zj, gap)
                    } else {
                        0.0
                    }
                })
                .collect(),
            None => vec![0.0; compared.len()],
        };
        for (&(p, zj, _, w), ev) in compared.iter().zip(evidence) {
            let pair = &mut self.pairs[p as usize];
            pair.s.add(z, zj, w);
            pair.evidence += ev;
            // Adding zero leaves the sum at zero: only a real move counts.
            if ev != 0.0 {
                self.evidenced[p as usize] = true;
            }
            self.classes[pair.class as usize].add(z, zj, w);
        }
        match self.last[edge] {
            Some((_, t0)) if t0 > t => {}
            _ => {
                self.last[edge] = Some((z, t));
                self.onset[edge] = onset;
                self.odd_w[edge] = odd;
            }
        }
        // Refreshed here, not when asked for an estimate: what `spatial`
        // answers depends only on the observations it was fed.
        self.refresh();
        (odd, contradicted)
    }

    /// Learns from whether an event's first pass `o` lasted at a later
    /// pass of its floor that would show a floor's change with chance
    /// `shows` (`mine`: how surely that pass is the floor's).
    fn learn_onset(&mut self, o: Onset, shows: f64, lasts: bool, mine: f64) {
        let jumps = self.jumps;
        let r = ODD_RATES.map(|rate| odd_given(o.z, o.changed, rate, |x| jump_density(&jumps, x)));
        for row in self.onset_nll.iter_mut() {
            for (x, r) in row.iter_mut().zip(r) {
                let p = ((1.0 - r) * shows).clamp(1e-6, 1.0 - 1e-6);
                *x -= mine * if lasts { p.ln() } else { (1.0 - p).ln() };
            }
        }
        self.onset_n += mine;
        if lasts {
            self.jumps[jump_class(o.z)] += mine;
        }
    }

    /// How far floors change: the density at size `z` (log units above
    /// the level) of the first passes that lasted, with the prior.
    fn jump_density(&self, z: f64) -> f64 {
        jump_density(&self.jumps, z)
    }

    /// The chance that `edge`'s floor changed since it was last seen quiet
    /// (its own newest pass, or a neighbour's on its floor) before `t`.
    fn changed_since_quiet(&self, edge: usize, t: f64, quiet: f64) -> f64 {
        let seen = |j: usize| {
            self.last[j]
                .filter(|&(z, t0)| z <= quiet && t0 <= t)
                .map(|(_, t0)| t0)
        };
        let last_quiet = self
            .correlated(&self.links[edge])
            .filter(|&(_, rho)| rho > 0.5 * RHO_MAX)
            .filter_map(|(j, _)| seen(j))
            .chain(seen(edge))
            .fold(t - EVENT_SPAN_S, f64::max);
        -(-(t - last_quiet) / self.change_s).exp_m1()
    }

    /// The log-likelihood ratio of a difference `d` of two residuals under
    /// one floor (as one edge's residuals differ) against two floors (as
    /// an edge's and an unrelated edge's differ), both learned as
    /// histograms; capped to `±EVIDENCE_CAP`. `None` until both have
    /// [`MIN_DIFFS`].
    fn llr_fn(&self) -> Option<impl Fn(f64, f64) -> f64 + '_> {
        if self.same.n < MIN_DIFFS || self.null.n < MIN_DIFFS {
            return None;
        }
        Some(move |d: f64, gap: f64| {
            let b = Diffs::bin(d);
            let by_gap = &self.same_by_gap[gap_bin(gap)];
            let same = if by_gap.n >= MIN_DIFFS {
                by_gap
            } else {
                &self.same
            };
            (same.p(b) / self.null.p(b))
                .ln()
                .clamp(-EVIDENCE_CAP, EVIDENCE_CAP)
        })
    }

    fn c_self(&self) -> f64 {
        self.self_s.shrunk(1.0, SELF_PRIOR).max(0.1)
    }

    fn class_corr(&self, class: usize) -> f64 {
        self.classes[class].shrunk(0.0, CLASS_PRIOR).max(0.0)
    }

    /// An edge's neighbours with a floor correlation above zero (as of
    /// the last refresh), with it.
    fn correlated<'a>(
        &'a self,
        links: &'a [(u32, u32)],
    ) -> impl Iterator<Item = (usize, f64)> + 'a {
        links
            .iter()
            .map(|&(j, p)| (j as usize, self.rho[p as usize]))
            .filter(|&(_, rho)| rho > 0.0)
    }

    /// Recomputes every pair's floor correlation: [`RHO_MAX`] times the
    /// probability that the two share one floor, from the class's share
    /// (the class's correlation over `c_self`) and the pair's evidence in
    /// log-odds. O(pairs) (a pair without evidence costs a load and a store), at the end of a learn once [`REFRESH_EVERY`]
    /// observations have been learned since the last: a few observations
    /// move the correlations little, and the filters they feed are always
    /// current.
    fn refresh(&mut self) {
        if self.since_refresh < REFRESH_EVERY {
            return;
        }
        self.since_refresh = 0;
        // Per lifetime, each size class at its likeliest share; then the
        // likeliest lifetime, and the classes' shares at it.
        let best_share = |row: &[f64; ODD_RATES.len()]| {
            (0..ODD_RATES.len())
                .min_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0)
        };
        let total =
            |k: usize| self.event_nll[k] + self.onset_nll[k][best_share(&self.onset_nll[k])];
        let best = (0..TAUS.len())
            .min_by(|&a, &b| total(a).total_cmp(&total(b)))
            .unwrap_or(0);
        let learned = self.event_n >= MIN_EVENTS;
        self.event_s = learned.then_some(TAUS[best]);
        self.odd_rate = if learned && self.onset_n >= MIN_EVENTS {
            ODD_RATES[best_share(&self.onset_nll[best])]
        } else {
            0.0
        };
        let c_self = self.c_self();
        let logit = |p: f64| (p / (1.0 - p)).ln();
        let prior: Vec<f64> = (0..CLASSES)
            .map(|c| logit((self.class_corr(c) / c_self).clamp(PRIOR_MIN, 1.0 - PRIOR_MIN)))
            .collect();
        // How surely an edge and its reverse share one floor: the weight of
        // a pair's mates' evidence.
        let mate_weight = 1.0 / (1.0 + (-prior[0]).exp());
        let rho_of = |class: u8, evidence: f64| {
            let r = RHO_MAX / (1.0 + (-(prior[class as usize] + evidence)).exp());
            if r < RHO_MIN {
                0.0
            } else {
                r
            }
        };
        // Most pairs were never compared while a floor was away from its
        // level: their evidence and their mates' are exactly zero, and so
        // is what the sum below would give them.
        let unevidenced: [f64; CLASSES] = std::array::from_fn(|c| rho_of(c as u8, 0.0));
        let evidenced = &self.evidenced;
        for (i, (rho, pair)) in self.rho.iter_mut().zip(&self.pairs).enumerate() {
            let mates = self.mates.row(i);
            if !evidenced[i] && mates.iter().all(|&q| !evidenced[q as usize]) {
                *rho = unevidenced[pair.class as usize];
                continue;
            }
            let pooled: f64 = mates.iter().map(|&q| self.pairs[q as usize].evidence).sum();
            *rho = rho_of(pair.class, pair.evidence + mate_weight * pooled);
        }
    }

    /// How long a floor's event above its level lasts, learned from the
    /// residuals (s): the time constant of its return to the level. `None`
    /// until [`MIN_EVENTS`] events were followed by another pass.
    pub(crate) fn event_lifetime_s(&self) -> Option<f64> {
        self.event_s
    }

    /// How surely edges `a` and `b` share one floor: their correlation
    /// over [`RHO_MAX`] (0 if they are no candidate pair).
    #[cfg(test)]
    pub(crate) fn floor_shared(&self, a: usize, b: usize) -> f64 {
        self.links
            .get(a)
            .and_then(|l| l.iter().find(|&&(j, _)| j as usize == b))
            .map_or(0.0, |&(_, p)| self.rho[p as usize] / RHO_MAX)
    }

    /// Edge `e`'s neighbours, and each one's floor correlation set by
    /// `rho(j)` (for a test that fixes what would be learned).
    #[cfg(test)]
    pub(crate) fn set_link_rho(&mut self, e: usize, rho: impl Fn(usize) -> f64) -> Vec<usize> {
        let links = self.links[e].clone();
        for &(j, p) in &links {
            self.rho[p as usize] = rho(j as usize);
        }
        links.iter().map(|&(j, _)| j as usize).collect()
    }

    /// How likely an event's first pass `z` above its level is the pass's
    /// own, not the floor's (a hold), as learned (0 until learned), when
    /// its floor changed since last seen quiet with probability `changed`.
    #[cfg(test)]
    pub(crate) fn odd_share(&self, z: f64, changed: f64) -> f64 {
        odd_given(z, changed, self.odd_rate, |x| self.jump_density(x))
    }

    /// Fuses edge `e`'s own floor estimate `own` = (mean, var) with its
    /// neighbours' (module doc). `level(j)` is an edge's long-run level,
    /// `floor(j)` its filter's (mean, var) now, `None` if never observed;
    /// `stat` the stationary variance.
    pub(crate) fn fuse(
        &self,
        e: usize,
        own: (f64, f64),
        stat: f64,
        level: impl Fn(usize) -> f64,
        floor: impl Fn(usize) -> Option<(f64, f64)>,
    ) -> (f64, f64) {
        let Some(links) = self.links.get(e) else {
            return own;
        };
        // Each neighbour's conditional already holds the stationary prior
        // N(level_e, s²): only what it adds beyond it is summed.
        let (mut gain, mut shift, mut floor_var) = (0.0, 0.0, f64::INFINITY);
        let level_e = level(e);
        for (j, rho) in self.correlated(links) {
            let Some((m_j, p_j)) = floor(j) else {
                continue;
            };
            let common = stat * (1.0 - rho * rho);
            let v = common + rho * rho * p_j.min(stat);
            if !(v.is_finite() && v > 0.0) {
                continue;
            }
            let mean = level_e + rho * (m_j - level(j));
            gain += 1.0 / v - 1.0 / stat;
            shift += mean / v - level_e / stat;
            floor_var = floor_var.min(common);
        }
        if gain <= 0.0 || !(own.1.is_finite() && own.1 > 0.0) {
            return own;
        }
        // No more than the least-seen part allows: what no neighbour sees
        // of e's floor is common to all of them.
        let cap = 1.0 / floor_var - 1.0 / stat;
        if gain > cap {
            shift *= cap / gain;
            gain = cap;
        }
        let l = 1.0 / own.1 + gain;
        let (mean, var) = ((own.0 / own.1 + shift) / l, 1.0 / l);
        if mean.is_finite() && var.is_finite() && var > 0.0 {
            (mean, var)
        } else {
            own
        }
    }

    /// What edge `e`'s neighbours say of its long-run level's deviation
    /// from the fleet's: each observed neighbour `j` gives `rho · d_j` (its
    /// own deviation, shrunk) with error variance `1 − rho² + rho² v_j`
    /// (`v_j` the shrunk deviation's variance relative to the levels'
    /// spread), combined by precision with the prior `N(0, 1)`. `dev(j)` is
    /// `(d_j, v_j)`, `None` for a neighbour never observed.
    pub(crate) fn level_deviation(
        &self,
        e: usize,
        dev: impl Fn(usize) -> Option<(f64, f64)>,
    ) -> f64 {
        let Some(links) = self.links.get(e) else {
            return 0.0;
        };
        let (mut info, mut sum) = (1.0, 0.0);
        for (j, rho) in self.correlated(links) {
            let Some((d, v)) = dev(j) else {
                continue;
            };
            // Each conditional holds the prior N(0, 1): count what it adds.
            let var = 1.0 - rho * rho + rho * rho * v.clamp(0.0, 1.0);
            if var > 0.0 && d.is_finite() {
                info += 1.0 / var - 1.0;
                sum += rho * d / var;
            }
        }
        sum / info
    }

    /// What each class has shown.
    pub(crate) fn strengths(&self) -> Vec<ClassStrength> {
        let c_self = self.c_self();
        (0..CLASSES)
            .map(|c| {
                let of_class = || {
                    self.pairs
                        .iter()
                        .enumerate()
                        .filter(|(_, p)| p.class as usize == c)
                };
                ClassStrength {
                    class: CLASS_NAMES[c],
                    candidates: of_class().count(),
                    shared: of_class()
                        .filter(|&(i, _)| self.rho[i] > 0.5 * RHO_MAX)
                        .count(),
                    comparisons: self.classes[c].n,
                    rho: (self.class_corr(c) / c_self).clamp(0.0, RHO_MAX),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{self, Rng};

    /// The candidate pair of edges `a` and `b`, if any.
    fn pair(n: &Neighbours, a: usize, b: usize) -> Option<usize> {
        n.links[a]
            .iter()
            .find(|&&(j, _)| j as usize == b)
            .map(|&(_, p)| p as usize)
    }

    /// The candidate pairs are, for every edge, its reverse (class 0) and
    /// its `MAX_NEIGHBOURS` nearest edges by midpoint within `REACH` median
    /// lengths (a class per `BIN` of distance): checked against a search of
    /// every pair, on grids whose edges are `spacing` long.
    #[test]
    fn candidate_pairs_are_the_nearest_edges_by_midpoint() {
        for (w, h, spacing) in [(4, 4, 5.0), (7, 3, 2.5)] {
            let map = synthetic::grid_map(w, h, spacing).unwrap();
            let n = Neighbours::new(&map, 600.0, 0.35, 2700.0);
            let ne = map.edge_count();
            let mid = |e: usize| {
                let edge = &map.edges()[e];
                let (a, b) = (map.node(edge.origin), map.node(edge.dest));
                (0.5 * (a.x + b.x), 0.5 * (a.y + b.y))
            };
            let reverse = |e: usize| {
                let edge = &map.edges()[e];
                map.edge_between(edge.dest, edge.origin).map(|r| r as usize)
            };
            let nearest = |e: usize| {
                let (x, y) = mid(e);
                let mut near: Vec<(f64, usize)> = (0..ne)
                    .filter(|&j| j != e && Some(j) != reverse(e))
                    .map(|j| ((mid(j).0 - x).hypot(mid(j).1 - y), j))
                    .filter(|&(d, _)| d <= REACH * spacing)
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                near.truncate(MAX_NEIGHBOURS);
                near
            };
            let lists: Vec<Vec<(f64, usize)>> = (0..ne).map(nearest).collect();
            for e in 0..ne {
                let mut want: Vec<(usize, u8)> = reverse(e).map(|r| (r, 0)).into_iter().collect();
                for j in 0..ne {
                    // Linked when either lists the other.
                    let d = (lists[e].iter().find(|&&(_, k)| k == j))
                        .or_else(|| lists[j].iter().find(|&&(_, k)| k == e));
                    if let Some(&(d, _)) = d {
                        if !want.iter().any(|&(k, _)| k == j) {
                            let class = 1 + ((d / (BIN * spacing)) as usize).min(CLASSES - 2);
                            want.push((j, class as u8));
                        }
                    }
                }
                want.sort();
                let mut got: Vec<(usize, u8)> = n.links[e]
                    .iter()
                    .map(|&(j, p)| (j as usize, n.pairs[p as usize].class))
                    .collect();
                got.sort();
                assert_eq!(
                    got, want,
                    "{w}x{h} grid, {spacing} m: edge {e}'s candidate pairs (edge, class)"
                );
            }
        }
    }

    /// Events above the level that last ten minutes on average (and quiet
    /// floors between them) are learned as lasting about ten minutes.
    #[test]
    fn how_long_events_last_is_learned_from_the_passes_that_follow_them() {
        // On each of 10 seeds: within 450-900 s of the true 600 s mean.
        for seed in 1..=10 {
            let map = synthetic::grid_map(4, 4, 5.0).unwrap();
            let mut n = Neighbours::new(&map, 600.0, 0.35, 2700.0);
            let mut rng = Rng::new(seed);
            let edges = map.edge_count();
            // Per edge: when its current event ends (none: NEG_INFINITY).
            let mut ends = vec![f64::NEG_INFINITY; edges];
            let mut t = 0.0;
            while t < 30.0 * 3600.0 {
                let e = rng.below(edges);
                if t >= ends[e] && rng.below(30) == 0 {
                    // Exponential lifetime, mean 600 s.
                    ends[e] = t - 600.0 * (1.0 - rng.uniform()).ln();
                }
                let z = if t < ends[e] { 0.8 } else { -0.1 } + 0.03 * rng.normal();
                n.learn(e, z, t);
                t += 6.0;
            }
            n.since_refresh = REFRESH_EVERY;
            n.refresh();
            let learned = n.event_lifetime_s();
            assert!(
                matches!(learned, Some(l) if (450.0..=900.0).contains(&l)),
                "seed {seed}: events of 600 s on average: learned {learned:?} (candidates {TAUS:?})"
            );
        }
    }

    /// Every pair's correlation as a refresh computed it before pairs
    /// without evidence took their class's value: the mates' evidence summed
    /// for every pair.
    fn rho_summed(n: &Neighbours) -> Vec<f64> {
        let c_self = n.c_self();
        let logit = |p: f64| (p / (1.0 - p)).ln();
        let prior: Vec<f64> = (0..CLASSES)
            .map(|c| logit((n.class_corr(c) / c_self).clamp(PRIOR_MIN, 1.0 - PRIOR_MIN)))
            .collect();
        let mate_weight = 1.0 / (1.0 + (-prior[0]).exp());
        (0..n.pairs.len())
            .map(|i| {
                let pooled: f64 = n
                    .mates
                    .row(i)
                    .iter()
                    .map(|&q| n.pairs[q as usize].evidence)
                    .sum();
                let pair = &n.pairs[i];
                let evidence = pair.evidence + mate_weight * pooled;
                let r = RHO_MAX / (1.0 + (-(prior[pair.class as usize] + evidence)).exp());
                if r < RHO_MIN {
                    0.0
                } else {
                    r
                }
            })
            .collect()
    }

    /// A refresh gives a pair whose evidence and mates' are all zero its
    /// class's correlation without summing: the same bits as the sum, at
    /// every refresh, while more and more pairs gather evidence (events on
    /// a few edges at a time, as the odd-pass world makes them).
    #[test]
    fn a_refresh_gives_every_pair_what_summing_its_mates_would() {
        for seed in 1..=3 {
            let map = synthetic::grid_map(6, 6, 5.0).unwrap();
            let mut n = Neighbours::new(&map, 600.0, 0.35, 2700.0);
            let mut rng = Rng::new(seed);
            let edges = map.edge_count();
            let mut ends = vec![f64::NEG_INFINITY; edges];
            let (mut t, mut refreshes, mut partly) = (0.0, 0, 0);
            while t < 12.0 * 3600.0 {
                let e = rng.below(edges);
                if t >= ends[e] && rng.below(20) == 0 {
                    ends[e] = t - 600.0 * (1.0 - rng.uniform()).ln();
                }
                let z = if t < ends[e] { 0.8 } else { -0.1 } + 0.05 * rng.normal();
                let before = n.since_refresh;
                n.learn(e, z, t);
                if n.since_refresh < before || (before > 0 && n.since_refresh == 0) {
                    refreshes += 1;
                    let with_evidence = n.evidenced.iter().filter(|&&x| x).count();
                    if with_evidence > 0 && with_evidence < n.pairs.len() {
                        partly += 1;
                    }
                    let want = rho_summed(&n);
                    for (i, (got, want)) in n.rho.iter().zip(&want).enumerate() {
                        assert_eq!(
                            got.to_bits(),
                            want.to_bits(),
                            "seed {seed}, t {t}, pair {i} (class {}, evidence {}): refreshed \
                             {got}, summed {want}",
                            n.pairs[i].class,
                            n.pairs[i].evidence
                        );
                    }
                }
                t += 6.0;
            }
            // The claim is about refreshes where some pairs have evidence
            // and some have none: there must have been many.
            assert!(refreshes > 100, "seed {seed}: {refreshes} refreshes");
            assert!(
                partly > 50,
                "seed {seed}: {partly} refreshes with pairs of both kinds"
            );
        }
    }

    /// One floor differs from itself little over a minute and more over ten
    /// (it may have changed in between): the same difference of two
    /// residuals says "two floors" more surely when they are a minute apart.
    #[test]
    fn a_close_comparison_weighs_more_than_a_distant_one() {
        // On each of 10 seeds, by more than one unit of log-odds.
        for seed in 1..=10 {
            let map = synthetic::grid_map(4, 4, 5.0).unwrap();
            let mut n = Neighbours::new(&map, 600.0, 0.35, 2700.0);
            let mut rng = Rng::new(seed);
            for _ in 0..200 {
                let (short, long) = (0.03 * rng.normal(), 0.03 * rng.normal());
                // Over a long gap, one time in four the floor changed.
                let long = if rng.below(4) == 0 { long + 0.5 } else { long };
                n.same.push(short, 1.0);
                n.same_by_gap[gap_bin(30.0)].push(short, 1.0);
                n.same.push(long, 1.0);
                n.same_by_gap[gap_bin(500.0)].push(long, 1.0);
                n.null.push(0.6 * rng.normal(), 1.0);
            }
            let llr = n.llr_fn().expect("enough differences of each kind");
            let (close, distant) = (llr(0.5, 30.0), llr(0.5, 500.0));
            assert!(
                close < distant - 1.0,
                "seed {seed}: a difference of 0.5: log-odds of one floor {close:.2} a minute \
                 apart, {distant:.2} ten minutes apart"
            );
        }
    }

    /// Two segments (both directions each) whose edges are never driven one
    /// way: what the other way shows decides their pair, whichever it shows.
    #[test]
    fn a_pair_never_compared_learns_from_its_segments_other_directions() {
        let map = synthetic::grid_map(4, 4, 5.0).unwrap();
        let mut n = Neighbours::new(&map, 600.0, 0.35, 2700.0);
        let rev = |e: usize| {
            let edge = map.edge(e as EdgeIdx);
            map.edge_between(edge.dest, edge.origin).unwrap() as usize
        };
        // Two pairs of one class over four distinct segments, each with its
        // mate the other way round: (a, b) on one floor, (c, d) on two.
        let mut found = None;
        'search: for a in 0..map.edge_count() {
            for &(b, p) in &n.links[a] {
                let (b, p) = (b as usize, p as usize);
                let class = n.pairs[p].class;
                if class == 0 || pair(&n, rev(a), rev(b)).is_none() {
                    continue;
                }
                for c in 0..map.edge_count() {
                    for &(d, q) in &n.links[c] {
                        let (d, q) = (d as usize, q as usize);
                        let segs = [a.min(rev(a)), b.min(rev(b)), c.min(rev(c)), d.min(rev(d))];
                        let distinct = (0..4).all(|i| (0..i).all(|j| segs[i] != segs[j]));
                        if n.pairs[q].class == class
                            && distinct
                            && pair(&n, rev(c), rev(d)).is_some()
                        {
                            found = Some((a, b, p, c, d, q));
                            break 'search;
                        }
                    }
                }
            }
        }
        let (a, b, p, c, d, q) = found.expect("a 4x4 grid has such pairs");
        let seg = |e: usize| e.min(rev(e));
        let floor_of = |e: usize| if seg(e) == seg(b) { seg(a) } else { seg(e) };
        let levels = [0.0, 1.6f64.ln(), 3.0f64.ln()];
        let mut state = vec![0usize; map.edge_count()];
        let mut rng = Rng::new(11);
        let unseen = [a, b, c, d];
        let mut t = 0.0;
        while t < 8.0 * 3600.0 {
            // Floors jump every half an hour or so.
            state[rng.below(map.edge_count())] = rng.below(3);
            let mut drive = vec![rev(a), rev(b), rev(c), rev(d)];
            drive.extend((0..4).map(|_| rng.below(map.edge_count())));
            for e in drive.into_iter().filter(|e| !unseen.contains(e)) {
                n.learn(e, levels[state[floor_of(e)]] + 0.03 * rng.normal(), t);
                t += 5.0;
            }
        }
        n.since_refresh = REFRESH_EVERY;
        n.refresh();
        assert_eq!(
            n.pairs[p].s.n + n.pairs[q].s.n,
            0.0,
            "a, b, c, d never driven"
        );
        let share = n.strengths()[n.pairs[p].class as usize].rho;
        assert!(
            (0.2..0.8).contains(&share),
            "the class's share alone says little: {share:.2}"
        );
        assert!(
            n.rho[p] > 0.9,
            "(a, b) share a floor, as their reverses showed: rho {:.2}",
            n.rho[p]
        );
        assert!(
            n.rho[q] < 0.1,
            "(c, d) do not, as their reverses showed: rho {:.2}",
            n.rho[q]
        );
    }
}
