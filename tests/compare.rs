//! End-to-end tests of `spikedrive compare` on tiny random models and the committed runs' metric
//! files: grouping by variant, agreement with `spikedrive eval` on the same seeds, the training-time
//! tables and learning curves, the CSV, SVG and PNG files, the results page, reuse of an earlier
//! output, and a clear error for a folder that holds neither a run nor a model.

mod common;

use std::path::PathBuf;

use common::{Scratch, bin, succeeded};
use serde_json::Value;
use spikedrive_model::{Model, Preset, Variant};

/// A random tiny-preset model of `variant` (BEV at 1 px/m, as `Scratch::model`), deciding at
/// highway-v0's 1 Hz as trained models do.
fn model(s: &Scratch, variant: Variant, seed: u64) -> PathBuf {
    let path = s.dir.join(format!("{}-{seed}", variant.name()));
    let mut preset = Preset::by_name("tiny").unwrap();
    preset.sensors.bev.scaling = 1.0;
    preset.policy_frequency = 1.0;
    Model::random(variant, &preset, seed)
        .unwrap()
        .save(&path)
        .unwrap();
    path
}

fn json_of(out: &std::process::Output) -> Value {
    serde_json::from_str(&succeeded(out, "spikedrive")).unwrap()
}

/// The held-out table of the selected checkpoints.
fn held_out_selected(report: &Value) -> &Value {
    report["analysis"]["tables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["source"] == "held-out" && t["checkpoint"] == "selected")
        .expect("a held-out table")
}

#[test]
fn an_episode_of_eval_does_not_depend_on_the_episodes_before_it() {
    // The rate encoder draws; its frame seeds follow (episode seed, step), not a counter over the run.
    // A trained rate model, whose decisions do depend on the draws (a random tiny one's do not).
    let rate =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/runs/cpu-study/rate-cpu-s1/best");
    let eval = |seed: &str, episodes: &str| {
        json_of(
            &bin()
                .arg("eval")
                .arg("--model")
                .arg(&rate)
                .args(["--seed", seed, "--episodes", episodes, "--json"])
                .output()
                .unwrap(),
        )
    };
    let (four, alone) = (eval("100", "4"), eval("103", "1"));
    for key in ["actions", "returns", "lengths"] {
        assert_eq!(four[key][3], alone[key][0], "{key}");
    }
}

#[test]
fn compare_groups_models_by_variant_and_agrees_with_eval() {
    let s = Scratch::new("compare");
    let models = [
        model(&s, Variant::Fuzzy, 1),
        model(&s, Variant::Rate, 2),
        model(&s, Variant::Fuzzy, 3),
    ];
    let (csv, svg) = (s.dir.join("compare.csv"), s.dir.join("compare.svg"));
    let out = bin()
        .arg("compare")
        .args(&models)
        .args(["--episodes", "2", "--seed", "7", "--json", "--csv"])
        .arg(&csv)
        .arg("--svg")
        .arg(&svg)
        .output()
        .unwrap();
    let report = json_of(&out);
    let table = held_out_selected(&report);
    let rows = table["rows"].as_array().unwrap();
    let names: Vec<&str> = rows
        .iter()
        .map(|v| v["variant"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["rate", "fuzzy"], "paper order");
    let fuzzy = &rows[1]["metrics"][0];
    assert_eq!(fuzzy["metric"], "return");
    assert_eq!(fuzzy["estimate"]["n"], 2);
    assert!(fuzzy["estimate"]["ci95"].is_array());
    assert!(rows[0]["metrics"][0]["estimate"]["ci95"].is_null());
    let test = &table["tests"][0];
    assert_eq!(
        (&test["a"], &test["b"], &test["metric"]),
        (
            &Value::from("fuzzy"),
            &Value::from("rate"),
            &Value::from("return")
        )
    );
    assert_eq!(test["permutation"]["relabelings"], 3);

    // Each model's figures are those `spikedrive eval` gives on the same seeds; actions are counted.
    for (row, dir) in report["models"].as_array().unwrap().iter().zip(&models) {
        let eval = json_of(
            &bin()
                .args([
                    "eval",
                    "--episodes",
                    "2",
                    "--seed",
                    "7",
                    "--json",
                    "--model",
                ])
                .arg(dir)
                .output()
                .unwrap(),
        );
        assert_eq!(row["mean_return"], eval["mean_return"], "{}", dir.display());
        assert_eq!(row["crash_rate"], eval["crash_rate"]);
        assert_eq!(row["returns"], eval["returns"]);
        let decisions: u64 = row["actions"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|e| e.as_array().unwrap().iter().map(|c| c.as_u64().unwrap()))
            .sum();
        assert_eq!(
            decisions as f64,
            2.0 * eval["mean_length"].as_f64().unwrap()
        );
    }
    let fuzzy_returns: Vec<f64> = report["models"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["variant"] == "fuzzy")
        .map(|m| m["mean_return"].as_f64().unwrap())
        .collect();
    let mean = fuzzy["estimate"]["mean"].as_f64().unwrap();
    assert!((mean - (fuzzy_returns[0] + fuzzy_returns[1]) / 2.0).abs() < 1e-9);

    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 4);
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(picture.contains("fuzzy (2)") && picture.trim_end().ends_with("</svg>"));
    let png = std::fs::read(svg.with_extension("png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

/// A run folder made of a committed run's metric files and, optionally, a tiny model as `best/`.
fn run_folder(s: &Scratch, committed: &str, best: Option<PathBuf>) -> PathBuf {
    let dir = s.dir.join(committed);
    std::fs::create_dir_all(&dir).unwrap();
    let source = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("docs/runs")
        .join(committed);
    for f in ["run.json", "eval.jsonl"] {
        std::fs::copy(source.join(f), dir.join(f)).unwrap();
    }
    if let Some(model) = best {
        std::fs::rename(model, dir.join("best")).unwrap();
    }
    dir
}

#[test]
fn run_folders_give_curves_tables_files_and_the_results_page() {
    let s = Scratch::new("compare-runs");
    let runs = [
        run_folder(&s, "fuzzy-cpu-s2", Some(model(&s, Variant::Fuzzy, 1))),
        run_folder(&s, "fuzzy-cpu-s3", None),
        run_folder(&s, "rate-cpu-s2", Some(model(&s, Variant::Rate, 2))),
        run_folder(&s, "rate-cpu-s3", None),
    ];
    let (out_dir, page) = (s.dir.join("results"), s.dir.join("results.md"));
    let out = bin()
        .arg("compare")
        .args(&runs)
        .args(["--episodes", "1", "--seed", "100", "--json", "--out"])
        .arg(&out_dir)
        .arg("--results")
        .arg(&page)
        .output()
        .unwrap();
    let report = json_of(&out);
    let a = &report["analysis"];
    // Training-time tables from eval.jsonl for both checkpoints; the held-out one from best/.
    let tables = a["tables"].as_array().unwrap();
    assert_eq!(
        tables.len(),
        3,
        "held-out selected, training last and selected"
    );
    let training_selected = &tables[2];
    assert_eq!(
        (
            &training_selected["source"],
            &training_selected["checkpoint"]
        ),
        (&Value::from("training"), &Value::from("selected"))
    );
    // fuzzy-cpu-s2 selected step 12500 (26.78, docs/training.md); fuzzy-cpu-s3 from its file.
    let fuzzy = &training_selected["rows"][1];
    assert_eq!(fuzzy["variant"], "fuzzy");
    assert!((fuzzy["metrics"][0]["values"][0].as_f64().unwrap() - 26.7804).abs() < 1e-4);
    // Six evaluation steps per curve, two runs at each.
    let curve = &a["curves"][0];
    assert_eq!(curve["points"].as_array().unwrap().len(), 6);
    assert_eq!(curve["points"][0]["estimate"]["n"], 2);
    assert_eq!(
        a["actions"].as_array().unwrap().len(),
        2,
        "rate and fuzzy at the selected checkpoint"
    );
    for name in [
        "analysis.json",
        "models.csv",
        "variants.csv",
        "tests.csv",
        "curves.csv",
        "actions.csv",
        "curve-return.svg",
        "curve-return.png",
        "curve-crash_rate.png",
        "curve-mean_speed.svg",
        "variants-training-last.png",
        "variants-held-out-selected.svg",
        "actions-selected.png",
    ] {
        assert!(out_dir.join(name).is_file(), "{name}");
    }
    let md = std::fs::read_to_string(&page).unwrap();
    for needle in [
        "## The paper's claims beside ours",
        "](results/curve-return.svg)",
        "`spikedrive train --run runs/fuzzy-cpu-s2 --variant fuzzy --preset cpu --seed 2`",
        "| `fuzzy-cpu-s2` | `fuzzy` | 2 | `cpu` | `27c9e39-dirty` | 15000 | 12500 | 38.9 |",
        "spikedrive compare",
    ] {
        assert!(md.contains(needle), "{needle}:\n{md}");
    }

    // The same analysis again from the JSON, without models: held-out figures are reused.
    let json_file = out_dir.join("analysis.json");
    for r in &runs {
        let _ = std::fs::remove_dir_all(r.join("best"));
    }
    let again = json_of(
        &bin()
            .arg("compare")
            .args(&runs)
            .args(["--episodes", "1", "--seed", "100", "--json", "--reuse"])
            .arg(&json_file)
            .output()
            .unwrap(),
    );
    assert_eq!(again["analysis"], report["analysis"]);
}

#[test]
fn a_folder_without_a_model_is_a_clear_error() {
    let s = Scratch::new("compare-missing");
    let missing = s.dir.join("no-such-run");
    let out = bin()
        .arg("compare")
        .arg(&missing)
        .args(["--episodes", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-run"), "{err}");
}

#[test]
fn the_committed_results_are_reproduced_from_the_committed_runs() {
    // docs/results.md's command, into a scratch folder: the study's committed runs, their selected
    // models evaluated afresh through the runtime, give the same analysis as docs/results/.
    let s = Scratch::new("compare-committed");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // Paths relative to the repository root, as on the page: the analysis names each model by them.
    let study = PathBuf::from("docs/runs/cpu-study");
    let mut runs: Vec<PathBuf> = std::fs::read_dir(root.join(&study))
        .unwrap()
        .map(|e| study.join(e.unwrap().file_name()))
        .filter(|p| root.join(p).join("run.json").is_file())
        .collect();
    runs.sort();
    let out = bin()
        .current_dir(&root)
        .arg("compare")
        .args(&runs)
        .arg("--out")
        .arg(&s.dir)
        .output()
        .unwrap();
    succeeded(&out, "spikedrive compare");
    let read = |p: PathBuf| -> Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (fresh, committed) = (
        read(s.dir.join("analysis.json")),
        read(root.join("docs/results/analysis.json")),
    );
    assert_eq!(fresh["analysis"], committed["analysis"]);
    assert_eq!(fresh["models"], committed["models"]);
    for model in fresh["models"].as_array().unwrap() {
        the_runtime_matches_the_training_record(&root, model);
    }
    for csv in ["variants.csv", "tests.csv", "curves.csv"] {
        assert_eq!(
            std::fs::read_to_string(s.dir.join(csv)).unwrap(),
            std::fs::read_to_string(root.join("docs/results").join(csv)).unwrap(),
            "{csv}"
        );
    }
}

/// Of 50 held-out episodes, at most this many may end differently in the runtime and in training.
/// The engine's Q-values equal the training network's to about 1e-4, not bit for bit (other
/// summation orders, and libtorch's batched evaluation), so a near-tie between two actions can fall
/// either way: 1 of the first 1000 committed episodes does (fuzzy-nodec-cpu-s1, seed 114). A
/// difference in how frames are seeded changes nearly every episode of a rate model.
const EPISODES_APART_AT_MOST: usize = 2;

/// The runtime's held-out episodes of a run's selected model (`RUN/best`, an entry of the analysis'
/// `models`) are the ones the training run recorded for that checkpoint in `heldout.jsonl`, episode
/// by episode but for [`EPISODES_APART_AT_MOST`]: the two evaluations seed the rate encoder alike
/// (`episode_frame_seed`) and the engine decides as the training network does.
fn the_runtime_matches_the_training_record(root: &std::path::Path, model: &Value) {
    let name = model["model"].as_str().unwrap();
    let run = root.join(name.strip_suffix("/best").expect("a run's selected model"));
    let status: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("status.json")).unwrap()).unwrap();
    let step = &status["best"]["step"];
    let heldout = std::fs::read_to_string(run.join("heldout.jsonl")).unwrap();
    let record: Value = heldout
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|r| &r["step"] == step)
        .unwrap_or_else(|| panic!("{name}: no held-out record of step {step}"));
    let returns = |v: &Value| -> Vec<f64> {
        v["returns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_f64().unwrap())
            .collect()
    };
    let (runtime, training) = (returns(model), returns(&record));
    assert_eq!(runtime.len(), training.len(), "{name}");
    let apart: Vec<(usize, f64, f64)> = runtime
        .iter()
        .zip(&training)
        .enumerate()
        .filter(|(_, (a, b))| (*a - *b).abs() > 1e-9)
        .map(|(k, (a, b))| (k, *a, *b))
        .collect();
    assert!(
        apart.len() <= EPISODES_APART_AT_MOST,
        "{name}: {} held-out episodes end differently in the runtime and in training \
         (episode, runtime return, training return): {apart:?}",
        apart.len()
    );
}
