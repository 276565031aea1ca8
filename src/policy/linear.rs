//! Ridge regression from features to actions: the smallest real learner.

use serde::{Deserialize, Serialize};
use smartcore::linalg::basic::arrays::Array;
use smartcore::linalg::basic::matrix::DenseMatrix;
use smartcore::linear::ridge_regression::{RidgeRegression, RidgeRegressionParameters};

use super::{Learner, Policy};
use crate::dataset::Dataset;
use crate::env::{Action, Observation};
use crate::error::{check_finite, check_len, check_non_negative};
use crate::{Error, Result};

/// Fits one ridge regression per action component on the observation features
/// (smartcore's solver). Deterministic: the seed is unused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinearLearner {
    /// L2 penalty on the weights.
    pub alpha: f64,
}

impl Default for LinearLearner {
    fn default() -> Self {
        LinearLearner { alpha: 1e-3 }
    }
}

/// `action_j = bias_j + weights_j · features`, clamped to [-1, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearPolicy {
    /// One row of feature weights per action component.
    pub weights: Vec<Vec<f64>>,
    /// One intercept per action component.
    pub bias: Vec<f64>,
}

impl Learner for LinearLearner {
    type Model = LinearPolicy;

    fn fit(&mut self, dataset: &Dataset, _seed: u64) -> Result<LinearPolicy> {
        check_non_negative("alpha", self.alpha)?;
        let (Some(features), Some(actions)) = (dataset.feature_dim(), dataset.action_dim()) else {
            return Err(Error::EmptyDataset {
                what: "LinearLearner",
            });
        };
        if dataset.len() <= features {
            return Err(Error::Model {
                what: "LinearLearner",
                reason: format!(
                    "needs more frames ({}) than features ({features})",
                    dataset.len()
                ),
            });
        }
        let rows: Vec<Vec<f64>> = dataset
            .frames()
            .map(|f| {
                f.observation
                    .features
                    .iter()
                    .map(|&v| f64::from(v))
                    .collect()
            })
            .collect();
        let x = DenseMatrix::from_2d_vec(&rows).map_err(model_error)?;
        let mut weights = Vec::with_capacity(actions);
        let mut bias = Vec::with_capacity(actions);
        for j in 0..actions {
            let y: Vec<f64> = dataset.frames().map(|f| f64::from(f.label[j])).collect();
            let params = RidgeRegressionParameters::default().with_alpha(self.alpha);
            let fitted = RidgeRegression::fit(&x, &y, params).map_err(model_error)?;
            let coefficients = fitted.coefficients();
            weights.push((0..features).map(|i| *coefficients.get((i, 0))).collect());
            bias.push(*fitted.intercept());
        }
        Ok(LinearPolicy { weights, bias })
    }
}

fn model_error(e: smartcore::error::Failed) -> Error {
    Error::Model {
        what: "ridge regression",
        reason: e.to_string(),
    }
}

impl Policy for LinearPolicy {
    fn act(&mut self, observation: &Observation) -> Result<Action> {
        let x = &observation.features;
        let features = self.weights.first().map_or(0, Vec::len);
        check_len(
            || "LinearPolicy observation features".into(),
            features,
            x.len(),
        )?;
        check_finite(|| "LinearPolicy observation features".into(), x)?;
        Ok(self
            .weights
            .iter()
            .zip(&self.bias)
            .map(|(w, b)| {
                let y = b + w.iter().zip(x).map(|(w, &x)| w * f64::from(x)).sum::<f64>();
                y.clamp(-1.0, 1.0) as f32
            })
            .collect())
    }
}
