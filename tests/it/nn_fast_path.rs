//! The hand-written sampling path equals burn's forward pass on the same masks.

use uail::env::{Image, Observation};
use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use uail::rng::rng_from_seed;

fn observations(n: usize, features: usize, commands: u8) -> Vec<Observation> {
    (0..n)
        .map(|i| Observation {
            features: (0..features)
                .map(|j| ((i * 7 + j * 3) % 11) as f32 / 5.0 - 1.0)
                .collect(),
            image: None,
            command: (i % commands as usize) as u8,
        })
        .collect()
}

fn assert_close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
            "row value {i}: fast {x} vs burn {y}"
        );
    }
}

#[test]
fn fast_path_matches_burn_on_the_same_masks() {
    for (hidden, head_hidden, p) in [
        (vec![128, 128], vec![], 0.5),
        (vec![32], vec![16], 0.2),
        (vec![64, 32, 16], vec![8, 8], 0.3),
        (vec![], vec![], 0.5),
        (vec![128, 128], vec![], 0.0),
        // Widths that leave partial weight blocks (tiles of 16, 32 or 64).
        (vec![200, 72], vec![40], 0.5),
    ] {
        let config = NetworkConfig {
            hidden,
            head_hidden,
            dropout_fc: p,
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 16,
            image: None,
            actions: 2,
        };
        let mut policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 11).unwrap();
        assert!(policy.has_fast_path());
        let obs = observations(5, 16, 4);
        let copies = 20;
        let masks = policy
            .plan()
            .draw(obs.len() * copies, &mut rng_from_seed(3));
        let fast = policy.forward_masked(&obs, copies, &masks).unwrap();
        let burn = policy.forward_masked_burn(&obs, copies, &masks).unwrap();
        assert_close(&fast, &burn);
        // Sampling draws exactly these masks from the generator.
        let sets = policy
            .sample_batch(&obs, copies, &mut rng_from_seed(3))
            .unwrap();
        let sampled: Vec<f32> = sets.iter().flat_map(|s| s.values().to_vec()).collect();
        assert_eq!(sampled, fast);
    }
}

fn camera_observation(
    features: usize,
    [c, h, w]: [usize; 3],
    seed: usize,
    command: u8,
) -> Observation {
    let mut image = Image::zeros(c, h, w);
    for (i, p) in image.pixels.iter_mut().enumerate() {
        *p = ((i + seed) * 37 % 256) as u8;
    }
    Observation {
        features: (0..features).map(|j| 0.3 - 0.2 * j as f32).collect(),
        image: Some(image),
        command,
    }
}

#[test]
fn camera_fast_path_matches_burn_on_the_same_masks() {
    for (conv, hidden, head_hidden, image) in [
        (NetworkConfig::default().conv, vec![32], vec![], [3, 24, 32]),
        (
            NetworkConfig::default().conv,
            vec![128, 128],
            vec![],
            [3, 64, 64],
        ),
        (
            vec![uail::policy::network::ConvLayer {
                channels: 4,
                kernel: 3,
                stride: 1,
            }],
            vec![16],
            vec![8],
            [1, 9, 11],
        ),
    ] {
        let config = NetworkConfig {
            conv,
            hidden,
            head_hidden,
            dropout_conv: 0.2,
            dropout_fc: 0.5,
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 2,
            image: Some(image),
            actions: 2,
        };
        let mut policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 7).unwrap();
        assert!(policy.has_fast_path());
        let obs: Vec<Observation> = (0..3)
            .map(|i| camera_observation(2, image, i, i as u8))
            .collect();
        let copies = 5;
        let masks = policy
            .plan()
            .draw(obs.len() * copies, &mut rng_from_seed(2));
        let fast = policy.forward_masked(&obs, copies, &masks).unwrap();
        let burn = policy.forward_masked_burn(&obs, copies, &masks).unwrap();
        assert_close(&fast, &burn);
        assert!(
            fast.iter().any(|&v| v != fast[0]),
            "masks should spread the outputs"
        );
    }
}

#[test]
fn camera_network_samples_are_seeded() {
    let config = NetworkConfig {
        hidden: vec![32],
        ..NetworkConfig::default()
    };
    let shape = InputShape {
        features: 1,
        image: Some([3, 24, 32]),
        actions: 2,
    };
    let mut policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 5).unwrap();
    let obs = camera_observation(1, [3, 24, 32], 0, 2);
    let a = policy.sample(&obs, 20, &mut rng_from_seed(1)).unwrap();
    let b = policy.sample(&obs, 20, &mut rng_from_seed(1)).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.len(), 20);
    // Threads sampling at once, each with its own clone and generator, agree
    // with the single-threaded samples.
    let threaded: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..3)
            .map(|_| {
                let mut clone = policy.clone();
                let obs = obs.clone();
                scope.spawn(move || clone.sample(&obs, 20, &mut rng_from_seed(1)).unwrap())
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(threaded.iter().all(|t| *t == a));
    let distinct: std::collections::HashSet<u32> = a.column(0).map(f32::to_bits).collect();
    assert!(
        distinct.len() > 10,
        "conv and fc dropout should spread the samples"
    );
    // A wrong image shape is refused with a clear error.
    let mut bad = obs.clone();
    bad.image = Some(Image::zeros(3, 10, 10));
    let err = policy.sample(&bad, 20, &mut rng_from_seed(1)).unwrap_err();
    assert!(err.to_string().contains("3x24x32"), "{err}");
}

#[test]
fn masks_of_another_network_are_refused() {
    let shape = InputShape {
        features: 16,
        image: None,
        actions: 2,
    };
    let mut a =
        NetworkPolicy::init(NetworkConfig::default(), shape, ActionConfig::default(), 1).unwrap();
    let b = NetworkPolicy::init(
        NetworkConfig {
            hidden: vec![64, 32],
            ..NetworkConfig::default()
        },
        shape,
        ActionConfig::default(),
        1,
    )
    .unwrap();
    let obs = observations(2, 16, 4);
    let masks = b.plan().draw(2 * 20, &mut rng_from_seed(0));
    assert!(a.forward_masked(&obs, 20, &masks).is_err());
    assert!(a.forward_masked_burn(&obs, 20, &masks).is_err());
    let short = a.plan().draw(20, &mut rng_from_seed(0));
    assert!(a.forward_masked(&obs, 20, &short).is_err());
}

fn conv(channels: usize, kernel: usize, stride: usize) -> uail::policy::network::ConvLayer {
    uail::policy::network::ConvLayer {
        channels,
        kernel,
        stride,
    }
}

/// The camera path's other branches: a third convolution (scattered per
/// sample), no conv dropout, conv dropout above 1/2 (kept inputs instead of
/// dropped ones), and no trunk (the heads read the maps).
#[test]
fn camera_fast_path_matches_burn_on_other_shapes() {
    for (convs, hidden, head_hidden, p_conv, image) in [
        (
            vec![conv(4, 3, 1), conv(8, 3, 2), conv(6, 2, 1)],
            vec![16],
            vec![],
            0.2,
            [3, 24, 32],
        ),
        (
            NetworkConfig::default().conv,
            vec![32],
            vec![],
            0.0,
            [3, 24, 32],
        ),
        (
            vec![conv(5, 3, 2), conv(12, 3, 1)],
            vec![8],
            vec![],
            0.6,
            [2, 15, 17],
        ),
        (
            vec![conv(4, 3, 2), conv(9, 3, 2)],
            vec![],
            vec![8],
            0.3,
            [3, 24, 32],
        ),
        (vec![conv(4, 3, 2)], vec![], vec![], 0.3, [3, 24, 32]),
    ] {
        let config = NetworkConfig {
            conv: convs,
            hidden,
            head_hidden,
            dropout_conv: p_conv,
            dropout_fc: 0.5,
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 3,
            image: Some(image),
            actions: 2,
        };
        let mut policy =
            NetworkPolicy::init(config.clone(), shape, ActionConfig::default(), 9).unwrap();
        assert!(policy.has_fast_path());
        let obs: Vec<Observation> = (0..3)
            .map(|i| camera_observation(3, image, i, (3 - i) as u8))
            .collect();
        let copies = 6;
        let masks = policy
            .plan()
            .draw(obs.len() * copies, &mut rng_from_seed(4));
        let fast = policy.forward_masked(&obs, copies, &masks).unwrap();
        let burn = policy.forward_masked_burn(&obs, copies, &masks).unwrap();
        assert_close(&fast, &burn);
        assert!(
            fast.iter().any(|&v| v != fast[0]),
            "{config:?}: masks should spread the outputs"
        );
    }
}

/// `sample_each` (one forward pass for all lanes, each lane's masks from
/// its own generator) gives every lane the very bits `sample` gives it
/// alone, and leaves every generator where `sample` leaves it.
fn assert_lanes_equal_single_samples(policy: &mut NetworkPolicy, obs: &[Observation], n: usize) {
    use uail::rng::rand::Rng;
    let refs: Vec<&Observation> = obs.iter().collect();
    let mut lane_rngs: Vec<_> = (0..obs.len())
        .map(|i| rng_from_seed(100 + i as u64))
        .collect();
    let mut rng_refs: Vec<_> = lane_rngs.iter_mut().collect();
    let lanes = policy.sample_each(&refs, n, &mut rng_refs);
    assert_eq!(lanes.len(), obs.len());
    for (i, (o, lane)) in obs.iter().zip(lanes).enumerate() {
        let mut rng = rng_from_seed(100 + i as u64);
        let alone = policy.sample(o, n, &mut rng).unwrap();
        let lane = lane.unwrap();
        let bits = |s: &uail::samples::Samples| -> Vec<u32> {
            s.values().iter().map(|v| v.to_bits()).collect()
        };
        assert_eq!(bits(&lane), bits(&alone), "lane {i}");
        assert_eq!(
            lane_rngs[i].random::<u64>(),
            rng.random::<u64>(),
            "lane {i}'s generator"
        );
    }
}

#[test]
fn batched_forward_equals_one_observation_at_a_time_bit_for_bit() {
    for (hidden, head_hidden) in [
        (vec![128, 128], vec![]),
        (vec![200, 72], vec![40]),
        (vec![], vec![24]),
        (vec![64], vec![]),
    ] {
        let config = NetworkConfig {
            hidden,
            head_hidden,
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 16,
            image: None,
            actions: 2,
        };
        let mut policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 12).unwrap();
        assert_lanes_equal_single_samples(&mut policy, &observations(37, 16, 4), 20);
    }
    for (convs, hidden, image, lanes) in [
        (
            NetworkConfig::default().conv,
            vec![128, 128],
            [3, 64, 64],
            3,
        ),
        // More lanes than one pass of the camera path takes (16).
        (NetworkConfig::default().conv, vec![32], [3, 24, 32], 19),
        (
            vec![conv(4, 3, 1), conv(8, 3, 2), conv(6, 2, 1)],
            vec![16],
            [3, 24, 32],
            5,
        ),
    ] {
        let config = NetworkConfig {
            conv: convs,
            hidden,
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 5,
            image: Some(image),
            actions: 2,
        };
        let mut policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 13).unwrap();
        let obs: Vec<Observation> = (0..lanes)
            .map(|i| camera_observation(5, image, i, (i % 4) as u8))
            .collect();
        assert_lanes_equal_single_samples(&mut policy, &obs, 20);
    }
}

#[test]
fn a_bad_lane_gets_its_own_error_and_the_others_their_samples() {
    let shape = InputShape {
        features: 16,
        image: None,
        actions: 2,
    };
    let mut policy =
        NetworkPolicy::init(NetworkConfig::default(), shape, ActionConfig::default(), 2).unwrap();
    let mut obs = observations(3, 16, 4);
    obs[1].features.pop();
    let refs: Vec<&Observation> = obs.iter().collect();
    let mut rngs: Vec<_> = (0..3).map(|i| rng_from_seed(i as u64)).collect();
    let mut rng_refs: Vec<_> = rngs.iter_mut().collect();
    let lanes = policy.sample_each(&refs, 20, &mut rng_refs);
    let alone: Vec<_> = obs
        .iter()
        .enumerate()
        .map(|(i, o)| policy.sample(o, 20, &mut rng_from_seed(i as u64)))
        .collect();
    assert_eq!(lanes[0].as_ref().unwrap(), alone[0].as_ref().unwrap());
    assert_eq!(lanes[2].as_ref().unwrap(), alone[2].as_ref().unwrap());
    assert_eq!(
        lanes[1].as_ref().unwrap_err().to_string(),
        alone[1].as_ref().unwrap_err().to_string()
    );
}
