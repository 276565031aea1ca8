//! From the raw episodes to intervals: per budget and entrant, success and km
//! per infraction with 95 % intervals, the area under each curve, paired
//! differences against the reference (UAIL), the expert's effort per label,
//! and Fig. 3's AUCs pooled over seeds.

use serde::{Deserialize, Serialize};

use super::gates::REFERENCE;
use super::{EfficiencySeed, SignalEpisode, TownEpisodes};
use crate::report::{
    label_with_buffer, log_label_auc, mean_of, pooled_auc, pooled_auc_difference, wilson,
    Bootstrap, Draw, Interval, ScoredEpisode,
};
use crate::{Error, Result};

/// One entrant at one budget, over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSummary {
    /// The label budget.
    pub budget: usize,
    /// Success rate in town1 (bootstrap over seeds and episodes; Wilson
    /// with a single seed).
    pub success_town1: Interval,
    /// Success rate in town2.
    pub success_town2: Interval,
    /// Km per infraction in town1 (total km over total infractions; total
    /// km where there was none).
    pub km_per_infraction_town1: Interval,
    /// Km per infraction in town2.
    pub km_per_infraction_town2: Interval,
    /// Paired difference of success, this entrant − UAIL, in town1.
    pub success_vs_reference_town1: Option<Interval>,
    /// The same in town2.
    pub success_vs_reference_town2: Option<Interval>,
    /// Frames the expert drove per label (mean over seeds; 0 for passive data).
    pub expert_frames_per_label: f64,
    /// Control switches per label.
    pub switches_per_label: f64,
    /// Infractions during collection per label.
    pub infractions_per_label: f64,
    /// Share of collection episodes with an infraction, pooled over seeds.
    pub collection_infraction_rate: Option<f64>,
}

/// One entrant's curve over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurveSummary {
    /// The entrant.
    pub algorithm: String,
    /// One summary per budget.
    pub points: Vec<PointSummary>,
    /// Normalised area under the success curve in log2 labels, town1.
    pub auc_town1: Interval,
    /// The same in town2.
    pub auc_town2: Interval,
    /// Paired difference of the areas, this entrant − UAIL, town1.
    pub auc_vs_reference_town1: Option<Interval>,
    /// The same in town2.
    pub auc_vs_reference_town2: Option<Interval>,
    /// Per seed, the share of collection episodes with an infraction over
    /// all rounds (`None` for passive data).
    pub collection_infraction_rate_by_seed: Option<Vec<f64>>,
}

/// One signal's Fig. 3 AUC pooled over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PooledAuc {
    /// `sd_steer`, `sd_throttle` or `total_u`.
    pub signal: String,
    /// The time-step buffer.
    pub buffer: usize,
    /// The AUC with its interval (`None`: too few infractions for one).
    pub auc: Option<Interval>,
    /// Paired difference `AUC(total_u) − AUC(signal)` (for the SD signals).
    pub total_u_minus_this: Option<Interval>,
    /// Positive frames pooled.
    pub positives: usize,
    /// Negative frames pooled.
    pub negatives: usize,
}

/// Whether the comparison is saturated at the middle budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Saturation {
    /// The middle budget.
    pub budget: usize,
    /// The highest town2 success rate of any entrant there.
    pub best_town2: f64,
    /// Who reached it.
    pub algorithm: String,
    /// Whether it exceeds 0.95 (the task is then too easy to compare on).
    pub saturated: bool,
}

/// Everything derived from the raw measurements.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EfficiencySummary {
    /// Seeds summarised.
    pub seeds: usize,
    /// Evaluation episodes per model, town and seed.
    pub eval_episodes: usize,
    /// The starter model's success in town1 (budget 0, shared by all).
    pub starter_town1: Interval,
    /// The same in town2.
    pub starter_town2: Interval,
    /// One curve per entrant.
    pub curves: Vec<CurveSummary>,
    /// Fig. 3, pooled over the Fig. 3 seeds.
    pub fig3: Vec<PooledAuc>,
    /// The saturation check.
    pub saturation: Option<Saturation>,
}

const SIGNALS: [&str; 3] = ["sd_steer", "sd_throttle", "total_u"];
const BUFFERS: [usize; 3] = [3, 5, 10];

/// `[seed][episode]` success values of one entrant's budget in one town.
fn success(towns: &[&TownEpisodes]) -> Vec<Vec<f64>> {
    towns
        .iter()
        .map(|t| t.success.iter().map(|&s| f64::from(u8::from(s))).collect())
        .collect()
}

fn km_per_infraction(km: &[Vec<f64>], inf: &[Vec<f64>], draw: &Draw) -> f64 {
    let total_km: f64 = draw.iter().map(|&(g, m)| km[g][m]).sum();
    let total_inf: f64 = draw.iter().map(|&(g, m)| inf[g][m]).sum();
    if total_inf > 0.0 {
        total_km / total_inf
    } else {
        total_km
    }
}

/// A rate's interval: clustered bootstrap over ≥ 2 seeds, Wilson for one.
fn rate(values: &[Vec<f64>], boot: &Bootstrap) -> Result<Interval> {
    if values.len() == 1 {
        let n = values[0].len();
        let k = values[0].iter().filter(|&&v| v > 0.5).count();
        wilson(k, n, boot.level)
    } else {
        boot.mean(values)
    }
}

fn sizes(values: &[Vec<f64>]) -> Vec<usize> {
    values.iter().map(Vec::len).collect()
}

/// Summarises the raw measurements of [`run`](super::run).
pub fn summarise(
    seeds: &[EfficiencySeed],
    fig3: &[Vec<SignalEpisode>],
    budgets: &[usize],
    boot: &Bootstrap,
) -> Result<EfficiencySummary> {
    let first = seeds.first().ok_or(Error::EmptyDataset {
        what: "efficiency: seeds",
    })?;
    let names: Vec<String> = first.curves.iter().map(|c| c.algorithm.clone()).collect();
    // [entrant][budget][town] → [seed][episode]
    let mut succ: Vec<Vec<[Vec<Vec<f64>>; 2]>> = Vec::new();
    for (a, name) in names.iter().enumerate() {
        let mut per_budget = Vec::new();
        for (b, &budget) in budgets.iter().enumerate() {
            let mut points: Vec<&super::BudgetResult> = Vec::with_capacity(seeds.len());
            for s in seeds {
                let point = s
                    .curves
                    .get(a)
                    .filter(|c| &c.algorithm == name)
                    .and_then(|c| c.points.get(b))
                    .ok_or_else(|| {
                        Error::Inconsistent(format!(
                            "efficiency: seed {} lacks `{name}` at budget {budget}",
                            s.seed
                        ))
                    })?;
                points.push(point);
            }
            let t1: Vec<&TownEpisodes> = points.iter().map(|p| &p.town1).collect();
            let t2: Vec<&TownEpisodes> = points.iter().map(|p| &p.town2).collect();
            per_budget.push([success(&t1), success(&t2)]);
        }
        succ.push(per_budget);
    }
    let reference = names.iter().position(|n| n == REFERENCE);
    let stream =
        |a: usize, b: usize, k: u64| boot.stream(((a as u64) << 32) | ((b as u64) << 8) | k);

    let mut curves = Vec::with_capacity(names.len());
    for (a, name) in names.iter().enumerate() {
        let mut points = Vec::with_capacity(budgets.len());
        for (b, &budget) in budgets.iter().enumerate() {
            let raw: Vec<&super::BudgetResult> =
                seeds.iter().map(|s| &s.curves[a].points[b]).collect();
            let kmpi = |town: usize, k: u64| -> Result<Interval> {
                let pick = |p: &super::BudgetResult| {
                    if town == 0 {
                        p.town1.clone()
                    } else {
                        p.town2.clone()
                    }
                };
                let km: Vec<Vec<f64>> = raw.iter().map(|p| pick(p).km).collect();
                let inf: Vec<Vec<f64>> = raw
                    .iter()
                    .map(|p| pick(p).infractions.iter().map(|&i| i as f64).collect())
                    .collect();
                stream(a, b, k).clustered(&sizes(&km), |d| km_per_infraction(&km, &inf, d))
            };
            let diff = |town: usize, k: u64| -> Result<Option<Interval>> {
                match reference {
                    Some(r) if r != a => stream(a, b, k)
                        .paired_difference(&succ[a][b][town], &succ[r][b][town])
                        .map(Some),
                    _ => Ok(None),
                }
            };
            let per_label = |f: &dyn Fn(&super::Effort) -> usize| -> f64 {
                let v: Vec<f64> = raw
                    .iter()
                    .map(|p| f(&p.effort) as f64 / p.effort.labels.max(1) as f64)
                    .collect();
                v.iter().sum::<f64>() / v.len() as f64
            };
            let episodes: usize = raw.iter().map(|p| p.effort.episodes).sum();
            let with_inf: usize = raw.iter().map(|p| p.effort.episodes_with_infraction).sum();
            points.push(PointSummary {
                budget,
                success_town1: rate(&succ[a][b][0], &stream(a, b, 1))?,
                success_town2: rate(&succ[a][b][1], &stream(a, b, 2))?,
                km_per_infraction_town1: kmpi(0, 3)?,
                km_per_infraction_town2: kmpi(1, 4)?,
                success_vs_reference_town1: diff(0, 5)?,
                success_vs_reference_town2: diff(1, 6)?,
                expert_frames_per_label: per_label(&|e| e.expert_frames),
                switches_per_label: per_label(&|e| e.switches),
                infractions_per_label: per_label(&|e| e.infractions),
                collection_infraction_rate: (episodes > 0)
                    .then(|| with_inf as f64 / episodes as f64),
            });
        }
        let auc = |values: &[Vec<Vec<f64>>], draw: &Draw| -> f64 {
            let ys: Vec<f64> = values.iter().map(|v| mean_of(v, draw)).collect();
            log_label_auc(budgets, &ys).unwrap_or(f64::NAN)
        };
        let town_values = |a: usize, town: usize| -> Vec<Vec<Vec<f64>>> {
            succ[a].iter().map(|b| b[town].clone()).collect()
        };
        let area = |town: usize, k: u64| -> Result<Interval> {
            let v = town_values(a, town);
            stream(a, 0xFF, k).clustered(&sizes(&v[0]), |d| auc(&v, d))
        };
        let area_diff = |town: usize, k: u64| -> Result<Option<Interval>> {
            match reference {
                Some(r) if r != a => {
                    let (v, w) = (town_values(a, town), town_values(r, town));
                    if sizes(&v[0]) != sizes(&w[0]) {
                        return Err(Error::Inconsistent(
                            "efficiency: entrants were evaluated on different episode counts"
                                .into(),
                        ));
                    }
                    stream(a, 0xFF, k)
                        .clustered(&sizes(&v[0]), |d| auc(&v, d) - auc(&w, d))
                        .map(Some)
                }
                _ => Ok(None),
            }
        };
        let last = budgets.len() - 1;
        let by_seed: Vec<f64> = seeds
            .iter()
            .map(|s| {
                let e = &s.curves[a].points[last].effort;
                e.episodes_with_infraction as f64 / e.episodes.max(1) as f64
            })
            .collect();
        let collected = seeds
            .iter()
            .all(|s| s.curves[a].points[last].effort.episodes > 0);
        curves.push(CurveSummary {
            algorithm: name.clone(),
            points,
            auc_town1: area(0, 1)?,
            auc_town2: area(1, 2)?,
            auc_vs_reference_town1: area_diff(0, 3)?,
            auc_vs_reference_town2: area_diff(1, 4)?,
            collection_infraction_rate_by_seed: collected.then_some(by_seed),
        });
    }

    let starter = |town: usize| -> Result<Interval> {
        let t: Vec<&TownEpisodes> = seeds
            .iter()
            .map(|s| {
                if town == 0 {
                    &s.starter_town1
                } else {
                    &s.starter_town2
                }
            })
            .collect();
        rate(&success(&t), &boot.stream(0xA11 + town as u64))
    };
    let middle = (budgets.len() - 1) / 2;
    let saturation = curves
        .iter()
        .map(|c| (c.points[middle].success_town2.estimate, c.algorithm.clone()))
        .max_by(|x, y| x.0.total_cmp(&y.0))
        .map(|(best, algorithm)| Saturation {
            budget: budgets[middle],
            best_town2: best,
            algorithm,
            saturated: best > 0.95,
        });
    Ok(EfficiencySummary {
        seeds: seeds.len(),
        eval_episodes: first.starter_town1.success.len(),
        starter_town1: starter(0)?,
        starter_town2: starter(1)?,
        curves,
        fig3: fig3_pooled(fig3, boot),
        saturation,
    })
}

/// Fig. 3's AUCs pooled over seeds with intervals; a curve without
/// infractions enough for an interval has `auc: None`.
fn fig3_pooled(fig3: &[Vec<SignalEpisode>], boot: &Bootstrap) -> Vec<PooledAuc> {
    if fig3.is_empty() || fig3.iter().any(Vec::is_empty) {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (k, &buffer) in BUFFERS.iter().enumerate() {
        let groups: Vec<Vec<ScoredEpisode>> = fig3
            .iter()
            .map(|episodes| {
                episodes
                    .iter()
                    .map(|e| ScoredEpisode {
                        scores: vec![e.sd_steer.clone(), e.sd_throttle.clone(), e.total_u.clone()],
                        labels: label_with_buffer(&e.infraction_steps, e.total_u.len(), buffer),
                    })
                    .collect()
            })
            .collect();
        let positives = groups
            .iter()
            .flatten()
            .map(|e| e.labels.iter().filter(|&&l| l).count())
            .sum();
        let frames: usize = groups.iter().flatten().map(|e| e.labels.len()).sum();
        for (s, signal) in SIGNALS.iter().enumerate() {
            let b = boot.stream(0xF160 + (k * 8 + s) as u64);
            out.push(PooledAuc {
                signal: signal.to_string(),
                buffer,
                auc: pooled_auc(&groups, s, &b).ok(),
                total_u_minus_this: (s < 2)
                    .then(|| pooled_auc_difference(&groups, 2, s, &b.stream(1)).ok())
                    .flatten(),
                positives,
                negatives: frames - positives,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::{claims, BudgetResult, EfficiencyResults, Effort, SeedCurve};
    use super::*;

    fn town(success: bool, n: usize) -> TownEpisodes {
        TownEpisodes {
            success: vec![success; n],
            km: vec![0.5; n],
            infractions: vec![usize::from(!success); n],
        }
    }

    fn seed(seed: u64, uail_wins: bool) -> EfficiencySeed {
        let curve = |name: &str, good: bool| SeedCurve {
            algorithm: name.into(),
            points: [10, 20]
                .iter()
                .map(|&budget| BudgetResult {
                    budget,
                    frames: 100 + budget,
                    effort: Effort {
                        labels: budget,
                        episodes: 4,
                        episodes_with_infraction: usize::from(!good),
                        ..Effort::default()
                    },
                    town1: town(good, 10),
                    town2: town(good, 10),
                })
                .collect(),
        };
        EfficiencySeed {
            seed,
            starter_frames: 100,
            starter_town1: town(false, 10),
            starter_town2: town(false, 10),
            curves: vec![
                curve("Stochastic mix", !uail_wins),
                curve("UAIL", uail_wins),
            ],
        }
    }

    #[test]
    fn a_clear_difference_gets_its_verdict_and_summaries_are_exact() {
        let boot = Bootstrap {
            resamples: 200,
            level: 0.95,
            seed: 1,
        };
        let seeds = [seed(0, true), seed(1, true)];
        let s = summarise(&seeds, &[], &[10, 20], &boot).unwrap();
        let mix = &s.curves[0];
        assert_eq!(mix.algorithm, "Stochastic mix");
        let d = mix.auc_vs_reference_town2.unwrap();
        assert_eq!((d.estimate, d.lo, d.hi), (-1.0, -1.0, -1.0));
        assert!(s.curves[1].auc_vs_reference_town2.is_none());
        assert_eq!(s.curves[1].auc_town1.estimate, 1.0);
        // Km per infraction: 10 episodes × 0.5 km over 10 infractions.
        assert!((mix.points[0].km_per_infraction_town1.estimate - 0.5).abs() < 1e-12);
        // Without infractions it is the km driven (a lower bound).
        assert!((s.curves[1].points[0].km_per_infraction_town1.estimate - 10.0).abs() < 1e-12);
        assert_eq!(mix.points[1].collection_infraction_rate, Some(0.25));
        let sat = s.saturation.as_ref().unwrap();
        assert_eq!((sat.budget, sat.saturated), (10, true));

        let results = EfficiencyResults {
            seeds: seeds.to_vec(),
            fig3_episodes: Vec::new(),
            summary: s,
            claims: Vec::new(),
        };
        let table1 = crate::reproduce::Table1 {
            rows: Vec::new(),
            town1_avg: 0.0,
            town2_avg: 0.0,
            seen_avg: 0.0,
            unseen_avg: 0.0,
            town2_minus_town1: None,
            unseen_minus_seen: None,
        };
        let found = claims(&results, &table1, &boot);
        let verdict = |needle: &str| {
            found
                .iter()
                .find(|c| c.claim.contains(needle))
                .map(|c| c.verdict)
                .unwrap()
        };
        use crate::report::Verdict;
        assert_eq!(verdict("than Stochastic mix's (town2"), Verdict::Reproduced);
        assert_eq!(
            verdict("fewer infractions than Stochastic mix"),
            Verdict::Reproduced
        );
        // Absent algorithms and missing studies are inconclusive, with a note.
        let noise = found
            .iter()
            .find(|c| c.claim.contains("Random noise's (town1"))
            .unwrap();
        assert_eq!(
            (noise.verdict, noise.note.is_some()),
            (Verdict::Inconclusive, true)
        );

        // The other way round, the same rule says "not reproduced".
        let seeds = [seed(0, false), seed(1, false)];
        let s = summarise(&seeds, &[], &[10, 20], &boot).unwrap();
        let results = EfficiencyResults {
            seeds: seeds.to_vec(),
            fig3_episodes: Vec::new(),
            summary: s,
            claims: Vec::new(),
        };
        let found = claims(&results, &table1, &boot);
        let c = found
            .iter()
            .find(|c| c.claim.contains("than Stochastic mix's (town1"))
            .unwrap();
        assert_eq!(c.verdict, Verdict::NotReproduced);
    }
}
