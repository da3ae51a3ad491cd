//! End-to-end smoke test of a training run on the tiny preset: train a few hundred steps with
//! checkpoints, stop part-way (after a step count, and by SIGTERM and SIGUSR1 sent to a training
//! process), resume, finish; the resumed runs' evaluations equal an uninterrupted run's; the exported
//! models load in the runtime, which drives an episode with them.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use spikedrive_engine::{Engine, FrameInput};
use spikedrive_highway::{Action, Env};
use spikedrive_model::{Model, Variant};
use spikedrive_train::config::resolve_preset;
use spikedrive_train::observe::Observer;
use spikedrive_train::run::{self, Device, RunOptions, RunSpec, RunState, RunStatus, env_config};

/// Set in a copy of this test binary that trains one run with signal handling (see [`signalled`]).
const CHILD_RUN: &str = "SPIKEDRIVE_SMOKE_CHILD_RUN";
/// Exit status of that copy when a signal stopped its run.
const CHILD_INTERRUPTED: i32 = 75;

const STEPS: u64 = 300;

fn spec() -> RunSpec {
    let overrides: Vec<String> = [
        "policy_frequency=1",
        "sensors.bev.scaling=1",
        "train.steps=300",
        "train.learning_starts=50",
        "train.batch=8",
        "train.replay=200",
        "train.target_update=40",
        "train.epsilon_steps=200",
        "train.eval_every=100",
        "train.eval_episodes=2",
        "train.heldout_episodes=3",
    ]
    .map(String::from)
    .to_vec();
    let preset = resolve_preset("tiny", &overrides).unwrap();
    RunSpec::new(Variant::Fuzzy, 4, &preset, "test".into())
}

fn opts(stop_after: Option<u64>) -> RunOptions {
    RunOptions {
        device: Device::Cpu,
        progress: false,
        stop_after,
        handle_signals: false,
        threads: None,
    }
}

/// Rows of a JSONL metrics file.
fn rows(dir: &Path, name: &str) -> Vec<Value> {
    fs::read_to_string(dir.join(name))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The copy's work: trains a new run into the folder named by [`CHILD_RUN`], stopping on a signal.
fn child(dir: &Path) -> ! {
    let opts = RunOptions {
        handle_signals: true,
        ..opts(None)
    };
    let summary = run::start(dir, spec(), &opts).unwrap();
    std::process::exit(if summary.interrupted {
        CHILD_INTERRUPTED
    } else {
        0
    })
}

fn status(dir: &Path) -> Option<RunStatus> {
    serde_json::from_slice(&fs::read(dir.join("status.json")).ok()?).ok()
}

/// Trains a run into `dir` in a copy of this test binary and sends it `signal` once the run's first
/// checkpoint (step 100 of 300) is written; the copy must checkpoint and exit within seconds.
fn signalled(dir: &Path, signal: libc::c_int) {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "train_checkpoint_resume_export_and_drive",
            "--nocapture",
        ])
        .env(CHILD_RUN, dir)
        .spawn()
        .unwrap();
    let start = Instant::now();
    while status(dir).is_none_or(|s| s.step < 100) {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint at step 100"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the training copy ended early"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: sending a signal to a child process this test started and has not reaped.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, signal) }, 0);
    let sent = Instant::now();
    let code = child.wait().unwrap().code();
    assert!(
        sent.elapsed() < Duration::from_secs(10),
        "exit took {:?}",
        sent.elapsed()
    );
    assert_eq!(
        code,
        Some(CHILD_INTERRUPTED),
        "signal {signal}: the run was not interrupted"
    );
    let s = status(dir).unwrap();
    assert_eq!(s.state, RunState::Interrupted);
    assert!((100..STEPS).contains(&s.step), "stopped at {}", s.step);
}

/// Evaluation rows without the wall-clock throughput fields.
fn evals(dir: &Path) -> Vec<Value> {
    fs::read_to_string(dir.join("eval.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            o.remove("env_steps_per_s");
            o.remove("grad_steps_per_s");
            v
        })
        .collect()
}

#[test]
fn train_checkpoint_resume_export_and_drive() {
    if let Some(dir) = std::env::var_os(CHILD_RUN) {
        child(&PathBuf::from(dir));
    }
    let tmp = std::env::temp_dir().join(format!("spikedrive-smoke-{}", std::process::id()));
    let (whole, split) = (tmp.join("whole"), tmp.join("split"));
    let _ = fs::remove_dir_all(&tmp);

    let full = run::start(&whole, spec(), &opts(None)).unwrap();
    assert_eq!(full.steps, STEPS);
    assert!(full.gradient_steps > 200);

    // Interrupted after 150 steps (between the checkpoints at 100 and 200), then resumed.
    let part = run::start(&split, spec(), &opts(Some(150))).unwrap();
    assert_eq!(part.steps, 150);
    assert!(
        run::start(&split, spec(), &opts(None)).is_err(),
        "a second start must refuse the folder"
    );
    let rest = run::resume(&split, &[], &opts(None)).unwrap();
    assert_eq!(
        (rest.steps, rest.gradient_steps, rest.episodes),
        (full.steps, full.gradient_steps, full.episodes)
    );
    assert_eq!(
        evals(&split),
        evals(&whole),
        "resumed run must continue exactly"
    );
    assert_eq!(evals(&whole).len(), 3);
    let heldout = rows(&whole, "heldout.jsonl");
    assert_eq!(
        rows(&split, "heldout.jsonl"),
        heldout,
        "resumed run's held-out rows must continue exactly"
    );
    check_heldout(&heldout, &evals(&whole));
    // Stopped by the signals a batch system sends (preemption, the warning before the time limit).
    for (name, signal) in [("sigterm", libc::SIGTERM), ("sigusr1", libc::SIGUSR1)] {
        let dir = tmp.join(name);
        signalled(&dir, signal);
        let rest = run::resume(&dir, &[], &opts(None)).unwrap();
        assert!(!rest.interrupted);
        assert_eq!(
            evals(&dir),
            evals(&whole),
            "{name}: resumed run must continue exactly"
        );
        assert_eq!(status(&dir).unwrap().state, RunState::Finished);
    }
    let csv = fs::read_to_string(split.join("eval.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        4,
        "header + one row per evaluation:\n{csv}"
    );
    // The learning curve, as SVG and PNG.
    let svg = fs::read_to_string(split.join("curve.svg")).unwrap();
    assert!(svg.contains("always IDLE"), "{svg}");
    assert_eq!(&fs::read(split.join("curve.png")).unwrap()[1..4], b"PNG");

    assert!(
        csv.lines().skip(1).all(|l| l.split(',').count() == 12),
        "held-out columns in every row:\n{csv}"
    );

    for name in ["last", "best"] {
        let model = Model::load(&split.join(name)).unwrap();
        let prov = &model.manifest().provenance;
        assert_eq!(prov["variant"], "fuzzy");
        assert!(prov["evaluation"]["mean_return"].is_f64());
    }
    let model = Model::load(&split.join("last")).unwrap();
    assert_eq!(model.manifest().provenance["steps"], STEPS);

    // The runtime drives an episode with the exported model.
    let preset = run::run_preset(&spec()).unwrap();
    let mut observer = Observer::new(&preset.sensors).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let mut env = Env::new(env_config(&preset).unwrap()).unwrap();
    env.reset(Some(0));
    let (mut bev, mut pseudo) = (
        vec![0; observer.bev_len()],
        vec![0.0; observer.pseudo_len()],
    );
    let mut steps = 0;
    loop {
        observer.observe(&env, &mut bev, &mut pseudo).unwrap();
        let action = engine
            .infer(&FrameInput {
                bev: &bev,
                pseudo: &pseudo,
                seed: steps,
            })
            .unwrap()
            .action;
        let out = env.step(Action::ALL[action]);
        steps += 1;
        if out.terminated || out.truncated {
            break;
        }
    }
    assert!(steps >= 1);
    fs::remove_dir_all(&tmp).unwrap();
}

/// The numbers of a JSON array, read by `get`.
fn array<T>(v: &Value, get: fn(&Value) -> Option<T>) -> Vec<T> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| get(x).unwrap_or_else(|| panic!("unexpected element in {v}")))
        .collect()
}

/// One held-out row per evaluation at the same steps, on seeds 100, 101, 102, with consistent
/// per-episode arrays whose means are the evaluation row's held-out columns.
fn check_heldout(heldout: &[Value], evals: &[Value]) {
    assert_eq!(heldout.len(), evals.len());
    for (h, e) in heldout.iter().zip(evals) {
        assert_eq!(h["step"], e["step"]);
        assert_eq!(h["seeds"], serde_json::json!([100, 101, 102]));
        let lengths = array(&h["lengths"], Value::as_u64);
        let counts = h["action_counts"].as_array().unwrap();
        assert_eq!(counts.len(), 3);
        for (c, &len) in counts.iter().zip(&lengths) {
            let c = array(c, Value::as_u64);
            assert_eq!(c.len(), 5);
            assert_eq!(
                c.iter().sum::<u64>(),
                len,
                "action counts add up to the length"
            );
        }
        for key in ["returns", "speeds", "crashed"] {
            assert_eq!(h[key].as_array().unwrap().len(), 3, "{key}");
        }
        let mean = array(&h["returns"], Value::as_f64).iter().sum::<f64>() / 3.0;
        assert!((h["mean_return"].as_f64().unwrap() - mean).abs() < 1e-12);
        assert_eq!(e["heldout"]["mean_return"], h["mean_return"]);
        assert_eq!(e["heldout"]["crash_rate"], h["crash_rate"]);
    }
}
