//! The plain scores the paper compares `U` with, and ensemble disagreement.

use super::Binning;
use super::{Samples, UncertaintyScore};
use crate::{Error, Result};

/// `SD` of one control alone: the paper's "steer error" (`control = 0`) and
/// "throttle error" (`control = 1`) baselines. Uses the same bins as
/// [`PaperScore`](super::PaperScore) to find the mode.
///
/// ```
/// use uail::uncertainty::{ControlDeviation, Samples, UncertaintyScore};
///
/// let steer_error = ControlDeviation::new(0);
/// let s = Samples::new(2, vec![0.0, 0.3, 0.0, 0.3, 0.4, 0.3])?;
/// // Mode 0.0 (two of three samples); deviations 0, 0, 0.4.
/// assert!((steer_error.score(&s, None)? - 0.4 / 3.0).abs() < 1e-6);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlDeviation {
    /// Which action component.
    pub control: usize,
    /// How the samples are discretised to find the mode.
    pub binning: Binning,
}

impl ControlDeviation {
    /// The deviation of `control` with the default bins.
    pub fn new(control: usize) -> Self {
        ControlDeviation {
            control,
            binning: Binning::default(),
        }
    }
}

impl UncertaintyScore for ControlDeviation {
    fn score(&self, current: &Samples, _previous: Option<&Samples>) -> Result<f64> {
        self.binning.validate()?;
        if self.control >= current.dim() {
            return Err(Error::invalid(
                "control",
                self.control,
                "must be below the action dimension",
            ));
        }
        Ok(self
            .binning
            .histogram(current.column(self.control))
            .deviation_from_mode())
    }
}

/// Mean Euclidean distance between all pairs of samples: how much ensemble
/// members (or dropout masks) disagree, in the units of the action. Zero for
/// one sample.
///
/// ```
/// use uail::uncertainty::{EnsembleDisagreement, Samples, UncertaintyScore};
///
/// // Three members of a 2-D action: pairwise distances 5, 0, 5.
/// let s = Samples::new(2, vec![0.0, 0.0, 3.0, 4.0, 0.0, 0.0])?;
/// assert!((EnsembleDisagreement.score(&s, None)? - 10.0 / 3.0).abs() < 1e-9);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EnsembleDisagreement;

impl UncertaintyScore for EnsembleDisagreement {
    fn score(&self, current: &Samples, _previous: Option<&Samples>) -> Result<f64> {
        let n = current.len();
        if n < 2 {
            return Ok(0.0);
        }
        let mut total = 0.0;
        for a in 0..n {
            for b in a + 1..n {
                let d2: f64 = current
                    .row(a)
                    .iter()
                    .zip(current.row(b))
                    .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
                    .sum();
                total += d2.sqrt();
            }
        }
        Ok(total / (n * (n - 1) / 2) as f64)
    }
}
