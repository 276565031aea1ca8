//! Bootstrap ensembles of any learner.

use super::{EstimatorBuilder, Samples, UncertaintyEstimator};
use crate::dataset::Dataset;
use crate::env::Observation;
use crate::error::check_positive;
use crate::policy::{Learner, Policy};
use crate::rng::{derive_seed, UailRng};
use crate::Result;

/// Builds a [`BootstrapEnsemble`]: `members` copies of a learner, each fitted on
/// its own bootstrap resample of the dataset (Breiman's bagging; with neural
/// learners this is Lakshminarayanan et al.'s deep ensemble).
#[derive(Debug, Clone)]
pub struct Bootstrap<L> {
    learner: L,
    members: usize,
}

impl<L: Learner> Bootstrap<L> {
    /// An ensemble of `members` (>= 2) fits of `learner`.
    pub fn new(learner: L, members: usize) -> Result<Self> {
        check_positive("members", members)?;
        if members < 2 {
            return Err(crate::Error::invalid(
                "members",
                members,
                "an ensemble needs >= 2 members",
            ));
        }
        Ok(Bootstrap { learner, members })
    }

    /// Fits the members on resamples of `dataset`.
    pub fn fit(&mut self, dataset: &Dataset, seed: u64) -> Result<BootstrapEnsemble<L::Model>> {
        let members = (0..self.members)
            .map(|k| Self::fit_member(&mut self.learner, dataset, seed, k))
            .collect::<Result<_>>()?;
        Ok(BootstrapEnsemble { members })
    }

    /// Member `k` of [`fit`](Self::fit): `learner` fitted on the `k`-th
    /// resample of `dataset`, both from `seed`.
    fn fit_member(learner: &mut L, dataset: &Dataset, seed: u64, k: usize) -> Result<L::Model> {
        let member_seed = derive_seed(seed, k as u64);
        let resample = dataset.bootstrap(member_seed)?;
        learner.fit(&resample, derive_seed(member_seed, 1))
    }
}

#[cfg(feature = "drive")]
impl<L: Learner + Clone + Send> Bootstrap<L>
where
    L::Model: Send,
{
    /// [`fit`](Self::fit) with the members on rayon's pool, each from its own
    /// copy of the learner: the same members, for learners whose fit does not
    /// depend on earlier fits (neural ones that train from scratch).
    pub fn fit_parallel(
        &self,
        dataset: &Dataset,
        seed: u64,
    ) -> Result<BootstrapEnsemble<L::Model>> {
        use rayon::prelude::*;
        // Copied here: a learner (a burn module) may be `Send` but not `Sync`.
        let jobs: Vec<(usize, L)> = (0..self.members)
            .map(|k| (k, self.learner.clone()))
            .collect();
        let members: Vec<Result<L::Model>> = jobs
            .into_par_iter()
            .map(|(k, mut learner)| Self::fit_member(&mut learner, dataset, seed, k))
            .collect();
        Ok(BootstrapEnsemble {
            members: members.into_iter().collect::<Result<_>>()?,
        })
    }
}

impl<M, L: Learner> EstimatorBuilder<M> for Bootstrap<L> {
    type Estimator = BootstrapEnsemble<L::Model>;
    fn build(&mut self, _model: &M, dataset: &Dataset, seed: u64) -> Result<Self::Estimator> {
        self.fit(dataset, seed)
    }
}

/// Fitted ensemble members; each sample is one member's action.
#[derive(Debug, Clone)]
pub struct BootstrapEnsemble<P> {
    members: Vec<P>,
}

impl<P> BootstrapEnsemble<P> {
    /// The fitted members.
    pub fn members(&self) -> &[P] {
        &self.members
    }
}

impl<P: Policy> UncertaintyEstimator for BootstrapEnsemble<P> {
    fn num_samples(&self) -> usize {
        self.members.len()
    }

    fn sample(&mut self, observation: &Observation, _rng: &mut UailRng) -> Result<Samples> {
        let rows = self
            .members
            .iter_mut()
            .map(|m| m.act(observation))
            .collect::<Result<Vec<_>>>()?;
        Samples::from_rows(&rows)
    }
}

/// The ensemble's mean action, so it can drive as well as judge.
impl<P: Policy> Policy for BootstrapEnsemble<P> {
    fn act(&mut self, observation: &Observation) -> Result<Vec<f32>> {
        let mut rng = crate::rng::rng_from_seed(0);
        Ok(self.sample(observation, &mut rng)?.mean())
    }
}
