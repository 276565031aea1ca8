//! Conformance testing for aggregation policies, your own included.
//!
//! [`check_gate`] runs gates through the generic loop ([`Aggregator::run`](crate::aggregation::Aggregator::run))
//! on a [`TestBed`] — by default [`PointLaneBed`]: the [`PointLane`](crate::tasks::PointLane) task, a
//! linear learner, a bootstrap ensemble for gates that use uncertainty; implement
//! the trait for your own task — records every frame, and checks
//! the rules any data-aggregation algorithm must keep: labels are the expert's
//! actions, the executed action is the agent's, the expert's or the gate's
//! declared perturbation, labels land exactly where the gate asked, the label
//! budget is exact, the effort accounting adds up, and the same seed replays
//! the same run. [`check_never_hands_over`], [`check_always_hands_over`] and
//! [`check_equivalent`] pin the degenerate settings of a threshold (UAIL with
//! η = ∞ or 0, DAgger with β = 1 as behaviour cloning). The [`strategies`]
//! feed proptest.
//!
//! ```
//! use uail::aggregation::Dagger;
//! use uail::testing::{check_gate, ConformanceConfig, PointLaneBed};
//!
//! let bed = PointLaneBed::default();
//! let report = check_gate(&bed, || Dagger::stochastic_mixing(0.4).unwrap(), &ConformanceConfig::default())
//!     .map_err(|e| e.to_string())?;
//! assert!(report.labels > 0);
//! # Ok::<(), String>(())
//! ```
//!
//! See the guide [`custom_gate`](crate::guide::custom_gate) for a walk-through with a gate of your own.
//!
//! [`check_estimator`] does the same for uncertainty estimators: sample
//! counts, the same seed giving the same samples (`sample_batch` included),
//! `sample_each` equal to the single calls, and the independence that
//! batched collection relies on; see the guide
//! [`custom_estimator`](crate::guide::custom_estimator).

mod bed;
mod conformance;
#[cfg(all(feature = "drive", feature = "nn"))]
mod drive_bed;
mod estimator;
mod recording;
pub mod strategies;

pub use bed::{BedParts, PointLaneBed, TestBed};
pub use conformance::{
    check_always_hands_over, check_equivalent, check_gate, check_never_hands_over, check_recording,
    record, ConformanceConfig, ConformanceError, ConformanceReport, Recording,
};
#[cfg(all(feature = "drive", feature = "nn"))]
pub use drive_bed::DriveBed;
pub use estimator::{check_estimator, EstimatorError, EstimatorReport};
pub use recording::{EpisodeRecord, FrameRecord};
