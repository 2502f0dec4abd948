//! `bilinear`: the paper's bilinear state-dependent model with an extended
//! Kalman filter over a window of the `n` newest observations of the edge
//! (see the crate doc for the model and the resolutions of what the spec
//! leaves open).

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use ontology::{EdgeIdx, MissionTime, ObservationRef};

use crate::common::{secs, usable, Common, ME};
use crate::{Estimate, Estimator, EstimatorKind};

/// Largest regression number.
pub(crate) const MAX_N: usize = 7;
/// Largest state dimension, `2 MAX_N + 1`.
pub(crate) const MAX_D: usize = 2 * MAX_N + 1;
/// Observations kept per edge (the window needs `n`; the rest serve queries
/// in the past and late arrivals).
const KEEP_PER_EDGE: usize = 64;
/// Forgetting factor of the running normal equations.
const FORGET: f64 = 0.999;
/// Initial variance of `ξ` (normalised units) before any residual is known.
const XI_VAR0: f64 = 0.01;

pub(crate) type Mat = SMatrix<f64, MAX_D, MAX_D>;
pub(crate) type Vect = SVector<f64, MAX_D>;

/// Model coefficients; index `i - 1` holds lag `i`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Params {
    pub n: usize,
    pub a: [f64; MAX_N],
    pub b: [f64; MAX_N],
    pub c: [[f64; MAX_N]; MAX_N],
}

impl Params {
    pub(crate) fn zero(n: usize) -> Self {
        Params {
            n,
            a: [0.0; MAX_N],
            b: [0.0; MAX_N],
            c: [[0.0; MAX_N]; MAX_N],
        }
    }

    fn count(n: usize) -> usize {
        2 * n + n * n
    }

    /// From a fitted vector `[b_1..b_n, a_1..a_n, c_11, c_12, .., c_nn]`,
    /// clipped so that the window recursion cannot explode.
    fn from_fit(n: usize, theta: &DVector<f64>) -> Self {
        let mut p = Params::zero(n);
        for i in 0..n {
            p.b[i] = clip(theta[i], 1.0);
            p.a[i] = clip(theta[n + i], 1.0);
            for z in 0..n {
                p.c[i][z] = clip(theta[2 * n + i * n + z], 1.0);
            }
        }
        let sum_a: f64 = p.a[..n].iter().map(|a| a.abs()).sum();
        if sum_a > 0.95 {
            p.a[..n].iter_mut().for_each(|a| *a *= 0.95 / sum_a);
        }
        p
    }
}

fn clip(v: f64, m: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-m, m)
    } else {
        0.0
    }
}

/// One window slot, oldest first: a (rescaled) value and its measurement
/// variance beyond the base noise (padding: the static prior).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Slot {
    pub x: f64,
    pub extra_var: f64,
    pub pad: bool,
}

/// What one run of the filter gives.
#[derive(Debug, Clone)]
pub(crate) struct Filtered {
    /// One-step prediction, normalised by `static`.
    pub x_hat: f64,
    /// Its variance, normalised units².
    pub var: f64,
    /// Covariance after the last update (read by the tests of its soundness).
    #[cfg_attr(not(test), allow(dead_code))]
    pub p: Mat,
}

/// Runs the extended Kalman filter over `window` (exactly `n` slots, oldest
/// first) and predicts one step. `r_base` is the measurement noise, `q` the
/// variance of `ξ`, `pad_var` the variance of a padded slot.
pub(crate) fn run_filter(
    params: &Params,
    window: &[Slot],
    r_base: f64,
    q: f64,
    pad_var: f64,
) -> Filtered {
    let n = params.n;
    let d = 2 * n + 1;
    let h = 2 * n;
    debug_assert_eq!(window.len(), n);
    let slot_var = |s: &Slot| if s.pad { pad_var } else { r_base + s.extra_var };
    // Precision-weighted mean of the real observations; padding only enters the filter.
    let (mut sw, mut swx) = (0.0, 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for s in window.iter().filter(|s| !s.pad) {
        let w = 1.0 / slot_var(s);
        sw += w;
        swx += w * s.x;
        lo = lo.min(s.x);
        hi = hi.max(s.x);
    }
    if sw <= 0.0 || !sw.is_finite() {
        // Only padding: the static prior.
        (sw, swx) = (1.0 / pad_var, 1.0 / pad_var);
    }
    let mu = swx / sw;
    if !lo.is_finite() {
        (lo, hi) = (mu, mu);
    }
    let mut s = Vect::zeros();
    let mut p = Mat::zeros();
    s[0] = 1.0;
    for i in 1..=n {
        p[(i, i)] = q;
        s[n + i] = mu;
        p[(n + i, n + i)] = q + 1.0 / sw;
    }
    for slot in window {
        predict(params, mu, q, &mut s, &mut p, d);
        update(&mut s, &mut p, d, h, slot.x, slot_var(slot));
    }
    let p_updated = p;
    predict(params, mu, q, &mut s, &mut p, d);
    let mut x_hat = s[h];
    if !x_hat.is_finite() {
        x_hat = mu;
    }
    // A fitted model may extrapolate; never beyond a factor 4 of what was seen.
    let x_hat = x_hat.clamp(0.25 * lo, 4.0 * hi);
    let var = p[(h, h)] + r_base + 1.0 / sw;
    Filtered {
        x_hat,
        var: if var.is_finite() {
            var.max(0.0)
        } else {
            pad_var
        },
        p: p_updated,
    }
}

/// EKF prediction, O(d²): `F` is a shift with one dense last row.
fn predict(params: &Params, mu: f64, q: f64, s: &mut Vect, p: &mut Mat, d: usize) {
    let n = params.n;
    let h = 2 * n;
    let xi = |s: &Vect, i: usize| s[n + 1 - i]; // ξ(k+1-i), lag i in 1..=n
    let xx = |s: &Vect, i: usize| s[2 * n + 1 - i]; // x(k+1-i)
                                                    // New x and the Jacobian of the last row at the current estimate.
    let mut j = Vect::zeros();
    let mut g = mu;
    for i in 1..=n {
        let mut psi = params.b[i - 1];
        for z in 1..=n {
            psi += params.c[i - 1][z - 1] * (xx(s, z) - mu);
        }
        g += psi * xi(s, i) - params.a[i - 1] * (xx(s, i) - mu);
        j[n + 1 - i] = psi;
        let mut dz = -params.a[i - 1];
        for r in 1..=n {
            dz += params.c[r - 1][i - 1] * xi(s, r);
        }
        j[2 * n + 1 - i] = dz;
    }
    if !g.is_finite() {
        g = mu;
    }
    // Source row of each shifted state entry; NONE for the new ξ (zero row)
    // and for the dense last row.
    const NONE: usize = usize::MAX;
    let mut src = [NONE; MAX_D];
    for (r, sr) in src.iter_mut().enumerate().take(d) {
        if r == 0 {
            *sr = 0;
        } else if r < n || (r > n && r < h) {
            *sr = r + 1;
        }
    }
    let mut pj = Vect::zeros();
    for a in 0..d {
        let mut acc = 0.0;
        for b in 0..d {
            acc += p[(a, b)] * j[b];
        }
        pj[a] = acc;
    }
    let jpj: f64 = (0..d).map(|a| j[a] * pj[a]).sum();
    let mut np = Mat::zeros();
    for r in 0..d {
        let a = src[r];
        if a == NONE {
            continue;
        }
        for c in r..d {
            let b = src[c];
            if b != NONE {
                np[(r, c)] = p[(a, b)];
                np[(c, r)] = p[(a, b)];
            }
        }
        np[(r, h)] = pj[a];
        np[(h, r)] = pj[a];
    }
    np[(h, h)] = jpj;
    // Process noise: the innovation enters the newest ξ and the newest x.
    np[(n, n)] += q;
    np[(n, h)] += q;
    np[(h, n)] += q;
    np[(h, h)] += q;
    let mut ns = Vect::zeros();
    for r in 0..d {
        if src[r] != NONE {
            ns[r] = s[src[r]];
        }
    }
    ns[h] = g;
    *s = ns;
    *p = np;
}

/// Measurement update of the newest x, Joseph form `(I−KH)P(I−KH)ᵀ + K R Kᵀ`
/// computed in O(d²) (H selects entry `h`), then symmetrised.
fn update(s: &mut Vect, p: &mut Mat, d: usize, h: usize, y: f64, r: f64) {
    let sv = p[(h, h)] + r;
    if !(sv.is_finite() && sv > 0.0) {
        return;
    }
    let mut k = Vect::zeros();
    for i in 0..d {
        k[i] = p[(i, h)] / sv;
    }
    let nu = y - s[h];
    for i in 0..d {
        s[i] += k[i] * nu;
    }
    // A = I − K eₕᵀ: (A P Aᵀ)ᵢⱼ = Pᵢⱼ − Kᵢ Pₕⱼ − (Pᵢₕ − Kᵢ Pₕₕ) Kⱼ, plus R Kᵢ Kⱼ;
    // one pass over the upper triangle, mirrored (symmetric by construction).
    let php: Vect = Vect::from_fn(|j, _| if j < d { p[(h, j)] } else { 0.0 });
    let phh = p[(h, h)];
    for i in 0..d {
        let aph = php[i] - k[i] * phh;
        for jj in i..d {
            let v = p[(i, jj)] - k[i] * php[jj] - aph * k[jj] + r * k[i] * k[jj];
            p[(i, jj)] = v;
            p[(jj, i)] = v;
        }
        if p[(i, i)] < 0.0 {
            p[(i, i)] = 0.0;
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Stored {
    t: MissionTime,
    robot: u32,
    seq: u64,
    /// Travel time normalised by `static`.
    x: f64,
    /// One-step prediction residual when it arrived.
    xi: f64,
}

#[derive(Debug, Clone, Copy)]
struct Cached {
    x_hat: f64,
    var: f64,
    newest: MissionTime,
}

#[derive(Debug, Clone, Default)]
struct EdgeHistory {
    /// Sorted by (t, robot, seq).
    obs: Vec<Stored>,
    cache: Option<Cached>,
}

/// Running ridge least squares over the pooled history.
#[derive(Debug, Clone)]
struct Fit {
    ata: DMatrix<f64>,
    aty: DVector<f64>,
    yy: f64,
    weight: f64,
    since_refit: usize,
    resid_var: Option<f64>,
}

pub(crate) struct BilinearEstimator {
    common: Common,
    n: usize,
    edges: Vec<EdgeHistory>,
    params: Params,
    fit: Fit,
    /// Exponentially weighted mean of `log X_me − log X_r` and its sample count, per robot.
    ratios: Vec<(f64, u32)>,
    /// Running mean of squared one-step residuals: the variance of `ξ`.
    xi_var: f64,
    xi_count: f64,
}

impl BilinearEstimator {
    pub(crate) fn new(common: Common) -> Self {
        let n = common.cfg.regression.clamp(1, MAX_N);
        let p = Params::count(n);
        let edges = vec![EdgeHistory::default(); common.priors.len()];
        BilinearEstimator {
            common,
            n,
            edges,
            params: Params::zero(n),
            fit: Fit {
                ata: DMatrix::zeros(p, p),
                aty: DVector::zeros(p),
                yy: 0.0,
                weight: 0.0,
                since_refit: 0,
                resid_var: None,
            },
            ratios: Vec::new(),
            xi_var: XI_VAR0,
            xi_count: 0.0,
        }
    }

    /// Factor turning robot `r`'s normalised value into ours, and the extra
    /// variance of the value when that factor is unknown.
    fn rescale(&self, r: u32, x: f64) -> (f64, f64) {
        if r == ME {
            return (x, 0.0);
        }
        match self.ratios.get(r as usize) {
            Some(&(m, c)) if c > 0 => (x * m.exp(), 0.0),
            _ => (x, (self.common.cfg.robot_sd * x).powi(2)),
        }
    }

    /// The window (first n slots, oldest first) of observations `obs`
    /// (sorted, all usable), and the start time of the newest one.
    fn window(&self, obs: &[Stored]) -> ([Slot; MAX_N], Option<MissionTime>) {
        let n = self.n;
        let take = obs.len().min(n);
        let mut w = [Slot {
            x: 1.0,
            extra_var: 0.0,
            pad: true,
        }; MAX_N];
        for (slot, o) in w[n - take..n].iter_mut().zip(&obs[obs.len() - take..]) {
            let (x, extra_var) = self.rescale(o.robot, o.x);
            *slot = Slot {
                x,
                extra_var,
                pad: false,
            };
        }
        (w, obs.last().map(|o| o.t))
    }

    fn r_base(&self, window: &[Slot]) -> f64 {
        let floor = 1e-6;
        if let Some(r) = self.fit.resid_var {
            return r.max(floor);
        }
        let (sum, count) = window
            .iter()
            .filter(|s| !s.pad)
            .fold((0.0, 0.0), |(s, c), w| (s + w.x, c + 1.0));
        let m = if count > 0.0 { sum / count } else { 1.0 };
        (self.common.cfg.noise_sd * m).powi(2).max(floor)
    }

    /// Filtered prediction from the observations `obs` (None if empty).
    fn predict_from(&self, obs: &[Stored]) -> Option<Cached> {
        let (window, newest) = self.window(obs);
        let newest = newest?;
        let window = &window[..self.n];
        let pad_var = self.common.cfg.prior_rel_sd.powi(2);
        let f = run_filter(
            &self.params,
            window,
            self.r_base(window),
            self.xi_var,
            pad_var,
        );
        Some(Cached {
            x_hat: f.x_hat,
            var: f.var,
            newest,
        })
    }

    fn answer(&self, edge: EdgeIdx, c: Cached, now: MissionTime) -> Estimate {
        let prior = self.common.priors[edge as usize];
        let age = secs(now.saturating_sub(c.newest));
        let log_var = c.var / (c.x_hat * c.x_hat) + self.common.age_log_var(age);
        self.common.relative(c.x_hat * prior, log_var)
    }

    fn learn_ratio(&mut self, r: u32, sample: f64) {
        if self.ratios.len() <= r as usize {
            self.ratios.resize(r as usize + 1, (0.0, 0));
        }
        let (m, c) = &mut self.ratios[r as usize];
        *c = c.saturating_add(1);
        let gain = (1.0 / *c as f64).max(0.1);
        *m += gain * (sample - *m);
    }

    /// Adds one regression sample: the observation at `pos` of `edge`, with
    /// its `n` predecessors.
    fn add_sample(&mut self, edge: usize, pos: usize) {
        let n = self.n;
        if pos < n {
            return;
        }
        let obs = &self.edges[edge].obs;
        let prev: Vec<(f64, f64)> = (1..=n)
            .map(|lag| {
                let o = obs[pos - lag];
                (self.rescale(o.robot, o.x).0, o.xi)
            })
            .collect();
        let target_obs = obs[pos];
        let m = prev.iter().map(|p| p.0).sum::<f64>() / n as f64;
        let y = self.rescale(target_obs.robot, target_obs.x).0 - m;
        let p = Params::count(n);
        let mut phi = DVector::zeros(p);
        for i in 0..n {
            phi[i] = prev[i].1;
            phi[n + i] = -(prev[i].0 - m);
            for z in 0..n {
                phi[2 * n + i * n + z] = prev[i].1 * (prev[z].0 - m);
            }
        }
        if !(y.is_finite() && phi.iter().all(|v| v.is_finite())) {
            return;
        }
        let f = &mut self.fit;
        f.ata *= FORGET;
        f.aty *= FORGET;
        f.yy = f.yy * FORGET + y * y;
        f.weight = f.weight * FORGET + 1.0;
        f.ata.ger(1.0, &phi, &phi, 1.0);
        f.aty.axpy(y, &phi, 1.0);
        f.since_refit += 1;
        if f.since_refit >= self.common.cfg.refit_every && f.weight >= 3.0 * p as f64 {
            f.since_refit = 0;
            self.refit();
        }
    }

    /// Ridge solve of the running normal equations.
    fn refit(&mut self) {
        let f = &self.fit;
        let p = f.ata.nrows();
        let mut a = f.ata.clone();
        for j in 0..p {
            a[(j, j)] += self.common.cfg.ridge * f.ata[(j, j)] + 1e-9 * f.weight;
        }
        let Some(chol) = a.cholesky() else { return };
        let theta = chol.solve(&f.aty);
        if theta.iter().any(|v| !v.is_finite()) {
            return;
        }
        let params = Params::from_fit(self.n, &theta);
        // Residual variance of the clipped fit: yy − 2θᵀb + θᵀAθ.
        let mut th = DVector::zeros(p);
        for i in 0..self.n {
            th[i] = params.b[i];
            th[self.n + i] = params.a[i];
            for z in 0..self.n {
                th[2 * self.n + i * self.n + z] = params.c[i][z];
            }
        }
        let sse = f.yy - 2.0 * th.dot(&f.aty) + th.dot(&(&f.ata * &th));
        let resid = sse / f.weight;
        if resid.is_finite() && resid >= 0.0 {
            self.fit.resid_var = Some(resid);
            self.params = params;
            // New parameters change every edge's prediction.
            self.edges.iter_mut().for_each(|e| e.cache = None);
        }
    }

    #[cfg(test)]
    pub(crate) fn params(&self) -> Params {
        self.params
    }
}

impl Estimator for BilinearEstimator {
    fn kind(&self) -> EstimatorKind {
        EstimatorKind::Bilinear
    }

    fn observe(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>) {
        let e = edge as usize;
        if !usable(&obs) || e >= self.edges.len() {
            return;
        }
        let r = self.common.robots.intern(obs.robot);
        let hist = &self.edges[e];
        if hist.obs.iter().any(|o| o.robot == r && o.seq == obs.seq) {
            return;
        }
        let x = obs.driving_s() / self.common.priors[e];
        let key = (obs.started_at, r, obs.seq);
        let pos = hist.obs.partition_point(|o| (o.t, o.robot, o.seq) < key);

        // Robot factor ratios from near-simultaneous traversals of this edge.
        let window_ns = (self.common.cfg.ratio_window_s * 1e9) as u64;
        let mut samples = Vec::new();
        for o in &hist.obs {
            if o.t.abs_diff(obs.started_at) > window_ns || o.robot == r {
                continue;
            }
            if r == ME {
                samples.push((o.robot, x.ln() - o.x.ln()));
            } else if o.robot == ME {
                samples.push((r, o.x.ln() - x.ln()));
            }
        }
        for (peer, s) in samples {
            self.learn_ratio(peer, s);
        }

        // ξ: the one-step residual of what the filter predicted before this arrived.
        let before = &self.edges[e].obs[..pos];
        let xi = match self.predict_from(before) {
            Some(c) => {
                let resid = self.rescale(r, x).0 - c.x_hat;
                if resid.is_finite() {
                    self.xi_count += 1.0;
                    let gain = (1.0 / self.xi_count).max(0.02);
                    self.xi_var = (self.xi_var + gain * (resid * resid - self.xi_var)).max(1e-8);
                    resid
                } else {
                    0.0
                }
            }
            None => 0.0,
        };

        let hist = &mut self.edges[e];
        hist.obs.insert(
            pos,
            Stored {
                t: obs.started_at,
                robot: r,
                seq: obs.seq,
                x,
                xi,
            },
        );
        hist.cache = None;
        let mut pos = pos;
        if hist.obs.len() > KEEP_PER_EDGE {
            hist.obs.remove(0);
            if pos == 0 {
                return;
            }
            pos -= 1;
        }
        self.add_sample(e, pos);
    }

    fn estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Estimate {
        let e = edge as usize;
        let Some(hist) = self.edges.get(e) else {
            return self.common.prior(edge);
        };
        let Some(newest) = hist.obs.last() else {
            return self.common.prior(edge);
        };
        if newest.t <= now {
            let c = match hist.cache {
                Some(c) => c,
                None => {
                    let Some(c) = self.predict_from(&hist.obs) else {
                        return self.common.prior(edge);
                    };
                    self.edges[e].cache = Some(c);
                    c
                }
            };
            return self.answer(edge, c, now);
        }
        // A query in the past of this edge's newest observation: filter afresh.
        let upto = hist.obs.partition_point(|o| o.t <= now);
        match self.predict_from(&hist.obs[..upto]) {
            Some(c) => self.answer(edge, c, now),
            None => self.common.prior(edge),
        }
    }

    /// Not pure: an edge's prediction is cached when it is first asked,
    /// with the robots' speed ratios of that moment, and kept until the
    /// edge or the fitted parameters change; so an answer depends on when
    /// the edge was first asked. The paper's method as it was measured:
    /// kept, and planned per relaxation.
    fn estimates_are_pure(&self) -> bool {
        false
    }

    fn prior(&self, edge: EdgeIdx) -> Estimate {
        self.common.prior(edge)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use proptest::prelude::*;

    use super::*;
    use crate::{synthetic, EstimatorConfig};

    fn slots(xs: &[f64], n: usize) -> Vec<Slot> {
        let mut w = vec![
            Slot {
                x: 1.0,
                extra_var: 0.0,
                pad: true
            };
            n.saturating_sub(xs.len())
        ];
        w.extend(xs.iter().map(|&x| Slot {
            x,
            extra_var: 0.0,
            pad: false,
        }));
        w
    }

    /// Symmetric and positive semi-definite on its active d × d block.
    fn assert_psd(p: &Mat, d: usize) {
        let m = DMatrix::from_fn(d, d, |i, j| p[(i, j)]);
        let asym = (&m - m.transpose()).abs().max();
        assert!(asym < 1e-12, "asymmetry {asym}");
        let scale = m.abs().max().max(1e-12);
        let min_eig = m.symmetric_eigen().eigenvalues.min();
        assert!(
            min_eig >= -1e-9 * scale,
            "min eigenvalue {min_eig} (scale {scale})"
        );
    }

    #[test]
    fn constant_window_predicts_the_constant() {
        for n in 4..=7 {
            let f = run_filter(&Params::zero(n), &slots(&vec![2.0; n], n), 1e-4, 1e-4, 0.25);
            assert!((f.x_hat - 2.0).abs() < 1e-9, "{}", f.x_hat);
            assert!(f.var > 0.0 && f.var < 0.01);
            assert_psd(&f.p, 2 * n + 1);
        }
    }

    #[test]
    fn two_observations_do_not_blow_up() {
        for n in 4..=7 {
            let f = run_filter(&Params::zero(n), &slots(&[1.5, 1.7], n), 1e-4, 1e-3, 0.25);
            assert!((f.x_hat - 1.6).abs() < 0.01, "{}", f.x_hat);
            assert!(f.var.is_finite() && f.var > 0.0);
            assert_psd(&f.p, 2 * n + 1);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn covariance_stays_symmetric_psd(
            n in 4usize..=7,
            xs in proptest::collection::vec(0.01f64..50.0, 0..8),
            theta in proptest::collection::vec(-3.0f64..3.0, 63),
            r in 1e-8f64..1.0, q in 1e-8f64..1.0,
        ) {
            let params = Params::from_fit(n, &DVector::from_vec(theta[..Params::count(n)].to_vec()));
            let xs = &xs[..xs.len().min(n)];
            let f = run_filter(&params, &slots(xs, n), r, q, 0.25);
            prop_assert!(f.x_hat.is_finite() && f.x_hat >= 0.0);
            prop_assert!(f.var.is_finite() && f.var >= 0.0);
            assert_psd(&f.p, 2 * n + 1);
        }
    }

    fn estimator(n: usize, map: &Arc<ontology::Map>) -> BilinearEstimator {
        let cfg = EstimatorConfig {
            kind: crate::EstimatorKind::Bilinear,
            regression: n,
            ..Default::default()
        };
        BilinearEstimator::new(Common::new(&cfg, map, "r1"))
    }

    fn feed(e: &mut BilinearEstimator, edge: EdgeIdx, seq: u64, t_s: u64, tt: f64) {
        let o = ontology::Observation {
            robot: "r1".into(),
            seq,
            origin: "a".into(),
            dest: "b".into(),
            started_at: t_s * 1_000_000_000,
            finished_at: t_s * 1_000_000_000 + 1,
            travel_time_s: tt,
            held_s: 0.0,
        };
        e.observe(edge, o.view());
    }

    #[test]
    fn degenerate_constant_history_fits_to_something_finite() {
        let map = Arc::new(synthetic::grid_map(3, 3, 5.0).unwrap());
        for n in [4, 7] {
            let mut e = estimator(n, &map);
            let prior = e.common.priors[0];
            for i in 0..600u64 {
                let tt = 2.0 * e.common.priors[(i % 4) as usize];
                feed(&mut e, (i % 4) as EdgeIdx, i + 1, i * 60, tt);
            }
            let p = e.params();
            assert!(p
                .a
                .iter()
                .chain(&p.b)
                .chain(p.c.iter().flatten())
                .all(|v| v.is_finite()));
            let got = e.estimate(0, 600 * 60 * 1_000_000_000);
            assert!((got.mean - 2.0 * prior).abs() < 0.02 * prior, "{got:?}");
        }
    }

    #[test]
    fn an_ar_series_gets_fitted_and_the_cache_is_used() {
        let map = Arc::new(synthetic::grid_map(3, 3, 5.0).unwrap());
        let mut e = estimator(4, &map);
        let mut rng = synthetic::Rng::new(5);
        let mut x = [1.5f64; 4];
        for i in 0..800u64 {
            let edge = (i % 4) as usize;
            // Each edge an AR(1) around 1.5 with a strong negative lag-1 coefficient.
            x[edge] = 1.5 - 0.6 * (x[edge] - 1.5) + 0.05 * rng.normal();
            let tt = x[edge] * e.common.priors[edge];
            feed(&mut e, edge as EdgeIdx, i + 1, i * 30, tt);
        }
        let p = e.params();
        assert!(
            p.a[0] > 0.2,
            "a_1 = {} (the model's sign: x(k) + a_1 x(k-1) = ...)",
            p.a[0]
        );
        let now = 800 * 30 * 1_000_000_000;
        let first = e.estimate(1, now);
        assert!(e.edges[1].cache.is_some());
        let later = e.estimate(1, now + 600 * 1_000_000_000);
        assert_eq!(first.mean, later.mean);
        assert!(later.variance > first.variance);
    }
}
