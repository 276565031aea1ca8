//! Aggregation rounds from the command line: `uail collect --round i` drives
//! round i's own episodes, `uail train --data r0 --data r1 ...` trains on
//! their union (Algorithm 1's D), and what cannot be aggregated is refused.

use std::path::Path;
use std::process::{Command, Output};

use crate::common::fresh_dir;

fn uail(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = uail(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn refused(args: &[&str], needle: &str) {
    let out = uail(args);
    assert_ne!(out.status.code(), Some(0), "{args:?} passed");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
    assert!(stderr.contains(needle), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"));
}

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

fn seeds(dir: &Path) -> Vec<u64> {
    manifest(dir)["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["seed"].as_u64().unwrap())
        .collect()
}

fn labels(dir: &Path) -> u64 {
    manifest(dir)["progress"][0]["labels"].as_u64().unwrap()
}

#[test]
fn rounds_collect_their_own_episodes_and_train_on_the_union() {
    let root = fresh_dir("rounds", "drive");
    std::fs::create_dir_all(&root).unwrap();
    let path = |name: &str| root.join(name).display().to_string();
    let (d0, m0, r1, m1) = (path("d0"), path("m0"), path("r1"), path("m1"));
    let drive = [
        "--env",
        "drive",
        "--demonstrations",
        "200",
        "--frames",
        "300",
    ];

    // D_0: the expert drives and every frame is labelled.
    ok(&[&["collect", "--algorithm", "bc", "--out", &d0][..], &drive].concat());
    ok(&["train", "--data", &d0, "--out", &m0, "--epochs", "2"]);
    // Round 1 with the model trained on D_0.
    let round1 = [
        &[
            "collect",
            "--algorithm",
            "dagger",
            "--model",
            &m0,
            "--round",
            "1",
            "--out",
            &r1,
        ][..],
        &drive,
    ]
    .concat();
    ok(&round1);
    let r1_manifest = manifest(Path::new(&r1));
    assert_eq!(r1_manifest["progress"][0]["round"], 1);
    assert_eq!(r1_manifest["collection"]["round"], 1);
    assert!(r1_manifest["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .all(|e| e["round"] == 1));
    // Same --seed, another round: other episodes.
    let (s0, s1) = (seeds(Path::new(&d0)), seeds(Path::new(&r1)));
    assert!(s1.iter().all(|s| !s0.contains(s)), "{s0:?} / {s1:?}");
    let inspected: serde_json::Value =
        serde_json::from_str(&ok(&["inspect", "--data", &r1, "--json"])).unwrap();
    assert_eq!(inspected["summary"]["parts"][0]["round"], 1);

    // A β schedule read at the round: linear:2 gives β = 0 at round 2, so the
    // model drives every frame (the dataset labels them all).
    let r2 = path("r2");
    ok(&[
        &[
            "collect",
            "--algorithm",
            "dagger",
            "--beta",
            "linear:2",
            "--model",
            &m0,
            "--round",
            "2",
            "--out",
            &r2,
        ][..],
        &drive,
    ]
    .concat());
    let r2_progress = &manifest(Path::new(&r2))["progress"][0];
    assert_eq!(r2_progress["expert_frames"], 0, "{r2_progress}");
    assert_eq!(r2_progress["agent_frames"], r2_progress["frames"]);
    refused(
        &[
            &[
                "collect",
                "--algorithm",
                "uail",
                "--beta",
                "0.5",
                "--out",
                &path("x"),
            ][..],
            &drive,
        ]
        .concat(),
        "does not read it",
    );
    refused(
        &["collect", "--beta", "linear:0", "--out", &path("y")],
        "rounds",
    );
    assert!(!Path::new(&path("x")).exists() && !Path::new(&path("y")).exists());

    // D = D_0 ∪ D_1.
    let report: serde_json::Value = serde_json::from_str(&ok(&[
        "train", "--data", &d0, "--data", &r1, "--out", &m1, "--epochs", "1", "--json",
    ]))
    .unwrap();
    let expected = labels(Path::new(&d0)) + labels(Path::new(&r1));
    assert_eq!(report["frames"].as_u64(), Some(expected));
    assert_eq!(report["datasets"].as_array().unwrap().len(), 2);

    // A directory named twice, another task's data, a resume of another round.
    refused(
        &[
            "train",
            "--data",
            &d0,
            "--data",
            &format!("{d0}/."),
            "--out",
            &m1,
        ],
        "same directory",
    );
    let lane = path("lane");
    ok(&["collect", "--frames", "200", "--out", &lane]);
    refused(
        &[
            "train", "--data", &d0, "--data", &lane, "--out", &m1, "--force",
        ],
        "one task",
    );
    refused(
        &[
            "collect", "--frames", "200", "--out", &lane, "--round", "2", "--resume",
        ],
        "--resume must repeat the original arguments",
    );
    refused(
        &[
            "collect",
            "--frames",
            "200",
            "--out",
            &path("far"),
            "--round",
            "1001",
        ],
        "1001",
    );
    std::fs::remove_dir_all(root).unwrap();
}
