//! Guides: how to extend `uail` with parts of your own.
//!
//! | guide | for |
//! |---|---|
//! | [`custom_gate`] | a new data-aggregation algorithm: the gate's hooks and their order, the conformance suite, property tests |
//! | [`custom_estimator`] | an uncertainty estimator or score of your own: the `UncertaintyEstimator` contract, `check_estimator`, UAIL with it |
//! | [`custom_environment`] | a task of your own: the `Environment` contract and the event conventions evaluation and the loop's statistics rely on |
//! | [`network_settings`] | choosing `NetworkLearnerConfig` for a small task, and what the early-stopping warning means |
//!
//! The pages are the files `docs/CUSTOM_GATE.md`, `docs/CUSTOM_ESTIMATOR.md`,
//! `docs/CUSTOM_ENVIRONMENT.md` and `docs/NETWORK_SETTINGS.md`; their code
//! blocks run as doctests. A guide needs the features its examples use
//! (`testing` and `reproduce`'s for the gate guide, `testing` for the
//! estimator guide, `nn` for the network guide).

// Its last section joins a gate to `reproduce`.
#[cfg(all(
    feature = "testing",
    feature = "drive",
    feature = "nn",
    feature = "plots"
))]
#[doc = include_str!("../../docs/CUSTOM_GATE.md")]
pub mod custom_gate {}

#[cfg(feature = "testing")]
#[doc = include_str!("../../docs/CUSTOM_ESTIMATOR.md")]
pub mod custom_estimator {}

#[doc = include_str!("../../docs/CUSTOM_ENVIRONMENT.md")]
pub mod custom_environment {}

#[cfg(feature = "nn")]
#[doc = include_str!("../../docs/NETWORK_SETTINGS.md")]
pub mod network_settings {}
