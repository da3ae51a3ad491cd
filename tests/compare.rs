//! End-to-end test of `spikedrive compare` on tiny random models: grouping by the manifests'
//! variants, agreement with `spikedrive eval` on the same seeds, the CSV and SVG files, and a clear
//! error for a folder that holds no model.

mod common;

use std::path::PathBuf;

use common::{Scratch, bin};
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
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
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
    let variants = report["variants"].as_array().unwrap();
    let names: Vec<&str> = variants
        .iter()
        .map(|v| v["variant"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["fuzzy", "rate"]);
    assert_eq!(variants[0]["models"], 2);
    assert!(variants[0]["return_se"].is_f64());
    assert!(variants[1]["return_se"].is_null());

    // Each model's figures are those `spikedrive eval` gives on the same seeds.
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
    }
    let fuzzy: Vec<f64> = report["models"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["variant"] == "fuzzy")
        .map(|m| m["mean_return"].as_f64().unwrap())
        .collect();
    let mean = variants[0]["mean_return"].as_f64().unwrap();
    assert!((mean - (fuzzy[0] + fuzzy[1]) / 2.0).abs() < 1e-9);

    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 4);
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(picture.matches("<rect").count(), 2);
    assert!(picture.ends_with("</svg>\n"));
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
