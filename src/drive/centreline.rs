//! A road's centreline: a straight line between two nodes, or a waypoint
//! chain whose interior corners are rounded by circular arcs of one radius
//! (a fillet), so that the heading is continuous along the road.
//!
//! ```
//! use uail::drive::centreline::chain;
//! use uail::drive::geometry::Vec2;
//! // An L-shaped road rounded with a 25 m radius.
//! let pieces = chain(&[Vec2::new(0.0, 0.0), Vec2::new(100.0, 0.0), Vec2::new(100.0, 100.0)], 25.0)?;
//! assert_eq!(pieces.len(), 3); // straight, arc, straight
//! assert!((pieces[1].curvature() - 1.0 / 25.0).abs() < 1e-12);
//! # Ok::<(), String>(())
//! ```

use super::geometry::{Segment, Vec2};

/// Largest turn of one corner of a waypoint chain (radians, 170°).
pub const MAX_CORNER_TURN: f64 = 170.0 * std::f64::consts::PI / 180.0;

/// The centreline pieces through `points` (first and last are the road's
/// nodes), each interior corner replaced by an arc of `radius` tangent to
/// both legs. Fails with a reason when a corner turns back (more than
/// [`MAX_CORNER_TURN`]) or two fillets do not fit on a leg.
pub fn chain(points: &[Vec2], radius: f64) -> Result<Vec<Segment>, String> {
    if points.len() < 2 {
        return Err("a road needs two points".into());
    }
    let n = points.len();
    let mut dirs = Vec::with_capacity(n - 1);
    let mut lens = Vec::with_capacity(n - 1);
    for k in 0..n - 1 {
        let d = points[k + 1] - points[k];
        let len = d.norm();
        if len < 1e-6 {
            return Err(format!("points {k} and {} coincide", k + 1));
        }
        dirs.push(d * (1.0 / len));
        lens.push(len);
    }
    // Turn angle and tangent length at each interior corner.
    let mut turns = vec![0.0; n];
    let mut tangent = vec![0.0; n];
    for k in 1..n - 1 {
        let (d1, d2) = (dirs[k - 1], dirs[k]);
        let theta = d1.cross(d2).atan2(d1.dot(d2));
        if theta.abs() > MAX_CORNER_TURN {
            return Err(format!(
                "waypoint {k} turns by {:.0}°, more than {:.0}°",
                theta.abs().to_degrees(),
                MAX_CORNER_TURN.to_degrees()
            ));
        }
        turns[k] = theta;
        tangent[k] = radius * (0.5 * theta.abs()).tan();
    }
    for k in 0..n - 1 {
        if tangent[k] + tangent[k + 1] > lens[k] + 1e-9 {
            return Err(format!(
                "leg {k} is {:.1} m long but its corner arcs of radius {radius} m need {:.1} m",
                lens[k],
                tangent[k] + tangent[k + 1]
            ));
        }
    }
    let mut out = Vec::with_capacity(2 * n);
    let mut cursor = points[0];
    for k in 1..n - 1 {
        if turns[k].abs() < 1e-12 {
            continue;
        }
        let t1 = points[k] - dirs[k - 1] * tangent[k];
        if (t1 - cursor).norm() > 1e-9 {
            out.push(Segment::line(cursor, t1));
        }
        let psi = dirs[k - 1].y.atan2(dirs[k - 1].x);
        out.push(Segment::arc(t1, psi, radius, turns[k]));
        cursor = points[k] + dirs[k] * tangent[k];
    }
    out.push(Segment::line(cursor, points[n - 1]));
    Ok(out)
}

/// `seg` moved `r` metres to its left (negative: right), keeping its
/// direction: a parallel line or a concentric arc.
pub fn offset(seg: &Segment, r: f64) -> Segment {
    match *seg {
        Segment::Straight { start, dir, length } => Segment::Straight {
            start: start + dir.perp() * r,
            dir,
            length,
        },
        Segment::Arc {
            center,
            radius,
            phi0,
            ccw,
            length,
        } => {
            let sign = if ccw { 1.0 } else { -1.0 };
            let r2 = radius - sign * r;
            Segment::Arc {
                center,
                radius: r2,
                phi0,
                ccw,
                length: length * r2 / radius,
            }
        }
    }
}

/// `seg` driven the other way.
pub fn reversed(seg: &Segment) -> Segment {
    match *seg {
        Segment::Straight { .. } => {
            Segment::line(seg.position(seg.length(), 0.0), seg.position(0.0, 0.0))
        }
        Segment::Arc {
            center,
            radius,
            phi0,
            ccw,
            length,
        } => {
            let sign = if ccw { 1.0 } else { -1.0 };
            Segment::Arc {
                center,
                radius,
                phi0: super::geometry::wrap_angle(phi0 + sign * length / radius),
                ccw: !ccw,
                length,
            }
        }
    }
}

/// `seg` cut to `[a, b]` of its length.
pub fn trimmed(seg: &Segment, a: f64, b: f64) -> Segment {
    match *seg {
        Segment::Straight { .. } => Segment::line(seg.position(a, 0.0), seg.position(b, 0.0)),
        Segment::Arc {
            center,
            radius,
            phi0,
            ccw,
            ..
        } => {
            let sign = if ccw { 1.0 } else { -1.0 };
            Segment::Arc {
                center,
                radius,
                phi0: super::geometry::wrap_angle(phi0 + sign * a / radius),
                ccw,
                length: b - a,
            }
        }
    }
}

/// Points along the pieces at most `step` metres apart (both ends included).
pub fn sample(pieces: &[Segment], step: f64) -> Vec<Vec2> {
    let mut out = Vec::new();
    for (i, seg) in pieces.iter().enumerate() {
        let len = seg.length();
        let n = match seg {
            Segment::Straight { .. } => 1,
            Segment::Arc { .. } => ((len / step).ceil() as usize).max(1),
        };
        let first = if i == 0 { 0 } else { 1 };
        for k in first..=n {
            out.push(seg.position(len * k as f64 / n as f64, 0.0));
        }
    }
    out
}

/// Smallest radius of a junction connector arc (metres); tighter turns are
/// refused by the map parser (the car's own turning circle is about 3.6 m).
pub const MIN_CONNECTOR_RADIUS: f64 = 5.0;

/// The connector at a node at `centre` from the road arm leaving at
/// heading `arm_in` (the car arrives against it) to the arm leaving at
/// `arm_out`, for lanes `w` wide whose ends lie `j` from the node: the
/// single arc tangent to both lanes (their ends are mirror images about the
/// bisector of the arms, so one arc fits), or a line when straight through.
pub fn connector(centre: Vec2, arm_in: f64, arm_out: f64, j: f64, w: f64) -> Segment {
    let a = Vec2::from_heading(arm_in);
    let b = Vec2::from_heading(arm_out);
    let travel_in = a * -1.0;
    let start = centre + a * j + travel_in.perp() * (-0.5 * w);
    let end = centre + b * j + b.perp() * (-0.5 * w);
    let psi = travel_in.y.atan2(travel_in.x);
    let theta = super::geometry::wrap_angle(b.y.atan2(b.x) - psi);
    if theta.abs() < 1e-9 {
        return Segment::line(start, end);
    }
    let radius = (end - start).norm() / (2.0 * (0.5 * theta.abs()).sin());
    Segment::arc(start, psi, radius, theta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn fillet_is_tangent_and_continuous() {
        let pts = [
            Vec2::new(0.0, 0.0),
            Vec2::new(100.0, 0.0),
            Vec2::new(150.0, 80.0),
            Vec2::new(300.0, 60.0),
        ];
        let pieces = chain(&pts, 25.0).unwrap();
        for w in pieces.windows(2) {
            let e = w[0].position(w[0].length(), 0.0);
            let s = w[1].position(0.0, 0.0);
            assert!((e - s).norm() < 1e-9, "gap {:?} {:?}", e, s);
            let dh =
                super::super::geometry::wrap_angle(w[0].heading(w[0].length()) - w[1].heading(0.0));
            assert!(dh.abs() < 1e-9);
        }
        let last = pieces.last().unwrap();
        assert!((last.position(last.length(), 0.0) - pts[3]).norm() < 1e-9);
        assert!(chain(&pts, 500.0).is_err());
        assert!(chain(&[pts[0], pts[1], pts[0] + Vec2::new(1.0, 0.5)], 5.0).is_err());
    }

    proptest! {
        #[test]
        fn offset_reverse_trim_agree(
            x in -50.0f64..50.0, psi in -3.0f64..3.0, radius in 10.0f64..60.0,
            angle in -1.5f64..1.5, r in -3.0f64..3.0, a in 0.0f64..0.4, b in 0.6f64..1.0,
        ) {
            prop_assume!(angle.abs() > 0.05);
            let seg = Segment::arc(Vec2::new(x, 1.0), psi, radius, angle);
            let len = seg.length();
            let off = offset(&seg, r);
            // The offset arc starts at the lateral offset of the start.
            prop_assert!((off.position(0.0, 0.0) - seg.position(0.0, r)).norm() < 1e-6);
            let rev = reversed(&seg);
            prop_assert!((rev.position(0.0, 0.0) - seg.position(len, 0.0)).norm() < 1e-6);
            prop_assert!((rev.position(rev.length(), 0.0) - seg.position(0.0, 0.0)).norm() < 1e-6);
            let t = trimmed(&seg, a * len, b * len);
            prop_assert!((t.position(0.0, 0.0) - seg.position(a * len, 0.0)).norm() < 1e-6);
            prop_assert!((t.position(t.length(), 0.0) - seg.position(b * len, 0.0)).norm() < 1e-6);
        }
    }
}
