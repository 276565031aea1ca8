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
        // One file, at exactly the path given.
        assert!(stem.is_file());
        assert!(!stem.with_extension("mpk").exists() && !stem.with_extension("json").exists());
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
    let good = std::fs::read(&stem).unwrap();
    let split = |bytes: &[u8]| {
        let first = bytes.iter().position(|&b| b == b'\n').unwrap();
        let second = first + 1 + bytes[first + 1..].iter().position(|&b| b == b'\n').unwrap();
        (
            bytes[..first + 1].to_vec(),
            String::from_utf8(bytes[first + 1..second].to_vec()).unwrap(),
            bytes[second + 1..].to_vec(),
        )
    };
    // A flipped byte in the parameters.
    let mut flipped = good.clone();
    let last = flipped.len() - 3;
    flipped[last] ^= 0x10;
    std::fs::write(&stem, &flipped).unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(matches!(err, Error::InvalidFile { .. }), "{err}");
    assert!(
        err.to_string().contains("net") && err.to_string().contains("checksum"),
        "{err}"
    );
    // Truncated.
    std::fs::write(&stem, &good[..good.len() - 10]).unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(err.to_string().contains("truncated"), "{err}");
    // Parameters of another architecture, with a checksum that matches them.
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
    let (magic, header, _) = split(&good);
    let (_, other_header, other_record) = split(&std::fs::read(d.join("other")).unwrap());
    let value: serde_json::Value = serde_json::from_str(&other_header).unwrap();
    let mut mixed: serde_json::Value = serde_json::from_str(&header).unwrap();
    mixed["parameters"] = value["parameters"].clone();
    let mut bytes = magic.clone();
    bytes.extend_from_slice(mixed.to_string().as_bytes());
    bytes.push(b'\n');
    bytes.extend_from_slice(&other_record);
    std::fs::write(&stem, &bytes).unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(err.to_string().contains("shapes do not match"), "{err}");
    // Unknown header fields.
    let mut bytes = magic.clone();
    bytes.extend_from_slice(
        header
            .replace("\"format\"", "\"bogus\":1,\"format\"")
            .as_bytes(),
    );
    bytes.push(b'\n');
    bytes.extend_from_slice(&split(&good).2);
    std::fs::write(&stem, &bytes).unwrap();
    let err = NetworkPolicy::load(&stem).unwrap_err();
    assert!(
        err.to_string().contains("net") && err.to_string().contains("bogus"),
        "{err}"
    );
    std::fs::write(&stem, "{").unwrap();
    assert!(matches!(
        NetworkPolicy::load(&stem),
        Err(Error::InvalidFile { .. })
    ));
    // A model of an older uail (STEM.json + STEM.mpk) is named as such.
    let old = d.join("old");
    std::fs::write(old.with_extension("json"), r#"{"format":1}"#).unwrap();
    std::fs::write(old.with_extension("mpk"), b"x").unwrap();
    let err = NetworkPolicy::load(&old).unwrap_err();
    assert!(err.to_string().contains("older uail"), "{err}");
    let err = NetworkPolicy::load(old.with_extension("json")).unwrap_err();
    assert!(err.to_string().contains("older uail"), "{err}");
    // The good file still loads.
    std::fs::write(&stem, &good).unwrap();
    NetworkPolicy::load(&stem).unwrap();
}
