//! The `tiny` preset trains at its own 10 Hz policy frequency (no override): the run's simulator
//! follows the scene's frequency rule (20 Hz simulation, two sub-steps per decision), and the exported
//! model records 10 Hz, so the runtime drives it as it was trained.

use std::fs;

use serde_json::Value;
use spikedrive_model::{Model, Variant};
use spikedrive_train::config::resolve_preset;
use spikedrive_train::run::{self, Device, RunOptions, RunSpec, env_config};

#[test]
fn tiny_preset_trains_at_its_own_policy_frequency() {
    let overrides: Vec<String> = [
        "train.steps=60",
        "train.learning_starts=20",
        "train.batch=4",
        "train.replay=60",
        "train.target_update=20",
        "train.epsilon_steps=40",
        "train.eval_every=60",
        "train.eval_episodes=1",
    ]
    .map(String::from)
    .to_vec();
    let preset = resolve_preset("tiny", &overrides).unwrap();
    assert_eq!(
        preset.policy_frequency, 10.0,
        "the tiny preset decides at 10 Hz"
    );
    let config = env_config(&preset).unwrap();
    assert_eq!(
        (config.simulation_frequency, config.policy_frequency),
        (20, 10)
    );

    let dir = std::env::temp_dir().join(format!("spikedrive-own-frequency-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    let spec = RunSpec::new(Variant::Fuzzy, 1, &preset, "test".into());
    let opts = RunOptions {
        device: Device::Cpu,
        progress: false,
        stop_after: None,
        handle_signals: false,
        threads: None,
    };
    let summary = run::start(&dir, spec, &opts).unwrap();
    assert_eq!(summary.steps, 60);
    let model = Model::load(&dir.join("last")).unwrap();
    assert_eq!(model.manifest().policy_frequency, 10.0);
    let row: Value = serde_json::from_str(
        fs::read_to_string(dir.join("eval.jsonl"))
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    // A 40 s highway-v0 episode at 10 Hz lasts up to 400 decisions (40 at highway-v0's own 1 Hz).
    let length = row["mean_length"].as_f64().unwrap();
    assert!((1.0..=400.0).contains(&length), "{row}");
    fs::remove_dir_all(&dir).unwrap();
}
