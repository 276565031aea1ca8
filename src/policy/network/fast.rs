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
//!   non-zero (with `p = 0.5` after a ReLU, about a quarter of them);
//! - only the observation's own head is evaluated.
//!
//! Inner loops are written so LLVM vectorises them and are compiled for
//! AVX-512 / AVX2+FMA where the CPU has them (chosen once, at construction).
//! Sums run in the same order on every call, so a seed gives the same samples
//! every time on a given machine; rounding may differ from burn's matmul in
//! the last bits (the test allows 1e-4).

use burn::tensor::backend::Backend;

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
    b: Vec<f32>,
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
    pre: Vec<f32>,
    h: Vec<f32>,
    next: Vec<f32>,
    active: Vec<(u32, f32)>,
}

fn tensor_vec<B: Backend, const D: usize>(t: burn::tensor::Tensor<B, D>) -> Result<Vec<f32>> {
    t.into_data()
        .convert::<f32>()
        .to_vec::<f32>()
        .map_err(|e| Error::Model {
            what: "FastMlp",
            reason: format!("reading weights: {e:?}"),
        })
}

fn dense<B: Backend>(l: &burn::nn::Linear<B>) -> Result<Dense> {
    let [n_in, n_out] = l.weight.val().dims();
    let w = tensor_vec(l.weight.val())?;
    let b = match &l.bias {
        Some(b) => tensor_vec(b.val())?,
        None => vec![0.0; n_out],
    };
    Ok(Dense { n_in, n_out, w, b })
}

impl FastMlp {
    /// Copies the weights of `net`, which must have no convolutions.
    pub fn from_net<B: Backend>(net: &BranchedNet<B>) -> Result<Self> {
        if !net.convs.is_empty() {
            return Err(Error::Model {
                what: "FastMlp",
                reason: "a camera network has no fast path".into(),
            });
        }
        let trunk = net.trunk.iter().map(dense).collect::<Result<Vec<_>>>()?;
        let heads = net
            .heads
            .iter()
            .map(|h| {
                let (last, hidden) = h.layers.split_last().ok_or_else(|| Error::Model {
                    what: "FastMlp",
                    reason: "a head without layers".into(),
                })?;
                let hidden = hidden.iter().map(dense).collect::<Result<Vec<_>>>()?;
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
            simd: Simd::detect(),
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
                self.forward_impl::<false, 32>(x, command, copies, masks, row0, out, scratch)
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
        // 32 zmm registers: 128 accumulators (8 independent FMA chains) fit.
        self.forward_impl::<true, 128>(x, command, copies, masks, row0, out, scratch)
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
        // 16 ymm registers: 64 accumulators leave room for the operands.
        self.forward_impl::<true, 64>(x, command, copies, masks, row0, out, scratch)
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
        // Rows of width `width` in `s.h`, one per copy.
        let mut width;
        match self.trunk.first() {
            None => {
                width = x.len();
                s.h.clear();
                for _ in 0..copies {
                    s.h.extend_from_slice(x);
                }
            }
            Some(first) => {
                // Layer 0 is the same for every copy: compute it once.
                s.pre.clear();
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
                width = first.n_out;
                s.h.clear();
                for r in 0..copies {
                    match masks.row(0, row0 + r) {
                        None => s.h.extend_from_slice(&s.pre),
                        Some(m) => s.h.extend(s.pre.iter().zip(m).map(|(a, b)| a * b)),
                    }
                }
            }
        }
        let later = self.trunk.iter().enumerate().skip(1);
        let hidden = head
            .hidden
            .iter()
            .enumerate()
            .map(|(i, d)| (trunk_sites + i, d));
        for (site, layer) in later.chain(hidden) {
            s.next.resize(copies * layer.n_out, 0.0);
            for r in 0..copies {
                let input = &s.h[r * width..(r + 1) * width];
                let output = &mut s.next[r * layer.n_out..(r + 1) * layer.n_out];
                sparse_layer::<FMA, TILE>(input, layer, output, &mut s.active);
                relu(output);
                if let Some(m) = masks.row(site, row0 + r) {
                    for (o, &k) in output.iter_mut().zip(m) {
                        *o *= k;
                    }
                }
            }
            std::mem::swap(&mut s.h, &mut s.next);
            width = layer.n_out;
        }
        let n_in = head.n_in;
        for r in 0..copies {
            let input = &s.h[r * width..(r + 1) * width];
            for k in 0..self.actions {
                out[r * self.actions + k] =
                    head.out_b[k] + dot::<FMA>(input, &head.out_t[k * n_in..(k + 1) * n_in]);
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

/// `out = b + Σ_{i: input_i ≠ 0} input_i · W_i`. For each tile of `TILE`
/// outputs the accumulators stay in registers while every active input is
/// added, so `out` is written once.
#[inline(always)]
fn sparse_layer<const FMA: bool, const TILE: usize>(
    input: &[f32],
    layer: &Dense,
    out: &mut [f32],
    active: &mut Vec<(u32, f32)>,
) {
    // Branch-free compaction of the non-zero inputs.
    active.resize(input.len(), (0, 0.0));
    let mut k = 0;
    for (i, &v) in input.iter().enumerate() {
        active[k] = (i as u32, v);
        k += usize::from(v != 0.0);
    }
    active.truncate(k);
    let n = layer.n_out;
    let mut t = 0;
    while t + TILE <= n {
        let mut acc = [0.0f32; TILE];
        acc.copy_from_slice(&layer.b[t..t + TILE]);
        for &(i, a) in active.iter() {
            let w = &layer.w[i as usize * n + t..][..TILE];
            for (o, &wi) in acc.iter_mut().zip(w) {
                *o = fmadd::<FMA>(a, wi, *o);
            }
        }
        out[t..t + TILE].copy_from_slice(&acc);
        t += TILE;
    }
    if t < n {
        let tail = &mut out[t..n];
        tail.copy_from_slice(&layer.b[t..n]);
        for &(i, a) in active.iter() {
            axpy::<FMA>(tail, a, &layer.w[i as usize * n + t..(i as usize + 1) * n]);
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
