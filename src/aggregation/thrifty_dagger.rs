//! ThriftyDAgger: novelty and risk gates with budget-driven thresholds.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::safe_dagger::features;
use super::{
    discrepancy, quantile_threshold, AggregationPolicy, Controller, Decision, GateInput, HeldOut,
    LogisticClassifier, RoundContext, StepFeedback, SwitchBackFrame, TargetRate,
};
use crate::env::{Event, Observation};
use crate::error::{check_non_negative, check_positive, check_probability};
use crate::rng::UailRng;
use crate::uncertainty::{SampleVariance, Samples, UncertaintyScore};
use crate::{Error, Result};

/// Parameters of [`ThriftyDagger`], defaults from the reference code
/// (ryanhoque/thriftydagger, `thrifty()`), except `horizon`, ours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThriftyDaggerConfig {
    /// α_h: the target share of robot-mode frames handed to the expert by
    /// each signal (novelty, risk).
    pub target_rate: f64,
    /// β_h before enough estimates exist: hand over when `Q(s, π(s)) < beta_h`.
    pub beta_h: f64,
    /// β_r before enough estimates exist: hand back needs `Q(s, π(s)) > beta_r`.
    pub beta_r: f64,
    /// Success horizon of the critic, frames: a frame is a success when no
    /// infraction happens in it or the next `horizon − 1` frames.
    pub horizon: usize,
    /// Robot-mode estimates needed before thresholds are re-set from them.
    pub min_estimates: usize,
    /// Transitions kept for the critic (replay size).
    pub replay: usize,
    /// L2 penalty of the critic's logistic regression.
    pub alpha: f64,
    /// Who drives the frame on which control returns to the agent (the
    /// reference code: the expert, labelled).
    pub switch_back: SwitchBackFrame,
}

impl Default for ThriftyDaggerConfig {
    fn default() -> Self {
        ThriftyDaggerConfig {
            target_rate: 0.01,
            beta_h: 0.48,
            beta_r: 0.495,
            horizon: 20,
            min_estimates: 25,
            replay: 30_000,
            alpha: 1e-3,
            switch_back: SwitchBackFrame::Expert,
        }
    }
}

impl ThriftyDaggerConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_probability("target_rate", self.target_rate)?;
        check_probability("beta_h", self.beta_h)?;
        check_probability("beta_r", self.beta_r)?;
        check_positive("horizon", self.horizon)?;
        check_positive("replay", self.replay)?;
        check_non_negative("alpha", self.alpha)
    }
}

/// How often each of ThriftyDAgger's switches fired (its logged metrics
/// NumSwitchToNov, NumSwitchToRisk, NumSwitchBack), since the gate was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ThriftyCounters {
    /// Hand-overs because the state was novel.
    pub to_novel: usize,
    /// Hand-overs because the critic predicted failure.
    pub to_risk: usize,
    /// Hand-backs to the agent.
    pub back: usize,
}

/// ThriftyDAgger (Hoque, Balakrishna, Novoseller, Wilcox, Brown & Goldberg,
/// CoRL 2021).
///
/// **Signals**: *novelty* = the ensemble's variance at the frame (mean over
/// action components of the per-component sample variance, computed from the
/// estimator's samples, whatever score is configured); *risk* from a critic
/// `Q(s, a)` ≈ P(success) — here a logistic regression on
/// `[features, action]` fitted in `prepare_round` on the transitions this
/// gate observed during collection (through
/// [`observe`](AggregationPolicy::observe)), labelled success when no
/// infraction follows within `horizon` frames. This replaces the paper's
/// Bellman-trained twin-Q network with a Monte-Carlo success classifier;
/// until both outcomes have been seen there is no critic and the risk
/// conditions are skipped.
///
/// **Gating rule**: under agent control, hand over when novelty ≥ δ_h
/// ("novel"; the reference code uses `>`, which with its quantile index hands
/// over slightly less than α) or `Q(s, π(s)) < β_h` ("risk"); under expert
/// control, hand back when `‖π(s) − π*(s)‖² < δ_r` and `Q(s, π(s)) > β_r`:
/// that frame is still driven and labelled by the expert, the agent drives
/// from the next one (see [`SwitchBackFrame`]). Only expert frames are labelled.
///
/// **Thresholds**: each round δ_h is set so that `target_rate` of the
/// [`HeldOut`] frames are novel, δ_r to the mean squared discrepancy of the
/// round's policy on the training set, β_h and β_r to their a-priori values.
/// After every episode with more than `min_estimates` robot-mode estimates
/// this round, δ_h is re-set to the (1 − α) quantile of the novelty
/// estimates, β_h to the α quantile of the Q estimates (so each signal alone
/// would hand over about α of the robot frames) and β_r to their median.
///
/// ```
/// use uail::aggregation::{AggregationConfig, Aggregator, Budget, ThriftyDagger, ThriftyDaggerConfig};
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
/// use uail::policy::LinearLearner;
/// use uail::uncertainty::{Bootstrap, SampleVariance};
///
/// let gate = ThriftyDagger::new(ThriftyDaggerConfig { target_rate: 0.1, ..Default::default() })?;
/// let mut a = Aggregator::new(PointLane::new(PointLaneConfig::default())?, PointLaneExpert::default(), LinearLearner::default(), gate)
///     .with_uncertainty(Bootstrap::new(LinearLearner::default(), 5)?, SampleVariance);
/// let mut data = a.demonstrations(Budget::frames(400), 0)?;
/// a.run(&mut data, &AggregationConfig { rounds: 2, budget: Budget::frames(500), ..Default::default() })?;
/// let (delta_h, _, _, _) = a.gate().thresholds();
/// assert!(delta_h.is_finite());
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ThriftyDagger {
    config: ThriftyDaggerConfig,
    /// α_h on the held-out frames: δ_h each round, and β_h when re-tuned.
    calibration: TargetRate,
    delta_h: f64,
    delta_r: f64,
    beta_h: f64,
    beta_r: f64,
    critic: Option<LogisticClassifier>,
    novelty_estimates: Vec<f64>,
    q_estimates: Vec<f64>,
    replay: VecDeque<(Vec<f64>, bool)>,
    pending: Vec<Vec<f64>>,
    pending_failures: Vec<usize>,
    last_features: Option<Vec<f64>>,
    expert_in_control: bool,
    counters: ThriftyCounters,
}

impl ThriftyDagger {
    /// A ThriftyDAgger gate calibrating novelty on the training set.
    pub fn new(config: ThriftyDaggerConfig) -> Result<Self> {
        config.validate()?;
        Ok(ThriftyDagger {
            calibration: TargetRate::new(config.target_rate, HeldOut::Training)?,
            delta_h: f64::INFINITY,
            delta_r: 0.0,
            beta_h: config.beta_h,
            beta_r: config.beta_r,
            config,
            critic: None,
            novelty_estimates: Vec::new(),
            q_estimates: Vec::new(),
            replay: VecDeque::new(),
            pending: Vec::new(),
            pending_failures: Vec::new(),
            last_features: None,
            expert_in_control: false,
            counters: ThriftyCounters::default(),
        })
    }

    /// Calibrates δ_h on `held_out` (the reference code holds out 10% of
    /// the offline demonstrations).
    pub fn with_held_out(mut self, held_out: HeldOut) -> Self {
        self.calibration = self.calibration.with_held_out(held_out);
        self
    }

    /// The current thresholds `(δ_h, δ_r, β_h, β_r)`.
    pub fn thresholds(&self) -> (f64, f64, f64, f64) {
        (self.delta_h, self.delta_r, self.beta_h, self.beta_r)
    }

    /// Whether a success critic is trained (both outcomes were observed).
    pub fn has_critic(&self) -> bool {
        self.critic.is_some()
    }

    /// The switch counters.
    pub fn counters(&self) -> ThriftyCounters {
        self.counters
    }

    /// The critic's `Q(s, a)` ≈ P(success), when trained.
    pub fn q(&self, observation: &Observation, action: &[f32]) -> Result<Option<f64>> {
        let Some(critic) = &self.critic else {
            return Ok(None);
        };
        let mut row = features(observation);
        row.extend(action.iter().map(|&a| f64::from(a)));
        critic.probability(&row).map(Some)
    }

    /// Labels the finished episode's transitions and moves them to the replay.
    fn flush_episode(&mut self) {
        let horizon = self.config.horizon;
        for (t, row) in self.pending.drain(..).enumerate() {
            let success = !self
                .pending_failures
                .iter()
                .any(|&f| f >= t && f < t + horizon);
            if self.replay.len() == self.config.replay {
                self.replay.pop_front();
            }
            self.replay.push_back((row, success));
        }
        self.pending_failures.clear();
        self.last_features = None;
    }

    fn retune(&mut self) -> Result<()> {
        let min = self.config.min_estimates;
        if self.novelty_estimates.len() > min {
            if let Some(d) = self.calibration.threshold_of(&self.novelty_estimates)? {
                self.delta_h = d;
            }
        }
        if self.q_estimates.len() > min {
            // The α quantile of Q: threshold on −Q at rate α.
            let negated: Vec<f64> = self.q_estimates.iter().map(|q| -q).collect();
            if let Some(b) = self.calibration.threshold_of(&negated)? {
                self.beta_h = (-b).clamp(0.0, 1.0);
            }
            if let Some(m) = quantile_threshold(&self.q_estimates, 0.5)? {
                self.beta_r = m;
            }
        }
        Ok(())
    }
}

fn novelty(samples: &Samples) -> Result<f64> {
    SampleVariance.score(samples, None)
}

impl AggregationPolicy for ThriftyDagger {
    fn name(&self) -> &str {
        "thrifty-dagger"
    }

    fn uses_uncertainty(&self) -> bool {
        true
    }

    fn prepare_round(&mut self, mut context: RoundContext<'_>) -> Result<()> {
        self.flush_episode();
        if context.estimator.is_none() {
            return Err(Error::MissingUncertainty {
                gate: self.name().into(),
            });
        }
        if self.calibration.held_out().pick(context.dataset).is_empty()
            || context.dataset.is_empty()
        {
            return Err(Error::EmptyDataset {
                what: "ThriftyDagger calibration (dataset)",
            });
        }
        // δ_h: the α_h quantile of the novelty on the held-out frames.
        self.delta_h = self
            .calibration
            .calibrate_samples(&mut context, novelty, "thrifty-dagger")?
            .overall();
        let mut total = 0.0;
        for frame in context.dataset.frames() {
            total += discrepancy(&context.policy.act(&frame.observation)?, &frame.label);
        }
        self.delta_r = total / context.dataset.len() as f64;
        let (rows, targets): (Vec<Vec<f64>>, Vec<bool>) = self.replay.iter().cloned().unzip();
        let both = targets.iter().any(|&t| t) && targets.iter().any(|&t| !t);
        self.critic = if both {
            Some(LogisticClassifier::fit(
                &rows,
                &targets,
                self.config.alpha,
                "ThriftyDagger critic",
            )?)
        } else {
            None
        };
        self.beta_h = self.config.beta_h;
        self.beta_r = self.config.beta_r;
        self.novelty_estimates.clear();
        self.q_estimates.clear();
        Ok(())
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.flush_episode();
        // Quantiles of finite estimates cannot fail; keep the old thresholds if they did.
        let _ = self.retune();
        self.expert_in_control = false;
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let Some(u) = input.uncertainty else {
            return Err(Error::MissingUncertainty {
                gate: self.name().into(),
            });
        };
        let novelty = novelty(u.samples)?;
        let q = self.q(input.observation, input.agent_action)?;
        self.last_features = Some(features(input.observation));
        if self.expert_in_control {
            let close = discrepancy(input.agent_action, input.expert_action) < self.delta_r;
            if close && q.is_none_or(|q| q > self.beta_r) {
                self.expert_in_control = false;
                self.counters.back += 1;
                if self.config.switch_back == SwitchBackFrame::Expert {
                    // The reference code steps this frame with the expert's action and stores it.
                    return Ok(Decision::new(Controller::Expert));
                }
            }
        } else {
            self.novelty_estimates.push(novelty);
            if let Some(q) = q {
                self.q_estimates.push(q);
            }
            if novelty >= self.delta_h {
                self.expert_in_control = true;
                self.counters.to_novel += 1;
            } else if q.is_some_and(|q| q < self.beta_h) {
                self.expert_in_control = true;
                self.counters.to_risk += 1;
            }
        }
        let controller = if self.expert_in_control {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller).with_label(self.expert_in_control))
    }

    fn observe(&mut self, feedback: &StepFeedback<'_>) {
        let Some(mut row) = self.last_features.take() else {
            return;
        };
        row.extend(feedback.executed.iter().map(|&a| f64::from(a)));
        self.pending.push(row);
        if feedback
            .events
            .iter()
            .any(|e| matches!(e, Event::Infraction(_)))
        {
            self.pending_failures.push(self.pending.len() - 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn success_labels_look_ahead_one_horizon() {
        let mut gate = ThriftyDagger::new(ThriftyDaggerConfig {
            horizon: 3,
            ..Default::default()
        })
        .unwrap();
        let infraction = [Event::Infraction(crate::env::InfractionKind::Offroad)];
        for t in 0..8 {
            gate.last_features = Some(vec![t as f64]);
            let events: &[Event] = if t == 5 { &infraction } else { &[] };
            gate.observe(&StepFeedback {
                executed: &[0.0],
                events,
                terminated: false,
                truncated: false,
            });
        }
        gate.flush_episode();
        let labels: Vec<bool> = gate.replay.iter().map(|(_, s)| *s).collect();
        // Frames 3, 4, 5 see the infraction at 5 within 3 frames.
        assert_eq!(labels, [true, true, true, false, false, false, true, true]);
    }

    #[test]
    fn bad_parameters_name_the_field() {
        for (config, field) in [
            (
                ThriftyDaggerConfig {
                    target_rate: 1.5,
                    ..Default::default()
                },
                "target_rate",
            ),
            (
                ThriftyDaggerConfig {
                    beta_h: -0.1,
                    ..Default::default()
                },
                "beta_h",
            ),
            (
                ThriftyDaggerConfig {
                    horizon: 0,
                    ..Default::default()
                },
                "horizon",
            ),
            (
                ThriftyDaggerConfig {
                    replay: 0,
                    ..Default::default()
                },
                "replay",
            ),
        ] {
            match ThriftyDagger::new(config) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
