//! [`DriveConfig`] and [`RouteCase`]: what a [`DriveEnv`](super::DriveEnv) is built from.

use serde::{Deserialize, Serialize};

use super::disturbance::Disturbance;
use crate::drive::difficulty::Difficulty;
use crate::drive::infraction::InfractionThresholds;
use crate::drive::observation::ObservationMode;
use crate::drive::pedestrian::PedestrianParams;
use crate::drive::town::LanePoint;
use crate::drive::traffic::{IdmParams, MAX_NPCS};
use crate::drive::vehicle::VehicleParams;
use crate::drive::weather::Weather;
use crate::error::check_finite_non_negative;
use crate::{Error, Result};

/// Most walkers an environment may have.
pub const MAX_PEDESTRIANS: usize = 200;

/// A fixed start and goal (a benchmark case).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouteCase {
    /// Where the ego starts (at rest, aligned with the lane).
    pub start: LanePoint,
    /// Where it must arrive.
    pub goal: LanePoint,
}

/// Configuration of a [`DriveEnv`](super::DriveEnv).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveConfig {
    /// `town1`, `town2`, or the path of a map file.
    pub town: String,
    /// The weather.
    pub weather: Weather,
    /// Number of NPC cars (at most 62).
    pub npcs: usize,
    /// Feature vector or camera raster.
    pub observation: ObservationMode,
    /// A fixed start/goal; `None` draws a random route at each reset.
    pub case: Option<RouteCase>,
    /// Length range (metres) of random routes.
    pub route_length_m: (f64, f64),
    /// Control frequency (Hz).
    pub control_hz: f64,
    /// Physics sub-steps per control step.
    pub physics_substeps: usize,
    /// The ego car.
    pub vehicle: VehicleParams,
    /// NPC behaviour.
    pub idm: IdmParams,
    /// Infraction thresholds.
    pub infractions: InfractionThresholds,
    /// End the episode at the first collision (NoCrash style).
    pub collision_terminates: bool,
    /// Timeout speed: the episode is truncated after `route / speed + extra`.
    pub timeout_kmh: f64,
    /// Extra seconds of the timeout.
    pub timeout_extra_s: f64,
    /// Success radius around the goal (metres).
    pub goal_radius_m: f64,
    /// Lateral distance from the route beyond which the route is replanned
    /// from the lane the car is on (metres).
    pub replan_distance_m: f64,
    /// Lateral disturbances of the ego (gusts, road crown); none by default.
    pub disturbance: Disturbance,
    /// The difficulty preset (traffic factor on `npcs`, lights, sensor
    /// noise, actuation delay, speed limit); `easy` by default.
    pub difficulty: Difficulty,
    /// Walkers crossing the roads; `None` takes the difficulty preset's
    /// (0 in `easy` and `paper`, 40 in `hard`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pedestrians: Option<usize>,
    /// How walkers behave.
    #[serde(skip_serializing_if = "PedestrianParams::is_default")]
    pub pedestrian: PedestrianParams,
}

impl Default for DriveConfig {
    fn default() -> Self {
        DriveConfig {
            town: "town1".into(),
            weather: Weather::ClearNoon,
            npcs: 20,
            observation: ObservationMode::Features,
            case: None,
            route_length_m: (80.0, 400.0),
            control_hz: 10.0,
            physics_substeps: 5,
            vehicle: VehicleParams::default(),
            idm: IdmParams::default(),
            infractions: InfractionThresholds::default(),
            collision_terminates: false,
            timeout_kmh: 10.0,
            timeout_extra_s: 10.0,
            goal_radius_m: 2.0,
            replan_distance_m: 5.0,
            disturbance: Disturbance::default(),
            difficulty: Difficulty::Easy,
            pedestrians: None,
            pedestrian: PedestrianParams::default(),
        }
    }
}

impl DriveConfig {
    /// The number of walkers: `pedestrians`, or the preset's.
    pub fn pedestrian_count(&self) -> usize {
        self.pedestrians
            .unwrap_or(self.difficulty.preset().pedestrians)
    }

    /// Checks every field (not the town, which [`DriveEnv::new`](super::DriveEnv::new) loads).
    pub fn validate(&self) -> Result<()> {
        if self.npcs > MAX_NPCS {
            return Err(Error::invalid("npcs", self.npcs, "must be at most 62"));
        }
        let (lo, hi) = self.route_length_m;
        if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
            return Err(Error::invalid(
                "route_length_m",
                format!("({lo}, {hi})"),
                "must satisfy 0 < min <= max < inf",
            ));
        }
        if !(self.control_hz >= 1.0 && self.control_hz <= 1000.0) {
            return Err(Error::invalid(
                "control_hz",
                self.control_hz,
                "must lie in [1, 1000]",
            ));
        }
        if !(1..=100).contains(&self.physics_substeps) {
            return Err(Error::invalid(
                "physics_substeps",
                self.physics_substeps,
                "must lie in [1, 100]",
            ));
        }
        if !(self.timeout_kmh > 0.0 && self.timeout_kmh.is_finite()) {
            return Err(Error::invalid(
                "timeout_kmh",
                self.timeout_kmh,
                "must be finite and > 0",
            ));
        }
        check_finite_non_negative("timeout_extra_s", self.timeout_extra_s)?;
        if !(self.goal_radius_m > 0.0 && self.goal_radius_m.is_finite()) {
            return Err(Error::invalid(
                "goal_radius_m",
                self.goal_radius_m,
                "must be finite and > 0",
            ));
        }
        if self.replan_distance_m.is_nan() || self.replan_distance_m <= 0.0 {
            return Err(Error::invalid(
                "replan_distance_m",
                self.replan_distance_m,
                "must be > 0",
            ));
        }
        if let Some(n) = self.pedestrians {
            if n > MAX_PEDESTRIANS {
                return Err(Error::invalid("pedestrians", n, "must be at most 200"));
            }
        }
        self.pedestrian.validate()?;
        self.vehicle.validate()?;
        self.disturbance.validate()?;
        self.infractions.validate()?;
        let (a, b) = self.idm.speed_range;
        if !(a > 0.0 && b >= a && b < 30.0) {
            return Err(Error::invalid(
                "idm.speed_range",
                format!("({a}, {b})"),
                "must satisfy 0 < min <= max < 30",
            ));
        }
        for (name, v) in [
            ("idm.accel", self.idm.accel),
            ("idm.decel", self.idm.decel),
            ("idm.min_gap", self.idm.min_gap),
            ("idm.headway", self.idm.headway),
            ("idm.delta", self.idm.delta),
            ("idm.lateral_accel", self.idm.lateral_accel),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::invalid(name, v, "must be finite and > 0"));
            }
        }
        Ok(())
    }
}
