//! The windowed sum UAIL compares with its threshold η.

use std::collections::VecDeque;

use crate::limits::{check_count, MAX_WINDOW};
use crate::{Error, Result};

/// The sum of the last `T` per-frame scores, `Σ_{k<T} U[k]` in Algorithm 1.
///
/// ```
/// use uail::uncertainty::WindowedSum;
///
/// let mut w = WindowedSum::new(3)?;
/// assert_eq!(w.push(1.0)?, 1.0);
/// w.push(2.0)?;
/// w.push(3.0)?;
/// assert_eq!(w.push(4.0)?, 9.0); // 2 + 3 + 4: the 1 fell out
/// w.clear(); // a new episode
/// assert_eq!(w.sum(), 0.0);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct WindowedSum {
    window: usize,
    scores: VecDeque<f64>,
}

impl WindowedSum {
    /// A window of `window` (>= 1) frames.
    pub fn new(window: usize) -> Result<Self> {
        check_count("window", window, MAX_WINDOW)?;
        Ok(WindowedSum {
            window,
            scores: VecDeque::with_capacity(window),
        })
    }

    /// Adds this frame's score (finite, >= 0 is not required) and returns the
    /// sum over the window. Summed afresh each time, so no rounding drifts in.
    pub fn push(&mut self, score: f64) -> Result<f64> {
        if !score.is_finite() {
            return Err(Error::NonFinite {
                what: "windowed uncertainty score".into(),
                index: 0,
                value: score,
            });
        }
        if self.scores.len() == self.window {
            self.scores.pop_front();
        }
        self.scores.push_back(score);
        Ok(self.sum())
    }

    /// The current sum.
    pub fn sum(&self) -> f64 {
        self.scores.iter().sum()
    }

    /// Forgets all scores (start of an episode).
    pub fn clear(&mut self) {
        self.scores.clear();
    }

    /// Frames currently held (at most `T`).
    pub fn len(&self) -> usize {
        self.scores.len()
    }

    /// Whether no score is held.
    pub fn is_empty(&self) -> bool {
        self.scores.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_input() {
        assert!(matches!(
            WindowedSum::new(0),
            Err(Error::InvalidParameter { name: "window", .. })
        ));
        // Bounded before anything is allocated from it (docs/LIMITS.md).
        assert!(WindowedSum::new(MAX_WINDOW).is_ok());
        for huge in [MAX_WINDOW + 1, usize::MAX] {
            assert!(matches!(
                WindowedSum::new(huge),
                Err(Error::InvalidParameter { name: "window", .. })
            ));
        }
        let mut w = WindowedSum::new(2).unwrap();
        assert!(w.push(f64::NAN).is_err());
        assert!(w.is_empty());
    }
}
