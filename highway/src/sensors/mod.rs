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
mod input;
pub mod kinematics;
pub mod lidar;
pub mod pseudo;
mod sprite;

pub use grayscale::{GrayscaleConfig, GrayscaleSensor};
pub use input::SensorError;
pub use kinematics::{Feature, ImuSensor, KinematicsConfig, KinematicsObservation};
pub use lidar::{LidarConfig, LidarSensor};
pub use pseudo::{PseudoImageConfig, PseudoImageSensor};
