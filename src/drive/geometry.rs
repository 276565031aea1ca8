//! Lane geometry: straight and circular-arc centrelines with Frenet coordinates.
//!
//! A point on a lane is `(s, r)`: `s` metres along the centreline from its
//! start, `r` metres to the *left* of it. [`Segment::position`] and
//! [`Segment::local`] convert between Frenet and world coordinates and are
//! exact inverses on the segment (tested by a proptest round trip).

use serde::{Deserialize, Serialize};

/// A 2-D point or vector in world metres (x east, y north).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vec2 {
    /// East.
    pub x: f64,
    /// North.
    pub y: f64,
}

impl Vec2 {
    /// The vector `(x, y)`.
    pub const fn new(x: f64, y: f64) -> Self {
        Vec2 { x, y }
    }
    /// Unit vector at heading `psi` (radians, counter-clockwise from east).
    pub fn from_heading(psi: f64) -> Self {
        let (s, c) = psi.sin_cos();
        Vec2 { x: c, y: s }
    }
    /// Dot product.
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// 2-D cross product (z component).
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    /// Euclidean length.
    #[inline]
    pub fn norm(self) -> f64 {
        // Plain sqrt: coordinates are metres, far from overflow, and
        // `hypot` is several times slower.
        (self.x * self.x + self.y * self.y).sqrt()
    }
    /// Squared length.
    pub fn norm2(self) -> f64 {
        self.x * self.x + self.y * self.y
    }
    /// The vector rotated by +90°.
    pub fn perp(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }
}

impl std::ops::Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}
impl std::ops::Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}
impl std::ops::Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

/// Wraps an angle to (-π, π].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    // Fast path for the common case (a few turns at most), no fmod.
    if a > -PI && a <= PI {
        return a;
    }
    if a > PI && a <= 3.0 * PI {
        return a - TAU;
    }
    if a > -3.0 * PI && a <= -PI {
        return a + TAU;
    }
    let mut a = a % TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// One lane centreline piece.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Segment {
    /// A straight line from `start` along unit vector `dir`.
    Straight {
        /// Start point.
        start: Vec2,
        /// Unit direction.
        dir: Vec2,
        /// Length in metres.
        length: f64,
    },
    /// A circular arc around `center` from polar angle `phi0`, turning
    /// counter-clockwise (`ccw = true`, a left turn) or clockwise.
    Arc {
        /// Centre of the circle.
        center: Vec2,
        /// Radius in metres (> 0).
        radius: f64,
        /// Polar angle of the start point.
        phi0: f64,
        /// Turning direction: counter-clockwise is a left turn.
        ccw: bool,
        /// Arc length in metres.
        length: f64,
    },
}

impl Segment {
    /// A straight segment from `a` to `b`.
    pub fn line(a: Vec2, b: Vec2) -> Self {
        let d = b - a;
        let length = d.norm();
        Segment::Straight {
            start: a,
            dir: d * (1.0 / length.max(1e-12)),
            length,
        }
    }

    /// The arc from `start` (heading `psi`) turning by `angle` radians
    /// (positive = left) on a circle of `radius`.
    pub fn arc(start: Vec2, psi: f64, radius: f64, angle: f64) -> Self {
        let ccw = angle > 0.0;
        let side = if ccw { 1.0 } else { -1.0 };
        let center = start + Vec2::from_heading(psi).perp() * (side * radius);
        let d = start - center;
        Segment::Arc {
            center,
            radius,
            phi0: d.y.atan2(d.x),
            ccw,
            length: radius * angle.abs(),
        }
    }

    /// Length of the centreline.
    pub fn length(&self) -> f64 {
        match *self {
            Segment::Straight { length, .. } | Segment::Arc { length, .. } => length,
        }
    }

    /// Signed curvature at any `s` (positive = turning left).
    pub fn curvature(&self) -> f64 {
        match *self {
            Segment::Straight { .. } => 0.0,
            Segment::Arc { radius, ccw, .. } => {
                if ccw {
                    1.0 / radius
                } else {
                    -1.0 / radius
                }
            }
        }
    }

    /// World point at Frenet `(s, r)`.
    pub fn position(&self, s: f64, r: f64) -> Vec2 {
        match *self {
            Segment::Straight { start, dir, .. } => start + dir * s + dir.perp() * r,
            Segment::Arc {
                center,
                radius,
                phi0,
                ccw,
                ..
            } => {
                let sign = if ccw { 1.0 } else { -1.0 };
                let phi = phi0 + sign * s / radius;
                // Left of a ccw arc is towards the centre.
                center + Vec2::from_heading(phi) * (radius - sign * r)
            }
        }
    }

    /// Centreline heading at `s` (radians).
    pub fn heading(&self, s: f64) -> f64 {
        match *self {
            Segment::Straight { dir, .. } => dir.y.atan2(dir.x),
            Segment::Arc {
                radius, phi0, ccw, ..
            } => {
                let sign = if ccw { 1.0 } else { -1.0 };
                wrap_angle(phi0 + sign * s / radius + sign * std::f64::consts::FRAC_PI_2)
            }
        }
    }

    /// A box that holds every point whose [`local`](Self::local)
    /// coordinates satisfy `-extend <= s <= length + extend` and
    /// `|r| < lateral`, as `(min, max)` corners.
    ///
    /// Lets a search skip the trigonometry of `local` for points that cannot
    /// be near the lane. It is the centreline's bounding box (the end points,
    /// and for an arc the points where its circle reaches an axis extreme),
    /// grown by a margin that bounds how far such a point can be from the
    /// centreline: `extend` along it and `lateral` across on a straight; on
    /// an arc of radius `R` a point at distance `ρ < R + lateral` from the
    /// centre and at most `extend / R` radians past an end is within
    /// `lateral + extend · (R + lateral) / R` of that end. A centimetre more
    /// covers rounding.
    pub fn bounds(&self, extend: f64, lateral: f64) -> (Vec2, Vec2) {
        let extend = extend.max(0.0);
        let lateral = lateral.max(0.0);
        let start = self.position(0.0, 0.0);
        let end = self.position(self.length(), 0.0);
        let mut lo = Vec2::new(start.x.min(end.x), start.y.min(end.y));
        let mut hi = Vec2::new(start.x.max(end.x), start.y.max(end.y));
        let margin = match *self {
            Segment::Straight { .. } => extend + lateral,
            Segment::Arc {
                center,
                radius,
                phi0,
                ccw,
                length,
            } => {
                let sign = if ccw { 1.0 } else { -1.0 };
                let half = 0.5 * length / radius;
                let mid = phi0 + sign * half;
                for k in 0..4 {
                    let axis = f64::from(k) * std::f64::consts::FRAC_PI_2;
                    if wrap_angle(axis - mid).abs() <= half {
                        let p = center + Vec2::from_heading(axis) * radius;
                        lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
                        hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
                    }
                }
                lateral + extend * (radius + lateral) / radius
            }
        } + 0.01;
        (
            Vec2::new(lo.x - margin, lo.y - margin),
            Vec2::new(hi.x + margin, hi.y + margin),
        )
    }

    /// Frenet `(s, r)` of world point `p`. `s` may fall outside
    /// `[0, length]` when `p` lies before or beyond the segment; for arcs the
    /// angle is measured from the arc's middle so that points just before
    /// the start get a small negative `s`.
    pub fn local(&self, p: Vec2) -> (f64, f64) {
        match *self {
            Segment::Straight { start, dir, .. } => {
                let d = p - start;
                (d.dot(dir), dir.cross(d))
            }
            Segment::Arc {
                center,
                radius,
                phi0,
                ccw,
                length,
            } => {
                let sign = if ccw { 1.0 } else { -1.0 };
                let d = p - center;
                let half = 0.5 * length / radius;
                let mid = phi0 + sign * half;
                let dphi = wrap_angle(d.y.atan2(d.x) - mid);
                let s = (sign * dphi + half) * radius;
                let r = sign * (radius - d.norm());
                (s, r)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn straight_basics() {
        let seg = Segment::line(Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0));
        assert_eq!(seg.length(), 10.0);
        let p = seg.position(3.0, 1.0);
        assert!((p.x - 3.0).abs() < 1e-12 && (p.y - 1.0).abs() < 1e-12);
        assert_eq!(seg.heading(0.0), 0.0);
    }

    #[test]
    fn arc_quarter_left() {
        let seg = Segment::arc(Vec2::new(0.0, 0.0), 0.0, 10.0, std::f64::consts::FRAC_PI_2);
        let end = seg.position(seg.length(), 0.0);
        assert!((end.x - 10.0).abs() < 1e-9 && (end.y - 10.0).abs() < 1e-9);
        assert!((seg.heading(seg.length()) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!(seg.curvature() > 0.0);
        // Left of a left turn is towards the centre (0, 10).
        let inside = seg.position(0.0, 1.0);
        assert!((inside.y - 1.0).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn wrap_angle_lands_in_range_and_keeps_the_direction(a in -50.0f64..50.0) {
            let w = wrap_angle(a);
            prop_assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            prop_assert!((w.sin() - a.sin()).abs() < 1e-9 && (w.cos() - a.cos()).abs() < 1e-9);
        }

        #[test]
        fn frenet_round_trip(
            x in -100.0f64..100.0, y in -100.0f64..100.0, psi in -3.1f64..3.1,
            radius in 3.0f64..30.0, angle in -1.6f64..1.6, frac in 0.0f64..1.0, r in -2.5f64..2.5,
        ) {
            prop_assume!(angle.abs() > 0.05);
            let start = Vec2::new(x, y);
            let segs = [
                Segment::line(start, start + Vec2::from_heading(psi) * 40.0),
                Segment::arc(start, psi, radius, angle),
            ];
            for seg in segs {
                let s = frac * seg.length();
                let p = seg.position(s, r);
                let (s2, r2) = seg.local(p);
                prop_assert!((s - s2).abs() < 1e-6, "s {} vs {}", s, s2);
                prop_assert!((r - r2).abs() < 1e-6, "r {} vs {}", r, r2);
            }
        }

        /// Every point `local` puts within `extend` of the ends and under
        /// `lateral` across lies in `bounds` (the searches that skip `local`
        /// outside it stay exact): the corridor's corners and edges, which
        /// test the margin, and a random point of it.
        #[test]
        fn bounds_hold_every_point_near_the_lane(
            x in -100.0f64..100.0, y in -100.0f64..100.0, psi in -3.1f64..3.1,
            radius in 1.0f64..30.0, angle in -3.2f64..3.2, len in 0.5f64..60.0,
            frac in 0.0f64..1.0, side in -1.0f64..1.0,
            extend in 0.0f64..1.0, lateral in 0.0f64..3.0,
        ) {
            prop_assume!(angle.abs() > 0.01);
            let start = Vec2::new(x, y);
            let segs = [
                Segment::line(start, start + Vec2::from_heading(psi) * len),
                Segment::arc(start, psi, radius, angle),
            ];
            for seg in segs {
                let (lo, hi) = seg.bounds(extend, lateral);
                let l = seg.length();
                let inner = 0.999_999;
                let along = [-extend, -0.5 * extend, 0.0, 0.5 * l, l, l + 0.5 * extend, l + extend];
                let across = [-lateral, 0.0, lateral];
                let mut points: Vec<(f64, f64)> = along
                    .iter()
                    .flat_map(|&s| across.iter().map(move |&r| (s * inner, r * inner)))
                    .collect();
                points.push(((-extend + frac * (l + 2.0 * extend)) * inner, side * lateral * inner));
                for (s, r) in points {
                    let p = seg.position(s, r);
                    let (s2, r2) = seg.local(p);
                    if s2 >= -extend && s2 <= l + extend && r2.abs() < lateral {
                        prop_assert!(
                            p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y,
                            "{:?} at ({}, {}) outside {:?}..{:?}", p, s2, r2, lo, hi
                        );
                    }
                }
            }
        }
    }
}
