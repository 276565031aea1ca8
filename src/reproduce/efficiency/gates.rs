//! The comparison's entrants in one place: the built-in algorithms by name,
//! users' configured gates, and users' gates from code.

use serde::{Deserialize, Serialize};

use super::super::protocol::make_gate;
use super::super::ReproduceConfig;
use crate::aggregation::{
    AggregationPolicy, Dagger, Dart, EnsembleDagger, EnsembleDaggerConfig, GaussianNoise,
    HeadingNoise, HeldOut, HgDagger, HgDaggerConfig, LazyDagger, LazyDaggerConfig, SafeDagger,
    SafeDaggerConfig, ThriftyDagger, ThriftyDaggerConfig, Uail, UailConfig,
};
use crate::dataset::Dataset;
use crate::{Error, Result};

/// Behaviour cloning on passive demonstrations: not a gate, the passive
/// baseline every collection is compared with at the same label count.
pub const PASSIVE: &str = "BC (passive)";

/// The reference algorithm paired differences are taken against.
pub const REFERENCE: &str = "UAIL";

/// Every built-in entrant, in table order.
pub const BUILT_IN: [&str; 10] = [
    PASSIVE,
    "Stochastic mix",
    "Random noise",
    "DART",
    "UAIL",
    "SafeDAgger",
    "HG-DAgger",
    "EnsembleDAgger",
    "LazyDAgger",
    "ThriftyDAgger",
];

/// A user's gate configured in the JSON config: a name for the tables and
/// one of the built-in gate families with its own settings.
///
/// ```json
/// { "name": "UAIL, T = 10", "gate": { "uail": { "window": 10, "target_rate": 0.3 } } }
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateSpec {
    /// The name in tables, figures and verdicts (must not repeat another's).
    pub name: String,
    /// The gate and its settings.
    pub gate: GateKind,
}

/// The gate families a [`GateSpec`] can configure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum GateKind {
    /// DAgger with a fixed share of agent control, one coin per frame.
    StochasticMix {
        /// Share of frames the agent drives.
        agent_share: f64,
    },
    /// The expert drives with heading kicks (the paper's random noise).
    RandomNoise(HeadingNoise),
    /// DART's Gaussian noise, estimated on held-out passive data each round.
    Dart(GaussianNoise),
    /// UAIL with η set from a target share of expert control.
    Uail {
        /// Window `T`.
        window: usize,
        /// Target share of expert control on held-out passive data.
        target_rate: f64,
    },
    /// SafeDAgger.
    SafeDagger(SafeDaggerConfig),
    /// HG-DAgger.
    HgDagger(HgDaggerConfig),
    /// EnsembleDAgger.
    EnsembleDagger(EnsembleDaggerConfig),
    /// LazyDAgger.
    LazyDagger(LazyDaggerConfig),
    /// ThriftyDAgger.
    ThriftyDagger(ThriftyDaggerConfig),
}

/// What a gate factory gets to build one round's gate.
pub struct GateSetup<'a> {
    /// Passive frames the starter model never saw, for calibration.
    pub held_out: &'a Dataset,
    /// The reproduction's settings (UAIL's window and target rate).
    pub config: &'a ReproduceConfig,
    /// All offline data of the seed (the starter set and the held-out
    /// frames), which LazyDAgger's classifier is fitted on.
    pub offline: &'a Dataset,
}

/// Builds a fresh gate for each collection round.
pub type GateFactory = dyn Fn(&GateSetup<'_>) -> Result<Box<dyn AggregationPolicy>> + Sync;

/// A user's gate from code: joins the comparison through
/// [`run_with_gates`](crate::reproduce::run_with_gates).
pub struct CustomGate {
    /// The name in tables, figures and verdicts.
    pub name: String,
    /// Builds the gate; called once per collection round.
    pub make: Box<GateFactory>,
}

impl std::fmt::Debug for CustomGate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CustomGate")
            .field("name", &self.name)
            .finish()
    }
}

/// One entrant of the comparison.
pub(super) enum Entrant<'a> {
    /// Behaviour cloning on passive data.
    Passive,
    /// A built-in algorithm by name.
    BuiltIn(&'static str),
    /// A configured gate.
    Spec(&'a GateSpec),
    /// A gate from code.
    Custom(&'a CustomGate),
}

impl Entrant<'_> {
    pub(super) fn name(&self) -> &str {
        match self {
            Entrant::Passive => PASSIVE,
            Entrant::BuiltIn(name) => name,
            Entrant::Spec(spec) => &spec.name,
            Entrant::Custom(custom) => &custom.name,
        }
    }

    /// This round's gate (`None` for behaviour cloning).
    pub(super) fn gate(&self, setup: &GateSetup<'_>) -> Result<Option<Box<dyn AggregationPolicy>>> {
        let held = || HeldOut::Given(setup.held_out.clone());
        Ok(Some(match self {
            Entrant::Passive => return Ok(None),
            Entrant::BuiltIn(name) => make_gate(name, setup.config, setup.held_out, setup.offline)?,
            Entrant::Custom(custom) => (custom.make)(setup)?,
            Entrant::Spec(spec) => match &spec.gate {
                GateKind::StochasticMix { agent_share } => {
                    Box::new(Dagger::stochastic_mixing(*agent_share)?)
                }
                GateKind::RandomNoise(noise) => Box::new(Dart::heading(noise.clone())?),
                GateKind::Dart(noise) => Box::new(Dart::gaussian(noise.clone(), held())?),
                GateKind::Uail {
                    window,
                    target_rate,
                } => Box::new(
                    Uail::new(UailConfig {
                        eta: 0.0,
                        window: *window,
                    })?
                    .with_target_rate(*target_rate, held())?,
                ),
                GateKind::SafeDagger(c) => {
                    Box::new(SafeDagger::new(c.clone())?.with_held_out(held()))
                }
                GateKind::HgDagger(c) => Box::new(HgDagger::new(c.clone())?),
                GateKind::EnsembleDagger(c) => Box::new(EnsembleDagger::new(c.clone())?),
                GateKind::LazyDagger(c) => {
                    Box::new(LazyDagger::new(c.clone())?.with_held_out(held()))
                }
                GateKind::ThriftyDagger(c) => {
                    Box::new(ThriftyDagger::new(c.clone())?.with_held_out(held()))
                }
            },
        }))
    }
}

/// The entrants in order: the configured built-ins, the configured gates,
/// then the gates from code; names must be unique and built-ins known.
pub(super) fn entrants<'a>(
    algorithms: &[String],
    specs: &'a [GateSpec],
    custom: &'a [CustomGate],
) -> Result<Vec<Entrant<'a>>> {
    let mut out = Vec::new();
    for name in algorithms {
        let Some(&known) = BUILT_IN.iter().find(|b| **b == name.as_str()) else {
            return Err(Error::Inconsistent(format!(
                "efficiency.algorithms: unknown algorithm `{name}` (built-in: {}); configure your own gate under `extra_gates`",
                BUILT_IN.join(", ")
            )));
        };
        out.push(if known == PASSIVE {
            Entrant::Passive
        } else {
            Entrant::BuiltIn(known)
        });
    }
    out.extend(specs.iter().map(Entrant::Spec));
    out.extend(custom.iter().map(Entrant::Custom));
    let mut seen = std::collections::BTreeSet::new();
    for e in &out {
        if e.name().trim().is_empty() {
            return Err(Error::Inconsistent(
                "efficiency: a gate needs a non-empty name".into(),
            ));
        }
        if !seen.insert(e.name().to_string()) {
            return Err(Error::Inconsistent(format!(
                "efficiency: two entrants are named `{}`; names must be unique",
                e.name()
            )));
        }
    }
    Ok(out)
}
