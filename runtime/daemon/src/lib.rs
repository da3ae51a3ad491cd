//! The on-board inference daemon: [`serve`] is its loop (frames in over iceoryx2, one decision out per
//! frame, robust to bad frames and publisher restarts), generic over a [`Policy`]; [`EnginePolicy`] is
//! the policy that runs a model through the event-driven engine; [`anticipate`] holds what the loop does
//! before each expected frame.

pub mod anticipate;
mod engine_policy;
pub mod serve;

pub use anticipate::{Anticipation, LeadBy};
pub use engine_policy::{EnginePolicy, EnginePolicyError};
pub use serve::{
    Daemon, DaemonConfig, DaemonError, DaemonSummary, Policy, PolicyOutput, StopReason,
    WARM_UP_FRAMES, warm_up_frame,
};
