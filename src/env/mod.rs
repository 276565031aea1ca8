//! Environments: the task the learner must drive.
//!
//! In the paper the environment is the CARLA simulator (`P` in Algorithm 1): the
//! state `s_t` advances under whichever action the gate chose, the learner's
//! `π(s_t)` or the expert's `π*(s_t)`. `uail` follows Gymnasium's contract:
//! [`Environment::reset`] starts an episode from a seed (the same seed gives the
//! same episode), and [`Environment::step`] returns the next observation with
//! *separate* `terminated` (the task ended: crash, goal) and `truncated` (a time
//! limit cut it short) flags, plus the [`Event`]s of that step, which metrics
//! such as infractions per km read.
//!
//! ```
//! use uail::env::Environment;
//! use uail::tasks::{PointLane, PointLaneConfig};
//!
//! let mut env = PointLane::new(PointLaneConfig::default())?;
//! let first = env.reset(42)?;
//! let step = env.step(&[0.0])?;
//! assert_eq!(first.features.len(), step.observation.features.len());
//! assert!(!step.terminated);
//! // The same seed replays the same episode.
//! assert_eq!(env.reset(42)?, first);
//! # Ok::<(), uail::Error>(())
//! ```

mod event;
mod observation;

pub use event::{Event, InfractionKind};
pub use observation::{Image, Observation};

use crate::Result;

/// A continuous control vector (for driving: `[steer, throttle]` in [-1, 1]).
pub type Action = Vec<f32>;

/// What one call to [`Environment::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub observation: Observation,
    /// Task reward, if the environment defines one (imitation ignores it).
    pub reward: f64,
    /// The episode ended inside the task (goal reached, crash): do not bootstrap past it.
    pub terminated: bool,
    /// The episode was cut short from outside the task (a time limit).
    pub truncated: bool,
    /// What happened during the step: infractions, distance driven, goal reached.
    pub events: Vec<Event>,
}

impl Step {
    /// Whether the episode is over, for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A reproducible, episodic control task.
///
/// Implementations must be deterministic given the seed of [`reset`](Self::reset)
/// and the sequence of actions: the whole crate's reproducibility rests on it.
pub trait Environment {
    /// The length of the action vector [`step`](Self::step) accepts.
    fn action_dim(&self) -> usize;

    /// Starts a new episode whose randomness is fully determined by `seed`.
    fn reset(&mut self, seed: u64) -> Result<Observation>;

    /// Advances one control step under `action` (of length [`action_dim`](Self::action_dim)).
    fn step(&mut self, action: &[f32]) -> Result<Step>;

    /// Projects `action` onto the commands the environment takes (Gymnasium's
    /// `Box(low, high)` clip); the default leaves it as it is.
    ///
    /// The collectors call it on the chosen action before [`step`](Self::step)
    /// and record the result, so a dataset's executed action is the command
    /// that acted, not a DART perturbation or a network output past the
    /// limits. An environment that clamps inside `step` should clamp the same
    /// way here: `step(a)` and `step(clip(a))` must then do the same thing.
    ///
    /// ```
    /// use uail::env::Environment;
    /// use uail::tasks::{PointLane, PointLaneConfig};
    ///
    /// let env = PointLane::new(PointLaneConfig::default())?;
    /// let mut action = [1.7];
    /// env.clip_action(&mut action);
    /// assert_eq!(action, [1.0]);
    /// # Ok::<(), uail::Error>(())
    /// ```
    fn clip_action(&self, action: &mut [f32]) {
        let _ = action;
    }
}

/// Clamps every component into [-1, 1], the box both bundled tasks act in.
pub(crate) fn clamp_unit(action: &mut [f32]) {
    for value in action {
        *value = value.clamp(-1.0, 1.0);
    }
}

impl<E: Environment + ?Sized> Environment for &mut E {
    fn action_dim(&self) -> usize {
        (**self).action_dim()
    }
    fn reset(&mut self, seed: u64) -> Result<Observation> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step> {
        (**self).step(action)
    }
    fn clip_action(&self, action: &mut [f32]) {
        (**self).clip_action(action)
    }
}
