//! The daemon's answer to one frame: a `#[repr(C)]` decision (action, Q-values, timestamps, inference
//! time, op counts) published over iceoryx2. Rejected frames get a decision too, with a non-OK status and
//! no action, so a publisher knows every frame it sent was seen.

use iceoryx2::prelude::ZeroCopySend;

/// `b"SPKDECSN"` read as a little-endian u64.
pub const DECISION_MAGIC: u64 = u64::from_le_bytes(*b"SPKDECSN");
/// Version of this layout; bump it whenever a field moves.
pub const DECISION_VERSION: u32 = 1;
/// Number of meta-actions of highway-v0's `DiscreteMetaAction.ACTIONS_ALL`
/// (`highway_env/envs/common/action.py`): LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER.
pub const ACTIONS: usize = 5;

/// Outcome of one frame, as carried in [`Decision::status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecisionStatus {
    /// Inference ran; `action` and `q` are meaningful.
    Ok,
    /// The frame failed validation; `reject_reason` indexes `FrameError::REASON_NAMES`.
    Rejected,
    /// The frame was valid but the engine reported an error (logged by the daemon).
    EngineError,
}

impl DecisionStatus {
    /// The wire value.
    pub fn code(self) -> u32 {
        match self {
            DecisionStatus::Ok => 0,
            DecisionStatus::Rejected => 1,
            DecisionStatus::EngineError => 2,
        }
    }

    /// Parses a wire value; `None` for an unknown code.
    pub fn from_code(code: u32) -> Option<DecisionStatus> {
        match code {
            0 => Some(DecisionStatus::Ok),
            1 => Some(DecisionStatus::Rejected),
            2 => Some(DecisionStatus::EngineError),
            _ => None,
        }
    }
}

/// Synaptic-op accounting of one inference, summed over layers and time steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("spikedrive::OpTotals")]
pub struct OpTotals {
    /// Synaptic accumulates (one weight added per input event and fan-out target).
    pub synaptic_ops: u64,
    /// Multiply-accumulates (membership functions, decoder, dense layers).
    pub macs: u64,
    /// Neuron state updates.
    pub neuron_updates: u64,
    /// Spikes emitted by all layers.
    pub spikes: u64,
}

/// One decision, correlated to its frame by `(stream_id, frame_id)`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("spikedrive::Decision")]
pub struct Decision {
    /// Always [`DECISION_MAGIC`].
    pub magic: u64,
    /// Always [`DECISION_VERSION`].
    pub version: u32,
    /// A [`DecisionStatus`] code.
    pub status: u32,
    /// Echo of the answered frame's `FrameHeader::stream_id`: the publisher run it came from.
    pub stream_id: u64,
    /// Echo of the answered frame's `FrameHeader::frame_id`.
    pub frame_id: u64,
    /// The chosen meta-action (argmax of `q`); meaningful only when the status is OK.
    pub action: u32,
    /// Index into `FrameError::REASON_NAMES` when the status is Rejected, else 0.
    pub reject_reason: u32,
    /// Frames of this stream that arrived after the previous decision and were dropped unprocessed
    /// because this newer one was waiting (the daemon never queues stale work).
    pub skipped_before: u64,
    /// Q-values per action (zero unless OK).
    pub q: [f32; ACTIONS],
    /// Padding, always zero (keeps the following u64 fields aligned without implicit padding).
    pub reserved: u32,
    /// Echo of the frame's `FrameHeader::capture_ns`: CLOCK_MONOTONIC [ns] when its sensors were
    /// sampled.
    pub capture_ns: u64,
    /// Echo of the frame's `FrameHeader::publish_ns`: CLOCK_MONOTONIC [ns] right before its send.
    pub publish_ns: u64,
    /// CLOCK_MONOTONIC [ns] when the daemon took the frame from the subscriber.
    pub receive_ns: u64,
    /// CLOCK_MONOTONIC [ns] right before the daemon sent this decision; `decide_ns - capture_ns` is
    /// the sensor-to-decision latency seen from the daemon.
    pub decide_ns: u64,
    /// Time spent inside the engine [ns].
    pub inference_ns: u64,
    /// What the engine computed for this frame (zero unless OK).
    pub ops: OpTotals,
}

impl Decision {
    /// The decision for a frame, with all result fields zeroed and the status OK.
    pub fn for_frame(header: &super::frame::FrameHeader, receive_ns: u64) -> Decision {
        Decision {
            magic: DECISION_MAGIC,
            version: DECISION_VERSION,
            status: DecisionStatus::Ok.code(),
            stream_id: header.stream_id,
            frame_id: header.frame_id,
            action: 0,
            reject_reason: 0,
            skipped_before: 0,
            q: [0.0; ACTIONS],
            reserved: 0,
            capture_ns: header.capture_ns,
            publish_ns: header.publish_ns,
            receive_ns,
            decide_ns: 0,
            inference_ns: 0,
            ops: OpTotals::default(),
        }
    }

    /// The decoded status, or `None` for a decision from an incompatible sender.
    pub fn decoded_status(&self) -> Option<DecisionStatus> {
        if self.magic != DECISION_MAGIC || self.version != DECISION_VERSION {
            return None;
        }
        DecisionStatus::from_code(self.status)
    }
}

/// Index of the largest Q-value; the first one wins ties (numpy's argmax rule, which the training crate
/// uses too). Returns `None` for an empty slice or when any value is NaN.
pub fn argmax(q: &[f32]) -> Option<usize> {
    if q.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mut best = 0;
    for (i, v) in q.iter().enumerate().skip(1) {
        if *v > q[best] {
            best = i;
        }
    }
    (!q.is_empty()).then_some(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{offset_of, size_of};

    #[test]
    fn argmax_of_empty_or_nan_is_none() {
        assert_eq!(argmax(&[]), None);
        assert_eq!(argmax(&[1.0, f32::NAN]), None);
    }

    #[test]
    fn argmax_first_of_ties_wins() {
        assert_eq!(argmax(&[2.0]), Some(0));
        assert_eq!(argmax(&[1.0, 3.0, 3.0, -1.0]), Some(1));
        assert_eq!(argmax(&[-5.0, -4.0, -4.5]), Some(1));
    }

    #[test]
    fn status_codes_round_trip_and_unknown_is_none() {
        for s in [
            DecisionStatus::Ok,
            DecisionStatus::Rejected,
            DecisionStatus::EngineError,
        ] {
            assert_eq!(DecisionStatus::from_code(s.code()), Some(s));
        }
        assert_eq!(DecisionStatus::from_code(3), None);
    }

    #[test]
    fn foreign_magic_decodes_to_none() {
        let header = crate::frame::SensorFrame::boxed_zeroed().header;
        let mut d = Decision::for_frame(&header, 5);
        assert_eq!(d.decoded_status(), Some(DecisionStatus::Ok));
        d.magic = 0;
        assert_eq!(d.decoded_status(), None);
    }

    #[test]
    fn layout_is_pinned() {
        // Mirrored in tools/highway_bridge.py.
        assert_eq!(offset_of!(Decision, q), 48);
        assert_eq!(offset_of!(Decision, capture_ns), 72);
        assert_eq!(offset_of!(Decision, ops), 112);
        assert_eq!(size_of::<Decision>(), 144);
    }
}
