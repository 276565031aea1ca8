//! Training throughput of the feature and camera networks: behind
//! `uail bench train --json`.
//!
//! Each measurement times what [`NetworkLearner::fit`](super::NetworkLearner)
//! does per mini-batch — gather the batch's frames, draw its dropout masks,
//! forward, backward, Adam — on random frames, on the calling thread, for
//! both training paths: the hand-written CPU passes and burn's autodiff on
//! [`TrainingBackend`] (ndarray on the CPU, or the GPU backend in a build with
//! the `wgpu` or `cuda` feature).

use std::time::Instant;

use burn::module::AutodiffModule;
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::tensor::{Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::fast_train::{Batch, FastTrainer};
use super::model::{BurnMasks, NetInput};
use super::{BranchedNet, DropoutPlan, InputShape, Layout, Loss, NetworkConfig, TrainingBackend};
use crate::limits::{check_at_most, check_count};
use crate::rng::{rng_from_seed, UailRng};
use crate::Result;

/// What [`training_throughput`] measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainBenchConfig {
    /// Frames per mini-batch.
    pub batch: usize,
    /// Timed steps per repeat on the hand-written path.
    pub steps: usize,
    /// Timed steps per repeat on burn's path (slow on the CPU for the
    /// camera); 0 skips burn's path.
    pub burn_steps: usize,
    /// Untimed steps before each measurement.
    pub warmup: usize,
    /// Repeats; the median is reported.
    pub repeats: usize,
    /// Features of every frame (the camera network reads them beside the image).
    pub features: usize,
    /// `[channels, height, width]` of the camera network's image.
    pub image: [usize; 3],
    /// Adam learning rate.
    pub lr: f64,
    /// Seed of the weights, frames and masks.
    pub seed: u64,
}

impl Default for TrainBenchConfig {
    fn default() -> Self {
        TrainBenchConfig {
            batch: 64,
            steps: 30,
            burn_steps: 3,
            warmup: 3,
            repeats: 3,
            features: 28,
            image: [3, 64, 64],
            lr: 1e-3,
            seed: 0,
        }
    }
}

/// The largest mini-batch `uail bench train` times.
pub const MAX_BENCH_BATCH: usize = 4_096;
/// The most timed steps per repeat, on either path.
pub const MAX_BENCH_STEPS: usize = 1_000_000;
/// The most repeats.
pub const MAX_BENCH_REPEATS: usize = 100;

impl TrainBenchConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        // Bounds before anything is sized or counted from them (docs/LIMITS.md).
        check_count("batch", self.batch, MAX_BENCH_BATCH)?;
        check_count("steps", self.steps, MAX_BENCH_STEPS)?;
        check_at_most("burn_steps", self.burn_steps, MAX_BENCH_STEPS)?;
        check_at_most("warmup", self.warmup, MAX_BENCH_STEPS)?;
        check_count("repeats", self.repeats, MAX_BENCH_REPEATS)?;
        check_count("features", self.features, crate::dataset::MAX_DIM)?;
        for d in self.image {
            check_count("image", d, 4_096)?;
        }
        Ok(())
    }
}

/// One measured network and path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRate {
    /// `"features"` or `"camera"`.
    pub network: String,
    /// The architecture, e.g. `"28-128-128-4x2"`.
    pub architecture: String,
    /// `"fast"` (hand-written CPU passes) or `"burn"` (autodiff).
    pub path: String,
    /// Where the path ran: `"cpu"`, or burn's GPU backend's name.
    pub device: String,
    /// Training frames per second (median over repeats).
    pub frames_per_second: f64,
    /// Milliseconds per mini-batch step (median over repeats).
    pub ms_per_step: f64,
    /// Timed steps per repeat.
    pub steps: usize,
}

/// Everything [`training_throughput`] measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainBenchReport {
    /// The workload.
    pub config: TrainBenchConfig,
    /// One entry per network and path.
    pub rates: Vec<TrainRate>,
}

/// The device burn's training path runs on in this build.
fn burn_device() -> &'static str {
    if cfg!(feature = "cuda") {
        "cuda"
    } else if cfg!(feature = "wgpu") {
        "wgpu"
    } else {
        "cpu"
    }
}

struct Workload {
    name: &'static str,
    config: NetworkConfig,
    shape: InputShape,
    layout: Layout,
    pixels: Vec<f32>,
    features: Vec<f32>,
    labels: Vec<f32>,
    commands: Vec<usize>,
}

/// Frames in the random pool batches are drawn from.
const POOL: usize = 256;

impl Workload {
    fn new(
        name: &'static str,
        config: NetworkConfig,
        shape: InputShape,
        rng: &mut UailRng,
    ) -> Result<Self> {
        let layout = Layout::new(&config, &shape)?;
        let p = shape.image.map_or(0, |[c, h, w]| c * h * w);
        let pixels = (0..POOL * p).map(|_| rng.random_range(0.0..1.0)).collect();
        let features = (0..POOL * shape.features)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let labels = (0..POOL * shape.actions)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let commands = (0..POOL)
            .map(|_| rng.random_range(0..config.num_commands))
            .collect();
        Ok(Workload {
            name,
            config,
            shape,
            layout,
            pixels,
            features,
            labels,
            commands,
        })
    }

    fn architecture(&self) -> String {
        let mut parts = Vec::new();
        if let Some([c, h, w]) = self.shape.image {
            parts.push(format!("{c}x{h}x{w}"));
            for l in &self.config.conv {
                parts.push(format!("conv{}@{}s{}", l.channels, l.kernel, l.stride));
            }
            parts.push(format!("+{}", self.shape.features));
        } else {
            parts.push(self.shape.features.to_string());
        }
        parts.extend(self.config.hidden.iter().map(usize::to_string));
        parts.push(format!(
            "{}x{}",
            self.config.num_commands, self.shape.actions
        ));
        parts.join("-")
    }

    fn net(&self, seed: u64) -> BranchedNet<TrainingBackend> {
        let channels = self.shape.image.map_or(0, |[c, _, _]| c);
        BranchedNet::init(
            &self.config,
            &self.layout,
            channels,
            self.shape.actions,
            &mut rng_from_seed(seed),
            &Default::default(),
        )
    }

    /// The frames of batch `step` (consecutive pool frames, wrapping).
    fn gather(&self, step: usize, batch: usize, out: &mut HostFrames) {
        let (p, f, a) = (
            self.shape.image.map_or(0, |[c, h, w]| c * h * w),
            self.shape.features,
            self.shape.actions,
        );
        out.pixels.clear();
        out.features.clear();
        out.labels.clear();
        out.commands.clear();
        for j in 0..batch {
            let i = (step * batch + j) % POOL;
            out.pixels
                .extend_from_slice(&self.pixels[i * p..(i + 1) * p]);
            out.features
                .extend_from_slice(&self.features[i * f..(i + 1) * f]);
            out.labels
                .extend_from_slice(&self.labels[i * a..(i + 1) * a]);
            out.commands.push(self.commands[i]);
        }
    }
}

#[derive(Default)]
struct HostFrames {
    pixels: Vec<f32>,
    features: Vec<f32>,
    labels: Vec<f32>,
    commands: Vec<usize>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn rate(
    w: &Workload,
    path: &str,
    device: &str,
    seconds: Vec<f64>,
    steps: usize,
    batch: usize,
) -> TrainRate {
    let s = median(seconds);
    TrainRate {
        network: w.name.into(),
        architecture: w.architecture(),
        path: path.into(),
        device: device.into(),
        frames_per_second: (steps * batch) as f64 / s,
        ms_per_step: 1e3 * s / steps as f64,
        steps,
    }
}

fn fast_rate(w: &Workload, c: &TrainBenchConfig) -> Result<TrainRate> {
    let plan = DropoutPlan::new(&w.layout.sites(&w.config))?;
    let mut trainer = FastTrainer::from_net(&w.net(c.seed), &w.shape)?;
    let mut rng = rng_from_seed(c.seed ^ 0xBE7C);
    let mut host = HostFrames::default();
    let mut step = |i: usize, trainer: &mut FastTrainer, rng: &mut UailRng| -> Result<f64> {
        w.gather(i, c.batch, &mut host);
        let masks = plan.draw(c.batch, rng);
        let batch = Batch {
            pixels: &host.pixels,
            features: &host.features,
            labels: &host.labels,
            commands: &host.commands,
        };
        trainer.step(&batch, &masks, Loss::Mse, c.lr)
    };
    let mut seconds = Vec::with_capacity(c.repeats);
    let mut i = 0;
    for _ in 0..c.repeats {
        for _ in 0..c.warmup {
            step(i, &mut trainer, &mut rng)?;
            i += 1;
        }
        let t = Instant::now();
        for _ in 0..c.steps {
            std::hint::black_box(step(i, &mut trainer, &mut rng)?);
            i += 1;
        }
        seconds.push(t.elapsed().as_secs_f64());
    }
    Ok(rate(w, "fast", "cpu", seconds, c.steps, c.batch))
}

fn burn_rate(w: &Workload, c: &TrainBenchConfig) -> Result<TrainRate> {
    let plan = DropoutPlan::new(&w.layout.sites(&w.config))?;
    let device = Default::default();
    let mut net = w.net(c.seed);
    let mut optim = AdamConfig::new().init::<TrainingBackend, BranchedNet<TrainingBackend>>();
    let mut rng = rng_from_seed(c.seed ^ 0xBE7C);
    let mut host = HostFrames::default();
    let steps = c.burn_steps;
    let mut seconds = Vec::with_capacity(c.repeats);
    let mut i = 0;
    for _ in 0..c.repeats {
        let mut timed = 0.0;
        for s in 0..c.warmup.min(1) + steps {
            let t = Instant::now();
            w.gather(i, c.batch, &mut host);
            i += 1;
            let n = c.batch;
            let image = w.shape.image.map(|[ch, h, wd]| {
                Tensor::from_data(
                    TensorData::new(host.pixels.clone(), [n, ch, h, wd]),
                    &device,
                )
            });
            let input = NetInput {
                features: Tensor::from_data(
                    TensorData::new(host.features.clone(), [n, w.shape.features]),
                    &device,
                ),
                image,
                commands: host.commands.clone(),
            };
            let target: Tensor<TrainingBackend, 2> = Tensor::from_data(
                TensorData::new(host.labels.clone(), [n, w.shape.actions]),
                &device,
            );
            let masks = BurnMasks::new(&plan.draw(n, &mut rng), &w.layout, &device);
            let loss = (net.forward(input, 1, &masks)? - target).square().mean();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(c.lr, net, grads);
            // Wait for the backend (a GPU queues work) by reading one weight back.
            let _ = net.valid().trunk[0].weight.val().into_data();
            if s >= c.warmup.min(1) {
                timed += t.elapsed().as_secs_f64();
            }
        }
        seconds.push(timed);
    }
    Ok(rate(w, "burn", burn_device(), seconds, steps, c.batch))
}

/// Training frames per second of the default feature network (`features`
/// inputs, 128-128 trunk, 4 heads of 2) and the default camera network
/// (`image` plus `features`, the default convolutions), each on both paths.
pub fn training_throughput(config: &TrainBenchConfig) -> Result<TrainBenchReport> {
    config.validate()?;
    let mut rng = rng_from_seed(config.seed);
    let network = NetworkConfig::default();
    let feature = Workload::new(
        "features",
        network.clone(),
        InputShape {
            features: config.features,
            image: None,
            actions: 2,
        },
        &mut rng,
    )?;
    let camera = Workload::new(
        "camera",
        network,
        InputShape {
            features: config.features,
            image: Some(config.image),
            actions: 2,
        },
        &mut rng,
    )?;
    let mut rates = Vec::new();
    for w in [&feature, &camera] {
        rates.push(fast_rate(w, config)?);
        if config.burn_steps > 0 {
            rates.push(burn_rate(w, config)?);
        }
    }
    Ok(TrainBenchReport {
        config: config.clone(),
        rates,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_every_network_and_path() {
        let config = TrainBenchConfig {
            batch: 4,
            steps: 2,
            burn_steps: 1,
            warmup: 1,
            repeats: 1,
            image: [3, 16, 16],
            ..TrainBenchConfig::default()
        };
        let report = training_throughput(&config).unwrap();
        let names: Vec<(&str, &str)> = report
            .rates
            .iter()
            .map(|r| (r.network.as_str(), r.path.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                ("features", "fast"),
                ("features", "burn"),
                ("camera", "fast"),
                ("camera", "burn")
            ]
        );
        assert!(report
            .rates
            .iter()
            .all(|r| r.frames_per_second.is_finite() && r.frames_per_second > 0.0));
        assert_eq!(
            report.rates[2].architecture,
            "3x16x16-conv16@5s2-conv32@3s2-+28-128-128-4x2"
        );
        assert!(training_throughput(&TrainBenchConfig { batch: 0, ..config }).is_err());
    }
}
