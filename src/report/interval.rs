//! Confidence intervals: the [`Interval`] type, Wilson's score interval for a
//! single rate, and the standard normal quantile behind it.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A point estimate with a two-sided confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The point estimate (computed on the full sample).
    pub estimate: f64,
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Confidence level, e.g. 0.95.
    pub level: f64,
}

impl Interval {
    /// Whether `value` lies inside the closed interval.
    pub fn contains(&self, value: f64) -> bool {
        self.lo <= value && value <= self.hi
    }

    /// `hi - lo`.
    pub fn width(&self) -> f64 {
        self.hi - self.lo
    }

    /// Whether the two closed intervals share a point.
    pub fn overlaps(&self, other: &Interval) -> bool {
        self.lo <= other.hi && other.lo <= self.hi
    }
}

impl std::fmt::Display for Interval {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(2);
        write!(
            f,
            "{:.p$} [{:.p$}, {:.p$}]",
            self.estimate,
            self.lo,
            self.hi,
            p = p
        )
    }
}

/// Checks that a confidence level lies strictly between 0 and 1.
pub(crate) fn check_level(level: f64) -> Result<()> {
    if level > 0.0 && level < 1.0 {
        Ok(())
    } else {
        Err(Error::invalid(
            "level",
            level,
            "a confidence level must lie strictly between 0 and 1",
        ))
    }
}

/// The standard normal quantile `Φ⁻¹(p)` for `0 < p < 1`, by Acklam's
/// rational approximation (relative error below 1.2e-9), refined by one
/// Halley step on `erfc`.
pub fn normal_quantile(p: f64) -> Result<f64> {
    if !(p > 0.0 && p < 1.0) {
        return Err(Error::invalid("p", p, "a normal quantile needs 0 < p < 1"));
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    let x = if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    };
    // One Halley step: e = Φ(x) - p.
    let e = 0.5 * erfc(-x / std::f64::consts::SQRT_2) - p;
    let u = e * (2.0 * std::f64::consts::PI).sqrt() * (x * x / 2.0).exp();
    Ok(x - u / (1.0 + x * u / 2.0))
}

/// The complementary error function (Numerical Recipes' Chebyshev fit,
/// fractional error below 1.2e-7 everywhere), for the refinement step.
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Wilson's score interval for `successes` out of `trials` at `level`
/// (Wilson 1927; Newcombe 1998, method 3). It stays inside `[0, 1]` and is
/// sensible at 0 and `trials` successes, unlike the Wald interval.
pub fn wilson(successes: usize, trials: usize, level: f64) -> Result<Interval> {
    check_level(level)?;
    if trials == 0 {
        return Err(Error::invalid(
            "trials",
            trials,
            "a rate needs at least one trial",
        ));
    }
    if successes > trials {
        return Err(Error::invalid(
            "successes",
            successes,
            "cannot exceed the number of trials",
        ));
    }
    let z = normal_quantile(0.5 + level / 2.0)?;
    let n = trials as f64;
    let p = successes as f64 / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    // Exact at the ends (rounding would otherwise leave 1e-17 below 0).
    let lo = if successes == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if successes == trials {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    Ok(Interval {
        estimate: p,
        lo: lo.min(p),
        hi: hi.max(p),
        level,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn normal_quantiles_match_tables() {
        for (p, z) in [
            (0.975, 1.959_963_984_540_054),
            (0.95, 1.644_853_626_951_472_2),
            (0.995, 2.575_829_303_548_900_4),
            (0.5, 0.0),
            (0.001, -3.090_232_306_167_813_5),
        ] {
            let got = normal_quantile(p).unwrap();
            assert!((got - z).abs() < 1e-7, "Φ⁻¹({p}) = {got}, want {z}");
        }
        assert!(normal_quantile(0.0).is_err());
        assert!(normal_quantile(1.0).is_err());
        assert!(normal_quantile(f64::NAN).is_err());
    }

    /// Newcombe (1998), Table I, method 3 (score interval without continuity
    /// correction), 95 %.
    #[test]
    fn wilson_matches_newcombes_table() {
        for (x, n, lo, hi) in [
            (81, 263, 0.2553, 0.3662),
            (15, 148, 0.0624, 0.1605),
            (0, 20, 0.0, 0.1611),
            (1, 29, 0.0061, 0.1718),
        ] {
            let i = wilson(x, n, 0.95).unwrap();
            assert!((i.lo - lo).abs() < 6e-5, "{x}/{n}: lo {}", i.lo);
            assert!((i.hi - hi).abs() < 6e-5, "{x}/{n}: hi {}", i.hi);
            assert_eq!(i.estimate, x as f64 / n as f64);
        }
        let all = wilson(20, 20, 0.95).unwrap();
        assert_eq!(all.hi, 1.0);
        assert!((all.lo - (1.0 - 0.1611)).abs() < 6e-5);
        assert!(wilson(1, 0, 0.95).is_err());
        assert!(wilson(3, 2, 0.95).is_err());
        assert!(wilson(1, 2, 1.0).is_err());
        let shown = Interval {
            estimate: 0.5,
            lo: 0.25,
            hi: 0.75,
            level: 0.95,
        };
        assert_eq!(format!("{shown:.3}"), "0.500 [0.250, 0.750]");
        assert!(shown.overlaps(&wilson(0, 4, 0.95).unwrap()));
    }

    proptest! {
        #[test]
        fn wilson_contains_the_rate_and_widens_with_confidence(
            trials in 1usize..500, share in 0.0f64..=1.0, level in 0.5f64..0.99
        ) {
            let successes = ((trials as f64) * share).round() as usize;
            let narrow = wilson(successes, trials, level).unwrap();
            let wide = wilson(successes, trials, (level + 0.009).min(0.999)).unwrap();
            prop_assert!(narrow.contains(narrow.estimate));
            prop_assert!(0.0 <= narrow.lo && narrow.hi <= 1.0);
            prop_assert!(wide.lo <= narrow.lo + 1e-12 && wide.hi >= narrow.hi - 1e-12);
            // Symmetric in successes and failures.
            let mirror = wilson(trials - successes, trials, level).unwrap();
            prop_assert!((mirror.lo - (1.0 - narrow.hi)).abs() < 1e-9);
        }

        #[test]
        fn wilson_narrows_with_more_trials(x in 0usize..50, level in 0.8f64..0.99) {
            let small = wilson(x, 50, level).unwrap();
            let large = wilson(4 * x, 200, level).unwrap();
            prop_assert!(large.width() < small.width());
        }
    }
}
