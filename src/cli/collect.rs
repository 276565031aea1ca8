//! `uail collect`: one round of gated collection, streamed to a dataset directory.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::aggregation::{
    AggregationPolicy, Aggregator, BehaviorCloning, Budget, Collector, Dagger, RoundStats, Uail,
    UailConfig,
};
use crate::dataset::{DatasetWriter, Manifest};
use crate::env::{PointLane, PointLaneConfig, PointLaneExpert};
use crate::policy::{Learner, LinearLearner};
use crate::rng::derive_seed;
use crate::uncertainty::{Bootstrap, SampleVariance, UncertaintyEstimator, UncertaintyScore};
use crate::{Error, Result};

/// The gates `collect` offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// Behaviour cloning: the expert always drives.
    Bc,
    /// DAgger's stochastic mixing with 40% agent control.
    Dagger,
    /// UAIL's windowed-uncertainty gate.
    Uail,
}

/// Arguments of `uail collect`.
#[derive(Debug, Clone, Args, Serialize, Deserialize)]
pub struct CollectArgs {
    /// Dataset directory to create (or, with --resume, to continue).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the interrupted collection in --out to its budget.
    #[arg(long)]
    #[serde(skip)]
    pub resume: bool,
    /// The gate.
    #[arg(long, value_enum, default_value_t = Algorithm::Dagger)]
    pub algorithm: Algorithm,
    /// Frames to collect (collection time).
    #[arg(long, default_value_t = 10_000)]
    pub frames: usize,
    /// Stop early once this many labels were recorded.
    #[arg(long)]
    pub labels: Option<usize>,
    /// Frames of expert demonstrations the initial policy is trained on.
    #[arg(long, default_value_t = 400)]
    pub demonstrations: usize,
    /// UAIL's threshold on the windowed ensemble variance.
    #[arg(long, default_value_t = 0.002)]
    pub eta: f64,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the round's statistics as JSON.
    #[arg(long)]
    #[serde(skip)]
    pub json: bool,
}

/// Runs `uail collect`.
pub fn run(args: &CollectArgs) -> Result<()> {
    let (mut writer, progress) = if args.resume {
        let manifest = Manifest::load(&args.out)?;
        let saved: CollectArgs = manifest
            .collection
            .clone()
            .and_then(|v| serde_json::from_value(v).ok())
            .ok_or_else(|| Error::InvalidFile {
                path: args.out.join("manifest.json"),
                reason: "no `uail collect` arguments recorded; cannot resume".into(),
            })?;
        if !same_run(&saved, args) {
            return Err(Error::User(format!(
                "--resume must repeat the original arguments (recorded: {})",
                serde_json::to_string(&saved).unwrap_or_default()
            )));
        }
        let progress = manifest.progress.first().cloned().unwrap_or_default();
        (DatasetWriter::open(&args.out)?, progress)
    } else {
        let mut writer = DatasetWriter::create(&args.out)?;
        let recorded = serde_json::to_value(args).map_err(|e| Error::User(e.to_string()))?;
        writer.set_collection(recorded)?;
        (writer, RoundStats::default())
    };

    let budget = Budget {
        labels: args.labels,
        frames: args.frames,
        max_episode_steps: None,
    };
    let mut env = PointLane::new(PointLaneConfig::default())?;
    let mut expert = PointLaneExpert::default();
    // The initial policy is a pure function of the seed, so a resumed run
    // drives with exactly the policy the interrupted one had.
    let demonstrations = Aggregator::new(
        PointLane::new(PointLaneConfig::default())?,
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    )
    .demonstrations(
        Budget::frames(args.demonstrations),
        derive_seed(args.seed, 99),
    )?;
    let mut policy = LinearLearner::default().fit(&demonstrations, derive_seed(args.seed, 1))?;
    let mut ensemble = Bootstrap::new(LinearLearner::default(), 5)?
        .fit(&demonstrations, derive_seed(args.seed, 2))?;
    let mut gate: Box<dyn AggregationPolicy> = match args.algorithm {
        Algorithm::Bc => Box::new(BehaviorCloning),
        Algorithm::Dagger => Box::new(Dagger::stochastic_mixing(0.4)?),
        Algorithm::Uail => Box::new(Uail::new(UailConfig {
            eta: args.eta,
            window: 5,
        })?),
    };
    let uncertainty = gate.uses_uncertainty().then_some((
        &mut ensemble as &mut dyn UncertaintyEstimator,
        &SampleVariance as &dyn UncertaintyScore,
    ));
    let stats = Collector::new(&mut env, &mut expert).resume(
        &mut policy,
        uncertainty,
        gate.as_mut(),
        &budget,
        args.seed,
        progress,
        &mut writer,
    )?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&stats).map_err(|e| Error::User(e.to_string()))?
        );
    } else {
        println!(
            "{}: {} frames, {} labels, {} episodes, expert drove {:.1}%, {} infractions -> {}",
            gate.name(),
            stats.frames,
            stats.labels,
            stats.episodes,
            100.0 * stats.expert_share(),
            stats.infractions,
            args.out.display()
        );
    }
    Ok(())
}

fn same_run(saved: &CollectArgs, now: &CollectArgs) -> bool {
    saved.algorithm == now.algorithm
        && saved.frames == now.frames
        && saved.labels == now.labels
        && saved.demonstrations == now.demonstrations
        && saved.eta == now.eta
        && saved.seed == now.seed
}
