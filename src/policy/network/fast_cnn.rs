//! The MC-Dropout sampling pass of a camera (CNN-trunk) [`BranchedNet`].
//!
//! burn's ndarray backend convolves directly, one output at a time: 20
//! samples of the default camera network took about 18 ms there. This path
//! copies the trained weights once and computes the same function with
//! shortcuts that are exact up to float rounding:
//!
//! - The first convolution precedes any dropout and runs once per
//!   observation, as one matrix product over its image patches (im2col, the
//!   `gemm` crate).
//! - The second convolution's input is that shared map under each sample's
//!   mask. Its full, unmasked product runs once per observation (im2col and
//!   `gemm`); each sample then only corrects it for the units its mask
//!   dropped (`y = b + s · (W * z − W * (dropped ⊙ z))`, with `s` the kept
//!   scale), about 10 % of the inputs at the default rate 0.2 after a ReLU,
//!   instead of convolving the 40 % it kept. The correction is gathered
//!   ([`gather`]): each output position, its channels in registers, adds
//!   the weight rows of the dropped non-zero inputs it reads, in the order
//!   a scatter over the inputs would. Shapes the gather does not cover
//!   scatter: every dropped input adds its weight rows to the outputs it
//!   reaches. Later convolutions (none by default) scatter their kept
//!   non-zero inputs.
//! - Maps are stored position-major (`[position][channel]`, channels padded
//!   to a multiple of 8), so a scatter step is a few vector FMAs. Mask bits
//!   stay in burn's channel-major order; a map's bits are transposed to the
//!   position-major order in 8 × 8 blocks.
//! - The first dense layer reads only the inputs ReLU and dropout left
//!   non-zero (about 40 %), its rows reordered to the maps' order, in chunks
//!   of input rows that stay in L1 while every sample (of every observation
//!   in the call) uses them; the rest of the trunk and the heads run on
//!   [`FastMlp`]'s kernels, and only an observation's own head runs.
//!
//! Every output is summed in an order fixed by the network, the masks and
//! the inputs alone, so a seed gives the same samples on every call and
//! whether an observation is passed alone or with others; the order differs
//! from burn's, so results equal burn's pass on the same masks up to float
//! rounding (`tests/it/nn_fast_path.rs`).

mod gather;

use burn::tensor::backend::Backend;

#[cfg(target_arch = "x86_64")]
use super::fast::avx2::{compress_table, store_selected, PAIR_IS_UNIT_THEN_VALUE};
use super::fast::{fmadd, relu, FastMlp, FastScratch, Simd};
use super::gemm::{sgemm, View};
use super::weights::{bias_values, tensor_values};
use super::{BranchedNet, Masks};
use crate::error::check_len;
use crate::{Error, Result};
use gather::Gather;

/// Observations per pass of [`FastCnn::forward_many`]: bounds the active
/// lists kept for the first dense layer (about 2,500 entries per sample).
const OBSERVATIONS_PER_PASS: usize = 16;

/// The sampling forward pass of a camera [`BranchedNet`].
#[derive(Debug, Clone, PartialEq)]
pub struct FastCnn {
    image: [usize; 3],
    features: usize,
    actions: usize,
    convs: Vec<Conv>,
    /// The second convolution's correction per output (`None`: one
    /// convolution, or a shape it does not cover, which scatters).
    gather: Option<Gather>,
    /// The trunk and heads; the first dense layer's inputs in this path's
    /// order: `position · padded channels + channel` of the last map, then
    /// the features.
    tail: FastMlp,
}

#[derive(Debug, Clone, PartialEq)]
struct Conv {
    kernel: usize,
    stride: usize,
    /// `[channels, height, width]` of the input and of the output.
    input: [usize; 3],
    output: [usize; 3],
    /// Channels per position of the position-major input (conv 0 reads the
    /// channel-major image instead) and output maps: multiples of 8.
    in_pad: usize,
    out_pad: usize,
    /// `[patch][out_pad]` for the matrix product: patch order `(ci, ky, kx)`
    /// for the image, `(ky, kx, ci < in_pad)` for position-major input.
    gemm_w: Vec<f32>,
    /// `[ci][ky · k + kx][out_pad]` for the scatter.
    scatter_w: Vec<f32>,
    /// `out_pad` values (zero for padding channels).
    bias: Vec<f32>,
    /// For input position `p`, `taps[tap_start[p]..tap_start[p + 1]]` lists
    /// `(output offset, weight offset)`: every output position it reaches
    /// (`· out_pad`) and the kernel tap it reaches it through (`· out_pad`).
    tap_start: Vec<u32>,
    taps: Vec<(u32, u32)>,
}

/// Reusable buffers of [`FastCnn::forward_many`].
#[derive(Debug, Clone, Default)]
pub struct FastCnnScratch {
    /// The image patches of the first convolution, and the map patches of
    /// the second: two buffers, so that neither is shrunk and zeroed again
    /// (270 KB for the default network) on every observation.
    patches: Vec<f32>,
    map_patches: Vec<f32>,
    /// The first convolution's output (shared by all samples), position-major.
    z: Vec<f32>,
    /// Its non-zero units as bits in burn's (channel-major) order.
    nonzero: Vec<u64>,
    /// The second convolution's start value before a sample's correction.
    base: Vec<f32>,
    /// One sample's selected units of the first map, and the gather's words.
    selected: Vec<u64>,
    words: Vec<u64>,
    acc: Vec<f32>,
    next: Vec<f32>,
    /// One sample's mask of one map, position-major bytes.
    kept: Vec<u8>,
    /// One sample's active inputs to the first dense layer.
    row: Vec<(u32, f32)>,
    mlp: FastScratch,
}

fn shape_error(what: &str) -> Error {
    Error::Model {
        what: "FastCnn",
        reason: format!("weight shape: {what}"),
    }
}

impl Conv {
    #[allow(clippy::too_many_arguments)]
    fn new(
        w: &[f32],
        b: Vec<f32>,
        kernel: usize,
        stride: usize,
        input: [usize; 3],
        output: [usize; 3],
        in_pad: usize,
        image_input: bool,
    ) -> Result<Self> {
        let [c_in, ih, iw] = input;
        let [c_out, oh, ow] = output;
        let k = kernel;
        if w.len() != c_out * c_in * k * k || b.len() != c_out {
            return Err(shape_error("convolution"));
        }
        let out_pad = c_out.next_multiple_of(8);
        let weight =
            |co: usize, ci: usize, ky: usize, kx: usize| w[((co * c_in + ci) * k + ky) * k + kx];
        let patch = if image_input {
            c_in * k * k
        } else {
            k * k * in_pad
        };
        let mut gemm_w = vec![0.0; patch * out_pad];
        let mut scatter_w = vec![0.0; c_in * k * k * out_pad];
        for ci in 0..c_in {
            for ky in 0..k {
                for kx in 0..k {
                    let row = if image_input {
                        (ci * k + ky) * k + kx
                    } else {
                        (ky * k + kx) * in_pad + ci
                    };
                    for co in 0..c_out {
                        gemm_w[row * out_pad + co] = weight(co, ci, ky, kx);
                        scatter_w[(ci * k * k + ky * k + kx) * out_pad + co] =
                            weight(co, ci, ky, kx);
                    }
                }
            }
        }
        let mut bias = b;
        bias.resize(out_pad, 0.0);
        let mut tap_start = Vec::with_capacity(ih * iw + 1);
        let mut taps = Vec::new();
        let reach = |v: usize, kv: usize, n: usize| {
            (v >= kv && (v - kv).is_multiple_of(stride) && (v - kv) / stride < n)
                .then(|| (v - kv) / stride)
        };
        for y in 0..ih {
            for x in 0..iw {
                tap_start.push(taps.len() as u32);
                for ky in 0..k {
                    let Some(oy) = reach(y, ky, oh) else { continue };
                    for kx in 0..k {
                        let Some(ox) = reach(x, kx, ow) else { continue };
                        taps.push((
                            ((oy * ow + ox) * out_pad) as u32,
                            ((ky * k + kx) * out_pad) as u32,
                        ));
                    }
                }
            }
        }
        tap_start.push(taps.len() as u32);
        Ok(Conv {
            kernel,
            stride,
            input,
            output,
            in_pad,
            out_pad,
            gemm_w,
            scatter_w,
            bias,
            tap_start,
            taps,
        })
    }

    fn positions(&self) -> usize {
        self.output[1] * self.output[2]
    }

    /// `ReLU(b + W * image)` of a channel-major image, position-major into `out`.
    fn image_product(&self, image: &[f32], patches: &mut Vec<f32>, out: &mut Vec<f32>) {
        let [c_in, ih, iw] = self.input;
        let [_, oh, ow] = self.output;
        let (k, st) = (self.kernel, self.stride);
        let patch = c_in * k * k;
        patches.resize(oh * ow * patch, 0.0);
        for oy in 0..oh {
            for ox in 0..ow {
                let row = &mut patches[(oy * ow + ox) * patch..][..patch];
                let mut t = 0;
                for ci in 0..c_in {
                    for ky in 0..k {
                        let src = &image[ci * ih * iw + (oy * st + ky) * iw + ox * st..][..k];
                        copy_run(&mut row[t..t + k], src);
                        t += k;
                    }
                }
            }
        }
        self.product(patch, patches, out, true);
    }

    /// `W * x` (no bias, no ReLU) of a position-major map `x` (`in_pad`
    /// channels per position), position-major into `out`.
    fn map_product(&self, x: &[f32], patches: &mut Vec<f32>, out: &mut Vec<f32>) {
        let [_, _, iw] = self.input;
        let [_, oh, ow] = self.output;
        let (k, st, pad) = (self.kernel, self.stride, self.in_pad);
        let patch = k * k * pad;
        patches.resize(oh * ow * patch, 0.0);
        for oy in 0..oh {
            for ox in 0..ow {
                let row = &mut patches[(oy * ow + ox) * patch..][..patch];
                let mut t = 0;
                for ky in 0..k {
                    for kx in 0..k {
                        let at = ((oy * st + ky) * iw + ox * st + kx) * pad;
                        copy8(&mut row[t..t + pad], &x[at..at + pad]);
                        t += pad;
                    }
                }
            }
        }
        self.product(patch, patches, out, false);
    }

    fn product(&self, patch: usize, patches: &[f32], out: &mut Vec<f32>, bias_relu: bool) {
        let positions = self.positions();
        out.resize(positions * self.out_pad, 0.0);
        sgemm(
            positions,
            patch,
            self.out_pad,
            View::rows(patches, patch),
            View::rows(&self.gemm_w, self.out_pad),
            out,
            self.out_pad,
            false,
        );
        if bias_relu {
            for row in out.chunks_exact_mut(self.out_pad) {
                for (v, &b) in row.iter_mut().zip(&self.bias) {
                    *v = (*v + b).max(0.0);
                }
            }
        }
    }

    /// Adds `coef ·` the weights of input channel `ci` at input position `p`
    /// to every output they reach.
    #[inline(always)]
    fn scatter<const FMA: bool>(&self, acc: &mut [f32], ci: usize, p: usize, coef: f32) {
        let pad = self.out_pad;
        let k2 = self.kernel * self.kernel;
        let w = &self.scatter_w[ci * k2 * pad..(ci + 1) * k2 * pad];
        let taps = &self.taps[self.tap_start[p] as usize..self.tap_start[p + 1] as usize];
        for &(o, t) in taps {
            axpy8::<FMA>(&mut acc[o as usize..][..pad], coef, &w[t as usize..][..pad]);
        }
    }
}

/// `dst = src` for short runs (a kernel row): fixed-size copies for the
/// common kernels, so no `memcpy` call per run.
#[inline(always)]
fn copy_run(dst: &mut [f32], src: &[f32]) {
    match dst.len() {
        3 => dst.copy_from_slice(&src[..3]),
        5 => dst.copy_from_slice(&src[..5]),
        _ => dst.copy_from_slice(src),
    }
}

/// `dst = src`, both a multiple of 8 long.
#[inline(always)]
fn copy8(dst: &mut [f32], src: &[f32]) {
    for (d, s) in dst
        .as_chunks_mut::<8>()
        .0
        .iter_mut()
        .zip(src.as_chunks::<8>().0)
    {
        *d = *s;
    }
}

/// `acc += a · w`, both a multiple of 8 long.
///
/// `FMA` is true only in the passes entered after runtime detection of
/// AVX2 and FMA ([`FastCnn::pass_avx2`], [`FastCnn::pass_avx512`]); there
/// one 8-lane FMA per chunk (LLVM's own vectorisation of this loop falls
/// back to scalar code for rows of fewer than 64 values).
#[inline(always)]
fn axpy8<const FMA: bool>(acc: &mut [f32], a: f32, w: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: see above: this instantiation only runs where AVX2 and
        // FMA were detected.
        unsafe { axpy8_avx2(acc, a, w) };
        return;
    }
    for (x, y) in acc
        .as_chunks_mut::<8>()
        .0
        .iter_mut()
        .zip(w.as_chunks::<8>().0)
    {
        for j in 0..8 {
            x[j] = fmadd::<FMA>(a, y[j], x[j]);
        }
    }
}

/// [`axpy8`] on AVX2 + FMA: `acc[i] = fma(a, w[i], acc[i])`, 8 lanes at a time.
///
/// # Safety
///
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn axpy8_avx2(acc: &mut [f32], a: f32, w: &[f32]) {
    use std::arch::x86_64::{_mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_storeu_ps};
    let a = _mm256_set1_ps(a);
    for (x, y) in acc
        .as_chunks_mut::<8>()
        .0
        .iter_mut()
        .zip(w.as_chunks::<8>().0)
    {
        // SAFETY: `x` and `y` are 8 floats each, so the unaligned 8-lane
        // loads and the store stay inside them.
        unsafe {
            let v = _mm256_fmadd_ps(a, _mm256_loadu_ps(y.as_ptr()), _mm256_loadu_ps(x.as_ptr()));
            _mm256_storeu_ps(x.as_mut_ptr(), v);
        }
    }
}

/// Bit `j` set where `v[j] > 0`.
#[inline(always)]
fn positive_byte(v: &[f32; 8]) -> u8 {
    let mut b = 0u8;
    for (j, &x) in v.iter().enumerate() {
        b |= u8::from(x > 0.0) << j;
    }
    b
}

/// Bits `u .. u + 8` of a bit array (bit `i % 64` of word `i / 64`), zeros past its end.
#[inline(always)]
fn bits8(bits: &[u64], u: usize) -> u8 {
    let (w, s) = (u / 64, u % 64);
    let lo = bits.get(w).map_or(0, |&x| x >> s);
    let hi = if s > 56 {
        bits.get(w + 1).map_or(0, |&x| x << (64 - s))
    } else {
        0
    };
    (lo | hi) as u8
}

/// Transposes an 8 × 8 bit matrix held as 8 bytes (byte `i`, bit `j`) to
/// byte `j`, bit `i` (Hacker's Delight, 7-3).
#[inline(always)]
fn transpose8(mut x: u64) -> u64 {
    let t = (x ^ (x >> 7)) & 0x00AA_00AA_00AA_00AA;
    x ^= t ^ (t << 7);
    let t = (x ^ (x >> 14)) & 0x0000_CCCC_0000_CCCC;
    x ^= t ^ (t << 14);
    let t = (x ^ (x >> 28)) & 0x0000_0000_F0F0_F0F0;
    x ^= t ^ (t << 28);
    x
}

/// The kept bits of row `row` at `site` (a map of `channels × positions`
/// units in burn's order) as position-major bytes: byte `p · pad / 8 + g`
/// holds channels `8g .. 8g + 8` at position `p`. A site without dropout
/// keeps every real channel.
fn kept_by_position(
    masks: &Masks,
    site: usize,
    row: usize,
    channels: usize,
    positions: usize,
    pad: usize,
    out: &mut Vec<u8>,
) {
    let groups = pad / 8;
    out.clear();
    out.resize(positions * groups, 0);
    let Some(bits) = masks.kept(site, row) else {
        for bytes in out.chunks_exact_mut(groups) {
            for (g, b) in bytes.iter_mut().enumerate() {
                let real = channels.saturating_sub(8 * g).min(8);
                *b = ((1u16 << real) - 1) as u8;
            }
        }
        return;
    };
    for p0 in (0..positions).step_by(8) {
        let valid = (positions - p0).min(8);
        let keep = ((1u16 << valid) - 1) as u8;
        for g in 0..groups {
            let mut m = 0u64;
            for i in 0..8 {
                let c = 8 * g + i;
                if c < channels {
                    m |= u64::from(bits8(bits, c * positions + p0) & keep) << (8 * i);
                }
            }
            let t = transpose8(m);
            for j in 0..valid {
                out[(p0 + j) * groups + g] = (t >> (8 * j)) as u8;
            }
        }
    }
}

impl FastCnn {
    /// Copies the weights of `net` for `[channels, height, width]` images
    /// and `features` extra inputs; `net` must have convolutions.
    pub fn from_net<B: Backend>(
        net: &BranchedNet<B>,
        image: [usize; 3],
        features: usize,
    ) -> Result<Self> {
        Self::with_simd(net, image, features, Simd::detect())
    }

    fn with_simd<B: Backend>(
        net: &BranchedNet<B>,
        image: [usize; 3],
        features: usize,
        simd: Simd,
    ) -> Result<Self> {
        if net.convs.is_empty() {
            return Err(Error::Model {
                what: "FastCnn",
                reason: "a network without convolutions (use FastMlp)".into(),
            });
        }
        let mut input = image;
        let mut in_pad = 0;
        let mut convs = Vec::with_capacity(net.convs.len());
        for (i, conv) in net.convs.iter().enumerate() {
            let [out, c_in, kh, kw] = conv.weight.val().dims();
            let stride = conv.stride[0];
            let valid = kh == kw
                && conv.stride[1] == stride
                && conv.dilation == [1, 1]
                && conv.groups == 1
                && c_in == input[0]
                && input[1] >= kh
                && input[2] >= kw;
            if !valid {
                return Err(Error::Model {
                    what: "FastCnn",
                    reason: "only square, undilated, ungrouped, unpadded convolutions".into(),
                });
            }
            let w = tensor_values("FastCnn", conv.weight.val())?;
            let b = bias_values("FastCnn", &conv.bias, out)?;
            let output = [
                out,
                (input[1] - kh) / stride + 1,
                (input[2] - kw) / stride + 1,
            ];
            let c = Conv::new(&w, b, kh, stride, input, output, in_pad, i == 0)?;
            in_pad = c.out_pad;
            convs.push(c);
            input = output;
        }
        // The first dense layer's rows in position-major order, then the features.
        let last = &convs[convs.len() - 1];
        let [channels, oh, ow] = last.output;
        let positions = oh * ow;
        let mut perm = Vec::with_capacity(positions * last.out_pad + features);
        for p in 0..positions {
            for c in 0..last.out_pad {
                perm.push(if c < channels {
                    (c * positions + p) as u32
                } else {
                    u32::MAX
                });
            }
        }
        perm.extend((0..features).map(|f| (channels * positions + f) as u32));
        let tail = FastMlp::from_layers(net, simd, Some(perm.as_slice()))?;
        let actions = tail.actions();
        let gather = match convs.as_slice() {
            [first, second, ..] => Gather::new(first, second),
            _ => None,
        };
        Ok(FastCnn {
            image,
            features,
            actions,
            convs,
            gather,
            tail,
        })
    }

    /// Number of dropout sites the masks must have.
    pub fn sites(&self) -> usize {
        self.convs.len() + self.tail.sites()
    }

    /// Writes `copies` rows of outputs for one observation — `pixels`
    /// (`channels · height · width` values in [0, 1], channel-major) and
    /// normalised `features` — and its command into `out`
    /// (`copies · actions` values), under rows `row0 .. row0 + copies` of
    /// `masks`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        pixels: &[f32],
        features: &[f32],
        command: usize,
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
    ) -> Result<()> {
        let mut scratch = FastCnnScratch::default();
        self.forward_many(
            pixels,
            features,
            &[command],
            copies,
            masks,
            row0,
            out,
            &mut scratch,
        )
    }

    /// [`forward`](Self::forward) for `commands.len()` observations, their
    /// pixels and features back to back: observation `m` uses mask rows
    /// `row0 + m · copies ..` and writes `out[m · copies · actions ..]`. The
    /// first dense layer's weights are read once per pass for all rows;
    /// every output gets the same bits as from [`forward`](Self::forward).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_many(
        &self,
        pixels: &[f32],
        features: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastCnnScratch,
    ) -> Result<()> {
        let [c, h, w] = self.image;
        let m = commands.len();
        let image = c * h * w;
        check_len(|| "FastCnn images".into(), m * image, pixels.len())?;
        check_len(
            || "FastCnn features".into(),
            m * self.features,
            features.len(),
        )?;
        check_len(
            || "FastCnn output buffer".into(),
            m * copies * self.actions,
            out.len(),
        )?;
        check_len(|| "FastCnn mask sites".into(), self.sites(), masks.len())?;
        for (site, conv) in self.convs.iter().enumerate() {
            check_len(
                || format!("FastCnn mask width at site {site}"),
                conv.output.iter().product(),
                masks.width(site),
            )?;
        }
        self.tail
            .check_masks(masks, self.convs.len(), row0, m * copies, commands)?;
        if copies == 0 {
            return Ok(());
        }
        let per = OBSERVATIONS_PER_PASS;
        for start in (0..m).step_by(per) {
            let end = (start + per).min(m);
            let (pixels, features) = (
                &pixels[start * image..end * image],
                &features[start * self.features..end * self.features],
            );
            let commands = &commands[start..end];
            let out = &mut out[start * copies * self.actions..end * copies * self.actions];
            let row0 = row0 + start * copies;
            let s = &mut *scratch;
            match self.tail.simd() {
                // SAFETY: the variant is only chosen after runtime detection of the features.
                #[cfg(target_arch = "x86_64")]
                Simd::Avx512 => unsafe {
                    self.pass_avx512(pixels, features, commands, copies, masks, row0, out, s)
                },
                // SAFETY: as above (AVX2 and FMA detected).
                #[cfg(target_arch = "x86_64")]
                Simd::Avx2 => unsafe {
                    self.pass_avx2(pixels, features, commands, copies, masks, row0, out, s)
                },
                Simd::Generic => {
                    self.pass::<false, 16>(pixels, features, commands, copies, masks, row0, out, s)
                }
            }
        }
        Ok(())
    }

    /// # Safety
    ///
    /// The CPU must support AVX-512F, AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn pass_avx512(
        &self,
        pixels: &[f32],
        features: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        s: &mut FastCnnScratch,
    ) {
        self.pass::<true, 64>(pixels, features, commands, copies, masks, row0, out, s)
    }

    /// # Safety
    ///
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn pass_avx2(
        &self,
        pixels: &[f32],
        features: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        s: &mut FastCnnScratch,
    ) {
        self.pass::<true, 32>(pixels, features, commands, copies, masks, row0, out, s)
    }

    /// One pass over the observations of `commands` (checked by the caller).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pass<const FMA: bool, const TILE: usize>(
        &self,
        pixels: &[f32],
        features: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        s: &mut FastCnnScratch,
    ) {
        let image = pixels.len() / commands.len();
        s.mlp.active.clear();
        s.mlp.offsets.clear();
        s.mlp.offsets.push(0);
        let last = self.convs.len() - 1;
        for o in 0..commands.len() {
            let px = &pixels[o * image..(o + 1) * image];
            let feats = &features[o * self.features..(o + 1) * self.features];
            let first = &self.convs[0];
            first.image_product(px, &mut s.patches, &mut s.z);
            let orow = row0 + o * copies;
            if last == 0 {
                for r in 0..copies {
                    push_inputs::<FMA>(
                        first,
                        &s.z,
                        0,
                        masks,
                        orow + r,
                        feats,
                        &mut s.kept,
                        &mut s.row,
                        &mut s.mlp,
                    );
                }
                continue;
            }
            let second = &self.convs[1];
            nonzero_by_channel(first, &s.z, &mut s.nonzero);
            second.map_product(&s.z, &mut s.map_patches, &mut s.base);
            // The start value of every sample's second map: `b + W * z`
            // (no dropout), `b + s · W * z` corrected by the dropped inputs
            // (rates below 1/2), or `b` plus the kept inputs.
            let active = masks.is_active(0);
            let scale = masks.scale(0);
            let dropped = active && scale < 2.0;
            for row in s.base.chunks_exact_mut(second.out_pad) {
                for (v, &b) in row.iter_mut().zip(&second.bias) {
                    *v = match (active, dropped) {
                        (false, _) => b + *v,
                        (true, true) => fmadd::<FMA>(scale, *v, b),
                        (true, false) => b,
                    };
                }
            }
            for r in 0..copies {
                match (masks.kept(0, orow + r), &self.gather) {
                    (Some(kept), Some(gather)) => {
                        s.selected.clear();
                        s.selected.extend(
                            s.nonzero
                                .iter()
                                .zip(kept)
                                .map(|(&n, &k)| n & if dropped { !k } else { k }),
                        );
                        let sign = if dropped { -scale } else { scale };
                        gather.correct::<FMA>(
                            &s.z,
                            &s.selected,
                            sign,
                            &second.scatter_w,
                            &s.base,
                            &mut s.acc,
                            &mut s.words,
                        );
                    }
                    (Some(kept), None) => {
                        s.acc.clear();
                        s.acc.extend_from_slice(&s.base);
                        correct_shared::<FMA>(
                            first, second, &s.z, &s.nonzero, kept, dropped, scale, &mut s.acc,
                        );
                    }
                    (None, _) => {
                        s.acc.clear();
                        s.acc.extend_from_slice(&s.base);
                    }
                }
                relu(&mut s.acc);
                for j in 2..self.convs.len() {
                    let (prev, conv) = (&self.convs[j - 1], &self.convs[j]);
                    s.next.clear();
                    for _ in 0..conv.positions() {
                        s.next.extend_from_slice(&conv.bias);
                    }
                    let [channels, _, _] = prev.output;
                    kept_by_position(
                        masks,
                        j - 1,
                        orow + r,
                        channels,
                        prev.positions(),
                        prev.out_pad,
                        &mut s.kept,
                    );
                    let scale = masks.scale(j - 1);
                    let groups = prev.out_pad / 8;
                    for p in 0..prev.positions() {
                        let values = &s.acc[p * prev.out_pad..(p + 1) * prev.out_pad];
                        for (g, v8) in values.as_chunks::<8>().0.iter().enumerate() {
                            let mut bits = positive_byte(v8) & s.kept[p * groups + g];
                            while bits != 0 {
                                let c = bits.trailing_zeros() as usize;
                                bits &= bits - 1;
                                conv.scatter::<FMA>(&mut s.next, 8 * g + c, p, v8[c] * scale);
                            }
                        }
                    }
                    relu(&mut s.next);
                    std::mem::swap(&mut s.acc, &mut s.next);
                }
                let conv = &self.convs[last];
                push_inputs::<FMA>(
                    conv,
                    &s.acc,
                    last,
                    masks,
                    orow + r,
                    feats,
                    &mut s.kept,
                    &mut s.row,
                    &mut s.mlp,
                );
            }
        }
        self.tail.run_lists::<FMA, TILE>(
            0,
            self.convs.len(),
            commands,
            copies,
            masks,
            row0,
            out,
            &mut s.mlp,
            true,
        );
    }
}

/// Non-zero bits of a position-major map in burn's channel-major unit order:
/// a byte per 8 channels of a position (compared 8 lanes at a time), blocks
/// of 8 positions × 8 channels transposed as `kept_by_position` does the
/// other way.
fn nonzero_by_channel(conv: &Conv, z: &[f32], bits: &mut Vec<u64>) {
    let [channels, _, _] = conv.output;
    let positions = conv.positions();
    let pad = conv.out_pad;
    bits.clear();
    bits.resize((channels * positions).div_ceil(64), 0);
    for p0 in (0..positions).step_by(8) {
        let valid = (positions - p0).min(8);
        for g in 0..pad / 8 {
            // Byte `j`: the channels `8g ..` of position `p0 + j`.
            let mut m = 0u64;
            for j in 0..valid {
                let v: &[f32; 8] = z[(p0 + j) * pad + 8 * g..][..8]
                    .try_into()
                    .expect("8 lanes");
                m |= u64::from(positive_byte(v)) << (8 * j);
            }
            // Byte `i`: channel `8g + i` at positions `p0 .. p0 + 8`.
            let t = transpose8(m);
            for i in 0..8 {
                let c = 8 * g + i;
                if c >= channels {
                    break;
                }
                let byte = (t >> (8 * i)) & 0xFF;
                if byte != 0 {
                    let u = c * positions + p0;
                    bits[u / 64] |= byte << (u % 64);
                    // The byte's bits past its word, if any (then that word exists).
                    let spill = if u % 64 > 56 {
                        byte >> (64 - u % 64)
                    } else {
                        0
                    };
                    if spill != 0 {
                        bits[u / 64 + 1] |= spill;
                    }
                }
            }
        }
    }
}

/// One sample's correction of the second map: for every non-zero unit of
/// the shared first map `z` that the sample's mask `kept` dropped
/// (`dropped`), or kept, `∓ scale · z` times its weights is added to `acc`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn correct_shared<const FMA: bool>(
    first: &Conv,
    second: &Conv,
    z: &[f32],
    nonzero: &[u64],
    kept: &[u64],
    dropped: bool,
    scale: f32,
    acc: &mut [f32],
) {
    let [channels, _, _] = first.output;
    let positions = first.positions();
    let pad = first.out_pad;
    let sign = if dropped { -scale } else { scale };
    let (out_pad, k2) = (second.out_pad, second.kernel * second.kernel);
    let (taps, tap_start, weights) = (
        &second.taps[..],
        &second.tap_start[..],
        &second.scatter_w[..],
    );
    for c in 0..channels {
        let (lo, hi) = (c * positions, (c + 1) * positions);
        for w in lo / 64..hi.div_ceil(64) {
            let mut bits = nonzero[w] & if dropped { !kept[w] } else { kept[w] };
            let at = 64 * w;
            if at < lo {
                bits &= !0u64 << (lo - at);
            }
            if at + 64 > hi {
                bits &= (1u64 << (hi - at)) - 1;
            }
            while bits != 0 {
                let p = at + bits.trailing_zeros() as usize - lo;
                bits &= bits - 1;
                let coef = sign * z[p * pad + c];
                let w = &weights[c * k2 * out_pad..(c + 1) * k2 * out_pad];
                for &(o, t) in &taps[tap_start[p] as usize..tap_start[p + 1] as usize] {
                    axpy8::<FMA>(
                        &mut acc[o as usize..][..out_pad],
                        coef,
                        &w[t as usize..][..out_pad],
                    );
                }
            }
        }
    }
}

/// Appends one sample's active inputs to the first dense layer — the
/// positive units of its last map `values` that its mask keeps, scaled,
/// then the non-zero features — in ascending input order, and closes its list.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn push_inputs<const FMA: bool>(
    conv: &Conv,
    values: &[f32],
    site: usize,
    masks: &Masks,
    mask_row: usize,
    features: &[f32],
    kept: &mut Vec<u8>,
    row: &mut Vec<(u32, f32)>,
    s: &mut FastScratch,
) {
    let [channels, _, _] = conv.output;
    let (positions, pad) = (conv.positions(), conv.out_pad);
    kept_by_position(masks, site, mask_row, channels, positions, pad, kept);
    let scale = masks.scale(site);
    // A local count over a buffer kept at full width (`Vec::push` would
    // reload the length from memory at every entry), plus 8 entries the
    // AVX2 list may write past its count.
    let width = positions * pad + features.len() + 8;
    if row.len() < width {
        row.resize(width, (0, 0.0));
    }
    // Slices, so that the stores below cannot be taken for writes to the
    // buffers' own lengths and pointers. Position-major units and bytes of
    // `kept` are in the same order: a byte per 8 values.
    let (row, kept) = (&mut row[..], &kept[..]);
    let units = positions * pad;
    let (chunks, _) = values[..units].as_chunks::<8>();
    let mut count = match () {
        // SAFETY: `FMA` is true only in the passes entered after runtime
        // detection of AVX2 and FMA; `row` holds `units + 8` entries; the
        // pairs' layout was checked.
        #[cfg(target_arch = "x86_64")]
        () if FMA && PAIR_IS_UNIT_THEN_VALUE => unsafe {
            compress_active_avx2(chunks, kept, scale, row)
        },
        () => list_map(chunks, kept, scale, row),
    };
    for (f, &x) in features.iter().enumerate() {
        if x != 0.0 {
            row[count] = ((units + f) as u32, x);
            count += 1;
        }
    }
    s.active.extend_from_slice(&row[..count]);
    s.offsets.push(s.active.len());
}

/// The active (positive and kept) units of a position-major map, 8 values
/// per chunk and a byte of `kept` each, as `(unit, value · scale)` entries at
/// the start of `row`; returns their number.
#[inline(always)]
fn list_map(chunks: &[[f32; 8]], kept: &[u8], scale: f32, row: &mut [(u32, f32)]) -> usize {
    let mut count = 0;
    // 64 units at a time: 8 bytes of `kept` cover 64 consecutive values.
    for (w, (v, k)) in chunks.chunks(8).zip(kept.chunks(8)).enumerate() {
        let mut bits = 0u64;
        for (j, (v8, &k)) in v.iter().zip(k).enumerate() {
            bits |= u64::from(positive_byte(v8) & k) << (8 * j);
        }
        while bits != 0 {
            let i = 64 * w + bits.trailing_zeros() as usize;
            bits &= bits - 1;
            row[count] = (i as u32, chunks[i / 8][i % 8] * scale);
            count += 1;
        }
    }
    count
}

/// [`list_map`] on AVX2: 8 units at a time, the active
/// ones (positive and kept) packed to the front of a vector by a
/// permutation from a table, their `(unit, value · scale)` pairs stored 8 at
/// a time, so no branch depends on the bits. The same entries, in the same
/// order, with the same values as the scalar loop; returns their number.
///
/// # Safety
///
/// The CPU must support AVX2, [`PAIR_IS_UNIT_THEN_VALUE`] must hold, and
/// `row` must hold `8 · chunks.len() + 8` entries.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn compress_active_avx2(
    chunks: &[[f32; 8]],
    kept: &[u8],
    scale: f32,
    row: &mut [(u32, f32)],
) -> usize {
    use std::arch::x86_64::{_mm256_loadu_ps, _mm256_mul_ps, _mm256_set1_ps};
    assert!(row.len() >= 8 * chunks.len() + 8);
    let table = compress_table();
    let scale = _mm256_set1_ps(scale);
    let out = row.as_mut_ptr();
    let mut count = 0;
    for (g, (v8, &k)) in chunks.iter().zip(kept).enumerate() {
        let bits = positive_byte(v8) & k;
        // SAFETY: `v8` is 8 floats; `count <= 8 · g`, so entries `count ..
        // count + 8` lie below `8 · chunks.len() + 8`, inside `row`
        // (asserted above); the pairs' layout is the caller's to check.
        count = unsafe {
            let values = _mm256_mul_ps(_mm256_loadu_ps(v8.as_ptr()), scale);
            store_selected(table, out, count, (8 * g) as u32, values, bits)
        };
    }
    count
}

/// `values[i] *= scale` where bit `first + i` of `bits` is set, else 0.
///
/// A byte of mask bits at a time, through a table of its eight 0/1 factors:
/// a loop the compiler vectorises, where testing one bit per value does not.
pub(super) fn apply_bits(values: &mut [f32], bits: &[u64], first: usize, scale: f32) {
    let table = byte_factors();
    let bit_at = |unit: usize| (bits[unit / 64] >> (unit % 64)) & 1 == 1;
    let mut i = 0;
    // Bit-by-bit until the unit index is byte-aligned.
    while i < values.len() && !(first + i).is_multiple_of(8) {
        values[i] = if bit_at(first + i) {
            values[i] * scale
        } else {
            0.0
        };
        i += 1;
    }
    let mut chunks = values[i..].chunks_exact_mut(8);
    let mut unit = first + i;
    for chunk in &mut chunks {
        let byte = bits[unit / 64].to_le_bytes()[(unit % 64) / 8];
        let factors = &table[usize::from(byte)];
        for (v, &f) in chunk.iter_mut().zip(factors) {
            *v *= f * scale;
        }
        unit += 8;
    }
    for v in chunks.into_remainder() {
        *v = if bit_at(unit) { *v * scale } else { 0.0 };
        unit += 1;
    }
}

/// For each byte value, its eight bits as 0.0 / 1.0, lowest bit first.
fn byte_factors() -> &'static [[f32; 8]; 256] {
    static TABLE: std::sync::OnceLock<[[f32; 8]; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut table = [[0.0; 8]; 256];
        for (byte, row) in table.iter_mut().enumerate() {
            for (bit, f) in row.iter_mut().enumerate() {
                *f = ((byte >> bit) & 1) as f32;
            }
        }
        table
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Image, Observation};
    use crate::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
    use crate::rng::rng_from_seed;

    #[test]
    fn transpose8_swaps_rows_and_columns() {
        for seed in 0..20u64 {
            let x = crate::rng::derive_seed(seed, 1);
            let t = transpose8(x);
            for i in 0..8 {
                for j in 0..8 {
                    assert_eq!((x >> (8 * i + j)) & 1, (t >> (8 * j + i)) & 1);
                }
            }
        }
    }

    #[test]
    fn kept_bits_by_position_follow_burns_unit_order() {
        // 11 channels (two groups, the second partial) × 21 positions (a
        // partial block of 8), rate 0.3 and none.
        for rate in [0.3, 0.0] {
            let plan = super::super::DropoutPlan::new(&[(11 * 21, rate)]).unwrap();
            let masks = plan.draw(3, &mut rng_from_seed(8));
            let mut bytes = Vec::new();
            for row in 0..3 {
                kept_by_position(&masks, 0, row, 11, 21, 16, &mut bytes);
                assert_eq!(bytes.len(), 21 * 2);
                for p in 0..21 {
                    for c in 0..16 {
                        let got = (bytes[p * 2 + c / 8] >> (c % 8)) & 1 == 1;
                        let expected = c < 11
                            && masks.kept(0, row).is_none_or(|k| {
                                (k[(c * 21 + p) / 64] >> ((c * 21 + p) % 64)) & 1 == 1
                            });
                        assert_eq!(got, expected, "rate {rate} row {row} p {p} c {c}");
                    }
                }
            }
        }
    }

    #[test]
    fn nonzero_bits_by_channel_follow_burns_unit_order() {
        use rand::Rng;
        // Channels of one and two groups (one partial), positions with a
        // partial block of 8 and rows that end mid-word.
        for (i, (channels, [h, w])) in [(16, [30, 30]), (11, [3, 7]), (5, [9, 9]), (8, [8, 8])]
            .into_iter()
            .enumerate()
        {
            let input = [1, 2 * h + 1, 2 * w + 1];
            let output = [channels, h, w];
            let k = channels * 9;
            let conv = Conv::new(
                &vec![0.1; k],
                vec![0.0; channels],
                3,
                2,
                input,
                output,
                0,
                true,
            )
            .unwrap();
            let mut rng = rng_from_seed(i as u64);
            let z: Vec<f32> = (0..h * w * conv.out_pad)
                .map(|j| {
                    let c = j % conv.out_pad;
                    if c < channels && rng.random_bool(0.5) {
                        rng.random_range(0.01..1.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            let mut bits = Vec::new();
            nonzero_by_channel(&conv, &z, &mut bits);
            let units = channels * h * w;
            assert_eq!(bits.len(), units.div_ceil(64));
            for c in 0..channels {
                for p in 0..h * w {
                    let u = c * h * w + p;
                    let set = (bits[u / 64] >> (u % 64)) & 1 == 1;
                    assert_eq!(
                        set,
                        z[p * conv.out_pad + c] > 0.0,
                        "shape {i}, c {c}, p {p}"
                    );
                }
            }
            let spare = bits.len() * 64 - units;
            if spare > 0 {
                assert_eq!(
                    bits[bits.len() - 1] >> (64 - spare),
                    0,
                    "shape {i}: bits past the map"
                );
            }
        }
    }

    /// The AVX2 list of a map's active units equals the scalar one, entry for
    /// entry (NaNs and zeros are not active).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_lists_of_active_units_equal_the_scalar_ones() {
        use rand::Rng;
        if !std::arch::is_x86_feature_detected!("avx2") || !PAIR_IS_UNIT_THEN_VALUE {
            return;
        }
        let mut rng = rng_from_seed(5);
        for groups in [1, 7, 96, 785] {
            let chunks: Vec<[f32; 8]> = (0..groups)
                .map(|_| {
                    std::array::from_fn(|_| match rng.random_range(0..5) {
                        0 => 0.0,
                        1 => -rng.random_range(0.0..1.0f32),
                        2 => f32::NAN,
                        _ => rng.random_range(0.0..3.0),
                    })
                })
                .collect();
            let kept: Vec<u8> = (0..groups).map(|_| rng.random()).collect();
            let mut scalar = vec![(0, 0.0); 8 * groups + 8];
            let n = list_map(&chunks, &kept, 1.25, &mut scalar);
            let mut vector = vec![(0, 0.0); 8 * groups + 8];
            // SAFETY: AVX2 was detected and the layout checked above; `vector`
            // holds `8 · groups + 8` entries.
            let m = unsafe { compress_active_avx2(&chunks, &kept, 1.25, &mut vector) };
            assert_eq!(n, m, "{groups} groups");
            assert!(n > 0);
            for (a, b) in scalar[..n].iter().zip(&vector[..n]) {
                assert_eq!((a.0, a.1.to_bits()), (b.0, b.1.to_bits()));
            }
        }
    }

    /// Every instruction-set variant this CPU runs gives the same samples as
    /// the portable one (FMA rounds once where mul + add round twice).
    #[test]
    fn simd_variants_agree() {
        let config = NetworkConfig {
            hidden: vec![40, 24],
            ..NetworkConfig::default()
        };
        let image = [3, 24, 32];
        let shape = InputShape {
            features: 2,
            image: Some(image),
            actions: 2,
        };
        let policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 3).unwrap();
        let masks = policy.plan().draw(2 * 10, &mut rng_from_seed(1));
        let mut pixels = Vec::new();
        for i in 0..2 {
            let mut img = Image::zeros(3, 24, 32);
            for (j, p) in img.pixels.iter_mut().enumerate() {
                *p = ((j * 31 + i * 7) % 256) as u8;
            }
            let o = Observation {
                features: vec![0.2, -0.4],
                image: Some(img),
                command: 1,
            };
            pixels.extend(
                o.image
                    .unwrap()
                    .pixels
                    .iter()
                    .map(|&p| f32::from(p) / 255.0),
            );
        }
        let run = |simd: Simd| {
            let fast = FastCnn::with_simd(&policy.net(), image, 2, simd).unwrap();
            let mut out = vec![0.0; 2 * 10 * 2];
            fast.forward_many(
                &pixels,
                &[0.2, -0.4, 0.2, -0.4],
                &[1, 3],
                10,
                &masks,
                0,
                &mut out,
                &mut FastCnnScratch::default(),
            )
            .unwrap();
            out
        };
        let reference = run(Simd::Generic);
        assert!(reference.iter().any(|&v| v != reference[0]));
        for simd in Simd::available() {
            for (a, b) in run(simd).iter().zip(&reference) {
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "{simd:?}: {a} vs {b}"
                );
            }
        }
    }
}
