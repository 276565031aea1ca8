//! Junction conflict sets: which connectors of a junction come close enough
//! to each other that two cars on them could touch.

use super::lane::{Lane, LaneId, LaneKind};
use crate::drive::geometry::Vec2;

/// Centreline distance below which two junction connectors conflict (metres).
pub const CONFLICT_DISTANCE: f64 = 3.2;
/// Centreline distance below which a connector conflicts with the ego's (metres).
pub const EGO_CONFLICT_DISTANCE: f64 = 5.0;

/// Per lane: the conflicting connectors at [`CONFLICT_DISTANCE`] and at
/// [`EGO_CONFLICT_DISTANCE`] (empty for road lanes). Connectors from the same
/// incoming lane never conflict: their cars follow each other.
pub(super) fn build(
    lanes: &[Lane],
    node_connectors: &[Vec<LaneId>],
) -> (Vec<Vec<LaneId>>, Vec<Vec<LaneId>>) {
    let sample = |id: LaneId| -> Vec<Vec2> {
        let seg = lanes[id].seg;
        let n = (seg.length() / 0.5).ceil() as usize;
        (0..=n)
            .map(|k| seg.position(seg.length() * k as f64 / n as f64, 0.0))
            .collect()
    };
    let from = |l: LaneId| match lanes[l].kind {
        LaneKind::Connector { from, .. } => from,
        _ => usize::MAX,
    };
    let mut conflicts = vec![Vec::new(); lanes.len()];
    let mut near = vec![Vec::new(); lanes.len()];
    for list in node_connectors {
        let samples: Vec<Vec<Vec2>> = list.iter().map(|&l| sample(l)).collect();
        for (ia, &a) in list.iter().enumerate() {
            for (ib, &b) in list.iter().enumerate() {
                if a == b || from(a) == from(b) {
                    continue;
                }
                let (pa, pb) = (&samples[ia], &samples[ib]);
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
    (conflicts, near)
}
