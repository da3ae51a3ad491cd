//! The drive side of spikedrive: the native highway-v0 simulator advanced on a frame clock
//! ([`sim`]), the zero-copy sensor publisher that renders it into shared-memory frames and books the
//! daemon's decisions ([`publisher`]), and recordings of drives ([`recording`]).

pub mod publisher;
pub mod recording;
pub mod sim;

pub use publisher::{
    Counters, DriveSummary, FrameCounts, Publisher, PublisherConfig, Source, Status,
};
