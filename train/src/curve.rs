//! The learning curve of a run as a picture: `curve.svg` and `curve.png` in the run folder,
//! rewritten after every evaluation. Top panel: mean evaluation return against environment steps; bottom panel: crash
//! rate. Both carry the fixed reference policies (always-IDLE, random) on the same test seeds as
//! dashed lines, computed by the simulator itself (so they hold for any `eval_seed`, episode count
//! or environment setting), which is what "the network learned something" is measured against.

use spikedrive_highway::policy::{FixedPolicy, run_episode};
use spikedrive_highway::{ConfigError, Env, HighwayConfig};
use spikedrive_plot::{Figure, Lines, Panel, PanelKind, Rgb, Series};

/// One evaluation of the run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    /// Environment steps when it was taken.
    pub step: u64,
    /// Mean return over the test episodes.
    pub mean_return: f64,
    /// Fraction of test episodes that ended in a crash.
    pub crash_rate: f64,
}

/// A fixed policy's results on the test seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct Baseline {
    /// Legend name.
    pub name: &'static str,
    /// Mean return.
    pub mean_return: f64,
    /// Crash rate.
    pub crash_rate: f64,
}

/// Always-IDLE and random (the reference policies of docs/highway-v0.md §11) on seeds
/// `first_seed..first_seed + episodes`.
pub fn baselines(
    config: &HighwayConfig,
    first_seed: u64,
    episodes: u64,
) -> Result<Vec<Baseline>, ConfigError> {
    let mut env = Env::new(config.clone())?;
    let n = episodes.max(1) as f64;
    let mut out = vec![];
    for (name, policy) in [
        ("always IDLE", FixedPolicy::Idle),
        ("random", FixedPolicy::Random),
    ] {
        let (mut ret, mut crashes) = (0.0, 0u64);
        for seed in first_seed..first_seed + episodes {
            let e = run_episode(&mut env, seed, policy);
            ret += e.total_reward;
            crashes += u64::from(e.crashed);
        }
        out.push(Baseline {
            name,
            mean_return: ret / n,
            crash_rate: crashes as f64 / n,
        });
    }
    Ok(out)
}

const RUN_COLOUR: Rgb = Rgb(27, 158, 119);
const BASELINE_COLOURS: [Rgb; 2] = [Rgb(217, 95, 2), Rgb(117, 112, 179)];

/// The picture for `points` (in step order) and `baselines`, titled `title`; `budget` is the run's
/// step budget (the x axis spans it, so a run in progress shows how far it has come). Top panel:
/// mean return, bottom panel: crash rate, the baselines as dashed levels in both.
pub fn figure(title: &str, budget: u64, points: &[Point], baselines: &[Baseline]) -> Figure {
    let x_max = points
        .iter()
        .map(|p| p.step)
        .max()
        .unwrap_or(0)
        .max(budget)
        .max(1) as f64;
    let last = points
        .iter()
        .rev()
        .find(|p| p.mean_return.is_finite())
        .map_or("no evaluation yet".to_owned(), |p| {
            format!("network {:.2} (step {})", p.mean_return, p.step)
        });
    let panel = |label: &str,
                 height: u32,
                 y_range,
                 value: fn(&Point) -> f64,
                 level: fn(&Baseline) -> f64| {
        let run = Series::line(
            last.clone(),
            RUN_COLOUR,
            points.iter().map(|p| (p.step as f64, value(p))).collect(),
        );
        let mut series: Vec<Series> = baselines
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let label = format!("{} {:.2}", b.name, b.mean_return);
                let colour = BASELINE_COLOURS[i % BASELINE_COLOURS.len()];
                Series::level(Some(label), colour, level(b), (0.0, x_max))
            })
            .collect();
        series.insert(0, run);
        Panel {
            height,
            x_label: "environment steps".into(),
            y_label: label.into(),
            kind: PanelKind::Lines(Lines {
                x_range: Some((0.0, x_max)),
                y_range,
                series,
            }),
        }
    };
    Figure {
        title: title.to_owned(),
        notes: vec![],
        width: 860,
        panels: vec![
            panel(
                "mean evaluation return",
                320,
                None,
                |p| p.mean_return,
                |b| b.mean_return,
            ),
            panel(
                "crash rate",
                200,
                Some((0.0, 1.0)),
                |p| p.crash_rate,
                |b| b.crash_rate,
            ),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(step: u64, mean_return: f64, crash_rate: f64) -> Point {
        Point {
            step,
            mean_return,
            crash_rate,
        }
    }

    fn lines(p: &Panel) -> &Lines {
        match &p.kind {
            PanelKind::Lines(l) => l,
            PanelKind::Bars(_) => panic!("the curve has line panels"),
        }
    }

    #[test]
    fn empty_run_spans_the_budget_and_says_so() {
        let f = figure("run", 20000, &[], &[]);
        let ret = lines(&f.panels[0]);
        assert_eq!(ret.x_range, Some((0.0, 20000.0)));
        assert_eq!(ret.series[0].label.as_deref(), Some("no evaluation yet"));
        let svg = f.svg().unwrap();
        assert!(svg.contains("\n20k\n"), "x axis labelled to the budget");
    }

    #[test]
    fn points_and_baselines_are_the_series() {
        let b = [Baseline {
            name: "always IDLE",
            mean_return: 20.0,
            crash_rate: 0.5,
        }];
        let f = figure("run", 10, &[point(0, 0.0, 1.0), point(10, 40.0, 0.0)], &b);
        let (ret, crash) = (lines(&f.panels[0]), lines(&f.panels[1]));
        assert_eq!(ret.series[0].points, [(0.0, 0.0), (10.0, 40.0)]);
        assert_eq!(crash.series[0].points, [(0.0, 1.0), (10.0, 0.0)]);
        assert_eq!(crash.y_range, Some((0.0, 1.0)));
        // The IDLE level, dashed, across the whole x range of both panels.
        assert!(ret.series[1].dashed && crash.series[1].dashed);
        assert_eq!(ret.series[1].points, [(0.0, 20.0), (10.0, 20.0)]);
        assert_eq!(crash.series[1].points, [(0.0, 0.5), (10.0, 0.5)]);
        assert_eq!(ret.series[1].label.as_deref(), Some("always IDLE 20.00"));
        assert_eq!(
            ret.series[0].label.as_deref(),
            Some("network 40.00 (step 10)")
        );
        let [(_, svg), (_, png)] = f.render().unwrap();
        assert!(
            String::from_utf8(svg)
                .unwrap()
                .contains("always IDLE 20.00")
        );
        assert_eq!(&png[1..4], b"PNG");
    }

    #[test]
    fn non_finite_values_are_left_out_and_text_is_escaped() {
        let svg = figure("a<b & c", 10, &[point(5, f64::NAN, 0.0)], &[])
            .svg()
            .unwrap();
        assert!(svg.contains("a&lt;b &amp; c"));
        assert!(!svg.contains("NaN"));
    }

    #[test]
    fn baselines_match_the_reference_policies_on_seeds_0_to_19() {
        // docs/highway-v0.md §11 / highway/tests/data/python_highway_baseline.txt: IDLE 18.04 (18/20
        // crashes), random 15.05 on seeds 0..19.
        let b = baselines(&HighwayConfig::default(), 0, 20).unwrap();
        assert_eq!(b[0].name, "always IDLE");
        assert!((b[0].mean_return - 18.045).abs() < 5e-3, "{b:?}");
        assert_eq!(b[0].crash_rate, 0.9);
        assert!((b[1].mean_return - 15.05).abs() < 5e-3, "{b:?}");
    }
}
