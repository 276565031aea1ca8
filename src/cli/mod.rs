//! The `uail` command line: thin wrappers over the library, each subcommand in
//! its own file. Every command that reports figures takes `--json`.

mod collect;
mod demo;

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
}

/// Entry point of the `uail` binary; returns the process exit code.
pub fn main() -> i32 {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Collect(args) => collect::run(&args),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}
