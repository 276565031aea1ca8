//! Test beds: the environment, expert, learner and estimator a gate is checked on.

use serde::{Deserialize, Serialize};

use crate::env::Environment;
use crate::expert::Expert;
use crate::policy::{Learner, LinearLearner};
use crate::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use crate::uncertainty::{Bootstrap, EstimatorBuilder, SampleVariance, UncertaintyScore};
use crate::{Error, Result};

/// Fresh parts for one run of the loop.
pub struct BedParts<E, X, L, B, S> {
    /// The environment.
    pub env: E,
    /// The expert.
    pub expert: X,
    /// The learner.
    pub learner: L,
    /// The estimator builder, used when the gate [uses uncertainty](crate::aggregation::AggregationPolicy::uses_uncertainty).
    pub estimator: B,
    /// The uncertainty score.
    pub score: S,
}

/// Where the conformance checks run a gate. Implement it to check gates on
/// your own task (the driving simulator, say); [`PointLaneBed`] is the default.
pub trait TestBed {
    /// The environment.
    type Env: Environment;
    /// The expert.
    type Expert: Expert<Self::Env>;
    /// The learner.
    type Learner: Learner;
    /// The estimator builder.
    type Estimator: EstimatorBuilder<<Self::Learner as Learner>::Model>;
    /// The uncertainty score.
    type Score: UncertaintyScore;

    /// Builds fresh parts; called once per recorded run (twice for the
    /// same-seed check), so runs share no state.
    #[allow(clippy::type_complexity)]
    fn build(
        &self,
    ) -> Result<BedParts<Self::Env, Self::Expert, Self::Learner, Self::Estimator, Self::Score>>;
}

/// [`PointLane`] with its expert, a [`LinearLearner`], and a [`Bootstrap`]
/// ensemble of linear learners scored by [`SampleVariance`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointLaneBed {
    /// The environment.
    pub env: PointLaneConfig,
    /// Members of the bootstrap ensemble (>= 2).
    pub ensemble_members: usize,
}

impl Default for PointLaneBed {
    fn default() -> Self {
        PointLaneBed {
            env: PointLaneConfig::default(),
            ensemble_members: 3,
        }
    }
}

impl TestBed for PointLaneBed {
    type Env = PointLane;
    type Expert = PointLaneExpert;
    type Learner = LinearLearner;
    type Estimator = Bootstrap<LinearLearner>;
    type Score = SampleVariance;

    fn build(
        &self,
    ) -> Result<
        BedParts<
            PointLane,
            PointLaneExpert,
            LinearLearner,
            Bootstrap<LinearLearner>,
            SampleVariance,
        >,
    > {
        if self.ensemble_members < 2 {
            return Err(Error::invalid(
                "ensemble_members",
                self.ensemble_members,
                "must be >= 2",
            ));
        }
        Ok(BedParts {
            env: PointLane::new(self.env.clone())?,
            expert: PointLaneExpert::default(),
            learner: LinearLearner::default(),
            estimator: Bootstrap::new(LinearLearner::default(), self.ensemble_members)?,
            score: SampleVariance,
        })
    }
}
