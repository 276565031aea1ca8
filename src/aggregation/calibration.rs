//! Calibration helpers: where a gate measures its learner, and how a target
//! rate becomes a threshold.

use std::collections::VecDeque;

use crate::dataset::Dataset;
use crate::env::Observation;
use crate::error::check_probability;
use crate::limits::{check_count, MAX_WINDOW};
use crate::rng::UailRng;
use crate::uncertainty::{Samples, UncertaintyEstimator, UncertaintyScore};
use crate::Result;

/// The data a gate calibrates on in [`prepare_round`](super::AggregationPolicy::prepare_round)
/// (DART's noise covariance, UAIL's and ThriftyDAgger's target-rate thresholds,
/// SafeDAgger's classifier).
#[derive(Debug, Clone, Default, PartialEq)]
pub enum HeldOut {
    /// The round's own aggregated dataset, which the policy was trained on.
    /// Errors and uncertainty there are biased low (the learner has seen
    /// those frames), so error-based noise comes out smaller and rate-based
    /// thresholds lower (more handovers) than on new data.
    #[default]
    Training,
    /// Frames kept out of training (for instance with
    /// [`Dataset::split_episodes`]): unbiased, as DART and ThriftyDAgger do.
    Given(Dataset),
}

impl HeldOut {
    /// The dataset to calibrate on: the given one, or `training`.
    pub fn pick<'a>(&'a self, training: &'a Dataset) -> &'a Dataset {
        match self {
            HeldOut::Training => training,
            HeldOut::Given(d) => d,
        }
    }
}

/// The threshold `η` such that about `rate` of `values` satisfy `v >= η`
/// (at least `ceil(rate · n)` of them do): `rate = 0` gives `+∞` (never),
/// `rate = 1` gives `0` for non-negative values (always), and an empty
/// `values` gives `None`.
///
/// ```
/// use uail::aggregation::quantile_threshold;
///
/// let values: Vec<f64> = (1..=10).map(f64::from).collect();
/// assert_eq!(quantile_threshold(&values, 0.2)?, Some(9.0)); // 9 and 10 reach it
/// assert_eq!(quantile_threshold(&values, 0.0)?, Some(f64::INFINITY));
/// # Ok::<(), uail::Error>(())
/// ```
pub fn quantile_threshold(values: &[f64], rate: f64) -> Result<Option<f64>> {
    check_probability("rate", rate)?;
    if values.is_empty() {
        return Ok(None);
    }
    if rate == 0.0 {
        return Ok(Some(f64::INFINITY));
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    if rate == 1.0 {
        return Ok(Some(sorted[0].min(0.0)));
    }
    let n = sorted.len();
    let m = ((rate * n as f64).ceil() as usize).clamp(1, n);
    Ok(Some(sorted[n - m]))
}

/// UAIL's windowed uncertainty `Σ_{k<T} U[t−k]` at every frame of `dataset`,
/// computed as the gate would see it online: per episode, frame by frame, the
/// previous frame's samples passed to the score. A gap in an episode's steps
/// (frames that were not labelled) restarts the window.
pub fn windowed_scores(
    dataset: &Dataset,
    estimator: &mut dyn UncertaintyEstimator,
    score: &dyn UncertaintyScore,
    window: usize,
    rng: &mut UailRng,
) -> Result<Vec<f64>> {
    check_count("window", window, MAX_WINDOW)?;
    let mut out = Vec::with_capacity(dataset.len());
    for episode in dataset.episodes() {
        let observations: Vec<Observation> = episode
            .frames
            .iter()
            .map(|f| f.observation.clone())
            .collect();
        let samples = estimator.sample_batch(&observations, rng)?;
        let mut recent: VecDeque<f64> = VecDeque::with_capacity(window);
        let mut previous: Option<(&Samples, usize)> = None;
        for (frame, s) in episode.frames.iter().zip(&samples) {
            let contiguous = previous.is_some_and(|(_, step)| step + 1 == frame.step);
            if !contiguous {
                recent.clear();
            }
            let u = score.score(s, previous.filter(|_| contiguous).map(|(p, _)| p))?;
            if !u.is_finite() {
                return Err(crate::Error::NonFinite {
                    what: format!(
                        "uncertainty score at episode {}, step {}",
                        episode.id, frame.step
                    ),
                    index: 0,
                    value: u,
                });
            }
            if recent.len() == window {
                recent.pop_front();
            }
            recent.push_back(u);
            out.push(recent.iter().sum());
            previous = Some((s, frame.step));
        }
    }
    Ok(out)
}

/// Squared Euclidean distance between two actions (the discrepancy the
/// DAgger family compares with its thresholds).
pub fn discrepancy(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Episode, Frame};
    use crate::rng::rng_from_seed;
    use crate::uncertainty::SampleVariance;

    struct Echo;
    impl UncertaintyEstimator for Echo {
        fn num_samples(&self) -> usize {
            2
        }
        // Samples {0, x}: variance x² / 2.
        fn sample(&mut self, o: &Observation, _: &mut UailRng) -> Result<Samples> {
            Samples::new(1, vec![0.0, o.features[0]])
        }
    }

    #[test]
    fn quantiles_hit_the_rate() {
        let values: Vec<f64> = (0..100).map(f64::from).collect();
        for rate in [0.01, 0.1, 0.37, 0.5, 0.99] {
            let eta = quantile_threshold(&values, rate).unwrap().unwrap();
            let share = values.iter().filter(|&&v| v >= eta).count() as f64 / 100.0;
            assert!((share - rate).abs() < 0.011, "rate {rate}: share {share}");
        }
        assert_eq!(quantile_threshold(&values, 1.0).unwrap(), Some(0.0));
        assert_eq!(quantile_threshold(&[], 0.5).unwrap(), None);
        assert!(quantile_threshold(&values, 1.5).is_err());
    }

    #[test]
    fn windows_restart_at_gaps_and_episodes() {
        let mut e = Episode::new(0);
        for step in [0usize, 1, 2, 4] {
            e.push(Frame::expert(
                Observation::from_features(vec![2.0]),
                vec![0.0],
                step,
            ));
        }
        let d = Dataset::from_episodes([e]).unwrap();
        let mut rng = rng_from_seed(0);
        let w = windowed_scores(&d, &mut Echo, &SampleVariance, 2, &mut rng).unwrap();
        // Each frame scores 2; window 2 sums to 2, 4, 4, then 2 after the gap.
        assert_eq!(w, vec![2.0, 4.0, 4.0, 2.0]);
        assert!(windowed_scores(&d, &mut Echo, &SampleVariance, 0, &mut rng).is_err());
    }
}
