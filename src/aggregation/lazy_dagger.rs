//! LazyDAgger: SafeDAgger's switch to the expert, a stricter switch back.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::safe_dagger::{classifier_p, fit_safety_classifier, Unsafe};
use super::{
    discrepancy, AggregationPolicy, Controller, Decision, GateInput, HeldOut, LogisticClassifier,
    RoundContext,
};
use crate::error::{check_non_negative, check_probability};
use crate::rng::UailRng;
use crate::{Error, Result};

/// Parameters of [`LazyDagger`], with the defaults of the reference code
/// (ryanhoque/thriftydagger, `lazy()`), except `noise` (see there).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LazyDaggerConfig {
    /// τ_sup: a frame is unsafe when `‖π(s) − π*(s)‖² >= tau_sup · Σ_j range²`
    /// (the reference code's classifier target is "safe ⇔ `<`").
    pub tau_sup: f64,
    /// τ_auto: control returns to the agent when
    /// `‖π(s) − π*(s)‖² < tau_sup · tau_auto · Σ_j range²`.
    pub tau_auto: f64,
    /// Noise injected into the executed expert action while the expert
    /// drives: `a ~ N(a*, noise · range/2 · I)`, clamped to [-1, 1]; `noise`
    /// scales a *covariance* (standard deviation `sqrt(noise · range/2)`), as
    /// the reference code's `cov = noise * act_limit * np.eye(act_dim)`.
    /// Default 0.01 (standard deviation 0.1 for actions in [-1, 1]): the
    /// LazyDAgger paper injects noise during interventions, but its value was
    /// not available to us, and the reference code's signature default and
    /// its runs use 0 (no noise), which remains available.
    pub noise: f64,
    /// `high − low` of each action component (2 for actions in [-1, 1]).
    pub action_range: f64,
    /// The switch to the expert happens when `P(unsafe) > threshold`.
    pub threshold: f64,
    /// L2 penalty of the safety classifier.
    pub alpha: f64,
    /// Who drives the frame on which control returns to the agent.
    pub switch_back: SwitchBackFrame,
}

impl Default for LazyDaggerConfig {
    fn default() -> Self {
        LazyDaggerConfig {
            tau_sup: 0.008,
            tau_auto: 0.25,
            noise: 0.01,
            action_range: 2.0,
            threshold: 0.5,
            alpha: 1e-3,
            switch_back: SwitchBackFrame::Expert,
        }
    }
}

/// Who drives the frame on which a hysteretic gate (LazyDAgger,
/// ThriftyDAgger) decides to return control to the agent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchBackFrame {
    /// The expert executes (clean, without noise) and labels that frame; the
    /// agent drives from the next one, as in the reference code (the default).
    #[default]
    Expert,
    /// The agent drives that frame already, unlabelled (this crate's rule
    /// before issue 17: the decision reads the agent's action of that frame).
    Agent,
}

impl LazyDaggerConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("tau_sup", self.tau_sup),
            ("tau_auto", self.tau_auto),
            ("noise", self.noise),
        ] {
            check_non_negative(name, v)?;
            if !v.is_finite() {
                return Err(Error::invalid(name, v, "must be finite"));
            }
        }
        if !(self.action_range > 0.0 && self.action_range.is_finite()) {
            return Err(Error::invalid(
                "action_range",
                self.action_range,
                "must be finite and > 0",
            ));
        }
        check_probability("threshold", self.threshold)?;
        check_non_negative("alpha", self.alpha)
    }

    /// The noise's standard deviation per action component.
    fn noise_sd(&self) -> f64 {
        (self.noise * self.action_range / 2.0).sqrt()
    }

    fn scale(&self, dim: usize) -> f64 {
        dim as f64 * self.action_range * self.action_range
    }
}

/// LazyDAgger (Hoque, Balakrishna, Putterman, Luo, Brown, Seita, Thananjeyan,
/// Novoseller & Goldberg, CASE 2021).
///
/// **Gating rule**: under agent control, the expert takes over when the
/// SafeDAgger-style safety classifier (fitted in `prepare_round` on the
/// [`HeldOut`] data to predict `‖π(s) − π*(s)‖² >= τ_sup · Σ range²`) says
/// `P(unsafe) > threshold`. Under expert control, control returns to the agent
/// only when the *actual* discrepancy falls below the stricter
/// `τ_sup · τ_auto · Σ range²` (hysteresis: fewer context switches than
/// SafeDAgger); that last frame is still the expert's, clean and labelled,
/// and the agent drives from the next one (see [`SwitchBackFrame`]). Only
/// expert frames are labelled, with the clean expert action; with
/// `noise > 0` (the default) the executed expert action is
/// `clamp(a* + sqrt(noise · range/2) · N(0, I))`, declared as a perturbation.
///
/// The switch back reads the frame's actual discrepancy, so when the agent's
/// action hovers near the bound (noisy sensors) control can alternate
/// quickly; on default PointLane with τ_sup = 1e-4 (the unsafe bound of
/// SafeDAgger's τ = 0.02) it switched about three times as often as
/// SafeDAgger in our runs, the opposite of the hysteresis' intent.
///
/// ```
/// use uail::aggregation::{AggregationConfig, Aggregator, Budget, LazyDagger, LazyDaggerConfig};
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
/// use uail::policy::LinearLearner;
///
/// let gate = LazyDagger::new(LazyDaggerConfig { tau_sup: 1e-4, threshold: 0.3, ..Default::default() })?;
/// let mut a = Aggregator::new(PointLane::new(PointLaneConfig::default())?, PointLaneExpert::default(), LinearLearner::default(), gate);
/// let mut data = a.demonstrations(Budget::frames(400), 0)?;
/// let out = a.run(&mut data, &AggregationConfig { rounds: 1, budget: Budget::frames(500), ..Default::default() })?;
/// assert_eq!(out.rounds[0].labels, out.rounds[0].expert_frames);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct LazyDagger {
    config: LazyDaggerConfig,
    held_out: HeldOut,
    classifier: Option<LogisticClassifier>,
    expert_in_control: bool,
}

impl LazyDagger {
    /// A LazyDAgger gate fitting its classifier on the training set.
    pub fn new(config: LazyDaggerConfig) -> Result<Self> {
        config.validate()?;
        Ok(LazyDagger {
            config,
            held_out: HeldOut::Training,
            classifier: None,
            expert_in_control: false,
        })
    }

    /// Fits the classifier on `held_out` instead of the round's aggregated
    /// dataset. The reference code fits it on *all* offline demonstrations
    /// (the policy's 70% training split and the 30% held out alike) and never
    /// on the online labels: pass those demonstrations here to match it.
    pub fn with_held_out(mut self, held_out: HeldOut) -> Self {
        self.held_out = held_out;
        self
    }
}

impl AggregationPolicy for LazyDagger {
    fn name(&self) -> &str {
        "lazy-dagger"
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(self.clone()))
    }

    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        let data = self.held_out.pick(context.dataset);
        let dim = data.action_dim().unwrap_or(1);
        self.classifier = Some(fit_safety_classifier(
            data,
            context.policy,
            Unsafe::AtLeast(self.config.tau_sup * self.config.scale(dim)),
            self.config.alpha,
            "LazyDagger safety classifier (dataset)",
        )?);
        Ok(())
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.expert_in_control = false;
    }

    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        let c = &self.config;
        if self.expert_in_control {
            let back = c.tau_sup * c.tau_auto * c.scale(input.agent_action.len());
            if discrepancy(input.agent_action, input.expert_action) < back {
                self.expert_in_control = false;
                if c.switch_back == SwitchBackFrame::Expert {
                    // The reference code steps this frame with the clean expert action.
                    return Ok(Decision::new(Controller::Expert));
                }
            }
        } else if classifier_p(self.classifier.as_ref(), input.observation, "LazyDagger")?
            > c.threshold
        {
            self.expert_in_control = true;
        }
        if !self.expert_in_control {
            return Ok(Decision::new(Controller::Agent).with_label(false));
        }
        let decision = Decision::new(Controller::Expert);
        if c.noise == 0.0 {
            return Ok(decision);
        }
        let sd = c.noise_sd();
        let noisy = input
            .expert_action
            .iter()
            .map(|&a| {
                let z: f64 = rng.sample(StandardNormal);
                (f64::from(a) + sd * z).clamp(-1.0, 1.0) as f32
            })
            .collect();
        Ok(decision.perturbed(noisy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Dataset, Episode, Frame};
    use crate::env::Observation;
    use crate::policy::ZeroPolicy;
    use crate::rng::rng_from_seed;

    #[test]
    fn switch_back_is_stricter_than_switch_over() {
        // Label = x, feature = |x|: the zero policy is unsafe where
        // x² >= 0.008 · 4, i.e. |x| >= 0.18; it may return only below
        // x² < 0.008 · 0.25 · 4, i.e. |x| < 0.089.
        let mut e = Episode::new(0);
        for (step, i) in (-50..=50).enumerate() {
            let x = i as f32 / 50.0;
            e.push(Frame::expert(
                Observation::from_features(vec![x.abs()]),
                vec![x],
                step,
            ));
        }
        let data = Dataset::from_episodes([e]).unwrap();
        let mut gate = LazyDagger::new(LazyDaggerConfig {
            noise: 0.0,
            switch_back: SwitchBackFrame::Agent,
            ..LazyDaggerConfig::default()
        })
        .unwrap();
        let mut zero = ZeroPolicy(1);
        gate.prepare_round(RoundContext {
            round: 0,
            dataset: &data,
            policy: &mut zero,
            estimator: None,
            score: None,
            seed: 0,
        })
        .unwrap();
        let mut rng = rng_from_seed(0);
        let mut at = |x: f32| {
            let obs = Observation::from_features(vec![x]);
            let input = GateInput {
                round: 0,
                episode_step: 0,
                observation: &obs,
                agent_action: &[0.0],
                expert_action: &[x],
                uncertainty: None,
                previous: None,
            };
            let d = gate.decide(&input, &mut rng).unwrap();
            assert_eq!(d.label, d.controller == Controller::Expert);
            d.controller
        };
        use Controller::{Agent, Expert};
        // 0.5: unsafe, take over; 0.12: safe by the classifier but above the
        // switch-back bound, so the expert stays; 0.05: hand back (the
        // agent drives that frame already with `SwitchBackFrame::Agent`).
        let seq: Vec<_> = [0.05, 0.5, 0.12, 0.05, 0.12]
            .into_iter()
            .map(&mut at)
            .collect();
        assert_eq!(seq, [Agent, Expert, Expert, Agent, Agent]);
    }

    #[test]
    fn bad_parameters_name_the_field() {
        for (config, field) in [
            (
                LazyDaggerConfig {
                    tau_sup: -1.0,
                    ..Default::default()
                },
                "tau_sup",
            ),
            (
                LazyDaggerConfig {
                    tau_auto: f64::NAN,
                    ..Default::default()
                },
                "tau_auto",
            ),
            (
                LazyDaggerConfig {
                    noise: -0.1,
                    ..Default::default()
                },
                "noise",
            ),
            (
                LazyDaggerConfig {
                    action_range: 0.0,
                    ..Default::default()
                },
                "action_range",
            ),
            (
                LazyDaggerConfig {
                    threshold: 2.0,
                    ..Default::default()
                },
                "threshold",
            ),
        ] {
            match LazyDagger::new(config) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
