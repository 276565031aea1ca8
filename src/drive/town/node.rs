//! Nodes of a built town: junctions, corners and joints.

use serde::{Deserialize, Serialize};

use crate::drive::geometry::Vec2;

/// The four axis directions, counter-clockwise from east.
pub const DIRS: [Vec2; 4] = [
    Vec2::new(1.0, 0.0),
    Vec2::new(0.0, 1.0),
    Vec2::new(-1.0, 0.0),
    Vec2::new(0.0, -1.0),
];

/// A node of the built town.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Name from the map file.
    pub id: String,
    /// Position.
    pub pos: Vec2,
    /// The road leaving in each direction of [`DIRS`], if any (axis-aligned arms only).
    pub arms: [Option<usize>; 4],
    /// Every road leaving the node: `(heading of its arm, road index)`.
    pub spokes: Vec<(f64, usize)>,
    /// Whether every arm is axis-aligned: the junction area is then the
    /// square of side `2 · junction_half_size` with rounded curbs; otherwise
    /// it is the disc of radius `junction_half_size` around the node.
    pub square: bool,
}

impl Node {
    /// Number of roads meeting here.
    pub fn degree(&self) -> usize {
        self.spokes.len()
    }
    /// Whether the node is a junction (T or 4-way), where commands are issued.
    pub fn is_junction(&self) -> bool {
        self.degree() >= 3
    }
    /// Distance of `p` from the node in the junction area's metric: the
    /// larger axis offset for a square area, Euclidean for a disc.
    pub fn area_distance(&self, p: Vec2) -> f64 {
        let d = p - self.pos;
        if self.square {
            d.x.abs().max(d.y.abs())
        } else {
            d.norm()
        }
    }
}
