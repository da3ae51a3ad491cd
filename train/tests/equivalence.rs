//! Training forward pass == runtime engine: for every spiking variant, a model trained for a few
//! gradient steps on real simulator frames (tiny preset), exported, and run by the event-driven
//! engine gives the same greedy actions, on the sensors' exact frames,, Q-values within 1e-4 and the same spikes in at least 99.9%
//! of (layer, neuron, step) slots as the training network on the same frames.

use spikedrive_engine::{Engine, FrameInput};
use spikedrive_highway::{Action, Env};
use spikedrive_model::{Provenance, Variant};
use spikedrive_train::config::{TrainConfig, resolve_preset};
use spikedrive_train::dqn::{Dqn, frames, images};
use spikedrive_train::export::{initial_model, to_model};
use spikedrive_train::nets::{NetSpec, Trace};
use spikedrive_train::observe::Observer;
use spikedrive_train::replay::{Batch, Replay};
use spikedrive_train::rng::Rng;
use spikedrive_train::run::env_config;
use tch::{Device, Kind, Tensor};

const FRAMES: usize = 12;

/// Frames of a random drive: (bev bytes, exact pseudo-image, quantised pseudo-image) per frame.
fn drive(
    observer: &mut Observer,
    env: &mut Env,
    rng: &mut Rng,
    n: usize,
) -> Vec<(Vec<u8>, Vec<f32>, Vec<u8>)> {
    env.reset(Some(3));
    let mut out = vec![];
    while out.len() < n {
        let (mut b, mut p) = (
            vec![0; observer.bev_len()],
            vec![0.0; observer.pseudo_len()],
        );
        let mut q = vec![0; observer.pseudo_len()];
        observer
            .observe_quantised(env, &mut b, &mut p, &mut q)
            .unwrap();
        out.push((b, p, q));
        let o = env.step(Action::ALL[rng.below(5) as usize]);
        if o.terminated || o.truncated {
            env.reset(Some(rng.next_u64() % 1000));
        }
    }
    out
}

/// The training trace of one layer in the engine's neuron order, `[T, neurons]`.
fn engine_order(name: &str, t: &Tensor) -> Tensor {
    let t = t.select(1, 0);
    let steps = t.size()[0];
    let ordered = match t.dim() {
        4 => t.permute([0, 2, 3, 1]), // [T, C, X, Y] -> [T, X, Y, C]
        5 if name == "attn.score" => t.permute([0, 2, 1, 3]), // [T, H, Q, K] -> [T, Q, H, K]
        _ => t,
    };
    ordered.reshape([steps, -1])
}

/// (matching, nonzero, total) spike slots between the training trace and the engine trace.
fn compare_spikes(engine: &Engine, names: &[String], trace: &Trace) -> (usize, usize, usize) {
    let et = engine.trace().expect("tracing is on");
    let (mut same, mut active, mut total) = (0, 0, 0);
    for (name, t) in trace {
        let layer = names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("engine has no layer {name}"));
        let ours = Vec::<f32>::try_from(engine_order(name, t).flatten(0, -1)).unwrap();
        let per_step = ours.len() / et.steps[layer].len();
        let mut theirs = vec![0f32; ours.len()];
        for (step, events) in et.steps[layer].iter().enumerate() {
            for &(i, v) in events {
                theirs[step * per_step + i as usize] = v;
            }
        }
        same += ours.iter().zip(&theirs).filter(|(a, b)| a == b).count();
        active += ours.iter().filter(|&&a| a != 0.0).count();
        total += ours.len();
    }
    (same, active, total)
}

fn check_variant(variant: Variant) -> f64 {
    let preset = resolve_preset(
        "tiny",
        &["policy_frequency=1".into(), "sensors.bev.scaling=1".into()],
    )
    .unwrap();
    let hp = TrainConfig {
        batch: 8,
        lr: 1e-3,
        ..TrainConfig::default()
    };
    let init = initial_model(variant, &preset, 11, hp.init_gain).unwrap();
    let spec = NetSpec::new(&preset, variant);
    let mut dqn = Dqn::new(spec.clone(), &init, Device::Cpu, &hp).unwrap();
    let mut observer = Observer::new(&preset.sensors).unwrap();
    let mut env = Env::new(env_config(&preset).unwrap()).unwrap();
    let mut rng = Rng::new(5);

    let history = drive(&mut observer, &mut env, &mut rng, 30);
    let mut replay = Replay::new(64, observer.bev_len(), observer.pseudo_len());
    replay.push_start(&history[0].0, &history[0].2).unwrap();
    for (b, _, p) in &history[1..] {
        replay
            .push_step(rng.below(5) as u8, rng.uniform() as f32, false, b, p)
            .unwrap();
    }
    let mut batch = Batch::default();
    for _ in 0..3 {
        replay.sample(&mut rng, hp.batch, &mut batch).unwrap();
        let seeds: Vec<u64> = (0..2 * hp.batch).map(|_| rng.next_u64()).collect();
        assert!(dqn.train_step(&batch, &seeds).is_finite());
    }
    let model = to_model(&dqn.online_vs, variant, &preset, Provenance::new()).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    engine.set_trace(true);
    let mut names = vec![];
    let (mut same, mut active, mut total) = (0, 0, 0);
    for (i, (b, pseudo, _)) in drive(&mut observer, &mut env, &mut rng, FRAMES)
        .iter()
        .enumerate()
    {
        let seed = 1000 + i as u64;
        let inf = engine
            .infer(&FrameInput {
                bev: b,
                pseudo,
                seed,
            })
            .unwrap()
            .clone();
        if names.is_empty() {
            names = inf.layers.iter().map(|l| l.name.clone()).collect();
        }
        let x1 = frames(b, 1, spec.bev_input, Device::Cpu);
        let x2 = images(pseudo, 1, spec.lidar_input, Device::Cpu);
        let (q, trace) = tch::no_grad(|| dqn.online.forward_trace(&x1, &x2, &[seed])).unwrap();
        let q = Vec::<f32>::try_from(q.to_kind(Kind::Float).flatten(0, -1)).unwrap();
        for (a, e) in q.iter().zip(&inf.q) {
            assert!(
                (a - e).abs() <= 1e-4,
                "{variant:?} frame {i}: training Q {q:?} vs runtime {:?}",
                inf.q
            );
        }
        let greedy = q
            .iter()
            .enumerate()
            .fold(0, |best, (j, v)| if *v > q[best] { j } else { best });
        assert_eq!(greedy, inf.action, "{variant:?} frame {i}: greedy action");
        let (s, a, t) = compare_spikes(&engine, &names, &trace);
        same += s;
        active += a;
        total += t;
    }
    let agreement = same as f64 / total as f64;
    let rate = active as f64 / total as f64;
    println!(
        "{variant:?}: spikes agree in {same} of {total} slots ({:.5}%), firing rate {:.2}%",
        100.0 * agreement,
        100.0 * rate
    );
    // A silent network would agree trivially.
    assert!(
        rate > 0.01,
        "{variant:?}: firing rate {rate} too low for a meaningful comparison"
    );
    assert!(
        agreement >= 0.999,
        "{variant:?}: spike agreement {agreement}"
    );
    agreement
}

#[test]
fn fuzzy_matches_the_runtime() {
    check_variant(Variant::Fuzzy);
}

#[test]
fn fuzzy_nodec_matches_the_runtime() {
    check_variant(Variant::FuzzyNodec);
}

#[test]
fn gauss_matches_the_runtime() {
    check_variant(Variant::Gauss);
}

#[test]
fn rate_matches_the_runtime() {
    check_variant(Variant::Rate);
}

#[test]
fn analog_in_matches_the_runtime() {
    check_variant(Variant::AnalogIn);
}
