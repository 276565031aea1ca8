//! Writing a run's outputs: `results.json`, `REPORT.md` and the figures.

use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use super::figures;
use super::{Results, Run, Table2Row};
use crate::drive::Town;
use crate::report::MeanStd;
use crate::{Error, Result};

/// The paper's Table II: infraction rate, success town1/town2, km per infraction town1/town2.
const PAPER_TABLE2: [(&str, Option<f64>, [f64; 4]); 7] = [
    ("Passive (full)", None, [0.55, 0.40, 0.69, 0.55]),
    ("Baseline", None, [0.52, 0.34, 0.90, 0.47]),
    ("Starter set", None, [0.41, 0.24, 0.65, 0.56]),
    ("Active filter", None, [0.68, 0.51, 0.90, 0.67]),
    ("Stochastic mix", Some(0.2005), [0.58, 0.44, 0.83, 0.47]),
    ("Random noise", Some(0.1954), [0.73, 0.51, 0.75, 0.51]),
    ("UAIL", Some(0.1383), [0.74, 0.61, 0.88, 0.63]),
];

/// The paper's Table I medians (follow, left, right, straight).
const PAPER_TABLE1: [[f64; 4]; 5] = [
    [0.694, 0.827, 0.868, 0.667],
    [0.739, 0.823, 0.854, 0.717],
    [0.737, 0.870, 0.903, 0.757],
    [0.759, 0.852, 0.881, 0.815],
    [0.740, 0.809, 0.952, 0.753],
];
const PAPER_TABLE1_AVG: [(&str, f64); 4] = [
    ("Map Town1 avg.", 0.788),
    ("Map Town2 avg.", 0.820),
    ("Seen weather avg.", 0.791),
    ("Unseen weather avg.", 0.815),
];

/// The files a run writes.
pub const OUTPUTS: [&str; 6] = [
    "results.json",
    "REPORT.md",
    "fig3_roc.png",
    "learning_curves.png",
    "fig4_town2_map.png",
    "label_efficiency.png",
];

/// Writes `results.json`, `REPORT.md` and the PNG figures into `dir`
/// (created if needed).
pub fn write_outputs(run: &Run, dir: &Path) -> Result<()> {
    run.results.validate()?;
    fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    // Atomic: a failed or killed write leaves the previous file, never a torn one.
    let write = |name: &str, bytes: &[u8]| {
        crate::files::write_atomic(dir.join(name), |w| std::io::Write::write_all(w, bytes))
    };
    let mut json =
        serde_json::to_string_pretty(&run.results).map_err(|e| Error::json("results.json", e))?;
    json.push('\n');
    write(OUTPUTS[0], json.as_bytes())?;
    write_report(&run.results, dir)
}

/// Writes the figures and `REPORT.md` of a run's [`Results`] into `dir`
/// (created if needed) — everything [`write_outputs`] writes but
/// `results.json`: `REPORT.md`, `fig3_roc.png`, `learning_curves.png`,
/// `fig4_town2_map.png` where the results keep the map's frames
/// ([`Results::map`]) and `label_efficiency.png` with the label-efficiency
/// comparison. `uail report` re-renders a saved run with it.
pub fn write_report(results: &Results, dir: &Path) -> Result<()> {
    results.validate()?;
    fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    crate::files::write_atomic(dir.join(OUTPUTS[1]), |w| {
        std::io::Write::write_all(w, markdown(results).as_bytes())
    })?;
    figures::roc_figure(&dir.join(OUTPUTS[2]), &results.roc)?;
    figures::curve_figure(&dir.join(OUTPUTS[3]), &results.curves)?;
    if let (Some(config), Some(efficiency)) = (&results.config.efficiency, &results.efficiency) {
        super::efficiency::efficiency_figure(
            &dir.join(OUTPUTS[5]),
            &efficiency.summary.curves,
            &config.budgets,
        )?;
    }
    if let Some(map) = &results.map {
        // Red frames: the first seed's UAIL η on the windowed uncertainty.
        let eta = results.seeds.first().map_or(f64::NAN, |s| s.uail_eta);
        figures::map_view(
            &dir.join(OUTPUTS[4]),
            &*Town::named_or_file("town2")?,
            map,
            results.config.uail_window,
            eta,
            results.config.difficulty.preset().lights,
        )?;
    }
    Ok(())
}

fn ms(value: &MeanStd, percent: bool) -> String {
    if percent {
        format!("{:.1} ± {:.1} %", 100.0 * value.mean, 100.0 * value.std)
    } else {
        format!("{:.2} ± {:.2}", value.mean, value.std)
    }
}

fn opt(value: Option<f64>, digits: usize) -> String {
    value.map_or("–".into(), |v| format!("{v:.digits$}"))
}

fn table2(out: &mut String, rows: &[Table2Row], with_paper: bool) {
    if with_paper {
        out.push_str("| Dataset | Infraction rate (ours) | (paper) | Expert share (ours) | Success town1 (ours) | (paper) | Success town2 (ours) | (paper) | Km/infraction town1 (ours) | (paper) | Km/infraction town2 (ours) | (paper) |\n");
        out.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    } else {
        out.push_str("| Dataset | Infraction rate | Expert share | Success town1 | Success town2 | Km/infraction town1 | Km/infraction town2 |\n");
        out.push_str("|---|---|---|---|---|---|---|\n");
    }
    for row in rows {
        let paper = PAPER_TABLE2.iter().find(|p| p.0 == row.name);
        let rate = row
            .infraction_rate
            .as_ref()
            .map_or("–".into(), |v| ms(v, true));
        let share = row
            .expert_share
            .as_ref()
            .map_or("–".into(), |v| ms(v, true));
        if with_paper {
            let p = |i: usize| paper.map_or("–".into(), |p| format!("{:.2}", p.2[i]));
            let p_rate = paper
                .and_then(|p| p.1)
                .map_or("–".into(), |r| format!("{:.2} %", 100.0 * r));
            let _ = writeln!(
                out,
                "| {} | {rate} | {p_rate} | {share} | {} | {} | {} | {} | {} | {} | {} | {} |",
                row.name,
                ms(&row.success_town1, false),
                p(0),
                ms(&row.success_town2, false),
                p(1),
                ms(&row.km_per_infraction_town1, false),
                p(2),
                ms(&row.km_per_infraction_town2, false),
                p(3),
            );
        } else {
            let _ = writeln!(
                out,
                "| {} | {rate} | {share} | {} | {} | {} | {} |",
                row.name,
                ms(&row.success_town1, false),
                ms(&row.success_town2, false),
                ms(&row.km_per_infraction_town1, false),
                ms(&row.km_per_infraction_town2, false),
            );
        }
    }
}

/// The report in the paper's layout, our numbers beside the paper's.
pub(crate) fn markdown(results: &Results) -> String {
    let mut out = String::new();
    let c = &results.config;
    let _ = writeln!(out, "# UAIL reproduction report\n");
    let _ = writeln!(
        out,
        "Seeds {:?}; {} passive frames collected; M = {} frames per method; {} evaluation episodes per town; \
         training: {} epochs max, batch {}, lr {}. Every figure below was printed by this run.\n",
        c.seeds, c.passive_frames, c.extra_frames, c.eval_episodes, c.training.epochs, c.training.batch_size, c.training.lr
    );
    for s in &results.seeds {
        let _ = writeln!(
            out,
            "- seed {}: passive {} frames kept ({} episodes dropped for an infraction), starter {} frames, UAIL η = {:.4}",
            s.seed, s.passive_frames, s.passive_dropped_episodes, s.starter_frames, s.uail_eta
        );
    }
    let _ = writeln!(
        out,
        "\n## Table II — performance on the intersections benchmark (mean ± std over seeds)\n"
    );
    table2(&mut out, &results.table2, true);
    let _ = writeln!(out, "\n### The other built-in algorithms, same budget\n");
    table2(&mut out, &results.table2_extra, false);

    let _ = writeln!(
        out,
        "\n## Table I — median uncertainty by scenario (first seed's starter model)\n"
    );
    out.push_str("| Map | Weather | Agents | Follow | Left | Right | Straight | paper: Follow | Left | Right | Straight |\n");
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    for (row, paper) in results.table1.rows.iter().zip(PAPER_TABLE1) {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            row.town,
            if row.seen_weather { "Seen" } else { "Unseen" },
            if row.agents { "Yes" } else { "No" },
            opt(row.medians[0], 4),
            opt(row.medians[1], 4),
            opt(row.medians[2], 4),
            opt(row.medians[3], 4),
            paper[0],
            paper[1],
            paper[2],
            paper[3],
        );
    }
    let t = &results.table1;
    for ((name, paper), ours) in
        PAPER_TABLE1_AVG
            .iter()
            .zip([t.town1_avg, t.town2_avg, t.seen_avg, t.unseen_avg])
    {
        let _ = writeln!(out, "| {name} | | | {ours:.4} | | | | {paper:.3} | | | |");
    }

    let _ = writeln!(out, "\n## Fig. 3 — predicting infractions (AUC)\n");
    out.push_str(
        "| Signal | Buffer | Command | AUC | positives | negatives |\n|---|---|---|---|---|---|\n",
    );
    for r in &results.roc {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.3} | {} | {} |",
            r.signal,
            r.buffer,
            r.command.as_deref().unwrap_or("all"),
            r.roc.auc,
            r.roc.positives,
            r.roc.negatives
        );
    }
    out.push_str("\n![ROC curves](fig3_roc.png)\n");

    let _ = writeln!(out, "\n## Learning curves (first seed)\n");
    out.push_str("| Algorithm | Round | Labels in D | Expert labels added | Success town1 |\n|---|---|---|---|---|\n");
    for curve in &results.curves {
        for p in &curve.points {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {:.3} |",
                curve.algorithm, p.round, p.labels, p.expert_labels, p.success_town1
            );
        }
    }
    out.push_str("\n![Learning curves](learning_curves.png)\n\n![Map view](fig4_town2_map.png)\n");
    if let (Some(config), Some(efficiency)) = (&c.efficiency, &results.efficiency) {
        super::efficiency::markdown(&mut out, config, efficiency, &results.table1);
    }
    out
}
