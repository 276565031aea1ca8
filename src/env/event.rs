//! Per-step events that metrics read.

use serde::{Deserialize, Serialize};

/// Something that happened during one environment step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Event {
    /// A traffic infraction, counted once per occurrence (the environment
    /// suppresses repeats of a continuing infraction, as CARLA's benchmark does).
    Infraction(InfractionKind),
    /// Distance driven during the step, in metres (odometry, as CARLA's
    /// km-per-infraction sums it).
    Progress {
        /// Metres.
        meters: f64,
    },
    /// The episode's goal was reached.
    GoalReached,
}

/// The kinds of infraction the paper records (CARLA CoRL2017 definitions), plus
/// a free-form kind for user environments.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum InfractionKind {
    /// Contact with another vehicle or an obstacle.
    Collision,
    /// Driving (partly) in the oncoming lane.
    OppositeLane,
    /// Driving (partly) off the road: onto the curb or sidewalk.
    Offroad,
    /// Entering a junction while its traffic light is red (CARLA leaderboard).
    RedLight,
    /// Contact with a pedestrian (CARLA's `collision_pedestrians`), its own
    /// kind, counted like a collision with a car.
    PedestrianCollision,
    /// Any other failure a user's environment reports.
    Other(String),
}

impl std::fmt::Display for InfractionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            InfractionKind::Collision => f.write_str("collision"),
            InfractionKind::OppositeLane => f.write_str("opposite_lane"),
            InfractionKind::Offroad => f.write_str("offroad"),
            InfractionKind::RedLight => f.write_str("red_light"),
            InfractionKind::PedestrianCollision => f.write_str("pedestrian_collision"),
            InfractionKind::Other(name) => f.write_str(name),
        }
    }
}
