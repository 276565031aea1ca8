//! # uail — active imitation learning by data aggregation
//!
//! `uail` implements *Uncertainty-Aware Data Aggregation for Deep Imitation
//! Learning* (Cui, Isele, Niekum & Fujimura, ICRA 2019) and the DAgger family
//! it is compared with, as swappable parts:
//!
//! | part | trait | module |
//! |---|---|---|
//! | the task | [`Environment`](env::Environment) | [`env`](mod@env) |
//! | the demonstrator | [`Expert`](expert::Expert) | [`expert`] |
//! | the learner | [`Policy`](policy::Policy), [`Learner`](policy::Learner) | [`policy`] |
//! | "does it know?" | [`UncertaintyEstimator`](uncertainty::UncertaintyEstimator), [`UncertaintyScore`](uncertainty::UncertaintyScore) | [`uncertainty`] |
//! | the gate | [`AggregationPolicy`](aggregation::AggregationPolicy) | [`aggregation`] |
//! | the data | [`Dataset`](dataset::Dataset) | [`dataset`] |
//!
//! [`Aggregator`](aggregation::Aggregator) runs the paper's Algorithm 1 over
//! any combination of them. [`prelude`] imports the traits and the types
//! their methods take; the [`guide`] pages walk through a gate, an
//! environment and network settings of your own.
//!
//! Cargo features (all on by default): `drive` (the driving simulator),
//! `nn` (burn networks, MC-Dropout, deep ensembles), `plots` (figures),
//! `testing` (the conformance suite and proptest strategies), `cli` (the
//! `uail` binary and `reproduce`), `ui` (`uail drive-ui`). With
//! `default-features = false` the traits, the loop, every gate and the
//! linear and tree learners remain.
//!
//! ```
//! use uail::aggregation::{AggregationConfig, Aggregator, Budget, Uail, UailConfig};
//! use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
//! use uail::policy::LinearLearner;
//! use uail::uncertainty::{Bootstrap, SampleVariance};
//!
//! let mut aggregator = Aggregator::new(
//!     PointLane::new(PointLaneConfig::default())?,
//!     PointLaneExpert::default(),
//!     LinearLearner::default(),
//!     Uail::new(UailConfig { eta: 0.05, window: 5 })?,
//! )
//! .with_uncertainty(Bootstrap::new(LinearLearner::default(), 5)?, SampleVariance);
//! let mut dataset = aggregator.demonstrations(Budget::frames(200), 7)?;
//! let config = AggregationConfig { rounds: 2, budget: Budget::labels(200, 2_000), ..Default::default() };
//! let outcome = aggregator.run(&mut dataset, &config)?;
//! println!("expert drove {:.0}% of round 2", 100.0 * outcome.rounds[1].expert_share());
//! # Ok::<(), uail::Error>(())
//! ```
#![warn(missing_docs)]

pub mod aggregation;
#[cfg(feature = "cli")]
pub mod cli;
pub mod dataset;
#[cfg(feature = "drive")]
pub mod drive;
pub mod env;
pub mod error;
pub mod eval;
pub mod expert;
pub mod files;
pub mod guide;
#[cfg(feature = "ui")]
pub mod human;
pub mod limits;
pub mod policy;
pub mod prelude;
pub mod report;
#[cfg(all(feature = "drive", feature = "nn", feature = "plots"))]
pub mod reproduce;
pub mod rng;
pub mod samples;
pub mod tasks;
#[cfg(feature = "testing")]
pub mod testing;
pub mod uncertainty;

pub use error::{Error, Result};

// Runs the README's example as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
