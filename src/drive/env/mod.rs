//! [`DriveEnv`]: the driving task as an [`Environment`].
//!
//! Action `[steer, throttle]` in [-1, 1] (negative throttle brakes), held for
//! one 0.1 s control step integrated in physics sub-steps. Each step emits
//! [`Event::Progress`] (metres driven, per-frame odometry as in CARLA's
//! km-per-infraction), [`Event::Infraction`] (counted as in
//! [`super::infraction`]) and [`Event::GoalReached`]. The episode terminates
//! at the goal (within 2 m), on a severe failure (the car's centre leaves the
//! map or drives past the sidewalk into a building block; a collision too if
//! `collision_terminates`), and is truncated at the CoRL2017 timeout
//! (route length at 10 km/h plus 10 s).

use std::collections::VecDeque;
use std::sync::Arc;

use super::camera::Camera;
use super::infraction::{footprint, Footprint, InfractionCounter};
use super::observation::Scene;
use super::pedestrian::{Pedestrian, Pedestrians};
use super::route::{Command, Route};
use super::town::{ground, LaneKind, LightState, Town};
use super::traffic::{EgoView, Npc, Traffic, MAX_NPCS};
use super::vehicle::{Rect, VehicleState};
use super::weather::Weather;
use crate::env::{Environment, Event, InfractionKind, Observation, Step};
use crate::error::{check_finite, check_len};
use crate::rng::{derive_seed, rng_from_seed, UailRng};
use crate::{Error, Result};
use rand::Rng;

mod claims;
mod config;
pub mod disturbance;
mod perception;
mod scenario;

pub use config::{DriveConfig, RouteCase, MAX_PEDESTRIANS};
pub use disturbance::{Disturbance, DisturbanceState};
pub use scenario::{goal_position, lane_pose};

/// Seconds added to the timeout per crossing on the route where walkers
/// run: one crossing at the slowest walking speed (10 m at 1 m/s).
const CROSSING_ALLOWANCE_S: f64 = 10.0;

/// Bit of the ego in junction claims.
const EGO_BIT: u64 = 1;

/// The driving environment.
#[derive(Debug, Clone)]
pub struct DriveEnv {
    cfg: DriveConfig,
    town: Arc<Town>,
    ego: VehicleState,
    route: Route,
    scene: Scene,
    traffic: Traffic,
    counter: InfractionCounter,
    rng: UailRng,
    noise: UailRng,
    seed: u64,
    frame: u64,
    max_frames: u64,
    odometer: f64,
    ego_holds: Option<usize>,
    footprint: Footprint,
    done: bool,
    camera: Camera,
    disturb: DisturbanceState,
    disturb_rng: UailRng,
    red_lights: u32,
    /// Actions given but not yet executed (the preset's actuation delay).
    pending: VecDeque<[f32; 2]>,
    /// The lateral disturbance velocity of the last step (m/s, left +).
    drift: f64,
    /// The walkers (none unless the config or preset asks for them).
    peds: Pedestrians,
    ped_rng: UailRng,
    /// Pedestrian collisions counted, and the first frame one may count again.
    ped_hits: u32,
    ped_next: u64,
}

impl DriveEnv {
    /// Validates `config`, loads its town and resets with seed 0.
    pub fn new(config: DriveConfig) -> Result<Self> {
        config.validate()?;
        let town = Town::named_or_file(&config.town)?;
        Self::with_town(config, town)
    }

    /// Like [`new`](Self::new) but shares an already built town (its name
    /// must match `config.town` only by convention).
    pub fn with_town(config: DriveConfig, town: Arc<Town>) -> Result<Self> {
        config.validate()?;
        // Lights off: the env runs on the town's shared copy without them.
        let town = if config.difficulty.preset().lights {
            town
        } else {
            town.without_lights()
        };
        if let Some(case) = &config.case {
            Route::plan(&town, case.start, case.goal)?;
        }
        let start = town.spawn_points[0];
        let route = Route::plan(&town, start, start)?;
        let traffic = Traffic::empty(&town);
        let mut env = DriveEnv {
            cfg: config,
            town,
            ego: VehicleState::default(),
            route,
            scene: Scene::default(),
            traffic,
            counter: InfractionCounter::default(),
            rng: rng_from_seed(0),
            noise: rng_from_seed(0),
            seed: 0,
            frame: 0,
            max_frames: 1,
            odometer: 0.0,
            ego_holds: None,
            footprint: Footprint::default(),
            done: false,
            camera: Camera::default(),
            disturb: DisturbanceState::default(),
            disturb_rng: rng_from_seed(0),
            red_lights: 0,
            pending: VecDeque::new(),
            drift: 0.0,
            peds: Pedestrians::none(),
            ped_rng: rng_from_seed(0),
            ped_hits: 0,
            ped_next: 0,
        };
        env.reset(0)?;
        Ok(env)
    }

    /// The configuration.
    pub fn config(&self) -> &DriveConfig {
        &self.cfg
    }
    /// The town.
    pub fn town(&self) -> &Arc<Town> {
        &self.town
    }
    /// The ego car's state (privileged).
    pub fn ego(&self) -> &VehicleState {
        &self.ego
    }
    /// The current route (replanned when the car strays onto another lane).
    pub fn route(&self) -> &Route {
        &self.route
    }
    /// Privileged per-frame facts (route tracking, leader, junction, command).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
    /// The NPC cars.
    pub fn npcs(&self) -> &[Npc] {
        &self.traffic.cars
    }
    /// Frames since the reset.
    pub fn frame(&self) -> u64 {
        self.frame
    }
    /// The frame at which the episode is truncated.
    pub fn max_frames(&self) -> u64 {
        self.max_frames
    }
    /// Metres driven since the reset.
    pub fn odometer(&self) -> f64 {
        self.odometer
    }
    /// Infraction counts so far: opposite lane, offroad, collision.
    pub fn infraction_counts(&self) -> [u32; 3] {
        self.counter.counts
    }
    /// The last frame's footprint fractions.
    pub fn footprint(&self) -> Footprint {
        self.footprint
    }
    /// The control period in seconds.
    pub fn dt(&self) -> f64 {
        1.0 / self.cfg.control_hz
    }
    /// Seconds since the reset (the traffic lights' clock).
    pub fn time_s(&self) -> f64 {
        self.frame as f64 / self.cfg.control_hz
    }
    /// Red lights run since the reset (entries into a junction on red).
    pub fn red_light_count(&self) -> u32 {
        self.red_lights
    }
    /// Pedestrian collisions counted since the reset.
    pub fn pedestrian_collision_count(&self) -> u32 {
        self.ped_hits
    }
    /// The walkers (empty when the episode has none).
    pub fn pedestrians(&self) -> &[Pedestrian] {
        &self.peds.walkers
    }
    /// The walkers and the crossings they block.
    pub fn pedestrian_state(&self) -> &Pedestrians {
        &self.peds
    }
    /// The actions given but not yet executed, oldest first (as many as the
    /// difficulty preset's actuation delay).
    pub fn pending_actions(&self) -> impl ExactSizeIterator<Item = [f32; 2]> + '_ {
        self.pending.iter().copied()
    }
    /// The lateral disturbance velocity (gust plus road crown) of the last
    /// step, m/s, positive to the left (privileged: the expert reads it).
    pub fn lateral_drift(&self) -> f64 {
        self.drift
    }
    /// The difficulty preset in force.
    pub fn preset(&self) -> crate::drive::difficulty::DifficultyPreset {
        self.cfg.difficulty.preset()
    }

    /// Sets the weather from the next reset on.
    pub fn set_weather(&mut self, weather: Weather) {
        self.cfg.weather = weather;
    }
    /// Sets (or clears) the fixed route from the next reset on.
    pub fn set_case(&mut self, case: Option<RouteCase>) -> Result<()> {
        if let Some(c) = &case {
            Route::plan(&self.town, c.start, c.goal)?;
        }
        self.cfg.case = case;
        Ok(())
    }
    /// Sets the number of NPCs from the next reset on.
    pub fn set_npcs(&mut self, npcs: usize) -> Result<()> {
        if npcs > MAX_NPCS {
            return Err(Error::invalid("npcs", npcs, "must be at most 62"));
        }
        self.cfg.npcs = npcs;
        Ok(())
    }

    fn random_case(&mut self) -> Result<Route> {
        let sp = &self.town.spawn_points;
        let (lo, hi) = self.cfg.route_length_m;
        let mut fallback = None;
        for _ in 0..100 {
            let a = sp[self.rng.random_range(0..sp.len())];
            let b = sp[self.rng.random_range(0..sp.len())];
            if let Ok(route) = Route::plan(&self.town, a, b) {
                if (lo..=hi).contains(&route.length) {
                    return Ok(route);
                }
                if fallback.as_ref().is_none_or(|f: &Route| {
                    (f.length - 0.5 * (lo + hi)).abs() > (route.length - 0.5 * (lo + hi)).abs()
                }) {
                    fallback = Some(route);
                }
            }
        }
        fallback.ok_or_else(|| Error::invalid("town", &self.cfg.town, "no route could be planned"))
    }
    /// The command of the current frame.
    pub fn command(&self) -> Command {
        self.scene.command
    }

    /// Whether the last step ended the episode.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The NPCs' parameters with the preset's speed limit applied.
    fn idm(&self) -> super::traffic::IdmParams {
        let f = self.cfg.difficulty.preset().speed_factor();
        let mut idm = self.cfg.idm;
        idm.speed_range = (idm.speed_range.0 * f, idm.speed_range.1 * f);
        idm
    }
}

impl Environment for DriveEnv {
    fn action_dim(&self) -> usize {
        2
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.seed = seed;
        self.rng = rng_from_seed(derive_seed(seed, 0));
        self.noise = rng_from_seed(derive_seed(seed, 2));
        self.disturb_rng = rng_from_seed(derive_seed(seed, 3));
        self.disturb = DisturbanceState::default();
        self.drift = 0.0;
        self.red_lights = 0;
        self.route = match self.cfg.case {
            Some(case) => Route::plan(&self.town, case.start, case.goal)?,
            None => self.random_case()?,
        };
        let start = self.route.start;
        let seg = self.town.lanes[start.lane].seg;
        self.ego = VehicleState {
            pos: seg.position(start.s, 0.0),
            heading: seg.heading(start.s),
            ..Default::default()
        };
        let mut traffic_rng = rng_from_seed(derive_seed(seed, 1));
        let preset = self.cfg.difficulty.preset();
        self.pending.clear();
        self.pending
            .extend(std::iter::repeat_n([0.0; 2], preset.action_delay));
        let idm = self.idm();
        self.traffic = Traffic::spawn(
            &self.town,
            preset.npcs(self.cfg.npcs),
            &idm,
            self.ego.pos,
            &mut traffic_rng,
        );
        self.rng = traffic_rng;
        // Walkers draw from their own stream: with none, nothing else changes.
        let walkers = self.cfg.pedestrian_count();
        self.peds = if walkers > 0 {
            self.ped_rng = rng_from_seed(derive_seed(seed, 4));
            Pedestrians::spawn(&self.town, walkers, &self.cfg.pedestrian, &mut self.ped_rng)
        } else {
            Pedestrians::none()
        };
        self.ped_hits = 0;
        self.ped_next = 0;
        self.counter = InfractionCounter::default();
        self.frame = 0;
        self.odometer = 0.0;
        self.ego_holds = None;
        self.done = false;
        self.scene = Scene::default();
        // Two light cycles more per traffic light on the route (none when
        // the preset turns lights off): waiting at reds, and for a queue to
        // clear a short green, is not slowness.
        let lights_s: f64 = self
            .route
            .lanes
            .iter()
            .filter_map(|&l| self.town.light_for(l))
            .map(|(li, _)| 2.0 * self.town.lights[li].cycle_s)
            .sum();
        // With walkers, CROSSING_ALLOWANCE_S more per crossing on the route
        // (waiting for someone to cross).
        let crossings_s = if walkers > 0 {
            CROSSING_ALLOWANCE_S
                * self
                    .route
                    .lanes
                    .iter()
                    .map(|&l| self.town.lane_crossings[l].len())
                    .sum::<usize>() as f64
        } else {
            0.0
        };
        let timeout_s = self.route.length / 1000.0 / self.cfg.timeout_kmh * 3600.0
            + self.cfg.timeout_extra_s
            + lights_s
            + crossings_s;
        self.max_frames = (timeout_s * self.cfg.control_hz).ceil() as u64;
        self.track_and_claim();
        self.perceive();
        self.footprint = footprint(
            &self.town,
            self.ego.pos,
            self.ego.heading,
            self.cfg.vehicle.length,
            self.cfg.vehicle.width,
        );
        Ok(self.observe())
    }

    fn clip_action(&self, action: &mut [f32]) {
        crate::env::clamp_unit(action);
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        check_len(|| "drive action [steer, throttle]".into(), 2, action.len())?;
        check_finite(|| "drive action".into(), action)?;
        if self.done {
            return Err(Error::State(
                "DriveEnv::step called after the episode ended; call reset".into(),
            ));
        }
        let dt = 1.0 / self.cfg.control_hz;
        let sub = dt / self.cfg.physics_substeps as f64;
        let prev = self.ego.pos;
        let u_prev = self.scene.u;
        // The actuation delay: the car executes the oldest pending action.
        let applied = match self.pending.pop_front() {
            Some(old) => {
                self.pending.push_back([action[0], action[1]]);
                old
            }
            None => [action[0], action[1]],
        };
        for _ in 0..self.cfg.physics_substeps {
            self.ego.step(
                &self.cfg.vehicle,
                f64::from(applied[0]),
                f64::from(applied[1]),
                sub,
            );
        }
        let t = self.frame as f64 * dt;
        let v_lat = self.disturb.lateral_velocity(
            &self.cfg.disturbance,
            t,
            dt,
            self.ego.speed,
            &mut self.disturb_rng,
        );
        self.drift = v_lat;
        if v_lat != 0.0 {
            self.ego.pos = self.ego.pos + self.ego.forward().perp() * (v_lat * dt);
        }
        let moved = (self.ego.pos - prev).norm();
        self.odometer += moved;
        let lane_before = self.route.lanes[self.scene.route_index];
        // The light as it was while the car crossed the entry line.
        let t_entry = self.time_s();
        self.frame += 1;
        self.track_and_claim();
        let lane_now = self.route.lanes[self.scene.route_index];
        let ran_red = lane_now != lane_before
            && !matches!(
                self.town.lanes[lane_before].kind,
                LaneKind::Connector { .. }
            )
            && self.town.light_state(lane_now, t_entry) == Some(LightState::Red);
        let view = EgoView {
            pos: self.ego.pos,
            heading: self.ego.heading,
            speed: self.ego.speed,
        };
        let idm = self.idm();
        self.traffic.step(
            &self.town,
            &idm,
            view,
            &self.peds,
            dt,
            self.time_s(),
            &mut self.rng,
        );
        if !self.peds.walkers.is_empty() {
            self.peds.step(
                &self.town,
                &self.cfg.pedestrian,
                (self.ego.pos, self.ego.heading, self.ego.speed),
                &self.traffic.cars,
                self.time_s(),
                dt,
                &mut self.ped_rng,
            );
        }
        self.perceive();

        let v = &self.cfg.vehicle;
        let ego_rect = Rect::new(self.ego.pos, self.ego.heading, v.length, v.width);
        let mut collided = false;
        for car in &mut self.traffic.cars {
            let r = Rect::new(
                car.pos,
                car.heading,
                super::traffic::CAR_LENGTH,
                super::traffic::CAR_WIDTH,
            );
            if ego_rect.overlaps(&r) {
                collided = true;
                car.speed = 0.0;
            }
        }
        // Walkers the ego touches: counted like a car collision (once, then
        // suppressed for the collision recount window); the walker is
        // knocked off the street.
        let mut hit_walker = false;
        if !self.peds.walkers.is_empty() {
            let touched = self
                .peds
                .touching(self.ego.pos, self.ego.heading, v.length, v.width);
            if !touched.is_empty() {
                hit_walker = true;
                let back = self.time_s() + self.cfg.pedestrian.away_s.1;
                for i in touched {
                    self.peds.send_away(i, back);
                }
            }
        }
        if collided || hit_walker {
            self.ego.speed = 0.0;
        }
        self.footprint = footprint(
            &self.town,
            self.ego.pos,
            self.ego.heading,
            v.length,
            v.width,
        );
        let mut kinds: Vec<InfractionKind> = Vec::new();
        self.counter.update(
            self.frame,
            self.footprint,
            collided,
            &self.cfg.infractions,
            self.cfg.control_hz,
            &mut kinds,
        );
        if ran_red {
            self.red_lights += 1;
            kinds.push(InfractionKind::RedLight);
        }
        if hit_walker && self.frame >= self.ped_next {
            self.ped_hits += 1;
            self.ped_next = self.frame
                + (self.cfg.infractions.collision_recount_s * self.cfg.control_hz)
                    .round()
                    .max(1.0) as u64;
            kinds.push(InfractionKind::PedestrianCollision);
        }
        let mut events: Vec<Event> = Vec::with_capacity(kinds.len() + 2);
        if moved > 0.0 {
            events.push(Event::Progress { meters: moved });
        }
        let mut reward = (self.scene.u - u_prev).clamp(-5.0, 5.0);
        for k in kinds {
            reward -= 1.0;
            events.push(Event::Infraction(k));
        }
        let mut terminated = false;
        if (self.ego.pos - self.route.goal_pos).norm() < self.cfg.goal_radius_m {
            events.push(Event::GoalReached);
            reward += 10.0;
            terminated = true;
        }
        let severe = !self.town.raster.contains(self.ego.pos)
            || self.town.ground(self.ego.pos) == ground::BUILDING
            || ((collided || hit_walker)
                && (self.cfg.collision_terminates
                    || self.cfg.difficulty.preset().collision_terminates));
        if severe {
            terminated = true;
        }
        let truncated = !terminated && self.frame >= self.max_frames;
        self.done = terminated || truncated;
        Ok(Step {
            observation: self.observe(),
            reward,
            terminated,
            truncated,
            events,
        })
    }
}
