//! The expert on every suite that a town allows (the junction suites need
//! junctions, which the lane-keeping track has none of), in every bundled
//! town, under every difficulty preset: success at least 0.98 and no
//! infraction at all. Under `easy` every case of every suite runs once;
//! under `paper` and `hard` (lights, 1.5–2× traffic, sensor noise, 2–3
//! frames of actuation delay, faster cruise) the first
//! [`HARD_EPISODES`] episodes of each suite, which cycle through its cases
//! and the six weathers; `hard` has its 40 pedestrians (capped at one per
//! crossing), so pedestrian collisions count too.

use uail::drive::benchmark::{applicable, cases, run_suite, Suite, SuiteConfig};
use uail::drive::{Difficulty, Town};

/// Episodes per suite under `paper` and `hard`.
const HARD_EPISODES: usize = 24;

fn expert_on_every_suite(difficulty: Difficulty) {
    let mut failures = Vec::new();
    for town_name in ["town1", "town2", "town3", "track"] {
        let town = Town::bundled(town_name).unwrap();
        for suite in Suite::ALL {
            if !applicable(&town, suite) {
                // Only the junction suites may be missing, and only where
                // there is no junction.
                assert!(
                    town.nodes.iter().all(|n| !n.is_junction()) && suite != Suite::LaneKeeping,
                    "{town_name}: {suite:?} has no cases"
                );
                continue;
            }
            let n = cases(&town, suite).unwrap().len();
            let episodes = if difficulty == Difficulty::Easy {
                n
            } else {
                n.min(HARD_EPISODES)
            };
            let report = run_suite(&SuiteConfig {
                town: town_name.into(),
                suite,
                episodes,
                seed: 11,
                difficulty,
                ..Default::default()
            })
            .unwrap();
            let s = &report.report.summary;
            let total: u64 = s.infractions.values().map(|&v| v as u64).sum();
            println!(
                "{difficulty} {town_name} {}: {} episodes, success {:.3}, infractions {:?}",
                suite.name(),
                episodes,
                s.success_rate,
                s.infractions
            );
            if !(s.success_rate >= 0.98 && total == 0) {
                failures.push(format!(
                    "{town_name} {}: success {} infractions {:?}",
                    suite.name(),
                    s.success_rate,
                    s.infractions
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{difficulty}: {failures:#?}");
}

#[test]
fn expert_succeeds_cleanly_on_every_suite_in_every_town_easy() {
    expert_on_every_suite(Difficulty::Easy);
}

#[test]
fn expert_succeeds_cleanly_on_every_suite_in_every_town_paper() {
    expert_on_every_suite(Difficulty::Paper);
}

#[test]
fn expert_succeeds_cleanly_on_every_suite_in_every_town_hard() {
    expert_on_every_suite(Difficulty::Hard);
}

#[test]
fn disturbances_move_the_car_sideways_and_are_seeded() {
    use uail::drive::env::Disturbance;
    use uail::drive::{DriveConfig, DriveEnv};
    use uail::env::Environment;
    let run = |d: Disturbance, seed: u64| {
        let mut env = DriveEnv::new(DriveConfig {
            town: "track".into(),
            npcs: 0,
            disturbance: d,
            ..Default::default()
        })
        .unwrap();
        env.reset(seed).unwrap();
        for _ in 0..150 {
            if env.step(&[0.0, 0.4]).unwrap().done() {
                break;
            }
        }
        env.ego().pos
    };
    let calm = run(Disturbance::default(), 5);
    let windy = run(Disturbance::lane_keeping(), 5);
    assert!((calm - windy).norm() > 0.5, "{calm:?} vs {windy:?}");
    assert_eq!(windy, run(Disturbance::lane_keeping(), 5));
    assert_ne!(windy, run(Disturbance::lane_keeping(), 6));
}
