//! Lateral disturbances of the ego (the `lane_keeping` suite's): wind gusts
//! and a road crown, in the spirit of highway-env's lane-keeping-v0.
//!
//! Each control step the ego is displaced sideways by `v_lat · dt`, where
//! `v_lat` is the crown drift towards the right road edge (scaled by
//! `min(speed / 10 m/s, 1)`, none at rest) plus the current gust. A gust
//! starts with probability `gust_rate_hz · dt` per step when none is
//! active; it has a random side, a duration `τ ~ U[gust_duration_s]` and the
//! triangular profile of the CIL noise injection,
//! `v = ± peak · max(0, 1 − |2 (t − t0)/τ − 1|)`. All draws come from their own
//! stream of the episode seed, so a run without disturbances is unchanged.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::rng::UailRng;
use crate::{Error, Result};

/// Disturbance magnitudes (all zero: none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Disturbance {
    /// Expected gusts per second.
    pub gust_rate_hz: f64,
    /// Peak lateral speed of a gust (m/s).
    pub gust_peak_mps: f64,
    /// Range of gust durations (s).
    pub gust_duration_s: (f64, f64),
    /// Crown drift towards the right edge at 10 m/s and above (m/s).
    pub crown_mps: f64,
}

impl Default for Disturbance {
    fn default() -> Self {
        Disturbance {
            gust_rate_hz: 0.0,
            gust_peak_mps: 0.0,
            gust_duration_s: (0.5, 2.0),
            crown_mps: 0.0,
        }
    }
}

impl Disturbance {
    /// The `lane_keeping` suite's default: a gust every 5 s on average
    /// peaking at 1 m/s sideways, and a 0.3 m/s crown drift.
    pub fn lane_keeping() -> Self {
        Disturbance {
            gust_rate_hz: 0.2,
            gust_peak_mps: 1.0,
            gust_duration_s: (0.5, 2.0),
            crown_mps: 0.3,
        }
    }

    /// Whether nothing is disturbed.
    pub fn is_off(&self) -> bool {
        self.gust_rate_hz == 0.0 && self.crown_mps == 0.0
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        for (name, v, hi) in [
            ("disturbance.gust_rate_hz", self.gust_rate_hz, 10.0),
            ("disturbance.gust_peak_mps", self.gust_peak_mps, 10.0),
            ("disturbance.crown_mps", self.crown_mps, 5.0),
        ] {
            if !(0.0..=hi).contains(&v) {
                return Err(Error::invalid(
                    name,
                    v,
                    "must lie in [0, limit] (rate 10, peak 10, crown 5)",
                ));
            }
        }
        let (a, b) = self.gust_duration_s;
        if !(a > 0.0 && b >= a && b <= 30.0) {
            return Err(Error::invalid(
                "disturbance.gust_duration_s",
                format!("({a}, {b})"),
                "must satisfy 0 < min <= max <= 30",
            ));
        }
        Ok(())
    }
}

/// The speed (m/s) from which a gust acts in full; below it the gust fades
/// linearly to nothing at standstill.
pub const GUST_FULL_SPEED: f64 = 1.0;

/// The running state: the current gust, if any.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DisturbanceState {
    /// `(start time, duration, signed peak)` of the active gust.
    gust: Option<(f64, f64, f64)>,
}

impl DisturbanceState {
    /// The lateral velocity (m/s, positive = left) at time `t` for a car at
    /// `speed`, advancing the gust process by one step of `dt`.
    pub fn lateral_velocity(
        &mut self,
        d: &Disturbance,
        t: f64,
        dt: f64,
        speed: f64,
        rng: &mut UailRng,
    ) -> f64 {
        if d.is_off() {
            return 0.0;
        }
        if self.gust.is_some_and(|(t0, tau, _)| t > t0 + tau) {
            self.gust = None;
        }
        if self.gust.is_none() && d.gust_rate_hz > 0.0 && rng.random::<f64>() < d.gust_rate_hz * dt
        {
            let (a, b) = d.gust_duration_s;
            let tau = if b > a { rng.random_range(a..=b) } else { a };
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            self.gust = Some((t, tau, side * d.gust_peak_mps));
        }
        let gust = self.gust.map_or(0.0, |(t0, tau, peak)| {
            peak * (1.0 - (2.0 * (t - t0) / tau - 1.0).abs()).max(0.0)
        });
        // A gust moves a rolling car; a stopped one (brakes on) stays put.
        let gust = gust * (speed / GUST_FULL_SPEED).clamp(0.0, 1.0);
        let crown = -d.crown_mps * (speed / 10.0).clamp(0.0, 1.0);
        gust + crown
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng_from_seed;

    #[test]
    fn off_means_zero_and_gusts_are_seeded() {
        let mut st = DisturbanceState::default();
        let mut rng = rng_from_seed(1);
        assert_eq!(
            st.lateral_velocity(&Disturbance::default(), 0.0, 0.1, 8.0, &mut rng),
            0.0
        );
        let d = Disturbance::lane_keeping();
        let run = |seed| {
            let mut st = DisturbanceState::default();
            let mut rng = rng_from_seed(seed);
            (0..600)
                .map(|k| st.lateral_velocity(&d, k as f64 * 0.1, 0.1, 10.0, &mut rng))
                .collect::<Vec<f64>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        // Crown alone is -0.3; gusts add at most the peak either way.
        assert!(a.iter().all(|v| (-1.3 - 1e-9..=0.7 + 1e-9).contains(v)));
        assert!(a.iter().any(|v| (*v + 0.3).abs() > 0.2), "no gust in 60 s");
        assert!(Disturbance {
            crown_mps: -1.0,
            ..d
        }
        .validate()
        .is_err());
    }
}
