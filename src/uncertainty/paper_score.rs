//! The paper's uncertainty score `U` (Cui et al. 2019, Section III-A).

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use super::{Binning, Samples, UncertaintyScore};
use crate::error::{check_len, check_non_negative};
use crate::samples::binning::{
    check_finite_param, BinnedTerms, DenseCounts, DenseHistogram, KlTable, DENSE,
};
use crate::{Error, Result};

/// The paper's uncertainty score `U` (Cui et al. 2019, Section III-A).
///
/// Per control signal `j` (steer, throttle, ...) the `N` samples are
/// discretised into bins of a fixed width (a [`Binning`]) and five terms are
/// computed:
///
/// | term | definition |
/// |---|---|
/// | `H`  | entropy of the bin frequencies, `-Σ_c (n_c/N) ln(n_c/N)` (natural log) |
/// | `VR` | variation ratio, `1 - n_{c*}/N`, with `c*` the mode bin |
/// | `SD` | mean distance to the mode, `Σ_n |yⁿ - c*| / N` |
/// | `TD` | temporal divergence, `KL(p_k ‖ p_{k-1})` between this and the previous step's smoothed bin distributions |
/// | `U`  | `[TD · H · VR + λ · SD]²` |
///
/// and the total is `U_0 + α · Σ_{j≥1} U_j` — for driving `U_steer + α·U_throttle`
/// with `α = 0.6` as in the paper.
///
/// Choices the paper leaves open, fixed here and documented:
///
/// - **Bins.** `[low, high]` cut into `ceil((high - low) / width)` bins.
///   Samples are first clamped into `[low, high]`, and every term is computed
///   from the clamped samples: an out-of-range sample of a normalised control
///   counts as the end value it would be executed as. Bin edges are the `f32`
///   values nearest to `low + k·width`, and a sample equal to an edge opens
///   the bin above it (`0.15_f32` lies in bin 23); see [`Binning`]. Default
///   `[-1, 1]` with width `0.05`, i.e. 40 bins: with `N = 20` samples of a
///   normalised control a confident network puts all samples in one or two
///   bins, an unsure one spreads them over several, so `H` and `VR` can tell
///   the two apart.
/// - **Mode.** `c*` is the bin with the most samples (ties: the lowest bin);
///   as a *value* (for `SD` and for the mode action) it is the mean of the
///   (clamped) samples inside that bin, so `SD = 0` whenever all samples
///   agree, and `c*` lies inside its bin and inside `[low, high]`.
/// - **Smoothing of `TD`.** KL divergence is infinite when the previous step
///   has an empty bin that the current step occupies, which with 20 samples is
///   the rule, not the exception. Both distributions are therefore smoothed
///   additively: `p_c = (n_c + ε) / (N + ε·B)` over all `B` bins, with a
///   pseudo-count `ε = 0.1` per bin by default (`ε > 0` is required). Identical
///   histograms still give exactly `TD = 0`.
/// - **First step.** With no previous step, `TD = 0`, so `U = (λ·SD)²`.
/// - **λ.** Default `10`: MC-Dropout spreads of normalised controls are
///   typically `SD ≈ 0.01–0.1`, which `λ = 10` brings to the order of the
///   `TD·H·VR` product (`H ≤ ln 20 ≈ 3`, `VR < 1`), as the paper asks.
///
/// ```
/// use uail::uncertainty::{PaperScore, Samples, UncertaintyScore};
///
/// let score = PaperScore::default();
/// // 4 samples of [steer, throttle]: steer spread over two bins, throttle agreed.
/// let now = Samples::new(2, vec![0.0, 0.5, 0.0, 0.5, 0.0, 0.5, 0.2, 0.5])?;
/// let terms = score.terms(&now, None)?;
/// assert!(terms[0].h > 0.0 && terms[1].h == 0.0);
/// assert!(score.score(&now, Some(&now))? > 0.0);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct PaperScore {
    config: PaperScoreConfig,
    bins: usize,
    /// `TD`'s terms for the first sample count scored (a cache: with the
    /// counts of `N` samples there are only `(N + 1)²` distinct terms).
    kl_table: OnceLock<KlTable>,
}

/// Equal when the configurations are (the cache aside).
impl PartialEq for PaperScore {
    fn eq(&self, other: &Self) -> bool {
        self.config == other.config
    }
}

/// Parameters of [`PaperScore`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PaperScoreConfig {
    /// How samples are discretised.
    pub binning: Binning,
    /// Weight λ of `SD` inside the square (>= 0).
    pub lambda: f64,
    /// Weight α of the second and later controls (throttle) in the total (>= 0).
    pub alpha: f64,
    /// Pseudo-count ε added to every bin before `TD`'s KL divergence (> 0).
    pub smoothing: f64,
}

impl Default for PaperScoreConfig {
    fn default() -> Self {
        PaperScoreConfig {
            binning: Binning::default(),
            lambda: 10.0,
            alpha: 0.6,
            smoothing: 0.1,
        }
    }
}

impl PaperScoreConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.binning.validate()?;
        check_non_negative("lambda", self.lambda)?;
        check_finite_param("lambda", self.lambda)?;
        check_non_negative("alpha", self.alpha)?;
        check_finite_param("alpha", self.alpha)?;
        if !(self.smoothing > 0.0 && self.smoothing.is_finite()) {
            return Err(Error::invalid(
                "smoothing",
                self.smoothing,
                "must be finite and > 0 (it keeps TD finite)",
            ));
        }
        Ok(())
    }
}

/// The five terms of one control at one step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlTerms {
    /// Entropy `H`.
    pub h: f64,
    /// Variation ratio `VR`.
    pub vr: f64,
    /// Mean deviation from the mode `SD`.
    pub sd: f64,
    /// Temporal divergence `TD` (0 without a previous step).
    pub td: f64,
    /// `U = [TD·H·VR + λ·SD]²`.
    pub u: f64,
    /// The mode `c*` as a value.
    pub mode: f64,
}

impl Default for PaperScore {
    fn default() -> Self {
        let config = PaperScoreConfig::default();
        let bins = config.binning.num_bins();
        PaperScore {
            config,
            bins,
            kl_table: OnceLock::new(),
        }
    }
}

impl PaperScore {
    /// A score with checked parameters.
    pub fn new(config: PaperScoreConfig) -> Result<Self> {
        config.validate()?;
        let bins = config.binning.num_bins();
        Ok(PaperScore {
            config,
            bins,
            kl_table: OnceLock::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PaperScoreConfig {
        &self.config
    }

    /// `H`, `VR`, `SD`, `TD` and `U` of every control.
    pub fn terms(
        &self,
        current: &Samples,
        previous: Option<&Samples>,
    ) -> Result<Vec<ControlTerms>> {
        if let Some(p) = previous {
            check_len(
                || "previous step's samples (action dim)".into(),
                current.dim(),
                p.dim(),
            )?;
        }
        let binning = &self.config.binning;
        let (bins, eps) = (self.bins, self.config.smoothing);
        let n = current.len();
        let table = (n <= DENSE && bins <= DENSE)
            .then(|| self.kl_table.get_or_init(|| KlTable::new(n, bins, eps)));
        let dense = current.dense_histograms(binning);
        // The previous step's counts: usually kept from when it was scored.
        let previous_dense = previous.and_then(|p| p.cached_histograms(binning));
        Ok((0..current.dim())
            .map(|j| {
                let ((h, vr, sd, mode), td) = match dense.as_deref() {
                    Some(histograms) => {
                        let hist = &histograms[j];
                        let td = previous.map_or(0.0, |p| {
                            self.dense_td(hist, current, p, previous_dense, j, table)
                        });
                        (hist.terms(), td)
                    }
                    None => {
                        let hist = binning.histogram(current.column(j));
                        let td = previous.map_or(0.0, |p| {
                            hist.kl_smoothed(&binning.histogram(p.column(j)), bins, eps)
                        });
                        (hist.terms(), td)
                    }
                };
                let inner = td * h * vr + self.config.lambda * sd;
                ControlTerms {
                    h,
                    vr,
                    sd,
                    td,
                    u: inner * inner,
                    mode,
                }
            })
            .collect())
    }

    /// `TD` of control `j` when this step's histogram is dense: against the
    /// previous step's kept counts, or counts made now, or (when the
    /// previous samples do not fit a dense histogram) the general path.
    fn dense_td(
        &self,
        hist: &DenseHistogram,
        current: &Samples,
        previous: &Samples,
        kept: Option<&[DenseHistogram]>,
        j: usize,
        table: Option<&KlTable>,
    ) -> f64 {
        let binning = &self.config.binning;
        let (bins, eps) = (self.bins, self.config.smoothing);
        let fresh;
        let counts = match kept {
            Some(kept) => Some(&kept[j].counts),
            None => {
                fresh = DenseCounts::new(binning, bins, previous.column(j));
                fresh.as_ref()
            }
        };
        match counts {
            Some(prev) => hist.counts.kl_smoothed(prev, eps, table),
            None => binning.histogram(current.column(j)).kl_smoothed(
                &binning.histogram(previous.column(j)),
                bins,
                eps,
            ),
        }
    }

    /// Combines per-control `U`s: `U_0 + α Σ_{j≥1} U_j`.
    pub fn total(&self, terms: &[ControlTerms]) -> f64 {
        terms
            .iter()
            .enumerate()
            .map(|(j, t)| if j == 0 { t.u } else { self.config.alpha * t.u })
            .sum()
    }

    /// The per-control mode `c*` of `samples`: the paper's control output.
    pub fn mode_action(&self, samples: &Samples) -> Vec<f32> {
        crate::samples::mode_action(&self.config.binning, samples)
    }
}

impl UncertaintyScore for PaperScore {
    fn score(&self, current: &Samples, previous: Option<&Samples>) -> Result<f64> {
        Ok(self.total(&self.terms(current, previous)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_config_names_the_field() {
        let mut c = PaperScoreConfig {
            smoothing: 0.0,
            ..PaperScoreConfig::default()
        };
        assert!(matches!(
            PaperScore::new(c.clone()),
            Err(Error::InvalidParameter {
                name: "smoothing",
                ..
            })
        ));
        c.smoothing = 0.1;
        c.binning.width = -1.0;
        assert!(matches!(
            PaperScore::new(c.clone()),
            Err(Error::InvalidParameter { name: "width", .. })
        ));
        c.binning.width = 0.1;
        c.lambda = f64::NAN;
        assert!(matches!(
            PaperScore::new(c),
            Err(Error::InvalidParameter { name: "lambda", .. })
        ));
    }

    #[test]
    fn kept_histograms_give_the_same_bits_as_fresh_ones() {
        let score = PaperScore::default();
        let other = Binning {
            low: -0.5,
            high: 0.5,
            width: 0.1,
        };
        let mut rng = crate::rng::rng_from_seed(3);
        let mut draw = || {
            use rand::Rng;
            let values = (0..40).map(|_| rng.random_range(-1.3..1.3f32)).collect();
            Samples::new(2, values).unwrap()
        };
        for _ in 0..50 {
            let (before, now) = (draw(), draw());
            let fresh = |s: &Samples| Samples::new(2, s.values().to_vec()).unwrap();
            let expected = score.score(&fresh(&now), Some(&fresh(&before))).unwrap();
            // `before` scored first (its histograms kept, as in a rollout),
            // then under another binning (kept ones not reused for it).
            score.score(&before, None).unwrap();
            assert_eq!(
                before
                    .cached_histograms(&Binning::default())
                    .map(|h| h.len()),
                Some(2)
            );
            assert!(before.cached_histograms(&other).is_none());
            assert_eq!(
                score.score(&now, Some(&before)).unwrap().to_bits(),
                expected.to_bits()
            );
            assert_eq!(
                crate::samples::mode_action(&other, &now),
                crate::samples::mode_action(&other, &fresh(&now))
            );
            assert_eq!(score.mode_action(&now), score.mode_action(&fresh(&now)));
        }
    }

    #[test]
    fn previous_of_another_dim_is_refused() {
        let s = PaperScore::default();
        let a = Samples::new(2, vec![0.0; 4]).unwrap();
        let b = Samples::new(1, vec![0.0; 2]).unwrap();
        assert!(matches!(
            s.score(&a, Some(&b)),
            Err(Error::DimensionMismatch { .. })
        ));
    }
}
