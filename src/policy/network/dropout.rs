//! Always-on dropout masks drawn from a caller-seeded generator.

use rand::Rng;

use super::check_rate;
use crate::rng::UailRng;
use crate::Result;

/// Where dropout acts and how hard: one rule per site (a layer's output).
///
/// Masks are inverted dropout: a kept unit is scaled by `1 / (1 - p)` so the
/// deterministic pass (no mask) matches the masks' expectation. Each unit's
/// keep decision compares one byte of the generator with `p` — the generator
/// is the sampling pass's largest cost, so a byte rather than a word — hence
/// rates are quantised to multiples of 1/256 (0.5 stays 0.5, 0.2 becomes
/// 0.19922; [`rate`](Self::rate) reports the applied value). At exactly
/// `p = 0.5` one bit per unit suffices and eight units share a byte. The
/// scale uses the quantised rate, keeping the expectation exact.
#[derive(Debug, Clone, PartialEq)]
pub struct DropoutPlan {
    sites: Vec<Site>,
}

#[derive(Debug, Clone, PartialEq)]
struct Site {
    width: usize,
    /// Drop when the byte drawn is below this (0: never drop).
    threshold: u32,
    scale: f32,
}

/// Masks of `rows` rows for every site of a [`DropoutPlan`].
///
/// A mask is stored as one bit per unit (set: kept, and scaled by
/// [`scale`](Self::scale)), each row padded to whole `u64` words, because the
/// sampling pass works on bits: a kept-and-active unit is found with a
/// trailing-zero count instead of a comparison per unit. Sites with rate 0
/// hold no bits and mean "keep everything".
#[derive(Debug, Clone, Default)]
pub struct Masks {
    rows: usize,
    sites: Vec<SiteMask>,
    draws: Vec<u8>,
}

#[derive(Debug, Clone, Default, PartialEq)]
struct SiteMask {
    width: usize,
    scale: f32,
    /// `rows × words(width)` words; empty when the site keeps everything.
    kept: Vec<u64>,
}

/// `u64` words per row of `width` units.
fn words(width: usize) -> usize {
    width.div_ceil(64)
}

/// Bits `start .. start + len` (`len <= 64`) of a little-endian bit stream.
fn stream_bits(stream: &[u8], start: usize, len: usize) -> u64 {
    let byte = start / 8;
    let mut window = [0u8; 16];
    match stream.get(byte..byte + 16) {
        // A fixed-length copy compiles to two loads; the padded one to a memcpy call.
        Some(full) => window.copy_from_slice(full),
        None => {
            let available = stream.len().saturating_sub(byte).min(9);
            window[..available].copy_from_slice(&stream[byte..byte + available]);
        }
    }
    let bits = (u128::from_le_bytes(window) >> (start % 8)) as u64;
    if len >= 64 {
        bits
    } else {
        bits & ((1u64 << len) - 1)
    }
}

/// `out[w]` bit `b` = `draws[64w + b] >= threshold` (`out` holds
/// `draws.len().div_ceil(64)` words).
fn pack_at_least(draws: &[u8], threshold: u8, out: &mut [u64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected just above.
            unsafe { pack_at_least_avx2(draws, threshold, out) };
            return;
        }
    }
    pack_at_least_scalar(draws, threshold, out);
}

fn pack_at_least_scalar(draws: &[u8], threshold: u8, out: &mut [u64]) {
    for (word, chunk) in out.iter_mut().zip(draws.chunks(64)) {
        *word = chunk
            .iter()
            .enumerate()
            .fold(0, |acc, (b, &d)| acc | (u64::from(d >= threshold) << b));
    }
}

/// [`pack_at_least`] 32 bytes per instruction: `d >= t` is `max(d, t) == d`
/// on unsigned bytes, and the byte mask of the comparison is the word.
///
/// # Safety
///
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pack_at_least_avx2(draws: &[u8], threshold: u8, out: &mut [u64]) {
    use std::arch::x86_64::{
        __m256i, _mm256_cmpeq_epi8, _mm256_loadu_si256, _mm256_max_epu8, _mm256_movemask_epi8,
        _mm256_set1_epi8,
    };
    let t = _mm256_set1_epi8(threshold as i8);
    let (full, rest) = draws.as_chunks::<64>();
    for (word, chunk) in out.iter_mut().zip(full) {
        let p = chunk.as_ptr().cast::<__m256i>();
        // SAFETY: `chunk` is 64 bytes long, so both 32-byte unaligned loads
        // (bytes 0..32 and 32..64) are in bounds.
        let (lo, hi) = unsafe { (_mm256_loadu_si256(p), _mm256_loadu_si256(p.add(1))) };
        let lo = _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(lo, t), lo)) as u32;
        let hi = _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(hi, t), hi)) as u32;
        *word = u64::from(lo) | (u64::from(hi) << 32);
    }
    if !rest.is_empty() {
        if let Some(word) = out.get_mut(full.len()..) {
            pack_at_least_scalar(rest, threshold, word);
        }
    }
}

impl DropoutPlan {
    /// A plan from `(width, rate)` pairs; rates in [0, 1).
    pub fn new(sites: &[(usize, f64)]) -> Result<Self> {
        let sites = sites
            .iter()
            .map(|&(width, p)| {
                check_rate("dropout rate", p)?;
                let threshold = ((p * 256.0).round() as u32).min(255);
                let scale = (256.0 / f64::from(256 - threshold)) as f32;
                Ok(Site {
                    width,
                    threshold,
                    scale,
                })
            })
            .collect::<Result<_>>()?;
        Ok(DropoutPlan { sites })
    }

    /// Number of sites.
    pub fn len(&self) -> usize {
        self.sites.len()
    }

    /// Whether the plan has no site.
    pub fn is_empty(&self) -> bool {
        self.sites.is_empty()
    }

    /// Units per row at `site`.
    pub fn width(&self, site: usize) -> usize {
        self.sites[site].width
    }

    /// The rate actually applied at `site` (after quantisation).
    pub fn rate(&self, site: usize) -> f64 {
        f64::from(self.sites[site].threshold) / 256.0
    }

    /// Masks for `rows` rows, all drawn from `rng`, site by site, row by row.
    pub fn draw(&self, rows: usize, rng: &mut UailRng) -> Masks {
        let mut masks = Masks::default();
        self.draw_into(rows, rng, &mut masks);
        masks
    }

    /// [`draw`](Self::draw) into existing buffers (no allocation once warm).
    ///
    /// The generator's output per site is a stream over the units in row-major
    /// order: at `p = 1/2` bit `b` of byte `v` decides unit `8v + b`, otherwise
    /// byte `u` decides unit `u` (dropped when below the rate's threshold).
    pub fn draw_into(&self, rows: usize, rng: &mut UailRng, masks: &mut Masks) {
        self.prepare(rows, masks);
        self.draw_rows(masks, 0, rows, rng);
    }

    /// Shapes `masks` for `rows` rows of this plan (bits to be drawn by
    /// [`draw_rows`](Self::draw_rows)).
    pub(crate) fn prepare(&self, rows: usize, masks: &mut Masks) {
        masks.rows = rows;
        masks.sites.resize_with(self.sites.len(), SiteMask::default);
        for (site, mask) in self.sites.iter().zip(masks.sites.iter_mut()) {
            mask.width = site.width;
            mask.scale = site.scale;
            mask.kept.clear();
            if site.threshold == 0 {
                mask.scale = 1.0;
                continue;
            }
            mask.kept.resize(rows * words(site.width), 0);
        }
    }

    /// Draws rows `row0 .. row0 + rows` of `masks` (shaped by
    /// [`prepare`](Self::prepare)) from `rng`: the same bits, and the same
    /// generator state after, as `draw(rows, rng)` gives its rows
    /// `0 .. rows`. Several generators can so fill one set of masks.
    pub(crate) fn draw_rows(&self, masks: &mut Masks, row0: usize, rows: usize, rng: &mut UailRng) {
        for (site, mask) in self.sites.iter().zip(masks.sites.iter_mut()) {
            if site.threshold == 0 {
                continue;
            }
            let (width, per_row) = (site.width, words(site.width));
            let units = rows * width;
            let kept = &mut mask.kept[row0 * per_row..(row0 + rows) * per_row];
            if site.threshold == 128 {
                // p = 1/2: one bit per unit is an exact coin.
                if width % 64 == 0 {
                    // Rows fill whole words: the words are the stream itself
                    // (rand fills integer slices as little-endian bytes).
                    rng.fill(kept);
                    continue;
                }
                masks.draws.resize(units.div_ceil(8), 0);
                rng.fill(masks.draws.as_mut_slice());
                for (r, row) in kept.chunks_exact_mut(per_row).enumerate() {
                    for (w, word) in row.iter_mut().enumerate() {
                        let start = 64 * w;
                        let len = (width - start).min(64);
                        *word = stream_bits(&masks.draws, r * width + start, len);
                    }
                }
            } else {
                masks.draws.resize(units, 0);
                rng.fill(masks.draws.as_mut_slice());
                let threshold = site.threshold as u8;
                for (row, draws) in kept
                    .chunks_exact_mut(per_row)
                    .zip(masks.draws.chunks_exact(width))
                {
                    pack_at_least(draws, threshold, row);
                }
            }
        }
    }

    /// Masks that keep everything (the deterministic pass).
    pub fn identity(&self, rows: usize) -> Masks {
        Masks {
            rows,
            sites: self
                .sites
                .iter()
                .map(|s| SiteMask {
                    width: s.width,
                    scale: 1.0,
                    kept: Vec::new(),
                })
                .collect(),
            draws: Vec::new(),
        }
    }
}

/// Equal when rows, widths, scales and every kept bit agree (scratch buffers aside).
impl PartialEq for Masks {
    fn eq(&self, other: &Self) -> bool {
        self.rows == other.rows && self.sites == other.sites
    }
}

impl Masks {
    /// Rows per site.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of sites.
    pub fn len(&self) -> usize {
        self.sites.len()
    }

    /// Whether there is no site.
    pub fn is_empty(&self) -> bool {
        self.sites.is_empty()
    }

    /// Width of `site`.
    pub fn width(&self, site: usize) -> usize {
        self.sites[site].width
    }

    /// The factor of a kept unit at `site` (1 when the site keeps everything).
    pub fn scale(&self, site: usize) -> f32 {
        self.sites[site].scale
    }

    /// Whether `site` drops anything at all.
    pub fn is_active(&self, site: usize) -> bool {
        !self.sites[site].kept.is_empty()
    }

    /// Row `row` of `site` as bits (bit `u % 64` of word `u / 64` set: unit
    /// `u` kept; padding bits clear), or `None` when the site keeps everything.
    pub fn kept(&self, site: usize, row: usize) -> Option<&[u64]> {
        let s = &self.sites[site];
        let per_row = words(s.width);
        (!s.kept.is_empty()).then(|| &s.kept[row * per_row..(row + 1) * per_row])
    }

    /// Row `row` of `site` as values (`0` or [`scale`](Self::scale)), or
    /// `None` when the site keeps everything.
    pub fn row_values(&self, site: usize, row: usize) -> Option<Vec<f32>> {
        let (width, scale) = (self.width(site), self.scale(site));
        self.kept(site, row).map(|bits| {
            (0..width)
                .map(|u| {
                    if (bits[u / 64] >> (u % 64)) & 1 == 1 {
                        scale
                    } else {
                        0.0
                    }
                })
                .collect()
        })
    }

    /// All `rows × width` values of `site` (row-major), or `None` when it keeps everything.
    pub fn site_values(&self, site: usize) -> Option<Vec<f32>> {
        self.is_active(site).then(|| {
            (0..self.rows)
                .flat_map(|r| self.row_values(site, r).unwrap_or_default())
                .collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_from_seed;

    #[test]
    fn rate_and_scale_match_the_plan() {
        let plan = DropoutPlan::new(&[(1000, 0.2), (10, 0.0)]).unwrap();
        let masks = plan.draw(100, &mut rng_from_seed(3));
        let values = masks.site_values(0).unwrap();
        assert_eq!(values.len(), 100 * 1000);
        let dropped = values.iter().filter(|&&v| v == 0.0).count() as f64 / values.len() as f64;
        assert!((dropped - 0.2).abs() < 0.01, "{dropped}");
        // Inverted dropout: the mean mask is 1.
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / values.len() as f64;
        assert!((mean - 1.0).abs() < 0.02, "{mean}");
        assert!(masks.site_values(1).is_none());
        assert!(masks.kept(1, 0).is_none());
        assert_eq!(masks.row_values(0, 3).unwrap().len(), 1000);
        assert!(DropoutPlan::new(&[(3, 1.0)]).is_err());
        assert!(DropoutPlan::new(&[(3, f64::NAN)]).is_err());
    }

    #[test]
    fn half_rate_bits_follow_the_stream() {
        // Rows of 12 units straddle byte boundaries (row r is bits 12r.. of
        // the stream); rows of 128 fill whole words (drawn straight into them).
        for width in [12usize, 70, 128] {
            let plan = DropoutPlan::new(&[(width, 0.5)]).unwrap();
            let masks = plan.draw(5, &mut rng_from_seed(4));
            let mut stream = vec![0u8; (5 * width).div_ceil(8)];
            rng_from_seed(4).fill(stream.as_mut_slice());
            for r in 0..5 {
                let bits = masks.kept(0, r).unwrap();
                for u in 0..width {
                    let k = r * width + u;
                    let expected = (stream[k / 8] >> (k % 8)) & 1 == 1;
                    let got = (bits[u / 64] >> (u % 64)) & 1 == 1;
                    assert_eq!(got, expected, "width {width} row {r} unit {u}");
                }
                if width % 64 != 0 {
                    let last = bits[width / 64];
                    assert_eq!(last >> (width % 64), 0, "padding bits stay clear");
                }
            }
            let dropped = (0..5)
                .flat_map(|r| masks.row_values(0, r).unwrap())
                .filter(|&v| v == 0.0)
                .count();
            let units = 5 * width;
            assert!(dropped > units / 4 && dropped < 3 * units / 4, "{dropped}");
        }
    }

    #[test]
    fn other_rates_compare_bytes_with_the_threshold() {
        let plan = DropoutPlan::new(&[(70, 0.3)]).unwrap();
        let threshold = (0.3f64 * 256.0).round() as u8;
        let masks = plan.draw(3, &mut rng_from_seed(5));
        let mut stream = vec![0u8; 3 * 70];
        rng_from_seed(5).fill(stream.as_mut_slice());
        for r in 0..3 {
            let values = masks.row_values(0, r).unwrap();
            for (u, v) in values.iter().enumerate() {
                let kept = stream[r * 70 + u] >= threshold;
                assert_eq!(*v != 0.0, kept, "row {r} unit {u}");
            }
            assert_eq!(masks.kept(0, r).unwrap()[1] >> 6, 0);
        }
    }

    #[test]
    fn same_seed_same_masks() {
        let plan = DropoutPlan::new(&[(64, 0.5), (32, 0.3)]).unwrap();
        assert_eq!(
            plan.draw(20, &mut rng_from_seed(9)),
            plan.draw(20, &mut rng_from_seed(9))
        );
        assert_ne!(
            plan.draw(20, &mut rng_from_seed(9)),
            plan.draw(20, &mut rng_from_seed(10))
        );
    }
}
