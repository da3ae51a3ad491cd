//! Helpers the daemon's integration tests share.

pub(crate) mod exchange;
