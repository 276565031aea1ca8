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

/// The lateral acceleration (m/s²) at which [`must_stop`] assumes a car
/// takes the turn after the entry line: the slowest a driver takes it (the
/// cautious style accepts 1.6 m/s², NPCs 2).
pub const AMBER_TURN_ACCEL: f64 = 1.5;

/// Seconds of margin [`must_stop`] keeps between reaching the entry line
/// and the light turning red (covers up to 3 frames of actuation delay).
pub const AMBER_MARGIN_S: f64 = 0.6;

/// Whether a car `distance` metres before the entry line at `speed` m/s
/// must stop for a light showing `state` for `remaining` more seconds, the
/// turn after the line having curvature `kappa` (1/m). Red: always. Amber:
/// the car stops when it can stop comfortably (the expert brakes at
/// 2.5 m/s² to 1.5 m before the line: `distance > v²/4 + 2`) and also when
/// it could not reach the line before red, at the lower of its speed and
/// the turn's speed (`√(AMBER_TURN_ACCEL / κ)`), with the body's centre
/// over the line (the moment the entry is counted) [`AMBER_MARGIN_S`]
/// before the change; otherwise (too close to stop, sure to clear) it
/// goes, which is legal on amber.
pub fn must_stop(state: LightState, remaining: f64, distance: f64, speed: f64, kappa: f64) -> bool {
    match state {
        LightState::Green => false,
        LightState::Red => true,
        LightState::Amber => {
            let comfortable = distance > speed * speed / 4.0 + 2.0;
            let turn = if kappa.abs() > 1e-9 {
                (AMBER_TURN_ACCEL / kappa.abs()).sqrt()
            } else {
                f64::INFINITY
            };
            let v = speed.min(turn).max(0.1);
            let clears = (distance + 3.0) / v < remaining - AMBER_MARGIN_S;
            comfortable || !clears
        }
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

    #[test]
    fn amber_stops_when_it_can_and_goes_only_when_it_clears() {
        use LightState::*;
        assert!(!must_stop(Green, 1.0, 5.0, 7.0, 0.0));
        assert!(must_stop(Red, 10.0, 50.0, 0.0, 0.0));
        // Far away: a comfortable stop.
        assert!(must_stop(Amber, 3.0, 30.0, 7.5, 0.0));
        // Close and fast on a straight: it clears in time.
        assert!(!must_stop(Amber, 3.0, 6.0, 7.5, 0.0));
        // The same but only 0.5 s of amber left: it would enter on red.
        assert!(must_stop(Amber, 0.5, 6.0, 7.5, 0.0));
        // Waiting at the line when amber starts: it stays.
        assert!(must_stop(Amber, 3.0, 1.5, 0.0, 0.0));
        // A tight right turn is taken slowly: 8 m before it at 7 m/s cannot
        // clear in 2 s at the turn's 3.5 m/s, so it stops.
        assert!(must_stop(Amber, 2.0, 8.0, 7.0, 1.0 / 8.0));
        assert!(!must_stop(Amber, 2.9, 4.0, 7.0, 1.0 / 8.0));
    }
}
