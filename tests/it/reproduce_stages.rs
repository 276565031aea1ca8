//! `reproduce` keeps each finished stage: a rerun after a stop continues from
//! the saved stages, recomputes only what is missing, and gives the same
//! results; stages of another configuration are refused.

use std::sync::Mutex;

use uail::reproduce::{run_resumable, ReproduceConfig, Stages};

fn tiny() -> ReproduceConfig {
    let mut config = ReproduceConfig::quick();
    config.passive_frames = 1_500;
    config.extra_frames = 300;
    config.eval_episodes = 4;
    config.table1_frames = 120;
    config.roc_episodes = 4;
    config.curve_rounds = 1;
    config.curve_labels = 200;
    config.training.epochs = 2;
    config
}

fn run_logged(config: &ReproduceConfig, stages: &Stages) -> (String, Vec<String>) {
    let log = Mutex::new(Vec::new());
    let record = |line: &str| log.lock().unwrap().push(line.to_string());
    let run = run_resumable(config, &record, stages).unwrap();
    (
        serde_json::to_string(&run.results).unwrap(),
        log.into_inner().unwrap(),
    )
}

#[test]
fn a_rerun_continues_from_the_saved_stages() {
    let config = tiny();
    let dir = std::env::temp_dir().join(format!("uail-stages-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let stages = Stages::open(&dir, &config).unwrap();
    let (first, _) = run_logged(&config, &stages);
    for name in [
        "config.json",
        "seed-0.json",
        "first.json",
        "table1.json",
        "roc.json",
        "curves.json",
    ] {
        assert!(dir.join(name).is_file(), "{name}");
    }

    // A run stopped after Table II: the later stages are missing.
    for name in ["table1.json", "roc.json", "curves.json"] {
        std::fs::remove_file(dir.join(name)).unwrap();
    }
    let stages = Stages::open(&dir, &config).unwrap();
    let (again, log) = run_logged(&config, &stages);
    assert_eq!(again, first);
    assert!(
        log.iter().any(|l| l.contains("saved stage reused")),
        "{log:?}"
    );
    assert!(
        !log.iter().any(|l| l.contains("passive demonstrations")),
        "{log:?}"
    );
    assert!(log.iter().any(|l| l.contains("Table I")), "{log:?}");

    // Everything saved: nothing is recomputed.
    let (third, log) = run_logged(&config, &stages);
    assert_eq!(third, first);
    assert!(
        !log.iter()
            .any(|l| l.contains("Table I") || l.contains("learning curve")),
        "{log:?}"
    );

    // Another configuration is refused, not mixed in.
    let mut other = config.clone();
    other.extra_frames = 400;
    let err = Stages::open(&dir, &other).unwrap_err();
    assert!(err.to_string().contains("another configuration"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}
