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
    /// Dataset directory (as written by `uail collect`); repeat it to train
    /// on several (Algorithm 1's aggregate D = D_0 ∪ D_1 ∪ ...: the
    /// demonstrations and every round so far).
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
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
    /// The dataset directories trained on, in order.
    datasets: Vec<PathBuf>,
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

/// The union of the datasets in `dirs`, each loaded and checked whole; they
/// must hold the same task's observations, images, commands and actions,
/// and none may be named twice (its frames would count double). Episodes of
/// the same round and seed in two directories (a copied directory, two
/// collections with the same --seed and --round) draw a warning.
fn load_union(dirs: &[PathBuf]) -> Result<Dataset> {
    type Task = (
        Option<usize>,
        Option<usize>,
        Option<[usize; 3]>,
        Option<u32>,
    );
    let describe = |(f, a, image, commands): Task| {
        format!(
            "{}, {} commands",
            super::shape_text(f, a, image),
            commands.map_or("any".into(), |c| c.to_string())
        )
    };
    let mut union = Dataset::new();
    let mut seen: Vec<(PathBuf, &PathBuf)> = Vec::with_capacity(dirs.len());
    let mut first: Option<(&PathBuf, Task)> = None;
    let mut episodes: std::collections::HashMap<(usize, u64), &PathBuf> =
        std::collections::HashMap::new();
    for dir in dirs {
        let canonical = std::fs::canonicalize(dir).map_err(|source| Error::Io {
            path: dir.clone(),
            source,
        })?;
        if let Some((_, earlier)) = seen.iter().find(|(c, _)| *c == canonical) {
            return Err(Error::Inconsistent(format!(
                "--data {} names the same directory as --data {}: its frames would count twice",
                dir.display(),
                earlier.display()
            )));
        }
        seen.push((canonical, dir));
        let (dataset, manifest) = Dataset::load_with_manifest(dir)?;
        // An empty dataset holds no task to compare.
        if manifest.feature_dim.is_some() {
            let task = (
                manifest.feature_dim,
                manifest.action_dim,
                manifest.image_shape,
                manifest.commands,
            );
            match first {
                None => first = Some((dir, task)),
                Some((earlier, expected)) if expected != task => {
                    return Err(Error::Inconsistent(format!(
                        "--data {} holds {}, --data {} holds {}: train on datasets of one task",
                        dir.display(),
                        describe(task),
                        earlier.display(),
                        describe(expected)
                    )));
                }
                Some(_) => {}
            }
        }
        let mut repeated = 0;
        let mut with: Option<&PathBuf> = None;
        for e in dataset.episodes() {
            match episodes.get(&(e.round, e.seed)) {
                Some(earlier) => {
                    repeated += 1;
                    with.get_or_insert(earlier);
                }
                None => {
                    episodes.insert((e.round, e.seed), dir);
                }
            }
        }
        if let Some(earlier) = with {
            eprintln!(
                "warning: {repeated} episodes of --data {} have the round and seed of episodes of \
                 --data {} (the same episodes driven twice? collect each round with its own --round)",
                dir.display(),
                earlier.display()
            );
        }
        union.extend(dataset)?;
    }
    Ok(union)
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
    let dataset = load_union(&args.data)?;
    if let Some(obs) = args.obs {
        let has_images = dataset.frames().any(|f| f.observation.image.is_some());
        let wanted = obs == ObservationMode::Camera;
        if has_images != wanted {
            let dirs: Vec<String> = args.data.iter().map(|d| d.display().to_string()).collect();
            return Err(Error::Inconsistent(format!(
                "--obs {}: the dataset in {} holds {} observations (collect with `--obs {}`)",
                if wanted { "camera" } else { "features" },
                dirs.join(", "),
                if has_images { "camera" } else { "feature" },
                if wanted { "camera" } else { "features" },
            )));
        }
    }
    let mut learner = NetworkLearner::new(config)?;
    let model = learner.fit(&dataset, args.seed)?;
    model.save(&args.out)?;
    let report = TrainReport {
        datasets: args.data.clone(),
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
        "trained on {} frames ({} episodes{}), {} epochs, last train loss {:.5}, validation {} -> {}",
        report.frames,
        report.episodes,
        match report.datasets.len() {
            1 => String::new(),
            k => format!(" of {k} datasets"),
        },
        report.epochs.len(),
        last.map_or(f64::NAN, |e| e.train),
        last.and_then(|e| e.validation)
            .map_or("–".into(), |v| format!("{v:.5}")),
        args.out.display()
    )?;
    Ok(())
}
