//! The label-efficiency comparison end to end, at a tiny size: every output,
//! a user's gate from the config and one from code, verdicts, and the same
//! bytes on a rerun.

use uail::aggregation::{AggregationPolicy, Dagger};
use uail::reproduce::{
    run_with_gates, write_outputs, CustomGate, EfficiencyConfig, GateKind, GateSpec,
    ReproduceConfig, Results,
};

fn tiny() -> ReproduceConfig {
    let mut config = ReproduceConfig::quick();
    config.passive_frames = 1_200;
    config.extra_frames = 200;
    config.eval_episodes = 3;
    config.table1_frames = 120;
    config.roc_episodes = 3;
    config.curve_rounds = 1;
    config.curve_labels = 100;
    config.training.epochs = 1;
    let mut e = EfficiencyConfig::quick();
    e.seeds = vec![0, 1];
    e.passive_frames = 900;
    e.starter_frames = 300;
    e.budgets = vec![100, 200];
    e.eval_episodes = 4;
    e.algorithms = ["BC (passive)", "Stochastic mix", "UAIL"]
        .map(String::from)
        .to_vec();
    e.extra_gates = vec![GateSpec {
        name: "UAIL, T = 3".into(),
        gate: GateKind::Uail {
            window: 3,
            target_rate: 0.4,
        },
    }];
    e.fig3_seeds = 1;
    e.fig3_episodes = 3;
    e.bootstrap.resamples = 200;
    config.efficiency = Some(e);
    config
}

fn mine() -> CustomGate {
    CustomGate {
        name: "My gate".into(),
        make: Box::new(|_| {
            Ok(Box::new(Dagger::stochastic_mixing(0.2)?) as Box<dyn AggregationPolicy>)
        }),
    }
}

#[test]
fn a_tiny_comparison_writes_curves_and_verdicts_and_repeats_exactly() {
    let config = tiny();
    let dir = std::env::temp_dir().join(format!("uail-efficiency-tiny-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let steps = std::sync::Mutex::new(Vec::new());
    let outcome = run_with_gates(&config, &[mine()], &|_| {}, &|done, total| {
        steps.lock().unwrap().push((done, total))
    })
    .unwrap();
    write_outputs(&outcome, &dir).unwrap();
    let png = std::fs::metadata(dir.join("label_efficiency.png")).unwrap();
    assert!(png.len() > 1_000);
    let written = std::fs::read_to_string(dir.join("results.json")).unwrap();
    let results: Results = serde_json::from_str(&written).unwrap();
    let eff = results.efficiency.as_ref().unwrap();
    let names: Vec<&str> = eff
        .summary
        .curves
        .iter()
        .map(|c| c.algorithm.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "BC (passive)",
            "Stochastic mix",
            "UAIL",
            "UAIL, T = 3",
            "My gate"
        ]
    );
    // Paired: every entrant of a seed drove the same number of episodes;
    // behaviour cloning holds exactly starter + budget frames.
    for seed in &eff.seeds {
        for curve in &seed.curves {
            for (point, budget) in curve.points.iter().zip([100, 200]) {
                assert_eq!(point.town1.success.len(), 4);
                assert_eq!(point.town2.km.len(), 4);
                if curve.algorithm == "BC (passive)" {
                    assert_eq!(point.frames, seed.starter_frames + budget);
                    assert_eq!(point.effort.labels, 0);
                } else {
                    assert_eq!(
                        point.frames,
                        seed.starter_frames + budget,
                        "{}",
                        curve.algorithm
                    );
                    assert_eq!(point.effort.labels, budget);
                }
            }
        }
    }
    for c in &eff.summary.curves {
        assert!(c.auc_town1.lo <= c.auc_town1.hi);
        assert_eq!(c.auc_vs_reference_town1.is_none(), c.algorithm == "UAIL");
        for p in &c.points {
            assert!(p.success_town2.lo <= p.success_town2.estimate + 1e-12);
            assert!(p.success_town2.estimate <= p.success_town2.hi + 1e-12);
        }
    }
    assert!(eff.claims.len() >= 10);
    let report = std::fs::read_to_string(dir.join("REPORT.md")).unwrap();
    assert!(report.contains("## Verdicts"));
    assert!(report.contains("| My gate |"));
    assert!(report.contains("![Label efficiency](label_efficiency.png)"));
    let steps = steps.into_inner().unwrap();
    let total = config.efficiency.as_ref().unwrap().steps(1);
    assert_eq!(steps.last(), Some(&(total, total)));
    assert!(steps.windows(2).all(|w| w[1].0 == w[0].0 + 1));

    // Same configuration, same bytes, report included.
    let again = run_with_gates(&config, &[mine()], &|_| {}, &|_, _| {}).unwrap();
    let dir2 = dir.join("again");
    write_outputs(&again, &dir2).unwrap();
    for file in ["results.json", "REPORT.md"] {
        assert_eq!(
            std::fs::read(dir.join(file)).unwrap(),
            std::fs::read(dir2.join(file)).unwrap(),
            "{file}"
        );
    }
    std::fs::remove_dir_all(dir).unwrap();
}
