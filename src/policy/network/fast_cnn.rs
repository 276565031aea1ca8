//! The MC-Dropout sampling pass of a camera (CNN-trunk) [`BranchedNet`], on
//! matrix products instead of burn's direct convolution.
//!
//! burn's ndarray backend convolves directly, one output at a time: 20
//! samples of the default camera network took about 18 ms there. This path
//! copies the trained weights once and runs every convolution as one matrix
//! product over patches (im2col), all samples side by side, with ndarray's
//! `dot` (matrixmultiply's sgemm). The first convolution precedes any dropout
//! and runs once per observation; only the observation's own head runs.
//! Activations stay in burn's channel-major order, so a unit's mask bit and
//! the flattening into the fully connected trunk are burn's. Results equal
//! burn's pass on the same masks up to float rounding
//! (`tests/it/nn_fast_path.rs`).

use burn::tensor::backend::Backend;
use ndarray::{s, Array2, ArrayView2, Axis};

use super::weights::{bias_values, linear_values, tensor_values};
use super::{BranchedNet, Masks};
use crate::error::check_len;
use crate::{Error, Result};

/// The sampling forward pass of a camera [`BranchedNet`].
#[derive(Debug, Clone, PartialEq)]
pub struct FastCnn {
    image: [usize; 3],
    features: usize,
    actions: usize,
    convs: Vec<Conv>,
    trunk: Vec<Linear>,
    heads: Vec<Vec<Linear>>,
}

#[derive(Debug, Clone, PartialEq)]
struct Conv {
    /// `[out, in · k · k]`, burn's `[out, in, kh, kw]` flattened.
    w: Array2<f32>,
    b: Vec<f32>,
    kernel: usize,
    stride: usize,
    /// `[channels, height, width]` of the input and of the output.
    input: [usize; 3],
    output: [usize; 3],
}

#[derive(Debug, Clone, PartialEq)]
struct Linear {
    /// `[in, out]` (burn's layout).
    w: Array2<f32>,
    b: Vec<f32>,
}

fn shape_error(e: ndarray::ShapeError) -> Error {
    Error::Model {
        what: "FastCnn",
        reason: format!("weight shape: {e}"),
    }
}

fn linear<B: Backend>(l: &burn::nn::Linear<B>) -> Result<Linear> {
    let ([n_in, n_out], w, b) = linear_values("FastCnn", l)?;
    let w = Array2::from_shape_vec((n_in, n_out), w).map_err(shape_error)?;
    Ok(Linear { w, b })
}

impl FastCnn {
    /// Copies the weights of `net` for `[channels, height, width]` images
    /// and `features` extra inputs; `net` must have convolutions.
    pub fn from_net<B: Backend>(
        net: &BranchedNet<B>,
        image: [usize; 3],
        features: usize,
    ) -> Result<Self> {
        if net.convs.is_empty() {
            return Err(Error::Model {
                what: "FastCnn",
                reason: "a network without convolutions (use FastMlp)".into(),
            });
        }
        let mut input = image;
        let mut convs = Vec::with_capacity(net.convs.len());
        for conv in &net.convs {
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
            let w = Array2::from_shape_vec((out, c_in * kh * kw), w).map_err(shape_error)?;
            let b = bias_values("FastCnn", &conv.bias, out)?;
            let output = [
                out,
                (input[1] - kh) / stride + 1,
                (input[2] - kw) / stride + 1,
            ];
            convs.push(Conv {
                w,
                b,
                kernel: kh,
                stride,
                input,
                output,
            });
            input = output;
        }
        let trunk = net.trunk.iter().map(linear).collect::<Result<Vec<_>>>()?;
        let heads = net
            .heads
            .iter()
            .map(|h| h.layers.iter().map(linear).collect::<Result<Vec<_>>>())
            .collect::<Result<Vec<_>>>()?;
        let actions = heads
            .first()
            .and_then(|h| h.last())
            .map(|l| l.b.len())
            .ok_or_else(|| Error::Model {
                what: "FastCnn",
                reason: "a network without heads".into(),
            })?;
        Ok(FastCnn {
            image,
            features,
            actions,
            convs,
            trunk,
            heads,
        })
    }

    /// Number of dropout sites the masks must have.
    pub fn sites(&self) -> usize {
        self.convs.len() + self.trunk.len() + self.heads.first().map_or(0, |h| h.len() - 1)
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
        let [c, h, w] = self.image;
        check_len(|| "FastCnn image".into(), c * h * w, pixels.len())?;
        check_len(|| "FastCnn features".into(), self.features, features.len())?;
        check_len(
            || "FastCnn output buffer".into(),
            copies * self.actions,
            out.len(),
        )?;
        check_len(|| "FastCnn mask sites".into(), self.sites(), masks.len())?;
        let head = self
            .heads
            .get(command)
            .ok_or_else(|| Error::invalid("command", command, "has no head"))?;
        let widths = self
            .convs
            .iter()
            .map(|c| c.output.iter().product())
            .chain(self.trunk.iter().map(|l| l.b.len()))
            .chain(head.iter().rev().skip(1).rev().map(|l| l.b.len()));
        for (site, width) in widths.enumerate() {
            check_len(
                || format!("FastCnn mask width at site {site}"),
                width,
                masks.width(site),
            )?;
        }
        if row0 + copies > masks.rows() {
            return Err(Error::DimensionMismatch {
                what: "FastCnn mask rows".into(),
                expected: row0 + copies,
                got: masks.rows(),
            });
        }
        // Maps of every copy side by side: `[channels, copies · positions]`.
        let first = &self.convs[0];
        let shared = first.apply(
            ArrayView2::from_shape((c, h * w), pixels).map_err(shape_error)?,
            1,
        )?;
        let mut maps = Array2::zeros((shared.nrows(), copies * shared.ncols()));
        for r in 0..copies {
            maps.slice_mut(s![.., r * shared.ncols()..(r + 1) * shared.ncols()])
                .assign(&shared);
        }
        for (site, conv) in self.convs.iter().enumerate() {
            if site > 0 {
                maps = conv.apply(maps.view(), copies)?;
            }
            let [_, oh, ow] = conv.output;
            mask_maps(&mut maps, oh * ow, masks, site, row0);
        }
        // Flatten channel-major per copy (burn's `flatten(1, 3)`), then the features.
        let [oc, oh, ow] = self.convs[self.convs.len() - 1].output;
        let positions = oh * ow;
        let mut x = Array2::zeros((copies, oc * positions + self.features));
        for r in 0..copies {
            let mut row = x.row_mut(r);
            for ch in 0..oc {
                row.slice_mut(s![ch * positions..(ch + 1) * positions])
                    .assign(&maps.slice(s![ch, r * positions..(r + 1) * positions]));
            }
            for (slot, &f) in row.iter_mut().skip(oc * positions).zip(features) {
                *slot = f;
            }
        }
        let mut site = self.convs.len();
        for layer in &self.trunk {
            x = layer.apply(x.view(), true);
            mask_rows(&mut x, masks, site, row0);
            site += 1;
        }
        let (last, hidden) = head.split_last().ok_or_else(|| Error::Model {
            what: "FastCnn",
            reason: "a head without layers".into(),
        })?;
        for layer in hidden {
            x = layer.apply(x.view(), true);
            mask_rows(&mut x, masks, site, row0);
            site += 1;
        }
        let y = last.apply(x.view(), false);
        for (o, v) in out.iter_mut().zip(y.iter()) {
            *o = *v;
        }
        Ok(())
    }
}

impl Conv {
    /// ReLU of the convolution of `copies` inputs laid side by side
    /// (`[in_channels, copies · in_positions]`), as `[out, copies · out_positions]`.
    fn apply(&self, input: ArrayView2<f32>, copies: usize) -> Result<Array2<f32>> {
        let [c_in, ih, iw] = self.input;
        let [_, oh, ow] = self.output;
        let (k, stride) = (self.kernel, self.stride);
        let (in_positions, out_positions) = (ih * iw, oh * ow);
        // Patches as columns: row (ci, ky, kx), column (copy, oy, ox).
        let columns = copies * out_positions;
        let mut patches = vec![0.0f32; c_in * k * k * columns];
        let input = input.as_standard_layout();
        let input = input.as_slice().unwrap_or_default();
        let in_row = copies * in_positions;
        for ci in 0..c_in {
            let channel = &input[ci * in_row..(ci + 1) * in_row];
            for ky in 0..k {
                for kx in 0..k {
                    let row = (ci * k + ky) * k + kx;
                    let row = &mut patches[row * columns..(row + 1) * columns];
                    for (r, out) in row.chunks_exact_mut(out_positions).enumerate() {
                        let map = &channel[r * in_positions..(r + 1) * in_positions];
                        for (oy, line) in out.chunks_exact_mut(ow).enumerate() {
                            let src = &map[(oy * stride + ky) * iw + kx..];
                            for (ox, v) in line.iter_mut().enumerate() {
                                *v = src[ox * stride];
                            }
                        }
                    }
                }
            }
        }
        let patches =
            Array2::from_shape_vec((c_in * k * k, columns), patches).map_err(shape_error)?;
        let mut z = self.w.dot(&patches);
        for (mut row, &b) in z.axis_iter_mut(Axis(0)).zip(&self.b) {
            row.mapv_inplace(|v| (v + b).max(0.0));
        }
        Ok(z)
    }
}

impl Linear {
    /// `x · W + b`, with ReLU when `relu`.
    fn apply(&self, x: ArrayView2<f32>, relu: bool) -> Array2<f32> {
        let mut z = x.dot(&self.w);
        for mut row in z.axis_iter_mut(Axis(0)) {
            for (v, &b) in row.iter_mut().zip(&self.b) {
                *v = if relu { (*v + b).max(0.0) } else { *v + b };
            }
        }
        z
    }
}

/// Applies `site`'s masks to maps `[channels, copies · positions]`: unit
/// `channel · positions + p` of row `row0 + r` for column `r · positions + p`.
fn mask_maps(maps: &mut Array2<f32>, positions: usize, masks: &Masks, site: usize, row0: usize) {
    if !masks.is_active(site) {
        return;
    }
    let scale = masks.scale(site);
    let copies = maps.ncols() / positions;
    for (ch, mut row) in maps.axis_iter_mut(Axis(0)).enumerate() {
        let Some(row) = row.as_slice_mut() else {
            continue;
        };
        for (r, segment) in row.chunks_exact_mut(positions).take(copies).enumerate() {
            if let Some(bits) = masks.kept(site, row0 + r) {
                apply_bits(segment, bits, ch * positions, scale);
            }
        }
    }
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

/// Applies `site`'s masks to rows `[copies, width]`.
fn mask_rows(x: &mut Array2<f32>, masks: &Masks, site: usize, row0: usize) {
    if !masks.is_active(site) {
        return;
    }
    let scale = masks.scale(site);
    for (r, mut row) in x.axis_iter_mut(Axis(0)).enumerate() {
        if let (Some(bits), Some(row)) = (masks.kept(site, row0 + r), row.as_slice_mut()) {
            apply_bits(row, bits, 0, scale);
        }
    }
}
