//! Driving-environment throughput: ego frames per second on one thread with
//! 20 NPC cars, for the feature and the camera observation modes.
//!
//! `cargo bench --bench env`

use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use uail::drive::bench::{record_expert, replay};
use uail::drive::{DriveConfig, DriveEnv, ObservationMode};

fn env_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("drive_env_step");
    group.throughput(Throughput::Elements(1));
    for (name, mode) in [
        ("features_20npc", ObservationMode::Features),
        ("camera_20npc", ObservationMode::Camera),
    ] {
        for town in ["town1", "town2"] {
            let cfg = DriveConfig {
                town: town.into(),
                npcs: 20,
                observation: mode,
                ..Default::default()
            };
            let recorded = record_expert(&cfg, 0, 20_000).unwrap();
            let mut env = DriveEnv::new(cfg).unwrap();
            group.bench_function(format!("{name}/{town}"), |b| {
                b.iter_custom(|iters| {
                    let start = Instant::now();
                    replay(&mut env, &recorded, iters as usize).unwrap();
                    start.elapsed()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, env_step);
criterion_main!(benches);
