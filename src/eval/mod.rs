//! Policy evaluation: run an agent (a learner's [`Policy`] or an [`Expert`])
//! in any [`Environment`] for seeded episodes and summarise success,
//! distance and infractions the way CARLA's CoRL2017 benchmark does.
//!
//! Success is an episode with [`Event::GoalReached`]; distance is the sum of
//! [`Event::Progress`] metres; infractions are the [`Event::Infraction`]s by
//! kind. A summary's km per infraction is total km over total infractions,
//! reported as "> X km" ([`KmPerInfraction::lower_bound`]) when there are
//! none. Episodes carry an optional label (the driving suites use the
//! command of the case: left, right, straight) and summaries are also given
//! per label. Nothing here depends on the driving simulator.
//!
//! ```
//! use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
//! use uail::eval::{evaluate, EpisodeSpec, ExpertAgent};
//!
//! let mut env = PointLane::new(PointLaneConfig::default())?;
//! let mut agent = ExpertAgent(PointLaneExpert::default());
//! let specs: Vec<EpisodeSpec> = (0..3).map(|k| EpisodeSpec::new(k)).collect();
//! let report = evaluate(&mut env, &mut agent, &specs, 1_000)?;
//! assert_eq!(report.summary.episodes, 3);
//! # Ok::<(), uail::Error>(())
//! ```

use std::collections::BTreeMap;
use std::fmt;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::env::{Action, Environment, Event, Observation};
use crate::expert::Expert;
use crate::policy::Policy;
use crate::rng::{rng_from_seed, UailRng};
use crate::Result;

/// Something that drives an environment: sees the observation and, if it is
/// privileged, the environment itself.
pub trait Agent<E: Environment + ?Sized> {
    /// Called at the start of each episode with its seed.
    fn reset(&mut self, seed: u64);
    /// The action in the current state.
    fn act(&mut self, env: &E, observation: &Observation) -> Result<Action>;
}

/// A learner's policy as an agent (it sees only the observation).
#[derive(Debug, Clone)]
pub struct PolicyAgent<P>(pub P);

impl<E: Environment + ?Sized, P: Policy> Agent<E> for PolicyAgent<P> {
    fn reset(&mut self, seed: u64) {
        self.0.reset(seed)
    }
    fn act(&mut self, _env: &E, observation: &Observation) -> Result<Action> {
        self.0.act(observation)
    }
}

/// An expert as an agent (it reads the environment).
#[derive(Debug, Clone)]
pub struct ExpertAgent<X>(pub X);

impl<E: Environment + ?Sized, X: Expert<E>> Agent<E> for ExpertAgent<X> {
    fn reset(&mut self, seed: u64) {
        self.0.reset(seed)
    }
    fn act(&mut self, env: &E, _observation: &Observation) -> Result<Action> {
        self.0.act(env)
    }
}

/// Always the zero action (for driving: no steering, no throttle).
#[derive(Debug, Clone, Copy, Default)]
pub struct ZeroAgent;

impl<E: Environment + ?Sized> Agent<E> for ZeroAgent {
    fn reset(&mut self, _seed: u64) {}
    fn act(&mut self, env: &E, _observation: &Observation) -> Result<Action> {
        Ok(vec![0.0; env.action_dim()])
    }
}

/// Uniform random actions in [-1, 1], reseeded per episode.
#[derive(Debug, Clone)]
pub struct RandomAgent {
    rng: UailRng,
    /// Seed mixed into every episode's seed.
    pub seed: u64,
}

impl RandomAgent {
    /// A random agent whose episodes derive from `seed`.
    pub fn new(seed: u64) -> Self {
        RandomAgent {
            rng: rng_from_seed(seed),
            seed,
        }
    }
}

impl<E: Environment + ?Sized> Agent<E> for RandomAgent {
    fn reset(&mut self, seed: u64) {
        self.rng = rng_from_seed(crate::rng::derive_seed(seed, self.seed));
    }
    fn act(&mut self, env: &E, _observation: &Observation) -> Result<Action> {
        Ok((0..env.action_dim())
            .map(|_| self.rng.random_range(-1.0f32..=1.0))
            .collect())
    }
}

/// One episode to run: its seed and an optional label to group by.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeSpec {
    /// The seed passed to `reset`.
    pub seed: u64,
    /// A group label (for example the command of a driving case).
    pub label: Option<String>,
}

impl EpisodeSpec {
    /// An unlabelled episode.
    pub fn new(seed: u64) -> Self {
        EpisodeSpec { seed, label: None }
    }
    /// A labelled episode.
    pub fn labeled(seed: u64, label: impl Into<String>) -> Self {
        EpisodeSpec {
            seed,
            label: Some(label.into()),
        }
    }
}

/// What happened in one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeReport {
    /// The episode's seed.
    pub seed: u64,
    /// Its label.
    pub label: Option<String>,
    /// Whether the goal was reached.
    pub success: bool,
    /// Steps taken.
    pub steps: usize,
    /// Metres driven.
    pub distance_m: f64,
    /// Infractions by kind name.
    pub infractions: BTreeMap<String, usize>,
    /// Whether it ended inside the task (goal, crash).
    pub terminated: bool,
    /// Whether a time limit cut it.
    pub truncated: bool,
}

/// Km per infraction; a lower bound ("> X km") when there were none.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KmPerInfraction {
    /// Km divided by infractions, or the km driven when there were none.
    pub km: f64,
    /// True when no infraction happened, so the true figure is above `km`.
    pub lower_bound: bool,
}

impl KmPerInfraction {
    /// From totals.
    pub fn new(km: f64, infractions: usize) -> Self {
        if infractions == 0 {
            KmPerInfraction {
                km,
                lower_bound: true,
            }
        } else {
            KmPerInfraction {
                km: km / infractions as f64,
                lower_bound: false,
            }
        }
    }
}

impl fmt::Display for KmPerInfraction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.lower_bound {
            write!(f, "> {:.3} km", self.km)
        } else {
            write!(f, "{:.3} km", self.km)
        }
    }
}

/// Totals over a group of episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Episodes.
    pub episodes: usize,
    /// Successful episodes.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Km driven.
    pub distance_km: f64,
    /// Infractions by kind.
    pub infractions: BTreeMap<String, usize>,
    /// All infractions.
    pub total_infractions: usize,
    /// Km per infraction over all kinds.
    pub km_per_infraction: KmPerInfraction,
    /// Km per infraction of each kind seen in any episode (and of every
    /// kind in `kinds` passed to [`summarize_with_kinds`]).
    pub km_per_infraction_by_kind: BTreeMap<String, KmPerInfraction>,
    /// "> X km" / "X km" rendering of `km_per_infraction`.
    pub km_per_infraction_text: String,
}

/// A summary plus per-label summaries and the episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Over all episodes.
    pub summary: Summary,
    /// Per label.
    pub by_label: BTreeMap<String, Summary>,
    /// Each episode.
    pub episodes: Vec<EpisodeReport>,
}

/// Runs one episode of at most `max_steps` steps.
pub fn run_episode<E: Environment + ?Sized, A: Agent<E> + ?Sized>(
    env: &mut E,
    agent: &mut A,
    spec: &EpisodeSpec,
    max_steps: usize,
) -> Result<EpisodeReport> {
    let mut observation = env.reset(spec.seed)?;
    agent.reset(spec.seed);
    let mut report = EpisodeReport {
        seed: spec.seed,
        label: spec.label.clone(),
        success: false,
        steps: 0,
        distance_m: 0.0,
        infractions: BTreeMap::new(),
        terminated: false,
        truncated: false,
    };
    while report.steps < max_steps {
        let action = agent.act(env, &observation)?;
        let step = env.step(&action)?;
        report.steps += 1;
        for event in &step.events {
            match event {
                Event::Progress { meters } => report.distance_m += meters,
                Event::Infraction(kind) => {
                    *report.infractions.entry(kind.to_string()).or_insert(0) += 1
                }
                Event::GoalReached => report.success = true,
            }
        }
        observation = step.observation;
        if step.terminated || step.truncated {
            report.terminated = step.terminated;
            report.truncated = step.truncated;
            break;
        }
    }
    if !report.terminated && !report.truncated {
        report.truncated = true;
    }
    Ok(report)
}

/// Runs `episodes` one after another and summarises them.
pub fn evaluate<E: Environment + ?Sized, A: Agent<E> + ?Sized>(
    env: &mut E,
    agent: &mut A,
    episodes: &[EpisodeSpec],
    max_steps: usize,
) -> Result<EvalReport> {
    let reports = episodes
        .iter()
        .map(|spec| run_episode(env, agent, spec, max_steps))
        .collect::<Result<Vec<_>>>()?;
    Ok(report(reports, &[]))
}

/// Summary, per-label summaries and episodes; `kinds` lists infraction kinds
/// to report even when they never occur.
pub fn report(episodes: Vec<EpisodeReport>, kinds: &[&str]) -> EvalReport {
    let summary = summarize_with_kinds(&episodes, kinds);
    let mut labels: BTreeMap<String, Vec<EpisodeReport>> = BTreeMap::new();
    for e in &episodes {
        if let Some(l) = &e.label {
            labels.entry(l.clone()).or_default().push(e.clone());
        }
    }
    let by_label = labels
        .into_iter()
        .map(|(l, eps)| (l, summarize_with_kinds(&eps, kinds)))
        .collect();
    EvalReport {
        summary,
        by_label,
        episodes,
    }
}

/// Totals over `episodes`.
pub fn summarize(episodes: &[EpisodeReport]) -> Summary {
    summarize_with_kinds(episodes, &[])
}

/// Totals over `episodes`, listing every kind in `kinds` even at zero.
pub fn summarize_with_kinds(episodes: &[EpisodeReport], kinds: &[&str]) -> Summary {
    let n = episodes.len();
    let successes = episodes.iter().filter(|e| e.success).count();
    let distance_km = episodes.iter().map(|e| e.distance_m).sum::<f64>() / 1000.0;
    let mut infractions: BTreeMap<String, usize> =
        kinds.iter().map(|k| (k.to_string(), 0)).collect();
    for e in episodes {
        for (k, c) in &e.infractions {
            *infractions.entry(k.clone()).or_insert(0) += c;
        }
    }
    let total: usize = infractions.values().sum();
    let km_per_infraction = KmPerInfraction::new(distance_km, total);
    Summary {
        episodes: n,
        successes,
        success_rate: if n == 0 {
            0.0
        } else {
            successes as f64 / n as f64
        },
        distance_km,
        km_per_infraction_by_kind: infractions
            .iter()
            .map(|(k, &c)| (k.clone(), KmPerInfraction::new(distance_km, c)))
            .collect(),
        infractions,
        total_infractions: total,
        km_per_infraction,
        km_per_infraction_text: km_per_infraction.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::{PointLane, PointLaneConfig};

    fn ep(success: bool, m: f64, inf: &[(&str, usize)], label: &str) -> EpisodeReport {
        EpisodeReport {
            seed: 0,
            label: Some(label.into()),
            success,
            steps: 1,
            distance_m: m,
            infractions: inf.iter().map(|(k, c)| (k.to_string(), *c)).collect(),
            terminated: success,
            truncated: !success,
        }
    }

    #[test]
    fn km_per_infraction_and_lower_bound() {
        let r = report(
            vec![
                ep(true, 500.0, &[], "left"),
                ep(false, 1500.0, &[("offroad", 2)], "right"),
            ],
            &["collision"],
        );
        assert_eq!(r.summary.success_rate, 0.5);
        assert!((r.summary.distance_km - 2.0).abs() < 1e-12);
        assert_eq!(
            r.summary.km_per_infraction,
            KmPerInfraction {
                km: 1.0,
                lower_bound: false
            }
        );
        assert_eq!(r.summary.infractions["collision"], 0);
        assert_eq!(
            r.summary.km_per_infraction_by_kind["collision"].to_string(),
            "> 2.000 km"
        );
        assert_eq!(r.by_label["left"].km_per_infraction_text, "> 0.500 km");
        assert_eq!(r.by_label["right"].success_rate, 0.0);
    }

    #[test]
    fn zero_agent_runs_in_any_env() {
        let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
        let r = run_episode(&mut env, &mut ZeroAgent, &EpisodeSpec::new(1), 50).unwrap();
        assert!(r.steps <= 50);
    }
}
