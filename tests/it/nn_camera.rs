//! The camera trunk learns from images plus a speed feature.

use uail::dataset::{Dataset, Episode, Frame};
use uail::env::{Image, Observation};
use uail::policy::network::{ActionConfig, ActionMode, ConvLayer, NetworkConfig};
use uail::policy::{Learner, NetworkLearner, NetworkLearnerConfig, Policy};

/// A 1x16x16 image with a bright 2-pixel column at `col`; the label steers
/// towards it, throttle is read from the speed feature.
fn frame(col: usize, speed: f32, step: usize) -> Frame {
    let mut image = Image::zeros(1, 16, 16);
    for r in 0..16 {
        for c in col..(col + 2).min(16) {
            image.pixels[r * 16 + c] = 255;
        }
    }
    let steer = (col as f32 - 7.0) / 7.0;
    let obs = Observation {
        features: vec![speed],
        image: Some(image),
        command: (step % 4) as u8,
    };
    Frame::expert(obs, vec![steer, 1.0 - speed], step)
}

fn data(offset: usize, n: usize) -> Dataset {
    let mut e = Episode::new(offset as u64);
    for i in 0..n {
        let k = i + offset;
        e.push(frame((k * 7) % 15, ((k * 3) % 10) as f32 / 10.0, i));
    }
    Dataset::from_episodes([e]).unwrap()
}

#[test]
fn camera_network_beats_a_constant_predictor() {
    let train = data(0, 400);
    let test = data(1000, 60);
    let config = NetworkLearnerConfig {
        network: NetworkConfig {
            hidden: vec![32],
            conv: vec![
                ConvLayer {
                    channels: 8,
                    kernel: 3,
                    stride: 2,
                },
                ConvLayer {
                    channels: 8,
                    kernel: 3,
                    stride: 2,
                },
            ],
            dropout_fc: 0.1,
            dropout_conv: 0.05,
            ..NetworkConfig::default()
        },
        epochs: 25,
        batch_size: 32,
        action: ActionConfig {
            mode: ActionMode::Deterministic,
            ..ActionConfig::default()
        },
        ..NetworkLearnerConfig::default()
    };
    let mut policy = NetworkLearner::new(config).unwrap().fit(&train, 3).unwrap();
    assert!(policy.has_fast_path());
    let frames: Vec<&Frame> = test.frames().collect();
    let obs: Vec<Observation> = frames.iter().map(|f| f.observation.clone()).collect();
    let actions = policy.act_batch(&obs).unwrap();
    let mean_label = train.frames().map(|f| f.label[0]).sum::<f32>() / train.len() as f32;
    let (mut err, mut base) = (0.0f32, 0.0f32);
    for (f, a) in frames.iter().zip(&actions) {
        err += (f.label[0] - a[0]).powi(2);
        base += (f.label[0] - mean_label).powi(2);
    }
    println!(
        "camera steer MSE {:.4} vs constant {:.4}",
        err / 60.0,
        base / 60.0
    );
    assert!(err < 0.3 * base, "steer MSE {err} vs constant {base}");
}
