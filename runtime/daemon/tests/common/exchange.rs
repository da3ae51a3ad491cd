//! Sending one frame to a daemon and waiting for its decision, for the daemon's tests and
//! `benches/latency.rs`.

use std::time::Duration;

use spikedrive_ipc::decision::Decision;
use spikedrive_ipc::frame::SensorFrame;
use spikedrive_ipc::monotonic_ns;
use spikedrive_ipc::services::{Receiver, Sender};

/// Sends a copy of `src` (capture and publish times set now), notifies, and returns the next
/// decision; panics if none comes within 10 s.
pub(crate) fn exchange(
    frames: &Sender<SensorFrame>,
    decisions: &Receiver<Decision>,
    src: &SensorFrame,
) -> Decision {
    let mut sample = frames.publisher.loan_uninit().unwrap();
    let f = SensorFrame::zeroed_in_place(sample.payload_mut());
    f.header = src.header;
    f.kinematics = src.kinematics;
    f.bev = src.bev;
    f.pseudo = src.pseudo;
    f.lidar = src.lidar;
    f.header.capture_ns = monotonic_ns();
    f.header.publish_ns = monotonic_ns();
    // SAFETY: zeroed_in_place initialised the whole payload.
    unsafe { sample.assume_init() }.send().unwrap();
    frames.notify().unwrap();
    loop {
        decisions.wait(Duration::from_secs(10)).unwrap();
        if let Some(d) = decisions.subscriber.receive().unwrap() {
            return *d.payload();
        }
    }
}
