//! `spikedrive compare`: the paper's variant comparison from trained models. Every model is
//! evaluated through the runtime ([`super::eval::evaluate`]) on the same held-out seeds; models
//! are grouped by the variant their manifest names, and each variant gets the mean and standard
//! error, across its models (training seeds), of the per-model mean return and crash rate. A text
//! table for people, `--json` / `--csv` for tools and `--svg` for a picture.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use super::atomic::write_atomic;
use super::eval::{evaluate, mean};
use super::report::esc;

/// Arguments of `spikedrive compare`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model folders (manifest.json + model.safetensors), e.g. runs/fuzzy-s0/best; give one per
    /// training seed of each variant. A sweep file (.toml) stands for the best/ models of all its runs.
    #[arg(required = true, value_name = "DIR|SWEEP")]
    models: Vec<PathBuf>,

    /// Test episodes per model, on seeds --seed, --seed + 1, ...
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,

    /// First test seed (100 by default: above the training-time evaluation seeds 0..19, so
    /// model selection never saw them).
    #[arg(long, default_value_t = 100)]
    seed: u64,

    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,

    /// Also write one CSV row per model to this file.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,

    /// Also write a bar chart (SVG) of the mean returns per variant to this file.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
}

/// One evaluated model.
#[derive(Serialize)]
struct ModelRow {
    model: PathBuf,
    variant: &'static str,
    mean_return: f64,
    crash_rate: f64,
    mean_speed: f64,
}

/// One variant's models, summarised.
#[derive(Serialize)]
struct VariantRow {
    variant: &'static str,
    models: usize,
    mean_return: f64,
    /// Standard error of the mean across models; absent for a single model.
    return_se: Option<f64>,
    crash_rate: f64,
    crash_rate_se: Option<f64>,
    /// The per-model mean returns, in argument order.
    returns: Vec<f64>,
}

/// Mean and standard error (sample standard deviation / sqrt(n); `None` below two values).
fn mean_se(v: &[f64]) -> (f64, Option<f64>) {
    let m = mean(v);
    let n = v.len() as f64;
    let se = (v.len() > 1).then(|| {
        let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    });
    (m, se)
}

/// Groups rows by variant in order of first appearance.
fn summarise(rows: &[ModelRow]) -> Vec<VariantRow> {
    let mut order: Vec<&'static str> = Vec::new();
    for r in rows {
        if !order.contains(&r.variant) {
            order.push(r.variant);
        }
    }
    order
        .into_iter()
        .map(|variant| {
            let of = |f: fn(&ModelRow) -> f64| -> Vec<f64> {
                rows.iter()
                    .filter(|r| r.variant == variant)
                    .map(f)
                    .collect()
            };
            let returns = of(|r| r.mean_return);
            let (mean_return, return_se) = mean_se(&returns);
            let (crash_rate, crash_rate_se) = mean_se(&of(|r| r.crash_rate));
            VariantRow {
                variant,
                models: returns.len(),
                mean_return,
                return_se,
                crash_rate,
                crash_rate_se,
                returns,
            }
        })
        .collect()
}

fn pm(se: Option<f64>) -> String {
    se.map_or_else(|| "(1 model)".to_owned(), |se| format!("+- {se:.2}"))
}

fn table(variants: &[VariantRow], episodes: u64, seed: u64) -> String {
    let mut s = format!(
        "{episodes} episodes per model on seeds {seed}..{}\n{:<14} {:>6} {:>8} {:>10} {:>11} {:>10}\n",
        seed + episodes - 1,
        "variant",
        "models",
        "return",
        "",
        "crash rate",
        ""
    );
    for v in variants {
        let _ = writeln!(
            s,
            "{:<14} {:>6} {:>8.2} {:>10} {:>11.2} {:>10}",
            v.variant,
            v.models,
            v.mean_return,
            pm(v.return_se),
            v.crash_rate,
            pm(v.crash_rate_se)
        );
    }
    s
}

fn csv(rows: &[ModelRow]) -> String {
    let mut s = "model,variant,mean_return,crash_rate,mean_speed\n".to_owned();
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{}",
            r.model.display(),
            r.variant,
            r.mean_return,
            r.crash_rate,
            r.mean_speed
        );
    }
    s
}

/// Horizontal bars of the mean return per variant with +- one standard error, and a dot per model.
fn svg(variants: &[VariantRow], episodes: u64, seed: u64) -> String {
    const ROW: f64 = 34.0;
    const LEFT: f64 = 130.0;
    const WIDTH: f64 = 420.0;
    const TOP: f64 = 48.0;
    let top = variants
        .iter()
        .flat_map(|v| {
            v.returns
                .iter()
                .copied()
                .chain([v.mean_return + v.return_se.unwrap_or(0.0)])
        })
        .fold(1.0f64, f64::max);
    // Axis end: the next multiple of 5 above every value.
    let end = (top / 5.0).ceil() * 5.0;
    let x = |v: f64| LEFT + v.max(0.0) / end * WIDTH;
    let height = TOP + ROW * variants.len() as f64 + 40.0;
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{height}" font-family="sans-serif" font-size="12">
<text x="10" y="18" font-size="14">Mean return per variant, {episodes} episodes per model on seeds {seed}..{}</text>
<text x="10" y="34">bar: mean over models (count in brackets), whisker: +- standard error, dots: models</text>
"#,
        LEFT + WIDTH + 60.0,
        seed + episodes - 1
    );
    for (i, v) in variants.iter().enumerate() {
        let y = TOP + ROW * i as f64;
        let _ = writeln!(
            s,
            r##"<text x="{}" y="{}" text-anchor="end">{} ({})</text><rect x="{LEFT}" y="{y}" width="{:.1}" height="{}" fill="#8fb3d9"/>"##,
            LEFT - 8.0,
            y + ROW * 0.5 + 4.0,
            esc(v.variant),
            v.models,
            x(v.mean_return) - LEFT,
            ROW * 0.6
        );
        if let Some(se) = v.return_se {
            let yc = y + ROW * 0.3;
            let _ = writeln!(
                s,
                r#"<line x1="{:.1}" x2="{:.1}" y1="{yc}" y2="{yc}" stroke="black"/>"#,
                x(v.mean_return - se),
                x(v.mean_return + se)
            );
        }
        for &r in &v.returns {
            let _ = writeln!(
                s,
                r#"<circle cx="{:.1}" cy="{}" r="3" fill="black"/>"#,
                x(r),
                y + ROW * 0.3
            );
        }
    }
    let axis = TOP + ROW * variants.len() as f64;
    let _ = writeln!(
        s,
        r#"<line x1="{LEFT}" x2="{}" y1="{axis}" y2="{axis}" stroke="black"/>"#,
        LEFT + WIDTH
    );
    for k in 0..=(end / 5.0) as u32 {
        let v = 5.0 * f64::from(k);
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{v}</text>"#,
            x(v),
            axis + 16.0
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Runs `spikedrive compare`.
pub fn run(args: Args) -> Result<()> {
    let models = super::sweep::expand_models(&args.models)?;
    let mut rows = Vec::with_capacity(models.len());
    for dir in &models {
        let eval = evaluate(dir, args.seed, args.episodes)
            .with_context(|| format!("evaluating {}", dir.display()))?;
        rows.push(ModelRow {
            model: dir.clone(),
            variant: eval.variant.name(),
            mean_return: eval.mean_return(),
            crash_rate: eval.crash_rate(),
            mean_speed: mean(&eval.speeds),
        });
    }
    let variants = summarise(&rows);
    if let Some(path) = &args.csv {
        write_atomic(path, csv(&rows).as_bytes())?;
    }
    if let Some(path) = &args.svg {
        write_atomic(path, svg(&variants, args.episodes, args.seed).as_bytes())?;
    }
    if args.json {
        let out = serde_json::json!({
            "episodes": args.episodes, "first_seed": args.seed, "models": rows, "variants": variants,
        });
        println!("{out}");
    } else {
        print!("{}", table(&variants, args.episodes, args.seed));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(variant: &'static str, ret: f64, crash: f64) -> ModelRow {
        ModelRow {
            model: PathBuf::from(format!("{variant}-{ret}")),
            variant,
            mean_return: ret,
            crash_rate: crash,
            mean_speed: 25.0,
        }
    }

    #[test]
    fn variants_are_grouped_in_first_appearance_order_with_standard_errors() {
        let rows = [
            row("rate", 20.0, 0.5),
            row("fuzzy", 26.0, 0.2),
            row("rate", 24.0, 0.3),
            row("fuzzy", 28.0, 0.4),
            row("ann", 30.0, 0.1),
        ];
        let v = summarise(&rows);
        assert_eq!(
            v.iter().map(|v| v.variant).collect::<Vec<_>>(),
            ["rate", "fuzzy", "ann"]
        );
        assert_eq!((v[0].models, v[0].mean_return), (2, 22.0));
        // Sample sd of (20, 24) is 2 sqrt(2); / sqrt(2) = 2.
        assert!((v[0].return_se.unwrap() - 2.0).abs() < 1e-12);
        assert!((v[1].crash_rate - 0.3).abs() < 1e-12);
        assert_eq!(v[1].returns, [26.0, 28.0]);
        assert_eq!(v[2].return_se, None);
        let t = table(&v, 50, 100);
        assert!(
            t.contains("seeds 100..149") && t.contains("(1 model)"),
            "{t}"
        );
    }

    #[test]
    fn svg_has_a_bar_per_variant_and_a_dot_per_model() {
        let rows = [
            row("rate", 20.0, 0.5),
            row("rate", 24.0, 0.3),
            row("a<b", 30.0, 0.1),
        ];
        let s = svg(&summarise(&rows), 50, 100);
        assert_eq!(s.matches("<rect").count(), 2);
        assert_eq!(s.matches("<circle").count(), 3);
        assert!(s.contains("a&lt;b") && s.ends_with("</svg>\n"));
        assert_eq!(csv(&rows).lines().count(), 4);
    }
}
