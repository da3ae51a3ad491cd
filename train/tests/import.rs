//! `import`: a runtime model loaded from its folder into the training network gives the engine's
//! Q-values on the same frames, for a spiking and the `ann` variant, and the preset read back from
//! the manifest has the model's sizes.

use spikedrive_engine::{Engine, FrameInput};
use spikedrive_model::{Model, Preset, Variant};
use spikedrive_train::dqn::{frames, images};
use spikedrive_train::import::{import, preset_of};
use tch::{Device, Kind};

fn check(variant: Variant) {
    let preset = Preset::by_name("tiny").unwrap();
    let dir = std::env::temp_dir().join(format!(
        "spikedrive-import-{}-{}",
        variant.name(),
        std::process::id()
    ));
    Model::random(variant, &preset, 7)
        .unwrap()
        .save(&dir)
        .unwrap();
    let model = Model::load(&dir).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let back = preset_of(&model);
    assert_eq!(
        (&back.sensors, &back.network),
        (&preset.sensors, &preset.network)
    );
    let (_vs, net) = import(&model, Device::Cpu).unwrap();
    let mut engine = Engine::new(&model).unwrap();
    let (bev_len, pseudo_len) = engine.input_lens();
    let spec = net.spec().clone();
    for k in 0..4u64 {
        let bev: Vec<u8> = (0..bev_len)
            .map(|i| ((i as u64 * 37 + k * 11) % 256) as u8)
            .collect();
        let pseudo: Vec<f32> = (0..pseudo_len)
            .map(|i| ((i as u64 * 13 + k) % 100) as f32 / 100.0)
            .collect();
        let ours = engine
            .infer(&FrameInput {
                bev: &bev,
                pseudo: &pseudo,
                seed: k,
            })
            .unwrap()
            .q
            .to_vec();
        let theirs = tch::no_grad(|| {
            net.forward(
                &frames(&bev, 1, spec.bev_input, Device::Cpu),
                &images(&pseudo, 1, spec.lidar_input, Device::Cpu),
                &[k],
            )
        });
        let theirs = Vec::<f32>::try_from(theirs.to_kind(Kind::Float).flatten(0, -1)).unwrap();
        assert_eq!(theirs.len(), ours.len());
        for (a, b) in ours.iter().zip(&theirs) {
            assert!(
                (a - b).abs() <= 1e-4,
                "{variant:?} frame {k}: engine {ours:?} vs libtorch {theirs:?}"
            );
        }
        assert!(
            ours.iter().any(|&q| q != 0.0),
            "{variant:?}: a silent network"
        );
    }
}

#[test]
fn an_imported_fuzzy_model_gives_the_engines_q_values() {
    check(Variant::Fuzzy);
}

#[test]
fn an_imported_ann_model_gives_the_engines_q_values() {
    check(Variant::Ann);
}
