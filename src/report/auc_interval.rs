//! Bootstrap intervals for the ROC AUC of frames pooled over seeds and
//! episodes (Fig. 3 with intervals).
//!
//! Frames of one episode are strongly correlated, so the unit of resampling
//! is the episode, clustered by seed ([`Bootstrap::clustered`]); a drawn
//! episode contributes all its frames, with the multiplicity it was drawn
//! with. The AUC is the Mann–Whitney probability that a positive frame
//! outscores a negative one, ties counting one half, which is the trapezoidal
//! area [`Roc`](super::Roc) computes.

use super::bootstrap::{Bootstrap, Draw};
use super::interval::Interval;
use crate::{Error, Result};

/// The frames of one episode: one score per signal and the label.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredEpisode {
    /// `scores[signal][frame]`.
    pub scores: Vec<Vec<f64>>,
    /// Whether each frame is positive (an infraction follows within the buffer).
    pub labels: Vec<bool>,
}

/// Every frame of the pooled sample, ordered by one signal's score.
struct Ranked {
    /// Frame order by ascending score, as (group, member, label).
    frames: Vec<(usize, usize, bool)>,
    /// Ends of the runs of equal scores in `frames`.
    tie_ends: Vec<usize>,
}

impl Ranked {
    fn new(groups: &[Vec<ScoredEpisode>], signal: usize) -> Result<Ranked> {
        let mut frames = Vec::new();
        for (g, episodes) in groups.iter().enumerate() {
            for (m, e) in episodes.iter().enumerate() {
                let scores = e.scores.get(signal).ok_or(Error::DimensionMismatch {
                    what: "AUC interval: signals of an episode".into(),
                    expected: signal + 1,
                    got: e.scores.len(),
                })?;
                if scores.len() != e.labels.len() {
                    return Err(Error::DimensionMismatch {
                        what: "AUC interval: scores and labels of an episode".into(),
                        expected: e.labels.len(),
                        got: scores.len(),
                    });
                }
                for (i, (&s, &l)) in scores.iter().zip(&e.labels).enumerate() {
                    if s.is_nan() {
                        return Err(Error::NonFinite {
                            what: "AUC interval score".into(),
                            index: i,
                            value: s,
                        });
                    }
                    frames.push((s, g, m, l));
                }
            }
        }
        frames.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut tie_ends = Vec::new();
        for i in 1..=frames.len() {
            if i == frames.len() || frames[i].0 != frames[i - 1].0 {
                tie_ends.push(i);
            }
        }
        Ok(Ranked {
            frames: frames.into_iter().map(|(_, g, m, l)| (g, m, l)).collect(),
            tie_ends,
        })
    }

    /// The weighted AUC, each frame weighted by its episode's `weights`;
    /// NaN without a positive or a negative frame.
    fn auc(&self, weights: &[Vec<f64>]) -> f64 {
        let (mut below, mut area, mut pos, mut start) = (0.0, 0.0, 0.0, 0);
        for &end in &self.tie_ends {
            let (mut p, mut n) = (0.0, 0.0);
            for &(g, m, l) in &self.frames[start..end] {
                let w = weights[g][m];
                if l {
                    p += w;
                } else {
                    n += w;
                }
            }
            area += p * (below + 0.5 * n);
            below += n;
            pos += p;
            start = end;
        }
        if pos == 0.0 || below == 0.0 {
            f64::NAN
        } else {
            area / (pos * below)
        }
    }
}

fn weights_of(sizes: &[usize], draw: &Draw, weights: &mut [Vec<f64>]) {
    for (w, &n) in weights.iter_mut().zip(sizes) {
        w.clear();
        w.resize(n, 0.0);
    }
    for &(g, m) in draw {
        weights[g][m] += 1.0;
    }
}

fn sizes_of(groups: &[Vec<ScoredEpisode>]) -> Vec<usize> {
    groups.iter().map(Vec::len).collect()
}

/// The pooled AUC of signal `signal` with its clustered bootstrap interval.
pub fn pooled_auc(
    groups: &[Vec<ScoredEpisode>],
    signal: usize,
    boot: &Bootstrap,
) -> Result<Interval> {
    let ranked = Ranked::new(groups, signal)?;
    let sizes = sizes_of(groups);
    let mut weights = vec![Vec::new(); sizes.len()];
    boot.clustered(&sizes, |draw| {
        weights_of(&sizes, draw, &mut weights);
        ranked.auc(&weights)
    })
}

/// The paired difference `AUC(a) − AUC(b)` of two signals on the same
/// frames, both resampled with the same draws.
pub fn pooled_auc_difference(
    groups: &[Vec<ScoredEpisode>],
    a: usize,
    b: usize,
    boot: &Bootstrap,
) -> Result<Interval> {
    let (ra, rb) = (Ranked::new(groups, a)?, Ranked::new(groups, b)?);
    let sizes = sizes_of(groups);
    let mut weights = vec![Vec::new(); sizes.len()];
    boot.clustered(&sizes, |draw| {
        weights_of(&sizes, draw, &mut weights);
        ra.auc(&weights) - rb.auc(&weights)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::Roc;
    use proptest::prelude::*;

    fn boot() -> Bootstrap {
        Bootstrap {
            resamples: 300,
            level: 0.95,
            seed: 9,
        }
    }

    proptest! {
        #[test]
        fn the_estimate_is_the_pooled_roc_auc(
            episodes in prop::collection::vec(
                prop::collection::vec((0u8..6, 0u8..6, any::<bool>()), 1..15), 2..9),
            split in 1usize..4,
        ) {
            let all: Vec<ScoredEpisode> = episodes.iter().map(|frames| ScoredEpisode {
                scores: vec![
                    frames.iter().map(|f| f64::from(f.0)).collect(),
                    frames.iter().map(|f| f64::from(f.1)).collect(),
                ],
                labels: frames.iter().map(|f| f.2).collect(),
            }).collect();
            let labels: Vec<bool> = all.iter().flat_map(|e| e.labels.clone()).collect();
            prop_assume!(labels.iter().any(|&l| l) && labels.iter().any(|&l| !l));
            let cut = split.min(all.len() - 1);
            let groups = vec![all[..cut].to_vec(), all[cut..].to_vec()];
            let flat = |s: usize| -> Vec<f64> { all.iter().flat_map(|e| e.scores[s].clone()).collect() };
            let roc0 = Roc::new(&flat(0), &labels).unwrap();
            let roc1 = Roc::new(&flat(1), &labels).unwrap();
            // Too few positives may leave replicates undefined; then it errs.
            if let Ok(i) = pooled_auc(&groups, 0, &boot()) {
                prop_assert!((i.estimate - roc0.auc).abs() < 1e-9);
                prop_assert!(0.0 <= i.lo && i.hi <= 1.0);
            }
            if let Ok(d) = pooled_auc_difference(&groups, 0, 1, &boot()) {
                prop_assert!((d.estimate - (roc0.auc - roc1.auc)).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn a_perfect_signal_has_a_point_interval_and_mismatches_are_errors() {
        let episode = |k: usize| ScoredEpisode {
            scores: vec![(0..6).map(|i| (i + k) as f64).collect()],
            labels: (0..6).map(|i| i >= 3).collect(),
        };
        // Identical perfectly ranked episodes: AUC 1 on every replicate.
        let groups = vec![vec![episode(0), episode(0)], vec![episode(0), episode(0)]];
        let i = pooled_auc(&groups, 0, &boot()).unwrap();
        assert_eq!((i.estimate, i.lo, i.hi), (1.0, 1.0, 1.0));
        // Shifted episodes overlap when pooled: below 1.
        let shifted = vec![vec![episode(0), episode(2)], vec![episode(1), episode(3)]];
        let i = pooled_auc(&shifted, 0, &boot()).unwrap();
        assert!(i.estimate < 1.0 && i.lo <= i.hi);
        let bad = vec![vec![ScoredEpisode {
            scores: vec![vec![0.0]],
            labels: vec![true, false],
        }]];
        assert!(pooled_auc(&bad, 0, &boot()).is_err());
        assert!(pooled_auc(&groups, 1, &boot()).is_err());
        // No negative frame anywhere: undefined on every replicate.
        let positive = vec![vec![ScoredEpisode {
            scores: vec![vec![0.0, 1.0]],
            labels: vec![true, true],
        }]];
        assert!(pooled_auc(&positive, 0, &boot()).is_err());
    }
}
