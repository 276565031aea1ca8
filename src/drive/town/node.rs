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
    /// The road leaving in each direction of [`DIRS`], if any.
    pub arms: [Option<usize>; 4],
}

impl Node {
    /// Number of roads meeting here.
    pub fn degree(&self) -> usize {
        self.arms.iter().filter(|a| a.is_some()).count()
    }
    /// Whether the node is a junction (T or 4-way), where commands are issued.
    pub fn is_junction(&self) -> bool {
        self.degree() >= 3
    }
}
