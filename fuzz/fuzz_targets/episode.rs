//! Any bytes given to the episode loader give an episode or an error, never a
//! panic. The first byte sets the frame count the manifest claims.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uail::dataset::{decode_episode, EpisodeEntry, Manifest};

fuzz_target!(|data: &[u8]| {
    let Some((&frames, bytes)) = data.split_first() else {
        return;
    };
    let manifest = Manifest::parse(
        r#"{"schema_version":2,"feature_dim":3,"action_dim":1,"image_shape":null,"episodes":[]}"#,
    )
    .expect("the fixed manifest parses");
    let entry = EpisodeEntry {
        id: 0,
        file: "episodes/000000.npz".into(),
        round: 0,
        seed: 0,
        frames: usize::from(frames).max(1),
        visited: usize::from(frames).max(1),
        infractions: 0,
    };
    let _ = decode_episode(bytes, &entry, &manifest);
});
