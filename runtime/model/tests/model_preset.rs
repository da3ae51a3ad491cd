//! Presets and the tensor table: shipped presets load, bad ones are rejected with the reason, and the
//! paper preset's shapes are the numbers of docs/architecture.md §3 and runtime/model/FORMAT.md for
//! every variant.

mod model_common;

use model_common::Scratch;
use spikedrive_model::{
    Dtype, Geometry, Model, Preset, PresetError, Variant, default_gain, tensor_specs,
};

const PAPER: &str = include_str!("../../../models/presets/paper.toml");

fn reason(text: &str) -> String {
    match Preset::from_toml("bad", text) {
        Err(PresetError::Invalid { reason, .. }) => reason,
        other => panic!("expected an invalid preset, got {other:?}"),
    }
}

fn specs(variant: Variant) -> Vec<(String, Vec<usize>)> {
    let preset = Preset::by_name("paper").unwrap();
    let geometry = Geometry::derive(variant, &preset.network, &preset.sensors).unwrap();
    tensor_specs(variant, &geometry)
        .into_iter()
        .map(|s| (s.name, s.shape))
        .collect()
}

fn shape(specs: &[(String, Vec<usize>)], name: &str) -> Option<Vec<usize>> {
    specs
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, s)| s.clone())
}

#[test]
fn unknown_name_lists_the_shipped_presets() {
    let err = Preset::by_name("huge").unwrap_err();
    assert!(matches!(err, PresetError::UnknownName { .. }));
    assert!(err.to_string().contains("paper, tiny"), "{err}");
}

#[test]
fn shipped_presets_are_valid_and_named() {
    for name in Preset::shipped_names() {
        let preset = Preset::by_name(name).unwrap();
        assert_eq!(preset.name, name);
        assert!(!preset.description.is_empty());
    }
}

#[test]
fn load_reads_a_file_and_takes_its_stem_as_name() {
    let scratch = Scratch::new("preset");
    let path = scratch.path("mine.toml");
    std::fs::write(&path, PAPER).unwrap();
    let preset = Preset::load(&path).unwrap();
    assert_eq!(preset.name, "mine");
    assert_eq!(preset.network, Preset::by_name("paper").unwrap().network);
    assert!(matches!(
        Preset::load(&scratch.path("absent.toml")),
        Err(PresetError::Io { .. })
    ));
}

#[test]
fn unknown_key_is_rejected() {
    let text = PAPER.replace("embed = 32", "embed = 32\nembedding = 32");
    let err = Preset::from_toml("bad", &text).unwrap_err();
    assert!(matches!(err, PresetError::Parse { .. }));
    assert!(err.to_string().contains("embedding"), "{err}");
}

#[test]
fn missing_key_is_rejected() {
    let text = PAPER.replace("ffn = 128", "");
    assert!(
        Preset::from_toml("bad", &text)
            .unwrap_err()
            .to_string()
            .contains("ffn")
    );
}

#[test]
fn decoder_hidden_defaults_to_16() {
    let text = PAPER.replace("decoder_hidden = 16", "");
    assert_eq!(
        Preset::from_toml("p", &text)
            .unwrap()
            .network
            .decoder_hidden,
        16
    );
}

#[test]
fn train_table_is_kept_opaque() {
    let text = format!("{PAPER}\n[train]\nlr = 1e-4\nanything = \"goes\"\n");
    let preset = Preset::from_toml("p", &text).unwrap();
    assert_eq!(preset.train.unwrap()["anything"].as_str(), Some("goes"));
}

#[test]
fn a_conv_larger_than_its_input_names_the_layer() {
    let text = PAPER.replace(
        "{ kernel = 3, stride = 1, channels = 16 },\n]\n# Pseudo-image trunk",
        "{ kernel = 21, stride = 1, channels = 16 },\n]\n# Pseudo-image trunk",
    );
    let reason = reason(&text);
    assert!(
        reason.contains("bev.conv3") && reason.contains("20x20") && reason.contains("21x21"),
        "{reason}"
    );
}

#[test]
fn a_tiny_input_fails_at_the_first_layer_that_no_longer_fits() {
    let text = PAPER.replace("size = [150, 150]", "size = [150, 10]");
    let reason = reason(&text);
    assert!(
        reason.contains("lidar.conv2") && reason.contains("48x2"),
        "{reason}"
    );
}

#[test]
fn zero_and_indivisible_sizes_are_rejected() {
    assert!(reason(&PAPER.replace("heads = 8", "heads = 6")).contains("not divisible"));
    assert!(reason(&PAPER.replace("heads = 8", "heads = 0")).contains("network.heads"));
    assert!(
        reason(&PAPER.replace(
            "lidar_convs = [",
            "lidar_convs = [\n    { kernel = 3, stride = 0, channels = 8 },"
        ))
        .contains("lidar.conv1: stride")
    );
    assert!(
        reason(&PAPER.replace("channels = 1 }\n# Lidar", "channels = 0 }\n# Lidar"))
            .contains("sensors.bev.channels")
    );
    assert!(
        reason(&PAPER.replace("time_steps = 5", "time_steps = 0")).contains("spiking.time_steps")
    );
}

#[test]
fn sizes_too_large_to_hold_are_rejected() {
    let huge = PAPER.replace("hidden = 512", "hidden = 9223372036854775807");
    assert!(
        reason(&huge).contains("head.hidden.weight"),
        "{}",
        reason(&huge)
    );
    let big_pop = PAPER.replace("population = 5 ", "population = 4611686018427387904 ");
    assert!(
        reason(&big_pop).contains("overflows"),
        "{}",
        reason(&big_pop)
    );
}

#[test]
fn empty_trunk_is_rejected() {
    let start = PAPER.find("bev_convs = [").unwrap();
    let end = start + PAPER[start..].find("]\n").unwrap() + 2;
    let text = format!("{}bev_convs = []\n{}", &PAPER[..start], &PAPER[end..]);
    assert!(reason(&text).contains("bev_convs is empty"));
}

#[test]
fn physical_quantities_must_be_positive_and_finite() {
    assert!(
        reason(&PAPER.replace("scaling = 2.0", "scaling = -2.0")).contains("sensors.bev.scaling")
    );
    assert!(reason(&PAPER.replace("range = 60.0", "range = nan")).contains("sensors.lidar.range"));
    assert!(
        reason(&PAPER.replace("policy_frequency = 1.0", "policy_frequency = 0.0"))
            .contains("policy_frequency")
    );
    assert!(reason(&PAPER.replace("tau_m = 2.0", "tau_m = 0.5")).contains("tau_m"));
    assert!(
        reason(&PAPER.replace("threshold_neg = -4.0", "threshold_neg = 4.0"))
            .contains("threshold_neg")
    );
}

#[test]
fn paper_token_counts_and_head_match_design() {
    let preset = Preset::by_name("paper").unwrap();
    let g = Geometry::derive(Variant::Fuzzy, &preset.network, &preset.sensors).unwrap();
    let sizes = |t: &spikedrive_model::Trunk| t.convs.iter().map(|c| c.output).collect::<Vec<_>>();
    assert_eq!(sizes(&g.bev), [[42, 42], [20, 20], [18, 18]]);
    assert_eq!(sizes(&g.lidar), [[48, 48], [15, 15], [13, 13]]);
    assert_eq!((g.bev.tokens, g.lidar.tokens), (324, 169));
    assert_eq!(g.head_input, 5408);
    assert_eq!((g.heads, g.head_dim), (8, 4));
}

#[test]
fn paper_fuzzy_tensor_table() {
    let s = specs(Variant::Fuzzy);
    let expect: &[(&str, &[usize])] = &[
        ("enc.bev.mf", &[1, 3, 3]),
        ("enc.lidar.mf", &[1, 3, 3]),
        ("bev.conv1.weight", &[8, 3, 5, 5]),
        ("bev.conv2.weight", &[16, 8, 3, 3]),
        ("bev.conv3.weight", &[16, 16, 3, 3]),
        ("bev.conv3.bias", &[16]),
        ("lidar.conv1.weight", &[8, 3, 7, 7]),
        ("lidar.conv2.weight", &[16, 8, 5, 5]),
        ("lidar.conv3.weight", &[16, 16, 3, 3]),
        ("embed.bev.weight", &[32, 16]),
        ("embed.bev.bias", &[32]),
        ("embed.bev.pos", &[324, 32]),
        ("embed.lidar.pos", &[169, 32]),
        ("attn.q.weight", &[32, 32]),
        ("attn.o.bias", &[32]),
        ("ffn.1.weight", &[128, 32]),
        ("ffn.1.bias", &[128]),
        ("ffn.2.weight", &[32, 128]),
        ("ffn.2.bias", &[32]),
        ("head.hidden.weight", &[512, 5408]),
        ("head.hidden.bias", &[512]),
        ("head.out.weight", &[25, 512]),
        ("head.out.bias", &[25]),
        ("decoder.1.weight", &[16, 5]),
        ("decoder.1.bias", &[16]),
        ("decoder.2.weight", &[1, 16]),
        ("decoder.2.bias", &[1]),
    ];
    for (name, want) in expect {
        assert_eq!(shape(&s, name).as_deref(), Some(*want), "{name}");
    }
    // 2 mf + 12 conv + 6 embed + 8 attn + 4 ffn + 4 head + 4 decoder, nothing else.
    assert_eq!(s.len(), 40);
    assert!(shape(&s, "norm.q.weight").is_none());
}

#[test]
fn variants_differ_only_where_design_says() {
    for variant in [Variant::Ann, Variant::Rate, Variant::AnalogIn] {
        let s = specs(variant);
        assert_eq!(
            shape(&s, "bev.conv1.weight"),
            Some(vec![8, 1, 5, 5]),
            "{variant}"
        );
        assert_eq!(
            shape(&s, "head.out.weight"),
            Some(vec![5, 512]),
            "{variant}"
        );
        assert!(
            shape(&s, "enc.bev.mf").is_none() && shape(&s, "decoder.1.weight").is_none(),
            "{variant}"
        );
    }
    let nodec = specs(Variant::FuzzyNodec);
    assert_eq!(shape(&nodec, "enc.bev.mf"), Some(vec![1, 3, 3]));
    assert_eq!(shape(&nodec, "head.out.weight"), Some(vec![5, 512]));
    assert!(shape(&nodec, "decoder.1.weight").is_none());
    assert_eq!(specs(Variant::Gauss), specs(Variant::Fuzzy));
    let ann = specs(Variant::Ann);
    for norm in ["norm.q", "norm.kv", "norm.ffn"] {
        assert_eq!(shape(&ann, &format!("{norm}.weight")), Some(vec![32]));
        assert_eq!(shape(&ann, &format!("{norm}.bias")), Some(vec![32]));
    }
    assert_eq!(ann.len(), 34 + 6);
    for variant in [
        Variant::Rate,
        Variant::Fuzzy,
        Variant::Gauss,
        Variant::AnalogIn,
        Variant::FuzzyNodec,
    ] {
        assert!(
            shape(&specs(variant), "norm.q.weight").is_none(),
            "{variant}"
        );
    }
}

#[test]
fn every_spec_is_f32_and_names_are_unique() {
    let preset = Preset::by_name("tiny").unwrap();
    for variant in Variant::ALL {
        let g = Geometry::derive(variant, &preset.network, &preset.sensors).unwrap();
        let specs = tensor_specs(variant, &g);
        assert!(specs.iter().all(|s| s.dtype == Dtype::F32));
        let mut names: Vec<_> = specs.iter().map(|s| &s.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), specs.len(), "{variant}");
    }
}

#[test]
fn random_models_are_seeded_and_follow_the_init_rules() {
    let preset = Preset::by_name("tiny").unwrap();
    let a = Model::random(Variant::Fuzzy, &preset, 5).unwrap();
    assert_eq!(a, Model::random(Variant::Fuzzy, &preset, 5).unwrap());
    let b = Model::random(Variant::Fuzzy, &preset, 6).unwrap();
    assert_ne!(
        a.tensor("head.hidden.weight").unwrap(),
        b.tensor("head.hidden.weight").unwrap()
    );
    // Biases start at zero; weights fill their fan-in bound.
    assert!(
        a.tensor("attn.k.bias")
            .unwrap()
            .data
            .iter()
            .all(|v| *v == 0.0)
    );
    let w = &a.tensor("ffn.1.weight").unwrap().data;
    let bound = default_gain(Variant::Fuzzy) * (3.0f32 / 8.0).sqrt();
    assert!(w.iter().all(|v| v.abs() <= bound));
    assert!(w.iter().any(|v| v.abs() > bound / 2.0));
    // The gain scales the weights of the spiking layers, not the decoder's.
    let doubled = Model::random_with_gain(
        Variant::Fuzzy,
        &preset,
        5,
        2.0 * default_gain(Variant::Fuzzy),
    )
    .unwrap();
    let w2 = &doubled.tensor("ffn.1.weight").unwrap().data;
    assert!(w.iter().zip(w2).all(|(x, y)| (2.0 * x - y).abs() < 1e-5));
    let decoder = |m: &Model| m.tensor("decoder.1.weight").unwrap().clone();
    assert_eq!(decoder(&a), decoder(&doubled));
    assert!(Model::random_with_gain(Variant::Fuzzy, &preset, 5, 0.0).is_err());
    assert_eq!(a.manifest().provenance["seed"], 5);
}

#[test]
fn from_tensors_rejects_wrong_shapes_and_nan() {
    let preset = Preset::by_name("tiny").unwrap();
    let model = Model::random(Variant::Rate, &preset, 1).unwrap();
    let tensors = |edit: &dyn Fn(&mut spikedrive_model::Tensor)| {
        let mut map: std::collections::BTreeMap<_, _> = model
            .tensors()
            .map(|(n, t)| (n.to_owned(), t.clone()))
            .collect();
        edit(map.get_mut("head.out.weight").unwrap());
        map
    };
    let provenance = model.manifest().provenance.clone();
    let rebuilt =
        Model::from_tensors(Variant::Rate, &preset, provenance.clone(), tensors(&|_| {})).unwrap();
    assert_eq!(rebuilt, model);
    let nan = Model::from_tensors(
        Variant::Rate,
        &preset,
        provenance.clone(),
        tensors(&|t| t.data[3] = f32::NAN),
    );
    assert!(nan.unwrap_err().to_string().contains("head.out.weight"));
    let short = Model::from_tensors(
        Variant::Rate,
        &preset,
        provenance,
        tensors(&|t| {
            t.data.pop();
        }),
    );
    assert!(short.unwrap_err().to_string().contains("head.out.weight"));
}
