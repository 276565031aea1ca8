//! Behaviour-cloning steps of a [`BranchedNet`] on hand-written f32 passes:
//! forward, backward and Adam, with every matrix product on
//! [`sgemm`](super::gemm::sgemm).
//!
//! burn's ndarray backend convolves directly, one output at a time, and its
//! autodiff graph allocates every intermediate: a batch of 64 frames of the
//! default camera network took about 0.7 s there. This path keeps the
//! weights, their gradients and Adam's moments as plain `f32` arrays (burn's
//! layouts), runs each convolution per frame as one product of the weights
//! with the frame's patches (im2col) and its backward pass as two more, and
//! writes the weights back into the burn module when training ends, so burn
//! stays the model definition, the record format and the GPU route.
//!
//! It computes what [`BranchedNet::forward`] and burn's `Adam` compute, with
//! the same masks, the same head selection (a head no frame of the batch
//! uses gets no gradient, so its Adam state does not advance) and the same
//! update rule; `tests` below pin loss, gradients and a few Adam steps to
//! burn's within 1e-5. Everything runs on the calling thread in a fixed
//! order: the same seed gives the same weights.

use burn::module::Param;
use burn::tensor::backend::Backend;
use burn::tensor::TensorData;

use super::fast_cnn::apply_bits;
use super::gemm::{sgemm, View};
use super::weights::{bias_values, tensor_values};
use super::{BranchedNet, InputShape, Loss, Masks};
use crate::error::check_len;
use crate::{Error, Result};

/// burn's Adam defaults (`AdamConfig::new()`): β₁ 0.9, β₂ 0.999, ε 1e-5.
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
const EPSILON: f32 = 1e-5;

/// One parameter tensor with its gradient and Adam state.
#[derive(Debug, Clone, PartialEq)]
struct Tensor {
    value: Vec<f32>,
    grad: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    /// Adam steps taken (burn keeps one counter per parameter).
    time: i32,
}

impl Tensor {
    fn new(value: Vec<f32>) -> Self {
        let n = value.len();
        Tensor {
            value,
            grad: vec![0.0; n],
            m: vec![0.0; n],
            v: vec![0.0; n],
            time: 0,
        }
    }

    /// burn's `Adam::step` + `AdaptiveMomentum::transform`, element-wise in
    /// the same order of operations (zero moments make the first step burn's
    /// `grad · (1 − β)` exactly).
    fn adam(&mut self, lr: f32) {
        self.time += 1;
        let c1 = 1f32 - BETA_1.powi(self.time);
        let c2 = 1f32 - BETA_2.powi(self.time);
        let (f1, f2) = (1.0 - BETA_1, 1.0 - BETA_2);
        for (((p, &g), m), v) in self
            .value
            .iter_mut()
            .zip(&self.grad)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            *m = *m * BETA_1 + g * f1;
            *v = *v * BETA_2 + (g * g) * f2;
            let update = (*m / c1) / ((*v / c2).sqrt() + EPSILON);
            *p -= update * lr;
        }
    }
}

/// A convolution: weights `[out, in · k · k]` (burn's `[out, in, kh, kw]`).
#[derive(Debug, Clone, PartialEq)]
struct Conv {
    w: Tensor,
    b: Tensor,
    kernel: usize,
    stride: usize,
    input: [usize; 3],
    output: [usize; 3],
}

/// A linear layer: weights `[in, out]` (burn's layout).
#[derive(Debug, Clone, PartialEq)]
struct Dense {
    w: Tensor,
    b: Tensor,
    n_in: usize,
    n_out: usize,
}

/// A mini-batch of `n` normalised frames.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Batch<'a> {
    /// `[n, channels · height · width]` in [0, 1] (empty without a camera).
    pub pixels: &'a [f32],
    /// `[n, features]`.
    pub features: &'a [f32],
    /// `[n, actions]` targets.
    pub labels: &'a [f32],
    /// The command of each frame.
    pub commands: &'a [usize],
}

/// Activations kept for the backward pass, reused between batches.
#[derive(Debug, Clone, Default, PartialEq)]
struct Workspace {
    /// Post-ReLU, post-mask output of each convolution, `[n, c · h · w]`.
    conv: Vec<Vec<f32>>,
    /// Input of each trunk layer, then the trunk's output, `[n, width]`.
    trunk: Vec<Vec<f32>>,
    /// Per head: its rows, then its layers' inputs and its output.
    head_rows: Vec<Vec<usize>>,
    head: Vec<Vec<Vec<f32>>>,
    pred: Vec<f32>,
    /// Per convolution: one frame's patches.
    patches: Vec<Vec<f32>>,
    patches_t: Vec<f32>,
    d_patches: Vec<f32>,
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
    grad_trunk_out: Vec<f32>,
}

/// Hand-written forward, backward and Adam for a [`BranchedNet`] on the CPU.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FastTrainer {
    pixels: usize,
    features: usize,
    actions: usize,
    convs: Vec<Conv>,
    trunk: Vec<Dense>,
    heads: Vec<Vec<Dense>>,
    ws: Workspace,
}

fn model_error(reason: impl Into<String>) -> Error {
    Error::Model {
        what: "FastTrainer",
        reason: reason.into(),
    }
}

fn dense<B: Backend>(l: &burn::nn::Linear<B>) -> Result<Dense> {
    let [n_in, n_out] = l.weight.val().dims();
    Ok(Dense {
        w: Tensor::new(tensor_values("FastTrainer", l.weight.val())?),
        b: Tensor::new(bias_values("FastTrainer", &l.bias, n_out)?),
        n_in,
        n_out,
    })
}

impl FastTrainer {
    /// Copies the parameters of `net` (fresh Adam state).
    pub(crate) fn from_net<B: Backend>(net: &BranchedNet<B>, shape: &InputShape) -> Result<Self> {
        let mut convs = Vec::with_capacity(net.convs.len());
        let mut pixels = 0;
        if !net.convs.is_empty() {
            let image = shape
                .image
                .ok_or_else(|| model_error("a camera network needs observations with an image"))?;
            pixels = image.iter().product();
            let mut input = image;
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
                    return Err(model_error(
                        "only square, undilated, ungrouped, unpadded convolutions",
                    ));
                }
                let output = [
                    out,
                    (input[1] - kh) / stride + 1,
                    (input[2] - kw) / stride + 1,
                ];
                convs.push(Conv {
                    w: Tensor::new(tensor_values("FastTrainer", conv.weight.val())?),
                    b: Tensor::new(bias_values("FastTrainer", &conv.bias, out)?),
                    kernel: kh,
                    stride,
                    input,
                    output,
                });
                input = output;
            }
        }
        let trunk = net.trunk.iter().map(dense).collect::<Result<Vec<_>>>()?;
        let heads = net
            .heads
            .iter()
            .map(|h| h.layers.iter().map(dense).collect::<Result<Vec<_>>>())
            .collect::<Result<Vec<_>>>()?;
        if heads.iter().any(Vec::is_empty) || heads.is_empty() {
            return Err(model_error("every head needs an output layer"));
        }
        let trainer = FastTrainer {
            pixels,
            features: shape.features,
            actions: shape.actions,
            convs,
            trunk,
            heads,
            ws: Workspace::default(),
        };
        trainer.check_chain()?;
        Ok(trainer)
    }

    /// Widths must chain from the flattened maps and features to the heads.
    fn check_chain(&self) -> Result<()> {
        let flat = self.convs.last().map_or(0, |c| c.output.iter().product());
        let mut width = flat + self.features;
        for (i, l) in self.trunk.iter().enumerate() {
            check_len(
                || format!("FastTrainer trunk layer {i} input"),
                width,
                l.n_in,
            )?;
            width = l.n_out;
        }
        for head in &self.heads {
            let mut w = width;
            for l in head {
                check_len(|| "FastTrainer head layer input".into(), w, l.n_in)?;
                w = l.n_out;
            }
            check_len(|| "FastTrainer head output".into(), self.actions, w)?;
        }
        Ok(())
    }

    /// `net` with this trainer's parameter values (other fields kept).
    pub(crate) fn write_into<B: Backend>(
        &self,
        mut net: BranchedNet<B>,
        device: &B::Device,
    ) -> BranchedNet<B> {
        fn param<B: Backend, const D: usize>(
            values: &[f32],
            dims: [usize; D],
            device: &B::Device,
        ) -> Param<burn::tensor::Tensor<B, D>> {
            Param::from_data(TensorData::new(values.to_vec(), dims), device)
        }
        fn write_dense<B: Backend>(l: &mut burn::nn::Linear<B>, d: &Dense, device: &B::Device) {
            l.weight = param(&d.w.value, [d.n_in, d.n_out], device);
            l.bias = Some(param(&d.b.value, [d.n_out], device));
        }
        for (conv, c) in net.convs.iter_mut().zip(&self.convs) {
            let dims = conv.weight.val().dims();
            conv.weight = param(&c.w.value, dims, device);
            conv.bias = Some(param(&c.b.value, [c.output[0]], device));
        }
        for (l, d) in net.trunk.iter_mut().zip(&self.trunk) {
            write_dense(l, d, device);
        }
        for (head, h) in net.heads.iter_mut().zip(&self.heads) {
            for (l, d) in head.layers.iter_mut().zip(h) {
                write_dense(l, d, device);
            }
        }
        net
    }

    /// Number of dropout sites the masks must have.
    fn sites(&self) -> usize {
        self.convs.len() + self.trunk.len() + self.heads[0].len() - 1
    }

    fn check(&self, batch: &Batch<'_>, masks: &Masks) -> Result<usize> {
        let n = batch.commands.len();
        check_len(
            || "FastTrainer pixels".into(),
            n * self.pixels,
            batch.pixels.len(),
        )?;
        check_len(
            || "FastTrainer features".into(),
            n * self.features,
            batch.features.len(),
        )?;
        check_len(
            || "FastTrainer labels".into(),
            n * self.actions,
            batch.labels.len(),
        )?;
        check_len(
            || "FastTrainer mask sites".into(),
            self.sites(),
            masks.len(),
        )?;
        check_len(|| "FastTrainer mask rows".into(), n, masks.rows())?;
        if let Some(&c) = batch.commands.iter().find(|&&c| c >= self.heads.len()) {
            return Err(Error::invalid("command", c, "has no head"));
        }
        let widths = self
            .convs
            .iter()
            .map(|c| c.output.iter().product())
            .chain(self.trunk.iter().map(|l| l.n_out))
            .chain(self.heads[0].iter().rev().skip(1).rev().map(|l| l.n_out));
        for (site, width) in widths.enumerate() {
            check_len(
                || format!("FastTrainer mask width at site {site}"),
                width,
                masks.width(site),
            )?;
        }
        if n == 0 {
            return Err(Error::Internal {
                what: "FastTrainer",
                reason: "an empty batch".into(),
            });
        }
        Ok(n)
    }

    /// The batch's loss with these masks, keeping what backward needs.
    fn forward(&mut self, batch: &Batch<'_>, masks: &Masks, loss: Loss) -> Result<f64> {
        let n = self.check(batch, masks)?;
        let FastTrainer {
            convs,
            trunk,
            heads,
            ws,
            features,
            actions,
            ..
        } = self;
        let (features, actions) = (*features, *actions);
        ws.conv.resize_with(convs.len(), Vec::new);
        ws.patches.resize_with(convs.len(), Vec::new);
        for (site, conv) in convs.iter().enumerate() {
            let (before, rest) = ws.conv.split_at_mut(site);
            let input = if site == 0 {
                batch.pixels
            } else {
                &before[site - 1]
            };
            conv.forward(input, n, &mut rest[0], &mut ws.patches[site]);
            mask_rows(&mut rest[0], n, masks, site, None);
        }
        // The trunk's input: flattened maps (channel-major) then the features.
        let flat = convs.last().map_or(0, |c| c.output.iter().product());
        ws.trunk.resize_with(trunk.len() + 1, Vec::new);
        let x0 = &mut ws.trunk[0];
        x0.clear();
        for r in 0..n {
            if let Some(maps) = ws.conv.last() {
                x0.extend_from_slice(&maps[r * flat..(r + 1) * flat]);
            }
            x0.extend_from_slice(&batch.features[r * features..(r + 1) * features]);
        }
        let mut site = convs.len();
        for (j, layer) in trunk.iter().enumerate() {
            let (before, rest) = ws.trunk.split_at_mut(j + 1);
            layer.forward(&before[j], n, &mut rest[0], true);
            mask_rows(&mut rest[0], n, masks, site, None);
            site += 1;
        }
        let trunk_out = &ws.trunk[trunk.len()];
        let width = trunk.last().map_or(flat + features, |l| l.n_out);
        ws.pred.clear();
        ws.pred.resize(n * actions, 0.0);
        ws.head_rows.resize_with(heads.len(), Vec::new);
        ws.head.resize_with(heads.len(), Vec::new);
        for (k, head) in heads.iter().enumerate() {
            let rows = &mut ws.head_rows[k];
            rows.clear();
            rows.extend((0..n).filter(|&r| batch.commands[r] == k));
            if rows.is_empty() {
                continue;
            }
            let acts = &mut ws.head[k];
            acts.resize_with(head.len() + 1, Vec::new);
            let x = &mut acts[0];
            x.clear();
            for &r in rows.iter() {
                x.extend_from_slice(&trunk_out[r * width..(r + 1) * width]);
            }
            let last = head.len() - 1;
            for (i, layer) in head.iter().enumerate() {
                let (before, rest) = acts.split_at_mut(i + 1);
                layer.forward(&before[i], rows.len(), &mut rest[0], i < last);
                if i < last {
                    mask_rows(&mut rest[0], rows.len(), masks, site + i, Some(rows));
                }
            }
            for (j, &r) in rows.iter().enumerate() {
                ws.pred[r * actions..(r + 1) * actions]
                    .copy_from_slice(&acts[last + 1][j * actions..(j + 1) * actions]);
            }
        }
        let total: f64 = ws
            .pred
            .iter()
            .zip(batch.labels)
            .map(|(&p, &y)| {
                let d = f64::from(p - y);
                match loss {
                    Loss::Mse => d * d,
                    Loss::L1 => d.abs(),
                }
            })
            .sum();
        Ok(total / (n * actions) as f64)
    }

    /// Gradients of the last [`forward`](Self::forward)'s loss into every
    /// parameter's `grad`; returns which heads got one.
    fn backward(&mut self, batch: &Batch<'_>, masks: &Masks, loss: Loss) -> Vec<bool> {
        let n = batch.commands.len();
        let FastTrainer {
            convs,
            trunk,
            heads,
            ws,
            features,
            actions,
            ..
        } = self;
        let (features, actions) = (*features, *actions);
        let count = (n * actions) as f32;
        // d loss / d prediction, as burn's square-then-mean (or abs) backward.
        let d_pred: Vec<f32> = ws
            .pred
            .iter()
            .zip(batch.labels)
            .map(|(&p, &y)| {
                let d = p - y;
                match loss {
                    Loss::Mse => 2.0 * d * (1.0 / count),
                    Loss::L1 => {
                        let s = if d > 0.0 {
                            1.0
                        } else if d < 0.0 {
                            -1.0
                        } else {
                            0.0
                        };
                        s * (1.0 / count)
                    }
                }
            })
            .collect();
        let flat = convs.last().map_or(0, |c| c.output.iter().product());
        let width = trunk.last().map_or(flat + features, |l| l.n_out);
        let head_site = convs.len() + trunk.len();
        ws.grad_trunk_out.clear();
        ws.grad_trunk_out.resize(n * width, 0.0);
        let mut used = vec![false; heads.len()];
        for (k, head) in heads.iter_mut().enumerate() {
            let rows = &ws.head_rows[k];
            if rows.is_empty() {
                continue;
            }
            used[k] = true;
            let m = rows.len();
            let mut grad: Vec<f32> = Vec::with_capacity(m * actions);
            for &r in rows {
                grad.extend_from_slice(&d_pred[r * actions..(r + 1) * actions]);
            }
            let acts = &ws.head[k];
            let last = head.len() - 1;
            for i in (0..head.len()).rev() {
                if i < last {
                    relu_mask_backward(&mut grad, &acts[i + 1], site_scale(masks, head_site + i));
                }
                let mut d_x = Vec::new();
                head[i].backward(&acts[i], m, &grad, Some(&mut d_x));
                grad = d_x;
            }
            for (j, &r) in rows.iter().enumerate() {
                ws.grad_trunk_out[r * width..(r + 1) * width]
                    .copy_from_slice(&grad[j * width..(j + 1) * width]);
            }
        }
        // Trunk, last layer first.
        let mut grad = std::mem::take(&mut ws.grad_trunk_out);
        for j in (0..trunk.len()).rev() {
            let scale = site_scale(masks, convs.len() + j);
            relu_mask_backward(&mut grad, &ws.trunk[j + 1], scale);
            let needs_input = j > 0 || !convs.is_empty();
            let mut d_x = std::mem::take(&mut ws.grad_a);
            trunk[j].backward(&ws.trunk[j], n, &grad, needs_input.then_some(&mut d_x));
            ws.grad_a = grad;
            grad = d_x;
        }
        // Convolutions: the maps' share of the trunk input's gradient.
        if !convs.is_empty() {
            let in_width = flat + features;
            let mut d_maps = std::mem::take(&mut ws.grad_b);
            d_maps.clear();
            for r in 0..n {
                d_maps.extend_from_slice(&grad[r * in_width..r * in_width + flat]);
            }
            for site in (0..convs.len()).rev() {
                relu_mask_backward(&mut d_maps, &ws.conv[site], site_scale(masks, site));
                let input = if site == 0 {
                    batch.pixels
                } else {
                    &ws.conv[site - 1]
                };
                let mut d_input = Vec::new();
                convs[site].backward(
                    input,
                    n,
                    &d_maps,
                    (site > 0).then_some(&mut d_input),
                    &mut ws.patches_t,
                    &mut ws.d_patches,
                );
                d_maps = d_input;
            }
            ws.grad_b = d_maps;
        }
        ws.grad_trunk_out = grad;
        used
    }

    /// One training step: forward, backward, Adam at rate `lr`. Returns the
    /// batch's loss before the step.
    pub(crate) fn step(
        &mut self,
        batch: &Batch<'_>,
        masks: &Masks,
        loss: Loss,
        lr: f64,
    ) -> Result<f64> {
        let value = self.forward(batch, masks, loss)?;
        let used = self.backward(batch, masks, loss);
        let lr = lr as f32;
        for c in &mut self.convs {
            c.w.adam(lr);
            c.b.adam(lr);
        }
        for l in &mut self.trunk {
            l.w.adam(lr);
            l.b.adam(lr);
        }
        for (head, used) in self.heads.iter_mut().zip(used) {
            if used {
                for l in head {
                    l.w.adam(lr);
                    l.b.adam(lr);
                }
            }
        }
        Ok(value)
    }

    /// The loss of `batch` under `masks` (no gradient, no step).
    pub(crate) fn loss(&mut self, batch: &Batch<'_>, masks: &Masks, loss: Loss) -> Result<f64> {
        self.forward(batch, masks, loss)
    }

    /// Loss and every parameter's gradient, in burn's parameter order
    /// (convolutions' weight and bias, trunk layers', then each head's
    /// layers'); a head the batch does not use reports `None`.
    #[cfg(test)]
    fn gradients(
        &mut self,
        batch: &Batch<'_>,
        masks: &Masks,
        loss: Loss,
    ) -> Result<(f64, Vec<Option<Vec<f32>>>)> {
        let value = self.forward(batch, masks, loss)?;
        let used = self.backward(batch, masks, loss);
        let mut out = Vec::new();
        for c in &self.convs {
            out.push(Some(c.w.grad.clone()));
            out.push(Some(c.b.grad.clone()));
        }
        for l in &self.trunk {
            out.push(Some(l.w.grad.clone()));
            out.push(Some(l.b.grad.clone()));
        }
        for (head, used) in self.heads.iter().zip(used) {
            for l in head {
                out.push(used.then(|| l.w.grad.clone()));
                out.push(used.then(|| l.b.grad.clone()));
            }
        }
        Ok((value, out))
    }

    /// Every parameter's values in the order of [`gradients`](Self::gradients).
    #[cfg(test)]
    fn values(&self) -> Vec<Vec<f32>> {
        let mut out = Vec::new();
        for c in &self.convs {
            out.push(c.w.value.clone());
            out.push(c.b.value.clone());
        }
        for l in self.trunk.iter().chain(self.heads.iter().flatten()) {
            out.push(l.w.value.clone());
            out.push(l.b.value.clone());
        }
        out
    }
}

/// Applies `site`'s masks to `n` rows of `data`; row `j` uses mask row
/// `rows[j]` (or `j` without a row map).
fn mask_rows(data: &mut [f32], n: usize, masks: &Masks, site: usize, rows: Option<&[usize]>) {
    if !masks.is_active(site) {
        return;
    }
    let width = data.len() / n.max(1);
    let scale = masks.scale(site);
    for (j, row) in data.chunks_exact_mut(width).enumerate().take(n) {
        let r = rows.map_or(j, |rows| rows[j]);
        if let Some(bits) = masks.kept(site, r) {
            apply_bits(row, bits, 0, scale);
        }
    }
}

/// `mask · relu(z)` backwards, given its output `a`: a unit passes gradient
/// (times the mask's factor `scale`) only where it was kept and positive,
/// which is exactly where `a > 0`.
fn relu_mask_backward(grad: &mut [f32], out: &[f32], scale: f32) {
    for (g, &a) in grad.iter_mut().zip(out) {
        *g = if a > 0.0 { *g * scale } else { 0.0 };
    }
}

/// The factor of a kept unit at `site` (1 where the site keeps everything).
fn site_scale(masks: &Masks, site: usize) -> f32 {
    if masks.is_active(site) {
        masks.scale(site)
    } else {
        1.0
    }
}

impl Dense {
    /// `y = x · W + b` for `n` rows (ReLU when `relu`).
    fn forward(&self, x: &[f32], n: usize, y: &mut Vec<f32>, relu: bool) {
        y.clear();
        y.resize(n * self.n_out, 0.0);
        sgemm(
            n,
            self.n_in,
            self.n_out,
            View::rows(x, self.n_in),
            View::rows(&self.w.value, self.n_out),
            y,
            self.n_out,
            false,
        );
        for row in y.chunks_exact_mut(self.n_out) {
            for (v, &b) in row.iter_mut().zip(&self.b.value) {
                *v += b;
                if relu {
                    *v = v.max(0.0);
                }
            }
        }
    }

    /// Gradients of `W` and `b` from the output gradient `dy` (`[n, out]`),
    /// and the input's gradient into `dx` when asked.
    fn backward(&mut self, x: &[f32], n: usize, dy: &[f32], dx: Option<&mut Vec<f32>>) {
        sgemm(
            self.n_in,
            n,
            self.n_out,
            View::transposed(x, self.n_in),
            View::rows(dy, self.n_out),
            &mut self.w.grad,
            self.n_out,
            false,
        );
        self.b.grad.fill(0.0);
        for row in dy.chunks_exact(self.n_out) {
            for (g, &d) in self.b.grad.iter_mut().zip(row) {
                *g += d;
            }
        }
        if let Some(dx) = dx {
            dx.clear();
            dx.resize(n * self.n_in, 0.0);
            sgemm(
                n,
                self.n_out,
                self.n_in,
                View::rows(dy, self.n_out),
                View::transposed(&self.w.value, self.n_out),
                dx,
                self.n_in,
                false,
            );
        }
    }
}

impl Conv {
    fn patch_rows(&self) -> usize {
        self.input[0] * self.kernel * self.kernel
    }

    fn positions(&self) -> usize {
        self.output[1] * self.output[2]
    }

    /// One frame's patches `[in · k · k, positions]` of `input` `[c, h, w]`.
    fn im2col(&self, input: &[f32], patches: &mut [f32]) {
        let [c_in, ih, iw] = self.input;
        let [_, oh, ow] = self.output;
        let (k, stride, positions) = (self.kernel, self.stride, self.positions());
        for ci in 0..c_in {
            let channel = &input[ci * ih * iw..(ci + 1) * ih * iw];
            for ky in 0..k {
                for kx in 0..k {
                    let row = (ci * k + ky) * k + kx;
                    let out = &mut patches[row * positions..(row + 1) * positions];
                    for (oy, line) in out.chunks_exact_mut(ow).enumerate().take(oh) {
                        let src = &channel[(oy * stride + ky) * iw + kx..];
                        if stride == 1 {
                            line.copy_from_slice(&src[..ow]);
                        } else {
                            for (v, &x) in line.iter_mut().zip(src.iter().step_by(stride)) {
                                *v = x;
                            }
                        }
                    }
                }
            }
        }
    }

    /// One frame's patches transposed, `[positions, in · k · k]`: the layout
    /// in which the weight gradient's product reads its reduction dimension
    /// (positions) as the slow one of both operands, so the GEMM's packing
    /// copies contiguous runs instead of gathering with a stride.
    fn im2col_t(&self, input: &[f32], patches_t: &mut [f32]) {
        let [c_in, ih, iw] = self.input;
        let [_, oh, ow] = self.output;
        let (k, stride, rows) = (self.kernel, self.stride, self.patch_rows());
        for oy in 0..oh {
            for ox in 0..ow {
                let row = &mut patches_t[(oy * ow + ox) * rows..(oy * ow + ox + 1) * rows];
                let mut out = row.chunks_exact_mut(k);
                for ci in 0..c_in {
                    let channel = &input[ci * ih * iw..(ci + 1) * ih * iw];
                    for ky in 0..k {
                        let start = (oy * stride + ky) * iw + ox * stride;
                        if let Some(line) = out.next() {
                            line.copy_from_slice(&channel[start..start + k]);
                        }
                    }
                }
            }
        }
    }

    /// Adds patch gradients `[in · k · k, positions]` back onto the frame's input gradient.
    fn col2im(&self, d_patches: &[f32], d_input: &mut [f32]) {
        let [c_in, ih, iw] = self.input;
        let [_, oh, ow] = self.output;
        let (k, stride, positions) = (self.kernel, self.stride, self.positions());
        for ci in 0..c_in {
            let channel = &mut d_input[ci * ih * iw..(ci + 1) * ih * iw];
            for ky in 0..k {
                for kx in 0..k {
                    let row = (ci * k + ky) * k + kx;
                    let grads = &d_patches[row * positions..(row + 1) * positions];
                    for (oy, line) in grads.chunks_exact(ow).enumerate().take(oh) {
                        let base = (oy * stride + ky) * iw + kx;
                        let targets = channel[base..].iter_mut().step_by(stride);
                        for (d, &g) in targets.zip(line) {
                            *d += g;
                        }
                    }
                }
            }
        }
    }

    /// ReLU of the convolution of `n` frames `[n, c · h · w]` into `out`
    /// (`patches`: one frame's patches at a time).
    fn forward(&self, input: &[f32], n: usize, out: &mut Vec<f32>, patches: &mut Vec<f32>) {
        let in_len: usize = self.input.iter().product();
        let out_len: usize = self.output.iter().product();
        let (rows, positions) = (self.patch_rows(), self.positions());
        let per_frame = rows * positions;
        patches.resize(per_frame, 0.0);
        out.clear();
        out.resize(n * out_len, 0.0);
        for (frame, y) in input
            .chunks_exact(in_len)
            .zip(out.chunks_exact_mut(out_len))
            .take(n)
        {
            self.im2col(frame, patches);
            sgemm(
                self.output[0],
                rows,
                positions,
                View::rows(&self.w.value, rows),
                View::rows(patches, positions),
                y,
                positions,
                false,
            );
            for (channel, &b) in y.chunks_exact_mut(positions).zip(&self.b.value) {
                for v in channel {
                    *v = (*v + b).max(0.0);
                }
            }
        }
    }

    /// Weight and bias gradients from the output gradient `d_out`
    /// (`[n, out · positions]`, already through ReLU and mask) and the
    /// frames' `input`, and the input's gradient when asked.
    fn backward(
        &mut self,
        input: &[f32],
        n: usize,
        d_out: &[f32],
        mut d_input: Option<&mut Vec<f32>>,
        patches_t: &mut Vec<f32>,
        d_patches: &mut Vec<f32>,
    ) {
        let in_len: usize = self.input.iter().product();
        let out_len: usize = self.output.iter().product();
        let (rows, positions, channels) = (self.patch_rows(), self.positions(), self.output[0]);
        let per_frame = rows * positions;
        patches_t.resize(per_frame, 0.0);
        d_patches.resize(per_frame, 0.0);
        self.w.grad.fill(0.0);
        self.b.grad.fill(0.0);
        if let Some(d) = d_input.as_deref_mut() {
            d.clear();
            d.resize(n * in_len, 0.0);
        }
        for r in 0..n {
            let dy = &d_out[r * out_len..(r + 1) * out_len];
            for (g, channel) in self.b.grad.iter_mut().zip(dy.chunks_exact(positions)) {
                *g += channel.iter().sum::<f32>();
            }
            self.im2col_t(&input[r * in_len..(r + 1) * in_len], patches_t);
            // dW += dY · patchesᵀ
            sgemm(
                channels,
                positions,
                rows,
                View::rows(dy, positions),
                View::rows(patches_t, rows),
                &mut self.w.grad,
                rows,
                true,
            );
            if let Some(d) = d_input.as_deref_mut() {
                // d patches = Wᵀ · dY, folded back onto the input.
                sgemm(
                    rows,
                    channels,
                    positions,
                    View::transposed(&self.w.value, rows),
                    View::rows(dy, positions),
                    d_patches,
                    positions,
                    false,
                );
                self.col2im(d_patches, &mut d[r * in_len..(r + 1) * in_len]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::optim::{AdamConfig, GradientsParams, Optimizer};
    use burn::tensor::{Tensor as BurnTensor, TensorData};
    use rand::Rng;

    use super::super::model::{BurnMasks, NetInput};
    use super::super::{ConvLayer, DropoutPlan, Layout, NetworkConfig, TrainingBackend};
    use super::*;
    use crate::rng::rng_from_seed;

    type B = TrainingBackend;

    struct Case {
        config: NetworkConfig,
        shape: InputShape,
        pixels: Vec<f32>,
        features: Vec<f32>,
        labels: Vec<f32>,
        commands: Vec<usize>,
    }

    /// A small camera network with a hidden head layer, so every kind of
    /// site appears; head 1 gets no frame.
    fn camera_case(n: usize, seed: u64) -> Case {
        let config = NetworkConfig {
            hidden: vec![12, 10],
            head_hidden: vec![6],
            conv: vec![
                ConvLayer {
                    channels: 4,
                    kernel: 3,
                    stride: 2,
                },
                ConvLayer {
                    channels: 5,
                    kernel: 3,
                    stride: 1,
                },
            ],
            dropout_fc: 0.5,
            dropout_conv: 0.2,
            num_commands: 3,
        };
        let shape = InputShape {
            features: 3,
            image: Some([2, 13, 11]),
            actions: 2,
        };
        data(config, shape, n, seed)
    }

    fn feature_case(n: usize, seed: u64) -> Case {
        let config = NetworkConfig {
            hidden: vec![16, 16],
            num_commands: 3,
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 5,
            image: None,
            actions: 2,
        };
        data(config, shape, n, seed)
    }

    fn data(config: NetworkConfig, shape: InputShape, n: usize, seed: u64) -> Case {
        let mut rng = rng_from_seed(seed);
        let p = shape.image.map_or(0, |[c, h, w]| c * h * w);
        let mut uniform = |len: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..len).map(|_| rng.random_range(lo..hi)).collect()
        };
        let pixels = uniform(n * p, 0.0, 1.0);
        let features = uniform(n * shape.features, -1.0, 1.0);
        let labels = uniform(n * shape.actions, -1.0, 1.0);
        let commands = (0..n).map(|i| if i % 3 == 1 { 2 } else { 0 }).collect();
        Case {
            config,
            shape,
            pixels,
            features,
            labels,
            commands,
        }
    }

    impl Case {
        fn layout(&self) -> Layout {
            Layout::new(&self.config, &self.shape).unwrap()
        }

        fn net(&self, seed: u64) -> BranchedNet<B> {
            let channels = self.shape.image.map_or(0, |[c, _, _]| c);
            BranchedNet::init(
                &self.config,
                &self.layout(),
                channels,
                self.shape.actions,
                &mut rng_from_seed(seed),
                &Default::default(),
            )
        }

        fn batch(&self) -> Batch<'_> {
            Batch {
                pixels: &self.pixels,
                features: &self.features,
                labels: &self.labels,
                commands: &self.commands,
            }
        }

        fn masks(&self, seed: u64) -> Masks {
            let plan = DropoutPlan::new(&self.layout().sites(&self.config)).unwrap();
            plan.draw(self.commands.len(), &mut rng_from_seed(seed))
        }

        fn burn_loss(&self, net: &BranchedNet<B>, masks: &Masks, loss: Loss) -> BurnTensor<B, 1> {
            let device = Default::default();
            let n = self.commands.len();
            let image = self.shape.image.map(|[c, h, w]| {
                BurnTensor::from_data(TensorData::new(self.pixels.clone(), [n, c, h, w]), &device)
            });
            let input = NetInput {
                features: BurnTensor::from_data(
                    TensorData::new(self.features.clone(), [n, self.shape.features]),
                    &device,
                ),
                image,
                commands: self.commands.clone(),
            };
            let target: BurnTensor<B, 2> = BurnTensor::from_data(
                TensorData::new(self.labels.clone(), [n, self.shape.actions]),
                &device,
            );
            let masks = BurnMasks::new(masks, &self.layout(), &device);
            let diff = net.forward(input, 1, &masks).unwrap() - target;
            match loss {
                Loss::Mse => diff.square().mean(),
                Loss::L1 => diff.abs().mean(),
            }
        }
    }

    fn values<const D: usize>(
        t: BurnTensor<<B as burn::tensor::backend::AutodiffBackend>::InnerBackend, D>,
    ) -> Vec<f32> {
        t.into_data().to_vec::<f32>().unwrap()
    }

    /// burn's gradients in [`FastTrainer::gradients`]' order.
    fn burn_gradients(net: &BranchedNet<B>, loss: BurnTensor<B, 1>) -> Vec<Option<Vec<f32>>> {
        let grads = loss.backward();
        let mut out = Vec::new();
        for c in &net.convs {
            out.push(c.weight.val().grad(&grads).map(values));
            out.push(c.bias.as_ref().unwrap().val().grad(&grads).map(values));
        }
        for l in net
            .trunk
            .iter()
            .chain(net.heads.iter().flat_map(|h| &h.layers))
        {
            out.push(l.weight.val().grad(&grads).map(values));
            out.push(l.bias.as_ref().unwrap().val().grad(&grads).map(values));
        }
        out
    }

    fn burn_values(net: &BranchedNet<B>) -> Vec<Vec<f32>> {
        let v = |t: BurnTensor<B, 1>| t.into_data().to_vec::<f32>().unwrap();
        let mut out = Vec::new();
        for c in &net.convs {
            out.push(v(c.weight.val().flatten(0, 3)));
            out.push(v(c.bias.as_ref().unwrap().val()));
        }
        for l in net
            .trunk
            .iter()
            .chain(net.heads.iter().flat_map(|h| &h.layers))
        {
            out.push(v(l.weight.val().flatten(0, 1)));
            out.push(v(l.bias.as_ref().unwrap().val()));
        }
        out
    }

    fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol, "{what}[{i}]: fast {x} vs burn {y}");
        }
    }

    fn check_gradients(case: &Case, loss: Loss) {
        let net = case.net(1);
        let masks = case.masks(2);
        let mut fast = FastTrainer::from_net(&net, &case.shape).unwrap();
        let (value, grads) = fast.gradients(&case.batch(), &masks, loss).unwrap();
        let burn_loss = case.burn_loss(&net, &masks, loss);
        let expected = f64::from(burn_loss.clone().into_scalar());
        assert!(
            (value - expected).abs() < 1e-5,
            "loss {value} vs {expected}"
        );
        let expected = burn_gradients(&net, burn_loss);
        assert_eq!(grads.len(), expected.len());
        let mut unused = 0;
        for (i, (g, e)) in grads.iter().zip(&expected).enumerate() {
            match (g, e) {
                (Some(g), Some(e)) => assert_close(&format!("gradient {i}"), g, e, 1e-5),
                (None, None) => unused += 1,
                _ => panic!(
                    "gradient {i}: present in one pass only ({:?} / {:?})",
                    g.is_some(),
                    e.is_some()
                ),
            }
        }
        // Head 1 has no frame: no gradient for its two layers' weights and biases.
        assert_eq!(unused, 4);
    }

    #[test]
    fn camera_loss_and_gradients_equal_burns() {
        check_gradients(&camera_case(7, 3), Loss::Mse);
        check_gradients(&camera_case(5, 4), Loss::L1);
    }

    #[test]
    fn feature_loss_and_gradients_equal_burns() {
        let mut case = feature_case(9, 5);
        case.config.head_hidden = vec![7];
        check_gradients(&case, Loss::Mse);
    }

    /// A few Adam steps with fresh masks each step: the same weights as
    /// burn's autodiff and `Adam` to 1e-5.
    fn check_steps(case: &Case, steps: usize) {
        let mut net = case.net(11);
        let mut fast = FastTrainer::from_net(&net, &case.shape).unwrap();
        let mut optim = AdamConfig::new().init::<B, BranchedNet<B>>();
        for step in 0..steps {
            let masks = case.masks(100 + step as u64);
            let value = fast.step(&case.batch(), &masks, Loss::Mse, 1e-2).unwrap();
            let loss = case.burn_loss(&net, &masks, Loss::Mse);
            let expected = f64::from(loss.clone().into_scalar());
            assert!(
                (value - expected).abs() < 1e-5,
                "step {step}: loss {value} vs {expected}"
            );
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(1e-2, net, grads);
        }
        for (i, (a, b)) in fast.values().iter().zip(burn_values(&net)).enumerate() {
            assert_close(&format!("parameter {i}"), a, &b, 1e-5);
        }
        // Written back into the module, the values are the trainer's.
        let written = fast.write_into(case.net(99), &Default::default());
        assert_eq!(burn_values(&written), fast.values());
    }

    #[test]
    fn adam_steps_equal_burns() {
        check_steps(&camera_case(8, 6), 4);
        check_steps(&feature_case(10, 7), 5);
    }

    #[test]
    fn bad_batches_are_refused() {
        let case = camera_case(4, 8);
        let mut fast = FastTrainer::from_net(&case.net(1), &case.shape).unwrap();
        let masks = case.masks(2);
        let mut batch = case.batch();
        batch.labels = &case.labels[1..];
        assert!(fast.loss(&batch, &masks, Loss::Mse).is_err());
        let commands = vec![0, 5, 0, 0];
        let mut batch = case.batch();
        batch.commands = &commands;
        assert!(fast.loss(&batch, &masks, Loss::Mse).is_err());
        assert!(fast.loss(&case.batch(), &case.masks(3), Loss::Mse).is_ok());
        let other = camera_case(5, 8);
        assert!(fast
            .loss(&case.batch(), &other.masks(3), Loss::Mse)
            .is_err());
    }
}
