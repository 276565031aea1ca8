//! The reproduction pipeline end to end, at a tiny size.

use uail::reproduce::{
    run, write_outputs, write_report, EfficiencyConfig, ReproduceConfig, Results,
};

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
    // `uail report`'s path: the saved results alone give the same report
    // and the same figures, the map from the frames they keep.
    let map = results.map.as_ref().expect("results.json keeps the map");
    assert!(!map.episodes.is_empty() && map.episodes.len() <= uail::reproduce::MAP_EPISODES);
    let again_dir = dir.join("re-rendered");
    write_report(&results, &again_dir).unwrap();
    for file in [
        "REPORT.md",
        "fig3_roc.png",
        "learning_curves.png",
        "fig4_town2_map.png",
    ] {
        let (a, b) = (dir.join(file), again_dir.join(file));
        assert_eq!(
            std::fs::read(a).unwrap(),
            std::fs::read(b).unwrap(),
            "{file}"
        );
    }
    // A results.json from before the map was kept still renders, without it.
    let mut without_map = results.clone();
    without_map.map = None;
    let older_dir = dir.join("older");
    write_report(&without_map, &older_dir).unwrap();
    assert!(older_dir.join("REPORT.md").exists());
    assert!(!older_dir.join("fig4_town2_map.png").exists());
    // Results that do not match their configuration, or carry a field no
    // version wrote, are refused before anything is drawn.
    let mut no_seeds = results.clone();
    no_seeds.seeds.clear();
    let e = write_report(&no_seeds, &dir.join("no-seeds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.seeds"), "{e}");
    assert!(!dir.join("no-seeds").exists());
    assert!(results.efficiency.is_none());
    let mut unmeasured = results.clone();
    unmeasured.config.efficiency = Some(EfficiencyConfig::quick());
    let e = write_report(&unmeasured, &dir.join("unmeasured"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("configured, not measured"), "{e}");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("results.json")).unwrap()).unwrap();
    json["seeds"][0]["surprise"] = serde_json::json!(1);
    let e = serde_json::from_value::<Results>(json)
        .unwrap_err()
        .to_string();
    assert!(e.contains("surprise"), "{e}");

    // Same configuration, same bytes.
    let again = run(&config, &|_| {}).unwrap();
    assert_eq!(
        serde_json::to_string(&again.results).unwrap(),
        serde_json::to_string(&outcome.results).unwrap()
    );
    std::fs::remove_dir_all(dir).unwrap();
}

/// The run's jobs (Table II's seeds, collections, trainings, studies, the
/// comparison's seeds and entrants) run on rayon's threads: one thread and three give the same
/// bytes.
#[test]
fn one_thread_and_three_give_the_same_results() {
    let mut config = tiny();
    config.training.epochs = 1;
    // Table II's seeds are jobs too.
    config.seeds = vec![0, 1];
    let mut e = EfficiencyConfig::quick();
    e.seeds = vec![0, 1];
    e.passive_frames = 900;
    e.starter_frames = 300;
    e.budgets = vec![100, 200];
    e.eval_episodes = 3;
    e.algorithms = ["BC (passive)", "Stochastic mix", "UAIL", "EnsembleDAgger"]
        .map(String::from)
        .to_vec();
    e.fig3_seeds = 2;
    e.fig3_episodes = 2;
    e.bootstrap.resamples = 200;
    config.efficiency = Some(e);
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let results = pool.install(|| run(&config, &|_| {})).unwrap().results;
        serde_json::to_string(&results).unwrap()
    };
    let one = on(1);
    assert!(one.contains("EnsembleDAgger") && one.contains("efficiency"));
    assert_eq!(on(3), one);
}
