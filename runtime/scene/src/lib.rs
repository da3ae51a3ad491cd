//! What a model sees of the simulator: the one adapter from a model's policy frequency and sensor
//! geometry (its manifest or preset) to the native highway-v0 configuration and sensors. Training,
//! `spikedrive eval` and the sensor publisher all build their simulator through this crate, so a model
//! is driven the same way wherever it runs.
//!
//! # The frequency rule
//! highway-v0 simulates at 15 Hz and decides at 1 Hz (`highway_env/envs/highway_env.py`,
//! `HighwayEnv.default_config`: `simulation_frequency` 15, `policy_frequency` 1). A policy step must be a
//! whole number of simulation sub-steps (`AbstractEnv._simulate` runs
//! `simulation_frequency // policy_frequency` of them), so the simulation frequency stays 15 Hz when the
//! policy frequency divides it and is otherwise raised to the smallest multiple of the policy frequency
//! above 15 Hz (a 10 Hz policy simulates at 20 Hz). Policy frequencies must be whole numbers of Hz.
//!
//! # The sensors
//! [`SensorRig`] holds the three sensors a model reads: the grayscale bird's-eye view with the ego at
//! the picture's centre (`highway_env/envs/common/observation.py`, `GrayscaleObservation` with
//! `centering_position` [0.5, 0.5]), the LiDAR with normalised distances (`LidarObservation`,
//! `normalize` true), and the LiDAR pseudo-image rasterised from that scan (docs/highway-v0.md).

use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, LidarConfig, LidarSensor, PseudoImageConfig,
    PseudoImageSensor, SensorError,
};
use spikedrive_highway::{ConfigError, Env, HighwayConfig};
use spikedrive_model::SensorGeometry;

/// highway-v0's simulation frequency [Hz] (`HighwayEnv.default_config`).
pub const HIGHWAY_SIMULATION_FREQUENCY: u32 = 15;

/// Highest policy frequency accepted [Hz]: a sanity bound, far above any vehicle's decision rate.
pub const MAX_POLICY_FREQUENCY: u32 = 1000;

/// Ego position in the BEV as a fraction of (first, second) extent: centred.
pub const BEV_CENTERING: [f64; 2] = [0.5, 0.5];

/// Why a model's scene cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The policy frequency is not a whole number of Hz in 1..=[`MAX_POLICY_FREQUENCY`].
    #[error("policy frequency {0} Hz is not a whole number of Hz in 1..={MAX_POLICY_FREQUENCY}")]
    PolicyFrequency(f64),
    /// The resulting highway-v0 configuration is invalid.
    #[error("invalid highway-v0 configuration")]
    Config(#[from] ConfigError),
    /// A sensor of the geometry cannot be built.
    #[error("sensors of the model's geometry")]
    Sensor(#[from] SensorError),
}

/// highway-v0's configuration for a model that decides at `policy_frequency` Hz (see the module
/// docs for the frequency rule); every other value is highway-v0's default.
pub fn highway_config(policy_frequency: f64) -> Result<HighwayConfig, SceneError> {
    let whole = policy_frequency.fract() == 0.0;
    if !(whole && (1.0..=f64::from(MAX_POLICY_FREQUENCY)).contains(&policy_frequency)) {
        return Err(SceneError::PolicyFrequency(policy_frequency));
    }
    let policy = policy_frequency as u32;
    let config = HighwayConfig {
        simulation_frequency: HIGHWAY_SIMULATION_FREQUENCY.div_ceil(policy) * policy,
        policy_frequency: policy,
        ..HighwayConfig::default()
    };
    config.validate()?;
    Ok(config)
}

/// One observation of a [`SensorRig`], in the layouts the engine reads.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// BEV pixels, [first][second][channel], 0..=255.
    pub bev: Vec<u8>,
    /// LiDAR scan, [ray][distance, relative velocity], normalised (the pseudo-image's input).
    pub scan: Vec<f32>,
    /// Pseudo-image occupancy, [first][second], in [0, 1].
    pub pseudo: Vec<f32>,
}

/// The sensors of one model geometry.
#[derive(Debug, Clone)]
pub struct SensorRig {
    bev: GrayscaleSensor,
    lidar: LidarSensor,
    pseudo: PseudoImageSensor,
}

impl SensorRig {
    /// The sensors of `geometry`.
    pub fn new(geometry: &SensorGeometry) -> Result<SensorRig, SceneError> {
        let bev = GrayscaleSensor::new(GrayscaleConfig {
            observation_shape: geometry.bev.size,
            scaling: geometry.bev.scaling,
            centering_position: BEV_CENTERING,
            stack_size: geometry.bev.channels,
        })?;
        let lidar_config = LidarConfig {
            cells: geometry.lidar.cells,
            maximum_range: geometry.lidar.range,
            normalize: true,
        };
        let lidar = LidarSensor::new(lidar_config.clone())?;
        let pseudo = PseudoImageSensor::new(
            PseudoImageConfig {
                size: geometry.pseudo.size,
                cell_size: geometry.pseudo.cell,
            },
            lidar_config,
        )?;
        Ok(SensorRig { bev, lidar, pseudo })
    }

    /// Bytes of one BEV picture.
    pub fn bev_len(&self) -> usize {
        self.bev.len()
    }

    /// Values of one LiDAR scan as [`SensorRig::render`] writes it.
    pub fn scan_len(&self) -> usize {
        self.lidar.len()
    }

    /// Cells of one pseudo-image.
    pub fn pseudo_len(&self) -> usize {
        self.pseudo.len()
    }

    /// Zeroed buffers of the right sizes.
    pub fn observation(&self) -> Observation {
        Observation {
            bev: vec![0; self.bev_len()],
            scan: vec![0.0; self.scan_len()],
            pseudo: vec![0.0; self.pseudo_len()],
        }
    }

    /// Renders the env's current scene into caller buffers (each of its sensor's length): the BEV, the
    /// LiDAR scan and the pseudo-image drawn from that scan.
    pub fn render(
        &self,
        env: &Env,
        bev: &mut [u8],
        scan: &mut [f32],
        pseudo: &mut [f32],
    ) -> Result<(), SensorError> {
        self.bev.render(env.road(), env.vehicles(), bev)?;
        self.lidar.observe(env.vehicles(), scan)?;
        self.pseudo.render(scan, env.ego(), pseudo)
    }

    /// Renders the env's current scene into `obs` (made by [`SensorRig::observation`]).
    pub fn observe(&self, env: &Env, obs: &mut Observation) -> Result<(), SensorError> {
        self.render(env, &mut obs.bev, &mut obs.scan, &mut obs.pseudo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spikedrive_model::Preset;

    #[test]
    fn simulation_frequency_is_15_hz_or_the_next_multiple_of_the_policy_frequency() {
        let freq = |pf| {
            let c = highway_config(pf).unwrap();
            (c.simulation_frequency, c.policy_frequency)
        };
        assert_eq!(freq(1.0), (15, 1));
        assert_eq!(freq(3.0), (15, 3));
        assert_eq!(freq(5.0), (15, 5));
        assert_eq!(freq(10.0), (20, 10));
        assert_eq!(freq(15.0), (15, 15));
        assert_eq!(freq(20.0), (20, 20));
        assert_eq!(freq(1000.0), (1000, 1000));
    }

    #[test]
    fn fractional_zero_and_absurd_policy_frequencies_are_refused() {
        for pf in [0.0, 2.5, -1.0, 1001.0, f64::NAN, f64::INFINITY] {
            let err = highway_config(pf).unwrap_err();
            assert!(matches!(err, SceneError::PolicyFrequency(_)), "{pf}: {err}");
        }
    }

    #[test]
    fn every_preset_gets_a_valid_scene() {
        for name in Preset::shipped_names() {
            let preset = Preset::by_name(name).unwrap();
            let config = highway_config(preset.policy_frequency)
                .unwrap_or_else(|e| panic!("preset {name}: {e}"));
            assert_eq!(
                f64::from(config.policy_frequency),
                preset.policy_frequency,
                "preset {name} decides at its own frequency"
            );
            assert!(config.simulation_frequency >= HIGHWAY_SIMULATION_FREQUENCY);
            let rig = SensorRig::new(&preset.sensors).unwrap();
            let g = &preset.sensors;
            assert_eq!(
                rig.bev_len(),
                g.bev.size[0] * g.bev.size[1] * g.bev.channels
            );
            assert_eq!(rig.pseudo_len(), g.pseudo.size[0] * g.pseudo.size[1]);
            assert_eq!(
                rig.scan_len(),
                2 * g.lidar.cells,
                "[ray][distance, velocity]"
            );
        }
    }

    #[test]
    fn a_rendered_scene_shows_the_road_and_nearby_traffic() {
        let preset = Preset::by_name("tiny").unwrap();
        let rig = SensorRig::new(&preset.sensors).unwrap();
        let mut env = Env::new(highway_config(preset.policy_frequency).unwrap()).unwrap();
        env.reset(Some(0));
        let mut obs = rig.observation();
        rig.observe(&env, &mut obs).unwrap();
        assert!(obs.bev.iter().any(|&p| p != 0), "the BEV shows the road");
        let distances = || obs.scan.iter().step_by(2);
        assert!(distances().all(|d| (0.0..=1.0).contains(d)));
        assert!(distances().any(|&d| d < 1.0), "some ray hits a vehicle");
        assert!(obs.pseudo.iter().all(|p| (0.0..=1.0).contains(p)));
    }
}
