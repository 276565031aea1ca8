//! A new algorithm from existing parts: UAIL's windowed-uncertainty gate
//! decides where the expert *must* drive; elsewhere DAgger's stochastic
//! mixing shares control. Run: `cargo run --release --example compose_gate`.
use uail::aggregation::*;
use uail::{policy::LinearLearner, rng::UailRng, tasks::*, testing, uncertainty::*};

/// Expert when UAIL's window sum reaches η, else a β-coin as in DAgger.
struct UncertainMixing(Uail, Dagger);

impl AggregationPolicy for UncertainMixing {
    fn name(&self) -> &str {
        "uncertain-mixing"
    }
    fn uses_uncertainty(&self) -> bool {
        true
    }
    fn prepare_round(&mut self, c: RoundContext<'_>) -> uail::Result<()> {
        self.1.prepare_round(c)
    }
    fn begin_episode(&mut self, seed: u64) {
        self.0.begin_episode(seed)
    }
    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> uail::Result<Decision> {
        let uail = self.0.decide(input, rng)?; // always updates the window
        let mixed = self.1.decide(input, rng)?; // always draws: the rng stream stays aligned
        Ok(if uail.controller == Controller::Expert {
            uail
        } else {
            mixed
        })
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let make = || {
        UncertainMixing(
            Uail::new(UailConfig {
                eta: 2e-4,
                window: 5,
            })
            .unwrap(),
            Dagger::stochastic_mixing(0.8).unwrap(),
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
