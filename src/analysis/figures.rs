//! The analysis's pictures: the variants' metrics with intervals and a dot per run, the
//! seed-averaged learning curves with 95 % bands (one picture per metric, the paper's three
//! figures), and the action histograms.

use spikedrive_highway::Action;
use spikedrive_plot::{BarGroup, Bars, Figure, Lines, Panel, PanelKind, Series, palette};

use super::runs::Checkpoint;
use super::study::{ActionRow, Analysis, Metric, Table};

/// A variant's colour, the same in every picture.
fn colour(analysis: &Analysis, variant: &str) -> spikedrive_plot::Rgb {
    palette(
        analysis
            .variants
            .iter()
            .position(|v| v == variant)
            .unwrap_or(0),
    )
}

/// "1 run", "3 runs".
fn runs(n: usize) -> String {
    if n == 1 {
        "1 run".into()
    } else {
        format!("{n} runs")
    }
}

/// Return, crash rate and mean speed per variant of `table`: bar = mean over runs, whisker = 95 %
/// interval (cut at 0 and 1 for the crash rate), dots = runs.
pub(crate) fn variants(table: &Table) -> Figure {
    let categories: Vec<String> = table
        .rows
        .iter()
        .map(|r| format!("{} ({})", r.variant, r.runs.len()))
        .collect();
    let panels = Metric::ALL
        .into_iter()
        .map(|metric| {
            let summaries: Vec<_> = table.rows.iter().map(|r| r.metric(metric)).collect();
            Panel {
                height: 70 + 34 * table.rows.len() as u32,
                x_label: metric.label().into(),
                y_label: "variant (runs)".into(),
                kind: PanelKind::Bars(Bars {
                    categories: categories.clone(),
                    log: false,
                    range: (metric == Metric::CrashRate).then_some((0.0, 1.0)),
                    groups: vec![BarGroup {
                        label: "mean over runs, 95 % interval, runs".into(),
                        colour: palette(0),
                        values: summaries.iter().map(|s| s.estimate.mean).collect(),
                        intervals: summaries.iter().map(|s| s.estimate.ci95).collect(),
                        dots: summaries.iter().map(|s| s.values.clone()).collect(),
                    }],
                }),
            }
        })
        .collect();
    Figure {
        title: format!(
            "Variants at the {} checkpoint: {}",
            table.checkpoint.name(),
            table.seeds
        ),
        notes: vec![],
        width: 900,
        panels,
    }
}

/// The learning curve of `metric`: per variant the mean over runs at every evaluation step and
/// its 95 % band (where at least two runs were evaluated).
pub(crate) fn curve(analysis: &Analysis, metric: Metric, seeds: &str) -> Figure {
    let series = analysis
        .curves
        .iter()
        .filter(|c| c.metric == metric)
        .map(|c| {
            let n = c.points.iter().map(|p| p.estimate.n).max().unwrap_or(0);
            let mut s = Series::line(
                format!("{} ({})", c.variant, runs(n)),
                colour(analysis, &c.variant),
                c.points
                    .iter()
                    .map(|p| (p.step as f64, p.estimate.mean))
                    .collect(),
            );
            s.band = c
                .points
                .iter()
                .filter_map(|p| p.estimate.ci95.map(|(lo, hi)| (p.step as f64, lo, hi)))
                .collect();
            s
        })
        .collect();
    let y_range = (metric == Metric::CrashRate).then_some((0.0, 1.0));
    Figure {
        title: format!(
            "{} over training, mean over runs and 95 % band",
            metric.label()
        ),
        notes: vec![seeds.to_owned()],
        width: 900,
        panels: vec![Panel {
            height: 420,
            x_label: "environment steps".into(),
            y_label: metric.label().into(),
            kind: PanelKind::Lines(Lines {
                x_range: None,
                y_range,
                series,
            }),
        }],
    }
}

/// Per action the share of decisions per variant at `checkpoint`: bar = mean share over runs,
/// whisker = 95 % interval (cut at 0 and 1), dots = runs.
pub(crate) fn actions(analysis: &Analysis, rows: &[&ActionRow], checkpoint: Checkpoint) -> Figure {
    let groups = rows
        .iter()
        .map(|r| BarGroup {
            label: format!("{} ({})", r.variant, runs(r.runs.len())),
            colour: colour(analysis, &r.variant),
            values: r.share_estimates.iter().map(|e| e.mean).collect(),
            intervals: r.share_estimates.iter().map(|e| e.ci95).collect(),
            dots: r.shares.clone(),
        })
        .collect();
    Figure {
        title: format!(
            "Actions taken in the held-out episodes, {} checkpoint",
            checkpoint.name()
        ),
        notes: vec![],
        width: 900,
        panels: vec![Panel {
            height: 80 + 26 * (Action::ALL.len() * rows.len().max(1)) as u32,
            x_label: "share of decisions".into(),
            y_label: "action".into(),
            kind: PanelKind::Bars(Bars {
                categories: Action::ALL.iter().map(|a| a.name().to_owned()).collect(),
                log: false,
                range: Some((0.0, 1.0)),
                groups,
            }),
        }],
    }
}
