//! Experts: the demonstrator whose actions become labels (`π*` in the paper).
//!
//! An expert reads the environment itself, not the learner's observation: a
//! human driver sees the whole scene, and a simulated expert may use privileged
//! simulator state. It must answer in *any* state, including ones it would never
//! reach by itself, because DAgger and UAIL ask it to label the states the
//! learner drives into.
//!
//! ```
//! use uail::env::Environment;
//! use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
//! use uail::expert::Expert;
//!
//! let mut env = PointLane::new(PointLaneConfig::default())?;
//! env.reset(1)?;
//! let action = PointLaneExpert::default().act(&env)?;
//! assert_eq!(action.len(), env.action_dim());
//! # Ok::<(), uail::Error>(())
//! ```

use crate::env::{Action, Environment};
use crate::Result;

/// The demonstrator for environment `E`.
pub trait Expert<E: Environment + ?Sized> {
    /// Called at the start of every episode with that episode's seed (for
    /// experts with noise or internal state, such as a human-response model).
    fn reset(&mut self, seed: u64) {
        let _ = seed;
    }

    /// The expert's action in the environment's current state.
    fn act(&mut self, env: &E) -> Result<Action>;

    /// Told when control passes to (`true`) or from (`false`) the expert, so a
    /// model of a human can add a reaction delay after a takeover.
    fn on_control_change(&mut self, in_control: bool) {
        let _ = in_control;
    }
}

impl<E: Environment + ?Sized, X: Expert<E> + ?Sized> Expert<E> for &mut X {
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed)
    }
    fn act(&mut self, env: &E) -> Result<Action> {
        (**self).act(env)
    }
    fn on_control_change(&mut self, in_control: bool) {
        (**self).on_control_change(in_control)
    }
}
