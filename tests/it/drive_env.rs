//! Integration tests of the driving environment: infractions in constructed
//! scenarios, determinism, drivable benchmark routes, observations, maps.

use uail::drive::batch::{rollout_expert, DriveBatch};
use uail::drive::benchmark::{cases, Suite};
use uail::drive::env::lane_pose;
use uail::drive::observation::{CAMERA_FEATURES, FEATURE_NAMES};
use uail::drive::town::LaneKind;
use uail::drive::*;
use uail::env::{Environment, Event, InfractionKind};
use uail::expert::Expert;
use uail::Error;

fn env(town: &str, npcs: usize) -> DriveEnv {
    DriveEnv::new(DriveConfig {
        town: town.into(),
        npcs,
        ..Default::default()
    })
    .unwrap()
}

/// A straight road lane of the town with at least 60 m of length.
fn long_lane(town: &Town) -> usize {
    (0..town.lanes.len())
        .find(|&l| {
            matches!(town.lanes[l].kind, LaneKind::Road { .. }) && town.lanes[l].length() >= 60.0
        })
        .unwrap()
}

fn infractions(events: &[Event]) -> Vec<InfractionKind> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Infraction(k) => Some(k.clone()),
            _ => None,
        })
        .collect()
}

fn case_on(town: &Town, lane: usize) -> RouteCase {
    let len = town.lanes[lane].length();
    RouteCase {
        start: LanePoint { lane, s: 5.0 },
        goal: LanePoint { lane, s: len - 2.0 },
    }
}

#[test]
fn opposite_lane_infraction_triggers_once_per_window() {
    let mut e = env("town1", 0);
    let town = e.town().clone();
    let lane = long_lane(&town);
    e.set_case(Some(case_on(&town, lane))).unwrap();
    e.reset(1).unwrap();
    // Put the car in the oncoming lane, driving our direction, slowly.
    e.place_ego(lane_pose(&town, lane, 10.0, town.lane_width, 0.0, 1.0))
        .unwrap();
    let mut counted = Vec::new();
    for frame in 0..25 {
        let step = e.step(&[0.0, 0.0]).unwrap();
        for k in infractions(&step.events) {
            counted.push((frame, k));
        }
    }
    // Counted at the first frame and again after the 2 s window.
    let opp: Vec<_> = counted
        .iter()
        .filter(|(_, k)| *k == InfractionKind::OppositeLane)
        .collect();
    assert_eq!(opp.len(), 2, "{counted:?}");
    assert_eq!(opp[0].0, 0);
    assert_eq!(opp[1].0, 20);
    assert!(counted
        .iter()
        .all(|(_, k)| *k == InfractionKind::OppositeLane));
}

#[test]
fn offroad_infraction_triggers_on_the_sidewalk() {
    let mut e = env("town1", 0);
    let town = e.town().clone();
    let lane = long_lane(&town);
    e.set_case(Some(case_on(&town, lane))).unwrap();
    e.reset(1).unwrap();
    // Half a car width over the curb is 50% of the footprint off the road.
    e.place_ego(lane_pose(
        &town,
        lane,
        10.0,
        -0.5 * town.lane_width,
        0.0,
        0.0,
    ))
    .unwrap();
    let step = e.step(&[0.0, -1.0]).unwrap();
    assert_eq!(infractions(&step.events), vec![InfractionKind::Offroad]);
    assert!(e.footprint().offroad >= 0.3);
    // Slightly over the lane edge (< 30% of the footprint) is not counted.
    e.reset(2).unwrap();
    e.place_ego(lane_pose(&town, lane, 10.0, -1.3, 0.0, 0.0))
        .unwrap();
    let step = e.step(&[0.0, -1.0]).unwrap();
    assert!(infractions(&step.events).is_empty(), "{:?}", e.footprint());
    assert!(e.footprint().offroad > 0.0);
}

#[test]
fn collision_infraction_triggers_when_hitting_a_car() {
    let mut e = env("town1", 0);
    let town = e.town().clone();
    let lane = long_lane(&town);
    e.set_case(Some(case_on(&town, lane))).unwrap();
    e.reset(1).unwrap();
    // A parked car 12 m ahead (desired speed tiny so it barely creeps).
    e.add_npc(lane, 17.0, 0.0, 0.01).unwrap();
    let mut kinds = Vec::new();
    for _ in 0..60 {
        let step = e.step(&[0.0, 1.0]).unwrap();
        kinds.extend(infractions(&step.events));
        if step.done() {
            break;
        }
    }
    assert!(kinds.contains(&InfractionKind::Collision), "{kinds:?}");
    // The expert in the same situation stops behind it.
    e.reset(1).unwrap();
    e.add_npc(lane, 17.0, 0.0, 0.01).unwrap();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    expert.reset(1);
    for _ in 0..100 {
        let a = expert.act(&e).unwrap();
        let step = e.step(&a).unwrap();
        assert!(infractions(&step.events).is_empty());
    }
    assert!(e.ego().speed < 0.2);
    let gap = e.scene().leader.unwrap().0;
    assert!((2.0..8.0).contains(&gap), "{gap}");
}

#[test]
fn collision_can_end_the_episode() {
    let mut e = DriveEnv::new(DriveConfig {
        town: "town1".into(),
        npcs: 0,
        collision_terminates: true,
        ..Default::default()
    })
    .unwrap();
    let town = e.town().clone();
    let lane = long_lane(&town);
    e.set_case(Some(case_on(&town, lane))).unwrap();
    e.reset(1).unwrap();
    e.add_npc(lane, 17.0, 0.0, 0.01).unwrap();
    let mut ended = false;
    for _ in 0..60 {
        let step = e.step(&[0.0, 1.0]).unwrap();
        if step.terminated {
            assert!(infractions(&step.events).contains(&InfractionKind::Collision));
            ended = true;
            break;
        }
    }
    assert!(ended);
    assert!(e.step(&[0.0, 0.0]).is_err());
}

#[test]
fn same_seed_same_trajectory_sequential_or_parallel() {
    let cfg = DriveConfig {
        town: "town1".into(),
        npcs: 20,
        ..Default::default()
    };
    let seeds: Vec<u64> = (0..8).collect();
    let a = rollout_expert(&cfg, &seeds, 300, false).unwrap();
    let b = rollout_expert(&cfg, &seeds, 300, true).unwrap();
    assert_eq!(a, b);
    assert_ne!(a[0].states, a[1].states);
    // The batch API agrees with single environments stepped one by one.
    let mut batch = DriveBatch::new(&cfg, 4).unwrap();
    let mut single = env("town1", 20);
    batch.reset_all(&[5, 6, 7, 8]).unwrap();
    let actions: Vec<Vec<f32>> = (0..4).map(|k| vec![0.01 * k as f32, 0.4]).collect();
    let mut batched = Vec::new();
    for _ in 0..20 {
        batched.push(batch.step_all(&actions).unwrap());
    }
    for (k, seed) in [5u64, 6, 7, 8].into_iter().enumerate() {
        single.reset(seed).unwrap();
        for steps in &batched {
            let s = single.step(&actions[k]).unwrap();
            assert_eq!(s, steps[k]);
            if s.done() {
                break;
            }
        }
    }
}

#[test]
fn reset_is_reproducible_and_seeds_differ() {
    let mut e = env("town2", 15);
    let a = e.reset(42).unwrap();
    let npcs_a: Vec<_> = e.npcs().to_vec();
    let b = e.reset(43).unwrap();
    assert_ne!(npcs_a, e.npcs().to_vec());
    let _ = b;
    assert_eq!(e.reset(42).unwrap(), a);
    assert_eq!(npcs_a, e.npcs().to_vec());
}

#[test]
fn every_benchmark_route_is_drivable() {
    for town_name in ["town1", "town2"] {
        let town = Town::bundled(town_name).unwrap();
        let mut e = env(town_name, 0);
        let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
        for suite in Suite::ALL {
            let list = cases(&town, suite).unwrap();
            if suite == Suite::Intersections {
                let count = |l: &str| list.iter().filter(|c| c.label == l).count();
                assert!(count("left") > 0);
                assert_eq!(count("left"), count("right"));
                assert_eq!(count("left"), count("straight"));
            } else {
                assert_eq!(list.len(), 25);
            }
            for (k, case) in list.iter().enumerate() {
                e.set_case(Some(case.route)).unwrap();
                e.reset(k as u64).unwrap();
                expert.reset(k as u64);
                let reached = loop {
                    let a = expert.act(&e).unwrap();
                    let step = e.step(&a).unwrap();
                    assert!(
                        infractions(&step.events).is_empty(),
                        "{town_name} {suite:?} case {k}"
                    );
                    if step.done() {
                        break step.events.contains(&Event::GoalReached);
                    }
                };
                assert!(reached, "{town_name} {suite:?} case {k} not reached");
            }
        }
    }
}

#[test]
fn expert_recovers_from_off_route_states() {
    let mut e = env("town1", 0);
    let town = e.town().clone();
    let lane = long_lane(&town);
    let len = town.lanes[lane].length();
    let goal_lane = town.lanes[town.lanes[lane].succ[0]].succ[0];
    e.set_case(Some(RouteCase {
        start: LanePoint { lane, s: 5.0 },
        goal: LanePoint {
            lane: goal_lane,
            s: 30.0,
        },
    }))
    .unwrap();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    // In the oncoming lane, on the curb, and at a 50° angle.
    for (r, dpsi) in [(3.5, 0.0), (-2.5, 0.3), (0.0, 0.9), (2.0, -0.9)] {
        e.reset(3).unwrap();
        expert.reset(3);
        e.place_ego(lane_pose(&town, lane, 0.3 * len, r, dpsi, 5.0))
            .unwrap();
        let mut reached = false;
        for _ in 0..600 {
            let a = expert.act(&e).unwrap();
            let step = e.step(&a).unwrap();
            if step.done() {
                reached = step.events.contains(&Event::GoalReached);
                break;
            }
        }
        assert!(reached, "r {r} dpsi {dpsi}");
        assert!(e.scene().lateral.abs() < 1.0);
    }
}

#[test]
fn a_wrong_turn_is_replanned() {
    // A long timeout: the detour around a block is longer than the route.
    let mut e = DriveEnv::new(DriveConfig {
        town: "town1".into(),
        npcs: 0,
        timeout_extra_s: 300.0,
        ..Default::default()
    })
    .unwrap();
    let town = e.town().clone();
    // An intersection case whose route turns; drive straight through instead.
    let case = cases(&town, Suite::Intersections)
        .unwrap()
        .into_iter()
        .find(|c| {
            let end = town.lanes[c.route.start.lane].end_node;
            c.label == "left" && town.nodes[end].degree() == 4
        })
        .unwrap();
    e.set_case(Some(case.route)).unwrap();
    e.reset(0).unwrap();
    let route_before = e.route().lanes.clone();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    expert.reset(0);
    // Straight ahead at 6 m/s until well past the junction.
    for _ in 0..120 {
        let throttle = if e.ego().speed < 6.0 { 0.6 } else { 0.0 };
        e.step(&[0.0, throttle]).unwrap();
        if e.is_done() {
            break;
        }
    }
    assert!(!e.is_done());
    assert_ne!(e.route().lanes, route_before, "route was not replanned");
    let mut reached = false;
    for _ in 0..3000 {
        let a = expert.act(&e).unwrap();
        let step = e.step(&a).unwrap();
        assert!(infractions(&step.events).is_empty());
        if step.done() {
            reached = step.events.contains(&Event::GoalReached);
            break;
        }
    }
    assert!(reached, "goal not reached after the replan");
}

#[test]
fn observations_have_the_documented_shapes_and_weather_shifts_them() {
    let mut f = env("town1", 20);
    let obs = f.reset(9).unwrap();
    assert_eq!(obs.features.len(), FEATURE_NAMES.len());
    assert!(obs.image.is_none());
    let mut cam = DriveEnv::new(DriveConfig {
        town: "town1".into(),
        observation: ObservationMode::Camera,
        ..Default::default()
    })
    .unwrap();
    let clear = cam.reset(9).unwrap();
    let img = clear.image.clone().unwrap();
    assert_eq!((img.channels, img.height, img.width), (3, 64, 64));
    assert_eq!(clear.features.len(), CAMERA_FEATURES);
    // The ego is drawn blue at its position (row 48, column 32).
    assert!(img.get(2, 48, 32) > 180 && img.get(0, 48, 32) < 80);
    // Road under and ahead of the car is darker than the sidewalk.
    let mut by_weather = Vec::new();
    for w in Weather::ALL {
        cam.set_weather(w);
        let o = cam.reset(9).unwrap();
        by_weather.push(o.image.unwrap().pixels);
        f.set_weather(w);
        let fo = f.reset(9).unwrap();
        if w == Weather::ClearNoon {
            assert_eq!(fo, obs);
        } else {
            assert_ne!(fo.features, obs.features);
            // Commands are given, never perturbed.
            assert_eq!(fo.features[24..], obs.features[24..]);
        }
    }
    for i in 0..6 {
        for j in i + 1..6 {
            assert_ne!(
                by_weather[i], by_weather[j],
                "weathers {i} and {j} render alike"
            );
        }
    }
}

#[test]
fn commands_follow_the_route() {
    let town = Town::bundled("town2").unwrap();
    let mut e = env("town2", 0);
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    for case in cases(&town, Suite::Intersections).unwrap().iter().take(6) {
        e.set_case(Some(case.route)).unwrap();
        let first = e.reset(0).unwrap();
        expert.reset(0);
        let expected = match case.label.as_str() {
            "left" => 1,
            "right" => 2,
            _ => 3,
        };
        // 40 m before the junction: follow lane (more than 30 m).
        assert_eq!(first.command, 0, "{}", case.label);
        let mut seen = Vec::new();
        loop {
            let step = e.step(&expert.act(&e).unwrap()).unwrap();
            if seen.last() != Some(&step.observation.command) {
                seen.push(step.observation.command);
            }
            if step.done() {
                break;
            }
        }
        assert_eq!(seen, vec![0, expected, 0], "{}", case.label);
    }
}

#[test]
fn human_response_delays_a_takeover() {
    let mut e = env("town1", 0);
    let town = e.town().clone();
    let lane = long_lane(&town);
    e.set_case(Some(case_on(&town, lane))).unwrap();
    e.reset(0).unwrap();
    // The car drifts with full left steering applied.
    for _ in 0..3 {
        e.step(&[1.0, 0.5]).unwrap();
    }
    let human = HumanResponse {
        reaction_s: 0.3,
        lag_s: 0.2,
        steer_noise: 0.0,
    };
    let mut slow = DriveExpert::new(ExpertConfig {
        human: Some(human),
        ..Default::default()
    })
    .unwrap();
    let ideal = DriveExpert::new(ExpertConfig::default()).unwrap();
    slow.reset(0);
    slow.on_control_change(false);
    slow.on_control_change(true);
    let applied = e.ego().steer / e.config().vehicle.max_steer();
    let first = slow.act(&e).unwrap();
    // Still holding the controls it found, while the ideal expert steers back.
    assert!((f64::from(first[0]) - applied).abs() < 1e-6);
    assert!(ideal.ideal_action(&e)[0] < 0.0);
    slow.act(&e).unwrap();
    slow.act(&e).unwrap();
    let later = slow.act(&e).unwrap();
    assert!(later[0] < first[0]);
}

#[test]
fn bad_inputs_are_rejected() {
    let mut e = env("town2", 0);
    assert!(matches!(
        e.step(&[0.0]),
        Err(Error::DimensionMismatch { .. })
    ));
    assert!(matches!(
        e.step(&[f32::NAN, 0.0]),
        Err(Error::NonFinite { .. })
    ));
    let bad = |cfg: DriveConfig| DriveEnv::new(cfg).unwrap_err().to_string();
    assert!(bad(DriveConfig {
        npcs: 100,
        ..Default::default()
    })
    .contains("npcs"));
    assert!(bad(DriveConfig {
        town: "town9".into(),
        ..Default::default()
    })
    .contains("town9"));
    assert!(bad(DriveConfig {
        physics_substeps: 0,
        ..Default::default()
    })
    .contains("physics_substeps"));
    let json = r#"{"town": "town1", "npc": 3}"#;
    assert!(serde_json::from_str::<DriveConfig>(json).is_err());
    let ok: DriveConfig =
        serde_json::from_str(r#"{"town": "town2", "npcs": 3, "weather": "soft_rain_sunset"}"#)
            .unwrap();
    assert_eq!(ok.weather, Weather::SoftRainSunset);
}

#[test]
fn malformed_map_files_are_rejected_with_line_and_field() {
    let dir = std::env::temp_dir().join("uail_drive_map_test");
    std::fs::create_dir_all(&dir).unwrap();
    let good = "name t\nnode a 0 0\nnode b 100 0\nnode c 100 100\nnode d 0 100\nroad a b\nroad b c\nroad c d\nroad d a\n";
    let path = dir.join("good.map");
    std::fs::write(&path, good).unwrap();
    let town = Town::load(&path).unwrap();
    assert_eq!(town.nodes.len(), 4);
    let cases = [
        (
            good.replace("node c 100 100", "node c 100"),
            "line 4",
            "`y`",
        ),
        (
            good.replace("road c d", "road c x"),
            "line 8",
            "unknown node `x`",
        ),
        (
            good.replace("road b c", "road b c extra"),
            "line 7",
            "extra",
        ),
        (
            good.replace("road d a", "curve d a 5 -20 50"),
            "line 9",
            "`radius`",
        ),
        (
            good.replace("road d a", "curve d a 30 -20"),
            "line 9",
            "`y1`",
        ),
        (format!("{good}light b 40 0\n"), "line 10", "`node`"),
        (format!("lane_width nan\n{good}"), "line 1", "`lane_width`"),
    ];
    for (text, line, field) in cases {
        let p = dir.join("bad.map");
        std::fs::write(&p, &text).unwrap();
        let err = Town::load(&p).unwrap_err();
        assert!(matches!(err, Error::InvalidFile { .. }), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("bad.map") && msg.contains(line) && msg.contains(field),
            "{msg}"
        );
    }
    // A map file can be used by name.
    let e = DriveEnv::new(DriveConfig {
        town: path.to_string_lossy().into(),
        npcs: 2,
        ..Default::default()
    })
    .unwrap();
    assert_eq!(e.town().name, "t");
}
