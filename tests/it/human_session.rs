//! The browser session's logic without a browser: modes, takeovers, recording.
#![cfg(feature = "ui")]

use std::path::PathBuf;

use uail::aggregation::Controller;
use uail::dataset::{Dataset, DatasetWriter, Episode, EpisodeEnd, Frame};
use uail::env::{Image, Observation};
use uail::human::{
    load_logs, HumanInput, Initiator, InputCell, Mode, Session, SessionConfig, TakeoverStatus,
};
use uail::policy::network::{NetworkLearner, NetworkLearnerConfig, NetworkPolicy};
use uail::policy::Learner;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uail-human-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn config(dir: &std::path::Path) -> SessionConfig {
    SessionConfig {
        dir: dir.to_path_buf(),
        town: "town2".into(),
        npcs: 5,
        samples: 8,
        ..Default::default()
    }
}

/// A small network trained on simulated-expert demonstrations recorded by a session.
fn model(dir: &std::path::Path) -> PathBuf {
    let data = dir.join("demos");
    let mut session = Session::new(
        SessionConfig {
            simulated_expert: true,
            ..config(&data)
        },
        InputCell::new(),
    )
    .unwrap();
    for k in 0..150 {
        session.tick(k as f64 * 100.0).unwrap();
    }
    drop(session);
    let dataset = Dataset::load(&data).unwrap();
    let policy: NetworkPolicy = NetworkLearner::new(NetworkLearnerConfig {
        epochs: 2,
        ..Default::default()
    })
    .unwrap()
    .fit(&dataset, 0)
    .unwrap();
    let stem = dir.join("model");
    policy.save(&stem).unwrap();
    stem
}

#[test]
fn demonstrate_records_every_frame_as_the_persons_label() {
    let dir = temp_dir("demo");
    let input = InputCell::new();
    let mut session = Session::new(config(&dir), input.clone()).unwrap();
    let mut seqs = Vec::new();
    for k in 0..60u64 {
        let steer = if k < 30 { 0.0 } else { 0.2 };
        input
            .set(HumanInput {
                steer,
                throttle: 0.5,
                active: true,
                seq: k + 1,
            })
            .unwrap();
        let frame = session.tick(k as f64 * 100.0).unwrap();
        assert_eq!(frame.controller, Controller::Expert);
        assert_eq!(frame.input_seq, Some(k + 1));
        assert!((frame.executed[0] - steer as f32).abs() < 1e-6);
        seqs.push(k + 1);
        if frame.done.is_some() {
            break;
        }
    }
    session.end_episode("ended").unwrap();
    let dataset = Dataset::load(&dir).unwrap();
    assert_eq!(dataset.len(), seqs.len());
    assert!(dataset.frames().all(|f| f.controller == Controller::Expert));
    let label: Vec<f32> = dataset.frames().map(|f| f.label[1]).collect();
    assert!(label.iter().all(|&t| t == 0.5), "{label:?}");
    let logs = load_logs(&dir).unwrap();
    assert_eq!(logs.len(), 1);
    assert_eq!(logs[0].mode, "demonstrate");
    // The dataset keeps how the episode ended, as the log's outcome says.
    let end = match logs[0].outcome.as_str() {
        "ended" => EpisodeEnd::Stopped,
        "goal" | "terminated" => EpisodeEnd::Terminated,
        "timeout" => EpisodeEnd::Truncated,
        other => panic!("unexpected outcome {other}"),
    };
    assert_eq!(dataset.episodes()[0].end, end);
    let logged: Vec<u64> = logs[0].frames.iter().filter_map(|f| f.input_seq).collect();
    assert_eq!(logged, seqs);
    assert!(logs[0].takeovers.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn uail_requests_a_takeover_and_the_person_answers_it() {
    let dir = temp_dir("uail");
    let stem = model(&dir);
    let data = dir.join("session");
    let input = InputCell::new();
    let mut session = Session::new(
        SessionConfig {
            mode: Mode::Uail,
            eta: 0.0, // every frame reaches η
            model: Some(stem),
            min_hold_s: 0.0,
            ..config(&data)
        },
        input.clone(),
    )
    .unwrap();
    // The person waits 8 frames (800 ms) before touching the controls.
    let mut seen = Vec::new();
    for k in 0..20u64 {
        if k == 8 {
            input
                .set(HumanInput {
                    steer: 0.1,
                    throttle: 0.3,
                    active: true,
                    seq: 1,
                })
                .unwrap();
        }
        let frame = session.tick(k as f64 * 100.0).unwrap();
        assert!(frame.window_score.is_some() && frame.eta == Some(0.0));
        seen.push((frame.controller, frame.takeover));
    }
    for (k, &(controller, takeover)) in seen.iter().enumerate() {
        if k < 8 {
            assert_eq!(
                (controller, takeover),
                (Controller::Agent, TakeoverStatus::Requested),
                "{k}"
            );
        } else {
            assert_eq!(
                (controller, takeover),
                (Controller::Expert, TakeoverStatus::Active),
                "{k}"
            );
        }
    }
    session.end_episode("ended").unwrap();
    let logs = load_logs(&data).unwrap();
    let log = &logs[0];
    assert_eq!(log.takeovers.len(), 1);
    let t = &log.takeovers[0];
    assert_eq!(t.initiated_by, Initiator::Gate);
    assert_eq!((t.requested_step, t.responded_step), (0, Some(8)));
    assert!((t.reaction_s.unwrap() - 0.8).abs() < 1e-9, "{t:?}");
    assert_eq!(t.handed_back_step, None);
    // Only the frames the person drove are labels, with the person's controls.
    let dataset = Dataset::load(&data).unwrap();
    assert_eq!(dataset.len(), 12);
    let steps: Vec<usize> = dataset.frames().map(|f| f.step).collect();
    assert_eq!(steps, (8..20).collect::<Vec<_>>());
    assert!(dataset
        .frames()
        .all(|f| f.controller == Controller::Expert && f.label == vec![0.1, 0.3]));
    let labelled: Vec<bool> = log.frames.iter().map(|f| f.labelled).collect();
    assert_eq!(labelled, (0..20).map(|k| k >= 8).collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hg_dagger_takes_over_on_any_input_and_modes_without_a_model_are_refused() {
    let dir = temp_dir("hg");
    let input = InputCell::new();
    let mut session = Session::new(config(&dir.join("a")), input.clone()).unwrap();
    let err = session.set_mode(Mode::HgDagger, None, None).unwrap_err();
    assert!(err.to_string().contains("needs a model"), "{err}");
    let err = session
        .set_mode(Mode::Gate, Some("../../etc/passwd".into()), None)
        .unwrap_err();
    assert!(err.to_string().contains("unknown gate"), "{err}");
    assert_eq!(session.mode(), Mode::Demonstrate);
    drop(session);

    let stem = model(&dir);
    let mut session = Session::new(
        SessionConfig {
            mode: Mode::HgDagger,
            model: Some(stem),
            release_s: 0.2,
            ..config(&dir.join("b"))
        },
        input.clone(),
    )
    .unwrap();
    let mut who = Vec::new();
    for k in 0..12u64 {
        let active = (3..6).contains(&k);
        input
            .set(HumanInput {
                steer: 0.0,
                throttle: if active { 0.4 } else { 0.0 },
                active,
                seq: k,
            })
            .unwrap();
        who.push(session.tick(k as f64 * 100.0).unwrap().controller == Controller::Expert);
    }
    // Person from frame 3 to 5, plus 2 frames (0.2 s) after letting go.
    let expected: Vec<bool> = (0..12).map(|k| (3..8).contains(&k)).collect();
    assert_eq!(who, expected);
    session.end_episode("ended").unwrap();
    let log = &load_logs(&dir.join("b")).unwrap()[0];
    assert_eq!(log.takeovers.len(), 1);
    let t = &log.takeovers[0];
    assert_eq!(t.initiated_by, Initiator::Person);
    assert_eq!(
        (t.requested_step, t.responded_step, t.handed_back_step),
        (3, Some(3), Some(8))
    );
    assert_eq!(Dataset::load(dir.join("b")).unwrap().len(), 5);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_session_appends_to_an_existing_dataset_with_fresh_routes() {
    let dir = temp_dir("append");
    let input = InputCell::new();
    input
        .set(HumanInput {
            steer: 0.0,
            throttle: 0.2,
            active: true,
            seq: 1,
        })
        .unwrap();
    let mut seeds = Vec::new();
    for _ in 0..2 {
        let mut session = Session::new(config(&dir), input.clone()).unwrap();
        let info = session.ensure_episode().unwrap().unwrap();
        seeds.push(info.seed);
        for k in 0..5 {
            session.tick(k as f64).unwrap();
        }
        // Dropping the session (a graceful stop) records the episode in flight.
    }
    assert_ne!(seeds[0], seeds[1]);
    let dataset = Dataset::load(&dir).unwrap();
    assert_eq!((dataset.episodes().len(), dataset.len()), (2, 10));
    assert_eq!(load_logs(&dir).unwrap().len(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A dataset of another task: `features` per observation, a 1-d action,
/// `commands` commands, optionally with camera images.
fn foreign_dataset(dir: &std::path::Path, features: usize, image: bool, commands: u32) {
    let mut writer = DatasetWriter::create_recording(dir, None, Some(commands)).unwrap();
    let mut episode = Episode::new(0);
    for step in 0..4 {
        let mut observation = Observation::from_features(vec![0.5; features]);
        if image {
            observation.image = Some(Image::zeros(3, 64, 64));
        }
        episode.push(Frame::expert(observation, vec![0.1], step));
    }
    writer.append(&episode).unwrap();
    writer.finish().unwrap();
}

#[test]
fn a_dataset_of_other_observations_is_refused_before_anything_is_driven() {
    let root = temp_dir("foreign");
    for (name, features, image, says) in [
        ("point-lane", 3, false, "observations of 3 features"),
        ("camera", 5, true, "camera observations (3x64x64 images)"),
    ] {
        let dir = root.join(name);
        foreign_dataset(&dir, features, image, 1);
        let before = crate::common::snapshot(&dir);
        let e = match Session::new(
            SessionConfig {
                simulated_expert: true,
                ..config(&dir)
            },
            InputCell::new(),
        ) {
            Ok(_) => panic!("drive-ui would append 28 features to a {name} dataset"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains(says), "{e}");
        assert!(
            e.contains("28 features") && e.contains("manifest.json"),
            "{e}"
        );
        assert_eq!(
            crate::common::snapshot(&dir),
            before,
            "the {name} dataset was touched"
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_session_that_cannot_start_leaves_no_new_directory_behind() {
    let root = temp_dir("nostart");
    let fresh = root.join("a").join("b");
    for (cfg, says) in [
        (
            SessionConfig {
                town: "town9".into(),
                ..config(&fresh)
            },
            "town9",
        ),
        (
            SessionConfig {
                model: Some(root.join("no-such-model")),
                ..config(&fresh)
            },
            "no-such-model",
        ),
        // Fails only after the dataset was created: that is undone.
        (
            SessionConfig {
                mode: Mode::Uail,
                ..config(&fresh)
            },
            "needs a model",
        ),
    ] {
        let e = Session::new(cfg, InputCell::new())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(says), "{e}");
        assert!(
            !root.join("a").exists(),
            "{says}: left {:?}",
            crate::common::snapshot(&root)
        );
    }
    // An empty directory that was there stays, empty.
    std::fs::create_dir_all(&fresh).unwrap();
    let cfg = SessionConfig {
        mode: Mode::Uail,
        ..config(&fresh)
    };
    assert!(Session::new(cfg, InputCell::new()).is_err());
    assert_eq!(crate::common::snapshot(&fresh), vec![]);
    // ... and a rerun that can start, does.
    assert!(Session::new(config(&fresh), InputCell::new()).is_ok());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn an_episode_that_cannot_be_appended_is_kept_aside_not_lost() {
    let dir = temp_dir("aside");
    let mut session = Session::new(
        SessionConfig {
            simulated_expert: true,
            ..config(&dir)
        },
        InputCell::new(),
    )
    .unwrap();
    let info = session.ensure_episode().unwrap().unwrap();
    let mut driven = 0;
    for k in 0..20 {
        let frame = session.tick(k as f64 * 100.0).unwrap();
        driven = frame.labels;
    }
    assert!(driven > 0);
    // The episode's file cannot be put in place (a directory holds its name).
    let blocker = dir.join("episodes").join(format!("{:06}.npz", info.id));
    std::fs::create_dir_all(&blocker).unwrap();
    let e = session.end_episode("ended").unwrap_err().to_string();
    assert!(
        e.contains("could not be added") && e.contains("kept in"),
        "{e}"
    );
    let kept = dir
        .join("human")
        .join("unsaved")
        .join(format!("{:06}", info.id));
    assert!(e.contains(&kept.display().to_string()), "{e}");
    // The kept episode is a dataset of its own, with its log.
    let aside = Dataset::load(&kept).unwrap();
    assert_eq!(aside.episodes().len(), 1);
    assert_eq!(aside.len(), driven);
    assert_eq!(load_logs(&kept).unwrap().len(), 1);
    // The session goes on: the next episode is recorded normally.
    std::fs::remove_dir(&blocker).unwrap();
    for k in 0..5 {
        session.tick(k as f64 * 100.0).unwrap();
    }
    session.end_episode("ended").unwrap();
    drop(session);
    assert_eq!(Dataset::load(&dir).unwrap().len(), 5);
    let _ = std::fs::remove_dir_all(&dir);
}
