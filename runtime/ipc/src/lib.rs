//! Zero-copy transport between the sensor publisher and the inference daemon over iceoryx2: the
//! `#[repr(C)]` frame and decision types, the service names and QoS every participant shares, the
//! fixed-size latency statistics, and the real-time and memory requests to the host. No engine and no
//! simulator: both sides of the transport build on this crate. Timestamps are CLOCK_MONOTONIC nanoseconds so that stamps taken in different processes (Rust or
//! Python) compare directly.

pub mod decision;
pub mod frame;
pub mod host;
pub mod services;
pub mod stats;

/// CLOCK_MONOTONIC in nanoseconds: the same clock as Python's `time.monotonic_ns()` on Linux, so stamps
/// from different processes are comparable.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always available on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(
        rc, 0,
        "clock_gettime(CLOCK_MONOTONIC) cannot fail with valid arguments"
    );
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_clock_never_goes_back() {
        let a = super::monotonic_ns();
        let b = super::monotonic_ns();
        assert!(a > 0 && b >= a);
    }
}
