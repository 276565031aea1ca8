//! A built town: lanes with Frenet geometry, junction connectors, a
//! ground-type raster for infraction tests and the camera, and a coarse
//! spatial index for nearest-lane queries.
//!
//! ```
//! use uail::drive::Town;
//! let town = Town::bundled("town2")?;
//! assert!(town.road_length_m() > 1000.0);
//! # Ok::<(), uail::Error>(())
//! ```

use std::path::Path;
use std::sync::Arc;

use super::centreline;
use super::geometry::{wrap_angle, Segment, Vec2};
use super::map::{self, MapSpec};
use crate::{Error, Result};

mod conflicts;
mod crossing;
pub mod ground;
mod lane;
mod lane_grid;
mod light;
mod node;
mod raster;

pub use conflicts::{CONFLICT_DISTANCE, EGO_CONFLICT_DISTANCE};
pub use crossing::{Crossing, CROSSING_CURB, CROSSING_HALF_WIDTH, CROSSWALK_SETBACK};
pub use lane::{Lane, LaneId, LaneKind, LanePoint, Turn};
use lane_grid::LaneGrid;
pub use light::{must_stop, LightState, TrafficLight, AMBER_MARGIN_S, AMBER_TURN_ACCEL};
pub use node::{Node, DIRS};
use raster::build_raster;
pub use raster::Raster;

/// Where an approach's light stands: across its lane at the entry line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopLine {
    /// Centre of the line (0.5 m before the entry).
    pub pos: Vec2,
    /// Heading of travel.
    pub heading: f64,
    /// Index into [`Town::lights`].
    pub light: usize,
    /// The road of the approach (for [`TrafficLight::state`]).
    pub road: usize,
}

/// A built town. Cheap to share between environments through `Arc`.
#[derive(Debug, Clone)]
pub struct Town {
    /// Town name.
    pub name: String,
    /// Lane width in metres.
    pub lane_width: f64,
    /// Sidewalk width.
    pub sidewalk_width: f64,
    /// Junction half size.
    pub junction_half_size: f64,
    /// Nodes.
    pub nodes: Vec<Node>,
    /// Roads as `(from node, to node, first lane from→to, first lane to→from)`.
    pub roads: Vec<(usize, usize, LaneId, LaneId)>,
    /// Per road: its lanes from→to and to→from, piece by piece (a straight
    /// road has one piece each way; a curved one alternates lines and arcs).
    pub road_pieces: Vec<[Vec<LaneId>; 2]>,
    /// All lanes: road lanes first, then connectors.
    pub lanes: Vec<Lane>,
    /// Ground raster (0.25 m cells).
    pub raster: Raster,
    /// Spawn points (start and goal candidates) on road lanes.
    pub spawn_points: Vec<LanePoint>,
    /// Per lane: the connectors of the same junction whose paths come within
    /// [`CONFLICT_DISTANCE`] of this one's (empty for road lanes). Connectors
    /// from the same incoming lane never conflict: their cars follow each other.
    pub conflicts: Vec<Vec<LaneId>>,
    /// Per lane: like `conflicts` with the wider [`EGO_CONFLICT_DISTANCE`],
    /// used for the ego, whose driver (a learner, a lagging human) may stray
    /// from the centreline.
    pub near: Vec<Vec<LaneId>>,
    /// Per node: its connectors.
    pub node_connectors: Vec<Vec<LaneId>>,
    /// Traffic lights at junctions.
    pub lights: Vec<TrafficLight>,
    /// Per light and approach: where its stop line is (drawing).
    pub stop_lines: Vec<StopLine>,
    /// Where pedestrians cross: a crosswalk on every junction arm and one
    /// mid-block place per long road (derived from the geometry).
    pub crossings: Vec<Crossing>,
    /// Per lane: `(crossing, which of its two lanes)` for the crossings
    /// over it.
    pub lane_crossings: Vec<Vec<(usize, usize)>>,
    road_length: f64,
    grid: LaneGrid,
    /// Per lane: [`Segment::bounds`] with [`LANE_BOX_EXTEND`] and [`LANE_BOX_LATERAL`].
    lane_boxes: Vec<(Vec2, Vec2)>,
    /// Per lane: the heading of a straight lane (NaN for arcs), so that
    /// [`Town::heading`] skips an `atan2` per call.
    straight_headings: Vec<f64>,
    /// This town without its lights, made once and shared ([`Town::without_lights`]).
    dark: std::sync::OnceLock<Arc<Town>>,
}

/// How far past a lane's ends [`Town::local_near`] looks, in metres.
pub const LANE_BOX_EXTEND: f64 = 0.5;
/// How far to either side of a lane's centreline [`Town::local_near`] looks.
pub const LANE_BOX_LATERAL: f64 = 3.0;

const TOWN1: &str = include_str!("../../../assets/towns/town1.map");
const TOWN2: &str = include_str!("../../../assets/towns/town2.map");
const TOWN3: &str = include_str!("../../../assets/towns/town3.map");
const TRACK: &str = include_str!("../../../assets/towns/track.map");

/// Names of the bundled towns: `town1` (training), `town2` (test),
/// `town3` (curved roads, skewed junctions) and `track` (a closed winding
/// lane-keeping road).
pub const BUNDLED_TOWNS: [&str; 4] = ["town1", "town2", "town3", "track"];

impl Town {
    /// A bundled town (see [`BUNDLED_TOWNS`]).
    pub fn bundled(name: &str) -> Result<Self> {
        let text = match name {
            "town1" => TOWN1,
            "town2" => TOWN2,
            "town3" => TOWN3,
            "track" => TRACK,
            _ => {
                return Err(Error::invalid(
                    "town",
                    name,
                    "unknown town (bundled: town1, town2, town3, track; or load a map file)",
                ))
            }
        };
        Town::parse(text, format!("assets/towns/{name}.map"))
    }

    /// A bundled town or, if `name` is not one, a map file at that path.
    pub fn named_or_file(name: &str) -> Result<Arc<Self>> {
        if BUNDLED_TOWNS.contains(&name) {
            Ok(Arc::new(Town::bundled(name)?))
        } else {
            Ok(Arc::new(Town::load(name)?))
        }
    }

    /// Loads a map file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Town::build(&MapSpec::load(path)?)
    }

    /// Parses and builds map text (`path` names it in errors).
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self> {
        Town::build(&MapSpec::parse(text, path)?)
    }

    /// Builds lanes, connectors, raster and index from a parsed map.
    pub fn build(spec: &MapSpec) -> Result<Self> {
        let w = spec.lane_width;
        let j = spec.junction_half_size;
        let axis_of = |h: f64| -> Option<usize> {
            let u = Vec2::from_heading(h);
            DIRS.iter().position(|d| (u - *d).norm() < 1e-9)
        };
        let mut nodes: Vec<Node> = spec
            .nodes
            .iter()
            .map(|n| Node {
                id: n.id.clone(),
                pos: n.pos,
                arms: [None; 4],
                spokes: Vec::new(),
                square: true,
            })
            .collect();
        for (ri, pieces) in spec.centrelines.iter().enumerate() {
            let (a, b) = spec.roads[ri];
            let last = &pieces[pieces.len() - 1];
            let ha = pieces[0].heading(0.0);
            let hb = wrap_angle(last.heading(last.length()) + std::f64::consts::PI);
            for (n, h) in [(a, ha), (b, hb)] {
                nodes[n].spokes.push((h, ri));
                match axis_of(h) {
                    Some(d) => nodes[n].arms[d] = Some(ri),
                    None => nodes[n].square = false,
                }
            }
        }
        let mut lanes: Vec<Lane> = Vec::new();
        let mut roads = Vec::new();
        let mut road_pieces = Vec::new();
        // (last piece arriving, node) and (first piece leaving, node).
        let mut arrivals: Vec<(LaneId, usize, f64)> = Vec::new();
        let mut departures: Vec<(LaneId, usize, f64, usize)> = Vec::new();
        for (ri, &(a, b)) in spec.roads.iter().enumerate() {
            let pieces = &spec.centrelines[ri];
            let mut ids = [0; 2];
            let mut chains: [Vec<LaneId>; 2] = [Vec::new(), Vec::new()];
            for (k, (from, to)) in [(a, b), (b, a)].into_iter().enumerate() {
                let along: Vec<Segment> = if k == 0 {
                    pieces.clone()
                } else {
                    pieces.iter().rev().map(centreline::reversed).collect()
                };
                let n = along.len();
                ids[k] = lanes.len();
                for (i, raw) in along.iter().enumerate() {
                    let seg = &centreline::offset(raw, -0.5 * w);
                    let len = seg.length();
                    let s0 = if i == 0 { j } else { 0.0 };
                    let s1 = if i + 1 == n { len - j } else { len };
                    let lane_seg = if n == 1 {
                        // Straight road: the original construction, exactly.
                        let pa = nodes[from].pos;
                        let pb = nodes[to].pos;
                        let d = pb - pa;
                        let u = match axis_of(d.y.atan2(d.x)) {
                            Some(ax) => DIRS[ax],
                            None => d * (1.0 / d.norm()),
                        };
                        let right = u.perp() * -1.0;
                        Segment::line(
                            pa + u * j + right * (0.5 * w),
                            pb - u * j + right * (0.5 * w),
                        )
                    } else {
                        centreline::trimmed(seg, s0, s1)
                    };
                    let id = lanes.len();
                    if i > 0 {
                        lanes[id - 1].succ.push(id);
                    }
                    chains[k].push(id);
                    lanes.push(Lane {
                        seg: lane_seg,
                        kind: LaneKind::Road {
                            road: ri,
                            dir: ground::bin(lane_seg.heading(0.0)) as usize,
                        },
                        succ: Vec::new(),
                        end_node: to,
                    });
                }
                let first = chains[k][0];
                let last = chains[k][n - 1];
                let h_from = nodes[from]
                    .spokes
                    .iter()
                    .find(|s| s.1 == ri)
                    .map_or(0.0, |s| s.0);
                let h_to = nodes[to]
                    .spokes
                    .iter()
                    .find(|s| s.1 == ri)
                    .map_or(0.0, |s| s.0);
                arrivals.push((last, to, h_to));
                departures.push((first, from, h_from, ri));
            }
            roads.push((a, b, ids[0], ids[1]));
            road_pieces.push(chains);
        }
        let n_road_lanes = lanes.len();
        arrivals.sort_by_key(|a| a.0);
        departures.sort_by_key(|d| d.0);
        // Connectors: from every lane arriving at a node to every lane leaving it
        // on another road (no U-turns).
        for (n, node) in nodes.iter().enumerate() {
            for &(lin, _, h_in) in arrivals.iter().filter(|a| a.1 == n) {
                let LaneKind::Road { road: road_in, .. } = lanes[lin].kind else {
                    continue;
                };
                for &(lout, _, h_out, road_out) in departures.iter().filter(|d| d.1 == n) {
                    if road_out == road_in {
                        continue;
                    }
                    let theta = wrap_angle(h_out - (h_in + std::f64::consts::PI));
                    let turn = match map::turn_class(theta) {
                        0 => Turn::Straight,
                        1 => Turn::Left,
                        _ => Turn::Right,
                    };
                    let seg = if node.square {
                        let start = lanes[lin].seg.position(lanes[lin].length(), 0.0);
                        let psi = lanes[lin].seg.heading(0.0);
                        match turn {
                            Turn::Straight => {
                                Segment::line(start, lanes[lout].seg.position(0.0, 0.0))
                            }
                            Turn::Left => {
                                Segment::arc(start, psi, j + 0.5 * w, std::f64::consts::FRAC_PI_2)
                            }
                            Turn::Right => {
                                Segment::arc(start, psi, j - 0.5 * w, -std::f64::consts::FRAC_PI_2)
                            }
                        }
                    } else {
                        centreline::connector(node.pos, h_in, h_out, j, w)
                    };
                    let end = seg.position(seg.length(), 0.0);
                    debug_assert!((end - lanes[lout].seg.position(0.0, 0.0)).norm() < 1e-6);
                    let id = lanes.len();
                    lanes.push(Lane {
                        seg,
                        kind: LaneKind::Connector {
                            node: n,
                            turn,
                            from: lin,
                        },
                        succ: vec![lout],
                        end_node: n,
                    });
                    lanes[lin].succ.push(id);
                }
            }
        }
        let mut node_connectors = vec![Vec::new(); nodes.len()];
        for (id, lane) in lanes.iter().enumerate() {
            if let LaneKind::Connector { node, .. } = lane.kind {
                node_connectors[node].push(id);
            }
        }
        let (conflicts, near) = conflicts::build(&lanes, &node_connectors);
        let raster = build_raster(spec, &nodes, &lanes, n_road_lanes);
        let grid = LaneGrid::build(&lanes, &raster);
        let mut spawn_points = Vec::new();
        for (id, lane) in lanes.iter().enumerate().take(n_road_lanes) {
            let len = lane.length();
            let k = if len > 70.0 { 3 } else { 2 };
            for i in 0..k {
                spawn_points.push(LanePoint {
                    lane: id,
                    s: len * (i + 1) as f64 / (k + 1) as f64,
                });
            }
        }
        let road_length = spec
            .centrelines
            .iter()
            .zip(&spec.roads)
            .map(|(pieces, &(a, b))| {
                if pieces.len() == 1 {
                    (spec.nodes[b].pos - spec.nodes[a].pos).norm()
                } else {
                    pieces.iter().map(Segment::length).sum()
                }
            })
            .sum();
        let lights = spec
            .lights
            .iter()
            .map(|l| TrafficLight::from_spec(l, &roads))
            .collect();
        let mut town = Town {
            name: spec.name.clone(),
            lane_width: w,
            sidewalk_width: spec.sidewalk_width,
            junction_half_size: j,
            nodes,
            roads,
            road_pieces,
            lanes,
            raster,
            spawn_points,
            conflicts,
            near,
            node_connectors,
            lights,
            stop_lines: Vec::new(),
            crossings: Vec::new(),
            lane_crossings: Vec::new(),
            road_length,
            grid,
            lane_boxes: Vec::new(),
            straight_headings: Vec::new(),
            dark: std::sync::OnceLock::new(),
        };
        town.lane_boxes = town
            .lanes
            .iter()
            .map(|l| l.seg.bounds(LANE_BOX_EXTEND, LANE_BOX_LATERAL))
            .collect();
        town.straight_headings = town
            .lanes
            .iter()
            .map(|l| match l.seg {
                Segment::Straight { .. } => l.seg.heading(0.0),
                Segment::Arc { .. } => f64::NAN,
            })
            .collect();
        town.stop_lines = town.build_stop_lines();
        let (crossings, lane_crossings) = crossing::build(&town);
        town.crossings = crossings;
        town.lane_crossings = lane_crossings;
        Ok(town)
    }

    fn build_stop_lines(&self) -> Vec<StopLine> {
        let mut out = Vec::new();
        for (li, light) in self.lights.iter().enumerate() {
            for lane in &self.lanes {
                let LaneKind::Road { road, .. } = lane.kind else {
                    continue;
                };
                let arrives = lane.end_node == light.node
                    && lane
                        .succ
                        .iter()
                        .any(|&c| matches!(self.lanes[c].kind, LaneKind::Connector { .. }));
                if arrives {
                    let len = lane.length();
                    out.push(StopLine {
                        pos: lane.seg.position((len - 0.5).max(0.0), 0.0),
                        heading: lane.seg.heading(len),
                        light: li,
                        road,
                    });
                }
            }
        }
        out
    }

    /// Total length of road (each two-way road once, node to node), in metres.
    pub fn road_length_m(&self) -> f64 {
        self.road_length
    }

    /// Whether `p` lies inside the junction area of `node` (enlarged by `margin`).
    pub fn in_junction_area(&self, node: usize, p: Vec2, margin: f64) -> bool {
        self.nodes[node].area_distance(p) < self.junction_half_size + margin
    }

    /// The point `metres` before `(lane, s)` along the road's pieces (not
    /// across junctions), clamped 2 m after the first piece's start.
    pub fn point_before(&self, lane: LaneId, s: f64, metres: f64) -> LanePoint {
        let (mut lane, mut left) = (lane, metres - s);
        while left > 0.0 {
            match self.previous_piece(lane) {
                Some(prev) => {
                    lane = prev;
                    let len = self.lanes[lane].length();
                    if left <= len {
                        return LanePoint {
                            lane,
                            s: len - left,
                        };
                    }
                    left -= len;
                }
                None => {
                    return LanePoint {
                        lane,
                        s: 2.0f64.min(self.lanes[lane].length()),
                    }
                }
            }
        }
        LanePoint { lane, s: -left }
    }

    /// The point `metres` after the start of `lane` along the road's pieces,
    /// clamped 2 m before the last piece's end.
    pub fn point_after(&self, lane: LaneId, metres: f64) -> LanePoint {
        let (mut lane, mut left) = (lane, metres);
        loop {
            let len = self.lanes[lane].length();
            if left <= len - 2.0 {
                return LanePoint { lane, s: left };
            }
            match self.next_piece(lane) {
                Some(next) => {
                    left -= len;
                    lane = next;
                }
                None => {
                    return LanePoint {
                        lane,
                        s: (len - 2.0).max(0.0),
                    }
                }
            }
        }
    }

    fn chain_of(&self, lane: LaneId) -> Option<(&[LaneId], usize)> {
        let LaneKind::Road { road, .. } = self.lanes[lane].kind else {
            return None;
        };
        self.road_pieces[road]
            .iter()
            .find_map(|c| c.iter().position(|&l| l == lane).map(|i| (c.as_slice(), i)))
    }

    /// The road piece before `lane` on the same road, if any.
    pub fn previous_piece(&self, lane: LaneId) -> Option<LaneId> {
        let (chain, i) = self.chain_of(lane)?;
        (i > 0).then(|| chain[i - 1])
    }

    /// The road piece after `lane` on the same road, if any.
    pub fn next_piece(&self, lane: LaneId) -> Option<LaneId> {
        let (chain, i) = self.chain_of(lane)?;
        chain.get(i + 1).copied()
    }

    /// The traffic light governing `lane` when it is a junction connector:
    /// `(light index, the road the connector comes from)`.
    pub fn light_for(&self, lane: LaneId) -> Option<(usize, usize)> {
        let LaneKind::Connector { node, from, .. } = self.lanes[lane].kind else {
            return None;
        };
        let LaneKind::Road { road, .. } = self.lanes[from].kind else {
            return None;
        };
        self.lights
            .iter()
            .position(|l| l.node == node)
            .map(|i| (i, road))
    }

    /// The light state for junction connector `lane` at time `t` (seconds),
    /// if its junction has a light.
    pub fn light_state(&self, lane: LaneId, t: f64) -> Option<LightState> {
        self.light_for(lane)
            .map(|(li, road)| self.lights[li].state(road, t).0)
    }

    /// The light state for junction connector `lane` at time `t` and the
    /// seconds until it changes, if its junction has a light.
    pub fn light(&self, lane: LaneId, t: f64) -> Option<(LightState, f64)> {
        self.light_for(lane)
            .map(|(li, road)| self.lights[li].state(road, t))
    }

    /// Whether a car `distance` m before the entry line of junction
    /// connector `lane`, at `speed`, must stop for its light at time `t`
    /// ([`must_stop`]); `false` where there is no light.
    pub fn stops_for_light(&self, lane: LaneId, t: f64, distance: f64, speed: f64) -> bool {
        self.light(lane, t).is_some_and(|(state, remaining)| {
            must_stop(
                state,
                remaining,
                distance,
                speed,
                self.lanes[lane].seg.curvature(),
            )
        })
    }

    /// Whether lane `id` is a connector inside a junction (T or 4-way).
    pub fn junction_turn(&self, id: LaneId) -> Option<(usize, Turn)> {
        match self.lanes[id].kind {
            LaneKind::Connector { node, turn, .. } if self.nodes[node].is_junction() => {
                Some((node, turn))
            }
            _ => None,
        }
    }

    /// The lane nearest to `p` whose direction agrees with `heading` best,
    /// with the Frenet coordinates of `p` on it. `None` far from all roads.
    pub fn nearest_lane(&self, p: Vec2, heading: f64) -> Option<(LaneId, f64, f64)> {
        let cell = self.grid.cell_of(p)?;
        let mut best: Option<(f64, LaneId, f64, f64)> = None;
        for &id in &self.grid.lanes[cell] {
            let seg = &self.lanes[id].seg;
            let (s, r) = seg.local(p);
            let len = seg.length();
            let sc = s.clamp(0.0, len);
            let cost = r.abs() + (s - sc).abs() + 2.0 * wrap_angle(heading - seg.heading(sc)).abs();
            if best.is_none_or(|b| cost < b.0) {
                best = Some((cost, id, s, r));
            }
        }
        best.map(|(_, id, s, r)| (id, s, r))
    }

    /// The same town with no traffic lights (and no stop lines), for
    /// presets that drive without them. Built on the first call and shared
    /// by every later one, so environments made from one `Arc<Town>` share
    /// one copy (its raster is megabytes: a copy per environment costs the
    /// memory and, with many environments stepped in turn, the caches).
    pub fn without_lights(self: &Arc<Self>) -> Arc<Town> {
        if self.lights.is_empty() {
            return Arc::clone(self);
        }
        Arc::clone(self.dark.get_or_init(|| {
            let mut dark = (**self).clone();
            dark.lights.clear();
            dark.stop_lines.clear();
            dark.dark = std::sync::OnceLock::new();
            Arc::new(dark)
        }))
    }

    /// `Segment::local` of `p` on lane `id`, or `None` when `p` lies outside
    /// the lane's box: every point within [`LANE_BOX_EXTEND`] of its ends
    /// and under [`LANE_BOX_LATERAL`] across is inside ([`Segment::bounds`]),
    /// so a search of that corridor loses nothing and skips the
    /// trigonometry for points far from the lane.
    #[inline]
    pub fn local_near(&self, id: LaneId, p: Vec2) -> Option<(f64, f64)> {
        let (lo, hi) = self.lane_boxes[id];
        let inside = p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y;
        inside.then(|| self.lanes[id].seg.local(p))
    }

    /// `Segment::heading` of lane `id` at `s`, the same value, with a straight
    /// lane's (constant) heading computed once per town.
    #[inline]
    pub fn heading(&self, id: LaneId, s: f64) -> f64 {
        let h = self.straight_headings[id];
        if h.is_nan() {
            self.lanes[id].seg.heading(s)
        } else {
            h
        }
    }

    /// Ground code at `p` (see [`ground`]).
    #[inline]
    pub fn ground(&self, p: Vec2) -> u8 {
        self.raster.at(p) & ground::KIND
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_towns_build_with_sizes_from_the_issue() {
        let t1 = Town::bundled("town1").unwrap();
        let t2 = Town::bundled("town2").unwrap();
        assert!(
            (2000.0..=3000.0).contains(&t1.road_length_m()),
            "{}",
            t1.road_length_m()
        );
        assert!(
            (1000.0..=1500.0).contains(&t2.road_length_m()),
            "{}",
            t2.road_length_m()
        );
        for t in [&t1, &t2] {
            // Every lane continues somewhere.
            assert!(t.lanes.iter().all(|l| !l.succ.is_empty()));
            assert!(t.nodes.iter().any(|n| n.degree() == 3));
        }
    }

    /// FNV-1a of the raster (lane codes mapped back to the four axis
    /// directions) and a hash of every lane end: town1 and town2 are built
    /// exactly as before roads could curve (values printed by the previous
    /// builder).
    fn fingerprint(t: &Town) -> (u64, u64) {
        let mut h: u64 = 1469598103934665603;
        for &c in &t.raster.cells {
            let k = c & ground::KIND;
            let v = if k >= ground::LANE {
                ground::LANE + (k - ground::LANE) / 16
            } else {
                k
            } | (c & ground::MARK);
            h = (h ^ u64::from(v)).wrapping_mul(1099511628211);
        }
        let mut g: u64 = 0;
        for l in &t.lanes {
            let p = l.seg.position(l.length(), 0.3);
            g = g
                .wrapping_mul(31)
                .wrapping_add((p.x * 1e6).round() as i64 as u64)
                .wrapping_add((p.y * 1e6).round() as i64 as u64)
                .wrapping_mul(7)
                .wrapping_add(l.succ.len() as u64);
        }
        (h, g)
    }

    #[test]
    fn town1_and_town2_keep_their_layout_exactly() {
        let t1 = Town::bundled("town1").unwrap();
        let t2 = Town::bundled("town2").unwrap();
        assert_eq!(fingerprint(&t1), (0x5fb07bc138081b, 0x6c3c0e95eeac5190));
        assert_eq!(fingerprint(&t2), (0xc79f7719c4f495b7, 0x1cad0436b2cc9354));
        assert_eq!((t1.lanes.len(), t1.spawn_points.len()), (112, 120));
        assert_eq!((t2.lanes.len(), t2.spawn_points.len()), (90, 64));
        assert_eq!(t1.road_length_m(), 2080.0);
        assert_eq!(t2.road_length_m(), 1200.0);
    }

    #[test]
    fn curved_towns_build_and_connect() {
        let track = Town::bundled("track").unwrap();
        assert!(track.road_length_m() >= 2000.0, "{}", track.road_length_m());
        assert!(track.nodes.iter().all(|n| !n.is_junction()));
        let max_curv = track
            .lanes
            .iter()
            .map(|l| l.seg.curvature().abs())
            .fold(0.0, f64::max);
        // Inner lane of a 25 m corner: radius 23 m.
        assert!((1.0 / 25.0..=1.0 / 20.0).contains(&max_curv), "{max_curv}");
        let town3 = Town::bundled("town3").unwrap();
        assert!(town3.nodes.iter().any(|n| n.is_junction() && !n.square));
        for t in [&track, &town3] {
            for (id, lane) in t.lanes.iter().enumerate() {
                assert!(!lane.succ.is_empty(), "{} lane {id} is a dead end", t.name);
                let end = lane.seg.position(lane.length(), 0.0);
                for &n in &lane.succ {
                    let start = t.lanes[n].seg.position(0.0, 0.0);
                    assert!((end - start).norm() < 1e-6, "{} lane {id} -> {n}", t.name);
                    let dh =
                        wrap_angle(lane.seg.heading(lane.length()) - t.lanes[n].seg.heading(0.0));
                    assert!(dh.abs() < 1e-6, "{} heading jump {id} -> {n}", t.name);
                }
                // Road lanes lie on their own, correctly directed ground.
                if matches!(lane.kind, LaneKind::Road { .. }) {
                    for k in 1..10 {
                        let s = lane.length() * k as f64 / 10.0;
                        let g = t.ground(lane.seg.position(s, 0.0));
                        assert!(g >= ground::LANE, "{} lane {id} at {s}: {g}", t.name);
                        let d = ground::direction(g - ground::LANE);
                        assert!(d.dot(Vec2::from_heading(lane.seg.heading(s))) > 0.99);
                        let curb = t.ground(lane.seg.position(s, -0.5 * t.lane_width - 1.0));
                        assert_eq!(curb, ground::SIDEWALK, "{} lane {id}", t.name);
                    }
                } else {
                    for k in 0..=10 {
                        let p = lane.seg.position(lane.length() * k as f64 / 10.0, 0.0);
                        assert!(t.ground(p) >= ground::JUNCTION, "{} connector {id}", t.name);
                    }
                }
            }
        }
    }

    #[test]
    fn lanes_are_on_their_own_ground() {
        let t = Town::bundled("town2").unwrap();
        for lane in &t.lanes {
            for k in 0..=10 {
                let s = lane.length() * k as f64 / 10.0;
                let g = t.ground(lane.seg.position(s, 0.0));
                assert!(g >= ground::JUNCTION, "lane centre on ground {g}");
                if let LaneKind::Road { dir, .. } = lane.kind {
                    if s > 0.5 && s < lane.length() - 0.5 {
                        assert_eq!(g, ground::LANE + dir as u8);
                        // The other lane of the road is 4 m to the left.
                        let left = t.ground(lane.seg.position(s, t.lane_width));
                        assert_eq!(left, ground::LANE + ((dir + 32) % 64) as u8);
                        let curb = t.ground(lane.seg.position(s, -0.5 * t.lane_width - 1.0));
                        assert_eq!(curb, ground::SIDEWALK);
                    }
                }
            }
        }
    }

    #[test]
    fn nearest_lane_finds_the_lane_with_the_right_heading() {
        let t = Town::bundled("town1").unwrap();
        for (id, lane) in t.lanes.iter().enumerate() {
            let s = 0.5 * lane.length();
            let p = lane.seg.position(s, 0.3);
            let (found, s2, r2) = t.nearest_lane(p, lane.seg.heading(s)).unwrap();
            if matches!(lane.kind, LaneKind::Road { .. }) {
                assert_eq!(found, id);
                assert!((s2 - s).abs() < 1e-6 && (r2 - 0.3).abs() < 1e-6);
            }
        }
    }
}
