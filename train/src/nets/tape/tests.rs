//! The tape against the graph formulation (every spiking network's loss and gradients in f64) and
//! the per-op forward's Q-values; a file of its own: it builds whole networks from `nets`, which
//! uses the tape.

use std::collections::BTreeMap;

use spikedrive_model::{Preset, Variant};
use tch::{Device, Kind, nn};

use super::*;
use crate::export::{initial_model, load_into};
use crate::nets::{NetSpec, QNet};
use crate::rng::Rng;

/// Frames of `n` images `[n, C, X, Y]` in [0, 1] (BEV-like multiples of 1/255), f64: random, or,
/// as in the sensors' frames, with most pixels (here 70 %) of one value, `background`.
fn frames(rng: &mut Rng, n: i64, shape: [i64; 3], background: Option<u64>) -> Tensor {
    let len = (n * shape.iter().product::<i64>()) as usize;
    let mut pixel = || match background {
        Some(v) if rng.uniform() < 0.7 => v,
        _ => rng.below(256),
    };
    let v: Vec<f64> = (0..len).map(|_| pixel() as f64 / 255.0).collect();
    Tensor::from_slice(&v).reshape([n, shape[0], shape[1], shape[2]])
}

/// Every spiking variant.
fn spiking_variants() -> impl Iterator<Item = Variant> {
    Variant::ALL.into_iter().filter(|v| v.is_spiking())
}

/// The `tiny` network of `variant` in f64 with `init-model` weights of `seed` (gain 6).
fn tiny_net(variant: Variant, seed: u64) -> (nn::VarStore, QNet) {
    let preset = Preset::by_name("tiny").unwrap();
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = QNet::new(&vs.root(), NetSpec::new(&preset, variant));
    let init = initial_model(variant, &preset, seed, Some(6.0)).unwrap();
    load_into(&mut vs, &init).unwrap();
    vs.double();
    (vs, net)
}

/// Four BEV frames and four pseudo-images for `spec`; `background`: whether most pixels share a
/// value (the road's grey, the pseudo-image's free cells).
fn tiny_frames(rng: &mut Rng, spec: &NetSpec, background: bool) -> (Tensor, Tensor) {
    (
        frames(rng, 4, spec.bev_input, background.then_some(100)),
        frames(rng, 4, spec.lidar_input, background.then_some(0)),
    )
}

/// The loss `sum(Q * w)` of one pass in f64 over four random frames of the `tiny` network of
/// `variant`, and every parameter's gradient by name, through the graph or the tape; `background`:
/// whether most pixels share a value (the road's grey, the pseudo-image's free cells).
fn loss_and_gradients(
    variant: Variant,
    taped: bool,
    background: bool,
) -> (f64, BTreeMap<String, Tensor>) {
    let (vs, net) = tiny_net(variant, 7);
    let spec = net.spec();
    let mut rng = Rng::new(11);
    let (bev, pseudo) = tiny_frames(&mut rng, spec, background);
    let w: Vec<f64> = (0..4 * spec.actions).map(|_| rng.uniform() - 0.5).collect();
    let w = Tensor::from_slice(&w).reshape([4, spec.actions]);
    let seeds = [1, 2, 3, 4];
    let tape = Tape::new();
    let q = match taped {
        true => net.forward_taped(&bev, &pseudo, &seeds, &tape),
        false => net.forward(&bev, &pseudo, &seeds),
    };
    let loss = (q * w).sum(Kind::Double);
    match taped {
        true => tape.backward(&loss),
        false => loss.backward(),
    }
    let grads = vs.variables().into_iter().map(|(n, t)| (n, t.grad()));
    (loss.double_value(&[]), grads.collect())
}

#[test]
fn the_tape_gives_the_graph_gradients_through_every_spiking_network() {
    for variant in spiking_variants() {
        for background in [false, true] {
            check_tape(variant, background);
        }
    }
}

/// The tape's loss and gradients against the graph's for `variant` (see [`loss_and_gradients`]).
fn check_tape(variant: Variant, background: bool) {
    let (loss, want) = loss_and_gradients(variant, false, background);
    let (taped_loss, got) = loss_and_gradients(variant, true, background);
    assert_eq!(loss, taped_loss, "{variant:?}: the same forward pass");
    let mut active = 0;
    for (name, w) in &want {
        let g = &got[name];
        assert!(
            g.defined() == w.defined(),
            "{variant:?} {name}: gradient presence"
        );
        if !w.defined() {
            continue;
        }
        let scale = w.abs().max().double_value(&[]);
        let err = (g - w).abs().max().double_value(&[]);
        assert!(
            err <= 1e-10 * scale.max(1e-3),
            "{variant:?} {name}: max error {err} of {scale}"
        );
        active += usize::from(scale > 0.0);
    }
    // Every layer learns: only a silent layer's weights may get no gradient.
    assert!(
        active * 10 >= want.len() * 9,
        "{variant:?}: {active} of {} gradients nonzero",
        want.len()
    );
    if variant.encoder().has_membership() {
        for trunk in ["bev", "lidar"] {
            let g = &got[&format!("enc.{trunk}.mf")];
            let mf = g.abs().max().double_value(&[]);
            assert!(
                mf > 0.0,
                "{variant:?}: the {trunk} membership functions learn"
            );
        }
    }
}

#[test]
fn the_per_op_forward_gives_the_same_q_values() {
    for variant in spiking_variants() {
        let (_vs, net) = tiny_net(variant, 3);
        let mut rng = Rng::new(5);
        let (bev, pseudo) = tiny_frames(&mut rng, net.spec(), true);
        let seeds = [7, 8, 9, 10];
        let (q, per_op) = tch::no_grad(|| {
            (
                net.forward(&bev, &pseudo, &seeds),
                net.forward_per_op(&bev, &pseudo, &seeds),
            )
        });
        let err = (&q - &per_op).abs().max().double_value(&[]);
        assert!(
            err < 1e-9,
            "{variant:?}: the per-op forward differs by {err}"
        );
    }
}
