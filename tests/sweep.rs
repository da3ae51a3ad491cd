//! The local sweep executor end to end on the tiny preset: `sweep plan` lists the 2 x 2 runs, one run
//! is started and stopped part-way by hand, `sweep run --jobs 2` trains the others and resumes it,
//! `sweep status` reports every run finished with its evaluations, a second `sweep run` trains
//! nothing, `compare` takes the sweep file for its runs' models, and `sweep collect` copies what the
//! analysis needs (metrics, selected model) so that `compare` on the copies gives the same figures.
#![cfg(feature = "train")]

mod common;

use common::sweep::{self, EVAL_EVERY, OVERRIDES, STEPS};
use common::{Scratch, bin};

#[test]
fn local_sweep_runs_two_at_a_time_resumes_and_reports_finished() {
    let s = Scratch::new("sweep-local");
    let file = sweep::write(&s.dir, "local");
    let plan = sweep::json(
        &bin()
            .args(["sweep", "plan", "--json"])
            .arg(&file)
            .output()
            .unwrap(),
    );
    let runs = plan["runs"].as_array().unwrap();
    let names: Vec<&str> = runs.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "fuzzy-tiny-s0",
            "fuzzy-tiny-s1",
            "rate-tiny-s0",
            "rate-tiny-s1"
        ]
    );
    assert_eq!(
        runs[0]["overrides"].as_array().unwrap().len(),
        OVERRIDES.len()
    );
    let first = s.dir.join("local/fuzzy-tiny-s0");
    let early = bin().arg("compare").arg(&file).output().unwrap();
    let err = String::from_utf8_lossy(&early.stderr);
    assert!(
        !early.status.success() && err.contains("fuzzy-tiny-s0 has no best/ model yet (pending"),
        "{err}"
    );

    // The first run, started and stopped between its first two checkpoints: interrupted, resumable.
    let mut partial = bin();
    partial.arg("train").arg("--run").arg(&first);
    partial.args([
        "--variant",
        "fuzzy",
        "--preset",
        "tiny",
        "--seed",
        "0",
        "--no-progress",
    ]);
    for o in OVERRIDES {
        partial.args(["--set", o]);
    }
    let part = EVAL_EVERY * 3 / 2;
    sweep::json(
        &partial
            .args(["--stop-after", &part.to_string()])
            .output()
            .unwrap(),
    );
    let none = collect(&file, &s.dir.join("early"));
    assert!(
        none.contains("collected 0 finished runs")
            && none.contains("left out fuzzy-tiny-s0: interrupted"),
        "{none}"
    );
    let before = sweep::status(&file);
    assert_eq!(before["counts"]["interrupted"], 1, "{before}");
    assert_eq!(before["counts"]["pending"], 3, "{before}");
    assert_eq!(before["runs"][0]["step"], part);

    let out = bin()
        .args(["sweep", "run", "--jobs", "2"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("0 finished") && err.contains("4 to train"),
        "{err}"
    );

    let after = sweep::status(&file);
    assert_eq!(after["counts"]["finished"], 4, "{after}");
    for run in after["runs"].as_array().unwrap() {
        assert_eq!(run["step"], STEPS, "{run}");
        assert_eq!(run["steps"], STEPS, "{run}");
        assert_eq!(run["last"]["step"], STEPS, "{run}");
        assert!(run["best"]["mean_return"].is_f64(), "{run}");
    }
    // The resumed run kept its first evaluation and added the rest, each step once.
    let steps: Vec<u64> = sweep::evals(&first)
        .iter()
        .map(|r| r["step"].as_u64().unwrap())
        .collect();
    let every: Vec<u64> = (1..=STEPS / EVAL_EVERY).map(|i| i * EVAL_EVERY).collect();
    assert_eq!(steps, every);
    let log = std::fs::read_to_string(first.join("train.log")).unwrap();
    assert!(log.contains(&format!("\"steps\": {STEPS}")), "{log}");

    let again = bin()
        .args(["sweep", "run", "--jobs", "2"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(
        again.status.success() && err.contains("4 finished") && err.contains("0 to train"),
        "{err}"
    );

    let cmp = sweep::json(
        &bin()
            .arg("compare")
            .arg(&file)
            .args(["--episodes", "1", "--json"])
            .output()
            .unwrap(),
    );
    // Every run of the sweep, each with its last/ and best/ model evaluated.
    let models = cmp["models"].as_array().unwrap();
    assert_eq!(models.len(), 8, "{cmp}");
    for run in [
        "fuzzy-tiny-s0",
        "fuzzy-tiny-s1",
        "rate-tiny-s0",
        "rate-tiny-s1",
    ] {
        for checkpoint in ["last", "best"] {
            let suffix = format!("{run}/{checkpoint}");
            assert!(
                models
                    .iter()
                    .any(|m| m["model"].as_str().unwrap().ends_with(&suffix)),
                "{suffix} missing: {cmp}"
            );
        }
    }
    let tables = cmp["analysis"]["tables"].as_array().unwrap();
    assert!(
        tables
            .iter()
            .all(|t| t["rows"].as_array().unwrap().iter().all(|r| r["runs"]
                .as_array()
                .unwrap()
                .len()
                == 2)),
        "two runs per variant: {cmp}"
    );

    collected_runs_give_the_same_analysis(&s, &file, &cmp);
}

/// `sweep collect FILE --into DIR`'s output (asserting success).
fn collect(file: &std::path::Path, into: &std::path::Path) -> String {
    let out = bin()
        .args(["sweep", "collect"])
        .arg(file)
        .arg("--into")
        .arg(into)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// The collected copies hold the metrics and best/ only; `compare` on them, with the last
/// checkpoints reused from the first comparison's JSON, reproduces its analysis exactly.
fn collected_runs_give_the_same_analysis(
    s: &Scratch,
    file: &std::path::Path,
    cmp: &serde_json::Value,
) {
    let into = s.dir.join("collected");
    let text = collect(file, &into);
    assert!(text.contains("collected 4 finished runs"), "{text}");
    let run = into.join("fuzzy-tiny-s0");
    for f in [
        "run.json",
        "status.json",
        "eval.jsonl",
        "heldout.jsonl",
        "best/manifest.json",
        "best/model.safetensors",
    ] {
        assert!(run.join(f).is_file(), "{f} not collected");
    }
    assert!(!run.join("checkpoint").exists() && !run.join("last").exists());
    let reuse = s.dir.join("first-compare.json");
    std::fs::write(&reuse, cmp.to_string()).unwrap();
    let again = sweep::json(
        &bin()
            .arg("compare")
            .args(
                [
                    "fuzzy-tiny-s0",
                    "fuzzy-tiny-s1",
                    "rate-tiny-s0",
                    "rate-tiny-s1",
                ]
                .map(|r| into.join(r)),
            )
            .args(["--episodes", "1", "--json", "--reuse"])
            .arg(&reuse)
            .output()
            .unwrap(),
    );
    assert_eq!(again["analysis"], cmp["analysis"]);
}
