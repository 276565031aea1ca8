//! The paper's claims, each decided from the measured intervals by the rule
//! of [`crate::report::Verdict`].

use serde::{Deserialize, Serialize};

use super::gates::{PASSIVE, REFERENCE};
use super::EfficiencyResults;
use crate::report::{Better, Bootstrap, Interval, Verdict};
use crate::reproduce::Table1;

/// One claim of the paper and what the run found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// The claim, as "A is better than B on a metric".
    pub claim: String,
    /// Where the paper makes it.
    pub source: String,
    /// The paper's own figures.
    pub paper: String,
    /// The measured difference `A − B` with its 95 % interval (`None`:
    /// could not be measured, see `note`).
    pub difference: Option<Interval>,
    /// Whether a higher or a lower `A − B` supports the claim.
    pub better: Better,
    /// The verdict (inconclusive when there is no interval).
    pub verdict: Verdict,
    /// Why there is no interval, where there is none.
    pub note: Option<String>,
}

fn negate(i: &Interval) -> Interval {
    Interval {
        estimate: -i.estimate,
        lo: -i.hi,
        hi: -i.lo,
        level: i.level,
    }
}

fn claim(
    text: String,
    source: &str,
    paper: &str,
    difference: Option<Interval>,
    better: Better,
    missing: &str,
) -> Claim {
    Claim {
        claim: text,
        source: source.into(),
        paper: paper.into(),
        verdict: difference
            .as_ref()
            .map_or(Verdict::Inconclusive, |d| Verdict::of(d, better)),
        note: difference.is_none().then(|| missing.to_string()),
        difference,
        better,
    }
}

/// The paper's Table II success rates (town1, town2) of the rows compared.
const PAPER_SUCCESS: [(&str, [f64; 2]); 4] = [
    ("UAIL", [0.74, 0.61]),
    ("Stochastic mix", [0.58, 0.44]),
    ("Random noise", [0.73, 0.51]),
    (PASSIVE, [0.52, 0.34]),
];
const PAPER_COLLECTION: [(&str, f64); 3] = [
    ("UAIL", 13.83),
    ("Stochastic mix", 20.05),
    ("Random noise", 19.54),
];

/// Every claim the run can decide: training-time (Table II, from the
/// label-efficiency areas), collection-time (Table II's infraction rate),
/// Table I's trends and Fig. 3's ranking of the signals.
pub fn claims(results: &EfficiencyResults, table1: &Table1, boot: &Bootstrap) -> Vec<Claim> {
    let s = &results.summary;
    let curve = |name: &str| s.curves.iter().find(|c| c.algorithm == name);
    let mut out = Vec::new();
    let paper_success = |name: &str| PAPER_SUCCESS.iter().find(|p| p.0 == name).map(|p| p.1);
    for other in ["Stochastic mix", "Random noise", PASSIVE] {
        for (town, label) in [(0, "town1"), (1, "town2")] {
            let diff = curve(other).and_then(|c| {
                if town == 0 {
                    c.auc_vs_reference_town1.as_ref()
                } else {
                    c.auc_vs_reference_town2.as_ref()
                }
                .map(negate)
            });
            let paper = match (paper_success(REFERENCE), paper_success(other)) {
                (Some(a), Some(b)) => format!(
                    "success {:.2} vs {:.2} (Table II, one budget)",
                    a[town], b[town]
                ),
                _ => String::new(),
            };
            let row = if other == PASSIVE { "Baseline" } else { other };
            out.push(claim(
                format!("UAIL's data trains a better driver than {other}'s ({label}: area under the success curve)"),
                &format!("Table II, UAIL vs {row}"),
                &paper,
                diff,
                Better::Higher,
                "UAIL or this algorithm was not in the comparison",
            ));
        }
    }
    let uail_rates = curve(REFERENCE).and_then(|c| c.collection_infraction_rate_by_seed.clone());
    let uail_paper = PAPER_COLLECTION[0].1;
    for &(other, paper) in &PAPER_COLLECTION[1..] {
        let rates = curve(other).and_then(|c| c.collection_infraction_rate_by_seed.clone());
        let (mut missing, mut diff) = ("UAIL or this algorithm was not in the comparison", None);
        if let (Some(a), Some(b)) = (&uail_rates, &rates) {
            if a.len() < 2 {
                missing = "an interval over seeds needs at least 2 seeds";
            } else {
                let wrap = |v: &[f64]| v.iter().map(|&x| vec![x]).collect::<Vec<_>>();
                diff = boot
                    .stream(0xC0_11EC + paper as u64)
                    .paired_difference(&wrap(a), &wrap(b))
                    .ok();
            }
        }
        out.push(claim(
            format!("UAIL collects with fewer infractions than {other} (share of collection episodes with an infraction, all rounds; seeds paired)"),
            &format!("Table II, infraction rate, UAIL vs {other}"),
            &format!("{uail_paper:.2} % vs {paper:.2} %"),
            diff,
            Better::Lower,
            missing,
        ));
    }
    out.push(claim(
        "Uncertainty is higher in the unseen town2 than in town1 (mean of Table I medians)".into(),
        "Table I",
        "0.820 vs 0.788",
        table1.town2_minus_town1,
        Better::Higher,
        "no interval (a scenario had too few episodes)",
    ));
    out.push(claim(
        "Uncertainty is higher under unseen than under seen weather (mean of Table I medians)"
            .into(),
        "Table I",
        "0.815 vs 0.791",
        table1.unseen_minus_seen,
        Better::Higher,
        "no interval (a scenario had too few episodes)",
    ));
    for (signal, name) in [("sd_steer", "SD_steer"), ("sd_throttle", "SD_throttle")] {
        let diff = s
            .fig3
            .iter()
            .find(|p| p.buffer == 5 && p.signal == signal)
            .and_then(|p| p.total_u_minus_this);
        out.push(claim(
            format!("Total U predicts infractions better than {name} (AUC, 5-step buffer, pooled over seeds)"),
            "Fig. 3",
            "total U has the highest AUC",
            diff,
            Better::Higher,
            "too few infractions in the Fig. 3 episodes for an interval",
        ));
    }
    out
}
