//! A hand-written f32 forward pass for the MC-Dropout samples of an MLP trunk.
//!
//! burn's ndarray backend spends most of a 20-row forward pass of a
//! 16-128-128 network on dispatch and allocation, not arithmetic. This path
//! reads the trained burn weights once and computes the same function with
//! three exact shortcuts:
//!
//! - the first layer (before any dropout) runs once per observation, not once
//!   per sample;
//! - each later layer visits only the inputs that ReLU or dropout left
//!   non-zero (with `p = 0.5` after a ReLU, about a quarter of them), found
//!   from the masks' bits with trailing-zero counts;
//! - only the observation's own head is evaluated.
//!
//! The rest is about memory: a 128×128 layer is 64 KiB, more than a core's L1
//! cache, so the weights are stored in column blocks of `TILE` outputs that
//! fit in L1, and every block is applied to all samples before the next is
//! touched; two samples share each pass so that eight independent FMA chains
//! hide the FMA latency. Inner loops are written so LLVM vectorises them and
//! are compiled for AVX-512 / AVX2+FMA where the CPU has them (chosen once, at
//! construction). Every output is summed in the same order on every call (the
//! bias, then the active inputs in ascending order), so a seed gives the same
//! samples every time on a given machine; rounding may differ from burn's
//! matmul in the last bits (the test allows 1e-4).

use burn::tensor::backend::Backend;

use super::weights::linear_values;
use super::{BranchedNet, Masks};
use crate::{Error, Result};

/// The sampling forward pass of a feature (MLP-trunk) [`BranchedNet`].
#[derive(Debug, Clone, PartialEq)]
pub struct FastMlp {
    inputs: usize,
    actions: usize,
    trunk: Vec<Dense>,
    heads: Vec<FastHead>,
    simd: Simd,
}

#[derive(Debug, Clone, PartialEq)]
struct Dense {
    n_in: usize,
    n_out: usize,
    /// `[n_in][n_out]`, row `i` = the weights leaving input `i` (burn's layout).
    w: Vec<f32>,
    /// The same weights in column blocks of `tile` outputs: block `k` is
    /// `[n_in][width_k]` at offset `k * tile * n_in` (only the last block may
    /// be narrower), starting on a cache line.
    blocks: Vec<CacheLine>,
    tile: usize,
    b: Vec<f32>,
}

/// 16 floats on a 64-byte boundary. A vector load that straddles two cache
/// lines costs about twice one inside a line (measured: the sampling pass's
/// second layer took 3.2 µs instead of 1.8 µs with rows 16 bytes off).
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Zeroable, bytemuck::Pod)]
#[repr(C, align(64))]
struct CacheLine([f32; 16]);

impl Dense {
    /// Block `k`'s start column, width and weights.
    fn block(&self, k: usize) -> (usize, usize, &[f32]) {
        let start = k * self.tile;
        let width = self.tile.min(self.n_out - start);
        let offset = start * self.n_in;
        let all: &[f32] = bytemuck::cast_slice(&self.blocks);
        (start, width, &all[offset..offset + width * self.n_in])
    }

    fn num_blocks(&self) -> usize {
        self.n_out.div_ceil(self.tile)
    }
}

#[derive(Debug, Clone, PartialEq)]
struct FastHead {
    hidden: Vec<Dense>,
    n_in: usize,
    /// Output layer transposed, `[actions][n_in]`, for dot products.
    out_t: Vec<f32>,
    out_b: Vec<f32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Simd {
    Generic,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Simd {
    /// Output columns per weight block: two samples × `tile` accumulators
    /// fill half the vector registers.
    fn tile(self) -> usize {
        match self {
            Simd::Generic => 16,
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => 32,
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => 64,
        }
    }

    /// Every variant this CPU can run (for tests).
    #[cfg(test)]
    fn available() -> Vec<Self> {
        let mut all = vec![Simd::Generic];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                all.push(Simd::Avx2);
            }
            if Simd::detect() == Simd::Avx512 {
                all.push(Simd::Avx512);
            }
        }
        all
    }

    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Simd::Avx2;
            }
        }
        Simd::Generic
    }
}

/// Reusable buffers of [`FastMlp::forward`].
#[derive(Debug, Clone, Default)]
pub struct FastScratch {
    /// The first per-sample layer's input before masking (shared by all samples).
    pre: Vec<f32>,
    pre_nonzero: Vec<u64>,
    /// Per-sample layer outputs, `copies` rows.
    h: Vec<f32>,
    h_nonzero: Vec<u64>,
    next: Vec<f32>,
    masked: Vec<f32>,
    /// The active inputs of every sample, sample `r` at `offsets[r]..offsets[r + 1]`.
    active: Vec<(u32, f32)>,
    offsets: Vec<usize>,
}

fn dense<B: Backend>(l: &burn::nn::Linear<B>, tile: usize) -> Result<Dense> {
    let ([n_in, n_out], w, b) = linear_values("FastMlp", l)?;
    let mut flat = Vec::with_capacity(w.len().next_multiple_of(16));
    for start in (0..n_out).step_by(tile) {
        let end = (start + tile).min(n_out);
        for row in w.chunks_exact(n_out) {
            flat.extend_from_slice(&row[start..end]);
        }
    }
    flat.resize(flat.len().next_multiple_of(16), 0.0);
    let blocks = flat
        .chunks_exact(16)
        .map(|c| {
            let mut line = CacheLine([0.0; 16]);
            line.0.copy_from_slice(c);
            line
        })
        .collect();
    Ok(Dense {
        n_in,
        n_out,
        w,
        blocks,
        tile,
        b,
    })
}

impl FastMlp {
    /// Copies the weights of `net`, which must have no convolutions.
    pub fn from_net<B: Backend>(net: &BranchedNet<B>) -> Result<Self> {
        Self::with_simd(net, Simd::detect())
    }

    fn with_simd<B: Backend>(net: &BranchedNet<B>, simd: Simd) -> Result<Self> {
        let tile = simd.tile();
        let dense = |l: &burn::nn::Linear<B>| dense(l, tile);
        if !net.convs.is_empty() {
            return Err(Error::Model {
                what: "FastMlp",
                reason: "a camera network has no fast path".into(),
            });
        }
        let trunk = net.trunk.iter().map(&dense).collect::<Result<Vec<_>>>()?;
        let heads = net
            .heads
            .iter()
            .map(|h| {
                let (last, hidden) = h.layers.split_last().ok_or_else(|| Error::Model {
                    what: "FastMlp",
                    reason: "a head without layers".into(),
                })?;
                let hidden = hidden.iter().map(&dense).collect::<Result<Vec<_>>>()?;
                let out = dense(last)?;
                let mut out_t = vec![0.0; out.n_in * out.n_out];
                for i in 0..out.n_in {
                    for k in 0..out.n_out {
                        out_t[k * out.n_in + i] = out.w[i * out.n_out + k];
                    }
                }
                Ok(FastHead {
                    hidden,
                    n_in: out.n_in,
                    out_t,
                    out_b: out.b,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let first = heads.first().ok_or_else(|| Error::Model {
            what: "FastMlp",
            reason: "a network without heads".into(),
        })?;
        let inputs = trunk
            .first()
            .map_or(first.hidden.first().map_or(first.n_in, |d| d.n_in), |d| {
                d.n_in
            });
        let actions = first.out_b.len();
        Ok(FastMlp {
            inputs,
            actions,
            trunk,
            heads,
            simd,
        })
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// Output width.
    pub fn actions(&self) -> usize {
        self.actions
    }

    /// Number of dropout sites the masks must have.
    pub fn sites(&self) -> usize {
        self.trunk.len() + self.heads.first().map_or(0, |h| h.hidden.len())
    }

    /// Writes `copies` rows of outputs for one normalised input `x` and
    /// command into `out` (`copies * actions` values), using rows
    /// `row0 .. row0 + copies` of `masks`. Inputs are checked by the caller
    /// ([`NetworkPolicy`](super::NetworkPolicy)); shapes are re-checked here.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &[f32],
        command: usize,
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) -> Result<()> {
        crate::error::check_len(|| "FastMlp input".into(), self.inputs, x.len())?;
        crate::error::check_len(
            || "FastMlp output buffer".into(),
            copies * self.actions,
            out.len(),
        )?;
        crate::error::check_len(|| "FastMlp mask sites".into(), self.sites(), masks.len())?;
        let widths = self
            .trunk
            .iter()
            .chain(&self.heads[0].hidden)
            .map(|d| d.n_out);
        for (site, w) in widths.enumerate() {
            crate::error::check_len(
                || format!("FastMlp mask width at site {site}"),
                w,
                masks.width(site),
            )?;
        }
        if command >= self.heads.len() {
            return Err(Error::invalid("command", command, "has no head"));
        }
        if row0 + copies > masks.rows() {
            return Err(Error::DimensionMismatch {
                what: "FastMlp mask rows".into(),
                expected: row0 + copies,
                got: masks.rows(),
            });
        }
        match self.simd {
            // SAFETY: the variant is only chosen after runtime detection of the features.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe {
                self.forward_avx512(x, command, copies, masks, row0, out, scratch)
            },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe {
                self.forward_avx2(x, command, copies, masks, row0, out, scratch)
            },
            Simd::Generic => {
                self.forward_impl::<false, 16>(x, command, copies, masks, row0, out, scratch)
            }
        }
        Ok(())
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn forward_avx512(
        &self,
        x: &[f32],
        command: usize,
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) {
        // Two samples × 64 accumulators = 8 zmm registers: 8 independent FMA chains.
        self.forward_impl::<true, 64>(x, command, copies, masks, row0, out, scratch)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn forward_avx2(
        &self,
        x: &[f32],
        command: usize,
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) {
        // Two samples × 32 accumulators = 8 of the 16 ymm registers.
        self.forward_impl::<true, 32>(x, command, copies, masks, row0, out, scratch)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn forward_impl<const FMA: bool, const TILE: usize>(
        &self,
        x: &[f32],
        command: usize,
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        s: &mut FastScratch,
    ) {
        let head = &self.heads[command];
        let trunk_sites = self.trunk.len();
        // The input of the first per-sample layer before its mask: layer 0's
        // output (the same for every sample, so computed once), or `x` itself.
        s.pre.clear();
        let mut input_site = match self.trunk.first() {
            None => {
                s.pre.extend_from_slice(x);
                None
            }
            Some(first) => {
                s.pre.extend_from_slice(&first.b);
                for (i, &xi) in x.iter().enumerate() {
                    if xi != 0.0 {
                        axpy::<FMA>(
                            &mut s.pre,
                            xi,
                            &first.w[i * first.n_out..(i + 1) * first.n_out],
                        );
                    }
                }
                relu(&mut s.pre);
                Some(0)
            }
        };
        s.pre_nonzero.clear();
        nonzero_bits(&s.pre, &mut s.pre_nonzero);
        let per_sample = self.trunk.iter().enumerate().skip(1).chain(
            head.hidden
                .iter()
                .enumerate()
                .map(|(i, d)| (trunk_sites + i, d)),
        );
        // Layer by layer over all samples; the current input is `s.pre` for
        // every sample, or row `r` of `s.h`, under the mask of `input_site`.
        let mut shared = true;
        let mut width = s.pre.len();
        let mut per_sample = per_sample.peekable();
        while let Some((site, layer)) = per_sample.next() {
            // At most `width` active inputs per sample.
            s.active.resize(copies * width, (0, 0.0));
            s.offsets.clear();
            s.offsets.push(0);
            let words = width.div_ceil(64);
            for r in 0..copies {
                let (values, nonzero) = if shared {
                    (&s.pre[..], &s.pre_nonzero[..])
                } else {
                    (
                        &s.h[r * width..(r + 1) * width],
                        &s.h_nonzero[r * words..(r + 1) * words],
                    )
                };
                let mask = input_site.map(|k| (masks, k, row0 + r));
                let start = s.offsets[r];
                let count = list_active(values, nonzero, mask, &mut s.active[start..]);
                s.offsets.push(start + count);
            }
            s.next.resize(copies * layer.n_out, 0.0);
            sparse_layer::<FMA, TILE>(&s.active, &s.offsets, layer, &mut s.next);
            relu(&mut s.next);
            std::mem::swap(&mut s.h, &mut s.next);
            width = layer.n_out;
            s.h_nonzero.clear();
            // The output layer reads dense rows; only a next hidden layer needs the bits.
            if per_sample.peek().is_some() {
                for row in s.h.chunks_exact(width) {
                    nonzero_bits(row, &mut s.h_nonzero);
                }
            }
            input_site = Some(site);
            shared = false;
        }
        let n_in = head.n_in;
        for r in 0..copies {
            let values = if shared {
                &s.pre[..]
            } else {
                &s.h[r * width..(r + 1) * width]
            };
            apply_mask(
                values,
                input_site.map(|k| (masks, k, row0 + r)),
                &mut s.masked,
            );
            for k in 0..self.actions {
                out[r * self.actions + k] =
                    head.out_b[k] + dot::<FMA>(&s.masked, &head.out_t[k * n_in..(k + 1) * n_in]);
            }
        }
    }
}

/// The mask of one row at one site: `(masks, site, row)`; `None` keeps everything.
type RowMask<'a> = Option<(&'a Masks, usize, usize)>;

/// Appends one word per 64 values to `bits`: bit `i` set where `v[i] != 0`.
#[inline(always)]
fn nonzero_bits(v: &[f32], bits: &mut Vec<u64>) {
    for chunk in v.chunks(64) {
        let mut word = 0u64;
        for (b, &x) in chunk.iter().enumerate() {
            word |= u64::from(x != 0.0) << b;
        }
        bits.push(word);
    }
}

/// Writes the inputs a layer must visit — non-zero and kept by the row's
/// mask, ascending — with their masked values to the start of `active`
/// (at least `values.len()` long) and returns how many there are.
#[inline(always)]
fn list_active(values: &[f32], nonzero: &[u64], mask: RowMask, active: &mut [(u32, f32)]) -> usize {
    let kept = mask.and_then(|(m, site, row)| m.kept(site, row).map(|k| (k, m.scale(site))));
    // A local count (not `Vec::push`) keeps the length in a register.
    let mut count = 0;
    for (w, &nz) in nonzero.iter().enumerate() {
        let (mut bits, scale) = match kept {
            Some((k, scale)) => (nz & k[w], scale),
            None => (nz, 1.0),
        };
        while bits != 0 {
            let i = 64 * w + bits.trailing_zeros() as usize;
            active[count] = (i as u32, values[i] * scale);
            count += 1;
            bits &= bits - 1;
        }
    }
    count
}

/// `masked = values ⊙ mask` (the mask's `0` or scale per unit).
#[inline(always)]
fn apply_mask(values: &[f32], mask: RowMask, masked: &mut Vec<f32>) {
    masked.clear();
    match mask.and_then(|(m, site, row)| m.kept(site, row).map(|k| (k, m.scale(site)))) {
        None => masked.extend_from_slice(values),
        Some((kept, scale)) => {
            for (chunk, &word) in values.chunks(64).zip(kept) {
                masked.extend(chunk.iter().enumerate().map(|(b, &v)| {
                    if (word >> b) & 1 == 1 {
                        v * scale
                    } else {
                        0.0
                    }
                }));
            }
        }
    }
}

#[inline(always)]
fn fmadd<const FMA: bool>(a: f32, b: f32, acc: f32) -> f32 {
    if FMA {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

#[inline(always)]
fn relu(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

#[inline(always)]
fn axpy<const FMA: bool>(acc: &mut [f32], a: f32, w: &[f32]) {
    for (o, &wi) in acc.iter_mut().zip(w) {
        *o = fmadd::<FMA>(a, wi, *o);
    }
}

/// Row `r` of `out` (`n_out` wide) = `b + Σ_{(i, a) ∈ active_r} a · W_i`,
/// with sample `r`'s active inputs at `offsets[r]..offsets[r + 1]`.
///
/// Block by block (a block's weights stay in L1 while every sample uses
/// them), two samples at a time (their accumulators, `2 × TILE` values, stay
/// in registers and give independent FMA chains).
#[inline(always)]
fn sparse_layer<const FMA: bool, const TILE: usize>(
    active: &[(u32, f32)],
    offsets: &[usize],
    layer: &Dense,
    out: &mut [f32],
) {
    debug_assert_eq!(layer.tile, TILE);
    let n = layer.n_out;
    let rows = offsets.len() - 1;
    let list = |r: usize| &active[offsets[r]..offsets[r + 1]];
    for k in 0..layer.num_blocks() {
        let (start, width, block) = layer.block(k);
        let bias = &layer.b[start..start + width];
        if width < TILE {
            for r in 0..rows {
                let o = &mut out[r * n + start..r * n + start + width];
                o.copy_from_slice(bias);
                for &(i, a) in list(r) {
                    axpy::<FMA>(o, a, &block[i as usize * width..][..width]);
                }
            }
            continue;
        }
        // Rows of `TILE` weights: one bounds check per input, not two.
        let (weights, _) = block.as_chunks::<TILE>();
        let mut r = 0;
        while r + 2 <= rows {
            let (a, b) = (list(r), list(r + 1));
            let mut acc_a = [0.0f32; TILE];
            let mut acc_b = [0.0f32; TILE];
            acc_a.copy_from_slice(bias);
            acc_b.copy_from_slice(bias);
            let common = a.len().min(b.len());
            for (&(ia, va), &(ib, vb)) in a[..common].iter().zip(&b[..common]) {
                let (wa, wb) = (&weights[ia as usize], &weights[ib as usize]);
                for j in 0..TILE {
                    acc_a[j] = fmadd::<FMA>(va, wa[j], acc_a[j]);
                    acc_b[j] = fmadd::<FMA>(vb, wb[j], acc_b[j]);
                }
            }
            accumulate::<FMA, TILE>(&mut acc_a, &a[common..], weights);
            accumulate::<FMA, TILE>(&mut acc_b, &b[common..], weights);
            out[r * n + start..][..TILE].copy_from_slice(&acc_a);
            out[(r + 1) * n + start..][..TILE].copy_from_slice(&acc_b);
            r += 2;
        }
        if r < rows {
            let mut acc = [0.0f32; TILE];
            acc.copy_from_slice(bias);
            accumulate::<FMA, TILE>(&mut acc, list(r), weights);
            out[r * n + start..][..TILE].copy_from_slice(&acc);
        }
    }
}

/// `acc += Σ_{(i, v) ∈ active} v · weights[i]`, in order.
#[inline(always)]
fn accumulate<const FMA: bool, const TILE: usize>(
    acc: &mut [f32; TILE],
    active: &[(u32, f32)],
    weights: &[[f32; TILE]],
) {
    for &(i, v) in active {
        let w = &weights[i as usize];
        for j in 0..TILE {
            acc[j] = fmadd::<FMA>(v, w[j], acc[j]);
        }
    }
}

/// Dot product with 16 independent lanes, summed in a fixed order.
#[inline(always)]
fn dot<const FMA: bool>(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let mut ca = a.chunks_exact(16);
    let mut cb = b.chunks_exact(16);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..16 {
            lanes[l] = fmadd::<FMA>(x[l], y[l], lanes[l]);
        }
    }
    let mut tail = 0.0;
    for (&x, &y) in ca.remainder().iter().zip(cb.remainder()) {
        tail = fmadd::<FMA>(x, y, tail);
    }
    lanes.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
    use crate::rng::rng_from_seed;

    /// Every instruction-set variant this CPU runs gives the same samples as
    /// the portable one (FMA rounds once where mul + add round twice).
    #[test]
    fn simd_variants_agree() {
        for (hidden, head_hidden) in [(vec![128, 128], vec![]), (vec![200, 72], vec![40])] {
            let config = NetworkConfig {
                hidden,
                head_hidden,
                dropout_fc: 0.5,
                ..NetworkConfig::default()
            };
            let shape = InputShape {
                features: 16,
                image: None,
                actions: 2,
            };
            let policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 3).unwrap();
            let masks = policy.plan().draw(20, &mut rng_from_seed(1));
            let x: Vec<f32> = (0..16).map(|i| (i as f32 / 7.0).sin()).collect();
            let run = |simd: Simd| {
                let fast = FastMlp::with_simd(&policy.net, simd).unwrap();
                let mut out = vec![0.0; 40];
                fast.forward(&x, 2, 20, &masks, 0, &mut out, &mut FastScratch::default())
                    .unwrap();
                out
            };
            let reference = run(Simd::Generic);
            assert!(reference.iter().any(|&v| v != 0.0));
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
}
