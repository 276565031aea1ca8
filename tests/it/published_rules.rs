//! Issue 17: the gates and the score as published. One test per item, each
//! written against the public API so that it also runs on the code before the
//! fix (where it fails). Items 2 (the reproduction's ensembles) and 4
//! (HG-DAgger's learned threshold) need new API; their tests live beside the
//! code (`src/reproduce/protocol.rs`, `src/aggregation/hg_dagger.rs`).

use uail::aggregation::{
    AggregationPolicy, Controller, Dart, Decision, FrameUncertainty, GateInput, GaussianNoise,
    HeldOut, LazyDagger, LazyDaggerConfig, RoundContext, ThriftyDagger, ThriftyDaggerConfig,
};
use uail::dataset::{Dataset, Episode, Frame};
use uail::env::Observation;
use uail::policy::ZeroPolicy;
use uail::rng::{rng_from_seed, UailRng};
use uail::uncertainty::{
    Binning, PaperScore, SampleVariance, Samples, UncertaintyEstimator, UncertaintyScore,
};

fn dataset(rows: impl IntoIterator<Item = (Vec<f32>, Vec<f32>)>) -> Dataset {
    let mut e = Episode::new(0);
    for (step, (features, label)) in rows.into_iter().enumerate() {
        e.push(Frame::expert(
            Observation::from_features(features),
            label,
            step,
        ));
    }
    Dataset::from_episodes([e]).unwrap()
}

fn prepare(gate: &mut dyn AggregationPolicy, data: &Dataset, dim: usize) {
    let mut policy = ZeroPolicy(dim);
    gate.prepare_round(RoundContext {
        round: 0,
        dataset: data,
        policy: &mut policy,
        estimator: None,
        score: None,
        seed: 0,
    })
    .unwrap();
}

fn decide(
    gate: &mut dyn AggregationPolicy,
    features: Vec<f32>,
    agent: &[f32],
    expert: &[f32],
    samples: Option<&Samples>,
    rng: &mut UailRng,
) -> Decision {
    let obs = Observation::from_features(features);
    let input = GateInput {
        round: 0,
        episode_step: 0,
        observation: &obs,
        agent_action: agent,
        expert_action: expert,
        uncertainty: samples.map(|samples| FrameUncertainty {
            samples,
            score: 0.0,
        }),
        previous: None,
    };
    gate.decide(&input, rng).unwrap()
}

/// Item 1: DART's noise is the *uncentred* second moment
/// `E[(π(s) − π*(s))(π(s) − π*(s))ᵀ]` of the learner's errors, so a learner
/// with a constant bias gets noise of its bias' size (the centred covariance
/// of constant errors is zero).
#[test]
fn dart_noise_is_the_second_moment_of_a_biased_learners_errors() {
    let data = dataset((0..50).map(|i| (vec![i as f32], vec![0.2, -0.1])));
    let mut gate = Dart::gaussian(GaussianNoise::default(), HeldOut::Training).unwrap();
    prepare(&mut gate, &data, 2);
    let cov = gate.covariance().unwrap();
    let (a, b) = (f64::from(0.2f32), f64::from(-0.1f32));
    let want = [[a * a, a * b], [a * b, b * b]];
    for i in 0..2 {
        for j in 0..2 {
            assert!(
                (cov[i][j] - want[i][j]).abs() < 1e-12,
                "Σ[{i}][{j}] = {} (want {}), Σ = {cov:?}",
                cov[i][j],
                want[i][j]
            );
        }
    }
}

/// Item 3: samples outside [-1, 1] are clamped before binning, so the mode's
/// value (the mean of the mode bin's samples) lies inside the mode bin and
/// inside [-1, 1], on the general path (`Binning::histogram`) and on the dense
/// path (`PaperScore`, 20 samples), and every term equals the clamped samples'.
#[test]
fn out_of_range_samples_keep_the_mode_inside_its_bin() {
    let b = Binning::default();
    let score = PaperScore::default();
    let cases: [Vec<f32>; 3] = [
        // The mode bin 39 holds 7.0, 0.96 and 0.97 (1.0, 0.96, 0.97 clamped).
        [vec![7.0, 0.96, 0.97], vec![0.0; 2]].concat(),
        [vec![-40.0; 3], vec![-0.99]].concat(),
        vec![1.5, 2.0, 100.0, 0.0],
    ];
    for raw in cases {
        let clamped: Vec<f32> = raw.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        let h = b.histogram(raw.iter().copied());
        let (bin, c) = (h.mode().bin, h.mode_value());
        let lower = -1.0 + 0.05 * bin as f64;
        assert!(
            c >= lower - 1e-7 && c <= lower + 0.05 + 1e-7,
            "c* = {c} outside its bin {bin} [{lower}, {}) for {raw:?}",
            lower + 0.05
        );
        assert!((-1.0..=1.0).contains(&c), "c* = {c} for {raw:?}");
        // The dense path (at most 64 samples) and the mode action agree.
        let n = 20;
        let many: Vec<f32> = raw.iter().copied().cycle().take(n * raw.len()).collect();
        let many_clamped: Vec<f32> = clamped
            .iter()
            .copied()
            .cycle()
            .take(n * raw.len())
            .collect();
        for (values, reference) in [(&raw, &clamped), (&many, &many_clamped)] {
            let s = Samples::new(1, values.clone()).unwrap();
            let r = Samples::new(1, reference.clone()).unwrap();
            let t = score.terms(&s, Some(&s)).unwrap()[0];
            assert!(
                (-1.0..=1.0).contains(&t.mode),
                "dense c* {} for {values:?}",
                t.mode
            );
            assert_eq!(t, score.terms(&r, Some(&r)).unwrap()[0], "{values:?}");
            assert_eq!(
                score.score(&s, None).unwrap(),
                score.score(&r, None).unwrap()
            );
            assert_eq!(score.mode_action(&s), score.mode_action(&r));
        }
    }
}

/// Item 8: a decimal bin edge written as an `f32` (e.g. `0.15_f32`, which is
/// below 0.15 as a real number) opens its bin, on the general and the dense
/// path; one `f32` step below it stays in the bin below. Before the fix 16 of
/// the 41 edges landed one bin low.
#[test]
fn decimal_edges_stored_as_f32_open_their_bin() {
    let b = Binning::default();
    let bins = b.num_bins();
    let score = PaperScore::default();
    let mut wrong = Vec::new();
    for k in 0..=bins {
        let text = format!("{:.2}", -1.0 + 0.05 * k as f64);
        let v: f32 = text.parse().unwrap();
        let want = k.min(bins - 1);
        let general = b.histogram([v]).bins[0].bin;
        if b.bin(f64::from(v)) != want || general != want {
            wrong.push(text.clone());
        }
        if (1..bins).contains(&k) {
            // The edge and the f32 just below it fall in neighbouring bins,
            // so two samples give H = ln 2 (dense path) and SD = half their gap.
            let below = f32::from_bits(if v > 0.0 {
                v.to_bits() - 1
            } else if v < 0.0 {
                v.to_bits() + 1
            } else {
                (-f32::MIN_POSITIVE).to_bits()
            });
            let t = score
                .terms(&Samples::new(1, vec![v, below]).unwrap(), None)
                .unwrap()[0];
            if t.h != std::f64::consts::LN_2 || b.histogram([below]).bins[0].bin != k - 1 {
                wrong.push(format!("{text} (dense / below)"));
            }
        }
    }
    assert!(wrong.is_empty(), "edges binned low: {wrong:?}");
}

/// Item 5: LazyDAgger injects noise into the executed expert action by
/// default, `N(a*, noise · act_limit · I)` — `noise` scales a covariance, as
/// in the reference code (`cov = noise * act_limit * np.eye(act_dim)`).
#[test]
fn lazy_dagger_noise_is_on_by_default_and_scales_a_covariance() {
    let default = LazyDaggerConfig::default();
    assert!(default.noise > 0.0, "noise is off by default");
    // Every frame unsafe for the zero policy: the expert takes over at once.
    let data = dataset((0..40).map(|i| (vec![i as f32 / 40.0], vec![0.9])));
    for noise in [default.noise, 0.04] {
        let mut gate = LazyDagger::new(LazyDaggerConfig {
            noise,
            ..LazyDaggerConfig::default()
        })
        .unwrap();
        prepare(&mut gate, &data, 1);
        gate.begin_episode(0);
        let mut rng = rng_from_seed(3);
        let n = 4_000;
        let mut sum_sq = 0.0;
        for _ in 0..n {
            // Agent far from the expert: the expert keeps control.
            let d = decide(&mut gate, vec![0.5], &[0.9], &[0.0], None, &mut rng);
            assert_eq!((d.controller, d.label), (Controller::Expert, true));
            let executed = d.perturbation.expect("noise on the expert's action")[0];
            sum_sq += f64::from(executed).powi(2);
        }
        let variance = sum_sq / n as f64;
        assert!(
            (variance - noise).abs() < 0.1 * noise,
            "noise {noise}: executed variance {variance}, want {noise} (act_limit 1)"
        );
    }
}

/// Item 5: a discrepancy exactly on LazyDAgger's bound `τ_sup · Σ range²` is
/// unsafe, as in the reference code (safe ⇔ `‖a − π(s)‖² < bound`).
#[test]
fn lazy_dagger_counts_a_discrepancy_on_the_bound_as_unsafe() {
    // τ_sup = 1/16, range 2: bound 0.25 = 0.5², exactly the zero policy's
    // discrepancy on the frames labelled 0.5 (feature 1).
    let data = dataset((0..40).map(|i| {
        let on = i % 2 == 0;
        (
            vec![f32::from(u8::from(on))],
            vec![if on { 0.5 } else { 0.0 }],
        )
    }));
    let mut gate = LazyDagger::new(LazyDaggerConfig {
        tau_sup: 1.0 / 16.0,
        noise: 0.0,
        ..LazyDaggerConfig::default()
    })
    .unwrap();
    prepare(&mut gate, &data, 1);
    gate.begin_episode(0);
    let mut rng = rng_from_seed(0);
    let d = decide(&mut gate, vec![1.0], &[0.0], &[0.5], None, &mut rng);
    assert_eq!(d.controller, Controller::Expert, "the bound is unsafe");
}

/// Item 6 (LazyDAgger): the frame on which control returns is still driven
/// by the expert, clean (no noise), and labelled, as in the reference code;
/// the agent drives from the next frame.
#[test]
fn lazy_dagger_switch_back_frame_is_the_experts_and_labelled() {
    // Label x, feature |x|: unsafe for |x| >= 0.18, back below |x| < 0.089.
    let data = dataset((-50..=50).map(|i| {
        let x = i as f32 / 50.0;
        (vec![x.abs()], vec![x])
    }));
    let mut gate = LazyDagger::new(LazyDaggerConfig {
        noise: 0.04,
        ..LazyDaggerConfig::default()
    })
    .unwrap();
    prepare(&mut gate, &data, 1);
    gate.begin_episode(0);
    let mut rng = rng_from_seed(0);
    let mut at = |x: f32| decide(&mut gate, vec![x.abs()], &[0.0], &[x], None, &mut rng);
    let over = at(0.5);
    assert_eq!((over.controller, over.label), (Controller::Expert, true));
    assert!(over.perturbation.is_some(), "noise while the expert drives");
    let stay = at(0.12);
    assert_eq!(stay.controller, Controller::Expert);
    let back = at(0.05);
    assert_eq!(
        (back.controller, back.label, back.perturbation.is_none()),
        (Controller::Expert, true, true),
        "switch-back frame: {back:?}"
    );
    let next = at(0.05);
    assert_eq!((next.controller, next.label), (Controller::Agent, false));
}

/// Samples {0, x} for feature x: novelty grows with x.
struct Echo;

impl UncertaintyEstimator for Echo {
    fn num_samples(&self) -> usize {
        2
    }
    fn sample(&mut self, o: &Observation, _: &mut UailRng) -> uail::Result<Samples> {
        Samples::new(1, vec![0.0, o.features[0]])
    }
}

/// Item 6 (ThriftyDAgger): the switch-back frame is the expert's and labelled.
#[test]
fn thrifty_dagger_switch_back_frame_is_the_experts_and_labelled() {
    // Zero policy, labels 0.1: δ_r = 0.01; novelty of the top 10% features.
    let data = dataset((0..100).map(|i| (vec![i as f32 / 100.0], vec![0.1])));
    let mut gate = ThriftyDagger::new(ThriftyDaggerConfig {
        target_rate: 0.1,
        ..ThriftyDaggerConfig::default()
    })
    .unwrap();
    let (mut policy, mut echo) = (ZeroPolicy(1), Echo);
    gate.prepare_round(RoundContext {
        round: 0,
        dataset: &data,
        policy: &mut policy,
        estimator: Some(&mut echo),
        score: None,
        seed: 0,
    })
    .unwrap();
    let (delta_h, delta_r, _, _) = gate.thresholds();
    assert!(delta_h.is_finite() && (delta_r - 0.01).abs() < 1e-6);
    gate.begin_episode(0);
    let mut rng = rng_from_seed(0);
    let novel = Samples::new(1, vec![0.0, 5.0]).unwrap();
    let known = Samples::new(1, vec![0.0, 0.0]).unwrap();
    assert!(SampleVariance.score(&novel, None).unwrap() >= delta_h);
    let over = decide(&mut gate, vec![5.0], &[0.5], &[0.0], Some(&novel), &mut rng);
    assert_eq!((over.controller, over.label), (Controller::Expert, true));
    // Close to the expert (0.05² < δ_r), no critic yet: hand back.
    let back = decide(
        &mut gate,
        vec![0.0],
        &[0.05],
        &[0.0],
        Some(&known),
        &mut rng,
    );
    assert_eq!(
        (back.controller, back.label),
        (Controller::Expert, true),
        "switch-back frame: {back:?}"
    );
    assert_eq!(gate.counters().back, 1);
    let next = decide(
        &mut gate,
        vec![0.0],
        &[0.05],
        &[0.0],
        Some(&known),
        &mut rng,
    );
    assert_eq!((next.controller, next.label), (Controller::Agent, false));
}
