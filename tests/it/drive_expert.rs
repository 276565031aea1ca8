//! The expert on the benchmark suites (acceptance of issue 3).

use uail::drive::benchmark::{run_suite, Driver, Suite, SuiteConfig};
use uail::drive::{ExpertConfig, Style};

fn suite(
    town: &str,
    suite: Suite,
    episodes: usize,
    driver: Driver,
) -> uail::drive::benchmark::SuiteReport {
    run_suite(&SuiteConfig {
        town: town.into(),
        suite,
        episodes,
        driver,
        seed: 11,
        ..Default::default()
    })
    .unwrap()
}

/// The acceptance figures (100 episodes per town, all weathers, traffic);
/// `uail eval --town town1 --episodes 100 --json` prints the same run.
#[test]
fn acceptance_intersections_100_episodes_per_town() {
    for town in ["town1", "town2"] {
        let r = suite(
            town,
            Suite::Intersections,
            100,
            Driver::Expert(ExpertConfig::default()),
        );
        let s = &r.report.summary;
        println!(
            "{town}: success {:.3} km {:.3} infractions {:?} km/infraction {}",
            s.success_rate, s.distance_km, s.infractions, s.km_per_infraction_text
        );
        for e in r
            .report
            .episodes
            .iter()
            .filter(|e| !e.success || !e.infractions.values().all(|&c| c == 0))
        {
            println!("  failed/infraction: {e:?}");
        }
        assert!(s.success_rate >= 0.98);
        assert_eq!(s.total_infractions, 0);
    }
}

#[test]
fn expert_drives_intersections_cleanly() {
    for town in ["town1", "town2"] {
        let r = suite(
            town,
            Suite::Intersections,
            18,
            Driver::Expert(ExpertConfig::default()),
        );
        let s = &r.report.summary;
        for e in r
            .report
            .episodes
            .iter()
            .filter(|e| !e.success || e.infractions.values().any(|&c| c > 0))
        {
            println!("{town}: {e:?}");
        }
        assert!(s.success_rate >= 0.95, "{town}: {s:?}");
        assert_eq!(s.total_infractions, 0, "{town}: {s:?}");
    }
}

#[test]
fn every_style_drives_cleanly() {
    for style in [Style::Cautious, Style::Sporty] {
        let cfg = ExpertConfig {
            style,
            ..Default::default()
        };
        let r = suite("town2", Suite::Intersections, 9, Driver::Expert(cfg));
        let s = &r.report.summary;
        assert!(s.success_rate >= 0.88, "{style:?}: {s:?}");
        assert_eq!(s.total_infractions, 0, "{style:?}: {s:?}");
    }
}

#[test]
fn zero_and_random_agents_fail() {
    let zero = suite("town2", Suite::Intersections, 9, Driver::Zero);
    assert_eq!(zero.report.summary.successes, 0);
    let random = suite("town2", Suite::Intersections, 9, Driver::Random);
    assert!(random.report.summary.success_rate < 0.2);
    assert!(
        random.report.summary.total_infractions > 0,
        "{:?}",
        random.report.summary
    );
}
