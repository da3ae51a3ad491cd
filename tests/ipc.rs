//! End-to-end tests of the deployment with real processes: `spikedrive daemon` and `spikedrive publish`
//! talk over iceoryx2 while the test watches the decision channel as a third participant (and, for the
//! malformed-frame test, is the sender). Every test uses its own service prefix, so they run in parallel,
//! and every wait is bounded.

mod common;

use std::time::{Duration, Instant};

use common::{Scratch, TIMEOUT, finish, signal, streams, u};
use spikedrive_ipc::decision::DecisionStatus;
use spikedrive_ipc::frame::{SensorFrame, SensorGeometry};
use spikedrive_ipc::services;
use spikedrive_model::Model;

#[test]
fn hundred_frames_are_answered_once_in_order() {
    let s = Scratch::new("hundred");
    let model = s.model();
    let monitor = s.monitor();
    let daemon = s.daemon(&model, &["--frames", "100", "--realtime"]);
    let publisher = s.publisher(
        &model,
        &[
            "--frames",
            "100",
            "--rate",
            "50",
            "--lockstep",
            "--realtime=10",
        ],
    );
    let p = finish(publisher, "publisher");
    let d = finish(daemon, "daemon");
    monitor.until("100 decisions", |seen| seen.len() >= 100);
    let seen = monitor.stop().decisions;
    let ids: Vec<u64> = seen.iter().map(|d| d.frame_id).collect();
    assert_eq!(ids, (0..100).collect::<Vec<_>>());
    assert!(
        seen.iter()
            .all(|d| d.decoded_status() == Some(DecisionStatus::Ok))
    );
    assert_eq!(streams(&seen).len(), 1);
    assert_eq!(
        (
            u(&p, "frames"),
            u(&p, "decisions"),
            u(&p, "rejected"),
            u(&p, "skipped")
        ),
        (100, 100, 0, 0)
    );
    assert_eq!(
        (
            u(&d, "frames"),
            u(&d, "decisions"),
            u(&d, "rejected"),
            u(&d, "skipped")
        ),
        (100, 100, 0, 0)
    );
    assert_eq!(d["stopped_by"], "frame_limit");
    assert!(p["sops_per_frame"].as_f64().unwrap() > 0.0);
    assert_eq!(p["latency_us"]["count"], 100);
    for (v, priority) in [(&d, 50), (&p, 10)] {
        assert_realtime_reported(v, priority);
        let m = &v["memory"];
        assert!(m["after_warmup_kib"].as_u64().is_some_and(|k| k > 0), "{m}");
        assert_eq!(
            m["last_kib"], m["after_warmup_kib"],
            "one sample in 100 frames"
        );
        assert!(v["thread_usage"]["involuntary_switches"].is_u64(), "{v}");
        assert!(
            v["thread_usage"]["cpu_us"].as_u64().is_some_and(|c| c > 0),
            "{v}"
        );
    }
    let (cpu_us, serving_us) = (
        d["thread_usage"]["cpu_us"].as_f64().unwrap(),
        d["serving_us"].as_f64().unwrap(),
    );
    assert!(
        0.0 < cpu_us && cpu_us <= serving_us,
        "the serving thread's CPU time within its time serving: {cpu_us} of {serving_us} us"
    );
}

/// `--realtime` was either granted in full or its refusals say why.
fn assert_realtime_reported(summary: &serde_json::Value, priority: u64) {
    let r = &summary["realtime"];
    assert_eq!(r["priority"], priority, "{summary}");
    let granted = r["fifo"] == true && r["memory_locked"] == true;
    let reasons = r["refused"].as_array().unwrap();
    assert_eq!(granted, reasons.is_empty(), "{r}");
}

#[test]
fn out_of_range_realtime_priorities_are_refused_by_name() {
    for bad in ["--realtime=0", "--realtime=100", "--realtime=high"] {
        let out = common::bin().args(["daemon", bad]).output().unwrap();
        assert!(!out.status.success(), "{bad} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--realtime"), "{bad}: {err}");
    }
}

#[test]
fn a_cpu_outside_the_affinity_mask_is_refused_with_the_cpus_allowed() {
    let beyond = spikedrive_ipc::host::allowed_cpus()
        .unwrap()
        .last()
        .unwrap()
        + 1;
    for command in ["daemon", "drive", "report"] {
        let out = common::bin()
            .args([command, "--cpu", &beyond.to_string()])
            .output()
            .unwrap();
        assert!(
            !out.status.success(),
            "{command}: --cpu {beyond} was accepted"
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!(
                "--cpu: CPU {beyond} is not one this thread may run on (allowed: "
            )),
            "{command}: {err}"
        );
    }
}

/// The kinds of frames the malformed-frame test sends, in a fixed rotation.
#[derive(Clone, Copy, Debug)]
enum Kind {
    Good,
    BadMagic,
    BadVersion,
    OtherGeometry,
    NanLidar,
    InfPseudo,
}

#[test]
fn malformed_frames_are_rejected_and_counted_while_good_frames_flow() {
    let s = Scratch::new("malformed");
    let model = s.model();
    let geometry =
        SensorGeometry::of_model(&Model::load(&model).unwrap().manifest().sensors).unwrap();
    let monitor = s.monitor();
    let daemon = s.daemon(&model, &[]);
    let node = services::create_node("it-sender").unwrap();
    let frames = services::frame_sender(&node, &s.names()).unwrap();
    let start = Instant::now();
    while frames.subscribers() == 0 {
        assert!(start.elapsed() < TIMEOUT, "the daemon never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }
    use Kind::*;
    let rotation = [
        Good,
        BadMagic,
        Good,
        BadVersion,
        OtherGeometry,
        Good,
        NanLidar,
        InfPseudo,
        Good,
    ];
    let kinds: Vec<Kind> = rotation.iter().cycle().take(27).copied().collect();
    for (id, kind) in kinds.iter().enumerate() {
        let mut sample = frames.publisher.loan_uninit().unwrap();
        let frame = SensorFrame::zeroed_in_place(sample.payload_mut());
        frame.start(geometry);
        frame.header.stream_id = 77;
        frame.header.frame_id = id as u64;
        match kind {
            Good => {}
            BadMagic => frame.header.magic ^= 1,
            BadVersion => frame.header.version += 1,
            OtherGeometry => frame.header.geometry.lidar_cells += 1,
            NanLidar => frame.lidar[1][0] = f32::NAN,
            InfPseudo => frame.pseudo[0] = f32::INFINITY,
        }
        // SAFETY: zeroed_in_place initialised the whole payload.
        unsafe { sample.assume_init() }.send().unwrap();
        frames.notify().unwrap();
        monitor.until("the answer to the last frame", |seen| seen.len() > id);
    }
    signal(&daemon, "-TERM");
    let d = finish(daemon, "daemon");
    let seen = monitor.stop().decisions;
    let ids: Vec<u64> = seen.iter().map(|d| d.frame_id).collect();
    assert_eq!(ids, (0..kinds.len() as u64).collect::<Vec<_>>());
    for (kind, decision) in kinds.iter().zip(&seen) {
        let want = match kind {
            Good => (DecisionStatus::Ok, 0),
            BadMagic => (DecisionStatus::Rejected, 0),
            BadVersion => (DecisionStatus::Rejected, 1),
            OtherGeometry => (DecisionStatus::Rejected, 2),
            NanLidar | InfPseudo => (DecisionStatus::Rejected, 4),
        };
        assert_eq!(
            (decision.decoded_status(), decision.reject_reason),
            (Some(want.0), want.1),
            "{kind:?}"
        );
    }
    assert_eq!(
        (u(&d, "decisions"), u(&d, "rejected"), u(&d, "skipped")),
        (12, 15, 0)
    );
    let by_reason: Vec<(String, u64)> =
        serde_json::from_value(d["rejected_by_reason"].clone()).unwrap();
    let count = |name: &str| by_reason.iter().find(|(n, _)| n == name).unwrap().1;
    assert_eq!(
        [
            count("bad_magic"),
            count("bad_version"),
            count("geometry_mismatch"),
            count("non_finite")
        ],
        [3, 3, 3, 6]
    );
    assert_eq!(d["stopped_by"], "signal");
}

#[test]
fn daemon_recovers_when_the_publisher_is_killed_and_restarted() {
    let s = Scratch::new("pubkill");
    let model = s.model();
    let monitor = s.monitor();
    let daemon = s.daemon(&model, &[]);
    let mut first = s.publisher(&model, &["--rate", "40"]);
    monitor.until("10 decisions from the first publisher", |seen| {
        seen.len() >= 10
    });
    first.kill().unwrap(); // SIGKILL: no cleanup at all
    first.wait().unwrap();
    let second = s.publisher(&model, &["--rate", "40", "--frames", "30", "--lockstep"]);
    let p = finish(second, "restarted publisher");
    assert_eq!(
        (u(&p, "frames"), u(&p, "decisions"), u(&p, "rejected")),
        (30, 30, 0)
    );
    signal(&daemon, "-INT");
    let d = finish(daemon, "daemon");
    let seen = monitor.stop().decisions;
    let streams = streams(&seen);
    assert_eq!(streams.len(), 2, "one stream per publisher run");
    let restarted: Vec<u64> = seen
        .iter()
        .filter(|d| d.stream_id == streams[1])
        .map(|d| d.frame_id)
        .collect();
    assert_eq!(restarted, (0..30).collect::<Vec<_>>());
    assert_eq!(u(&d, "streams"), 2);
    assert!(u(&d, "decisions") >= 40);
    assert_eq!(d["stopped_by"], "signal");
}

#[test]
fn publisher_keeps_driving_across_a_daemon_restart() {
    let s = Scratch::new("daemonkill");
    let model = s.model();
    let monitor = s.monitor();
    let mut first = s.daemon(&model, &[]);
    let publisher = s.publisher(&model, &["--rate", "40", "--frames", "200"]);
    monitor.until("20 decisions from the first daemon", |seen| {
        seen.len() >= 20
    });
    first.kill().unwrap();
    first.wait().unwrap();
    let before = monitor
        .decisions()
        .iter()
        .map(|d| d.frame_id)
        .max()
        .unwrap();
    let second = s.daemon(&model, &[]);
    let p = finish(publisher, "publisher");
    monitor.until("the last frame's decision", |seen| {
        seen.iter().any(|d| d.frame_id == 199)
    });
    signal(&second, "-TERM");
    let d = finish(second, "restarted daemon");
    let seen = monitor.stop().decisions;
    assert!(
        u(&d, "decisions") > 0,
        "the restarted daemon answered nothing: {d}"
    );
    assert!(
        seen.iter().any(|d| d.frame_id > before + 1),
        "no decision after the restart"
    );
    assert!(
        seen.iter().any(|d| d.frame_id == 199),
        "the last frame was not answered"
    );
    assert_eq!(streams(&seen).len(), 1, "the publisher kept its stream");
    assert_eq!(u(&p, "frames"), 200);
    assert!(u(&p, "decisions") >= 20 + u(&d, "decisions") - 1);
}

#[test]
fn recorded_drive_replays_to_identical_decisions() {
    let s = Scratch::new("replay");
    let model = s.model();
    let monitor = s.monitor();
    let daemon = s.daemon(&model, &[]);
    let rec = s.dir.join("drive.rec");
    let rec_arg = rec.to_str().unwrap();
    let lockstep = ["--rate", "50", "--lockstep"];
    let recording = s.publisher(
        &model,
        &[&lockstep[..], &["--frames", "25", "--record", rec_arg]].concat(),
    );
    let p1 = finish(recording, "recording publisher");
    assert_eq!((u(&p1, "frames"), u(&p1, "recorded")), (25, 25));
    let replay = s.publisher_raw(&model, &[&lockstep[..], &["--replay", rec_arg]].concat());
    let p2 = finish(replay, "replaying publisher");
    assert_eq!(
        (u(&p2, "frames"), u(&p2, "decisions"), u(&p2, "episodes")),
        (25, 25, 0)
    );
    monitor.until("50 decisions", |seen| seen.len() >= 50);
    signal(&daemon, "-TERM");
    finish(daemon, "daemon");
    let seen = monitor.stop().decisions;
    let streams = streams(&seen);
    assert_eq!(streams.len(), 2);
    let of = |stream| -> Vec<(u64, u32, [f32; 5])> {
        seen.iter()
            .filter(|d| d.stream_id == stream)
            .map(|d| (d.frame_id, d.action, d.q))
            .collect()
    };
    // Same frames and the same frame ids (the rate encoder's seeds): the same decisions, bit for bit.
    assert_eq!(of(streams[0]), of(streams[1]));
}
