//! `uail inspect`: a collected dataset's summary agrees with its manifest,
//! and a directory that is not a dataset is a one-line error.

use std::process::Command;

use crate::common::{dagger_collect, fresh_dir};

fn inspect(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_uail"))
        .arg("inspect")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn inspect_summarises_a_collection() {
    let dir = fresh_dir("inspect", "dagger");
    let status = dagger_collect(&dir, 900, 4, false).status().unwrap();
    assert!(status.success());

    let out = inspect(&["--data".as_ref(), dir.as_os_str(), "--json".as_ref()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let progress = &report["progress"][0];
    let total = &report["summary"]["total"];
    assert_eq!(report["schema_version"], uail::dataset::SCHEMA_VERSION);
    assert_eq!(total["labels"], progress["labels"]);
    assert_eq!(total["episodes"], progress["episodes"]);
    assert_eq!(total["visited"], progress["frames"]);
    assert_eq!(
        total["expert_labels"].as_u64().unwrap() + total["agent_labels"].as_u64().unwrap(),
        total["labels"].as_u64().unwrap()
    );
    let ends: u64 = total["ends"]
        .as_object()
        .unwrap()
        .values()
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert_eq!(ends, total["episodes"].as_u64().unwrap());
    // Only the round's last episode can be cut by the frame budget.
    assert!(
        total["ends"]
            .get("budget")
            .map_or(0, |n| n.as_u64().unwrap())
            <= 1
    );
    let parts = report["summary"]["parts"].as_array().unwrap();
    assert_eq!(parts.len(), 1);
    assert_eq!(parts[0]["round"], 0);

    let out = inspect(&["--data".as_ref(), dir.as_os_str()]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert!(
        lines[0].contains("schema") && lines[0].contains("features"),
        "{text}"
    );
    assert!(
        lines[1].starts_with("part") && lines[1].ends_with("ends"),
        "{text}"
    );
    assert!(lines[2].starts_with("0 "), "{text}");
    assert!(text.contains("collection: {"), "{text}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn inspect_refuses_what_is_not_a_dataset() {
    let dir = fresh_dir("inspect", "empty");
    std::fs::create_dir_all(&dir).unwrap();
    for target in [dir.clone(), dir.join("missing")] {
        let out = inspect(&["--data".as_ref(), target.as_os_str()]);
        assert_eq!(out.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(stderr.starts_with("error: "), "{stderr}");
        assert!(!stderr.contains("panicked"));
        assert!(out.stdout.is_empty());
    }
    std::fs::remove_dir_all(dir).unwrap();
}
