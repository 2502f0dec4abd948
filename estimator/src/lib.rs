//! # estimator: how long will *my* robot take on this edge if it starts now?
//!
//! An agent asks, before every plan, for a travel-time [`Estimate`] (mean and
//! variance, in seconds and seconds²) of every edge of the map, for its own
//! robot, at mission time `now`. It knows only [`Observation`]s: its own, and
//! its peers' when sharing is on. Five estimators answer behind one trait,
//! [`Estimator`], selected by name ([`EstimatorKind`], the `--estimator` flag):
//!
//! | name | what it is |
//! | --- | --- |
//! | `static` | `L(e) / v`, `v = min(v0, speed limit)`: the distance heuristic, with a large variance |
//! | `last` | the newest observation of the edge (Nav2's TimeScorer), else `static` |
//! | `bilinear` | the paper's bilinear state-dependent model, extended Kalman filter over a window of the `n` newest observations |
//! | `fleet` | a joint filter over an edge factor `u(e)` and a robot factor `w(r)` in log space, `u` mean-reverting |
//! | `spatial` (the default) | `fleet` whose edges inform their neighbours (the reverse first, then edges nearby), with strengths learned from the residuals, and whose floors change at once |
//!
//! Every estimator falls back to `static` for an edge it knows nothing of,
//! reports a variance that grows with the age of what it knows, and never
//! returns NaN, infinity or a non-positive mean, whatever it was fed
//! (observations out of time order, duplicated, from robots it never heard of,
//! about edges it never drove).
//!
//! ```
//! use std::sync::Arc;
//! use estimator::{build, EstimatorConfig, EstimatorKind, synthetic};
//! use ontology::ObservationRef;
//! let map = Arc::new(synthetic::grid_map(3, 3, 5.0).unwrap());
//! let config = EstimatorConfig { kind: "fleet".parse().unwrap(), ..Default::default() };
//! let mut est = build(&config, map.clone(), "r1").unwrap();
//! let (o, d) = map.edge_ids(0);
//! est.observe(0, ObservationRef { robot: "r2", seq: 1, origin: o, dest: d,
//!     started_at: 0, finished_at: 30_000_000_000, travel_time_s: 30.0, held_s: 0.0 });
//! let e = est.estimate(0, 60_000_000_000);
//! assert!(e.mean > est.prior(0).mean && e.variance > 0.0);
//! ```
//!
//! ## `fleet` (ours)
//!
//! `y = log X − log prior(e) = u(e, t) + w(r, t) + noise`. Each observation is
//! one scalar measurement of `u(e) + w(r)`, applied as a small joint (2-state)
//! Kalman update of the two factors (the spec allows this instead of
//! alternating scalar updates; it uses the observation once, not twice). The
//! cross-covariance the update creates is dropped, so both factors stay
//! scalars and an update is O(1) (a hash look-up for the robot and the
//! duplicate check, then a dozen flops). Between observations:
//! - `u(e)` is an Ornstein–Uhlenbeck process (time constant
//!   [`EstimatorConfig::fleet_reversion_s`], stationary sd
//!   [`EstimatorConfig::edge_sd`]) reverting towards the edge's long-run
//!   level: the running mean of its residuals `y − w(r)`, shrunk towards the
//!   fleet-wide mean of all residuals with [`EstimatorConfig::shrinkage`]
//!   pseudo-observations. An edge never observed starts at the fleet-wide mean.
//!   That mean is robust to a pass that is not the floor's (a robot held
//!   up by a person): each residual enters it winsorised to 2.5 sds of the
//!   residuals about it, after 10 pseudo-passes of a nominal floor, so one
//!   pass at 8 times nominal moves no unseen edge by more than a few
//!   percent even on a fresh fleet, while a fleet that really slowed down
//!   moves it with every pass.
//! - `w(r)` is an OU process too, towards 0 with a long time constant
//!   ([`EstimatorConfig::robot_reversion_s`], default 4 h): batteries drift
//!   slowly, and reverting to 0 pins the `u + w` gauge freedom.
//! - The mean is `exp(u(e) + w(me)) · prior(e)`, not inflated by
//!   `exp(var / 2)`; the variance is the log-normal one.
//!
//! Observations older than a factor's last update (out of time order) are
//! applied as if made at that last update, with extra measurement noise for
//! the gap (what the OU process could have moved in the meantime).
//!
//! Zone tying (`zone_tying`): an observation also updates a per-zone OU
//! factor, which replaces the fleet-wide mean as the reversion target and as
//! the starting point of unseen edges of that zone. It costs one more scalar
//! update. Off by default: it helps where the map names zones that are true
//! to the floor (the synthetic grid), barely on the world's maps, and not at
//! all on a map that names none, such as a Nav2 graph (measure it with the
//! accuracy example).
//!
//! ## `spatial`
//!
//! A pass over one edge says something of the floor of its reverse and of
//! the edges nearby, when they share a floor. `spatial` learns, from the
//! map's geometry and the residuals alone (no zone names: a Nav2 graph has
//! none), which pairs share one, and fuses each edge's filter with its
//! neighbours' at estimate time. Where neighbours do not agree it turns
//! itself off. Its filters also know that a floor changes at once (a
//! spill, a pallet): each update weighs "the floor went on as predicted"
//! against "it changed since the last pass" by how well each explains the
//! observation, so the first pass after a change moves the estimate all the
//! way, where `fleet`'s small gain takes several. And that a pass can be
//! slow for reasons of its own (a hold): an event's first pass is weighed
//! as the pass's own by its size, by how lately its floor was seen quiet,
//! and by the rate of such passes that the passes after them showed (none
//! where nothing is held), and forgotten when a neighbour's quiet pass on
//! its floor follows. The model and what is learned: the `spatial` module
//! (`estimator/src/spatial.rs`).
//!
//! ## Honest intervals: [`PathEta`]
//!
//! Every estimator [`build`] returns is wrapped in a calibrator
//! (`estimator/src/calibrate.rs`) that checks its promises against what its
//! own robot then really took:
//! - edge variances are scaled so that 80 % of the robot's own traversals
//!   fall inside each estimate's `±1.28 sd` (log-normal), means untouched;
//! - [`Estimator::path_eta`] gives a path's ETA with a p10-p90 interval: the
//!   log-normal of the summed estimates (with [`Estimator::shared_log_variance`]:
//!   `fleet` and `spatial` share the robot's own factor across edges), its
//!   quantiles taken from the robot's recent arrivals on paths it was
//!   promised (split conformal prediction, shrunk towards the model's), and
//!   each side's level adapted to that side's misses (adaptive conformal
//!   inference), so that one arrival in ten lands below p10 and one above
//!   p90. The interval need not hold the point estimate: an estimator biased
//!   low (`static` on floors slower than nominal) gets its robot's arrivals.
//!
//! It learns from the paths its robot drives after planning them, in
//! memory: an agent restarted from its store, or `knowmesh plan` on a store,
//! gives the model's interval until its robot has driven planned paths again.
//! [`build_uncalibrated`] gives the bare estimator.
//!
//! ## `bilinear` (the paper's method), and what the spec left open
//!
//! Model, in travel times normalised by `static` (`x = X / prior(e)`), with
//! state `s(k) = (1, ξ(k−n+1) .. ξ(k), x(k−n+1) .. x(k))` of dimension
//! `2n + 1` (`n` = [`EstimatorConfig::regression`], 4 to 7):
//! `s(k) = F(s(k−1)) s(k−1) + V ξ(k)`, `Y(k) = H s(k) + η(k)`.
//! Resolutions (spec's, and ours where marked *ours*):
//! - Window: the `n` newest observations of `e` started at or before `now`,
//!   own and peers' alike. A peer's value is rescaled by the robots' factor
//!   ratio (exponentially weighted mean of `log X_me − log X_peer` over pairs
//!   of traversals of one edge within [`EstimatorConfig::ratio_window_s`]);
//!   *ours*: with no known ratio the peer's value gets extra measurement
//!   variance (`robot_sd²`) instead of being trusted like our own.
//! - *ours*: `μ` is the precision-weighted mean of the window's real observations (padding enters the filter only), and the
//!   model is written in deviations from `μ`: the last row of `F` is
//!   `[μ(1 + Σ a_i), ψ_n .. ψ_1, −a_n .. −a_1]` with
//!   `ψ_i = b_i + Σ_z c_iz (x(k−z) − μ)`. With all parameters zero this is the
//!   spec's "window mean plus a random walk".
//! - `a`, `b`, `c` (`2n + n²` numbers) are fitted by ridge least squares
//!   (penalty `ridge · diag(AᵀA)`, i.e. ridge on standardised features) on the
//!   pooled history of every edge, normalised by `static`; *ours*: the normal
//!   equations are accumulated incrementally with a forgetting factor of
//!   0.999 (O(p²) per observation, no sample buffer) and solved every
//!   [`EstimatorConfig::refit_every`] samples, once there are `3p` samples;
//!   zero until then. Coefficients are clipped (`Σ|a| ≤ 0.95`, `|b|, |c| ≤ 1`)
//!   so that a bad fit cannot make the window recursion explosive.
//! - `ξ` of each stored observation (used as a regressor) is its one-step
//!   prediction residual when it arrived; *ours*: for peers' (rescaled)
//!   observations too, since they sit in the window like our own.
//! - Extended Kalman filter linearised at the current estimate, process noise
//!   `Q = var(ξ) V Vᵀ` (running mean of squared residuals), measurement noise
//!   the fit's residual variance (before a fit, `(noise_sd · μ)²`); run over
//!   the window oldest first, then one prediction step. Covariance updates are
//!   Joseph-form, computed in O(d²) by exploiting the shift structure of `F`
//!   and the selector `H`, then symmetrised.
//! - Short windows are padded (oldest side) with the static prior (`x = 1`)
//!   and a large variance (`prior_rel_sd²`).
//! - Cache: the filtered prediction is kept per edge and recomputed only when
//!   that edge gets a new observation; a later `now` only adds age variance.
//!   A query for a `now` older than the edge's newest observation is filtered
//!   afresh and not cached.
//!
//! ## Variance growth with age (`last`, `bilinear`)
//!
//! Relative (log-space) variance `2 · edge_sd² · (1 − exp(−age / fleet_reversion_s))`
//! is added for the age of the newest observation used: what an OU floor
//! factor could have moved since. It is bounded, so very old knowledge has a
//! large but finite variance.
//!
//! Not for: planning, networking, storage or de-duplication policy (the agent
//! de-duplicates by `(robot, seq)`; estimators only make sure a duplicate that
//! slips through does no harm). Pure and deterministic: the same calls give
//! the same answers.

mod bilinear;
mod calibrate;
mod common;
mod fleet;
mod last;
mod spatial;
mod static_est;
pub mod synthetic;

pub use calibrate::{normal_quantile, quantile, PathEta, P10_Z};
pub use spatial::ClassStrength;

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

pub use ontology::{EdgeIdx, Map, MissionTime, Observation, ObservationRef};
use thiserror::Error;

/// A travel-time estimate for one traversal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Expected travel time, seconds (finite, > 0).
    pub mean: f64,
    /// Variance of the travel time, seconds² (finite, >= 0).
    pub variance: f64,
}

/// Which estimator to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EstimatorKind {
    Static,
    Last,
    Bilinear,
    Fleet,
    /// `fleet` whose edges inform their neighbours, with learned strengths,
    /// and whose floors change at once (the default).
    Spatial,
}

impl EstimatorKind {
    /// All of them: the spec's table, then `spatial`.
    pub const ALL: [EstimatorKind; 5] = [
        EstimatorKind::Static,
        EstimatorKind::Last,
        EstimatorKind::Bilinear,
        EstimatorKind::Fleet,
        EstimatorKind::Spatial,
    ];

    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::Static => "static",
            EstimatorKind::Last => "last",
            EstimatorKind::Bilinear => "bilinear",
            EstimatorKind::Fleet => "fleet",
            EstimatorKind::Spatial => "spatial",
        }
    }
}

impl fmt::Display for EstimatorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EstimatorKind {
    type Err = EstimatorError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EstimatorKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| EstimatorError::UnknownKind(s.to_string()))
    }
}

/// Valid regression numbers for `bilinear`.
pub const REGRESSION_RANGE: std::ops::RangeInclusive<usize> = 4..=7;

/// Configuration of an estimator. Every field has a default
/// ([`EstimatorConfig::default`]); only `kind` and `regression` are meant to be
/// changed by the experiment, the rest are modelling constants.
#[derive(Clone, Debug)]
pub struct EstimatorConfig {
    /// Which estimator (default `spatial`: the experiment's best on every
    /// map, README).
    pub kind: EstimatorKind,
    /// Regression number `n` of `bilinear`, 4 to 7 (default 4).
    pub regression: usize,
    /// Nominal speed in m/s (default 0.5, Nav2's `max_vel`).
    pub v0: f64,
    /// Time constant of the floor factor's reversion, seconds (default 2700).
    pub fleet_reversion_s: f64,
    /// Time constant of the robot factor's reversion, seconds (default 14400).
    pub robot_reversion_s: f64,
    /// Stationary sd of the log edge factor (default 0.35).
    pub edge_sd: f64,
    /// Stationary sd of the log robot factor (default 0.15).
    pub robot_sd: f64,
    /// Sd of one traversal's log-noise (default 0.08).
    pub noise_sd: f64,
    /// Relative sd of the static prior (default 0.5).
    pub prior_rel_sd: f64,
    /// Pseudo-observations of the fleet-wide mean in an edge's long-run level (default 3).
    pub shrinkage: f64,
    /// `fleet`: tie edges of one zone (default off).
    pub zone_tying: bool,
    /// `bilinear`: refit a, b, c every this many new samples (default 32).
    pub refit_every: usize,
    /// `bilinear`: ridge penalty relative to the features' scale (default 0.1).
    pub ridge: f64,
    /// `bilinear`: two traversals of one edge within this many seconds
    /// estimate the two robots' factor ratio (default 600).
    pub ratio_window_s: f64,
    /// `spatial`: two residuals of neighbouring edges started at most this
    /// many seconds apart are compared, to learn how much neighbours agree
    /// (default 600).
    pub neighbour_window_s: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            kind: EstimatorKind::Spatial,
            regression: 4,
            v0: 0.5,
            fleet_reversion_s: 2700.0,
            robot_reversion_s: 14_400.0,
            edge_sd: 0.35,
            robot_sd: 0.15,
            noise_sd: 0.08,
            prior_rel_sd: 0.5,
            shrinkage: 3.0,
            zone_tying: false,
            refit_every: 32,
            ridge: 0.1,
            ratio_window_s: 600.0,
            neighbour_window_s: 600.0,
        }
    }
}

impl EstimatorConfig {
    /// Checks every field; the error names the field and the valid range.
    pub fn validate(&self) -> Result<(), EstimatorError> {
        if !REGRESSION_RANGE.contains(&self.regression) {
            return Err(EstimatorError::Regression(self.regression));
        }
        let positive = [
            ("v0", self.v0),
            ("fleet_reversion_s", self.fleet_reversion_s),
            ("robot_reversion_s", self.robot_reversion_s),
            ("edge_sd", self.edge_sd),
            ("robot_sd", self.robot_sd),
            ("noise_sd", self.noise_sd),
            ("prior_rel_sd", self.prior_rel_sd),
            ("ratio_window_s", self.ratio_window_s),
            ("neighbour_window_s", self.neighbour_window_s),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(EstimatorError::NotPositive { field, value });
            }
        }
        for (field, value) in [("shrinkage", self.shrinkage), ("ridge", self.ridge)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(EstimatorError::Negative { field, value });
            }
        }
        if self.refit_every == 0 {
            return Err(EstimatorError::RefitEvery);
        }
        Ok(())
    }
}

/// Why an estimator cannot be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EstimatorError {
    #[error("unknown estimator {0:?} (valid: static, last, bilinear, fleet, spatial)")]
    UnknownKind(String),
    #[error("regression number {0} is out of range (valid: 4 to 7)")]
    Regression(usize),
    #[error("{field} = {value} must be finite and > 0")]
    NotPositive { field: &'static str, value: f64 },
    #[error("{field} = {value} must be finite and >= 0")]
    Negative { field: &'static str, value: f64 },
    #[error("refit_every must be at least 1")]
    RefitEvery,
    #[error("bad robot id for the owning robot: {0}")]
    Robot(#[from] ontology::ids::IdError),
}

/// A travel-time estimator for one robot (the owner, `me` of [`build`]).
pub trait Estimator: Send {
    fn kind(&self) -> EstimatorKind;
    /// Feed one (already validated) observation of map edge `edge`.
    /// Observations may come out of time order, duplicated, from any robot
    /// (peers included). Estimators learn the floor from the time driven
    /// ([`ObservationRef::driving_s`]: the travel time less the time the
    /// robot stood held). An edge index outside the map, or a driving time
    /// that is not finite and positive, is ignored.
    fn observe(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>);
    /// Estimated travel time of the owning robot on `edge` if it starts at
    /// mission time `now` (ns). An edge outside the map gets a 1 s mean and a
    /// huge variance rather than a panic.
    fn estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Estimate;
    /// `estimate(edge, now).mean` alone, what a planner's search asks for
    /// every edge it relaxes; an estimator may compute it more cheaply, but
    /// it is always the same number.
    fn estimate_mean(&mut self, edge: EdgeIdx, now: MissionTime) -> f64 {
        self.estimate(edge, now).mean
    }
    /// [`Self::estimate_mean`] of every edge `e < out.len()` at `now`, into
    /// `out[e]`: what a plan's per-edge costs are, refreshed in one pass.
    /// Always the same numbers as asking edge by edge; an estimator may
    /// compute them together more cheaply.
    fn estimate_means(&mut self, now: MissionTime, out: &mut [f64]) {
        for (e, c) in out.iter_mut().enumerate() {
            *c = self.estimate_mean(e as EdgeIdx, now);
        }
    }
    /// Whether an estimate depends only on the edge, the time and what the
    /// estimator was fed (not on which edges were asked before, or when):
    /// then a plan may search over costs computed for every edge at once
    /// ([`Self::estimate_means`]) and get the plan of asking per relaxation.
    fn estimates_are_pure(&self) -> bool {
        true
    }
    /// The static (distance-heuristic) prior for `edge`.
    fn prior(&self, edge: EdgeIdx) -> Estimate;
    /// What `spatial` has learned of how much neighbouring edges agree, per
    /// class of neighbour (empty for the others).
    fn strengths(&self) -> Vec<ClassStrength> {
        Vec::new()
    }
    /// How long a floor's slow spell (an event above its level) lasts, as
    /// `spatial` has learned it from the residuals, seconds; `None` for the
    /// others and before enough events.
    fn event_lifetime_s(&self) -> Option<f64> {
        None
    }
    /// The covariance of the owner's log travel times on any two different
    /// edges if it starts now: what every edge's error shares (the robot's
    /// own factor), beyond each estimate's own variance. Zero (independent
    /// errors) unless the estimator knows better.
    fn shared_log_variance(&mut self, _now: MissionTime) -> f64 {
        0.0
    }
    /// The ETA of driving `edges` in order from `now`: the sum of the
    /// estimates and a p10-p90 interval. This default is the model's own
    /// (log-normal, from the estimates' variances and
    /// [`Self::shared_log_variance`]); the estimators [`build`] returns calibrate
    /// it against what their robot then really took.
    fn path_eta(&mut self, edges: &[EdgeIdx], now: MissionTime) -> PathEta {
        calibrate::model_eta(self, edges, now).eta(-P10_Z, P10_Z)
    }
}

/// Builds the estimator `config.kind` for robot `me` on `map`.
pub fn build(
    config: &EstimatorConfig,
    map: Arc<Map>,
    me: &str,
) -> Result<Box<dyn Estimator>, EstimatorError> {
    let inner = build_uncalibrated(config, map, me)?;
    Ok(Box::new(calibrate::Calibrated::new(inner, me)))
}

/// [`build`] without the calibration of variances and intervals: the
/// estimator's own model variances (for tests and comparisons).
pub fn build_uncalibrated(
    config: &EstimatorConfig,
    map: Arc<Map>,
    me: &str,
) -> Result<Box<dyn Estimator>, EstimatorError> {
    config.validate()?;
    ontology::ids::check_id(me)?;
    let common = common::Common::new(config, &map, me);
    Ok(match config.kind {
        EstimatorKind::Static => Box::new(static_est::StaticEstimator::new(common)),
        EstimatorKind::Last => Box::new(last::LastEstimator::new(common)),
        EstimatorKind::Bilinear => Box::new(bilinear::BilinearEstimator::new(common)),
        EstimatorKind::Fleet | EstimatorKind::Spatial => {
            Box::new(fleet::FleetEstimator::new(common, &map))
        }
    })
}

#[cfg(test)]
mod tests;
