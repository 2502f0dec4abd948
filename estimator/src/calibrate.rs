//! Honest intervals: every estimator [`crate::build`] returns is wrapped in
//! a [`Calibrated`], which checks the estimator's promises against what its
//! own robot then really took, and corrects them.
//!
//! - *Edge variances.* Each plan's ETA is a promise ([`Estimator::path_eta`]
//!   remembers the newest; a new plan supersedes it). As the robot then
//!   drives the promised edges, in order, each of its own travel times is
//!   compared with the estimate the plan had for that edge (before
//!   calibration): the standardised log residual `r = ln(X / mean) / sd`.
//!   Only what the plan knew is scored, so peers' observations that
//!   arrive later cannot flatter it. The variance scale `lambda` makes the
//!   central 80 % of the last [`EDGE_WINDOW`] residuals fall inside
//!   `±1.2816 sd`: `lambda = (q80(|r|) / 1.2816)²`, shrunk towards 1 with
//!   [`EDGE_PRIOR`] pseudo-residuals. Every estimate's log-space variance
//!   (and [`Estimator::shared_log_variance`]) is multiplied by it; means are
//!   untouched, so plans are too.
//! - *Path intervals.* [`Estimator::path_eta`] sums the estimates and takes
//!   the log-space sd of the total from the (calibrated) variances and
//!   covariances (delta method). When the robot's own observations then
//!   cover exactly the promised edges, in order, from the departure on, the
//!   standardised residual of the total `s = ln(actual / eta) / sd` is
//!   recorded (a promise the robot does not follow is dropped; so is one a
//!   new plan supersedes, which under replanning leaves out the trips
//!   abandoned for looking slow). The ETA is the sum of the travel times:
//!   waits between edges (a battery swap) are not in it. The interval is `eta · exp(q · sd)` with `q` the
//!   split-conformal bounds of the last [`PATH_WINDOW`] such residuals
//!   (the `⌊0.1 (n + 1)⌋`-th smallest and largest of `n`: a new residual
//!   exchangeable with them falls outside each with chance at most 10 %;
//!   the plain 10 % and 90 % quantiles of `n` cover only `(n − 1) / (n + 1)`
//!   of what they promise, 2 points short at `n = 100`, far more on a
//!   robot's first plans), shrunk towards the model's `∓1.2816`
//!   with [`PATH_PRIOR`] pseudo-residuals; so it is asymmetric where the
//!   errors are (a floor can turn bad during a trip; it seldom turns good).
//! - *Adaptive levels.* The two quantiles are taken at levels that start at
//!   10 % and 90 % and move by [`ADAPT`] after each kept promise, towards
//!   more width on a side that was missed and less on one that was not
//!   (adaptive conformal inference): one arrival in ten below p10 and one
//!   above p90 in the long run, even while the floors drift.
//! - The interval is not forced to hold the point estimate: where the
//!   estimator is biased (`static` on floors slower than nominal), it goes
//!   where the arrivals are.

use ontology::{EdgeIdx, MissionTime, ObservationRef};

use crate::common::SeqSeen;
use crate::{ClassStrength, Estimate, Estimator, EstimatorKind};

/// The standard normal's 90 % quantile: p10-p90 is `±P10_Z` sd.
pub const P10_Z: f64 = 1.281_551_565_544_600_4;
/// Own residuals kept for the edge-variance scale.
pub(crate) const EDGE_WINDOW: usize = 256;
/// Once the window holds 64 residuals, the variance scale is refitted every
/// this many.
const LAMBDA_EVERY: u64 = 16;
/// Pseudo-residuals of a well-calibrated model (`lambda = 1`).
pub(crate) const EDGE_PRIOR: f64 = 20.0;
/// Path residuals kept for the interval's quantiles.
pub(crate) const PATH_WINDOW: usize = 100;
/// Pseudo-residuals at the model's own quantiles.
pub(crate) const PATH_PRIOR: f64 = 4.0;
/// The share of arrivals meant to fall below p10, and above p90.
pub(crate) const TAIL: f64 = 0.1;
/// Step of the adaptive tail levels (adaptive conformal inference): each
/// kept promise moves a side's level by `ADAPT · (TAIL − missed)`.
/// Larger steps track drifting residuals faster and widen intervals on
/// average (the levels swing more, and the tails are convex): measured on
/// the six maps of the README, both worlds and seed sets, 0.05 moves every
/// arm's mean coverage from 80.4-80.5 % to 79.9-80.0 % (`static`, whose
/// residuals follow every floor spell, from up to 83.6 to at most 82.7 %),
/// while `fleet`'s and `spatial`'s, already at 80 %, keep their coverage
/// and get intervals 1.5 to 4.4 % wider (13 % in one cell). A step that
/// decays from 0.2 with the square root of the promises kept does the same.
pub(crate) const ADAPT: f64 = 0.03;

/// The ETA of a path: the sum of its edges' estimates and a p10-p90 interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathEta {
    /// Sum of the edges' estimated travel times, seconds (what the planner minimised).
    pub mean_s: f64,
    /// The path's driving time (its edges' travel times) is at least this, 9 times in 10 (seconds).
    pub p10_s: f64,
    /// The path's driving time is at most this, 9 times in 10.
    pub p90_s: f64,
}

impl PathEta {
    /// An ETA with no spread (an empty path, or a point-only source).
    pub fn point(mean_s: f64) -> PathEta {
        PathEta {
            mean_s,
            p10_s: mean_s,
            p90_s: mean_s,
        }
    }
    /// Whether `actual_s` falls inside `[p10, p90]`.
    pub fn covers(&self, actual_s: f64) -> bool {
        self.p10_s <= actual_s && actual_s <= self.p90_s
    }
    /// `p90 − p10`, seconds.
    pub fn width_s(&self) -> f64 {
        self.p90_s - self.p10_s
    }
}

/// A path's total and the log-space sd of its error, from the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PathModel {
    pub total: f64,
    pub log_sd: f64,
}

impl PathModel {
    /// The interval `total · exp(q · sd)` for standardised quantiles `lo`, `hi`.
    pub(crate) fn eta(&self, lo: f64, hi: f64) -> PathEta {
        let f = |q: f64| {
            let x = self.total * (q * self.log_sd).exp();
            if x.is_finite() {
                x
            } else {
                self.total
            }
        };
        // Not forced to hold the mean: an estimator that is biased (static
        // on a floor slower than nominal) gets an interval where its
        // robot's arrivals are, not around its own guess.
        let (p10_s, p90_s) = (f(lo), f(hi));
        PathEta {
            mean_s: self.total,
            p10_s: p10_s.min(p90_s),
            p90_s: p90_s.max(p10_s),
        }
    }
}

/// Smallest tail level a side adapts to.
const ALPHA_MIN: f64 = 0.002;

/// The standard normal's `p`-quantile (Acklam's rational approximation,
/// relative error under 1.2e-9), for `p` in (0, 1).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-12, 1.0 - 1e-12);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// The `p`-quantile of an estimate's travel time (log-normal around its
/// mean, with its variance): what a plan for a deadline uses as the edge's
/// cost (`p` in (0, 1); 0.5 gives the mean itself).
pub fn quantile(e: &Estimate, p: f64) -> f64 {
    let q = e.mean * (normal_quantile(p) * log_var(e).sqrt()).exp();
    if q.is_finite() && q > 0.0 {
        q
    } else {
        e.mean
    }
}

/// Log-space variance of an estimate (log-normal around its mean).
fn log_var(e: &Estimate) -> f64 {
    let r = e.variance / (e.mean * e.mean);
    if r.is_finite() && r > 0.0 {
        r.ln_1p()
    } else {
        0.0
    }
}

/// The model's moments of a path's total `T = Σ m`, from each edge's
/// estimate (mean `m`, log variance `v`) and the log variance `c` that the
/// estimator says every two different edges share: `Var T = Σ_e M_e² v_e +
/// c ((Σ m)² − Σ_e M_e²)`, `M_e` the summed means of an edge's copies (an
/// edge driven twice errs twice the same way); `sd = sqrt(Var T) / T`.
/// O(edges · log edges).
pub(crate) fn path_model(ests: &[(EdgeIdx, Estimate)], shared: f64) -> PathModel {
    let mut by_edge: Vec<(EdgeIdx, f64, f64)> =
        ests.iter().map(|(e, a)| (*e, a.mean, log_var(a))).collect();
    by_edge.sort_by_key(|x| x.0);
    let (mut total, mut own, mut squares) = (0.0, 0.0, 0.0);
    let mut i = 0;
    while i < by_edge.len() {
        let (e, mut m, v) = by_edge[i];
        i += 1;
        while i < by_edge.len() && by_edge[i].0 == e {
            m += by_edge[i].1;
            i += 1;
        }
        total += m;
        own += m * m * v;
        squares += m * m;
    }
    let var = own + shared.max(0.0) * (total * total - squares).max(0.0);
    let log_sd = if total > 0.0 && var > 0.0 {
        var.sqrt() / total
    } else {
        0.0
    };
    PathModel {
        total,
        log_sd: if log_sd.is_finite() { log_sd } else { 0.0 },
    }
}

/// [`path_model`] of `edges` driven from `now`, with `est`'s estimates.
pub(crate) fn model_eta<E: Estimator + ?Sized>(
    est: &mut E,
    edges: &[EdgeIdx],
    now: MissionTime,
) -> PathModel {
    let ests: Vec<(EdgeIdx, Estimate)> = edges.iter().map(|&e| (e, est.estimate(e, now))).collect();
    let shared = est.shared_log_variance(now);
    path_model(&ests, shared)
}

/// A bounded window of recent values, oldest overwritten first.
#[derive(Debug, Clone)]
struct Window {
    values: Vec<f64>,
    cap: usize,
    next: usize,
}

impl Window {
    fn new(cap: usize) -> Window {
        Window {
            values: Vec::with_capacity(cap),
            cap,
            next: 0,
        }
    }
    fn push(&mut self, v: f64) {
        if self.values.len() < self.cap {
            self.values.push(v);
        } else {
            self.values[self.next] = v;
        }
        self.next = (self.next + 1) % self.cap;
    }
    fn len(&self) -> usize {
        self.values.len()
    }
    /// The empirical `p`-quantile (linear between order statistics).
    fn quantile(&self, p: f64) -> Option<f64> {
        self.order_statistic(p.clamp(0.0, 1.0) * self.values.len().saturating_sub(1) as f64)
    }

    /// The order statistic at 0-based rank `x` (linear between ranks,
    /// clamped to the smallest and the largest).
    fn order_statistic(&self, x: f64) -> Option<f64> {
        if self.values.is_empty() {
            return None;
        }
        let mut v = self.values.clone();
        v.sort_by(f64::total_cmp);
        let x = x.clamp(0.0, (v.len() - 1) as f64);
        let (i, f) = (x.floor() as usize, x - x.floor());
        let hi = v[(i + 1).min(v.len() - 1)];
        Some(v[i] + f * (hi - v[i]))
    }

    /// The split-conformal bounds for a new value: below the lower one
    /// with chance at most `lo`, above the upper one with chance at most
    /// `hi`, when the new value and the window's are exchangeable (the
    /// `⌊lo (n + 1)⌋`-th smallest and the `⌊hi (n + 1)⌋`-th largest, linear
    /// between ranks). The plain empirical quantiles of a window of `n`
    /// cover `(n − 1) / (n + 1)` of what they promise.
    fn conformal(&self, lo: f64, hi: f64) -> Option<(f64, f64)> {
        let n = self.values.len() as f64;
        Some((
            self.order_statistic(lo * (n + 1.0) - 1.0)?,
            self.order_statistic((1.0 - hi) * (n + 1.0) - 1.0)?,
        ))
    }
}

/// A path ETA given, waiting for the robot to drive it.
#[derive(Debug, Clone)]
struct Promise {
    edges: Vec<EdgeIdx>,
    /// Each edge's estimate at departure, before calibration: `(mean, log sd)`.
    given: Vec<(f64, f64)>,
    departure: MissionTime,
    next: usize,
    actual: f64,
    model: PathModel,
    /// The standardised quantiles the interval was given with.
    q: (f64, f64),
}

/// An estimator whose variances and path intervals are checked against its
/// own robot's travel times (see the module doc).
pub(crate) struct Calibrated {
    inner: Box<dyn Estimator>,
    me: String,
    own_seen: SeqSeen,
    edge_res: Window,
    /// Own traversals checked against the estimate.
    edge_checks: u64,
    lambda: f64,
    /// The newest plan's promise (a robot follows one plan; a new one
    /// supersedes it).
    promise: Option<Promise>,
    path_res: Window,
    /// The tail levels the interval's sides are taken at now (each starts
    /// at [`TAIL`] and adapts to the misses).
    alpha: (f64, f64),
}

impl Calibrated {
    pub(crate) fn new(inner: Box<dyn Estimator>, me: &str) -> Calibrated {
        Calibrated {
            inner,
            me: me.to_string(),
            own_seen: SeqSeen::default(),
            edge_res: Window::new(EDGE_WINDOW),
            edge_checks: 0,
            lambda: 1.0,
            promise: None,
            path_res: Window::new(PATH_WINDOW),
            alpha: (TAIL, TAIL),
        }
    }

    fn scaled(&self, e: Estimate) -> Estimate {
        if self.lambda == 1.0 || e.variance <= 0.0 {
            return e;
        }
        let lv = (log_var(&e) * self.lambda).min(crate::common::MAX_LOG_VAR);
        let variance = e.mean * e.mean * lv.exp_m1();
        Estimate {
            mean: e.mean,
            variance: if variance.is_finite() {
                variance
            } else {
                f64::MAX / 4.0
            },
        }
    }

    /// Scores an edge's estimate at departure against the robot's own time
    /// on it, and refits the variance scale.
    fn check_edge(&mut self, (mean, sd): (f64, f64), travel_time_s: f64) {
        if sd > 0.0 && mean > 0.0 {
            let r = (travel_time_s / mean).ln() / sd;
            if r.is_finite() {
                self.edge_res.push(r.abs());
            }
        }
        // The quantile costs a sort of the window: each residual while the
        // window is short, then every `LAMBDA_EVERY`-th.
        self.edge_checks += 1;
        #[allow(clippy::manual_is_multiple_of)] // is_multiple_of needs Rust 1.87
        let skip = self.edge_res.len() >= 64 && self.edge_checks % LAMBDA_EVERY != 0;
        if skip {
            return;
        }
        if let Some(q) = self.edge_res.quantile(0.8) {
            let emp = (q / P10_Z).powi(2);
            let n = self.edge_res.len() as f64;
            let l = (n * emp + EDGE_PRIOR) / (n + EDGE_PRIOR);
            if l.is_finite() && l > 0.0 {
                self.lambda = l.clamp(0.05, 50.0);
            }
        }
    }

    /// Advances the promise by one own traversal: scores the edge, and the
    /// path once it is complete. A traversal off the promised path ends it.
    fn check_promise(&mut self, edge: EdgeIdx, obs: &ObservationRef<'_>) {
        let Some(p) = self.promise.as_mut() else {
            return;
        };
        if obs.started_at < p.departure {
            return; // an edge begun before the plan
        }
        if p.edges.get(p.next) != Some(&edge) {
            self.promise = None;
            return;
        }
        let given = p.given[p.next];
        p.actual += obs.travel_time_s;
        p.next += 1;
        let done = p.next == p.edges.len();
        self.check_edge(given, obs.travel_time_s);
        if !done {
            return;
        }
        let Some(p) = self.promise.take() else {
            return;
        };
        if p.model.log_sd > 0.0 && p.model.total > 0.0 {
            let s = (p.actual / p.model.total).ln() / p.model.log_sd;
            if s.is_finite() {
                self.path_res.push(s);
                let step = |a: f64, missed: bool| {
                    (a + ADAPT * (TAIL - missed as u8 as f64)).clamp(ALPHA_MIN, 0.5)
                };
                self.alpha = (step(self.alpha.0, s < p.q.0), step(self.alpha.1, s > p.q.1));
            }
        }
    }

    /// The standardised quantiles of the interval now.
    fn quantiles(&self) -> (f64, f64) {
        let n = self.path_res.len() as f64;
        let blend = |q: Option<f64>, model: f64| match q {
            Some(q) => (n * q + PATH_PRIOR * model) / (n + PATH_PRIOR),
            None => model,
        };
        let (lo, hi) = self.alpha;
        let bounds = self.path_res.conformal(lo, hi);
        (
            blend(bounds.map(|b| b.0), normal_quantile(lo)),
            blend(bounds.map(|b| b.1), normal_quantile(1.0 - hi)),
        )
    }
}

impl Estimator for Calibrated {
    fn kind(&self) -> EstimatorKind {
        self.inner.kind()
    }

    fn observe(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>) {
        if obs.robot == self.me
            && obs.travel_time_s.is_finite()
            && obs.travel_time_s > 0.0
            && self.own_seen.insert(obs.seq)
        {
            self.check_promise(edge, &obs);
        }
        self.inner.observe(edge, obs);
    }

    fn estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Estimate {
        let e = self.inner.estimate(edge, now);
        self.scaled(e)
    }

    fn estimate_mean(&mut self, edge: EdgeIdx, now: MissionTime) -> f64 {
        self.inner.estimate_mean(edge, now)
    }

    fn estimate_means(&mut self, now: MissionTime, out: &mut [f64]) {
        self.inner.estimate_means(now, out)
    }

    fn estimates_are_pure(&self) -> bool {
        self.inner.estimates_are_pure()
    }

    fn prior(&self, edge: EdgeIdx) -> Estimate {
        self.inner.prior(edge)
    }

    fn shared_log_variance(&mut self, now: MissionTime) -> f64 {
        self.lambda * self.inner.shared_log_variance(now)
    }

    fn path_eta(&mut self, edges: &[EdgeIdx], now: MissionTime) -> PathEta {
        if edges.is_empty() {
            return PathEta::point(0.0);
        }
        let raw: Vec<(EdgeIdx, Estimate)> = edges
            .iter()
            .map(|&e| (e, self.inner.estimate(e, now)))
            .collect();
        let given = raw
            .iter()
            .map(|(_, a)| (a.mean, log_var(a).sqrt()))
            .collect();
        let scaled: Vec<(EdgeIdx, Estimate)> =
            raw.iter().map(|&(e, a)| (e, self.scaled(a))).collect();
        let shared = self.shared_log_variance(now);
        let model = path_model(&scaled, shared);
        let (lo, hi) = self.quantiles();
        self.promise = Some(Promise {
            edges: edges.to_vec(),
            given,
            departure: now,
            next: 0,
            actual: 0.0,
            model,
            q: (lo, hi),
        });
        model.eta(lo, hi)
    }

    fn strengths(&self) -> Vec<ClassStrength> {
        self.inner.strengths()
    }

    fn event_lifetime_s(&self) -> Option<f64> {
        self.inner.event_lifetime_s()
    }
}
