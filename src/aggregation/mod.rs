//! Aggregation policies (the gate) and the generic data-aggregation loop.
//!
//! Every algorithm of the DAgger family differs in one decision taken at each
//! frame: given the learner's action, the expert's action and (when the
//! algorithm uses it) the learner's uncertainty, **who drives**, **what is
//! executed** (possibly a perturbation, as in DART), and **whether the expert's
//! action is recorded as a label**. [`AggregationPolicy`] is that decision; the
//! rest — rolling out, labelling, training, accounting for the expert's effort
//! — is shared by [`Collector`] (one round of collection) and [`Aggregator`]
//! (Algorithm 1 of the paper: train on `D`, roll out with the gate until `B` new
//! labels, aggregate, repeat `E` times).
//!
//! A gate of your own is a few lines:
//!
//! ```
//! use uail::aggregation::{AggregationPolicy, Controller, Decision, GateInput};
//! use uail::rng::UailRng;
//!
//! /// The expert takes over whenever the learner would steer hard.
//! struct HardSteerGate;
//!
//! impl AggregationPolicy for HardSteerGate {
//!     fn name(&self) -> &str { "hard-steer" }
//!     fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> uail::Result<Decision> {
//!         let controller = if input.agent_action[0].abs() > 0.5 {
//!             Controller::Expert
//!         } else {
//!             Controller::Agent
//!         };
//!         // Label only the frames the expert drove, as HG-DAgger does.
//!         Ok(Decision::new(controller).with_label(controller == Controller::Expert))
//!     }
//! }
//! ```

mod batched;
mod behavior_cloning;
mod calibration;
mod classifier;
mod collector;
mod combinators;
mod dagger;
mod dart;
mod ensemble_dagger;
mod hg_dagger;
mod lazy_dagger;
mod registry;
mod runner;
mod safe_dagger;
mod target_rate;
mod thrifty_dagger;
mod uail;

pub use batched::{BatchedCollector, SharedUncertaintyPair, Speculation};
pub use behavior_cloning::BehaviorCloning;
pub use calibration::{discrepancy, quantile_threshold, windowed_scores, HeldOut};
pub use classifier::LogisticClassifier;
pub use collector::{Budget, Collector, OnBadValue};
pub use combinators::{Both, Either, FirstThen, Windowed};
pub use dagger::{BetaSchedule, Dagger};
pub use dart::{Dart, DartNoise, ErrorMoment, GaussianNoise, HeadingNoise};
pub use ensemble_dagger::{EnsembleDagger, EnsembleDaggerConfig};
pub use hg_dagger::{hg_doubt, HgDagger, HgDaggerConfig};
pub use lazy_dagger::{LazyDagger, LazyDaggerConfig, SwitchBackFrame};
pub use registry::{
    find_gate, gate_names, score_read_by, BoxedGate, GateOptions, GateSpec, ScoreKind,
    BUILTIN_GATES,
};
pub use runner::{AggregationConfig, Aggregator, Outcome};
pub use safe_dagger::{SafeDagger, SafeDaggerConfig};
pub use target_rate::{TargetRate, Thresholds};
pub use thrifty_dagger::{ThriftyCounters, ThriftyDagger, ThriftyDaggerConfig};
pub use uail::{Uail, UailConfig};

pub use crate::dataset::{Controller, RoundStats};

use crate::dataset::Dataset;
use crate::env::{Action, Event, Observation};
use crate::policy::Policy;
use crate::rng::UailRng;
use crate::uncertainty::{Samples, UncertaintyEstimator, UncertaintyScore};
use crate::{Error, Result};

/// The learner's uncertainty at one frame.
#[derive(Debug, Clone, Copy)]
pub struct FrameUncertainty<'a> {
    /// The estimator's samples.
    pub samples: &'a Samples,
    /// The per-frame score (`U` in the paper).
    pub score: f64,
}

/// Everything a gate may look at for one frame.
#[derive(Debug, Clone, Copy)]
pub struct GateInput<'a> {
    /// Aggregation round, from 0.
    pub round: usize,
    /// Step within the episode, from 0.
    pub episode_step: usize,
    /// What the learner sees.
    pub observation: &'a Observation,
    /// The learner's action `π(s_t)`.
    pub agent_action: &'a [f32],
    /// The expert's action `π*(s_t)`.
    pub expert_action: &'a [f32],
    /// The learner's uncertainty, present when the gate
    /// [uses it](AggregationPolicy::uses_uncertainty).
    pub uncertainty: Option<FrameUncertainty<'a>>,
    /// Who drove the previous frame (`None` at an episode's first frame).
    pub previous: Option<Controller>,
}

impl<'a> GateInput<'a> {
    /// The frame's uncertainty, or [`Error::MissingUncertainty`] naming
    /// `gate` (the loop supplies it only to gates whose
    /// [`uses_uncertainty`](AggregationPolicy::uses_uncertainty) is true).
    pub fn require_uncertainty(&self, gate: &str) -> Result<FrameUncertainty<'a>> {
        self.uncertainty
            .ok_or_else(|| Error::MissingUncertainty { gate: gate.into() })
    }
}

/// What a gate decided for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Who drives.
    pub controller: Controller,
    /// When set, executed instead of the controller's action (a documented
    /// perturbation of it, such as DART's noise). The label stays the clean
    /// expert action.
    pub perturbation: Option<Action>,
    /// Whether the expert's action is recorded as this frame's label.
    pub label: bool,
}

impl Decision {
    /// `controller` drives its own action and the frame is labelled.
    pub fn new(controller: Controller) -> Self {
        Decision {
            controller,
            perturbation: None,
            label: true,
        }
    }

    /// Sets whether the frame is labelled.
    pub fn with_label(mut self, label: bool) -> Self {
        self.label = label;
        self
    }

    /// Executes `action` instead of the controller's own.
    pub fn perturbed(mut self, action: Action) -> Self {
        self.perturbation = Some(action);
        self
    }
}

/// What a gate may use to prepare a round: the data so far and the freshly
/// trained policy and estimator (SafeDAgger trains its classifier here, UAIL
/// can set its threshold from a target rate).
pub struct RoundContext<'a> {
    /// Aggregation round, from 0.
    pub round: usize,
    /// The aggregated dataset the policy was trained on.
    pub dataset: &'a Dataset,
    /// This round's policy.
    pub policy: &'a mut dyn Policy,
    /// This round's estimator, when one is configured.
    pub estimator: Option<&'a mut dyn UncertaintyEstimator>,
    /// The uncertainty score, when one is configured.
    pub score: Option<&'a dyn UncertaintyScore>,
    /// Seed for anything random the preparation does.
    pub seed: u64,
}

impl RoundContext<'_> {
    /// A shorter-lived view of the same context, so that one context can
    /// prepare several gates in turn (a composite gate prepares each of its
    /// parts with `context.reborrow()`, see [`Either`]).
    pub fn reborrow(&mut self) -> RoundContext<'_> {
        RoundContext {
            round: self.round,
            dataset: self.dataset,
            policy: &mut *self.policy,
            estimator: match &mut self.estimator {
                Some(estimator) => Some(&mut **estimator),
                None => None,
            },
            score: self.score,
            seed: self.seed,
        }
    }

    /// The estimator and score, or [`Error::MissingUncertainty`] naming `gate`.
    pub fn require_uncertainty(
        &mut self,
        gate: &str,
    ) -> Result<(&mut dyn UncertaintyEstimator, &dyn UncertaintyScore)> {
        match (&mut self.estimator, self.score) {
            (Some(estimator), Some(score)) => Ok((&mut **estimator, score)),
            _ => Err(Error::MissingUncertainty { gate: gate.into() }),
        }
    }
}

/// What happened when a decided frame was executed; given to
/// [`AggregationPolicy::observe`] right after the environment stepped.
///
/// Gates that learn from outcomes (ThriftyDAgger's success critic) read it;
/// the others ignore it.
#[derive(Debug, Clone, Copy)]
pub struct StepFeedback<'a> {
    /// The action the environment executed.
    pub executed: &'a [f32],
    /// The step's events (infractions, progress, goal).
    pub events: &'a [Event],
    /// The episode ended inside the task.
    pub terminated: bool,
    /// The environment cut the episode short.
    pub truncated: bool,
}

/// The gate of a data-aggregation algorithm. See the [module docs](self).
///
/// # When each hook is called
///
/// [`Aggregator::run`] and [`Collector`] call the hooks in this order:
///
/// 1. [`uses_uncertainty`](Self::uses_uncertainty) — once before the first
///    round (an estimator must then be configured) and at every frame; treat
///    it as a constant of the gate.
/// 2. [`prepare_round`](Self::prepare_round) — once per round, after the
///    learner was trained on the aggregated data and the estimator built.
///    The initial demonstrations ([`Aggregator::demonstrations`]) never call
///    it. A composite gate prepares each part with [`RoundContext::reborrow`].
/// 3. per episode: [`begin_episode`](Self::begin_episode) with the episode's
///    seed, then per frame [`decide`](Self::decide) followed — after the
///    environment stepped under the decided action — by
///    [`observe`](Self::observe).
pub trait AggregationPolicy {
    /// A short name for tables and logs.
    fn name(&self) -> &str;

    /// Whether [`decide`](Self::decide) needs [`GateInput::uncertainty`]; the
    /// loop only runs the estimator when it does.
    fn uses_uncertainty(&self) -> bool {
        false
    }

    /// Called once per round, after training and before collection.
    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        let _ = context;
        Ok(())
    }

    /// Called at the start of each episode (clear windows and hysteresis here).
    fn begin_episode(&mut self, seed: u64) {
        let _ = seed;
    }

    /// Decides one frame; all randomness from `rng`.
    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision>;

    /// Told the outcome of the frame just decided, after the environment
    /// stepped (default: ignored).
    fn observe(&mut self, feedback: &StepFeedback<'_>) {
        let _ = feedback;
    }

    /// The threshold the gate compares its uncertainty score with, as last
    /// calibrated, for reports (default: `None`, the gate has none).
    fn threshold(&self) -> Option<f64> {
        None
    }

    /// A copy of this gate, as prepared for the round, for one more
    /// environment of a [`BatchedCollector`]; `None` (the default) when the
    /// gate keeps state across episodes (a threshold it adapts while it
    /// collects, a log it reports after the round), so that copies deciding
    /// episodes side by side would not decide as the one gate does in turn.
    /// A gate whose every field is either set by
    /// [`prepare_round`](Self::prepare_round) or reset by
    /// [`begin_episode`](Self::begin_episode) returns `Some(Box::new(self.clone()))`.
    fn fork(&self) -> Option<BoxedGate> {
        None
    }
}

impl<G: AggregationPolicy + ?Sized> AggregationPolicy for Box<G> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn uses_uncertainty(&self) -> bool {
        (**self).uses_uncertainty()
    }
    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        (**self).prepare_round(context)
    }
    fn begin_episode(&mut self, seed: u64) {
        (**self).begin_episode(seed)
    }
    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        (**self).decide(input, rng)
    }
    fn observe(&mut self, feedback: &StepFeedback<'_>) {
        (**self).observe(feedback)
    }
    fn threshold(&self) -> Option<f64> {
        (**self).threshold()
    }
    fn fork(&self) -> Option<BoxedGate> {
        (**self).fork()
    }
}
