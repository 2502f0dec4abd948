//! What every estimator shares: the static prior per edge, robot-id interning,
//! time conversion and the sanitising of what goes out.

use std::collections::BTreeSet;

use ontology::FastHashMap as HashMap;

use ontology::{EdgeIdx, Map, MissionTime, ObservationRef, NS_PER_S};

use crate::{Estimate, EstimatorConfig};

/// Mean returned for an edge index outside the map.
const OUT_OF_MAP_MEAN: f64 = 1.0;
/// Smallest and largest mean ever returned (seconds): keeps `exp` of a wild
/// log-factor finite and positive.
pub(crate) const MIN_MEAN: f64 = 1e-6;
pub(crate) const MAX_MEAN: f64 = 1e9;
/// Largest relative (log-space) variance ever reported.
pub(crate) const MAX_LOG_VAR: f64 = 4.0;

/// Mission time in seconds.
pub(crate) fn secs(t: MissionTime) -> f64 {
    t as f64 / NS_PER_S as f64
}

/// A travel time fit to feed a filter (observe is documented to ignore
/// others): filters learn from the time the robot drove ([`ObservationRef::driving_s`]).
pub(crate) fn usable(obs: &ObservationRef<'_>) -> bool {
    let d = obs.driving_s();
    d.is_finite() && d > 0.0
}

/// Interns robot ids into dense indices; the owner is always 0.
#[derive(Debug, Clone)]
pub(crate) struct RobotIds {
    index: HashMap<String, u32>,
}

impl RobotIds {
    fn new(me: &str) -> Self {
        let mut index = HashMap::default();
        index.insert(me.to_string(), 0);
        RobotIds { index }
    }

    pub(crate) fn intern(&mut self, id: &str) -> u32 {
        if let Some(&i) = self.index.get(id) {
            return i;
        }
        let i = self.index.len() as u32;
        self.index.insert(id.to_string(), i);
        i
    }
}

/// Index of the owning robot in [`RobotIds`].
pub(crate) const ME: u32 = 0;

#[derive(Debug, Clone)]
pub(crate) struct Common {
    pub cfg: EstimatorConfig,
    /// Static prior mean per edge, seconds.
    pub priors: Vec<f64>,
    pub robots: RobotIds,
}

impl Common {
    pub(crate) fn new(cfg: &EstimatorConfig, map: &Map, me: &str) -> Self {
        let priors = map
            .edges()
            .iter()
            .map(|e| {
                let v = e.speed_limit.map_or(cfg.v0, |s| s.min(cfg.v0));
                clamp_mean(e.length / v)
            })
            .collect();
        Common {
            cfg: cfg.clone(),
            priors,
            robots: RobotIds::new(me),
        }
    }

    pub(crate) fn prior_mean(&self, edge: EdgeIdx) -> Option<f64> {
        self.priors.get(edge as usize).copied()
    }

    /// The static prior with its large variance.
    pub(crate) fn prior(&self, edge: EdgeIdx) -> Estimate {
        match self.prior_mean(edge) {
            Some(m) => self.relative(m, self.cfg.prior_rel_sd.powi(2)),
            None => Estimate {
                mean: OUT_OF_MAP_MEAN,
                variance: OUT_OF_MAP_MEAN * MAX_LOG_VAR,
            },
        }
    }

    /// An estimate with mean `mean` and relative (log-space) variance `log_var`,
    /// sanitised: finite, mean in [MIN_MEAN, MAX_MEAN], variance >= 0.
    pub(crate) fn relative(&self, mean: f64, log_var: f64) -> Estimate {
        let mean = clamp_mean(mean);
        let lv = if log_var.is_finite() {
            log_var.clamp(0.0, MAX_LOG_VAR)
        } else {
            MAX_LOG_VAR
        };
        // Log-normal variance around the reported mean.
        let variance = mean * mean * lv.exp_m1();
        Estimate {
            mean,
            variance: if variance.is_finite() {
                variance
            } else {
                f64::MAX / 4.0
            },
        }
    }

    /// Relative variance an OU floor factor gains over `age_s` seconds.
    pub(crate) fn age_log_var(&self, age_s: f64) -> f64 {
        let age = age_s.max(0.0);
        2.0 * self.cfg.edge_sd.powi(2) * (-(-age / self.cfg.fleet_reversion_s).exp_m1())
    }
}

pub(crate) fn clamp_mean(m: f64) -> f64 {
    if m.is_nan() {
        OUT_OF_MAP_MEAN
    } else {
        m.clamp(MIN_MEAN, MAX_MEAN)
    }
}

/// The `(seq)` numbers seen from one robot: everything up to a watermark,
/// plus the out-of-order ones above it. Sequence numbers mostly arrive in
/// order, so a check is a comparison and memory stays small.
#[derive(Debug, Clone, Default)]
pub(crate) struct SeqSeen {
    /// Every seq in `1..=upto` has been seen.
    upto: u64,
    above: BTreeSet<u64>,
}

impl SeqSeen {
    /// Records `seq`; false if it had been seen already.
    pub(crate) fn insert(&mut self, seq: u64) -> bool {
        if seq <= self.upto {
            return false;
        }
        if seq == self.upto + 1 {
            self.upto = seq;
            while self.above.first() == Some(&(self.upto + 1)) {
                self.above.pop_first();
                self.upto += 1;
            }
            return true;
        }
        self.above.insert(seq)
    }
}
