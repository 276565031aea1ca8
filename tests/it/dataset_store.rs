//! The on-disk dataset: round trips, and every kind of bad file is an error
//! naming the file and the fault, never a panic.

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2};
use ndarray_npy::NpzWriter;
use uail::aggregation::{Aggregator, BehaviorCloning, Budget, Controller};
use uail::dataset::{Dataset, Episode, Frame, Manifest};
use uail::env::{Image, Observation};
use uail::policy::LinearLearner;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::Error;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uail-store-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    dir
}

fn sample() -> Dataset {
    let env = PointLane::new(PointLaneConfig::default()).unwrap();
    let mut dataset = Aggregator::new(
        env,
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    )
    .demonstrations(Budget::frames(450), 3)
    .unwrap();
    // Give some frames uncertainty and agent control, as collection would.
    let mut mixed = Episode::new(100);
    mixed.round = 2;
    mixed.visited = 5;
    for step in 0..4 {
        let mut frame = Frame::expert(
            Observation::from_features(vec![0.1, step as f32, -0.2]),
            vec![0.3],
            step,
        );
        frame.controller = if step % 2 == 0 {
            Controller::Agent
        } else {
            Controller::Expert
        };
        frame.executed = vec![-0.1];
        frame.uncertainty = (step != 1).then_some(0.25 * step as f64);
        mixed.push(frame);
    }
    dataset.push_episode(mixed).unwrap();
    dataset
}

fn saved(name: &str) -> PathBuf {
    let dir = temp_dir(name);
    sample().save(&dir).unwrap();
    dir
}

fn invalid_reason(dir: &Path) -> (PathBuf, String) {
    match Dataset::load(dir) {
        Err(Error::InvalidFile { path, reason }) => (path, reason),
        other => panic!("expected InvalidFile, got {other:?}"),
    }
}

fn first_episode_file(dir: &Path) -> PathBuf {
    let manifest = Manifest::load(dir).unwrap();
    dir.join(&manifest.episodes[0].file)
}

#[test]
fn round_trip_is_exact() {
    let dir = saved("roundtrip");
    assert_eq!(Dataset::load(&dir).unwrap(), sample());
    let manifest = Manifest::load(&dir).unwrap();
    assert_eq!(manifest.frames(), sample().len());
    assert_eq!(manifest.feature_dim, Some(3));
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn camera_images_round_trip() {
    let dir = temp_dir("images");
    let mut episode = Episode::new(0);
    for step in 0..3 {
        let mut observation = Observation::from_features(vec![step as f32]);
        observation.command = 2;
        observation.image = Some(Image {
            channels: 2,
            height: 3,
            width: 4,
            pixels: (0..24).map(|v| (v * 10 + step) as u8).collect(),
        });
        episode.push(Frame::expert(observation, vec![0.0, 1.0], step));
    }
    let dataset = Dataset::from_episodes([episode]).unwrap();
    dataset.save(&dir).unwrap();
    assert_eq!(Dataset::load(&dir).unwrap(), dataset);
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn episodes_keep_how_they_ended_and_schema_2_datasets_upgrade_on_append() {
    use uail::dataset::{DatasetWriter, EpisodeEnd};
    let dir = saved("ends");
    let sample = sample();
    let ends: Vec<EpisodeEnd> = sample.episodes().iter().map(|e| e.end).collect();
    // Demonstrations end by the time limit or the budget; the hand-made one is unknown.
    assert_eq!(ends.last(), Some(&EpisodeEnd::Unknown));
    assert!(ends.contains(&EpisodeEnd::Budget), "{ends:?}");
    let loaded = Dataset::load(&dir).unwrap();
    assert_eq!(
        loaded.episodes().iter().map(|e| e.end).collect::<Vec<_>>(),
        ends
    );

    // What a schema 2 writer left: no `end` anywhere.
    let path = dir.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    manifest["schema_version"] = 2.into();
    for entry in manifest["episodes"].as_array_mut().unwrap() {
        entry.as_object_mut().unwrap().remove("end");
    }
    fs::write(&path, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    let old = Dataset::load(&dir).unwrap();
    assert!(old.episodes().iter().all(|e| e.end == EpisodeEnd::Unknown));

    // Opening alone changes nothing; the first appended entry goes out in a
    // snapshot of this schema (read before the writer finishes).
    let before = fs::read(&path).unwrap();
    let mut writer = DatasetWriter::open(&dir).unwrap();
    assert_eq!(fs::read(&path).unwrap(), before);
    let mut episode = sample.episodes()[0].clone();
    episode.id = 500;
    episode.end = EpisodeEnd::Terminated;
    writer.append(&episode).unwrap();
    let current = format!("\"schema_version\": {}", uail::dataset::SCHEMA_VERSION);
    let text = fs::read_to_string(&path).unwrap();
    assert!(
        text.contains(&current) && text.contains("\"terminated\""),
        "{text}"
    );
    writer.finish().unwrap();
    assert!(fs::read_to_string(&path).unwrap().contains(&current));
    let upgraded = Dataset::load(&dir).unwrap();
    let last = upgraded.episodes().last().unwrap();
    assert_eq!((last.id, last.end), (500, EpisodeEnd::Terminated));
    // A schema 2 manifest with an `end` is refused: no writer of schema 2 wrote one.
    let mut forged = manifest.clone();
    forged["episodes"][0]["end"] = "budget".into();
    fs::write(&path, serde_json::to_string_pretty(&forged).unwrap()).unwrap();
    let (file, reason) = invalid_reason(&dir);
    assert_eq!(file, path);
    assert!(reason.contains("no `end` field"), "{reason}");
    fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_schema_from_the_future_is_refused() {
    let dir = saved("future");
    let path = dir.join("manifest.json");
    let text = fs::read_to_string(&path).unwrap().replacen(
        &format!("\"schema_version\": {}", uail::dataset::SCHEMA_VERSION),
        "\"schema_version\": 9",
        1,
    );
    fs::write(&path, text).unwrap();
    let (file, reason) = invalid_reason(&dir);
    assert_eq!(file, path);
    assert!(reason.contains("schema version 9 is newer"), "{reason}");
}

#[test]
fn malformed_manifests_are_refused() {
    let dir = saved("manifest");
    let path = dir.join("manifest.json");
    let original = fs::read_to_string(&path).unwrap();
    for (text, expected) in [
        ("{ not json".to_string(), "not valid JSON"),
        ("{}".to_string(), "missing field `schema_version`"),
        (
            original.replacen("\"feature_dim\"", "\"feature_dims\"", 1),
            "unknown field `feature_dims`",
        ),
        (
            original.replacen("\"file\": \"episodes/", "\"file\": \"../episodes/", 1),
            "not a relative path",
        ),
        (original[..original.len() / 2].to_string(), "not valid JSON"),
    ] {
        fs::write(&path, &text).unwrap();
        let (_, reason) = invalid_reason(&dir);
        assert!(
            reason.contains(expected),
            "expected `{expected}` in `{reason}`"
        );
    }
}

#[test]
fn a_manifest_that_disagrees_with_its_files_is_refused() {
    let dir = saved("disagree");
    let path = dir.join("manifest.json");
    let original = fs::read_to_string(&path).unwrap();
    // Frame count off by one.
    let manifest = Manifest::load(&dir).unwrap();
    let frames = manifest.episodes[0].frames;
    let text = original.replacen(
        &format!("\"frames\": {frames}"),
        &format!("\"frames\": {}", frames - 1),
        1,
    );
    fs::write(&path, text).unwrap();
    let (file, reason) = invalid_reason(&dir);
    assert_eq!(file, first_episode_file(&dir));
    assert!(reason.contains("manifest says"), "{reason}");
    // A listed file that is missing.
    fs::write(&path, &original).unwrap();
    fs::remove_file(first_episode_file(&dir)).unwrap();
    let (_, reason) = invalid_reason(&dir);
    assert!(reason.contains("cannot open episode 0"), "{reason}");
}

#[test]
fn truncated_and_foreign_files_are_refused() {
    let dir = saved("truncated");
    let episode = first_episode_file(&dir);
    let bytes = fs::read(&episode).unwrap();
    fs::write(&episode, &bytes[..bytes.len() / 2]).unwrap();
    let (file, _) = invalid_reason(&dir);
    assert_eq!(file, episode);
    fs::write(&episode, b"GIF89a definitely not an npz").unwrap();
    let (_, reason) = invalid_reason(&dir);
    assert!(reason.contains("not an npz archive"), "{reason}");
}

/// Rewrites the first episode with one array replaced.
fn rewrite_first(dir: &Path, replace: &str, write: impl Fn(&mut NpzWriter<fs::File>)) {
    let path = first_episode_file(dir);
    let manifest = Manifest::load(dir).unwrap();
    let t = manifest.episodes[0].frames;
    let mut npz = NpzWriter::new(fs::File::create(&path).unwrap());
    let f32s = |w: usize| Array2::<f32>::zeros((t, w));
    for name in ["observations", "labels", "executed"] {
        if name != replace {
            let width = if name == "observations" { 3 } else { 1 };
            npz.add_array(name, &f32s(width)).unwrap();
        }
    }
    for name in ["commands", "controller", "has_uncertainty"] {
        if name != replace {
            npz.add_array(name, &Array1::<u8>::zeros(t)).unwrap();
        }
    }
    if replace != "uncertainty" {
        npz.add_array("uncertainty", &Array1::<f64>::zeros(t))
            .unwrap();
    }
    if replace != "steps" {
        npz.add_array("steps", &Array1::<u64>::from_iter(0..t as u64))
            .unwrap();
    }
    write(&mut npz);
    npz.finish().unwrap();
}

#[test]
fn wrong_shapes_dtypes_and_values_are_refused() {
    type Rewrite = Box<dyn Fn(&mut NpzWriter<fs::File>)>;
    let cases: Vec<(&str, Rewrite, &str)> = vec![
        (
            "labels",
            Box::new(|n| {
                n.add_array("labels", &Array2::<f32>::zeros((200, 2)))
                    .unwrap()
            }),
            "array `labels` has shape [200, 2], manifest says [200, 1]",
        ),
        (
            "labels",
            Box::new(|n| {
                n.add_array("labels", &Array2::<f64>::zeros((200, 1)))
                    .unwrap()
            }),
            "array `labels`",
        ),
        ("labels", Box::new(|_| {}), "array `labels`"),
        (
            "labels",
            Box::new(|n| {
                let mut a = Array2::<f32>::zeros((200, 1));
                a[(7, 0)] = f32::NAN;
                n.add_array("labels", &a).unwrap()
            }),
            "non-finite value in label at episode 0, step 7",
        ),
        (
            "observations",
            Box::new(|n| {
                let mut a = Array2::<f32>::zeros((200, 3));
                a[(2, 1)] = f32::INFINITY;
                n.add_array("observations", &a).unwrap()
            }),
            "non-finite value in observation features at episode 0, step 2",
        ),
        (
            "controller",
            Box::new(|n| {
                n.add_array("controller", &Array1::<u8>::from_elem(200, 7))
                    .unwrap()
            }),
            "array `controller` holds 7 at frame 0",
        ),
    ];
    for (i, (replace, write, expected)) in cases.into_iter().enumerate() {
        let dir = saved(&format!("bad-{i}"));
        rewrite_first(&dir, replace, write);
        let (file, reason) = invalid_reason(&dir);
        assert_eq!(file, first_episode_file(&dir));
        assert!(
            reason.contains(expected),
            "case {i}: expected `{expected}` in `{reason}`"
        );
        fs::remove_dir_all(dir).unwrap();
    }
}
