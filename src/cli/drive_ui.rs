//! `uail drive-ui`: a person drives the simulator in a browser page.

use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;

use clap::Args;

use crate::drive::traffic::MAX_NPCS;
use crate::drive::Weather;
use crate::human::{Mode, ServerConfig, SessionConfig, MAX_EPOCHS, MAX_SPEED};
use crate::limits::{MAX_SAMPLES, MAX_WINDOW};
use crate::Result;

/// Arguments of `uail drive-ui`.
#[derive(Debug, Clone, Args)]
pub struct DriveUiArgs {
    /// Dataset directory the session appends episodes to (created if it
    /// holds no dataset). The page can read and write nothing else.
    #[arg(long)]
    pub data: PathBuf,
    /// A model file written by `uail train --out` that drives in the uail,
    /// hg-dagger and gate modes.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The starting mode (the page can switch).
    #[arg(long, value_enum, default_value_t = Mode::Demonstrate)]
    pub mode: Mode,
    /// The library gate of `--mode gate` (bc, dagger, dart, uail, hg-dagger,
    /// safe-dagger, lazy-dagger, ensemble-dagger, thrifty-dagger).
    #[arg(long, value_parser = parse_gate)]
    pub gate: Option<String>,
    /// UAIL's threshold η on the windowed uncertainty (finite, >= 0).
    #[arg(long, default_value_t = 0.002, value_parser = super::bounds::finite_non_negative())]
    pub eta: f64,
    /// UAIL's window T in frames (1 ..= 1,000,000).
    #[arg(long, default_value_t = 5, value_parser = super::bounds::count(MAX_WINDOW as u64))]
    pub window: usize,
    /// Address to listen on. Anything but a loopback address makes the
    /// page reachable from other machines: only with this explicit flag.
    #[arg(long, default_value_t = IpAddr::V4(Ipv4Addr::LOCALHOST))]
    pub bind: IpAddr,
    /// Port (0 picks a free one).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// `town1`, `town2`, or the path of a map file.
    #[arg(long, default_value = "town1")]
    pub town: String,
    /// NPC cars (0 ..= 62).
    #[arg(long, default_value_t = 20, value_parser = super::bounds::count0(MAX_NPCS as u64))]
    pub npcs: usize,
    /// The simulator's difficulty preset: easy, paper or hard (docs/DRIVE.md).
    #[arg(long, default_value = "easy", value_parser = super::bounds::parse_difficulty)]
    pub difficulty: crate::drive::Difficulty,
    /// Weather (clear_noon, wet_noon, hard_rain_noon, clear_sunset, ...).
    #[arg(long, default_value = "clear_noon", value_parser = parse_weather)]
    pub weather: Weather,
    /// Master seed of routes, traffic and the estimator's sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Drive with the simulated human-response expert instead of a person
    /// (for running the page without anyone at the controls).
    #[arg(long)]
    pub simulated_expert: bool,
    /// Simulated seconds per wall-clock second (1 = real time; above 0, at most 100).
    #[arg(long, default_value_t = 1.0, value_parser = parse_speed)]
    pub speed: f64,
    /// Start driving at once instead of waiting for the page's Start.
    #[arg(long)]
    pub autostart: bool,
    /// MC-Dropout samples per frame (1 ..= 4,096).
    #[arg(long, default_value_t = 20, value_parser = super::bounds::count(MAX_SAMPLES as u64))]
    pub samples: usize,
    /// After taking over, the person keeps control at least this long (s).
    #[arg(long, default_value_t = 1.5, value_parser = super::bounds::finite_non_negative())]
    pub min_hold: f64,
    /// HG-DAgger: control returns this long after the person lets go (s).
    #[arg(long, default_value_t = 1.0, value_parser = super::bounds::finite_non_negative())]
    pub release: f64,
    /// Epochs of "train on what I drove" (1 ..= 500, what the page allows).
    #[arg(long, default_value_t = 30, value_parser = super::bounds::count(MAX_EPOCHS as u64))]
    pub train_epochs: usize,
}

/// A registry gate's CLI name (labels are accepted and normalised).
fn parse_gate(name: &str) -> std::result::Result<String, String> {
    crate::aggregation::find_gate(name)
        .map(|spec| spec.name.to_string())
        .map_err(|e| e.to_string())
}

/// `--speed`: a finite number above 0 and at most [`MAX_SPEED`].
fn parse_speed(text: &str) -> std::result::Result<f64, String> {
    let value: f64 = text
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    if value > 0.0 && value <= MAX_SPEED {
        Ok(value)
    } else {
        Err(format!("{text} must be above 0 and at most {MAX_SPEED}"))
    }
}

fn parse_weather(name: &str) -> std::result::Result<Weather, String> {
    serde_json::from_value(serde_json::Value::String(name.to_string()))
        .map_err(|e| format!("unknown weather `{name}`: {e}"))
}

impl DriveUiArgs {
    /// The server configuration these arguments describe.
    pub fn config(&self) -> ServerConfig {
        ServerConfig {
            session: SessionConfig {
                dir: self.data.clone(),
                town: self.town.clone(),
                npcs: self.npcs,
                weather: self.weather,
                seed: self.seed,
                mode: self.mode,
                gate: self.gate.clone(),
                eta: self.eta,
                window: self.window,
                model: self.model.clone(),
                simulated_expert: self.simulated_expert,
                samples: self.samples,
                min_hold_s: self.min_hold,
                release_s: self.release,
                difficulty: self.difficulty,
            },
            bind: self.bind,
            port: self.port,
            speed: self.speed,
            autostart: self.autostart,
            train_epochs: self.train_epochs,
        }
    }
}

/// Runs `uail drive-ui`.
pub fn run(args: &DriveUiArgs) -> Result<()> {
    crate::human::run(args.config())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        args: DriveUiArgs,
    }

    #[test]
    fn every_numeric_flag_is_bounded_before_anything_starts() {
        let parse = |flag: &str, value: &str| {
            let arg = format!("{flag}={value}");
            Wrap::try_parse_from(["x", "--data", "d", arg.as_str()])
        };
        let huge = u64::MAX.to_string();
        for (flag, bad) in [
            ("--samples", vec!["0", "4097", "100000000", huge.as_str()]),
            ("--window", vec!["0", "1000001", huge.as_str()]),
            ("--train-epochs", vec!["0", "501", "10000"]),
            ("--npcs", vec!["63", huge.as_str()]),
            ("--speed", vec!["0", "-1", "100.5", "NaN", "inf"]),
            ("--eta", vec!["-1", "NaN", "inf"]),
            ("--min-hold", vec!["-1", "inf"]),
            ("--release", vec!["NaN"]),
        ] {
            for value in bad {
                let e = match parse(flag, value) {
                    Ok(_) => panic!("{flag} {value} was accepted"),
                    Err(e) => e.to_string(),
                };
                assert!(e.contains(flag), "{flag} {value}: {e}");
            }
        }
        for (flag, good) in [
            ("--samples", "4096"),
            ("--window", "1000000"),
            ("--train-epochs", "500"),
            ("--train-epochs", "1"),
            ("--npcs", "0"),
            ("--speed", "100"),
            ("--eta", "0"),
        ] {
            let w = parse(flag, good).unwrap_or_else(|e| panic!("{flag} {good}: {e}"));
            assert!(w.args.config().validate().is_ok(), "{flag} {good}");
        }
    }

    #[test]
    fn listens_on_loopback_unless_told_otherwise() {
        let w = Wrap::try_parse_from(["x", "--data", "d"]).unwrap();
        assert!(w.args.config().bind.is_loopback());
        let w = Wrap::try_parse_from(["x", "--data", "d", "--bind", "0.0.0.0"]).unwrap();
        assert!(!w.args.config().bind.is_loopback());
        assert!(Wrap::try_parse_from(["x", "--data", "d", "--gate", "nope"]).is_err());
        assert!(Wrap::try_parse_from(["x", "--data", "d", "--weather", "fog"]).is_err());
    }
}
