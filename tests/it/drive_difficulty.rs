//! Difficulty presets: `easy` is the simulator as it was before presets
//! existed (a golden fingerprint recorded from that build), presets are
//! seeded from the episode seed, and `paper`/`hard` change what the learner
//! sees and how its actions land.

use uail::drive::{Difficulty, DriveConfig, DriveEnv, DriveExpert, ExpertConfig, Weather};
use uail::env::Environment;
use uail::expert::Expert;

/// Drives the expert for up to `frames` frames and sums everything that
/// could differ: frames, final pose, odometer, infractions and every feature
/// of every observation.
fn fingerprint(cfg: DriveConfig, seed: u64, frames: usize) -> (u64, f64, f64, f64, [u32; 3], f64) {
    let mut env = DriveEnv::new(cfg).unwrap();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    let mut obs = env.reset(seed).unwrap();
    expert.reset(seed);
    let mut feature_sum = 0.0f64;
    for _ in 0..frames {
        feature_sum += obs.features.iter().map(|&v| f64::from(v)).sum::<f64>();
        let a = expert.act(&env).unwrap();
        let step = env.step(&a).unwrap();
        let done = step.done();
        obs = step.observation;
        if done {
            break;
        }
    }
    let p = env.ego().pos;
    (
        env.frame(),
        p.x,
        p.y,
        env.odometer(),
        env.infraction_counts(),
        feature_sum,
    )
}

fn cases() -> Vec<(DriveConfig, u64)> {
    vec![
        (
            DriveConfig {
                town: "town1".into(),
                npcs: 20,
                weather: Weather::HeavyRainNoon,
                ..Default::default()
            },
            3,
        ),
        (
            DriveConfig {
                town: "town2".into(),
                npcs: 15,
                weather: Weather::SoftRainSunset,
                ..Default::default()
            },
            8,
        ),
    ]
}

/// Recorded from the build before difficulty presets existed (commit
/// 354b1e8, `cargo test --release --test it print_fingerprints`).
const GOLDEN: [(u64, f64, f64, f64, [u32; 3], f64); 2] = [
    (
        599,
        151.83311727011989,
        2.0008402169932467,
        401.5454331745226,
        [0, 0, 0],
        2801.112859130997,
    ),
    (
        586,
        78.0313739517894,
        114.80815927094466,
        331.3418138918802,
        [0, 0, 0],
        -489.1234892080247,
    ),
];

#[test]
fn easy_is_the_simulator_of_before_the_presets() {
    for ((mut cfg, seed), golden) in cases().into_iter().zip(GOLDEN) {
        for difficulty in [None, Some(Difficulty::Easy)] {
            if let Some(d) = difficulty {
                cfg.difficulty = d;
            }
            let f = fingerprint(cfg.clone(), seed, 600);
            assert_eq!((f.0, f.4), (golden.0, golden.4), "{difficulty:?}");
            for (a, b) in [
                (f.1, golden.1),
                (f.2, golden.2),
                (f.3, golden.3),
                (f.5, golden.5),
            ] {
                assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
            }
        }
    }
}

/// The `paper` preset as it was when the reproduction (issue 12) was
/// measured: the same fingerprint, with the red lights run, recorded from
/// the build before pedestrians existed (commit 5e1bc90), for both cases and
/// two seeds each. Pedestrians (and anything else added later) must leave
/// `paper` exactly as it was.
/// Frames, final x and y, odometer, infractions, feature sum, red lights.
type PaperFingerprint = (u64, f64, f64, f64, [u32; 3], f64, u32);

const PAPER_GOLDEN: [PaperFingerprint; 4] = [
    (
        866,
        151.5181908479531,
        2.0058559469120727,
        401.2980737438681,
        [0, 0, 0],
        308.5485476005706,
        0,
    ),
    (
        900,
        397.9999992324926,
        134.6702865803508,
        251.00017035715015,
        [0, 0, 0],
        1591.0522968688747,
        0,
    ),
    (
        900,
        48.87890263143116,
        138.00066849594378,
        281.00047140709563,
        [0, 0, 0],
        3666.1871627621586,
        0,
    ),
    (
        430,
        2.023387630145997,
        111.77831756905113,
        152.64714097594486,
        [0, 0, 0],
        -2148.5389132261625,
        0,
    ),
];

fn paper_fingerprints() -> Vec<PaperFingerprint> {
    let mut out = Vec::new();
    for (cfg, seed) in cases() {
        for s in [seed, seed + 100] {
            let cfg = DriveConfig {
                difficulty: Difficulty::Paper,
                ..cfg.clone()
            };
            let mut env = DriveEnv::new(cfg.clone()).unwrap();
            let f = fingerprint(cfg, s, 900);
            // The red lights come from a second run of the same episode.
            let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
            env.reset(s).unwrap();
            expert.reset(s);
            for _ in 0..900 {
                let a = expert.act(&env).unwrap();
                if env.step(&a).unwrap().done() {
                    break;
                }
            }
            out.push((f.0, f.1, f.2, f.3, f.4, f.5, env.red_light_count()));
        }
    }
    out
}

#[test]
fn paper_is_the_simulator_the_reproduction_measured() {
    let got = paper_fingerprints();
    for (f, golden) in got.into_iter().zip(PAPER_GOLDEN) {
        assert_eq!((f.0, f.4, f.6), (golden.0, golden.4, golden.6));
        for (a, b) in [
            (f.1, golden.1),
            (f.2, golden.2),
            (f.3, golden.3),
            (f.5, golden.5),
        ] {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
        }
    }
}

/// Suite runs at `paper` as the reproduction's build printed them
/// (commit 5e1bc90, `uail eval --difficulty paper --episodes 12 --seed 11
/// --json`): the expert with traffic, and the random driver, whose
/// infractions (collisions included) pin the counting.
#[test]
fn paper_suites_are_the_ones_the_reproduction_measured() {
    use uail::drive::benchmark::{run_suite, Driver, Suite, SuiteConfig};
    // Town, suite, the expert (else the random driver), successes, km,
    // collisions / offroad / opposite lane / red lights.
    type Row = (&'static str, Suite, bool, usize, f64, [usize; 4]);
    let golden: [Row; 4] = [
        (
            "town1",
            Suite::NavigationDynamic,
            true,
            12,
            7.036084952904845,
            [0, 0, 0, 0],
        ),
        (
            "town2",
            Suite::NavigationDynamic,
            true,
            12,
            4.3710065381998415,
            [0, 0, 0, 0],
        ),
        (
            "town1",
            Suite::Intersections,
            false,
            0,
            0.3664105082974733,
            [3, 56, 61, 0],
        ),
        (
            "town2",
            Suite::Intersections,
            false,
            0,
            0.35157644932632987,
            [4, 50, 42, 0],
        ),
    ];
    for (town, suite, expert, successes, km, infractions) in golden {
        let r = run_suite(&SuiteConfig {
            town: town.into(),
            suite,
            episodes: 12,
            seed: 11,
            difficulty: Difficulty::Paper,
            driver: if expert {
                Driver::Expert(ExpertConfig::default())
            } else {
                Driver::Random
            },
            ..Default::default()
        })
        .unwrap();
        let s = &r.report.summary;
        assert_eq!(s.successes, successes, "{town} {suite:?}");
        assert!(
            (s.distance_km - km).abs() <= 1e-9 * km,
            "{town} {suite:?}: {}",
            s.distance_km
        );
        let got: Vec<usize> = ["collision", "offroad", "opposite_lane", "red_light"]
            .iter()
            .map(|k| s.infractions[*k])
            .collect();
        assert_eq!(got, infractions, "{town} {suite:?}");
        // No other kind was counted.
        assert_eq!(s.total_infractions, infractions.iter().sum::<usize>());
    }
}

#[test]
fn harder_presets_change_the_episode_and_are_seeded() {
    for d in [Difficulty::Paper, Difficulty::Hard] {
        let (cfg, seed) = cases().remove(1);
        let cfg = DriveConfig {
            difficulty: d,
            ..cfg
        };
        let easy = fingerprint(cases().remove(1).0, seed, 300);
        let a = fingerprint(cfg.clone(), seed, 300);
        assert_ne!(a, easy, "{d:?}");
        assert_eq!(a, fingerprint(cfg.clone(), seed, 300), "{d:?}");
        assert_ne!(a, fingerprint(cfg, seed + 1, 300), "{d:?}");
    }
}

#[test]
fn the_delay_holds_actions_back_and_the_noise_touches_only_measured_features() {
    let cfg = DriveConfig {
        town: "town2".into(),
        npcs: 0,
        difficulty: Difficulty::Hard,
        ..Default::default()
    };
    let delay = Difficulty::Hard.preset().action_delay;
    let mut env = DriveEnv::new(cfg).unwrap();
    let obs = env.reset(4).unwrap();
    assert_eq!(env.pending_actions().len(), delay);
    // The command one-hot is not noised.
    let n = obs.features.len();
    assert_eq!(obs.features[n - 4..].iter().sum::<f32>(), 1.0);
    // Full throttle: nothing moves for `delay` frames, then the car does.
    for _ in 0..delay {
        env.step(&[0.0, 1.0]).unwrap();
        assert_eq!(env.ego().speed, 0.0);
    }
    env.step(&[0.0, 1.0]).unwrap();
    assert!(env.ego().speed > 0.0);
    assert!(env.pending_actions().all(|a| a == [0.0, 1.0]));
    // A reset clears the queue.
    env.reset(5).unwrap();
    assert!(env.pending_actions().all(|a| a == [0.0, 0.0]));
}

/// A driver that steers like the expert and holds 6 m/s whatever the light.
fn run_reds(difficulty: Difficulty) -> (u32, usize) {
    use uail::drive::benchmark::{cases, Suite};
    use uail::drive::town::LightState;
    use uail::drive::Town;
    use uail::env::{Event, InfractionKind};
    let town = Town::bundled("town3").unwrap();
    let straight: Vec<_> = cases(&town, Suite::Intersections)
        .unwrap()
        .into_iter()
        .filter(|c| c.label == "straight")
        .collect();
    assert!(!straight.is_empty());
    let expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    let mut counted = 0;
    let mut by_env = 0;
    for case in &straight {
        let mut env = DriveEnv::new(DriveConfig {
            town: "town3".into(),
            npcs: 0,
            case: Some(case.route),
            difficulty,
            ..Default::default()
        })
        .unwrap();
        env.reset(1).unwrap();
        loop {
            let lane_before = env.route().lanes[env.scene().route_index];
            let t_before = env.time_s();
            let steer = expert.ideal_action(&env)[0] as f32;
            let throttle = (0.5 * (6.0 - env.ego().speed)).clamp(-1.0, 1.0) as f32;
            let step = env.step(&[steer, throttle]).unwrap();
            let lane_now = env.route().lanes[env.scene().route_index];
            for e in &step.events {
                if *e == Event::Infraction(InfractionKind::RedLight) {
                    // Counted exactly when the centre crossed onto a
                    // junction connector whose light showed red.
                    assert_ne!(lane_before, lane_now);
                    assert_eq!(
                        env.town().light_state(lane_now, t_before),
                        Some(LightState::Red)
                    );
                    counted += 1;
                }
            }
            if step.done() {
                break;
            }
        }
        by_env += env.red_light_count();
    }
    assert_eq!(by_env, counted);
    (counted, straight.len())
}

#[test]
fn entering_on_red_is_an_infraction_and_only_with_lights_on() {
    let (reds, cases) = run_reds(Difficulty::Paper);
    assert!(reds >= 1, "no red run in {cases} straight cases");
    let (dark, _) = run_reds(Difficulty::Easy);
    assert_eq!(dark, 0);
}

#[test]
fn the_expert_never_enters_on_red() {
    use uail::drive::benchmark::{run_suite, Suite, SuiteConfig};
    for town in ["town1", "town2", "town3"] {
        for difficulty in [Difficulty::Paper, Difficulty::Hard] {
            let r = run_suite(&SuiteConfig {
                town: town.into(),
                suite: Suite::Intersections,
                episodes: 48,
                seed: 5,
                difficulty,
                ..Default::default()
            })
            .unwrap();
            let s = &r.report.summary;
            assert_eq!(s.infractions["red_light"], 0, "{town} {difficulty}");
            assert!(
                s.success_rate >= 0.98,
                "{town} {difficulty}: {}",
                s.success_rate
            );
        }
    }
}
