//! Bootstrapped regression trees: a non-neural estimator behind the same traits.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smartcore::linalg::basic::matrix::DenseMatrix;
use smartcore::tree::decision_tree_regressor::{
    DecisionTreeRegressor, DecisionTreeRegressorParameters,
};

use super::Bootstrap;
use crate::dataset::Dataset;
use crate::env::{Action, Observation};
use crate::error::{check_finite, check_len, check_positive};
use crate::policy::{Learner, Policy};
use crate::{Error, Result};

type Tree = DecisionTreeRegressor<f64, f64, DenseMatrix<f64>, Vec<f64>>;

/// Fits one CART regression tree per action component (smartcore's
/// `DecisionTreeRegressor`) on the observation features plus the command.
///
/// Bagged with [`Bootstrap`] it is a random-forest-like estimator whose
/// per-tree predictions are the samples — which smartcore's own random forest
/// does not expose.
///
/// ```
/// use uail::dataset::{Dataset, Episode, Frame};
/// use uail::env::Observation;
/// use uail::rng::rng_from_seed;
/// use uail::uncertainty::{bootstrapped_trees, TreeConfig, UncertaintyEstimator};
///
/// let mut episode = Episode::new(0);
/// for step in 0..50 {
///     let x = step as f32 / 25.0 - 1.0;
///     episode.push(Frame::expert(Observation::from_features(vec![x]), vec![x * x], step));
/// }
/// let data = Dataset::from_episodes([episode])?;
/// let mut bag = bootstrapped_trees(TreeConfig::default(), 10)?.fit(&data, 3)?;
/// let s = bag.sample(&Observation::from_features(vec![0.5]), &mut rng_from_seed(0))?;
/// assert_eq!(s.len(), 10);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeLearner {
    /// Tree parameters.
    pub config: TreeConfig,
}

/// Parameters of [`TreeLearner`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TreeConfig {
    /// Maximum depth (`None`: grow until leaves are pure or too small).
    pub max_depth: Option<u16>,
    /// Fewest frames in a leaf.
    pub min_samples_leaf: usize,
    /// Fewest frames in a node that may be split.
    pub min_samples_split: usize,
}

impl Default for TreeConfig {
    fn default() -> Self {
        TreeConfig {
            max_depth: Some(10),
            min_samples_leaf: 2,
            min_samples_split: 4,
        }
    }
}

impl TreeConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.max_depth == Some(0) {
            return Err(Error::invalid("max_depth", 0, "must be >= 1"));
        }
        check_positive("min_samples_leaf", self.min_samples_leaf)?;
        if self.min_samples_split < 2 {
            return Err(Error::invalid(
                "min_samples_split",
                self.min_samples_split,
                "must be >= 2",
            ));
        }
        Ok(())
    }
}

/// A fitted [`TreeLearner`]: one tree per action component.
#[derive(Debug, Clone)]
pub struct TreePolicy {
    trees: Arc<Vec<Tree>>,
    features: usize,
}

fn row(observation: &Observation) -> Vec<f64> {
    observation
        .features
        .iter()
        .map(|&v| f64::from(v))
        .chain(std::iter::once(f64::from(observation.command)))
        .collect()
}

fn failed(e: smartcore::error::Failed) -> Error {
    Error::Solver {
        what: "decision tree",
        source: Box::new(e),
    }
}

impl Learner for TreeLearner {
    type Model = TreePolicy;

    fn fit(&mut self, dataset: &Dataset, seed: u64) -> Result<TreePolicy> {
        self.config.validate()?;
        let (Some(features), Some(actions)) = (dataset.feature_dim(), dataset.action_dim()) else {
            return Err(Error::EmptyDataset {
                what: "TreeLearner",
            });
        };
        let rows: Vec<Vec<f64>> = dataset.frames().map(|f| row(&f.observation)).collect();
        let x = DenseMatrix::from_2d_vec(&rows).map_err(failed)?;
        let mut params = DecisionTreeRegressorParameters::default()
            .with_min_samples_leaf(self.config.min_samples_leaf)
            .with_min_samples_split(self.config.min_samples_split);
        if let Some(d) = self.config.max_depth {
            params = params.with_max_depth(d);
        }
        params.seed = Some(seed);
        let trees = (0..actions)
            .map(|j| {
                let y: Vec<f64> = dataset.frames().map(|f| f64::from(f.label[j])).collect();
                Tree::fit(&x, &y, params.clone()).map_err(failed)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(TreePolicy {
            trees: Arc::new(trees),
            features,
        })
    }
}

impl Policy for TreePolicy {
    fn act(&mut self, observation: &Observation) -> Result<Action> {
        Ok(self.act_batch(std::slice::from_ref(observation))?.remove(0))
    }

    fn act_batch(&mut self, observations: &[Observation]) -> Result<Vec<Action>> {
        if observations.is_empty() {
            return Ok(Vec::new());
        }
        for o in observations {
            check_len(
                || "TreePolicy observation features".into(),
                self.features,
                o.features.len(),
            )?;
            check_finite(|| "TreePolicy observation features".into(), &o.features)?;
        }
        let rows: Vec<Vec<f64>> = observations.iter().map(row).collect();
        let x = DenseMatrix::from_2d_vec(&rows).map_err(failed)?;
        let columns = self
            .trees
            .iter()
            .map(|t| t.predict(&x).map_err(failed))
            .collect::<Result<Vec<Vec<f64>>>>()?;
        Ok((0..observations.len())
            .map(|i| columns.iter().map(|c| c[i] as f32).collect())
            .collect())
    }
}

/// `members` trees, each on its own bootstrap resample: the samples of an
/// observation are the trees' predictions.
pub fn bootstrapped_trees(config: TreeConfig, members: usize) -> Result<Bootstrap<TreeLearner>> {
    config.validate()?;
    Bootstrap::new(TreeLearner { config }, members)
}
