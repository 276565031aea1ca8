//! Latency of one UAIL decision: MC-Dropout samples plus the paper's score.
//!
//! Behind `uail bench uncertainty --json`; the criterion bench
//! `benches/uncertainty.rs` measures the same workloads.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{McDropout, PaperScore, Samples, UncertaintyEstimator, UncertaintyScore};
use crate::env::Observation;
use crate::error::check_positive;
use crate::limits::{check_count, MAX_SAMPLES};
use crate::policy::network::{ActionConfig, InputShape, Masks, NetworkConfig, NetworkPolicy};
use crate::rng::{rng_from_seed, UailRng};
use crate::Result;

/// What [`decision_latency`] measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LatencyConfig {
    /// Observation features.
    pub features: usize,
    /// Trunk hidden widths.
    pub hidden: Vec<usize>,
    /// Dropout rate of the fully connected layers.
    pub dropout: f64,
    /// MC-Dropout samples per decision (`N`).
    pub samples: usize,
    /// Environments batched together in the batched measurement.
    pub batch: usize,
    /// Decisions timed per repeat (the batched case times `iterations / batch`
    /// batches, at least one).
    pub iterations: usize,
    /// Repeats; the median is reported.
    pub repeats: usize,
    /// Seed of the weights, inputs and masks.
    pub seed: u64,
}

impl Default for LatencyConfig {
    fn default() -> Self {
        LatencyConfig {
            features: 16,
            hidden: vec![128, 128],
            dropout: 0.5,
            samples: 20,
            batch: 64,
            iterations: 2000,
            repeats: 5,
            seed: 0,
        }
    }
}

impl LatencyConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_positive("features", self.features)?;
        check_count("samples", self.samples, MAX_SAMPLES)?;
        check_positive("batch", self.batch)?;
        check_positive("iterations", self.iterations)?;
        check_positive("repeats", self.repeats)
    }
}

/// Measured latencies, microseconds per decision (median over repeats), on
/// the calling thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    /// The workload.
    pub config: LatencyConfig,
    /// The network, e.g. "16-128-128-4x2".
    pub network: String,
    /// Whether the hand-written sampling path was used.
    pub fast_path: bool,
    /// One decision: `N` samples of one observation + [`PaperScore`].
    pub single_us: f64,
    /// One decision when `batch` environments are sampled in one call.
    pub batched_us_per_decision: f64,
    /// `single_us` in CPU time of the measuring thread (Linux
    /// `/proc/thread-self/schedstat`; `None` elsewhere). On a shared machine
    /// wall-clock time also counts the time other processes held the core.
    pub single_cpu_us: Option<f64>,
    /// `batched_us_per_decision` in CPU time of the measuring thread.
    pub batched_cpu_us_per_decision: Option<f64>,
    /// The same single decision's samples through burn's ndarray forward pass
    /// (the reference the fast path replaces), for comparison.
    pub burn_single_us: f64,
    /// One decision of the default camera network (3×64×64 raster plus
    /// 5 features, as the driving simulator's camera mode gives) on its
    /// hand-written path ([`FastCnn`](crate::policy::network::FastCnn)).
    pub camera_single_us: f64,
    /// `camera_single_us` in CPU time of the measuring thread.
    pub camera_single_cpu_us: Option<f64>,
    /// One camera decision when `batch` environments are sampled in one
    /// call, each with its own generator (as the batched collector calls
    /// [`UncertaintyEstimator::sample_each`]).
    pub camera_batched_us_per_decision: f64,
    /// `camera_batched_us_per_decision` in CPU time of the measuring thread.
    pub camera_batched_cpu_us_per_decision: Option<f64>,
    /// The same camera decision's samples through burn's forward pass.
    pub camera_burn_single_us: f64,
    /// Target for `camera_single_us` (issue 13).
    pub target_camera_single_us: f64,
    /// Target for `single_us` (issue 4).
    pub target_single_us: f64,
    /// Target for `batched_us_per_decision` (issue 4).
    pub target_batched_us: f64,
}

/// Nanoseconds the calling thread has run on a CPU, where the OS tells.
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn median_opt(v: Vec<Option<f64>>) -> Option<f64> {
    let v: Option<Vec<f64>> = v.into_iter().collect();
    v.filter(|v| !v.is_empty()).map(median)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn cpu_us(start: Option<u64>, decisions: usize) -> Option<f64> {
    let (start, end) = (start?, thread_cpu_ns()?);
    Some(end.saturating_sub(start) as f64 / 1e3 / decisions as f64)
}

/// The default feature network of the benchmark, untrained (weights from `seed`).
pub fn bench_network(config: &LatencyConfig) -> Result<NetworkPolicy> {
    let network = NetworkConfig {
        hidden: config.hidden.clone(),
        dropout_fc: config.dropout,
        ..NetworkConfig::default()
    };
    let shape = InputShape {
        features: config.features,
        image: None,
        actions: 2,
    };
    NetworkPolicy::init(network, shape, ActionConfig::default(), config.seed)
}

/// `count` observations with pseudo-random features and commands.
pub fn bench_observations(features: usize, count: usize, rng: &mut UailRng) -> Vec<Observation> {
    use rand::Rng;
    (0..count)
        .map(|i| Observation {
            features: (0..features).map(|_| rng.random_range(-1.0..1.0)).collect(),
            image: None,
            command: (i % 4) as u8,
        })
        .collect()
}

/// Times one decision alone and batched, as `uail bench uncertainty` reports.
pub fn decision_latency(config: &LatencyConfig) -> Result<LatencyReport> {
    config.validate()?;
    let policy = bench_network(config)?;
    let network = format!(
        "{}-{}-{}x2",
        config.features,
        config
            .hidden
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join("-"),
        policy.config().num_commands
    );
    let fast_path = policy.has_fast_path();
    let score = PaperScore::default();
    let mut rng = rng_from_seed(config.seed ^ 0xBE7C);
    let observations = bench_observations(config.features, config.batch, &mut rng);
    let mut estimator = McDropout::new(policy.clone(), config.samples)?;

    let mut single = Vec::new();
    let mut single_cpu = Vec::new();
    let mut previous: Option<Samples> = None;
    let mut sink = 0.0;
    for repeat in 0..=config.repeats {
        let start = Instant::now();
        let cpu = thread_cpu_ns();
        for i in 0..config.iterations {
            let obs = &observations[i % observations.len()];
            let now = estimator.sample(obs, &mut rng)?;
            sink += score.score(&now, previous.as_ref())?;
            previous = Some(now);
        }
        // Repeat 0 warms caches and buffers.
        if repeat > 0 {
            single.push(start.elapsed().as_secs_f64() * 1e6 / config.iterations as f64);
            single_cpu.push(cpu_us(cpu, config.iterations));
        }
    }

    let batches = (config.iterations / config.batch).max(1);
    let mut batched = Vec::new();
    let mut batched_cpu = Vec::new();
    let mut previous: Vec<Samples> = estimator.sample_batch(&observations, &mut rng)?;
    for repeat in 0..=config.repeats {
        let start = Instant::now();
        let cpu = thread_cpu_ns();
        for _ in 0..batches {
            let now = estimator.sample_batch(&observations, &mut rng)?;
            for (n, p) in now.iter().zip(&previous) {
                sink += score.score(n, Some(p))?;
            }
            previous = now;
        }
        if repeat > 0 {
            batched.push(start.elapsed().as_secs_f64() * 1e6 / (batches * config.batch) as f64);
            batched_cpu.push(cpu_us(cpu, batches * config.batch));
        }
    }

    let plan = policy.plan().clone();
    let burn_iterations = (config.iterations / 10).max(1);
    let mut burn = Vec::new();
    let mut masks = Masks::default();
    for repeat in 0..=config.repeats.min(3) {
        let start = Instant::now();
        for i in 0..burn_iterations {
            let obs = std::slice::from_ref(&observations[i % observations.len()]);
            plan.draw_into(config.samples, &mut rng, &mut masks);
            let out = policy.forward_masked_burn(obs, config.samples, &masks)?;
            let now = Samples::new(2, out)?;
            sink += score.score(&now, None)?;
        }
        if repeat > 0 {
            burn.push(start.elapsed().as_secs_f64() * 1e6 / burn_iterations as f64);
        }
    }
    let camera = camera_latency(config, &score, &mut sink)?;
    std::hint::black_box(sink);
    Ok(LatencyReport {
        config: config.clone(),
        network,
        fast_path,
        single_us: median(single),
        batched_us_per_decision: median(batched),
        single_cpu_us: median_opt(single_cpu),
        batched_cpu_us_per_decision: median_opt(batched_cpu),
        burn_single_us: median(burn),
        camera_single_us: camera.single_us,
        camera_single_cpu_us: camera.single_cpu_us,
        camera_batched_us_per_decision: camera.batched_us,
        camera_batched_cpu_us_per_decision: camera.batched_cpu_us,
        camera_burn_single_us: camera.burn_us,
        target_camera_single_us: 500.0,
        target_single_us: 50.0,
        target_batched_us: 10.0,
    })
}

/// Medians of the camera measurements, microseconds per decision.
struct CameraLatency {
    single_us: f64,
    single_cpu_us: Option<f64>,
    batched_us: f64,
    batched_cpu_us: Option<f64>,
    burn_us: f64,
}

/// Camera decisions on the fast path (alone, and `batch` lanes with a
/// generator each in one call) and on burn's.
fn camera_latency(
    config: &LatencyConfig,
    score: &PaperScore,
    sink: &mut f64,
) -> Result<CameraLatency> {
    use crate::env::Image;
    let shape = InputShape {
        features: 5,
        image: Some([3, 64, 64]),
        actions: 2,
    };
    let network = NetworkConfig {
        dropout_fc: config.dropout,
        ..NetworkConfig::default()
    };
    let policy = NetworkPolicy::init(network, shape, ActionConfig::default(), config.seed)?;
    let mut estimator = McDropout::new(policy.clone(), config.samples)?;
    let mut rng = rng_from_seed(config.seed ^ 0xCA3E);
    let observations: Vec<Observation> = (0..8)
        .map(|i| {
            let mut image = Image::zeros(3, 64, 64);
            for (j, p) in image.pixels.iter_mut().enumerate() {
                *p = ((j * 7 + i * 131) % 256) as u8;
            }
            Observation {
                features: vec![0.5, 1.0, 0.0, 0.0, 0.0],
                image: Some(image),
                command: (i % 4) as u8,
            }
        })
        .collect();
    let iterations = (config.iterations / 20).clamp(1, 200);
    let burn_iterations = (config.iterations / 500).clamp(1, 40);
    let lanes: Vec<&Observation> = (0..config.batch)
        .map(|i| &observations[i % observations.len()])
        .collect();
    let mut lane_rngs: Vec<UailRng> = (0..config.batch)
        .map(|i| rng_from_seed(crate::rng::derive_seed(config.seed, i as u64)))
        .collect();
    let batches = (iterations / config.batch).max(1);
    let (mut single, mut single_cpu, mut batched, mut batched_cpu, mut burn) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut masks = Masks::default();
    for repeat in 0..=config.repeats.min(3) {
        let start = Instant::now();
        let cpu = thread_cpu_ns();
        for i in 0..iterations {
            let now = estimator.sample(&observations[i % observations.len()], &mut rng)?;
            *sink += score.score(&now, None)?;
        }
        let single_us = start.elapsed().as_secs_f64() * 1e6 / iterations as f64;
        let single_cpu_us = cpu_us(cpu, iterations);
        let start = Instant::now();
        let cpu = thread_cpu_ns();
        for _ in 0..batches {
            let mut rngs: Vec<&mut UailRng> = lane_rngs.iter_mut().collect();
            for set in estimator.sample_each(&lanes, &mut rngs) {
                *sink += score.score(&set?, None)?;
            }
        }
        let decisions = batches * config.batch;
        let batched_us = start.elapsed().as_secs_f64() * 1e6 / decisions as f64;
        let batched_cpu_us = cpu_us(cpu, decisions);
        let start = Instant::now();
        for i in 0..burn_iterations {
            let obs = std::slice::from_ref(&observations[i % observations.len()]);
            policy
                .plan()
                .draw_into(config.samples, &mut rng, &mut masks);
            let out = policy.forward_masked_burn(obs, config.samples, &masks)?;
            *sink += score.score(&Samples::new(2, out)?, None)?;
        }
        // Repeat 0 warms caches and buffers.
        if repeat > 0 {
            single.push(single_us);
            single_cpu.push(single_cpu_us);
            batched.push(batched_us);
            batched_cpu.push(batched_cpu_us);
            burn.push(start.elapsed().as_secs_f64() * 1e6 / burn_iterations as f64);
        }
    }
    Ok(CameraLatency {
        single_us: median(single),
        single_cpu_us: median_opt(single_cpu),
        batched_us: median(batched),
        batched_cpu_us: median_opt(batched_cpu),
        burn_us: median(burn),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_is_filled_and_serialises() {
        let config = LatencyConfig {
            hidden: vec![8],
            batch: 4,
            iterations: 8,
            repeats: 1,
            ..LatencyConfig::default()
        };
        let report = decision_latency(&config).unwrap();
        assert!(
            report.single_us > 0.0
                && report.batched_us_per_decision > 0.0
                && report.burn_single_us > 0.0
                && report.camera_single_us > 0.0
                && report.camera_burn_single_us > 0.0
                && report.camera_batched_us_per_decision > 0.0
        );
        assert!(report.fast_path);
        assert_eq!(report.network, "16-8-4x2");
        let json = serde_json::to_string(&report).unwrap();
        assert!(json.contains("batched_us_per_decision"));
        assert!(decision_latency(&LatencyConfig {
            samples: 0,
            ..config
        })
        .is_err());
    }
}
