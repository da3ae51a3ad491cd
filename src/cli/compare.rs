//! `spikedrive compare`: the variant study from run folders (and model folders). Every model
//! present (`RUN/last`, `RUN/best`, or a model folder given directly) is evaluated through the
//! runtime ([`super::eval::evaluate`]) on the same held-out seeds, counting returns, speeds,
//! crashes and actions; models that are absent can be taken from an earlier `compare --json`
//! output (`--reuse`). Every run's `eval.jsonl` adds the training-time evaluations and the learning
//! curves. The analysis itself lives in [`crate::analysis`]: per variant the mean and 95 % interval
//! over training seeds, Welch and exact permutation tests of the paper's comparisons, learning
//! curves, action histograms and the paper's claims. Output: a text summary, `--json`, `--csv`,
//! `--out DIR` (CSV files and SVG + PNG pictures) and `--results FILE` (docs/results.md).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::eval::{evaluate, mean};
use crate::analysis::analyse;
use crate::analysis::output::{self, Provenance};
use crate::analysis::runs::{Checkpoint, HeldOut, Reused, Run, folder_name};
use crate::analysis::study::{Analysis, Source, Subject};
use spikedrive_files::write_file;

/// Arguments of `spikedrive compare`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Run folders (run.json, eval.jsonl, and the models last/ and best/ where present) or model
    /// folders (manifest.json + model.safetensors; RUN/best counts as RUN's selected checkpoint,
    /// RUN/last as its last one, a model outside a run folder as a selected one). A sweep file (.toml)
    /// stands for the folders of all its runs.
    #[arg(required = true, value_name = "DIR|SWEEP")]
    models: Vec<PathBuf>,

    /// Test episodes per model, on seeds --seed, --seed + 1, ...
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,

    /// First test seed (100 by default: above the training-time evaluation seeds 0..19, so
    /// model selection never saw them).
    #[arg(long, default_value_t = 100)]
    seed: u64,

    /// Take the held-out evaluation of models that are not present (RUN/best, RUN/last) from
    /// this earlier `compare --json` output, matched by run folder name and checkpoint.
    #[arg(long, value_name = "FILE")]
    reuse: Option<PathBuf>,

    /// Evaluate no model: only the runs' metric files (and --reuse).
    #[arg(long)]
    metrics_only: bool,

    /// Print the whole analysis as one JSON object instead of the text summary.
    #[arg(long)]
    json: bool,

    /// Also write one CSV row per evaluated model to this file.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,

    /// Also write the variants' picture of the first table (return, crash rate, speed with
    /// intervals and a dot per run) to this SVG file and beside it as PNG.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,

    /// Write analysis.json, CSV files (models, variants, tests, curves, actions) and every
    /// picture as SVG and PNG into this folder.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,

    /// Write the Markdown results page (e.g. docs/results.md) to this file; its pictures and data
    /// are those of --out, which must lie beside it or below its folder.
    #[arg(long, value_name = "FILE", requires = "out")]
    results: Option<PathBuf>,
}

/// What one argument names.
enum Input {
    /// A run folder: metrics and both checkpoints.
    Run(PathBuf),
    /// One checkpoint of a run folder.
    RunModel(PathBuf, Checkpoint),
    /// A model outside any run folder.
    Model(PathBuf),
}

/// Sorts an argument into a run folder, a run's checkpoint or a lone model.
fn classify(dir: &Path) -> Result<Input> {
    if dir.join("run.json").is_file() {
        return Ok(Input::Run(dir.to_owned()));
    }
    if !dir.join("manifest.json").is_file() {
        bail!(
            "{} holds neither a run (run.json) nor a model (manifest.json)",
            dir.display()
        );
    }
    let checkpoint = folder_name(dir)
        .ok()
        .and_then(|n| Checkpoint::of_folder(&n));
    match (dir.parent(), checkpoint) {
        (Some(run), Some(c)) if run.join("run.json").is_file() => {
            Ok(Input::RunModel(run.to_owned(), c))
        }
        _ => Ok(Input::Model(dir.to_owned())),
    }
}

/// A subject and the model folders to evaluate for it.
struct Planned {
    subject: Subject,
    models: Vec<(Checkpoint, PathBuf)>,
}

/// Resolves the arguments into subjects (one per run folder, in first-mention order).
fn plan(args: &Args) -> Result<Vec<Planned>> {
    let mut planned: Vec<Planned> = Vec::new();
    let mut by_run: BTreeMap<PathBuf, usize> = BTreeMap::new();
    for dir in &super::sweep::expand_runs(&args.models)? {
        let (run_dir, checkpoints) = match classify(dir)? {
            Input::Run(d) => (d, Checkpoint::ALL.to_vec()),
            Input::RunModel(d, c) => (d, vec![c]),
            Input::Model(m) => {
                let model = spikedrive_model::Model::load(&m)
                    .with_context(|| format!("loading {}", m.display()))?;
                // A quantized model is its own group (`fuzzy int8`), not a run of its variant.
                let variant = match model.quantized() {
                    Some(q) => format!("{} int{}", model.variant().name(), q.params().bits),
                    None => model.variant().name().to_owned(),
                };
                planned.push(Planned {
                    subject: Subject {
                        name: m.display().to_string(),
                        variant,
                        run: None,
                        heldout: BTreeMap::new(),
                    },
                    models: vec![(Checkpoint::Selected, m)],
                });
                continue;
            }
        };
        let key = run_dir.canonicalize().unwrap_or_else(|_| run_dir.clone());
        let index = match by_run.get(&key) {
            Some(&i) => i,
            None => {
                let run = Run::load(&run_dir)?;
                by_run.insert(key, planned.len());
                planned.push(Planned {
                    subject: Subject {
                        name: run.name.clone(),
                        variant: run.spec.variant.clone(),
                        run: Some(run),
                        heldout: BTreeMap::new(),
                    },
                    models: vec![],
                });
                planned.len() - 1
            }
        };
        let p = &mut planned[index];
        for c in checkpoints {
            let model = run_dir.join(c.folder());
            let present = model.join("manifest.json").is_file();
            if present && !p.models.iter().any(|(have, _)| *have == c) {
                p.models.push((c, model));
            }
        }
    }
    Ok(planned)
}

/// One model's held-out episodes through the runtime.
fn held_out(dir: &Path, first_seed: u64, episodes: u64) -> Result<HeldOut> {
    let eval = evaluate(dir, first_seed, episodes)
        .with_context(|| format!("evaluating {}", dir.display()))?;
    Ok(HeldOut {
        model: dir.to_owned(),
        variant: eval.variant.name().to_owned(),
        mean_return: eval.mean_return(),
        crash_rate: eval.crash_rate(),
        mean_speed: mean(&eval.speeds),
        actions: eval.action_counts(),
        returns: eval.returns,
        speeds: eval.speeds,
    })
}

/// Evaluates the planned models (or takes them from `reused`); the subjects with their held-out
/// evaluations, and every evaluation in order.
fn evaluate_all(
    planned: Vec<Planned>,
    args: &Args,
    reused: Option<&Reused>,
) -> Result<(Vec<Subject>, Vec<HeldOut>)> {
    let total = if args.metrics_only {
        0
    } else {
        planned.iter().map(|p| p.models.len() as u64).sum()
    };
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} models  {wide_msg}")
            .expect("valid template"),
    );
    let mut subjects = Vec::with_capacity(planned.len());
    let mut models = Vec::new();
    for Planned {
        mut subject,
        models: dirs,
    } in planned
    {
        if !args.metrics_only {
            for (checkpoint, dir) in dirs {
                bar.set_message(dir.display().to_string());
                let h = held_out(&dir, args.seed, args.episodes)?;
                subject.heldout.insert(checkpoint, h);
                bar.inc(1);
            }
        }
        if let (Some(reused), Some(_)) = (reused, &subject.run) {
            for c in Checkpoint::ALL {
                if let (false, Some(h)) = (
                    subject.heldout.contains_key(&c),
                    reused.find(&subject.name, c),
                ) {
                    subject.heldout.insert(c, h.clone());
                }
            }
        }
        models.extend(subject.heldout.values().cloned());
        subjects.push(subject);
    }
    bar.finish_and_clear();
    Ok((subjects, models))
}

/// The command line as typed, for the results page.
fn command_line() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("spikedrive {}", args.join(" "))
}

/// `to` relative to `from_dir` when `to` lies inside it (for links in the results page).
fn relative(to: &Path, from_dir: &Path) -> Result<String> {
    let rel = to.strip_prefix(from_dir).with_context(|| {
        format!(
            "--out {} must lie inside the folder of --results ({})",
            to.display(),
            from_dir.display()
        )
    })?;
    Ok(rel.display().to_string())
}

fn write_outputs(
    args: &Args,
    analysis: &Analysis,
    subjects: &[Subject],
    models: &[HeldOut],
) -> Result<()> {
    // Before anything is written: regenerating tracked outputs must not mark the source dirty.
    let commit = super::commit();
    let json = serde_json::json!({
        "episodes": args.episodes, "first_seed": args.seed, "models": models, "analysis": analysis,
    });
    if let Some(path) = &args.csv {
        write_file(path, output::models_csv(models).as_bytes())?;
    }
    if let Some(path) = &args.svg {
        let Some(first) = analysis.tables.first() else {
            bail!("--svg: no table to draw (no run or model has figures)");
        };
        output::write_figure(&crate::analysis::figures::variants(first), path)?;
    }
    if let Some(dir) = &args.out {
        output::write_all(dir, analysis, &json, models)?;
    }
    if let (Some(page), Some(dir)) = (&args.results, &args.out) {
        let page_dir = page.parent().unwrap_or(Path::new(""));
        let figures = relative(dir, page_dir)?;
        let text = output::markdown(
            analysis,
            subjects,
            &Provenance {
                command: &command_line(),
                commit: &commit,
                figures: &figures,
            },
        );
        write_file(page, text.as_bytes())?;
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{}", output::text(analysis));
    }
    Ok(())
}

/// Runs `spikedrive compare`.
pub(crate) fn run(args: Args) -> Result<()> {
    let reused = args
        .reuse
        .as_deref()
        .map(|p| Reused::load(p, args.seed, args.episodes))
        .transpose()?;
    let planned = plan(&args)?;
    let (subjects, models) = evaluate_all(planned, &args, reused.as_ref())?;
    let seeds = format!(
        "{} episodes per model on seeds {}..{}",
        args.episodes,
        args.seed,
        args.seed + args.episodes - 1
    );
    let analysis = analyse(&subjects, &seeds);
    if analysis.tables.iter().all(|t| t.source != Source::HeldOut) && !args.metrics_only {
        eprintln!(
            "note: no model was present or reused; the tables use the training-time evaluations only"
        );
    }
    write_outputs(&args, &analysis, &subjects, &models)
}
