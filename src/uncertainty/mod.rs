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
pub mod bench;
mod binning;
mod bootstrap;
mod ensemble;
mod mc_dropout;
mod paper_score;
mod trees;
mod variance;
mod window;

pub use alternatives::{ControlDeviation, EnsembleDisagreement};
pub use binning::{BinCount, Binning, Histogram};
pub use bootstrap::{Bootstrap, BootstrapEnsemble};
pub use ensemble::{DeepEnsemble, DeepEnsembleMembers};
pub use mc_dropout::{McDropout, McDropoutBuilder};
pub use paper_score::{mode_action, ControlTerms, PaperScore, PaperScoreConfig};
pub use trees::{bootstrapped_trees, TreeConfig, TreeLearner, TreePolicy};
pub use variance::SampleVariance;
pub use window::WindowedSum;

use crate::dataset::Dataset;
use crate::env::Observation;
use crate::error::{check_finite, check_len};
use crate::rng::UailRng;
use crate::{Error, Result};

/// `N` samples of a `dim`-dimensional action, stored row by row.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    dim: usize,
    values: Vec<f32>,
}

impl Samples {
    /// Samples from row-major `values` (`N * dim` of them, all finite, `N >= 1`).
    pub fn new(dim: usize, values: Vec<f32>) -> Result<Self> {
        if dim == 0 {
            return Err(Error::invalid("dim", 0, "must be >= 1"));
        }
        if values.is_empty() || !values.len().is_multiple_of(dim) {
            return Err(Error::DimensionMismatch {
                what: format!("samples of a {dim}-dimensional action"),
                expected: dim * (values.len() / dim).max(1),
                got: values.len(),
            });
        }
        check_finite(|| "uncertainty samples".into(), &values)?;
        Ok(Samples { dim, values })
    }

    /// Stacks equal-length sample rows.
    pub fn from_rows(rows: &[Vec<f32>]) -> Result<Self> {
        let dim = rows.first().map_or(0, Vec::len);
        let mut values = Vec::with_capacity(rows.len() * dim);
        for row in rows {
            check_len(|| "uncertainty sample row".into(), dim, row.len())?;
            values.extend_from_slice(row);
        }
        Samples::new(dim, values)
    }

    /// Number of samples `N`.
    pub fn len(&self) -> usize {
        self.values.len() / self.dim
    }

    /// Always false: a sample set holds at least one sample.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Action dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Sample `n`.
    pub fn row(&self, n: usize) -> &[f32] {
        &self.values[n * self.dim..(n + 1) * self.dim]
    }

    /// All samples of action component `j` (e.g. all steering samples).
    pub fn column(&self, j: usize) -> impl ExactSizeIterator<Item = f32> + '_ {
        self.values.iter().skip(j).step_by(self.dim).copied()
    }

    /// The per-component mean.
    pub fn mean(&self) -> Vec<f32> {
        (0..self.dim)
            .map(|j| (self.column(j).map(f64::from).sum::<f64>() / self.len() as f64) as f32)
            .collect()
    }

    /// The raw row-major values.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
}

/// Draws output samples whose spread measures the learner's uncertainty.
pub trait UncertaintyEstimator {
    /// Samples drawn per observation (`N`).
    fn num_samples(&self) -> usize;

    /// `N` samples for `observation`; all randomness (dropout masks) from `rng`.
    fn sample(&mut self, observation: &Observation, rng: &mut UailRng) -> Result<Samples>;

    /// Samples for many observations; override to batch them in one pass.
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
        Err(Error::User("no uncertainty estimator configured".into()))
    }
}

impl UncertaintyScore for NoUncertainty {
    fn score(&self, _: &Samples, _: Option<&Samples>) -> Result<f64> {
        Err(Error::User("no uncertainty score configured".into()))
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
