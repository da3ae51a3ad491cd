//! Observers that render the scene into caller-provided buffers, with no allocation per call.
