//! Seeds and random number generators.
//!
//! Every random choice in `uail` takes an explicit seed. Streams are derived from
//! a master seed with [`derive_seed`], so that episode `k` of round `r` sees the
//! same randomness whether it runs first, last, or on another thread.

use rand::SeedableRng;

/// The `rand` release `uail` is built on, so that code of yours drawing from a
/// [`UailRng`] (`use uail::rng::rand::Rng;`) needs no dependency of its own and
/// never meets a second, incompatible `rand`.
pub use rand;

/// The generator used everywhere in the crate: ChaCha8, portable and reproducible
/// across platforms and `rand` releases.
pub type UailRng = rand_chacha::ChaCha8Rng;

/// A generator seeded from `seed`.
pub fn rng_from_seed(seed: u64) -> UailRng {
    UailRng::seed_from_u64(seed)
}

/// Mixes a parent seed with a stream index (SplitMix64 finaliser), giving
/// statistically independent child seeds: `derive_seed(s, 0)` and
/// `derive_seed(s, 1)` share no structure even for adjacent `s`.
pub fn derive_seed(parent: u64, stream: u64) -> u64 {
    let mut z = parent ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of episode `episode` in aggregation round `round` of a run seeded
/// with `seed`. Public so that tests and users can rebuild any episode alone.
pub fn episode_seed(seed: u64, round: usize, episode: usize) -> u64 {
    derive_seed(derive_seed(seed, round as u64), episode as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn same_seed_same_stream() {
        let a: Vec<u32> = rng_from_seed(7).random_iter().take(8).collect();
        let b: Vec<u32> = rng_from_seed(7).random_iter().take(8).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn derived_seeds_differ() {
        let seeds: std::collections::HashSet<u64> = (0..1000)
            .flat_map(|r| (0..10).map(move |e| episode_seed(1, r, e)))
            .collect();
        assert_eq!(seeds.len(), 10_000);
        assert_ne!(episode_seed(1, 0, 1), episode_seed(1, 1, 0));
    }
}
