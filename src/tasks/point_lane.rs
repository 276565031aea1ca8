//! A one-dimensional lane-keeping task, small enough to test algorithms on.
//!
//! A point mass moves forward at constant speed while a seeded, slowly varying
//! road curvature pushes it sideways; the action is a lateral acceleration in
//! [-1, 1]. Leaving the lane (|offset| > half width) is an [`InfractionKind::Offroad`]
//! infraction, counted once per excursion; drifting far beyond it terminates the
//! episode. The learner sees noisy measurements, the expert the true state — the
//! same split as between a driving network and a human with full view.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::env::{Environment, Event, InfractionKind, Observation, Step};
use crate::error::{check_finite, check_len, check_non_negative, check_positive};
use crate::expert::Expert;
use crate::rng::{rng_from_seed, UailRng};
use crate::{Error, Result};

/// Parameters of [`PointLane`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointLaneConfig {
    /// Control period, seconds.
    pub dt: f64,
    /// Forward speed, m/s (sets the distance driven per step).
    pub speed: f64,
    /// Lateral acceleration at action 1.0, m/s².
    pub max_accel: f64,
    /// Half the lane width, m: beyond it is an infraction.
    pub lane_half_width: f64,
    /// Offset at which the episode terminates, m.
    pub crash_offset: f64,
    /// Peak lateral push of the road curvature, m/s².
    pub curvature_amplitude: f64,
    /// Standard deviation of the learner's measurement noise.
    pub observation_noise: f64,
    /// Steps before the episode is truncated.
    pub max_steps: usize,
}

impl Default for PointLaneConfig {
    fn default() -> Self {
        PointLaneConfig {
            dt: 0.1,
            speed: 10.0,
            max_accel: 3.0,
            lane_half_width: 1.0,
            crash_offset: 3.0,
            curvature_amplitude: 1.5,
            observation_noise: 0.02,
            max_steps: 200,
        }
    }
}

impl PointLaneConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let positive = |name, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(Error::invalid(name, v, "must be finite and > 0"))
            }
        };
        positive("dt", self.dt)?;
        positive("speed", self.speed)?;
        positive("max_accel", self.max_accel)?;
        positive("lane_half_width", self.lane_half_width)?;
        if self.crash_offset.is_nan() || self.crash_offset <= self.lane_half_width {
            return Err(Error::invalid(
                "crash_offset",
                self.crash_offset,
                "must exceed lane_half_width",
            ));
        }
        check_non_negative("curvature_amplitude", self.curvature_amplitude)?;
        check_non_negative("observation_noise", self.observation_noise)?;
        check_positive("max_steps", self.max_steps)
    }
}

/// The lane-keeping point mass (see the `env::point_lane` module docs).
#[derive(Debug, Clone)]
pub struct PointLane {
    config: PointLaneConfig,
    offset: f64,
    lateral_velocity: f64,
    steps: usize,
    off_lane: bool,
    // Curvature is a sum of two sinusoids with seeded frequencies and phases.
    waves: [(f64, f64, f64); 2],
    rng: UailRng,
}

impl PointLane {
    /// A new environment; call [`reset`](Environment::reset) before stepping.
    pub fn new(config: PointLaneConfig) -> Result<Self> {
        config.validate()?;
        Ok(PointLane {
            config,
            offset: 0.0,
            lateral_velocity: 0.0,
            steps: 0,
            off_lane: false,
            waves: [(0.0, 0.0, 0.0); 2],
            rng: rng_from_seed(0),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PointLaneConfig {
        &self.config
    }

    /// True lateral offset from the lane centre, m (privileged).
    pub fn offset(&self) -> f64 {
        self.offset
    }

    /// True lateral velocity, m/s (privileged).
    pub fn lateral_velocity(&self) -> f64 {
        self.lateral_velocity
    }

    /// The sideways push of the road at the current step, m/s² (privileged).
    pub fn curvature_push(&self) -> f64 {
        let t = self.steps as f64 * self.config.dt;
        self.waves
            .iter()
            .map(|&(amp, freq, phase)| amp * (freq * t + phase).sin())
            .sum()
    }

    fn observe(&mut self) -> Observation {
        let sigma = self.config.observation_noise;
        let push = self.curvature_push();
        let mut noisy = |v: f64| -> f32 {
            let noise = if sigma > 0.0 {
                Normal::new(0.0, sigma)
                    .map(|n| n.sample(&mut self.rng))
                    .unwrap_or(0.0)
            } else {
                0.0
            };
            (v + noise) as f32
        };
        Observation::from_features(vec![
            noisy(self.offset),
            noisy(self.lateral_velocity),
            noisy(push),
        ])
    }
}

impl Environment for PointLane {
    fn action_dim(&self) -> usize {
        1
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.rng = rng_from_seed(seed);
        let amp = self.config.curvature_amplitude;
        for wave in &mut self.waves {
            *wave = (
                amp * self.rng.random_range(0.3..0.7),
                self.rng.random_range(0.2..1.2),
                self.rng.random_range(0.0..std::f64::consts::TAU),
            );
        }
        let half = self.config.lane_half_width;
        self.offset = self.rng.random_range(-0.3 * half..0.3 * half);
        self.lateral_velocity = self.rng.random_range(-0.2..0.2);
        self.steps = 0;
        self.off_lane = false;
        Ok(self.observe())
    }

    fn clip_action(&self, action: &mut [f32]) {
        crate::env::clamp_unit(action);
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        check_len(|| "PointLane action".into(), 1, action.len())?;
        check_finite(|| "PointLane action".into(), action)?;
        let c = &self.config;
        let accel = f64::from(action[0]).clamp(-1.0, 1.0) * c.max_accel - self.curvature_push();
        // Semi-implicit Euler: stable for this undamped oscillator-like system.
        self.lateral_velocity += accel * c.dt;
        self.offset += self.lateral_velocity * c.dt;
        self.steps += 1;

        let mut events = vec![Event::Progress {
            meters: c.speed * c.dt,
        }];
        let off_lane = self.offset.abs() > c.lane_half_width;
        if off_lane && !self.off_lane {
            events.push(Event::Infraction(InfractionKind::Offroad));
        }
        self.off_lane = off_lane;
        let terminated = self.offset.abs() > c.crash_offset;
        let truncated = !terminated && self.steps >= c.max_steps;
        Ok(Step {
            observation: self.observe(),
            reward: -self.offset.abs(),
            terminated,
            truncated,
            events,
        })
    }
}

/// A proportional-derivative expert with feed-forward of the road's push.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PointLaneExpert {
    /// Gain on the offset, 1/s².
    pub kp: f64,
    /// Gain on the lateral velocity, 1/s.
    pub kd: f64,
}

impl Default for PointLaneExpert {
    fn default() -> Self {
        PointLaneExpert { kp: 4.0, kd: 3.0 }
    }
}

impl Expert<PointLane> for PointLaneExpert {
    fn act(&mut self, env: &PointLane) -> Result<Vec<f32>> {
        let desired =
            -self.kp * env.offset() - self.kd * env.lateral_velocity() + env.curvature_push();
        Ok(vec![
            (desired / env.config().max_accel).clamp(-1.0, 1.0) as f32
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rollout(
        env: &mut PointLane,
        seed: u64,
        mut act: impl FnMut(&PointLane) -> f32,
    ) -> (usize, usize) {
        env.reset(seed).unwrap();
        let mut infractions = 0;
        let mut steps = 0;
        loop {
            let a = act(env);
            let step = env.step(&[a]).unwrap();
            steps += 1;
            infractions += step
                .events
                .iter()
                .filter(|e| matches!(e, Event::Infraction(_)))
                .count();
            if step.done() {
                return (steps, infractions);
            }
        }
    }

    #[test]
    fn expert_keeps_the_lane_and_zero_action_does_not() {
        let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
        let mut expert = PointLaneExpert::default();
        let mut zero_infractions = 0;
        for seed in 0..20 {
            let (steps, infractions) = rollout(&mut env, seed, |e| expert.act(e).unwrap()[0]);
            assert_eq!(steps, 200, "expert episode {seed} ended early");
            assert_eq!(infractions, 0, "expert left the lane in episode {seed}");
            zero_infractions += rollout(&mut env, seed, |_| 0.0).1;
        }
        assert!(
            zero_infractions >= 10,
            "zero action left the lane only {zero_infractions} times"
        );
    }

    #[test]
    fn same_seed_same_episode() {
        let mut a = PointLane::new(PointLaneConfig::default()).unwrap();
        let mut b = a.clone();
        assert_eq!(a.reset(3).unwrap(), b.reset(3).unwrap());
        for _ in 0..50 {
            assert_eq!(a.step(&[0.3]).unwrap(), b.step(&[0.3]).unwrap());
        }
        assert_ne!(a.reset(4).unwrap(), b.reset(3).unwrap());
    }

    #[test]
    fn bad_actions_and_configs_are_errors() {
        let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
        env.reset(0).unwrap();
        assert!(matches!(
            env.step(&[0.0, 1.0]),
            Err(Error::DimensionMismatch { .. })
        ));
        assert!(matches!(
            env.step(&[f32::NAN]),
            Err(Error::NonFinite { .. })
        ));
        let bad = PointLaneConfig {
            dt: -0.1,
            ..PointLaneConfig::default()
        };
        assert!(matches!(
            PointLane::new(bad),
            Err(Error::InvalidParameter { name: "dt", .. })
        ));
    }
}
