//! The `uail` command line: thin wrappers over the library, each subcommand in
//! its own file. Every command that reports figures takes `--json`.

mod bench;
mod bounds;
mod collect;
mod demo;
#[cfg(feature = "ui")]
mod drive_ui;
mod eval;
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

/// Prints `value` as pretty JSON on stdout.
fn print_json(value: &impl serde::Serialize) -> crate::Result<()> {
    let json =
        serde_json::to_string_pretty(value).map_err(|e| crate::Error::json("the report", e))?;
    println!("{json}");
    Ok(())
}

/// Reads a JSON file into `T`, naming the file in any error.
fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> crate::Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| crate::Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| crate::Error::json(path.display().to_string(), e))
}
