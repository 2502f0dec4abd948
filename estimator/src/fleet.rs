//! `fleet`: joint filter over edge factors `u(e)` and robot factors `w(r)` in
//! log space (see the crate doc for the model and its resolutions).

use std::cell::RefCell;
use std::collections::HashMap;

use ontology::{EdgeIdx, Map, MissionTime, ObservationRef};

use crate::common::{clamp_mean, secs, usable, Common, SeqSeen, ME};
use crate::spatial::{ClassStrength, Neighbours};
use crate::{Estimate, Estimator, EstimatorKind};

/// Largest log-factor magnitude carried (a factor of e^30 is absurd already).
const MAX_LOG_FACTOR: f64 = 30.0;

/// One scalar OU-filtered factor.
#[derive(Debug, Clone, Copy)]
struct Factor {
    mean: f64,
    var: f64,
    /// Time of the last update, seconds.
    t: f64,
}

impl Factor {
    /// The factor predicted to `t` (no change if `t` is not later), under an
    /// OU process towards `target` with time constant `tau` and stationary
    /// variance `stat`.
    fn at(self, t: f64, target: f64, tau: f64, stat: f64) -> Factor {
        if t <= self.t {
            return self;
        }
        let a = (-(t - self.t) / tau).exp();
        Factor {
            mean: target + (self.mean - target) * a,
            var: self.var * a * a + stat * (1.0 - a * a),
            t,
        }
    }

    /// Extra measurement variance for an observation made `gap` seconds
    /// before the factor's last update: what the OU process could have moved.
    fn staleness(self, t: f64, tau: f64, stat: f64) -> f64 {
        if t >= self.t {
            0.0
        } else {
            2.0 * stat * (-(-(self.t - t) / tau).exp_m1())
        }
    }
}

/// Running sum of residuals, for long-run levels.
#[derive(Debug, Clone, Copy, Default)]
struct Level {
    n: f64,
    sum: f64,
}

impl Level {
    fn add(&mut self, z: f64) {
        self.add_weighted(z, 1.0);
    }
    fn add_weighted(&mut self, z: f64, weight: f64) {
        self.n += weight;
        self.sum += weight * z;
    }
    /// This level shrunk towards `towards` with `k` pseudo-observations.
    fn shrunk(self, towards: f64, k: f64) -> f64 {
        if self.n + k <= 0.0 {
            return towards;
        }
        (self.sum + k * towards) / (self.n + k)
    }
}

/// Pseudo-observations of a nominal floor (`u = 0`) in the fleet-wide
/// level: a fresh fleet's first passes move it a little, not all the way.
pub(crate) const FLEET_PRIOR: f64 = 10.0;
/// A residual enters the fleet-wide level within this many sds of the
/// residuals about it (winsorised): a pass far beyond how floors differ
/// counts as one at that distance.
pub(crate) const FLEET_CLIP_SD: f64 = 2.5;

/// The fleet-wide level of the floors (the mean of the residuals
/// `y - w(r)` over every edge), robust to a pass that is not the floor's:
/// each residual enters winsorised to within [`FLEET_CLIP_SD`] sds of the
/// level as it stood (the sd of the residuals about the level, after
/// [`FLEET_PRIOR`] pseudo ones at the filters' `sqrt(edge_sd² +
/// noise_sd²)`), and [`FLEET_PRIOR`] pseudo-observations of a nominal floor
/// anchor a fresh fleet. One pass, however odd, then moves every unseen
/// edge's starting point by at most `clip / (n + FLEET_PRIOR)`; a fleet
/// that really slowed down moves it with every pass.
#[derive(Debug, Clone, Copy, Default)]
struct FleetLevel {
    /// Observations (weights) taken in.
    n: f64,
    sum: f64,
    /// Sum of the squared (winsorised) residuals about the level.
    squares: f64,
}

impl FleetLevel {
    /// Takes in residual `z` with weight `weight`; `sd0` is the spread
    /// the filters assume before the residuals show theirs.
    fn add(&mut self, z: f64, weight: f64, sd0: f64) {
        let m = self.mean();
        let sd = ((FLEET_PRIOR * sd0 * sd0 + self.squares) / (FLEET_PRIOR + self.n)).sqrt();
        let clip = FLEET_CLIP_SD * sd;
        let d = (z - m).clamp(-clip, clip);
        self.n += weight;
        self.sum += weight * (m + d);
        self.squares += weight * d * d;
    }
    fn mean(self) -> f64 {
        self.sum / (self.n + FLEET_PRIOR)
    }
}

pub(crate) struct FleetEstimator {
    common: Common,
    edges: Vec<Option<Factor>>,
    edge_levels: Vec<Level>,
    robots: Vec<Option<Factor>>,
    /// Passes taken in (the estimator answers the static prior before the first).
    passes: u64,
    global: FleetLevel,
    /// Zone index per edge, when zone tying is on.
    edge_zone: Option<Vec<u32>>,
    zones: Vec<Option<Factor>>,
    zone_levels: Vec<Level>,
    /// Sequence numbers seen, per robot (duplicates are ignored).
    seen: Vec<SeqSeen>,
    /// The owner's robot factor at the time of the last estimate: the same
    /// for every edge of one plan. Cleared by every observation.
    me_now: Option<(f64, Factor)>,
    /// `spatial`: the edges' neighbours and what they showed; `None` for `fleet`.
    spatial: Option<Neighbours>,
    /// `spatial`: per edge, its belief both ways after an event's first
    /// pass taken partly for the pass's own, until the edge is updated again.
    onset_branches: Vec<Option<Branches>>,
    /// `spatial`: every edge's target and factor as last computed, valid
    /// while no observation has been taken in since (an estimate asks its
    /// neighbours', and theirs: a plan asks each once).
    cache: RefCell<Cache>,
    /// Observations taken in: what a cache entry was computed at.
    epoch: u64,
    /// Off only in a test that checks the cache changes no answer.
    caching: bool,
    /// Scratch of [`Self::fill_cache`]: every edge's [`Self::level_dev`].
    devs: Vec<Option<(f64, f64)>>,
}

/// An edge's belief after an event's first pass, both ways: as if the
/// pass were its own (the belief before it) and as if it were the floor's.
#[derive(Debug, Clone, Copy)]
struct Branches {
    pass: Factor,
    floor: Factor,
}

/// Per edge: `(epoch, target)` and `(epoch, t, factor at t)`.
struct Cache {
    target: Vec<(u64, f64)>,
    at: Vec<(u64, f64, Factor)>,
}

impl FleetEstimator {
    pub(crate) fn new(common: Common, map: &Map) -> Self {
        let n = common.priors.len();
        let (common_kind, neighbour_window_s, edge_sd, reversion_s) = (
            common.cfg.kind,
            common.cfg.neighbour_window_s,
            common.cfg.edge_sd,
            common.cfg.fleet_reversion_s,
        );
        let (edge_zone, zone_count) = if common.cfg.zone_tying {
            let mut ids: HashMap<&str, u32> = HashMap::new();
            let zones: Vec<u32> = (0..map.edge_count() as EdgeIdx)
                .map(|e| {
                    // Edges without a named zone each form their own.
                    let key = map.edge_zone(e).unwrap_or("");
                    if key.is_empty() {
                        return u32::MAX;
                    }
                    let next = ids.len() as u32;
                    *ids.entry(key).or_insert(next)
                })
                .collect();
            (Some(zones), ids.len())
        } else {
            (None, 0)
        };
        FleetEstimator {
            common,
            edges: vec![None; n],
            edge_levels: vec![Level::default(); n],
            robots: Vec::new(),
            passes: 0,
            global: FleetLevel::default(),
            edge_zone,
            zones: vec![None; zone_count],
            zone_levels: vec![Level::default(); zone_count],
            seen: Vec::new(),
            me_now: None,
            onset_branches: vec![None; n],
            spatial: (common_kind == EstimatorKind::Spatial)
                .then(|| Neighbours::new(map, neighbour_window_s, edge_sd, reversion_s)),
            cache: RefCell::new(Cache {
                target: vec![(u64::MAX, 0.0); n],
                at: vec![
                    (
                        u64::MAX,
                        0.0,
                        Factor {
                            mean: 0.0,
                            var: 0.0,
                            t: 0.0
                        }
                    );
                    n
                ],
            }),
            epoch: 0,
            caching: true,
            devs: Vec::new(),
        }
    }

    fn zone_of(&self, edge: EdgeIdx) -> Option<usize> {
        let z = *self.edge_zone.as_ref()?.get(edge as usize)?;
        (z != u32::MAX).then_some(z as usize)
    }

    fn k(&self) -> f64 {
        self.common.cfg.shrinkage
    }

    /// What an edge's factor reverts to: its long-run level shrunk towards
    /// the zone's (zone tying) or the fleet's.
    fn edge_target(&self, edge: usize) -> f64 {
        if self.spatial.is_none() || !self.caching {
            return self.compute_target(edge);
        }
        if let Some(&(epoch, v)) = self.cache.borrow().target.get(edge) {
            if epoch == self.epoch {
                return v;
            }
        }
        let v = self.compute_target(edge);
        if let Some(c) = self.cache.borrow_mut().target.get_mut(edge) {
            *c = (self.epoch, v);
        }
        v
    }

    fn compute_target(&self, edge: usize) -> f64 {
        let (fleet, k) = (self.global.mean(), self.k());
        self.target_with(edge, fleet, k, |j| self.level_dev(j, fleet, k))
    }

    /// Edge `j`'s long-run level's deviation from the fleet's, shrunk, and
    /// that deviation's variance relative to the levels' spread (`None`
    /// for an edge never observed): what it tells its neighbours' targets.
    fn level_dev(&self, j: usize, fleet: f64, k: f64) -> Option<(f64, f64)> {
        let l = self.edge_levels[j];
        (l.n > 0.0).then(|| (l.shrunk(fleet, k) - fleet, k / (l.n + k)))
    }

    /// [`Self::compute_target`] with the neighbours' [`Self::level_dev`]
    /// given (asked per neighbour, or read from an array computed once).
    fn target_with(
        &self,
        edge: usize,
        fleet: f64,
        k: f64,
        dev: impl Fn(usize) -> Option<(f64, f64)>,
    ) -> f64 {
        let towards = match (self.zone_of(edge as EdgeIdx), &self.spatial) {
            (Some(z), _) => self.zone_levels[z].shrunk(fleet, k),
            (None, Some(nb)) => fleet + nb.level_deviation(edge, dev),
            (None, None) => fleet,
        };
        self.edge_levels[edge].shrunk(towards, k)
    }

    fn zone_target(&self, z: usize) -> f64 {
        self.zone_levels[z].shrunk(self.global.mean(), self.k())
    }

    /// The edge factor at time `t`: predicted from its last update, or the
    /// starting point of an unseen edge.
    fn edge_at(&self, edge: usize, t: f64) -> Factor {
        if self.spatial.is_none() || !self.caching {
            return self.compute_at(edge, t);
        }
        if let Some(&(epoch, at, f)) = self.cache.borrow().at.get(edge) {
            if epoch == self.epoch && at == t {
                return f;
            }
        }
        let f = self.compute_at(edge, t);
        if let Some(c) = self.cache.borrow_mut().at.get_mut(edge) {
            *c = (self.epoch, t, f);
        }
        f
    }

    /// Every edge's target and factor at `t` into the cache, in two passes:
    /// each edge's [`Self::level_dev`] is computed once, not once per
    /// neighbour that reads it. The same functions of the same inputs as
    /// [`Self::edge_target`] and [`Self::edge_at`], so the same numbers.
    fn fill_cache(&mut self, t: f64) {
        let n = self.edges.len();
        let (fleet, k) = (self.global.mean(), self.k());
        let mut devs = std::mem::take(&mut self.devs);
        devs.clear();
        devs.extend((0..n).map(|j| self.level_dev(j, fleet, k)));
        let mut cache = std::mem::replace(
            &mut *self.cache.borrow_mut(),
            Cache {
                target: Vec::new(),
                at: Vec::new(),
            },
        );
        for (e, c) in cache.target.iter_mut().enumerate().take(n) {
            *c = (self.epoch, self.target_with(e, fleet, k, |j| devs[j]));
        }
        for (e, c) in cache.at.iter_mut().enumerate().take(n) {
            *c = (self.epoch, t, self.at_with(e, t, cache.target[e].1));
        }
        *self.cache.borrow_mut() = cache;
        self.devs = devs;
    }

    fn compute_at(&self, edge: usize, t: f64) -> Factor {
        self.at_with(edge, t, self.edge_target(edge))
    }

    /// [`Self::compute_at`] with the edge's target given.
    fn at_with(&self, edge: usize, t: f64, target: f64) -> Factor {
        let cfg = &self.common.cfg;
        let stat = cfg.edge_sd.powi(2);
        match self.edges[edge] {
            Some(f) => {
                // `spatial`: a floor above its level returns at the pace
                // its events end, as learned.
                let learned = self
                    .spatial
                    .as_ref()
                    .filter(|_| f.mean > target)
                    .and_then(Neighbours::event_lifetime_s);
                f.at(t, target, learned.unwrap_or(cfg.fleet_reversion_s), stat)
            }
            None => match self
                .zone_of(edge as EdgeIdx)
                .and_then(|z| self.zones[z].map(|f| (z, f)))
            {
                // A pass elsewhere in the zone says where this edge probably is now;
                // the edge's own deviation from its zone adds half the stationary variance.
                Some((z, f)) => {
                    let zf = f.at(t, self.zone_target(z), cfg.fleet_reversion_s, stat);
                    Factor {
                        mean: zf.mean,
                        var: zf.var + 0.5 * stat,
                        t,
                    }
                }
                None => Factor {
                    mean: target,
                    var: stat,
                    t,
                },
            },
        }
    }

    fn robot_at(&self, r: u32, t: f64) -> Factor {
        let cfg = &self.common.cfg;
        let stat = cfg.robot_sd.powi(2);
        match self.robots.get(r as usize).copied().flatten() {
            Some(f) => f.at(t, 0.0, cfg.robot_reversion_s, stat),
            None => Factor {
                mean: 0.0,
                var: stat,
                t,
            },
        }
    }

    /// The owner's robot factor at `t`, cached for the edges of one plan.
    fn me_at(&mut self, t: f64) -> Factor {
        if let Some((at, f)) = self.me_now {
            if at == t {
                return f;
            }
        }
        let f = self.robot_at(ME, t);
        self.me_now = Some((t, f));
        f
    }

    /// The owner's log travel-time factor on `edge` at `now` and its
    /// variance, with the edge's prior mean; `None` means "the prior".
    fn log_estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Option<(f64, f64, f64)> {
        let prior = self.common.prior_mean(edge)?;
        if self.passes == 0 {
            return None;
        }
        let t = secs(now);
        let u = self.floor_at(edge as usize, t);
        let w = self.me_at(t);
        let log_factor = (u.mean + w.mean).clamp(-MAX_LOG_FACTOR, MAX_LOG_FACTOR);
        let log_var = u.var + w.var + self.common.cfg.noise_sd.powi(2);
        Some((log_factor, log_var, prior))
    }

    /// The edge's floor factor at `t`: its own filter's, fused with its
    /// neighbours' for `spatial`.
    fn floor_at(&self, edge: usize, t: f64) -> Factor {
        let u = self.edge_at(edge, t);
        let Some(nb) = &self.spatial else {
            return u;
        };
        let stat = self.common.cfg.edge_sd.powi(2);
        let (mean, var) = nb.fuse(
            edge,
            (u.mean, u.var),
            stat,
            |j| self.edge_target(j),
            |j| {
                self.edges[j].map(|_| {
                    let f = self.edge_at(j, t);
                    (f.mean, f.var)
                })
            },
        );
        Factor { mean, var, t }
    }

    /// The same estimator computing every target and factor afresh, for a
    /// test that checks the cache changes no answer.
    #[cfg(test)]
    pub(crate) fn without_cache(mut self) -> Self {
        self.caching = false;
        self
    }

    /// `spatial`: how likely an event's first pass `z` above its level is
    /// the pass's own, as learned (0 for `fleet`).
    #[cfg(test)]
    pub(crate) fn odd_share(&self, z: f64, changed: f64) -> f64 {
        self.spatial
            .as_ref()
            .map_or(0.0, |nb| nb.odd_share(z, changed))
    }

    /// `spatial`: how surely edges `a` and `b` share one floor (0 if they
    /// are no candidate pair, and for `fleet`).
    #[cfg(test)]
    pub(crate) fn floor_shared(&self, a: EdgeIdx, b: EdgeIdx) -> f64 {
        self.spatial
            .as_ref()
            .map_or(0.0, |nb| nb.floor_shared(a as usize, b as usize))
    }

    /// How much weight edge `e`'s long-run level and the fleet's level
    /// have taken in (passes, less the shares taken for the passes' own),
    /// and `spatial`'s share for `e`'s newest pass.
    #[cfg(test)]
    pub(crate) fn level_weights(&self, e: EdgeIdx) -> (f64, f64, f64) {
        let odd = self
            .spatial
            .as_ref()
            .map_or(0.0, |nb| nb.newest_odd(e as usize));
        (self.edge_levels[e as usize].n, self.global.n, odd)
    }

    /// The owner's robot factor now (mean, variance), for reports and tests.
    #[cfg(test)]
    pub(crate) fn robot_factor(&mut self, robot: &str, now: MissionTime) -> (f64, f64) {
        let r = self.common.robots.intern(robot);
        let f = self.robot_at(r, secs(now));
        (f.mean, f.var)
    }
}

/// Joint scalar update of two independent factors measured through their
/// sum `y` with noise variance `r`; the cross-covariance is dropped.
fn joint_update(u: &mut Factor, w: &mut Factor, y: f64, r: f64) {
    let s = u.var + w.var + r;
    if !(s.is_finite() && s > 0.0) {
        return;
    }
    let nu = y - u.mean - w.mean;
    let (ku, kw) = (u.var / s, w.var / s);
    u.mean = (u.mean + ku * nu).clamp(-MAX_LOG_FACTOR, MAX_LOG_FACTOR);
    w.mean = (w.mean + kw * nu).clamp(-MAX_LOG_FACTOR, MAX_LOG_FACTOR);
    // (1 - K) P, written as a product of non-negative terms so rounding cannot make it negative.
    let (pu, pw) = (u.var, w.var);
    u.var = pu * (pw + r) / s;
    w.var = pw * (pu + r) / s;
}

/// The update of `u` under two hypotheses: its floor went on as predicted
/// (`u`), or it changed since its last update to a fresh draw (`fresh`,
/// with prior probability `pi`); weighted by how well each predicts `y`,
/// and merged into one Gaussian by moments (both `u` and `w`).
fn jump_update(u: &mut Factor, fresh: Factor, pi: f64, w: &mut Factor, y: f64, r: f64) {
    let lik = |f: &Factor| {
        let s = f.var + w.var + r;
        let nu = y - f.mean - w.mean;
        -0.5 * (nu * nu / s + s.ln())
    };
    let (l0, l1) = ((1.0 - pi).ln() + lik(u), pi.ln() + lik(&fresh));
    if !(l0.is_finite() && l1.is_finite()) {
        joint_update(u, w, y, r);
        return;
    }
    let p1 = 1.0 / (1.0 + (l0 - l1).exp());
    let (mut u0, mut w0) = (*u, *w);
    let (mut u1, mut w1) = (fresh, *w);
    joint_update(&mut u0, &mut w0, y, r);
    joint_update(&mut u1, &mut w1, y, r);
    *u = merge(u0, u1, p1);
    *w = merge(w0, w1, p1);
}

/// The Gaussian with the moments of the mixture `(1 − p) · a + p · b`
/// (the time of `a`).
fn merge(a: Factor, b: Factor, p: f64) -> Factor {
    let mean = (1.0 - p) * a.mean + p * b.mean;
    let var = (1.0 - p) * (a.var + (a.mean - mean).powi(2)) + p * (b.var + (b.mean - mean).powi(2));
    Factor { mean, var, t: a.t }
}

impl Estimator for FleetEstimator {
    fn kind(&self) -> EstimatorKind {
        self.common.cfg.kind
    }

    fn observe(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>) {
        let e = edge as usize;
        if !usable(&obs) || e >= self.edges.len() {
            return;
        }
        self.me_now = None;
        let r = self.common.robots.intern(obs.robot);
        if self.robots.len() <= r as usize {
            self.robots.resize(r as usize + 1, None);
            self.seen.resize(r as usize + 1, SeqSeen::default());
        }
        if !self.seen[r as usize].insert(obs.seq) {
            return;
        }
        let cfg = &self.common.cfg;
        let (tau_u, stat_u) = (cfg.fleet_reversion_s, cfg.edge_sd.powi(2));
        let (tau_w, stat_w) = (cfg.robot_reversion_s, cfg.robot_sd.powi(2));
        let noise = cfg.noise_sd.powi(2);
        let t = secs(obs.started_at);
        // What the floor and the robot took: a hold is the pass's own.
        let y = (obs.driving_s() / self.common.priors[e]).ln();

        let mut u = self.edge_at(e, t);
        let mut w = self.robot_at(r, t);
        // `spatial`: the share of passes like this one that belonged to the
        // pass, not to the floor (a hold), as learned from the passes that
        // followed such ones.
        let mut odd = 0.0;
        if self.spatial.is_some() {
            let z = y - w.mean - self.edge_target(e);
            let mut contradicted = Vec::new();
            if let Some(nb) = &mut self.spatial {
                (odd, contradicted) = nb.learn(e, z, t);
            }
            // A neighbour's quiet pass says the first pass of an event on
            // its floor was more likely the pass's own: that edge's belief
            // is weighed again, if it has not been updated since.
            for (j, now_odd) in contradicted {
                if let (Some(b), Some(f)) = (self.onset_branches[j], self.edges[j]) {
                    if f.t == b.pass.t {
                        self.edges[j] = Some(merge(b.floor, b.pass, now_odd));
                    }
                }
                self.onset_branches[j] = None;
            }
            // A refresh may have moved the neighbours' correlations.
            self.epoch += 1;
        }
        let (u_pass, w_pass) = (u, w);
        let stale = u.staleness(t, tau_u, stat_u) + w.staleness(t, tau_w, stat_w);
        match self.edges[e] {
            // `spatial` weighs a change of the floor since the edge's last
            // update; `fleet` is the plain filter.
            Some(prev) if self.spatial.is_some() && t > prev.t => {
                let pi = -(-(t - prev.t) / tau_u).exp_m1();
                let fresh = Factor {
                    mean: self.edge_target(e),
                    var: stat_u,
                    t,
                };
                jump_update(&mut u, fresh, pi, &mut w, y, noise + stale);
            }
            _ => joint_update(&mut u, &mut w, y, noise + stale),
        }
        self.onset_branches[e] = None;
        if odd > 0.0 {
            // With probability `odd` the pass says nothing of the floor or
            // the robot: both stay as predicted. Merged by moments, the
            // edge keeps a wide belief that its next pass settles.
            let mut pass = u_pass;
            pass.t = pass.t.max(t);
            u.t = u.t.max(t);
            self.onset_branches[e] = Some(Branches { pass, floor: u });
            u = merge(u, u_pass, odd);
            w = merge(w, w_pass, odd);
        }
        u.t = u.t.max(t);
        w.t = w.t.max(t);
        let z = y - w.mean;
        self.edges[e] = Some(u);
        self.robots[r as usize] = Some(w);
        self.edge_levels[e].add_weighted(z, 1.0 - odd);
        self.global.add(z, 1.0 - odd, (stat_u + noise).sqrt());
        self.passes += 1;

        if let Some(zone) = self.zone_of(edge) {
            let zt = self.zone_target(zone);
            let mut zf = match self.zones[zone] {
                Some(f) => f.at(t, zt, tau_u, stat_u),
                None => Factor {
                    mean: zt,
                    var: stat_u,
                    t,
                },
            };
            let stale = zf.staleness(t, tau_u, stat_u);
            // The edge's own deviation from its zone is noise to the zone factor.
            let mut fixed = Factor {
                mean: w.mean,
                var: 0.0,
                t,
            };
            joint_update(&mut zf, &mut fixed, y, noise + stale + 0.5 * stat_u + w.var);
            zf.t = zf.t.max(t);
            self.zones[zone] = Some(zf);
            self.zone_levels[zone].add(z);
        }
        // Levels, filters and neighbours have changed: every cached target
        // and factor is stale.
        self.epoch += 1;
    }

    fn estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Estimate {
        match self.log_estimate(edge, now) {
            Some((log_factor, log_var, prior)) => {
                self.common.relative(log_factor.exp() * prior, log_var)
            }
            None => self.common.prior(edge),
        }
    }

    fn estimate_mean(&mut self, edge: EdgeIdx, now: MissionTime) -> f64 {
        match self.log_estimate(edge, now) {
            // The mean of `relative`, without the variance's exp_m1.
            Some((log_factor, _, prior)) => clamp_mean(log_factor.exp() * prior),
            None => self.common.prior(edge).mean,
        }
    }

    /// Every edge's [`Estimator::estimate_mean`] at `now` in one pass: for
    /// `spatial`, every target and factor first (kept in the cache as
    /// usual), then each edge fused with its neighbours' from those arrays.
    /// The same numbers as asking edge by edge (the same functions of the
    /// same inputs, in the same order of operations).
    fn estimate_means(&mut self, now: MissionTime, out: &mut [f64]) {
        if self.spatial.is_none() || !self.caching || self.passes == 0 {
            for (e, c) in out.iter_mut().enumerate() {
                *c = self.estimate_mean(e as EdgeIdx, now);
            }
            return;
        }
        let t = secs(now);
        self.fill_cache(t);
        let w = self.me_at(t);
        let stat = self.common.cfg.edge_sd.powi(2);
        let cache = self.cache.borrow();
        let nb = self.spatial.as_ref().expect("spatial");
        for (e, c) in out.iter_mut().enumerate() {
            let Some(prior) = self.common.prior_mean(e as EdgeIdx) else {
                *c = self.common.prior(e as EdgeIdx).mean;
                continue;
            };
            let u = cache.at[e].2;
            let (mean, _) = nb.fuse(
                e,
                (u.mean, u.var),
                stat,
                |j| cache.target[j].1,
                |j| {
                    self.edges[j].map(|_| {
                        let f = cache.at[j].2;
                        (f.mean, f.var)
                    })
                },
            );
            let log_factor = (mean + w.mean).clamp(-MAX_LOG_FACTOR, MAX_LOG_FACTOR);
            *c = clamp_mean(log_factor.exp() * prior);
        }
    }

    fn prior(&self, edge: EdgeIdx) -> Estimate {
        self.common.prior(edge)
    }

    fn strengths(&self) -> Vec<ClassStrength> {
        self.spatial
            .as_ref()
            .map_or(Vec::new(), Neighbours::strengths)
    }

    fn event_lifetime_s(&self) -> Option<f64> {
        self.spatial.as_ref().and_then(Neighbours::event_lifetime_s)
    }

    /// Every edge's error shares the owner's robot factor: its variance.
    fn shared_log_variance(&mut self, now: MissionTime) -> f64 {
        if self.passes == 0 {
            return 0.0;
        }
        self.me_at(secs(now)).var
    }
}

#[cfg(test)]
mod tests {
    use crate::common::Common;
    use crate::common::SeqSeen;
    use crate::synthetic;
    use crate::{Estimator, EstimatorConfig, EstimatorKind};
    use ontology::{EdgeIdx, ObservationRef, NS_PER_S};

    /// `spatial`: an edge never driven takes the deviation of its driven
    /// neighbours' long-run levels from the fleet's, as `level_deviation`'s
    /// doc gives it: each neighbour `j` says `rho d_j`, `d_j` its level's
    /// deviation shrunk (`n / (n + k) (mean_j - fleet)`), with error
    /// variance `1 - rho² + rho² k / (n + k)`, combined by precision with
    /// `N(0, 1)`; a neighbour never driven says nothing. Two neighbours
    /// driven a different number of times, one slow and one fast, so that
    /// each weight shows; exact to 1e-12.
    #[test]
    fn an_unseen_edge_takes_its_driven_neighbours_level_deviation_by_precision() {
        let map = synthetic::grid_map(5, 5, 5.0).unwrap();
        let cfg = EstimatorConfig {
            kind: EstimatorKind::Spatial,
            ..Default::default()
        };
        let mut f = super::FleetEstimator::new(Common::new(&cfg, &map, "me"), &map);
        let e = 12usize;
        let links = f.spatial.as_mut().unwrap().set_link_rho(e, |_| 0.0);
        assert!(links.len() >= 3, "edge {e} has {} neighbours", links.len());
        let (j1, j2, quiet) = (links[0], links[1], links[2]);
        let mut seq = 0;
        for (j, passes, factor) in [(j1, 3, 1.6), (j2, 7, 0.7)] {
            let (o, d) = map.edge_ids(j as EdgeIdx);
            let prior = f.common.prior_mean(j as EdgeIdx).unwrap();
            for i in 0..passes {
                seq += 1;
                let start = (1000 + 60 * seq) * NS_PER_S;
                f.observe(
                    j as EdgeIdx,
                    ObservationRef {
                        robot: if i % 2 == 0 { "p1" } else { "p2" },
                        seq,
                        origin: o,
                        dest: d,
                        started_at: start,
                        finished_at: start + (prior * factor * NS_PER_S as f64) as u64,
                        travel_time_s: prior * factor,
                        held_s: 0.0,
                    },
                );
            }
        }
        let (r1, r2) = (0.8, 0.5);
        let nb = f.spatial.as_mut().unwrap();
        nb.set_link_rho(e, |j| {
            if j == j1 {
                r1
            } else if j == j2 {
                r2
            } else if j == quiet {
                // Correlated but never driven: says nothing.
                0.9
            } else {
                0.0
            }
        });
        assert_eq!(f.edge_levels[quiet].n, 0.0, "edge {quiet} was never driven");
        let (fleet, k) = (f.global.mean(), f.k());
        let (mut info, mut sum) = (1.0, 0.0);
        for (j, rho) in [(j1, r1), (j2, r2)] {
            let l = f.edge_levels[j];
            assert!(l.n > 0.0, "edge {j} was driven");
            let d = l.n / (l.n + k) * (l.sum / l.n - fleet);
            let var = 1.0 - rho * rho + rho * rho * (k / (l.n + k));
            info += 1.0 / var - 1.0;
            sum += rho * d / var;
        }
        let want = fleet + sum / info;
        let got = f.compute_target(e);
        assert!(
            (got - want).abs() < 1e-12,
            "edge {e}'s target: {got}, by the documented precision weighting {want} (fleet {fleet})"
        );
        // The neighbours moved it: a target at the fleet's level would not
        // tell a right weighting from none.
        assert!((want - fleet).abs() > 0.01, "deviation {}", want - fleet);
    }

    #[test]
    fn seq_seen_catches_duplicates_in_any_order() {
        let mut s = SeqSeen::default();
        let seqs = [1, 2, 5, 3, 5, 2, 4, 6, 1, 9, 9, 7, 8, 9];
        let fresh = [
            true, true, true, true, false, false, true, true, false, true, false, true, true, false,
        ];
        for (seq, want) in seqs.into_iter().zip(fresh) {
            assert_eq!(s.insert(seq), want, "seq {seq}");
        }
    }
}
