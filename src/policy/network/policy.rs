//! The trained network as a [`Policy`], and its MC-Dropout sampler.

use std::borrow::Borrow;
use std::sync::{Arc, Mutex};

use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::fast::FastScratch;
use super::fast_cnn::FastCnnScratch;
use super::model::{BurnMasks, NetInput};
use super::{
    BranchedNet, DropoutPlan, FastCnn, FastMlp, InferenceBackend, InputShape, Layout, Masks,
    NetworkConfig,
};
use crate::env::{Action, Observation};
use crate::error::{check_finite, check_len};
use crate::limits::{check_count, MAX_SAMPLES};
use crate::policy::Policy;
use crate::rng::{derive_seed, rng_from_seed, UailRng};
use crate::samples::{mode_action, Binning, Samples};
use crate::{Error, Result};

/// How a [`NetworkPolicy`] turns the network into one action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionMode {
    /// The per-control mode `c*` of the MC-Dropout samples (the paper's choice).
    #[default]
    Mode,
    /// The mean of the MC-Dropout samples.
    Mean,
    /// One pass without dropout (its expectation under inverted dropout).
    Deterministic,
}

/// The action setting of a [`NetworkPolicy`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionConfig {
    /// Mode, mean, or deterministic pass.
    pub mode: ActionMode,
    /// MC-Dropout samples per action for `Mode` and `Mean` (`N`, default 20).
    pub samples: usize,
    /// Bins that define the mode.
    pub binning: Binning,
}

impl Default for ActionConfig {
    fn default() -> Self {
        ActionConfig {
            mode: ActionMode::Mode,
            samples: 20,
            binning: Binning::default(),
        }
    }
}

impl ActionConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_count("samples", self.samples, MAX_SAMPLES)?;
        self.binning.validate()
    }
}

/// Per-feature standardisation fitted on the training frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    /// Feature means.
    pub mean: Vec<f32>,
    /// Feature standard deviations (1 where a feature is constant).
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Fits on feature rows.
    pub fn fit<'a>(rows: impl Iterator<Item = &'a [f32]>, dim: usize) -> Self {
        let (mut sum, mut sq, mut n) = (vec![0.0f64; dim], vec![0.0f64; dim], 0usize);
        for r in rows {
            for (j, &v) in r.iter().enumerate() {
                sum[j] += f64::from(v);
                sq[j] += f64::from(v) * f64::from(v);
            }
            n += 1;
        }
        let n = n.max(1) as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .map(|(s, m)| {
                let sd = (s / n - m * m).max(0.0).sqrt();
                if sd > 1e-6 {
                    sd as f32
                } else {
                    1.0
                }
            })
            .collect();
        Normalizer {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        }
    }

    /// `(x - mean) / std` into `out`.
    pub fn apply(&self, x: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend(
            x.iter()
                .zip(&self.mean)
                .zip(&self.std)
                .map(|((v, m), s)| (v - m) / s),
        );
    }
}

/// A trained [`BranchedNet`] with its input normalisation and action setting.
///
/// Cloning is cheap and gives an independent sampler: clones share the
/// weights (the burn module behind a lock, the hand-written sampling paths
/// behind an `Arc`; none of them changes after construction) and own their
/// generator and buffers, so every thread can have its own.
#[derive(Debug, Clone)]
pub struct NetworkPolicy {
    pub(crate) config: NetworkConfig,
    pub(crate) shape: InputShape,
    pub(crate) layout: Layout,
    pub(crate) normalizer: Normalizer,
    /// Shared by clones: burn modules are `Send` but not `Sync`, and copying
    /// one per collection lane cost more than a round of small budget.
    net: Arc<Mutex<BranchedNet<InferenceBackend>>>,
    pub(crate) fast: Option<Arc<FastMlp>>,
    pub(crate) fast_cnn: Option<Arc<FastCnn>>,
    pub(crate) plan: DropoutPlan,
    pub(crate) action: ActionConfig,
    rng: UailRng,
    scratch: Scratch,
}

/// Reusable buffers of one sampler.
#[derive(Debug, Clone, Default)]
struct Scratch {
    masks: Masks,
    fast: FastScratch,
    cnn: FastCnnScratch,
    x: Vec<f32>,
    /// The normalised features of every observation of a call, back to back.
    xs: Vec<f32>,
    commands: Vec<usize>,
    pixels: Vec<f32>,
    out: Vec<f32>,
}

impl NetworkPolicy {
    pub(crate) fn new(
        config: NetworkConfig,
        shape: InputShape,
        normalizer: Normalizer,
        net: BranchedNet<InferenceBackend>,
        action: ActionConfig,
    ) -> Result<Self> {
        config.validate()?;
        action.validate()?;
        let layout = Layout::new(&config, &shape)?;
        check_len(
            || "normalizer".into(),
            shape.features,
            normalizer.mean.len(),
        )?;
        let plan = DropoutPlan::new(&layout.sites(&config))?;
        let fast = if net.convs.is_empty() && shape.image.is_none() {
            Some(Arc::new(FastMlp::from_net(&net)?))
        } else {
            None
        };
        let fast_cnn = match shape.image {
            Some(image) if !net.convs.is_empty() => {
                Some(Arc::new(FastCnn::from_net(&net, image, shape.features)?))
            }
            _ => None,
        };
        Ok(NetworkPolicy {
            config,
            shape,
            layout,
            normalizer,
            net: Arc::new(Mutex::new(net)),
            fast,
            fast_cnn,
            plan,
            action,
            rng: rng_from_seed(0),
            scratch: Scratch::default(),
        })
    }

    /// An untrained network with weights drawn from `seed` and identity
    /// normalisation: for benchmarks, tests, and as a starting point.
    pub fn init(
        config: NetworkConfig,
        shape: InputShape,
        action: ActionConfig,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let layout = Layout::new(&config, &shape)?;
        let mut rng = rng_from_seed(seed);
        let channels = shape.image.map_or(0, |[c, _, _]| c);
        let device = Default::default();
        let net = BranchedNet::init(&config, &layout, channels, shape.actions, &mut rng, &device);
        let normalizer = Normalizer {
            mean: vec![0.0; shape.features],
            std: vec![1.0; shape.features],
        };
        NetworkPolicy::new(config, shape, normalizer, net, action)
    }

    /// The architecture.
    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    /// What the network reads and writes.
    pub fn shape(&self) -> &InputShape {
        &self.shape
    }

    /// The action setting.
    pub fn action_config(&self) -> &ActionConfig {
        &self.action
    }

    /// A copy of the burn module (inference backend).
    pub fn net(&self) -> BranchedNet<InferenceBackend> {
        self.lock_net().clone()
    }

    /// The shared burn module. It is never written after construction, so a
    /// panic while another clone held it leaves it intact (no poisoning).
    fn lock_net(&self) -> std::sync::MutexGuard<'_, BranchedNet<InferenceBackend>> {
        self.net
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The dropout plan the sampler draws masks from.
    pub fn plan(&self) -> &DropoutPlan {
        &self.plan
    }

    /// Whether sampling runs on a hand-written path ([`FastMlp`] for feature
    /// networks, [`FastCnn`] for camera networks) rather than burn's.
    pub fn has_fast_path(&self) -> bool {
        self.fast.is_some() || self.fast_cnn.is_some()
    }

    /// The same weights with another action setting.
    pub fn with_action(mut self, action: ActionConfig) -> Result<Self> {
        action.validate()?;
        self.action = action;
        Ok(self)
    }

    /// The same weights sampled with other dropout rates (e.g. to study how
    /// the spread grows with `p`); the deterministic pass is unchanged.
    pub fn with_dropout(mut self, fc: f64, conv: f64) -> Result<Self> {
        let mut config = self.config.clone();
        config.dropout_fc = fc;
        config.dropout_conv = conv;
        config.validate()?;
        self.plan = DropoutPlan::new(&self.layout.sites(&config))?;
        self.config = config;
        Ok(self)
    }

    /// Checks an observation against the network's input shape.
    pub fn check(&self, o: &Observation) -> Result<()> {
        check_len(
            || "network observation features".into(),
            self.shape.features,
            o.features.len(),
        )?;
        check_finite(|| "network observation features".into(), &o.features)?;
        if usize::from(o.command) >= self.config.num_commands {
            return Err(Error::invalid(
                "observation command",
                o.command,
                "must be below the network's num_commands",
            ));
        }
        match (self.shape.image, &o.image) {
            (None, _) => Ok(()),
            (Some(_), None) => Err(Error::Inconsistent(
                "this network needs observations with a camera image".into(),
            )),
            (Some([c, h, w]), Some(img)) => {
                if [img.channels, img.height, img.width] != [c, h, w]
                    || img.pixels.len() != c * h * w
                {
                    return Err(Error::DimensionMismatch {
                        what: format!(
                            "camera image (network expects {c}x{h}x{w}, got {}x{}x{} with {} pixels)",
                            img.channels,
                            img.height,
                            img.width,
                            img.pixels.len()
                        ),
                        expected: c * h * w,
                        got: img.pixels.len(),
                    });
                }
                Ok(())
            }
        }
    }

    /// `n` MC-Dropout samples for one observation, masks drawn from `rng`.
    pub fn sample(
        &mut self,
        observation: &Observation,
        n: usize,
        rng: &mut UailRng,
    ) -> Result<Samples> {
        self.sample_batch(std::slice::from_ref(observation), n, rng)?
            .pop()
            .ok_or(Error::EmptyDataset {
                what: "NetworkPolicy::sample",
            })
    }

    /// `n` samples for each observation, in one batched pass: masks for all
    /// `observations.len() * n` rows are drawn from `rng` first.
    pub fn sample_batch(
        &mut self,
        observations: &[Observation],
        n: usize,
        rng: &mut UailRng,
    ) -> Result<Vec<Samples>> {
        check_count("samples", n, MAX_SAMPLES)?;
        for o in observations {
            self.check(o)?;
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        self.plan
            .draw_into(observations.len() * n, rng, &mut scratch.masks);
        let result = self.forward_into(observations, n, &mut scratch);
        let out = std::mem::take(&mut scratch.out);
        self.scratch = scratch;
        result?;
        let a = self.shape.actions;
        let mut sets = Vec::with_capacity(observations.len());
        let sets = out
            .chunks_exact(n * a)
            .try_for_each(|chunk| Samples::new(a, chunk.to_vec()).map(|s| sets.push(s)))
            .map(|()| sets);
        self.scratch.out = out;
        sets
    }

    /// `n` samples for each observation, each drawn from its own generator:
    /// entry `i` equals `sample(observations[i], n, rngs[i])` and leaves
    /// `rngs[i]` where that call leaves it, but all observations share one
    /// forward pass (each lane's masks are drawn from its generator into one
    /// set of masks first). Without a fast path, the lanes run one by one.
    pub fn sample_each(
        &mut self,
        observations: &[&Observation],
        n: usize,
        rngs: &mut [&mut UailRng],
    ) -> Vec<Result<Samples>> {
        if n == 0 || !self.has_fast_path() || observations.len() != rngs.len() {
            return observations
                .iter()
                .zip(rngs.iter_mut())
                .map(|(o, rng)| self.sample(o, n, rng))
                .collect();
        }
        // Lanes whose observation fails its check get `sample`'s error and
        // draw nothing, as `sample` draws nothing then.
        let mut results: Vec<Option<Result<Samples>>> = observations
            .iter()
            .map(|o| self.check(o).err().map(Err))
            .collect();
        let lanes: Vec<usize> = (0..observations.len())
            .filter(|&i| results[i].is_none())
            .collect();
        // Where each generator stands: ChaCha seeks back exactly, so the
        // fallback below needs no clone of its state.
        let saved: Vec<u128> = lanes.iter().map(|&i| rngs[i].get_word_pos()).collect();
        let mut scratch = std::mem::take(&mut self.scratch);
        self.plan.prepare(lanes.len() * n, &mut scratch.masks);
        for (k, &i) in lanes.iter().enumerate() {
            self.plan.draw_rows(&mut scratch.masks, k * n, n, rngs[i]);
        }
        let lane_observations: Vec<&Observation> = lanes.iter().map(|&i| observations[i]).collect();
        let pass = self.forward_into(&lane_observations, n, &mut scratch);
        let out = std::mem::take(&mut scratch.out);
        self.scratch = scratch;
        let a = self.shape.actions;
        match pass {
            Ok(()) => {
                for (k, &i) in lanes.iter().enumerate() {
                    let values = out[k * n * a..(k + 1) * n * a].to_vec();
                    results[i] = Some(Samples::new(a, values));
                }
            }
            Err(_) => {
                // Not expected after the checks; fall back to one lane at a
                // time from the generators' states before this call.
                for (&i, position) in lanes.iter().zip(saved) {
                    rngs[i].set_word_pos(position);
                    results[i] = Some(self.sample(observations[i], n, rngs[i]));
                }
            }
        }
        self.scratch.out = out;
        results
            .into_iter()
            .map(|r| {
                r.unwrap_or_else(|| {
                    Err(Error::Inconsistent(
                        "sample_each left a lane without samples".into(),
                    ))
                })
            })
            .collect()
    }

    /// Raw outputs `[observations.len() * copies, actions]` (row-major) under
    /// the given masks, on the fast path when there is one.
    pub fn forward_masked(
        &mut self,
        observations: &[Observation],
        copies: usize,
        masks: &Masks,
    ) -> Result<Vec<f32>> {
        for o in observations {
            self.check(o)?;
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.masks = masks.clone();
        let r = self.forward_into(observations, copies, &mut scratch);
        let out = std::mem::take(&mut scratch.out);
        self.scratch = scratch;
        r.map(|_| out)
    }

    /// [`forward_masked`](Self::forward_masked) on burn's ndarray backend
    /// (the reference the fast path is tested against).
    pub fn forward_masked_burn(
        &self,
        observations: &[Observation],
        copies: usize,
        masks: &Masks,
    ) -> Result<Vec<f32>> {
        for o in observations {
            self.check(o)?;
        }
        self.check_masks(masks, observations.len() * copies)?;
        self.burn_forward(observations, copies, masks)
    }

    fn check_masks(&self, masks: &Masks, rows: usize) -> Result<()> {
        check_len(|| "dropout mask sites".into(), self.plan.len(), masks.len())?;
        for site in 0..masks.len() {
            check_len(
                || format!("dropout mask width at site {site}"),
                self.plan.width(site),
                masks.width(site),
            )?;
        }
        check_len(|| "dropout mask rows".into(), rows, masks.rows())
    }

    fn forward_into<O: Borrow<Observation>>(
        &self,
        observations: &[O],
        copies: usize,
        s: &mut Scratch,
    ) -> Result<()> {
        self.check_masks(&s.masks, observations.len() * copies)?;
        if self.fast.is_none() && self.fast_cnn.is_none() {
            s.out = self.burn_forward(observations, copies, &s.masks)?;
            return Ok(());
        }
        let observations: Vec<&Observation> = observations.iter().map(Borrow::borrow).collect();
        // One pass over every observation: each weight block serves all rows.
        let a = self.shape.actions;
        s.out.resize(observations.len() * copies * a, 0.0);
        s.xs.clear();
        s.commands.clear();
        for o in &observations {
            self.normalizer.apply(&o.features, &mut s.x);
            s.xs.extend_from_slice(&s.x);
            s.commands.push(usize::from(o.command));
        }
        if let Some(fast) = &self.fast {
            fast.forward_many(
                &s.xs,
                &s.commands,
                copies,
                &s.masks,
                0,
                &mut s.out,
                &mut s.fast,
            )?;
        } else if let Some(fast) = &self.fast_cnn {
            s.pixels.clear();
            for o in &observations {
                if let Some(image) = &o.image {
                    s.pixels
                        .extend(image.pixels.iter().map(|&p| f32::from(p) / 255.0));
                }
            }
            fast.forward_many(
                &s.pixels,
                &s.xs,
                &s.commands,
                copies,
                &s.masks,
                0,
                &mut s.out,
                &mut s.cnn,
            )?;
        }
        Ok(())
    }

    fn burn_forward<O: Borrow<Observation>>(
        &self,
        observations: &[O],
        copies: usize,
        masks: &Masks,
    ) -> Result<Vec<f32>> {
        let observations: Vec<&Observation> = observations.iter().map(Borrow::borrow).collect();
        let device = Default::default();
        let m = observations.len();
        let f = self.shape.features;
        let mut features = Vec::with_capacity(m * f);
        let mut x = Vec::new();
        for o in &observations {
            self.normalizer.apply(&o.features, &mut x);
            features.extend_from_slice(&x);
        }
        let image = self.shape.image.map(|[c, h, w]| {
            let pixels: Vec<f32> = observations
                .iter()
                .flat_map(|o| {
                    o.image
                        .iter()
                        .flat_map(|i| i.pixels.iter().map(|&p| f32::from(p) / 255.0))
                })
                .collect();
            Tensor::<InferenceBackend, 4>::from_data(TensorData::new(pixels, [m, c, h, w]), &device)
        });
        let input = NetInput {
            features: Tensor::from_data(TensorData::new(features, [m, f]), &device),
            image,
            commands: observations
                .iter()
                .map(|o| usize::from(o.command))
                .collect(),
        };
        let masks = BurnMasks::new(masks, &self.layout, &device);
        let y = self.lock_net().forward(input, copies, &masks)?;
        y.into_data().to_vec::<f32>().map_err(|e| Error::Model {
            what: "BranchedNet forward",
            reason: format!("{e:?}"),
        })
    }

    /// The action this policy takes on a given draw of its MC-Dropout
    /// samples (their per-control mode or mean, clamped to [-1, 1]), or
    /// `None` when it acts on the deterministic pass. Lets a collector act on
    /// the very samples it scores instead of drawing a second set.
    pub fn action_from_samples(&self, samples: &Samples) -> Option<Result<Action>> {
        let action = match self.action.mode {
            ActionMode::Deterministic => return None,
            ActionMode::Mean => samples.mean(),
            ActionMode::Mode => mode_action(&self.action.binning, samples),
        };
        if action.len() != self.shape.actions {
            return Some(Err(Error::DimensionMismatch {
                what: "samples' action dimension".into(),
                expected: self.shape.actions,
                got: action.len(),
            }));
        }
        Some(Ok(action.into_iter().map(|x| x.clamp(-1.0, 1.0)).collect()))
    }

    fn act_many(&mut self, observations: &[Observation]) -> Result<Vec<Action>> {
        let a = self.shape.actions;
        let actions: Vec<Action> = match self.action.mode {
            ActionMode::Deterministic => {
                let masks = self.plan.identity(observations.len());
                let out = self.forward_masked(observations, 1, &masks)?;
                out.chunks_exact(a).map(<[f32]>::to_vec).collect()
            }
            mode => {
                let mut rng = std::mem::replace(&mut self.rng, rng_from_seed(0));
                let sets = self.sample_batch(observations, self.action.samples, &mut rng);
                self.rng = rng;
                sets?
                    .iter()
                    .map(|s| match mode {
                        ActionMode::Mean => s.mean(),
                        _ => mode_action(&self.action.binning, s),
                    })
                    .collect()
            }
        };
        Ok(actions
            .into_iter()
            .map(|v| v.into_iter().map(|x| x.clamp(-1.0, 1.0)).collect())
            .collect())
    }
}

impl Policy for NetworkPolicy {
    fn reset(&mut self, seed: u64) {
        self.rng = rng_from_seed(derive_seed(seed, 0xAC7));
    }

    fn act(&mut self, observation: &Observation) -> Result<Action> {
        Ok(self.act_many(std::slice::from_ref(observation))?.remove(0))
    }

    fn act_batch(&mut self, observations: &[Observation]) -> Result<Vec<Action>> {
        self.act_many(observations)
    }

    /// Its only state across calls is the generator `reset` seeds.
    fn fork(&self) -> Option<Box<dyn Policy + Send>> {
        Some(Box::new(self.clone()))
    }
}
