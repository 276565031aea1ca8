//! Saved networks load back to the same function; bad files are clear errors.

use uail::env::Observation;
use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use uail::rng::rng_from_seed;
use uail::Error;

fn dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("uail-nn-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn round_trip_gives_identical_samples() {
    for image in [None, Some([1, 12, 12])] {
        let config = NetworkConfig {
            hidden: vec![16, 8],
            head_hidden: vec![4],
            ..NetworkConfig::default()
        };
        let shape = InputShape {
            features: 3,
            image,
            actions: 2,
        };
        let mut original = NetworkPolicy::init(config, shape, ActionConfig::default(), 9).unwrap();
        let stem = dir("rt").join(if image.is_some() {
            "camera"
        } else {
            "features"
        });
        original.save(&stem).unwrap();
        assert!(stem.with_extension("mpk").exists() && stem.with_extension("json").exists());
        let mut loaded = NetworkPolicy::load(&stem).unwrap();
        assert_eq!(loaded.config(), original.config());
        assert_eq!(loaded.shape(), original.shape());
        let obs = Observation {
            features: vec![0.1, -0.4, 0.9],
            image: image.map(|_| uail::env::Image {
                channels: 1,
                height: 12,
                width: 12,
                pixels: (0..144).map(|i| (i * 13 % 256) as u8).collect(),
            }),
            command: 1,
        };
        let a = original.sample(&obs, 20, &mut rng_from_seed(4)).unwrap();
        let b = loaded.sample(&obs, 20, &mut rng_from_seed(4)).unwrap();
        assert_eq!(a, b);
    }
}

#[test]
fn bad_files_name_the_file() {
    let shape = InputShape {
        features: 3,
        image: None,
        actions: 2,
    };
    let policy =
        NetworkPolicy::init(NetworkConfig::default(), shape, ActionConfig::default(), 1).unwrap();
    let d = dir("bad");
    let stem = d.join("net");
    policy.save(&stem).unwrap();

    // Missing files.
    assert!(matches!(
        NetworkPolicy::load(d.join("nothing")),
        Err(Error::Io { .. })
    ));
    // Garbage parameters.
    std::fs::write(stem.with_extension("mpk"), b"not a record").unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(matches!(err, Error::InvalidFile { .. }), "{err}");
    assert!(err.to_string().contains("net.mpk"), "{err}");
    // Parameters of another architecture.
    policy.save(&stem).unwrap();
    let other = NetworkPolicy::init(
        NetworkConfig {
            hidden: vec![7],
            ..NetworkConfig::default()
        },
        shape,
        ActionConfig::default(),
        1,
    )
    .unwrap();
    other.save(d.join("other")).unwrap();
    std::fs::copy(d.join("other.mpk"), stem.with_extension("mpk")).unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(matches!(err, Error::InvalidFile { .. }), "{err}");
    // Malformed and unknown JSON fields.
    policy.save(&stem).unwrap();
    let json = std::fs::read_to_string(stem.with_extension("json")).unwrap();
    std::fs::write(
        stem.with_extension("json"),
        json.replace("\"format\"", "\"bogus\": 1, \"format\""),
    )
    .unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(
        err.to_string().contains("net.json") && err.to_string().contains("bogus"),
        "{err}"
    );
    std::fs::write(stem.with_extension("json"), "{").unwrap();
    assert!(matches!(
        NetworkPolicy::load(&stem),
        Err(Error::InvalidFile { .. })
    ));
}
