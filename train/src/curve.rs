//! The learning curve of a run as a picture: `curve.svg` in the run folder, rewritten after every
//! evaluation. Top panel: mean evaluation return against environment steps; bottom panel: crash
//! rate. Both carry the fixed reference policies (always-IDLE, random) on the same test seeds as
//! dashed lines, computed by the simulator itself (so they hold for any `eval_seed`, episode count
//! or environment setting), which is what "the network learned something" is measured against.

use std::fmt::Write as _;

use spikedrive_highway::policy::{FixedPolicy, run_episode};
use spikedrive_highway::{ConfigError, Env, HighwayConfig};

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

const WIDTH: f64 = 800.0;
const LEFT: f64 = 64.0;
const RIGHT: f64 = 220.0;
const PLOT_W: f64 = WIDTH - LEFT - RIGHT;
/// Top edge and height of the return panel and of the crash-rate panel.
const RETURN_PANEL: (f64, f64) = (40.0, 260.0);
const CRASH_PANEL: (f64, f64) = (350.0, 120.0);
const HEIGHT: f64 = 520.0;
const BASELINE_COLOURS: [&str; 2] = ["#d95f02", "#7570b3"];
const RUN_COLOUR: &str = "#1b9e77";

/// The picture for `points` (in step order) and `baselines`, titled `title`; `budget` is the run's
/// step budget (the x axis spans it, so a run in progress shows how far it has come).
pub fn svg(title: &str, budget: u64, points: &[Point], baselines: &[Baseline]) -> String {
    let x_max = points
        .iter()
        .map(|p| p.step)
        .max()
        .unwrap_or(0)
        .max(budget)
        .max(1) as f64;
    let top = points
        .iter()
        .map(|p| p.mean_return)
        .chain(baselines.iter().map(|b| b.mean_return))
        .filter(|v| v.is_finite())
        .fold(10.0f64, f64::max);
    let y_max = (top / 10.0).ceil() * 10.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{LEFT}" y="22" font-size="15">{}</text>"#,
        escape(title)
    );
    let ret = Panel {
        top: RETURN_PANEL.0,
        height: RETURN_PANEL.1,
        x_max,
        y_max,
    };
    let crash = Panel {
        top: CRASH_PANEL.0,
        height: CRASH_PANEL.1,
        x_max,
        y_max: 1.0,
    };
    ret.axes(&mut s, "mean evaluation return", 5);
    crash.axes(&mut s, "crash rate", 2);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">environment steps</text>"#,
        LEFT + PLOT_W / 2.0,
        CRASH_PANEL.0 + CRASH_PANEL.1 + 36.0
    );
    for (i, b) in baselines.iter().enumerate() {
        let colour = BASELINE_COLOURS[i % BASELINE_COLOURS.len()];
        ret.level(&mut s, b.mean_return, colour);
        crash.level(&mut s, b.crash_rate, colour);
        legend(
            &mut s,
            i + 1,
            colour,
            true,
            &format!("{} {:.2}", b.name, b.mean_return),
        );
    }
    let returns: Vec<(f64, f64)> = points
        .iter()
        .map(|p| (p.step as f64, p.mean_return))
        .collect();
    let crashes: Vec<(f64, f64)> = points
        .iter()
        .map(|p| (p.step as f64, p.crash_rate))
        .collect();
    ret.series(&mut s, &returns, RUN_COLOUR);
    crash.series(&mut s, &crashes, RUN_COLOUR);
    let last = points
        .iter()
        .rev()
        .find(|p| p.mean_return.is_finite())
        .map_or("no evaluation yet".to_owned(), |p| {
            format!("network {:.2} (step {})", p.mean_return, p.step)
        });
    legend(&mut s, 0, RUN_COLOUR, false, &last);
    s.push_str("</svg>\n");
    s
}

/// One plotting area: data x in [0, x_max], y in [0, y_max].
struct Panel {
    top: f64,
    height: f64,
    x_max: f64,
    y_max: f64,
}

impl Panel {
    fn x(&self, v: f64) -> f64 {
        LEFT + PLOT_W * v / self.x_max
    }

    fn y(&self, v: f64) -> f64 {
        self.top + self.height * (1.0 - v.clamp(0.0, self.y_max) / self.y_max)
    }

    /// Frame, `y_ticks + 1` labelled horizontal grid lines, five x ticks, the y label.
    fn axes(&self, s: &mut String, label: &str, y_ticks: u32) {
        let bottom = self.top + self.height;
        let _ = writeln!(
            s,
            r##"<rect x="{LEFT}" y="{}" width="{PLOT_W}" height="{}" fill="none" stroke="#444"/>"##,
            self.top, self.height
        );
        for i in 0..=y_ticks {
            let v = self.y_max * f64::from(i) / f64::from(y_ticks);
            let y = self.y(v);
            let _ = writeln!(
                s,
                r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                LEFT + PLOT_W,
                LEFT - 6.0,
                y + 4.0,
                tick_label(v)
            );
        }
        for i in 0..=5 {
            let v = self.x_max * f64::from(i) / 5.0;
            let x = self.x(v);
            let _ = writeln!(
                s,
                r##"<line x1="{x:.1}" y1="{bottom}" x2="{x:.1}" y2="{:.1}" stroke="#444"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                bottom + 5.0,
                bottom + 18.0,
                tick_label(v)
            );
        }
        let mid = self.top + self.height / 2.0;
        let _ = writeln!(
            s,
            r#"<text x="16" y="{mid:.1}" text-anchor="middle" transform="rotate(-90 16 {mid:.1})">{label}</text>"#
        );
    }

    /// A dashed horizontal line at `v`.
    fn level(&self, s: &mut String, v: f64, colour: &str) {
        if !v.is_finite() {
            return;
        }
        let y = self.y(v);
        let _ = writeln!(
            s,
            r#"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{colour}" stroke-width="1.5" stroke-dasharray="6 4"/>"#,
            LEFT + PLOT_W
        );
    }

    /// A polyline through the finite points, with a dot on each.
    fn series(&self, s: &mut String, points: &[(f64, f64)], colour: &str) {
        let xy: Vec<(f64, f64)> = points
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|&(x, v)| (self.x(x), self.y(v)))
            .collect();
        let path: Vec<String> = xy.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"/>"#,
            path.join(" ")
        );
        for (x, y) in xy {
            let _ = writeln!(
                s,
                r#"<circle cx="{x:.1}" cy="{y:.1}" r="3" fill="{colour}"/>"#
            );
        }
    }
}

/// Legend row `row` to the right of the plots: a solid or dashed swatch and its text.
fn legend(s: &mut String, row: usize, colour: &str, dashed: bool, text: &str) {
    let x = LEFT + PLOT_W + 14.0;
    let y = RETURN_PANEL.0 + 14.0 + 20.0 * row as f64;
    let dash = if dashed {
        r#" stroke-dasharray="6 4""#
    } else {
        ""
    };
    let _ = writeln!(
        s,
        r#"<line x1="{x}" y1="{y}" x2="{}" y2="{y}" stroke="{colour}" stroke-width="2"{dash}/><text x="{}" y="{}">{}</text>"#,
        x + 24.0,
        x + 30.0,
        y + 4.0,
        escape(text)
    );
}

/// Axis numbers: integers plainly, thousands as "5k", fractions with up to two decimals.
fn tick_label(v: f64) -> String {
    if v >= 1000.0 && (v / 1000.0).fract() == 0.0 {
        format!("{}k", v / 1000.0)
    } else if v.fract() == 0.0 {
        format!("{v}")
    } else {
        format!("{v:.2}")
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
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

    #[test]
    fn empty_run_draws_axes_and_says_so() {
        let s = svg("run", 20000, &[], &[]);
        assert!(s.starts_with("<svg") && s.ends_with("</svg>\n"));
        assert!(s.contains("no evaluation yet"));
        assert!(s.contains(">20k<"), "x axis spans the budget");
    }

    #[test]
    fn points_and_baselines_are_placed_on_the_scale() {
        let b = [Baseline {
            name: "always IDLE",
            mean_return: 20.0,
            crash_rate: 0.5,
        }];
        let s = svg("run", 10, &[point(0, 0.0, 1.0), point(10, 40.0, 0.0)], &b);
        // Return panel: 0 at the bottom (40 + 260), 40 at the top (40); x 0 at LEFT, 10 at LEFT + PLOT_W.
        assert!(s.contains(&format!(
            r#"points="{LEFT:.1},300.0 {:.1},40.0""#,
            LEFT + PLOT_W
        )));
        // The IDLE level at 20 is half-way up the return panel.
        assert!(s.contains(r#"y1="170.0""#));
        assert!(s.contains("always IDLE 20.00"));
        assert!(s.contains("network 40.00 (step 10)"));
    }

    #[test]
    fn non_finite_values_are_left_out_and_text_is_escaped() {
        let s = svg("a<b & c", 10, &[point(5, f64::NAN, 0.0)], &[]);
        assert!(s.contains("a&lt;b &amp; c"));
        assert!(!s.contains("NaN"));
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

    #[test]
    fn tick_labels_read_naturally() {
        assert_eq!(tick_label(5000.0), "5k");
        assert_eq!(tick_label(30.0), "30");
        assert_eq!(tick_label(0.5), "0.50");
    }
}
