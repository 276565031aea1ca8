//! What the learner sees.

use serde::{Deserialize, Serialize};

/// A learner's observation: a feature vector, an optional camera image, and the
/// high-level command that selects a branch of a command-conditional network.
///
/// Learners see only this; experts may read the environment's privileged state.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Observation {
    /// Measurements (for driving: speed, lane offset, heading error, look-ahead
    /// geometry...). With a camera, at least the speed.
    pub features: Vec<f32>,
    /// An optional camera image.
    pub image: Option<Image>,
    /// The high-level command (0 = follow lane when the task has none). The
    /// driving simulator uses 0 follow, 1 left, 2 right, 3 straight.
    pub command: u8,
}

impl Observation {
    /// An observation with features only and command 0.
    pub fn from_features(features: Vec<f32>) -> Self {
        Observation {
            features,
            image: None,
            command: 0,
        }
    }
}

/// A channels × height × width image in row-major, channel-first order, one
/// byte per value (0 dark, 255 bright).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Image {
    /// Number of channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `channels * height * width` values.
    pub pixels: Vec<u8>,
}

impl Image {
    /// A black image of the given shape.
    pub fn zeros(channels: usize, height: usize, width: usize) -> Self {
        Image {
            channels,
            height,
            width,
            pixels: vec![0; channels * height * width],
        }
    }

    /// The value at (`channel`, `row`, `col`).
    pub fn get(&self, channel: usize, row: usize, col: usize) -> u8 {
        self.pixels[(channel * self.height + row) * self.width + col]
    }
}
