//! EnsembleDAgger: the novice acts only where it agrees with the expert and
//! its ensemble agrees with itself.

use serde::{Deserialize, Serialize};

use super::{discrepancy, AggregationPolicy, Controller, Decision, GateInput};
use crate::error::check_non_negative;
use crate::rng::UailRng;
use crate::{Error, Result};

/// Parameters of [`EnsembleDagger`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnsembleDaggerConfig {
    /// τ: largest tolerated discrepancy `‖π(s) − π*(s)‖₂`.
    pub tau: f64,
    /// χ: largest tolerated doubt, the per-frame uncertainty score (with
    /// [`SampleVariance`](crate::uncertainty::SampleVariance) the ensemble's variance).
    pub chi: f64,
    /// Label every visited frame (EnsembleDAgger, like DAgger, queries the
    /// expert everywhere); `false` labels only the expert's frames.
    pub label_all: bool,
}

impl Default for EnsembleDaggerConfig {
    /// This crate's defaults; the paper's values were not available to us.
    /// χ must suit the estimator's scale: calibrate it on your own data.
    fn default() -> Self {
        EnsembleDaggerConfig {
            tau: 0.1,
            chi: 1e-3,
            label_all: true,
        }
    }
}

impl EnsembleDaggerConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_non_negative("tau", self.tau)?;
        check_non_negative("chi", self.chi)
    }
}

/// EnsembleDAgger (Menda, Driggs-Campbell & Kochenderfer, IROS 2019).
///
/// **Gating rule**: the novice (agent) drives a frame only when both its
/// discrepancy with the expert is at most τ (`‖π(s) − π*(s)‖₂ <= tau`) and
/// its doubt — the uncertainty score of its ensemble — is at most χ;
/// otherwise the expert drives. The decision is taken afresh every frame.
/// Every visited frame is labelled unless `label_all` is off, in which case
/// only expert frames are.
///
/// ```
/// use uail::aggregation::{AggregationConfig, Aggregator, Budget, EnsembleDagger, EnsembleDaggerConfig};
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
/// use uail::policy::LinearLearner;
/// use uail::uncertainty::{Bootstrap, SampleVariance};
///
/// let gate = EnsembleDagger::new(EnsembleDaggerConfig { tau: 0.05, chi: 1e-4, label_all: true })?;
/// let mut a = Aggregator::new(PointLane::new(PointLaneConfig::default())?, PointLaneExpert::default(), LinearLearner::default(), gate)
///     .with_uncertainty(Bootstrap::new(LinearLearner::default(), 5)?, SampleVariance);
/// let mut data = a.demonstrations(Budget::frames(400), 0)?;
/// let out = a.run(&mut data, &AggregationConfig { rounds: 1, budget: Budget::frames(500), ..Default::default() })?;
/// assert_eq!(out.rounds[0].labels, 500); // every frame labelled
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct EnsembleDagger {
    config: EnsembleDaggerConfig,
}

impl EnsembleDagger {
    /// An EnsembleDAgger gate.
    pub fn new(config: EnsembleDaggerConfig) -> Result<Self> {
        config.validate()?;
        Ok(EnsembleDagger { config })
    }
}

impl AggregationPolicy for EnsembleDagger {
    fn name(&self) -> &str {
        "ensemble-dagger"
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(self.clone()))
    }

    fn uses_uncertainty(&self) -> bool {
        true
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let Some(u) = input.uncertainty else {
            return Err(Error::MissingUncertainty {
                gate: self.name().into(),
            });
        };
        let gap = discrepancy(input.agent_action, input.expert_action).sqrt();
        let safe = gap <= self.config.tau && u.score <= self.config.chi;
        let controller = if safe {
            Controller::Agent
        } else {
            Controller::Expert
        };
        Ok(Decision::new(controller).with_label(self.config.label_all || !safe))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aggregation::FrameUncertainty;
    use crate::env::Observation;
    use crate::rng::rng_from_seed;
    use crate::uncertainty::Samples;

    #[test]
    fn both_conditions_must_hold_for_the_novice() {
        let mut gate = EnsembleDagger::new(EnsembleDaggerConfig {
            tau: 0.1,
            chi: 0.5,
            label_all: false,
        })
        .unwrap();
        let obs = Observation::default();
        let samples = Samples::new(1, vec![0.0, 0.0]).unwrap();
        let mut rng = rng_from_seed(0);
        let mut decide = |agent: f32, score: f64| {
            let input = GateInput {
                round: 0,
                episode_step: 0,
                observation: &obs,
                agent_action: &[agent],
                expert_action: &[0.0],
                uncertainty: Some(FrameUncertainty {
                    samples: &samples,
                    score,
                }),
                previous: None,
            };
            let d = gate.decide(&input, &mut rng).unwrap();
            (d.controller, d.label)
        };
        assert_eq!(decide(0.05, 0.1), (Controller::Agent, false));
        assert_eq!(decide(0.2, 0.1), (Controller::Expert, true));
        assert_eq!(decide(0.05, 0.9), (Controller::Expert, true));
        assert!(matches!(
            EnsembleDagger::new(EnsembleDaggerConfig {
                chi: -1.0,
                ..Default::default()
            }),
            Err(Error::InvalidParameter { name: "chi", .. })
        ));
    }
}
