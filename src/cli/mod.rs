//! The `uail` command line.

/// Entry point of the `uail` binary; returns the process exit code.
pub fn main() -> i32 {
    0
}
