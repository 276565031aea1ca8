//! The `uail` command line: thin wrappers over the library, each subcommand in
//! its own file. Every command that reports figures takes `--json`.

/// `println!` that returns an error instead of panicking when standard
/// output is closed or full (`uail eval > /dev/full`, a closed pipe).
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!($($arg)*))
    };
}

mod bench;
mod bounds;
mod collect;
mod demo;
#[cfg(feature = "ui")]
mod drive_ui;
mod eval;
mod inspect;
mod reproduce;
mod study;
mod train;

use clap::{Parser, Subcommand};

/// Active imitation learning by data aggregation (UAIL, DAgger, DART, ...).
#[derive(Debug, Parser)]
#[command(name = "uail", version, about, long_about = None)]
pub struct Cli {
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Runs behaviour cloning, DAgger and UAIL on the toy lane-keeping task and
    /// prints each round's effort and the final policies' driving.
    Demo(demo::DemoArgs),
    /// Collects one round of gated data into a crash-safe dataset directory
    /// (one .npz per episode plus manifest.json); --resume continues it.
    Collect(collect::CollectArgs),
    /// Runs a driver on a benchmark suite of the driving simulator and reports
    /// success rate, km driven, infractions by type and km per infraction.
    Eval(eval::EvalArgs),
    /// Throughput benchmarks (`uail bench env`).
    Bench(bench::BenchArgs),
    /// What a dataset directory holds, round by round: episodes, labels, who
    /// drove, how episodes ended, the uncertainty scores (after checking it whole).
    Inspect(inspect::InspectArgs),
    /// Trains the branched network on a dataset directory and saves the model.
    Train(train::TrainArgs),
    /// ROC curves (AUC) of uncertainty signals predicting infractions while a
    /// saved model drives a town (the paper's Fig. 3).
    Roc(study::RocArgs),
    /// Median uncertainty of a saved model by scenario and command (the paper's Table I).
    UncertaintyTable(study::TableArgs),
    /// Reproduces the paper: Tables I-II, Fig. 3's ROC curves, map views and
    /// learning curves, written to --out as results.json, REPORT.md and PNGs.
    Reproduce(reproduce::ReproduceArgs),
    /// Re-renders a saved run's REPORT.md and figures from its results.json
    /// (after a change to the report's text, say), running nothing again.
    Report(reproduce::ReportArgs),
    /// Behaviour cloning on the reproduction's starter set and the expert
    /// on town2's `intersections` suite at a difficulty preset (the
    /// difficulty criterion of docs/DRIVE.md).
    StarterCheck(reproduce::StarterCheckArgs),
    /// Serves a browser page where a person drives: demonstrate, UAIL
    /// takeover requests, HG-DAgger, any gate; episodes go to --data.
    #[cfg(feature = "ui")]
    DriveUi(drive_ui::DriveUiArgs),
}

/// Entry point of the `uail` binary; returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = e.print();
                return if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
                    2
                } else {
                    0
                };
            }
            // One line, no usage dump: the message names the argument and the value.
            let text = e.to_string();
            eprintln!(
                "{}",
                text.lines().next().unwrap_or("error: invalid arguments")
            );
            return 2;
        }
    };
    let result = match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Collect(args) => collect::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Reproduce(args) => reproduce::run_command(&args),
        Command::Report(args) => reproduce::report(&args),
        Command::StarterCheck(args) => reproduce::starter_check(&args),
        Command::Train(args) => train::run(&args),
        Command::Roc(args) => study::roc(&args),
        Command::UncertaintyTable(args) => study::uncertainty_table(&args),
        #[cfg(feature = "ui")]
        Command::DriveUi(args) => drive_ui::run(&args),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}

/// Writes one line to standard output and flushes it, as an error naming
/// standard output when that fails (see `outln!`).
pub(crate) fn write_stdout(line: std::fmt::Arguments<'_>) -> crate::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")
        .and_then(|()| out.flush())
        .map_err(|source| crate::Error::Io {
            path: "standard output".into(),
            source,
        })
}

/// A dataset's shape in words: `28 features, 2 actions, no camera` (`-` for
/// a dimension an empty dataset does not have yet).
fn shape_text(
    feature_dim: Option<usize>,
    action_dim: Option<usize>,
    image_shape: Option<[usize; 3]>,
) -> String {
    let dim = |d: Option<usize>| d.map_or("-".into(), |d| d.to_string());
    let camera = image_shape.map_or("no camera".into(), |[c, h, w]| {
        format!("camera {c}×{h}×{w}")
    });
    format!(
        "{} features, {} actions, {camera}",
        dim(feature_dim),
        dim(action_dim)
    )
}

/// The observations a saved model reads: the camera when it has an image input.
fn model_observation(
    policy: &crate::policy::network::NetworkPolicy,
) -> crate::drive::ObservationMode {
    if policy.shape().image.is_some() {
        crate::drive::ObservationMode::Camera
    } else {
        crate::drive::ObservationMode::Features
    }
}

/// Loads the model file `path` for a command that drives with `obs`, and
/// refuses one trained on the other observations, naming the flag to pass.
fn load_model_for(
    path: &std::path::Path,
    obs: crate::drive::ObservationMode,
) -> crate::Result<crate::policy::network::NetworkPolicy> {
    let policy = crate::policy::network::NetworkPolicy::load(path)?;
    let trained_on = model_observation(&policy);
    if trained_on != obs {
        let (what, flag) = match trained_on {
            crate::drive::ObservationMode::Camera => ("camera", "camera"),
            crate::drive::ObservationMode::Features => ("feature", "features"),
        };
        return Err(crate::Error::Inconsistent(format!(
            "{} was trained on {what} observations: pass --obs {flag}",
            path.display()
        )));
    }
    Ok(policy)
}

/// Prints `value` as pretty JSON on stdout.
fn print_json(value: &impl serde::Serialize) -> crate::Result<()> {
    let json =
        serde_json::to_string_pretty(value).map_err(|e| crate::Error::json("the report", e))?;
    outln!("{json}")
}

/// The largest JSON file a flag may name (`--config`, `--results`; a full
/// run's `results.json` is tens of MB).
pub const MAX_JSON_BYTES: u64 = 1 << 30;

/// Reads a JSON file into `T`, naming the file in any error. Only a regular
/// file of at most [`MAX_JSON_BYTES`] is read: a FIFO or `/dev/zero` is
/// refused unopened.
fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> crate::Result<T> {
    let text = crate::files::read_text_capped(path, MAX_JSON_BYTES, crate::files::Links::Follow)?;
    // serde reads a struct from an array too (`[]` would be all defaults).
    if !text.trim_start().starts_with('{') {
        return Err(crate::Error::InvalidFile {
            path: path.to_path_buf(),
            reason: "is not a JSON object (`{ ... }`)".into(),
        });
    }
    serde_json::from_str(&text).map_err(|e| crate::Error::json(path.display().to_string(), e))
}
