//! SafeDAgger: a learned safety classifier decides when the expert takes over.

use serde::{Deserialize, Serialize};

use super::{
    discrepancy, AggregationPolicy, Controller, Decision, GateInput, HeldOut, LogisticClassifier,
    RoundContext,
};
use crate::dataset::Dataset;
use crate::env::Observation;
use crate::error::{check_non_negative, check_probability};
use crate::policy::Policy;
use crate::rng::UailRng;
use crate::{Error, Result};

/// Parameters of [`SafeDagger`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafeDaggerConfig {
    /// τ: a frame is *unsafe* when `‖π(s) − π*(s)‖₂ > tau` (Euclidean norm of
    /// the action difference; actions live in [-1, 1]).
    pub tau: f64,
    /// The expert drives when the classifier's `P(unsafe)` exceeds this.
    pub threshold: f64,
    /// L2 penalty of the logistic regression.
    pub alpha: f64,
}

impl Default for SafeDaggerConfig {
    fn default() -> Self {
        SafeDaggerConfig {
            tau: 0.1,
            threshold: 0.5,
            alpha: 1e-3,
        }
    }
}

impl SafeDaggerConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_non_negative("tau", self.tau)?;
        if !self.tau.is_finite() {
            return Err(Error::invalid("tau", self.tau, "must be finite"));
        }
        check_probability("threshold", self.threshold)?;
        check_non_negative("alpha", self.alpha)
    }
}

/// SafeDAgger (Zhang & Cho, AAAI 2017).
///
/// **Gating rule**: in [`prepare_round`](AggregationPolicy::prepare_round) a
/// logistic-regression *safety classifier* (linfa-logistic) is fitted on the
/// [`HeldOut`] data (by default the current dataset) to predict, from the
/// observation's features, whether the round's policy deviates from the
/// expert's label by more than τ. At each frame the expert drives when the
/// classifier's `P(unsafe) > threshold`, the agent otherwise (no hysteresis:
/// control returns as soon as the classifier says "safe"); labels are
/// recorded only where the expert drives. If every calibration frame falls in
/// one class the classifier is constant (see [`LogisticClassifier`]).
///
/// The classifier reads [`Observation::features`] only (camera images are
/// ignored; Zhang & Cho's classifier shares the policy's convolutional
/// features, which a linear classifier on raw pixels would not match). With a
/// well-fitted policy the unsafe class is rare on the training set; pick τ so
/// that a sizeable share of frames is unsafe (the SafeDAgger paper had about
/// 20%), or lower `threshold`.
///
/// ```
/// use uail::aggregation::{AggregationConfig, Aggregator, Budget, SafeDagger, SafeDaggerConfig};
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
/// use uail::policy::LinearLearner;
///
/// let gate = SafeDagger::new(SafeDaggerConfig { tau: 0.02, threshold: 0.3, ..Default::default() })?;
/// let mut a = Aggregator::new(PointLane::new(PointLaneConfig::default())?, PointLaneExpert::default(), LinearLearner::default(), gate);
/// let mut data = a.demonstrations(Budget::frames(400), 0)?;
/// let out = a.run(&mut data, &AggregationConfig { rounds: 1, budget: Budget::frames(500), ..Default::default() })?;
/// // Labels only where the expert drove.
/// assert_eq!(out.rounds[0].labels, out.rounds[0].expert_frames);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct SafeDagger {
    config: SafeDaggerConfig,
    held_out: HeldOut,
    classifier: Option<LogisticClassifier>,
}

impl SafeDagger {
    /// A SafeDAgger gate calibrating on the training set.
    pub fn new(config: SafeDaggerConfig) -> Result<Self> {
        config.validate()?;
        Ok(SafeDagger {
            config,
            held_out: HeldOut::Training,
            classifier: None,
        })
    }

    /// Fits the safety classifier on `held_out` instead (Zhang & Cho keep a
    /// separate split for it).
    pub fn with_held_out(mut self, held_out: HeldOut) -> Self {
        self.held_out = held_out;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &SafeDaggerConfig {
        &self.config
    }

    /// The classifier's `P(unsafe)` for `observation`, once a round was prepared.
    pub fn p_unsafe(&self, observation: &Observation) -> Result<f64> {
        classifier_p(self.classifier.as_ref(), observation, "SafeDagger")
    }

    /// Fits the classifier directly on `dataset` and `policy`; what
    /// `prepare_round` does. An empty `dataset` is an error naming it.
    pub fn fit_classifier(&mut self, dataset: &Dataset, policy: &mut dyn Policy) -> Result<()> {
        let threshold = self.config.tau * self.config.tau;
        self.classifier = Some(fit_safety_classifier(
            dataset,
            policy,
            Unsafe::Above(threshold),
            self.config.alpha,
            "SafeDagger safety classifier (dataset)",
        )?);
        Ok(())
    }
}

impl AggregationPolicy for SafeDagger {
    fn name(&self) -> &str {
        "safe-dagger"
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(self.clone()))
    }

    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        let held_out = std::mem::take(&mut self.held_out);
        let result = self.fit_classifier(held_out.pick(context.dataset), context.policy);
        self.held_out = held_out;
        result
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let unsafe_ = self.p_unsafe(input.observation)? > self.config.threshold;
        let controller = if unsafe_ {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller).with_label(unsafe_))
    }
}

/// When a squared discrepancy makes a frame unsafe.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Unsafe {
    /// `‖π(s) − label‖² > bound` (SafeDAgger's `‖·‖ > τ`).
    Above(f64),
    /// `‖π(s) − label‖² >= bound` (LazyDAgger's reference code: safe ⇔ `<`).
    AtLeast(f64),
}

impl Unsafe {
    fn holds(self, discrepancy: f64) -> bool {
        match self {
            Unsafe::Above(bound) => discrepancy > bound,
            Unsafe::AtLeast(bound) => discrepancy >= bound,
        }
    }
}

/// Fits "is the frame `unsafe`" on `dataset`'s features.
pub(crate) fn fit_safety_classifier(
    dataset: &Dataset,
    policy: &mut dyn Policy,
    unsafe_: Unsafe,
    alpha: f64,
    what: &'static str,
) -> Result<LogisticClassifier> {
    if dataset.is_empty() {
        return Err(Error::EmptyDataset { what });
    }
    let mut rows = Vec::with_capacity(dataset.len());
    let mut targets = Vec::with_capacity(dataset.len());
    for frame in dataset.frames() {
        let action = policy.act(&frame.observation)?;
        crate::error::check_len(
            || format!("{what}: policy action"),
            frame.label.len(),
            action.len(),
        )?;
        targets.push(unsafe_.holds(discrepancy(&action, &frame.label)));
        rows.push(features(&frame.observation));
    }
    LogisticClassifier::fit(&rows, &targets, alpha, what)
}

pub(crate) fn features(observation: &Observation) -> Vec<f64> {
    observation.features.iter().map(|&v| f64::from(v)).collect()
}

pub(crate) fn classifier_p(
    classifier: Option<&LogisticClassifier>,
    observation: &Observation,
    gate: &'static str,
) -> Result<f64> {
    let Some(c) = classifier else {
        return Err(Error::Model {
            what: gate,
            reason: "the safety classifier is not trained yet: call prepare_round".into(),
        });
    };
    c.probability(&features(observation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Episode, Frame};
    use crate::policy::ZeroPolicy;
    use crate::rng::rng_from_seed;

    #[test]
    fn classifier_finds_where_the_policy_is_wrong() {
        // Label = x: the zero policy is unsafe for |x| > 0.1.
        let mut e = Episode::new(0);
        for (step, i) in (-50..=50).enumerate() {
            let x = i as f32 / 100.0;
            e.push(Frame::expert(
                Observation::from_features(vec![x.abs()]),
                vec![x],
                step,
            ));
        }
        let d = Dataset::from_episodes([e]).unwrap();
        let mut gate = SafeDagger::new(SafeDaggerConfig::default()).unwrap();
        gate.fit_classifier(&d, &mut ZeroPolicy(1)).unwrap();
        let obs = |x: f32| Observation::from_features(vec![x]);
        assert!(gate.p_unsafe(&obs(0.4)).unwrap() > 0.5);
        assert!(gate.p_unsafe(&obs(0.02)).unwrap() < 0.5);
        let mut rng = rng_from_seed(0);
        let o = obs(0.4);
        let input = GateInput {
            round: 0,
            episode_step: 0,
            observation: &o,
            agent_action: &[0.0],
            expert_action: &[0.4],
            uncertainty: None,
            previous: None,
        };
        let d = gate.decide(&input, &mut rng).unwrap();
        assert_eq!((d.controller, d.label), (Controller::Expert, true));
    }

    #[test]
    fn empty_dataset_and_bad_parameters_are_errors() {
        let mut gate = SafeDagger::new(SafeDaggerConfig::default()).unwrap();
        let err = gate
            .fit_classifier(&Dataset::new(), &mut ZeroPolicy(1))
            .unwrap_err();
        assert!(
            err.to_string()
                .contains("SafeDagger safety classifier (dataset)"),
            "{err}"
        );
        assert!(gate.p_unsafe(&Observation::default()).is_err(), "untrained");
        for (config, field) in [
            (
                SafeDaggerConfig {
                    tau: -0.1,
                    ..Default::default()
                },
                "tau",
            ),
            (
                SafeDaggerConfig {
                    threshold: 1.5,
                    ..Default::default()
                },
                "threshold",
            ),
            (
                SafeDaggerConfig {
                    alpha: f64::NAN,
                    ..Default::default()
                },
                "alpha",
            ),
        ] {
            match SafeDagger::new(config) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
