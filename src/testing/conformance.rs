//! The conformance suite: rules every aggregation policy must keep.

use std::cell::RefCell;
use std::rc::Rc;

use serde::{Deserialize, Serialize};

use super::recording::{EpisodeRecord, RecordingEnv, RecordingExpert, RecordingGate};
use super::{BedParts, TestBed};
use crate::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, BehaviorCloning, Budget, Controller,
    Decision, RoundStats,
};
use crate::dataset::Dataset;
use crate::error::check_positive;
use crate::{Error, Result};

/// How long a checked run is: rounds, budgets, seed. The task it runs on is
/// the [`TestBed`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConformanceConfig {
    /// Master seed of the run.
    pub seed: u64,
    /// Aggregation rounds.
    pub rounds: usize,
    /// Label budget `B` per round.
    pub labels: usize,
    /// Frame budget per round (collection time).
    pub frames: usize,
    /// Expert frames of initial demonstrations `D_0`.
    pub demonstrations: usize,
    /// Per-episode step limit during collection.
    pub max_episode_steps: Option<usize>,
}

impl Default for ConformanceConfig {
    fn default() -> Self {
        ConformanceConfig {
            seed: 0,
            rounds: 2,
            labels: 150,
            frames: 400,
            demonstrations: 300,
            max_episode_steps: Some(60),
        }
    }
}

impl ConformanceConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_positive("rounds", self.rounds)?;
        check_positive("labels", self.labels)?;
        check_positive("frames", self.frames)?;
        check_positive("demonstrations", self.demonstrations)?;
        if let Some(steps) = self.max_episode_steps {
            check_positive("max_episode_steps", steps)?;
        }
        Ok(())
    }

    fn budget(&self) -> Budget {
        Budget {
            labels: Some(self.labels),
            frames: self.frames,
            max_episode_steps: self.max_episode_steps,
        }
    }
}

/// Everything one recorded run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The gate's name.
    pub gate: String,
    /// Collection episodes in the order they ran.
    pub episodes: Vec<EpisodeRecord>,
    /// The final dataset (initial demonstrations first).
    pub dataset: Dataset,
    /// Labelled frames of the initial demonstrations.
    pub demonstrations: usize,
    /// Per-round statistics.
    pub rounds: Vec<RoundStats>,
}

impl Recording {
    /// Statistics summed over rounds.
    pub fn total(&self) -> RoundStats {
        let mut total = RoundStats::default();
        for r in &self.rounds {
            total.accumulate(r);
        }
        total
    }

    /// Every recorded frame.
    pub fn frames(&self) -> impl Iterator<Item = &super::FrameRecord> + '_ {
        self.episodes.iter().flat_map(|e| e.frames.iter())
    }
}

/// A rule of the suite that a run broke, or a run that failed.
#[derive(Debug, thiserror::Error)]
pub enum ConformanceError {
    /// The run itself returned an error.
    #[error("gate `{gate}`: the run failed: {source}")]
    Run {
        /// The gate's name.
        gate: String,
        /// The error.
        #[source]
        source: Error,
    },
    /// A rule was broken.
    #[error("gate `{gate}` breaks \"{rule}\" at {at}: {detail}")]
    Violation {
        /// The gate's name.
        gate: String,
        /// The rule, in words.
        rule: &'static str,
        /// Where: round, episode, step.
        at: String,
        /// What was seen.
        detail: String,
    },
}

/// What a passing [`check_gate`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct ConformanceReport {
    /// The gate's name.
    pub gate: String,
    /// Frames checked.
    pub frames: usize,
    /// Labels checked.
    pub labels: usize,
    /// Statistics summed over rounds.
    pub total: RoundStats,
}

/// Runs a fresh gate from `make` through [`Aggregator::run`] on fresh parts
/// of `bed` (after expert demonstrations `D_0` from another fresh set) and
/// records every frame.
pub fn record<T, G, F>(
    bed: &T,
    make: &mut F,
    config: &ConformanceConfig,
) -> std::result::Result<Recording, ConformanceError>
where
    T: TestBed,
    G: AggregationPolicy,
    F: FnMut() -> G,
{
    let gate = make();
    let name = gate.name().to_string();
    let run_error = |source| ConformanceError::Run {
        gate: name.clone(),
        source,
    };
    config.validate().map_err(run_error)?;
    let inner = || -> Result<Recording> {
        let log = Rc::new(RefCell::new(Vec::new()));
        let demo_parts = bed.build()?;
        let mut demonstrator = Aggregator::new(
            demo_parts.env,
            demo_parts.expert,
            demo_parts.learner,
            BehaviorCloning,
        );
        let mut dataset = demonstrator
            .demonstrations(Budget::frames(config.demonstrations), config.seed ^ 0xD0)?;
        let demonstrations = dataset.len();
        let BedParts {
            env,
            expert,
            learner,
            estimator,
            score,
        } = bed.build()?;
        let env = RecordingEnv {
            inner: env,
            log: log.clone(),
        };
        let expert = RecordingExpert {
            inner: expert,
            log: log.clone(),
        };
        let gate = RecordingGate {
            inner: gate,
            log: log.clone(),
        };
        let uses = gate.uses_uncertainty();
        let run = AggregationConfig {
            rounds: config.rounds,
            budget: config.budget(),
            train_final: false,
            seed: config.seed,
        };
        let aggregator = Aggregator::new(env, expert, learner, gate);
        let outcome = if uses {
            aggregator
                .with_uncertainty(estimator, score)
                .run(&mut dataset, &run)?
        } else {
            let mut aggregator = aggregator;
            aggregator.run(&mut dataset, &run)?
        };
        let episodes = log.borrow().clone();
        Ok(Recording {
            gate: name.clone(),
            episodes,
            dataset,
            demonstrations,
            rounds: outcome.rounds,
        })
    };
    inner().map_err(run_error)
}

/// Runs the whole suite on gates from `make` (called once per run, so each run
/// starts from a fresh gate):
///
/// 1. every label equals the action the expert returned at that frame;
/// 2. the executed action is the agent's (agent control), the expert's
///    (expert control), or exactly the perturbation the gate declared, as
///    the environment clips it ([`Environment::clip_action`](crate::env::Environment::clip_action)), and the
///    environment is stepped with that;
/// 3. labels are recorded exactly where the gate asked for them, and the
///    dataset grows by exactly the labels counted;
/// 4. the label budget is respected exactly: a round stops at `B` labels, or
///    earlier only when its frame budget ran out;
/// 5. the round statistics (frames, labels, expert and agent frames,
///    perturbed frames, switches) match the recorded frames, and the gate
///    was told of every executed action through `observe`;
/// 6. the same seed gives an identical recording (rollouts, decisions, data).
pub fn check_gate<T, G, F>(
    bed: &T,
    mut make: F,
    config: &ConformanceConfig,
) -> std::result::Result<ConformanceReport, ConformanceError>
where
    T: TestBed,
    G: AggregationPolicy,
    F: FnMut() -> G,
{
    let first = record(bed, &mut make, config)?;
    check_recording(&first, config)?;
    let second = record(bed, &mut make, config)?;
    if let Some((at, detail)) = first_difference(&first, &second) {
        return Err(violation(
            &first.gate,
            "the same seed gives identical rollouts",
            at,
            detail,
        ));
    }
    let total = first.total();
    Ok(ConformanceReport {
        gate: first.gate,
        frames: total.frames,
        labels: total.labels,
        total,
    })
}

/// Checks rules 1–5 of [`check_gate`] on one recording.
pub fn check_recording(
    rec: &Recording,
    config: &ConformanceConfig,
) -> std::result::Result<(), ConformanceError> {
    let gate = rec.gate.as_str();
    let fail = |rule, at: String, detail: String| Err(violation(gate, rule, at, detail));
    let collected = rec.dataset.episodes();
    let mut labelled_in_dataset = 0;
    for (k, ep) in rec.episodes.iter().enumerate() {
        let at = |step: usize| format!("episode {k} (seed {}), step {step}", ep.seed);
        let n = ep.frames.len();
        if ep.observed != ep.executed {
            return fail(
                "the gate is told of every executed action",
                at(ep.observed.len().min(ep.executed.len())),
                format!(
                    "{} steps, {} observed",
                    ep.executed.len(),
                    ep.observed.len()
                ),
            );
        }
        if ep.expert_calls.len() != n || ep.executed.len() != n || ep.requested.len() != n {
            return fail(
                "one expert query, one decision, one clip and one step per frame",
                at(0),
                format!(
                    "{} expert calls, {n} decisions, {} clips, {} steps",
                    ep.expert_calls.len(),
                    ep.requested.len(),
                    ep.executed.len()
                ),
            );
        }
        for (step, f) in ep.frames.iter().enumerate() {
            if f.step != step {
                return fail(
                    "steps are numbered from 0",
                    at(step),
                    format!("gate saw step {}", f.step),
                );
            }
            if f.expert_action != ep.expert_calls[step] {
                return fail(
                    "the gate is shown the expert's action",
                    at(step),
                    format!(
                        "shown {:?}, expert returned {:?}",
                        f.expert_action, ep.expert_calls[step]
                    ),
                );
            }
            let expected = match (&f.decision.perturbation, f.decision.controller) {
                (Some(p), _) => p,
                (None, Controller::Agent) => &f.agent_action,
                (None, Controller::Expert) => &f.expert_action,
            };
            if &ep.requested[step] != expected {
                return fail(
                    "the executed action is the agent's, the expert's, or the declared perturbation",
                    at(step),
                    format!("decision {:?}, executed {:?}", f.decision, ep.requested[step]),
                );
            }
            if ep.executed[step] != ep.clipped[step] {
                return fail(
                    "the environment is stepped with the action as it clips it",
                    at(step),
                    format!(
                        "clipped {:?}, stepped with {:?}",
                        ep.clipped[step], ep.executed[step]
                    ),
                );
            }
        }
        let wanted: Vec<usize> = (0..n).filter(|&s| ep.frames[s].decision.label).collect();
        let stored = collected
            .iter()
            .filter(|e| e.seed == ep.seed && e.round != crate::dataset::DEMONSTRATION_ROUND);
        let mut stored_steps = Vec::new();
        for e in stored {
            for frame in &e.frames {
                let s = frame.step;
                if s >= n {
                    return fail(
                        "labels come from visited frames",
                        at(s),
                        "no such frame".into(),
                    );
                }
                if frame.label != ep.expert_calls[s] {
                    return fail(
                        "labels always equal the expert's action",
                        at(s),
                        format!("label {:?}, expert {:?}", frame.label, ep.expert_calls[s]),
                    );
                }
                if frame.executed != ep.executed[s]
                    || frame.controller != ep.frames[s].decision.controller
                {
                    return fail(
                        "a stored frame records what was executed and who drove",
                        at(s),
                        format!("stored {:?}/{:?}", frame.executed, frame.controller),
                    );
                }
                stored_steps.push(s);
            }
        }
        if stored_steps != wanted {
            return fail(
                "labels are recorded exactly where the gate asks",
                at(0),
                format!("gate asked at {wanted:?}, dataset holds {stored_steps:?}"),
            );
        }
        labelled_in_dataset += stored_steps.len();
    }
    let new_frames = rec.dataset.len() - rec.demonstrations;
    if new_frames != labelled_in_dataset {
        return fail(
            "the dataset grows by exactly the labels collected",
            "the whole run".into(),
            format!(
                "{new_frames} new frames, {labelled_in_dataset} matched to the gate's requests"
            ),
        );
    }
    for stats in &rec.rounds {
        let r = stats.round;
        let at = || format!("round {r}");
        let frames: Vec<&super::FrameRecord> = rec.frames().filter(|f| f.round == r).collect();
        let count =
            |p: &dyn Fn(&super::FrameRecord) -> bool| frames.iter().filter(|f| p(f)).count();
        let labels = count(&|f| f.decision.label);
        if stats.labels > config.labels
            || (stats.labels < config.labels && stats.frames < config.frames)
        {
            return fail(
                "the label budget is respected exactly",
                at(),
                format!(
                    "{} labels (budget {}), {} frames (budget {})",
                    stats.labels, config.labels, stats.frames, config.frames
                ),
            );
        }
        if stats.frames > config.frames {
            return fail(
                "the frame budget is respected",
                at(),
                format!("{} frames", stats.frames),
            );
        }
        let switches = rec
            .episodes
            .iter()
            .filter(|e| e.frames.first().is_some_and(|f| f.round == r))
            .map(|e| {
                e.frames
                    .windows(2)
                    .filter(|w| w[0].decision.controller != w[1].decision.controller)
                    .count()
            })
            .sum::<usize>();
        let expected = (
            frames.len(),
            labels,
            count(&|f| f.decision.controller == Controller::Expert),
            count(&|f| f.decision.controller == Controller::Agent),
            count(&|f| f.decision.perturbation.is_some()),
            switches,
        );
        let got = (
            stats.frames,
            stats.labels,
            stats.expert_frames,
            stats.agent_frames,
            stats.perturbed_frames,
            stats.switches,
        );
        if expected != got {
            return fail(
                "effort accounting matches the frames (frames, labels, expert, agent, perturbed, switches)",
                at(),
                format!("recorded {expected:?}, stats {got:?}"),
            );
        }
    }
    Ok(())
}

/// Checks that gates from `make` never hand control to the expert and never
/// perturb (UAIL with η = ∞, DAgger with β = 0).
pub fn check_never_hands_over<T, G, F>(
    bed: &T,
    make: F,
    config: &ConformanceConfig,
) -> std::result::Result<Recording, ConformanceError>
where
    T: TestBed,
    G: AggregationPolicy,
    F: FnMut() -> G,
{
    check_every_decision(bed, make, config, "never hands over", |d| {
        d.controller == Controller::Agent && d.perturbation.is_none()
    })
}

/// Checks that gates from `make` always hand control to the expert (UAIL
/// with η = 0, DAgger with β = 1).
pub fn check_always_hands_over<T, G, F>(
    bed: &T,
    make: F,
    config: &ConformanceConfig,
) -> std::result::Result<Recording, ConformanceError>
where
    T: TestBed,
    G: AggregationPolicy,
    F: FnMut() -> G,
{
    check_every_decision(bed, make, config, "always hands over", |d| {
        d.controller == Controller::Expert
    })
}

/// Records gates from `make`, runs the general checks, then requires `holds`
/// of every decision (the first that breaks it is the violation).
fn check_every_decision<T, G, F>(
    bed: &T,
    mut make: F,
    config: &ConformanceConfig,
    property: &'static str,
    holds: impl Fn(&Decision) -> bool,
) -> std::result::Result<Recording, ConformanceError>
where
    T: TestBed,
    G: AggregationPolicy,
    F: FnMut() -> G,
{
    let rec = record(bed, &mut make, config)?;
    check_recording(&rec, config)?;
    if let Some(f) = rec.frames().find(|f| !holds(&f.decision)) {
        return Err(violation(
            &rec.gate,
            property,
            format!("round {}, step {}", f.round, f.step),
            format!("{:?}", f.decision),
        ));
    }
    Ok(rec)
}

/// Checks that gates from `make_a` and `make_b` produce the same rollouts,
/// decisions and data (DAgger with β = 1 is behaviour cloning).
pub fn check_equivalent<T, GA, FA, GB, FB>(
    bed: &T,
    mut make_a: FA,
    mut make_b: FB,
    config: &ConformanceConfig,
) -> std::result::Result<(), ConformanceError>
where
    T: TestBed,
    GA: AggregationPolicy,
    FA: FnMut() -> GA,
    GB: AggregationPolicy,
    FB: FnMut() -> GB,
{
    let a = record(bed, &mut make_a, config)?;
    let b = record(bed, &mut make_b, config)?;
    match first_difference(&a, &b) {
        None => Ok(()),
        Some((at, detail)) => Err(violation(
            &a.gate,
            "is equivalent to the other gate",
            at,
            format!("{detail} (other gate: `{}`)", b.gate),
        )),
    }
}

fn violation(gate: &str, rule: &'static str, at: String, detail: String) -> ConformanceError {
    ConformanceError::Violation {
        gate: gate.to_string(),
        rule,
        at,
        detail,
    }
}

/// Where two recordings first differ (gate names aside).
fn first_difference(a: &Recording, b: &Recording) -> Option<(String, String)> {
    if a.episodes.len() != b.episodes.len() {
        return Some((
            "the whole run".into(),
            format!("{} vs {} episodes", a.episodes.len(), b.episodes.len()),
        ));
    }
    for (k, (x, y)) in a.episodes.iter().zip(&b.episodes).enumerate() {
        if x == y {
            continue;
        }
        let step = (0..x.frames.len().min(y.frames.len()))
            .find(|&s| x.frames.get(s) != y.frames.get(s) || x.executed.get(s) != y.executed.get(s))
            .unwrap_or(x.frames.len().min(y.frames.len()));
        return Some((
            format!("episode {k}, step {step}"),
            format!(
                "{:?} vs {:?}",
                x.frames.get(step).map(|f| &f.decision),
                y.frames.get(step).map(|f| &f.decision)
            ),
        ));
    }
    if a.dataset != b.dataset {
        return Some(("the dataset".into(), "datasets differ".into()));
    }
    if a.rounds != b.rounds {
        return Some((
            "the round statistics".into(),
            format!("{:?} vs {:?}", a.rounds, b.rounds),
        ));
    }
    None
}
