//! The Python bridge against the real HighwayEnv: `tools/highway_bridge.py` runs `highway-v0` from PyPI
//! (highway-env 1.12.1), publishes its observations as spikedrive frames through iceoryx2's Python
//! bindings and steers with the decisions of a real `spikedrive daemon`. These tests check that the
//! bridge answers every frame, that its pseudo-image equals the Rust sensor's cell for cell on LiDAR
//! scans recorded from the real env, and that the shipped model drives the same episodes in the real
//! env as in `spikedrive eval`. Need the interpreter from `scripts/setup-python.sh` in SPIKEDRIVE_PYTHON
//! (scripts/test.sh sets it); without it each test says loudly that it is skipped, and fails in CI
//! (where CI is set).

mod common;

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Scratch, bin, finish, finish_within, signal, succeeded, u};
use serde_json::Value;
use spikedrive_highway::sensors::{LidarConfig, PseudoImageConfig, PseudoImageSensor};
use spikedrive_highway::vehicle::{Vehicle, VehicleKind};

/// The model shipped in the repository.
const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/default");
/// Seeds of the closed-loop identity test (docs/bridge.md: the shipped model's episodes on them are
/// identical in both simulators).
const IDENTITY_SEEDS: (u64, u64) = (100, 3);
/// Identical episodes have returns within this (the bridge's own criterion too).
const RETURN_TOLERANCE: f64 = 1e-6;
/// Bound on one bridge run. highway-env steps at about two policy steps a second in Python, and the
/// debug-build daemon and native evaluation add to that: three episodes took longer than the
/// common 90 s bound on a 2-core host that was busy with other work.
const BRIDGE_TIMEOUT: Duration = Duration::from_secs(600);

/// The Python interpreter, or `None` (after saying so) outside CI when it is not configured.
fn python(test: &str) -> Option<OsString> {
    let python = std::env::var_os("SPIKEDRIVE_PYTHON");
    if python.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "SPIKEDRIVE_PYTHON must be set in CI (scripts/test.sh)"
        );
        eprintln!(
            "\n*** SKIPPED {test}: SPIKEDRIVE_PYTHON is not set (run scripts/test.sh, or export \
             SPIKEDRIVE_PYTHON=$(scripts/setup-python.sh)) ***\n"
        );
    }
    python
}

/// Waits for a bridge started by [`bridge`] and returns its JSON summary.
fn finish_bridge(child: std::process::Child, what: &str) -> Value {
    finish_within(child, what, BRIDGE_TIMEOUT)
}

/// `highway_bridge.py --model MODEL ARGS...`, stdout and stderr captured for [`finish_bridge`].
fn bridge(python: &OsString, model: &Path, args: &[&str]) -> std::process::Child {
    Command::new(python)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tools/highway_bridge.py"
        ))
        .arg("--model")
        .arg(model)
        .args(args)
        .env("IOX2_LOG_LEVEL", "Error")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start the Python interpreter in SPIKEDRIVE_PYTHON")
}

#[test]
fn real_highway_env_episode_is_answered_frame_by_frame() {
    let Some(python) = python("real_highway_env_episode_is_answered_frame_by_frame") else {
        return;
    };
    let s = Scratch::new("bridge");
    let model = s.model();
    let daemon = s.daemon(&model, &[]);
    let args = ["--service-prefix", &s.prefix, "--duration", "3"];
    let b = finish_bridge(bridge(&python, &model, &args), "highway bridge");
    signal(&daemon, "-TERM");
    let d = finish(daemon, "daemon");
    let frames = u(&b, "frames");
    // The tiny preset decides at 10 Hz: a 3 s episode is 30 policy steps unless it crashes first.
    assert!(frames > 0 && frames <= 30, "{b}");
    assert_eq!(
        (u(&b, "decisions"), u(&b, "rejected"), u(&b, "unanswered")),
        (frames, 0, 0),
        "{b}"
    );
    assert_eq!(u(&b, "steps"), frames);
    let episode = &b["episodes"][0];
    assert_eq!(episode["done"], true, "{b}");
    assert_eq!(
        episode["actions"].as_array().map(Vec::len),
        Some(frames as usize)
    );
    assert_eq!(
        (u(&d, "decisions"), u(&d, "rejected"), u(&d, "skipped")),
        (frames, 0, 0),
        "{d}"
    );
}

/// A JSON array of numbers as f64.
fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

/// Renders one recorded observation's scan with the Rust sensor at `image`'s geometry and returns the
/// cells that differ from the bridge's image and the cells a LiDAR hit lit (outside the ego footprint).
fn compare_image(row: &Value, image: &Value, lidar: &LidarConfig) -> (Vec<String>, usize) {
    let size: Vec<usize> = floats(&image["size"]).iter().map(|&v| v as usize).collect();
    let config = PseudoImageConfig {
        size: [size[0], size[1]],
        cell_size: image["cell"].as_f64().unwrap(),
    };
    let sensor = PseudoImageSensor::new(config, lidar.clone()).unwrap();
    let position = floats(&row["position"]);
    let ego = Vehicle {
        kind: VehicleKind::Ego,
        position: [position[0], position[1]],
        heading: row["heading"].as_f64().unwrap(),
        speed: row["speed"].as_f64().unwrap(),
        crashed: false,
    };
    // The scan's values are float32 numbers printed exactly, so the casts are exact.
    let scan: Vec<f32> = floats(&row["scan"]).iter().map(|&v| v as f32).collect();
    let mut rust = vec![0.0; sensor.len()];
    sensor.render(&scan, &ego, &mut rust).unwrap();
    let python: Vec<f32> = floats(&image["image"]).iter().map(|&v| v as f32).collect();
    assert_eq!(python.len(), rust.len());
    let footprint = (ego.speed / 40.0).clamp(0.0, 1.0) as f32;
    let lit = rust.iter().filter(|&&v| v > 0.0 && v != footprint).count();
    let differing = (0..rust.len())
        .filter(|&k| rust[k].to_bits() != python[k].to_bits())
        .map(|k| format!("cell {k}: Rust {} vs bridge {}", rust[k], python[k]))
        .collect();
    (differing, lit)
}

#[test]
fn bridge_pseudo_image_equals_the_rust_sensor_cell_for_cell() {
    let Some(python) = python("bridge_pseudo_image_equals_the_rust_sensor_cell_for_cell") else {
        return;
    };
    let s = Scratch::new("bridge-pseudo");
    let file = s.dir.join("scans.jsonl");
    // The shipped model's geometry (75 x 75 cells of 1 m) and the paper's (150 x 150 of 0.5 m), on
    // 800-ray scans of 60 m from 16 steps of the real env under random actions.
    let args = [
        "--record-scans",
        file.to_str().unwrap(),
        "--frames",
        "15",
        "--seed",
        "5",
        "--geometry",
        "75x75:1",
        "--geometry",
        "150x150:0.5",
    ];
    let summary = finish_bridge(
        bridge(&python, Path::new(SHIPPED), &args),
        "bridge --record-scans",
    );
    assert_eq!(u(&summary, "recorded"), 16, "{summary}");
    let lidar = LidarConfig {
        cells: 800,
        maximum_range: 60.0,
        normalize: true,
    };
    let text = std::fs::read_to_string(&file).unwrap();
    let (mut images, mut lit_images) = (0, 0);
    for line in text.lines() {
        let row: Value = serde_json::from_str(line).unwrap();
        for image in row["images"].as_array().unwrap() {
            let (differing, lit) = compare_image(&row, image, &lidar);
            assert!(
                differing.is_empty(),
                "step {} at {}x{}: {} cells differ, e.g. {:?}",
                row["step"],
                image["size"],
                image["cell"],
                differing.len(),
                &differing[..differing.len().min(5)]
            );
            images += 1;
            lit_images += usize::from(lit > 0);
        }
    }
    assert_eq!(images, 32);
    // Traffic within 37.5 m is the rule on highway-v0: most images must show hits, or the comparison
    // says little.
    assert!(
        lit_images >= 24,
        "only {lit_images} of {images} images show LiDAR hits"
    );
}

/// `spikedrive eval --json` of `model` on `episodes` seeds from `first`.
fn native_eval(model: &Path, first: u64, episodes: u64) -> Value {
    let out = bin()
        .arg("eval")
        .arg("--model")
        .arg(model)
        .args([
            "--seed",
            &first.to_string(),
            "--episodes",
            &episodes.to_string(),
            "--json",
        ])
        .output()
        .expect("cannot run spikedrive eval");
    serde_json::from_str(&succeeded(&out, "spikedrive eval")).expect("eval prints JSON")
}

#[test]
fn shipped_model_drives_the_same_episodes_in_highway_env_and_natively() {
    let Some(python) = python("shipped_model_drives_the_same_episodes_in_highway_env_and_natively")
    else {
        return;
    };
    let (first, episodes) = IDENTITY_SEEDS;
    let s = Scratch::new("bridge-identity");
    let model = PathBuf::from(SHIPPED);
    let daemon = s.daemon(&model, &[]);
    let spikedrive = env!("CARGO_BIN_EXE_spikedrive");
    let args = [
        "--service-prefix",
        &s.prefix,
        "--seed",
        &first.to_string(),
        "--episodes",
        &episodes.to_string(),
        "--native",
        spikedrive,
    ];
    let b = finish_bridge(bridge(&python, &model, &args), "highway bridge");
    signal(&daemon, "-TERM");
    finish(daemon, "daemon");
    let native = native_eval(&model, first, episodes);
    for (k, episode) in b["episodes"].as_array().unwrap().iter().enumerate() {
        let seed = first + k as u64;
        assert_eq!(u(episode, "seed"), seed);
        assert_eq!(
            episode["actions"], native["actions"][k],
            "seed {seed}: actions differ between HighwayEnv and spikedrive eval"
        );
        let (bridged, simulated) = (
            episode["return"].as_f64().unwrap(),
            native["returns"][k].as_f64().unwrap(),
        );
        assert!(
            (bridged - simulated).abs() <= RETURN_TOLERANCE,
            "seed {seed}: return {bridged} in HighwayEnv, {simulated} natively"
        );
        // The rest of eval's per-episode report agrees too.
        let length = u(episode, "length");
        assert!(length > 0);
        assert_eq!(native["lengths"][k], length, "seed {seed}");
        assert_eq!(native["crashed"][k], episode["crashed"], "seed {seed}");
        let speed = native["speeds"][k].as_f64().unwrap();
        assert!(
            (speed - episode["mean_speed"].as_f64().unwrap()).abs() <= RETURN_TOLERANCE,
            "seed {seed}: mean speed {speed} natively, {} in HighwayEnv",
            episode["mean_speed"]
        );
        let mut counts = [0u64; 5];
        for a in episode["actions"].as_array().unwrap() {
            counts[a.as_u64().unwrap() as usize] += 1;
        }
        assert_eq!(
            native["action_counts"][k],
            serde_json::json!(counts),
            "seed {seed}"
        );
    }
    assert_eq!(b["episodes"].as_array().unwrap().len() as u64, episodes);
    // The bridge's own comparison says the same.
    assert_eq!(u(&b, "identical"), episodes, "{}", b["agreement"]);
}

/// `scripts/bridge-eval.sh` (docs/bridge.md, the study's selected models): one episode of the shipped
/// model in HighwayEnv beside `spikedrive eval`, both output files written in place, no temporary
/// left behind.
#[test]
fn bridge_eval_script_writes_the_comparison_of_both_simulators() {
    if python("bridge_eval_script_writes_the_comparison_of_both_simulators").is_none() {
        return;
    }
    let s = Scratch::new("bridge-eval-script");
    let out = s.dir.join("shipped-seed-101");
    let run = Command::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scripts/bridge-eval.sh"
    ))
    .arg(SHIPPED)
    .arg(&out)
    .args(["101", "1"])
    .env("SPIKEDRIVE_BIN", env!("CARGO_BIN_EXE_spikedrive"))
    .env("IOX2_LOG_LEVEL", "Error")
    .output()
    .unwrap();
    succeeded(&run, "scripts/bridge-eval.sh");
    let json: Value =
        serde_json::from_slice(&std::fs::read(out.with_extension("json")).unwrap()).unwrap();
    assert_eq!(json["identical"], 1, "{json}");
    assert_eq!(json["episodes"][0]["seed"], 101);
    assert_eq!(json["mean_return"], json["mean_return_native"]);
    assert_eq!(
        json["mean_return"],
        native_eval(Path::new(SHIPPED), 101, 1)["returns"][0]
    );
    let table = std::fs::read_to_string(out.with_extension("txt")).unwrap();
    assert!(table.contains("identical 1/1"), "{table}");
    let mut names: Vec<String> = std::fs::read_dir(&s.dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("shipped"))
        .collect();
    names.sort();
    assert_eq!(names, ["shipped-seed-101.json", "shipped-seed-101.txt"]);
}
