//! `uail eval`: a driver on a benchmark suite of the driving simulator.

use clap::{Args, ValueEnum};

use crate::drive::benchmark::{run_suite, Driver, Suite, SuiteConfig, SuiteReport};
use crate::drive::Difficulty;
use crate::drive::{run_suite_policy, ExpertConfig, ObservationMode, Style, WeatherSet};
use crate::Result;

/// Who drives in `uail eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DriverArg {
    /// The simulated expert (pure pursuit + PID).
    Expert,
    /// Always [0, 0]: shows the infraction detectors fire.
    Zero,
    /// Uniform random actions.
    Random,
}

/// Weathers to cycle through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WeathersArg {
    /// All six.
    All,
    /// The four training weathers.
    Seen,
    /// The two held-out weathers.
    Unseen,
}

/// Arguments of `uail eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Who drives.
    #[arg(long, value_enum, default_value_t = DriverArg::Expert)]
    pub driver: DriverArg,
    /// A model file written by `uail train --out` drives instead of --driver
    /// (with --obs camera for a camera model).
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// The expert's driving style (with --driver expert).
    #[arg(long, default_value = "normal", value_parser = parse_style)]
    pub style: Style,
    /// `town1`, `town2`, or the path of a map file.
    #[arg(long, default_value = "town1")]
    pub town: String,
    /// intersections, straight, one_turn, navigation or navigation_dynamic.
    #[arg(long, default_value = "intersections", value_parser = parse_suite)]
    pub suite: Suite,
    /// Episodes (cycling through the suite's cases and the weathers).
    #[arg(long, default_value_t = 100, value_parser = super::bounds::count(super::bounds::MAX_EPISODES))]
    pub episodes: usize,
    /// Weathers to cycle through.
    #[arg(long, value_enum, default_value_t = WeathersArg::All)]
    pub weathers: WeathersArg,
    /// NPC cars (default: the suite's CoRL2017 traffic).
    #[arg(long, value_parser = super::bounds::count0(super::bounds::MAX_NPCS))]
    pub npcs: Option<usize>,
    /// What the driver observes: `features`, or `camera` (for a model
    /// trained on camera frames).
    #[arg(long, default_value = "features", value_parser = super::reproduce::parse_obs)]
    pub obs: ObservationMode,
    /// The simulator's difficulty preset: easy, paper or hard (docs/DRIVE.md).
    #[arg(long, default_value = "easy", value_parser = super::bounds::parse_difficulty)]
    pub difficulty: Difficulty,
    /// Walkers crossing the roads (default: the preset's, 40 in `hard`).
    #[arg(long, value_parser = super::bounds::count0(crate::drive::env::MAX_PEDESTRIANS as u64))]
    pub pedestrians: Option<usize>,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the full report as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_suite(name: &str) -> std::result::Result<Suite, String> {
    Suite::from_name(name).map_err(|e| e.to_string())
}

fn parse_style(name: &str) -> std::result::Result<Style, String> {
    match name {
        "cautious" => Ok(Style::Cautious),
        "normal" => Ok(Style::Normal),
        "sporty" => Ok(Style::Sporty),
        other => Err(format!(
            "unknown style `{other}` (cautious, normal, sporty)"
        )),
    }
}

/// Runs `uail eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let driver = match args.driver {
        DriverArg::Expert => Driver::Expert(ExpertConfig {
            style: args.style,
            ..ExpertConfig::default()
        }),
        DriverArg::Zero => Driver::Zero,
        DriverArg::Random => Driver::Random,
    };
    let config = SuiteConfig {
        town: args.town.clone(),
        suite: args.suite,
        episodes: args.episodes,
        driver,
        weathers: match args.weathers {
            WeathersArg::All => WeatherSet::All,
            WeathersArg::Seen => WeatherSet::Train,
            WeathersArg::Unseen => WeatherSet::Test,
        },
        npcs: args.npcs,
        seed: args.seed,
        observation: args.obs,
        difficulty: args.difficulty,
        pedestrians: args.pedestrians,
        ..SuiteConfig::default()
    };
    let report = match &args.model {
        None => run_suite(&config)?,
        Some(stem) => {
            let policy = super::load_model_for(stem, args.obs)?;
            run_suite_policy(&config, &stem.display().to_string(), &policy)?
        }
    };
    if args.json {
        super::print_json(&report)
    } else {
        print_report(&report)
    }
}

fn print_report(report: &SuiteReport) -> crate::Result<()> {
    let s = &report.report.summary;
    outln!(
        "{} on {} / {} ({} NPC cars, {} cases, {} episodes)",
        report.driver,
        report.town,
        report.suite,
        report.npcs,
        report.cases,
        s.episodes
    )?;
    outln!(
        "success {:.3}   km {:.2}   infractions {:?}   km per infraction {}",
        s.success_rate,
        s.distance_km,
        s.infractions,
        s.km_per_infraction_text
    )?;
    for (label, summary) in &report.report.by_label {
        outln!(
            "  {label:<10} success {:.3}  km per infraction {}",
            summary.success_rate,
            summary.km_per_infraction_text
        )?;
    }
    Ok(())
}
