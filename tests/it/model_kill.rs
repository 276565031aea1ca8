//! `uail train` killed with SIGKILL at many moments — while it loads and
//! trains, and around the moment it writes the model — leaves at `--out`
//! either the old model or the new one, byte for byte, and it loads.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use uail::policy::network::NetworkPolicy;

fn dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uail-train-kill-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn uail() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_uail"));
    command.stdout(Stdio::null()).stderr(Stdio::inherit());
    command
}

fn train(data: &Path, out: &Path, seed: &str) -> Command {
    let mut command = uail();
    command
        .args(["train", "--epochs", "2", "--seed", seed, "--data"])
        .arg(data)
        .arg("--out")
        .arg(out);
    command
}

#[test]
fn a_killed_training_leaves_the_old_or_the_new_model() {
    let d = dir("main");
    let data = d.join("data");
    let status = uail()
        .args([
            "collect",
            "--algorithm",
            "bc",
            "--frames",
            "3000",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&data)
        .status()
        .unwrap();
    assert!(status.success());
    let old_path = d.join("old.model");
    let new_path = d.join("new.model");
    assert!(train(&data, &old_path, "1").status().unwrap().success());
    let started = Instant::now();
    assert!(train(&data, &new_path, "2").status().unwrap().success());
    let full = started.elapsed();
    let old = std::fs::read(&old_path).unwrap();
    let new = std::fs::read(&new_path).unwrap();
    assert_ne!(old, new);

    let target = d.join("lr0.001");
    let mut schedule = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    let (mut saw_old, mut saw_new) = (0, 0);
    for attempt in 0..16 {
        std::fs::write(&target, &old).unwrap();
        let mut child = train(&data, &target, "2").spawn().unwrap();
        // Moments spread over the whole run, denser near its end (the write).
        let fraction = if attempt % 2 == 0 {
            schedule.random_range(0.0..1.0)
        } else {
            schedule.random_range(0.85..1.15)
        };
        std::thread::sleep(Duration::from_secs_f64(full.as_secs_f64() * fraction));
        let _ = child.kill(); // SIGKILL, or nothing if it already ended
        child.wait().unwrap();
        let bytes = std::fs::read(&target).unwrap();
        assert!(
            bytes == old || bytes == new,
            "attempt {attempt}: the model is neither the old nor the new one"
        );
        if bytes == old {
            saw_old += 1;
        } else {
            saw_new += 1;
        }
        NetworkPolicy::load(&target).unwrap();
    }
    assert!(
        saw_old > 0 && saw_new > 0,
        "kills left {saw_old} old and {saw_new} new models: the schedule missed one side"
    );
    std::fs::remove_dir_all(d).unwrap();
}
