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
//! hide the FMA latency (on AVX2, one sample's 64 outputs, two blocks read
//! side by side: one broadcast per eight multiply-adds). Inner loops are
//! written so LLVM vectorises them and are compiled for AVX-512 / AVX2+FMA
//! where the CPU has them (chosen once, at construction); the AVX2 kernels
//! written with intrinsics are in `fast/avx2.rs`. Every output is summed in
//! the same order on every call (the bias, then the active inputs in
//! ascending order), so a seed gives the same samples every time on a given
//! machine; rounding may differ from burn's matmul in the last bits (the
//! test allows 1e-4).

use burn::tensor::backend::Backend;

use super::weights::linear_values;
use super::{BranchedNet, Masks};
use crate::{Error, Result};

#[cfg(target_arch = "x86_64")]
pub(super) mod avx2;

/// Sample rows per pass of [`FastMlp::forward_many`] (at least one
/// observation's): 64 rows of 128 activations are 32 KiB.
const ROWS_PER_PASS: usize = 64;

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
pub(super) struct Dense {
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
pub(super) enum Simd {
    Generic,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Simd {
    /// Output columns per weight block: two samples × `tile` accumulators
    /// fill half the vector registers.
    pub(super) fn tile(self) -> usize {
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
    pub(super) fn available() -> Vec<Self> {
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

    pub(super) fn detect() -> Self {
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
    pub(super) active: Vec<(u32, f32)>,
    pub(super) offsets: Vec<usize>,
    /// Per-row positions in `active` of [`sparse_layer_blocked`].
    cursor: Vec<usize>,
    ends: Vec<usize>,
}

/// A layer's weights with its input rows reordered: new row `i` is old row
/// `perm[i]`, or zeros where `perm[i]` is `u32::MAX` (padding).
pub(super) type RowOrder<'a> = Option<&'a [u32]>;

fn dense<B: Backend>(l: &burn::nn::Linear<B>, tile: usize, perm: RowOrder) -> Result<Dense> {
    let ([n_in, n_out], w, b) = linear_values("FastMlp", l)?;
    let Some(perm) = perm else {
        return Ok(dense_from_values(n_in, n_out, w, b, tile));
    };
    let mut permuted = vec![0.0; perm.len() * n_out];
    for (row, &old) in permuted.chunks_exact_mut(n_out).zip(perm) {
        if old != u32::MAX {
            let old = old as usize;
            if old >= n_in {
                return Err(Error::Model {
                    what: "FastMlp",
                    reason: format!("input row {old} of a layer with {n_in} inputs"),
                });
            }
            row.copy_from_slice(&w[old * n_out..(old + 1) * n_out]);
        }
    }
    Ok(dense_from_values(perm.len(), n_out, permuted, b, tile))
}

/// A [`Dense`] layer from burn-layout weights (`[n_in][n_out]`) and its bias.
pub(super) fn dense_from_values(
    n_in: usize,
    n_out: usize,
    w: Vec<f32>,
    b: Vec<f32>,
    tile: usize,
) -> Dense {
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
    Dense {
        n_in,
        n_out,
        w,
        blocks,
        tile,
        b,
    }
}

/// A head from its burn layers: hidden layers blocked, the output layer transposed.
/// `perm` reorders the input rows of the head's first layer.
fn head_from_layers<B: Backend>(
    layers: &[burn::nn::Linear<B>],
    tile: usize,
    perm: RowOrder,
) -> Result<FastHead> {
    let (last, hidden) = layers.split_last().ok_or_else(|| Error::Model {
        what: "FastMlp",
        reason: "a head without layers".into(),
    })?;
    let hidden = hidden
        .iter()
        .enumerate()
        .map(|(i, l)| dense(l, tile, if i == 0 { perm } else { None }))
        .collect::<Result<Vec<_>>>()?;
    let out = dense(last, tile, if hidden.is_empty() { perm } else { None })?;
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
}

impl FastMlp {
    /// Copies the weights of `net`, which must have no convolutions.
    pub fn from_net<B: Backend>(net: &BranchedNet<B>) -> Result<Self> {
        Self::with_simd(net, Simd::detect())
    }

    fn with_simd<B: Backend>(net: &BranchedNet<B>, simd: Simd) -> Result<Self> {
        if !net.convs.is_empty() {
            return Err(Error::Model {
                what: "FastMlp",
                reason: "a camera network has no fast path".into(),
            });
        }
        Self::from_layers(net, simd, None)
    }

    /// The trunk and heads of `net` (convolutions aside), the first dense
    /// layer's input rows reordered by `perm`.
    pub(super) fn from_layers<B: Backend>(
        net: &BranchedNet<B>,
        simd: Simd,
        perm: RowOrder,
    ) -> Result<Self> {
        let tile = simd.tile();
        let trunk = net
            .trunk
            .iter()
            .enumerate()
            .map(|(i, l)| dense(l, tile, if i == 0 { perm } else { None }))
            .collect::<Result<Vec<_>>>()?;
        let head_perm = if trunk.is_empty() { perm } else { None };
        let heads = net
            .heads
            .iter()
            .map(|h| head_from_layers(&h.layers, tile, head_perm))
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

    /// The tile width of the weight blocks (the instruction set's).
    pub(super) fn simd(&self) -> Simd {
        self.simd
    }

    /// Output widths of the per-site layers, site by site.
    fn site_widths(&self) -> impl Iterator<Item = usize> + '_ {
        self.trunk
            .iter()
            .chain(&self.heads[0].hidden)
            .map(|d| d.n_out)
    }

    /// Checks `masks` (sites from `site0` on), rows `row0 .. row0 + rows`, and the commands.
    pub(super) fn check_masks(
        &self,
        masks: &Masks,
        site0: usize,
        row0: usize,
        rows: usize,
        commands: &[usize],
    ) -> Result<()> {
        crate::error::check_len(
            || "FastMlp mask sites".into(),
            site0 + self.sites(),
            masks.len(),
        )?;
        for (site, w) in self.site_widths().enumerate() {
            crate::error::check_len(
                || format!("FastMlp mask width at site {}", site0 + site),
                w,
                masks.width(site0 + site),
            )?;
        }
        if let Some(&command) = commands.iter().find(|&&c| c >= self.heads.len()) {
            return Err(Error::invalid("command", command, "has no head"));
        }
        if row0 + rows > masks.rows() {
            return Err(Error::DimensionMismatch {
                what: "FastMlp mask rows".into(),
                expected: row0 + rows,
                got: masks.rows(),
            });
        }
        Ok(())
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
        self.forward_many(x, &[command], copies, masks, row0, out, scratch)
    }

    /// [`forward`](Self::forward) for several observations in one pass:
    /// `xs` holds `commands.len()` normalised inputs back to back, and
    /// observation `m` uses mask rows `row0 + m · copies ..` and writes
    /// `out[m · copies · actions ..]`. The observations go through in passes
    /// of about `ROWS_PER_PASS` (64) sample rows; each weight block is applied to
    /// every row of a pass before the next block is read; every output
    /// is summed in the same order as [`forward`](Self::forward) sums it, so
    /// the results are the same bits.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_many(
        &self,
        xs: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) -> Result<()> {
        let m = commands.len();
        crate::error::check_len(|| "FastMlp inputs".into(), m * self.inputs, xs.len())?;
        crate::error::check_len(
            || "FastMlp output buffer".into(),
            m * copies * self.actions,
            out.len(),
        )?;
        self.check_masks(masks, 0, row0, m * copies, commands)?;
        if m == 0 || copies == 0 {
            return Ok(());
        }
        // A few observations per pass keep the rows' lists and activations
        // in L1/L2: 64 lanes' at once (about 1 MB) spilled to memory and
        // made the batched collector slower per frame than the sequential one.
        let per_pass = (ROWS_PER_PASS / copies).max(1);
        let outputs = copies * self.actions;
        for (k, chunk) in commands.chunks(per_pass).enumerate() {
            let first = k * per_pass;
            let n = chunk.len();
            self.dispatch(
                &xs[first * self.inputs..(first + n) * self.inputs],
                chunk,
                copies,
                masks,
                row0 + first * copies,
                &mut out[first * outputs..(first + n) * outputs],
                scratch,
            );
        }
        Ok(())
    }

    /// One pass of [`forward_many`](Self::forward_many) on the chosen kernels.
    #[allow(clippy::too_many_arguments)]
    fn dispatch(
        &self,
        xs: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) {
        match self.simd {
            // SAFETY: the variant is only chosen after runtime detection of the features.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe {
                self.forward_avx512(xs, commands, copies, masks, row0, out, scratch)
            },
            // SAFETY: as above (AVX2 and FMA detected).
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe {
                self.forward_avx2(xs, commands, copies, masks, row0, out, scratch)
            },
            Simd::Generic => {
                self.forward_impl::<false, 16>(xs, commands, copies, masks, row0, out, scratch)
            }
        }
    }

    /// # Safety
    ///
    /// The CPU must support AVX-512F, AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn forward_avx512(
        &self,
        xs: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) {
        // Two samples × 64 accumulators = 8 zmm registers: 8 independent FMA chains.
        self.forward_impl::<true, 64>(xs, commands, copies, masks, row0, out, scratch)
    }

    /// # Safety
    ///
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn forward_avx2(
        &self,
        xs: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        scratch: &mut FastScratch,
    ) {
        // Two samples × 32 accumulators = 8 of the 16 ymm registers.
        self.forward_impl::<true, 32>(xs, commands, copies, masks, row0, out, scratch)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn forward_impl<const FMA: bool, const TILE: usize>(
        &self,
        xs: &[f32],
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        s: &mut FastScratch,
    ) {
        let m = commands.len();
        // The input of the first per-sample layer before its mask, per
        // observation: layer 0's output (the same for every sample, so
        // computed once), or `x` itself.
        s.pre.clear();
        let input_site = match self.trunk.first() {
            None => {
                s.pre.extend_from_slice(xs);
                None
            }
            Some(first) => {
                for x in xs.chunks_exact(self.inputs) {
                    let start = s.pre.len();
                    s.pre.extend_from_slice(&first.b);
                    let pre = &mut s.pre[start..];
                    for (i, &xi) in x.iter().enumerate() {
                        if xi != 0.0 {
                            axpy::<FMA>(pre, xi, &first.w[i * first.n_out..(i + 1) * first.n_out]);
                        }
                    }
                    relu(pre);
                }
                Some(0)
            }
        };
        let width = s.pre.len() / m;
        let words = width.div_ceil(64);
        s.pre_nonzero.clear();
        for pre in s.pre.chunks_exact(width) {
            nonzero_bits(pre, &mut s.pre_nonzero);
        }
        let start = usize::from(!self.trunk.is_empty());
        if start == self.trunk.len() + self.heads[0].hidden.len() {
            // No per-sample layer: the output layer reads the shared input.
            for (o, &command) in commands.iter().enumerate() {
                let values = &s.pre[o * width..(o + 1) * width];
                for r in 0..copies {
                    let row = o * copies + r;
                    let mask = input_site.map(|k| (masks, k, row0 + row));
                    self.masked_output::<FMA>(
                        command,
                        values,
                        mask,
                        &mut s.masked,
                        &mut out[row * self.actions..][..self.actions],
                    );
                }
            }
            return;
        }
        // At most `width` active inputs per sample, and 8 the AVX2 list may
        // write past the last one.
        s.active.resize(m * copies * width + 8, (0, 0.0));
        s.offsets.clear();
        s.offsets.push(0);
        for o in 0..m {
            let values = &s.pre[o * width..(o + 1) * width];
            let nonzero = &s.pre_nonzero[o * words..(o + 1) * words];
            for r in 0..copies {
                let mask = input_site.map(|k| (masks, k, row0 + o * copies + r));
                let at = s.offsets[o * copies + r];
                let count = list_active::<FMA>(values, nonzero, mask, &mut s.active[at..]);
                s.offsets.push(at + count);
            }
        }
        self.run_lists::<FMA, TILE>(start, 0, commands, copies, masks, row0, out, s, false);
    }

    /// Runs the per-sample layers from chain position `start` (trunk layers,
    /// then the heads' hidden layers) to the output, for `commands.len() ·
    /// copies` rows whose active inputs to layer `start` are already in
    /// `s.active` / `s.offsets`. This chain's site `k` is mask site
    /// `site0 + k`. `blocked`: the first layer is read in blocks of input
    /// rows that stay in L1 while every row uses them (for layers whose
    /// weights do not fit in L1; the sums are the same either way).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run_lists<const FMA: bool, const TILE: usize>(
        &self,
        start: usize,
        site0: usize,
        commands: &[usize],
        copies: usize,
        masks: &Masks,
        row0: usize,
        out: &mut [f32],
        s: &mut FastScratch,
        blocked: bool,
    ) {
        let trunk_sites = self.trunk.len();
        let total = trunk_sites + self.heads[0].hidden.len();
        let rows = commands.len() * copies;
        if start == total {
            // The output layer reads the lists (only a camera network
            // without hidden layers gets here).
            for (o, &command) in commands.iter().enumerate() {
                let head = &self.heads[command];
                for r in 0..copies {
                    let row = o * copies + r;
                    let list = &s.active[s.offsets[row]..s.offsets[row + 1]];
                    for k in 0..self.actions {
                        let w = &head.out_t[k * head.n_in..(k + 1) * head.n_in];
                        let mut sum = head.out_b[k];
                        for &(i, v) in list {
                            sum = fmadd::<FMA>(v, w[i as usize], sum);
                        }
                        out[row * self.actions + k] = sum;
                    }
                }
            }
            return;
        }
        let mut pos = start;
        let mut width;
        loop {
            let n_out = if pos < trunk_sites {
                self.trunk[pos].n_out
            } else {
                self.heads[0].hidden[pos - trunk_sites].n_out
            };
            s.next.resize(rows * n_out, 0.0);
            let first = blocked && pos == start;
            if pos < trunk_sites {
                let layer = &self.trunk[pos];
                apply_layer::<FMA, TILE>(
                    &s.active,
                    &s.offsets,
                    layer,
                    &mut s.next,
                    first,
                    &mut s.cursor,
                    &mut s.ends,
                );
            } else {
                for (o, &command) in commands.iter().enumerate() {
                    let layer = &self.heads[command].hidden[pos - trunk_sites];
                    let offsets = &s.offsets[o * copies..=(o + 1) * copies];
                    let next = &mut s.next[o * copies * n_out..(o + 1) * copies * n_out];
                    apply_layer::<FMA, TILE>(
                        &s.active,
                        offsets,
                        layer,
                        next,
                        first,
                        &mut s.cursor,
                        &mut s.ends,
                    );
                }
            }
            relu(&mut s.next);
            std::mem::swap(&mut s.h, &mut s.next);
            width = n_out;
            pos += 1;
            if pos == total {
                break;
            }
            // The next layer's lists, under this layer's mask.
            let words = width.div_ceil(64);
            s.h_nonzero.clear();
            for row in s.h.chunks_exact(width) {
                nonzero_bits(row, &mut s.h_nonzero);
            }
            s.active.resize(rows * width + 8, (0, 0.0));
            s.offsets.clear();
            s.offsets.push(0);
            for r in 0..rows {
                let mask = Some((masks, site0 + pos - 1, row0 + r));
                let at = s.offsets[r];
                let count = list_active::<FMA>(
                    &s.h[r * width..(r + 1) * width],
                    &s.h_nonzero[r * words..(r + 1) * words],
                    mask,
                    &mut s.active[at..],
                );
                s.offsets.push(at + count);
            }
        }
        let site = site0 + total - 1;
        for (o, &command) in commands.iter().enumerate() {
            for r in 0..copies {
                let row = o * copies + r;
                self.masked_output::<FMA>(
                    command,
                    &s.h[row * width..(row + 1) * width],
                    Some((masks, site, row0 + row)),
                    &mut s.masked,
                    &mut out[row * self.actions..][..self.actions],
                );
            }
        }
    }

    /// The output layer of `command`'s head on one row under its mask; on
    /// AVX2 the masked row stays in registers (the same sums).
    #[inline(always)]
    fn masked_output<const FMA: bool>(
        &self,
        command: usize,
        values: &[f32],
        mask: RowMask,
        masked: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        let mask = row_mask(mask);
        #[cfg(target_arch = "x86_64")]
        if let Some((kept, scale)) = mask.filter(|_| FMA) {
            let head = &self.heads[command];
            // SAFETY: `FMA` is true only in the passes entered after runtime
            // detection of AVX2 and FMA.
            unsafe { avx2::masked_dots(values, kept, scale, &head.out_t, &head.out_b, out) };
            return;
        }
        apply_mask(values, mask, masked);
        self.output_row::<FMA>(command, masked, out);
    }

    /// The output layer of `command`'s head on one dense, masked row.
    #[inline(always)]
    fn output_row<const FMA: bool>(&self, command: usize, masked: &[f32], out: &mut [f32]) {
        let head = &self.heads[command];
        let n_in = head.n_in;
        for (k, o) in out.iter_mut().take(self.actions).enumerate() {
            *o = head.out_b[k] + dot::<FMA>(masked, &head.out_t[k * n_in..(k + 1) * n_in]);
        }
    }
}

/// The mask of one row at one site: `(masks, site, row)`; `None` keeps everything.
type RowMask<'a> = Option<(&'a Masks, usize, usize)>;

/// A row's kept bits and scale (`None`: the site keeps everything).
#[inline(always)]
fn row_mask(mask: RowMask<'_>) -> Option<(&[u64], f32)> {
    mask.and_then(|(m, site, row)| m.kept(site, row).map(|k| (k, m.scale(site))))
}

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
/// (at least `values.len() + 8` long: the AVX2 list stores 8 entries at a
/// time) and returns how many there are.
#[inline(always)]
fn list_active<const FMA: bool>(
    values: &[f32],
    nonzero: &[u64],
    mask: RowMask,
    active: &mut [(u32, f32)],
) -> usize {
    let (kept, scale) = match row_mask(mask) {
        Some((kept, scale)) => (Some(kept), scale),
        None => (None, 1.0),
    };
    match () {
        // SAFETY: `FMA` is true only in the passes entered after runtime
        // detection of AVX2 and FMA; the pairs' layout is checked.
        #[cfg(target_arch = "x86_64")]
        () if FMA && avx2::PAIR_IS_UNIT_THEN_VALUE => unsafe {
            avx2::list_active(values, nonzero, kept, scale, active)
        },
        () => list_active_portable(values, nonzero, kept, scale, active),
    }
}

/// [`list_active`] one set bit at a time.
#[inline(always)]
fn list_active_portable(
    values: &[f32],
    nonzero: &[u64],
    kept: Option<&[u64]>,
    scale: f32,
    active: &mut [(u32, f32)],
) -> usize {
    // A local count (not `Vec::push`) keeps the length in a register.
    let mut count = 0;
    for (w, &nz) in nonzero.iter().enumerate() {
        let mut bits = kept.map_or(nz, |k| nz & k[w]);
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
fn apply_mask(values: &[f32], mask: Option<(&[u64], f32)>, masked: &mut Vec<f32>) {
    masked.clear();
    match mask {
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
pub(super) fn fmadd<const FMA: bool>(a: f32, b: f32, acc: f32) -> f32 {
    if FMA {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

#[inline(always)]
pub(super) fn relu(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

#[inline(always)]
pub(super) fn axpy<const FMA: bool>(acc: &mut [f32], a: f32, w: &[f32]) {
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
    let mut first = 0;
    #[cfg(target_arch = "x86_64")]
    if FMA && TILE == 32 {
        first = sparse_block_pairs_avx2(active, offsets, layer, out);
    }
    for k in first..layer.num_blocks() {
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
            accumulate_pair::<FMA, TILE>(&mut acc_a, &mut acc_b, a, b, weights);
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

/// [`sparse_layer`]'s full 32-wide blocks on AVX2 + FMA, two at a time and
/// one row at a time: 64 accumulators per row take one broadcast per input
/// for eight multiply-adds, where two rows of one block take two. Returns
/// the first block it left to [`sparse_layer`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn sparse_block_pairs_avx2(
    active: &[(u32, f32)],
    offsets: &[usize],
    layer: &Dense,
    out: &mut [f32],
) -> usize {
    let rows = offsets.len() - 1;
    block_pairs_avx2(layer, out, rows, true, |r| {
        &active[offsets[r]..offsets[r + 1]]
    })
}

/// Full blocks of `layer` two at a time, one row at a time: row `r` of
/// `out` (outputs `64p .. 64p + 64` for every pair `p`) starts from the bias
/// when `fresh`, else from its value, and adds the inputs of `list(r)`.
/// Returns the first block it left to the caller.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn block_pairs_avx2<'a>(
    layer: &Dense,
    out: &mut [f32],
    rows: usize,
    fresh: bool,
    list: impl Fn(usize) -> &'a [(u32, f32)],
) -> usize {
    debug_assert_eq!(layer.tile, 32);
    let n = layer.n_out;
    let pairs = n / 64;
    for p in 0..pairs {
        let (start, blocks) = (64 * p, block_pair(layer, p));
        let bias = &layer.b[start..start + 64];
        for (r, o) in out.chunks_exact_mut(n).take(rows).enumerate() {
            if let Some(acc) = o[start..].first_chunk_mut::<64>() {
                if fresh {
                    acc.copy_from_slice(bias);
                }
                // SAFETY: callers run only in the passes entered after
                // runtime detection of AVX2 and FMA (`FMA` true, `TILE` 32).
                unsafe { avx2::accumulate_64(acc, list(r), blocks) };
            }
        }
    }
    2 * pairs
}

/// Full blocks `2p` and `2p + 1` of `layer`, back to back, as
/// [`avx2::accumulate_64`] reads them (outputs `64p .. 64p + 64`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn block_pair(layer: &Dense, p: usize) -> &[[f32; 32]] {
    let all: &[f32] = bytemuck::cast_slice(&layer.blocks);
    all[64 * p * layer.n_in..64 * (p + 1) * layer.n_in]
        .as_chunks::<32>()
        .0
}

/// [`sparse_layer`], or for a `blocked` layer wider than one block of input
/// rows, [`sparse_layer_blocked`] (the same sums, another loop order).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn apply_layer<const FMA: bool, const TILE: usize>(
    active: &[(u32, f32)],
    offsets: &[usize],
    layer: &Dense,
    out: &mut [f32],
    blocked: bool,
    cursor: &mut Vec<usize>,
    ends: &mut Vec<usize>,
) {
    if blocked && layer.n_in > input_chunk(TILE) {
        sparse_layer_blocked::<FMA, TILE>(active, offsets, layer, out, cursor, ends);
    } else {
        sparse_layer::<FMA, TILE>(active, offsets, layer, out);
    }
}

/// Input rows per chunk of [`sparse_layer_blocked`]: 16 KiB of a `tile`-wide block.
const fn input_chunk(tile: usize) -> usize {
    4096 / tile
}

/// [`sparse_layer`] for a layer too large for the cache (a camera network's
/// first dense layer reads 6,000+ inputs): the inputs in chunks of
/// [`input_chunk`] rows, and within a chunk block by block, every row before
/// the next block, so each chunk of a block is read from memory once per
/// call and then from L1 by every row. On AVX2 + FMA full blocks go two at
/// a time (`avx2::accumulate_64`), in chunks of 64 rows: again 16 KiB of
/// weights per chunk. The accumulators go to `out` between
/// chunks and come back unchanged, so every output is still the bias plus
/// its active inputs in ascending order, as in [`sparse_layer`].
#[inline(always)]
fn sparse_layer_blocked<const FMA: bool, const TILE: usize>(
    active: &[(u32, f32)],
    offsets: &[usize],
    layer: &Dense,
    out: &mut [f32],
    cursor: &mut Vec<usize>,
    ends: &mut Vec<usize>,
) {
    debug_assert_eq!(layer.tile, TILE);
    let n = layer.n_out;
    let rows = offsets.len() - 1;
    cursor.clear();
    cursor.extend_from_slice(&offsets[..rows]);
    ends.clear();
    ends.resize(rows, 0);
    // On AVX2 + FMA full blocks go in pairs: 64 outputs wide.
    let chunk = if FMA && TILE == 32 {
        input_chunk(64)
    } else {
        input_chunk(TILE)
    };
    let mut lo = 0;
    while lo < layer.n_in {
        let hi = (lo + chunk).min(layer.n_in);
        for r in 0..rows {
            // The lists are ascending and their inputs distinct, and the
            // entries from the cursor on are at least `lo`: so at most
            // `hi - lo` of them are below `hi`, found by a binary search.
            let list = &active[cursor[r]..offsets[r + 1]];
            let list = &list[..list.len().min(hi - lo)];
            ends[r] = cursor[r] + list.partition_point(|&(i, _)| (i as usize) < hi);
        }
        let fresh = lo == 0;
        let list = |r: usize| &active[cursor[r]..ends[r]];
        let mut first_block = 0;
        #[cfg(target_arch = "x86_64")]
        if FMA && TILE == 32 {
            // As `sparse_block_pairs_avx2` runs them: one broadcast per
            // input for eight multiply-adds.
            first_block = block_pairs_avx2(layer, out, rows, fresh, list);
        }
        for k in first_block..layer.num_blocks() {
            let (start, width, block) = layer.block(k);
            let bias = &layer.b[start..start + width];
            if width < TILE {
                for r in 0..rows {
                    let o = &mut out[r * n + start..r * n + start + width];
                    if fresh {
                        o.copy_from_slice(bias);
                    }
                    for &(i, a) in list(r) {
                        axpy::<FMA>(o, a, &block[i as usize * width..][..width]);
                    }
                }
                continue;
            }
            #[cfg(target_arch = "x86_64")]
            if FMA && TILE == 32 {
                let (weights, _) = block.as_chunks::<32>();
                let mut r = 0;
                while r < rows {
                    let pair = r + 1 < rows;
                    let mut acc = [[0.0f32; 32]; 2];
                    for (k, acc) in acc.iter_mut().enumerate().take(1 + usize::from(pair)) {
                        acc.copy_from_slice(if fresh {
                            bias
                        } else {
                            &out[(r + k) * n + start..][..32]
                        });
                    }
                    let b = if pair { list(r + 1) } else { &[] };
                    let [acc_a, acc_b] = &mut acc;
                    // SAFETY: `FMA` is true only in the passes entered after
                    // runtime detection of AVX2 and FMA (`forward_avx2`,
                    // `forward_avx512` and their camera counterparts).
                    unsafe { avx2::accumulate_pair_32(acc_a, acc_b, list(r), b, weights) };
                    for (k, acc) in acc.iter().enumerate().take(1 + usize::from(pair)) {
                        out[(r + k) * n + start..][..32].copy_from_slice(acc);
                    }
                    r += 2;
                }
                continue;
            }
            let (weights, _) = block.as_chunks::<TILE>();
            let mut r = 0;
            while r + 2 <= rows {
                let (a, b) = (list(r), list(r + 1));
                let mut acc_a = [0.0f32; TILE];
                let mut acc_b = [0.0f32; TILE];
                if fresh {
                    acc_a.copy_from_slice(bias);
                    acc_b.copy_from_slice(bias);
                } else {
                    acc_a.copy_from_slice(&out[r * n + start..][..TILE]);
                    acc_b.copy_from_slice(&out[(r + 1) * n + start..][..TILE]);
                }
                accumulate_pair::<FMA, TILE>(&mut acc_a, &mut acc_b, a, b, weights);
                out[r * n + start..][..TILE].copy_from_slice(&acc_a);
                out[(r + 1) * n + start..][..TILE].copy_from_slice(&acc_b);
                r += 2;
            }
            if r < rows {
                let mut acc = [0.0f32; TILE];
                if fresh {
                    acc.copy_from_slice(bias);
                } else {
                    acc.copy_from_slice(&out[r * n + start..][..TILE]);
                }
                accumulate::<FMA, TILE>(&mut acc, list(r), weights);
                out[r * n + start..][..TILE].copy_from_slice(&acc);
            }
        }
        cursor.copy_from_slice(ends);
        lo = hi;
    }
}

/// [`accumulate`] for two rows at once: their common prefix interleaved, so
/// that two independent FMA chains hide each other's latency, then each
/// row's rest. Every sum keeps its order (the bias, then the row's active
/// inputs in order).
#[inline(always)]
fn accumulate_pair<const FMA: bool, const TILE: usize>(
    acc_a: &mut [f32; TILE],
    acc_b: &mut [f32; TILE],
    a: &[(u32, f32)],
    b: &[(u32, f32)],
    weights: &[[f32; TILE]],
) {
    let common = a.len().min(b.len());
    for (&(ia, va), &(ib, vb)) in a[..common].iter().zip(&b[..common]) {
        let (wa, wb) = (&weights[ia as usize], &weights[ib as usize]);
        for j in 0..TILE {
            acc_a[j] = fmadd::<FMA>(va, wa[j], acc_a[j]);
            acc_b[j] = fmadd::<FMA>(vb, wb[j], acc_b[j]);
        }
    }
    accumulate::<FMA, TILE>(acc_a, &a[common..], weights);
    accumulate::<FMA, TILE>(acc_b, &b[common..], weights);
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
                let fast = FastMlp::with_simd(&policy.net(), simd).unwrap();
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

    /// Observations split over several passes give the bits each gives alone.
    #[test]
    fn passes_of_a_few_observations_equal_one_at_a_time() {
        let shape = InputShape {
            features: 16,
            image: None,
            actions: 2,
        };
        let policy =
            NetworkPolicy::init(NetworkConfig::default(), shape, ActionConfig::default(), 5)
                .unwrap();
        let fast = FastMlp::from_net(&policy.net()).unwrap();
        let m = 7;
        let xs: Vec<f32> = (0..m * 16).map(|i| (i as f32 * 0.37).sin()).collect();
        let commands: Vec<usize> = (0..m).map(|o| o % 4).collect();
        for copies in [1, 20, ROWS_PER_PASS + 6] {
            let masks = policy
                .plan()
                .draw(m * copies, &mut rng_from_seed(copies as u64));
            let mut scratch = FastScratch::default();
            let mut together = vec![0.0; m * copies * 2];
            fast.forward_many(
                &xs,
                &commands,
                copies,
                &masks,
                0,
                &mut together,
                &mut scratch,
            )
            .unwrap();
            for o in 0..m {
                let mut alone = vec![0.0; copies * 2];
                let x = &xs[o * 16..(o + 1) * 16];
                fast.forward(
                    x,
                    commands[o],
                    copies,
                    &masks,
                    o * copies,
                    &mut alone,
                    &mut scratch,
                )
                .unwrap();
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&together[o * copies * 2..(o + 1) * copies * 2]),
                    bits(&alone),
                    "observation {o}, {copies} copies"
                );
            }
            assert!(together.iter().any(|&v| v != 0.0));
        }
    }
}
