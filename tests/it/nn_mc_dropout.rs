//! MC-Dropout is really on at inference, and reproducible from its seed.

use uail::env::Observation;
use uail::policy::network::{ActionConfig, ActionMode, InputShape, NetworkConfig, NetworkPolicy};
use uail::policy::Policy;
use uail::rng::rng_from_seed;
use uail::uncertainty::{
    McDropout, SampleVariance, Samples, UncertaintyEstimator, UncertaintyScore,
};

fn network(p: f64) -> NetworkPolicy {
    let shape = InputShape {
        features: 16,
        image: None,
        actions: 2,
    };
    NetworkPolicy::init(NetworkConfig::default(), shape, ActionConfig::default(), 42)
        .unwrap()
        .with_dropout(p, 0.0)
        .unwrap()
}

fn observations() -> Vec<Observation> {
    (0..8)
        .map(|i| Observation {
            features: (0..16).map(|j| ((i * 5 + j) as f32 * 0.37).sin()).collect(),
            image: None,
            command: (i % 4) as u8,
        })
        .collect()
}

fn distinct(s: &Samples) -> usize {
    let rows: std::collections::HashSet<Vec<u32>> = (0..s.len())
        .map(|n| s.row(n).iter().map(|v| v.to_bits()).collect())
        .collect();
    rows.len()
}

#[test]
fn samples_differ_with_dropout_and_collapse_without() {
    let obs = observations();
    let mut on = McDropout::new(network(0.5), 20).unwrap();
    let mut off = McDropout::new(network(0.0), 20).unwrap();
    let mut deterministic = network(0.5)
        .with_action(ActionConfig {
            mode: ActionMode::Deterministic,
            ..ActionConfig::default()
        })
        .unwrap();
    let mut rng = rng_from_seed(1);
    for o in &obs {
        let s = on.sample(o, &mut rng).unwrap();
        assert_eq!(distinct(&s), 20, "p = 0.5 must give 20 different samples");
        let s0 = off.sample(o, &mut rng).unwrap();
        assert_eq!(distinct(&s0), 1, "p = 0 must collapse to one value");
        // ... and that value is the deterministic pass.
        let d = deterministic.act(o).unwrap();
        for (a, b) in s0.row(0).iter().zip(&d) {
            assert!((a.clamp(-1.0, 1.0) - b).abs() < 1e-6);
        }
    }
}

#[test]
fn spread_grows_with_the_rate() {
    let obs = observations();
    let spread = |p: f64| {
        let mut e = McDropout::new(network(p), 20).unwrap();
        let mut rng = rng_from_seed(5);
        // Averaged over observations and 20 repeats to tame the sampling noise.
        let mut total = 0.0;
        for _ in 0..20 {
            for s in e.sample_batch(&obs, &mut rng).unwrap() {
                total += SampleVariance.score(&s, None).unwrap();
            }
        }
        total
    };
    let spreads: Vec<f64> = [0.0, 0.1, 0.3, 0.5].into_iter().map(spread).collect();
    assert_eq!(spreads[0], 0.0);
    for w in spreads.windows(2) {
        assert!(w[1] > w[0], "spread must grow with p: {spreads:?}");
    }
}

#[test]
fn same_seed_same_samples_on_many_threads() {
    let obs = observations();
    let reference = {
        let mut e = McDropout::new(network(0.5), 20).unwrap();
        e.sample_batch(&obs, &mut rng_from_seed(99)).unwrap()
    };
    let other_seed = McDropout::new(network(0.5), 20)
        .unwrap()
        .sample_batch(&obs, &mut rng_from_seed(100))
        .unwrap();
    assert_ne!(reference, other_seed);
    let estimator = McDropout::new(network(0.5), 20).unwrap();
    let results: Vec<Vec<Samples>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..4)
            .map(|_| {
                // Each thread: its own clone of the network, its own generator.
                let mut e = estimator.clone();
                let obs = obs.clone();
                scope.spawn(move || {
                    let mut out = Vec::new();
                    for _ in 0..25 {
                        out = e.sample_batch(&obs, &mut rng_from_seed(99)).unwrap();
                    }
                    out
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for r in results {
        assert_eq!(r, reference);
    }
}

#[test]
fn mode_and_mean_actions_are_seeded() {
    let obs = observations();
    for mode in [ActionMode::Mode, ActionMode::Mean] {
        let mut p = network(0.5)
            .with_action(ActionConfig {
                mode,
                ..ActionConfig::default()
            })
            .unwrap();
        p.reset(3);
        let a = p.act_batch(&obs).unwrap();
        p.reset(3);
        assert_eq!(p.act_batch(&obs).unwrap(), a);
        assert!(a.iter().flatten().all(|v| (-1.0..=1.0).contains(v)));
    }
}

#[test]
fn bad_observations_are_errors() {
    let mut e = McDropout::new(network(0.5), 20).unwrap();
    let mut rng = rng_from_seed(0);
    let short = Observation::from_features(vec![0.0; 3]);
    assert!(e.sample(&short, &mut rng).is_err());
    let mut nan = Observation::from_features(vec![0.0; 16]);
    nan.features[4] = f32::NAN;
    assert!(e.sample(&nan, &mut rng).is_err());
    let mut command = Observation::from_features(vec![0.0; 16]);
    command.command = 4;
    let err = e.sample(&command, &mut rng).unwrap_err();
    assert!(err.to_string().contains("command"), "{err}");
    assert!(McDropout::new(network(0.5), 0).is_err());
}
