//! Observers that render the scene into caller-provided buffers, with no allocation per call.
//!
//! Every sensor is built once from a validated configuration (`new` returns a [`SensorError`] for a
//! bad one) and then writes one observation of a scene into a slice the caller owns, whose length must
//! be exactly the sensor's `len()`. A scene is the [`Road`](crate::road::Road) and `road.vehicles` in
//! HighwayEnv order, the ego at index 0. Nothing here draws random numbers or keeps state between calls.
//!
//! - [`grayscale`]: HighwayEnv's `GrayscaleObservation` (the bird's-eye view), pixel-exact
//!   (docs/highway-v0.md §10.1).
//! - [`lidar`]: HighwayEnv's `LidarObservation` (docs/highway-v0.md §10.2).
//! - [`kinematics`]: HighwayEnv's `KinematicObservation` and the ego "IMU" reading
//!   (docs/highway-v0.md §10.3).
//! - [`pseudo`]: spikedrive's LiDAR pseudo-image (docs/highway-v0.md §10.4).
//!
//! ```
//! use spikedrive_highway::road::Road;
//! use spikedrive_highway::sensors::{
//!     GrayscaleConfig, GrayscaleSensor, LidarConfig, LidarSensor, PseudoImageConfig, PseudoImageSensor,
//! };
//! use spikedrive_highway::vehicle::{Vehicle, VehicleKind};
//!
//! let road = Road { lanes_count: 4, speed_limit: 30.0 };
//! let car = |kind, x: f64, speed| Vehicle { kind, position: [x, 12.0], heading: 0.0, speed, crashed: false };
//! let scene = [car(VehicleKind::Ego, 180.0, 25.0), car(VehicleKind::Idm, 200.0, 22.0)];
//!
//! let bev = GrayscaleSensor::new(GrayscaleConfig::paper())?;
//! let mut frame = vec![0u8; bev.len()]; // [x][y], the ego at pixel (64, 64)
//! bev.render(&road, &scene, &mut frame)?;
//!
//! let lidar = LidarSensor::new(LidarConfig::paper())?;
//! let mut scan = vec![0f32; lidar.len()]; // [ray][distance, radial velocity] / 60 m
//! lidar.observe(&scene, &mut scan)?;
//! assert_eq!(scan[..2], [17.5 / 60.0, -3.0 / 60.0]); // ray 0 meets the car's rear 17.5 m ahead
//!
//! let pseudo = PseudoImageSensor::new(PseudoImageConfig::paper(), LidarConfig::paper())?;
//! let mut grid = vec![0f32; pseudo.len()]; // [row along x][column along y], values in [0, 1]
//! pseudo.render(&scan, &scene[0], &mut grid)?;
//! # Ok::<(), spikedrive_highway::sensors::SensorError>(())
//! ```

pub mod grayscale;
pub mod kinematics;
pub mod lidar;
pub mod pseudo;
mod sprite;

pub use grayscale::{GrayscaleConfig, GrayscaleSensor};
pub use kinematics::{Feature, ImuSensor, KinematicsConfig, KinematicsObservation};
pub use lidar::{LidarConfig, LidarSensor};
pub use pseudo::{PseudoImageConfig, PseudoImageSensor};

use crate::vehicle::{Vehicle, VehicleKind};

/// Why a sensor could not be built or could not observe a scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    /// The configuration is outside what the sensor supports.
    #[error("{sensor}: invalid configuration: {reason}")]
    InvalidConfig {
        /// The sensor that refused it: "grayscale", "lidar", "kinematics" or "pseudo-image".
        sensor: &'static str,
        /// Which parameter is out of range, usually with its value and the accepted range.
        reason: String,
    },
    /// The output (or input) buffer does not have the length the sensor needs.
    #[error("{sensor}: buffer holds {actual} values, expected {expected}")]
    BufferLength {
        /// The sensor that was called.
        sensor: &'static str,
        /// The sensor's `len()`: the number of values one observation has.
        expected: usize,
        /// The length of the slice the caller passed.
        actual: usize,
    },
    /// The vehicle slice is empty or does not start with the ego.
    #[error("{sensor}: the scene must start with the ego vehicle (vehicles[0].kind == Ego)")]
    MissingEgo {
        /// The sensor that was called.
        sensor: &'static str,
    },
    /// The scene or an input observation holds a value the sensor cannot use (NaN, infinity).
    #[error("{sensor}: invalid input: {reason}")]
    InvalidInput {
        /// The sensor that was called.
        sensor: &'static str,
        /// Which value is not finite: a vehicle or a LiDAR reading (by index), or the ego state.
        reason: String,
    },
}

/// Fails with [`SensorError::BufferLength`] unless `actual == expected`.
pub(crate) fn check_len(
    sensor: &'static str,
    expected: usize,
    actual: usize,
) -> Result<(), SensorError> {
    if actual == expected {
        Ok(())
    } else {
        Err(SensorError::BufferLength {
            sensor,
            expected,
            actual,
        })
    }
}

/// The ego of a scene, after checking that `vehicles[0]` is the ego and that every vehicle's state is
/// finite (a NaN position would otherwise turn into silent garbage pixels or rays).
pub(crate) fn scene_ego<'a>(
    sensor: &'static str,
    vehicles: &'a [Vehicle],
) -> Result<&'a Vehicle, SensorError> {
    let ego = vehicles
        .first()
        .filter(|v| v.kind == VehicleKind::Ego)
        .ok_or(SensorError::MissingEgo { sensor })?;
    if let Some((i, _)) = vehicles.iter().enumerate().find(|(_, v)| !is_finite(v)) {
        return Err(SensorError::InvalidInput {
            sensor,
            reason: format!("vehicle {i} has a non-finite position, heading or speed"),
        });
    }
    Ok(ego)
}

fn is_finite(v: &Vehicle) -> bool {
    v.position[0].is_finite()
        && v.position[1].is_finite()
        && v.heading.is_finite()
        && v.speed.is_finite()
}

/// Velocity without slip, `speed · (cos h, sin h)` (`Vehicle.velocity`).
pub(crate) fn velocity(v: &Vehicle) -> [f64; 2] {
    [v.speed * v.heading.cos(), v.speed * v.heading.sin()]
}

/// Shorthand for an [`SensorError::InvalidConfig`].
pub(crate) fn invalid_config(sensor: &'static str, reason: impl Into<String>) -> SensorError {
    SensorError::InvalidConfig {
        sensor,
        reason: reason.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle(kind: VehicleKind, x: f64) -> Vehicle {
        Vehicle {
            kind,
            position: [x, 0.0],
            heading: 0.0,
            speed: 20.0,
            crashed: false,
        }
    }

    #[test]
    fn empty_scene_has_no_ego() {
        assert_eq!(
            scene_ego("t", &[]),
            Err(SensorError::MissingEgo { sensor: "t" })
        );
    }

    #[test]
    fn first_vehicle_must_be_the_ego() {
        let scene = [
            vehicle(VehicleKind::Idm, 0.0),
            vehicle(VehicleKind::Ego, 1.0),
        ];
        assert_eq!(
            scene_ego("t", &scene),
            Err(SensorError::MissingEgo { sensor: "t" })
        );
    }

    #[test]
    fn non_finite_state_is_rejected() {
        let scene = [
            vehicle(VehicleKind::Ego, 0.0),
            vehicle(VehicleKind::Idm, f64::NAN),
        ];
        assert!(matches!(
            scene_ego("t", &scene),
            Err(SensorError::InvalidInput { .. })
        ));
    }

    #[test]
    fn valid_scene_returns_the_ego() {
        let scene = [
            vehicle(VehicleKind::Ego, 3.0),
            vehicle(VehicleKind::Idm, 1.0),
        ];
        assert_eq!(scene_ego("t", &scene).map(|v| v.position[0]), Ok(3.0));
    }

    #[test]
    fn buffer_length_mismatch_is_reported() {
        assert_eq!(check_len("t", 4, 4), Ok(()));
        assert_eq!(
            check_len("t", 4, 3),
            Err(SensorError::BufferLength {
                sensor: "t",
                expected: 4,
                actual: 3
            })
        );
    }
}
