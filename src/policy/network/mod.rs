//! The command-conditional branched network (Codevilla et al. 2018) in burn,
//! trained by behaviour cloning and sampled with always-on MC-Dropout.
//!
//! ```text
//!  image ─ conv ─ conv ─┐            ┌─ head 0 (follow)   ─ [steer, throttle]
//!                      ├─ fc ─ fc ─┼─ head 1 (left)
//!  features ───────────┘            ├─ head 2 (right)
//!                                   └─ head 3 (straight)
//! ```
//!
//! - The **trunk** is an MLP over the observation's features, preceded by a
//!   small CNN when observations carry a camera [`Image`](crate::env::Image)
//!   (its flattened maps are concatenated with the features, e.g. the speed).
//! - One **head** per command; the observation's `command` picks which one
//!   gives the action.
//! - **Dropout** follows every hidden activation: rate [`NetworkConfig::dropout_fc`]
//!   (0.5, the paper's source network) after fully connected layers and
//!   [`NetworkConfig::dropout_conv`] (0.2) after convolutions.
//!
//! burn's `nn::Dropout` is inert outside `Autodiff`, and its masks come from
//! one process-wide RNG. This module therefore draws every mask itself from a
//! caller-seeded [`UailRng`](crate::rng::UailRng) ([`DropoutPlan`]) and applies
//! it on any backend, in training and in inference alike. All `N` MC samples
//! of an observation are one batched pass: the layers before the first mask
//! run once per observation, then each of the `N` rows gets its own mask.
//!
//! For feature observations the sampling pass runs on a hand-written f32 path
//! ([`FastMlp`]) that reads the trained burn weights and skips the units that
//! ReLU or dropout zeroed; `tests/it/nn_fast_path.rs` proves it equals burn's
//! forward pass on the same masks.
//!
//! ```
//! use uail::dataset::{Dataset, Episode, Frame};
//! use uail::env::Observation;
//! use uail::policy::{Learner, NetworkLearner, NetworkLearnerConfig, Policy};
//! use uail::rng::rng_from_seed;
//!
//! let mut episode = Episode::new(0);
//! for step in 0..64 {
//!     let x = step as f32 / 32.0 - 1.0;
//!     episode.push(Frame::expert(Observation::from_features(vec![x]), vec![-x, 0.5], step));
//! }
//! let dataset = Dataset::from_episodes([episode])?;
//! let mut config = NetworkLearnerConfig::default();
//! config.network.hidden = vec![16];
//! config.epochs = 5;
//! let mut policy = NetworkLearner::new(config)?.fit(&dataset, 7)?;
//! let action = policy.act(&Observation::from_features(vec![0.5]))?;
//! assert_eq!(action.len(), 2);
//! // Twenty MC-Dropout samples in one pass, reproducible from the seed.
//! let a = policy.sample(&Observation::from_features(vec![0.5]), 20, &mut rng_from_seed(1))?;
//! let b = policy.sample(&Observation::from_features(vec![0.5]), 20, &mut rng_from_seed(1))?;
//! assert_eq!(a, b);
//! # Ok::<(), uail::Error>(())
//! ```

pub mod bench;
mod dropout;
mod fast;
mod fast_cnn;
mod fast_train;
mod gemm;
mod io;
mod learner;
mod model;
mod policy;
mod weights;

pub use dropout::{DropoutPlan, Masks};
pub use fast::FastMlp;
pub use fast_cnn::FastCnn;
pub use io::{file_sha256, MAX_MODEL_BYTES, MODEL_FORMAT};
pub use learner::{
    EarlyStop, EpochLoss, Loss, NetworkLearner, NetworkLearnerConfig, TrainingPath,
    EARLY_STOP_WARNING_EPOCHS,
};
pub use model::{BranchedNet, Head};
pub use policy::{ActionConfig, ActionMode, NetworkPolicy, Normalizer};

use serde::{Deserialize, Serialize};

use crate::error::{check_positive, check_probability};
use crate::{Error, Result};

/// The backend burn's passes run on, chosen at compile time: ndarray on the
/// CPU by default, burn's `wgpu` or `cuda` backend with the crate feature of
/// that name (`cuda` wins when both are on). Training, the burn reference
/// pass and camera networks' sampling run there; feature networks' MC-Dropout
/// samples always run on the CPU through [`FastMlp`], which copies the
/// weights out once per trained model.
#[cfg(not(any(feature = "wgpu", feature = "cuda")))]
pub type InferenceBackend = burn::backend::NdArray<f32>;
/// The backend burn's passes run on (here burn's `wgpu` backend).
#[cfg(all(feature = "wgpu", not(feature = "cuda")))]
pub type InferenceBackend = burn::backend::Wgpu<f32, i32>;
/// The backend burn's passes run on (here burn's `cuda` backend).
#[cfg(feature = "cuda")]
pub type InferenceBackend = burn::backend::Cuda<f32, i32>;
/// The backend training runs on: [`InferenceBackend`] with autodiff.
pub type TrainingBackend = burn::backend::Autodiff<InferenceBackend>;

/// Architecture of a [`BranchedNet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Widths of the trunk's fully connected hidden layers.
    pub hidden: Vec<usize>,
    /// Widths of each head's hidden layers before its output layer (empty: the
    /// head is one linear layer over the trunk's dropped-out features).
    pub head_hidden: Vec<usize>,
    /// Convolutions of the camera trunk, used only when observations carry an image.
    pub conv: Vec<ConvLayer>,
    /// Dropout rate after fully connected layers, in [0, 1).
    pub dropout_fc: f64,
    /// Dropout rate after convolutions, in [0, 1).
    pub dropout_conv: f64,
    /// Number of commands, hence heads (4 for driving: follow, left, right, straight).
    pub num_commands: usize,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        NetworkConfig {
            hidden: vec![128, 128],
            head_hidden: Vec::new(),
            conv: vec![
                ConvLayer {
                    channels: 16,
                    kernel: 5,
                    stride: 2,
                },
                ConvLayer {
                    channels: 32,
                    kernel: 3,
                    stride: 2,
                },
            ],
            dropout_fc: 0.5,
            dropout_conv: 0.2,
            num_commands: 4,
        }
    }
}

impl NetworkConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        // Bounds first: nothing is sized from a width that cannot be honoured.
        if self.hidden.len() + self.head_hidden.len() + self.conv.len() > MAX_LAYERS {
            return Err(Error::invalid(
                "hidden",
                self.hidden.len() + self.head_hidden.len() + self.conv.len(),
                "more than 64 layers in all (hidden, head_hidden, conv)",
            ));
        }
        for &h in self.hidden.iter().chain(&self.head_hidden) {
            check_positive("hidden", h)?;
            if h > MAX_WIDTH {
                return Err(Error::invalid("hidden", h, "must be <= 65536"));
            }
        }
        for c in &self.conv {
            check_positive("conv.channels", c.channels)?;
            check_positive("conv.kernel", c.kernel)?;
            check_positive("conv.stride", c.stride)?;
            if c.channels > MAX_WIDTH || c.kernel > 1024 || c.stride > 1024 {
                return Err(Error::invalid(
                    "conv",
                    format!("{c:?}"),
                    "channels must be <= 65536, kernel and stride <= 1024",
                ));
            }
        }
        check_rate("dropout_fc", self.dropout_fc)?;
        check_rate("dropout_conv", self.dropout_conv)?;
        check_positive("num_commands", self.num_commands)?;
        if self.num_commands > 256 {
            return Err(Error::invalid(
                "num_commands",
                self.num_commands,
                "must be <= 256 (commands are u8)",
            ));
        }
        Ok(())
    }
}

fn check_rate(name: &'static str, p: f64) -> Result<()> {
    check_probability(name, p)?;
    if p >= 1.0 {
        return Err(Error::invalid(name, p, "must be < 1 (1 drops every unit)"));
    }
    Ok(())
}

/// One convolution of the camera trunk (valid padding, ReLU after).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvLayer {
    /// Output channels.
    pub channels: usize,
    /// Square kernel size.
    pub kernel: usize,
    /// Stride in both directions.
    pub stride: usize,
}

/// What the network reads and writes, fixed when it is first fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputShape {
    /// Length of the observation feature vector.
    pub features: usize,
    /// `[channels, height, width]` of the camera image, if observations carry one.
    pub image: Option<[usize; 3]>,
    /// Action dimension.
    pub actions: usize,
}

/// Most units in one layer (`hidden`, `head_hidden`, conv channels).
const MAX_WIDTH: usize = 1 << 16;
/// Most layers in all.
const MAX_LAYERS: usize = 64;

/// Most parameters a network may have (2^27, 512 MiB of `f32`): checked
/// before any is allocated, for configs and model files alike.
pub const MAX_PARAMETERS: u64 = 1 << 27;

/// Sizes derived from a config and an input shape.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Layout {
    /// `[channels, height, width]` after each convolution.
    pub conv_out: Vec<[usize; 3]>,
    /// Input width of the first fully connected layer.
    pub trunk_in: usize,
}

impl Layout {
    pub(crate) fn new(config: &NetworkConfig, shape: &InputShape) -> Result<Self> {
        let mut conv_out = Vec::new();
        let trunk_in = match shape.image {
            None => shape.features,
            Some([c, h, w]) => {
                check_positive("image channels", c)?;
                let (mut h, mut w) = (h, w);
                for layer in &config.conv {
                    if h < layer.kernel || w < layer.kernel {
                        return Err(Error::invalid(
                            "conv.kernel",
                            layer.kernel,
                            "is larger than the image maps it is applied to",
                        ));
                    }
                    h = (h - layer.kernel) / layer.stride + 1;
                    w = (w - layer.kernel) / layer.stride + 1;
                    conv_out.push([layer.channels, h, w]);
                }
                let pixels = |[c, h, w]: [usize; 3]| c.checked_mul(h)?.checked_mul(w);
                let too_big = || {
                    Error::invalid(
                        "image",
                        format!("{:?}", shape.image),
                        "holds more values than a network can take",
                    )
                };
                for &out in &conv_out {
                    pixels(out).ok_or_else(too_big)?;
                }
                let flat =
                    pixels(conv_out.last().copied().unwrap_or([c, h, w])).ok_or_else(too_big)?;
                flat.checked_add(shape.features).ok_or_else(too_big)?
            }
        };
        if trunk_in == 0 {
            return Err(Error::invalid(
                "features",
                0,
                "the network needs at least one input",
            ));
        }
        check_positive("actions", shape.actions)?;
        let layout = Layout { conv_out, trunk_in };
        let channels = shape.image.map_or(0, |[c, _, _]| c);
        match layout.parameters(config, channels, shape.actions) {
            Some(n) if n <= MAX_PARAMETERS => Ok(layout),
            _ => Err(Error::invalid(
                "network",
                format!("{config:?} on {shape:?}"),
                "has more parameters than the 2^27 allowed (lower the widths or the image size)",
            )),
        }
    }

    /// Number of parameters of the network, `None` on overflow.
    pub(crate) fn parameters(
        &self,
        config: &NetworkConfig,
        channels: usize,
        actions: usize,
    ) -> Option<u64> {
        let dense = |i: u64, o: u64| i.checked_mul(o)?.checked_add(o);
        let mut total = 0u64;
        let mut c_in = channels as u64;
        for (layer, _) in config.conv.iter().zip(&self.conv_out) {
            let k = (layer.kernel as u64).checked_mul(layer.kernel as u64)?;
            total = total.checked_add(dense(c_in.checked_mul(k)?, layer.channels as u64)?)?;
            c_in = layer.channels as u64;
        }
        let mut d = self.trunk_in as u64;
        for &h in &config.hidden {
            total = total.checked_add(dense(d, h as u64)?)?;
            d = h as u64;
        }
        let mut head = 0u64;
        for &h in &config.head_hidden {
            head = head.checked_add(dense(d, h as u64)?)?;
            d = h as u64;
        }
        head = head.checked_add(dense(d, actions as u64)?)?;
        total.checked_add(head.checked_mul(config.num_commands as u64)?)
    }

    /// `(width, rate)` of every dropout site, in the order masks are drawn:
    /// convolutions, trunk layers, head layers.
    pub(crate) fn sites(&self, config: &NetworkConfig) -> Vec<(usize, f64)> {
        self.conv_out
            .iter()
            .map(|[c, h, w]| (c * h * w, config.dropout_conv))
            .chain(config.hidden.iter().map(|&h| (h, config.dropout_fc)))
            .chain(config.head_hidden.iter().map(|&h| (h, config.dropout_fc)))
            .collect()
    }
}
