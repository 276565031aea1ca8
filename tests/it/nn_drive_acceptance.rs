//! Issue 4's acceptance on the bundled driving simulator: the branched
//! network learns to drive from expert data, and its MC-Dropout score is
//! higher where it was not trained (the paper's Table I trend).
//!
//! The quick test runs with the suite; the full measurement prints the
//! figures reported in docs/PERFORMANCE.md:
//! `cargo test --release --test nn_drive_acceptance -- --nocapture`

use std::sync::Mutex;

use rand::Rng;
use uail::dataset::{Dataset, Episode, Frame};
use uail::drive::benchmark::{run_suite, run_suite_with, Driver, Suite, SuiteConfig};
use uail::drive::weather::{Weather, WeatherSet};
use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
use uail::env::{Environment, Observation};
use uail::eval::{Agent, PolicyAgent};
use uail::expert::Expert;
use uail::policy::network::{ActionConfig, ActionMode, NetworkConfig, NetworkPolicy};
use uail::policy::{Learner, NetworkLearner, NetworkLearnerConfig, Policy};
use uail::rng::{derive_seed, rng_from_seed};
use uail::uncertainty::{PaperScore, Samples, UncertaintyScore};

/// Expert demonstrations in `town`, cycling through `weathers`. With
/// `noise > 0` the executed steering is perturbed (DART-style: the label is
/// always the expert's clean action), so the data cover recoveries.
fn demonstrations(
    town: &str,
    weathers: &[Weather],
    episodes: u64,
    seed: u64,
    noise: f32,
) -> Dataset {
    let mut out = Vec::new();
    let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    for e in 0..episodes {
        let weather = weathers[e as usize % weathers.len()];
        let mut env = DriveEnv::new(DriveConfig {
            town: town.into(),
            weather,
            npcs: 20,
            ..Default::default()
        })
        .unwrap();
        let s = derive_seed(seed, e);
        let mut rng = rng_from_seed(s ^ 0xD1);
        let mut obs = env.reset(s).unwrap();
        expert.reset(s);
        let mut episode = Episode::new(e);
        let mut push = 0.0f32;
        for step in 0..600 {
            let label = expert.act(&env).unwrap();
            if noise > 0.0 && step % 10 == 0 {
                push = rng.random_range(-noise..noise);
            }
            let executed = vec![(label[0] + push).clamp(-1.0, 1.0), label[1]];
            let mut frame = Frame::expert(obs, label, step);
            frame.executed = executed.clone();
            episode.push(frame);
            let st = env.step(&executed).unwrap();
            let done = st.done();
            obs = st.observation;
            if done {
                break;
            }
        }
        out.push(episode);
    }
    Dataset::from_episodes(out).unwrap()
}

fn learner(epochs: usize) -> NetworkLearner {
    NetworkLearner::new(NetworkLearnerConfig {
        network: NetworkConfig::default(),
        epochs,
        batch_size: 128,
        action: ActionConfig {
            mode: ActionMode::Deterministic,
            ..ActionConfig::default()
        },
        ..NetworkLearnerConfig::default()
    })
    .unwrap()
}

/// (network steering MSE, constant-predictor steering MSE) on `held_out`.
fn steering_errors(policy: &mut NetworkPolicy, train: &Dataset, held_out: &Dataset) -> (f64, f64) {
    let frames: Vec<&Frame> = held_out.frames().collect();
    let obs: Vec<Observation> = frames.iter().map(|f| f.observation.clone()).collect();
    let actions = policy.act_batch(&obs).unwrap();
    let mean = train.frames().map(|f| f64::from(f.label[0])).sum::<f64>() / train.len() as f64;
    let n = frames.len() as f64;
    let net = frames
        .iter()
        .zip(&actions)
        .map(|(f, a)| f64::from(f.label[0] - a[0]).powi(2))
        .sum::<f64>()
        / n;
    let constant = frames
        .iter()
        .map(|f| (f64::from(f.label[0]) - mean).powi(2))
        .sum::<f64>()
        / n;
    (net, constant)
}

#[test]
fn network_steers_better_than_a_constant_on_held_out_drives() {
    let train = demonstrations("town1", &Weather::TRAIN, 30, 1, 0.3);
    let held_out = demonstrations("town1", &Weather::TRAIN, 4, 1000, 0.0);
    let mut policy = learner(15).fit(&train, 2).unwrap();
    let (net, constant) = steering_errors(&mut policy, &train, &held_out);
    println!("held-out steering MSE: network {net:.5}, constant {constant:.5}");
    assert!(net < 0.5 * constant, "network {net} vs constant {constant}");
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Per-frame paper scores while the learned policy drives `episodes` random
/// routes in `town` under `weather`; returns (all scores, scores by command).
fn scores_while_driving(
    policy: &NetworkPolicy,
    town: &str,
    weather: Weather,
    episodes: u64,
    seed: u64,
) -> (Vec<f64>, [Vec<f64>; 4]) {
    let score = PaperScore::default();
    let mut driver = policy.clone().with_action(ActionConfig::default()).unwrap();
    let mut sampler = policy.clone();
    let mut all = Vec::new();
    let mut by_command: [Vec<f64>; 4] = Default::default();
    for e in 0..episodes {
        let mut env = DriveEnv::new(DriveConfig {
            town: town.into(),
            weather,
            npcs: 20,
            ..Default::default()
        })
        .unwrap();
        let s = derive_seed(seed, e);
        let mut obs = env.reset(s).unwrap();
        driver.reset(s);
        let mut rng = rng_from_seed(s ^ 0x5C);
        let mut previous: Option<Samples> = None;
        for _ in 0..400 {
            let samples = sampler.sample(&obs, 20, &mut rng).unwrap();
            let u = score.score(&samples, previous.as_ref()).unwrap();
            all.push(u);
            by_command[usize::from(obs.command).min(3)].push(u);
            previous = Some(samples);
            let st = env.step(&driver.act(&obs).unwrap()).unwrap();
            let done = st.done();
            obs = st.observation;
            if done {
                break;
            }
        }
    }
    (all, by_command)
}

#[test]
fn driving_acceptance_figures() {
    let t = std::time::Instant::now();
    let train = demonstrations("town1", &Weather::TRAIN, 120, 1, 0.3);
    let held_out = demonstrations("town1", &Weather::TRAIN, 20, 1000, 0.0);
    println!(
        "train frames {}, held-out frames {} ({:.0?})",
        train.len(),
        held_out.len(),
        t.elapsed()
    );
    let mut l = learner(30);
    let fit_start = std::time::Instant::now();
    let mut policy = l.fit(&train, 2).unwrap();
    let fit_s = fit_start.elapsed().as_secs_f64();
    // Each epoch draws ceil(train / batch) batches of 128 (balanced sampling).
    let train_frames = train.len() - (train.len() as f64 * 0.1).floor() as usize;
    let samples = l.history().len() * train_frames.div_ceil(128) * 128;
    println!(
        "trained {} epochs in {fit_s:.1} s ({:.0} samples/s); last validation MSE {:?}",
        l.history().len(),
        samples as f64 / fit_s,
        l.history().last().and_then(|h| h.validation)
    );
    let (net, constant) = steering_errors(&mut policy, &train, &held_out);
    println!(
        "held-out steering MSE (town1, seen weather): network {net:.5}, constant {constant:.5}"
    );
    assert!(net < 0.2 * constant);

    let suite = |town: &str| SuiteConfig {
        town: town.into(),
        suite: Suite::Intersections,
        episodes: 60,
        weathers: WeatherSet::Train,
        seed: 11,
        ..Default::default()
    };
    let mut learned_success = Vec::new();
    for mode in [ActionMode::Deterministic, ActionMode::Mode] {
        let agent = Mutex::new(
            policy
                .clone()
                .with_action(ActionConfig {
                    mode,
                    ..ActionConfig::default()
                })
                .unwrap(),
        );
        let learned = run_suite_with(
            &suite("town1"),
            "network",
            || -> Box<dyn Agent<DriveEnv> + Send> {
                Box::new(PolicyAgent(agent.lock().unwrap().clone()))
            },
        )
        .unwrap();
        let s = &learned.report.summary;
        println!(
            "intersections town1 ({mode:?}): success {:.3} ({}/{}), {:.3} km, infractions {:?}",
            s.success_rate, s.successes, s.episodes, s.distance_km, s.infractions
        );
        learned_success.push(s.success_rate);
    }
    let zero = run_suite(&SuiteConfig {
        driver: Driver::Zero,
        ..suite("town1")
    })
    .unwrap();
    let z = &zero.report.summary;
    println!(
        "intersections town1 (zero policy): success {:.3} ({}/{}), {:.3} km, infractions {:?}",
        z.success_rate, z.successes, z.episodes, z.distance_km, z.infractions
    );
    assert!(learned_success.iter().all(|&s| s > z.success_rate));

    let names = ["follow", "left", "right", "straight"];
    let mut medians = Vec::new();
    for (town, weather, label) in [
        ("town1", Weather::ClearNoon, "town1 seen (clear_noon)"),
        (
            "town1",
            Weather::CloudyAfterRain,
            "town1 unseen (cloudy_after_rain)",
        ),
        ("town2", Weather::ClearNoon, "town2 seen (clear_noon)"),
        (
            "town2",
            Weather::SoftRainSunset,
            "town2 unseen (soft_rain_sunset)",
        ),
    ] {
        let (all, by_command) = scores_while_driving(&policy, town, weather, 20, 77);
        let per: Vec<String> = by_command
            .iter()
            .zip(names)
            .map(|(v, n)| {
                if v.is_empty() {
                    format!("{n} -")
                } else {
                    format!("{n} {:.4}", median(v.clone()))
                }
            })
            .collect();
        println!(
            "median U {label}: {:.4} over {} frames [{}]",
            median(all.clone()),
            all.len(),
            per.join(", ")
        );
        medians.push(median(all));
    }
    // Table I's trend: the seen town and weather is the least uncertain.
    assert!(medians[1..].iter().all(|&m| m > medians[0]), "{medians:?}");
    println!("total {:.0?}", t.elapsed());
}
