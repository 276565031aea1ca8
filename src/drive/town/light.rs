//! Traffic lights at junctions: a cycle, an offset and one green window per
//! approach, all from the map file. Time `t` (seconds since the episode
//! start) is at second `(t + offset) mod cycle` of the cycle; an approach is
//! green in `[green_from, green_to)`, amber for [`AMBER_S`] after, red
//! otherwise. Entering the junction on red is the CARLA leaderboard's
//! red-light infraction; entering on amber is legal.

use serde::{Deserialize, Serialize};

use crate::drive::map::{LightSpec, AMBER_S};

/// What an approach's light shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LightState {
    /// Go.
    Green,
    /// Stop if you can.
    Amber,
    /// Stop.
    Red,
}

/// A built traffic light.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrafficLight {
    /// The junction node.
    pub node: usize,
    /// Cycle (seconds).
    pub cycle_s: f64,
    /// Offset (seconds).
    pub offset_s: f64,
    /// `(road of the approach, green from, green to)` per approach.
    pub phases: Vec<(usize, f64, f64)>,
}

impl TrafficLight {
    pub(super) fn from_spec(spec: &LightSpec, _roads: &[(usize, usize, usize, usize)]) -> Self {
        TrafficLight {
            node: spec.node,
            cycle_s: spec.cycle_s,
            offset_s: spec.offset_s,
            phases: spec
                .phases
                .iter()
                .map(|p| (p.road, p.green_from_s, p.green_to_s))
                .collect(),
        }
    }

    /// The state for the approach along `road` at time `t` (seconds), and
    /// the seconds until it changes.
    pub fn state(&self, road: usize, t: f64) -> (LightState, f64) {
        let Some(&(_, g0, g1)) = self.phases.iter().find(|p| p.0 == road) else {
            return (LightState::Green, f64::INFINITY);
        };
        let c = self.cycle_s;
        // Seconds since the green started, in [0, cycle).
        let x = (t + self.offset_s - g0).rem_euclid(c);
        let green = g1 - g0;
        if x < green {
            (LightState::Green, green - x)
        } else if x < green + AMBER_S {
            (LightState::Amber, green + AMBER_S - x)
        } else {
            (LightState::Red, c - x)
        }
    }
}

/// Whether a car `distance` metres before the entry line at `speed` must
/// stop for `state`: always on red, on amber when it can still stop
/// comfortably (the expert brakes at 2.5 m/s² to 1.5 m before the line, so
/// amber stops when `distance > v²/4 + 2`); otherwise it clears the
/// junction within the 3 s amber, which is legal.
pub fn must_stop(state: LightState, distance: f64, speed: f64) -> bool {
    match state {
        LightState::Green => false,
        LightState::Red => true,
        LightState::Amber => distance > speed * speed / 4.0 + 2.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_follow_the_cycle() {
        let l = TrafficLight {
            node: 0,
            cycle_s: 40.0,
            offset_s: 5.0,
            phases: vec![(3, 10.0, 25.0)],
        };
        assert_eq!(l.state(3, 5.0).0, LightState::Green); // cycle second 10
        assert_eq!(l.state(3, 20.0).0, LightState::Amber); // 25
        assert_eq!(l.state(3, 23.0).0, LightState::Red); // 28
        assert_eq!(l.state(3, 44.9).0, LightState::Red); // 49.9 = 9.9
        assert_eq!(l.state(3, 45.0).0, LightState::Green);
        assert!((l.state(3, 23.0).1 - 22.0).abs() < 1e-9);
        assert_eq!(l.state(7, 0.0).0, LightState::Green);
    }
}
