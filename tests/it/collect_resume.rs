//! A `uail collect` killed with SIGKILL at seeded random points leaves a
//! dataset that loads, and `--resume` completes it to exactly the dataset of an
//! uninterrupted run with the same seed.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{dagger_collect, fresh_dir};
use rand::{Rng, SeedableRng};
use uail::dataset::{Dataset, Manifest};

const FRAMES: usize = 60_000;

fn dir(name: &str) -> PathBuf {
    fresh_dir("resume", name)
}

fn collect(out: &Path, resume: bool) -> Command {
    let mut command = dagger_collect(out, FRAMES, 11, resume);
    command.stderr(Stdio::inherit());
    command
}

#[test]
fn killed_collections_resume_to_the_uninterrupted_dataset() {
    let reference_dir = dir("reference");
    assert!(collect(&reference_dir, false).status().unwrap().success());
    let reference = Dataset::load(&reference_dir).unwrap();
    let reference_progress = Manifest::load(&reference_dir).unwrap().progress;
    assert_eq!(reference.len(), 60_000);

    let mut schedule = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let mut killed_mid_run = 0;
    for attempt in 0..4 {
        let out = dir(&format!("killed-{attempt}"));
        let mut child = collect(&out, false).spawn().unwrap();
        // Start the clock once the dataset exists, then kill at a seeded moment.
        let started = Instant::now();
        while !out.join("manifest.json").exists() && started.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(schedule.random_range(5..900)));
        child.kill().unwrap(); // SIGKILL on Unix
        let status = child.wait().unwrap();
        killed_mid_run += usize::from(!status.success());

        let partial =
            Dataset::load(&out).expect("a killed collection must leave a loadable dataset");
        assert!(partial.len() <= reference.len());
        assert!(collect(&out, true).status().unwrap().success());
        assert_eq!(Dataset::load(&out).unwrap(), reference, "attempt {attempt}");
        assert_eq!(Manifest::load(&out).unwrap().progress, reference_progress);
        std::fs::remove_dir_all(out).unwrap();
    }
    assert!(
        killed_mid_run >= 2,
        "only {killed_mid_run} of 4 kills landed mid-run; the test did not test"
    );
    std::fs::remove_dir_all(reference_dir).unwrap();
}

#[test]
fn resume_refuses_different_arguments() {
    let out = dir("mismatch");
    assert!(collect(&out, false).status().unwrap().success());
    let output = Command::new(env!("CARGO_BIN_EXE_uail"))
        .args([
            "collect",
            "--algorithm",
            "bc",
            "--frames",
            &FRAMES.to_string(),
            "--seed",
            "11",
            "--resume",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.starts_with("error: --resume must repeat the original arguments"),
        "{stderr}"
    );
    assert_eq!(stderr.lines().count(), 1);
    std::fs::remove_dir_all(out).unwrap();
}

#[test]
fn resume_refuses_another_difficulty_or_observation() {
    let out = dir("difficulty");
    let run = |extra: &[&str], resume: bool| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_uail"));
        c.args([
            "collect",
            "--env",
            "drive",
            "--algorithm",
            "bc",
            "--frames",
            "300",
            "--seed",
            "3",
        ])
        .args(extra)
        .arg("--out")
        .arg(&out);
        if resume {
            c.arg("--resume");
        }
        c.output().unwrap()
    };
    assert!(run(&["--difficulty", "paper"], false).status.success());
    for extra in [
        &["--difficulty", "hard"][..],
        &[][..],
        &["--difficulty", "paper", "--obs", "camera"][..],
    ] {
        let output = run(extra, true);
        assert!(!output.status.success(), "{extra:?}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.starts_with("error: --resume: the collection in")
                && stderr.contains("was made with --difficulty paper --obs features"),
            "{extra:?}: {stderr}"
        );
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
    }
    // The same flags resume (the run is already complete: nothing to add).
    let same = run(&["--difficulty", "paper"], true);
    assert!(
        same.status.success(),
        "{}",
        String::from_utf8_lossy(&same.stderr)
    );
    std::fs::remove_dir_all(out).unwrap();
}
