//! The shipped default model (models/default) through both implementations: loaded into the training
//! network and into the runtime engine, driven greedily by the engine on test seeds, the two give
//! the same Q-values (within 1e-4) on every frame of the closed-loop episodes, and the training
//! crate's evaluation (batched, lockstep) reproduces the engine-driven returns exactly. Unlike
//! `equivalence.rs` (a few Adam steps at the tiny preset), this covers trained weights at the
//! model's full size along the frames a real evaluation visits: what `spikedrive train` reports is
//! what `spikedrive eval` (the runtime) measures.

use std::path::Path;

use spikedrive_engine::{Engine, FrameInput};
use spikedrive_highway::{Action, Env};
use spikedrive_model::Model;
use spikedrive_train::config::TrainConfig;
use spikedrive_train::dqn::Dqn;
use spikedrive_train::eval::evaluate;
use spikedrive_train::import::preset_of;
use spikedrive_train::nets::NetSpec;
use spikedrive_train::observe::Observer;
use spikedrive_train::run::env_config;
use tch::{Device, Kind};

/// Test seeds driven (the first of the evaluation's 0..19).
const SEEDS: std::ops::Range<u64> = 0..3;

#[test]
fn shipped_model_agrees_with_the_training_network_along_greedy_episodes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default");
    let model = Model::load(&dir).expect("models/default loads");
    let preset = preset_of(&model);
    let spec = NetSpec::new(&preset, model.variant());
    let dqn = Dqn::new(spec, &model, Device::Cpu, &TrainConfig::default()).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let mut observer = Observer::new(&preset.sensors).unwrap();
    let (mut bev, mut pseudo) = (
        vec![0; observer.bev_len()],
        vec![0.0; observer.pseudo_len()],
    );
    let mut worst = 0f32;
    let mut returns = vec![];
    for seed in SEEDS {
        let mut env = Env::new(env_config(&preset).unwrap()).unwrap();
        env.reset(Some(seed));
        let mut ret = 0.0;
        for step in 0.. {
            observer.observe(&env, &mut bev, &mut pseudo).unwrap();
            let frame_seed = seed * 1000 + step as u64;
            let inf = engine
                .infer(&FrameInput {
                    bev: &bev,
                    pseudo: &pseudo,
                    seed: frame_seed,
                })
                .unwrap();
            let q = dqn.q_values(&bev, &pseudo, &[frame_seed]);
            let q = Vec::<f32>::try_from(q.to_kind(Kind::Float).flatten(0, -1)).unwrap();
            for (a, e) in q.iter().zip(&inf.q) {
                worst = worst.max((a - e).abs());
                assert!(
                    (a - e).abs() <= 1e-4,
                    "seed {seed} step {step}: training Q {q:?} vs runtime {:?}",
                    inf.q
                );
            }
            let out = env.step(Action::ALL[inf.action]);
            ret += out.reward;
            if out.terminated || out.truncated {
                break;
            }
        }
        returns.push(ret);
    }
    eprintln!("largest |Q_train - Q_runtime| along the episodes: {worst:.2e}; returns {returns:?}");
    let trained = evaluate(
        &dqn,
        &env_config(&preset).unwrap(),
        &mut observer,
        SEEDS.start,
        SEEDS.end - SEEDS.start,
    )
    .unwrap();
    assert_eq!(
        trained.returns, returns,
        "training-time evaluation vs engine-driven episodes"
    );
}
