//! Constructed scenarios: placing the ego and NPCs by hand (tests, probes).

use super::DriveEnv;
use crate::drive::geometry::{wrap_angle, Vec2};
use crate::drive::town::{LaneId, Town};
use crate::drive::traffic::{Npc, MAX_NPCS};
use crate::drive::vehicle::VehicleState;
use crate::env::Observation;
use crate::error::check_finite;
use crate::{Error, Result};

impl DriveEnv {
    /// Moves the ego to `state` (constructed scenarios and tests): the route
    /// tracking, junction claims and observation are recomputed.
    pub fn place_ego(&mut self, state: VehicleState) -> Result<Observation> {
        check_finite(
            || "ego state".into(),
            &[
                state.pos.x as f32,
                state.pos.y as f32,
                state.heading as f32,
                state.speed as f32,
                state.steer as f32,
            ],
        )?;
        self.ego = state;
        self.track_and_claim();
        self.perceive();
        Ok(self.observe())
    }

    /// Adds an NPC on `lane` at `s` with `speed` and desired speed `v0`
    /// (constructed scenarios and tests).
    pub fn add_npc(&mut self, lane: LaneId, s: f64, speed: f64, v0: f64) -> Result<()> {
        if lane >= self.town.lanes.len() || !(0.0..=self.town.lanes[lane].length()).contains(&s) {
            return Err(Error::invalid("lane", lane, "not a lane point of the town"));
        }
        if self.traffic.cars.len() >= MAX_NPCS {
            return Err(Error::invalid(
                "npcs",
                self.traffic.cars.len() + 1,
                "must be at most 62",
            ));
        }
        if !(speed >= 0.0 && v0 > 0.0 && v0 < 30.0) {
            return Err(Error::invalid(
                "speed",
                speed,
                "need speed >= 0 and 0 < v0 < 30",
            ));
        }
        let seg = self.town.lanes[lane].seg;
        let first = self.town.lanes[lane].succ[0];
        let second = self.town.lanes[first].succ[0];
        self.traffic.cars.push(Npc {
            lane,
            s,
            speed,
            v0,
            plan: [first, second],
            pos: seg.position(s, 0.0),
            heading: seg.heading(s),
            holds: None,
        });
        self.traffic.reset_buffers();
        self.perceive();
        Ok(())
    }
}

/// The ego's world position after placing it at Frenet `(s, r)` of `lane`
/// with heading offset `dpsi` (a helper for constructed scenarios).
pub fn lane_pose(town: &Town, lane: LaneId, s: f64, r: f64, dpsi: f64, speed: f64) -> VehicleState {
    let seg = &town.lanes[lane].seg;
    VehicleState {
        pos: seg.position(s, r),
        heading: wrap_angle(seg.heading(s) + dpsi),
        speed,
        ..Default::default()
    }
}

/// The position of the route's goal.
pub fn goal_position(env: &DriveEnv) -> Vec2 {
    env.route.goal_pos
}
