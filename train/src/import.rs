//! The other way than [`crate::export`]: a runtime model (a manifest + safetensors folder, or any
//! loaded [`Model`]) as a training network holding its weights, e.g. to time or check the trained
//! network in libtorch on the frames the engine sees (`train/benches/libtorch.rs`).

use spikedrive_model::{Model, Preset};
use tch::{Device, nn};

use crate::export::{ExportError, load_into};
use crate::nets::{NetSpec, QNet};

/// The preset a model was built from, reconstructed from its manifest (whose sizes are
/// authoritative). An `ann` model has no spiking dynamics; the `paper` preset's stand in (the `ann`
/// network never reads them).
pub fn preset_of(model: &Model) -> Preset {
    let m = model.manifest();
    let spiking = m.neuron.clone().unwrap_or_else(|| {
        Preset::by_name("paper")
            .expect("the paper preset is shipped")
            .spiking
    });
    Preset {
        name: m.preset.clone(),
        description: String::new(),
        policy_frequency: m.policy_frequency,
        sensors: m.sensors.clone(),
        network: m.network.clone(),
        spiking,
        train: None,
    }
}

/// The training network of `model`'s variant and sizes on `device`, with every parameter copied from
/// the model by name ([`load_into`]); the variables live in the returned store.
pub fn import(model: &Model, device: Device) -> Result<(nn::VarStore, QNet), ExportError> {
    let mut vs = nn::VarStore::new(device);
    let net = QNet::new(&vs.root(), NetSpec::new(&preset_of(model), model.variant()));
    load_into(&mut vs, model)?;
    Ok((vs, net))
}
