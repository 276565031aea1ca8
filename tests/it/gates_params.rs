//! Bad parameters are errors naming the field, never panics — at
//! construction and inside a run.

use std::sync::Arc;

use proptest::prelude::*;
use uail::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, BetaSchedule, Budget, Dagger, Dart,
    EnsembleDagger, EnsembleDaggerConfig, GaussianNoise, HeldOut, HgDagger, HgDaggerConfig,
    LazyDagger, LazyDaggerConfig, SafeDagger, SafeDaggerConfig, ThriftyDagger, ThriftyDaggerConfig,
    Uail, UailConfig,
};
use uail::dataset::Dataset;
use uail::policy::LinearLearner;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::testing::strategies::{invalid_probabilities, invalid_thresholds, probabilities};
use uail::Error;

fn field<T: std::fmt::Debug>(r: uail::Result<T>) -> &'static str {
    match r {
        Err(Error::InvalidParameter { name, .. }) => name,
        other => panic!("expected an invalid parameter, got {other:?}"),
    }
}

proptest! {
    #[test]
    fn beta_outside_the_unit_interval_is_refused(beta in invalid_probabilities()) {
        prop_assert_eq!(field(Dagger::new(BetaSchedule::Constant(beta))), "beta");
        prop_assert_eq!(field(Dagger::stochastic_mixing(beta)), "agent_share");
        prop_assert_eq!(field(Uail::new(UailConfig::default()).unwrap().with_target_rate(beta, HeldOut::Training)), "target_rate");
        prop_assert_eq!(field(ThriftyDagger::new(ThriftyDaggerConfig { target_rate: beta, ..Default::default() })), "target_rate");
        prop_assert_eq!(field(SafeDagger::new(SafeDaggerConfig { threshold: beta, ..Default::default() })), "threshold");
    }

    #[test]
    fn valid_beta_is_accepted(beta in probabilities()) {
        prop_assert_eq!(Dagger::new(BetaSchedule::Constant(beta)).unwrap().beta(), beta);
    }

    #[test]
    fn negative_thresholds_are_refused(t in invalid_thresholds()) {
        prop_assert_eq!(field(Uail::new(UailConfig { eta: t, window: 5 })), "eta");
        prop_assert_eq!(field(SafeDagger::new(SafeDaggerConfig { tau: t, ..Default::default() })), "tau");
        prop_assert_eq!(field(EnsembleDagger::new(EnsembleDaggerConfig { tau: t, ..Default::default() })), "tau");
        prop_assert_eq!(field(EnsembleDagger::new(EnsembleDaggerConfig { chi: t, ..Default::default() })), "chi");
        prop_assert_eq!(field(HgDagger::new(HgDaggerConfig { takeover_margin: t, ..Default::default() })), "takeover_margin");
        prop_assert_eq!(field(LazyDagger::new(LazyDaggerConfig { tau_sup: t, ..Default::default() })), "tau_sup");
        prop_assert_eq!(field(Dart::gaussian(GaussianNoise { scale: t, ..Default::default() }, HeldOut::Training)), "scale");
    }
}

#[test]
fn window_zero_is_refused() {
    assert_eq!(
        field(Uail::new(UailConfig {
            eta: 1.0,
            window: 0
        })),
        "window"
    );
}

fn run<G: AggregationPolicy>(gate: G) -> uail::Result<()> {
    let mut a = Aggregator::new(
        PointLane::new(PointLaneConfig::default())?,
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    );
    let mut d = a.demonstrations(Budget::frames(100), 0)?;
    let cfg = AggregationConfig {
        rounds: 3,
        budget: Budget::frames(100),
        ..AggregationConfig::default()
    };
    a.run(&mut d, &cfg).map(|_| ())
}

#[test]
fn a_schedule_leaving_the_unit_interval_fails_the_run_at_that_round() {
    let schedule = BetaSchedule::Custom(Arc::new(|round| 1.0 - 0.6 * round as f64));
    let err = run(Dagger::new(schedule).unwrap()).unwrap_err();
    assert!(
        matches!(err, Error::InvalidParameter { name: "beta", .. }),
        "{err}"
    );
}

#[test]
fn empty_calibration_data_is_an_error_naming_it() {
    let empty = || HeldOut::Given(Dataset::new());
    let err = run(SafeDagger::new(SafeDaggerConfig::default())
        .unwrap()
        .with_held_out(empty()))
    .unwrap_err();
    assert!(
        matches!(err, Error::EmptyDataset { what } if what.contains("SafeDagger")),
        "{err}"
    );
    let err = run(LazyDagger::new(LazyDaggerConfig::default())
        .unwrap()
        .with_held_out(empty()))
    .unwrap_err();
    assert!(
        matches!(err, Error::EmptyDataset { what } if what.contains("LazyDagger")),
        "{err}"
    );
    let err = run(Dart::gaussian(GaussianNoise::default(), empty()).unwrap()).unwrap_err();
    assert!(
        matches!(err, Error::EmptyDataset { what } if what.contains("Dart")),
        "{err}"
    );
}

#[test]
fn uncertainty_gates_without_an_estimator_are_refused() {
    for gate in [
        Box::new(Uail::new(UailConfig::default()).unwrap()) as Box<dyn AggregationPolicy>,
        Box::new(EnsembleDagger::new(EnsembleDaggerConfig::default()).unwrap()),
        Box::new(ThriftyDagger::new(ThriftyDaggerConfig::default()).unwrap()),
    ] {
        let err = run(gate).unwrap_err();
        assert!(matches!(err, Error::MissingUncertainty { .. }), "{err}");
    }
}
