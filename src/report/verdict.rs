//! The verdict rule: whether a measured difference reproduces a claim.
//!
//! A claim of the paper is phrased as "A is better than B on a metric" (for
//! example, UAIL's data trains drivers with a higher success rate than
//! stochastic mixing's). The evidence is the 95 % interval of the paired
//! difference `A − B` (or `B − A` where lower is better), and the rule is:
//!
//! - **reproduced** when the whole interval lies on the claimed side of 0;
//! - **not reproduced** when the whole interval lies on the other side
//!   (the data show the opposite);
//! - **inconclusive (intervals overlap)** when the interval contains 0.
//!
//! The rule never looks at the size the paper reported, only the sign, and
//! an interval touching 0 counts as containing it.

use serde::{Deserialize, Serialize};

use super::interval::Interval;

/// Which way a claim says the difference `A − B` points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Better {
    /// A is better when its value is higher (success, km per infraction, AUC).
    Higher,
    /// A is better when its value is lower (infraction rate, uncertainty).
    Lower,
}

/// The outcome of the rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The interval lies entirely on the claimed side of 0.
    Reproduced,
    /// The interval lies entirely on the opposite side.
    NotReproduced,
    /// The interval contains 0.
    Inconclusive,
}

impl Verdict {
    /// Applies the rule to the interval of `A − B`.
    pub fn of(difference: &Interval, better: Better) -> Verdict {
        let (lo, hi) = match better {
            Better::Higher => (difference.lo, difference.hi),
            Better::Lower => (-difference.hi, -difference.lo),
        };
        if lo > 0.0 {
            Verdict::Reproduced
        } else if hi < 0.0 {
            Verdict::NotReproduced
        } else {
            Verdict::Inconclusive
        }
    }

    /// The words the report and the terminal print.
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Reproduced => "reproduced",
            Verdict::NotReproduced => "not reproduced",
            Verdict::Inconclusive => "inconclusive (intervals overlap)",
        }
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.text())
    }
}

/// The rule as one sentence, for reports.
pub const RULE: &str = "A claim \"A is better than B\" is *reproduced* when the whole 95 % interval of the paired difference A − B lies on the claimed side of 0, *not reproduced* when it lies wholly on the other side, and *inconclusive (intervals overlap)* when it contains 0.";

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn iv(lo: f64, hi: f64) -> Interval {
        Interval {
            estimate: (lo + hi) / 2.0,
            lo,
            hi,
            level: 0.95,
        }
    }

    #[test]
    fn the_rule() {
        assert_eq!(
            Verdict::of(&iv(0.01, 0.2), Better::Higher),
            Verdict::Reproduced
        );
        assert_eq!(
            Verdict::of(&iv(-0.2, -0.01), Better::Higher),
            Verdict::NotReproduced
        );
        assert_eq!(
            Verdict::of(&iv(-0.1, 0.2), Better::Higher),
            Verdict::Inconclusive
        );
        assert_eq!(
            Verdict::of(&iv(0.0, 0.2), Better::Higher),
            Verdict::Inconclusive
        );
        assert_eq!(
            Verdict::of(&iv(-0.2, -0.01), Better::Lower),
            Verdict::Reproduced
        );
        assert_eq!(
            Verdict::of(&iv(0.01, 0.2), Better::Lower),
            Verdict::NotReproduced
        );
        assert_eq!(
            Verdict::Inconclusive.to_string(),
            "inconclusive (intervals overlap)"
        );
    }

    proptest! {
        #[test]
        fn flipping_the_claim_flips_the_verdict(lo in -1.0f64..1.0, w in 0.0f64..1.0) {
            let d = iv(lo, lo + w);
            let flipped = match Verdict::of(&d, Better::Higher) {
                Verdict::Reproduced => Verdict::NotReproduced,
                Verdict::NotReproduced => Verdict::Reproduced,
                Verdict::Inconclusive => Verdict::Inconclusive,
            };
            prop_assert_eq!(Verdict::of(&d, Better::Lower), flipped);
            // Inconclusive exactly when 0 is inside.
            prop_assert_eq!(Verdict::of(&d, Better::Higher) == Verdict::Inconclusive, d.contains(0.0));
        }
    }
}
