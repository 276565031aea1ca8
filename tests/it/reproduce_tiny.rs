//! The reproduction pipeline end to end, at a tiny size.

use uail::reproduce::{run, write_outputs, ReproduceConfig, Results};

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
    // The label-efficiency comparison has its own test (reproduce_efficiency).
    config.efficiency = None;
    config
}

#[test]
fn a_tiny_protocol_writes_every_output_and_repeats_exactly() {
    let config = tiny();
    let dir = std::env::temp_dir().join(format!("uail-reproduce-tiny-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let outcome = run(&config, &|_| {}).unwrap();
    write_outputs(&outcome, &dir).unwrap();
    for file in [
        "results.json",
        "REPORT.md",
        "fig3_roc.png",
        "learning_curves.png",
        "fig4_town2_map.png",
    ] {
        let meta = std::fs::metadata(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(meta.len() > 100, "{file} is nearly empty");
    }
    let written = std::fs::read_to_string(dir.join("results.json")).unwrap();
    let results: Results = serde_json::from_str(&written).unwrap();
    assert_eq!(
        written,
        serde_json::to_string_pretty(&outcome.results).unwrap() + "\n"
    );
    let names: Vec<&str> = results.table2.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "Passive (full)",
            "Baseline",
            "Starter set",
            "Active filter",
            "Stochastic mix",
            "Random noise",
            "UAIL"
        ]
    );
    assert_eq!(results.table2_extra.len(), 5);
    assert_eq!(results.table1.rows.len(), 5);
    // Every collected dataset holds the starter set plus exactly M new labels.
    let seed = &results.seeds[0];
    for row in &seed.datasets[1..] {
        if row.name != "Starter set" {
            assert_eq!(
                row.frames,
                seed.starter_frames + config.extra_frames,
                "{}",
                row.name
            );
        }
    }
    let report = std::fs::read_to_string(dir.join("REPORT.md")).unwrap();
    assert!(report.contains("| UAIL |") && report.contains("13.83 %"));

    // Same configuration, same bytes.
    let again = run(&config, &|_| {}).unwrap();
    assert_eq!(
        serde_json::to_string(&again.results).unwrap(),
        serde_json::to_string(&outcome.results).unwrap()
    );
    std::fs::remove_dir_all(dir).unwrap();
}
