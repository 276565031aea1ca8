//! One writer per dataset directory: a second `uail collect` on the same
//! `--out`, or a `--resume` while a collection runs, is refused naming the
//! process that holds the directory, and the running collection ends with
//! exactly the dataset of an undisturbed run.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common::{dagger_collect, fresh_dir};
use uail::dataset::{Dataset, DatasetWriter, Manifest};
use uail::Error;

const FRAMES: usize = 60_000;

fn dir(name: &str) -> PathBuf {
    fresh_dir("lock", name)
}

fn collect(out: &Path, resume: bool) -> Command {
    let mut command = dagger_collect(out, FRAMES, 5, resume);
    command.stderr(Stdio::piped());
    command
}

/// Starts a collection and waits until it has written its first manifest.
fn start(out: &Path) -> Child {
    let child = collect(out, false).spawn().unwrap();
    let started = Instant::now();
    while !out.join("manifest.json").exists() && started.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(1));
    }
    child
}

/// Runs an intruder while `first` writes; checks it was refused naming
/// `first`, and that `first` was still running when it was (else the test
/// would not test).
fn refused_while_running(first: &mut Child, intruder: Output) {
    assert!(
        first.try_wait().unwrap().is_none(),
        "the first collection ended before the second writer tried; the test did not test"
    );
    assert!(!intruder.status.success());
    let stderr = String::from_utf8_lossy(&intruder.stderr);
    assert!(
        stderr.contains(&format!("is in use by process {}", first.id())),
        "{stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
}

#[test]
fn a_second_writer_and_a_resume_during_a_collection_are_refused() {
    let reference_dir = dir("reference");
    assert!(collect(&reference_dir, false).status().unwrap().success());
    let reference = Dataset::load(&reference_dir).unwrap();
    let reference_progress = Manifest::load(&reference_dir).unwrap().progress;

    for (case, resume) in [("two-writers", false), ("resume-during", true)] {
        let out = dir(case);
        let mut first = start(&out);
        let intruder = collect(&out, resume).output().unwrap();
        refused_while_running(&mut first, intruder);
        let status = first.wait().unwrap();
        assert!(status.success(), "{case}: the first writer must proceed");
        assert_eq!(Dataset::load(&out).unwrap(), reference, "{case}");
        assert_eq!(Manifest::load(&out).unwrap().progress, reference_progress);
        // The finished directory holds the manifest, the episodes and the
        // lock file, and no temporary or journal file.
        let mut names: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, [".lock", "episodes", "manifest.json"], "{case}");
        std::fs::remove_dir_all(out).unwrap();
    }
    std::fs::remove_dir_all(reference_dir).unwrap();
}

#[test]
fn library_writers_lock_too() {
    let out = dir("library");
    let writer = DatasetWriter::create(&out).unwrap();
    for err in [
        DatasetWriter::create(&out).unwrap_err(),
        DatasetWriter::open(&out).unwrap_err(),
    ] {
        assert!(
            matches!(&err, Error::InUse { pid: Some(p), .. } if *p == std::process::id()),
            "{err}"
        );
    }
    writer.finish().unwrap();
    // Released: the directory can be reopened (and not created again).
    drop(DatasetWriter::open(&out).unwrap());
    let err = DatasetWriter::create(&out).unwrap_err();
    assert!(err.to_string().contains("already exists"), "{err}");
    std::fs::remove_dir_all(out).unwrap();
}
