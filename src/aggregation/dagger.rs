//! DAgger with stochastic mixing.

use std::fmt;
use std::sync::Arc;

use rand::Rng;

use super::{AggregationPolicy, Controller, Decision, GateInput, RoundContext};
use crate::error::{check_positive, check_probability};
use crate::rng::UailRng;
use crate::{Error, Result};

/// How the expert's share β changes over aggregation rounds.
#[derive(Clone)]
pub enum BetaSchedule {
    /// The same β every round (the UAIL paper's one-step "stochastic mixing"
    /// used β = 0.6, i.e. 40% agent control).
    Constant(f64),
    /// β = max(0, (R − round) / R): the expert share ramps to 0 over `R` rounds
    /// (imitation's `LinearBetaSchedule`, default R = 15).
    Linear {
        /// Rounds to reach β = 0.
        rounds: usize,
    },
    /// β = p^round (Ross et al.'s suggestion; imitation's `ExponentialBetaSchedule`).
    Exponential {
        /// Decay per round, in (0, 1].
        p: f64,
    },
    /// Any function of the round; values outside [0, 1] are an error at that round.
    Custom(Arc<dyn Fn(usize) -> f64 + Send + Sync>),
}

impl fmt::Debug for BetaSchedule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BetaSchedule::Constant(b) => write!(f, "Constant({b})"),
            BetaSchedule::Linear { rounds } => write!(f, "Linear {{ rounds: {rounds} }}"),
            BetaSchedule::Exponential { p } => write!(f, "Exponential {{ p: {p} }}"),
            BetaSchedule::Custom(_) => f.write_str("Custom(..)"),
        }
    }
}

impl BetaSchedule {
    /// Checks the schedule's own parameters.
    pub fn validate(&self) -> Result<()> {
        match *self {
            BetaSchedule::Constant(beta) => check_probability("beta", beta),
            BetaSchedule::Linear { rounds } => check_positive("rounds", rounds),
            BetaSchedule::Exponential { p } => {
                if p > 0.0 && p <= 1.0 {
                    Ok(())
                } else {
                    Err(Error::invalid("p", p, "must lie in (0, 1]"))
                }
            }
            BetaSchedule::Custom(_) => Ok(()),
        }
    }

    /// β at `round`.
    pub fn beta(&self, round: usize) -> Result<f64> {
        self.validate()?;
        let beta = match self {
            BetaSchedule::Constant(beta) => *beta,
            BetaSchedule::Linear { rounds } => {
                (*rounds as f64 - round as f64).max(0.0) / *rounds as f64
            }
            BetaSchedule::Exponential { p } => p.powi(round.min(i32::MAX as usize) as i32),
            BetaSchedule::Custom(f) => f(round),
        };
        check_probability("beta", beta)?;
        Ok(beta)
    }
}

/// A schedule as written on a command line: `0.6` or `constant:0.6` (β
/// every round), `linear:15` (β ramps to 0 over 15 rounds),
/// `exponential:0.9` (β = 0.9^round).
///
/// ```
/// use uail::aggregation::BetaSchedule;
///
/// let schedule: BetaSchedule = "linear:4".parse()?;
/// assert_eq!(schedule.beta(1)?, 0.75);
/// assert!("linear:0".parse::<BetaSchedule>().is_err());
/// # Ok::<(), uail::Error>(())
/// ```
impl std::str::FromStr for BetaSchedule {
    type Err = Error;

    fn from_str(spec: &str) -> Result<Self> {
        let (kind, value) = spec.split_once(':').unwrap_or(("constant", spec));
        let number = |what: &'static str| -> Result<f64> {
            value.trim().parse::<f64>().map_err(|_| {
                Error::invalid(
                    what,
                    value,
                    "must be a number (constant:β, linear:R, exponential:p)",
                )
            })
        };
        let schedule = match kind.trim() {
            "constant" => BetaSchedule::Constant(number("beta")?),
            "linear" => BetaSchedule::Linear {
                rounds: value.trim().parse::<usize>().map_err(|_| {
                    Error::invalid("rounds", value, "must be a whole number of rounds >= 1")
                })?,
            },
            "exponential" => BetaSchedule::Exponential { p: number("p")? },
            _ => {
                return Err(Error::invalid(
                    "beta schedule",
                    spec,
                    "must be β, constant:β, linear:R or exponential:p",
                ))
            }
        };
        schedule.validate()?;
        Ok(schedule)
    }
}

/// DAgger (Ross, Gordon & Bagnell, AISTATS 2011) with stochastic mixing.
///
/// **Gating rule**: at every frame, independently (per environment, per step),
/// the expert drives with probability β and the agent with 1 − β; the expert's
/// action is recorded as the label of *every* visited frame, whoever drove.
/// β comes from a [`BetaSchedule`] evaluated at each round. β = 1 is behaviour
/// cloning; β = 0 lets the agent drive everywhere.
#[derive(Debug, Clone)]
pub struct Dagger {
    schedule: BetaSchedule,
    beta: f64,
}

impl Dagger {
    /// DAgger with the given schedule.
    pub fn new(schedule: BetaSchedule) -> Result<Self> {
        schedule.validate()?;
        let beta = schedule.beta(0)?;
        Ok(Dagger { schedule, beta })
    }

    /// The paper's one-step "stochastic mixing": `agent_share` of frames driven
    /// by the agent (0.4 in the paper).
    pub fn stochastic_mixing(agent_share: f64) -> Result<Self> {
        check_probability("agent_share", agent_share)?;
        Dagger::new(BetaSchedule::Constant(1.0 - agent_share))
    }

    /// β of the current round.
    pub fn beta(&self) -> f64 {
        self.beta
    }
}

impl AggregationPolicy for Dagger {
    fn name(&self) -> &str {
        "dagger"
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(self.clone()))
    }

    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        self.beta = self.schedule.beta(context.round)?;
        Ok(())
    }

    fn decide(&mut self, _input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        // One uniform draw per frame keeps the random stream aligned whatever β is.
        let controller = if rng.random::<f64>() < self.beta {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules() {
        let linear = BetaSchedule::Linear { rounds: 4 };
        assert_eq!(linear.beta(0).unwrap(), 1.0);
        assert_eq!(linear.beta(1).unwrap(), 0.75);
        assert_eq!(linear.beta(9).unwrap(), 0.0);
        let exp = BetaSchedule::Exponential { p: 0.5 };
        assert_eq!(exp.beta(3).unwrap(), 0.125);
        let custom = BetaSchedule::Custom(Arc::new(|r| if r < 2 { 0.5 } else { 2.0 }));
        assert_eq!(custom.beta(1).unwrap(), 0.5);
        assert!(matches!(
            custom.beta(2),
            Err(Error::InvalidParameter { name: "beta", .. })
        ));
    }

    #[test]
    fn bad_parameters_name_the_field() {
        for (schedule, field) in [
            (BetaSchedule::Constant(1.2), "beta"),
            (BetaSchedule::Constant(-0.1), "beta"),
            (BetaSchedule::Linear { rounds: 0 }, "rounds"),
            (BetaSchedule::Exponential { p: 0.0 }, "p"),
        ] {
            match Dagger::new(schedule) {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field),
                other => panic!("expected an error for {field}, got {other:?}"),
            }
        }
        assert!(Dagger::stochastic_mixing(1.5).is_err());
    }

    #[test]
    fn schedules_parse_from_their_command_line_form() {
        let beta = |spec: &str, round| spec.parse::<BetaSchedule>().unwrap().beta(round).unwrap();
        assert_eq!(beta("0.6", 3), 0.6);
        assert_eq!(beta("constant:0.25", 0), 0.25);
        assert_eq!(beta("linear:4", 2), 0.5);
        assert_eq!(beta("exponential:0.5", 2), 0.25);
        for (spec, field) in [
            ("1.5", "beta"),
            ("NaN", "beta"),
            ("linear:0", "rounds"),
            ("linear:2.5", "rounds"),
            ("exponential:0", "p"),
            ("exponential:inf", "p"),
            ("cosine:3", "beta schedule"),
            ("", "beta"),
        ] {
            match spec.parse::<BetaSchedule>() {
                Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, field, "{spec}"),
                other => panic!("{spec:?} parsed: {other:?}"),
            }
        }
    }
}
