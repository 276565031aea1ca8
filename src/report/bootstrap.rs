//! A two-stage (clustered) percentile bootstrap over seeds and episodes,
//! and paired differences.
//!
//! A measurement here is a set of *groups* (seeds: everything trained or
//! collected under one seed) each holding *members* (evaluation episodes).
//! One bootstrap replicate draws as many groups as there are, with
//! replacement, and within each drawn group as many members as it holds,
//! with replacement. The statistic is recomputed on every replicate from the
//! drawn `(group, member)` index pairs, so several arrays indexed alike (two
//! algorithms evaluated on the same routes, or one algorithm at several
//! budgets) are resampled *together*: that is what makes a difference
//! paired. The interval is the percentile interval of the replicates.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::interval::{check_level, Interval};
use crate::rng::{derive_seed, rng_from_seed};
use crate::{Error, Result};

/// Settings of a bootstrap: replicates, level and the explicit seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bootstrap {
    /// Replicates (2,000 is a common choice for 95 % percentile intervals).
    pub resamples: usize,
    /// Confidence level, e.g. 0.95.
    pub level: f64,
    /// Seed of the resampling; the same seed gives the same interval.
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap {
            resamples: 2_000,
            level: 0.95,
            seed: 0,
        }
    }
}

/// One replicate: the drawn `(group, member)` pairs, in draw order.
pub type Draw = [(usize, usize)];

impl Bootstrap {
    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        if self.resamples < 100 {
            return Err(Error::invalid(
                "resamples",
                self.resamples,
                "a percentile interval needs at least 100 bootstrap replicates",
            ));
        }
        check_level(self.level)
    }

    /// The same settings with a seed derived for one statistic (`stream`), so
    /// that every statistic of a report has its own reproducible stream.
    pub fn stream(&self, stream: u64) -> Bootstrap {
        Bootstrap {
            seed: derive_seed(self.seed, stream),
            ..*self
        }
    }

    /// The percentile interval of `statistic` over clustered replicates of
    /// groups of the given `sizes` (members per group). The estimate is the
    /// statistic of the full sample (every member once). A replicate whose
    /// statistic is NaN (undefined on that resample, like an AUC without a
    /// positive frame) is left out; more than 5 % of them, or any infinite
    /// value, is an error.
    pub fn clustered(
        &self,
        sizes: &[usize],
        statistic: impl FnMut(&Draw) -> f64,
    ) -> Result<Interval> {
        self.resample(sizes, true, statistic)
    }

    fn resample(
        &self,
        sizes: &[usize],
        draw_groups: bool,
        mut statistic: impl FnMut(&Draw) -> f64,
    ) -> Result<Interval> {
        self.validate()?;
        if sizes.is_empty() || sizes.contains(&0) {
            return Err(Error::invalid(
                "sizes",
                format!("{sizes:?}"),
                "a bootstrap needs at least one group, and no empty group",
            ));
        }
        let full: Vec<(usize, usize)> = sizes
            .iter()
            .enumerate()
            .flat_map(|(g, &n)| (0..n).map(move |m| (g, m)))
            .collect();
        let estimate = statistic(&full);
        let mut rng = rng_from_seed(self.seed);
        let mut draw = Vec::with_capacity(full.len());
        let mut values = Vec::with_capacity(self.resamples);
        for _ in 0..self.resamples {
            draw.clear();
            for k in 0..sizes.len() {
                let g = if draw_groups {
                    rng.random_range(0..sizes.len())
                } else {
                    k
                };
                for _ in 0..sizes[g] {
                    draw.push((g, rng.random_range(0..sizes[g])));
                }
            }
            let value = statistic(&draw);
            if value.is_nan() {
                continue;
            }
            if !value.is_finite() {
                return Err(Error::Inconsistent(format!(
                    "a bootstrap statistic came out {value} on a resample; it must be finite"
                )));
            }
            values.push(value);
        }
        let undefined = self.resamples - values.len();
        if undefined * 20 > self.resamples {
            return Err(Error::Inconsistent(format!(
                "the bootstrap statistic was undefined on {undefined} of {} resamples (more than 5 %); the sample is too small for an interval",
                self.resamples
            )));
        }
        if !estimate.is_finite() {
            return Err(Error::Inconsistent(format!(
                "a bootstrap statistic came out {estimate} on the full sample"
            )));
        }
        values.sort_by(f64::total_cmp);
        let alpha = (1.0 - self.level) / 2.0;
        Ok(Interval {
            estimate,
            lo: percentile(&values, alpha),
            hi: percentile(&values, 1.0 - alpha),
            level: self.level,
        })
    }

    /// Like [`clustered`](Self::clustered), but every group is kept once and
    /// only its members are resampled: for groups that are separate
    /// populations (the scenarios of Table I), not exchangeable repetitions.
    pub fn stratified(
        &self,
        sizes: &[usize],
        statistic: impl FnMut(&Draw) -> f64,
    ) -> Result<Interval> {
        self.resample(sizes, false, statistic)
    }

    /// The clustered interval of the mean of `values[group][member]`.
    pub fn mean(&self, values: &[Vec<f64>]) -> Result<Interval> {
        check_values(values)?;
        let sizes: Vec<usize> = values.iter().map(Vec::len).collect();
        self.clustered(&sizes, |draw| mean_of(values, draw))
    }

    /// The paired difference of means, `a - b`, where `a[g][m]` and `b[g][m]`
    /// were measured on the same unit (same seed, same evaluation route):
    /// both are resampled with the same draws.
    pub fn paired_difference(&self, a: &[Vec<f64>], b: &[Vec<f64>]) -> Result<Interval> {
        check_values(a)?;
        check_values(b)?;
        let sizes: Vec<usize> = a.iter().map(Vec::len).collect();
        let other: Vec<usize> = b.iter().map(Vec::len).collect();
        if sizes != other {
            return Err(Error::Inconsistent(format!(
                "a paired difference needs both samples measured on the same units (group sizes {sizes:?} against {other:?})"
            )));
        }
        self.clustered(&sizes, |draw| mean_of(a, draw) - mean_of(b, draw))
    }
}

fn check_values(values: &[Vec<f64>]) -> Result<()> {
    for (g, group) in values.iter().enumerate() {
        if let Some(m) = group.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("bootstrap value (group {g})"),
                index: m,
                value: group[m],
            });
        }
    }
    Ok(())
}

/// The mean of `values` over the drawn pairs.
pub fn mean_of(values: &[Vec<f64>], draw: &Draw) -> f64 {
    let sum: f64 = draw.iter().map(|&(g, m)| values[g][m]).sum();
    sum / draw.len() as f64
}

/// Linear interpolation between order statistics (type 7, the default of R
/// and NumPy) of sorted `values` at probability `p`.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
            let i = h.floor() as usize;
            let j = (i + 1).min(n - 1);
            sorted[i] + (h - i as f64) * (sorted[j] - sorted[i])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn boot(seed: u64) -> Bootstrap {
        Bootstrap {
            resamples: 500,
            level: 0.95,
            seed,
        }
    }

    #[test]
    fn percentiles_interpolate_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 1.0), 4.0);
        assert_eq!(percentile(&v, 0.5), 2.5);
        assert!((percentile(&v, 0.25) - 1.75).abs() < 1e-12);
        assert_eq!(percentile(&[7.0], 0.3), 7.0);
        assert!(percentile(&[], 0.3).is_nan());
    }

    #[test]
    fn deterministic_per_seed_and_different_across_seeds() {
        let values = vec![
            vec![1.0, 0.0, 1.0, 1.0],
            vec![0.0, 0.0, 1.0],
            vec![1.0, 1.0, 1.0, 0.0, 0.0],
        ];
        let a = boot(3).mean(&values).unwrap();
        assert_eq!(a, boot(3).mean(&values).unwrap());
        assert_ne!(a, boot(4).mean(&values).unwrap());
        assert!((a.estimate - 7.0 / 12.0).abs() < 1e-12);
        assert_ne!(boot(3).stream(1).seed, boot(3).stream(2).seed);
    }

    #[test]
    fn constant_data_gives_a_point_interval() {
        let values = vec![vec![0.25; 5], vec![0.25; 7]];
        let i = boot(1).mean(&values).unwrap();
        assert!((i.lo - 0.25).abs() < 1e-12 && (i.hi - 0.25).abs() < 1e-12);
    }

    #[test]
    fn one_group_of_coin_flips_matches_the_normal_approximation() {
        // 200 Bernoulli(0.5)-like values: the percentile interval of the
        // mean is close to 0.5 ± 1.96 * sqrt(0.25 / 200) = ± 0.069.
        let values = vec![(0..200).map(|i| f64::from(i % 2)).collect::<Vec<_>>()];
        let i = Bootstrap {
            resamples: 4_000,
            ..boot(11)
        }
        .mean(&values)
        .unwrap();
        assert!((i.width() / 2.0 - 0.069).abs() < 0.01, "{i:?}");
    }

    #[test]
    fn pairing_removes_the_shared_variation() {
        // b = a + 0.1 on every unit: the paired difference is exactly -0.1
        // on every replicate, though each mean alone varies a lot.
        let a: Vec<Vec<f64>> = (0..4)
            .map(|g| (0..10).map(|m| f64::from((g * 7 + m * 3) % 5)).collect())
            .collect();
        let b: Vec<Vec<f64>> = a
            .iter()
            .map(|g| g.iter().map(|v| v + 0.1).collect())
            .collect();
        let d = boot(5).paired_difference(&a, &b).unwrap();
        assert!((d.lo + 0.1).abs() < 1e-9 && (d.hi + 0.1).abs() < 1e-9);
        assert!(boot(5).mean(&a).unwrap().width() > 0.5);
        assert!(boot(5).paired_difference(&a, &b[..3]).is_err());
    }

    #[test]
    fn stratified_keeps_every_group_once() {
        // Group 0 is all zeros, group 1 all ones: a stratified replicate
        // always holds both halves, a clustered one may draw one group twice.
        let values = vec![vec![0.0; 6], vec![1.0; 6]];
        let sizes = [6, 6];
        let s = boot(2).stratified(&sizes, |d| mean_of(&values, d)).unwrap();
        assert!((s.lo - 0.5).abs() < 1e-12 && (s.hi - 0.5).abs() < 1e-12);
        let c = boot(2).clustered(&sizes, |d| mean_of(&values, d)).unwrap();
        assert_eq!((c.lo, c.hi), (0.0, 1.0));
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(boot(0).mean(&[]).is_err());
        assert!(boot(0).mean(&[vec![]]).is_err());
        assert!(boot(0).mean(&[vec![f64::NAN]]).is_err());
        let few = Bootstrap {
            resamples: 10,
            ..boot(0)
        };
        assert!(few.mean(&[vec![1.0]]).is_err());
        let level = Bootstrap {
            level: 1.0,
            ..boot(0)
        };
        assert!(level.mean(&[vec![1.0]]).is_err());
        assert!(boot(0).clustered(&[2], |_| f64::NAN).is_err());
    }

    proptest! {
        #[test]
        fn intervals_bracket_the_values_and_widen_with_confidence(
            groups in prop::collection::vec(prop::collection::vec(0.0f64..10.0, 1..12), 1..6),
            seed in any::<u64>(),
        ) {
            let narrow = Bootstrap { resamples: 300, level: 0.8, seed }.mean(&groups).unwrap();
            let wide = Bootstrap { resamples: 300, level: 0.99, seed }.mean(&groups).unwrap();
            let min = groups.iter().flatten().copied().fold(f64::INFINITY, f64::min);
            let max = groups.iter().flatten().copied().fold(f64::NEG_INFINITY, f64::max);
            prop_assert!(min - 1e-9 <= narrow.lo && narrow.hi <= max + 1e-9);
            // Same seed, same replicates: the 99 % interval holds the 80 % one.
            prop_assert!(wide.lo <= narrow.lo && wide.hi >= narrow.hi);
            prop_assert!(narrow.lo <= narrow.hi);
        }

        #[test]
        fn a_paired_difference_is_antisymmetric(
            a in prop::collection::vec(0.0f64..1.0, 2..20),
            shift in -0.5f64..0.5,
            seed in any::<u64>(),
        ) {
            let b: Vec<f64> = a.iter().enumerate().map(|(i, v)| v + shift * (i % 3) as f64).collect();
            let boot = Bootstrap { resamples: 200, level: 0.9, seed };
            let ab = boot
                .paired_difference(std::slice::from_ref(&a), std::slice::from_ref(&b))
                .unwrap();
            let ba = boot.paired_difference(&[b], &[a]).unwrap();
            prop_assert!((ab.lo + ba.hi).abs() < 1e-9 && (ab.hi + ba.lo).abs() < 1e-9);
            prop_assert!((ab.estimate + ba.estimate).abs() < 1e-12);
        }
    }
}
