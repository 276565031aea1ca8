//! Bounds on the command line's numeric flags: every count a user can give
//! is checked by clap before anything is sized from it, and the error names
//! the flag, the value and the range (documented in `docs/LIMITS.md`).

use clap::builder::{RangedU64ValueParser, TypedValueParser};

/// Most episodes any command runs.
pub const MAX_EPISODES: u64 = 1_000_000;
/// Most frames any command collects or times.
pub const MAX_FRAMES: u64 = 1_000_000_000;
/// Most aggregation rounds.
pub const MAX_ROUNDS: u64 = 1_000;
/// Most NPC cars.
pub const MAX_NPCS: u64 = 1_000;
/// Most training epochs.
pub const MAX_EPOCHS: u64 = 1_000_000;
/// Most environments batched together.
pub const MAX_BATCH: u64 = 4_096;

/// A `usize` flag in `1..=max`.
pub fn count(max: u64) -> RangedU64ValueParser<usize> {
    RangedU64ValueParser::<usize>::new().range(1..=max)
}

/// A `usize` flag in `0..=max`.
pub fn count0(max: u64) -> RangedU64ValueParser<usize> {
    RangedU64ValueParser::<usize>::new().range(0..=max)
}

/// A finite, non-negative `f64` flag (a NaN or infinity cannot be recorded
/// in a manifest, nor compared on resume).
pub fn finite_non_negative() -> impl TypedValueParser<Value = f64> {
    clap::builder::StringValueParser::new().try_map(|text: String| {
        let value: f64 = text
            .parse()
            .map_err(|_| format!("`{text}` is not a number"))?;
        if value.is_finite() && value >= 0.0 {
            Ok(value)
        } else {
            Err(format!("{text} must be finite and >= 0"))
        }
    })
}

/// Parses a difficulty preset name (`easy`, `paper`, `hard`).
pub(super) fn parse_difficulty(
    name: &str,
) -> std::result::Result<crate::drive::Difficulty, String> {
    crate::drive::Difficulty::from_name(name).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use proptest::prelude::*;

    #[derive(Debug, Parser)]
    struct Flags {
        #[arg(long, value_parser = count(MAX_EPISODES))]
        episodes: usize,
        #[arg(long, value_parser = finite_non_negative())]
        eta: f64,
    }

    fn integers() -> impl Strategy<Value = String> {
        prop_oneof![
            Just("0".to_string()),
            Just(u64::MAX.to_string()),
            Just("18446744073709551616".to_string()),
            Just("-1".to_string()),
            any::<u64>().prop_map(|v| v.to_string()),
        ]
    }

    fn floats() -> impl Strategy<Value = String> {
        prop_oneof![
            Just("NaN".to_string()),
            Just("inf".to_string()),
            Just("-inf".to_string()),
            Just("1e309".to_string()),
            any::<f64>().prop_map(|v| v.to_string()),
        ]
    }

    proptest! {
        #[test]
        fn numeric_flags_never_panic(episodes in integers(), eta in floats()) {
            let parsed = Flags::try_parse_from(["x", "--episodes", &episodes, "--eta", &eta]);
            if let Ok(flags) = parsed {
                prop_assert!((1..=MAX_EPISODES as usize).contains(&flags.episodes));
                prop_assert!(flags.eta.is_finite() && flags.eta >= 0.0);
            }
        }
    }

    #[test]
    fn errors_name_the_flag_and_the_range() {
        let err = Flags::try_parse_from(["x", "--episodes", "0", "--eta", "1"]).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("--episodes") && text.contains("1..=1000000"),
            "{text}"
        );
        let err = Flags::try_parse_from(["x", "--episodes", "1", "--eta", "NaN"]).unwrap_err();
        assert!(err.to_string().contains("--eta"), "{err}");
    }
}
