//! The Python bridge against the real HighwayEnv: `tools/highway_bridge.py` runs `highway-v0` from PyPI,
//! publishes its observations as spikedrive frames through iceoryx2's Python bindings and steers with
//! the decisions of a real `spikedrive daemon`, for one short episode. Needs the interpreter from
//! `scripts/setup-python.sh` in SPIKEDRIVE_PYTHON (scripts/test.sh sets it); without it the test says
//! loudly that it is skipped, and fails in CI (where CI is set).

mod common;

use std::process::{Command, Stdio};

use common::{Scratch, finish, signal, u};

#[test]
fn real_highway_env_episode_is_answered_frame_by_frame() {
    let Some(python) = std::env::var_os("SPIKEDRIVE_PYTHON") else {
        assert!(
            std::env::var_os("CI").is_none(),
            "SPIKEDRIVE_PYTHON must be set in CI (scripts/test.sh)"
        );
        eprintln!(
            "\n*** SKIPPED real_highway_env_episode_is_answered_frame_by_frame: SPIKEDRIVE_PYTHON is not set \
             (run scripts/test.sh, or export SPIKEDRIVE_PYTHON=$(scripts/setup-python.sh)) ***\n"
        );
        return;
    };
    let s = Scratch::new("bridge");
    let model = s.model();
    let daemon = s.daemon(&model, &[]);
    let bridge = Command::new(python)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tools/highway_bridge.py"
        ))
        .arg("--model")
        .arg(&model)
        .args([
            "--service-prefix",
            &s.prefix,
            "--duration",
            "3",
            "--seed",
            "0",
        ])
        .env("IOX2_LOG_LEVEL", "Error")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start the Python interpreter in SPIKEDRIVE_PYTHON");
    let b = finish(bridge, "highway bridge");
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
    assert_eq!(b["episode_done"], true, "{b}");
    assert_eq!(
        (u(&d, "decisions"), u(&d, "rejected"), u(&d, "skipped")),
        (frames, 0, 0),
        "{d}"
    );
}
