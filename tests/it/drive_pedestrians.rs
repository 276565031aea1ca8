//! Pedestrians: a driver that ignores them hits some and each contact is
//! counted as its own infraction kind; the expert never does; walkers show
//! in the features (the leader slot, at speed 0) and in the camera, and are
//! seeded; `easy` and `paper` have none.

use uail::drive::pedestrian::WalkState;
use uail::drive::{Difficulty, DriveConfig, DriveEnv, DriveExpert, ExpertConfig, ObservationMode};
use uail::env::{Environment, Event, InfractionKind};
use uail::expert::Expert;

fn walker_config(pedestrians: usize) -> DriveConfig {
    DriveConfig {
        town: "town2".into(),
        npcs: 0,
        pedestrians: Some(pedestrians),
        ..Default::default()
    }
}

/// Drives `episodes` random routes; `blind` holds 8 m/s with the expert's
/// steering whatever is ahead. Returns (pedestrian collisions counted,
/// successes).
fn drive(blind: bool, episodes: u64) -> (u32, u64) {
    let mut env = DriveEnv::new(walker_config(200)).unwrap();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    let (mut hits, mut successes) = (0, 0);
    for seed in 0..episodes {
        env.reset(seed).unwrap();
        expert.reset(seed);
        let mut last_counted: Option<u64> = None;
        loop {
            let ideal = expert.ideal_action(&env);
            let action = if blind {
                let throttle = (0.5 * (8.0 - env.ego().speed)).clamp(-1.0, 1.0);
                [ideal[0] as f32, throttle as f32]
            } else {
                expert.act(&env).unwrap().try_into().unwrap()
            };
            let step = env.step(&action).unwrap();
            for e in &step.events {
                assert_ne!(*e, Event::Infraction(InfractionKind::Collision));
                if *e == Event::Infraction(InfractionKind::PedestrianCollision) {
                    // Not counted again within the 3 s recount window.
                    if let Some(f) = last_counted {
                        assert!(env.frame() >= f + 30);
                    }
                    last_counted = Some(env.frame());
                    hits += 1;
                }
            }
            if step.events.contains(&Event::GoalReached) {
                successes += 1;
            }
            if step.done() {
                break;
            }
        }
        assert_eq!(env.infraction_counts()[2], 0);
    }
    (hits, successes)
}

#[test]
fn a_blind_driver_hits_walkers_and_the_expert_never_does() {
    let (hits, _) = drive(true, 30);
    assert!(hits >= 2, "the blind driver hit {hits} walkers");
    let (expert_hits, successes) = drive(false, 30);
    assert_eq!(expert_hits, 0);
    assert!(successes >= 29, "{successes} of 30");
}

#[test]
fn walkers_show_in_the_features_and_the_camera_and_are_seeded() {
    // Features: with no car at all, the leader slot (19–21) still fills
    // when a walker blocks a crossing ahead, at relative speed −v.
    let mut env = DriveEnv::new(walker_config(200)).unwrap();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    let mut seen = 0;
    for seed in 0..10 {
        let mut obs = env.reset(seed).unwrap();
        expert.reset(seed);
        loop {
            if obs.features[21] == 1.0 {
                seen += 1;
                assert!(env.scene().pedestrian.is_some());
                assert!(obs.features[20] <= 0.0);
            }
            let a = expert.act(&env).unwrap();
            let step = env.step(&a).unwrap();
            let done = step.done();
            obs = step.observation;
            if done {
                break;
            }
        }
    }
    assert!(seen > 0, "no walker ever blocked the route ahead");

    // Seeded: the same walkers for the same seed, others for another.
    let positions = |seed: u64| {
        let mut env = DriveEnv::new(walker_config(30)).unwrap();
        env.reset(seed).unwrap();
        for _ in 0..100 {
            env.step(&[0.0, 0.0]).unwrap();
        }
        env.pedestrians()
            .iter()
            .map(|w| (w.pos.x, w.pos.y, w.state))
            .collect::<Vec<_>>()
    };
    assert_eq!(positions(3), positions(3));
    assert_ne!(positions(3), positions(4));

    // `easy` and `paper` have none; `hard` has its 40 (capped by the
    // crossings).
    for (d, some) in [
        (Difficulty::Easy, false),
        (Difficulty::Paper, false),
        (Difficulty::Hard, true),
    ] {
        let env = DriveEnv::new(DriveConfig {
            town: "town2".into(),
            difficulty: d,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(!env.pedestrians().is_empty(), some, "{d}");
    }

    // Camera: walkers are purple pixels, crosswalks are drawn.
    let mut env = DriveEnv::new(DriveConfig {
        observation: ObservationMode::Camera,
        ..walker_config(200)
    })
    .unwrap();
    let mut purple = 0;
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    env.reset(1).unwrap();
    expert.reset(1);
    for _ in 0..400 {
        let a = expert.act(&env).unwrap();
        let step = env.step(&a).unwrap();
        let done = step.done();
        let img = step.observation.image.unwrap();
        let n = img.height * img.width;
        let near_walker = env
            .pedestrians()
            .iter()
            .any(|w| w.state != WalkState::Away && (w.pos - env.ego().pos).norm() < 10.0);
        if near_walker {
            let px = &img.pixels;
            if (0..n).any(|i| px[i] == 185 && px[n + i] == 60 && px[2 * n + i] == 215) {
                purple += 1;
            }
        }
        if done {
            break;
        }
    }
    assert!(purple > 0, "no walker drawn");
}

#[test]
fn the_camera_draws_the_lights_only_where_they_run() {
    let light_pixels = |difficulty: Difficulty| {
        let mut env = DriveEnv::new(DriveConfig {
            town: "town2".into(),
            npcs: 0,
            observation: ObservationMode::Camera,
            difficulty,
            ..Default::default()
        })
        .unwrap();
        let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
        env.reset(2).unwrap();
        expert.reset(2);
        let mut count = 0;
        for _ in 0..300 {
            let a = expert.act(&env).unwrap();
            let step = env.step(&a).unwrap();
            let done = step.done();
            let img = step.observation.image.unwrap();
            let n = img.height * img.width;
            let px = &img.pixels;
            // Clear noon: the light colours are exact (red, amber, green).
            count += (0..n)
                .filter(|&i| {
                    let c = (px[i], px[n + i], px[2 * n + i]);
                    c == (255, 20, 20) || c == (250, 175, 0) || c == (30, 215, 70)
                })
                .count();
            if done {
                break;
            }
        }
        count
    };
    assert_eq!(light_pixels(Difficulty::Easy), 0);
    assert!(light_pixels(Difficulty::Paper) > 0);
}
