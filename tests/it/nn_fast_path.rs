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
