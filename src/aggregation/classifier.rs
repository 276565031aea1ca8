//! A binary logistic classifier on feature rows, shared by the learned gates.

use linfa::traits::Fit;
use linfa_logistic::{FittedLogisticRegression, LogisticRegression};
use ndarray016::{Array1, Array2};

use crate::error::check_non_negative;
use crate::{Error, Result};

/// Logistic regression (linfa-logistic, L-BFGS) predicting `P(target = true)`
/// from a feature row; SafeDAgger's and LazyDAgger's safety classifier and
/// ThriftyDAgger's success critic.
///
/// Features are standardised with the training set's mean and spread. When the
/// training targets hold a single class the classifier is *constant*: it
/// returns that class's probability (0 or 1) everywhere, since a logistic fit
/// needs both classes.
///
/// ```
/// use uail::aggregation::LogisticClassifier;
///
/// let rows: Vec<Vec<f64>> = (0..40).map(|i| vec![i as f64 / 10.0]).collect();
/// let targets: Vec<bool> = rows.iter().map(|r| r[0] > 2.0).collect();
/// let classifier = LogisticClassifier::fit(&rows, &targets, 1e-3, "example")?;
/// assert!(classifier.probability(&[3.5])? > 0.5);
/// assert!(classifier.probability(&[0.5])? < 0.5);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct LogisticClassifier {
    mean: Vec<f64>,
    scale: Vec<f64>,
    model: Model,
}

#[derive(Debug, Clone)]
enum Model {
    Constant(bool),
    Fitted {
        fitted: FittedLogisticRegression<f64, bool>,
        // linfa calls the more frequent class "positive"; remember which it is.
        positive_is_true: bool,
    },
}

impl LogisticClassifier {
    /// Fits on `rows` (all the same length, finite) with 0/1 `targets`;
    /// `alpha` is the L2 penalty; `what` names the caller in errors.
    pub fn fit(
        rows: &[Vec<f64>],
        targets: &[bool],
        alpha: f64,
        what: &'static str,
    ) -> Result<Self> {
        check_non_negative("alpha", alpha)?;
        let Some(first) = rows.first() else {
            return Err(Error::EmptyDataset { what });
        };
        crate::error::check_len(
            || format!("{what}: targets per row"),
            rows.len(),
            targets.len(),
        )?;
        let dim = first.len();
        let n = rows.len();
        let mut mean = vec![0.0; dim];
        for (i, row) in rows.iter().enumerate() {
            crate::error::check_len(|| format!("{what}: features of row {i}"), dim, row.len())?;
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite {
                    what: format!("{what}: features of row {i}"),
                    index: j,
                    value: row[j],
                });
            }
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v / n as f64;
            }
        }
        let mut scale = vec![0.0; dim];
        for row in rows {
            for ((s, v), m) in scale.iter_mut().zip(row).zip(&mean) {
                *s += (v - m).powi(2) / n as f64;
            }
        }
        // A constant feature keeps scale 1 so it does not blow up.
        for s in &mut scale {
            *s = if *s > 1e-12 { s.sqrt() } else { 1.0 };
        }
        let all_true = targets.iter().all(|&t| t);
        let all_false = targets.iter().all(|&t| !t);
        if all_true || all_false {
            return Ok(LogisticClassifier {
                mean,
                scale,
                model: Model::Constant(all_true),
            });
        }
        let mut x = Array2::<f64>::zeros((n, dim));
        for (i, row) in rows.iter().enumerate() {
            for j in 0..dim {
                x[(i, j)] = (row[j] - mean[j]) / scale[j];
            }
        }
        let y = Array1::from_vec(targets.to_vec());
        let dataset = linfa::Dataset::new(x, y);
        // linfa refuses alpha = 0 with some solvers; a tiny ridge keeps separable data finite.
        let fitted = LogisticRegression::default()
            .alpha(alpha.max(1e-8))
            .max_iterations(200)
            .fit(&dataset)
            .map_err(|e| Error::Solver {
                what,
                source: Box::new(e),
            })?;
        let positive_is_true = fitted.labels().pos.class;
        Ok(LogisticClassifier {
            mean,
            scale,
            model: Model::Fitted {
                fitted,
                positive_is_true,
            },
        })
    }

    /// `P(target = true)` for one feature row.
    pub fn probability(&self, row: &[f64]) -> Result<f64> {
        crate::error::check_len(|| "classifier features".into(), self.mean.len(), row.len())?;
        match &self.model {
            Model::Constant(class) => Ok(if *class { 1.0 } else { 0.0 }),
            Model::Fitted {
                fitted,
                positive_is_true,
            } => {
                let x = Array2::from_shape_fn((1, row.len()), |(_, j)| {
                    (row[j] - self.mean[j]) / self.scale[j]
                });
                let p = fitted.predict_probabilities(&x)[0];
                if !p.is_finite() {
                    return Err(Error::NonFinite {
                        what: "classifier probability".into(),
                        index: 0,
                        value: p,
                    });
                }
                Ok(if *positive_is_true { p } else { 1.0 - p })
            }
        }
    }

    /// Whether the training targets held one class only (see the type docs).
    pub fn is_constant(&self) -> bool {
        matches!(self.model, Model::Constant(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_either_orientation_of_the_classes() {
        let rows: Vec<Vec<f64>> = (0..50).map(|i| vec![i as f64, 1.0]).collect();
        // "true" is the minority class here, the majority in the second fit.
        for cut in [40.0, 10.0] {
            let targets: Vec<bool> = rows.iter().map(|r| r[0] > cut).collect();
            let c = LogisticClassifier::fit(&rows, &targets, 1e-3, "test").unwrap();
            assert!(!c.is_constant());
            assert!(c.probability(&[49.0, 1.0]).unwrap() > 0.5, "cut {cut}");
            assert!(c.probability(&[0.0, 1.0]).unwrap() < 0.5, "cut {cut}");
        }
    }

    #[test]
    fn one_class_is_constant_and_bad_input_is_an_error() {
        let rows = vec![vec![0.0], vec![1.0]];
        let c = LogisticClassifier::fit(&rows, &[true, true], 1.0, "test").unwrap();
        assert!(c.is_constant());
        assert_eq!(c.probability(&[5.0]).unwrap(), 1.0);
        assert!(matches!(
            LogisticClassifier::fit(&[], &[], 1.0, "the test"),
            Err(Error::EmptyDataset { what: "the test" })
        ));
        assert!(LogisticClassifier::fit(&rows, &[true], 1.0, "t").is_err());
        assert!(LogisticClassifier::fit(&[vec![f64::NAN]], &[true], 1.0, "t").is_err());
        assert!(c.probability(&[1.0, 2.0]).is_err());
    }
}
