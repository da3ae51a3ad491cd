//! A sweep file and the runs it defines. The file is TOML:
//!
//! ```toml
//! name = "study"                       # letters, digits, `.`, `_`, `-` (the Slurm job name)
//! preset = "cpu"                       # a shipped preset, or a preset file (relative to this file)
//! variants = ["fuzzy", "rate"]
//! seeds = [0, 1, 2]
//! set = ["train.steps=20000"]          # --set overrides for every run (optional)
//! output = "runs/study"                # the runs' parent folder (relative to this file)
//!
//! [grid]                               # optional: one run per combination of these values
//! "train.lr" = [1e-4, 3e-4]
//! ```
//!
//! Runs are ordered variant, grid point, seed, and named `<variant>-<preset>-s<seed>[-<tag>]`, the tag
//! being each grid key's last part followed by its value (`fuzzy-cpu-s0-lr0.0003`); each run trains in
//! `<output>/<name>`.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::Deserialize;
use spikedrive_model::{Preset, Variant};

/// The file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    name: String,
    preset: String,
    variants: Vec<String>,
    seeds: Vec<u64>,
    #[serde(default)]
    set: Vec<String>,
    #[serde(default)]
    grid: toml::Table,
    output: PathBuf,
}

/// A loaded, checked sweep.
#[derive(Clone, Debug)]
pub(crate) struct Sweep {
    /// Its name.
    pub(crate) name: String,
    /// The sweep file (absolute).
    pub(crate) file: PathBuf,
    /// Parent folder of the runs (absolute).
    pub(crate) output: PathBuf,
    /// The runs, in plan order (the Slurm array index is the position here).
    pub(crate) runs: Vec<Run>,
}

/// One training run of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Run {
    /// `<variant>-<preset>-s<seed>[-<tag>]`.
    pub(crate) name: String,
    /// Network variant.
    pub(crate) variant: Variant,
    /// The preset as `spikedrive train --preset` takes it: a shipped name or an absolute path.
    pub(crate) preset: String,
    /// Training seed.
    pub(crate) seed: u64,
    /// `--set` overrides: the sweep's, then this grid point's.
    pub(crate) overrides: Vec<String>,
    /// The run folder.
    pub(crate) dir: PathBuf,
}

impl Sweep {
    /// Reads and checks the sweep file at `path`.
    pub(crate) fn load(path: &Path) -> Result<Sweep> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading sweep file {}", path.display()))?;
        let file =
            std::path::absolute(path).with_context(|| format!("resolving {}", path.display()))?;
        Sweep::parse(&text, &file).with_context(|| format!("sweep file {}", path.display()))
    }

    /// Parses and checks the text of the sweep file at (absolute) `file`.
    pub(crate) fn parse(text: &str, file: &Path) -> Result<Sweep> {
        let f: SweepFile = toml::from_str(text)?;
        let base = file.parent().unwrap_or(Path::new("/"));
        ensure!(
            !f.name.is_empty() && f.name.chars().all(name_char),
            "name `{}`: use letters, digits, `.`, `_` and `-`",
            f.name
        );
        let (preset, preset_tag) = preset(&f.preset, base)?;
        let variants = variants(&f.variants)?;
        ensure!(!f.seeds.is_empty(), "seeds: give at least one");
        ensure!(
            f.seeds.iter().collect::<HashSet<_>>().len() == f.seeds.len(),
            "seeds: {:?} repeats a seed",
            f.seeds
        );
        for o in &f.set {
            ensure!(o.contains('='), "set: `{o}` is not KEY=VALUE");
        }
        let points = grid_points(&f.grid, &f.set)?;
        let output = base.join(&f.output);
        let mut runs = Vec::new();
        for &variant in &variants {
            for point in &points {
                for &seed in &f.seeds {
                    let mut name = format!("{variant}-{preset_tag}-s{seed}");
                    let mut overrides = f.set.clone();
                    for (key, value) in point {
                        name.push('-');
                        name.push_str(&tag(key, value));
                        overrides.push(format!("{key}={value}"));
                    }
                    runs.push(Run {
                        dir: output.join(&name),
                        name,
                        variant,
                        preset: preset.clone(),
                        seed,
                        overrides,
                    });
                }
            }
        }
        let mut names = HashSet::new();
        for r in &runs {
            ensure!(
                names.insert(&r.name),
                "two runs are named `{}`: the grid's tags collide",
                r.name
            );
        }
        Ok(Sweep {
            name: f.name,
            file: file.to_owned(),
            output,
            runs,
        })
    }
}

fn name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')
}

/// The preset argument for the trainer and the tag in run names: a shipped preset's name, or a preset
/// file's absolute path and its file stem. The preset must load.
fn preset(text: &str, base: &Path) -> Result<(String, String)> {
    if !text.ends_with(".toml") {
        Preset::by_name(text).with_context(|| format!("preset `{text}`"))?;
        return Ok((text.to_owned(), text.to_owned()));
    }
    let path = base.join(text);
    Preset::load(&path).with_context(|| format!("preset file {}", path.display()))?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy())
        .unwrap_or_default();
    let tag: String = stem
        .chars()
        .map(|c| if name_char(c) { c } else { '_' })
        .collect();
    Ok((path.to_string_lossy().into_owned(), tag))
}

fn variants(names: &[String]) -> Result<Vec<Variant>> {
    ensure!(!names.is_empty(), "variants: give at least one");
    let mut out: Vec<Variant> = Vec::new();
    for n in names {
        let v: Variant = n.parse().context("variants")?;
        ensure!(!out.contains(&v), "variants: `{n}` is listed twice");
        out.push(v);
    }
    Ok(out)
}

/// Every combination of the grid's values (one empty point without a grid), keys in the table's
/// order, each value as a TOML literal.
fn grid_points(grid: &toml::Table, set: &[String]) -> Result<Vec<Vec<(String, String)>>> {
    let mut points = vec![vec![]];
    for (key, values) in grid {
        ensure!(
            !set.iter()
                .any(|o| o.split('=').next().map(str::trim) == Some(key.as_str())),
            "grid key `{key}` is also in `set`"
        );
        let Some(values) = values.as_array().filter(|v| !v.is_empty()) else {
            bail!("grid.\"{key}\": expected a non-empty array of values");
        };
        let mut next = Vec::with_capacity(points.len() * values.len());
        for point in &points {
            for v in values {
                let mut p: Vec<(String, String)> = point.clone();
                p.push((key.clone(), v.to_string()));
                next.push(p);
            }
        }
        points = next;
    }
    Ok(points)
}

/// `train.lr`, `0.0003` -> `lr0.0003`; `a.mode`, `"fast"` -> `modefast`; other characters become `_`.
fn tag(key: &str, value: &str) -> String {
    let last = key.rsplit('.').next().unwrap_or(key);
    format!("{last}{}", value.trim_matches('"'))
        .chars()
        .map(|c| if name_char(c) || c == '+' { c } else { '_' })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_study_is_every_variant_times_five_seeds_outside_git() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/sweeps/cpu-study.toml");
        let sweep = Sweep::load(&file).unwrap();
        assert_eq!(sweep.runs.len(), Variant::ALL.len() * 5);
        for variant in Variant::ALL {
            let seeds: Vec<u64> = sweep
                .runs
                .iter()
                .filter(|r| r.variant == variant)
                .map(|r| r.seed)
                .collect();
            assert_eq!(seeds, [0, 1, 2, 3, 4], "{variant:?}");
        }
        for run in &sweep.runs {
            assert_eq!(run.preset, "cpu");
            // runs/ at the repository root, which git ignores.
            assert!(
                run.dir
                    .ends_with(Path::new("runs/cpu-study").join(&run.name)),
                "{}",
                run.dir.display()
            );
        }
    }

    fn parse(text: &str) -> Result<Sweep> {
        Sweep::parse(text, Path::new("/studies/s.toml"))
    }

    const BASE: &str = r#"
name = "s"
preset = "tiny"
variants = ["fuzzy", "rate"]
seeds = [3, 1]
set = ["train.steps=100"]
output = "runs"
"#;

    #[test]
    fn runs_are_named_and_ordered_by_variant_then_seed() {
        let s = parse(BASE).unwrap();
        let names: Vec<&str> = s.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "fuzzy-tiny-s3",
                "fuzzy-tiny-s1",
                "rate-tiny-s3",
                "rate-tiny-s1"
            ]
        );
        assert_eq!(s.output, Path::new("/studies/runs"));
        assert_eq!(s.runs[1].dir, Path::new("/studies/runs/fuzzy-tiny-s1"));
        assert_eq!(s.runs[2].variant, Variant::Rate);
        assert_eq!(s.runs[0].overrides, ["train.steps=100"]);
    }

    #[test]
    fn a_grid_multiplies_the_runs_and_tags_their_names() {
        let text = format!("{BASE}\n[grid]\n\"train.lr\" = [1e-4, 3e-4]\n\"train.batch\" = [8]\n");
        let s = parse(&text).unwrap();
        assert_eq!(s.runs.len(), 8);
        // Keys in table order (sorted), values in file order, seeds innermost.
        assert_eq!(s.runs[0].name, "fuzzy-tiny-s3-batch8-lr0.0001");
        assert_eq!(s.runs[1].name, "fuzzy-tiny-s1-batch8-lr0.0001");
        assert_eq!(s.runs[2].name, "fuzzy-tiny-s3-batch8-lr0.0003");
        assert_eq!(
            s.runs[2].overrides,
            ["train.steps=100", "train.batch=8", "train.lr=0.0003"]
        );
    }

    #[test]
    fn bad_sweeps_are_rejected_with_the_reason() {
        let cases = [
            (
                BASE.replace("\"fuzzy\", \"rate\"", "\"fuzzy\", \"fuzy\""),
                "fuzy",
            ),
            (
                BASE.replace("\"fuzzy\", \"rate\"", "\"rate\", \"rate\""),
                "twice",
            ),
            (BASE.replace("[3, 1]", "[3, 3]"), "repeats"),
            (BASE.replace("[3, 1]", "[]"), "at least one"),
            (BASE.replace("\"tiny\"", "\"huge\""), "huge"),
            (BASE.replace("name = \"s\"", "name = \"a b\""), "letters"),
            (BASE.replace("train.steps=100", "train.steps"), "KEY=VALUE"),
            (format!("{BASE}seed = 1\n"), "unknown field"),
            (
                format!("{BASE}[grid]\n\"train.lr\" = []\n"),
                "non-empty array",
            ),
            (
                format!("{BASE}[grid]\n\"train.steps\" = [5]\n"),
                "also in `set`",
            ),
            (format!("{BASE}[grid]\n\"a.x\" = [1, \"1\"]\n"), "collide"),
        ];
        for (text, why) in cases {
            let e = format!("{:#}", parse(&text).unwrap_err());
            assert!(e.contains(why), "expected `{why}` in: {e}");
        }
    }
}
