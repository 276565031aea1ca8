//! The front door: `use uail::prelude::*;` brings the traits you implement
//! and the types their methods take.
//!
//! ```
//! use uail::prelude::*;
//!
//! /// A gate of your own, with nothing else imported.
//! struct AlwaysExpert;
//!
//! impl AggregationPolicy for AlwaysExpert {
//!     fn name(&self) -> &str { "always-expert" }
//!     fn decide(&mut self, _input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
//!         Ok(Decision::new(Controller::Expert))
//!     }
//! }
//! # let _ = AlwaysExpert;
//! ```

#[doc(no_inline)]
pub use crate::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, Both, Budget, Controller, Decision, Either,
    FirstThen, FrameUncertainty, GateInput, HeldOut, RoundContext, StepFeedback, TargetRate,
    Thresholds, Windowed,
};
#[doc(no_inline)]
pub use crate::dataset::{Dataset, Episode, EpisodeSink, Frame, RoundStats, DEMONSTRATION_ROUND};
#[doc(no_inline)]
pub use crate::env::{Action, Environment, Event, Image, InfractionKind, Observation, Step};
#[doc(no_inline)]
pub use crate::expert::Expert;
#[doc(no_inline)]
pub use crate::policy::{Learner, Policy};
#[doc(no_inline)]
pub use crate::rng::{derive_seed, episode_seed, rng_from_seed, UailRng};
#[doc(no_inline)]
pub use crate::samples::Samples;
#[doc(no_inline)]
pub use crate::uncertainty::{EstimatorBuilder, UncertaintyEstimator, UncertaintyScore};
#[doc(no_inline)]
pub use crate::{Error, Result};
