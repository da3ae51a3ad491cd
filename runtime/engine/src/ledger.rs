//! Op accounting: per-layer and per-frame counts of events, synaptic accumulates, MACs, neuron
//! updates and spikes, and the energy estimate with the 45 nm constants next to the dense-ANN cost
//! of the same network (docs/architecture.md §5).
//!
//! Definitions. `input_events`: nonzero inputs that reached the layer, summed over steps.
//! `synaptic_ops`: accumulates driven by spikes: the events' fan-out (exact at conv borders and
//! with stride), or for spike x spike products the coincidences. A residual count of 2 is one event
//! carrying the doubled weight (a shift, not a multiply) and costs one accumulate per connection.
//! `macs`: real multiply-accumulates (membership degrees, the analog first layer, the decoder MLP,
//! every layer of `ann`). `neuron_updates`: membrane updates of the event-driven evaluation (every
//! neuron of a layer each step; score neurons per visited row, see [`super::attention`]). All of
//! these follow the definitions, not this CPU's shortcuts: a conv position that copies the outcome
//! of an identical receptive field still counts its spikes' fan-out. `spikes`: events emitted
//! (ternary -1 and +1 alike). `neurons`: the layer's neurons; firing rate = spikes / (neurons x T).
//! `dense_macs`: the MACs of this layer in the same network run once as a dense ANN.
//!
//! The ledger every layer books into: [`Layers`], the counts of one frame, and the optional spike
//! [`Trace`].

use crate::events::Events;
use serde::Serialize;

/// 45 nm, 0.9 V energies in picojoules (Horowitz, "Computing's energy problem", ISSCC 2014).
mod energy {
    /// fp32 add (accumulate).
    pub(super) const FP32_AC_PJ: f64 = 0.9;
    /// fp32 multiply + add.
    pub(super) const FP32_MAC_PJ: f64 = 4.6;
    /// int8 add.
    pub(super) const INT8_AC_PJ: f64 = 0.03;
    /// int8 multiply + add.
    pub(super) const INT8_MAC_PJ: f64 = 0.23;
}

/// Counts of one layer (or of a whole frame) over all time steps of a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct OpCounts {
    /// Nonzero inputs received.
    pub input_events: u64,
    /// Spike-driven accumulates.
    pub synaptic_ops: u64,
    /// Multiply-accumulates.
    pub macs: u64,
    /// Membrane updates.
    pub neuron_updates: u64,
    /// Events emitted.
    pub spikes: u64,
}

impl OpCounts {
    /// Adds `other` into `self`.
    pub fn add(&mut self, other: &OpCounts) {
        self.input_events += other.input_events;
        self.synaptic_ops += other.synaptic_ops;
        self.macs += other.macs;
        self.neuron_updates += other.neuron_updates;
        self.spikes += other.spikes;
    }
}

/// One layer's counts for one frame, with its size and dense-ANN cost.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LayerOps {
    /// Layer name (tensor prefix, e.g. `bev.conv1`, or `attn.score`).
    pub name: String,
    /// Counts over the frame.
    pub counts: OpCounts,
    /// Neurons of the layer (0 for layers without neurons).
    pub neurons: u64,
    /// MACs of the layer in the dense ANN form of the network, one pass.
    pub dense_macs: u64,
    /// spikes / (neurons x T), 0 for layers without neurons.
    pub firing_rate: f64,
}

/// Energy of one frame in picojoules, event-driven vs the same network as a dense ANN.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Energy {
    /// fp32: synaptic ops x E_AC + MACs x E_MAC.
    pub fp32_pj: f64,
    /// fp32 dense ANN: dense MACs x E_MAC.
    pub ann_fp32_pj: f64,
    /// int8: synaptic ops x E_AC + MACs x E_MAC.
    pub int8_pj: f64,
    /// int8 dense ANN.
    pub ann_int8_pj: f64,
}

impl Energy {
    /// The estimate for `counts` against `dense_macs`. It ignores memory traffic and neuron
    /// updates, as the SOP x pJ convention does (see the caveats in docs/architecture.md §5).
    pub fn estimate(counts: &OpCounts, dense_macs: u64) -> Energy {
        use energy::*;
        let (ac, mac, dense) = (
            counts.synaptic_ops as f64,
            counts.macs as f64,
            dense_macs as f64,
        );
        Energy {
            fp32_pj: ac * FP32_AC_PJ + mac * FP32_MAC_PJ,
            ann_fp32_pj: dense * FP32_MAC_PJ,
            int8_pj: ac * INT8_AC_PJ + mac * INT8_MAC_PJ,
            ann_int8_pj: dense * INT8_MAC_PJ,
        }
    }
}

/// The per-layer ledger of one frame.
pub(crate) struct Layers(pub(crate) Vec<LayerOps>);

impl Layers {
    /// Adds a layer with `neurons` neurons and `dense_macs` dense cost; returns its index.
    pub(crate) fn register(&mut self, name: &str, neurons: usize, dense_macs: u64) -> usize {
        self.0.push(LayerOps {
            name: name.to_owned(),
            counts: OpCounts::default(),
            neurons: neurons as u64,
            dense_macs,
            firing_rate: 0.0,
        });
        self.0.len() - 1
    }
}

impl std::ops::Index<usize> for Layers {
    type Output = LayerOps;
    fn index(&self, i: usize) -> &LayerOps {
        &self.0[i]
    }
}

impl std::ops::IndexMut<usize> for Layers {
    fn index_mut(&mut self, i: usize) -> &mut LayerOps {
        &mut self.0[i]
    }
}

/// Every layer's output events at every step of the last frame (test and debugging aid; it
/// allocates, so it is off unless [`Engine::set_trace`](crate::Engine::set_trace) turned it on).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// `steps[layer][t]`: (index, value) events of layer `layer` (same order as
    /// [`Inference::layers`](crate::Inference::layers)) at step t; empty for layers without neurons.
    pub steps: Vec<Vec<Vec<(u32, f32)>>>,
    /// A quantized model's integer head output lambda (`head.out` summed over the steps, in its
    /// membrane units); empty for f32 models.
    pub head_output: Vec<i64>,
}

impl Trace {
    pub(crate) fn record(&mut self, layer: usize, t: usize, events: &Events) {
        self.record_pairs(layer, t, events.iter());
    }

    /// Records the (index, value) events of `layer` at step `t`.
    pub(crate) fn record_pairs(
        &mut self,
        layer: usize,
        t: usize,
        events: impl Iterator<Item = (u32, f32)>,
    ) {
        if self.steps.len() <= layer {
            self.steps.resize(layer + 1, Vec::new());
        }
        let per_step = &mut self.steps[layer];
        if per_step.len() <= t {
            per_step.resize(t + 1, Vec::new());
        }
        per_step[t] = events.collect();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_work_costs_nothing() {
        assert_eq!(Energy::estimate(&OpCounts::default(), 0), Energy::default());
    }

    #[test]
    fn energy_uses_the_45nm_constants() {
        let counts = OpCounts {
            synaptic_ops: 10,
            macs: 2,
            ..OpCounts::default()
        };
        let e = Energy::estimate(&counts, 100);
        assert!((e.fp32_pj - (9.0 + 9.2)).abs() < 1e-9);
        assert!((e.ann_fp32_pj - 460.0).abs() < 1e-9);
        assert!((e.int8_pj - (0.3 + 0.46)).abs() < 1e-9);
        assert!((e.ann_int8_pj - 23.0).abs() < 1e-9);
    }

    #[test]
    fn counts_add_fieldwise() {
        let mut a = OpCounts {
            input_events: 1,
            synaptic_ops: 2,
            macs: 3,
            neuron_updates: 4,
            spikes: 5,
        };
        a.add(&a.clone());
        assert_eq!(
            a,
            OpCounts {
                input_events: 2,
                synaptic_ops: 4,
                macs: 6,
                neuron_updates: 8,
                spikes: 10
            }
        );
    }

    #[test]
    fn trace_records_by_layer_and_step() {
        let mut trace = Trace::default();
        let mut ev = Events::with_capacity(2);
        ev.push(3, 1.0);
        trace.record(2, 1, &ev);
        assert_eq!(trace.steps.len(), 3);
        assert_eq!(trace.steps[2], vec![vec![], vec![(3, 1.0)]]);
    }
}
