//! End-to-end smoke test of a training run on the tiny preset: train a few hundred steps with
//! checkpoints, stop part-way, resume, finish; the resumed run's evaluations equal an uninterrupted
//! run's; the exported models load in the runtime, which drives an episode with them.

use std::fs;
use std::path::Path;

use serde_json::Value;
use spikedrive_engine::{Engine, FrameInput};
use spikedrive_highway::{Action, Env};
use spikedrive_model::{Model, Variant};
use spikedrive_train::config::resolve_preset;
use spikedrive_train::observe::Observer;
use spikedrive_train::run::{self, Device, RunOptions, RunSpec, env_config};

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
