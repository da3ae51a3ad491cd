//! Training of the MM-DSQN family (DQN) with tch/libtorch; exports to the runtime's model format.
//!
//! [`run::start`] / [`run::resume`] drive a whole run (see [`run`] for the folder layout); the pieces
//! are the networks ([`nets`]), the replay buffer ([`replay`]), the learner ([`dqn`], [`optim`]),
//! evaluation ([`eval`]) and its picture ([`curve`]), the sensors as training sees them ([`observe`]) and the export to the
//! runtime's model format ([`export`]) and back ([`import`]). Configuration: [`config`].

pub mod config;
pub mod curve;
pub mod dqn;
pub mod error;
pub mod eval;
pub mod export;
pub mod import;
pub mod nets;
pub mod observe;
pub mod optim;
pub mod replay;
pub mod rng;
pub mod run;
pub mod signal;
