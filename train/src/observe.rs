//! The training view of the simulator: the sensors of a preset's geometry (BEV picture, LiDAR, its
//! pseudo-image) built once, rendering one observation of an [`Env`] into caller buffers. Acting and
//! evaluation use the exact f32 pseudo-image (what the runtime receives); the replay stores it
//! quantised to u8 (see `replay`).

use spikedrive_highway::env::Env;
use spikedrive_highway::sensors::SensorError;
use spikedrive_model::SensorGeometry;
use spikedrive_scene::{SceneError, SensorRig};

use crate::replay::quantise;

/// Sensors of one geometry plus their scratch buffers.
#[derive(Debug)]
pub struct Observer {
    rig: SensorRig,
    scan: Vec<f32>,
}

impl Observer {
    /// Sensors for `geometry` ([`spikedrive_scene::SensorRig`]: the ones the runtime is fed by).
    pub fn new(geometry: &SensorGeometry) -> Result<Observer, SceneError> {
        let rig = SensorRig::new(geometry)?;
        Ok(Observer {
            scan: vec![0.0; rig.scan_len()],
            rig,
        })
    }

    /// Bytes of one BEV frame.
    pub fn bev_len(&self) -> usize {
        self.rig.bev_len()
    }

    /// Cells of one pseudo-image.
    pub fn pseudo_len(&self) -> usize {
        self.rig.pseudo_len()
    }

    /// Renders the BEV into `bev` and the pseudo-image, f32 in [0, 1], into `pseudo`.
    pub fn observe(
        &mut self,
        env: &Env,
        bev: &mut [u8],
        pseudo: &mut [f32],
    ) -> Result<(), SensorError> {
        self.rig.render(env, bev, &mut self.scan, pseudo)
    }

    /// As [`Observer::observe`], also writing the pseudo-image quantised to u8 (for the replay)
    /// into `quantised`.
    pub fn observe_quantised(
        &mut self,
        env: &Env,
        bev: &mut [u8],
        pseudo: &mut [f32],
        quantised: &mut [u8],
    ) -> Result<(), SensorError> {
        self.observe(env, bev, pseudo)?;
        for (q, &p) in quantised.iter_mut().zip(pseudo.iter()) {
            *q = quantise(p);
        }
        Ok(())
    }
}
