//! Reading an engine trace in the dense oracles' form (shared by the engine test binaries).

use spikedrive_engine::Trace;

/// The events of layer `layer` at step `t` as a dense vector of `len` values (0 where silent, and
/// for a layer or step the trace does not hold).
pub(crate) fn dense_step(trace: &Trace, layer: usize, t: usize, len: usize) -> Vec<f32> {
    let mut dense = vec![0.0; len];
    let events = trace.steps.get(layer).and_then(|s| s.get(t));
    for &(i, v) in events.map_or(&[][..], |v| v) {
        dense[i as usize] = v;
    }
    dense
}
