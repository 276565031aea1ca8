//! The comparison's part of REPORT.md and of the terminal summary.

use std::fmt::Write as _;

use super::{EfficiencyConfig, EfficiencyResults};
use crate::report::{Interval, RULE};
use crate::reproduce::Table1;

fn iv(i: &Interval, digits: usize) -> String {
    format!(
        "{:.d$} [{:.d$}, {:.d$}]",
        i.estimate,
        i.lo,
        i.hi,
        d = digits
    )
}

fn opt(i: Option<&Interval>, digits: usize) -> String {
    i.map_or("–".into(), |i| iv(i, digits))
}

fn signed(i: &Interval) -> String {
    format!("{:+.3} [{:+.3}, {:+.3}]", i.estimate, i.lo, i.hi)
}

/// The seeds' starter-set sizes: "600 frames" when they agree, else each
/// seed's ("612, 640 and 607 frames: whole episodes, at least 600 asked
/// for").
fn starter_sizes(frames: &[usize], asked: usize) -> String {
    match frames {
        [] => "0 frames".into(),
        [first, rest @ ..] if rest.iter().all(|n| n == first) => format!("{first} frames"),
        [init @ .., last] => {
            let init: Vec<String> = init.iter().map(usize::to_string).collect();
            format!(
                "{} and {last} frames (whole episodes, at least {asked} asked for)",
                init.join(", ")
            )
        }
    }
}

/// The label-efficiency section, Table I's intervals, Fig. 3 pooled and the
/// verdicts.
pub(crate) fn markdown(
    out: &mut String,
    config: &EfficiencyConfig,
    results: &EfficiencyResults,
    table1: &Table1,
) {
    let s = &results.summary;
    let _ = writeln!(out, "\n## Label efficiency (paired seeds)\n");
    let _ = writeln!(
        out,
        "Seeds {:?}, each with its own starter set of {} shared by every algorithm; \
         label budgets {:?} (one aggregation round per budget, retrained after each); \
         {} evaluation episodes per model and town on the `intersections` suite, the same \
         routes, weathers and traffic for every algorithm of a seed; simulator difficulty: {}. \
         Intervals are 95 %: a percentile bootstrap ({} replicates, seed {}) that resamples seeds, \
         then episodes within each seed (Wilson's interval for a rate under a single seed). \
         *AUC* is the area under the success curve over log2(labels), divided by its width: \
         the mean success with every doubling of the budget weighted equally. *Δ vs UAIL* \
         is a paired difference (same seeds and routes resampled together).\n",
        config.seeds,
        starter_sizes(
            &results
                .seeds
                .iter()
                .map(|s| s.starter_frames)
                .collect::<Vec<_>>(),
            config.starter_frames,
        ),
        config.budgets,
        s.eval_episodes,
        config.difficulty.map_or(
            "the reproduction's (`difficulty`, `paper` unless set)",
            |d| d.name()
        ),
        config.bootstrap.resamples,
        config.bootstrap.seed,
    );
    let _ = writeln!(
        out,
        "Starter model (0 new labels): success town1 {}, town2 {}.\n",
        iv(&s.starter_town1, 2),
        iv(&s.starter_town2, 2)
    );
    if let Some(sat) = &s.saturation {
        let _ = writeln!(
            out,
            "Saturation check: at the middle budget ({} labels) the best town2 success is {:.2} ({}){}.\n",
            sat.budget,
            sat.best_town2,
            sat.algorithm,
            if sat.saturated {
                ": above 0.95, **the comparison is saturated** and needs a harder task"
            } else {
                ", not above 0.95"
            }
        );
    }
    let header = |out: &mut String, first: &str| {
        let _ = write!(out, "| {first} |");
        for b in &config.budgets {
            let _ = write!(out, " {b} |");
        }
        out.push('\n');
        out.push_str("|---|");
        for _ in &config.budgets {
            out.push_str("---|");
        }
        out.push('\n');
    };
    type Cell = fn(&super::PointSummary) -> String;
    let tables: [(&str, Cell); 6] = [
        ("Success town1", |p| iv(&p.success_town1, 2)),
        ("Success town2", |p| iv(&p.success_town2, 2)),
        ("Km per infraction town1", |p| {
            iv(&p.km_per_infraction_town1, 2)
        }),
        ("Km per infraction town2", |p| {
            iv(&p.km_per_infraction_town2, 2)
        }),
        ("Success town1, Δ vs UAIL", |p| {
            p.success_vs_reference_town1
                .as_ref()
                .map_or("–".into(), signed)
        }),
        ("Success town2, Δ vs UAIL", |p| {
            p.success_vs_reference_town2
                .as_ref()
                .map_or("–".into(), signed)
        }),
    ];
    for (title, cell) in tables {
        let _ = writeln!(out, "### {title} by label budget\n");
        header(out, "Algorithm");
        for c in &s.curves {
            let _ = write!(out, "| {} |", c.algorithm);
            for p in &c.points {
                let _ = write!(out, " {} |", cell(p));
            }
            out.push('\n');
        }
        out.push('\n');
    }
    let _ = writeln!(out, "### Area under the label-efficiency curve (success)\n");
    out.push_str("| Algorithm | AUC town1 | Δ vs UAIL town1 | AUC town2 | Δ vs UAIL town2 |\n|---|---|---|---|---|\n");
    for c in &s.curves {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} |",
            c.algorithm,
            iv(&c.auc_town1, 3),
            c.auc_vs_reference_town1.as_ref().map_or("–".into(), signed),
            iv(&c.auc_town2, 3),
            c.auc_vs_reference_town2.as_ref().map_or("–".into(), signed),
        );
    }
    let _ = writeln!(
        out,
        "\n### The expert's effort per label (over all rounds, mean over seeds)\n"
    );
    out.push_str("| Algorithm | Expert frames / label | Switches / label | Collection infractions / label | Collection episodes with an infraction |\n|---|---|---|---|---|\n");
    for c in &s.curves {
        if let Some(p) = c.points.last() {
            let _ = writeln!(
                out,
                "| {} | {:.2} | {:.3} | {:.4} | {} |",
                c.algorithm,
                p.expert_frames_per_label,
                p.switches_per_label,
                p.infractions_per_label,
                p.collection_infraction_rate
                    .map_or("– (passive data)".into(), |r| format!(
                        "{:.1} %",
                        100.0 * r
                    )),
            );
        }
    }
    out.push_str("\n![Label efficiency](label_efficiency.png)\n");

    let _ = writeln!(out, "\n## Table I with intervals (median total U; 95 % bootstrap over the scenario's episodes)\n");
    out.push_str("| Map | Weather | Agents | Episodes | Follow | Left | Right | Straight |\n|---|---|---|---|---|---|---|---|\n");
    for r in &table1.rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            r.town,
            if r.seen_weather { "Seen" } else { "Unseen" },
            if r.agents { "Yes" } else { "No" },
            r.episodes,
            opt(r.median_intervals[0].as_ref(), 3),
            opt(r.median_intervals[1].as_ref(), 3),
            opt(r.median_intervals[2].as_ref(), 3),
            opt(r.median_intervals[3].as_ref(), 3),
        );
    }
    let _ = writeln!(
        out,
        "\nTown2 − town1 average: {}; unseen − seen weather: {}.",
        table1.town2_minus_town1.as_ref().map_or("–".into(), signed),
        table1.unseen_minus_seen.as_ref().map_or("–".into(), signed),
    );

    let _ = writeln!(
        out,
        "\n## Fig. 3 pooled over {} seeds (starter models of the label-efficiency comparison in town2, {} episodes each; 95 % bootstrap over seeds and episodes)\n",
        config.fig3_seeds,
        config.fig3_episodes
    );
    out.push_str("| Signal | Buffer | AUC | total U − this | positives | negatives |\n|---|---|---|---|---|---|\n");
    for p in &s.fig3 {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            p.signal,
            p.buffer,
            p.auc
                .as_ref()
                .map_or("– (too few infractions)".into(), |i| iv(i, 3)),
            p.total_u_minus_this.as_ref().map_or("–".into(), signed),
            p.positives,
            p.negatives
        );
    }

    let _ = writeln!(out, "\n## Verdicts\n\n{RULE}\n");
    out.push_str("| Claim | Source | Paper | Measured difference (95 %) | Verdict |\n|---|---|---|---|---|\n");
    for c in &results.claims {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | **{}** |",
            c.claim,
            c.source,
            c.paper,
            c.difference
                .as_ref()
                .map_or(c.note.clone().unwrap_or_default(), signed),
            c.verdict
        );
    }
}

/// The verdicts as terminal lines.
pub fn verdict_lines(results: &EfficiencyResults) -> Vec<String> {
    results
        .claims
        .iter()
        .map(|c| {
            let d = c
                .difference
                .as_ref()
                .map_or(c.note.clone().unwrap_or_default(), signed);
            format!("{}: {} — {d}", c.verdict, c.claim)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::starter_sizes;

    #[test]
    fn starter_sizes_name_each_seed_when_they_differ() {
        assert_eq!(starter_sizes(&[600, 600], 600), "600 frames");
        assert_eq!(starter_sizes(&[612], 600), "612 frames");
        assert_eq!(
            starter_sizes(&[1000, 1000, 807], 600),
            "1000, 1000 and 807 frames (whole episodes, at least 600 asked for)"
        );
        assert_eq!(starter_sizes(&[], 600), "0 frames");
    }
}
