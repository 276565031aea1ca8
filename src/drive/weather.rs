//! Weathers: deterministic appearance and sensor shifts.
//!
//! Six named weathers mirror the CoRL2017 split: four seen in training
//! (CARLA weathers 1, 3, 6, 8) and two held out (4, 14). A weather changes
//! the camera raster (brightness, contrast, colour tint, pixel noise, blur)
//! and the feature vector (a fixed bias pattern and Gaussian noise). The
//! driving itself is unchanged, so a weather tests generalisation of
//! perception only, as in the paper's "new weather" condition.

use serde::{Deserialize, Serialize};

/// A named weather.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Weather {
    /// Training weather (CARLA 1).
    #[default]
    ClearNoon,
    /// Training weather (CARLA 3).
    AfterRainNoon,
    /// Training weather (CARLA 6).
    HeavyRainNoon,
    /// Training weather (CARLA 8).
    ClearSunset,
    /// Held-out test weather (CARLA 4).
    CloudyAfterRain,
    /// Held-out test weather (CARLA 14).
    SoftRainSunset,
}

/// How a weather changes the observations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WeatherEffect {
    /// Added to every pixel value (0–255 scale).
    pub brightness: f32,
    /// Contrast factor around mid-grey.
    pub contrast: f32,
    /// Per-channel (R, G, B) gain.
    pub tint: [f32; 3],
    /// Amplitude of uniform pixel noise (± value).
    pub pixel_noise: f32,
    /// Whether a 3 × 3 box blur is applied.
    pub blur: bool,
    /// Scale of the fixed feature bias pattern.
    pub feature_bias: f32,
    /// Standard deviation of Gaussian feature noise.
    pub feature_noise: f32,
}

impl Weather {
    /// All six, training weathers first.
    pub const ALL: [Weather; 6] = [
        Weather::ClearNoon,
        Weather::AfterRainNoon,
        Weather::HeavyRainNoon,
        Weather::ClearSunset,
        Weather::CloudyAfterRain,
        Weather::SoftRainSunset,
    ];
    /// The four training weathers.
    pub const TRAIN: [Weather; 4] = [
        Weather::ClearNoon,
        Weather::AfterRainNoon,
        Weather::HeavyRainNoon,
        Weather::ClearSunset,
    ];
    /// The two held-out weathers.
    pub const TEST: [Weather; 2] = [Weather::CloudyAfterRain, Weather::SoftRainSunset];

    /// Whether the weather is in the training set.
    pub fn seen_in_training(self) -> bool {
        Weather::TRAIN.contains(&self)
    }

    /// The snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Weather::ClearNoon => "clear_noon",
            Weather::AfterRainNoon => "after_rain_noon",
            Weather::HeavyRainNoon => "heavy_rain_noon",
            Weather::ClearSunset => "clear_sunset",
            Weather::CloudyAfterRain => "cloudy_after_rain",
            Weather::SoftRainSunset => "soft_rain_sunset",
        }
    }

    /// Its observation effects.
    pub fn effect(self) -> WeatherEffect {
        let e = |brightness, contrast, tint, pixel_noise, blur, feature_bias, feature_noise| {
            WeatherEffect {
                brightness,
                contrast,
                tint,
                pixel_noise,
                blur,
                feature_bias,
                feature_noise,
            }
        };
        match self {
            Weather::ClearNoon => e(0.0, 1.0, [1.0, 1.0, 1.0], 0.0, false, 0.0, 0.0),
            Weather::AfterRainNoon => e(-10.0, 0.9, [0.95, 0.97, 1.05], 6.0, false, 0.01, 0.01),
            Weather::HeavyRainNoon => e(-30.0, 0.7, [0.9, 0.95, 1.1], 14.0, true, 0.02, 0.03),
            Weather::ClearSunset => e(-20.0, 1.0, [1.15, 0.9, 0.75], 4.0, false, -0.01, 0.01),
            Weather::CloudyAfterRain => e(-15.0, 0.75, [0.92, 0.95, 1.0], 10.0, true, -0.03, 0.02),
            Weather::SoftRainSunset => e(-35.0, 0.8, [1.1, 0.85, 0.8], 12.0, true, 0.04, 0.025),
        }
    }
}

/// Which weathers a suite cycles through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeatherSet {
    /// All six.
    #[default]
    All,
    /// The four training weathers.
    Train,
    /// The two held-out weathers.
    Test,
}

impl WeatherSet {
    /// The weathers of the set.
    pub fn weathers(self) -> &'static [Weather] {
        match self {
            WeatherSet::All => &Weather::ALL,
            WeatherSet::Train => &Weather::TRAIN,
            WeatherSet::Test => &Weather::TEST,
        }
    }
}
