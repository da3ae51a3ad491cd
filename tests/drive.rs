//! End-to-end tests of `spikedrive drive` (the closed loop in one command) and `spikedrive report`,
//! each on its own service prefix with a tiny model.

mod common;

use std::process::Stdio;

use common::{Scratch, bin, finish, u};

#[test]
fn drive_json_summary_covers_every_frame() {
    let s = Scratch::new("drive");
    let model = s.model();
    let child = bin()
        .args([
            "drive",
            "--json",
            "--lockstep",
            "--frames",
            "40",
            "--rate",
            "50",
            "--vehicles",
            "8",
            "--realtime",
        ])
        .arg("--model")
        .arg(&model)
        .args(["--service-prefix", &s.prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let v = finish(child, "drive");
    assert_eq!(
        (
            u(&v, "frames"),
            u(&v, "decisions"),
            u(&v, "rejected"),
            u(&v, "skipped")
        ),
        (40, 40, 0, 0),
        "{v}"
    );
    for key in ["deadline_misses", "episodes"] {
        assert!(v[key].is_u64(), "{key} missing: {v}");
    }
    let latency = &v["latency_us"];
    assert!(
        latency["p50"].as_f64().unwrap() > 0.0
            && latency["p99"].as_f64() >= latency["p50"].as_f64()
    );
    assert!(latency["max"].as_f64() >= latency["p99"].as_f64());
    assert_eq!(
        u(&v["tick_to_send_us"], "count"),
        40,
        "every frame's tick-to-send is booked: {v}"
    );
    assert!(v["sops_per_frame"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(u(&v["daemon"], "decisions"), 40);
    // One process, two time-critical threads: each reports what it got.
    assert_eq!(v["realtime"]["priority"], 50, "{v}");
    assert_eq!(v["daemon"]["realtime"]["priority"], 50, "{v}");
    assert!(v["daemon"]["pinned_cpu"].is_null(), "not pinned: {v}");
    assert!(v["daemon"]["serving_cpu"].is_u64(), "{v}");
}

#[test]
fn report_writes_json_and_svg() {
    let s = Scratch::new("report");
    let model = s.model();
    let out = s.dir.join("report");
    let cpu = spikedrive_ipc::host::allowed_cpus().unwrap()[0];
    let child = bin()
        .args(["report", "--cpu", &cpu.to_string()])
        .args([
            "--json",
            "--lockstep",
            "--frames",
            "12",
            "--rate",
            "50",
            "--vehicles",
            "8",
        ])
        .arg("--model")
        .arg(&model)
        .arg("--out")
        .arg(&out)
        .args(["--service-prefix", &s.prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let v = finish(child, "report");
    assert_eq!(u(&v, "frames_counted"), 12);
    let layers = v["layers"].as_array().unwrap();
    assert!(layers.iter().any(|l| l["name"] == "bev.conv1"), "{v}");
    let sops: f64 = layers
        .iter()
        .map(|l| l["synaptic_ops"].as_f64().unwrap())
        .sum();
    assert!((sops - v["synaptic_ops_per_frame"].as_f64().unwrap()).abs() < 1e-6 * sops.max(1.0));
    assert!(v["energy_pj"]["ann_fp32_pj"].as_f64().unwrap() > 0.0);
    // The hot loop timed every recorded frame over its passes; the daemon's view over it is a ratio.
    assert_eq!(u(&v["hot_loop_inference_us"], "count"), 12 * 3, "{v}");
    let ratio = v["cold_to_hot_p50"].as_f64().unwrap();
    let expected = v["daemon"]["inference_us"]["p50"].as_f64().unwrap()
        / v["hot_loop_inference_us"]["p50"].as_f64().unwrap();
    assert!(ratio > 0.0 && (ratio - expected).abs() < 1e-9, "{v}");
    assert_eq!(v["daemon"]["anticipation"]["warm"], 2, "{v}");
    assert_eq!(v["daemon"]["anticipation"]["lead_by"], "nap", "{v}");
    assert_eq!(v["daemon"]["anticipation"]["lead_us"], 100_000, "{v}");
    assert_eq!(v["daemon"]["anticipation"]["warm_for_us"], 4_000, "{v}");
    // Pinned as asked, and the hot loop ran on the daemon's CPU.
    for key in ["pinned_cpu", "serving_cpu"] {
        assert_eq!(u(&v["daemon"], key), cpu as u64, "{key}: {v}");
    }
    assert_eq!(u(&v, "hot_loop_cpu"), cpu as u64, "{v}");
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(on_disk["frames_counted"], 12);
    let svg = std::fs::read_to_string(out.join("report.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("bev.conv1"));
    let png = std::fs::read(out.join("report.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}
