//! DART: noise injected into the expert's executed action.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::{AggregationPolicy, Controller, Decision, GateInput, HeldOut, RoundContext};
use crate::error::{check_non_negative, check_positive};
use crate::rng::UailRng;
use crate::{Error, Result};

/// The UAIL paper's "random noise" baseline: a deviation of up to
/// `max_deviation_deg` from the current heading, drawn every `period` frames,
/// expressed on the steering command.
///
/// At every frame whose episode step is a multiple of `period`, an angle is
/// drawn uniformly from `[−max_deviation_deg, +max_deviation_deg]` and added,
/// as `angle / full_lock_deg`, to the expert's steering component
/// (`steer_index`) for `hold` frames; the result is clamped to [-1, 1]. Frames
/// outside the hold are executed clean (not perturbed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeadingNoise {
    /// Largest deviation from the current heading, degrees (the paper: 30).
    pub max_deviation_deg: f64,
    /// Frames between two draws (the paper: 5).
    pub period: usize,
    /// Frames each draw is applied for, from 1 to `period` (1: one kick every
    /// `period` frames; `period`: piecewise-constant noise).
    pub hold: usize,
    /// Which action component is the steering command.
    pub steer_index: usize,
    /// Steering angle that steering command 1.0 produces, degrees (CARLA's
    /// default vehicles: 70).
    pub full_lock_deg: f64,
}

impl Default for HeadingNoise {
    fn default() -> Self {
        HeadingNoise {
            max_deviation_deg: 30.0,
            period: 5,
            hold: 1,
            steer_index: 0,
            full_lock_deg: 70.0,
        }
    }
}

impl HeadingNoise {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        finite_non_negative("max_deviation_deg", self.max_deviation_deg)?;
        check_positive("period", self.period)?;
        check_positive("hold", self.hold)?;
        if self.hold > self.period {
            return Err(Error::invalid("hold", self.hold, "must not exceed period"));
        }
        if !(self.full_lock_deg > 0.0 && self.full_lock_deg.is_finite()) {
            return Err(Error::invalid(
                "full_lock_deg",
                self.full_lock_deg,
                "must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// DART's Gaussian noise: `a = a* + ε`, `ε ~ N(0, scale · Σ)`, with `Σ` the
/// second moment of the learner's errors `d = a* − π(s)` on held-out
/// supervisor data, re-estimated each round; the result is clamped to [-1, 1].
///
/// By default `Σ = E[d dᵀ]`, the *uncentred* moment (divisor `n`), as in
/// Laskey et al. 2017 and their code (`experiments/tools/noise.py`,
/// `np.dot(diff.T, diff) / length`): a learner with a constant bias gets
/// noise of the bias' size. [`ErrorMoment::Centred`] keeps the sample
/// covariance instead (bias removed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaussianNoise {
    /// Multiplies the estimated covariance (DART's optimal choice is the
    /// learner's own error, scale 1).
    pub scale: f64,
    /// Which second moment of the errors becomes `Σ`.
    pub moment: ErrorMoment,
}

impl Default for GaussianNoise {
    fn default() -> Self {
        GaussianNoise {
            scale: 1.0,
            moment: ErrorMoment::Uncentred,
        }
    }
}

/// The second moment of the learner's errors `d` that [`GaussianNoise`] uses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorMoment {
    /// `E[d dᵀ] = (1/n) Σ d dᵀ`: DART's estimate (the default).
    #[default]
    Uncentred,
    /// The sample covariance `(1/(n−1)) Σ (d − d̄)(d − d̄)ᵀ`: ignores a
    /// constant bias of the learner (this crate's rule before issue 17).
    Centred,
}

/// Which noise [`Dart`] injects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DartNoise {
    /// The UAIL paper's heading noise.
    Heading(HeadingNoise),
    /// DART's estimated Gaussian noise.
    Gaussian(GaussianNoise),
}

impl DartNoise {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        match self {
            DartNoise::Heading(h) => h.validate(),
            DartNoise::Gaussian(g) => finite_non_negative("scale", g.scale),
        }
    }
}

/// DART (Laskey, Lee, Fox, Dragan & Goldberg, CoRL 2017): noise injection
/// into the supervisor.
///
/// **Gating rule**: the expert always drives and every frame is labelled with
/// the *clean* expert action; the executed action is the expert's, perturbed
/// by the [`DartNoise`] and declared with [`Decision::perturbed`]. With
/// Gaussian noise the covariance is estimated in
/// [`prepare_round`](AggregationPolicy::prepare_round) from the round's policy
/// errors on the [`HeldOut`] data (DART re-estimates it as the learner
/// improves) as their uncentred second moment `E[d dᵀ]` (see
/// [`GaussianNoise`]), pooled over frames (DART's code averages per
/// trajectory over its last 5 trajectories; equal for equal lengths).
///
/// ```
/// use uail::aggregation::{Dart, HeadingNoise};
///
/// let paper = Dart::heading(HeadingNoise::default())?; // 30° every 5 frames
/// assert_eq!(paper.covariance(), None);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Dart {
    noise: DartNoise,
    held_out: HeldOut,
    /// Lower-triangular Cholesky factor of `scale · Σ`, row-major.
    cholesky: Option<Vec<Vec<f64>>>,
    covariance: Option<Vec<Vec<f64>>>,
    heading_offset: f64,
}

impl Dart {
    /// DART with the given noise; Gaussian noise calibrates on the training set
    /// unless [`with_held_out`](Self::with_held_out) says otherwise.
    pub fn new(noise: DartNoise) -> Result<Self> {
        noise.validate()?;
        Ok(Dart {
            noise,
            held_out: HeldOut::Training,
            cholesky: None,
            covariance: None,
            heading_offset: 0.0,
        })
    }

    /// The paper's random-noise baseline.
    pub fn heading(noise: HeadingNoise) -> Result<Self> {
        Dart::new(DartNoise::Heading(noise))
    }

    /// DART's Gaussian noise, estimated on `held_out` each round.
    pub fn gaussian(noise: GaussianNoise, held_out: HeldOut) -> Result<Self> {
        Ok(Dart::new(DartNoise::Gaussian(noise))?.with_held_out(held_out))
    }

    /// Where the Gaussian covariance is estimated.
    pub fn with_held_out(mut self, held_out: HeldOut) -> Self {
        self.held_out = held_out;
        self
    }

    /// Sets the covariance `Σ` directly (before scaling), for a
    /// [`Collector`](super::Collector) used without `prepare_round`.
    pub fn set_covariance(&mut self, covariance: Vec<Vec<f64>>) -> Result<()> {
        let scale = match &self.noise {
            DartNoise::Gaussian(g) => g.scale,
            DartNoise::Heading(_) => {
                return Err(Error::invalid(
                    "noise",
                    "heading",
                    "a covariance needs Gaussian noise",
                ))
            }
        };
        let d = covariance.len();
        for (i, row) in covariance.iter().enumerate() {
            crate::error::check_len(|| format!("covariance row {i}"), d, row.len())?;
            if row.iter().any(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    "covariance",
                    format!("row {i}"),
                    "must be finite",
                ));
            }
        }
        let scaled: Vec<Vec<f64>> = covariance
            .iter()
            .map(|r| r.iter().map(|v| v * scale).collect())
            .collect();
        self.cholesky = Some(cholesky(&scaled)?);
        self.covariance = Some(covariance);
        Ok(())
    }

    /// The current estimate of `Σ` (Gaussian noise, after a round was prepared).
    pub fn covariance(&self) -> Option<&[Vec<f64>]> {
        self.covariance.as_deref()
    }

    fn gaussian_action(&self, expert: &[f32], rng: &mut UailRng) -> Result<Vec<f32>> {
        let Some(l) = &self.cholesky else {
            return Err(Error::Model {
                what: "Dart",
                reason: "the noise covariance is not estimated yet: call prepare_round or set_covariance".into(),
            });
        };
        crate::error::check_len(
            || "expert action (Dart covariance)".into(),
            l.len(),
            expert.len(),
        )?;
        let z: Vec<f64> = (0..expert.len())
            .map(|_| rng.sample(StandardNormal))
            .collect();
        Ok(expert
            .iter()
            .enumerate()
            .map(|(i, &a)| {
                let eps: f64 = (0..=i).map(|k| l[i][k] * z[k]).sum();
                (f64::from(a) + eps).clamp(-1.0, 1.0) as f32
            })
            .collect())
    }
}

impl AggregationPolicy for Dart {
    fn name(&self) -> &str {
        match self.noise {
            // The registry's names (`uail collect --algorithm`).
            DartNoise::Heading(_) => "dart",
            DartNoise::Gaussian(_) => "dart-gaussian",
        }
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(self.clone()))
    }

    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        if !matches!(self.noise, DartNoise::Gaussian(_)) {
            return Ok(());
        }
        let data = self.held_out.pick(context.dataset);
        let Some(dim) = data.action_dim() else {
            return Err(Error::EmptyDataset {
                what: "Dart noise covariance (held-out data)",
            });
        };
        let mut residuals = Vec::with_capacity(data.len());
        for frame in data.frames() {
            let predicted = context.policy.act(&frame.observation)?;
            crate::error::check_len(|| "policy action (Dart)".into(), dim, predicted.len())?;
            residuals.push(
                frame
                    .label
                    .iter()
                    .zip(&predicted)
                    .map(|(a, p)| f64::from(*a) - f64::from(*p))
                    .collect::<Vec<f64>>(),
            );
        }
        let moment = match &self.noise {
            DartNoise::Gaussian(g) => g.moment,
            DartNoise::Heading(_) => ErrorMoment::Uncentred,
        };
        self.set_covariance(match moment {
            ErrorMoment::Uncentred => second_moment(&residuals, dim),
            ErrorMoment::Centred => covariance(&residuals, dim),
        })
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.heading_offset = 0.0;
    }

    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        let executed = match &self.noise {
            DartNoise::Gaussian(_) => self.gaussian_action(input.expert_action, rng)?,
            DartNoise::Heading(h) => {
                let phase = input.episode_step % h.period;
                if phase == 0 {
                    let max = h.max_deviation_deg;
                    let angle = if max > 0.0 {
                        rng.random_range(-max..=max)
                    } else {
                        0.0
                    };
                    self.heading_offset = angle / h.full_lock_deg;
                }
                if phase >= h.hold {
                    return Ok(Decision::new(Controller::Expert));
                }
                let mut action = input.expert_action.to_vec();
                let Some(steer) = action.get_mut(h.steer_index) else {
                    return Err(Error::invalid(
                        "steer_index",
                        h.steer_index,
                        "must index a component of the action",
                    ));
                };
                *steer = (f64::from(*steer) + self.heading_offset).clamp(-1.0, 1.0) as f32;
                action
            }
        };
        Ok(Decision::new(Controller::Expert).perturbed(executed))
    }
}

fn finite_non_negative(name: &'static str, v: f64) -> Result<()> {
    check_non_negative(name, v)?;
    if v.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid(name, v, "must be finite"))
    }
}

/// Uncentred second moment `(1/n) Σ r rᵀ` (zero without residuals).
fn second_moment(residuals: &[Vec<f64>], dim: usize) -> Vec<Vec<f64>> {
    let n = residuals.len();
    let mut m = vec![vec![0.0; dim]; dim];
    if n == 0 {
        return m;
    }
    for r in residuals {
        for i in 0..dim {
            for j in 0..dim {
                m[i][j] += r[i] * r[j];
            }
        }
    }
    for row in &mut m {
        for v in row {
            *v /= n as f64;
        }
    }
    m
}

/// Sample covariance (divisor n − 1; zero with fewer than two residuals).
fn covariance(residuals: &[Vec<f64>], dim: usize) -> Vec<Vec<f64>> {
    let n = residuals.len();
    let mut cov = vec![vec![0.0; dim]; dim];
    if n < 2 {
        return cov;
    }
    let mean: Vec<f64> = (0..dim)
        .map(|j| residuals.iter().map(|r| r[j]).sum::<f64>() / n as f64)
        .collect();
    for r in residuals {
        for i in 0..dim {
            for j in 0..dim {
                cov[i][j] += (r[i] - mean[i]) * (r[j] - mean[j]) / (n - 1) as f64;
            }
        }
    }
    cov
}

/// Cholesky factor of a symmetric positive semi-definite matrix; a zero
/// pivot (a direction without noise) gives a zero column.
fn cholesky(a: &[Vec<f64>]) -> Result<Vec<Vec<f64>>> {
    let d = a.len();
    let mut l = vec![vec![0.0; d]; d];
    for i in 0..d {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                let pivot = a[i][i] - s;
                if pivot < -1e-9 * (1.0 + a[i][i].abs()) {
                    return Err(Error::invalid(
                        "covariance",
                        format!("pivot {pivot} at {i}"),
                        "must be positive semi-definite",
                    ));
                }
                l[i][i] = pivot.max(0.0).sqrt();
            } else {
                l[i][j] = if l[j][j] > 0.0 {
                    (a[i][j] - s) / l[j][j]
                } else {
                    0.0
                };
            }
        }
    }
    Ok(l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Observation;
    use crate::rng::rng_from_seed;

    fn input<'a>(obs: &'a Observation, step: usize, expert: &'a [f32]) -> GateInput<'a> {
        GateInput {
            round: 0,
            episode_step: step,
            observation: obs,
            agent_action: expert,
            expert_action: expert,
            uncertainty: None,
            previous: None,
        }
    }

    #[test]
    fn heading_noise_kicks_every_period_within_the_bound() {
        let mut gate = Dart::heading(HeadingNoise::default()).unwrap();
        let obs = Observation::default();
        let mut rng = rng_from_seed(1);
        let expert = [0.1f32, 0.5];
        let bound = 30.0 / 70.0 + 1e-6;
        let mut kicks = 0;
        for step in 0..50 {
            let d = gate.decide(&input(&obs, step, &expert), &mut rng).unwrap();
            assert_eq!(d.controller, Controller::Expert);
            assert!(d.label);
            match d.perturbation {
                Some(a) => {
                    assert_eq!(step % 5, 0);
                    assert!((f64::from(a[0]) - 0.1).abs() <= bound);
                    assert_eq!(a[1], 0.5, "throttle untouched");
                    kicks += 1;
                }
                None => assert_ne!(step % 5, 0),
            }
        }
        assert_eq!(kicks, 10);
    }

    #[test]
    fn covariance_and_cholesky_reproduce_the_matrix() {
        let r = vec![
            vec![1.0, 2.0],
            vec![-1.0, -1.0],
            vec![0.5, 0.0],
            vec![0.0, 1.5],
        ];
        let c = covariance(&r, 2);
        let l = cholesky(&c).unwrap();
        for i in 0..2 {
            for j in 0..2 {
                let back: f64 = (0..2).map(|k| l[i][k] * l[j][k]).sum();
                assert!((back - c[i][j]).abs() < 1e-12);
            }
        }
        assert!(cholesky(&[vec![-1.0]]).is_err());
    }

    #[test]
    fn gaussian_noise_matches_its_covariance() {
        let mut gate = Dart::gaussian(GaussianNoise::default(), HeldOut::Training).unwrap();
        let obs = Observation::default();
        let mut rng = rng_from_seed(0);
        let expert = [0.0f32];
        assert!(
            gate.decide(&input(&obs, 0, &expert), &mut rng).is_err(),
            "no covariance yet"
        );
        gate.set_covariance(vec![vec![0.01]]).unwrap();
        let n = 4000;
        let var: f64 = (0..n)
            .map(|s| {
                let d = gate.decide(&input(&obs, s, &expert), &mut rng).unwrap();
                f64::from(d.perturbation.unwrap()[0]).powi(2)
            })
            .sum::<f64>()
            / n as f64;
        assert!((var - 0.01).abs() < 0.001, "variance {var}");
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let cases = [
            (
                HeadingNoise {
                    period: 0,
                    ..Default::default()
                },
                "period",
            ),
            (
                HeadingNoise {
                    hold: 6,
                    ..Default::default()
                },
                "hold",
            ),
            (
                HeadingNoise {
                    max_deviation_deg: -1.0,
                    ..Default::default()
                },
                "max_deviation_deg",
            ),
            (
                HeadingNoise {
                    full_lock_deg: 0.0,
                    ..Default::default()
                },
                "full_lock_deg",
            ),
        ];
        for (noise, field) in cases {
            match Dart::heading(noise) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(matches!(
            Dart::gaussian(
                GaussianNoise {
                    scale: f64::NAN,
                    ..GaussianNoise::default()
                },
                HeldOut::Training
            ),
            Err(Error::InvalidParameter { name: "scale", .. })
        ));
    }
}
