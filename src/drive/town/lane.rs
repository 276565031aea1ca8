//! Lanes: centreline pieces of roads and junction connectors, and points on them.

use serde::{Deserialize, Serialize};

use crate::drive::geometry::Segment;

/// Index of a lane in [`Town::lanes`](super::Town::lanes).
pub type LaneId = usize;

/// How a junction connector turns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    /// Straight through.
    Straight,
    /// A left turn (the long arc, crossing the oncoming lane's path).
    Left,
    /// A right turn (the short arc).
    Right,
}

/// What a lane is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum LaneKind {
    /// One direction of a road between two nodes.
    Road {
        /// Road index.
        road: usize,
        /// Direction of travel (index into [`DIRS`](super::DIRS)).
        dir: usize,
    },
    /// A path through a node from an incoming to an outgoing road lane.
    Connector {
        /// The node.
        node: usize,
        /// Turn direction.
        turn: Turn,
        /// The incoming road lane.
        from: LaneId,
    },
}

/// One lane: a centreline segment and its successors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lane {
    /// Centreline.
    pub seg: Segment,
    /// Road lane or connector.
    pub kind: LaneKind,
    /// Lanes that may follow this one.
    pub succ: Vec<LaneId>,
    /// The node this lane drives towards (for road lanes) or through (connectors).
    pub end_node: usize,
}

impl Lane {
    /// Centreline length.
    pub fn length(&self) -> f64 {
        self.seg.length()
    }
}

/// A point where a route may start or end: a lane and a distance along it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LanePoint {
    /// The lane.
    pub lane: LaneId,
    /// Metres along it.
    pub s: f64,
}
