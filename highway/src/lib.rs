//! Native re-implementation of HighwayEnv's `highway-v0` scenario (highway-env 1.12.1) and the sensors
//! spikedrive's networks see: the grayscale bird's-eye view, the 2-D LiDAR, ego kinematics and the LiDAR
//! pseudo-image. No ML and no IPC live here. docs/highway-v0.md says, part by part, which HighwayEnv
//! module and function each module reproduces and how it is checked against the real package; the
//! code cites HighwayEnv's names (`highway_env/...`, `Class.method`) and that document's sections.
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
