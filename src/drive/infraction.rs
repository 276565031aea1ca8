//! Infraction detection and counting, after CARLA's CoRL2017 benchmark.
//!
//! Each control frame (10 Hz) the car's footprint is sampled on an 8 × 4 grid
//! against the town's ground raster: the *opposite-lane* fraction is the
//! share of samples on a road lane whose direction opposes the car's heading,
//! the *offroad* fraction the share on curb/sidewalk or beyond. An infraction
//! is counted when a fraction reaches its threshold (0.4 and 0.3, as in the
//! benchmark code) or the car's body overlaps another car, and then the same
//! kind is suppressed for a recount window (2 s; 3 s for collisions), so ten
//! seconds on the sidewalk count five times, as the CARLA paper describes.

use serde::{Deserialize, Serialize};

use super::geometry::Vec2;
use super::town::{ground, Town};
use crate::env::InfractionKind;
use crate::error::check_finite_non_negative;
use crate::{Error, Result};

/// Thresholds and recount windows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InfractionThresholds {
    /// Footprint fraction in the oncoming lane that counts (0.4).
    pub opposite_lane: f64,
    /// Footprint fraction off the road that counts (0.3).
    pub offroad: f64,
    /// Seconds a lane infraction is suppressed after being counted (2).
    pub recount_s: f64,
    /// Seconds a collision is suppressed after being counted (3).
    pub collision_recount_s: f64,
}

impl Default for InfractionThresholds {
    fn default() -> Self {
        InfractionThresholds {
            opposite_lane: 0.4,
            offroad: 0.3,
            recount_s: 2.0,
            collision_recount_s: 3.0,
        }
    }
}

impl InfractionThresholds {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("opposite_lane", self.opposite_lane),
            ("offroad", self.offroad),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(Error::invalid(name, v, "must lie in (0, 1]"));
            }
        }
        for (name, v) in [
            ("recount_s", self.recount_s),
            ("collision_recount_s", self.collision_recount_s),
        ] {
            check_finite_non_negative(name, v)?;
        }
        Ok(())
    }
}

/// The fractions of a car's footprint in the oncoming lane and off the road.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Footprint {
    /// Share of the footprint on a lane of the opposite direction.
    pub opposite_lane: f64,
    /// Share of the footprint on curb, sidewalk or beyond.
    pub offroad: f64,
}

const ALONG: usize = 8;
const ACROSS: usize = 4;

/// Samples the footprint of a `length` × `width` car at `pos`, `heading`.
pub fn footprint(town: &Town, pos: Vec2, heading: f64, length: f64, width: f64) -> Footprint {
    let f = Vec2::from_heading(heading);
    let l = f.perp();
    let mut opposite = 0u32;
    let mut off = 0u32;
    for i in 0..ALONG {
        let a = ((i as f64 + 0.5) / ALONG as f64 - 0.5) * length;
        for k in 0..ACROSS {
            let b = ((k as f64 + 0.5) / ACROSS as f64 - 0.5) * width;
            let g = town.ground(pos + f * a + l * b);
            if g <= ground::SIDEWALK {
                off += 1;
            } else if g >= ground::LANE && ground::direction(g - ground::LANE).dot(f) < -1e-6 {
                opposite += 1;
            }
        }
    }
    let n = (ALONG * ACROSS) as f64;
    Footprint {
        opposite_lane: f64::from(opposite) / n,
        offroad: f64::from(off) / n,
    }
}

/// Counts infractions frame by frame with suppression windows.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InfractionCounter {
    /// Per kind (opposite lane, offroad, collision): first frame it may count again.
    next_allowed: [u64; 3],
    /// Counts so far (opposite lane, offroad, collision).
    pub counts: [u32; 3],
}

impl InfractionCounter {
    /// Feeds one frame's measurements; returns the infractions counted now.
    pub fn update(
        &mut self,
        frame: u64,
        fp: Footprint,
        collided: bool,
        t: &InfractionThresholds,
        hz: f64,
        out: &mut Vec<InfractionKind>,
    ) {
        let hits = [
            fp.opposite_lane >= t.opposite_lane,
            fp.offroad >= t.offroad,
            collided,
        ];
        let windows = [t.recount_s, t.recount_s, t.collision_recount_s];
        let kinds = [
            InfractionKind::OppositeLane,
            InfractionKind::Offroad,
            InfractionKind::Collision,
        ];
        for k in 0..3 {
            if hits[k] && frame >= self.next_allowed[k] {
                self.counts[k] += 1;
                self.next_allowed[k] = frame + (windows[k] * hz).round().max(1.0) as u64;
                out.push(kinds[k].clone());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::town::LaneKind;

    #[test]
    fn footprint_on_lane_opposite_and_sidewalk() {
        let town = Town::bundled("town1").unwrap();
        let lane = town
            .lanes
            .iter()
            .find(|l| matches!(l.kind, LaneKind::Road { .. }))
            .unwrap();
        let s = 0.5 * lane.length();
        let h = lane.seg.heading(s);
        let on = footprint(&town, lane.seg.position(s, 0.0), h, 4.5, 2.0);
        assert_eq!(
            on,
            Footprint {
                opposite_lane: 0.0,
                offroad: 0.0
            }
        );
        let across = footprint(&town, lane.seg.position(s, 4.0), h, 4.5, 2.0);
        assert_eq!(across.opposite_lane, 1.0);
        // Driving the other way in the other lane is legal.
        let legal = footprint(
            &town,
            lane.seg.position(s, 4.0),
            h + std::f64::consts::PI,
            4.5,
            2.0,
        );
        assert_eq!(legal.opposite_lane, 0.0);
        let curb = footprint(&town, lane.seg.position(s, -3.5), h, 4.5, 2.0);
        assert!(curb.offroad >= 0.75, "{curb:?}");
    }

    #[test]
    fn counting_suppresses_repeats() {
        let t = InfractionThresholds::default();
        let mut c = InfractionCounter::default();
        let mut out = Vec::new();
        let off = Footprint {
            opposite_lane: 0.0,
            offroad: 1.0,
        };
        // 10 s on the sidewalk at 10 Hz: counted 5 times.
        for frame in 0..100 {
            c.update(frame, off, false, &t, 10.0, &mut out);
        }
        assert_eq!(c.counts, [0, 5, 0]);
        // Collisions recount after 3 s.
        let mut c = InfractionCounter::default();
        for frame in 0..60 {
            c.update(frame, Footprint::default(), true, &t, 10.0, &mut out);
        }
        assert_eq!(c.counts, [0, 0, 2]);
    }
}
