//! The second convolution's per-sample correction, gathered per output.
//!
//! [`correct_shared`](super::correct_shared) scatters: each dropped input
//! adds its weight rows to the outputs it reaches, so consecutive inputs
//! update the same outputs through memory and wait on each other's stores.
//! This pass walks the outputs instead, keeps one output position's
//! channels in registers, and adds the same terms to it in the same order —
//! input channel, then input position ascending, which is the scatter's
//! order as seen by one output — so the sums keep their bits.
//!
//! The selected inputs (non-zero in the shared first map, and dropped — or,
//! at rates of 1/2 and above, kept — by the sample's mask) are found per
//! output as bit words: bit `(c mod per_word) · k² + ky · k + kx` of word
//! `c / per_word` is input channel `c` at kernel tap `(ky, kx)`, so one
//! trailing-zero count walks an output's terms in order, without a branch
//! per channel. The words of a row of outputs are built from each input
//! row's bits, taken once per channel.

use super::Conv;

/// Kernels of up to this size fit one channel's taps in a word.
const MAX_KERNEL: usize = 8;

/// The tables of the gathered correction of one pair of convolutions.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Gather {
    channels: usize,
    kernel: usize,
    stride: usize,
    in_width: usize,
    in_positions: usize,
    in_pad: usize,
    out_height: usize,
    out_width: usize,
    out_pad: usize,
    /// Input channels per word, and words per output position.
    per_word: usize,
    words: usize,
    /// Bits of an input row that a row of outputs reads.
    span: usize,
    /// Bit `b` of word `j`: `(z offset from the window's first unit, weight
    /// offset into the scatter weights)`.
    terms: Vec<[(u32, u32); 64]>,
}

impl Gather {
    /// The tables for `second` reading `first`'s map, or `None` for shapes
    /// this pass does not cover (kernels above 8, or a row of outputs that
    /// reads more than 64 input columns); those keep the scatter.
    pub(super) fn new(first: &Conv, second: &Conv) -> Option<Self> {
        let [channels, _, in_width] = first.output;
        let [_, out_height, out_width] = second.output;
        let (k, stride) = (second.kernel, second.stride);
        let span = (out_width - 1) * stride + k;
        if k > MAX_KERNEL || span > 64 {
            return None;
        }
        let k2 = k * k;
        let per_word = 64 / k2;
        let words = channels.div_ceil(per_word);
        let (in_pad, out_pad) = (first.out_pad, second.out_pad);
        let mut terms = vec![[(0u32, 0u32); 64]; words];
        for c in 0..channels {
            for t in 0..k2 {
                let (ky, kx) = (t / k, t % k);
                terms[c / per_word][(c % per_word) * k2 + t] = (
                    ((ky * in_width + kx) * in_pad + c) as u32,
                    ((c * k2 + t) * out_pad) as u32,
                );
            }
        }
        Some(Gather {
            channels,
            kernel: k,
            stride,
            in_width,
            in_positions: first.positions(),
            in_pad,
            out_height,
            out_width,
            out_pad,
            per_word,
            words,
            span,
            terms,
        })
    }

    /// `acc = base + Σ sign · z · w` over the inputs set in `selected` (bits
    /// in burn's channel-major unit order of the first map), every output's
    /// terms in the scatter's order. `weights` are the second convolution's
    /// scatter weights.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn correct<const FMA: bool>(
        &self,
        z: &[f32],
        selected: &[u64],
        sign: f32,
        weights: &[f32],
        base: &[f32],
        acc: &mut Vec<f32>,
        words: &mut Vec<u64>,
    ) {
        acc.resize(base.len(), 0.0);
        #[cfg(target_arch = "x86_64")]
        if FMA {
            macro_rules! avx2 {
                ($n:literal) => {
                    // SAFETY: `FMA` is true only in the passes entered after
                    // runtime detection of AVX2 and FMA.
                    unsafe { self.correct_avx2::<$n>(z, selected, sign, weights, base, acc, words) }
                };
            }
            match self.out_pad / 8 {
                1 => return avx2!(1),
                2 => return avx2!(2),
                3 => return avx2!(3),
                4 => return avx2!(4),
                _ => {}
            }
        }
        let pad = self.out_pad;
        self.walk(selected, words, |o, p0, output_words, step| {
            let out = &mut acc[o * pad..(o + 1) * pad];
            out.copy_from_slice(&base[o * pad..(o + 1) * pad]);
            self.for_each_term(output_words, step, |zo, wo| {
                let coef = sign * z[p0 + zo];
                for (a, &w) in out.iter_mut().zip(&weights[wo..wo + pad]) {
                    *a = super::fmadd::<FMA>(coef, w, *a);
                }
            });
        });
    }

    /// [`correct`](Self::correct) with an output position's `8 · N`
    /// channels in `N` AVX registers.
    ///
    /// # Safety
    ///
    /// The CPU must support AVX2 and FMA, and `N · 8` must be `out_pad`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn correct_avx2<const N: usize>(
        &self,
        z: &[f32],
        selected: &[u64],
        sign: f32,
        weights: &[f32],
        base: &[f32],
        acc: &mut [f32],
        words: &mut Vec<u64>,
    ) {
        use std::arch::x86_64::{
            __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_storeu_ps,
        };
        debug_assert_eq!(N * 8, self.out_pad);
        let width = 8 * N;
        self.walk(selected, words, |o, p0, output_words, step| {
            let from = &base[o * width..(o + 1) * width];
            // SAFETY (loads and stores below): `from`, `to` and `row` hold
            // `8 · N` floats, so each 8-lane access at `8 · n` (`n < N`)
            // stays inside them.
            let mut a: [__m256; N] =
                std::array::from_fn(|n| unsafe { _mm256_loadu_ps(from.as_ptr().add(8 * n)) });
            self.for_each_term(output_words, step, |zo, wo| {
                let coef = _mm256_set1_ps(sign * z[p0 + zo]);
                let row = &weights[wo..wo + width];
                for (n, a) in a.iter_mut().enumerate() {
                    *a = unsafe {
                        _mm256_fmadd_ps(coef, _mm256_loadu_ps(row.as_ptr().add(8 * n)), *a)
                    };
                }
            });
            let to = &mut acc[o * width..(o + 1) * width];
            for (n, a) in a.iter().enumerate() {
                unsafe { _mm256_storeu_ps(to.as_mut_ptr().add(8 * n), *a) };
            }
        });
    }

    /// The words of every output of row `oy`: `words[j · out_width + ox]`.
    #[inline(always)]
    fn row_words(&self, selected: &[u64], oy: usize, words: &mut Vec<u64>) {
        // Constant kernels, so that the loops over the kernel's rows unroll.
        match self.kernel {
            2 => self.row_words_k(selected, oy, words, 2),
            3 => self.row_words_k(selected, oy, words, 3),
            5 => self.row_words_k(selected, oy, words, 5),
            k => self.row_words_k(selected, oy, words, k),
        }
    }

    #[inline(always)]
    fn row_words_k(&self, selected: &[u64], oy: usize, words: &mut Vec<u64>, k: usize) {
        let (stride, ow) = (self.stride, self.out_width);
        let k2 = k * k;
        let tap_bits = (1u64 << k) - 1;
        let span_bits = if self.span == 64 {
            u64::MAX
        } else {
            (1u64 << self.span) - 1
        };
        words.clear();
        words.resize(self.words * ow, 0);
        let mut rows = [0u64; MAX_KERNEL];
        for c in 0..self.channels {
            for (ky, row) in rows.iter_mut().enumerate().take(k) {
                let unit = c * self.in_positions + (oy * stride + ky) * self.in_width;
                *row = bits_from(selected, unit) & span_bits;
            }
            let shift = (c % self.per_word) * k2;
            let out = &mut words[(c / self.per_word) * ow..][..ow];
            for (ox, word) in out.iter_mut().enumerate() {
                let mut m = 0u64;
                for (ky, row) in rows.iter().enumerate().take(k) {
                    m |= ((row >> (ox * stride)) & tap_bits) << (ky * k);
                }
                *word |= m << shift;
            }
        }
    }

    /// Calls `visit(o, p0, words)` for every output position `o` in order,
    /// with the z offset `p0` of its window's first unit and its words of
    /// selected terms (one per `out_width` entries of `words`).
    #[inline(always)]
    fn walk(
        &self,
        selected: &[u64],
        words: &mut Vec<u64>,
        mut visit: impl FnMut(usize, usize, &[u64], usize),
    ) {
        let ow = self.out_width;
        for oy in 0..self.out_height {
            self.row_words(selected, oy, words);
            for ox in 0..ow {
                let p0 = (oy * self.in_width + ox) * self.stride * self.in_pad;
                visit(oy * ow + ox, p0, &words[ox..], ow);
            }
        }
    }

    /// Calls `term(z offset, weight offset)` for an output's selected terms
    /// (its words `output_words[j · step]`), in order.
    #[inline(always)]
    fn for_each_term(&self, output_words: &[u64], step: usize, mut term: impl FnMut(usize, usize)) {
        for (j, table) in self.terms.iter().enumerate() {
            let mut bits = output_words[j * step];
            while bits != 0 {
                let (zo, wo) = table[bits.trailing_zeros() as usize];
                bits &= bits - 1;
                term(zo as usize, wo as usize);
            }
        }
    }
}

/// The 64 bits from bit `unit` of a bit array (bit `i % 64` of word
/// `i / 64`), zeros past its end.
#[inline(always)]
fn bits_from(bits: &[u64], unit: usize) -> u64 {
    let (w, s) = (unit / 64, unit % 64);
    let lo = u128::from(bits.get(w).copied().unwrap_or(0));
    let hi = u128::from(bits.get(w + 1).copied().unwrap_or(0));
    ((lo | hi << 64) >> s) as u64
}

#[cfg(test)]
mod tests {
    use super::super::{correct_shared, Conv};
    use super::*;
    use crate::rng::{derive_seed, rng_from_seed};
    use rand::Rng;

    fn conv(
        input: [usize; 3],
        out: usize,
        k: usize,
        stride: usize,
        in_pad: usize,
        seed: u64,
    ) -> Conv {
        let [c, h, w] = input;
        let output = [out, (h - k) / stride + 1, (w - k) / stride + 1];
        let mut rng = rng_from_seed(seed);
        let weights: Vec<f32> = (0..out * c * k * k)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let bias: Vec<f32> = (0..out).map(|_| rng.random_range(-1.0..1.0)).collect();
        Conv::new(
            &weights,
            bias,
            k,
            stride,
            input,
            output,
            in_pad,
            in_pad == 0,
        )
        .unwrap()
    }

    /// The gathered correction gives the scatter's sums bit for bit, for
    /// dropped and for kept inputs, on shapes that fill words differently
    /// (7 channels of 3 × 3 per word, 2 of 5 × 5, 16 of 2 × 2) and
    /// registers of 1 to 4 vectors.
    #[test]
    fn gathered_correction_equals_the_scatter_bit_for_bit() {
        for (i, &(channels, [h, w], out, k, stride)) in [
            (16, [30, 30], 32, 3, 2),
            (5, [15, 17], 12, 3, 1),
            (4, [11, 13], 8, 5, 2),
            (9, [9, 9], 20, 2, 1),
        ]
        .iter()
        .enumerate()
        {
            let seed = derive_seed(31, i as u64);
            let first = conv([3, 2 * h + 1, 2 * w + 1], channels, 3, 2, 0, seed);
            assert_eq!(first.output, [channels, h, w]);
            let second = conv([channels, h, w], out, k, stride, first.out_pad, seed + 1);
            let gather = Gather::new(&first, &second).expect("a covered shape");
            let mut rng = rng_from_seed(seed + 2);
            let units = channels * h * w;
            let mut z = vec![0.0f32; h * w * first.out_pad];
            let mut nonzero = vec![0u64; units.div_ceil(64)];
            for c in 0..channels {
                for p in 0..h * w {
                    if rng.random_bool(0.5) {
                        z[p * first.out_pad + c] = rng.random_range(0.01..2.0);
                        let u = c * h * w + p;
                        nonzero[u / 64] |= 1 << (u % 64);
                    }
                }
            }
            let base: Vec<f32> = (0..second.positions() * second.out_pad)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            #[cfg(target_arch = "x86_64")]
            let fma = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            #[cfg(not(target_arch = "x86_64"))]
            let fma = false;
            let case = Case {
                first: &first,
                second: &second,
                gather: &gather,
                z: &z,
                nonzero: &nonzero,
                base: &base,
            };
            for dropped in [true, false] {
                let kept: Vec<u64> = (0..nonzero.len()).map(|_| rng.random()).collect();
                // The portable pass, and where this CPU has them the AVX2
                // kernels (`FMA` = true, entered only after that detection).
                for fused in [false, true].into_iter().filter(|&f| !f || fma) {
                    let (scattered, gathered) = if fused {
                        case.both::<true>(&kept, dropped)
                    } else {
                        case.both::<false>(&kept, dropped)
                    };
                    assert_eq!(
                        gathered, scattered,
                        "shape {i}, dropped {dropped}, fused {fused}"
                    );
                    assert_ne!(
                        gathered, base,
                        "shape {i}: the masks should change something"
                    );
                }
            }
        }
    }

    /// A pair of convolutions with a shared first map and start values.
    struct Case<'a> {
        first: &'a Conv,
        second: &'a Conv,
        gather: &'a Gather,
        z: &'a [f32],
        nonzero: &'a [u64],
        base: &'a [f32],
    }

    impl Case<'_> {
        /// The scattered and the gathered correction under mask `kept`.
        fn both<const FMA: bool>(&self, kept: &[u64], dropped: bool) -> (Vec<f32>, Vec<f32>) {
            let scale = 1.25;
            let mut scattered = self.base.to_vec();
            let (first, second) = (self.first, self.second);
            correct_shared::<FMA>(
                first,
                second,
                self.z,
                self.nonzero,
                kept,
                dropped,
                scale,
                &mut scattered,
            );
            let selected: Vec<u64> = self
                .nonzero
                .iter()
                .zip(kept)
                .map(|(&n, &k)| n & if dropped { !k } else { k })
                .collect();
            let sign = if dropped { -scale } else { scale };
            let (mut gathered, mut words) = (Vec::new(), Vec::new());
            let weights = &second.scatter_w;
            self.gather.correct::<FMA>(
                self.z,
                &selected,
                sign,
                weights,
                self.base,
                &mut gathered,
                &mut words,
            );
            (scattered, gathered)
        }
    }

    #[test]
    fn shapes_past_a_word_keep_the_scatter() {
        let first = conv([3, 41, 201], 4, 3, 2, 0, 1);
        let second = conv([4, 20, 100], 8, 3, 1, first.out_pad, 2);
        assert!(Gather::new(&first, &second).is_none());
        let second = conv([4, 20, 100], 8, 9, 9, first.out_pad, 3);
        assert!(Gather::new(&first, &second).is_none());
    }
}
