//! What the ego perceives each frame: the leader, the junction ahead, the
//! command, and the observation (features or camera).

use super::{DriveEnv, EGO_BIT};
use crate::drive::observation::{self, JunctionAhead, ObservationMode, CAMERA_FEATURES};
use crate::drive::town::{LaneKind, CROSSING_HALF_WIDTH, LANE_BOX_EXTEND, LANE_BOX_LATERAL};
use crate::env::{Image, Observation};
use crate::rng::derive_seed;

/// How far past a route lane's ends (metres) the ego's leader may be.
const LEADER_EXTEND: f64 = 0.5;
/// How far across a route lane the ego's leader may be.
const LEADER_LATERAL: f64 = 2.4;
// The corridor must lie inside the town's lane boxes for the skip to be exact.
const _: () = assert!(LEADER_EXTEND <= LANE_BOX_EXTEND && LEADER_LATERAL <= LANE_BOX_LATERAL);

impl DriveEnv {
    pub(super) fn perceive(&mut self) {
        let town = &*self.town;
        let idx = self.scene.route_index;
        let u = self.scene.u;
        let half_len = 0.5 * self.cfg.vehicle.length;
        // Nearest car in a corridor along the route ahead.
        let mut leader: Option<(f64, f64)> = None;
        for car in &self.traffic.cars {
            if (car.pos - self.ego.pos).norm2() > 45.0 * 45.0 {
                continue;
            }
            let mut k = idx;
            while k < self.route.lanes.len() {
                let seg = &town.lanes[self.route.lanes[k]].seg;
                let start = self.route.offsets[k] - u;
                if start > 45.0 {
                    break;
                }
                let near = town
                    .local_near(self.route.lanes[k], car.pos)
                    .filter(|&(s, r)| {
                        s >= -LEADER_EXTEND
                            && s <= seg.length() + LEADER_EXTEND
                            && r.abs() < LEADER_LATERAL
                    });
                if let Some((s, _)) = near {
                    let along = start + s;
                    if along > 0.0 {
                        let gap =
                            (along - half_len - 0.5 * crate::drive::traffic::CAR_LENGTH).max(0.0);
                        if leader.is_none_or(|l| gap < l.0) {
                            leader = Some((gap, car.speed));
                        }
                    }
                    break;
                }
                k += 1;
            }
        }
        // A crossing a walker blocks on the route ahead: an obstacle at
        // rest at its near edge, folded into the leader (features 19–21).
        let mut walker: Option<f64> = None;
        if self.peds.any_blocked() {
            let mut k = idx;
            while k < self.route.lanes.len() {
                let start = self.route.offsets[k] - u;
                if start > 45.0 {
                    break;
                }
                for s_c in self.peds.blocked_on(town, self.route.lanes[k]) {
                    let gap = start + s_c - half_len - CROSSING_HALF_WIDTH;
                    // Not once the front is past the crossing's far edge.
                    if gap > -2.0 * CROSSING_HALF_WIDTH && gap < 45.0 {
                        let gap = gap.max(0.0);
                        if walker.is_none_or(|w| gap < w) {
                            walker = Some(gap);
                        }
                    }
                }
                k += 1;
            }
        }
        if let Some(gap) = walker {
            if leader.is_none_or(|l| gap < l.0) {
                leader = Some((gap, 0.0));
            }
        }
        self.scene.pedestrian = walker;
        self.scene.leader = leader;
        self.scene.junction = self.route.next_junction(idx).and_then(|k| {
            let conn = self.route.lanes[k];
            match town.lanes[conn].kind {
                LaneKind::Connector { node, .. } => {
                    let holds = self.ego_holds == Some(node);
                    let distance = if k == idx {
                        0.0
                    } else {
                        (self.route.offsets[k] - u - half_len).max(0.0)
                    };
                    let light = town.light_state(conn, self.time_s());
                    // Until the car is on the connector (its centre over the
                    // entry line, when an entry on red is counted).
                    let red = k != idx
                        && town.stops_for_light(conn, self.time_s(), distance, self.ego.speed);
                    Some(JunctionAhead {
                        node,
                        distance,
                        blocked: red || (!holds && !self.traffic.can_claim(town, conn, EGO_BIT)),
                        light,
                        route_index: k,
                    })
                }
                _ => None,
            }
        });
        self.scene.command = self.route.command(town, idx, u);
    }

    pub(super) fn observe(&mut self) -> Observation {
        let effect = self.cfg.weather.effect();
        match self.cfg.observation {
            ObservationMode::Features => {
                let mut features = Vec::with_capacity(observation::FEATURE_NAMES.len());
                observation::features(
                    &self.town,
                    &self.ego,
                    &self.route,
                    &self.scene,
                    &effect,
                    self.cfg.difficulty.preset().feature_noise,
                    &mut self.noise,
                    &mut features,
                );
                Observation {
                    features,
                    image: None,
                    command: self.scene.command.code(),
                }
            }
            ObservationMode::Camera => {
                let mut image =
                    Image::zeros(3, crate::drive::camera::SIZE, crate::drive::camera::SIZE);
                let extras = crate::drive::camera::CameraExtras {
                    walkers: &self.peds.walkers,
                    crosswalks: self.cfg.pedestrian_count() > 0,
                    time_s: self.time_s(),
                };
                self.camera.render(
                    &self.town,
                    &self.ego,
                    &self.traffic.cars,
                    &extras,
                    &effect,
                    derive_seed(self.seed, self.frame),
                    &mut image,
                );
                let mut features = Vec::with_capacity(CAMERA_FEATURES);
                features.push((self.ego.speed / 10.0) as f32);
                observation::push_command(self.scene.command, &mut features);
                observation::sensor_noise(
                    self.cfg.difficulty.preset().feature_noise,
                    &mut self.noise,
                    &mut features,
                );
                Observation {
                    features,
                    image: Some(image),
                    command: self.scene.command.code(),
                }
            }
        }
    }
}
