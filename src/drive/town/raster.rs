//! The ground-type raster covering a town (0.25 m cells) and how it is painted.

use super::ground;
use super::lane::{Lane, LaneKind};
use super::node::Node;
use crate::drive::centreline;
use crate::drive::geometry::{Segment, Vec2};
use crate::drive::map::MapSpec;

/// A square-cell raster of ground types covering the town.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    /// World position of the corner of cell (0, 0).
    pub origin: Vec2,
    /// Cell side in metres.
    pub resolution: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major ground codes (see [`ground`]).
    pub cells: Vec<u8>,
}

impl Raster {
    /// The ground code at world point `p` ([`ground::BUILDING`] outside).
    #[inline]
    pub fn at(&self, p: Vec2) -> u8 {
        let inv = 1.0 / self.resolution;
        let fx = (p.x - self.origin.x) * inv;
        let fy = (p.y - self.origin.y) * inv;
        // `floor(f) < 0` exactly when `f < 0`, and for `f >= 0` the cast's
        // truncation is the floor: no libm `floor` call (baseline x86-64
        // has no rounding instruction) on the footprint's hot path.
        if fx < 0.0 || fy < 0.0 {
            return ground::BUILDING;
        }
        let (cx, cy) = (fx as usize, fy as usize);
        if cx >= self.width || cy >= self.height {
            return ground::BUILDING;
        }
        self.cells[cy * self.width + cx]
    }

    /// Whether `p` lies inside the raster.
    pub fn contains(&self, p: Vec2) -> bool {
        let q = p - self.origin;
        q.x >= 0.0
            && q.y >= 0.0
            && q.x < self.width as f64 * self.resolution
            && q.y < self.height as f64 * self.resolution
    }
}

pub(super) fn build_raster(
    spec: &MapSpec,
    nodes: &[Node],
    lanes: &[Lane],
    n_road_lanes: usize,
) -> Raster {
    use ground::*;
    let w = spec.lane_width;
    let j = spec.junction_half_size;
    let sw = spec.sidewalk_width;
    let margin = j + sw + 8.0;
    let (mut lo, mut hi) = (
        Vec2::new(f64::INFINITY, f64::INFINITY),
        Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    let via = spec.shapes.iter().flat_map(|sh| sh.via.iter().copied());
    for p in nodes.iter().map(|n| n.pos).chain(via) {
        lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let res = 0.25;
    let origin = Vec2::new(lo.x - margin, lo.y - margin);
    let width = ((hi.x - lo.x + 2.0 * margin) / res).ceil() as usize;
    let height = ((hi.y - lo.y + 2.0 * margin) / res).ceil() as usize;
    let mut cells = vec![BUILDING; width * height];
    let prio = |c: u8| match c & KIND {
        BUILDING => 0,
        SIDEWALK => 1,
        _ => 2,
    };
    // Paints cells whose centres lie in the world box [a, b] with `f`.
    let mut paint = |a: Vec2, b: Vec2, f: &dyn Fn(Vec2) -> u8| {
        let x0 = (((a.x - origin.x) / res).floor().max(0.0)) as usize;
        let y0 = (((a.y - origin.y) / res).floor().max(0.0)) as usize;
        let x1 = (((b.x - origin.x) / res).ceil() as usize).min(width);
        let y1 = (((b.y - origin.y) / res).ceil() as usize).min(height);
        for cy in y0..y1 {
            for cx in x0..x1 {
                let p = Vec2::new(
                    origin.x + (cx as f64 + 0.5) * res,
                    origin.y + (cy as f64 + 0.5) * res,
                );
                let c = f(p);
                let old = &mut cells[cy * width + cx];
                if prio(c) > prio(*old) {
                    *old = c;
                }
            }
        }
    };
    for lane in lanes.iter().take(n_road_lanes) {
        let LaneKind::Road { dir, .. } = lane.kind else {
            continue;
        };
        let seg = lane.seg;
        let len = seg.length();
        let pad = 0.5 * w + w + sw;
        let (mut a, mut b) = (
            Vec2::new(f64::INFINITY, f64::INFINITY),
            Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for p in centreline::sample(&[seg], 1.0) {
            a = Vec2::new(a.x.min(p.x - pad), a.y.min(p.y - pad));
            b = Vec2::new(b.x.max(p.x + pad), b.y.max(p.y + pad));
        }
        let curved = seg.curvature() != 0.0;
        // Each lane paints its own half of the road plus its curb side.
        paint(a, b, &|p| {
            let (s, r) = seg.local(p);
            if !(0.0..=len).contains(&s) {
                return BUILDING;
            }
            if (-0.5 * w..=0.5 * w).contains(&r) {
                let mut c = if curved {
                    lane_code(seg.heading(s))
                } else {
                    LANE + dir as u8
                };
                // Dashed centre line on the left edge of the lane.
                if r > 0.5 * w - 0.13 && (s % 6.0) < 3.0 {
                    c |= MARK;
                }
                c
            } else if r < -0.5 * w && r >= -0.5 * w - sw {
                SIDEWALK
            } else {
                BUILDING
            }
        });
    }
    for (id, n) in nodes.iter().enumerate() {
        let c = n.pos;
        if !n.square {
            let connectors: Vec<Segment> = lanes
                .iter()
                .filter(|l| matches!(l.kind, LaneKind::Connector { node, .. } if node == id))
                .map(|l| l.seg)
                .collect();
            let spokes: Vec<Vec2> = n.spokes.iter().map(|s| Vec2::from_heading(s.0)).collect();
            let pad = j + sw + w;
            paint(
                Vec2::new(c.x - pad, c.y - pad),
                Vec2::new(c.x + pad, c.y + pad),
                &|p| {
                    let d = p - c;
                    let strip = spokes.iter().any(|u| {
                        let along = d.dot(*u);
                        (-w..=j).contains(&along) && u.cross(d).abs() <= w
                    });
                    let on_path = connectors.iter().any(|seg| {
                        let (s, r) = seg.local(p);
                        (-0.5..=seg.length() + 0.5).contains(&s) && r.abs() <= 0.5 * w + 0.25
                    });
                    if strip || on_path {
                        JUNCTION
                    } else if d.norm() <= j + sw {
                        SIDEWALK
                    } else {
                        BUILDING
                    }
                },
            );
            continue;
        }
        let arms = n.arms;
        let pad = j + sw;
        paint(
            Vec2::new(c.x - pad, c.y - pad),
            Vec2::new(c.x + pad, c.y + pad),
            &|p| {
                let d = p - c;
                if d.x.abs() > j || d.y.abs() > j {
                    return SIDEWALK;
                }
                if junction_drivable(d, &arms, w, j) {
                    JUNCTION
                } else {
                    SIDEWALK
                }
            },
        );
    }
    Raster {
        origin,
        resolution: res,
        width,
        height,
        cells,
    }
}

/// Whether offset `d` from a node centre (inside its junction square) is
/// drivable: the centre square, the strips of existing arms, and the corners
/// between two existing arms outside a curb fillet of radius `j - w`.
fn junction_drivable(d: Vec2, arms: &[Option<usize>; 4], w: f64, j: f64) -> bool {
    let (ax, ay) = (d.x.abs(), d.y.abs());
    let east = arms[0].is_some();
    let north = arms[1].is_some();
    let west = arms[2].is_some();
    let south = arms[3].is_some();
    let hx = if d.x >= 0.0 { east } else { west };
    let hy = if d.y >= 0.0 { north } else { south };
    if ax <= w && ay <= w {
        return true;
    }
    if ay <= w {
        return hx;
    }
    if ax <= w {
        return hy;
    }
    hx && hy && (Vec2::new(j - ax, j - ay)).norm() > j - w
}
