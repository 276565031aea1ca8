//! The built-in gates in one list: name, display label, constructor, and
//! which uncertainty score each reads.
//!
//! The CLI (`--algorithm`), `reproduce`, the conformance tests and the
//! benches all build gates from [`BUILTIN_GATES`], so a gate added here is
//! offered everywhere at once.
//!
//! ```
//! use uail::aggregation::{find_gate, GateOptions, BUILTIN_GATES};
//!
//! let spec = find_gate("uail")?;
//! assert!(spec.needs_uncertainty());
//! let gate = spec.build(&GateOptions { eta: Some(0.5), ..Default::default() })?;
//! assert_eq!(gate.name(), "uail");
//! // Display labels are accepted too, in any case.
//! assert_eq!(find_gate("hg-dagger")?.label, find_gate("HG-DAgger")?.label);
//! assert!(BUILTIN_GATES.len() >= 9);
//! # Ok::<(), uail::Error>(())
//! ```

use super::{
    AggregationPolicy, BehaviorCloning, BetaSchedule, Dagger, Dart, EnsembleDagger,
    EnsembleDaggerConfig, GaussianNoise, HeadingNoise, HeldOut, HgDagger, HgDaggerConfig,
    LazyDagger, LazyDaggerConfig, SafeDagger, SafeDaggerConfig, ThriftyDagger, ThriftyDaggerConfig,
    Uail, UailConfig,
};
use crate::{Error, Result};

/// A gate built from the registry, ready to be moved to another thread.
pub type BoxedGate = Box<dyn AggregationPolicy + Send>;

/// What the caller may set when building a built-in gate; everything else
/// is the gate's documented default.
#[derive(Debug, Clone, Default)]
pub struct GateOptions {
    /// UAIL's fixed threshold η (ignored when `target_rate` is set; default
    /// [`UailConfig::default`]'s).
    pub eta: Option<f64>,
    /// UAIL's window T (default [`UailConfig::default`]'s).
    pub window: Option<usize>,
    /// A target expert-control rate from which UAIL derives η each round.
    pub target_rate: Option<f64>,
    /// Where the gates that calibrate (UAIL with a target rate, SafeDAgger,
    /// LazyDAgger, ThriftyDAgger) measure their learner.
    pub held_out: HeldOut,
    /// Where LazyDAgger fits its discrepancy classifier when not on
    /// `held_out` (its reference code reads all offline data).
    pub offline: Option<HeldOut>,
    /// DAgger's β schedule over rounds (default: the paper's stochastic
    /// mixing, β = 0.6 every round). Only `dagger` reads it.
    pub beta: Option<BetaSchedule>,
}

/// The uncertainty score a gate reads, which decides the estimator the
/// loop must supply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoreKind {
    /// The gate reads no uncertainty.
    None,
    /// The paper's score `U` on MC-Dropout samples.
    Paper,
    /// The variance of an ensemble's (or MC-Dropout's) samples.
    Variance,
}

/// One built-in gate.
#[derive(Debug, Clone, Copy)]
pub struct GateSpec {
    /// The CLI value (`--algorithm NAME`), lowercase with dashes.
    pub name: &'static str,
    /// The label in tables and figures (the paper's names where it has them).
    pub label: &'static str,
    /// One line for `--help`.
    pub summary: &'static str,
    /// The score it reads.
    pub score: ScoreKind,
    build: fn(&GateOptions) -> Result<BoxedGate>,
}

impl GateSpec {
    /// A fresh gate with `options`.
    pub fn build(&self, options: &GateOptions) -> Result<BoxedGate> {
        (self.build)(options)
    }

    /// Whether the loop must supply an estimator.
    pub fn needs_uncertainty(&self) -> bool {
        self.score != ScoreKind::None
    }
}

fn uail(options: &GateOptions) -> Result<BoxedGate> {
    let defaults = UailConfig::default();
    let gate = Uail::new(UailConfig {
        eta: options.eta.unwrap_or(defaults.eta),
        window: options.window.unwrap_or(defaults.window),
    })?;
    Ok(Box::new(match options.target_rate {
        Some(rate) => gate.with_target_rate(rate, options.held_out.clone())?,
        None => gate,
    }))
}

/// Every built-in gate, in the order tables list them.
pub static BUILTIN_GATES: &[GateSpec] = &[
    GateSpec {
        name: "bc",
        label: "BC",
        summary: "behaviour cloning: the expert always drives",
        score: ScoreKind::None,
        build: |_| Ok(Box::new(BehaviorCloning)),
    },
    GateSpec {
        name: "dagger",
        label: "Stochastic mix",
        summary: "DAgger's stochastic mixing with 40% agent control",
        score: ScoreKind::None,
        build: |options| {
            Ok(Box::new(match &options.beta {
                Some(schedule) => Dagger::new(schedule.clone())?,
                None => Dagger::stochastic_mixing(0.4)?,
            }))
        },
    },
    GateSpec {
        name: "dart",
        label: "Random noise",
        summary: "the expert drives, steering perturbed by up to 30 degrees every 5 frames",
        score: ScoreKind::None,
        build: |_| Ok(Box::new(Dart::heading(HeadingNoise::default())?)),
    },
    GateSpec {
        name: "dart-gaussian",
        label: "DART",
        summary: "DART: the expert drives with Gaussian noise fitted to the learner's errors on held-out data",
        score: ScoreKind::None,
        build: |o| {
            Ok(Box::new(Dart::gaussian(
                GaussianNoise::default(),
                o.held_out.clone(),
            )?))
        },
    },
    GateSpec {
        name: "uail",
        label: "UAIL",
        summary: "UAIL's windowed-uncertainty gate (the paper)",
        score: ScoreKind::Paper,
        build: uail,
    },
    GateSpec {
        name: "safe-dagger",
        label: "SafeDAgger",
        summary: "SafeDAgger: a classifier predicts when the learner would deviate",
        score: ScoreKind::None,
        build: |o| {
            Ok(Box::new(
                SafeDagger::new(SafeDaggerConfig::default())?.with_held_out(o.held_out.clone()),
            ))
        },
    },
    GateSpec {
        name: "hg-dagger",
        label: "HG-DAgger",
        summary: "HG-DAgger: the (simulated) human takes over when the learner strays; learns a risk threshold from the ensemble's doubt",
        score: ScoreKind::Variance,
        build: |_| Ok(Box::new(HgDagger::new(HgDaggerConfig::default())?)),
    },
    GateSpec {
        name: "ensemble-dagger",
        label: "EnsembleDAgger",
        summary: "EnsembleDAgger: hand over on discrepancy or ensemble doubt",
        score: ScoreKind::Variance,
        build: |_| {
            Ok(Box::new(EnsembleDagger::new(
                EnsembleDaggerConfig::default(),
            )?))
        },
    },
    GateSpec {
        name: "lazy-dagger",
        label: "LazyDAgger",
        summary: "LazyDAgger: predicted discrepancy with hysteresis",
        score: ScoreKind::None,
        build: |o| {
            Ok(Box::new(
                LazyDagger::new(LazyDaggerConfig::default())?
                    .with_held_out(o.offline.clone().unwrap_or_else(|| o.held_out.clone())),
            ))
        },
    },
    GateSpec {
        name: "thrifty-dagger",
        label: "ThriftyDAgger",
        summary: "ThriftyDAgger: novelty and risk thresholds from a target rate",
        score: ScoreKind::Variance,
        build: |o| {
            Ok(Box::new(
                ThriftyDagger::new(ThriftyDaggerConfig::default())?
                    .with_held_out(o.held_out.clone()),
            ))
        },
    },
];

/// The built-in gate called `name` (its CLI name or its label, in any case).
pub fn find_gate(name: &str) -> Result<&'static GateSpec> {
    // An exact name or label first: `dart` (the paper's random noise) and
    // `DART` (Gaussian DART) differ only in case.
    if let Some(spec) = BUILTIN_GATES
        .iter()
        .find(|g| g.name == name || g.label == name)
    {
        return Ok(spec);
    }
    let mut matches = BUILTIN_GATES
        .iter()
        .filter(|g| g.name.eq_ignore_ascii_case(name) || g.label.eq_ignore_ascii_case(name));
    match (matches.next(), matches.next()) {
        (Some(spec), None) => Ok(spec),
        (Some(a), Some(b)) => Err(Error::Inconsistent(format!(
            "gate `{name}` is ambiguous: `{}` ({}) or `{}` ({}); spell it exactly",
            a.name, a.label, b.name, b.label
        ))),
        _ => Err(Error::UnknownName {
            what: "gate",
            name: name.into(),
            known: gate_names().collect::<Vec<_>>().join(", "),
        }),
    }
}

/// The score a gate reads, looked up by the gate's own
/// [`name`](AggregationPolicy::name) (`None` for names the registry does
/// not know): how `reproduce` picks the estimator and score a boxed gate
/// gets.
pub fn score_read_by(gate: &(impl AggregationPolicy + ?Sized)) -> ScoreKind {
    find_gate(gate.name()).map_or(ScoreKind::None, |spec| spec.score)
}

/// The CLI names of the built-in gates.
pub fn gate_names() -> impl Iterator<Item = &'static str> {
    BUILTIN_GATES.iter().map(|g| g.name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_gate_builds_with_defaults_and_declares_its_uncertainty() {
        for spec in BUILTIN_GATES {
            let gate = spec.build(&GateOptions::default()).unwrap();
            // `reproduce` picks a boxed gate's estimator by its name.
            assert_eq!(
                score_read_by(&*gate),
                spec.score,
                "{} builds `{}`",
                spec.name,
                gate.name()
            );
            assert_eq!(
                gate.uses_uncertainty(),
                spec.needs_uncertainty(),
                "{}",
                spec.name
            );
            // Each name and label finds its own entry, and the gate it builds
            // calls itself by the registry's name.
            assert_eq!(find_gate(spec.name).unwrap().name, spec.name);
            assert_eq!(
                find_gate(spec.label).unwrap().name,
                spec.name,
                "{}",
                spec.label
            );
            assert_eq!(gate.name(), spec.name, "{}", spec.label);
        }
        let names: std::collections::BTreeSet<_> = gate_names().collect();
        assert_eq!(names.len(), BUILTIN_GATES.len(), "names are unique");
    }

    #[test]
    fn names_differing_only_in_case_are_told_apart() {
        assert_eq!(find_gate("dart").unwrap().label, "Random noise");
        assert_eq!(find_gate("DART").unwrap().name, "dart-gaussian");
        assert_eq!(find_gate("random noise").unwrap().name, "dart");
        assert_eq!(find_gate("Thrifty-DAgger").unwrap().name, "thrifty-dagger");
        let err = find_gate("Dart").unwrap_err().to_string();
        assert!(
            err.contains("ambiguous") && err.contains("dart-gaussian"),
            "{err}"
        );
    }

    #[test]
    fn unknown_names_and_bad_options_are_errors() {
        let err = find_gate("dagger2").unwrap_err().to_string();
        assert!(
            err.contains("dagger2") && err.contains("thrifty-dagger"),
            "{err}"
        );
        let bad = GateOptions {
            eta: Some(f64::NAN),
            ..Default::default()
        };
        assert!(find_gate("uail").unwrap().build(&bad).is_err());
        let bad_rate = GateOptions {
            target_rate: Some(2.0),
            ..Default::default()
        };
        assert!(find_gate("uail").unwrap().build(&bad_rate).is_err());
    }
}
