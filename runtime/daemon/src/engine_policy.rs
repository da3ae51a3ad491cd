//! The runtime's event-driven engine as the daemon's [`Policy`]: the model's sensor geometry becomes the
//! geometry frames must have, and each valid frame's BEV and pseudo-image prefixes go straight from
//! shared memory into the engine (no copy). The rate encoder's per-frame seed is the frame id, so a
//! replayed drive gets the same decisions.

use crate::serve::{Policy, PolicyOutput};
use spikedrive_engine::{Engine, EngineError, FrameInput};
use spikedrive_ipc::decision::{ACTIONS, OpTotals};
use spikedrive_ipc::frame::{ModelGeometryError, SensorFrame, SensorGeometry};
use spikedrive_model::Model;

/// Why a model cannot drive the daemon.
#[derive(Debug, thiserror::Error)]
pub enum EnginePolicyError {
    /// The model's sensors cannot be carried by a frame.
    #[error(transparent)]
    Geometry(#[from] ModelGeometryError),
    /// The model's action count (the value given) is not highway-v0's five meta-actions, whose
    /// Q-values a [`Decision`](spikedrive_ipc::decision::Decision) carries.
    #[error("the model has {0} actions; decisions carry highway-v0's {ACTIONS}")]
    Actions(usize),
    /// The engine refused the model's tensors or sizes.
    #[error(transparent)]
    Engine(#[from] EngineError),
}

/// A loaded model's engine, ready to decide on frames.
pub struct EnginePolicy {
    engine: Engine,
    geometry: SensorGeometry,
}

impl EnginePolicy {
    /// Builds the engine for `model`; fails if its geometry does not fit a frame or it does not have
    /// highway-v0's five actions.
    pub fn new(model: &Model) -> Result<EnginePolicy, EnginePolicyError> {
        let geometry = SensorGeometry::of_model(&model.manifest().sensors)?;
        let actions = model.manifest().network.actions;
        if actions != ACTIONS {
            return Err(EnginePolicyError::Actions(actions));
        }
        Ok(EnginePolicy {
            engine: Engine::new(model)?,
            geometry,
        })
    }
}

impl Policy for EnginePolicy {
    type Error = EngineError;

    fn geometry(&self) -> SensorGeometry {
        self.geometry
    }

    fn decide(&mut self, frame: &SensorFrame) -> Result<PolicyOutput, EngineError> {
        let input = FrameInput {
            bev: frame.bev(),
            pseudo: frame.pseudo(),
            seed: frame.header.frame_id,
        };
        let inference = self.engine.infer(&input)?;
        let mut q = [0.0; ACTIONS];
        q.copy_from_slice(&inference.q[..ACTIONS]);
        let t = &inference.total;
        let ops = OpTotals {
            synaptic_ops: t.synaptic_ops,
            macs: t.macs,
            neuron_updates: t.neuron_updates,
            spikes: t.spikes,
        };
        Ok(PolicyOutput {
            q,
            action: inference.action as u32,
            ops,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spikedrive_ipc::frame::validate_frame;
    use spikedrive_model::{Preset, Variant};

    #[test]
    fn tiny_model_decides_deterministically_on_a_valid_frame() {
        let model = Model::random(Variant::Fuzzy, &Preset::by_name("tiny").unwrap(), 3).unwrap();
        let mut policy = EnginePolicy::new(&model).unwrap();
        let mut frame = SensorFrame::boxed_zeroed();
        frame.start(policy.geometry());
        for (i, p) in frame
            .bev
            .iter_mut()
            .enumerate()
            .take(frame.header.geometry.bev_len())
        {
            *p = (i * 37 % 256) as u8;
        }
        frame.pseudo[..10].fill(0.8);
        validate_frame(&frame, &policy.geometry()).unwrap();
        let a = policy.decide(&frame).unwrap();
        let b = policy.decide(&frame).unwrap();
        assert_eq!(a, b);
        assert!((a.action as usize) < ACTIONS);
        assert_eq!(
            Some(a.action as usize),
            spikedrive_ipc::decision::argmax(&a.q)
        );
    }
}
