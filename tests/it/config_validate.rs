//! Every config's `validate` takes any value — 0, huge, negative, non-finite
//! — without panicking: it answers Ok or an error naming the field.

use proptest::prelude::*;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

/// The paths of every number inside a JSON value.
fn numeric_leaves(value: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match value {
        Value::Number(_) => out.push(path.clone()),
        Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                path.push(i.to_string());
                numeric_leaves(item, path, out);
                path.pop();
            }
        }
        Value::Object(map) => {
            for (k, v) in map {
                path.push(k.clone());
                numeric_leaves(v, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn leaf<'a>(value: &'a mut Value, path: &[String]) -> &'a mut Value {
    path.iter().fold(value, |v, key| match v {
        Value::Array(items) => &mut items[key.parse::<usize>().unwrap()],
        Value::Object(map) => map.get_mut(key).unwrap(),
        _ => unreachable!(),
    })
}

fn hostile_number() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::from(0)),
        Just(Value::from(1)),
        Just(Value::from(-1)),
        Just(Value::from(u64::MAX)),
        Just(Value::from(i64::MIN)),
        Just(Value::from(usize::MAX as u64 / 2)),
        Just(Value::from(1e300)),
        Just(Value::from(-1e300)),
        Just(Value::from(f64::MIN_POSITIVE)),
        Just(Value::from(1.0 + f64::EPSILON)),
        any::<f64>()
            .prop_filter("finite", |v| v.is_finite())
            .prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
    ]
}

/// Mutates up to three numbers of `sample` and validates whatever still
/// deserialises.
fn check<T: Serialize + DeserializeOwned>(
    sample: &T,
    validate: impl Fn(&T) -> bool,
    choices: &[(usize, Value)],
) {
    let base = serde_json::to_value(sample).unwrap();
    let mut leaves = Vec::new();
    numeric_leaves(&base, &mut Vec::new(), &mut leaves);
    if leaves.is_empty() {
        return;
    }
    let mut value = base.clone();
    for (i, replacement) in choices {
        *leaf(&mut value, &leaves[i % leaves.len()]) = replacement.clone();
    }
    if let Ok(config) = serde_json::from_value::<T>(value) {
        let _ = validate(&config);
    }
}

macro_rules! configs {
    ($choices:expr; $($sample:expr),+ $(,)?) => {
        $( check(&$sample, |c| c.validate().is_ok(), $choices); )+
    };
}

fn all(choices: &[(usize, Value)]) {
    use uail::aggregation::*;
    use uail::drive::*;
    use uail::policy::network::*;
    use uail::uncertainty::*;
    configs!(choices;
        UailConfig { eta: 0.01, window: 5 },
        SafeDaggerConfig::default(),
        LazyDaggerConfig::default(),
        HgDaggerConfig::default(),
        EnsembleDaggerConfig::default(),
        ThriftyDaggerConfig::default(),
        AggregationConfig::default(),
        HeadingNoise::default(),
        Budget::labels(100, 1000),
        NetworkLearnerConfig::default(),
        NetworkConfig::default(),
        ActionConfig::default(),
        TreeConfig::default(),
        PaperScoreConfig::default(),
        Binning::default(),
        DriveConfig::default(),
        ExpertConfig::default(),
        uail::drive::infraction::InfractionThresholds::default(),
        uail::drive::vehicle::VehicleParams::default(),
        uail::drive::bench::ThroughputConfig::default(),
        uail::drive::benchmark::SuiteConfig::default(),
        uail::uncertainty::bench::LatencyConfig::default(),
        uail::tasks::PointLaneConfig::default(),
        uail::reproduce::ReproduceConfig::quick(),
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn validate_never_panics(choices in proptest::collection::vec((any::<usize>(), hostile_number()), 1..4)) {
        all(&choices);
    }
}

#[test]
fn non_finite_floats_are_refused_by_name() {
    use uail::aggregation::{Uail, UailConfig};
    use uail::policy::network::{NetworkConfig, NetworkLearnerConfig};
    use uail::reproduce::ReproduceConfig;
    // η = +∞ is a valid threshold (uncertainty never hands over); NaN is not.
    let err = Uail::new(UailConfig {
        eta: f64::NAN,
        window: 5,
    })
    .unwrap_err();
    assert!(err.to_string().contains("eta"), "{err}");
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let net = NetworkConfig {
            dropout_fc: bad,
            ..NetworkConfig::default()
        };
        assert!(net
            .validate()
            .unwrap_err()
            .to_string()
            .contains("dropout_fc"));
        let mut learner = NetworkLearnerConfig::default();
        learner.network.dropout_conv = bad;
        assert!(learner.validate().is_err());
        let mut repro = ReproduceConfig::quick();
        repro.starter_fraction = bad;
        assert!(repro
            .validate()
            .unwrap_err()
            .to_string()
            .contains("starter_fraction"));
        repro = ReproduceConfig::quick();
        repro.uail_target_rate = bad;
        assert!(repro
            .validate()
            .unwrap_err()
            .to_string()
            .contains("uail_target_rate"));
    }
}

#[test]
fn huge_sizes_are_refused_by_name() {
    use uail::policy::network::NetworkConfig;
    use uail::reproduce::ReproduceConfig;
    let mut repro = ReproduceConfig::quick();
    repro.passive_frames = usize::MAX;
    let err = repro.validate().unwrap_err().to_string();
    assert!(err.contains("passive_frames"), "{err}");
    let mut repro = ReproduceConfig::quick();
    repro.training.network.hidden = vec![1 << 40];
    let err = repro.validate().unwrap_err().to_string();
    assert!(err.contains("hidden"), "{err}");
    let net = NetworkConfig {
        hidden: vec![8; 10_000],
        ..NetworkConfig::default()
    };
    assert!(net.validate().unwrap_err().to_string().contains("hidden"));
}
