//! The analysis written out: a text summary for people, CSV files for tools, the pictures, and
//! the Markdown results page (docs/results.md) with its tables, pictures, commands and claims.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use spikedrive_highway::Action;
use spikedrive_model::Preset;
use spikedrive_plot::Figure;

use super::figures;
use super::runs::{Checkpoint, HeldOut};
use super::stats::{Estimate, p_text};
use super::study::{ALPHA, Analysis, Metric, PairTest, Source, Subject, Table, VariantRow};
use spikedrive_files::write_file;

/// `mean [lo, hi]`, or the mean alone for one run.
fn est(e: &Estimate, decimals: usize) -> String {
    match e.ci95 {
        Some((lo, hi)) => format!("{:.decimals$} [{lo:.decimals$}, {hi:.decimals$}]", e.mean),
        None => format!("{:.decimals$}", e.mean),
    }
}

fn decimals(metric: Metric) -> usize {
    match metric {
        Metric::CrashRate => 3,
        Metric::Return | Metric::MeanSpeed => 2,
    }
}

/// A variant row's cells: variant, runs, then return, crash rate and speed as `mean [lo, hi]`.
fn cells(r: &VariantRow) -> [String; 5] {
    let [ret, crash, speed] = Metric::ALL.map(|m| est(&r.metric(m).estimate, decimals(m)));
    [
        r.variant.clone(),
        r.runs.len().to_string(),
        ret,
        crash,
        speed,
    ]
}

fn capitalised(text: &str) -> String {
    let mut chars = text.chars();
    chars
        .next()
        .map_or_else(String::new, |c| c.to_uppercase().chain(chars).collect())
}

/// A table's heading in words.
pub(crate) fn heading(t: &Table) -> String {
    let source = match t.source {
        Source::HeldOut => "held-out evaluation through the runtime",
        Source::Training => "training-time evaluation (eval.jsonl)",
    };
    let checkpoint = match t.checkpoint {
        Checkpoint::Last => "last checkpoint (last/)",
        Checkpoint::Selected => "selected checkpoint (best/)",
    };
    format!("{source}, {checkpoint}: {}", t.seeds)
}

fn test_cells(t: &PairTest) -> [String; 4] {
    let (welch, df) = t.welch.map_or_else(
        || ("n/a".to_owned(), "n/a".to_owned()),
        |w| {
            (
                format!("t = {:.2}, p = {:.3}", w.t, w.p),
                format!("{:.1}", w.df),
            )
        },
    );
    let perm = format!(
        "{} ({}{})",
        p_text(t.permutation.p),
        t.permutation.relabelings,
        if t.permutation.exact { "" } else { " sampled" }
    );
    let sig = if t.significant { "yes" } else { "no" }.to_owned();
    [welch, df, perm, sig]
}

/// The text summary printed by `compare`.
pub(crate) fn text(a: &Analysis) -> String {
    let mut s = String::new();
    for t in &a.tables {
        let _ = writeln!(s, "{}", heading(t));
        let _ = writeln!(
            s,
            "  {:<13} {:>4}  {:<26} {:<26} {:<26}",
            "variant", "runs", "return [95% CI]", "crash rate [95% CI]", "speed [95% CI]"
        );
        for r in &t.rows {
            let [v, n, ret, crash, speed] = cells(r);
            let _ = writeln!(s, "  {v:<13} {n:>4}  {ret:<26} {crash:<26} {speed:<26}");
        }
        for test in t.tests.iter().filter(|x| x.metric == Metric::Return) {
            let [welch, df, perm, sig] = test_cells(test);
            let _ = writeln!(
                s,
                "  return {} vs {}: diff {:+.2}, Welch {welch}, df {df}; permutation p {perm}; significant {sig}",
                test.a, test.b, test.diff
            );
        }
        s.push('\n');
    }
    for row in &a.actions {
        let total: u64 = row.counts.iter().sum();
        let shares: Vec<String> = Action::ALL
            .iter()
            .zip(&row.counts)
            .map(|(a, &c)| format!("{} {:.3}", a.name(), c as f64 / total as f64))
            .collect();
        let _ = writeln!(
            s,
            "actions, {} checkpoint, {} ({} runs, {total} decisions): {}",
            row.checkpoint.name(),
            row.variant,
            row.runs.len(),
            shares.join(", ")
        );
    }
    if !a.claims.is_empty() {
        let _ = writeln!(s, "\nthe paper's claims, judged on the {}:", a.claims_basis);
    }
    for c in &a.claims {
        let _ = writeln!(s, "  {}: {}\n      {}", c.paper, c.verdict.text(), c.ours);
    }
    s
}

/// One row per held-out model evaluation.
pub(crate) fn models_csv(models: &[HeldOut]) -> String {
    let mut s = "model,variant,mean_return,crash_rate,mean_speed\n".to_owned();
    for m in models {
        let _ = writeln!(
            s,
            "{},{},{},{},{}",
            m.model.display(),
            m.variant,
            m.mean_return,
            m.crash_rate,
            m.mean_speed
        );
    }
    s
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |v| v.to_string())
}

/// One row per table, variant and metric.
fn variants_csv(a: &Analysis) -> String {
    let mut s =
        "source,checkpoint,variant,metric,runs,mean,sd,ci95_low,ci95_high,values\n".to_owned();
    for t in &a.tables {
        for r in &t.rows {
            for m in &r.metrics {
                let e = &m.estimate;
                let values: Vec<String> = m.values.iter().map(f64::to_string).collect();
                let _ = writeln!(
                    s,
                    "{},{},{},{},{},{},{},{},{},{}",
                    source_key(t.source),
                    t.checkpoint.name(),
                    r.variant,
                    m.metric.key(),
                    e.n,
                    e.mean,
                    opt(e.sd),
                    opt(e.ci95.map(|c| c.0)),
                    opt(e.ci95.map(|c| c.1)),
                    values.join(" ")
                );
            }
        }
    }
    s
}

fn source_key(s: Source) -> &'static str {
    match s {
        Source::HeldOut => "held-out",
        Source::Training => "training",
    }
}

/// One row per test.
fn tests_csv(a: &Analysis) -> String {
    let mut s = "source,checkpoint,a,b,metric,n_a,n_b,diff,welch_t,welch_df,welch_p,permutation_p,relabelings,exact,significant\n".to_owned();
    for t in &a.tables {
        for x in &t.tests {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                source_key(t.source),
                t.checkpoint.name(),
                x.a,
                x.b,
                x.metric.key(),
                x.n_a,
                x.n_b,
                x.diff,
                opt(x.welch.map(|w| w.t)),
                opt(x.welch.map(|w| w.df)),
                opt(x.welch.map(|w| w.p)),
                x.permutation.p,
                x.permutation.relabelings,
                x.permutation.exact,
                x.significant
            );
        }
    }
    s
}

/// One row per curve point.
fn curves_csv(a: &Analysis) -> String {
    let mut s = "variant,metric,step,runs,mean,ci95_low,ci95_high\n".to_owned();
    for c in &a.curves {
        for p in &c.points {
            let e = &p.estimate;
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{}",
                c.variant,
                c.metric.key(),
                p.step,
                e.n,
                e.mean,
                opt(e.ci95.map(|c| c.0)),
                opt(e.ci95.map(|c| c.1))
            );
        }
    }
    s
}

/// One row per variant, checkpoint and action.
fn actions_csv(a: &Analysis) -> String {
    let mut s = "checkpoint,variant,action,count,runs,mean_share,ci95_low,ci95_high\n".to_owned();
    for r in &a.actions {
        for (i, action) in Action::ALL.iter().enumerate() {
            let e = &r.share_estimates[i];
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{}",
                r.checkpoint.name(),
                r.variant,
                action.name(),
                r.counts[i],
                e.n,
                e.mean,
                opt(e.ci95.map(|c| c.0)),
                opt(e.ci95.map(|c| c.1))
            );
        }
    }
    s
}

/// Writes `figure` as `dir/stem.svg` and `dir/stem.png`.
pub(crate) fn write_figure(figure: &Figure, path: &Path) -> Result<()> {
    for (extension, bytes) in figure.render()? {
        write_file(&path.with_extension(extension), &bytes)?;
    }
    Ok(())
}

/// The pictures of the analysis, by file stem.
pub(crate) fn pictures(a: &Analysis) -> Vec<(String, Figure)> {
    let mut out = Vec::new();
    for t in &a.tables {
        let stem = format!("variants-{}-{}", source_key(t.source), t.checkpoint.name());
        out.push((stem, figures::variants(t)));
    }
    let seeds = a
        .tables
        .iter()
        .find(|t| t.source == Source::Training)
        .map_or("", |t| t.seeds.as_str());
    if !a.curves.is_empty() {
        for metric in Metric::ALL {
            out.push((
                format!("curve-{}", metric.key()),
                figures::curve(a, metric, seeds),
            ));
        }
    }
    for checkpoint in Checkpoint::ALL {
        let rows: Vec<_> = a
            .actions
            .iter()
            .filter(|r| r.checkpoint == checkpoint)
            .collect();
        if !rows.is_empty() {
            out.push((
                format!("actions-{}", checkpoint.name()),
                figures::actions(a, &rows, checkpoint),
            ));
        }
    }
    out
}

/// Writes the JSON, CSV files and pictures into `dir`.
pub(crate) fn write_all(
    dir: &Path,
    a: &Analysis,
    json: &serde_json::Value,
    models: &[HeldOut],
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let files = [
        ("analysis.json", serde_json::to_string_pretty(json)? + "\n"),
        ("models.csv", models_csv(models)),
        ("variants.csv", variants_csv(a)),
        ("tests.csv", tests_csv(a)),
        ("curves.csv", curves_csv(a)),
        ("actions.csv", actions_csv(a)),
    ];
    for (name, text) in files {
        write_file(&dir.join(name), text.as_bytes())?;
    }
    for (stem, figure) in pictures(a) {
        write_figure(&figure, &dir.join(stem))?;
    }
    Ok(())
}

/// What the results page states about how it was made.
pub(crate) struct Provenance<'a> {
    /// The command line that generated it.
    pub(crate) command: &'a str,
    /// `git describe` of the generating binary's source, when known.
    pub(crate) commit: &'a str,
    /// The folder of pictures and CSV files, relative to the page.
    pub(crate) figures: &'a str,
}

/// The Markdown results page.
pub(crate) fn markdown(a: &Analysis, subjects: &[Subject], p: &Provenance) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Results: the variant study\n\n\
         Generated by `spikedrive compare` (do not edit by hand; rerun the command below). \
         Statistics are over training seeds: per variant the mean and its 95 % Student t interval \
         over runs; a difference counts as significant when Welch's t test and the exact \
         permutation test (every relabeling of the runs) both give p < {ALPHA}.\n\n\
         ```sh\n{}\n```\n\nGenerating binary: {}. Data: the tables as CSV and the full analysis as \
         JSON in [{f}/]({f}/).\n",
        p.command,
        p.commit,
        f = p.figures
    );
    claims_section(&mut s, a);
    for t in &a.tables {
        table_section(&mut s, t, p.figures);
    }
    curves_section(&mut s, a, p.figures);
    actions_section(&mut s, a, p.figures);
    runs_section(&mut s, subjects);
    s
}

fn claims_section(s: &mut String, a: &Analysis) {
    let _ = writeln!(
        s,
        "## The paper's claims beside ours\n\n\
         Paper Sec. V against these runs, judged on the {}; the setup differs (see \"Setup\" \
         below).\n\n\
         | paper (Sec. V) | here | verdict |\n|---|---|---|",
        a.claims_basis
    );
    for c in &a.claims {
        let _ = writeln!(s, "| {} | {} | **{}** |", c.paper, c.ours, c.verdict.text());
    }
    if a.claims.is_empty() {
        let _ = writeln!(s, "| (no runs) | | |");
    }
    s.push('\n');
}

fn table_section(s: &mut String, t: &Table, figures: &str) {
    let _ = writeln!(
        s,
        "## {}\n\n| variant | runs | return | crash rate | mean speed [m/s] |\n|---|---|---|---|---|",
        capitalised(&heading(t))
    );
    for r in &t.rows {
        let [v, n, ret, crash, speed] = cells(r);
        let _ = writeln!(s, "| `{v}` | {n} | {ret} | {crash} | {speed} |");
    }
    if !t.tests.is_empty() {
        let _ = writeln!(
            s,
            "\n| test | metric | difference | Welch | df | permutation p (relabelings) | significant |\n|---|---|---|---|---|---|---|"
        );
        for x in &t.tests {
            let [welch, df, perm, sig] = test_cells(x);
            let _ = writeln!(
                s,
                "| {} vs {} | {} | {:+.3} | {welch} | {df} | {perm} | {sig} |",
                x.a,
                x.b,
                x.metric.label(),
                x.diff
            );
        }
    }
    let stem = format!("variants-{}-{}", source_key(t.source), t.checkpoint.name());
    let _ = writeln!(
        s,
        "\n![{}]({figures}/{stem}.svg)\n\n([PNG]({figures}/{stem}.png))\n",
        heading(t)
    );
}

fn curves_section(s: &mut String, a: &Analysis, figures: &str) {
    if a.curves.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "## Learning curves\n\nEvery run's training-time evaluations (eval.jsonl), averaged over \
         the runs of each variant at every evaluation step, with 95 % bands where two or more runs \
         were evaluated (the paper's three figures).\n"
    );
    for m in Metric::ALL {
        let _ = writeln!(
            s,
            "![{} over training]({figures}/curve-{k}.svg)\n\n([PNG]({figures}/curve-{k}.png))\n",
            m.label(),
            k = m.key()
        );
    }
}

fn actions_section(s: &mut String, a: &Analysis, figures: &str) {
    let _ = writeln!(s, "## Actions\n");
    if a.actions.is_empty() {
        let _ = writeln!(
            s,
            "No held-out evaluation with action counts: the models of these runs were not \
             available, so `compare` could not count their decisions.\n"
        );
        return;
    }
    let names: Vec<&str> = Action::ALL.iter().map(|a| a.name()).collect();
    let _ = writeln!(
        s,
        "Share of decisions in the held-out episodes, mean over runs [95 % interval].\n\n\
         | checkpoint | variant | runs | {} |\n|---|---|---|{}",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    for r in &a.actions {
        let cells: Vec<String> = r.share_estimates.iter().map(|e| est(e, 3)).collect();
        let _ = writeln!(
            s,
            "| {} | `{}` | {} | {} |",
            r.checkpoint.name(),
            r.variant,
            r.runs.len(),
            cells.join(" | ")
        );
    }
    for c in Checkpoint::ALL {
        if a.actions.iter().any(|r| r.checkpoint == c) {
            let _ = writeln!(
                s,
                "\n![actions, {n} checkpoint]({figures}/actions-{n}.svg)",
                n = c.name()
            );
        }
    }
    s.push('\n');
}

fn runs_section(s: &mut String, subjects: &[Subject]) {
    let _ = writeln!(
        s,
        "## Runs\n\nWall time: per evaluation interval its steps over the measured environment \
         steps per second (eval.jsonl), summed.\n\n\
         | run | variant | seed | preset | commit | steps | selected at | wall time [min] | command |\n\
         |---|---|---|---|---|---|---|---|---|"
    );
    for sub in subjects {
        let Some(run) = &sub.run else {
            let _ = writeln!(s, "| `{}` | `{}` | | | | | | | |", sub.name, sub.variant);
            continue;
        };
        let spec = &run.spec;
        let _ = writeln!(
            s,
            "| `{}` | `{}` | {} | `{}` | `{}` | {} | {} | {:.1} | `spikedrive train --run runs/{} --variant {} --preset {} --seed {}` |",
            run.name,
            spec.variant,
            spec.seed,
            spec.preset_name,
            spec.commit,
            run.last().map_or(0, |r| r.step),
            run.selected().map_or(0, |r| r.step),
            run.wall_seconds() / 60.0,
            run.name,
            spec.variant,
            spec.preset_name,
            spec.seed
        );
    }
    setup_section(s, subjects);
}

/// The presets of the runs beside the `paper` preset: resolution and `[train]` settings.
fn setup_section(s: &mut String, subjects: &[Subject]) {
    let mut presets: Vec<(String, String)> = subjects
        .iter()
        .filter_map(|sub| {
            let run = sub.run.as_ref()?;
            let text = std::fs::read_to_string(run.dir.join("run.json")).ok()?;
            let v: serde_json::Value = serde_json::from_str(&text).ok()?;
            Some((
                run.spec.preset_name.clone(),
                v["preset_toml"].as_str()?.to_owned(),
            ))
        })
        .collect();
    presets.sort();
    presets.dedup();
    let _ = writeln!(
        s,
        "\n## Setup\n\nThe paper's setup is the `paper` preset (models/presets/paper.toml) with the \
         `[train]` defaults of docs/training.md \"Presets and the [train] table\" (paper Sec. V-A, \
         V-B). These runs used:\n"
    );
    let paper = Preset::by_name("paper").ok();
    for (name, toml) in presets {
        let Ok(p) = Preset::from_toml(&name, &toml) else {
            let _ = writeln!(s, "- `{name}`: (its recorded preset does not parse)");
            continue;
        };
        let size = |p: &Preset| {
            format!(
                "BEV {}x{}, pseudo-image {}x{}",
                p.sensors.bev.size[0],
                p.sensors.bev.size[1],
                p.sensors.pseudo.size[0],
                p.sensors.pseudo.size[1]
            )
        };
        let train: Vec<String> = p
            .train
            .iter()
            .flatten()
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        let _ = writeln!(
            s,
            "- `{name}`: {}{}; `[train]`: {}",
            size(&p),
            paper
                .as_ref()
                .map_or(String::new(), |q| format!(" (paper preset: {})", size(q))),
            train.join(", ")
        );
    }
}
