//! Fixtures shared by the integration tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// A fresh (removed) directory under the system's temp dir, unique to this
/// test process: `uail-{prefix}-{pid}-{name}`.
pub fn fresh_dir(prefix: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uail-{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// `uail collect --algorithm dagger --frames FRAMES --seed SEED --out OUT`
/// (with `--resume` when asked), stdout discarded.
pub fn dagger_collect(out: &Path, frames: usize, seed: u64, resume: bool) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_uail"));
    command
        .args(["collect", "--algorithm", "dagger", "--frames"])
        .arg(frames.to_string())
        .arg("--seed")
        .arg(seed.to_string())
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null());
    if resume {
        command.arg("--resume");
    }
    command
}

/// Every file under `dir`, with its bytes (what must not change).
pub fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p.clone());
                out.push((p, Vec::new()));
            } else {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}
