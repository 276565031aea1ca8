//! The branched network as a burn module, with masks passed in.

use burn::module::{Ignored, Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::{Linear, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use rand::Rng;

use super::{Layout, Masks, NetworkConfig};
use crate::rng::UailRng;
use crate::{Error, Result};

/// Shared trunk (optional convolutions, then fully connected layers) and one
/// [`Head`] per command. Hyper-parameters live in [`NetworkConfig`]; the
/// module holds parameters only.
#[derive(Module, Debug)]
pub struct BranchedNet<B: Backend> {
    /// Camera convolutions (empty for feature observations).
    pub convs: Vec<Conv2d<B>>,
    /// Fully connected trunk layers.
    pub trunk: Vec<Linear<B>>,
    /// One head per command.
    pub heads: Vec<Head<B>>,
}

/// One command's branch: hidden layers, then the output layer.
#[derive(Module, Debug)]
pub struct Head<B: Backend> {
    /// Hidden layers followed by the output layer (last).
    pub layers: Vec<Linear<B>>,
}

/// A batch of `M` distinct observations, already normalised.
#[derive(Debug, Clone)]
pub struct NetInput<B: Backend> {
    /// `[M, features]`.
    pub features: Tensor<B, 2>,
    /// `[M, channels, height, width]` in [0, 1], with a camera trunk.
    pub image: Option<Tensor<B, 4>>,
    /// The command of each observation (selects its head).
    pub commands: Vec<usize>,
}

/// [`Masks`] as tensors: 4-D for convolution sites, 2-D for the others.
#[derive(Debug, Clone)]
pub struct BurnMasks<B: Backend> {
    conv: Vec<Option<Tensor<B, 4>>>,
    fc: Vec<Option<Tensor<B, 2>>>,
}

impl<B: Backend> BurnMasks<B> {
    pub(crate) fn new(masks: &Masks, layout: &Layout, device: &B::Device) -> Self {
        let rows = masks.rows();
        let convs = layout.conv_out.len();
        let conv = (0..convs)
            .map(|i| {
                masks.site_values(i).map(|v| {
                    let [c, h, w] = layout.conv_out[i];
                    Tensor::from_data(TensorData::new(v, [rows, c, h, w]), device)
                })
            })
            .collect();
        let fc = (convs..masks.len())
            .map(|i| {
                masks
                    .site_values(i)
                    .map(|v| Tensor::from_data(TensorData::new(v, [rows, masks.width(i)]), device))
            })
            .collect();
        BurnMasks { conv, fc }
    }
}

fn uniform(rng: &mut UailRng, n: usize, bound: f64) -> Vec<f32> {
    (0..n)
        .map(|_| (rng.random_range(-bound..bound)) as f32)
        .collect()
}

fn linear<B: Backend>(
    rng: &mut UailRng,
    d_in: usize,
    d_out: usize,
    relu_after: bool,
    device: &B::Device,
) -> Linear<B> {
    // He-uniform before a ReLU, LeCun-uniform for the outputs; zero biases.
    let bound = if relu_after {
        (6.0 / d_in as f64).sqrt()
    } else {
        (1.0 / d_in as f64).sqrt()
    };
    let w = uniform(rng, d_in * d_out, bound);
    Linear {
        weight: Param::from_data(TensorData::new(w, [d_in, d_out]), device),
        bias: Some(Param::from_data(
            TensorData::new(vec![0.0f32; d_out], [d_out]),
            device,
        )),
    }
}

fn expand<B: Backend, const D: usize, const D1: usize>(
    x: Tensor<B, D>,
    copies: usize,
) -> Tensor<B, D> {
    if copies == 1 {
        return x;
    }
    let mut dims = x.dims();
    let rows = dims[0];
    let y: Tensor<B, D1> = x.unsqueeze_dim(1);
    let y = y.repeat_dim(1, copies);
    dims[0] = rows * copies;
    y.reshape(dims)
}

impl<B: Backend> BranchedNet<B> {
    /// A freshly initialised network; every weight drawn from `rng`.
    pub(crate) fn init(
        config: &NetworkConfig,
        layout: &Layout,
        image_channels: usize,
        actions: usize,
        rng: &mut UailRng,
        device: &B::Device,
    ) -> Self {
        let mut c_in = image_channels;
        let convs = config
            .conv
            .iter()
            .take(layout.conv_out.len())
            .map(|layer| {
                let fan_in = c_in * layer.kernel * layer.kernel;
                let bound = (6.0 / fan_in as f64).sqrt();
                let w = uniform(rng, layer.channels * fan_in, bound);
                let conv = Conv2d {
                    weight: Param::from_data(
                        TensorData::new(w, [layer.channels, c_in, layer.kernel, layer.kernel]),
                        device,
                    ),
                    bias: Some(Param::from_data(
                        TensorData::new(vec![0.0f32; layer.channels], [layer.channels]),
                        device,
                    )),
                    stride: [layer.stride; 2],
                    kernel_size: [layer.kernel; 2],
                    dilation: [1, 1],
                    groups: 1,
                    padding: Ignored(PaddingConfig2d::Valid),
                };
                c_in = layer.channels;
                conv
            })
            .collect();
        let mut d_in = layout.trunk_in;
        let trunk = config
            .hidden
            .iter()
            .map(|&h| {
                let l = linear(rng, d_in, h, true, device);
                d_in = h;
                l
            })
            .collect();
        let heads = (0..config.num_commands)
            .map(|_| {
                let mut d = d_in;
                let mut layers: Vec<Linear<B>> = config
                    .head_hidden
                    .iter()
                    .map(|&h| {
                        let l = linear(rng, d, h, true, device);
                        d = h;
                        l
                    })
                    .collect();
                layers.push(linear(rng, d, actions, false, device));
                Head { layers }
            })
            .collect();
        BranchedNet {
            convs,
            trunk,
            heads,
        }
    }

    /// The outputs `[M * copies, actions]` for `M` observations, each repeated
    /// `copies` times (rows of one observation are contiguous). Masks hold
    /// `M * copies` rows; layers before the first dropout site run once per
    /// observation.
    pub fn forward(
        &self,
        input: NetInput<B>,
        copies: usize,
        masks: &BurnMasks<B>,
    ) -> Result<Tensor<B, 2>> {
        let m = input.commands.len();
        let rows = m * copies;
        let mut expanded = copies == 1;
        let mut x = if self.convs.is_empty() {
            input.features
        } else {
            let Some(mut z) = input.image else {
                return Err(Error::Inconsistent(
                    "a camera network needs observations with an image".into(),
                ));
            };
            for (i, conv) in self.convs.iter().enumerate() {
                z = relu(conv.forward(z));
                if i == 0 {
                    z = expand::<B, 4, 5>(z, copies);
                }
                if let Some(mask) = &masks.conv[i] {
                    z = z * mask.clone();
                }
            }
            expanded = true;
            Tensor::cat(
                vec![z.flatten(1, 3), expand::<B, 2, 3>(input.features, copies)],
                1,
            )
        };
        let (trunk_masks, head_masks) = masks.fc.split_at(self.trunk.len().min(masks.fc.len()));
        for (i, layer) in self.trunk.iter().enumerate() {
            x = relu(layer.forward(x));
            if !expanded {
                x = expand::<B, 2, 3>(x, copies);
                expanded = true;
            }
            if let Some(Some(mask)) = trunk_masks.get(i) {
                x = x * mask.clone();
            }
        }
        if !expanded {
            x = expand::<B, 2, 3>(x, copies);
        }
        let device = x.device();
        let mut out: Option<Tensor<B, 2>> = None;
        for (k, head) in self.heads.iter().enumerate() {
            // Rows of other commands are multiplied by 0: simple, and cheap next to the trunk.
            let select: Vec<f32> = input
                .commands
                .iter()
                .flat_map(|&c| std::iter::repeat_n(if c == k { 1.0 } else { 0.0 }, copies))
                .collect();
            if select.iter().all(|&s| s == 0.0) {
                continue;
            }
            let mut y = x.clone();
            let last = head.layers.len() - 1;
            for (i, layer) in head.layers.iter().enumerate() {
                y = layer.forward(y);
                if i < last {
                    y = relu(y);
                    if let Some(Some(mask)) = head_masks.get(i) {
                        y = y * mask.clone();
                    }
                }
            }
            let actions = y.dims()[1];
            let s: Tensor<B, 2> = Tensor::from_data(TensorData::new(select, [rows, 1]), &device);
            let y = y * s.repeat_dim(1, actions);
            out = Some(match out {
                None => y,
                Some(o) => o + y,
            });
        }
        out.ok_or_else(|| Error::Internal {
            what: "BranchedNet::forward",
            reason: "no head matches the observations' commands".into(),
        })
    }
}
