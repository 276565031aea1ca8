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
/// (smartcore's solver, on standardised features). Constant features get
/// weight 0; collinear features with `alpha = 0` are an error rather than
/// non-finite weights. Deterministic: the seed is unused.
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
        // smartcore standardises every column and refuses a constant one; a
        // constant feature carries no information, so it gets weight 0 and
        // the intercept absorbs it.
        let varying: Vec<usize> = (0..features)
            .filter(|&i| !is_constant(rows.iter().map(|r| r[i])))
            .collect();
        if dataset.len() <= varying.len() {
            return Err(Error::Model {
                what: "LinearLearner",
                reason: format!(
                    "needs more frames ({}) than varying features ({})",
                    dataset.len(),
                    varying.len()
                ),
            });
        }
        let reduced: Vec<Vec<f64>> = rows
            .iter()
            .map(|r| varying.iter().map(|&i| r[i]).collect())
            .collect();
        let x = (!varying.is_empty())
            .then(|| DenseMatrix::from_2d_vec(&reduced).map_err(model_error))
            .transpose()?;
        let mut weights = Vec::with_capacity(actions);
        let mut bias = Vec::with_capacity(actions);
        for j in 0..actions {
            let y: Vec<f64> = dataset.frames().map(|f| f64::from(f.label[j])).collect();
            let mut w = vec![0.0; features];
            let b = match &x {
                // Nothing varies: the best constant is the mean label.
                None => y.iter().sum::<f64>() / y.len() as f64,
                Some(x) => {
                    let params = RidgeRegressionParameters::default().with_alpha(self.alpha);
                    let fitted = RidgeRegression::fit(x, &y, params).map_err(model_error)?;
                    let coefficients = fitted.coefficients();
                    for (k, &i) in varying.iter().enumerate() {
                        w[i] = *coefficients.get((k, 0));
                    }
                    *fitted.intercept()
                }
            };
            if !(b.is_finite() && w.iter().all(|v| v.is_finite())) {
                return Err(Error::Model {
                    what: "LinearLearner",
                    reason: format!(
                        "non-finite weights for action {j}: the features are collinear; use alpha > 0 (alpha = {})",
                        self.alpha
                    ),
                });
            }
            weights.push(w);
            bias.push(b);
        }
        Ok(LinearPolicy { weights, bias })
    }
}

/// Whether a column is constant by smartcore's test (standard deviation below `f64::EPSILON`).
fn is_constant(column: impl Iterator<Item = f64> + Clone) -> bool {
    let (sum, n) = column
        .clone()
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    let mean = sum / n.max(1) as f64;
    let var = column.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n.max(1) as f64;
    var.sqrt() < f64::EPSILON
}

fn model_error(e: smartcore::error::Failed) -> Error {
    Error::Solver {
        what: "ridge regression",
        source: Box::new(e),
    }
}

impl Policy for LinearPolicy {
    /// Stateless: the action is a function of the observation.
    fn fork(&self) -> Option<Box<dyn Policy + Send>> {
        Some(Box::new(self.clone()))
    }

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Episode, Frame};
    use crate::env::Observation;

    fn dataset(rows: &[(Vec<f32>, f32)]) -> Dataset {
        let mut episode = Episode::new(0);
        for (step, (x, y)) in rows.iter().enumerate() {
            let observation = Observation {
                features: x.clone(),
                image: None,
                command: 0,
            };
            episode.push(Frame::expert(observation, vec![*y], step));
        }
        let mut d = Dataset::new();
        d.push_episode(episode).unwrap();
        d
    }

    #[test]
    fn constant_features_get_weight_zero() {
        // y = 2 x0 - 1, with a constant column beside it.
        let rows: Vec<_> = (0..20)
            .map(|i| {
                let x = i as f32 / 10.0;
                (vec![x, 3.0], 2.0 * x - 1.0)
            })
            .collect();
        let model = LinearLearner { alpha: 1e-9 }
            .fit(&dataset(&rows), 0)
            .unwrap();
        assert!((model.weights[0][0] - 2.0).abs() < 1e-6, "{model:?}");
        assert_eq!(model.weights[0][1], 0.0);
        assert!((model.bias[0] + 1.0).abs() < 1e-6);
        // Nothing varies: the mean label.
        let flat: Vec<_> = (0..5).map(|i| (vec![1.0, 3.0], i as f32 / 4.0)).collect();
        let model = LinearLearner::default().fit(&dataset(&flat), 0).unwrap();
        assert_eq!(model.weights[0], vec![0.0, 0.0]);
        assert!((model.bias[0] - 0.5).abs() < 1e-9);
    }

    #[test]
    fn collinear_features_are_an_error_or_finite() {
        let rows: Vec<_> = (0..20)
            .map(|i| {
                let x = i as f32 / 10.0;
                (vec![x, 2.0 * x], x)
            })
            .collect();
        // With a penalty the system is well posed.
        let model = LinearLearner { alpha: 1e-3 }
            .fit(&dataset(&rows), 0)
            .unwrap();
        assert!(model.weights[0].iter().all(|w| w.is_finite()));
        // Without one it is singular: an error, never NaN weights.
        let unpenalised = LinearLearner { alpha: 0.0 }.fit(&dataset(&rows), 0);
        match unpenalised {
            Ok(m) => assert!(m.weights[0].iter().chain(&m.bias).all(|w| w.is_finite())),
            Err(e) => assert!(matches!(e, Error::Model { .. }), "{e}"),
        }
    }
}
