//! Engine tests against the dense reference (`engine_dense/`): identical spikes at every layer and
//! Q-values within 1e-5 on random models and frames (property tests), the portable build of the
//! engine equal to the one with this CPU's vector instructions bit for bit, closed-form
//! synaptic-op counts for known inputs, input validation and determinism.

mod engine_dense;
mod trace_steps;

use proptest::prelude::*;
use spikedrive_engine::{Engine, EngineError, FrameInput, Inference, Trace};
use spikedrive_model::{Model, Preset, Variant};

const SPIKING: [Variant; 5] = [
    Variant::Rate,
    Variant::Fuzzy,
    Variant::FuzzyNodec,
    Variant::AnalogIn,
    Variant::Gauss,
];

/// The `tiny` preset with the attention scale and time steps under test.
fn preset(scale: f64, steps: usize) -> Preset {
    let mut p = Preset::by_name("tiny").unwrap();
    p.spiking.attention_scale = scale;
    p.spiking.time_steps = steps;
    p
}

/// A frame of the model's sizes from `seed`: bytes and [0, 1] values, about `zeros`% exact zeros.
fn frame(engine: &Engine, seed: u64, zeros: u64) -> (Vec<u8>, Vec<f32>) {
    let (nb, np) = engine.input_lens();
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let bev = (0..nb)
        .map(|_| {
            if next() % 100 < zeros {
                0
            } else {
                (next() % 256) as u8
            }
        })
        .collect();
    let pseudo = (0..np)
        .map(|_| {
            if next() % 100 < zeros {
                0.0
            } else {
                (next() % 1001) as f32 / 1000.0
            }
        })
        .collect();
    (bev, pseudo)
}

fn layer<'a>(inf: &'a Inference, name: &str) -> (usize, &'a spikedrive_engine::LayerOps) {
    inf.layers
        .iter()
        .enumerate()
        .find(|(_, l)| l.name == name)
        .unwrap_or_else(|| panic!("no layer {name}"))
}

/// One traced frame of `model` in `engine`: the result and every layer's spikes.
fn traced(mut engine: Engine, bev: &[u8], pseudo: &[f32], seed: u64) -> (Inference, Trace) {
    engine.set_trace(true);
    let inf = engine
        .infer(&FrameInput { bev, pseudo, seed })
        .unwrap()
        .clone();
    (inf, engine.trace().unwrap().clone())
}

/// The same frame through [`Engine::new`] and [`Engine::new_portable`]: the same spikes at every
/// layer and step, counts and Q-values bit for bit. Returns the first.
fn check_portable(
    model: &Model,
    bev: &[u8],
    pseudo: &[f32],
    seed: u64,
) -> Result<(Inference, Trace), TestCaseError> {
    let fast = traced(Engine::new(model).unwrap(), bev, pseudo, seed);
    let portable = traced(Engine::new_portable(model).unwrap(), bev, pseudo, seed);
    let bits = |q: &[f32]| q.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    prop_assert_eq!(bits(&fast.0.q), bits(&portable.0.q));
    prop_assert!(fast == portable, "portable engine differs");
    Ok(fast)
}

/// Runs engine (both builds, [`check_portable`]) and oracle on one frame and checks every layer's
/// spikes and the Q-values.
fn check_against_dense(
    model: &Model,
    bev: &[u8],
    pseudo: &[f32],
    seed: u64,
) -> Result<(), TestCaseError> {
    let (inf, trace) = check_portable(model, bev, pseudo, seed)?;
    let mut dense = engine_dense::DenseNet::new(model, true);
    let expected = dense.run(bev, pseudo, seed);
    prop_assert!(!expected.spikes.is_empty());
    for (name, steps) in &expected.spikes {
        let (index, _) = layer(&inf, name);
        for (t, want) in steps.iter().enumerate() {
            let got = trace_steps::dense_step(&trace, index, t, want.len());
            prop_assert!(got == *want, "layer {name} step {t} differs");
        }
    }
    for (a, b) in inf.q.iter().zip(&expected.q) {
        prop_assert!(
            (a - b).abs() <= 1e-5 * b.abs().max(1.0),
            "Q {:?} vs dense {:?}",
            inf.q,
            expected.q
        );
    }
    prop_assert_eq!(
        layer(&inf, "attn.score").1.counts.synaptic_ops,
        expected.score_coincidences
    );
    check_linear_counts(&inf, model)?;
    Ok(())
}

/// Each token-wise linear layer touches out_features connections per input event, and receives
/// exactly the events its producer emitted.
fn check_linear_counts(inf: &Inference, model: &Model) -> Result<(), TestCaseError> {
    let g = model.geometry();
    let last_bev = g.bev.convs.last().unwrap().name.as_str();
    let last_lidar = g.lidar.convs.last().unwrap().name.as_str();
    for (name, producer, out) in [
        ("embed.bev", last_bev, g.embed),
        ("embed.lidar", last_lidar, g.embed),
        ("attn.q", "embed.lidar", g.embed),
        ("attn.k", "embed.bev", g.embed),
        ("attn.o", "attn.av", g.embed),
        ("ffn.2", "ffn.1", g.embed),
        ("head.hidden", "ffn.2", g.hidden),
        ("head.out", "head.hidden", g.head_outputs),
    ] {
        let (l, p) = (layer(inf, name).1, layer(inf, producer).1);
        prop_assert_eq!(
            l.counts.input_events,
            p.counts.spikes,
            "{} input events",
            name
        );
        let residual = if name == "ffn.2" {
            layer(inf, "ffn.1").1.counts.input_events
        } else {
            0
        };
        prop_assert_eq!(
            l.counts.synaptic_ops,
            l.counts.input_events * out as u64 + residual,
            "{} synaptic ops",
            name
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn spiking_engine_equals_dense_reference(
        variant in prop::sample::select(SPIKING.to_vec()),
        model_seed in any::<u64>(),
        frame_seed in any::<u64>(),
        gain in 0.5f32..4.0,
        scale in prop::sample::select(vec![0.25, 0.5, 1.0]),
        steps in 1usize..5,
        zeros in 0u64..100,
    ) {
        let model = Model::random_with_gain(variant, &preset(scale, steps), model_seed, gain).unwrap();
        let engine = Engine::new(&model).unwrap();
        let (bev, pseudo) = frame(&engine, frame_seed, zeros);
        check_against_dense(&model, &bev, &pseudo, frame_seed)?;
    }

    #[test]
    fn ann_engine_equals_dense_reference(model_seed in any::<u64>(), frame_seed in any::<u64>(), gain in 0.5f32..3.0) {
        let model = Model::random_with_gain(Variant::Ann, &preset(0.25, 5), model_seed, gain).unwrap();
        let mut engine = Engine::new(&model).unwrap();
        let (bev, pseudo) = frame(&engine, frame_seed, 30);
        let q = engine.infer(&FrameInput { bev: &bev, pseudo: &pseudo, seed: 0 }).unwrap().q.clone();
        let want = engine_dense::ann::forward(&model, &bev, &pseudo);
        // The oracle sums convolutions in (c, ky, kx) order, the engine in (ky, kx, c): f32
        // rounding differs and grows through LayerNorm and softmax, so the bound is relative to
        // the Q-vector's scale.
        let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        for (a, b) in q.iter().zip(&want) {
            prop_assert!((a - b).abs() <= 1e-4 * scale, "{:?} vs {:?}", q, want);
        }
    }
}

/// A model whose attention fires (s_att 1), checked on a frame that drives every layer.
#[test]
fn attention_path_is_exercised() {
    let model = Model::random_with_gain(Variant::Fuzzy, &preset(1.0, 5), 3, 5.0).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (bev, pseudo) = frame(&engine, 5, 10);
    let inf = engine
        .infer(&FrameInput {
            bev: &bev,
            pseudo: &pseudo,
            seed: 1,
        })
        .unwrap();
    for name in [
        "attn.q",
        "attn.k",
        "attn.v",
        "attn.score",
        "attn.av",
        "ffn.1",
        "head.hidden",
    ] {
        assert!(
            layer(inf, name).1.counts.spikes > 0,
            "{name} silent: test frame too weak"
        );
    }
    check_against_dense(&model, &bev, &pseudo, 1).unwrap();
}

/// The paper preset's layer widths (the vector kernels' register widths and fixed input
/// widths) through both builds of the engine, for every spiking variant and the `ann` one.
#[test]
fn portable_engine_equals_the_detected_one_at_the_paper_preset() {
    let preset = Preset::by_name("paper").unwrap();
    for (variant, seed) in Variant::ALL.into_iter().zip(60..) {
        let model = Model::random_with_gain(variant, &preset, seed, 3.0).unwrap();
        let (bev, pseudo) = frame(&Engine::new(&model).unwrap(), seed, 60);
        let (inf, _) = check_portable(&model, &bev, &pseudo, seed).unwrap();
        assert!(
            inf.total.spikes > 0 || variant == Variant::Ann,
            "{variant}: silent frame"
        );
    }
}

/// The shipped model (`models/default`, cpu preset), whose head (512 x 800 f32, 1.6 MB) is one of
/// the arrays whose rows the engine prefetches (`runtime/engine/src/pages.rs`), on a frame busy
/// enough to drive the head: the same spikes and Q-values as the dense reference.
#[test]
fn the_shipped_model_equals_the_dense_reference() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
    let model = Model::load(&dir).unwrap();
    let (bev, pseudo) = frame(&Engine::new(&model).unwrap(), 11, 40);
    let (inf, _) = check_portable(&model, &bev, &pseudo, 11).unwrap();
    let head = layer(&inf, "head.hidden").1;
    assert!(head.counts.synaptic_ops > 0, "the head received no event");
    check_against_dense(&model, &bev, &pseudo, 11).unwrap();
}

/// Each value after the first repeats its predecessor with probability 1/2 (deterministic in
/// `seed`): runs of equal nonzero pixels, as uniform picture regions have.
fn with_runs<T: Copy>(values: &mut [T], seed: u64) {
    let mut state = seed | 1;
    for i in 1..values.len() {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1);
        if state >> 63 == 1 {
            values[i] = values[i - 1];
        }
    }
}

/// Frames longer than one trunk chunk (8 steps): the encoder's IF membranes and the convs'
/// membranes carry over from one chunk to the next, for every spiking variant; the pictures
/// have runs of equal nonzero values (the encoder computes only the first pixel of a run).
#[test]
fn frames_of_several_chunks_equal_the_dense_reference() {
    for (variant, seed) in SPIKING.into_iter().zip(20..) {
        let model = Model::random_with_gain(variant, &preset(1.0, 19), seed, 3.0).unwrap();
        let engine = Engine::new(&model).unwrap();
        let (mut bev, mut pseudo) = frame(&engine, seed, 30);
        with_runs(&mut bev, seed);
        with_runs(&mut pseudo, seed + 1);
        check_against_dense(&model, &bev, &pseudo, seed).unwrap();
    }
}

/// Frames of one background value with scattered objects, as sensor frames are (empty cells,
/// plain road): the convs share the computation of fields holding only background, which must
/// not change a spike, in one chunk and over several, for every spiking variant.
#[test]
fn background_frames_equal_the_dense_reference() {
    for (variant, seed) in SPIKING.into_iter().zip(40..) {
        for steps in [2, 11] {
            let model = Model::random_with_gain(variant, &preset(1.0, steps), seed, 3.0).unwrap();
            let engine = Engine::new(&model).unwrap();
            let (mut bev, mut pseudo) = frame(&engine, seed, 0);
            // One value in eight keeps its object value.
            let background = |i: usize| (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 60 > 1;
            for (i, b) in bev.iter_mut().enumerate() {
                if background(i) {
                    *b = 90;
                }
            }
            for (i, v) in pseudo.iter_mut().enumerate() {
                if background(i) {
                    *v = 0.0;
                }
            }
            check_against_dense(&model, &bev, &pseudo, seed).unwrap();
        }
    }
}

/// Valid taps of coordinate `i` for kernel `k`, stride `s` and `out` outputs (closed form).
fn taps(i: usize, k: usize, s: usize, out: usize) -> u64 {
    (0..k)
        .filter(|&ky| i >= ky && (i - ky).is_multiple_of(s) && (i - ky) / s < out)
        .count() as u64
}

/// Synaptic ops of conv1 in each trunk for a rate-coded frame of all-`value` pixels.
fn conv1_ops(engine: &mut Engine, bev: &[u8], pseudo: &[f32]) -> (u64, u64) {
    let inf = engine
        .infer(&FrameInput {
            bev,
            pseudo,
            seed: 9,
        })
        .unwrap();
    (
        layer(inf, "bev.conv1").1.counts.synaptic_ops,
        layer(inf, "lidar.conv1").1.counts.synaptic_ops,
    )
}

#[test]
fn all_zero_frame_drives_no_first_layer_synapse() {
    let model = Model::random(Variant::Rate, &preset(0.25, 5), 1).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (nb, np) = engine.input_lens();
    assert_eq!(conv1_ops(&mut engine, &vec![0; nb], &vec![0.0; np]), (0, 0));
    let inf = engine
        .infer(&FrameInput {
            bev: &vec![0; nb],
            pseudo: &vec![0.0; np],
            seed: 2,
        })
        .unwrap();
    // Zero biases (Model::random) and no input: the trunks stay silent (the embeddings' positional
    // currents may still make the later layers fire).
    for l in inf
        .layers
        .iter()
        .filter(|l| l.name.contains("conv") || l.name.starts_with("enc."))
    {
        assert_eq!(
            (l.counts.spikes, l.counts.synaptic_ops),
            (0, 0),
            "{}",
            l.name
        );
    }
    let embed = layer(inf, "embed.bev").1.counts;
    assert_eq!((embed.input_events, embed.synaptic_ops), (0, 0));
}

#[test]
fn all_one_frame_touches_every_first_layer_connection_every_step() {
    let model = Model::random(Variant::Rate, &preset(0.25, 3), 1).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (nb, np) = engine.input_lens();
    let (bev_ops, lidar_ops) = conv1_ops(&mut engine, &vec![255; nb], &vec![1.0; np]);
    let g = model.geometry();
    let dense = |c: &spikedrive_model::ConvShape| {
        (c.output[0] * c.output[1] * c.out_channels * c.in_channels * c.kernel * c.kernel) as u64
    };
    assert_eq!(bev_ops, 3 * dense(&g.bev.convs[0]));
    assert_eq!(lidar_ops, 3 * dense(&g.lidar.convs[0]));
}

#[test]
fn single_spike_fan_out_at_corners_interior_and_stride() {
    let model = Model::random(Variant::Rate, &preset(0.25, 2), 1).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (nb, np) = engine.input_lens();
    let c = model.geometry().bev.convs[0].clone();
    assert!(c.stride > 1, "tiny preset's conv1 should be strided");
    let (w, h) = (c.input[0], c.input[1]);
    for (x, y) in [
        (0, 0),
        (w - 1, h - 1),
        (0, h - 1),
        (w - 1, 0),
        (1, 1),
        (2, 3),
        (w / 2, h / 2),
    ] {
        let mut bev = vec![0u8; nb];
        bev[x * h + y] = 255;
        let (ops, lidar) = conv1_ops(&mut engine, &bev, &vec![0.0; np]);
        let fan = c.out_channels as u64
            * taps(x, c.kernel, c.stride, c.output[0])
            * taps(y, c.kernel, c.stride, c.output[1]);
        assert_eq!((ops, lidar), (2 * fan, 0), "spike at ({x}, {y})");
    }
}

#[test]
fn counts_and_energy_add_up() {
    let model = Model::random_with_gain(Variant::Fuzzy, &preset(0.5, 5), 4, 2.0).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (bev, pseudo) = frame(&engine, 8, 20);
    let inf = engine
        .infer(&FrameInput {
            bev: &bev,
            pseudo: &pseudo,
            seed: 0,
        })
        .unwrap();
    let sum: u64 = inf.layers.iter().map(|l| l.counts.synaptic_ops).sum();
    assert_eq!(inf.total.synaptic_ops, sum);
    assert_eq!(
        inf.dense_macs,
        inf.layers.iter().map(|l| l.dense_macs).sum::<u64>()
    );
    let e = inf.energy;
    assert!(
        (e.fp32_pj - (0.9 * inf.total.synaptic_ops as f64 + 4.6 * inf.total.macs as f64)).abs()
            < 1e-6 * e.fp32_pj.max(1.0)
    );
    assert!((e.ann_fp32_pj - 4.6 * inf.dense_macs as f64).abs() < 1e-6 * e.ann_fp32_pj);
    // Membership degrees: one MAC per pixel per function; the decoder's MACs are the rest.
    let g = model.geometry();
    let mf = g.mf_count.unwrap() as u64;
    assert_eq!(layer(inf, "enc.bev").1.counts.macs, mf * (bev.len() as u64));
    for l in &inf.layers {
        assert!(
            (0.0..=1.0).contains(&l.firing_rate),
            "{} rate {}",
            l.name,
            l.firing_rate
        );
    }
    assert_eq!(inf.q.len(), 5);
    assert!(inf.q[inf.action] >= inf.q.iter().copied().fold(f32::NEG_INFINITY, f32::max));
}

#[test]
fn same_frame_and_seed_give_the_same_result() {
    for variant in [Variant::Rate, Variant::Fuzzy, Variant::Ann] {
        let model = Model::random_with_gain(variant, &preset(0.5, 4), 11, 2.0).unwrap();
        let mut engine = Engine::new(&model).unwrap();
        let (bev, pseudo) = frame(&engine, 3, 20);
        let input = FrameInput {
            bev: &bev,
            pseudo: &pseudo,
            seed: 42,
        };
        let first = engine.infer(&input).unwrap().clone();
        let (other_bev, other_pseudo) = frame(&engine, 4, 20);
        engine
            .infer(&FrameInput {
                bev: &other_bev,
                pseudo: &other_pseudo,
                seed: 1,
            })
            .unwrap();
        assert_eq!(engine.infer(&input).unwrap(), &first, "{variant}");
        assert_eq!(
            Engine::new(&model).unwrap().infer(&input).unwrap(),
            &first,
            "{variant}"
        );
    }
}

#[test]
fn rate_code_depends_on_the_frame_seed() {
    let model = Model::random_with_gain(Variant::Rate, &preset(0.5, 4), 11, 2.0).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (bev, pseudo) = frame(&engine, 3, 0);
    let a = engine
        .infer(&FrameInput {
            bev: &bev,
            pseudo: &pseudo,
            seed: 1,
        })
        .unwrap()
        .total;
    let b = engine
        .infer(&FrameInput {
            bev: &bev,
            pseudo: &pseudo,
            seed: 2,
        })
        .unwrap()
        .total;
    assert_ne!(a, b);
}

#[test]
fn malformed_frames_are_rejected() {
    let model = Model::random(Variant::Fuzzy, &preset(0.25, 2), 1).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (nb, np) = engine.input_lens();
    let (bev, pseudo) = (vec![0u8; nb], vec![0.0f32; np]);
    let short = FrameInput {
        bev: &bev[1..],
        pseudo: &pseudo,
        seed: 0,
    };
    assert!(matches!(
        engine.infer(&short),
        Err(EngineError::InputLength { input: "bev", .. })
    ));
    let long = vec![0.0; np + 1];
    assert!(matches!(
        engine.infer(&FrameInput {
            bev: &bev,
            pseudo: &long,
            seed: 0
        }),
        Err(EngineError::InputLength {
            input: "pseudo",
            ..
        })
    ));
    for bad in [f32::NAN, f32::INFINITY, -0.5, 1.5] {
        let mut p = pseudo.clone();
        p[7] = bad;
        let err = engine
            .infer(&FrameInput {
                bev: &bev,
                pseudo: &p,
                seed: 0,
            })
            .unwrap_err();
        assert!(
            matches!(err, EngineError::InputValue { index: 7, .. }),
            "{bad}: {err}"
        );
    }
    assert!(
        engine
            .infer(&FrameInput {
                bev: &bev,
                pseudo: &pseudo,
                seed: 0
            })
            .is_ok()
    );
}
