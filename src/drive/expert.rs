//! The expert driver (the simulated human demonstrator).
//!
//! Steering: pure pursuit from the rear axle towards a point on the route
//! `L_d = L_min + k v` metres ahead (on arcs the point is shifted outward so
//! that the car's centre tracks the lane rather than cutting the corner).
//! Speed: a target that drops before curves (`v² ≤ a_lat R` plus braking
//! distance), behind a car ahead and before a junction another car holds,
//! tracked by inverting the car's longitudinal model with a proportional
//! gain. It reads the environment's privileged state, so it answers in any
//! state, including off-route states a learner drives into (it steers back
//! towards the route lane; the environment replans the route if the car
//! ends up on another lane).
//!
//! [`Style`] sets target speed, look-ahead and lane offset (the paper's
//! demonstrations came from several drivers); the optional
//! [`HumanResponse`] adds a reaction delay after a takeover (controls held),
//! a first-order lag on the steering and steering noise.
//!
//! ```
//! use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
//! use uail::env::Environment;
//! use uail::expert::Expert;
//!
//! let mut env = DriveEnv::new(DriveConfig { town: "town2".into(), npcs: 5, ..Default::default() })?;
//! let mut expert = DriveExpert::new(ExpertConfig::default())?;
//! env.reset(3)?;
//! expert.reset(3);
//! for _ in 0..50 {
//!     let action = expert.act(&env)?;
//!     if env.step(&action)?.done() { break; }
//! }
//! assert_eq!(env.infraction_counts(), [0, 0, 0]);
//! # Ok::<(), uail::Error>(())
//! ```

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::env::DriveEnv;
use super::geometry::wrap_angle;
use crate::env::Action;
use crate::expert::Expert;
use crate::rng::{rng_from_seed, UailRng};
use crate::{Error, Result};

/// Corner arcs (at nodes that are no junction) tighter than this radius
/// (m) get a short look-ahead and a lower turn speed.
pub const TIGHT_CORNER_RADIUS: f64 = 7.5;

/// A driving style.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Style {
    /// Slow, long look-ahead, keeps slightly right.
    Cautious,
    /// The default driver.
    #[default]
    Normal,
    /// Faster, shorter look-ahead, keeps slightly left.
    Sporty,
}

/// The numbers behind a style.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StyleParams {
    /// Cruise speed (m/s).
    pub target_speed: f64,
    /// Look-ahead growth with speed (seconds).
    pub lookahead_gain: f64,
    /// Look-ahead at standstill (metres).
    pub lookahead_min: f64,
    /// Offset from the lane centre on roads (metres, positive = left).
    pub lane_offset: f64,
    /// Lateral acceleration accepted in turns (m/s²).
    pub lateral_accel: f64,
    /// Time headway kept behind a car ahead (seconds).
    pub headway: f64,
}

impl Style {
    /// The style's parameters.
    pub fn params(self) -> StyleParams {
        match self {
            Style::Cautious => StyleParams {
                target_speed: 6.0,
                lookahead_gain: 0.5,
                lookahead_min: 3.5,
                lane_offset: -0.2,
                lateral_accel: 1.6,
                headway: 1.5,
            },
            Style::Normal => StyleParams {
                target_speed: 7.5,
                lookahead_gain: 0.45,
                lookahead_min: 3.0,
                lane_offset: 0.0,
                lateral_accel: 2.0,
                headway: 1.0,
            },
            Style::Sporty => StyleParams {
                target_speed: 9.0,
                lookahead_gain: 0.4,
                lookahead_min: 3.0,
                lane_offset: 0.2,
                lateral_accel: 2.5,
                headway: 0.8,
            },
        }
    }
}

impl StyleParams {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let check = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v >= lo && v <= hi {
                Ok(())
            } else {
                Err(Error::invalid(
                    name,
                    v,
                    "out of range (see StyleParams docs)",
                ))
            }
        };
        check("target_speed", self.target_speed, 0.5, 15.0)?;
        check("lookahead_gain", self.lookahead_gain, 0.0, 3.0)?;
        check("lookahead_min", self.lookahead_min, 1.0, 15.0)?;
        check("lane_offset", self.lane_offset, -0.8, 0.8)?;
        check("lateral_accel", self.lateral_accel, 0.5, 6.0)?;
        check("headway", self.headway, 0.0, 5.0)
    }
}

/// A model of a human taking over: reaction delay, first-order lag and
/// steering noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HumanResponse {
    /// Seconds after a takeover during which the previous controls are held.
    pub reaction_s: f64,
    /// Time constant of the first-order lag on the steering (seconds).
    pub lag_s: f64,
    /// Standard deviation of Gaussian noise on the steering command.
    pub steer_noise: f64,
}

impl Default for HumanResponse {
    fn default() -> Self {
        HumanResponse {
            reaction_s: 0.3,
            lag_s: 0.2,
            steer_noise: 0.02,
        }
    }
}

/// Expert configuration.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// The driving style.
    pub style: Style,
    /// Overrides the style's parameters.
    pub params: Option<StyleParams>,
    /// Human-response model; `None` is an ideal, instant expert.
    pub human: Option<HumanResponse>,
}

impl ExpertConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.params.unwrap_or(self.style.params()).validate()?;
        if let Some(h) = self.human {
            for (name, v) in [
                ("human.reaction_s", h.reaction_s),
                ("human.lag_s", h.lag_s),
                ("human.steer_noise", h.steer_noise),
            ] {
                if !(0.0..=5.0).contains(&v) {
                    return Err(Error::invalid(name, v, "must lie in [0, 5]"));
                }
            }
        }
        Ok(())
    }
}

/// The expert driver for [`DriveEnv`].
#[derive(Debug, Clone)]
pub struct DriveExpert {
    cfg: ExpertConfig,
    params: StyleParams,
    rng: UailRng,
    in_control: bool,
    took_over: bool,
    since_takeover: usize,
    held: [f64; 2],
}

impl DriveExpert {
    /// An expert with the given configuration.
    pub fn new(cfg: ExpertConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(DriveExpert {
            cfg,
            params: cfg.params.unwrap_or(cfg.style.params()),
            rng: rng_from_seed(0),
            in_control: true,
            took_over: true,
            since_takeover: 0,
            held: [0.0; 2],
        })
    }

    /// The ideal (instant, noise-free) action in `env`'s current state.
    ///
    /// Under an actuation delay (a difficulty preset) the expert knows the
    /// actions still pending: it predicts the car's state once they have
    /// run (the car's own model, no disturbance) and acts for that state.
    pub fn ideal_action(&self, env: &DriveEnv) -> [f64; 2] {
        let town = env.town();
        let route = env.route();
        let mut sc = *env.scene();
        let vp = &env.config().vehicle;
        let preset = env.preset();
        let mut p = self.params;
        p.target_speed *= preset.speed_factor();
        let p = &p;
        let predicted;
        let ego = if env.pending_actions().len() == 0 {
            env.ego()
        } else {
            let mut e = *env.ego();
            let dt = env.dt() / env.config().physics_substeps as f64;
            let mut horizon = 0.0;
            let drift = env.lateral_drift();
            for a in env.pending_actions() {
                for _ in 0..env.config().physics_substeps {
                    e.step(vp, f64::from(a[0]), f64::from(a[1]), dt);
                }
                e.pos = e.pos + e.forward().perp() * (drift * env.dt());
                horizon += env.dt();
            }
            let (idx, s, r) = route.track(town, e.pos, sc.route_index);
            let lane = &town.lanes[route.lanes[idx]];
            let u = route.u(idx, s);
            let travelled = u - sc.u;
            sc.route_index = idx;
            sc.u = u;
            sc.lateral = r;
            sc.heading_error =
                wrap_angle(e.heading - town.heading(route.lanes[idx], s.clamp(0.0, lane.length())));
            if let Some((gap, lead)) = sc.leader.as_mut() {
                *gap -= travelled - *lead * horizon;
            }
            if let Some(j) = sc.junction.as_mut() {
                j.distance = (j.distance - travelled).max(0.0);
            }
            if let Some(gap) = sc.pedestrian.as_mut() {
                *gap = (*gap - travelled).max(0.0);
            }
            predicted = e;
            &predicted
        };
        let sc = &sc;
        let v = ego.speed;
        let lr = 0.5 * vp.wheelbase;

        // A tight corner (a connector at a node that is no junction, of
        // radius under TIGHT_CORNER_RADIUS: town3's 112° corner `a0`; town1
        // and town2 have none) within 10 m ahead or under the car: a short
        // look-ahead (the outward shift of the pursuit point, tuned for
        // steady arcs, would swing the car wide at the entry) and slower.
        let tight = |k: usize| {
            let lane = &town.lanes[route.lanes[k]];
            matches!(lane.kind, super::town::LaneKind::Connector { node, .. }
                if !town.nodes[node].is_junction())
                && lane.seg.curvature().abs() * TIGHT_CORNER_RADIUS > 1.0
        };
        let mut near_tight = false;
        let mut k = sc.route_index;
        while k < route.lanes.len() && route.offsets[k] - sc.u <= 10.0 {
            if tight(k) {
                near_tight = true;
                break;
            }
            k += 1;
        }
        // Steering: pure pursuit.
        let mut ld = (p.lookahead_min + p.lookahead_gain * v).min(12.0);
        if near_tight {
            ld = ld.min(1.5 + 0.3 * v);
        }
        let ut = sc.u + ld;
        let i = route.index_at(ut, sc.route_index);
        let lane = &town.lanes[route.lanes[i]];
        let s = (ut - route.offsets[i]).clamp(0.0, lane.length());
        let kappa = lane.seg.curvature();
        let mut r_t = if kappa == 0.0 { p.lane_offset } else { 0.0 };
        if kappa != 0.0 {
            let radius = 1.0 / kappa.abs();
            let shift = (radius * radius + ld * ld - lr * lr).sqrt() - radius;
            r_t -= kappa.signum() * shift;
        }
        let target = lane.seg.position(s, r_t);
        let rear = ego.pos - ego.forward() * lr;
        let to = target - rear;
        // Crab into a lateral drift (gust, crown) so that the car's track,
        // not its nose, points at the target.
        let drift = env.lateral_drift();
        let crab = if drift != 0.0 {
            drift.atan2(v.max(1.0))
        } else {
            0.0
        };
        let alpha = wrap_angle(to.y.atan2(to.x) - ego.heading - crab);
        let max = vp.max_steer();
        let delta = if alpha.abs() < std::f64::consts::FRAC_PI_2 {
            (2.0 * vp.wheelbase * alpha.sin() / to.norm().max(0.5)).atan()
        } else {
            alpha.signum() * max
        };
        let steer = (delta / max).clamp(-1.0, 1.0);

        // Speed target.
        let b = 2.0;
        let mut vt = p.target_speed;
        let horizon = v * v / (2.0 * b) + 12.0;
        let mut k = sc.route_index;
        while k < route.lanes.len() {
            let off = route.offsets[k] - sc.u;
            if off > horizon {
                break;
            }
            let seg = &town.lanes[route.lanes[k]].seg;
            let c = seg.curvature().abs();
            if c > 0.0 {
                let a_lat = if tight(k) {
                    0.6 * p.lateral_accel
                } else {
                    p.lateral_accel
                };
                let v_turn = (a_lat / c).sqrt();
                vt = vt.min((v_turn * v_turn + 2.0 * b * off.max(0.0)).sqrt());
            }
            k += 1;
        }
        // At a skewed junction (a node whose arms are not all axis-aligned:
        // town3's; every node of town1 and town2 is square) connectors from
        // one incoming lane diverge slowly, so a car ahead on the other one
        // (stalled there, say) can leave the features' 2.4 m corridor and
        // still be in the way: stop before the body swept along the path
        // would touch it.
        if let Some((room, lead)) = skewed_junction_leader(env, sc) {
            let room = (room - 1.0).max(0.0);
            vt = vt.min((lead * lead + 2.0 * 2.5 * room).sqrt());
            if room < 0.3 {
                vt = vt.min(lead);
            }
        }
        if let Some((gap, lead)) = sc.leader {
            let standstill = 4.0;
            let room = (gap - standstill - p.headway * v).max(0.0);
            vt = vt.min((lead * lead + 2.0 * 2.5 * room).sqrt());
            if gap < standstill {
                vt = 0.0;
            }
        }
        // At a light the stop line matters: brake with the constant
        // deceleration that stops the car there (more than the profile's
        // proportional tracking would give).
        let mut stop_decel: f64 = 0.0;
        if let Some(j) = sc.junction {
            if j.blocked {
                let d = j.distance - 1.5;
                vt = if d < 0.3 {
                    0.0
                } else {
                    vt.min((2.0 * 2.5 * d).sqrt())
                };
                if j.light.is_some() {
                    stop_decel = v * v / (2.0 * d.max(0.3));
                }
            }
        }
        // A crossing a walker blocks: stop 2 m before it at the constant
        // deceleration that gets there.
        if let Some(gap) = sc.pedestrian {
            let d = gap - 2.0;
            vt = if d < 0.3 {
                0.0
            } else {
                vt.min((2.0 * 2.5 * d).sqrt())
            };
            stop_decel = stop_decel.max(v * v / (2.0 * d.max(0.3)));
        }
        // Invert the longitudinal model: a = throttle * a_max (or brake) - drag v.
        let mut a_des = 1.5 * (vt - v);
        if stop_decel > 0.5 {
            a_des = a_des.min(-stop_decel);
        }
        let a_des = a_des.clamp(-vp.max_brake, vp.max_accel);
        let throttle = if vt < 0.05 && v < 0.5 {
            -1.0
        } else {
            let need = a_des + vp.drag * v;
            if need >= 0.0 {
                need / vp.max_accel
            } else {
                need / vp.max_brake
            }
        };
        [steer, throttle.clamp(-1.0, 1.0)]
    }
}

/// Sweeps the ego's body (with 0.4 m of margin) along the route for the
/// next 15 m and returns how far its centre can advance before it would
/// touch a car, counting only poses on connectors of skewed junctions
/// (nodes that are not square): `(gap, that car's speed)`.
fn skewed_junction_leader(env: &DriveEnv, sc: &super::observation::Scene) -> Option<(f64, f64)> {
    use super::traffic::{CAR_LENGTH, CAR_WIDTH};
    use super::vehicle::Rect;
    let town = env.town();
    let route = env.route();
    let skewed = |k: usize| {
        matches!(town.lanes[route.lanes[k]].kind, super::town::LaneKind::Connector { node, .. }
            if town.nodes[node].is_junction() && !town.nodes[node].square)
    };
    // Only near such a junction.
    let mut k = sc.route_index;
    let mut any = false;
    while k < route.lanes.len() && route.offsets[k] - sc.u <= 15.0 {
        any |= skewed(k);
        k += 1;
    }
    if !any {
        return None;
    }
    let vp = &env.config().vehicle;
    let near: Vec<Rect> = env
        .npcs()
        .iter()
        .filter(|c| (c.pos - env.ego().pos).norm2() < 25.0 * 25.0)
        .map(|c| Rect::new(c.pos, c.heading, CAR_LENGTH, CAR_WIDTH))
        .collect();
    let speeds: Vec<f64> = env
        .npcs()
        .iter()
        .filter(|c| (c.pos - env.ego().pos).norm2() < 25.0 * 25.0)
        .map(|c| c.speed)
        .collect();
    let mut hint = sc.route_index;
    let mut d = 0.5;
    while d <= 15.0 {
        let u = sc.u + d;
        let i = route.index_at(u, hint);
        hint = i;
        if skewed(i) {
            let lane = &town.lanes[route.lanes[i]];
            let s = (u - route.offsets[i]).clamp(0.0, lane.length());
            let body = Rect::new(
                lane.seg.position(s, 0.0),
                lane.seg.heading(s),
                vp.length + 0.8,
                vp.width + 0.8,
            );
            if let Some(j) = near.iter().position(|r| body.overlaps(r)) {
                return Some(((d - 0.5).max(0.0), speeds[j]));
            }
        }
        d += 0.5;
    }
    None
}

impl Expert<DriveEnv> for DriveExpert {
    fn reset(&mut self, seed: u64) {
        self.rng = rng_from_seed(seed ^ 0xE4_9E27);
        self.in_control = true;
        self.took_over = true;
        self.since_takeover = 0;
    }

    fn act(&mut self, env: &DriveEnv) -> Result<Action> {
        let ideal = self.ideal_action(env);
        let Some(h) = self.cfg.human else {
            return Ok(vec![ideal[0] as f32, ideal[1] as f32]);
        };
        let mut out = ideal;
        if self.in_control {
            if self.took_over {
                let ego = env.ego();
                self.held = [ego.steer / env.config().vehicle.max_steer(), ego.throttle];
                self.took_over = false;
                self.since_takeover = 0;
            }
            let dt = env.dt();
            if (self.since_takeover as f64) * dt >= h.reaction_s {
                // The lag acts on the steering wheel; pedals follow at once
                // after the reaction time (a lagged brake rear-ends cars).
                let a = dt / (h.lag_s + dt);
                self.held[0] += a * (ideal[0] - self.held[0]);
                self.held[1] = ideal[1];
            }
            self.since_takeover += 1;
            out = self.held;
        }
        if h.steer_noise > 0.0 {
            out[0] += self.rng.sample::<f64, _>(StandardNormal) * h.steer_noise;
        }
        Ok(vec![
            out[0].clamp(-1.0, 1.0) as f32,
            out[1].clamp(-1.0, 1.0) as f32,
        ])
    }

    fn on_control_change(&mut self, in_control: bool) {
        if in_control && !self.in_control {
            self.took_over = true;
        }
        self.in_control = in_control;
    }
}
