//! Frames per second of the whole UAIL collection loop, behind
//! `uail bench collect --json`.
//!
//! One frame is everything `uail collect --algorithm uail` does per step: the
//! driving simulator (town1, its NPC traffic, the weather cycle), the expert's
//! action, `N` MC-Dropout samples of the default branched network, the paper's
//! score, UAIL's gate, and the labelled frame handed to an in-memory
//! [`Dataset`]. It is timed on the sequential [`Collector`] and on the
//! [`BatchedCollector`] over `K` environments, on the calling thread, for
//! feature and camera observations.
//!
//! The network is freshly initialised, not trained: the work per frame does
//! not depend on the weights. UAIL's η decides who drives, and with it how
//! episodes run (an untrained agent crashes soon, its episodes are short and
//! resets frequent); it is part of the report.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{CycleExpert, WeatherCycle};
use crate::aggregation::{BatchedCollector, Budget, Collector, Speculation, Uail, UailConfig};
use crate::dataset::Dataset;
use crate::drive::{Difficulty, DriveConfig, ExpertConfig, ObservationMode, Town, Weather};
use crate::env::Environment;
use crate::error::check_positive;
use crate::limits::{check_count, MAX_SAMPLES};
use crate::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use crate::uncertainty::{McDropout, PaperScore, UncertaintyEstimator, UncertaintyScore};
use crate::Result;

/// What [`collection_throughput`] measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollectBenchConfig {
    /// Town.
    pub town: String,
    /// NPC cars per environment.
    pub npcs: usize,
    /// The simulator's difficulty preset.
    pub difficulty: Difficulty,
    /// MC-Dropout samples per frame (`N`).
    pub samples: usize,
    /// UAIL's threshold on the windowed paper score (window 5).
    pub eta: f64,
    /// Environments of the batched collector (`K`).
    pub envs: usize,
    /// When the batched collector starts an episode it may discard.
    pub speculation: Speculation,
    /// Timed frames per repeat with feature observations.
    pub feature_frames: usize,
    /// Timed frames per repeat with camera observations.
    pub camera_frames: usize,
    /// Repeats; the median is reported.
    pub repeats: usize,
    /// Seed of the weights and of the collection.
    pub seed: u64,
}

impl Default for CollectBenchConfig {
    fn default() -> Self {
        CollectBenchConfig {
            town: "town1".into(),
            npcs: 20,
            difficulty: Difficulty::default(),
            samples: 20,
            eta: 0.0,
            envs: 64,
            speculation: Speculation::default(),
            feature_frames: 50_000,
            camera_frames: 3_000,
            repeats: 3,
            seed: 0,
        }
    }
}

impl CollectBenchConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_count("samples", self.samples, MAX_SAMPLES)?;
        check_positive("envs", self.envs)?;
        check_positive("feature_frames", self.feature_frames)?;
        check_positive("camera_frames", self.camera_frames)?;
        check_positive("repeats", self.repeats)?;
        if self.eta.is_nan() || self.eta < 0.0 {
            return Err(crate::Error::invalid("eta", self.eta, "must be >= 0"));
        }
        Ok(())
    }
}

/// One measured configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectRate {
    /// `features` or `camera`.
    pub observation: String,
    /// `sequential` or `batched`.
    pub collector: String,
    /// Environments stepped together (1 for the sequential collector).
    pub envs: usize,
    /// Frames per second of wall time (median over repeats).
    pub frames_per_second: f64,
    /// Frames per second of the calling thread's CPU time (Linux
    /// `/proc/thread-self/schedstat`; `None` elsewhere): on a shared machine
    /// wall time also counts the time other processes held the core.
    pub frames_per_cpu_second: Option<f64>,
    /// Frames per repeat.
    pub frames: usize,
    /// Frames the environments stepped per repeat: `frames` plus those of
    /// episodes the batched collector ran past the budget and discarded.
    pub frames_run: usize,
    /// Episodes per repeat.
    pub episodes: usize,
    /// Labels per repeat.
    pub labels: usize,
    /// The share of frames the expert drove.
    pub expert_share: f64,
}

/// [`collection_throughput`]'s result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectBenchReport {
    /// The workload.
    pub config: CollectBenchConfig,
    /// Whether the batched rounds equalled the sequential ones (statistics
    /// and dataset), checked on every repeat.
    pub identical: bool,
    /// One entry per observation mode and collector.
    pub rates: Vec<CollectRate>,
    /// Targets of issue 13, frames/s on one core: features, camera (K = 64).
    pub target_features_fps: f64,
    /// See `target_features_fps`.
    pub target_camera_fps: f64,
}

fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times the UAIL collection loop; see the [module docs](self).
pub fn collection_throughput(config: &CollectBenchConfig) -> Result<CollectBenchReport> {
    config.validate()?;
    let town = Town::named_or_file(&config.town)?;
    let mut rates = Vec::new();
    let mut identical = true;
    for (mode, frames) in [
        (ObservationMode::Features, config.feature_frames),
        (ObservationMode::Camera, config.camera_frames),
    ] {
        let drive = DriveConfig {
            observation: mode,
            difficulty: config.difficulty,
            ..DriveConfig::default()
        };
        let world = || WeatherCycle::new(&town, &drive, config.npcs, &Weather::TRAIN);
        let first = world()?.reset(0)?;
        let shape = InputShape {
            features: first.features.len(),
            image: first
                .image
                .as_ref()
                .map(|i| [i.channels, i.height, i.width]),
            actions: 2,
        };
        let policy = NetworkPolicy::init(
            NetworkConfig::default(),
            shape,
            ActionConfig::default(),
            config.seed,
        )?;
        let score = PaperScore::default();
        let budget = Budget::frames(frames);
        let name = match mode {
            ObservationMode::Features => "features",
            ObservationMode::Camera => "camera",
        };
        let mut envs = (0..config.envs)
            .map(|_| world())
            .collect::<Result<Vec<_>>>()?;
        let experts = (0..config.envs)
            .map(|_| CycleExpert::new(ExpertConfig::default()))
            .collect::<Result<Vec<_>>>()?;
        let mut single_env = world()?;
        let mut single_expert = CycleExpert::new(ExpertConfig::default())?;
        let mut batched = BatchedCollector::new(std::mem::take(&mut envs), experts)?
            .speculation(config.speculation);
        let mut seq_samples = (Vec::new(), Vec::new());
        let mut bat_samples = (Vec::new(), Vec::new());
        let mut seq_last = None;
        let mut bat_last = None;
        let mut bat_run = 0;
        for repeat in 0..config.repeats {
            let seed = config.seed.wrapping_add(repeat as u64);
            for is_batched in [false, true] {
                let mut gate = Uail::new(UailConfig {
                    eta: config.eta,
                    window: 5,
                })?;
                let mut agent = policy.clone();
                let mut estimator = McDropout::new(policy.clone(), config.samples)?;
                let mut dataset = Dataset::new();
                let (wall, cpu) = (Instant::now(), thread_cpu_ns());
                let stats = if is_batched {
                    batched.collect(
                        &mut agent,
                        Some((&mut estimator as &mut dyn UncertaintyEstimator, &score)),
                        &mut gate,
                        &budget,
                        0,
                        seed,
                        &mut dataset,
                    )?
                } else {
                    Collector::new(&mut single_env, &mut single_expert).collect(
                        &mut agent,
                        Some((
                            &mut estimator as &mut dyn UncertaintyEstimator,
                            &score as &dyn UncertaintyScore,
                        )),
                        &mut gate,
                        &budget,
                        0,
                        seed,
                        &mut dataset,
                    )?
                };
                let seconds = wall.elapsed().as_secs_f64();
                if is_batched {
                    bat_run = batched.frames_run();
                }
                let cpu_seconds = thread_cpu_ns()
                    .zip(cpu)
                    .map(|(b, a)| b.saturating_sub(a) as f64 * 1e-9);
                let (samples, last) = if is_batched {
                    (&mut bat_samples, &mut bat_last)
                } else {
                    (&mut seq_samples, &mut seq_last)
                };
                samples.0.push(stats.frames as f64 / seconds);
                samples
                    .1
                    .push(cpu_seconds.map(|c| stats.frames as f64 / c.max(1e-9)));
                *last = Some((stats, dataset));
            }
            identical &= seq_last == bat_last;
        }
        for (collector, k, (wall, cpu), last, run) in [
            ("sequential", 1, seq_samples, seq_last, None),
            ("batched", config.envs, bat_samples, bat_last, Some(bat_run)),
        ] {
            let stats = last.map(|(s, _)| s).unwrap_or_default();
            let frames_run = run.unwrap_or(stats.frames);
            let cpu: Option<Vec<f64>> = cpu.into_iter().collect();
            rates.push(CollectRate {
                observation: name.into(),
                collector: collector.into(),
                envs: k,
                frames_per_second: median(wall),
                frames_per_cpu_second: cpu.filter(|v| !v.is_empty()).map(median),
                frames: stats.frames,
                frames_run,
                episodes: stats.episodes,
                labels: stats.labels,
                expert_share: stats.expert_share(),
            });
        }
    }
    Ok(CollectBenchReport {
        config: config.clone(),
        identical,
        rates,
        target_features_fps: 100_000.0,
        target_camera_fps: 2_000.0,
    })
}
