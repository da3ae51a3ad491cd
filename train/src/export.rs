//! Between the training networks and the runtime's model format: [`to_model`] turns a network's
//! variables into a runtime [`Model`] (names are already the format's tensor names, so this is a copy
//! plus the runtime's own validation), and [`load_into`] copies a model's tensors into a network (used
//! to start training from the runtime's deterministic initialisation, `Model::random_with_gain`).

use std::collections::{BTreeMap, BTreeSet};

use spikedrive_model::{Model, ModelError, Preset, Provenance, Variant};
use tch::{Device, Kind, Tensor, nn};

/// Why a network and a model could not be matched.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The runtime rejected the tensors (shape, name or non-finite value).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The network and the model do not hold the same tensor names.
    #[error(
        "network and model tensors differ: only in the network {only_net:?}, only in the model {only_model:?}"
    )]
    Names {
        /// Names the network has and the model lacks.
        only_net: Vec<String>,
        /// Names the model has and the network lacks.
        only_model: Vec<String>,
    },
    /// libtorch refused an operation.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A tensor has another shape in the model than in the network.
    #[error("tensor `{name}`: model shape {model:?}, network shape {net:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Shape in the model.
        model: Vec<usize>,
        /// Shape in the network.
        net: Vec<i64>,
    },
}

/// The starting point of training: the runtime's seeded initialisation of `variant` at `preset`'s
/// sizes, with `gain` or the runtime's default gain for the variant.
pub fn initial_model(
    variant: Variant,
    preset: &Preset,
    seed: u64,
    gain: Option<f64>,
) -> Result<Model, ExportError> {
    Ok(match gain {
        Some(g) => Model::random_with_gain(variant, preset, seed, g as f32)?,
        None => Model::random(variant, preset, seed)?,
    })
}

/// The network in `vs` as a runtime model of `variant` at `preset`'s sizes, with `provenance`.
pub fn to_model(
    vs: &nn::VarStore,
    variant: Variant,
    preset: &Preset,
    provenance: Provenance,
) -> Result<Model, ExportError> {
    let tensors: BTreeMap<String, spikedrive_model::Tensor> = vs
        .variables()
        .into_iter()
        .map(|(name, t)| {
            let t = t
                .detach()
                .to_device(Device::Cpu)
                .to_kind(Kind::Float)
                .contiguous();
            let shape = t.size().iter().map(|&d| d as usize).collect();
            let data =
                Vec::<f32>::try_from(t.flatten(0, -1)).expect("f32 tensor converts to Vec<f32>");
            (name, spikedrive_model::Tensor { shape, data })
        })
        .collect();
    Ok(Model::from_tensors(variant, preset, provenance, tensors)?)
}

/// Overwrites every variable in `vs` with the model's tensor of the same name; the name sets and
/// shapes must be equal.
pub fn load_into(vs: &mut nn::VarStore, model: &Model) -> Result<(), ExportError> {
    let vars = vs.variables();
    let net: BTreeSet<&str> = vars.keys().map(String::as_str).collect();
    let file: BTreeSet<&str> = model.tensors().map(|(n, _)| n).collect();
    if net != file {
        return Err(ExportError::Names {
            only_net: net.difference(&file).map(|s| s.to_string()).collect(),
            only_model: file.difference(&net).map(|s| s.to_string()).collect(),
        });
    }
    tch::no_grad(|| {
        for (name, src) in model.tensors() {
            let mut dst = vars[name].shallow_clone();
            let shape: Vec<i64> = src.shape.iter().map(|&d| d as i64).collect();
            if shape != dst.size() {
                return Err(ExportError::Shape {
                    name: name.to_owned(),
                    model: src.shape.clone(),
                    net: dst.size(),
                });
            }
            let t = Tensor::from_slice(&src.data)
                .reshape(&shape)
                .to_device(dst.device());
            dst.copy_(&t);
        }
        Ok(())
    })
}
