//! ROC curves for predicting infractions from an uncertainty signal.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Labels each frame of an episode for infraction prediction with a
/// `buffer`-step buffer (the paper's Fig. 3): frame `t` is positive when an
/// infraction happens at a step `s` with `0 <= s - t < buffer`, i.e. the
/// prediction came less than `buffer` steps ahead of it.
pub fn label_with_buffer(infraction_steps: &[usize], len: usize, buffer: usize) -> Vec<bool> {
    let mut labels = vec![false; len];
    for &s in infraction_steps {
        let first = s.saturating_sub(buffer.saturating_sub(1));
        for label in labels.iter_mut().take((s + 1).min(len)).skip(first) {
            *label = true;
        }
    }
    labels
}

/// A receiver operating characteristic curve and its area.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Roc {
    /// False-positive rates, from 0 to 1.
    pub fpr: Vec<f64>,
    /// True-positive rates, matching `fpr`.
    pub tpr: Vec<f64>,
    /// Area under the curve (trapezoidal; 0.5 is chance).
    pub auc: f64,
    /// Positive frames.
    pub positives: usize,
    /// Negative frames.
    pub negatives: usize,
}

impl Roc {
    /// The ROC of predicting `labels` by thresholding `scores` (higher score =
    /// predicted positive). Frames with equal scores move together, so ties
    /// give diagonal segments, not optimistic steps.
    pub fn new(scores: &[f64], labels: &[bool]) -> Result<Roc> {
        if scores.len() != labels.len() {
            return Err(Error::DimensionMismatch {
                what: "ROC scores and labels".into(),
                expected: labels.len(),
                got: scores.len(),
            });
        }
        if let Some(i) = scores.iter().position(|s| s.is_nan()) {
            return Err(Error::NonFinite {
                what: "ROC score".into(),
                index: i,
                value: scores[i],
            });
        }
        let positives = labels.iter().filter(|&&l| l).count();
        let negatives = labels.len() - positives;
        if positives == 0 || negatives == 0 {
            return Err(Error::Inconsistent(format!(
                "a ROC curve needs both classes (got {positives} positive and {negatives} negative frames)"
            )));
        }
        let mut order: Vec<usize> = (0..scores.len()).collect();
        order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
        let (mut fpr, mut tpr) = (vec![0.0], vec![0.0]);
        let (mut tp, mut fp) = (0usize, 0usize);
        let mut i = 0;
        while i < order.len() {
            let threshold = scores[order[i]];
            while i < order.len() && scores[order[i]] == threshold {
                if labels[order[i]] {
                    tp += 1;
                } else {
                    fp += 1;
                }
                i += 1;
            }
            fpr.push(fp as f64 / negatives as f64);
            tpr.push(tp as f64 / positives as f64);
        }
        let auc = fpr
            .windows(2)
            .zip(tpr.windows(2))
            .map(|(x, y)| (x[1] - x[0]) * (y[1] + y[0]) / 2.0)
            .sum();
        Ok(Roc {
            fpr,
            tpr,
            auc,
            positives,
            negatives,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn buffers_mark_the_frames_before_an_infraction() {
        let labels = label_with_buffer(&[5], 8, 3);
        assert_eq!(
            labels,
            [false, false, false, true, true, true, false, false]
        );
        assert_eq!(label_with_buffer(&[1], 4, 5), [true, true, false, false]);
        assert_eq!(label_with_buffer(&[2], 4, 1), [false, false, true, false]);
        assert_eq!(label_with_buffer(&[], 3, 3), [false; 3]);
    }

    #[test]
    fn perfect_chance_and_inverted_predictors() {
        let labels = [false, false, true, true];
        assert_eq!(Roc::new(&[0.1, 0.2, 0.8, 0.9], &labels).unwrap().auc, 1.0);
        assert_eq!(Roc::new(&[0.9, 0.8, 0.2, 0.1], &labels).unwrap().auc, 0.0);
        assert_eq!(Roc::new(&[0.5; 4], &labels).unwrap().auc, 0.5);
        // Ranked 0.9(+) 0.7(-) 0.6(+) 0.1(-): the curve visits (0,0) (0,.5) (.5,.5)
        // (.5,1) (1,1), an area of 0.5 * 0.5 + 0.5 * 1 = 0.75.
        let roc = Roc::new(&[0.9, 0.7, 0.6, 0.1], &[true, false, true, false]).unwrap();
        assert!((roc.auc - 0.75).abs() < 1e-12);
        assert!(Roc::new(&[0.1], &[true]).is_err());
        assert!(Roc::new(&[f64::NAN, 0.0], &[true, false]).is_err());
    }

    proptest! {
        #[test]
        fn auc_is_the_probability_a_positive_outranks_a_negative(
            pairs in prop::collection::vec((0u8..5, any::<bool>()), 2..60)
        ) {
            let scores: Vec<f64> = pairs.iter().map(|p| f64::from(p.0)).collect();
            let labels: Vec<bool> = pairs.iter().map(|p| p.1).collect();
            prop_assume!(labels.iter().any(|&l| l) && labels.iter().any(|&l| !l));
            let roc = Roc::new(&scores, &labels).unwrap();
            // Mann-Whitney: P(score+ > score-) + 0.5 P(tie).
            let (mut wins, mut pairs_n) = (0.0, 0.0);
            for (i, &li) in labels.iter().enumerate() {
                for (j, &lj) in labels.iter().enumerate() {
                    if li && !lj {
                        pairs_n += 1.0;
                        wins += if scores[i] > scores[j] { 1.0 } else if scores[i] == scores[j] { 0.5 } else { 0.0 };
                    }
                }
            }
            prop_assert!((roc.auc - wins / pairs_n).abs() < 1e-9);
            prop_assert!(roc.fpr.windows(2).all(|w| w[1] >= w[0]));
            prop_assert_eq!(*roc.tpr.last().unwrap(), 1.0);
        }
    }
}
