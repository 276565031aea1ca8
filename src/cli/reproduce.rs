//! `uail reproduce`: the paper's experiments, end to end.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::drive::ObservationMode;
use crate::reproduce::{
    efficiency, run_with_gates_resumable, write_outputs, write_report, ReproduceConfig, Results,
    Stages,
};
use crate::{Error, Result};

/// Arguments of `uail reproduce`.
#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Directory for results.json, REPORT.md and the figures; finished
    /// stages are kept in OUT/stages, so a rerun continues an interrupted run.
    #[arg(long)]
    pub out: PathBuf,
    /// The reduced protocol (one seed, smaller datasets; a few minutes on 2
    /// cores). With `--obs camera`, smaller still (docs/REPRODUCTION.md,
    /// "Camera observations"); without `--quick`, `--obs camera` runs the
    /// full camera preset (three seeds, sized for two hours).
    #[arg(long)]
    pub quick: bool,
    /// Learner observations: `features` (MLP) or `camera` (raster + CNN).
    #[arg(long, default_value = "features", value_parser = parse_obs)]
    pub obs: ObservationMode,
    /// The simulator's difficulty preset: easy, paper or hard (docs/DRIVE.md).
    #[arg(long, default_value = "paper", value_parser = super::bounds::parse_difficulty)]
    pub difficulty: crate::drive::Difficulty,
    /// Seeds to repeat Table II over (default: 0 with --quick, 0 1 2 otherwise).
    #[arg(long, num_args = 1..)]
    pub seeds: Option<Vec<u64>>,
    /// A JSON file with a full ReproduceConfig (overrides --quick, --obs,
    /// --difficulty and --seeds).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print results.json to stdout as well.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn parse_obs(name: &str) -> std::result::Result<ObservationMode, String> {
    match name {
        "features" => Ok(ObservationMode::Features),
        "camera" => Ok(ObservationMode::Camera),
        other => Err(format!(
            "unknown observation mode `{other}` (features, camera)"
        )),
    }
}

/// Runs `uail reproduce`.
pub fn run_command(args: &ReproduceArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => super::read_json(path)?,
        None if args.quick => ReproduceConfig::quick_for(args.obs),
        None => ReproduceConfig::full_for(args.obs),
    };
    if args.config.is_none() {
        config.observation = args.obs;
        config.difficulty = args.difficulty;
        if let Some(seeds) = &args.seeds {
            config.seeds = seeds.clone();
        }
    }
    config.validate()?;
    // Fail on an unwritable output directory before the long run, not after.
    std::fs::create_dir_all(&args.out).map_err(|source| Error::Io {
        path: args.out.clone(),
        source,
    })?;
    let probe = args.out.join(".uail-write-test");
    std::fs::write(&probe, b"").map_err(|source| Error::Io {
        path: args.out.clone(),
        source,
    })?;
    let _ = std::fs::remove_file(&probe);

    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    // Without a terminal (logs, CI) the bar is hidden: print each stage as
    // a line with the elapsed time instead.
    let started = std::time::Instant::now();
    let progress = |message: &str| {
        if bar.is_hidden() {
            eprintln!("[{:7.1} s] {message}", started.elapsed().as_secs_f64());
        }
        bar.set_message(message.to_string());
    };
    // The label-efficiency comparison counts its steps: from its first one
    // on, the spinner becomes a bar with an ETA.
    let step = |done: usize, total: usize| {
        if bar.length() != Some(total as u64) {
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} ETA {eta} {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_length(total as u64);
            bar.reset_eta();
        }
        bar.set_position(done as u64);
    };
    // Finished stages are kept in OUT/stages: a rerun continues from them.
    let stages = Stages::open(args.out.join("stages"), &config)?;
    let result = run_with_gates_resumable(&config, &[], &progress, &step, &stages);
    bar.finish_and_clear();
    let outcome = result?;
    write_outputs(&outcome, &args.out)?;
    if args.json {
        super::print_json(&outcome.results)?;
    }
    for line in table2_summary(&outcome.results) {
        eprintln!("{line}");
    }
    if let Some(results) = &outcome.results.efficiency {
        eprintln!("Verdicts (rule in REPORT.md):");
        for line in efficiency::verdict_lines(results) {
            eprintln!("  {line}");
        }
    }
    eprintln!("wrote {}", args.out.join("REPORT.md").display());
    Ok(())
}

/// Table II in a few lines for the terminal: each dataset's success in
/// both towns (the whole table, with the paper's numbers, is in REPORT.md).
fn table2_summary(results: &Results) -> Vec<String> {
    let seeds = results.seeds.len();
    let mut lines = vec![format!(
        "Table II, success town1 / town2 (mean ± sd over {seeds} seed{}):",
        if seeds == 1 { "" } else { "s" }
    )];
    let width = results
        .table2
        .iter()
        .chain(&results.table2_extra)
        .map(|row| row.name.chars().count())
        .max()
        .unwrap_or(0);
    for row in results.table2.iter().chain(&results.table2_extra) {
        lines.push(format!(
            "  {:<width$}  {:.3} ± {:.3} / {:.3} ± {:.3}",
            row.name,
            row.success_town1.mean,
            row.success_town1.std,
            row.success_town2.mean,
            row.success_town2.std,
        ));
    }
    lines
}

/// Arguments of `uail report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A run's results.json (as `uail reproduce` writes it).
    #[arg(long)]
    pub results: PathBuf,
    /// Directory for REPORT.md and the figures (default: the results
    /// file's directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `uail report`: re-renders a saved run's REPORT.md and figures from
/// its results.json, without running anything again.
pub fn report(args: &ReportArgs) -> Result<()> {
    let results: Results = super::read_json(&args.results)?;
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => args
            .results
            .parent()
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default(),
    };
    write_report(&results, &out)?;
    for line in table2_summary(&results) {
        eprintln!("{line}");
    }
    if let Some(efficiency) = &results.efficiency {
        eprintln!("Verdicts (rule in REPORT.md):");
        for line in efficiency::verdict_lines(efficiency) {
            eprintln!("  {line}");
        }
    }
    if results.map.is_some() {
        eprintln!("wrote {} and its figures", out.join("REPORT.md").display());
    } else {
        eprintln!(
            "wrote {} and its figures but fig4_town2_map.png: this results.json was written \
             before runs kept the map's frames (rerun `uail reproduce` to draw it)",
            out.join("REPORT.md").display()
        );
    }
    Ok(())
}

/// Arguments of `uail starter-check`.
#[derive(Debug, Args)]
pub struct StarterCheckArgs {
    /// The simulator's difficulty preset: easy, paper or hard (docs/DRIVE.md).
    #[arg(long, default_value = "paper", value_parser = super::bounds::parse_difficulty)]
    pub difficulty: crate::drive::Difficulty,
    /// The quick protocol's sizes (12,000 passive frames, 6 epochs) instead
    /// of the full one's (40,000, 15 epochs).
    #[arg(long)]
    pub quick: bool,
    /// The Table II seed whose starter set is used.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Episodes on town2's `intersections` suite (default: the protocol's).
    #[arg(long, value_parser = super::bounds::count(super::bounds::MAX_EPISODES))]
    pub episodes: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `uail starter-check`: behaviour cloning on the reproduction's
/// starter set and the expert, on town2's `intersections` suite.
pub fn starter_check(args: &StarterCheckArgs) -> Result<()> {
    let mut config = if args.quick {
        ReproduceConfig::quick()
    } else {
        ReproduceConfig::full()
    };
    config.difficulty = args.difficulty;
    if let Some(n) = args.episodes {
        config.eval_episodes = n;
    }
    let started = std::time::Instant::now();
    let progress = |message: &str| {
        eprintln!("[{:7.1} s] {message}", started.elapsed().as_secs_f64());
    };
    let check = crate::reproduce::starter_check(&config, args.seed, &progress)?;
    if args.json {
        return super::print_json(&check);
    }
    outln!(
        "difficulty {}, seed {}: starter set {} frames (of {} passive); town2 intersections, {} episodes",
        check.difficulty, check.seed, check.starter_frames, check.passive_frames, check.episodes
    )?;
    for (who, d) in [("behaviour cloning", &check.bc), ("expert", &check.expert)] {
        outln!(
            "  {who}: success {:.3}, {} infractions in {:.2} km",
            d.success_rate,
            d.infractions,
            d.km
        )?;
    }
    Ok(())
}
