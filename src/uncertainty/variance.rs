//! The plainest score: sample variance.

use super::{Samples, UncertaintyScore};
use crate::Result;

/// Mean over action components of the unbiased sample variance (ThriftyDAgger's
/// "novelty" when the samples are ensemble members). Zero for one sample.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SampleVariance;

impl UncertaintyScore for SampleVariance {
    fn score(&self, current: &Samples, _previous: Option<&Samples>) -> Result<f64> {
        let n = current.len();
        if n < 2 {
            return Ok(0.0);
        }
        let mean = current.mean();
        let total: f64 = (0..current.dim())
            .map(|j| {
                let m = f64::from(mean[j]);
                current
                    .column(j)
                    .map(|v| (f64::from(v) - m).powi(2))
                    .sum::<f64>()
                    / (n - 1) as f64
            })
            .sum();
        Ok(total / current.dim() as f64)
    }
}
