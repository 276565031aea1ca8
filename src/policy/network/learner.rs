//! Behaviour cloning of the branched network: Adam on mini-batches.

use burn::module::AutodiffModule;
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::tensor::{Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::fast_train::{Batch, FastTrainer};
use super::model::{BurnMasks, NetInput};
use super::{
    ActionConfig, BranchedNet, DropoutPlan, InputShape, Layout, NetworkConfig, NetworkPolicy,
    Normalizer, TrainingBackend,
};
use crate::dataset::{Dataset, Frame};
use crate::error::{check_positive, check_probability};
use crate::policy::{Learner, TrainingStart};
use crate::rng::{derive_seed, rng_from_seed};
use crate::{Error, Result};

/// The regression loss on the actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// Mean squared error.
    #[default]
    Mse,
    /// Mean absolute error (Codevilla et al. train with L2; L1 is robust to outliers).
    L1,
}

/// Which implementation runs the training passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainingPath {
    /// The hand-written CPU passes in a build without a GPU feature, burn's
    /// autodiff on the GPU backend otherwise.
    #[default]
    Auto,
    /// Hand-written forward, backward and Adam on the CPU (im2col and a
    /// maintained GEMM; equal to burn's to float rounding, and much faster
    /// than burn's ndarray backend for camera networks).
    Fast,
    /// burn's autodiff on [`TrainingBackend`].
    Burn,
}

impl TrainingPath {
    /// Whether this setting trains on the hand-written CPU passes in this build.
    pub fn is_fast(self) -> bool {
        match self {
            TrainingPath::Auto => !cfg!(any(feature = "wgpu", feature = "cuda")),
            TrainingPath::Fast => true,
            TrainingPath::Burn => false,
        }
    }
}

/// Everything [`NetworkLearner`] needs: architecture, optimisation, action setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkLearnerConfig {
    /// The architecture.
    pub network: NetworkConfig,
    /// Adam learning rate.
    pub lr: f64,
    /// Maximum passes over the training frames.
    pub epochs: usize,
    /// Frames per mini-batch.
    pub batch_size: usize,
    /// The loss.
    pub loss: Loss,
    /// Draw every batch's frames with equal weight per command present in the
    /// data (turns are rare next to lane following).
    pub balanced_commands: bool,
    /// Fraction of frames held out for validation and early stopping, in [0, 1).
    pub validation_fraction: f64,
    /// Stop after this many epochs without a better validation loss (`None`:
    /// run all epochs). The best epoch's weights are kept either way.
    pub patience: Option<usize>,
    /// Continue from the previous fit's weights, or start afresh.
    pub start: TrainingStart,
    /// How the fitted policy acts.
    pub action: ActionConfig,
    /// Which implementation runs the training passes.
    pub trainer: TrainingPath,
}

impl Default for NetworkLearnerConfig {
    fn default() -> Self {
        NetworkLearnerConfig {
            network: NetworkConfig::default(),
            lr: 1e-3,
            epochs: 30,
            batch_size: 64,
            loss: Loss::Mse,
            balanced_commands: true,
            validation_fraction: 0.1,
            patience: Some(5),
            start: TrainingStart::Warm,
            action: ActionConfig::default(),
            trainer: TrainingPath::Auto,
        }
    }
}

impl NetworkLearnerConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.network.validate()?;
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::invalid("lr", self.lr, "must be finite and > 0"));
        }
        check_positive("epochs", self.epochs)?;
        check_positive("batch_size", self.batch_size)?;
        check_probability("validation_fraction", self.validation_fraction)?;
        if self.validation_fraction >= 1.0 {
            return Err(Error::invalid(
                "validation_fraction",
                self.validation_fraction,
                "must be < 1",
            ));
        }
        if let Some(p) = self.patience {
            check_positive("patience", p)?;
        }
        self.action.validate()
    }
}

/// Fits a [`NetworkPolicy`] by behaviour cloning. With
/// [`TrainingStart::Warm`] each fit continues from the previous one's weights
/// (and normalisation) when the input shape is unchanged.
#[derive(Debug, Clone, Default)]
pub struct NetworkLearner {
    config: NetworkLearnerConfig,
    previous: Option<(InputShape, Normalizer, BranchedNet<TrainingBackend>)>,
    history: Vec<EpochLoss>,
    early_stop: Option<EarlyStop>,
}

/// Early stopping that ends a fit within this many epochs draws a warning
/// ([`NetworkLearner::early_stop_warning`]): on a small task a network
/// stopped that soon is often far from trained.
pub const EARLY_STOP_WARNING_EPOCHS: usize = 10;

/// Where early stopping ended a fit ([`NetworkLearnerConfig::patience`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EarlyStop {
    /// Epochs run before it stopped.
    pub epochs_run: usize,
    /// The configured maximum ([`NetworkLearnerConfig::epochs`]).
    pub max_epochs: usize,
    /// The epoch (from 1) whose weights were kept: the best validation loss.
    pub best_epoch: usize,
}

/// Training and validation loss of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochLoss {
    /// Mean training loss over the epoch's batches (with dropout).
    pub train: f64,
    /// Validation loss of the deterministic pass (`None` without a validation split).
    pub validation: Option<f64>,
}

/// Host-side training arrays.
struct Arrays {
    features: Vec<f32>,
    pixels: Vec<f32>,
    labels: Vec<f32>,
    commands: Vec<usize>,
}

impl NetworkLearner {
    /// A learner with checked parameters.
    pub fn new(config: NetworkLearnerConfig) -> Result<Self> {
        config.validate()?;
        Ok(NetworkLearner {
            config,
            previous: None,
            history: Vec::new(),
            early_stop: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &NetworkLearnerConfig {
        &self.config
    }

    /// Per-epoch losses of the last fit.
    pub fn history(&self) -> &[EpochLoss] {
        &self.history
    }

    /// Where early stopping ended the last fit (`None`: it ran every epoch).
    pub fn early_stop(&self) -> Option<EarlyStop> {
        self.early_stop
    }

    /// A warning when early stopping ended the last fit within
    /// [`EARLY_STOP_WARNING_EPOCHS`] epochs, naming the settings to change
    /// (the CLI prints it; see the guide
    /// [`network_settings`](crate::guide::network_settings)).
    pub fn early_stop_warning(&self) -> Option<String> {
        let stop = self.early_stop?;
        (stop.epochs_run <= EARLY_STOP_WARNING_EPOCHS).then(|| {
            format!(
                "early stopping ended training after {} of {} epochs (the best validation loss was at epoch {}); \
                 a network stopped this soon is often far from trained on a small task: raise `patience` \
                 or set it to null, or lower `validation_fraction`, and compare with the linear learner",
                stop.epochs_run, stop.max_epochs, stop.best_epoch
            )
        })
    }

    fn shape_of(&self, dataset: &Dataset) -> Result<InputShape> {
        let first = dataset.frames().next().ok_or(Error::EmptyDataset {
            what: "NetworkLearner",
        })?;
        let image = first
            .observation
            .image
            .as_ref()
            .map(|i| [i.channels, i.height, i.width]);
        let shape = InputShape {
            features: first.observation.features.len(),
            image,
            actions: first.label.len(),
        };
        for f in dataset.frames() {
            let this = f
                .observation
                .image
                .as_ref()
                .map(|i| [i.channels, i.height, i.width]);
            if this != shape.image {
                return Err(Error::Inconsistent(format!(
                    "episode {}, step {}: camera image shape {this:?} differs from the first frame's {:?}",
                    f.episode, f.step, shape.image
                )));
            }
            if let Some(img) = &f.observation.image {
                if img.pixels.len() != img.channels * img.height * img.width {
                    return Err(Error::DimensionMismatch {
                        what: format!("image pixels at episode {}, step {}", f.episode, f.step),
                        expected: img.channels * img.height * img.width,
                        got: img.pixels.len(),
                    });
                }
            }
            if usize::from(f.observation.command) >= self.config.network.num_commands {
                return Err(Error::invalid(
                    "observation command",
                    f.observation.command,
                    "must be below num_commands",
                ));
            }
        }
        Ok(shape)
    }

    fn arrays(frames: &[&Frame], normalizer: &Normalizer) -> Arrays {
        let mut a = Arrays {
            features: Vec::new(),
            pixels: Vec::new(),
            labels: Vec::new(),
            commands: Vec::new(),
        };
        let mut x = Vec::new();
        for f in frames {
            normalizer.apply(&f.observation.features, &mut x);
            a.features.extend_from_slice(&x);
            if let Some(img) = &f.observation.image {
                a.pixels
                    .extend(img.pixels.iter().map(|&p| f32::from(p) / 255.0));
            }
            a.labels.extend_from_slice(&f.label);
            a.commands.push(usize::from(f.observation.command));
        }
        a
    }
}

fn batch_input<B: burn::tensor::backend::Backend>(
    a: &Arrays,
    idx: &[usize],
    shape: &InputShape,
    device: &B::Device,
) -> (NetInput<B>, Tensor<B, 2>) {
    let (f, n) = (shape.features, idx.len());
    let features: Vec<f32> = idx
        .iter()
        .flat_map(|&i| a.features[i * f..(i + 1) * f].iter().copied())
        .collect();
    let labels: Vec<f32> = idx
        .iter()
        .flat_map(|&i| {
            a.labels[i * shape.actions..(i + 1) * shape.actions]
                .iter()
                .copied()
        })
        .collect();
    let image = shape.image.map(|[c, h, w]| {
        let p = c * h * w;
        let px: Vec<f32> = idx
            .iter()
            .flat_map(|&i| a.pixels[i * p..(i + 1) * p].iter().copied())
            .collect();
        Tensor::from_data(TensorData::new(px, [n, c, h, w]), device)
    });
    (
        NetInput {
            features: Tensor::from_data(TensorData::new(features, [n, f]), device),
            image,
            commands: idx.iter().map(|&i| a.commands[i]).collect(),
        },
        Tensor::from_data(TensorData::new(labels, [n, shape.actions]), device),
    )
}

/// Host-side copies of the frames `idx` of `a`, for [`FastTrainer`].
#[derive(Default)]
struct HostBatch {
    pixels: Vec<f32>,
    features: Vec<f32>,
    labels: Vec<f32>,
    commands: Vec<usize>,
}

impl HostBatch {
    fn gather(&mut self, a: &Arrays, idx: &[usize], shape: &InputShape) {
        let (f, act) = (shape.features, shape.actions);
        let p = shape.image.map_or(0, |[c, h, w]| c * h * w);
        self.pixels.clear();
        self.features.clear();
        self.labels.clear();
        self.commands.clear();
        for &i in idx {
            self.pixels.extend_from_slice(&a.pixels[i * p..(i + 1) * p]);
            self.features
                .extend_from_slice(&a.features[i * f..(i + 1) * f]);
            self.labels
                .extend_from_slice(&a.labels[i * act..(i + 1) * act]);
            self.commands.push(a.commands[i]);
        }
    }

    fn batch(&self) -> Batch<'_> {
        Batch {
            pixels: &self.pixels,
            features: &self.features,
            labels: &self.labels,
            commands: &self.commands,
        }
    }
}

/// Frames per chunk of the fast path's validation pass (bounds its memory).
const VALIDATION_CHUNK: usize = 256;

fn scalar<B: burn::tensor::backend::Backend>(t: Tensor<B, 1>) -> Result<f64> {
    t.into_data()
        .convert::<f64>()
        .to_vec::<f64>()
        .ok()
        .and_then(|v| v.first().copied())
        .ok_or(Error::Model {
            what: "NetworkLearner",
            reason: "could not read the loss".into(),
        })
}

impl Learner for NetworkLearner {
    type Model = NetworkPolicy;

    fn fit(&mut self, dataset: &Dataset, seed: u64) -> Result<NetworkPolicy> {
        self.config.validate()?;
        let cfg = self.config.clone();
        let shape = self.shape_of(dataset)?;
        let layout = Layout::new(&cfg.network, &shape)?;
        let device = Default::default();
        let mut rng = rng_from_seed(derive_seed(seed, 0x7EA1));

        // Validation split over frames.
        let frames: Vec<&Frame> = dataset.frames().collect();
        let mut order: Vec<usize> = (0..frames.len()).collect();
        order.shuffle(&mut rng);
        let n_val = ((frames.len() as f64) * cfg.validation_fraction).floor() as usize;
        let n_val = if frames.len() - n_val == 0 { 0 } else { n_val };
        let (val_idx, train_idx) = order.split_at(n_val);

        let warm = match (&cfg.start, &self.previous) {
            (TrainingStart::Warm, Some((s, norm, net))) if *s == shape => {
                Some((norm.clone(), net.clone()))
            }
            _ => None,
        };
        let (normalizer, mut net) = match warm {
            Some(w) => w,
            None => {
                let train_frames = train_idx
                    .iter()
                    .map(|&i| frames[i].observation.features.as_slice());
                let normalizer = Normalizer::fit(train_frames, shape.features);
                let channels = shape.image.map_or(0, |[c, _, _]| c);
                let net = BranchedNet::<TrainingBackend>::init(
                    &cfg.network,
                    &layout,
                    channels,
                    shape.actions,
                    &mut rng,
                    &device,
                );
                (normalizer, net)
            }
        };
        let arrays = Self::arrays(&frames, &normalizer);
        let plan = DropoutPlan::new(&layout.sites(&cfg.network))?;

        // Frames of each command, for balanced batches.
        let mut by_command: Vec<Vec<usize>> = vec![Vec::new(); cfg.network.num_commands];
        for &i in train_idx {
            by_command[arrays.commands[i]].push(i);
        }
        let present: Vec<&Vec<usize>> = by_command.iter().filter(|v| !v.is_empty()).collect();

        let mut optim = AdamConfig::new().init::<TrainingBackend, BranchedNet<TrainingBackend>>();
        let mut fast = if cfg.trainer.is_fast() {
            Some(FastTrainer::from_net(&net, &shape)?)
        } else {
            None
        };
        let mut host = HostBatch::default();
        let batches = train_idx.len().div_ceil(cfg.batch_size);
        let mut best: Option<(f64, BranchedNet<TrainingBackend>)> = None;
        let mut since_best = 0;
        let mut best_epoch = 0;
        self.history.clear();
        self.early_stop = None;
        for epoch in 0..cfg.epochs {
            let mut epoch_order: Vec<usize> = train_idx.to_vec();
            epoch_order.shuffle(&mut rng);
            let mut train_loss = 0.0;
            for b in 0..batches {
                let idx: Vec<usize> = if cfg.balanced_commands && present.len() > 1 {
                    (0..cfg.batch_size.min(train_idx.len()))
                        .map(|_| {
                            let c = present[rng.random_range(0..present.len())];
                            c[rng.random_range(0..c.len())]
                        })
                        .collect()
                } else {
                    epoch_order
                        [b * cfg.batch_size..((b + 1) * cfg.batch_size).min(epoch_order.len())]
                        .to_vec()
                };
                if let Some(trainer) = fast.as_mut() {
                    host.gather(&arrays, &idx, &shape);
                    let masks = plan.draw(idx.len(), &mut rng);
                    train_loss += trainer.step(&host.batch(), &masks, cfg.loss, cfg.lr)?;
                    continue;
                }
                let (input, target) =
                    batch_input::<TrainingBackend>(&arrays, &idx, &shape, &device);
                let masks = plan.draw(idx.len(), &mut rng);
                let masks = BurnMasks::new(&masks, &layout, &device);
                let pred = net.forward(input, 1, &masks)?;
                let diff = pred - target;
                let loss = match cfg.loss {
                    Loss::Mse => diff.square().mean(),
                    Loss::L1 => diff.abs().mean(),
                };
                train_loss += scalar(loss.clone().detach())?;
                let grads = GradientsParams::from_grads(loss.backward(), &net);
                net = optim.step(cfg.lr, net, grads);
            }
            let validation = if val_idx.is_empty() {
                None
            } else if let Some(trainer) = fast.as_mut() {
                let mut total = 0.0;
                for chunk in val_idx.chunks(VALIDATION_CHUNK) {
                    host.gather(&arrays, chunk, &shape);
                    let identity = plan.identity(chunk.len());
                    total += trainer.loss(&host.batch(), &identity, cfg.loss)? * chunk.len() as f64;
                }
                Some(total / val_idx.len() as f64)
            } else {
                let inner = net.valid();
                let (input, target) = batch_input(&arrays, val_idx, &shape, &device);
                let identity = BurnMasks::new(&plan.identity(val_idx.len()), &layout, &device);
                let diff = inner.forward(input, 1, &identity)? - target;
                let loss = match cfg.loss {
                    Loss::Mse => diff.square().mean(),
                    Loss::L1 => diff.abs().mean(),
                };
                Some(scalar(loss)?)
            };
            self.history.push(EpochLoss {
                train: train_loss / batches.max(1) as f64,
                validation,
            });
            if let Some(v) = validation {
                if !v.is_finite() {
                    return Err(Error::Model {
                        what: "NetworkLearner",
                        reason: format!("validation loss became {v}; lower lr"),
                    });
                }
                if best.as_ref().is_none_or(|(b, _)| v < *b) {
                    if let Some(trainer) = &fast {
                        net = trainer.write_into(net, &device);
                    }
                    best = Some((v, net.clone()));
                    best_epoch = epoch + 1;
                    since_best = 0;
                } else {
                    since_best += 1;
                    if cfg.patience.is_some_and(|p| since_best >= p) {
                        if epoch + 1 < cfg.epochs {
                            self.early_stop = Some(EarlyStop {
                                epochs_run: epoch + 1,
                                max_epochs: cfg.epochs,
                                best_epoch,
                            });
                        }
                        break;
                    }
                }
            }
        }
        if let (Some(trainer), None) = (&fast, &best) {
            net = trainer.write_into(net, &device);
        }
        let net = best.map_or(net, |(_, n)| n);
        self.previous = Some((shape, normalizer.clone(), net.clone()));
        let mut policy =
            NetworkPolicy::new(cfg.network, shape, normalizer, net.valid(), cfg.action)?;
        crate::policy::Policy::reset(&mut policy, seed);
        Ok(policy)
    }
}
