//! The paper's score: properties (proptest) and hand-computed values.

use proptest::prelude::*;
use uail::uncertainty::{
    Binning, ControlDeviation, EnsembleDisagreement, PaperScore, PaperScoreConfig, Samples,
    UncertaintyScore, WindowedSum,
};

/// Four bins of width 0.25 over [0, 1), λ = 1, α = 0.5, ε = 0.5: small enough
/// to compute by hand.
fn hand_score() -> PaperScore {
    PaperScore::new(PaperScoreConfig {
        binning: Binning {
            low: 0.0,
            high: 1.0,
            width: 0.25,
        },
        lambda: 1.0,
        alpha: 0.5,
        smoothing: 0.5,
    })
    .unwrap()
}

fn one_d(values: &[f32]) -> Samples {
    Samples::new(1, values.to_vec()).unwrap()
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-6, "{a} != {b}");
}

#[test]
fn hand_computed_single_step() {
    // Samples 0.1, 0.15 (bin 0) and 0.3, 0.4 (bin 1): counts (2, 2, 0, 0).
    // H  = -(1/2 ln 1/2 + 1/2 ln 1/2) = ln 2.
    // VR = 1 - 2/4 = 0.5 (mode: tie, lowest bin 0).
    // c* = mean of bin 0 = 0.125; SD = (0.025 + 0.025 + 0.175 + 0.275)/4 = 0.125.
    // No previous step: TD = 0, U = (λ SD)^2 = 0.015625.
    let s = hand_score();
    let t = s.terms(&one_d(&[0.3, 0.1, 0.4, 0.15]), None).unwrap()[0];
    close(t.h, std::f64::consts::LN_2);
    close(t.vr, 0.5);
    close(t.mode, 0.125);
    close(t.sd, 0.125);
    close(t.td, 0.0);
    close(t.u, 0.015625);
}

#[test]
fn hand_computed_with_previous_step() {
    // Current as above, previous all four at 0.1 (bin 0): counts (4, 0, 0, 0).
    // Smoothed with ε = 0.5 over B = 4 bins, normaliser 4 + 0.5*4 = 6:
    //   p = (2.5, 2.5, 0.5, 0.5)/6, q = (4.5, 0.5, 0.5, 0.5)/6.
    // TD = 2.5/6 ln(2.5/4.5) + 2.5/6 ln(2.5/0.5) + 0 + 0 = 5/12 ln(25/9) = 0.42568802.
    // U = (TD · ln2 · 0.5 + 1 · 0.125)^2 = 0.07427382.
    let s = hand_score();
    let now = one_d(&[0.1, 0.15, 0.3, 0.4]);
    let before = one_d(&[0.1; 4]);
    let t = s.terms(&now, Some(&before)).unwrap()[0];
    let td = 5.0 / 12.0 * (25.0f64 / 9.0).ln();
    close(td, 0.425_688_02);
    close(t.td, td);
    close(t.u, (td * std::f64::consts::LN_2 * 0.5 + 0.125).powi(2));
    close(t.u, 0.074_273_82);
    // The previous step alone: all agree, so H = VR = SD = 0 and U = 0.
    let t0 = s.terms(&before, Some(&before)).unwrap()[0];
    assert_eq!((t0.h, t0.vr, t0.sd, t0.td, t0.u), (0.0, 0.0, 0.0, 0.0, 0.0));
}

#[test]
fn hand_computed_two_controls_total() {
    // Steer as in `hand_computed_with_previous_step`: U_steer = 0.07427382.
    // Throttle now 0.6, 0.6, 0.6, 0.9 (bins 2, 2, 2, 3), before 0.6 x4 (bin 2).
    //   H  = -(3/4 ln 3/4 + 1/4 ln 1/4) = 0.56233514
    //   VR = 1 - 3/4 = 0.25;  c* = 0.6;  SD = 0.3/4 = 0.075
    //   p = (0.5, 0.5, 3.5, 1.5)/6, q = (0.5, 0.5, 4.5, 0.5)/6
    //   TD = 3.5/6 ln(3.5/4.5) + 1.5/6 ln(1.5/0.5) = 7/12 ln(7/9) + 1/4 ln 3 = 0.12806...
    //   U_throttle = (TD · H · VR + 0.075)^2
    // total = U_steer + α U_throttle with α = 0.5.
    let s = hand_score();
    let now = Samples::new(2, vec![0.1, 0.6, 0.15, 0.6, 0.3, 0.6, 0.4, 0.9]).unwrap();
    let before = Samples::new(2, vec![0.1, 0.6, 0.1, 0.6, 0.1, 0.6, 0.1, 0.6]).unwrap();
    let terms = s.terms(&now, Some(&before)).unwrap();
    let h = -(0.75f64 * 0.75f64.ln() + 0.25 * 0.25f64.ln());
    close(h, 0.562_335_14);
    let td = 7.0 / 12.0 * (7.0f64 / 9.0).ln() + 0.25 * 3.0f64.ln();
    close(terms[1].h, h);
    close(terms[1].vr, 0.25);
    close(terms[1].mode, 0.6);
    close(terms[1].sd, 0.075);
    close(terms[1].td, td);
    let u_throttle = (td * h * 0.25 + 0.075).powi(2);
    close(terms[1].u, u_throttle);
    close(
        s.score(&now, Some(&before)).unwrap(),
        0.074_273_82 + 0.5 * u_throttle,
    );
}

#[test]
fn hand_computed_td_with_unequal_sample_counts() {
    // Now 4 samples in bin 0; before 2 samples in bin 2.
    // p normaliser 4 + 2 = 6: p = (4.5, 0.5, 0.5, 0.5)/6.
    // q normaliser 2 + 2 = 4: q = (0.5, 0.5, 2.5, 0.5)/4.
    // TD = 0.75 ln(0.75/0.125) + 2 · (1/12) ln((1/12)/0.125) + (1/12) ln((1/12)/0.625)
    //    = 1.10833350 (bin 1 and 3 are empty in both but differ through the normalisers).
    let s = hand_score();
    let t = s.terms(&one_d(&[0.1; 4]), Some(&one_d(&[0.6; 2]))).unwrap()[0];
    let p0 = 1.0f64 / 12.0;
    let td = 0.75 * (6.0f64).ln() + 2.0 * p0 * (p0 / 0.125).ln() + p0 * (p0 / 0.625).ln();
    close(td, 1.108_333_50);
    close(t.td, td);
    // All samples agree, so the product term and SD vanish: U = 0 despite TD > 0.
    close(t.u, 0.0);
}

#[test]
fn hand_computed_default_config() {
    // Defaults: bins of 0.05 over [-1, 1) (40 bins), λ = 10, α = 0.6.
    // Steer 0.01 x3 (bin 20) and 0.11 (bin 22): H = 0.56233514, VR = 0.25,
    // c* = 0.01, SD = 0.1/4 = 0.025; no previous, so U = (10 · 0.025)^2 = 0.0625.
    // Throttle all 0.5: U = 0. Total = 0.0625.
    let s = PaperScore::default();
    let now = Samples::new(2, vec![0.01, 0.5, 0.01, 0.5, 0.11, 0.5, 0.01, 0.5]).unwrap();
    let terms = s.terms(&now, None).unwrap();
    close(terms[0].h, 0.562_335_14);
    close(terms[0].sd, 0.025);
    close(s.score(&now, None).unwrap(), 0.0625);
    close(s.config().alpha, 0.6);
}

#[test]
fn alternatives_and_window() {
    let now = Samples::new(2, vec![0.01, 0.5, 0.01, 0.5, 0.11, 0.9, 0.01, 0.5]).unwrap();
    // Steer error: SD of control 0 = 0.025; throttle error: c* = 0.5, SD = 0.4/4 = 0.1.
    close(ControlDeviation::new(0).score(&now, None).unwrap(), 0.025);
    close(ControlDeviation::new(1).score(&now, None).unwrap(), 0.1);
    assert!(ControlDeviation::new(2).score(&now, None).is_err());
    // Disagreement: 3 of 6 pairs differ by sqrt(0.1^2 + 0.4^2) = 0.41231056.
    close(
        EnsembleDisagreement.score(&now, None).unwrap(),
        0.5 * (0.01f64 + 0.16).sqrt(),
    );
    let mut w = WindowedSum::new(2).unwrap();
    for (u, want) in [(0.5, 0.5), (0.25, 0.75), (1.0, 1.25)] {
        close(w.push(u).unwrap(), want);
    }
}

fn samples_strategy() -> impl Strategy<Value = (usize, Vec<f32>)> {
    (1usize..=2, 1usize..=30)
        .prop_flat_map(|(dim, n)| (Just(dim), prop::collection::vec(-1.5f32..1.5, dim * n)))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn entropy_is_bounded((dim, values) in samples_strategy()) {
        let s = PaperScore::default();
        let samples = Samples::new(dim, values).unwrap();
        let bins = s.config().binning.num_bins() as f64;
        for t in s.terms(&samples, None).unwrap() {
            prop_assert!(t.h >= 0.0);
            prop_assert!(t.h <= bins.ln() + 1e-12);
            prop_assert!(t.h <= (samples.len() as f64).ln() + 1e-12);
        }
    }

    #[test]
    fn variation_ratio_is_bounded((dim, values) in samples_strategy()) {
        let s = PaperScore::default();
        let samples = Samples::new(dim, values).unwrap();
        let n = samples.len() as f64;
        for t in s.terms(&samples, None).unwrap() {
            prop_assert!(t.vr >= 0.0);
            prop_assert!(t.vr <= 1.0 - 1.0 / n + 1e-12);
        }
    }

    #[test]
    fn agreement_gives_zero(value in -1.5f32..1.5, n in 1usize..30, prev in prop::collection::vec(-1.5f32..1.5, 1..30)) {
        let s = PaperScore::default();
        let samples = one_d(&vec![value; n]);
        for previous in [None, Some(one_d(&prev))] {
            let t = s.terms(&samples, previous.as_ref()).unwrap()[0];
            prop_assert_eq!((t.h, t.vr, t.sd, t.u), (0.0, 0.0, 0.0, 0.0));
            // Samples are clamped into the bins' range [-1, 1] first.
            prop_assert!((t.mode - f64::from(value.clamp(-1.0, 1.0))).abs() < 1e-6);
        }
    }

    #[test]
    fn temporal_divergence_is_a_divergence(
        (dim, values) in samples_strategy(),
        other in prop::collection::vec(-1.5f32..1.5, 2..40),
        width in 0.01f64..0.5,
        smoothing in 0.001f64..2.0,
    ) {
        let s = PaperScore::new(PaperScoreConfig {
            binning: Binning { width, ..Binning::default() },
            smoothing,
            ..PaperScoreConfig::default()
        }).unwrap();
        let samples = Samples::new(dim, values).unwrap();
        // Identical distributions: exactly zero.
        for t in s.terms(&samples, Some(&samples.clone())).unwrap() {
            prop_assert_eq!(t.td, 0.0);
        }
        // Any pair (of any sample counts): finite and >= 0.
        let keep = dim * (other.len() / dim);
        let other: Vec<f32> = other.into_iter().take(keep).collect();
        if !other.is_empty() {
            let previous = Samples::new(dim, other).unwrap();
            for t in s.terms(&samples, Some(&previous)).unwrap() {
                prop_assert!(t.td >= 0.0 && t.td.is_finite());
            }
        }
    }

    #[test]
    fn score_ignores_sample_order(
        (dim, values) in samples_strategy(),
        prev in prop::collection::vec(-1.5f32..1.5, 2..40),
        seed in any::<u64>(),
    ) {
        use rand::seq::SliceRandom;
        use rand::SeedableRng;
        let s = PaperScore::default();
        let samples = Samples::new(dim, values).unwrap();
        let prev: Vec<f32> = prev.iter().copied().take(dim * (prev.len() / dim)).collect();
        let previous = Samples::new(dim, prev).unwrap();
        let mut rows: Vec<Vec<f32>> = (0..samples.len()).map(|n| samples.row(n).to_vec()).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        rows.shuffle(&mut rng);
        let shuffled = Samples::from_rows(&rows).unwrap();
        let mut prev_rows: Vec<Vec<f32>> = (0..previous.len()).map(|n| previous.row(n).to_vec()).collect();
        prev_rows.shuffle(&mut rng);
        let prev_shuffled = Samples::from_rows(&prev_rows).unwrap();
        let a = s.score(&samples, Some(&previous)).unwrap();
        let b = s.score(&shuffled, Some(&prev_shuffled)).unwrap();
        prop_assert_eq!(a, b);
        prop_assert!(a >= 0.0 && a.is_finite());
    }
}
