//! Deep ensembles (Lakshminarayanan et al. 2017) of the branched network.

use super::{Bootstrap, EstimatorBuilder, Samples, UncertaintyEstimator};
use crate::dataset::Dataset;
use crate::env::{Action, Observation};
use crate::policy::network::{ActionConfig, ActionMode, NetworkPolicy};
use crate::policy::{NetworkLearner, NetworkLearnerConfig, Policy, TrainingStart};
use crate::rng::UailRng;
use crate::Result;

/// `K` networks, each initialised from its own seed and trained on its own
/// bootstrap resample of the data (built on [`Bootstrap`]); the samples of an
/// observation are the members' deterministic outputs.
///
/// Members always train from scratch (a warm start would chain them through
/// one another's weights) and act without dropout.
///
/// ```
/// use uail::dataset::{Dataset, Episode, Frame};
/// use uail::env::Observation;
/// use uail::policy::NetworkLearnerConfig;
/// use uail::rng::rng_from_seed;
/// use uail::uncertainty::{DeepEnsemble, UncertaintyEstimator};
///
/// let mut episode = Episode::new(0);
/// for step in 0..40 {
///     let x = step as f32 / 20.0 - 1.0;
///     episode.push(Frame::expert(Observation::from_features(vec![x]), vec![-x], step));
/// }
/// let data = Dataset::from_episodes([episode])?;
/// let mut config = NetworkLearnerConfig::default();
/// config.network.hidden = vec![8];
/// config.epochs = 3;
/// let mut members = DeepEnsemble::new(config, 3)?.fit(&data, 1)?;
/// let samples = members.sample(&Observation::from_features(vec![3.0]), &mut rng_from_seed(0))?;
/// assert_eq!(samples.len(), 3);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct DeepEnsemble {
    bootstrap: Bootstrap<NetworkLearner>,
}

impl DeepEnsemble {
    /// `members` (>= 2) networks trained with `config`.
    pub fn new(mut config: NetworkLearnerConfig, members: usize) -> Result<Self> {
        config.start = TrainingStart::Scratch;
        config.action = ActionConfig {
            mode: ActionMode::Deterministic,
            ..config.action
        };
        let learner = NetworkLearner::new(config)?;
        Ok(DeepEnsemble {
            bootstrap: Bootstrap::new(learner, members)?,
        })
    }

    /// Trains the members; member `k` uses `derive_seed(seed, k)`.
    ///
    /// Members train from scratch, each on its own copy of the learner, so
    /// they are independent: in a build with rayon (the `drive` feature)
    /// they train on rayon's pool, with the same members as one after
    /// another on one thread.
    pub fn fit(&mut self, dataset: &Dataset, seed: u64) -> Result<DeepEnsembleMembers> {
        #[cfg(feature = "drive")]
        let fitted = self.bootstrap.fit_parallel(dataset, seed)?;
        #[cfg(not(feature = "drive"))]
        let fitted = self.bootstrap.fit(dataset, seed)?;
        Ok(DeepEnsembleMembers {
            members: fitted.members().to_vec(),
        })
    }
}

impl<M> EstimatorBuilder<M> for DeepEnsemble {
    type Estimator = DeepEnsembleMembers;
    fn build(&mut self, _model: &M, dataset: &Dataset, seed: u64) -> Result<DeepEnsembleMembers> {
        self.fit(dataset, seed)
    }
}

/// The trained members of a [`DeepEnsemble`].
#[derive(Debug, Clone)]
pub struct DeepEnsembleMembers {
    members: Vec<NetworkPolicy>,
}

impl DeepEnsembleMembers {
    /// The members.
    pub fn members(&self) -> &[NetworkPolicy] {
        &self.members
    }
}

impl UncertaintyEstimator for DeepEnsembleMembers {
    fn num_samples(&self) -> usize {
        self.members.len()
    }

    fn sample(&mut self, observation: &Observation, rng: &mut UailRng) -> Result<Samples> {
        let mut sets = self.sample_batch(std::slice::from_ref(observation), rng)?;
        sets.pop().ok_or(crate::Error::EmptyDataset {
            what: "DeepEnsemble::sample",
        })
    }

    /// One batched deterministic pass per member over all observations.
    fn sample_batch(
        &mut self,
        observations: &[Observation],
        _rng: &mut UailRng,
    ) -> Result<Vec<Samples>> {
        let outputs = self
            .members
            .iter_mut()
            .map(|m| m.act_batch(observations))
            .collect::<Result<Vec<Vec<Action>>>>()?;
        (0..observations.len())
            .map(|i| {
                let rows: Vec<Action> = outputs.iter().map(|o| o[i].clone()).collect();
                Samples::from_rows(&rows)
            })
            .collect()
    }
}

/// The members' mean action, so the ensemble can drive as well as judge.
impl Policy for DeepEnsembleMembers {
    fn act(&mut self, observation: &Observation) -> Result<Action> {
        let mut rng = crate::rng::rng_from_seed(0);
        Ok(self.sample(observation, &mut rng)?.mean())
    }
}

#[cfg(all(test, feature = "drive"))]
mod tests {
    use super::*;
    use crate::dataset::{Episode, Frame};

    fn data() -> Dataset {
        let mut episode = Episode::new(0);
        for step in 0..80 {
            let x = step as f32 / 40.0 - 1.0;
            episode.push(Frame::expert(
                Observation::from_features(vec![x, x * x]),
                vec![-x, 0.5 * x],
                step,
            ));
        }
        Dataset::from_episodes([episode]).unwrap()
    }

    fn outputs(members: &mut DeepEnsembleMembers) -> Vec<f32> {
        let obs: Vec<Observation> = (0..9)
            .map(|i| {
                let x = i as f32 / 4.0 - 1.0;
                Observation::from_features(vec![x, x * x])
            })
            .collect();
        let sets = members
            .sample_batch(&obs, &mut crate::rng::rng_from_seed(0))
            .unwrap();
        sets.iter().flat_map(|s| s.values().to_vec()).collect()
    }

    /// The members trained on threads are the ones trained one after another
    /// on one thread by [`Bootstrap::fit`] (bit for bit), whatever the
    /// number of threads.
    #[test]
    fn members_on_threads_equal_members_one_by_one() {
        let mut config = NetworkLearnerConfig {
            epochs: 3,
            ..NetworkLearnerConfig::default()
        };
        config.network.hidden = vec![8];
        let data = data();
        let ensemble = DeepEnsemble::new(config, 4).unwrap();
        let mut sequential = ensemble.bootstrap.clone();
        let one_by_one = sequential.fit(&data, 7).unwrap();
        let mut reference = DeepEnsembleMembers {
            members: one_by_one.members().to_vec(),
        };
        let expected = outputs(&mut reference);
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let (mut copy, data) = (ensemble.clone(), &data);
            let mut fitted = pool.install(move || copy.fit(data, 7)).unwrap();
            assert_eq!(outputs(&mut fitted), expected, "{threads} threads");
        }
        // Another seed gives other members (the comparison can fail).
        let mut other = ensemble.clone().fit(&data, 8).unwrap();
        assert_ne!(outputs(&mut other), expected);
    }
}
