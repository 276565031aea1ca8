//! HG-DAgger: the expert decides when to take over.

use serde::{Deserialize, Serialize};

use super::{discrepancy, AggregationPolicy, Controller, Decision, GateInput};
use crate::error::{check_non_negative, check_positive};
use crate::rng::UailRng;
use crate::{Error, Result};

/// Parameters of [`HgDagger`]: a model of when a human expert intervenes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HgDaggerConfig {
    /// The expert takes over when `‖π(s) − π*(s)‖₂ > takeover_margin`.
    pub takeover_margin: f64,
    /// ... and hands back once `‖π(s) − π*(s)‖₂ <= handback_margin` (at most
    /// `takeover_margin`) ...
    pub handback_margin: f64,
    /// ... for this many consecutive frames (the expert's "recovered").
    pub handback_frames: usize,
}

impl Default for HgDaggerConfig {
    /// This crate's defaults (the paper's human gate has no numbers): take over
    /// beyond 0.3, hand back after 3 frames within 0.1.
    fn default() -> Self {
        HgDaggerConfig {
            takeover_margin: 0.3,
            handback_margin: 0.1,
            handback_frames: 3,
        }
    }
}

impl HgDaggerConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_non_negative("takeover_margin", self.takeover_margin)?;
        check_non_negative("handback_margin", self.handback_margin)?;
        if self.handback_margin > self.takeover_margin {
            return Err(Error::invalid(
                "handback_margin",
                self.handback_margin,
                "must not exceed takeover_margin",
            ));
        }
        check_positive("handback_frames", self.handback_frames)
    }
}

/// HG-DAgger (Kelly, Sidrane, Driggs-Campbell & Kochenderfer, ICRA 2019):
/// human-gated DAgger.
///
/// **Gating rule**: the agent drives until its action deviates from the
/// expert's by more than `takeover_margin` (Euclidean norm), the expert's
/// judgement of "unsafe"; the expert then drives until the agent's action has
/// stayed within `handback_margin` of the expert's for `handback_frames`
/// consecutive frames, and hands back. Only frames the expert drove are
/// labelled. Each episode starts under agent control. The human is modelled
/// by these margins; a real human gate is a [`crate::expert::Expert`] plus a
/// custom gate.
///
/// ```
/// use uail::aggregation::{AggregationPolicy, Controller, GateInput, HgDagger, HgDaggerConfig};
/// use uail::env::Observation;
///
/// let mut gate = HgDagger::new(HgDaggerConfig::default())?;
/// let obs = Observation::default();
/// let input = GateInput {
///     round: 0, episode_step: 0, observation: &obs,
///     agent_action: &[0.9], expert_action: &[0.0], // far apart: the expert takes over
///     uncertainty: None, previous: None,
/// };
/// let d = gate.decide(&input, &mut uail::rng::rng_from_seed(0))?;
/// assert_eq!((d.controller, d.label), (Controller::Expert, true));
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct HgDagger {
    config: HgDaggerConfig,
    expert_in_control: bool,
    recovered_for: usize,
}

impl HgDagger {
    /// An HG-DAgger gate.
    pub fn new(config: HgDaggerConfig) -> Result<Self> {
        config.validate()?;
        Ok(HgDagger {
            config,
            expert_in_control: false,
            recovered_for: 0,
        })
    }
}

impl AggregationPolicy for HgDagger {
    fn name(&self) -> &str {
        "hg-dagger"
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.expert_in_control = false;
        self.recovered_for = 0;
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let gap = discrepancy(input.agent_action, input.expert_action).sqrt();
        if self.expert_in_control {
            if gap <= self.config.handback_margin {
                self.recovered_for += 1;
            } else {
                self.recovered_for = 0;
            }
            if self.recovered_for >= self.config.handback_frames {
                self.expert_in_control = false;
                self.recovered_for = 0;
            }
        } else if gap > self.config.takeover_margin {
            self.expert_in_control = true;
            self.recovered_for = 0;
        }
        let controller = if self.expert_in_control {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller).with_label(self.expert_in_control))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Observation;
    use crate::rng::rng_from_seed;

    #[test]
    fn takes_over_on_a_large_gap_and_hands_back_after_recovery() {
        let mut gate = HgDagger::new(HgDaggerConfig {
            takeover_margin: 0.3,
            handback_margin: 0.1,
            handback_frames: 2,
        })
        .unwrap();
        let obs = Observation::default();
        let mut rng = rng_from_seed(0);
        let mut step = |agent: f32| {
            let input = GateInput {
                round: 0,
                episode_step: 0,
                observation: &obs,
                agent_action: &[agent],
                expert_action: &[0.0],
                uncertainty: None,
                previous: None,
            };
            let d = gate.decide(&input, &mut rng).unwrap();
            assert_eq!(d.label, d.controller == Controller::Expert);
            d.controller
        };
        use Controller::{Agent, Expert};
        let seq: Vec<_> = [0.2, 0.5, 0.2, 0.05, 0.2, 0.05, 0.05, 0.2]
            .into_iter()
            .map(&mut step)
            .collect();
        assert_eq!(
            seq,
            [Agent, Expert, Expert, Expert, Expert, Expert, Agent, Agent]
        );
    }

    #[test]
    fn bad_parameters_name_the_field() {
        for (config, field) in [
            (
                HgDaggerConfig {
                    takeover_margin: -1.0,
                    ..Default::default()
                },
                "takeover_margin",
            ),
            (
                HgDaggerConfig {
                    handback_margin: 0.5,
                    ..Default::default()
                },
                "handback_margin",
            ),
            (
                HgDaggerConfig {
                    handback_frames: 0,
                    ..Default::default()
                },
                "handback_frames",
            ),
        ] {
            match HgDagger::new(config) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
