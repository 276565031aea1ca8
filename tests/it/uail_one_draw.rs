//! Issue 17 item 7: with MC-Dropout, the agent's action in a frame is the
//! mode of the very samples that U scores in that frame (one draw per frame).

use uail::aggregation::{
    AggregationPolicy, Budget, Collector, Decision, GateInput, Uail, UailConfig,
};
use uail::dataset::Dataset;
use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use uail::rng::UailRng;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{mode_action, McDropout, PaperScore, Samples};
use uail::Result;

/// UAIL's gate, recording what it was shown each frame.
struct Recording {
    inner: Uail,
    seen: Vec<(Vec<f32>, Samples)>,
}

impl AggregationPolicy for Recording {
    fn name(&self) -> &str {
        "recording-uail"
    }
    fn uses_uncertainty(&self) -> bool {
        true
    }
    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        let samples = input
            .uncertainty
            .as_ref()
            .expect("UAIL gets samples")
            .samples;
        self.seen
            .push((input.agent_action.to_vec(), samples.clone()));
        self.inner.decide(input, rng)
    }
}

#[test]
fn uail_acts_on_the_samples_it_scores() {
    let shape = InputShape {
        features: 3,
        image: None,
        actions: 1,
    };
    let config = NetworkConfig {
        hidden: vec![32, 32],
        num_commands: 1,
        ..NetworkConfig::default()
    };
    let action = ActionConfig::default();
    let binning = action.binning;
    let policy = NetworkPolicy::init(config, shape, action, 3).unwrap();
    let mut estimator = McDropout::new(policy.clone(), 20).unwrap();
    let mut agent = policy;
    let score = PaperScore::default();
    // η = ∞: the agent drives every frame, so each frame's action is the agent's.
    let mut gate = Recording {
        inner: Uail::new(UailConfig {
            eta: f64::INFINITY,
            window: 5,
        })
        .unwrap(),
        seen: Vec::new(),
    };
    let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
    let mut expert = PointLaneExpert::default();
    let mut dataset = Dataset::default();
    let stats = Collector::new(&mut env, &mut expert)
        .collect(
            &mut agent,
            Some((&mut estimator, &score)),
            &mut gate,
            &Budget::frames(60),
            0,
            5,
            &mut dataset,
        )
        .unwrap();
    assert_eq!(stats.frames, 60);
    assert_eq!(gate.seen.len(), 60);
    for (step, (action, samples)) in gate.seen.iter().enumerate() {
        let mode: Vec<f32> = mode_action(&binning, samples)
            .into_iter()
            .map(|x| x.clamp(-1.0, 1.0))
            .collect();
        assert_eq!(
            action, &mode,
            "frame {step}: the action is not the mode of U's samples"
        );
    }
}
