//! `uail inspect`: what a dataset directory holds, round by round.

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use crate::dataset::{Counts, Dataset, DatasetSummary, Manifest, RoundStats};
use crate::{Error, Result};

/// Arguments of `uail inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Dataset directory (as written by `uail collect`, `drive-ui` or the
    /// Python collector). It is read and checked whole, as training reads it.
    #[arg(long)]
    pub data: PathBuf,
    /// Print JSON: the summary, the manifest's per-round collection
    /// statistics (`progress`) and its collection record.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct InspectReport<'a> {
    dir: &'a std::path::Path,
    schema_version: u32,
    summary: &'a DatasetSummary,
    progress: &'a [RoundStats],
    collection: Option<&'a serde_json::Value>,
}

/// Runs `uail inspect`.
pub fn run(args: &InspectArgs) -> Result<()> {
    let (dataset, manifest) = Dataset::load_with_manifest(&args.data)?;
    let summary = DatasetSummary::of(&dataset);
    if args.json {
        let report = InspectReport {
            dir: &args.data,
            schema_version: manifest.schema_version,
            summary: &summary,
            progress: &manifest.progress,
            collection: manifest.collection.as_ref(),
        };
        let json = serde_json::to_string_pretty(&report)
            .map_err(|e| Error::json("the inspect report", e))?;
        return outln!("{json}");
    }
    for line in text(&args.data, &manifest, &summary) {
        outln!("{line}")?;
    }
    Ok(())
}

/// The report as lines of text.
fn text(dir: &std::path::Path, manifest: &Manifest, summary: &DatasetSummary) -> Vec<String> {
    let mut lines = vec![format!(
        "{}: schema {}, {}",
        dir.display(),
        manifest.schema_version,
        super::shape_text(summary.feature_dim, summary.action_dim, summary.image_shape),
    )];
    lines.push(format!(
        "{:<6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>11}  ends",
        "part", "episodes", "labels", "visited", "expert", "agent", "perturbed", "infractions"
    ));
    let row = |name: String, c: &Counts| {
        let ends: Vec<String> = c.ends.iter().map(|(end, n)| format!("{end} {n}")).collect();
        format!(
            "{name:<6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>11}  {}",
            c.episodes,
            c.labels,
            c.visited,
            c.expert_labels,
            c.agent_labels,
            c.perturbed_labels,
            c.infractions,
            ends.join(", ")
        )
    };
    let part_name = |round: Option<usize>| round.map_or("D0".into(), |r| r.to_string());
    for part in &summary.parts {
        lines.push(row(part_name(part.round), &part.counts));
    }
    if summary.parts.len() > 1 {
        lines.push(row("total".into(), &summary.total));
    }
    for part in &summary.parts {
        if let Some(u) = part.counts.uncertainty {
            lines.push(format!(
                "uncertainty, {}: {} scored labels, min {:.4}, median {:.4}, p90 {:.4}, max {:.4}",
                part.round
                    .map_or("D0 (demonstrations)".into(), |r| format!("round {r}")),
                u.count,
                u.min,
                u.median,
                u.p90,
                u.max
            ));
        }
    }
    if !summary.total.labels_by_command.is_empty() {
        let by_command: Vec<String> = summary
            .total
            .labels_by_command
            .iter()
            .map(|(command, n)| format!("{command}: {n}"))
            .collect();
        lines.push(format!("labels by command: {}", by_command.join(", ")));
    }
    if let Some(collection) = &manifest.collection {
        lines.push(format!("collection: {}", one_line(collection, 200)));
    }
    lines
}

/// `value` as compact JSON, cut to at most `max` characters.
fn one_line(value: &serde_json::Value, max: usize) -> String {
    let text = value.to_string();
    if text.chars().count() <= max {
        return text;
    }
    let cut: String = text.chars().take(max).collect();
    format!("{cut}… (whole record: --json)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_records_are_cut_on_a_character() {
        let value = serde_json::json!({ "note": "é".repeat(300) });
        let line = one_line(&value, 20);
        assert!(line.starts_with("{\"note\":\"éééé"), "{line}");
        assert!(line.ends_with("(whole record: --json)"));
        assert_eq!(one_line(&serde_json::json!(1), 20), "1");
    }
}
