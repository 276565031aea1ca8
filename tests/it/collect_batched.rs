//! Issue 13 item 4: the batched collector (K environments in lockstep, one
//! estimator call per step, lanes on rayon) gives exactly the sequential
//! collector's dataset, sink calls and statistics with the same seeds.

use proptest::prelude::*;
use uail::aggregation::{
    AggregationPolicy, BatchedCollector, BehaviorCloning, BetaSchedule, Both, Budget, Collector,
    Dagger, Dart, Either, EnsembleDagger, EnsembleDaggerConfig, FirstThen, HeadingNoise, HgDagger,
    HgDaggerConfig, OnBadValue, RoundStats, Speculation, Uail, UailConfig, Windowed,
};
use uail::dataset::{Dataset, Episode, EpisodeSink};
use uail::drive::{DriveConfig, ExpertConfig, Town, Weather};
use uail::env::{Environment, Observation, Step};
use uail::expert::Expert;
use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use uail::policy::Policy;
use uail::reproduce::{CycleExpert, WeatherCycle};
use uail::rng::episode_seed;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{McDropout, PaperScore, UncertaintyEstimator, UncertaintyScore};
use uail::Result;

/// A sink that records every call: the episode and the statistics it came with.
#[derive(Default, Debug, PartialEq)]
struct Log {
    dataset: Dataset,
    calls: Vec<(Episode, RoundStats)>,
}

impl EpisodeSink for Log {
    fn next_episode_id(&self) -> u64 {
        self.dataset.next_episode_id() + 5
    }
    fn accept(&mut self, episode: Episode, progress: &RoundStats) -> Result<()> {
        self.calls.push((episode.clone(), progress.clone()));
        self.dataset.accept(episode, progress)
    }
}

/// Point-lane with a glitch: at step `seed % period` of some episodes the
/// observation turns NaN (exercises the drop-frame and error paths); with
/// `varied`, episodes are also truncated after [`varied_length`] steps.
#[derive(Clone)]
struct Glitchy {
    inner: PointLane,
    period: u64,
    at: Option<u64>,
    step: u64,
    varied: bool,
    length: Option<u64>,
}

/// A third of the episodes 150 steps, the others 1 to 12.
fn varied_length(seed: u64) -> u64 {
    if (seed >> 5).is_multiple_of(3) {
        150
    } else {
        1 + (seed >> 9) % 12
    }
}

impl Glitchy {
    fn new(period: u64) -> Self {
        Glitchy {
            inner: PointLane::new(PointLaneConfig::default()).unwrap(),
            period,
            at: None,
            step: 0,
            varied: false,
            length: None,
        }
    }
    fn varied() -> Self {
        Glitchy {
            varied: true,
            ..Glitchy::new(0)
        }
    }
    fn poison(&self, mut o: Observation) -> Observation {
        if self.at == Some(self.step) {
            o.features[0] = f32::NAN;
        }
        o
    }
}

impl Environment for Glitchy {
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn reset(&mut self, seed: u64) -> Result<Observation> {
        // A third of the episodes glitch, somewhere in their first `period` steps.
        self.at = (self.period > 0 && seed.is_multiple_of(3)).then(|| (seed >> 8) % self.period);
        self.step = 0;
        self.length = self.varied.then(|| varied_length(seed));
        let o = self.inner.reset(seed)?;
        Ok(self.poison(o))
    }
    fn step(&mut self, action: &[f32]) -> Result<Step> {
        let mut step = self.inner.step(action)?;
        self.step += 1;
        step.truncated |= self.length.is_some_and(|l| self.step >= l);
        step.observation = self.poison(step.observation);
        Ok(step)
    }
}

#[derive(Clone, Default)]
struct GlitchyExpert(PointLaneExpert);

impl Expert<Glitchy> for GlitchyExpert {
    fn reset(&mut self, seed: u64) {
        Expert::<PointLane>::reset(&mut self.0, seed)
    }
    fn act(&mut self, env: &Glitchy) -> Result<Vec<f32>> {
        self.0.act(&env.inner)
    }
    fn on_control_change(&mut self, in_control: bool) {
        Expert::<PointLane>::on_control_change(&mut self.0, in_control)
    }
}

fn network(features: usize, actions: usize, commands: usize) -> NetworkPolicy {
    let shape = InputShape {
        features,
        image: None,
        actions,
    };
    let config = NetworkConfig {
        hidden: vec![32, 32],
        num_commands: commands,
        ..NetworkConfig::default()
    };
    NetworkPolicy::init(config, shape, ActionConfig::default(), 3).unwrap()
}

type Outcome = (Result<RoundStats>, Log);

fn describe(r: &Result<RoundStats>) -> String {
    match r {
        Ok(s) => format!("{s:?}"),
        Err(e) => format!("error: {e}"),
    }
}

fn assert_same(a: &Outcome, b: &Outcome, what: &str) {
    assert_eq!(describe(&a.0), describe(&b.0), "{what}: statistics");
    assert_eq!(a.1.calls.len(), b.1.calls.len(), "{what}: sink calls");
    for (i, (x, y)) in a.1.calls.iter().zip(&b.1.calls).enumerate() {
        assert_eq!(x, y, "{what}: sink call {i}");
    }
    assert_eq!(a.1.dataset, b.1.dataset, "{what}: dataset");
}

/// The sequential round on a fresh environment and expert.
#[allow(clippy::too_many_arguments)]
fn sequential<E: Environment, X: Expert<E>>(
    mut env: E,
    mut expert: X,
    policy: &NetworkPolicy,
    estimator: &McDropout,
    score: &PaperScore,
    gate: &mut dyn AggregationPolicy,
    budget: &Budget,
    seed: u64,
    on_bad: OnBadValue,
) -> Outcome {
    let mut log = Log::default();
    let mut policy = policy.clone();
    let mut estimator = estimator.clone();
    let uncertainty = gate.uses_uncertainty().then_some((
        &mut estimator as &mut dyn UncertaintyEstimator,
        score as &dyn UncertaintyScore,
    ));
    let r = Collector::new(&mut env, &mut expert)
        .on_bad_value(on_bad)
        .collect(&mut policy, uncertainty, gate, budget, 2, seed, &mut log);
    (r, log)
}

#[allow(clippy::too_many_arguments)]
fn batched<E: Environment + Send, X: Expert<E> + Send>(
    envs: Vec<E>,
    experts: Vec<X>,
    threads: usize,
    policy: &NetworkPolicy,
    estimator: &McDropout,
    score: &PaperScore,
    gate: &mut dyn AggregationPolicy,
    budget: &Budget,
    seed: u64,
    on_bad: OnBadValue,
) -> Outcome {
    let parts = (policy, estimator, score);
    let run = (threads, on_bad, Speculation::default());
    batched_with(envs, experts, parts, gate, budget, seed, run).0
}

/// [`batched`] with a choice of [`Speculation`]; also gives `frames_run`.
fn batched_with<E: Environment + Send, X: Expert<E> + Send>(
    envs: Vec<E>,
    experts: Vec<X>,
    (policy, estimator, score): (&NetworkPolicy, &McDropout, &PaperScore),
    gate: &mut dyn AggregationPolicy,
    budget: &Budget,
    seed: u64,
    (threads, on_bad, speculation): (usize, OnBadValue, Speculation),
) -> (Outcome, usize) {
    let mut log = Log::default();
    let mut policy = policy.clone();
    let mut estimator = estimator.clone();
    let uncertainty = gate.uses_uncertainty().then_some((
        &mut estimator as &mut dyn UncertaintyEstimator,
        score as &(dyn UncertaintyScore + Sync),
    ));
    let mut collector = BatchedCollector::new(envs, experts)
        .unwrap()
        .threads(threads)
        .unwrap()
        .on_bad_value(on_bad)
        .speculation(speculation);
    let r = collector.collect(&mut policy, uncertainty, gate, budget, 2, seed, &mut log);
    ((r, log), collector.frames_run())
}

/// The gates compared, freshly built (each run gets its own).
/// Builds a fresh gate.
type MakeGate = Box<dyn Fn() -> Box<dyn AggregationPolicy>>;

fn gates(eta: f64) -> Vec<(&'static str, MakeGate)> {
    vec![
        (
            "uail",
            Box::new(move || Box::new(Uail::new(UailConfig { eta, window: 5 }).unwrap())),
        ),
        (
            "dagger",
            Box::new(|| Box::new(Dagger::new(BetaSchedule::Constant(0.5)).unwrap())),
        ),
        ("bc", Box::new(|| Box::new(BehaviorCloning))),
        (
            "dart-heading",
            Box::new(|| Box::new(Dart::heading(HeadingNoise::default()).unwrap())),
        ),
        (
            "hg-dagger (margins only)",
            Box::new(|| {
                Box::new(
                    HgDagger::new(HgDaggerConfig {
                        learn_threshold: false,
                        takeover_margin: 0.05,
                        handback_margin: 0.04,
                        ..HgDaggerConfig::default()
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "ensemble-dagger",
            Box::new(|| {
                Box::new(
                    EnsembleDagger::new(EnsembleDaggerConfig {
                        tau: 0.05,
                        chi: 0.3,
                        label_all: false,
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "either(uail, dagger)",
            Box::new(move || {
                Box::new(Either::new(
                    Uail::new(UailConfig { eta, window: 5 }).unwrap(),
                    Dagger::new(BetaSchedule::Constant(0.8)).unwrap(),
                ))
            }),
        ),
        (
            "both(windowed ensemble-dagger, dagger) then dagger",
            Box::new(|| {
                let windowed = Windowed::new(
                    EnsembleDagger::new(EnsembleDaggerConfig {
                        tau: 0.05,
                        chi: 1.0,
                        label_all: true,
                    })
                    .unwrap(),
                    4,
                )
                .unwrap();
                let both = Both::new(windowed, Dagger::new(BetaSchedule::Constant(0.3)).unwrap());
                Box::new(FirstThen::new(
                    both,
                    5,
                    Dagger::new(BetaSchedule::Constant(0.6)).unwrap(),
                ))
            }),
        ),
        (
            // Learns τ across episodes: not forkable, runs sequentially.
            "hg-dagger (learned threshold)",
            Box::new(|| Box::new(HgDagger::new(HgDaggerConfig::default()).unwrap())),
        ),
    ]
}

/// η for UAIL that splits the frames between agent and expert: the median
/// windowed score of a run where the agent always drives.
fn median_eta(policy: &NetworkPolicy, estimator: &McDropout, score: &PaperScore) -> f64 {
    let mut gate = Uail::new(UailConfig {
        eta: f64::INFINITY,
        window: 5,
    })
    .unwrap();
    let (r, log) = sequential(
        Glitchy::new(0),
        GlitchyExpert::default(),
        policy,
        estimator,
        score,
        &mut gate,
        &Budget::frames(400),
        1,
        OnBadValue::Fail,
    );
    r.unwrap();
    let mut scores: Vec<f64> = log.dataset.frames().filter_map(|f| f.uncertainty).collect();
    scores.sort_by(f64::total_cmp);
    5.0 * scores[scores.len() / 2]
}

#[test]
fn batched_equals_sequential_for_every_gate_budget_k_and_thread_count() {
    let policy = network(3, 1, 1);
    let estimator = McDropout::new(policy.clone(), 20).unwrap();
    let score = PaperScore::default();
    let eta = median_eta(&policy, &estimator, &score);
    let budgets = [
        // Labels run out mid-episode (point-lane episodes are 200 steps).
        Budget::labels(137, 3000),
        // Frames run out mid-episode.
        Budget::frames(1_111),
        // Truncated episodes, a frame budget that ends inside one.
        Budget {
            labels: None,
            frames: 905,
            max_episode_steps: Some(60),
        },
    ];
    let mut batched_rounds = 0;
    for (name, make) in gates(eta) {
        for budget in &budgets {
            for seed in [4, 11] {
                let mut gate = make();
                let reference = sequential(
                    Glitchy::new(0),
                    GlitchyExpert::default(),
                    &policy,
                    &estimator,
                    &score,
                    gate.as_mut(),
                    budget,
                    seed,
                    OnBadValue::Fail,
                );
                let stats = reference.0.as_ref().unwrap();
                assert!(stats.frames > 0);
                if name == "uail" {
                    assert!(
                        stats.expert_frames > 0 && stats.agent_frames > 0,
                        "η = {eta} should split the frames: {stats:?}"
                    );
                }
                for (k, threads) in [(1, 1), (3, 1), (64, 1), (3, 3), (64, 2)] {
                    let mut gate = make();
                    let (p, e, g) = (&*policy_ref(&policy), &estimator, gate.as_ref());
                    if BatchedCollector::<Glitchy, GlitchyExpert>::is_batched(
                        p,
                        Some(e as &dyn UncertaintyEstimator),
                        g,
                    ) {
                        batched_rounds += 1;
                    } else {
                        assert!(name.contains("learned"), "{name} should batch");
                    }
                    let got = batched(
                        vec![Glitchy::new(0); k],
                        vec![GlitchyExpert::default(); k],
                        threads,
                        &policy,
                        &estimator,
                        &score,
                        gate.as_mut(),
                        budget,
                        seed,
                        OnBadValue::Fail,
                    );
                    assert_same(
                        &reference,
                        &got,
                        &format!("{name}, {budget:?}, seed {seed}, K = {k}, {threads} threads"),
                    );
                }
            }
        }
    }
    assert!(batched_rounds >= 8 * 3 * 2 * 5);
}

fn policy_ref(p: &NetworkPolicy) -> Box<dyn Policy> {
    Box::new(p.clone())
}

#[test]
fn bad_values_are_dropped_or_fail_at_the_same_frame() {
    let policy = network(3, 1, 1);
    let estimator = McDropout::new(policy.clone(), 20).unwrap();
    let score = PaperScore::default();
    for on_bad in [OnBadValue::DropFrame, OnBadValue::Fail] {
        for budget in [Budget::labels(1_500, 4_000), Budget::frames(2_500)] {
            let make = || {
                Uail::new(UailConfig {
                    eta: 2.0,
                    window: 5,
                })
                .unwrap()
            };
            let reference = sequential(
                Glitchy::new(150),
                GlitchyExpert::default(),
                &policy,
                &estimator,
                &score,
                &mut make(),
                &budget,
                21,
                on_bad,
            );
            match on_bad {
                OnBadValue::DropFrame => {
                    assert!(reference.0.as_ref().unwrap().dropped_frames > 0)
                }
                OnBadValue::Fail => assert!(reference.0.is_err()),
            }
            for (k, threads) in [(1, 1), (5, 1), (64, 2)] {
                let got = batched(
                    vec![Glitchy::new(150); k],
                    vec![GlitchyExpert::default(); k],
                    threads,
                    &policy,
                    &estimator,
                    &score,
                    &mut make(),
                    &budget,
                    21,
                    on_bad,
                );
                assert_same(
                    &reference,
                    &got,
                    &format!("{on_bad:?}, {budget:?}, K = {k}"),
                );
            }
        }
    }
}

#[test]
fn batched_equals_sequential_in_the_driving_simulator() {
    let town = Town::named_or_file("town1").unwrap();
    let drive = DriveConfig::default();
    let world = || WeatherCycle::new(&town, &drive, 8, &Weather::TRAIN).unwrap();
    let expert = || CycleExpert::new(ExpertConfig::default()).unwrap();
    let features = world().reset(0).unwrap().features.len();
    let policy = network(features, 2, 4);
    let estimator = McDropout::new(policy.clone(), 20).unwrap();
    let score = PaperScore::default();
    let budget = Budget {
        labels: Some(500),
        frames: 700,
        max_episode_steps: Some(150),
    };
    for eta in [0.5, 3.0] {
        let make = || Uail::new(UailConfig { eta, window: 5 }).unwrap();
        let reference = sequential(
            world(),
            expert(),
            &policy,
            &estimator,
            &score,
            &mut make(),
            &budget,
            9,
            OnBadValue::Fail,
        );
        reference.0.as_ref().unwrap();
        for (k, threads) in [(3, 1), (8, 2)] {
            let got = batched(
                (0..k).map(|_| world()).collect(),
                (0..k).map(|_| expert()).collect(),
                threads,
                &policy,
                &estimator,
                &score,
                &mut make(),
                &budget,
                9,
                OnBadValue::Fail,
            );
            assert_same(&reference, &got, &format!("drive, η = {eta}, K = {k}"));
        }
    }
}

/// The speculation cap: with 200-step episodes and a budget of 1,111
/// frames, starting every idle lane (`Bound`) runs thousands of frames to
/// keep 1,111; the estimate starts only the episodes the budget can use
/// (two alone, then four: 400 + 3 · 200 frames before the last) and holds
/// the last one at frame 111 until the three before it end, so not one frame
/// is wasted, and the round is the same.
#[test]
fn estimated_speculation_runs_fewer_frames_for_the_same_round() {
    let policy = network(3, 1, 1);
    let estimator = McDropout::new(policy.clone(), 4).unwrap();
    let score = PaperScore::default();
    let parts = (&policy, &estimator, &score);
    let budget = Budget::frames(1_111);
    // The expert drives every frame: every episode runs its 200 steps.
    let make = || Dagger::new(BetaSchedule::Constant(1.0)).unwrap();
    let reference = sequential(
        Glitchy::new(0),
        GlitchyExpert::default(),
        &policy,
        &estimator,
        &score,
        &mut make(),
        &budget,
        5,
        OnBadValue::Fail,
    );
    assert_eq!(reference.0.as_ref().unwrap().frames, 1_111);
    let run = |k: usize, threads: usize, speculation: Speculation| {
        let (got, frames_run) = batched_with(
            vec![Glitchy::new(0); k],
            vec![GlitchyExpert::default(); k],
            parts,
            &mut make(),
            &budget,
            5,
            (threads, OnBadValue::Fail, speculation),
        );
        assert_same(&reference, &got, &format!("{speculation:?}, K = {k}"));
        frames_run
    };
    for (k, threads) in [(64, 1), (16, 2)] {
        let bound = run(k, threads, Speculation::Bound);
        let estimated = run(k, threads, Speculation::Estimated);
        assert!(bound > 2_000, "K = {k}: bound ran {bound}");
        assert_eq!(estimated, 1_111, "K = {k} (bound ran {bound})");
    }
}

/// When the mean ended episode overstates what is left (one long episode
/// first, then short ones), the estimate blocks every start while a lane
/// runs; once none runs it is the exact bound again, so the round goes on one
/// episode at a time, never stalls, and runs not one frame it discards.
#[test]
fn estimated_speculation_never_stalls_when_the_estimate_overshoots() {
    let policy = network(3, 1, 1);
    let estimator = McDropout::new(policy.clone(), 4).unwrap();
    let score = PaperScore::default();
    let parts = (&policy, &estimator, &score);
    let length = |s: u64, k: usize| varied_length(episode_seed(s, 2, k));
    // A seed whose first episode is long (150 steps), the next ten short,
    // and the next five at least 20 frames together. With a budget of 170
    // every start beside a running episode would overshoot by the estimate
    // (at least 150 + j frames after j short episodes, a mean of at least
    // (150 + j) / (j + 1): more than the 20 - j or fewer left, for any j),
    // and episodes 6 and 7 are never needed.
    let seed = (0..100_000u64)
        .find(|&s| {
            length(s, 0) == 150
                && (1..=10).all(|k| length(s, k) < 13)
                && (1..=5).map(|k| length(s, k)).sum::<u64>() >= 20
        })
        .unwrap();
    let budget = Budget::frames(170);
    // The expert drives every frame: no episode ends before its length.
    let make = || Dagger::new(BetaSchedule::Constant(1.0)).unwrap();
    let reference = sequential(
        Glitchy::varied(),
        GlitchyExpert::default(),
        &policy,
        &estimator,
        &score,
        &mut make(),
        &budget,
        seed,
        OnBadValue::Fail,
    );
    let stats = reference.0.as_ref().unwrap();
    assert_eq!(stats.frames, 170);
    assert!(stats.episodes >= 3, "{stats:?}");
    for speculation in [Speculation::Estimated, Speculation::Bound] {
        let (got, frames_run) = batched_with(
            vec![Glitchy::varied(); 8],
            vec![GlitchyExpert::default(); 8],
            parts,
            &mut make(),
            &budget,
            seed,
            (1, OnBadValue::Fail, speculation),
        );
        assert_same(&reference, &got, &format!("{speculation:?}"));
        if speculation == Speculation::Estimated {
            assert_eq!(frames_run, 170);
        } else {
            assert!(frames_run > 170, "bound ran {frames_run}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn any_budget_any_k(
        seed in 0u64..1000,
        k in 1usize..40,
        frames in 1usize..1500,
        labels in proptest::option::of(1usize..800),
        steps in proptest::option::of(1usize..250),
        beta in 0.0f64..=1.0,
        varied in any::<bool>(),
        bound in any::<bool>(),
    ) {
        let policy = network(3, 1, 1);
        let estimator = McDropout::new(policy.clone(), 4).unwrap();
        let score = PaperScore::default();
        let budget = Budget { labels, frames, max_episode_steps: steps };
        let make = || Dagger::new(BetaSchedule::Constant(beta)).unwrap();
        let env = || if varied { Glitchy::varied() } else { Glitchy::new(0) };
        let speculation = if bound { Speculation::Bound } else { Speculation::Estimated };
        let reference = sequential(
            env(), GlitchyExpert::default(), &policy, &estimator, &score,
            &mut make(), &budget, seed, OnBadValue::Fail,
        );
        let (got, frames_run) = batched_with(
            vec![env(); k], vec![GlitchyExpert::default(); k],
            (&policy, &estimator, &score), &mut make(), &budget, seed,
            (1, OnBadValue::Fail, speculation),
        );
        prop_assert_eq!(describe(&reference.0), describe(&got.0));
        prop_assert_eq!(&reference.1, &got.1);
        let stats = reference.0.as_ref().unwrap();
        prop_assert!(frames_run >= stats.frames);
    }
}

/// `uail collect --envs K` writes the dataset `--envs 1` writes, for the
/// task, gate and thread counts the command offers.
#[test]
fn collect_command_with_several_environments_writes_the_same_dataset() {
    let run = |name: &str, extra: &[&str]| {
        let out = crate::common::fresh_dir("batched", name);
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_uail"))
            .args([
                "collect", "--frames", "900", "--labels", "500", "--seed", "3",
            ])
            .args(extra)
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(status.success(), "{name}");
        let dataset = Dataset::load(&out).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        dataset
    };
    for algorithm in ["dagger", "uail"] {
        let gate = ["--algorithm", algorithm];
        let one = run(&format!("{algorithm}-1"), &gate);
        assert!(!one.is_empty());
        for (k, threads) in [("7", "1"), ("32", "2")] {
            let many = run(
                &format!("{algorithm}-{k}"),
                &[&gate[..], &["--envs", k, "--threads", threads]].concat(),
            );
            assert_eq!(one, many, "{algorithm}, --envs {k} --threads {threads}");
        }
    }
}

/// `uail bench collect --json` reports both collectors for both observation
/// modes, and that the batched rounds equalled the sequential ones.
#[test]
fn bench_collect_reports_identical_rounds() {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_uail"))
        .args(["bench", "collect", "--envs", "3", "--feature-frames", "400"])
        .args(["--camera-frames", "30", "--repeats", "1", "--json"])
        .output()
        .unwrap();
    assert!(output.status.success());
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["identical"], true);
    let rates = report["rates"].as_array().unwrap();
    assert_eq!(rates.len(), 4);
    for rate in rates {
        let frames = rate["frames"].as_u64().unwrap();
        let run = rate["frames_run"].as_u64().unwrap();
        assert!(rate["frames_per_second"].as_f64().unwrap() > 0.0);
        assert!(run >= frames, "{rate}");
        let expected = if rate["observation"] == "features" {
            400
        } else {
            30
        };
        assert_eq!(frames, expected, "{rate}");
    }
}
