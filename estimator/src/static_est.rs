//! `static`: the distance heuristic `L(e) / min(v0, speed limit)`.

use ontology::{EdgeIdx, MissionTime, ObservationRef};

use crate::common::Common;
use crate::{Estimate, Estimator, EstimatorKind};

/// Ignores every observation; always answers the prior.
pub(crate) struct StaticEstimator {
    common: Common,
}

impl StaticEstimator {
    pub(crate) fn new(common: Common) -> Self {
        StaticEstimator { common }
    }
}

impl Estimator for StaticEstimator {
    fn kind(&self) -> EstimatorKind {
        EstimatorKind::Static
    }
    fn observe(&mut self, _edge: EdgeIdx, _obs: ObservationRef<'_>) {}
    fn estimate(&mut self, edge: EdgeIdx, _now: MissionTime) -> Estimate {
        self.common.prior(edge)
    }
    fn prior(&self, edge: EdgeIdx) -> Estimate {
        self.common.prior(edge)
    }
}
