//! `uail train`: fit the branched network on a dataset directory.

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use crate::dataset::Dataset;
use crate::drive::ObservationMode;
use crate::policy::network::{
    EarlyStop, EpochLoss, NetworkLearner, NetworkLearnerConfig, NetworkPolicy,
};
use crate::policy::Learner;
use crate::{Error, Result};

/// Arguments of `uail train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Dataset directory (as written by `uail collect`).
    #[arg(long)]
    pub data: PathBuf,
    /// The model file to write, taken literally (one file, written
    /// atomically). An existing file that is not a uail model is not
    /// overwritten without --force.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite --out even when it is not a uail model.
    #[arg(long)]
    pub force: bool,
    /// A JSON file with a NetworkLearnerConfig (default: the crate's defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The observations the dataset must hold: `features`, or `camera`
    /// (trains the CNN trunk on the frames' images). Default: whatever the
    /// dataset holds.
    #[arg(long, value_parser = super::reproduce::parse_obs)]
    pub obs: Option<ObservationMode>,
    /// Maximum epochs (overrides the config).
    #[arg(long, value_parser = super::bounds::count(super::bounds::MAX_EPOCHS))]
    pub epochs: Option<usize>,
    /// Seed of initialisation, batch order and dropout masks.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the training history as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct TrainReport {
    frames: usize,
    episodes: usize,
    epochs: Vec<EpochLoss>,
    /// Where early stopping ended training, if it did.
    early_stop: Option<EarlyStop>,
    /// Set when early stopping fired in the first few epochs.
    warning: Option<String>,
    model: PathBuf,
}

/// Refuses an --out that would overwrite what `uail train` did not make.
fn check_out(args: &TrainArgs) -> Result<()> {
    let out = &args.out;
    let Ok(meta) = std::fs::symlink_metadata(out) else {
        return Ok(());
    };
    let refuse = |reason: &str| {
        Err(Error::InvalidFile {
            path: out.clone(),
            reason: reason.into(),
        })
    };
    if meta.is_dir() {
        return refuse("is a directory; --out names the model file to write");
    }
    if !args.force && !NetworkPolicy::is_model_file(out) {
        return refuse("exists and is not a uail model; pass --force to overwrite it");
    }
    Ok(())
}

/// Runs `uail train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let mut config: NetworkLearnerConfig = match &args.config {
        Some(path) => super::read_json(path)?,
        None => NetworkLearnerConfig::default(),
    };
    if let Some(epochs) = args.epochs {
        config.epochs = epochs;
    }
    check_out(args)?;
    let dataset = Dataset::load(&args.data)?;
    if let Some(obs) = args.obs {
        let has_images = dataset.frames().any(|f| f.observation.image.is_some());
        let wanted = obs == ObservationMode::Camera;
        if has_images != wanted {
            return Err(Error::Inconsistent(format!(
                "--obs {}: the dataset in {} holds {} observations (collect with `--obs {}`)",
                if wanted { "camera" } else { "features" },
                args.data.display(),
                if has_images { "camera" } else { "feature" },
                if wanted { "camera" } else { "features" },
            )));
        }
    }
    let mut learner = NetworkLearner::new(config)?;
    let model = learner.fit(&dataset, args.seed)?;
    model.save(&args.out)?;
    let report = TrainReport {
        frames: dataset.len(),
        episodes: dataset.episodes().len(),
        epochs: learner.history().to_vec(),
        early_stop: learner.early_stop(),
        warning: learner.early_stop_warning(),
        model: args.out.clone(),
    };
    if let Some(warning) = &report.warning {
        eprintln!("warning: {warning}");
    }
    if args.json {
        return super::print_json(&report);
    }
    let last = report.epochs.last();
    outln!(
        "trained on {} frames ({} episodes), {} epochs, last train loss {:.5}, validation {} -> {}",
        report.frames,
        report.episodes,
        report.epochs.len(),
        last.map_or(f64::NAN, |e| e.train),
        last.and_then(|e| e.validation)
            .map_or("–".into(), |v| format!("{v:.5}")),
        args.out.display()
    )?;
    Ok(())
}
