//! Prints the decision-latency report that `uail bench uncertainty --json`
//! is meant to print (timings are measured, never asserted):
//! `cargo test --release --test nn_latency_report -- --ignored --nocapture`

use uail::uncertainty::bench::{decision_latency, LatencyConfig};

#[test]
#[ignore = "timing run; prints the report"]
fn print_decision_latency_report() {
    let report = decision_latency(&LatencyConfig {
        iterations: 20_000,
        ..LatencyConfig::default()
    })
    .unwrap();
    println!("{}", serde_json::to_string_pretty(&report).unwrap());
}
