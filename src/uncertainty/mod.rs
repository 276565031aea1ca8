//! Uncertainty: how much the learner knows it does not know.
//!
//! Two independent pieces, so either can be swapped:
//!
//! - an [`UncertaintyEstimator`] draws `N` output samples for one observation —
//!   MC-Dropout's stochastic forward passes (the paper uses `N = 20`), a deep
//!   ensemble's members, a bag of trees;
//! - an [`UncertaintyScore`] turns the sample sets of the current and previous
//!   step into one number — the paper's `U`, built from entropy, variation
//!   ratio, deviation from the mode and temporal divergence, or a plain variance.
//!
//! Estimators are rebuilt each aggregation round from the freshly trained model
//! by an [`EstimatorBuilder`].
//!
//! ```
//! use uail::uncertainty::{SampleVariance, Samples, UncertaintyScore};
//!
//! // Four samples of a 1-D action.
//! let samples = Samples::new(1, vec![0.0, 0.0, 1.0, 1.0])?;
//! let score = SampleVariance.score(&samples, None)?;
//! assert!((score - 1.0 / 3.0).abs() < 1e-9);
//! # Ok::<(), uail::Error>(())
//! ```

mod alternatives;
#[cfg(feature = "nn")]
pub mod bench;
mod bootstrap;
#[cfg(feature = "nn")]
mod ensemble;
#[cfg(feature = "nn")]
mod mc_dropout;
mod paper_score;
mod trees;
mod variance;
mod window;

pub use crate::samples::{mode_action, BinCount, Binning, Histogram, Samples};
pub use alternatives::{ControlDeviation, EnsembleDisagreement};
pub use bootstrap::{Bootstrap, BootstrapEnsemble};
#[cfg(feature = "nn")]
pub use ensemble::{DeepEnsemble, DeepEnsembleMembers};
#[cfg(feature = "nn")]
pub use mc_dropout::{McDropout, McDropoutBuilder};
pub use paper_score::{ControlTerms, PaperScore, PaperScoreConfig};
pub use trees::{bootstrapped_trees, TreeConfig, TreeLearner, TreePolicy};
pub use variance::SampleVariance;
pub use window::WindowedSum;

use crate::dataset::Dataset;
use crate::env::Observation;
use crate::rng::UailRng;
use crate::{Error, Result};

/// Draws output samples whose spread measures the learner's uncertainty.
pub trait UncertaintyEstimator {
    /// Samples drawn per observation (`N`).
    fn num_samples(&self) -> usize;

    /// `N` samples for `observation`; all randomness (dropout masks) from `rng`.
    fn sample(&mut self, observation: &Observation, rng: &mut UailRng) -> Result<Samples>;

    /// Samples for many observations from one generator; override to batch
    /// them in one pass. Like `sample`, a function of the observations and
    /// the generator's state; the draws may be ordered differently from the
    /// `sample` calls' (MC-Dropout draws all the observations' masks at once),
    /// so the sets need not equal them.
    fn sample_batch(
        &mut self,
        observations: &[Observation],
        rng: &mut UailRng,
    ) -> Result<Vec<Samples>> {
        observations.iter().map(|o| self.sample(o, rng)).collect()
    }

    /// The action the estimator's own policy takes on this draw of `samples`
    /// (MC-Dropout: the wrapped network's mode or mean of the samples), or
    /// `None` when its samples are not its policy's action draws. A collector
    /// that gets `Some` acts on the same samples it scores, one draw per frame.
    fn action_from_samples(&self, samples: &Samples) -> Option<Result<Vec<f32>>> {
        let _ = samples;
        None
    }

    /// Sample sets for several observations, each from its own generator:
    /// entry `i` is what `sample(observations[i], rngs[i])` returns, and
    /// `rngs[i]` advances as that call advances it (one call per lockstep
    /// step of a [`BatchedCollector`](crate::aggregation::BatchedCollector)).
    /// Override to batch the work; keep the results equal to the loop.
    fn sample_each(
        &mut self,
        observations: &[&Observation],
        rngs: &mut [&mut UailRng],
    ) -> Vec<Result<Samples>> {
        observations
            .iter()
            .zip(rngs.iter_mut())
            .map(|(o, rng)| self.sample(o, rng))
            .collect()
    }

    /// Whether a sample set depends only on its observation and generator,
    /// not on the calls before it (default `false`: an estimator whose
    /// members keep a generator of their own across calls). Batched
    /// collection interleaves the calls of several episodes and needs `true`.
    fn independent_draws(&self) -> bool {
        false
    }
}

impl<U: UncertaintyEstimator + ?Sized> UncertaintyEstimator for Box<U> {
    fn num_samples(&self) -> usize {
        (**self).num_samples()
    }
    fn sample(&mut self, observation: &Observation, rng: &mut UailRng) -> Result<Samples> {
        (**self).sample(observation, rng)
    }
    fn sample_batch(
        &mut self,
        observations: &[Observation],
        rng: &mut UailRng,
    ) -> Result<Vec<Samples>> {
        (**self).sample_batch(observations, rng)
    }
    fn action_from_samples(&self, samples: &Samples) -> Option<Result<Vec<f32>>> {
        (**self).action_from_samples(samples)
    }
    fn sample_each(
        &mut self,
        observations: &[&Observation],
        rngs: &mut [&mut UailRng],
    ) -> Vec<Result<Samples>> {
        (**self).sample_each(observations, rngs)
    }
    fn independent_draws(&self) -> bool {
        (**self).independent_draws()
    }
}

/// Turns the sample sets of consecutive steps into one scalar (higher = less sure).
pub trait UncertaintyScore {
    /// The score of the current step, given the previous step's samples
    /// (`None` at the first step of an episode).
    fn score(&self, current: &Samples, previous: Option<&Samples>) -> Result<f64>;
}

impl<S: UncertaintyScore + ?Sized> UncertaintyScore for &S {
    fn score(&self, current: &Samples, previous: Option<&Samples>) -> Result<f64> {
        (**self).score(current, previous)
    }
}

/// Builds the round's estimator from the freshly trained model.
///
/// MC-Dropout wraps the model's own network; a bootstrap ensemble ignores the
/// model and fits its members on the dataset. Closures
/// `FnMut(&M, &Dataset, u64) -> Result<E>` are builders too.
#[diagnostic::on_unimplemented(
    message = "`{Self}` cannot build an uncertainty estimator for models of type `{M}`",
    label = "this builds estimators for another learner's models",
    note = "`Aggregator::with_uncertainty` needs a builder for the models its learner fits: \
            `McDropoutBuilder` for `NetworkLearner`, `Bootstrap::new(learner, k)` around \
            the same learner, or a closure `|model: &M, dataset: &Dataset, seed: u64| ...`"
)]
pub trait EstimatorBuilder<M> {
    /// The estimator built.
    type Estimator: UncertaintyEstimator;

    /// An estimator for `model`, trained on `dataset` where it needs training.
    fn build(&mut self, model: &M, dataset: &Dataset, seed: u64) -> Result<Self::Estimator>;
}

impl<M, E, F> EstimatorBuilder<M> for F
where
    E: UncertaintyEstimator,
    F: FnMut(&M, &Dataset, u64) -> Result<E>,
{
    type Estimator = E;
    fn build(&mut self, model: &M, dataset: &Dataset, seed: u64) -> Result<E> {
        self(model, dataset, seed)
    }
}

/// The estimator of a run configured without uncertainty; never sampled.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoUncertainty;

impl UncertaintyEstimator for NoUncertainty {
    fn num_samples(&self) -> usize {
        0
    }
    fn sample(&mut self, _: &Observation, _: &mut UailRng) -> Result<Samples> {
        Err(Error::Internal {
            what: "NoUncertainty",
            reason: "sampled, but no uncertainty estimator is configured".into(),
        })
    }
}

impl UncertaintyScore for NoUncertainty {
    fn score(&self, _: &Samples, _: Option<&Samples>) -> Result<f64> {
        Err(Error::Internal {
            what: "NoUncertainty",
            reason: "scored, but no uncertainty score is configured".into(),
        })
    }
}

impl<M> EstimatorBuilder<M> for NoUncertainty {
    type Estimator = NoUncertainty;
    fn build(&mut self, _: &M, _: &Dataset, _: u64) -> Result<NoUncertainty> {
        Ok(NoUncertainty)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_check_their_shape() {
        let s = Samples::new(2, vec![1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s.row(1), &[3.0, 4.0]);
        assert_eq!(s.column(1).collect::<Vec<_>>(), vec![2.0, 4.0]);
        assert_eq!(s.mean(), vec![2.0, 3.0]);
        assert!(Samples::new(2, vec![1.0, 2.0, 3.0]).is_err());
        assert!(Samples::new(2, vec![]).is_err());
        assert!(Samples::new(0, vec![1.0]).is_err());
        assert!(matches!(
            Samples::new(1, vec![f32::INFINITY]),
            Err(Error::NonFinite { .. })
        ));
        assert!(Samples::from_rows(&[vec![1.0], vec![1.0, 2.0]]).is_err());
    }
}
