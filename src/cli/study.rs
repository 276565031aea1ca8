//! `uail roc` and `uail uncertainty-table`: the paper's uncertainty studies on a saved model.

use std::path::PathBuf;

use clap::Args;

use crate::drive::{DriveConfig, Town};
use crate::policy::network::NetworkPolicy;
use crate::reproduce::{drive_with_signals, roc_results, table1};
use crate::Result;

/// Arguments of `uail roc`.
#[derive(Debug, Args)]
pub struct RocArgs {
    /// The model file written by `uail train --out` (features or camera: the
    /// town is observed the way the model was trained).
    #[arg(long)]
    pub model: PathBuf,
    /// The town the model drives (its `intersections` cases, all weathers).
    #[arg(long, default_value = "town2")]
    pub town: String,
    /// Episodes.
    #[arg(long, default_value_t = 60, value_parser = super::bounds::count(super::bounds::MAX_EPISODES))]
    pub episodes: usize,
    /// NPC cars (before the difficulty's traffic factor).
    #[arg(long, default_value_t = 15, value_parser = super::bounds::count0(super::bounds::MAX_NPCS))]
    pub npcs: usize,
    /// The simulator's difficulty preset: easy, paper or hard.
    #[arg(long, default_value = "easy", value_parser = super::bounds::parse_difficulty)]
    pub difficulty: crate::drive::Difficulty,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the curves as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `uail roc`.
pub fn roc(args: &RocArgs) -> Result<()> {
    crate::error::check_positive("episodes", args.episodes)?;
    let policy = NetworkPolicy::load(&args.model)?;
    let town = Town::named_or_file(&args.town)?;
    let episodes = drive_with_signals(
        &policy,
        &town,
        &DriveConfig {
            observation: super::model_observation(&policy),
            difficulty: args.difficulty,
            ..DriveConfig::default()
        },
        args.npcs,
        args.episodes,
        args.seed,
    )?;
    let curves = roc_results(&episodes);
    if args.json {
        return super::print_json(&curves);
    }
    outln!(
        "{:<12} {:>6} {:>9} {:>6} {:>9} {:>9}",
        "signal",
        "buffer",
        "command",
        "AUC",
        "positive",
        "negative"
    )?;
    for c in &curves {
        outln!(
            "{:<12} {:>6} {:>9} {:>6.3} {:>9} {:>9}",
            c.signal,
            c.buffer,
            c.command.as_deref().unwrap_or("all"),
            c.roc.auc,
            c.roc.positives,
            c.roc.negatives
        )?;
    }
    Ok(())
}

/// Arguments of `uail uncertainty-table`.
#[derive(Debug, Args)]
pub struct TableArgs {
    /// The model file written by `uail train --out` (features or camera).
    #[arg(long)]
    pub model: PathBuf,
    /// Frames per scenario (the paper used 9,600).
    #[arg(long, default_value_t = 9_600, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
    pub frames: usize,
    /// The simulator's difficulty preset: easy, paper or hard.
    #[arg(long, default_value = "easy", value_parser = super::bounds::parse_difficulty)]
    pub difficulty: crate::drive::Difficulty,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the table as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `uail uncertainty-table`.
pub fn uncertainty_table(args: &TableArgs) -> Result<()> {
    crate::error::check_positive("frames", args.frames)?;
    let policy = NetworkPolicy::load(&args.model)?;
    let towns = (Town::named_or_file("town1")?, Town::named_or_file("town2")?);
    let table = table1(
        &policy,
        (&towns.0, &towns.1),
        &DriveConfig {
            observation: super::model_observation(&policy),
            difficulty: args.difficulty,
            ..DriveConfig::default()
        },
        args.frames,
        args.seed,
    )?;
    if args.json {
        return super::print_json(&table);
    }
    outln!(
        "{:<6} {:<7} {:<6} {:>8} {:>8} {:>8} {:>8}",
        "map",
        "weather",
        "agents",
        "follow",
        "left",
        "right",
        "straight"
    )?;
    for row in &table.rows {
        let cell = |c: usize| row.medians[c].map_or("–".to_string(), |v| format!("{v:.4}"));
        outln!(
            "{:<6} {:<7} {:<6} {:>8} {:>8} {:>8} {:>8}",
            row.town,
            if row.seen_weather { "seen" } else { "unseen" },
            if row.agents { "yes" } else { "no" },
            cell(0),
            cell(1),
            cell(2),
            cell(3)
        )?;
    }
    outln!(
        "town1 avg {:.4}  town2 avg {:.4}  seen avg {:.4}  unseen avg {:.4}",
        table.town1_avg,
        table.town2_avg,
        table.seen_avg,
        table.unseen_avg
    )?;
    Ok(())
}
