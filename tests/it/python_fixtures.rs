//! The Rust side of the Python package's gate test: every gate decides a
//! fixed, seeded stream of frames here, straight through the library; the
//! inputs and decisions are the committed fixture
//! `python/tests/data/gates.json`, which the pytest suite replays through
//! `uail.gates` and `uail.scores` and must match exactly.
//!
//! Regenerate after a deliberate change of a gate:
//! `UAIL_WRITE_FIXTURES=1 cargo test --release --test it python_fixtures`.

use rand::Rng;
use serde_json::{json, Value};
use uail::aggregation::{
    AggregationPolicy, BehaviorCloning, Controller, Dagger, Dart, DartNoise, EnsembleDagger,
    EnsembleDaggerConfig, FrameUncertainty, GateInput, GaussianNoise, HeadingNoise, HgDagger,
    HgDaggerConfig, LazyDagger, LazyDaggerConfig, RoundContext, SafeDagger, SafeDaggerConfig,
    StepFeedback, ThriftyDagger, ThriftyDaggerConfig, Uail, UailConfig,
};
use uail::dataset::{Dataset, Episode, Frame};
use uail::env::Observation;
use uail::policy::Policy;
use uail::rng::{rng_from_seed, UailRng};
use uail::uncertainty::{PaperScore, Samples, UncertaintyEstimator, UncertaintyScore};

const FEATURES: usize = 6;
const SAMPLES: usize = 8;
const STEPS: usize = 60;
const OFFSETS: [[f32; 2]; 4] = [[0.0, 0.0], [0.25, -0.125], [-0.5, 0.0625], [0.125, 0.5]];

/// The fixture's policy: `[0.5 f0, -0.5 f1]` (exact in f32 on both sides).
struct HalfPolicy;
impl Policy for HalfPolicy {
    fn act(&mut self, o: &Observation) -> uail::Result<Vec<f32>> {
        Ok(vec![0.5 * o.features[0], -0.5 * o.features[1]])
    }
}

/// The fixture's sampler: `[f0, f1] + OFFSETS[k]`.
struct OffsetSampler;
impl UncertaintyEstimator for OffsetSampler {
    fn num_samples(&self) -> usize {
        OFFSETS.len()
    }
    fn sample(&mut self, o: &Observation, _rng: &mut UailRng) -> uail::Result<Samples> {
        let rows: Vec<Vec<f32>> = OFFSETS
            .iter()
            .map(|d| vec![o.features[0] + d[0], o.features[1] + d[1]])
            .collect();
        Samples::from_rows(&rows)
    }
}

fn round2(x: f32) -> f32 {
    // Values on a 1/64 grid keep the JSON short and exact.
    (x * 64.0).round() / 64.0
}

fn gates() -> Vec<(&'static str, Value, bool, Box<dyn AggregationPolicy>)> {
    vec![
        ("bc", json!({}), false, Box::new(BehaviorCloning)),
        (
            "uail",
            json!({"eta": 60.0, "window": 5}),
            false,
            Box::new(
                Uail::new(UailConfig {
                    eta: 60.0,
                    window: 5,
                })
                .unwrap(),
            ),
        ),
        (
            "dagger",
            json!({"beta": 0.5}),
            false,
            Box::new(Dagger::new(uail::aggregation::BetaSchedule::Constant(0.5)).unwrap()),
        ),
        (
            "dart",
            json!({"heading": {}}),
            false,
            Box::new(Dart::new(DartNoise::Heading(HeadingNoise::default())).unwrap()),
        ),
        (
            "dart",
            json!({"gaussian": {"scale": 1.0}}),
            true,
            Box::new(
                Dart::new(DartNoise::Gaussian(GaussianNoise {
                    scale: 1.0,
                    ..Default::default()
                }))
                .unwrap(),
            ),
        ),
        (
            "safe_dagger",
            json!({}),
            true,
            Box::new(SafeDagger::new(SafeDaggerConfig::default()).unwrap()),
        ),
        (
            "hg_dagger",
            json!({}),
            false,
            Box::new(HgDagger::new(HgDaggerConfig::default()).unwrap()),
        ),
        (
            "ensemble_dagger",
            json!({"tau": 0.3, "chi": 10.0, "label_all": false}),
            false,
            Box::new(
                EnsembleDagger::new(EnsembleDaggerConfig {
                    tau: 0.3,
                    chi: 10.0,
                    label_all: false,
                })
                .unwrap(),
            ),
        ),
        (
            "lazy_dagger",
            json!({}),
            true,
            Box::new(LazyDagger::new(LazyDaggerConfig::default()).unwrap()),
        ),
        (
            "thrifty_dagger",
            json!({}),
            true,
            Box::new(ThriftyDagger::new(ThriftyDaggerConfig::default()).unwrap()),
        ),
    ]
}

fn fixture() -> Value {
    let mut rng = rng_from_seed(0xF1C5);
    // The aggregated data that prepare_round sees.
    let mut prep_obs = Vec::new();
    let mut prep_labels = Vec::new();
    let mut episode = Episode::new(0);
    for i in 0..40 {
        let f: Vec<f32> = (0..FEATURES)
            .map(|_| round2(rng.random_range(-1.0..1.0)))
            .collect();
        // The policy `[0.5 f0, -0.5 f1]` is right where f0 > 0 and wrong
        // elsewhere, so the safety classifiers have something to learn.
        let label = if f[0] > 0.0 {
            vec![0.5 * f[0], -0.5 * f[1]]
        } else {
            vec![round2(0.5 * f[0] + 0.75), round2(-0.5 * f[1] - 0.75)]
        };
        prep_obs.push(f.clone());
        prep_labels.push(label.clone());
        episode.push(Frame::expert(Observation::from_features(f), label, i));
    }
    let dataset = Dataset::from_episodes([episode]).unwrap();
    // The frames: actions drift apart and samples spread out and back.
    let mut frames = Vec::new();
    for t in 0..STEPS {
        let features: Vec<f32> = (0..FEATURES)
            .map(|_| round2(rng.random_range(-1.0..1.0)))
            .collect();
        let expert = vec![
            round2(rng.random_range(-0.5..0.5)),
            round2(rng.random_range(-0.5..0.5)),
        ];
        let drift = if (t / 10) % 2 == 1 { 0.6 } else { 0.02 };
        let agent = vec![round2(expert[0] + drift), round2(expert[1] - drift * 0.5)];
        let spread = 0.05 + 0.4 * ((t as f32) / 8.0).sin().abs();
        let samples: Vec<Vec<f32>> = (0..SAMPLES)
            .map(|_| {
                vec![
                    round2((agent[0] + spread * rng.random_range(-1.0..1.0)).clamp(-1.0, 1.0)),
                    round2((agent[1] + spread * rng.random_range(-1.0..1.0)).clamp(-1.0, 1.0)),
                ]
            })
            .collect();
        let command = (t / 15) as u8 % 4;
        frames.push((features, agent, expert, samples, command));
    }
    let score = PaperScore::default();
    let mut scores = Vec::new();
    let mut previous: Option<Samples> = None;
    for (_, _, _, samples, _) in &frames {
        let s = Samples::from_rows(samples).unwrap();
        scores.push(score.score(&s, previous.as_ref()).unwrap());
        previous = Some(s);
    }
    let seed = 11u64;
    let mut cases = Vec::new();
    for (kind, params, prepare, mut gate) in gates() {
        if prepare {
            let mut policy = HalfPolicy;
            let mut sampler = OffsetSampler;
            gate.prepare_round(RoundContext {
                round: 0,
                dataset: &dataset,
                policy: &mut policy,
                estimator: Some(&mut sampler),
                score: Some(&score),
                seed: 3,
            })
            .unwrap();
        }
        gate.begin_episode(seed);
        let mut gate_rng = rng_from_seed(seed ^ 0x5EED);
        let mut previous_controller = None;
        let mut decisions = Vec::new();
        for (t, (features, agent, expert, samples, command)) in frames.iter().enumerate() {
            let observation = Observation {
                features: features.clone(),
                image: None,
                command: *command,
            };
            let s = Samples::from_rows(samples).unwrap();
            let input = GateInput {
                round: 0,
                episode_step: t,
                observation: &observation,
                agent_action: agent,
                expert_action: expert,
                uncertainty: Some(FrameUncertainty {
                    samples: &s,
                    score: scores[t],
                }),
                previous: previous_controller,
            };
            let d = gate.decide(&input, &mut gate_rng).unwrap();
            previous_controller = Some(d.controller);
            let executed = match (&d.perturbation, d.controller) {
                (Some(p), _) => p.clone(),
                (None, Controller::Agent) => agent.clone(),
                (None, Controller::Expert) => expert.clone(),
            };
            gate.observe(&StepFeedback {
                executed: &executed,
                events: &[],
                terminated: false,
                truncated: t + 1 == STEPS,
            });
            decisions.push(json!({
                "controller": if d.controller == Controller::Agent { "agent" } else { "expert" },
                "label": d.label,
                "perturbation": d.perturbation,
            }));
        }
        cases.push(json!({
            "gate": kind,
            "params": params,
            "prepare": prepare,
            "decisions": decisions,
        }));
    }
    json!({
        "note": "generated by tests/it/python_fixtures.rs; do not edit",
        "seed": seed,
        "prepare": {"observations": prep_obs, "labels": prep_labels, "offsets": OFFSETS, "seed": 3},
        "frames": frames.iter().zip(&scores).map(|((f, a, e, s, c), u)| json!({
            "features": f, "agent": a, "expert": e, "samples": s, "command": c, "score": u,
        })).collect::<Vec<_>>(),
        "cases": cases,
    })
}

#[test]
fn python_gate_fixture_matches_the_library() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("python/tests/data/gates.json");
    // Through the JSON text, as the committed file is read.
    let now: Value = serde_json::from_str(&serde_json::to_string(&fixture()).unwrap()).unwrap();
    // Every gate must decide both ways somewhere, or the fixture tests little.
    for case in now["cases"].as_array().unwrap() {
        let ds = case["decisions"].as_array().unwrap();
        let experts = ds.iter().filter(|d| d["controller"] == "expert").count();
        let gate = case["gate"].as_str().unwrap();
        if [
            "uail",
            "dagger",
            "hg_dagger",
            "ensemble_dagger",
            "safe_dagger",
        ]
        .contains(&gate)
        {
            assert!(
                experts > 0 && experts < ds.len(),
                "{gate} {}: expert drove {experts} of {} frames",
                case["params"],
                ds.len()
            );
        }
    }
    if std::env::var_os("UAIL_WRITE_FIXTURES").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap()).unwrap();
    }
    let committed: Value = serde_json::from_str(
        &std::fs::read_to_string(&path)
            .expect("python/tests/data/gates.json (regenerate with UAIL_WRITE_FIXTURES=1)"),
    )
    .unwrap();
    assert_eq!(
        committed, now,
        "the gates changed: regenerate python/tests/data/gates.json with UAIL_WRITE_FIXTURES=1"
    );
}
