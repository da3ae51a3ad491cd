//! The runtime's event-driven engine as the daemon's [`Policy`]: the model's sensor geometry becomes the
//! geometry frames must have, and each valid frame's BEV and pseudo-image prefixes go straight from
//! shared memory into the engine (no copy). The rate encoder's per-frame seed is the frame id, so a
//! replayed drive gets the same decisions.

use super::daemon::{Policy, PolicyOutput};
use super::decision::{ACTIONS, OpTotals};
use super::frame::{SensorFrame, SensorGeometry};
use crate::engine::{Engine, EngineError, FrameInput};
use crate::model::{self, Model};

/// Why a model cannot drive the daemon.
#[derive(Debug, thiserror::Error)]
pub enum EnginePolicyError {
    #[error("the model's {sensor} has {channels} channels; frames carry exactly one")]
    Channels {
        sensor: &'static str,
        channels: usize,
    },
    #[error("the model's sensor geometry does not fit a frame: {0}")]
    Geometry(#[from] super::frame::FrameError),
    #[error("the model has {0} actions; decisions carry highway-v0's {ACTIONS}")]
    Actions(usize),
    #[error("a sensor size does not fit in 32 bits")]
    TooLarge,
    #[error(transparent)]
    Engine(#[from] EngineError),
}

impl SensorGeometry {
    /// The frame geometry of a model's sensors (one channel each, sizes as the manifest states).
    pub fn of_model(sensors: &model::SensorGeometry) -> Result<SensorGeometry, EnginePolicyError> {
        for (sensor, channels) in [
            ("BEV", sensors.bev.channels),
            ("pseudo-image", sensors.pseudo.channels),
        ] {
            if channels != 1 {
                return Err(EnginePolicyError::Channels { sensor, channels });
            }
        }
        let dim = |v: usize| u32::try_from(v).map_err(|_| EnginePolicyError::TooLarge);
        let geometry = SensorGeometry {
            bev_width: dim(sensors.bev.size[0])?,
            bev_height: dim(sensors.bev.size[1])?,
            pseudo_width: dim(sensors.pseudo.size[0])?,
            pseudo_height: dim(sensors.pseudo.size[1])?,
            lidar_cells: dim(sensors.lidar.cells)?,
            bev_scaling: sensors.bev.scaling as f32,
            pseudo_cell: sensors.pseudo.cell as f32,
            lidar_range: sensors.lidar.range as f32,
        };
        geometry.check_fits()?;
        Ok(geometry)
    }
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
    use crate::ipc::frame::validate_frame;
    use crate::model::{Preset, Variant};

    #[test]
    fn multi_channel_sensors_are_refused() {
        let mut preset = Preset::by_name("tiny").unwrap();
        preset.sensors.bev.channels = 3;
        let err = SensorGeometry::of_model(&preset.sensors).unwrap_err();
        assert!(
            matches!(
                err,
                EnginePolicyError::Channels {
                    sensor: "BEV",
                    channels: 3
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn paper_geometry_fills_the_frame_exactly() {
        let g = SensorGeometry::of_model(&Preset::by_name("paper").unwrap().sensors).unwrap();
        use crate::ipc::frame::{BEV_CAPACITY, LIDAR_CAPACITY, PSEUDO_CAPACITY};
        assert_eq!(
            (g.bev_len(), g.pseudo_len(), g.lidar_len()),
            (BEV_CAPACITY, PSEUDO_CAPACITY, LIDAR_CAPACITY)
        );
    }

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
        assert_eq!(Some(a.action as usize), crate::ipc::decision::argmax(&a.q));
    }
}
