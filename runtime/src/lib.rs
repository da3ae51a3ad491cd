//! The part of spikedrive that ships to the vehicle: the model format (`manifest.json` +
//! `model.safetensors`), the event-driven accumulate-only engine with exact op accounting, and (feature
//! `ipc`) the zero-copy frame/decision types, iceoryx2 services and the inference daemon loop.
//! It never links a training framework.

pub mod engine;
pub mod model;

#[cfg(feature = "ipc")]
pub mod ipc;
