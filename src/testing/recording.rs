//! Wrappers that log what the loop asked and did, for the conformance checks.

use std::cell::RefCell;
use std::rc::Rc;

use crate::aggregation::{AggregationPolicy, Decision, GateInput, RoundContext, StepFeedback};
use crate::env::{Action, Environment, Observation, Step};
use crate::expert::Expert;
use crate::rng::UailRng;
use crate::Result;

/// One frame as the gate saw and decided it, and what the loop then did.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Aggregation round.
    pub round: usize,
    /// Step within the episode.
    pub step: usize,
    /// The learner's action the gate was shown.
    pub agent_action: Action,
    /// The expert's action the gate was shown.
    pub expert_action: Action,
    /// The per-frame uncertainty score the gate was shown, if any.
    pub score: Option<f64>,
    /// The gate's decision.
    pub decision: Decision,
}

/// One collection episode, in the order the loop ran it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeRecord {
    /// The seed the environment was reset with.
    pub seed: u64,
    /// What the expert returned, call by call.
    pub expert_calls: Vec<Action>,
    /// The gate's frames.
    pub frames: Vec<FrameRecord>,
    /// The actions the loop asked the environment to clip
    /// ([`Environment::clip_action`]), step by step, before clipping.
    pub requested: Vec<Action>,
    /// The same after clipping.
    pub clipped: Vec<Action>,
    /// What the environment executed, step by step.
    pub executed: Vec<Action>,
    /// The executed actions the gate was told of through
    /// [`observe`](AggregationPolicy::observe), step by step.
    pub observed: Vec<Action>,
}

pub(crate) type Log = Rc<RefCell<Vec<EpisodeRecord>>>;

fn with_current(log: &Log, f: impl FnOnce(&mut EpisodeRecord)) {
    let mut episodes = log.borrow_mut();
    if episodes.is_empty() {
        // A step before any reset: keep it visible as a seedless episode.
        episodes.push(EpisodeRecord::default());
    }
    if let Some(last) = episodes.last_mut() {
        f(last);
    }
}

pub(crate) struct RecordingEnv<E> {
    pub(crate) inner: E,
    pub(crate) log: Log,
}

impl<E: Environment> Environment for RecordingEnv<E> {
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.log.borrow_mut().push(EpisodeRecord {
            seed,
            ..EpisodeRecord::default()
        });
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        with_current(&self.log, |e| e.executed.push(action.to_vec()));
        self.inner.step(action)
    }

    fn clip_action(&self, action: &mut [f32]) {
        let requested = action.to_vec();
        self.inner.clip_action(action);
        with_current(&self.log, |e| {
            e.requested.push(requested);
            e.clipped.push(action.to_vec());
        });
    }
}

pub(crate) struct RecordingExpert<X> {
    pub(crate) inner: X,
    pub(crate) log: Log,
}

impl<E: Environment, X: Expert<E>> Expert<RecordingEnv<E>> for RecordingExpert<X> {
    fn reset(&mut self, seed: u64) {
        self.inner.reset(seed)
    }

    fn act(&mut self, env: &RecordingEnv<E>) -> Result<Action> {
        let action = self.inner.act(&env.inner)?;
        with_current(&self.log, |e| e.expert_calls.push(action.clone()));
        Ok(action)
    }

    fn on_control_change(&mut self, in_control: bool) {
        self.inner.on_control_change(in_control)
    }
}

pub(crate) struct RecordingGate<G> {
    pub(crate) inner: G,
    pub(crate) log: Log,
}

impl<G: AggregationPolicy> AggregationPolicy for RecordingGate<G> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn uses_uncertainty(&self) -> bool {
        self.inner.uses_uncertainty()
    }

    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        self.inner.prepare_round(context)
    }

    fn begin_episode(&mut self, seed: u64) {
        self.inner.begin_episode(seed)
    }

    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        let decision = self.inner.decide(input, rng)?;
        let record = FrameRecord {
            round: input.round,
            step: input.episode_step,
            agent_action: input.agent_action.to_vec(),
            expert_action: input.expert_action.to_vec(),
            score: input.uncertainty.map(|u| u.score),
            decision: decision.clone(),
        };
        with_current(&self.log, |e| e.frames.push(record));
        Ok(decision)
    }

    fn observe(&mut self, feedback: &StepFeedback<'_>) {
        with_current(&self.log, |e| e.observed.push(feedback.executed.to_vec()));
        self.inner.observe(feedback)
    }
}
