//! `last`: the newest observation of the edge, whoever made it (what Nav2's
//! TimeScorer does with its one remembered time), else `static`.

use ontology::{EdgeIdx, MissionTime, ObservationRef};

use crate::common::{secs, usable, Common};
use crate::{Estimate, Estimator, EstimatorKind};

#[derive(Debug, Clone, Copy)]
struct Newest {
    started_at: MissionTime,
    travel_time_s: f64,
}

/// Keeps one observation per edge. Idempotent: a duplicate replaces the
/// newest by itself; an older observation arriving late is ignored.
pub(crate) struct LastEstimator {
    common: Common,
    newest: Vec<Option<Newest>>,
}

impl LastEstimator {
    pub(crate) fn new(common: Common) -> Self {
        let n = common.priors.len();
        LastEstimator {
            common,
            newest: vec![None; n],
        }
    }
}

impl Estimator for LastEstimator {
    fn kind(&self) -> EstimatorKind {
        EstimatorKind::Last
    }

    fn observe(&mut self, edge: EdgeIdx, obs: ObservationRef<'_>) {
        if !usable(&obs) {
            return;
        }
        let Some(slot) = self.newest.get_mut(edge as usize) else {
            return;
        };
        // Ties (same start) keep the larger time so the result does not depend on arrival order.
        let newer = match slot {
            None => true,
            Some(n) => (obs.started_at, obs.driving_s()) > (n.started_at, n.travel_time_s),
        };
        if newer {
            *slot = Some(Newest {
                started_at: obs.started_at,
                // What the floor took: a hold is the pass's own.
                travel_time_s: obs.driving_s(),
            });
        }
    }

    fn estimate(&mut self, edge: EdgeIdx, now: MissionTime) -> Estimate {
        match self.newest.get(edge as usize).copied().flatten() {
            None => self.common.prior(edge),
            Some(n) => {
                let age = secs(now.saturating_sub(n.started_at));
                let lv = self.common.cfg.noise_sd.powi(2) + self.common.age_log_var(age);
                self.common.relative(n.travel_time_s, lv)
            }
        }
    }

    fn prior(&self, edge: EdgeIdx) -> Estimate {
        self.common.prior(edge)
    }
}
