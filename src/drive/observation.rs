//! Observation modes and the feature vector.
//!
//! The feature vector ([`FEATURE_NAMES`], 28 values, roughly unit scale):
//! speed; lateral offset and heading error to the route lane; at 5, 10, 20
//! and 30 m ahead along the route the lateral position of the centreline in
//! the car's frame, its curvature, and the lateral positions of the road's
//! left and right edges; the gap to, relative speed of and presence of the
//! nearest car ahead (or crossing a walker blocks, at speed 0); the distance to the next junction entry and whether
//! another car holds that junction; and the command one-hot. The camera mode
//! gives a bird's-eye raster ([`super::camera`]) plus speed and the command
//! one-hot.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::geometry::{wrap_angle, Vec2};
use super::route::{Command, Route};
use super::town::{LaneKind, Town};
use super::vehicle::VehicleState;
use super::weather::WeatherEffect;
use crate::rng::UailRng;

/// What the learner observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationMode {
    /// The feature vector of [`FEATURE_NAMES`].
    #[default]
    Features,
    /// A 3 × 64 × 64 bird's-eye raster plus `[speed / 10, command one-hot]`.
    Camera,
}

/// Look-ahead distances of the geometry features (metres).
pub const LOOKAHEAD: [f64; 4] = [5.0, 10.0, 20.0, 30.0];

/// Names of the feature vector's entries, in order.
pub const FEATURE_NAMES: [&str; 28] = [
    "speed/10",
    "lateral_offset/2",
    "heading_error",
    "ahead5_center_y/5",
    "ahead5_curvature*10",
    "ahead5_left_edge_y/5",
    "ahead5_right_edge_y/5",
    "ahead10_center_y/5",
    "ahead10_curvature*10",
    "ahead10_left_edge_y/5",
    "ahead10_right_edge_y/5",
    "ahead20_center_y/5",
    "ahead20_curvature*10",
    "ahead20_left_edge_y/5",
    "ahead20_right_edge_y/5",
    "ahead30_center_y/5",
    "ahead30_curvature*10",
    "ahead30_left_edge_y/5",
    "ahead30_right_edge_y/5",
    "leader_gap/50",
    "leader_relative_speed/10",
    "leader_present",
    "junction_distance/50",
    "junction_blocked",
    "command_follow",
    "command_left",
    "command_right",
    "command_straight",
];

/// Number of features in camera mode (speed + command one-hot).
pub const CAMERA_FEATURES: usize = 5;

/// A junction on the route ahead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JunctionAhead {
    /// The junction node.
    pub node: usize,
    /// Distance from the front bumper to the entry line (0 inside).
    pub distance: f64,
    /// Whether the ego must wait: another car holds it, or its light is
    /// red (or amber with room to stop).
    pub blocked: bool,
    /// The traffic light of the ego's approach, if the junction has one.
    pub light: Option<crate::drive::town::LightState>,
    /// The route's index of the junction connector.
    pub route_index: usize,
}

/// Privileged per-frame facts shared by the features and the expert.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Scene {
    /// Index of the route lane the car is tracked on.
    pub route_index: usize,
    /// Route coordinate of the car's projection (metres from the start).
    pub u: f64,
    /// Lateral offset from the route lane (positive = left).
    pub lateral: f64,
    /// Heading minus the route lane's heading.
    pub heading_error: f64,
    /// Gap (bumper to bumper) and speed of the nearest car ahead in the corridor.
    pub leader: Option<(f64, f64)>,
    /// The next junction on the route.
    pub junction: Option<JunctionAhead>,
    /// The command of this frame.
    pub command: Command,
    /// Gap from the front bumper to the near edge of the nearest crossing
    /// ahead on the route that a walker blocks (also in `leader`, at
    /// speed 0).
    #[serde(default)]
    pub pedestrian: Option<f64>,
}

/// Writes the feature vector into `out` (cleared first).
#[allow(clippy::too_many_arguments)]
pub fn features(
    town: &Town,
    ego: &VehicleState,
    route: &Route,
    scene: &Scene,
    weather: &WeatherEffect,
    sensor_noise_std: f32,
    rng: &mut UailRng,
    out: &mut Vec<f32>,
) {
    out.clear();
    out.push((ego.speed / 10.0) as f32);
    out.push((scene.lateral / 2.0) as f32);
    out.push(scene.heading_error as f32);
    let f = ego.forward();
    let l = f.perp();
    let w = town.lane_width;
    let mut hint = scene.route_index;
    for d in LOOKAHEAD {
        let u = scene.u + d;
        let i = route.index_at(u, hint);
        hint = i;
        let lane = &town.lanes[route.lanes[i]];
        let s = (u - route.offsets[i]).clamp(0.0, lane.length());
        let p: Vec2 = lane.seg.position(s, 0.0) - ego.pos;
        let y = p.dot(l);
        // The oncoming lane lies to the left on roads; junctions have none.
        let left_extra = if matches!(lane.kind, LaneKind::Road { .. }) {
            w
        } else {
            0.0
        };
        // Lateral position of the lane's left and right edges in the car frame.
        let heading_rel = wrap_angle(lane.seg.heading(s) - ego.heading);
        let cos = heading_rel.cos().abs().max(0.2);
        out.push((y / 5.0) as f32);
        out.push((lane.seg.curvature() * 10.0) as f32);
        out.push(((y + (0.5 * w + left_extra) / cos) / 5.0) as f32);
        out.push(((y - 0.5 * w / cos) / 5.0) as f32);
    }
    match scene.leader {
        Some((gap, speed)) => {
            out.push((gap.min(50.0) / 50.0) as f32);
            out.push(((speed - ego.speed) / 10.0) as f32);
            out.push(1.0);
        }
        None => {
            out.push(1.0);
            out.push(0.0);
            out.push(0.0);
        }
    }
    match scene.junction {
        Some(j) => {
            out.push((j.distance.min(50.0) / 50.0) as f32);
            out.push(if j.blocked { 1.0 } else { 0.0 });
        }
        None => {
            out.push(1.0);
            out.push(0.0);
        }
    }
    push_command(scene.command, out);
    perturb(weather, rng, out);
    sensor_noise(sensor_noise_std, rng, out);
}

/// Adds the difficulty preset's Gaussian sensor noise (standard deviation
/// `std`) to the measured features, not the trailing command one-hot.
pub fn sensor_noise(std: f32, rng: &mut UailRng, out: &mut [f32]) {
    if std <= 0.0 {
        return;
    }
    let n = out.len().saturating_sub(4);
    for v in &mut out[..n] {
        *v += rng.sample::<f32, _>(StandardNormal) * std;
    }
}

/// Appends the command one-hot.
pub fn push_command(c: Command, out: &mut Vec<f32>) {
    let code = c.code() as usize;
    for k in 0..4 {
        out.push(if k == code { 1.0 } else { 0.0 });
    }
}

/// Adds the weather's bias pattern and Gaussian noise to the measured
/// features (not the command one-hot, which is given, not sensed).
fn perturb(weather: &WeatherEffect, rng: &mut UailRng, out: &mut [f32]) {
    if weather.feature_bias == 0.0 && weather.feature_noise == 0.0 {
        return;
    }
    let n = out.len() - 4;
    const PATTERN: [f32; 3] = [1.0, -1.0, 0.5];
    for (k, v) in out[..n].iter_mut().enumerate() {
        let noise: f32 = if weather.feature_noise > 0.0 {
            rng.sample::<f32, _>(StandardNormal) * weather.feature_noise
        } else {
            0.0
        };
        *v += weather.feature_bias * PATTERN[k % 3] + noise;
    }
}
