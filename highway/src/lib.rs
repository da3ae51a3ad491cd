//! Native re-implementation of HighwayEnv's `highway-v0` scenario (highway-env 1.12.1) and the sensors
//! spikedrive's networks see: the grayscale bird's-eye view, the 2-D LiDAR, ego kinematics and the LiDAR
//! pseudo-image. No ML and no IPC live here; the behaviour follows `docs/highway-v0.md` section by section.

pub mod road;
pub mod sensors;
pub mod vehicle;
