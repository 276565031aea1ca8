//! UAIL: the paper's uncertainty-gated aggregation.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::{
    AggregationPolicy, Controller, Decision, GateInput, HeldOut, RoundContext, TargetRate,
    Thresholds,
};
use crate::error::check_non_negative;
use crate::limits::{check_count, MAX_WINDOW};
use crate::rng::UailRng;
use crate::Result;

/// Parameters of [`Uail`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UailConfig {
    /// Threshold η on the windowed uncertainty (>= 0; `f64::INFINITY` never hands over).
    pub eta: f64,
    /// Window T: the number of most recent per-frame scores summed.
    pub window: usize,
}

impl Default for UailConfig {
    fn default() -> Self {
        UailConfig {
            eta: 1.0,
            window: 5,
        }
    }
}

impl UailConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_non_negative("eta", self.eta)?;
        check_count("window", self.window, MAX_WINDOW)
    }
}

/// UAIL (Cui, Isele, Niekum & Fujimura, ICRA 2019), Algorithm 1.
///
/// **Gating rule**: at every frame the learner's per-frame uncertainty `U_t` is
/// pushed into a window of the last `T` frames of the episode; when the window's
/// sum reaches η (`Σ U ≥ η`) the expert drives, otherwise the agent does. The
/// expert's action is the label of *every* frame. Ties hand over, so η = 0
/// always hands over and η = ∞ never does. The window restarts with each
/// episode.
///
/// η is either given ([`UailConfig::eta`]) or derived each round from a target
/// expert-control rate ([`with_target_rate`](Self::with_target_rate)): in
/// [`prepare_round`](AggregationPolicy::prepare_round) the round's estimator
/// scores every frame of the [`HeldOut`] data as it would online
/// ([`windowed_scores`](super::windowed_scores)) and η becomes the quantile above which that share of
/// windowed scores lies ([`quantile_threshold`](super::quantile_threshold)).
/// Collection visits states the learner knows less well than its calibration
/// data, so the realised expert share is usually above the target.
///
/// The paper observes that the score's distribution differs between
/// high-level commands (follow, left, right, straight) and that each needs
/// its own threshold; [`per_command`](Self::per_command) derives one η per
/// command from the held-out frames with that command (commands absent there
/// use the overall η). The window is shared across commands.
///
/// ```
/// use uail::aggregation::{HeldOut, Uail, UailConfig};
///
/// // The expert should drive about 20% of the frames; window T = 5.
/// let gate = Uail::new(UailConfig { eta: 0.0, window: 5 })?.with_target_rate(0.2, HeldOut::Training)?;
/// assert_eq!(gate.target_rate(), Some(0.2));
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Uail {
    config: UailConfig,
    target: Option<TargetRate>,
    per_command: bool,
    thresholds: Thresholds,
    window: VecDeque<f64>,
}

impl Uail {
    /// A UAIL gate with the given η.
    pub fn new(config: UailConfig) -> Result<Self> {
        config.validate()?;
        let window = VecDeque::with_capacity(config.window);
        Ok(Uail {
            thresholds: Thresholds::fixed(config.eta),
            config,
            target: None,
            per_command: false,
            window,
        })
    }

    /// Derives η each round so that the expert would drive `rate` of the
    /// frames of `held_out` (`config.eta` is used only until the first round
    /// is prepared).
    pub fn with_target_rate(self, rate: f64, held_out: HeldOut) -> Result<Self> {
        let per_command = self.per_command;
        Ok(self.with_calibration(TargetRate::new(rate, held_out)?.per_command(per_command)))
    }

    /// Derives η each round with `calibration` (see [`TargetRate`]).
    pub fn with_calibration(mut self, calibration: TargetRate) -> Self {
        self.per_command = calibration.is_per_command();
        self.target = Some(calibration);
        self
    }

    /// With a target rate, derive one η per high-level command.
    pub fn per_command(mut self, on: bool) -> Self {
        self.per_command = on;
        self.target = self.target.map(|t| t.per_command(on));
        self
    }

    /// The η used for frames with `command` this round.
    pub fn eta_for(&self, command: u8) -> f64 {
        self.thresholds.for_command(command)
    }

    /// The configuration.
    pub fn config(&self) -> &UailConfig {
        &self.config
    }

    /// The η in use this round (the given one, or the derived one).
    pub fn eta(&self) -> f64 {
        self.thresholds.overall()
    }

    /// The target expert-control rate, when η is derived.
    pub fn target_rate(&self) -> Option<f64> {
        self.target.as_ref().map(TargetRate::rate)
    }

    /// The current windowed sum.
    pub fn windowed(&self) -> f64 {
        self.window.iter().sum()
    }
}

impl AggregationPolicy for Uail {
    fn name(&self) -> &str {
        "uail"
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(self.clone()))
    }

    fn threshold(&self) -> Option<f64> {
        Some(self.eta())
    }

    fn uses_uncertainty(&self) -> bool {
        true
    }

    fn prepare_round(&mut self, mut context: RoundContext<'_>) -> Result<()> {
        if let Some(target) = &self.target {
            self.thresholds =
                target.calibrate_windowed(&mut context, self.config.window, "uail")?;
        }
        Ok(())
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.window.clear();
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let uncertainty = input.require_uncertainty("uail")?;
        if self.window.len() == self.config.window {
            self.window.pop_front();
        }
        self.window.push_back(uncertainty.score);
        let controller = if self.windowed() >= self.eta_for(input.observation.command) {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aggregation::FrameUncertainty;
    use crate::env::Observation;
    use crate::rng::rng_from_seed;
    use crate::uncertainty::Samples;
    use crate::Error;

    #[test]
    fn hands_over_when_the_window_sum_reaches_eta() {
        let mut gate = Uail::new(UailConfig {
            eta: 1.0,
            window: 3,
        })
        .unwrap();
        let samples = Samples::new(1, vec![0.0]).unwrap();
        let obs = Observation::default();
        let mut rng = rng_from_seed(0);
        let mut drive = |score| {
            let input = GateInput {
                round: 0,
                episode_step: 0,
                observation: &obs,
                agent_action: &[0.0],
                expert_action: &[0.0],
                uncertainty: Some(FrameUncertainty {
                    samples: &samples,
                    score,
                }),
                previous: None,
            };
            gate.decide(&input, &mut rng).unwrap().controller
        };
        // Window sums: 0.4, 0.8, 1.2, 1.2 - 0.4 + 0 = 0.8.
        assert_eq!(drive(0.4), Controller::Agent);
        assert_eq!(drive(0.4), Controller::Agent);
        assert_eq!(drive(0.4), Controller::Expert);
        assert_eq!(drive(0.0), Controller::Agent);
    }

    #[test]
    fn target_rate_sets_eta_from_held_out_scores() {
        use crate::dataset::{Dataset, Episode, Frame};
        use crate::uncertainty::{SampleVariance, UncertaintyEstimator};

        // Samples {0, x}: per-frame variance x²/2, with x = step / 10.
        struct Echo;
        impl UncertaintyEstimator for Echo {
            fn num_samples(&self) -> usize {
                2
            }
            fn sample(&mut self, o: &Observation, _: &mut UailRng) -> Result<Samples> {
                Samples::new(1, vec![0.0, o.features[0]])
            }
        }
        let mut e = Episode::new(0);
        for step in 0..100 {
            e.push(Frame::expert(
                Observation::from_features(vec![step as f32 / 10.0]),
                vec![0.0],
                step,
            ));
        }
        let held = Dataset::from_episodes([e]).unwrap();
        let mut gate = Uail::new(UailConfig {
            eta: 0.0,
            window: 1,
        })
        .unwrap()
        .with_target_rate(0.1, HeldOut::Given(held.clone()))
        .unwrap();
        let mut policy = crate::policy::LinearPolicy {
            weights: vec![vec![0.0]],
            bias: vec![0.0],
        };
        gate.prepare_round(RoundContext {
            round: 0,
            dataset: &held,
            policy: &mut policy,
            estimator: Some(&mut Echo),
            score: Some(&SampleVariance),
            seed: 0,
        })
        .unwrap();
        // The top 10 frames (steps 90..99) reach η = 9.0² / 2.
        assert!((gate.eta() - 81.0 / 2.0).abs() < 1e-3, "eta {}", gate.eta());
        // Per command: command 1 holds the top half of the frames.
        let mut split = held.clone();
        let mut e = split.episodes()[0].clone();
        for f in &mut e.frames {
            f.observation.command = u8::from(f.step >= 50);
        }
        split = Dataset::from_episodes([e]).unwrap();
        let mut per = Uail::new(UailConfig {
            eta: 0.0,
            window: 1,
        })
        .unwrap()
        .with_target_rate(0.1, HeldOut::Given(split.clone()))
        .unwrap()
        .per_command(true);
        per.prepare_round(RoundContext {
            round: 0,
            dataset: &split,
            policy: &mut policy,
            estimator: Some(&mut Echo),
            score: Some(&SampleVariance),
            seed: 0,
        })
        .unwrap();
        // Command 0: steps 0..49, top 5 from step 45; command 1: top 5 from step 95.
        assert!(
            (per.eta_for(0) - 4.5f64.powi(2) / 2.0).abs() < 1e-3,
            "{}",
            per.eta_for(0)
        );
        assert!(
            (per.eta_for(1) - 9.5f64.powi(2) / 2.0).abs() < 1e-3,
            "{}",
            per.eta_for(1)
        );
        assert_eq!(per.eta_for(7), per.eta());
        // Without an estimator the derivation is impossible.
        let err = gate
            .prepare_round(RoundContext {
                round: 1,
                dataset: &held,
                policy: &mut policy,
                estimator: None,
                score: None,
                seed: 0,
            })
            .unwrap_err();
        assert!(matches!(err, Error::MissingUncertainty { .. }));
        assert!(matches!(
            Uail::new(UailConfig::default())
                .unwrap()
                .with_target_rate(1.5, HeldOut::Training),
            Err(Error::InvalidParameter {
                name: "target_rate",
                ..
            })
        ));
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let err = Uail::new(UailConfig {
            eta: -1.0,
            window: 5,
        })
        .unwrap_err();
        assert!(matches!(err, Error::InvalidParameter { name: "eta", .. }));
        let err = Uail::new(UailConfig {
            eta: 1.0,
            window: 0,
        })
        .unwrap_err();
        assert!(matches!(
            err,
            Error::InvalidParameter { name: "window", .. }
        ));
    }
}
