//! Policies (the learner's `π`) and the learners that fit them.
//!
//! A [`Policy`] maps an [`Observation`] to an action. A [`Learner`] fits a policy
//! on a [`Dataset`] — step 1 of every round of the paper's Algorithm 1. Whether
//! it continues from the previous round's weights or starts afresh is the
//! learner's [`TrainingStart`] setting.
//!
//! ```
//! use uail::dataset::{Dataset, Episode, Frame};
//! use uail::env::Observation;
//! use uail::policy::{Learner, LinearLearner, Policy};
//!
//! // Two demonstrations of "steer against the offset".
//! let mut episode = Episode::new(0);
//! for (step, x) in [-1.0f32, -0.5, 0.5, 1.0].into_iter().enumerate() {
//!     episode.push(Frame::expert(Observation::from_features(vec![x]), vec![-x], step));
//! }
//! let mut dataset = Dataset::new();
//! dataset.push_episode(episode)?;
//! let mut policy = LinearLearner::default().fit(&dataset, 0)?;
//! let action = policy.act(&Observation::from_features(vec![0.8]))?;
//! assert!((action[0] + 0.8).abs() < 0.05);
//! # Ok::<(), uail::Error>(())
//! ```

mod linear;
#[cfg(feature = "nn")]
pub mod network;

pub use linear::{LinearLearner, LinearPolicy};
#[cfg(feature = "nn")]
pub use network::{NetworkLearner, NetworkLearnerConfig, NetworkPolicy};

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::env::{Action, Observation};
use crate::Result;

/// A controller acting on observations.
pub trait Policy {
    /// Called at the start of every episode; stochastic policies reseed here.
    fn reset(&mut self, seed: u64) {
        let _ = seed;
    }

    /// The action for `observation`.
    fn act(&mut self, observation: &Observation) -> Result<Action>;

    /// Actions for many observations at once (many environments stepped
    /// together). Override when batching is cheaper than a loop.
    fn act_batch(&mut self, observations: &[Observation]) -> Result<Vec<Action>> {
        observations.iter().map(|o| self.act(o)).collect()
    }

    /// A copy for one more environment stepped alongside (a lane of a
    /// [`BatchedCollector`](crate::aggregation::BatchedCollector)), or `None`
    /// (the default) when the policy's actions depend on more than the
    /// observation and the state [`reset`](Self::reset) sets, so that copies
    /// acting side by side would not act as the one policy does in turn.
    fn fork(&self) -> Option<Box<dyn Policy + Send>> {
        None
    }
}

impl<P: Policy + ?Sized> Policy for &mut P {
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed)
    }
    fn act(&mut self, observation: &Observation) -> Result<Action> {
        (**self).act(observation)
    }
    fn act_batch(&mut self, observations: &[Observation]) -> Result<Vec<Action>> {
        (**self).act_batch(observations)
    }
    fn fork(&self) -> Option<Box<dyn Policy + Send>> {
        (**self).fork()
    }
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed)
    }
    fn act(&mut self, observation: &Observation) -> Result<Action> {
        (**self).act(observation)
    }
    fn act_batch(&mut self, observations: &[Observation]) -> Result<Vec<Action>> {
        (**self).act_batch(observations)
    }
    fn fork(&self) -> Option<Box<dyn Policy + Send>> {
        (**self).fork()
    }
}

/// A policy that always answers zeros: the stand-in agent of pure
/// demonstrations, where the expert drives every frame and the agent's
/// action is never executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ZeroPolicy(pub usize);

impl Policy for ZeroPolicy {
    fn act(&mut self, _observation: &Observation) -> Result<Action> {
        Ok(vec![0.0; self.0])
    }
    fn fork(&self) -> Option<Box<dyn Policy + Send>> {
        Some(Box::new(*self))
    }
}

/// Fits policies on aggregated data.
pub trait Learner {
    /// The trained policy.
    type Model: Policy;

    /// Fits a policy on `dataset`; all randomness (initialisation, batch order)
    /// comes from `seed`.
    fn fit(&mut self, dataset: &Dataset, seed: u64) -> Result<Self::Model>;
}

/// Where each round's training starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainingStart {
    /// Continue from the previous round's parameters (imitation's DAgger).
    #[default]
    Warm,
    /// Re-initialise every round (ThriftyDAgger, DART).
    Scratch,
}
