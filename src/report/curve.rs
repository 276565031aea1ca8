//! The area under a label-efficiency curve.
//!
//! A label-efficiency curve holds a metric (success rate) at increasing label
//! budgets `b_1 < … < b_k`. Its area is taken over **log2 of the labels**,
//! with straight lines between the points (the trapezoidal rule), and divided
//! by the width `log2(b_k / b_1)`:
//!
//! ```text
//! AUC = Σ_i (y_i + y_{i+1}) / 2 · log2(b_{i+1} / b_i)  /  log2(b_k / b_1)
//! ```
//!
//! It is therefore the curve's average height with every doubling of the
//! budget weighted equally (a success rate's AUC lies in `[0, 1]`), so that
//! the small budgets, where algorithms differ, count as much as the large
//! ones. A single-budget curve's AUC is its one value.

use crate::{Error, Result};

/// The normalised area of the piecewise-linear curve through
/// `(log2(labels[i]), values[i])`: trapezoids over log2 of the labels, divided
/// by `log2(labels[last] / labels[0])`.
pub fn log_label_auc(labels: &[usize], values: &[f64]) -> Result<f64> {
    if labels.len() != values.len() {
        return Err(Error::DimensionMismatch {
            what: "label-efficiency curve: labels and values".into(),
            expected: labels.len(),
            got: values.len(),
        });
    }
    if labels.is_empty() {
        return Err(Error::EmptyDataset {
            what: "label-efficiency curve",
        });
    }
    if labels[0] == 0 || labels.windows(2).any(|w| w[1] <= w[0]) {
        return Err(Error::invalid(
            "labels",
            format!("{labels:?}"),
            "label budgets must be positive and strictly increasing",
        ));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            what: "label-efficiency curve value".into(),
            index: i,
            value: values[i],
        });
    }
    if labels.len() == 1 {
        return Ok(values[0]);
    }
    let x: Vec<f64> = labels.iter().map(|&b| (b as f64).log2()).collect();
    let area: f64 = x
        .windows(2)
        .zip(values.windows(2))
        .map(|(x, y)| (x[1] - x[0]) * (y[0] + y[1]) / 2.0)
        .sum();
    Ok(area / (x[x.len() - 1] - x[0]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_areas() {
        // Flat curves have their height as area.
        assert_eq!(log_label_auc(&[250, 500, 1000], &[0.4; 3]).unwrap(), 0.4);
        // A line in log2 labels from 0 to 1: area 1/2.
        let a = log_label_auc(&[250, 500, 1000, 2000], &[0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]).unwrap();
        assert!((a - 0.5).abs() < 1e-12);
        // Uneven spacing: 100 → 200 (1 doubling) at 0 → 1, 200 → 800 (2) at 1:
        // (0.5 * 1 + 1 * 2) / 3.
        let a = log_label_auc(&[100, 200, 800], &[0.0, 1.0, 1.0]).unwrap();
        assert!((a - 2.5 / 3.0).abs() < 1e-12);
        assert_eq!(log_label_auc(&[8], &[0.7]).unwrap(), 0.7);
        assert!(log_label_auc(&[], &[]).is_err());
        assert!(log_label_auc(&[1, 1], &[0.0, 0.0]).is_err());
        assert!(log_label_auc(&[0, 1], &[0.0, 0.0]).is_err());
        assert!(log_label_auc(&[1, 2], &[0.0]).is_err());
        assert!(log_label_auc(&[1, 2], &[0.0, f64::NAN]).is_err());
    }

    proptest! {
        #[test]
        fn the_area_lies_between_the_curves_extremes_and_is_monotone(
            points in prop::collection::vec((1usize..50, 0.0f64..1.0), 1..8),
            lift in 0.0f64..0.5,
        ) {
            let mut labels = Vec::new();
            let mut b = 0;
            for (step, _) in &points {
                b += step;
                labels.push(b);
            }
            let values: Vec<f64> = points.iter().map(|p| p.1).collect();
            let auc = log_label_auc(&labels, &values).unwrap();
            let min = values.iter().copied().fold(f64::INFINITY, f64::min);
            let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            prop_assert!(min - 1e-12 <= auc && auc <= max + 1e-12);
            let higher: Vec<f64> = values.iter().map(|v| v + lift).collect();
            let lifted = log_label_auc(&labels, &higher).unwrap();
            prop_assert!((lifted - auc - lift).abs() < 1e-9);
            // Doubling every budget shifts log2 by one: the area is unchanged.
            let doubled: Vec<usize> = labels.iter().map(|b| 2 * b).collect();
            prop_assert!((log_label_auc(&doubled, &values).unwrap() - auc).abs() < 1e-9);
        }
    }
}
