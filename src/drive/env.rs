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

use std::sync::Arc;

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::camera::Camera;
use super::geometry::{wrap_angle, Vec2};
use super::infraction::{footprint, Footprint, InfractionCounter, InfractionThresholds};
use super::observation::{self, JunctionAhead, ObservationMode, Scene, CAMERA_FEATURES};
use super::route::{Command, Route};
use super::town::{ground, LaneId, LaneKind, LanePoint, Town};
use super::traffic::{claim_distance, EgoView, IdmParams, Npc, Traffic, MAX_NPCS};
use super::vehicle::{Rect, VehicleParams, VehicleState};
use super::weather::Weather;
use crate::env::{Environment, Event, Image, InfractionKind, Observation, Step};
use crate::error::{check_finite, check_len};
use crate::rng::{derive_seed, rng_from_seed, UailRng};
use crate::{Error, Result};

/// A fixed start and goal (a benchmark case).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouteCase {
    /// Where the ego starts (at rest, aligned with the lane).
    pub start: LanePoint,
    /// Where it must arrive.
    pub goal: LanePoint,
}

/// Configuration of a [`DriveEnv`].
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
        }
    }
}

impl DriveConfig {
    /// Checks every field (not the town, which [`DriveEnv::new`] loads).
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
        if !(self.timeout_extra_s >= 0.0 && self.timeout_extra_s.is_finite()) {
            return Err(Error::invalid(
                "timeout_extra_s",
                self.timeout_extra_s,
                "must be finite and >= 0",
            ));
        }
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
        self.vehicle.validate()?;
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

    fn track_and_claim(&mut self) {
        let town = &*self.town;
        let (mut idx, mut s, mut r) = self.route.track(town, self.ego.pos, self.scene.route_index);
        if r.abs() > self.cfg.replan_distance_m {
            if let Some((lane, sl, rl)) = town.nearest_lane(self.ego.pos, self.ego.heading) {
                if rl.abs() < r.abs() && lane != self.route.lanes[idx] {
                    let start = LanePoint {
                        lane,
                        s: sl.clamp(0.0, town.lanes[lane].length()),
                    };
                    if let Ok(route) = Route::plan(town, start, self.route.goal) {
                        self.route = route;
                        (idx, s, r) = self.route.track(town, self.ego.pos, 0);
                    }
                }
            }
        }
        let u = self.route.u(idx, s);
        let lane = &town.lanes[self.route.lanes[idx]];
        self.scene.route_index = idx;
        self.scene.u = u;
        self.scene.lateral = r;
        self.scene.heading_error =
            wrap_angle(self.ego.heading - lane.seg.heading(s.clamp(0.0, lane.length())));
        let j = town.junction_half_size;
        let half_len = 0.5 * self.cfg.vehicle.length;
        if let Some(node) = self.ego_holds {
            let d = self.ego.pos - town.nodes[node].pos;
            if d.x.abs().max(d.y.abs()) > j + half_len + 0.5 {
                let approaching = self.route.next_junction(idx).is_some_and(|k| {
                    town.junction_turn(self.route.lanes[k]).map(|t| t.0) == Some(node)
                        && self.route.offsets[k] - u < claim_distance(self.ego.speed) + half_len
                });
                if !approaching {
                    self.traffic.release_node(town, node, EGO_BIT);
                    self.ego_holds = None;
                }
            }
        }
        let mut waits_for = None;
        if self.ego_holds.is_none() {
            if let Some(k) = self.route.next_junction(idx) {
                let conn = self.route.lanes[k];
                if let LaneKind::Connector { node, .. } = town.lanes[conn].kind {
                    let dist = self.route.offsets[k] - u - half_len;
                    if k == idx
                        || (dist <= claim_distance(self.ego.speed)
                            && self.traffic.can_claim(town, conn, EGO_BIT))
                    {
                        self.traffic.claim(town, conn, EGO_BIT);
                        self.ego_holds = Some(node);
                    } else if dist <= claim_distance(self.ego.speed) {
                        waits_for = Some(conn);
                    }
                }
            }
        }
        self.traffic.set_waiting(town, EGO_BIT, waits_for);
        // A car inside a junction area off its reserved path (or with none)
        // reserves the whole junction, wherever it came from.
        for (n, node) in town.nodes.iter().enumerate() {
            let d = self.ego.pos - node.pos;
            if node.is_junction() && d.x.abs() < j && d.y.abs() < j {
                if self.ego_holds != Some(n) || r.abs() > 1.5 {
                    if let Some(old) = self.ego_holds.filter(|&o| o != n) {
                        self.traffic.release_node(town, old, EGO_BIT);
                    }
                    self.traffic.claim_all(town, n, EGO_BIT);
                    self.ego_holds = Some(n);
                }
                break;
            }
        }
    }

    fn perceive(&mut self) {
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
                let (s, r) = seg.local(car.pos);
                if s >= -0.5 && s <= seg.length() + 0.5 && r.abs() < 2.4 {
                    let along = start + s;
                    if along > 0.0 {
                        let gap = (along - half_len - 0.5 * super::traffic::CAR_LENGTH).max(0.0);
                        if leader.is_none_or(|l| gap < l.0) {
                            leader = Some((gap, car.speed));
                        }
                    }
                    break;
                }
                k += 1;
            }
        }
        self.scene.leader = leader;
        self.scene.junction = self.route.next_junction(idx).and_then(|k| {
            let conn = self.route.lanes[k];
            match town.lanes[conn].kind {
                LaneKind::Connector { node, .. } => {
                    let holds = self.ego_holds == Some(node);
                    Some(JunctionAhead {
                        node,
                        distance: if k == idx {
                            0.0
                        } else {
                            (self.route.offsets[k] - u - half_len).max(0.0)
                        },
                        blocked: !holds && !self.traffic.can_claim(town, conn, EGO_BIT),
                        route_index: k,
                    })
                }
                _ => None,
            }
        });
        self.scene.command = self.route.command(town, idx, u);
    }

    fn observe(&mut self) -> Observation {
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
                let mut image = Image::zeros(3, super::camera::SIZE, super::camera::SIZE);
                self.camera.render(
                    &self.town,
                    &self.ego,
                    &self.traffic.cars,
                    &effect,
                    derive_seed(self.seed, self.frame),
                    &mut image,
                );
                let mut features = Vec::with_capacity(CAMERA_FEATURES);
                features.push((self.ego.speed / 10.0) as f32);
                observation::push_command(self.scene.command, &mut features);
                Observation {
                    features,
                    image: Some(image),
                    command: self.scene.command.code(),
                }
            }
        }
    }

    /// The command of the current frame.
    pub fn command(&self) -> Command {
        self.scene.command
    }

    /// Whether the last step ended the episode.
    pub fn is_done(&self) -> bool {
        self.done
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
        self.traffic = Traffic::spawn(
            &self.town,
            self.cfg.npcs,
            &self.cfg.idm,
            self.ego.pos,
            &mut traffic_rng,
        );
        self.rng = traffic_rng;
        self.counter = InfractionCounter::default();
        self.frame = 0;
        self.odometer = 0.0;
        self.ego_holds = None;
        self.done = false;
        self.scene = Scene::default();
        let timeout_s =
            self.route.length / 1000.0 / self.cfg.timeout_kmh * 3600.0 + self.cfg.timeout_extra_s;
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

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        check_len(|| "drive action [steer, throttle]".into(), 2, action.len())?;
        check_finite(|| "drive action".into(), action)?;
        if self.done {
            return Err(Error::User(
                "DriveEnv::step called after the episode ended; call reset".into(),
            ));
        }
        let dt = 1.0 / self.cfg.control_hz;
        let sub = dt / self.cfg.physics_substeps as f64;
        let prev = self.ego.pos;
        let u_prev = self.scene.u;
        for _ in 0..self.cfg.physics_substeps {
            self.ego.step(
                &self.cfg.vehicle,
                f64::from(action[0]),
                f64::from(action[1]),
                sub,
            );
        }
        let moved = (self.ego.pos - prev).norm();
        self.odometer += moved;
        self.frame += 1;
        self.track_and_claim();
        let view = EgoView {
            pos: self.ego.pos,
            heading: self.ego.heading,
            speed: self.ego.speed,
        };
        self.traffic
            .step(&self.town, &self.cfg.idm, view, dt, &mut self.rng);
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
        if collided {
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
            || (collided && self.cfg.collision_terminates);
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
