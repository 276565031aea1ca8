//! `uail bench`: throughput benchmarks with machine-readable output.

use clap::{Args, Subcommand};

use crate::drive::bench::{throughput, ThroughputConfig};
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
        #[arg(long, default_value_t = 20)]
        npcs: usize,
        /// Timed frames per observation mode.
        #[arg(long, default_value_t = 200_000)]
        frames: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Runs `uail bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchWhat::Env {
            town,
            npcs,
            frames,
            json,
        } => {
            let report = throughput(&ThroughputConfig {
                town: town.clone(),
                npcs: *npcs,
                frames: *frames,
                ..ThroughputConfig::default()
            })?;
            if *json {
                return super::print_json(&report);
            }
            for mode in &report.modes {
                println!(
                    "{:?}: {:.0} frames/s ({} frames, {} episodes, {:.2} s, {} NPC cars, {})",
                    mode.mode,
                    mode.frames_per_second,
                    mode.frames,
                    mode.episodes,
                    mode.seconds,
                    report.npcs,
                    report.town
                );
            }
            Ok(())
        }
    }
}
