//! The paper's multimodal sensor suite (paper §VI-A) on an [`Env`], at the paper preset's sizes
//! (docs/highway-v0.md §10): the 128×128 grayscale BEV at 2 px/m, the 800-ray 60 m LiDAR, kinematics
//! with heading plus the ego IMU, and the 150×150 LiDAR pseudo-image at 0.5 m, with every observation
//! buffer allocated once.

use crate::env::Env;
use crate::sensors::{
    GrayscaleConfig, GrayscaleSensor, ImuSensor, KinematicsConfig, KinematicsObservation,
    LidarConfig, LidarSensor, PseudoImageConfig, PseudoImageSensor, SensorError,
};

/// All four sensors and their latest observations. `observe` is allocation-free.
#[derive(Debug, Clone)]
pub struct SensorSuite {
    gray: GrayscaleSensor,
    lidar: LidarSensor,
    kinematics: KinematicsObservation,
    imu: ImuSensor,
    pseudo: PseudoImageSensor,
    gray_obs: Vec<u8>,
    lidar_obs: Vec<f32>,
    kinematics_obs: Vec<f32>,
    imu_obs: Vec<f32>,
    pseudo_obs: Vec<f32>,
}

impl SensorSuite {
    /// The paper preset of every sensor.
    pub fn paper() -> Result<Self, SensorError> {
        let gray = GrayscaleSensor::new(GrayscaleConfig::paper())?;
        let lidar = LidarSensor::new(LidarConfig::paper())?;
        let kinematics = KinematicsObservation::new(KinematicsConfig::with_heading())?;
        let pseudo = PseudoImageSensor::new(PseudoImageConfig::paper(), LidarConfig::paper())?;
        let imu = ImuSensor;
        Ok(Self {
            gray_obs: vec![0; gray.len()],
            lidar_obs: vec![0.0; lidar.len()],
            kinematics_obs: vec![0.0; kinematics.len()],
            imu_obs: vec![0.0; imu.len()],
            pseudo_obs: vec![0.0; pseudo.len()],
            gray,
            lidar,
            kinematics,
            imu,
            pseudo,
        })
    }

    /// Clears the grey frame stack, as HighwayEnv does at every reset.
    pub fn reset(&mut self) {
        self.gray_obs.fill(0);
    }

    /// Observes the env's current scene with every sensor.
    pub fn observe(&mut self, env: &Env) -> Result<(), SensorError> {
        let (road, vehicles) = (env.road(), env.vehicles());
        self.gray.render(road, vehicles, &mut self.gray_obs)?;
        self.lidar.observe(vehicles, &mut self.lidar_obs)?;
        self.kinematics
            .observe(road, vehicles, &mut self.kinematics_obs)?;
        self.imu.observe(vehicles, &mut self.imu_obs)?;
        self.pseudo
            .render(&self.lidar_obs, env.ego(), &mut self.pseudo_obs)
    }

    /// The bird's-eye-view sensor, for its configuration and buffer lengths.
    pub fn grayscale(&self) -> &GrayscaleSensor {
        &self.gray
    }

    /// The LiDAR sensor, for its configuration (rays, range) and ray directions.
    pub fn lidar(&self) -> &LidarSensor {
        &self.lidar
    }

    /// The pseudo-image sensor, for its grid configuration.
    pub fn pseudo_image(&self) -> &PseudoImageSensor {
        &self.pseudo
    }

    /// Grey stack, uint8 `[k][x][y]` (oldest frame first).
    pub fn grayscale_obs(&self) -> &[u8] {
        &self.gray_obs
    }

    /// LiDAR scan `[ray][distance, radial velocity]`, normalised by the range.
    pub fn lidar_obs(&self) -> &[f32] {
        &self.lidar_obs
    }

    /// Kinematics table `[vehicle][presence, x, y, vx, vy, heading]`.
    pub fn kinematics_obs(&self) -> &[f32] {
        &self.kinematics_obs
    }

    /// Ego IMU reading (see [`ImuSensor`]).
    pub fn imu_obs(&self) -> &[f32] {
        &self.imu_obs
    }

    /// Pseudo-image `[row (x)][col (y)]`, values in [0, 1].
    pub fn pseudo_obs(&self) -> &[f32] {
        &self.pseudo_obs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::HighwayConfig;

    #[test]
    fn observes_a_scene_into_every_buffer() {
        let config = HighwayConfig {
            vehicles_count: 5,
            ..Default::default()
        };
        let mut env = Env::new(config).expect("valid");
        env.reset(Some(0));
        let mut suite = SensorSuite::paper().expect("paper preset is valid");
        suite.observe(&env).expect("valid scene");
        assert_eq!(suite.grayscale_obs().len(), 128 * 128);
        assert!(
            suite.grayscale_obs().iter().any(|&p| p != 0),
            "the BEV is drawn"
        );
        assert_eq!(suite.lidar_obs().len(), 800 * 2);
        assert!(
            suite.pseudo_obs().iter().any(|&v| v > 0.0),
            "the ego footprint is drawn"
        );
        suite.reset();
        assert!(suite.grayscale_obs().iter().all(|&p| p == 0));
    }
}
