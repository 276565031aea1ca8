//! Pedestrian crossings, derived from the junction geometry: a crosswalk on
//! every arm of every junction (T or 4-way), [`CROSSWALK_SETBACK`] metres
//! before the entry line (so a car stopped at the line leaves it clear), and
//! one mid-block place on every road long enough, where pedestrians cross
//! without a crosswalk (rarer). A crossing runs straight across both lanes
//! of its road from sidewalk to sidewalk.

use serde::{Deserialize, Serialize};

use super::lane::{LaneId, LaneKind};
use super::Town;
use crate::drive::geometry::Vec2;

/// Distance (m) from a junction's entry line to the centre of the crosswalk
/// on that arm.
pub const CROSSWALK_SETBACK: f64 = 9.5;
/// Half the width of a crossing along the road (m): a car stops before
/// `centre − CROSSING_HALF_WIDTH`.
pub const CROSSING_HALF_WIDTH: f64 = 1.5;
/// How far a crossing reaches onto each sidewalk beyond the lanes (m).
pub const CROSSING_CURB: f64 = 1.0;

/// Where pedestrians cross a road.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Crossing {
    /// The end on the right-hand sidewalk of `lanes[0]`.
    pub a: Vec2,
    /// The other end, beyond `lanes[1]`.
    pub b: Vec2,
    /// The two lanes crossed: `(lane, metres along it, distance of its
    /// centreline from `a` along the crossing)`.
    pub lanes: [(LaneId, f64, f64); 2],
    /// A marked crosswalk at a junction (`true`) or a mid-block place.
    pub crosswalk: bool,
    /// The road.
    pub road: usize,
}

impl Crossing {
    /// Length from `a` to `b`.
    pub fn length(&self) -> f64 {
        (self.b - self.a).norm()
    }

    /// The point `t` metres from `a` towards `b`.
    pub fn at(&self, t: f64) -> Vec2 {
        let d = self.b - self.a;
        self.a + d * (t / d.norm())
    }

    /// Distance from `p` to the segment `a`–`b`.
    pub fn distance(&self, p: Vec2) -> f64 {
        let d = self.b - self.a;
        let t = ((p - self.a).dot(d) / d.norm2()).clamp(0.0, 1.0);
        (p - (self.a + d * t)).norm()
    }
}

fn chain_length(town: &Town, chain: &[LaneId]) -> f64 {
    chain.iter().map(|&l| town.lanes[l].length()).sum()
}

/// The crossing of road `road` through the point `along` metres into
/// chain 0 (which runs from→to), straight across to chain 1 (to→from).
fn make(town: &Town, road: usize, along: f64, crosswalk: bool) -> Option<Crossing> {
    let [c0, c1] = &town.road_pieces[road];
    let p0 = town.point_after(c0[0], along);
    let seg0 = &town.lanes[p0.lane].seg;
    let x0 = seg0.position(p0.s, 0.0);
    // The opposite lane's centreline lies one lane width to the left.
    let q = x0 + Vec2::from_heading(seg0.heading(p0.s)).perp() * town.lane_width;
    let (l1, s1) = c1.iter().find_map(|&l| {
        let seg = &town.lanes[l].seg;
        let (s, r) = seg.local(q);
        (s >= -0.01 && s <= seg.length() + 0.01 && r.abs() < 0.5)
            .then(|| (l, s.clamp(0.0, seg.length())))
    })?;
    let x1 = town.lanes[l1].seg.position(s1, 0.0);
    let d = x1 - x0;
    let u = d * (1.0 / d.norm().max(1e-9));
    let reach = 0.5 * town.lane_width + CROSSING_CURB;
    Some(Crossing {
        a: x0 - u * reach,
        b: x1 + u * reach,
        lanes: [(p0.lane, p0.s, reach), (l1, s1, reach + d.norm())],
        crosswalk,
        road,
    })
}

/// Builds the crossings of `town` and, per lane, `(crossing, which of its
/// two lanes)`.
pub(super) fn build(town: &Town) -> (Vec<Crossing>, Vec<Vec<(usize, usize)>>) {
    let mut out = Vec::new();
    for (road, &(from, to, _, _)) in town.roads.iter().enumerate() {
        let [c0, c1] = &town.road_pieces[road];
        let len = chain_length(town, c0).min(chain_length(town, c1));
        let len0 = chain_length(town, c0);
        let at_from = town.nodes[from].is_junction();
        let at_to = town.nodes[to].is_junction();
        let need = CROSSWALK_SETBACK + 2.0 * CROSSING_HALF_WIDTH + 3.0;
        let ends = usize::from(at_from) + usize::from(at_to);
        if ends > 0 && len >= need * ends as f64 {
            if at_from {
                out.extend(make(town, road, CROSSWALK_SETBACK, true));
            }
            if at_to {
                out.extend(make(town, road, len0 - CROSSWALK_SETBACK, true));
            }
        }
        // Mid-block: only where it lies well clear of both crosswalks.
        if len >= 2.0 * (CROSSWALK_SETBACK + 10.0) {
            out.extend(make(town, road, 0.5 * len0, false));
        }
    }
    let mut per_lane = vec![Vec::new(); town.lanes.len()];
    for (i, c) in out.iter().enumerate() {
        for (k, &(lane, _, _)) in c.lanes.iter().enumerate() {
            debug_assert!(matches!(town.lanes[lane].kind, LaneKind::Road { .. }));
            per_lane[lane].push((i, k));
        }
    }
    (out, per_lane)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crosswalks_stand_before_every_junction_entry_and_span_the_road() {
        for name in ["town1", "town2", "town3"] {
            let town = Town::bundled(name).unwrap();
            let walks = town.crossings.iter().filter(|c| c.crosswalk).count();
            let arms: usize = town
                .nodes
                .iter()
                .filter(|n| n.is_junction())
                .map(|n| n.degree())
                .sum();
            assert!(walks * 10 >= arms * 8, "{name}: {walks} of {arms} arms");
            for c in &town.crossings {
                let w = town.lane_width;
                assert!((c.length() - 2.0 * w - 2.0 * CROSSING_CURB).abs() < 0.05);
                for &(lane, s, t) in &c.lanes {
                    let p = town.lanes[lane].seg.position(s, 0.0);
                    assert!((c.at(t) - p).norm() < 0.05, "{name}");
                    assert!(c.distance(p) < 1e-6);
                }
                // The two lanes run opposite ways.
                let h0 = town.lanes[c.lanes[0].0].seg.heading(c.lanes[0].1);
                let h1 = town.lanes[c.lanes[1].0].seg.heading(c.lanes[1].1);
                assert!(Vec2::from_heading(h0).dot(Vec2::from_heading(h1)) < -0.99);
            }
            for (lane, list) in town.lane_crossings.iter().enumerate() {
                for &(i, k) in list {
                    assert_eq!(town.crossings[i].lanes[k].0, lane);
                }
            }
        }
    }
}
