//! One round of gated collection.

use serde::{Deserialize, Serialize};

use super::{AggregationPolicy, Controller, FrameUncertainty, GateInput, RoundStats};
use crate::dataset::{Episode, EpisodeEnd, EpisodeSink, Frame};
use crate::env::{Environment, Event};
use crate::error::{check_finite, check_len, check_positive};
use crate::expert::Expert;
use crate::policy::Policy;
use crate::rng::{episode_seed, rng_from_seed};
use crate::uncertainty::{Samples, UncertaintyEstimator, UncertaintyScore};
use crate::{Error, Result};

/// When a round of collection stops.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// Stop as soon as this many new labels were recorded (`B` in Algorithm 1).
    /// `None` collects for the whole frame budget (equal collection time).
    pub labels: Option<usize>,
    /// Stop after this many frames whatever the labels: collection time, and
    /// the guarantee that a gate which never labels still terminates.
    pub frames: usize,
    /// Truncate an episode after this many steps (on top of the environment's own limit).
    pub max_episode_steps: Option<usize>,
}

impl Budget {
    /// Up to `labels` labels within at most `frames` frames.
    pub fn labels(labels: usize, frames: usize) -> Self {
        Budget {
            labels: Some(labels),
            frames,
            max_episode_steps: None,
        }
    }

    /// Exactly `frames` frames of collection.
    pub fn frames(frames: usize) -> Self {
        Budget {
            labels: None,
            frames,
            max_episode_steps: None,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_positive("frames", self.frames)?;
        if let Some(labels) = self.labels {
            check_positive("labels", labels)?;
        }
        if let Some(steps) = self.max_episode_steps {
            check_positive("max_episode_steps", steps)?;
        }
        Ok(())
    }
}

/// Rolls out a policy under a gate, records the labelled frames, and accounts
/// for the expert's effort. One call is one round of collection.
pub struct Collector<'a, E, X> {
    env: &'a mut E,
    expert: &'a mut X,
    on_bad_value: OnBadValue,
}

/// What the collector does when an observation, an action or a score is NaN,
/// infinite, or of the wrong size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnBadValue {
    /// Stop with an error naming the value and the step (the default).
    #[default]
    Fail,
    /// Drop the frame, end its episode there (the state behind a bad value is
    /// not to be trusted), count it in [`RoundStats::dropped_frames`], and go on.
    DropFrame,
}

/// A policy's estimator and score, used together.
pub type UncertaintyPair<'a> = (&'a mut dyn UncertaintyEstimator, &'a dyn UncertaintyScore);

impl<'a, E: Environment, X: Expert<E>> Collector<'a, E, X> {
    /// A collector over `env` with `expert` as labeller.
    pub fn new(env: &'a mut E, expert: &'a mut X) -> Self {
        Collector {
            env,
            expert,
            on_bad_value: OnBadValue::Fail,
        }
    }

    /// Sets what happens on a bad value (see [`OnBadValue`]).
    pub fn on_bad_value(mut self, policy: OnBadValue) -> Self {
        self.on_bad_value = policy;
        self
    }

    /// Collects one round into `sink` (a [`Dataset`](crate::dataset::Dataset),
    /// a [`DatasetWriter`](crate::dataset::DatasetWriter), or both through a
    /// [`Tee`](crate::dataset::Tee)).
    ///
    /// Episode `k` is reset with [`episode_seed`]`(seed, round, k)`, and the
    /// gate's and estimator's randomness derive from the same seed, so a round
    /// is reproducible. Each finished episode goes to the sink at once; on an
    /// error the episode in flight is handed over up to its last good frame
    /// and the error returned, so no collected label is lost.
    #[allow(clippy::too_many_arguments)]
    pub fn collect(
        &mut self,
        policy: &mut dyn Policy,
        uncertainty: Option<UncertaintyPair<'_>>,
        gate: &mut dyn AggregationPolicy,
        budget: &Budget,
        round: usize,
        seed: u64,
        sink: &mut dyn EpisodeSink,
    ) -> Result<RoundStats> {
        let fresh = RoundStats {
            round,
            ..RoundStats::default()
        };
        self.resume(policy, uncertainty, gate, budget, seed, fresh, sink)
    }

    /// Continues a round from `progress`, the statistics of the episodes it
    /// already finished (as saved by a [`DatasetWriter`](crate::dataset::DatasetWriter)).
    /// Episode seeds depend only on the episode index, so with the same
    /// policy, gate and seed the result equals an uninterrupted run's, frame
    /// for frame.
    #[allow(clippy::too_many_arguments)]
    pub fn resume(
        &mut self,
        policy: &mut dyn Policy,
        mut uncertainty: Option<UncertaintyPair<'_>>,
        gate: &mut dyn AggregationPolicy,
        budget: &Budget,
        seed: u64,
        progress: RoundStats,
        sink: &mut dyn EpisodeSink,
    ) -> Result<RoundStats> {
        budget.validate()?;
        if gate.uses_uncertainty() && uncertainty.is_none() {
            return Err(Error::MissingUncertainty {
                gate: gate.name().into(),
            });
        }
        let round = progress.round;
        let action_dim = self.env.action_dim();
        let mut stats = progress;
        let mut next_id = sink.next_episode_id();

        'episodes: while !budget_spent(budget, &stats) {
            let seed_e = episode_seed(seed, round, stats.episodes);
            let mut rng = rng_from_seed(seed_e ^ 0x5EED);
            let mut observation = self.env.reset(seed_e)?;
            self.expert.reset(seed_e);
            policy.reset(seed_e);
            gate.begin_episode(seed_e);
            let mut episode = Episode {
                id: next_id,
                round,
                seed: seed_e,
                ..Episode::default()
            };
            next_id += 1;
            stats.episodes += 1;
            let mut previous: Option<Controller> = None;
            let mut previous_samples: Option<Samples> = None;
            let feature_dim = observation.features.len();

            for step in 0.. {
                let frame = self.frame(
                    &mut *policy,
                    uncertainty.as_mut(),
                    &mut *gate,
                    &mut observation,
                    &mut previous_samples,
                    (round, step, previous, action_dim, feature_dim),
                    &mut rng,
                );
                let (decision_frame, outcome) = match frame {
                    Ok(x) => x,
                    Err(e) if self.on_bad_value == OnBadValue::DropFrame && is_bad_value(&e) => {
                        stats.dropped_frames += 1;
                        finish(&mut stats, sink, episode, EpisodeEnd::Dropped)?;
                        continue 'episodes;
                    }
                    Err(e) => {
                        finish(&mut stats, sink, episode, EpisodeEnd::Failed)?;
                        return Err(e);
                    }
                };
                let controller = decision_frame.controller;
                if previous.is_some_and(|p| p != controller) {
                    stats.switches += 1;
                }
                if previous != Some(controller) {
                    self.expert
                        .on_control_change(controller == Controller::Expert);
                }
                previous = Some(controller);
                tally_frame(
                    &mut stats,
                    &mut episode,
                    controller,
                    outcome.perturbed,
                    outcome.labelled,
                    &outcome.events,
                );
                let truncated_here = budget.max_episode_steps.is_some_and(|m| step + 1 >= m);
                if let Some(end) = episode_end(outcome.end, truncated_here, budget, &stats) {
                    finish(&mut stats, sink, episode, end)?;
                    continue 'episodes;
                }
            }
        }
        Ok(stats)
    }

    /// One frame: query agent, expert and estimator, ask the gate, step.
    #[allow(clippy::too_many_arguments)]
    fn frame(
        &mut self,
        policy: &mut dyn Policy,
        uncertainty: Option<&mut UncertaintyPair<'_>>,
        gate: &mut dyn AggregationPolicy,
        observation: &mut crate::env::Observation,
        previous_samples: &mut Option<Samples>,
        (round, step, previous, action_dim, feature_dim): (
            usize,
            usize,
            Option<Controller>,
            usize,
            usize,
        ),
        rng: &mut crate::rng::UailRng,
    ) -> Result<(super::Decision, FrameOutcome)> {
        let at = |what: &str| format!("{what} at round {round}, step {step}");
        check_len(
            || at("observation features"),
            feature_dim,
            observation.features.len(),
        )?;
        check_finite(|| at("observation features"), &observation.features)?;
        let expert_action = self.expert.act(self.env)?;
        check_len(|| at("expert action"), action_dim, expert_action.len())?;
        check_finite(|| at("expert action"), &expert_action)?;

        // One draw per frame: when the estimator's samples are its policy's
        // action draws (MC-Dropout), the agent acts on the samples U scores.
        let mut score = None;
        let mut samples = None;
        let mut drawn_action = None;
        if gate.uses_uncertainty() {
            if let Some((estimator, scorer)) = uncertainty {
                let s = estimator.sample(observation, rng)?;
                let u = scorer.score(&s, previous_samples.as_ref())?;
                if !u.is_finite() {
                    return Err(Error::NonFinite {
                        what: at("uncertainty score"),
                        index: 0,
                        value: u,
                    });
                }
                drawn_action = estimator.action_from_samples(&s);
                score = Some(u);
                samples = Some(s);
            }
        }
        act_decide_step(
            &mut *self.env,
            policy,
            gate,
            observation,
            previous_samples,
            expert_action,
            Drawn {
                samples,
                score,
                action: drawn_action,
            },
            (round, step, previous, action_dim),
            rng,
        )
    }
}

/// What the estimator gave a frame before the gate decides: the samples,
/// their score and, for MC-Dropout, the agent's action drawn from them.
pub(super) struct Drawn {
    pub(super) samples: Option<Samples>,
    pub(super) score: Option<f64>,
    pub(super) action: Option<Result<Vec<f32>>>,
}

/// The rest of a frame once the expert has acted and the estimator drawn
/// (shared by the sequential and the batched collector): the agent's action,
/// the gate's decision, the executed action, the step and the labelled frame.
#[allow(clippy::too_many_arguments)]
pub(super) fn act_decide_step<E: Environment + ?Sized>(
    env: &mut E,
    policy: &mut dyn Policy,
    gate: &mut dyn AggregationPolicy,
    observation: &mut crate::env::Observation,
    previous_samples: &mut Option<Samples>,
    expert_action: Vec<f32>,
    drawn: Drawn,
    (round, step, previous, action_dim): (usize, usize, Option<Controller>, usize),
    rng: &mut crate::rng::UailRng,
) -> Result<(super::Decision, FrameOutcome)> {
    let at = |what: &str| format!("{what} at round {round}, step {step}");
    let Drawn {
        samples,
        score,
        action: drawn_action,
    } = drawn;
    let agent_action = match drawn_action {
        Some(action) => action?,
        None => policy.act(observation)?,
    };
    check_len(|| at("agent action"), action_dim, agent_action.len())?;
    check_finite(|| at("agent action"), &agent_action)?;
    let input = GateInput {
        round,
        episode_step: step,
        observation,
        agent_action: &agent_action,
        expert_action: &expert_action,
        uncertainty: samples
            .as_ref()
            .zip(score)
            .map(|(samples, score)| FrameUncertainty { samples, score }),
        previous,
    };
    let decision = gate.decide(&input, rng)?;
    let mut executed = match (&decision.perturbation, decision.controller) {
        (Some(action), _) => action.clone(),
        (None, Controller::Agent) => agent_action,
        (None, Controller::Expert) => expert_action.clone(),
    };
    check_len(|| at("executed action"), action_dim, executed.len())?;
    // Record the command as the environment takes it (a perturbation or a
    // network output past the limits is clipped there anyway); checked after
    // the clip, which is the environment's code.
    env.clip_action(&mut executed);
    check_finite(|| at("executed action"), &executed)?;
    let result = env.step(&executed)?;
    gate.observe(&super::StepFeedback {
        executed: &executed,
        events: &result.events,
        terminated: result.terminated,
        truncated: result.truncated,
    });
    let new_observation = result.observation;
    let old_observation = std::mem::replace(observation, new_observation);
    *previous_samples = samples;
    let labelled = decision.label.then_some(Frame {
        observation: old_observation,
        label: expert_action,
        executed,
        controller: decision.controller,
        uncertainty: score,
        episode: 0,
        step,
    });
    let outcome = FrameOutcome {
        labelled,
        perturbed: decision.perturbation.is_some(),
        events: result.events,
        end: EpisodeEnd::of_step(result.terminated, result.truncated),
    };
    Ok((decision, outcome))
}

pub(super) struct FrameOutcome {
    pub(super) labelled: Option<Frame>,
    pub(super) perturbed: bool,
    pub(super) events: Vec<Event>,
    /// How the step ended its episode, if it did (terminated or truncated).
    pub(super) end: Option<EpisodeEnd>,
}

pub(super) fn is_bad_value(error: &Error) -> bool {
    matches!(
        error,
        Error::NonFinite { .. } | Error::DimensionMismatch { .. }
    )
}

/// Counts one executed frame into the round's statistics and its episode
/// (shared by the sequential and the batched collector, so both count alike).
pub(super) fn tally_frame(
    stats: &mut RoundStats,
    episode: &mut Episode,
    controller: Controller,
    perturbed: bool,
    labelled: Option<Frame>,
    events: &[Event],
) {
    stats.frames += 1;
    episode.visited += 1;
    match controller {
        Controller::Agent => stats.agent_frames += 1,
        Controller::Expert => stats.expert_frames += 1,
    }
    if perturbed {
        stats.perturbed_frames += 1;
    }
    if let Some(frame) = labelled {
        episode.push(frame);
        stats.labels += 1;
    }
    for event in events {
        match event {
            Event::Infraction(kind) => {
                stats.infractions += 1;
                *stats
                    .infractions_by_kind
                    .entry(kind.to_string())
                    .or_default() += 1;
                episode.infractions += 1;
            }
            Event::Progress { meters } => stats.distance_m += meters,
            Event::GoalReached => {}
        }
    }
}

/// How an episode ends after a frame, if it does: the step's own end, then
/// the budget's step limit, then the round's budget (shared by the sequential
/// and the batched collector).
pub(super) fn episode_end(
    step_end: Option<EpisodeEnd>,
    step_limit_reached: bool,
    budget: &Budget,
    stats: &RoundStats,
) -> Option<EpisodeEnd> {
    step_end
        .or(step_limit_reached.then_some(EpisodeEnd::Truncated))
        .or(budget_spent(budget, stats).then_some(EpisodeEnd::Budget))
}

pub(super) fn budget_spent(budget: &Budget, stats: &RoundStats) -> bool {
    stats.frames + stats.dropped_frames >= budget.frames
        || budget.labels.is_some_and(|b| stats.labels >= b)
}

/// Closes an episode as `end` and hands it to the sink with the updated
/// statistics.
pub(super) fn finish(
    stats: &mut RoundStats,
    sink: &mut dyn EpisodeSink,
    mut episode: Episode,
    end: EpisodeEnd,
) -> Result<()> {
    episode.end = end;
    if episode.infractions > 0 {
        stats.episodes_with_infraction += 1;
    }
    sink.accept(episode, stats)
}
