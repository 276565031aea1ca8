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

use super::geometry::{wrap_angle, Segment, Vec2};
use super::map::MapSpec;
use crate::{Error, Result};

pub mod ground;
mod lane;
mod lane_grid;
mod node;
mod raster;

pub use lane::{Lane, LaneId, LaneKind, LanePoint, Turn};
use lane_grid::LaneGrid;
pub use node::{Node, DIRS};
use raster::build_raster;
pub use raster::Raster;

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
    /// Roads as `(from node, to node, lane from→to, lane to→from)`.
    pub roads: Vec<(usize, usize, LaneId, LaneId)>,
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
    grid: LaneGrid,
}

/// Centreline distance below which two junction connectors conflict (metres).
pub const CONFLICT_DISTANCE: f64 = 3.2;
/// Centreline distance below which a connector conflicts with the ego's (metres).
pub const EGO_CONFLICT_DISTANCE: f64 = 5.0;

const TOWN1: &str = include_str!("../../../assets/towns/town1.map");
const TOWN2: &str = include_str!("../../../assets/towns/town2.map");

/// Names of the bundled towns.
pub const BUNDLED_TOWNS: [&str; 2] = ["town1", "town2"];

impl Town {
    /// A bundled town: `town1` (training) or `town2` (novel test town).
    pub fn bundled(name: &str) -> Result<Self> {
        let text = match name {
            "town1" => TOWN1,
            "town2" => TOWN2,
            _ => {
                return Err(Error::invalid(
                    "town",
                    name,
                    "unknown town (bundled: town1, town2; or load a map file)",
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
        let mut nodes: Vec<Node> = spec
            .nodes
            .iter()
            .map(|n| Node {
                id: n.id.clone(),
                pos: n.pos,
                arms: [None; 4],
            })
            .collect();
        let dir_of = |d: Vec2| -> usize {
            if d.x.abs() > d.y.abs() {
                if d.x > 0.0 {
                    0
                } else {
                    2
                }
            } else if d.y > 0.0 {
                1
            } else {
                3
            }
        };
        let mut lanes: Vec<Lane> = Vec::new();
        let mut roads = Vec::new();
        for (ri, &(a, b)) in spec.roads.iter().enumerate() {
            let (pa, pb) = (nodes[a].pos, nodes[b].pos);
            let d = dir_of(pb - pa);
            nodes[a].arms[d] = Some(ri);
            nodes[b].arms[(d + 2) % 4] = Some(ri);
            let mut ids = [0; 2];
            for (k, (from, to, dir)) in [(a, b, d), (b, a, (d + 2) % 4)].into_iter().enumerate() {
                let u = DIRS[dir];
                let right = u.perp() * -1.0;
                let p0 = nodes[from].pos + u * j + right * (0.5 * w);
                let p1 = nodes[to].pos - u * j + right * (0.5 * w);
                ids[k] = lanes.len();
                lanes.push(Lane {
                    seg: Segment::line(p0, p1),
                    kind: LaneKind::Road { road: ri, dir },
                    succ: Vec::new(),
                    end_node: to,
                });
            }
            roads.push((a, b, ids[0], ids[1]));
        }
        let n_road_lanes = lanes.len();
        // Connectors: from every lane arriving at a node to every lane leaving it
        // in another direction (no U-turns).
        for n in 0..nodes.len() {
            for lin in 0..n_road_lanes {
                let LaneKind::Road { dir: hin, .. } = lanes[lin].kind else {
                    continue;
                };
                if lanes[lin].end_node != n {
                    continue;
                }
                for lout in 0..n_road_lanes {
                    let LaneKind::Road { road, dir: hout } = lanes[lout].kind else {
                        continue;
                    };
                    let (ra, rb, _, _) = roads[road];
                    let starts_here = lanes[lout].end_node != n && (ra == n || rb == n);
                    if !starts_here {
                        continue;
                    }
                    let turn = match (hout + 4 - hin) % 4 {
                        0 => Turn::Straight,
                        1 => Turn::Left,
                        3 => Turn::Right,
                        _ => continue,
                    };
                    let start = lanes[lin].seg.position(lanes[lin].length(), 0.0);
                    let psi = lanes[lin].seg.heading(0.0);
                    let seg = match turn {
                        Turn::Straight => Segment::line(start, lanes[lout].seg.position(0.0, 0.0)),
                        Turn::Left => {
                            Segment::arc(start, psi, j + 0.5 * w, std::f64::consts::FRAC_PI_2)
                        }
                        Turn::Right => {
                            Segment::arc(start, psi, j - 0.5 * w, -std::f64::consts::FRAC_PI_2)
                        }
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
        let sample = |id: LaneId| -> Vec<Vec2> {
            let seg = lanes[id].seg;
            let n = (seg.length() / 0.5).ceil() as usize;
            (0..=n)
                .map(|k| seg.position(seg.length() * k as f64 / n as f64, 0.0))
                .collect()
        };
        let mut conflicts = vec![Vec::new(); lanes.len()];
        let mut near = vec![Vec::new(); lanes.len()];
        for list in &node_connectors {
            for &a in list {
                for &b in list {
                    let from = |l: LaneId| match lanes[l].kind {
                        LaneKind::Connector { from, .. } => from,
                        _ => usize::MAX,
                    };
                    if a == b || from(a) == from(b) {
                        continue;
                    }
                    let (pa, pb) = (sample(a), sample(b));
                    let gap = pa
                        .iter()
                        .flat_map(|&p| pb.iter().map(move |&q| (p - q).norm()))
                        .fold(f64::INFINITY, f64::min);
                    if gap < CONFLICT_DISTANCE {
                        conflicts[a].push(b);
                    }
                    if gap < EGO_CONFLICT_DISTANCE {
                        near[a].push(b);
                    }
                }
            }
        }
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
        Ok(Town {
            name: spec.name.clone(),
            lane_width: w,
            sidewalk_width: spec.sidewalk_width,
            junction_half_size: j,
            nodes,
            roads,
            lanes,
            raster,
            spawn_points,
            conflicts,
            near,
            node_connectors,
            grid,
        })
    }

    /// Total length of road (each two-way road once, node to node), in metres.
    pub fn road_length_m(&self) -> f64 {
        self.roads
            .iter()
            .map(|&(a, b, _, _)| (self.nodes[b].pos - self.nodes[a].pos).norm())
            .sum()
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
                        assert_eq!(left, ground::LANE + ((dir + 2) % 4) as u8);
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
