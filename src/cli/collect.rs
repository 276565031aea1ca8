//! `uail collect`: one round of gated collection, streamed to a dataset directory.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::aggregation::{
    find_gate, gate_names, Aggregator, BatchedCollector, BehaviorCloning, BoxedGate, Budget,
    Collector, GateOptions, RoundContext, RoundStats, ScoreKind,
};
use crate::dataset::{Dataset, DatasetWriter};
use crate::drive::{Difficulty, DriveConfig, ExpertConfig, ObservationMode, Town, Weather};
use crate::env::Environment;
use crate::expert::Expert;
use crate::policy::network::{NetworkLearner, NetworkLearnerConfig, NetworkPolicy};
use crate::policy::Policy;
use crate::policy::{Learner, LinearLearner};
use crate::reproduce::{CycleExpert, WeatherCycle};
use crate::rng::derive_seed;
use crate::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use crate::uncertainty::{
    Bootstrap, McDropout, PaperScore, SampleVariance, UncertaintyEstimator, UncertaintyScore,
};
use crate::{Error, Result};

/// The task to collect in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// The toy lane-keeping point mass (a linear learner, a bootstrap ensemble).
    PointLane,
    /// The driving simulator in town1 with 20 cars and the seen weathers (the
    /// branched network, MC-Dropout and the paper's score).
    Drive,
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
    /// The task.
    #[arg(long, value_enum, default_value_t = Task::PointLane)]
    #[serde(default = "default_task")]
    pub env: Task,
    /// The learner's policy for `--env drive`: a model file saved by `uail
    /// train`; without it a network is trained on
    /// --demonstrations expert frames first.
    #[arg(long)]
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Learner observations with `--env drive`: `features` or `camera`
    /// (raster + CNN).
    #[arg(long, default_value = "features", value_parser = super::reproduce::parse_obs)]
    #[serde(default)]
    pub obs: ObservationMode,
    /// The simulator's difficulty preset with `--env drive`: easy, paper or
    /// hard (docs/DRIVE.md).
    #[arg(long, default_value = "easy", value_parser = super::bounds::parse_difficulty)]
    #[serde(default)]
    pub difficulty: Difficulty,
    /// The gate: any built-in gate by name (see `uail::aggregation::BUILTIN_GATES`).
    #[arg(long, default_value = "dagger", value_parser = clap::builder::PossibleValuesParser::new(gate_names()))]
    pub algorithm: String,
    /// Frames to collect (collection time).
    #[arg(long, default_value_t = 10_000, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
    pub frames: usize,
    /// Stop early once this many labels were recorded.
    #[arg(long, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
    pub labels: Option<usize>,
    /// Frames of expert demonstrations the initial policy is trained on.
    #[arg(long, default_value_t = 400, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
    pub demonstrations: usize,
    /// UAIL's threshold on the windowed ensemble variance.
    #[arg(long, default_value_t = 0.002, value_parser = super::bounds::finite_non_negative())]
    pub eta: f64,
    /// DAgger's expert share β over rounds, read at --round: `0.6` (every
    /// round; the default), `linear:R` (down to 0 over R rounds) or
    /// `exponential:p` (p^round). Only with --algorithm dagger.
    #[arg(long, value_parser = parse_beta)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<String>,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The aggregation round this collection is (Algorithm 1's i): it picks
    /// the episodes' seeds (each round drives new episodes), the round the
    /// gate is prepared for and the round the dataset records. Collect round
    /// i with --model trained on every earlier round's directory (`uail
    /// train --data r0 --data r1 ...`; README, "Set up and run").
    #[arg(long, default_value_t = 0, value_parser = super::bounds::count0(super::bounds::MAX_ROUNDS))]
    #[serde(default)]
    pub round: usize,
    /// Environments stepped in lockstep (the batched collector: the same
    /// dataset and statistics as one environment, see
    /// `uail::aggregation::BatchedCollector`). 1, the default, runs the
    /// sequential loop: on one thread the batched one does not pay
    /// (docs/PERFORMANCE.md, "Batched collection").
    #[arg(long, default_value_t = 1, value_parser = super::bounds::count(super::bounds::MAX_BATCH))]
    #[serde(skip, default = "one")]
    pub envs: usize,
    /// Threads the batched collector steps its environments on.
    #[arg(long, default_value_t = 1, value_parser = super::bounds::count(256))]
    #[serde(skip, default = "one")]
    pub threads: usize,
    /// Print the round's statistics as JSON.
    #[arg(long)]
    #[serde(skip)]
    pub json: bool,
    /// SHA-256 of the --model file when the collection started (recorded,
    /// not a flag): a resume with a different file behind the path is refused.
    #[arg(skip)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_sha256: Option<String>,
}

fn default_task() -> Task {
    Task::PointLane
}

fn one() -> usize {
    1
}

/// Runs `uail collect`.
pub fn run(args: &CollectArgs) -> Result<()> {
    if args.env == Task::PointLane && args.obs == ObservationMode::Camera {
        return Err(Error::Inconsistent(
            "--obs camera needs --env drive (point-lane has no camera)".into(),
        ));
    }
    if args.env == Task::PointLane && args.model.is_some() {
        return Err(Error::Inconsistent(
            "--model needs --env drive (point-lane's learner is a linear model fitted on \
             --demonstrations)"
                .into(),
        ));
    }
    if let (Some(spec), false) = (&args.beta, args.algorithm == "dagger") {
        return Err(Error::Inconsistent(format!(
            "--beta {spec} is DAgger's schedule; --algorithm {} does not read it",
            args.algorithm
        )));
    }
    // Everything that can be checked before the directory is created is:
    // a failing call leaves nothing behind that a corrected one would trip on.
    let model = match &args.model {
        Some(path) => Some(super::load_model_for(path, args.obs)?),
        None => None,
    };
    // What the run depends on besides its arguments: the model file's bytes.
    let mut recorded_args = args.clone();
    recorded_args.model_sha256 = match &args.model {
        Some(path) => Some(crate::policy::network::file_sha256(path)?),
        None => None,
    };
    let args = &recorded_args;
    // The writer takes the directory's lock first: a second writer (another
    // collect, a resume while one runs) is refused before it reads anything.
    let fresh = !args.resume && !args.out.exists();
    let (mut writer, progress) = if args.resume {
        let writer = DatasetWriter::open(&args.out)?;
        let manifest = writer.manifest();
        let invalid = |reason: String| Error::InvalidFile {
            path: args.out.join("manifest.json"),
            reason,
        };
        let saved: CollectArgs = match manifest.collection.clone() {
            None => {
                return Err(invalid(
                    "no `uail collect` arguments recorded; cannot resume".into(),
                ))
            }
            Some(recorded) => serde_json::from_value(recorded).map_err(|e| {
                invalid(format!(
                    "the recorded `uail collect` arguments (`collection`) do not parse: {e}; \
                     cannot resume"
                ))
            })?,
        };
        // The simulator itself must be the same: the env is always town1 (no
        // --town), so its difficulty preset and observation mode decide.
        if saved.env == args.env && (saved.difficulty != args.difficulty || saved.obs != args.obs) {
            let obs = |o: ObservationMode| match o {
                ObservationMode::Features => "features",
                ObservationMode::Camera => "camera",
            };
            return Err(Error::Inconsistent(format!(
                "--resume: the collection in {} was made with --difficulty {} --obs {}, \
                 this call asks for --difficulty {} --obs {}; resuming would mix two simulators \
                 (repeat the original flags)",
                args.out.display(),
                saved.difficulty,
                obs(saved.obs),
                args.difficulty,
                obs(args.obs)
            )));
        }
        if !same_run(&saved, args) {
            let model_changed =
                saved.model_sha256 != args.model_sha256 && saved.model == args.model;
            return Err(Error::Inconsistent(if model_changed {
                format!(
                    "--resume: the model file {} changed since the collection started (its SHA-256 differs); \
                     resuming would mix two policies",
                    args.model.as_ref().map_or(String::new(), |m| m.display().to_string())
                )
            } else {
                format!(
                    "--resume must repeat the original arguments (recorded: {})",
                    serde_json::to_string(&saved).unwrap_or_default()
                )
            }));
        }
        // Killed before its first episode ended, a round has no progress yet:
        // it starts again as the round it was.
        let progress = manifest.progress.first().cloned().unwrap_or(RoundStats {
            round: args.round,
            ..RoundStats::default()
        });
        (writer, progress)
    } else {
        // The arguments go into the very first manifest written.
        let recorded =
            serde_json::to_value(args).map_err(|e| Error::json("the collection arguments", e))?;
        let commands = match args.env {
            Task::PointLane => 1,
            Task::Drive => 4,
        };
        let writer = DatasetWriter::create_recording(&args.out, Some(recorded), Some(commands))?;
        let start = RoundStats {
            round: args.round,
            ..RoundStats::default()
        };
        (writer, start)
    };

    let budget = Budget {
        labels: args.labels,
        frames: args.frames,
        max_episode_steps: None,
    };
    let collected = match args.env {
        Task::PointLane => collect_point_lane(args, &budget, progress, &mut writer),
        Task::Drive => collect_drive(args, model, &budget, progress, &mut writer),
    };
    let (name, stats) = match collected {
        Ok(done) => done,
        Err(e) => {
            // A directory this call created and never stored an episode in
            // is removed (with its lock released first), so the corrected
            // call can create it again; anything with episodes stays, for
            // --resume.
            if fresh && writer.manifest().episodes.is_empty() {
                drop(writer);
                let _ = std::fs::remove_dir_all(&args.out);
            }
            return Err(e);
        }
    };
    writer.finish()?;
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&stats)
                .map_err(|e| Error::json("the round statistics", e))?
        )?;
    } else {
        outln!(
            "{}: {} frames, {} labels, {} episodes, expert drove {:.1}%, {} infractions -> {}",
            name,
            stats.frames,
            stats.labels,
            stats.episodes,
            100.0 * stats.expert_share(),
            stats.infractions,
            args.out.display()
        )?;
    }
    Ok(())
}

/// A `--beta` that parses as a [`BetaSchedule`](crate::aggregation::BetaSchedule), kept as written.
fn parse_beta(spec: &str) -> std::result::Result<String, String> {
    spec.parse::<crate::aggregation::BetaSchedule>()
        .map(|_| spec.to_string())
        .map_err(|e| e.to_string())
}

fn make_gate(args: &CollectArgs) -> Result<BoxedGate> {
    let beta = args.beta.as_deref().map(str::parse).transpose()?;
    find_gate(&args.algorithm)?.build(&GateOptions {
        eta: Some(args.eta),
        beta,
        ..Default::default()
    })
}

fn collect_point_lane(
    args: &CollectArgs,
    budget: &Budget,
    progress: RoundStats,
    writer: &mut DatasetWriter,
) -> Result<(String, RoundStats)> {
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
    let envs = (0..args.envs)
        .map(|_| PointLane::new(PointLaneConfig::default()))
        .collect::<Result<Vec<_>>>()?;
    let experts = vec![PointLaneExpert::default(); args.envs];
    let parts = (
        &mut policy as &mut dyn Policy,
        &mut ensemble as &mut dyn UncertaintyEstimator,
    );
    one_round(
        BatchedCollector::new(envs, experts)?.threads(args.threads)?,
        parts,
        &SampleVariance,
        &demonstrations,
        args,
        budget,
        progress,
        writer,
    )
}

fn collect_drive(
    args: &CollectArgs,
    model: Option<NetworkPolicy>,
    budget: &Budget,
    progress: RoundStats,
    writer: &mut DatasetWriter,
) -> Result<(String, RoundStats)> {
    let town = Town::named_or_file("town1")?;
    let drive = DriveConfig {
        observation: args.obs,
        difficulty: args.difficulty,
        ..DriveConfig::default()
    };
    let world = || WeatherCycle::new(&town, &drive, 20, &Weather::TRAIN);
    // The expert's demonstrations: the network's training set without
    // --model, and the data the gate is prepared on either way (SafeDAgger's
    // classifier, DART's covariance, a calibrated threshold). Deterministic
    // in the seed, so --resume trains and prepares the same.
    let mut demo_env = world()?;
    let mut demo_expert = CycleExpert::new(ExpertConfig::default())?;
    let mut demonstrations = Dataset::new();
    let mut idle = crate::policy::ZeroPolicy(2);
    Collector::new(&mut demo_env, &mut demo_expert).collect(
        &mut idle,
        None,
        &mut BehaviorCloning,
        &Budget::frames(args.demonstrations),
        crate::dataset::DEMONSTRATION_ROUND,
        derive_seed(args.seed, 99),
        &mut demonstrations,
    )?;
    let policy = match model {
        Some(policy) => policy,
        None => NetworkLearner::new(NetworkLearnerConfig::default())?
            .fit(&demonstrations, derive_seed(args.seed, 1))?,
    };
    let envs = (0..args.envs)
        .map(|_| world())
        .collect::<Result<Vec<_>>>()?;
    let experts = (0..args.envs)
        .map(|_| CycleExpert::new(ExpertConfig::default()))
        .collect::<Result<Vec<_>>>()?;
    let mut model = policy.clone();
    let mut estimator = McDropout::new(policy, 20)?;
    let paper = PaperScore::default();
    // Each gate reads the score it was designed for.
    let score: &(dyn UncertaintyScore + Sync) = match find_gate(&args.algorithm)?.score {
        ScoreKind::Variance => &SampleVariance,
        ScoreKind::Paper | ScoreKind::None => &paper,
    };
    let parts = (
        &mut model as &mut dyn Policy,
        &mut estimator as &mut dyn UncertaintyEstimator,
    );
    let collector = BatchedCollector::new(envs, experts)?.threads(args.threads)?;
    one_round(
        collector,
        parts,
        score,
        &demonstrations,
        args,
        budget,
        progress,
        writer,
    )
}

/// Runs (or resumes) the round with the gate of `args`, prepared as round
/// `args.round` on `prepared_on` (the expert's demonstrations); the estimator is sampled
/// only when the gate uses uncertainty. One environment runs the sequential
/// [`Collector`]; more run the batched one (the same result).
#[allow(clippy::too_many_arguments)]
fn one_round<'u, E: Environment + Send, X: Expert<E> + Send>(
    mut collector: BatchedCollector<E, X>,
    (policy, estimator): (&mut dyn Policy, &'u mut dyn UncertaintyEstimator),
    score: &'u (dyn UncertaintyScore + Sync),
    prepared_on: &Dataset,
    args: &CollectArgs,
    budget: &Budget,
    progress: RoundStats,
    writer: &mut DatasetWriter,
) -> Result<(String, RoundStats)> {
    let mut gate = make_gate(args)?;
    gate.prepare_round(RoundContext {
        round: args.round,
        dataset: prepared_on,
        policy: &mut *policy,
        estimator: Some(&mut *estimator),
        score: Some(score),
        seed: derive_seed(args.seed, 3),
    })?;
    let uncertainty = gate.uses_uncertainty().then_some((estimator, score));
    let stats = if collector.len() == 1 {
        let (env, expert) = collector.first_mut();
        Collector::new(env, expert).resume(
            policy,
            uncertainty.map(|(e, s)| (e, s as &dyn UncertaintyScore)),
            gate.as_mut(),
            budget,
            args.seed,
            progress,
            writer,
        )?
    } else {
        collector.resume(
            policy,
            uncertainty,
            gate.as_mut(),
            budget,
            args.seed,
            progress,
            writer,
        )?
    };
    Ok((gate.name().to_string(), stats))
}

fn same_run(saved: &CollectArgs, now: &CollectArgs) -> bool {
    saved.env == now.env
        && saved.obs == now.obs
        && saved.difficulty == now.difficulty
        && saved.model == now.model
        && saved.algorithm == now.algorithm
        && saved.frames == now.frames
        && saved.labels == now.labels
        && saved.demonstrations == now.demonstrations
        && saved.eta == now.eta
        && saved.seed == now.seed
        && saved.round == now.round
        && saved.beta == now.beta
        && saved.model_sha256 == now.model_sha256
}
