//! `uail bench`: throughput benchmarks with machine-readable output.

use clap::{Args, Subcommand};

use crate::aggregation::Speculation;
use crate::drive::bench::{throughput, ThroughputConfig};
use crate::policy::network::bench::{
    training_throughput, TrainBenchConfig, MAX_BENCH_BATCH, MAX_BENCH_REPEATS, MAX_BENCH_STEPS,
};
use crate::reproduce::collect_bench::{collection_throughput, CollectBenchConfig};
use crate::uncertainty::bench::{decision_latency, LatencyConfig};
use crate::Result;

/// Arguments of `uail bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// What to measure.
    #[command(subcommand)]
    pub what: BenchWhat,
}

/// The benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Driving-simulator frames per second, per observation mode, on one thread.
    Env {
        /// Town.
        #[arg(long, default_value = "town1")]
        town: String,
        /// NPC cars.
        #[arg(long, default_value_t = 20, value_parser = super::bounds::count0(super::bounds::MAX_NPCS))]
        npcs: usize,
        /// Timed frames per observation mode.
        #[arg(long, default_value_t = 200_000, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
        frames: usize,
        /// The simulator's difficulty preset: easy, paper or hard.
        #[arg(long, default_value = "easy", value_parser = super::bounds::parse_difficulty)]
        difficulty: crate::drive::Difficulty,
        /// Walkers crossing the roads (default: the preset's, 40 in `hard`).
        #[arg(long, value_parser = super::bounds::count0(crate::drive::env::MAX_PEDESTRIANS as u64))]
        pedestrians: Option<usize>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Time per decision of the default feature network: 20 MC-Dropout
    /// samples plus the paper's score, alone and batched over environments.
    Uncertainty {
        /// Timed decisions per repeat.
        #[arg(long, default_value_t = 20_000, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
        iterations: usize,
        /// Environments batched together.
        #[arg(long, default_value_t = 64, value_parser = super::bounds::count(super::bounds::MAX_BATCH))]
        batch: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Frames per second of the whole UAIL collection loop (simulator, expert,
    /// 20 MC-Dropout samples, the paper's score, the gate, labels to memory),
    /// features and camera, sequential and batched over --envs environments,
    /// on one thread.
    Collect {
        /// Environments of the batched collector.
        #[arg(long, default_value_t = 64, value_parser = super::bounds::count(super::bounds::MAX_BATCH))]
        envs: usize,
        /// When the batched collector starts an episode it may discard:
        /// `estimated` (while an estimate of the frames before it is below
        /// the budget) or `bound` (while a lower bound is).
        #[arg(long, default_value = "estimated", value_parser = parse_speculation)]
        speculation: Speculation,
        /// Timed frames per repeat with feature observations.
        #[arg(long, default_value_t = 50_000, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
        feature_frames: usize,
        /// Timed frames per repeat with camera observations.
        #[arg(long, default_value_t = 3_000, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
        camera_frames: usize,
        /// UAIL's threshold on the windowed paper score (0: the expert drives
        /// every frame; the agent's samples and score are computed all the same).
        #[arg(long, default_value_t = 0.0, value_parser = super::bounds::finite_non_negative())]
        eta: f64,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 3, value_parser = super::bounds::count(100))]
        repeats: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Training frames per second of the default feature and camera
    /// networks (batch 64, Adam), on the hand-written CPU path and on burn's
    /// (the GPU in a build with `wgpu` or `cuda`).
    Train {
        /// Timed mini-batch steps per repeat (hand-written path).
        #[arg(long, default_value_t = 30, value_parser = super::bounds::count(MAX_BENCH_STEPS as u64))]
        steps: usize,
        /// Timed steps per repeat on burn's path (0: skip it).
        #[arg(long, default_value_t = 3, value_parser = super::bounds::count0(MAX_BENCH_STEPS as u64))]
        burn_steps: usize,
        /// Frames per mini-batch.
        #[arg(long, default_value_t = 64, value_parser = super::bounds::count(MAX_BENCH_BATCH as u64))]
        batch: usize,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 3, value_parser = super::bounds::count(MAX_BENCH_REPEATS as u64))]
        repeats: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn parse_speculation(s: &str) -> std::result::Result<Speculation, String> {
    match s {
        "estimated" => Ok(Speculation::Estimated),
        "bound" => Ok(Speculation::Bound),
        other => Err(format!("`{other}`: expected `estimated` or `bound`")),
    }
}

/// Runs `uail bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchWhat::Collect {
            envs,
            speculation,
            feature_frames,
            camera_frames,
            eta,
            repeats,
            json,
        } => {
            let report = collection_throughput(&CollectBenchConfig {
                envs: *envs,
                speculation: *speculation,
                feature_frames: *feature_frames,
                camera_frames: *camera_frames,
                eta: *eta,
                repeats: *repeats,
                ..CollectBenchConfig::default()
            })?;
            if *json {
                return super::print_json(&report);
            }
            for r in &report.rates {
                outln!(
                    "{} {} (K = {}): {:.0} frames/s ({} frames, {} run, {} episodes, expert drove {:.0}%)",
                    r.observation,
                    r.collector,
                    r.envs,
                    r.frames_per_second,
                    r.frames,
                    r.frames_run,
                    r.episodes,
                    100.0 * r.expert_share
                )?;
            }
            outln!(
                "batched equals sequential: {}; targets: {:.0} frames/s (features), {:.0} (camera)",
                report.identical,
                report.target_features_fps,
                report.target_camera_fps
            )?;
            Ok(())
        }
        BenchWhat::Train {
            steps,
            burn_steps,
            batch,
            repeats,
            json,
        } => {
            let report = training_throughput(&TrainBenchConfig {
                steps: *steps,
                burn_steps: *burn_steps,
                batch: *batch,
                repeats: *repeats,
                ..TrainBenchConfig::default()
            })?;
            if *json {
                return super::print_json(&report);
            }
            for r in &report.rates {
                outln!(
                    "{} ({}), {} path on {}: {:.0} frames/s ({:.2} ms per batch of {})",
                    r.network,
                    r.architecture,
                    r.path,
                    r.device,
                    r.frames_per_second,
                    r.ms_per_step,
                    batch
                )?;
            }
            Ok(())
        }
        BenchWhat::Env {
            town,
            npcs,
            frames,
            difficulty,
            pedestrians,
            json,
        } => {
            let report = throughput(&ThroughputConfig {
                town: town.clone(),
                npcs: *npcs,
                frames: *frames,
                difficulty: *difficulty,
                pedestrians: *pedestrians,
                ..ThroughputConfig::default()
            })?;
            if *json {
                return super::print_json(&report);
            }
            for mode in &report.modes {
                outln!(
                    "{:?}: {:.0} frames/s ({} frames, {} episodes, {:.2} s, {} NPC cars, {})",
                    mode.mode,
                    mode.frames_per_second,
                    mode.frames,
                    mode.episodes,
                    mode.seconds,
                    report.npcs,
                    report.town
                )?;
            }
            Ok(())
        }
        BenchWhat::Uncertainty {
            iterations,
            batch,
            json,
        } => {
            let report = decision_latency(&LatencyConfig {
                iterations: *iterations,
                batch: *batch,
                ..LatencyConfig::default()
            })?;
            if *json {
                return super::print_json(&report);
            }
            outln!(
                "one decision: {:.1} us (target {:.0} us); batched over {}: {:.1} us per decision (target {:.0} us); burn's own forward pass: {:.1} us",
                report.single_us,
                report.target_single_us,
                batch,
                report.batched_us_per_decision,
                report.target_batched_us,
                report.burn_single_us
            )?;
            outln!(
                "camera network (3x64x64 + 5 features), one decision: {:.0} us (target {:.0} us); batched over {}: {:.0} us per decision; through burn: {:.0} us",
                report.camera_single_us,
                report.target_camera_single_us,
                batch,
                report.camera_batched_us_per_decision,
                report.camera_burn_single_us
            )?;
            Ok(())
        }
    }
}
