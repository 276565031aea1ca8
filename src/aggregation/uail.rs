//! UAIL: the paper's uncertainty-gated aggregation.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::{AggregationPolicy, Controller, Decision, GateInput};
use crate::error::{check_non_negative, check_positive};
use crate::rng::UailRng;
use crate::{Error, Result};

/// Parameters of [`Uail`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UailConfig {
    /// Threshold η on the windowed uncertainty (>= 0; `f64::INFINITY` never hands over).
    pub eta: f64,
    /// Window T: the number of most recent per-frame scores summed.
    pub window: usize,
}

impl Default for UailConfig {
    fn default() -> Self {
        UailConfig {
            eta: 1.0,
            window: 5,
        }
    }
}

impl UailConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_non_negative("eta", self.eta)?;
        check_positive("window", self.window)
    }
}

/// UAIL (Cui, Isele, Niekum & Fujimura, ICRA 2019), Algorithm 1.
///
/// **Gating rule**: at every frame the learner's per-frame uncertainty `U_t` is
/// pushed into a window of the last `T` frames of the episode; when the window's
/// sum reaches η (`Σ U ≥ η`) the expert drives, otherwise the agent does. The
/// expert's action is the label of *every* frame. Ties hand over, so η = 0
/// always hands over and η = ∞ never does. The window restarts with each
/// episode.
#[derive(Debug, Clone)]
pub struct Uail {
    config: UailConfig,
    window: VecDeque<f64>,
}

impl Uail {
    /// A UAIL gate.
    pub fn new(config: UailConfig) -> Result<Self> {
        config.validate()?;
        let window = VecDeque::with_capacity(config.window);
        Ok(Uail { config, window })
    }

    /// The configuration.
    pub fn config(&self) -> &UailConfig {
        &self.config
    }

    /// The current windowed sum.
    pub fn windowed(&self) -> f64 {
        self.window.iter().sum()
    }
}

impl AggregationPolicy for Uail {
    fn name(&self) -> &str {
        "uail"
    }

    fn uses_uncertainty(&self) -> bool {
        true
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.window.clear();
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let Some(uncertainty) = input.uncertainty else {
            return Err(Error::MissingUncertainty {
                gate: self.name().into(),
            });
        };
        if self.window.len() == self.config.window {
            self.window.pop_front();
        }
        self.window.push_back(uncertainty.score);
        let controller = if self.windowed() >= self.config.eta {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller))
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
    fn hands_over_when_the_window_sum_reaches_eta() {
        let mut gate = Uail::new(UailConfig {
            eta: 1.0,
            window: 3,
        })
        .unwrap();
        let samples = Samples::new(1, vec![0.0]).unwrap();
        let obs = Observation::default();
        let mut rng = rng_from_seed(0);
        let mut drive = |score| {
            let input = GateInput {
                round: 0,
                episode_step: 0,
                observation: &obs,
                agent_action: &[0.0],
                expert_action: &[0.0],
                uncertainty: Some(FrameUncertainty {
                    samples: &samples,
                    score,
                }),
                previous: None,
            };
            gate.decide(&input, &mut rng).unwrap().controller
        };
        // Window sums: 0.4, 0.8, 1.2, 1.2 - 0.4 + 0 = 0.8.
        assert_eq!(drive(0.4), Controller::Agent);
        assert_eq!(drive(0.4), Controller::Agent);
        assert_eq!(drive(0.4), Controller::Expert);
        assert_eq!(drive(0.0), Controller::Agent);
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let err = Uail::new(UailConfig {
            eta: -1.0,
            window: 5,
        })
        .unwrap_err();
        assert!(matches!(err, Error::InvalidParameter { name: "eta", .. }));
        let err = Uail::new(UailConfig {
            eta: 1.0,
            window: 0,
        })
        .unwrap_err();
        assert!(matches!(
            err,
            Error::InvalidParameter { name: "window", .. }
        ));
    }
}
