//! Every class of hostile input from issue 18, through the binary and the
//! library: each ends in an error that names the problem — no panic, no
//! abort, no hang — and nothing is written outside the chosen directory.
//! (The lock and the kill of `uail train` have their own files:
//! `dataset_lock.rs` and `model_kill.rs`.)

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use uail::dataset::{Dataset, DatasetWriter, Episode, Frame, Manifest};
use uail::env::Observation;
use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use uail::Error;

/// A fresh root for one test: `cwd/` is where the binary runs and must stay
/// empty; everything else goes where the test puts it.
struct Root(PathBuf);

impl Root {
    fn new(name: &str) -> Root {
        let root = std::env::temp_dir().join(format!("uail-hostile-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("cwd")).unwrap();
        Root(root)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// Runs the binary (killed after 60 s: a hang is a failure, not a wait).
    fn uail(&self, args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
        let mut child = Command::new(env!("CARGO_BIN_EXE_uail"))
            .args(args.iter().map(|a| a.as_ref()))
            .current_dir(self.path("cwd"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let started = Instant::now();
        while child.try_wait().unwrap().is_none() {
            if started.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                panic!(
                    "uail {:?} hung",
                    args.iter().map(|a| a.as_ref()).collect::<Vec<_>>()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let output = child.wait_with_output().unwrap();
        let cwd: Vec<_> = std::fs::read_dir(self.path("cwd")).unwrap().collect();
        assert!(
            cwd.is_empty(),
            "the binary wrote into its working directory"
        );
        output
    }

    /// Runs the binary and expects a clean failure whose one-line message
    /// contains `want`.
    fn refused(&self, args: &[&dyn AsRef<std::ffi::OsStr>], want: &str) -> String {
        let output = self.uail(args);
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        let code = output.status.code();
        assert!(
            code == Some(1) || code == Some(2),
            "exit {code:?} (a panic is 101, an abort a signal): {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(stderr.starts_with("error"), "{stderr}");
        assert!(stderr.contains(want), "wanted `{want}` in: {stderr}");
        stderr
    }
}

impl Drop for Root {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn episode(id: u64, frames: usize, command: u8) -> Episode {
    let mut e = Episode::new(id);
    for step in 0..frames {
        let mut observation = Observation::from_features(vec![0.1, step as f32, 0.3]);
        observation.command = command;
        e.push(Frame::expert(observation, vec![0.5], step));
    }
    e.visited = frames;
    e
}

/// A small library-written dataset (no collection progress).
fn dataset(dir: &Path) {
    Dataset::from_episodes([episode(0, 20, 0), episode(1, 20, 0)])
        .unwrap()
        .save(dir)
        .unwrap();
}

fn edit_manifest(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("manifest.json");
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut value);
    std::fs::write(path, value.to_string()).unwrap();
}

fn load_err(dir: &Path) -> String {
    let err = Dataset::load(dir).unwrap_err();
    assert!(
        matches!(err, Error::InvalidFile { .. } | Error::Io { .. }),
        "{err}"
    );
    err.to_string()
}

fn model(path: &Path) -> Vec<u8> {
    model_of(path, 3, 1, 1)
}

/// An untrained model of `features` inputs and `actions` outputs, saved at `path`.
fn model_of(path: &Path, features: usize, actions: usize, seed: u64) -> Vec<u8> {
    let shape = InputShape {
        features,
        image: None,
        actions,
    };
    let config = NetworkConfig {
        hidden: vec![8],
        ..NetworkConfig::default()
    };
    NetworkPolicy::init(config, shape, ActionConfig::default(), seed)
        .unwrap()
        .save(path)
        .unwrap();
    std::fs::read(path).unwrap()
}

/// A model file whose header is edited (the parameters and their checksum kept).
fn edited_model(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let first = bytes.iter().position(|&b| b == b'\n').unwrap();
    let second = first + 1 + bytes[first + 1..].iter().position(|&b| b == b'\n').unwrap();
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[first + 1..second]).unwrap();
    edit(&mut header);
    let mut out = bytes[..=first].to_vec();
    out.extend_from_slice(header.to_string().as_bytes());
    out.extend_from_slice(&bytes[second..]);
    out
}

// 1. Two writers on one directory.
#[test]
fn a_locked_dataset_refuses_the_binary() {
    let root = Root::new("lock");
    let out = root.path("data");
    let writer = DatasetWriter::create(&out).unwrap();
    root.refused(
        &[&"collect", &"--frames", &"100", &"--out", &out],
        &format!("is in use by process {}", std::process::id()),
    );
    root.refused(
        &[&"collect", &"--frames", &"100", &"--resume", &"--out", &out],
        "is in use by process",
    );
    drop(writer);
}

// 2. Sizes from files and flags.
#[test]
fn sizes_are_checked_before_allocation() {
    let root = Root::new("sizes");
    let data = root.path("data");
    dataset(&data);
    // An npz header claiming a huge shape (the padding makes room for the digits).
    let file = data.join("episodes/000000.npz");
    let mut bytes = std::fs::read(&file).unwrap();
    let from = b"'shape': (20, 3)}";
    let at = bytes.windows(from.len()).position(|w| w == from).unwrap();
    let to = b"'shape': (1099511627776, 3)}";
    let end = at + to.len();
    assert!(bytes[at + from.len()..end].iter().all(|&b| b == b' '));
    bytes[at..end].copy_from_slice(to);
    std::fs::write(&file, &bytes).unwrap();
    let err = load_err(&data);
    assert!(
        err.contains("observations") && err.contains("1099511627776"),
        "{err}"
    );
    root.refused(
        &[&"train", &"--data", &data, &"--out", &root.path("m")],
        "1099511627776",
    );
    // A manifest claiming more frames than any file holds.
    let data = root.path("frames");
    dataset(&data);
    edit_manifest(&data, |m| {
        m["episodes"][0]["frames"] = (u64::MAX / 2).into();
        m["episodes"][0]["visited"] = (u64::MAX / 2).into();
    });
    assert!(load_err(&data).contains("frames"));

    // A model header with enormous layers or images.
    let good = model(&root.path("good.model"));
    for (edit, want) in [
        (
            Box::new(|h: &mut serde_json::Value| {
                h["config"]["hidden"] = serde_json::json!([1u64 << 40])
            }) as Box<dyn FnOnce(&mut serde_json::Value)>,
            "hidden",
        ),
        (
            Box::new(|h: &mut serde_json::Value| {
                h["config"]["hidden"] = serde_json::json!([60000, 60000, 60000])
            }),
            "parameters",
        ),
        (
            Box::new(|h: &mut serde_json::Value| {
                h["shape"]["image"] = serde_json::json!([1u64 << 32, 1u64 << 32, 1u64 << 32])
            }),
            "image",
        ),
    ] {
        let path = root.path("bad.model");
        std::fs::write(&path, edited_model(&good, edit)).unwrap();
        let err = NetworkPolicy::load(&path).unwrap_err().to_string();
        assert!(err.contains(want), "{err}");
        root.refused(&[&"eval", &"--episodes", &"1", &"--model", &path], want);
    }

    // Flags near u64::MAX, and 0.
    let huge = u64::MAX.to_string();
    let model = root.path("good.model");
    for (args, flag) in [
        (vec!["eval", "--episodes", &huge], "--episodes"),
        (vec!["eval", "--episodes", "0"], "--episodes"),
        (vec!["demo", "--rounds", &huge], "--rounds"),
        (vec!["bench", "uncertainty", "--batch", &huge], "--batch"),
        (vec!["bench", "env", "--frames", &huge], "--frames"),
        (vec!["collect", "--frames", &huge, "--out", "x"], "--frames"),
        (vec!["collect", "--eta", "NaN", "--out", "x"], "--eta"),
        (vec!["collect", "--eta", "inf", "--out", "x"], "--eta"),
        (vec!["collect", "--envs", "0", "--out", "x"], "--envs"),
        (vec!["collect", "--envs", &huge, "--out", "x"], "--envs"),
        (vec!["collect", "--threads", "0", "--out", "x"], "--threads"),
        (vec!["bench", "collect", "--envs", &huge], "--envs"),
        (vec!["bench", "collect", "--eta", "NaN"], "--eta"),
        (
            vec!["bench", "collect", "--camera-frames", "0"],
            "--camera-frames",
        ),
        (
            vec!["train", "--epochs", &huge, "--data", "x", "--out", "y"],
            "--epochs",
        ),
    ] {
        let args: Vec<&dyn AsRef<std::ffi::OsStr>> = args
            .iter()
            .map(|a| a as &dyn AsRef<std::ffi::OsStr>)
            .collect();
        root.refused(&args, flag);
    }
    let model_str = model.display().to_string();
    root.refused(
        &[&"roc", &"--model", &model_str, &"--episodes", &huge],
        "--episodes",
    );
    root.refused(
        &[
            &"uncertainty-table",
            &"--model",
            &model_str,
            &"--frames",
            &huge,
        ],
        "--frames",
    );

    // A reproduce --config with huge sizes.
    let mut config = serde_json::to_value(uail::reproduce::ReproduceConfig::quick()).unwrap();
    config["passive_frames"] = u64::MAX.into();
    let path = root.path("repro.json");
    std::fs::write(&path, config.to_string()).unwrap();
    let out = root.path("repro");
    root.refused(
        &[&"reproduce", &"--config", &path, &"--out", &out],
        "passive_frames",
    );
    config["passive_frames"] = 100.into();
    config["training"]["network"]["hidden"] = serde_json::json!([1u64 << 40]);
    std::fs::write(&path, config.to_string()).unwrap();
    root.refused(
        &[&"reproduce", &"--config", &path, &"--out", &out],
        "hidden",
    );
}

// 4. Output naming and overwriting.
#[test]
fn outputs_are_taken_literally_and_never_clobber_foreign_files() {
    let root = Root::new("naming");
    let data = root.path("data");
    dataset(&data);
    let x = root.path("x");
    std::fs::create_dir_all(&x).unwrap();
    for name in ["lr0.001", "lr0.01"] {
        let out = x.join(name);
        let output = root.uail(&[
            &"train",
            &"--epochs",
            &"1",
            &"--data",
            &data,
            &"--out",
            &out,
        ]);
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let mut names: Vec<_> = std::fs::read_dir(&x)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["lr0.001", "lr0.01"]);
    NetworkPolicy::load(x.join("lr0.001")).unwrap();
    NetworkPolicy::load(x.join("lr0.01")).unwrap();
    // Not over a dataset's manifest, nor over a directory.
    let manifest = data.join("manifest.json");
    let before = std::fs::read(&manifest).unwrap();
    root.refused(
        &[
            &"train",
            &"--epochs",
            &"1",
            &"--data",
            &data,
            &"--out",
            &manifest,
        ],
        "--force",
    );
    assert_eq!(std::fs::read(&manifest).unwrap(), before);
    root.refused(
        &[&"train", &"--epochs", &"1", &"--data", &data, &"--out", &x],
        "directory",
    );
    // With --force a foreign file is replaced.
    let foreign = root.path("notes.txt");
    std::fs::write(&foreign, "mine").unwrap();
    let output = root.uail(&[
        &"train",
        &"--epochs",
        &"1",
        &"--force",
        &"--data",
        &data,
        &"--out",
        &foreign,
    ]);
    assert!(output.status.success());
    NetworkPolicy::load(&foreign).unwrap();
    // A collection goes only into an empty or new directory.
    let full = root.path("full");
    std::fs::create_dir_all(&full).unwrap();
    std::fs::write(full.join("thesis.tex"), "keep").unwrap();
    root.refused(
        &[&"collect", &"--frames", &"100", &"--out", &full],
        "not part of a uail dataset",
    );
    assert_eq!(std::fs::read_dir(&full).unwrap().count(), 2); // thesis.tex and the lock
}

// 5. A directory killed before or right after its first manifest.
#[test]
fn an_early_kill_leaves_a_creatable_or_resumable_directory() {
    let root = Root::new("early");
    // Killed before the first manifest: only the lock and a temporary file.
    let out = root.path("before");
    std::fs::create_dir_all(out.join("episodes")).unwrap();
    std::fs::write(out.join(".lock"), "1\n").unwrap();
    std::fs::write(out.join(".manifest.json.tmp-1-0"), "{").unwrap();
    let output = root.uail(&[&"collect", &"--frames", &"300", &"--out", &out]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    // Killed as soon as the manifest exists: it already records the arguments.
    let out = root.path("after");
    let mut child = Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(["collect", "--frames", "50000", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    while !out.join("manifest.json").exists() {
        std::thread::sleep(Duration::from_micros(200));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let manifest = Manifest::load(&out).unwrap();
    assert!(manifest.collection.is_some());
    let output = root.uail(&[
        &"collect",
        &"--frames",
        &"50000",
        &"--resume",
        &"--out",
        &out,
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(Manifest::load(&out).unwrap().progress[0].frames, 50_000);
}

// 6. Model parameters are checked.
#[test]
fn corrupted_models_are_refused() {
    let root = Root::new("model");
    let path = root.path("m.model");
    let mut bytes = model(&path);
    let last = bytes.len() - 5;
    bytes[last] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    root.refused(
        &[&"eval", &"--episodes", &"1", &"--model", &path],
        "checksum",
    );
    root.refused(
        &[&"roc", &"--episodes", &"1", &"--model", &path],
        "checksum",
    );
    root.refused(
        &[&"uncertainty-table", &"--frames", &"10", &"--model", &path],
        "checksum",
    );
    // A model of an older uail.
    let old = root.path("old");
    std::fs::write(old.with_extension("json"), r#"{"format":1}"#).unwrap();
    std::fs::write(old.with_extension("mpk"), b"x").unwrap();
    root.refused(
        &[&"eval", &"--episodes", &"1", &"--model", &old],
        "older uail",
    );
}

// 7. Manifest consistency.
#[test]
fn inconsistent_manifests_are_refused() {
    let root = Root::new("manifest");
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|m| m["episodes"][1]["file"] = m["episodes"][0]["file"].clone()),
            "listed twice",
        ),
        (
            Box::new(|m| m["episodes"][1]["id"] = u64::MAX.into()),
            "no id for the next",
        ),
        (
            Box::new(|m| m["schema_version"] = 0.into()),
            "does not exist",
        ),
        (
            Box::new(|m| {
                m["progress"] =
                    serde_json::json!([serde_json::to_value(uail::aggregation::RoundStats {
                        episodes: 2,
                        labels: 40,
                        frames: 40,
                        ..Default::default()
                    })
                    .unwrap()]);
                m["progress"][0]["surprise"] = 1.into();
            }),
            "unknown field `surprise`",
        ),
        (
            Box::new(|m| {
                m["progress"] =
                    serde_json::json!([serde_json::to_value(uail::aggregation::RoundStats {
                        episodes: 1,
                        labels: 40,
                        frames: 40,
                        ..Default::default()
                    })
                    .unwrap()]);
            }),
            "counts 1 episodes but 2 are listed",
        ),
        (Box::new(|m| m["commands"] = 0.into()), "`commands`"),
    ];
    for (i, (edit, want)) in cases.into_iter().enumerate() {
        let data = root.path(&format!("d{i}"));
        dataset(&data);
        edit_manifest(&data, edit);
        assert!(load_err(&data).contains(want), "{want}");
        root.refused(
            &[&"train", &"--data", &data, &"--out", &root.path("m")],
            want,
        );
    }
    // Commands outside the task's range, on write and on read.
    let data = root.path("commands");
    let mut writer = DatasetWriter::create_recording(&data, None, Some(2)).unwrap();
    let err = writer.append(&episode(0, 3, 3)).unwrap_err();
    assert!(err.to_string().contains("outside the task's 0..2"), "{err}");
    writer.append(&episode(0, 3, 1)).unwrap();
    writer.finish().unwrap();
    let data = root.path("commands-read");
    Dataset::from_episodes([episode(0, 3, 3)])
        .unwrap()
        .save(&data)
        .unwrap();
    edit_manifest(&data, |m| m["commands"] = 2.into());
    assert!(load_err(&data).contains("array `commands` holds 3"));
}

// 8. Resume fingerprints its inputs.
#[test]
fn resume_refuses_a_changed_model_file() {
    let root = Root::new("fingerprint");
    let model = root.path("policy.model");
    drive_model(&model, 1);
    let out = root.path("data");
    let collect = |root: &Root, resume: bool| {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
            &"collect",
            &"--env",
            &"drive",
            &"--frames",
            &"100",
            &"--demonstrations",
            &"50",
            &"--model",
            &model,
            &"--out",
            &out,
        ];
        if resume {
            args.push(&"--resume");
        }
        root.uail(&args)
    };
    let output = collect(&root, false);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(collect(&root, true).status.success());
    // Another valid model behind the same path.
    drive_model(&model, 2);
    let output = collect(&root, true);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("changed since the collection started"),
        "{stderr}"
    );
}

/// An untrained model of the driving task's shape (28 features, 2 actions).
fn drive_model(path: &Path, seed: u64) {
    model_of(path, 28, 2, seed);
}

// 10. FIFOs, devices and oversized files as episodes and models.
#[cfg(unix)]
#[test]
fn special_and_oversized_files_are_refused_without_hanging() {
    let root = Root::new("special");
    let data = root.path("data");
    dataset(&data);
    let file = data.join("episodes/000001.npz");
    std::fs::remove_file(&file).unwrap();
    assert!(Command::new("mkfifo")
        .arg(&file)
        .status()
        .unwrap()
        .success());
    assert!(load_err(&data).contains("not a regular file"));
    root.refused(
        &[&"train", &"--data", &data, &"--out", &root.path("m")],
        "not a regular file",
    );
    // An episode file far larger than its manifest entry allows.
    std::fs::remove_file(&file).unwrap();
    let big = std::fs::File::create(&file).unwrap();
    big.set_len(1 << 32).unwrap(); // sparse
    assert!(load_err(&data).contains("bytes allowed"));
    // Models.
    root.refused(
        &[&"eval", &"--episodes", &"1", &"--model", &"/dev/zero"],
        "not a regular file",
    );
    let fifo = root.path("fifo.model");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    root.refused(
        &[&"eval", &"--episodes", &"1", &"--model", &fifo],
        "not a regular file",
    );
    let huge = root.path("huge.model");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(2 << 30)
        .unwrap();
    root.refused(
        &[&"eval", &"--episodes", &"1", &"--model", &huge],
        "bytes allowed",
    );
}

// 11. Symbolic links inside a dataset.
#[cfg(unix)]
#[test]
fn links_inside_a_dataset_are_refused_and_nothing_outside_changes() {
    use std::os::unix::fs::symlink;
    let root = Root::new("links");
    let outside = root.path("outside");
    std::fs::create_dir_all(&outside).unwrap();
    std::fs::write(outside.join("secret.npz"), "not yours").unwrap();
    let listing = |dir: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (e.file_name(), std::fs::read(e.path()).ok())
            })
            .collect();
        v.sort();
        v
    };
    let before = listing(&outside);

    // A linked episode file.
    let data = root.path("file-link");
    dataset(&data);
    let file = data.join("episodes/000000.npz");
    std::fs::rename(&file, outside.join("000000.npz")).unwrap();
    symlink(outside.join("000000.npz"), &file).unwrap();
    assert!(load_err(&data).contains("symbolic link"));
    std::fs::remove_file(outside.join("000000.npz")).unwrap();

    // A linked episodes/ directory, for load and for resume.
    let out = root.path("dir-link");
    let output = root.uail(&[&"collect", &"--frames", &"300", &"--out", &out]);
    assert!(output.status.success());
    let moved = root.path("moved-episodes");
    std::fs::rename(out.join("episodes"), &moved).unwrap();
    symlink(&outside, out.join("episodes")).unwrap();
    assert!(load_err(&out).contains("symbolic link"));
    root.refused(
        &[&"collect", &"--frames", &"600", &"--resume", &"--out", &out],
        "symbolic link",
    );
    root.refused(
        &[&"train", &"--data", &out, &"--out", &root.path("m")],
        "symbolic link",
    );
    // A linked manifest.
    std::fs::remove_file(out.join("episodes")).unwrap();
    std::fs::rename(&moved, out.join("episodes")).unwrap();
    std::fs::rename(out.join("manifest.json"), outside.join("manifest.json")).unwrap();
    symlink(outside.join("manifest.json"), out.join("manifest.json")).unwrap();
    assert!(load_err(&out).contains("symbolic link"));
    std::fs::remove_file(outside.join("manifest.json")).unwrap();

    assert_eq!(
        listing(&outside),
        before,
        "something was written outside the dataset"
    );
}

// 12. Found by the stop-29 review: a model's sample count, JSON inputs that
// are devices or arrays, a full standard output, bench sizes.
#[test]
fn counts_files_and_outputs_found_in_review_are_refused_cleanly() {
    let root = Root::new("review");
    let path = root.path("m.model");
    let bytes = model(&path);
    let huge = edited_model(&bytes, |h| h["action"]["samples"] = u64::MAX.into());
    std::fs::write(&path, huge).unwrap();
    root.refused(
        &[&"eval", &"--episodes", &"1", &"--model", &path],
        "`samples`",
    );
    root.refused(
        &[&"report", &"--results", &"/dev/zero"],
        "not a regular file",
    );
    let data = root.path("data");
    dataset(&data);
    let array = root.path("array.json");
    std::fs::write(&array, "[]").unwrap();
    root.refused(
        &[
            &"train",
            &"--data",
            &data,
            &"--out",
            &root.path("t.model"),
            &"--config",
            &array,
        ],
        "not a JSON object",
    );
    root.refused(
        &[&"bench", &"train", &"--repeats", &u64::MAX.to_string()],
        "--repeats",
    );
    // A file where a dataset directory belongs, both ways round.
    root.refused(
        &[&"collect", &"--frames", &"50", &"--out", &path],
        "not a dataset directory",
    );
    root.refused(
        &[&"train", &"--data", &path, &"--out", &root.path("t.model")],
        "not a dataset directory",
    );
    // Standard output that cannot be written: an error, not a panic.
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(["eval", "--episodes", "1"])
        .current_dir(root.path("cwd"))
        .stdout(full)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.starts_with("error: standard output"), "{stderr}");
}

// 13. `uail collect` prepares its gate, and a failing call leaves no
// directory a corrected call would trip on.
#[test]
fn collect_prepares_every_gate_and_cleans_up_after_a_failed_start() {
    let root = Root::new("collect");
    // These three learn from data in `prepare_round` (SafeDAgger's and
    // LazyDAgger's classifier, DART's covariance): they failed before.
    for gate in ["safe-dagger", "lazy-dagger", "dart-gaussian"] {
        let out = root.path(gate);
        let output = root.uail(&[
            &"collect",
            &"--frames",
            &"200",
            &"--algorithm",
            &gate,
            &"--out",
            &out,
        ]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{gate}: {stderr}");
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(stdout.contains(": 200 frames"), "{gate}: {stdout}");
        Dataset::load(&out).unwrap();
    }
    root.refused(
        &[
            &"collect",
            &"--frames",
            &"50",
            &"--model",
            &root.path("any.model"),
            &"--out",
            &root.path("pl"),
        ],
        "--model needs --env drive",
    );
    // A model the drive task cannot use (3 features, not 28): refused, and
    // the directory it would have created is not left behind.
    let path = root.path("small.model");
    model(&path);
    let out = root.path("drive");
    root.refused(
        &[
            &"collect",
            &"--env",
            &"drive",
            &"--frames",
            &"50",
            &"--demonstrations",
            &"50",
            &"--model",
            &path,
            &"--out",
            &out,
        ],
        "expected 3, got 28",
    );
    assert!(!out.exists(), "a failed start left {}", out.display());
    let output = root.uail(&[&"collect", &"--frames", &"50", &"--out", &out]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}
