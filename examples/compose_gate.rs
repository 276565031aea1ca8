//! A new algorithm from existing parts: UAIL's windowed-uncertainty gate
//! decides where the expert *must* drive; elsewhere DAgger's stochastic
//! mixing shares control. `Either` forwards every hook to both parts, so the
//! target-rate UAIL is calibrated each round as it would be alone.
//! Run: `cargo run --release --example compose_gate`.
use uail::aggregation::*;
use uail::{policy::LinearLearner, tasks::*, testing, uncertainty::*};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let make = || {
        // UAIL's η follows a 10% target rate, recalibrated every round even
        // inside the composite; elsewhere a coin lets the agent drive 80% of frames.
        Either::new(
            Uail::new(UailConfig {
                eta: 2e-4,
                window: 5,
            })
            .and_then(|g| g.with_target_rate(0.1, HeldOut::Training))
            .expect("valid UAIL parameters"),
            Dagger::stochastic_mixing(0.8).expect("valid β"),
        )
    };
    let report = testing::check_gate(
        &testing::PointLaneBed::default(),
        make,
        &testing::ConformanceConfig::default(),
    )?;
    println!("conformance passed on {} frames", report.frames);
    let mut a = Aggregator::new(
        PointLane::new(PointLaneConfig::default())?,
        PointLaneExpert::default(),
        LinearLearner::default(),
        make(),
    )
    .with_uncertainty(Bootstrap::new(LinearLearner::default(), 5)?, SampleVariance);
    let mut data = a.demonstrations(Budget::frames(400), 1)?;
    let out = a.run(
        &mut data,
        &AggregationConfig {
            rounds: 3,
            budget: Budget::frames(2_000),
            ..Default::default()
        },
    )?;
    let t = out.total();
    println!(
        "{} frames, expert drove {:.1}%, {} switches, {} infractions",
        t.frames,
        100.0 * t.expert_share(),
        t.switches,
        t.infractions
    );
    Ok(())
}
