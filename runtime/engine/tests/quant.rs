//! The integer engine of quantized models against the integer dense oracle (`quant_dense/`):
//! identical spikes at every layer and step, identical integer head outputs and Q-values, on
//! random models at 4, 6 and 8 bits with both scale granularities and random frames (property
//! tests), on the shipped model, and with a general tau_m; op counts by the f32 engine's
//! definitions and its layers, names and dense costs; the portable build equal to the one with
//! this CPU's vector instructions.

mod quant_dense;
mod trace_steps;

use proptest::prelude::*;
use spikedrive_engine::{Engine, FrameInput, Inference, Trace};
use spikedrive_model::{Granularity, Model, Preset, Variant};

/// The `tiny` preset with the attention scale, time steps and tau_m under test.
fn preset(scale: f64, steps: usize, tau_m: f64) -> Preset {
    let mut p = Preset::by_name("tiny").unwrap();
    p.spiking.attention_scale = scale;
    p.spiking.time_steps = steps;
    p.spiking.tau_m = tau_m;
    p
}

/// A pixel hash: value `i` of frame `seed`, uniform in 0..1000, or 0 with probability `zeros`%.
fn draw(seed: u64, i: usize, zeros: u64) -> u64 {
    let mut z = seed ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 32)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z ^= z >> 29;
    if z % 100 < zeros { 0 } else { (z >> 8) % 1000 }
}

/// A frame of the engine's input sizes.
fn frame(engine: &Engine, seed: u64, zeros: u64) -> (Vec<u8>, Vec<f32>) {
    let (nb, np) = engine.input_lens();
    let bev = (0..nb)
        .map(|i| (draw(seed, i, zeros) % 256) as u8)
        .collect();
    let pseudo = (0..np)
        .map(|i| draw(seed ^ 1, i, zeros) as f32 / 999.0)
        .collect();
    (bev, pseudo)
}

fn traced(model: &Model, bev: &[u8], pseudo: &[f32]) -> (Inference, Trace) {
    let fast = traced_on(Engine::new(model).unwrap(), bev, pseudo);
    let portable = traced_on(Engine::new_portable(model).unwrap(), bev, pseudo);
    assert!(fast == portable, "the portable engine differs");
    fast
}

/// The second of two runs of the frame: the first leaves state behind (membranes, the attention
/// kernel it chooses for the next frame) that the second must not depend on.
fn traced_on(mut engine: Engine, bev: &[u8], pseudo: &[f32]) -> (Inference, Trace) {
    let input = FrameInput {
        bev,
        pseudo,
        seed: 0,
    };
    let first = engine.infer(&input).unwrap().clone();
    engine.set_trace(true);
    let inference = engine.infer(&input).unwrap().clone();
    assert_eq!(
        first, inference,
        "a frame's result depends on the frame before"
    );
    (inference, engine.trace().unwrap().clone())
}

/// Engine and oracle on one frame: every layer's spikes at every step, lambda and Q bit for bit,
/// and the linear layers' counts. Returns the engine's result.
fn check_against_oracle(
    model: &Model,
    bev: &[u8],
    pseudo: &[f32],
) -> Result<Inference, TestCaseError> {
    let (inf, trace) = traced(model, bev, pseudo);
    let want = quant_dense::QuantDense::new(model).run(bev, pseudo);
    for (name, steps) in &want.spikes {
        let index = inf
            .layers
            .iter()
            .position(|l| &l.name == name)
            .unwrap_or_else(|| panic!("engine has no layer {name}"));
        for (t, expected) in steps.iter().enumerate() {
            let got = trace_steps::dense_step(&trace, index, t, expected.len());
            prop_assert!(got == *expected, "layer {} step {} differs", name, t);
        }
        let spikes: f32 = steps.iter().flatten().map(|v| v.abs()).sum();
        prop_assert_eq!(
            inf.layers[index].counts.spikes,
            spikes as u64,
            "{} spikes",
            name
        );
    }
    prop_assert_eq!(&trace.head_output, &want.lambda);
    let bits = |q: &[f32]| q.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    prop_assert_eq!(bits(&inf.q), bits(&want.q));
    check_counts(&inf, model)?;
    Ok(inf)
}

/// Linear layers touch out_features per input event and receive exactly their producer's spikes.
fn check_counts(inf: &Inference, model: &Model) -> Result<(), TestCaseError> {
    let g = model.geometry();
    let layer = |name: &str| inf.layers.iter().find(|l| l.name == name).unwrap();
    for (name, producer, out) in [
        (
            "embed.lidar",
            g.lidar.convs.last().unwrap().name.as_str(),
            g.embed,
        ),
        ("attn.q", "embed.lidar", g.embed),
        ("attn.o", "attn.av", g.embed),
        ("head.hidden", "ffn.2", g.hidden),
        ("head.out", "head.hidden", g.head_outputs),
    ] {
        let (l, p) = (layer(name), layer(producer));
        prop_assert_eq!(l.counts.input_events, p.counts.spikes, "{}", name);
        prop_assert_eq!(
            l.counts.synaptic_ops,
            l.counts.input_events * out as u64,
            "{}",
            name
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    #[test]
    fn integer_engine_equals_the_integer_oracle(
        nodec in any::<bool>(),
        bits in prop::sample::select(vec![4u8, 6, 8]),
        channel in any::<bool>(),
        model_seed in any::<u64>(),
        frame_seed in any::<u64>(),
        gain in 0.5f32..5.0,
        scale in prop::sample::select(vec![0.25, 0.5, 1.0]),
        steps in 1usize..6,
        zeros in 0u64..90,
    ) {
        let variant = if nodec { Variant::FuzzyNodec } else { Variant::Fuzzy };
        let granularity = if channel { Granularity::Channel } else { Granularity::Layer };
        let model = Model::random_with_gain(variant, &preset(scale, steps, 2.0), model_seed, gain)
            .unwrap()
            .quantize(bits, granularity)
            .unwrap();
        let (bev, pseudo) = frame(&Engine::new(&model).unwrap(), frame_seed, zeros);
        check_against_oracle(&model, &bev, &pseudo)?;
    }
}

/// A general tau_m (a fixed-point multiply, not a shift) and an attention that fires.
#[test]
fn a_general_tau_and_a_firing_attention_match_the_oracle() {
    for (tau, seed) in [(3.0, 1), (1.5, 2), (2.0, 3)] {
        let model = Model::random_with_gain(Variant::Fuzzy, &preset(1.0, 5, tau), seed, 5.0)
            .unwrap()
            .quantize(8, Granularity::Channel)
            .unwrap();
        let (bev, pseudo) = frame(&Engine::new(&model).unwrap(), seed, 10);
        let inf = check_against_oracle(&model, &bev, &pseudo).unwrap();
        for name in [
            "attn.q",
            "attn.k",
            "attn.score",
            "attn.av",
            "ffn.1",
            "head.hidden",
        ] {
            // At tau 3 a single coincidence (input 1 << shift against threshold 1 << shift)
            // approaches the threshold without reaching it, as in f32.
            if tau == 3.0 && name == "attn.av" {
                continue;
            }
            let l = inf.layers.iter().find(|l| l.name == name).unwrap();
            assert!(l.counts.spikes > 0, "tau {tau}: {name} silent");
        }
    }
}

/// Frames of more than eight steps: the trunks' rasters are u64 words, not bytes, and the
/// trunk convolutions run chunks of eight steps and a remainder.
#[test]
fn frames_of_more_than_eight_steps_match_the_oracle() {
    for (steps, seed) in [(9, 4), (12, 5), (17, 6)] {
        let model = Model::random_with_gain(Variant::Fuzzy, &preset(0.5, steps, 2.0), seed, 3.0)
            .unwrap()
            .quantize(8, Granularity::Channel)
            .unwrap();
        let (bev, pseudo) = frame(&Engine::new(&model).unwrap(), seed, 30);
        let inf = check_against_oracle(&model, &bev, &pseudo).unwrap();
        let conv = inf.layers.iter().find(|l| l.name == "lidar.conv1").unwrap();
        assert!(
            conv.counts.spikes > 0,
            "{steps} steps: {} silent",
            conv.name
        );
    }
}

/// The shipped model, quantized at 8 bits per channel, on a frame of its size; its ledger has the
/// f32 engine's layers with their sizes and dense costs, and the int8 energy figure.
#[test]
fn the_quantized_shipped_model_matches_the_oracle_and_the_f32_ledger() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
    let f32_model = Model::load(&dir).unwrap();
    let model = f32_model.quantize(8, Granularity::Channel).unwrap();
    let (bev, pseudo) = frame(&Engine::new(&model).unwrap(), 9, 40);
    let inf = check_against_oracle(&model, &bev, &pseudo).unwrap();
    let (float, _) = traced(&f32_model, &bev, &pseudo);
    let shape = |i: &Inference| {
        i.layers
            .iter()
            .map(|l| (l.name.clone(), l.neurons, l.dense_macs))
            .collect::<Vec<_>>()
    };
    assert_eq!(shape(&inf), shape(&float));
    assert!(inf.total.spikes > 0);
    assert_eq!(inf.dense_macs, float.dense_macs);
}

/// Bad frames are refused as for f32 models.
#[test]
fn a_quantized_engine_validates_its_inputs() {
    let model = Model::random(Variant::Fuzzy, &preset(0.5, 2, 2.0), 4)
        .unwrap()
        .quantize(8, Granularity::Layer)
        .unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (bev, mut pseudo) = frame(&engine, 1, 0);
    pseudo[3] = 1.5;
    let err = engine
        .infer(&FrameInput {
            bev: &bev,
            pseudo: &pseudo,
            seed: 0,
        })
        .unwrap_err();
    assert!(err.to_string().contains("index 3"), "{err}");
}
