//! Discretised samples: the bins, histograms and smoothed KL divergence
//! behind [`PaperScore`](super::PaperScore).
//!
//! Two implementations compute the same numbers: [`Histogram`], general and
//! allocating, and a crate-private dense path for the common case (at most
//! 64 samples in at most 64 bins: the paper's 20 samples in 40 bins) that
//! needs no allocation, no comparison sort and no logarithm per call, since a
//! UAIL decision scores two sample sets per control at every step. Tests pin
//! the two to the same bits.

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Fixed-width bins over `[low, high]`.
///
/// The rules, which both implementations (general and dense) follow to the bit:
///
/// - **Clamping.** Every sample is first clamped into `[low, high]` (rounded
///   to `f32`, the precision samples are stored in): a normalised control's
///   out-of-range sample counts as the end value it would be executed as.
///   All terms (counts, `c*`, `SD`, `TD`) see the clamped samples, so the mode's
///   value — the mean of the samples in the mode bin — lies inside that bin
///   and inside `[low, high]`.
/// - **Edges.** Bin `k` is `[E_k, E_{k+1})`, with `E_k` the `f32` nearest to
///   `low + k·width` (evaluated in `f64`); the first bin is open below and the
///   last one closed above (it holds `high`). A sample equal to an edge belongs
///   to the bin *above* it: the sample `0.15_f32` opens bin 23 of the default
///   bins, although `0.15_f32 < 0.15` as a real number. The bin index is
///   computed as `floor((v − low) / width)` in `f64` and then corrected by one
///   comparison against each neighbouring `f32` edge, which is exact as long as
///   the width spans many `f32` steps ([`validate`](Self::validate) checks it).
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

pub(crate) fn check_finite_param(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid(name, v, "must be finite"))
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
        for (name, v) in [("low", self.low), ("high", self.high)] {
            if v.abs() > F32_RANGE {
                return Err(Error::invalid(
                    name,
                    v,
                    "must lie within ±1e30 (samples are f32)",
                ));
            }
        }
        // 2^-19 of the magnitude is at least 16 f32 steps: neighbouring f32
        // edges stay distinct and the one-step edge correction exact.
        let magnitude = self.low.abs().max(self.high.abs());
        if self.width < magnitude * 2f64.powi(-19) {
            return Err(Error::invalid(
                "width",
                self.width,
                "is too fine for f32 samples at this range (needs >= 2^-19 of max(|low|, |high|))",
            ));
        }
        Ok(())
    }

    /// `value` clamped into `[low, high]` (as `f32`); never panics, even on an
    /// unvalidated binning.
    #[inline(always)]
    pub fn clamp(&self, value: f32) -> f32 {
        value.max(self.low as f32).min(self.high as f32)
    }

    /// The lower edge `E_k` of bin `k`: the `f32` nearest to `low + k·width`.
    pub fn edge(&self, k: usize) -> f32 {
        (self.low + k as f64 * self.width) as f32
    }

    /// Number of bins `B`.
    pub fn num_bins(&self) -> usize {
        // The small slack keeps e.g. 2.0 / 0.05 = 40.000000000000004 at 40 bins.
        (((self.high - self.low) / self.width) - 1e-9)
            .ceil()
            .max(1.0) as usize
    }

    /// The bin of `value`, rounded to the nearest `f32` first (the precision
    /// samples are stored in); see the type docs for the edge rule.
    pub fn bin(&self, value: f64) -> usize {
        self.bin_below(value as f32, (self.num_bins() - 1) as f64)
    }

    /// The bin of an `f32` sample.
    pub fn bin_f32(&self, value: f32) -> usize {
        self.bin_below(value, (self.num_bins() - 1) as f64)
    }

    /// The bin of `value` given the last bin's index, branch-free: the guess
    /// `floor((v - low) / width)` clamped to `[0, last]` (for `raw >= 0`
    /// truncation is floor, and `as usize` saturates), then moved one bin down
    /// when `value` lies below its lower `f32` edge, or one up when it reaches
    /// the next edge. The guess is at most one bin off (see the type docs).
    #[inline(always)]
    fn bin_below(&self, value: f32, last: f64) -> usize {
        let guess = ((f64::from(value) - self.low) / self.width)
            .max(0.0)
            .min(last) as usize;
        let g = guess as f64;
        let lower = (self.low + g * self.width) as f32;
        let upper = (self.low + (g + 1.0) * self.width) as f32;
        let down = usize::from((guess > 0) & (value < lower));
        let up = usize::from((g < last) & (value >= upper));
        guess - down + up
    }

    /// The occupied bins of `values`, ascending, with their counts and the
    /// mean of the values inside each.
    pub fn histogram(&self, values: impl IntoIterator<Item = f32>) -> Histogram {
        // Sorting makes every sum below independent of the sample order. f32
        // keys sort as integers after flipping (IEEE total order).
        let mut keys: Vec<u32> = values
            .into_iter()
            .map(|v| order_key(self.clamp(v)))
            .collect();
        keys.sort_unstable();
        let sorted: Vec<f32> = keys.into_iter().map(from_order_key).collect();
        let last = (self.num_bins() - 1) as f64;
        let mut bins: Vec<BinCount> = Vec::new();
        for &v32 in &sorted {
            let b = self.bin_below(v32, last);
            let v = f64::from(v32);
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
            values: sorted.into_iter().map(f64::from).collect(),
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
#[derive(Debug, Clone, Copy, PartialEq, Default)]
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
    /// The samples, clamped into the bins' range and sorted.
    pub values: Vec<f64>,
    /// Occupied bins, ascending.
    pub bins: Vec<BinCount>,
}

impl Histogram {
    /// The mode bin: most samples, lowest bin on ties (an empty bin 0 when
    /// there are no samples).
    pub fn mode(&self) -> BinCount {
        let mut best = BinCount::default();
        for b in &self.bins {
            if b.count > best.count {
                best = *b;
            }
        }
        best
    }

    /// `c*` as a value: the mean of the (clamped) samples in the mode bin,
    /// kept between the bin's smallest and largest sample so that rounding
    /// cannot move it out of the bin (0 without samples).
    pub fn mode_value(&self) -> f64 {
        let m = self.mode();
        if m.count == 0 {
            return 0.0;
        }
        let start: usize = self
            .bins
            .iter()
            .take_while(|b| b.bin < m.bin)
            .map(|b| b.count)
            .sum();
        mean_within(
            m.sum,
            m.count,
            self.values[start],
            self.values[start + m.count - 1],
        )
    }

    /// Entropy of the bin frequencies (natural log).
    pub fn entropy(&self) -> f64 {
        let h: f64 = self
            .bins
            .iter()
            .map(|b| entropy_term(b.count, self.total))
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
        let (np, nq) = (self.total, previous.total);
        let term = |n: usize, m: usize| kl_term(n, m, np, nq, bins, eps);
        let (mut i, mut j) = (0, 0);
        let (mut kl, mut seen) = (0.0, 0usize);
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
        if empty > 0 && np != nq {
            kl += empty as f64 * term(0, 0);
        }
        kl.max(0.0)
    }
}

/// Largest `|low|`, `|high|` a [`Binning`] accepts: well inside `f32`'s range.
const F32_RANGE: f64 = 1e30;

/// `sum / count`, kept within `[min, max]`, the extreme values summed.
#[inline]
fn mean_within(sum: f64, count: usize, min: f64, max: f64) -> f64 {
    (sum / count as f64).max(min).min(max)
}

/// `-f ln f` with `f = count / total`.
fn entropy_term(count: usize, total: usize) -> f64 {
    let f = count as f64 / total as f64;
    -f * f.ln()
}

/// `p ln(p / q)` for smoothed frequencies `p = (n + ε) / (N_p + εB)` and
/// `q = (m + ε) / (N_q + εB)`.
fn kl_term(n: usize, m: usize, total_p: usize, total_q: usize, bins: usize, eps: f64) -> f64 {
    let b = bins as f64;
    let p = (n as f64 + eps) / (total_p as f64 + eps * b);
    let q = (m as f64 + eps) / (total_q as f64 + eps * b);
    p * (p / q).ln()
}

/// The dense path's limit on samples and on bins.
pub(crate) const DENSE: usize = 64;

/// `entropy_term(c, n)` for `0 <= c <= n <= DENSE` at `[n * (DENSE + 1) + c]`
/// (0 for `c = 0`, an empty bin).
fn entropy_table() -> &'static [f64] {
    static TABLE: OnceLock<Vec<f64>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let side = DENSE + 1;
        let mut table = vec![0.0; side * side];
        for n in 1..side {
            for c in 1..=n {
                table[n * side + c] = entropy_term(c, n);
            }
        }
        table
    })
}

/// The smoothed KL terms of one `(N, B, ε)` with both steps holding `N`
/// samples: `[n * (N + 1) + m]` for a bin holding `n` samples now and `m`
/// before. With counts of `N` samples there are only `(N + 1)²` terms.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct KlTable {
    samples: usize,
    bins: usize,
    smoothing: f64,
    terms: Vec<f64>,
}

impl KlTable {
    pub(crate) fn new(samples: usize, bins: usize, smoothing: f64) -> Self {
        let side = samples + 1;
        let mut terms = vec![0.0; side * side];
        for n in 0..side {
            for m in 0..side {
                terms[n * side + m] = kl_term(n, m, samples, samples, bins, smoothing);
            }
        }
        KlTable {
            samples,
            bins,
            smoothing,
            terms,
        }
    }

    fn fits(&self, samples: usize, bins: usize, smoothing: f64) -> bool {
        self.samples == samples && self.bins == bins && self.smoothing == smoothing
    }
}

/// The counts of one control's samples in at most [`DENSE`] bins.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DenseCounts {
    pub(crate) total: usize,
    bins: usize,
    /// At most [`DENSE`] samples each: `u16` keeps a histogram small.
    counts: [u16; DENSE],
    /// Bit `b` set when bin `b` holds a sample: sums visit only these bins,
    /// in ascending order as [`Histogram`] does.
    occupied: u64,
}

/// The set bits of `mask`, ascending.
fn bits(mut mask: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (mask != 0).then(|| {
            let b = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            b
        })
    })
}

/// [`DenseCounts`] plus what the terms other than `TD` need: the samples
/// sorted (as `f32`, which they are: 256 bytes rather than 512, so that a
/// sample set's histograms fit one small allocation). The mode bin's sum is
/// summed from them when asked for, in sorted order as [`Histogram`] sums.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DenseHistogram {
    pub(crate) counts: DenseCounts,
    sorted: [f32; DENSE],
}

impl DenseCounts {
    /// `None` unless `total <= DENSE` and `bins <= DENSE`. Counting needs no
    /// sort: the previous step's samples enter `TD` only through counts.
    pub(crate) fn new(
        binning: &Binning,
        bins: usize,
        column: impl Iterator<Item = f32>,
    ) -> Option<Self> {
        let (values, total) = gather(bins, column)?;
        let last = (bins - 1) as f64;
        // Samples of one step mostly share a few bins: counting alternately
        // into two arrays halves the chains of increments to one address.
        let mut partial = [[0u32; DENSE]; 2];
        let mut occupied = 0u64;
        for (i, &v) in values[..total].iter().enumerate() {
            let b = binning.bin_below(v, last);
            partial[i & 1][b] += 1;
            occupied |= 1 << b;
        }
        let mut counts = [0u16; DENSE];
        for ((c, p), q) in counts.iter_mut().zip(&partial[0]).zip(&partial[1]) {
            // At most `DENSE` samples in all: the sum fits.
            *c = (p + q) as u16;
        }
        Some(DenseCounts {
            total,
            bins,
            counts,
            occupied,
        })
    }

    /// [`Histogram::kl_smoothed`] of these counts against `previous`'s, to
    /// the bit: the same terms over the same bins in the same order.
    pub(crate) fn kl_smoothed(
        &self,
        previous: &DenseCounts,
        eps: f64,
        table: Option<&KlTable>,
    ) -> f64 {
        let (np, nq, bins) = (self.total, previous.total, self.bins);
        let table = table.filter(|t| np == nq && t.fits(np, bins, eps));
        let term = |n: usize, m: usize| match table {
            Some(t) => t.terms[n * (t.samples + 1) + m],
            None => kl_term(n, m, np, nq, bins, eps),
        };
        let union = self.occupied | previous.occupied;
        let mut kl = 0.0;
        for b in bits(union) {
            kl += term(self.counts[b] as usize, previous.counts[b] as usize);
        }
        let empty = bins - union.count_ones() as usize;
        if empty > 0 && np != nq {
            kl += empty as f64 * term(0, 0);
        }
        kl.max(0.0)
    }
}

impl DenseHistogram {
    /// `None` unless `total <= DENSE` and `bins <= DENSE`.
    pub(crate) fn new(
        binning: &Binning,
        bins: usize,
        column: impl Iterator<Item = f32>,
    ) -> Option<Self> {
        let (values, total) = gather(bins, column)?;
        let mut keys = [0u32; DENSE];
        for (k, &v) in keys.iter_mut().zip(&values[..total]) {
            *k = order_key(binning.clamp(v));
        }
        let keys = rank_sort(&keys[..total]);
        let last = (bins - 1) as f64;
        let mut counts = [0u16; DENSE];
        let mut sorted = [0.0f32; DENSE];
        let mut occupied = 0u64;
        // Every value's bin first, each independent of the others (so the
        // divisions overlap), then the counts: sorted values fill each bin
        // in one run, whose count stays in a register (stored every step,
        // the last store wins) and restarts without a branch.
        let mut bin_of = [0u8; DENSE];
        for ((slot, b), &k) in sorted.iter_mut().zip(&mut bin_of).zip(&keys[..total]) {
            let v = from_order_key(k);
            *slot = v;
            // At most `DENSE` (64) bins: the index fits a byte.
            *b = binning.bin_below(v, last) as u8;
        }
        let (mut run_bin, mut run_count) = (usize::MAX, 0u16);
        for &b in &bin_of[..total] {
            let b = usize::from(b);
            run_count = u16::from(b == run_bin) * run_count + 1;
            run_bin = b;
            counts[b] = run_count;
            occupied |= 1 << b;
        }
        Some(DenseHistogram {
            counts: DenseCounts {
                total,
                bins,
                counts,
                occupied,
            },
            sorted,
        })
    }

    /// The mode bin's index and count (lowest bin on ties).
    fn mode(&self) -> (usize, u16) {
        let mut best = (0, 0);
        for b in bits(self.counts.occupied) {
            let c = self.counts.counts[b];
            if c > best.1 {
                best = (b, c);
            }
        }
        best
    }

    /// As [`Histogram::mode_value`].
    pub(crate) fn mode_value(&self) -> f64 {
        match self.mode() {
            (_, 0) => 0.0,
            (b, c) => {
                let below = self.counts.occupied & ((1u64 << b) - 1);
                let start: usize = bits(below).map(|k| self.counts.counts[k] as usize).sum();
                let run = &self.sorted[start..start + c as usize];
                // From -0.0, the identity of addition, as the run's first value.
                let sum = run.iter().fold(-0.0f64, |s, &v| s + f64::from(v));
                mean_within(
                    sum,
                    run.len(),
                    f64::from(run[0]),
                    f64::from(run[run.len() - 1]),
                )
            }
        }
    }

    /// As [`Histogram::entropy`].
    pub(crate) fn entropy(&self) -> f64 {
        let n = self.counts.total;
        let row = &entropy_table()[n * (DENSE + 1)..][..DENSE + 1];
        let h: f64 = bits(self.counts.occupied)
            .map(|b| row[self.counts.counts[b] as usize])
            .sum();
        h.max(0.0)
    }

    /// As [`Histogram::variation_ratio`].
    pub(crate) fn variation_ratio(&self) -> f64 {
        if self.counts.total == 0 {
            return 0.0;
        }
        1.0 - f64::from(self.mode().1) / self.counts.total as f64
    }

    /// As [`Histogram::deviation_from_mode`].
    pub(crate) fn deviation_from_mode(&self) -> f64 {
        let n = self.counts.total;
        if n == 0 {
            return 0.0;
        }
        let c = self.mode_value();
        self.sorted[..n]
            .iter()
            .map(|&v| (f64::from(v) - c).abs())
            .sum::<f64>()
            / n as f64
    }
}

/// The column's values and their number, or `None` when they or the `bins`
/// are more than the dense path holds.
fn gather(bins: usize, column: impl Iterator<Item = f32>) -> Option<([f32; DENSE], usize)> {
    if bins > DENSE {
        return None;
    }
    let mut values = [0.0f32; DENSE];
    let mut total = 0;
    for v in column {
        *values.get_mut(total)? = v;
        total += 1;
    }
    Some((values, total))
}

/// The four per-step terms of one control's binned samples, however stored.
pub(crate) trait BinnedTerms {
    /// `(H, VR, SD, c*)`.
    fn terms(&self) -> (f64, f64, f64, f64);
}

impl BinnedTerms for Histogram {
    fn terms(&self) -> (f64, f64, f64, f64) {
        (
            self.entropy(),
            self.variation_ratio(),
            self.deviation_from_mode(),
            self.mode_value(),
        )
    }
}

impl BinnedTerms for DenseHistogram {
    fn terms(&self) -> (f64, f64, f64, f64) {
        (
            self.entropy(),
            self.variation_ratio(),
            self.deviation_from_mode(),
            self.mode_value(),
        )
    }
}

/// `keys` sorted ascending, for at most [`DENSE`] keys, by counting ranks:
/// `O(n²)` comparisons, but without a data-dependent branch, where a
/// comparison sort of fresh network samples mispredicts at almost every step
/// (measured: scoring changing samples took ~3× as long as scoring repeated ones).
fn rank_sort(keys: &[u32]) -> [u32; DENSE] {
    let mut sorted = [0u32; DENSE];
    for (i, &k) in keys.iter().enumerate() {
        // Equal keys are ordered by position, so the ranks are a permutation.
        // u32 counters: four comparisons per SSE2 vector instead of two.
        let below: u32 = keys.iter().map(|&u| u32::from(u < k)).sum();
        let equal_before: u32 = keys[..i].iter().map(|&u| u32::from(u == k)).sum();
        sorted[(below + equal_before) as usize] = k;
    }
    sorted
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_from_seed;
    use rand::Rng;

    #[test]
    fn bins_cover_the_range() {
        let b = Binning::default();
        assert_eq!(b.num_bins(), 40);
        assert_eq!(b.bin(-1.0), 0);
        assert_eq!(b.bin(-5.0), 0);
        assert_eq!(b.bin(-0.97), 0);
        assert_eq!(b.bin(-0.95), 1);
        assert_eq!(b.bin(0.0), 20);
        assert_eq!(b.bin(0.999), 39);
        assert_eq!(b.bin(7.0), 39);
        assert_eq!(b.bin(1e300), 39);
    }

    /// Issue 17, item 8: a decimal edge written as an `f32` opens its bin
    /// (the rule in [`Binning`]'s docs), on every path; one `f32` step below
    /// it stays in the bin below.
    #[test]
    fn decimal_edges_stored_as_f32_open_their_bin() {
        let b = Binning::default();
        let bins = b.num_bins();
        for k in 0..=bins {
            let text = format!("{:.2}", -1.0 + 0.05 * k as f64);
            let v: f32 = text.parse().unwrap();
            let want = k.min(bins - 1);
            assert_eq!(b.bin(f64::from(v)), want, "edge {text}");
            assert_eq!(b.bin_f32(v), want, "edge {text}");
            assert_eq!(b.edge(k), v, "edge {k} is the f32 of {text}");
            assert_eq!(b.histogram([v]).bins[0].bin, want, "histogram, edge {text}");
            let dense = DenseCounts::new(&b, bins, std::iter::once(v)).unwrap();
            assert_eq!(dense.occupied, 1 << want, "dense counts, edge {text}");
            let dense = DenseHistogram::new(&b, bins, std::iter::once(v)).unwrap();
            assert_eq!(
                dense.counts.occupied,
                1 << want,
                "dense histogram, edge {text}"
            );
            if (1..bins).contains(&k) {
                let below = f32::next_down(v);
                assert_eq!(b.bin_f32(below), k - 1, "just below edge {text}");
                assert_eq!(b.histogram([below]).bins[0].bin, k - 1);
            }
        }
        // An uneven width: edges of 0.3 from -0.5.
        let b = Binning {
            low: -0.5,
            high: 0.5,
            width: 0.3,
        };
        for (text, want) in [("-0.5", 0), ("-0.2", 1), ("0.1", 2), ("0.4", 3), ("0.5", 3)] {
            let v: f32 = text.parse().unwrap();
            assert_eq!(b.bin_f32(v), want, "{text}");
        }
    }

    /// Issue 17, item 3: samples outside the range are clamped before
    /// binning, so the mode's value stays inside the mode bin and inside
    /// `[low, high]`, and every term equals that of the clamped samples.
    #[test]
    fn out_of_range_samples_keep_the_mode_inside_its_bin() {
        let b = Binning::default();
        let bins = b.num_bins();
        for (raw, clamped) in [
            (
                vec![7.0f32, 0.96, 0.97, -3.0],
                vec![1.0f32, 0.96, 0.97, -1.0],
            ),
            (vec![-40.0, -40.0, -0.99, 0.5], vec![-1.0, -1.0, -0.99, 0.5]),
            (vec![1.0, 1.5, 2.0, 0.0], vec![1.0, 1.0, 1.0, 0.0]),
        ] {
            let h = b.histogram(raw.iter().copied());
            let mode = h.mode();
            let c = h.mode_value();
            let (lower, upper) = (f64::from(b.edge(mode.bin)), f64::from(b.edge(mode.bin + 1)));
            assert!(
                c >= lower && c <= upper,
                "c* {c} outside bin [{lower}, {upper}] of {raw:?}"
            );
            assert!((-1.0..=1.0).contains(&c), "c* {c} of {raw:?}");
            assert_eq!(b.bin(c), mode.bin);
            let reference = b.histogram(clamped.iter().copied());
            assert_eq!(h, reference, "{raw:?}");
            let d = DenseHistogram::new(&b, bins, raw.iter().copied()).unwrap();
            assert_eq!(d.mode_value().to_bits(), c.to_bits());
            assert_eq!(
                d.deviation_from_mode().to_bits(),
                h.deviation_from_mode().to_bits()
            );
        }
    }

    #[test]
    fn f32_resolution_and_range_are_checked() {
        let fine = Binning {
            low: 1000.0,
            high: 1000.5,
            width: 1e-4,
        };
        assert!(matches!(
            fine.validate(),
            Err(Error::InvalidParameter { name: "width", .. })
        ));
        let huge = Binning {
            low: -1e300,
            high: 1.0,
            width: 1e295,
        };
        assert!(matches!(
            huge.validate(),
            Err(Error::InvalidParameter { name: "low", .. })
        ));
        // An unvalidated, inverted binning does not panic.
        let inverted = Binning {
            low: 1.0,
            high: -1.0,
            width: 0.1,
        };
        let _ = inverted.histogram([0.0f32, 2.0]);
        let _ = inverted.bin(0.5);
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
    fn rank_sort_equals_a_comparison_sort() {
        let mut rng = rng_from_seed(5);
        for n in [0usize, 1, 2, 7, 20, 63, 64] {
            for _ in 0..20 {
                // Few distinct values, so ties are common.
                let keys: Vec<u32> = (0..n).map(|_| rng.random_range(0..8u32) * 1000).collect();
                let mut expected = keys.clone();
                expected.sort_unstable();
                assert_eq!(&rank_sort(&keys)[..n], &expected[..], "n = {n}");
            }
        }
    }

    /// Sample sets like a network's: clustered, with ties, zeros of both
    /// signs and values outside the bins.
    fn column(rng: &mut crate::rng::UailRng, n: usize) -> Vec<f32> {
        let centre: f32 = rng.random_range(-1.2..1.2);
        let spread: f32 = [0.0, 0.01, 0.1, 0.5][rng.random_range(0..4)];
        (0..n)
            .map(|_| match rng.random_range(0..10) {
                0 => 0.0,
                1 => -0.0,
                2 => centre,
                _ => centre + spread * rng.random_range(-1.0..1.0f32),
            })
            .collect()
    }

    #[test]
    fn dense_path_gives_the_same_bits_as_histograms() {
        let mut rng = rng_from_seed(8);
        for binning in [
            Binning::default(),
            Binning {
                low: -0.5,
                high: 0.5,
                width: 0.3,
            },
            Binning {
                low: -1.0,
                high: 1.0,
                width: 2.0 / 64.0,
            },
        ] {
            let bins = binning.num_bins();
            let table = KlTable::new(20, bins, 0.1);
            for _ in 0..300 {
                let n = [1usize, 2, 5, 20, 20, 20, 64][rng.random_range(0..7)];
                let m = if rng.random_bool(0.8) {
                    n
                } else {
                    rng.random_range(1..=64)
                };
                let (now, before) = (column(&mut rng, n), column(&mut rng, m));
                let h = binning.histogram(now.iter().copied());
                let p = binning.histogram(before.iter().copied());
                let d = DenseHistogram::new(&binning, bins, now.iter().copied()).unwrap();
                let q = DenseCounts::new(&binning, bins, before.iter().copied()).unwrap();
                // A step's kept histogram stands in for its counts at the next step.
                let kept = DenseHistogram::new(&binning, bins, before.iter().copied()).unwrap();
                assert_eq!(kept.counts, q, "{before:?}");
                let outside = before.iter().map(|v| v * 3.0);
                assert_eq!(
                    DenseHistogram::new(&binning, bins, outside.clone())
                        .unwrap()
                        .counts,
                    DenseCounts::new(&binning, bins, outside).unwrap()
                );
                let pairs = [
                    (h.entropy(), d.entropy()),
                    (h.variation_ratio(), d.variation_ratio()),
                    (h.deviation_from_mode(), d.deviation_from_mode()),
                    (h.mode_value(), d.mode_value()),
                    (
                        h.kl_smoothed(&p, bins, 0.1),
                        d.counts.kl_smoothed(&q, 0.1, Some(&table)),
                    ),
                    (
                        h.kl_smoothed(&p, bins, 0.1),
                        d.counts.kl_smoothed(&q, 0.1, None),
                    ),
                ];
                for (k, (general, dense)) in pairs.into_iter().enumerate() {
                    assert_eq!(
                        general.to_bits(),
                        dense.to_bits(),
                        "term {k}: {general} vs {dense} ({now:?} / {before:?})"
                    );
                }
            }
        }
    }

    #[test]
    fn dense_path_declines_what_it_cannot_hold() {
        let b = Binning::default();
        assert!(DenseHistogram::new(&b, 40, std::iter::repeat_n(0.0, 65)).is_none());
        assert!(DenseCounts::new(&b, 65, std::iter::once(0.0)).is_none());
        assert!(DenseCounts::new(&b, 40, std::iter::repeat_n(0.0, 64)).is_some());
    }
}
