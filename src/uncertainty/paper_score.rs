//! The paper's uncertainty score `U` (Cui et al. 2019, Section III-A).

use serde::{Deserialize, Serialize};

use super::{Samples, UncertaintyScore};
use crate::error::{check_len, check_non_negative};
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
/// - **Bins.** `[low, high)` cut into `ceil((high - low) / width)` bins; values
///   outside are clamped into the first or last bin. Default `[-1, 1]` with
///   width `0.05`, i.e. 40 bins: with `N = 20` samples of a normalised control
///   a confident network puts all samples in one or two bins, an unsure one
///   spreads them over several, so `H` and `VR` can tell the two apart.
/// - **Mode.** `c*` is the bin with the most samples (ties: the lowest bin);
///   as a *value* (for `SD` and for the mode action) it is the mean of the
///   samples inside that bin, so `SD = 0` whenever all samples agree.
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
#[derive(Debug, Clone, PartialEq)]
pub struct PaperScore {
    config: PaperScoreConfig,
    bins: usize,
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

fn check_finite_param(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid(name, v, "must be finite"))
    }
}

/// Fixed-width bins over `[low, high)`; values outside are clamped into the
/// end bins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Binning {
    /// Lower edge of the first bin.
    pub low: f64,
    /// Upper edge of the last bin (the last bin may extend past it by less than a width).
    pub high: f64,
    /// Bin width (> 0).
    pub width: f64,
}

impl Default for Binning {
    fn default() -> Self {
        Binning {
            low: -1.0,
            high: 1.0,
            width: 0.05,
        }
    }
}

impl Binning {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_finite_param("low", self.low)?;
        check_finite_param("high", self.high)?;
        if self.high <= self.low {
            return Err(Error::invalid("high", self.high, "must exceed low"));
        }
        if !(self.width > 0.0 && self.width.is_finite()) {
            return Err(Error::invalid(
                "width",
                self.width,
                "must be finite and > 0",
            ));
        }
        if (self.high - self.low) / self.width > 1e6 {
            return Err(Error::invalid(
                "width",
                self.width,
                "gives more than 10^6 bins",
            ));
        }
        Ok(())
    }

    /// Number of bins `B`.
    pub fn num_bins(&self) -> usize {
        // The small slack keeps e.g. 2.0 / 0.05 = 40.000000000000004 at 40 bins.
        (((self.high - self.low) / self.width) - 1e-9)
            .ceil()
            .max(1.0) as usize
    }

    /// The bin of `value`.
    pub fn bin(&self, value: f64) -> usize {
        let last = self.num_bins() - 1;
        let raw = ((value - self.low) / self.width).floor();
        if raw <= 0.0 {
            0
        } else {
            (raw as usize).min(last)
        }
    }

    /// The occupied bins of `values`, ascending, with their counts and the
    /// mean of the values inside each.
    pub fn histogram(&self, values: impl IntoIterator<Item = f32>) -> Histogram {
        // Sorting makes every sum below independent of the sample order. f32
        // keys sort as integers after flipping (IEEE total order).
        let mut keys: Vec<u32> = values.into_iter().map(order_key).collect();
        keys.sort_unstable();
        let sorted: Vec<f64> = keys
            .into_iter()
            .map(|k| f64::from(from_order_key(k)))
            .collect();
        let last = self.num_bins() - 1;
        let bin = |v: f64| {
            let raw = ((v - self.low) / self.width).floor();
            if raw <= 0.0 {
                0
            } else {
                (raw as usize).min(last)
            }
        };
        let mut bins: Vec<BinCount> = Vec::new();
        for &v in &sorted {
            let b = bin(v);
            match bins.last_mut() {
                Some(last) if last.bin == b => {
                    last.count += 1;
                    last.sum += v;
                }
                _ => bins.push(BinCount {
                    bin: b,
                    count: 1,
                    sum: v,
                }),
            }
        }
        Histogram {
            total: sorted.len(),
            values: sorted,
            bins,
        }
    }
}

fn order_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b >> 31 == 1 {
        !b
    } else {
        b | 0x8000_0000
    }
}

fn from_order_key(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & 0x7FFF_FFFF } else { !k })
}

/// One occupied bin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BinCount {
    /// Bin index.
    pub bin: usize,
    /// Samples in it.
    pub count: usize,
    /// Sum of those samples (sorted-order summation, so order-independent).
    pub sum: f64,
}

/// The discretised samples of one control.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    /// `N`.
    pub total: usize,
    /// The samples, sorted.
    pub values: Vec<f64>,
    /// Occupied bins, ascending.
    pub bins: Vec<BinCount>,
}

impl Histogram {
    /// The mode bin: most samples, lowest bin on ties (an empty bin 0 when
    /// there are no samples).
    pub fn mode(&self) -> BinCount {
        let mut best = BinCount {
            bin: 0,
            count: 0,
            sum: 0.0,
        };
        for b in &self.bins {
            if b.count > best.count {
                best = *b;
            }
        }
        best
    }

    /// `c*` as a value: the mean of the samples in the mode bin (0 without samples).
    pub fn mode_value(&self) -> f64 {
        let m = self.mode();
        if m.count == 0 {
            0.0
        } else {
            m.sum / m.count as f64
        }
    }

    /// Entropy of the bin frequencies (natural log).
    pub fn entropy(&self) -> f64 {
        let n = self.total as f64;
        let h: f64 = self
            .bins
            .iter()
            .map(|b| {
                let f = b.count as f64 / n;
                -f * f.ln()
            })
            .sum();
        h.max(0.0)
    }

    /// Variation ratio `1 - n_{c*} / N` (0 without samples).
    pub fn variation_ratio(&self) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        1.0 - self.mode().count as f64 / self.total as f64
    }

    /// Mean absolute deviation from `c*`.
    pub fn deviation_from_mode(&self) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let c = self.mode_value();
        self.values.iter().map(|v| (v - c).abs()).sum::<f64>() / self.total as f64
    }

    /// `KL(self ‖ previous)` over `bins` bins, both smoothed with pseudo-count `eps`.
    pub fn kl_smoothed(&self, previous: &Histogram, bins: usize, eps: f64) -> f64 {
        let b = bins as f64;
        let zp = self.total as f64 + eps * b;
        let zq = previous.total as f64 + eps * b;
        let (mut i, mut j) = (0, 0);
        let (mut kl, mut seen) = (0.0, 0usize);
        let term = |n: usize, m: usize| {
            let p = (n as f64 + eps) / zp;
            let q = (m as f64 + eps) / zq;
            p * (p / q).ln()
        };
        // Merge the two sorted lists of occupied bins.
        while i < self.bins.len() || j < previous.bins.len() {
            let bi = self.bins.get(i).map_or(usize::MAX, |x| x.bin);
            let bj = previous.bins.get(j).map_or(usize::MAX, |x| x.bin);
            let (n, m) = if bi == bj {
                i += 1;
                j += 1;
                (self.bins[i - 1].count, previous.bins[j - 1].count)
            } else if bi < bj {
                i += 1;
                (self.bins[i - 1].count, 0)
            } else {
                j += 1;
                (0, previous.bins[j - 1].count)
            };
            kl += term(n, m);
            seen += 1;
        }
        // Bins empty in both contribute only through different normalisers.
        let empty = bins.saturating_sub(seen);
        if empty > 0 && zp != zq {
            kl += empty as f64 * term(0, 0);
        }
        kl.max(0.0)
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
        PaperScore { config, bins }
    }
}

impl PaperScore {
    /// A score with checked parameters.
    pub fn new(config: PaperScoreConfig) -> Result<Self> {
        config.validate()?;
        let bins = config.binning.num_bins();
        Ok(PaperScore { config, bins })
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
        Ok((0..current.dim())
            .map(|j| {
                let hist = binning.histogram(current.column(j));
                let h = hist.entropy();
                let vr = hist.variation_ratio();
                let sd = hist.deviation_from_mode();
                let td = previous.map_or(0.0, |p| {
                    let prev = binning.histogram(p.column(j));
                    hist.kl_smoothed(&prev, self.bins, self.config.smoothing)
                });
                let inner = td * h * vr + self.config.lambda * sd;
                ControlTerms {
                    h,
                    vr,
                    sd,
                    td,
                    u: inner * inner,
                    mode: hist.mode_value(),
                }
            })
            .collect())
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
        mode_action(&self.config.binning, samples)
    }
}

/// The per-control mode value of `samples` under `binning`.
pub fn mode_action(binning: &Binning, samples: &Samples) -> Vec<f32> {
    (0..samples.dim())
        .map(|j| binning.histogram(samples.column(j)).mode_value() as f32)
        .collect()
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
    fn bins_cover_the_range() {
        let b = Binning::default();
        assert_eq!(b.num_bins(), 40);
        assert_eq!(b.bin(-1.0), 0);
        assert_eq!(b.bin(-5.0), 0);
        assert_eq!(b.bin(0.0), 20);
        assert_eq!(b.bin(0.999), 39);
        assert_eq!(b.bin(7.0), 39);
    }

    #[test]
    fn empty_histograms_do_not_panic() {
        let h = Binning::default().histogram(std::iter::empty());
        assert_eq!(
            (
                h.entropy(),
                h.variation_ratio(),
                h.deviation_from_mode(),
                h.mode_value()
            ),
            (0.0, 0.0, 0.0, 0.0)
        );
        let other = Binning::default().histogram([0.5f32]);
        assert!(other.kl_smoothed(&h, 40, 0.1).is_finite());
    }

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
