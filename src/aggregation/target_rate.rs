//! Target-rate calibration any threshold gate can use: "the expert should
//! drive about this share of frames" → a threshold, each round.
//!
//! Scores differ by orders of magnitude across estimators and scores (η from
//! about 1e-3 for a bootstrap's variance to tens for the paper's `U` on a
//! network), so a fixed η rarely transfers; a rate does. [`TargetRate`]
//! scores the [`HeldOut`] frames with the round's estimator as the gate
//! would see them online and picks the [`quantile_threshold`] — overall, and
//! optionally per high-level command. [`Uail`](super::Uail) and
//! [`ThriftyDagger`](super::ThriftyDagger) use it; so can a gate of yours:
//!
//! ```
//! use uail::aggregation::{
//!     AggregationPolicy, Controller, Decision, GateInput, HeldOut, RoundContext, TargetRate,
//!     Thresholds,
//! };
//! use uail::rng::UailRng;
//!
//! /// Hands over when the per-frame score reaches a threshold derived from a rate.
//! struct RateGate {
//!     calibration: TargetRate,
//!     thresholds: Thresholds,
//! }
//!
//! impl AggregationPolicy for RateGate {
//!     fn name(&self) -> &str { "rate-gate" }
//!     fn uses_uncertainty(&self) -> bool { true }
//!     fn prepare_round(&mut self, mut context: RoundContext<'_>) -> uail::Result<()> {
//!         self.thresholds = self.calibration.calibrate_windowed(&mut context, 1, "rate-gate")?;
//!         Ok(())
//!     }
//!     fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> uail::Result<Decision> {
//!         let u = input.require_uncertainty("rate-gate")?.score;
//!         let eta = self.thresholds.for_command(input.observation.command);
//!         Ok(Decision::new(if u >= eta { Controller::Expert } else { Controller::Agent }))
//!     }
//! }
//!
//! let gate = RateGate {
//!     calibration: TargetRate::new(0.1, HeldOut::Training)?.per_command(true),
//!     thresholds: Thresholds::fixed(f64::INFINITY),
//! };
//! assert_eq!(gate.calibration.rate(), 0.1);
//! # Ok::<(), uail::Error>(())
//! ```

use std::collections::BTreeMap;

use super::{quantile_threshold, windowed_scores, HeldOut, RoundContext};
use crate::dataset::Dataset;
use crate::env::Observation;
use crate::error::check_probability;
use crate::rng::rng_from_seed;
use crate::samples::Samples;
use crate::{Error, Result};

/// A target expert-control rate and the data it is measured on.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetRate {
    rate: f64,
    held_out: HeldOut,
    per_command: bool,
}

/// The thresholds one calibration produced: an overall one and, when asked
/// for, one per high-level command seen in the held-out data.
#[derive(Debug, Clone, PartialEq)]
pub struct Thresholds {
    overall: f64,
    by_command: BTreeMap<u8, f64>,
}

impl Thresholds {
    /// One threshold for every command.
    pub fn fixed(eta: f64) -> Self {
        Thresholds {
            overall: eta,
            by_command: BTreeMap::new(),
        }
    }

    /// The overall threshold.
    pub fn overall(&self) -> f64 {
        self.overall
    }

    /// The threshold for frames with `command` (the overall one for commands
    /// without their own).
    pub fn for_command(&self, command: u8) -> f64 {
        self.by_command
            .get(&command)
            .copied()
            .unwrap_or(self.overall)
    }

    /// The per-command thresholds (empty unless calibrated per command).
    pub fn by_command(&self) -> &BTreeMap<u8, f64> {
        &self.by_command
    }
}

impl TargetRate {
    /// The expert should drive about `rate` (in [0, 1]) of the frames of `held_out`.
    pub fn new(rate: f64, held_out: HeldOut) -> Result<Self> {
        check_probability("target_rate", rate)?;
        Ok(TargetRate {
            rate,
            held_out,
            per_command: false,
        })
    }

    /// Also derive one threshold per high-level command (the paper observes
    /// that the score's distribution differs between commands).
    pub fn per_command(mut self, on: bool) -> Self {
        self.per_command = on;
        self
    }

    /// The same rate measured on `held_out`.
    pub fn with_held_out(mut self, held_out: HeldOut) -> Self {
        self.held_out = held_out;
        self
    }

    /// The target rate.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// Where the rate is measured.
    pub fn held_out(&self) -> &HeldOut {
        &self.held_out
    }

    /// Whether thresholds are derived per command.
    pub fn is_per_command(&self) -> bool {
        self.per_command
    }

    /// The threshold over `values` that about [`rate`](Self::rate) of them
    /// reach ([`quantile_threshold`]; `None` for no values) — for values
    /// gathered online, without a dataset (ThriftyDAgger's re-tuning).
    pub fn threshold_of(&self, values: &[f64]) -> Result<Option<f64>> {
        quantile_threshold(values, self.rate)
    }

    /// Thresholds from precomputed per-frame `values` of `data`, one per
    /// frame in [`Dataset::frames`] order. `what` names the calibration in
    /// the error an empty `data` gives.
    pub fn thresholds(
        &self,
        data: &Dataset,
        values: &[f64],
        what: &'static str,
    ) -> Result<Thresholds> {
        if values.len() != data.len() {
            return Err(Error::DimensionMismatch {
                what: format!("{what}: one calibration value per held-out frame"),
                expected: data.len(),
                got: values.len(),
            });
        }
        let Some(overall) = quantile_threshold(values, self.rate)? else {
            return Err(Error::EmptyDataset { what });
        };
        let mut by_command = BTreeMap::new();
        if self.per_command {
            let mut grouped: BTreeMap<u8, Vec<f64>> = BTreeMap::new();
            for (frame, value) in data.frames().zip(values) {
                grouped
                    .entry(frame.observation.command)
                    .or_default()
                    .push(*value);
            }
            for (command, group) in grouped {
                if let Some(eta) = quantile_threshold(&group, self.rate)? {
                    by_command.insert(command, eta);
                }
            }
        }
        Ok(Thresholds {
            overall,
            by_command,
        })
    }

    /// UAIL's calibration: the round's score summed over a window of
    /// `window` frames ([`windowed_scores`]; `1` is the per-frame score) on
    /// the held-out frames. `gate` names the caller in errors.
    pub fn calibrate_windowed(
        &self,
        context: &mut RoundContext<'_>,
        window: usize,
        gate: &str,
    ) -> Result<Thresholds> {
        let seed = context.seed;
        let data = self.held_out.pick(context.dataset);
        let (estimator, score) = context.require_uncertainty(gate)?;
        let scores = windowed_scores(data, estimator, score, window, &mut rng_from_seed(seed))?;
        self.thresholds(data, &scores, "target-rate calibration (held-out data)")
    }

    /// Calibration on any per-frame function of the estimator's samples
    /// (ThriftyDAgger's novelty, an ensemble's disagreement). The round's
    /// estimator is required; its score is not.
    pub fn calibrate_samples(
        &self,
        context: &mut RoundContext<'_>,
        per_frame: impl Fn(&Samples) -> Result<f64>,
        gate: &str,
    ) -> Result<Thresholds> {
        let seed = context.seed;
        let data = self.held_out.pick(context.dataset);
        let Some(estimator) = context.estimator.as_deref_mut() else {
            return Err(Error::MissingUncertainty { gate: gate.into() });
        };
        let observations: Vec<Observation> = data.frames().map(|f| f.observation.clone()).collect();
        let values = estimator
            .sample_batch(&observations, &mut rng_from_seed(seed))?
            .iter()
            .map(per_frame)
            .collect::<Result<Vec<f64>>>()?;
        self.thresholds(data, &values, "target-rate calibration (held-out data)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Episode, Frame};
    use crate::rng::UailRng;
    use crate::uncertainty::{SampleVariance, UncertaintyEstimator};

    /// Samples {0, x}: variance x² / 2.
    struct Echo;
    impl UncertaintyEstimator for Echo {
        fn num_samples(&self) -> usize {
            2
        }
        fn sample(&mut self, o: &Observation, _: &mut UailRng) -> Result<Samples> {
            Samples::new(1, vec![0.0, o.features[0]])
        }
    }

    fn data() -> Dataset {
        let mut e = Episode::new(0);
        for step in 0..100 {
            let mut observation = Observation::from_features(vec![step as f32 / 10.0]);
            observation.command = u8::from(step >= 50);
            e.push(Frame::expert(observation, vec![0.0], step));
        }
        Dataset::from_episodes([e]).unwrap()
    }

    #[test]
    fn windowed_and_sample_calibrations_hit_the_rate_per_command() {
        let data = data();
        let mut policy = crate::policy::ZeroPolicy(1);
        let mut context = RoundContext {
            round: 0,
            dataset: &data,
            policy: &mut policy,
            estimator: Some(&mut Echo),
            score: Some(&SampleVariance),
            seed: 0,
        };
        let rate = TargetRate::new(0.1, HeldOut::Training)
            .unwrap()
            .per_command(true);
        let t = rate.calibrate_windowed(&mut context, 1, "test").unwrap();
        assert!((t.overall() - 81.0 / 2.0).abs() < 1e-3, "{t:?}");
        assert!((t.for_command(0) - 4.5f64.powi(2) / 2.0).abs() < 1e-3);
        assert!((t.for_command(1) - 9.5f64.powi(2) / 2.0).abs() < 1e-3);
        assert_eq!(t.for_command(9), t.overall());
        // The same thresholds from the samples directly (the spread x).
        let s = rate
            .calibrate_samples(&mut context, |s| Ok(f64::from(s.row(1)[0])), "test")
            .unwrap();
        assert!((s.overall() - 9.0).abs() < 1e-6, "{s:?}");
        // Reborrowed, the same context calibrates a second time.
        let again = rate
            .calibrate_windowed(&mut context.reborrow(), 1, "test")
            .unwrap();
        assert_eq!(again, t);
    }

    #[test]
    fn missing_parts_and_bad_input_are_errors() {
        let data = data();
        let mut policy = crate::policy::ZeroPolicy(1);
        let mut context = RoundContext {
            round: 0,
            dataset: &data,
            policy: &mut policy,
            estimator: None,
            score: None,
            seed: 0,
        };
        let rate = TargetRate::new(0.1, HeldOut::Training).unwrap();
        assert!(matches!(
            rate.calibrate_windowed(&mut context, 1, "mine"),
            Err(Error::MissingUncertainty { gate }) if gate == "mine"
        ));
        assert!(matches!(
            rate.thresholds(&data, &[1.0], "x"),
            Err(Error::DimensionMismatch { .. })
        ));
        assert!(matches!(
            rate.thresholds(&Dataset::new(), &[], "empty"),
            Err(Error::EmptyDataset { what: "empty" })
        ));
        assert!(TargetRate::new(f64::NAN, HeldOut::Training).is_err());
        assert!(TargetRate::new(1.5, HeldOut::Training).is_err());
    }
}
