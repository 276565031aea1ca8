//! HG-DAgger: the expert decides when to take over.

use serde::{Deserialize, Serialize};

use super::{discrepancy, AggregationPolicy, Controller, Decision, GateInput};
use crate::error::{check_non_negative, check_positive};
use crate::rng::UailRng;
use crate::uncertainty::Samples;
use crate::{Error, Result};

/// Parameters of [`HgDagger`]: a model of when a human expert intervenes,
/// and how the risk threshold is learned from those interventions.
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
    /// Log the novice ensemble's doubt at every intervention and learn the
    /// risk threshold τ from the log (Kelly et al.); needs an uncertainty
    /// estimator (an ensemble). `false` gates without any estimator and
    /// learns nothing (this crate's rule before issue 17).
    pub learn_threshold: bool,
    /// τ is the mean doubt over this final share of the intervention log
    /// (Kelly et al.: the last 25%, when the novice is closest to its final
    /// form). In (0, 1].
    pub threshold_tail: f64,
}

impl Default for HgDaggerConfig {
    /// Margins: this crate's defaults (the paper's human gate has no numbers):
    /// take over beyond 0.3, hand back after 3 frames within 0.1. The
    /// threshold: learned, from the final 25% of the interventions.
    fn default() -> Self {
        HgDaggerConfig {
            takeover_margin: 0.3,
            handback_margin: 0.1,
            handback_frames: 3,
            learn_threshold: true,
            threshold_tail: 0.25,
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
        check_positive("handback_frames", self.handback_frames)?;
        if !(self.threshold_tail > 0.0 && self.threshold_tail <= 1.0) {
            return Err(Error::invalid(
                "threshold_tail",
                self.threshold_tail,
                "must lie in (0, 1]",
            ));
        }
        Ok(())
    }
}

/// HG-DAgger's *doubt* of an ensemble at one state: `‖diag(C)‖₂`, the
/// Euclidean norm of the per-component variances of the samples (unbiased,
/// divisor `N − 1`; 0 for one sample).
///
/// ```
/// use uail::aggregation::hg_doubt;
/// use uail::uncertainty::Samples;
///
/// // Two members, two components: variances 0.02 and 0 (per component).
/// let s = Samples::new(2, vec![0.0, 0.5, 0.2, 0.5])?;
/// assert!((hg_doubt(&s) - 0.02).abs() < 1e-7);
/// # Ok::<(), uail::Error>(())
/// ```
pub fn hg_doubt(samples: &Samples) -> f64 {
    let n = samples.len();
    if n < 2 {
        return 0.0;
    }
    (0..samples.dim())
        .map(|j| {
            let mean = samples.column(j).map(f64::from).sum::<f64>() / n as f64;
            let var = samples
                .column(j)
                .map(|v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / (n - 1) as f64;
            var * var
        })
        .sum::<f64>()
        .sqrt()
}

/// HG-DAgger (Kelly, Sidrane, Driggs-Campbell & Kochenderfer, ICRA 2019):
/// human-gated DAgger.
///
/// **Gating rule**: the agent drives until its action deviates from the
/// expert's by more than `takeover_margin` (Euclidean norm), the expert's
/// judgement of "unsafe"; the expert then drives until the agent's action has
/// stayed within `handback_margin` of the expert's for `handback_frames`
/// consecutive frames, and hands back (that frame is the agent's). Only
/// frames the expert drove are labelled. Each episode starts under agent
/// control. The human is modelled by these margins; a real human gate is a
/// [`crate::expert::Expert`] plus a custom gate.
///
/// **Risk threshold** (with `learn_threshold`, the default): at every
/// intervention (a frame where the expert takes over) the novice's doubt
/// [`hg_doubt`] — the norm of its ensemble's variance — is appended to the
/// intervention log `I`, kept across rounds; the learned threshold τ
/// ([`risk_threshold`](Self::risk_threshold)) is the mean of the final
/// `threshold_tail` of `I`. τ does not gate collection (the human does); it is
/// HG-DAgger's second output, a risk metric for the trained novice:
/// [`is_risky`](Self::is_risky) says `doubt > τ`.
///
/// ```
/// use uail::aggregation::{AggregationPolicy, Controller, GateInput, HgDagger, HgDaggerConfig};
/// use uail::env::Observation;
///
/// let mut gate = HgDagger::new(HgDaggerConfig { learn_threshold: false, ..Default::default() })?;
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
    interventions: Vec<f64>,
}

impl HgDagger {
    /// An HG-DAgger gate.
    pub fn new(config: HgDaggerConfig) -> Result<Self> {
        config.validate()?;
        Ok(HgDagger {
            config,
            expert_in_control: false,
            recovered_for: 0,
            interventions: Vec::new(),
        })
    }

    /// The intervention log `I`: the novice's doubt at each takeover, oldest first.
    pub fn interventions(&self) -> &[f64] {
        &self.interventions
    }

    /// The learned risk threshold τ: the mean doubt over the final
    /// `threshold_tail` of the intervention log (at least one entry); `None`
    /// before the first logged intervention.
    pub fn risk_threshold(&self) -> Option<f64> {
        let n = self.interventions.len();
        if n == 0 {
            return None;
        }
        let tail = ((self.config.threshold_tail * n as f64).ceil() as usize).clamp(1, n);
        let last = &self.interventions[n - tail..];
        Some(last.iter().sum::<f64>() / tail as f64)
    }

    /// Whether the novice's doubt on `samples` exceeds τ (`None` before τ exists).
    pub fn is_risky(&self, samples: &Samples) -> Option<bool> {
        self.risk_threshold().map(|tau| hg_doubt(samples) > tau)
    }
}

impl AggregationPolicy for HgDagger {
    fn name(&self) -> &str {
        "hg-dagger"
    }

    /// Forks only without a learned threshold: the intervention log it
    /// learns τ from grows across episodes.
    fn fork(&self) -> Option<super::BoxedGate> {
        (!self.config.learn_threshold).then(|| Box::new(self.clone()) as super::BoxedGate)
    }

    fn uses_uncertainty(&self) -> bool {
        self.config.learn_threshold
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.expert_in_control = false;
        self.recovered_for = 0;
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let doubt = match (self.config.learn_threshold, input.uncertainty) {
            (false, _) => None,
            (true, Some(u)) => Some(hg_doubt(u.samples)),
            (true, None) => {
                return Err(Error::MissingUncertainty {
                    gate: self.name().into(),
                })
            }
        };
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
            self.interventions.extend(doubt);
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
            learn_threshold: false,
            ..HgDaggerConfig::default()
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

    /// Issue 17, item 4: τ is learned from the ensemble's doubt at the
    /// expert's interventions: the mean over the final 25% of the log.
    #[test]
    fn risk_threshold_is_learned_from_the_interventions() {
        use crate::aggregation::FrameUncertainty;
        let mut gate = HgDagger::new(HgDaggerConfig {
            handback_frames: 1,
            ..HgDaggerConfig::default()
        })
        .unwrap();
        assert!(gate.uses_uncertainty());
        assert_eq!(gate.risk_threshold(), None);
        let obs = Observation::default();
        let mut rng = rng_from_seed(0);
        let mut logged = Vec::new();
        // Eight interventions; member spread k / 10 at intervention k.
        for k in 1..=8 {
            let spread = k as f32 / 10.0;
            let doubtful = Samples::new(1, vec![-spread, spread]).unwrap();
            let sure = Samples::new(1, vec![0.0, 0.0]).unwrap();
            for (agent, samples) in [(0.0f32, &sure), (0.9, &doubtful), (0.0, &sure)] {
                let input = GateInput {
                    round: 0,
                    episode_step: 0,
                    observation: &obs,
                    agent_action: &[agent],
                    expert_action: &[0.0],
                    uncertainty: Some(FrameUncertainty {
                        samples,
                        score: 0.0,
                    }),
                    previous: None,
                };
                let d = gate.decide(&input, &mut rng).unwrap();
                assert_eq!(d.controller == Controller::Expert, agent > 0.5);
            }
            // Variance of {−s, s} is 2s²: the doubt of one component.
            logged.push(2.0 * f64::from(spread).powi(2));
        }
        assert_eq!(gate.interventions().len(), 8);
        for (got, want) in gate.interventions().iter().zip(&logged) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        // The final 25% of 8 interventions: the last two.
        let tau = (logged[6] + logged[7]) / 2.0;
        assert!((gate.risk_threshold().unwrap() - tau).abs() < 1e-6);
        let calm = Samples::new(1, vec![0.0, 0.1]).unwrap();
        let wild = Samples::new(1, vec![-1.0, 1.0]).unwrap();
        assert_eq!(gate.is_risky(&calm), Some(false));
        assert_eq!(gate.is_risky(&wild), Some(true));
        // Learning needs the ensemble's samples.
        let input = GateInput {
            round: 0,
            episode_step: 0,
            observation: &obs,
            agent_action: &[0.0],
            expert_action: &[0.0],
            uncertainty: None,
            previous: None,
        };
        assert!(matches!(
            gate.decide(&input, &mut rng),
            Err(Error::MissingUncertainty { .. })
        ));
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
            (
                HgDaggerConfig {
                    threshold_tail: 0.0,
                    ..Default::default()
                },
                "threshold_tail",
            ),
        ] {
            match HgDagger::new(config) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
