//! MC-Dropout (Gal & Ghahramani 2016): the paper's estimator.

use super::{EstimatorBuilder, Samples, UncertaintyEstimator};
use crate::dataset::Dataset;
use crate::env::Observation;
use crate::limits::{check_count, MAX_SAMPLES};
use crate::policy::network::NetworkPolicy;
use crate::rng::UailRng;
use crate::Result;

/// `N` stochastic forward passes of a [`NetworkPolicy`] with dropout on,
/// drawn as one batched pass with an independent mask per row. Masks come
/// from the generator the caller passes, so the same seed gives the same
/// samples on any thread; each estimator owns its network clone.
///
/// ```
/// use uail::env::Observation;
/// use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
/// use uail::rng::rng_from_seed;
/// use uail::uncertainty::{McDropout, PaperScore, UncertaintyEstimator, UncertaintyScore};
///
/// let shape = InputShape { features: 16, image: None, actions: 2 };
/// let net = NetworkPolicy::init(NetworkConfig::default(), shape, ActionConfig::default(), 1)?;
/// let mut estimator = McDropout::new(net, 20)?;
/// let obs = Observation::from_features(vec![0.1; 16]);
/// let mut rng = rng_from_seed(7);
/// let before = estimator.sample(&obs, &mut rng)?;
/// let now = estimator.sample(&obs, &mut rng)?;
/// assert_eq!(now.len(), 20);
/// let u = PaperScore::default().score(&now, Some(&before))?;
/// assert!(u > 0.0);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct McDropout {
    policy: NetworkPolicy,
    samples: usize,
}

impl McDropout {
    /// `samples` (>= 1; the paper uses 20) passes of `policy`.
    pub fn new(policy: NetworkPolicy, samples: usize) -> Result<Self> {
        check_count("samples", samples, MAX_SAMPLES)?;
        Ok(McDropout { policy, samples })
    }

    /// The sampled network.
    pub fn policy(&self) -> &NetworkPolicy {
        &self.policy
    }
}

impl UncertaintyEstimator for McDropout {
    fn num_samples(&self) -> usize {
        self.samples
    }

    fn sample(&mut self, observation: &Observation, rng: &mut UailRng) -> Result<Samples> {
        self.policy.sample(observation, self.samples, rng)
    }

    fn sample_batch(
        &mut self,
        observations: &[Observation],
        rng: &mut UailRng,
    ) -> Result<Vec<Samples>> {
        self.policy.sample_batch(observations, self.samples, rng)
    }

    fn action_from_samples(&self, samples: &Samples) -> Option<Result<Vec<f32>>> {
        self.policy.action_from_samples(samples)
    }

    /// One forward pass for every lane, each lane's masks from its own generator.
    fn sample_each(
        &mut self,
        observations: &[&Observation],
        rngs: &mut [&mut UailRng],
    ) -> Vec<Result<Samples>> {
        self.policy.sample_each(observations, self.samples, rngs)
    }

    /// Masks come from the caller's generator only.
    fn independent_draws(&self) -> bool {
        true
    }
}

/// Builds a [`McDropout`] around each round's freshly trained network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct McDropoutBuilder {
    /// Samples per observation (`N`, default 20).
    pub samples: usize,
}

impl Default for McDropoutBuilder {
    fn default() -> Self {
        McDropoutBuilder { samples: 20 }
    }
}

impl EstimatorBuilder<NetworkPolicy> for McDropoutBuilder {
    type Estimator = McDropout;

    fn build(
        &mut self,
        model: &NetworkPolicy,
        _dataset: &Dataset,
        _seed: u64,
    ) -> Result<McDropout> {
        McDropout::new(model.clone(), self.samples)
    }
}
