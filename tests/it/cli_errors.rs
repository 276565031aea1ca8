//! Invalid command lines give one line on stderr and a non-zero exit.

use std::process::Command;

fn uail(args: &[&str]) -> (i32, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(args)
        .output()
        .unwrap();
    (
        output.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn invalid_arguments_are_one_line_errors() {
    let cases: [(&[&str], &str); 6] = [
        (
            &["eval", "--town", "atlantis", "--episodes", "2"],
            "atlantis",
        ),
        (
            &["collect", "--frames", "-5", "--out", "/tmp/never"],
            "'-5'",
        ),
        (
            &["collect", "--frames", "0", "--out", "/tmp/uail-cli-zero"],
            "'0' for '--frames",
        ),
        (
            &["reproduce", "--quick", "--out", "/proc/uail-cannot-write"],
            "/proc/uail-cannot-write",
        ),
        (&["eval", "--suite", "rally"], "unknown suite"),
        (
            &["report", "--results", "/nonexistent/uail/results.json"],
            "/nonexistent/uail/results.json",
        ),
    ];
    for (args, needle) in cases {
        let (code, stderr) = uail(args);
        assert_ne!(code, 0, "{args:?}");
        assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
        assert!(
            stderr.starts_with("error: ") && stderr.contains(needle),
            "{args:?}: {stderr}"
        );
        assert!(!stderr.contains("panicked"));
    }
    let _ = std::fs::remove_dir_all("/tmp/uail-cli-zero");
}
