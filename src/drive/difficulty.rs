//! Difficulty presets: how hard the driving task is, as data.
//!
//! A [`Difficulty`] names a [`DifficultyPreset`]: a traffic factor on the
//! NPC count, whether the towns' traffic lights run, Gaussian sensor noise
//! on the feature observation, an actuation delay of 0–3 frames and the
//! speed limit the drivers cruise at, and (only `hard`) pedestrians. `easy` is the simulator exactly as it
//! was before presets existed (the published town1/town2 figures were
//! measured there); `paper` is the reproduction's default; `hard` is harder
//! still. Noise and delay are drawn and applied per episode from the
//! episode's seed, so runs are reproducible on one thread or many.
//!
//! ```
//! use uail::drive::{Difficulty, DriveConfig};
//!
//! let cfg = DriveConfig { difficulty: "paper".parse()?, ..Default::default() };
//! assert!(cfg.difficulty.preset().action_delay > 0);
//! assert_eq!(Difficulty::Easy.preset().action_delay, 0);
//! # Ok::<(), uail::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The speed limit of the `easy` preset (km/h): the normal driving style's
/// cruise of 7.5 m/s.
pub const EASY_SPEED_LIMIT_KMH: f64 = 27.0;

/// Most frames of actuation delay a preset may have.
pub const MAX_ACTION_DELAY: usize = 3;

/// A named difficulty preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Difficulty {
    /// The simulator as it was before presets existed.
    #[default]
    Easy,
    /// The reproduction's default: hard enough that imitation can fail.
    Paper,
    /// Harder still.
    Hard,
}

impl Difficulty {
    /// All presets, easiest first.
    pub const ALL: [Difficulty; 3] = [Difficulty::Easy, Difficulty::Paper, Difficulty::Hard];

    /// The snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Difficulty::Easy => "easy",
            Difficulty::Paper => "paper",
            Difficulty::Hard => "hard",
        }
    }

    /// Parses `easy`, `paper` or `hard`.
    pub fn from_name(name: &str) -> Result<Self> {
        Difficulty::ALL
            .into_iter()
            .find(|d| d.name() == name)
            .ok_or_else(|| {
                Error::invalid(
                    "difficulty",
                    name,
                    "unknown difficulty preset (easy, paper, hard)",
                )
            })
    }

    /// The preset's settings.
    pub fn preset(self) -> DifficultyPreset {
        match self {
            Difficulty::Easy => DifficultyPreset {
                traffic: 1.0,
                lights: false,
                feature_noise: 0.0,
                action_delay: 0,
                speed_limit_kmh: EASY_SPEED_LIMIT_KMH,
                collision_terminates: false,
                pedestrians: 0,
            },
            Difficulty::Paper => DifficultyPreset {
                traffic: 2.5,
                lights: true,
                feature_noise: 0.15,
                action_delay: 3,
                speed_limit_kmh: 36.0,
                collision_terminates: true,
                // Frozen before the comparison (issue 12): no walkers.
                pedestrians: 0,
            },
            Difficulty::Hard => DifficultyPreset {
                traffic: 3.0,
                lights: true,
                feature_noise: 0.2,
                action_delay: 3,
                speed_limit_kmh: 40.0,
                collision_terminates: true,
                pedestrians: HARD_PEDESTRIANS,
            },
        }
    }
}

impl std::str::FromStr for Difficulty {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Difficulty::from_name(s)
    }
}

impl std::fmt::Display for Difficulty {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a [`Difficulty`] sets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DifficultyPreset {
    /// Factor on the configured NPC count (rounded, at most 62 cars).
    pub traffic: f64,
    /// Whether the towns' traffic lights run (off: every light is ignored,
    /// by the ego's infraction counting, the features, the expert and NPCs).
    pub lights: bool,
    /// Standard deviation of Gaussian noise added to every measured feature
    /// (not the command one-hot), on top of the weather's.
    pub feature_noise: f32,
    /// Control frames between an action and its effect (0–3): the car
    /// executes the action given `action_delay` frames earlier (zeros at
    /// the start of an episode).
    pub action_delay: usize,
    /// The speed limit (km/h): the normal driving style cruises at it, the
    /// other styles and the NPCs' desired speeds scale with it.
    pub speed_limit_kmh: f64,
    /// A collision ends the episode as a failure (CARLA's NoCrash rule), on
    /// top of `DriveConfig::collision_terminates`.
    pub collision_terminates: bool,
    /// Walkers crossing the town's roads ([`crate::drive::pedestrian`]);
    /// `DriveConfig::pedestrians` overrides it. 0 in `easy` and `paper`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pedestrians: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Walkers in the `hard` preset (CoRL2017's dynamic task has 50 in Town01).
pub const HARD_PEDESTRIANS: usize = 40;

impl DifficultyPreset {
    /// The factor on every driver's cruise speed, relative to `easy`.
    pub fn speed_factor(&self) -> f64 {
        self.speed_limit_kmh / EASY_SPEED_LIMIT_KMH
    }

    /// The NPC count for a configured `npcs`.
    pub fn npcs(&self, npcs: usize) -> usize {
        ((npcs as f64 * self.traffic).round() as usize).min(crate::drive::traffic::MAX_NPCS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for d in Difficulty::ALL {
            assert_eq!(Difficulty::from_name(d.name()).unwrap(), d);
            assert_eq!(d.to_string(), d.name());
            let json = serde_json::to_string(&d).unwrap();
            assert_eq!(json, format!("\"{}\"", d.name()));
            let p = d.preset();
            assert!(p.action_delay <= MAX_ACTION_DELAY);
            assert!(p.traffic >= 1.0 && p.speed_limit_kmh >= EASY_SPEED_LIMIT_KMH);
        }
        let e = Difficulty::from_name("medium").unwrap_err().to_string();
        assert!(e.contains("difficulty") && e.contains("medium"), "{e}");
        assert_eq!(Difficulty::Easy.preset().speed_factor(), 1.0);
        assert_eq!(Difficulty::Easy.preset().npcs(20), 20);
        assert_eq!(Difficulty::Hard.preset().npcs(40), 62);
        assert_eq!(Difficulty::Easy.preset().pedestrians, 0);
        assert_eq!(Difficulty::Paper.preset().pedestrians, 0);
        assert!(Difficulty::Hard.preset().pedestrians > 0);
    }
}
