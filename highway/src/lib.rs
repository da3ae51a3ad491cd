//! Native re-implementation of HighwayEnv's `highway-v0` scenario (highway-env 1.12.1) and the sensors
//! spikedrive's networks see: the grayscale bird's-eye view, the 2-D LiDAR, ego kinematics and the LiDAR
//! pseudo-image. No ML and no IPC live here; the behaviour follows the highway-v0 specification section
//! by section (spec §N references in the code).
//!
//! Entry point: [`Env`] (`reset(seed)`, `step(action)`, sub-step access for renderers).

pub mod action;
mod collision;
pub mod config;
pub mod env;
mod numeric;
pub mod policy;
pub mod rng;
pub mod road;
pub mod sensors;
pub mod suite;
mod traffic;
pub mod vehicle;

pub use action::{Action, InvalidAction};
pub use config::{ConfigError, HighwayConfig};
pub use env::{Env, Info, Rewards, StepOutcome};
pub use policy::{EpisodeSummary, FixedPolicy, PolicyDriver, run_episode, run_episode_observed};
pub use suite::SensorSuite;
