//! The ego car: a kinematic bicycle model (as in highway-env, Polack 2017).
//!
//! With wheelbase `L`, rear-axle-to-centre `l_r = L / 2` and front-wheel
//! angle `δ`: slip angle `β = atan(½ tan δ)`, `ẋ = v cos(ψ + β)`,
//! `ẏ = v sin(ψ + β)`, `ψ̇ = v sin β / l_r`. Each sub-step integrates this
//! exactly for constant `v` and `δ` (the centre moves on a circle of radius
//! `l_r / sin β`, the rear axle on one of radius `L / tan δ`), so the turning
//! radius does not depend on the step size.

use serde::{Deserialize, Serialize};

use super::geometry::Vec2;
use crate::error::check_finite_non_negative;
use crate::{Error, Result};

/// Physical parameters of a car.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Wheelbase in metres.
    pub wheelbase: f64,
    /// Body length in metres.
    pub length: f64,
    /// Body width in metres.
    pub width: f64,
    /// Front-wheel angle at steer = ±1, in degrees.
    pub max_steer_deg: f64,
    /// Fastest front-wheel angle change, in degrees per second.
    pub max_steer_rate_deg: f64,
    /// Acceleration at throttle = 1 (m/s²).
    pub max_accel: f64,
    /// Deceleration at throttle = -1 (m/s²).
    pub max_brake: f64,
    /// Coasting drag: deceleration per m/s of speed (1/s).
    pub drag: f64,
    /// Top speed (m/s).
    pub max_speed: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        VehicleParams {
            wheelbase: 2.5,
            length: 4.5,
            width: 2.0,
            max_steer_deg: 35.0,
            max_steer_rate_deg: 120.0,
            max_accel: 4.0,
            max_brake: 8.0,
            drag: 0.05,
            max_speed: 20.0,
        }
    }
}

impl VehicleParams {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let pos = |name: &'static str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(Error::invalid(name, v, "must be finite and > 0"))
            }
        };
        pos("wheelbase", self.wheelbase)?;
        pos("length", self.length)?;
        pos("width", self.width)?;
        pos("max_steer_rate_deg", self.max_steer_rate_deg)?;
        pos("max_accel", self.max_accel)?;
        pos("max_brake", self.max_brake)?;
        pos("max_speed", self.max_speed)?;
        check_finite_non_negative("drag", self.drag)?;
        if !(self.max_steer_deg > 0.0 && self.max_steer_deg < 80.0) {
            return Err(Error::invalid(
                "max_steer_deg",
                self.max_steer_deg,
                "must lie in (0, 80)",
            ));
        }
        if self.wheelbase > self.length {
            return Err(Error::invalid(
                "wheelbase",
                self.wheelbase,
                "must not exceed the body length",
            ));
        }
        Ok(())
    }

    /// Maximum front-wheel angle in radians.
    pub fn max_steer(&self) -> f64 {
        self.max_steer_deg.to_radians()
    }
}

/// The car's state: centre position, heading, speed and current wheel angle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VehicleState {
    /// Centre of the body (the bicycle's centre of gravity).
    pub pos: Vec2,
    /// Heading in radians.
    pub heading: f64,
    /// Forward speed in m/s (never negative: braking stops the car).
    pub speed: f64,
    /// Front-wheel angle in radians.
    pub steer: f64,
    /// The last throttle command in [-1, 1].
    pub throttle: f64,
}

impl VehicleState {
    /// Advances by `dt` seconds under normalised `steer` and `throttle` in
    /// [-1, 1] (values outside are clamped).
    pub fn step(&mut self, p: &VehicleParams, steer: f64, throttle: f64, dt: f64) {
        let max = p.max_steer();
        let target = steer.clamp(-1.0, 1.0) * max;
        let rate = p.max_steer_rate_deg.to_radians() * dt;
        self.steer += (target - self.steer).clamp(-rate, rate);
        let throttle = throttle.clamp(-1.0, 1.0);
        self.throttle = throttle;
        let accel = if throttle >= 0.0 {
            throttle * p.max_accel
        } else {
            throttle * p.max_brake
        } - p.drag * self.speed;
        let v0 = self.speed;
        let v1 = (v0 + accel * dt).clamp(0.0, p.max_speed);
        let v = 0.5 * (v0 + v1);
        self.speed = v1;
        let lr = 0.5 * p.wheelbase;
        let beta = (0.5 * self.steer.tan()).atan();
        let yaw_rate = v * beta.sin() / lr;
        let theta0 = self.heading + beta;
        if yaw_rate.abs() * dt < 1e-9 {
            self.pos = self.pos + Vec2::from_heading(theta0) * (v * dt);
        } else {
            let theta1 = theta0 + yaw_rate * dt;
            let k = v / yaw_rate;
            self.pos = self.pos
                + Vec2::new(
                    k * (theta1.sin() - theta0.sin()),
                    k * (theta0.cos() - theta1.cos()),
                );
        }
        self.heading = super::geometry::wrap_angle(self.heading + yaw_rate * dt);
    }

    /// Unit vector along the body.
    pub fn forward(&self) -> Vec2 {
        Vec2::from_heading(self.heading)
    }
}

/// An oriented rectangle: centre, heading, half length and half width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Centre.
    pub center: Vec2,
    /// Heading of the long axis.
    pub heading: f64,
    /// Half the length.
    pub half_length: f64,
    /// Half the width.
    pub half_width: f64,
}

impl Rect {
    /// A car-shaped rectangle.
    pub fn new(center: Vec2, heading: f64, length: f64, width: f64) -> Self {
        Rect {
            center,
            heading,
            half_length: 0.5 * length,
            half_width: 0.5 * width,
        }
    }

    /// Whether two rectangles overlap, by the separating-axis test (with a
    /// bounding-circle early exit).
    pub fn overlaps(&self, o: &Rect) -> bool {
        let d = o.center - self.center;
        let diag = |hl: f64, hw: f64| (hl * hl + hw * hw).sqrt();
        let reach = diag(self.half_length, self.half_width) + diag(o.half_length, o.half_width);
        if d.norm2() > reach * reach {
            return false;
        }
        let fa = Vec2::from_heading(self.heading);
        let fb = Vec2::from_heading(o.heading);
        for axis in [fa, fa.perp(), fb, fb.perp()] {
            let ra =
                self.half_length * fa.dot(axis).abs() + self.half_width * fa.perp().dot(axis).abs();
            let rb = o.half_length * fb.dot(axis).abs() + o.half_width * fb.perp().dot(axis).abs();
            if d.dot(axis).abs() > ra + rb {
                return false;
            }
        }
        true
    }
}

/// Whether two equally sized oriented rectangles `(centre, heading)` overlap.
pub fn rectangles_overlap(
    a: (Vec2, f64),
    b: (Vec2, f64),
    half_length: f64,
    half_width: f64,
) -> bool {
    let ra = Rect {
        center: a.0,
        heading: a.1,
        half_length,
        half_width,
    };
    let rb = Rect {
        center: b.0,
        heading: b.1,
        half_length,
        half_width,
    };
    ra.overlaps(&rb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn drive(steer: f64, speed: f64, steps: usize, dt: f64) -> Vec<VehicleState> {
        let p = VehicleParams {
            drag: 0.0,
            max_steer_rate_deg: 1e6,
            ..Default::default()
        };
        let mut s = VehicleState {
            speed,
            ..Default::default()
        };
        let mut out = Vec::new();
        for _ in 0..steps {
            // Throttle exactly cancelling nothing: drag is zero, so 0 keeps speed.
            s.step(&p, steer, 0.0, dt);
            out.push(s);
        }
        out
    }

    proptest! {
        #[test]
        fn zero_steer_keeps_a_straight_line(speed in 0.5f64..15.0, heading in -3.0f64..3.0) {
            let p = VehicleParams::default();
            let mut s = VehicleState { heading, speed, ..Default::default() };
            for _ in 0..100 {
                s.step(&p, 0.0, 0.3, 0.02);
            }
            let lateral = Vec2::from_heading(heading).cross(s.pos);
            prop_assert!(lateral.abs() < 1e-9);
            prop_assert!((s.heading - heading).abs() < 1e-12);
        }

        #[test]
        fn turning_radius_matches_geometry(steer in 0.1f64..1.0, sign in prop::bool::ANY) {
            let steer = if sign { steer } else { -steer };
            let p = VehicleParams::default();
            let delta = steer * p.max_steer();
            let trace = drive(steer, 5.0, 400, 0.02);
            // The rear axle moves on a circle of radius L / tan δ around a
            // centre on the rear-axle line: fit it from three points.
            let rear = |s: &VehicleState| s.pos - s.forward() * (0.5 * p.wheelbase);
            let (a, b, c) = (rear(&trace[50]), rear(&trace[150]), rear(&trace[250]));
            let radius = circumradius(a, b, c);
            let expected = p.wheelbase / delta.tan().abs();
            prop_assert!((radius - expected).abs() < 1e-6 * expected, "{} vs {}", radius, expected);
        }
    }

    fn circumradius(a: Vec2, b: Vec2, c: Vec2) -> f64 {
        let (ab, bc, ca) = ((b - a).norm(), (c - b).norm(), (a - c).norm());
        let area2 = (b - a).cross(c - a).abs();
        ab * bc * ca / (2.0 * area2)
    }

    #[test]
    fn braking_stops_without_reversing() {
        let p = VehicleParams::default();
        let mut s = VehicleState {
            speed: 10.0,
            ..Default::default()
        };
        for _ in 0..100 {
            s.step(&p, 0.0, -1.0, 0.02);
        }
        assert_eq!(s.speed, 0.0);
    }

    #[test]
    fn steering_rate_is_limited() {
        let p = VehicleParams::default();
        let mut s = VehicleState::default();
        s.step(&p, 1.0, 0.0, 0.02);
        assert!((s.steer - p.max_steer_rate_deg.to_radians() * 0.02).abs() < 1e-12);
    }

    #[test]
    fn sat_overlap() {
        let o = Vec2::new(0.0, 0.0);
        assert!(rectangles_overlap(
            (o, 0.0),
            (Vec2::new(4.0, 0.0), 0.0),
            2.25,
            1.0
        ));
        assert!(!rectangles_overlap(
            (o, 0.0),
            (Vec2::new(4.6, 0.0), 0.0),
            2.25,
            1.0
        ));
        assert!(!rectangles_overlap(
            (o, 0.0),
            (Vec2::new(0.0, 2.1), 0.0),
            2.25,
            1.0
        ));
        assert!(rectangles_overlap(
            (o, 0.0),
            (Vec2::new(0.0, 2.1), 1.57),
            2.25,
            1.0
        ));
    }
}
