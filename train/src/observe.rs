//! The training view of the simulator: the sensors of a preset's geometry (BEV picture, LiDAR, its
//! pseudo-image) built once, rendering one observation of an [`Env`] into caller buffers. Acting and
//! evaluation use the exact f32 pseudo-image (what the runtime receives); the replay stores it
//! quantised to u8 (see `replay`).

use spikedrive_highway::env::Env;
use spikedrive_highway::sensors::SensorError;
use spikedrive_highway::sensors::grayscale::{GrayscaleConfig, GrayscaleSensor};
use spikedrive_highway::sensors::lidar::{LidarConfig, LidarSensor};
use spikedrive_highway::sensors::pseudo::{PseudoImageConfig, PseudoImageSensor};
use spikedrive_runtime::model::SensorGeometry;

use crate::replay::quantise;

/// Ego-centred BEV, as DESIGN.md's sensors section specifies (the paper preset centres the ego).
const BEV_CENTRE: [f64; 2] = [0.5, 0.5];

/// Sensors of one geometry plus their scratch buffers.
#[derive(Debug)]
pub struct Observer {
    bev: GrayscaleSensor,
    lidar: LidarSensor,
    pseudo: PseudoImageSensor,
    scan: Vec<f32>,
}

impl Observer {
    /// Sensors for `geometry` (one BEV channel, LiDAR normalised as HighwayEnv's default).
    pub fn new(geometry: &SensorGeometry) -> Result<Observer, SensorError> {
        let bev = GrayscaleSensor::new(GrayscaleConfig {
            observation_shape: geometry.bev.size,
            scaling: geometry.bev.scaling,
            centering_position: BEV_CENTRE,
            stack_size: geometry.bev.channels,
        })?;
        let lidar_cfg = LidarConfig {
            cells: geometry.lidar.cells,
            maximum_range: geometry.lidar.range,
            normalize: true,
        };
        let lidar = LidarSensor::new(lidar_cfg.clone())?;
        let pseudo = PseudoImageSensor::new(
            PseudoImageConfig {
                size: geometry.pseudo.size,
                cell_size: geometry.pseudo.cell,
            },
            lidar_cfg,
        )?;
        Ok(Observer {
            scan: vec![0.0; lidar.len()],
            bev,
            lidar,
            pseudo,
        })
    }

    /// Bytes of one BEV frame.
    pub fn bev_len(&self) -> usize {
        self.bev.len()
    }

    /// Cells of one pseudo-image.
    pub fn pseudo_len(&self) -> usize {
        self.pseudo.len()
    }

    /// Renders the BEV into `bev` and the pseudo-image, f32 in [0, 1], into `pseudo`.
    pub fn observe(
        &mut self,
        env: &Env,
        bev: &mut [u8],
        pseudo: &mut [f32],
    ) -> Result<(), SensorError> {
        self.bev.render(env.road(), env.vehicles(), bev)?;
        self.lidar.observe(env.vehicles(), &mut self.scan)?;
        self.pseudo.render(&self.scan, env.ego(), pseudo)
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
