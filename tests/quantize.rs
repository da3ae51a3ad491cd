//! End-to-end tests of `spikedrive quantize` and of quantized models in the commands that take a
//! model: the real binary quantizes a tiny model, `infer` runs it with the int8 energy figure,
//! `report` drives it closed-loop through the real daemon and iceoryx2 and quotes the int8
//! energy, `eval` reports the firing rates of the shipped 8-bit model, `compare` groups it apart
//! from its f32 variant, `--dequantized` writes the f32 model of the rounded values; bad arguments
//! get clear errors.

mod common;

use std::process::Stdio;

use common::{Scratch, bin, finish, succeeded, u};
use serde_json::Value;
use spikedrive_model::Model;

#[test]
fn a_quantized_model_runs_in_infer_and_in_a_reported_drive() {
    let s = Scratch::new("quantize");
    let model = s.model();
    let out = s.dir.join("int6");
    let text = succeeded(
        &bin()
            .args(["quantize", "--bits", "6"])
            .arg(&model)
            .arg(&out)
            .output()
            .unwrap(),
        "spikedrive",
    );
    assert!(
        text.contains("6-bit (per-channel scales) fuzzy model"),
        "{text}"
    );
    let text = succeeded(
        &bin()
            .args(["infer", "--random", "2", "--model"])
            .arg(&out)
            .output()
            .unwrap(),
        "spikedrive",
    );
    assert!(text.contains("energy (int8)"), "{text}");
    let report = s.dir.join("report");
    let child = bin()
        .args([
            "report",
            "--json",
            "--lockstep",
            "--frames",
            "20",
            "--rate",
            "50",
        ])
        .args(["--vehicles", "8", "--service-prefix", &s.prefix, "--model"])
        .arg(&out)
        .arg("--out")
        .arg(&report)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let v = finish(child, "report");
    let drive = &v["drive"];
    let counts = (
        u(drive, "frames"),
        u(drive, "decisions"),
        u(drive, "rejected"),
    );
    assert_eq!(counts, (20, 20, 0), "{v}");
    // The integer engine's energy is quoted at the int8 constants.
    assert_eq!(v["arithmetic"], "int8", "{v}");
    let e = &v["energy_pj"];
    let ratio = e["ann_int8_pj"].as_f64().unwrap() / e["int8_pj"].as_f64().unwrap();
    assert!((v["ann_to_snn_energy_ratio"].as_f64().unwrap() - ratio).abs() < 1e-9 * ratio);
}

#[test]
fn dequantized_writes_the_f32_model_of_the_rounded_values() {
    let s = Scratch::new("dequantized");
    let model = s.model();
    let (q, f) = (s.dir.join("q"), s.dir.join("f"));
    for (out, extra) in [(&q, None), (&f, Some("--dequantized"))] {
        let mut cmd = bin();
        cmd.args(["quantize", "--bits", "8"]).args(extra);
        succeeded(&cmd.arg(&model).arg(out).output().unwrap(), "spikedrive");
    }
    let (q, f) = (Model::load(&q).unwrap(), Model::load(&f).unwrap());
    assert!(f.quantized().is_none() && q.quantized().is_some());
    assert_eq!(f, q.dequantized().unwrap());
}

#[test]
fn eval_reports_the_firing_rates_of_the_shipped_8_bit_model() {
    let out = bin()
        .args(["eval", "--model", "models/default-int8", "--episodes", "1"])
        .args(["--seed", "100", "--json"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let v: Value = serde_json::from_str(&succeeded(&out, "spikedrive")).unwrap();
    let rates = v["firing_rates"].as_object().unwrap();
    for layer in ["enc.bev", "bev.conv1", "attn.q", "ffn.2", "head.hidden"] {
        let rate = rates[layer].as_f64().unwrap();
        assert!(rate > 0.0 && rate < 1.0, "{layer}: {rate}");
    }
}

#[test]
fn compare_keeps_a_quantized_model_apart_from_its_variant() {
    let out = bin()
        .args([
            "compare",
            "models/default",
            "models/default-int8",
            "--episodes",
            "1",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let text = succeeded(&out, "spikedrive");
    let rows: Vec<&str> = text.lines().take(4).collect();
    assert!(
        rows.iter()
            .any(|l| l.trim_start().starts_with("fuzzy int8 ")),
        "{text}"
    );
    assert!(
        rows.iter().any(|l| l.trim_start().starts_with("fuzzy  ")),
        "{text}"
    );
}

#[test]
fn bad_bit_widths_variants_and_targets_are_refused() {
    let s = Scratch::new("quantize-bad");
    let model = s.model();
    let out = bin()
        .args(["quantize", "--bits", "9"])
        .arg(&model)
        .arg(s.dir.join("x"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("4..=8"));
    let gauss = s.dir.join("gauss");
    succeeded(
        &bin()
            .args([
                "init-model",
                "--variant",
                "gauss",
                "--preset",
                "tiny",
                "--seed",
                "1",
            ])
            .arg(&gauss)
            .output()
            .unwrap(),
        "spikedrive",
    );
    let out = bin()
        .args(["quantize", "--bits", "8"])
        .arg(&gauss)
        .arg(s.dir.join("y"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("variant gauss cannot be quantized"), "{err}");
    let out = bin()
        .args(["quantize", "--bits", "8"])
        .arg(&model)
        .arg(&model)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
}
