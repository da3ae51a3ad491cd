//! The spiking network of every spiking variant, evaluated event by event (docs/architecture.md
//! §3, one time step); the order of operations is documented in the crate doc ([`crate`]).

use crate::attention::{AttentionShape, SpikingAttention};
use crate::conv::raster::{CHUNK_STEPS, ChunkScratch};
use crate::conv::{ConvShape, EventConv};
use crate::decoder::PopulationDecoder;
use crate::encoder::{Encoding, InputEncoder, MembershipBank, MembershipKind};
use crate::error::EngineError;
use crate::events::{Events, raster_spikes};
use crate::ledger::{Layers, Trace};
use crate::linear::{EventLinear, TokenBlock};
use crate::neuron::Lif;
use crate::simd::Simd;
use crate::tensors::Weights;
use spikedrive_model::{EncoderKind, Model, Trunk};

/// The parameters of a layer's LIF neurons and the copy of its kernel to run.
#[derive(Clone, Copy)]
struct Neurons {
    lif: Lif,
    simd: Simd,
}

/// The attention's output population (O): its input current, written by the attention, its
/// membranes and its output events.
#[derive(Clone, Debug)]
struct Population {
    simd: Simd,
    lif: Lif,
    layer: usize,
    current: Vec<f32>,
    membrane: Vec<f32>,
    flags: Vec<i8>,
    out: Events,
}

impl Population {
    fn new(Neurons { lif, simd }: Neurons, neurons: usize, layer: usize) -> Population {
        Population {
            simd,
            lif,
            layer,
            current: vec![0.0; neurons],
            membrane: vec![0.0; neurons],
            flags: vec![0; neurons],
            out: Events::with_capacity(neurons),
        }
    }

    /// One LIF step on `current`; records updates, spikes and the trace.
    fn fire(&mut self, layers: &mut Layers, trace: Option<&mut Trace>, t: usize) {
        self.out.clear();
        let spikes = self.lif.step(
            self.simd,
            &mut self.membrane,
            &self.current,
            &mut self.flags,
            0,
            &mut self.out,
        );
        fired(
            layers,
            self.layer,
            self.membrane.len(),
            spikes,
            trace,
            t,
            &self.out,
        );
    }
}

/// Counts one step of a LIF layer (`neurons` updates, `spikes` output events `out`) and records
/// the events in the trace, if tracing.
fn fired(
    layers: &mut Layers,
    layer: usize,
    neurons: usize,
    spikes: u64,
    trace: Option<&mut Trace>,
    t: usize,
    out: &Events,
) {
    let counts = &mut layers[layer].counts;
    counts.neuron_updates += neurons as u64;
    counts.spikes += spikes;
    if let Some(trace) = trace {
        trace.record(layer, t, out);
    }
}

/// A token-wise linear layer and its LIF population, run a block of whole tokens at a time
/// ([`EventLinear::fire_tokens`]).
#[derive(Clone, Debug)]
struct Synaptic {
    kernel: EventLinear,
    lif: Lif,
    layer: usize,
    membrane: Vec<f32>,
    block: TokenBlock,
    out: Events,
}

impl Synaptic {
    /// One step on the events `input`, plus `extra` (a residual added after the synaptic sum):
    /// counts the input events, the synaptic ops, the neuron updates and the spikes, and records
    /// the trace.
    fn step(
        &mut self,
        input: &Events,
        extra: Option<&Events>,
        layers: &mut Layers,
        trace: Option<&mut Trace>,
        t: usize,
    ) {
        self.out.clear();
        let step = self.kernel.fire_tokens(
            input,
            extra,
            &self.lif,
            &mut self.membrane,
            &mut self.block,
            &mut self.out,
        );
        let counts = &mut layers[self.layer].counts;
        counts.input_events += input.len() as u64;
        counts.synaptic_ops += step.synaptic_ops;
        let neurons = self.membrane.len();
        fired(
            layers,
            self.layer,
            neurons,
            step.spikes,
            trace,
            t,
            &self.out,
        );
    }
}

/// One conv layer of a trunk with its binary LIF neurons, run a chunk of steps at a time.
#[derive(Clone, Debug)]
struct ConvLayer {
    kernel: EventConv,
    lif: Lif,
    layer: usize,
    membrane: Vec<f32>,
    /// This chunk's output spikes, bit j = step t0 + j.
    raster: Vec<u8>,
    scratch: ChunkScratch,
}

/// One modality: encoder and conv stack. The trunk depends on nothing after it, so it runs a
/// chunk of up to [`CHUNK_STEPS`] steps layer by layer (each neuron still sees its steps in
/// order, so results equal the step-by-step order of the crate doc).
#[derive(Clone, Debug)]
struct TrunkNet {
    encoder: InputEncoder,
    encoder_layer: usize,
    analog: bool,
    /// This chunk's encoder spikes, bit j = step t0 + j.
    input: Vec<u8>,
    /// `analog-in`: the pixel events and the first conv's constant current.
    analog_events: Events,
    analog_current: Vec<f32>,
    convs: Vec<ConvLayer>,
    /// The last conv's spikes at one step: the embedding's input.
    tokens: Events,
    /// The copy of the token packing to run.
    simd: Simd,
}

impl TrunkNet {
    fn begin_frame(&mut self, layers: &mut Layers) {
        layers[self.encoder_layer].counts.macs += self.encoder.begin_frame();
        for conv in &mut self.convs {
            conv.membrane.fill(0.0);
        }
    }

    /// Steps `t0 .. t0 + steps` of the encoder and every conv; `last`: the frame's last chunk.
    fn chunk(
        &mut self,
        seed: u64,
        (t0, steps, last): (usize, usize, bool),
        layers: &mut Layers,
        mut trace: Option<&mut Trace>,
    ) {
        let updates = self
            .encoder
            .encode_chunk(seed, t0, steps, last, &mut self.input);
        let counts = &mut layers[self.encoder_layer].counts;
        counts.neuron_updates += updates;
        let mut input_spikes = raster_spikes(&self.input);
        if self.analog {
            if t0 == 0 {
                self.analog_current_once(layers);
            }
        } else {
            counts.spikes += input_spikes;
            record_raster(
                trace.as_deref_mut(),
                self.encoder_layer,
                t0,
                steps,
                &self.input,
            );
        }
        for i in 0..self.convs.len() {
            let (done, rest) = self.convs.split_at_mut(i);
            let conv = &mut rest[0];
            if i == 0 && self.analog {
                conv.raster.fill(0);
                for t in 0..steps {
                    let current = &self.analog_current;
                    conv.lif
                        .update_raster(&mut conv.membrane, current, &mut conv.raster, t);
                }
            } else {
                let input = done.last().map_or(&self.input, |prev| &prev.raster);
                let touched = conv.kernel.fire_chunk(
                    input,
                    steps,
                    &conv.lif,
                    &mut conv.membrane,
                    &mut conv.raster,
                    &mut conv.scratch,
                );
                let counts = &mut layers[conv.layer].counts;
                counts.input_events += input_spikes;
                counts.synaptic_ops += touched;
            }
            input_spikes = raster_spikes(&conv.raster);
            let counts = &mut layers[conv.layer].counts;
            counts.neuron_updates += (conv.membrane.len() * steps) as u64;
            counts.spikes += input_spikes;
            record_raster(trace.as_deref_mut(), conv.layer, t0, steps, &conv.raster);
        }
    }

    /// `analog-in`: the first conv's current from the pixel values, one dense pass per frame
    /// (the input is constant), counted as MACs.
    fn analog_current_once(&mut self, layers: &mut Layers) {
        self.encoder.analog_events(&mut self.analog_events);
        let conv = &self.convs[0];
        conv.kernel.reset_current(&mut self.analog_current);
        let counts = &mut layers[conv.layer].counts;
        counts.input_events += self.analog_events.len() as u64;
        counts.macs += conv
            .kernel
            .scatter(&self.analog_events, &mut self.analog_current);
    }

    /// Loads the last conv's spikes of step j of the chunk into [`TrunkNet::tokens`].
    fn load_tokens(&mut self, j: usize) {
        let last = self.convs.last().expect("a trunk has at least one conv");
        self.tokens.clear();
        self.tokens
            .push_raster_step(self.simd, &last.raster, j as u32, 0);
    }
}

/// Records the spikes of each step of a chunk raster in the trace, if tracing.
fn record_raster(trace: Option<&mut Trace>, layer: usize, t0: usize, steps: usize, raster: &[u8]) {
    let Some(trace) = trace else {
        return;
    };
    // Tracing allocates anyway.
    let mut events = Events::with_capacity(raster.len());
    for j in 0..steps {
        events.clear();
        events.push_raster_step(Simd::Portable, raster, j as u32, 0);
        trace.record(layer, t0 + j, &events);
    }
}

/// Every spiking variant's network with its preallocated per-frame state.
#[derive(Clone, Debug)]
pub(crate) struct SpikingNet {
    time_steps: usize,
    bev: TrunkNet,
    lidar: TrunkNet,
    embed_bev: Synaptic,
    embed_lidar: Synaptic,
    q: Synaptic,
    k: Synaptic,
    v: Synaptic,
    attention: SpikingAttention,
    score_layer: usize,
    score_trace: Events,
    o: Population,
    proj: Synaptic,
    residual: Events,
    ffn1: Synaptic,
    ffn2: Synaptic,
    head: Synaptic,
    out: EventLinear,
    out_layer: usize,
    y: Vec<f32>,
    lambda: Vec<f32>,
    decoder: Option<(PopulationDecoder, usize)>,
}

impl SpikingNet {
    /// Builds the network of a spiking `model`, registering its layers in `layers`; its kernels
    /// run the copies `simd` selects.
    pub(crate) fn new(
        model: &Model,
        layers: &mut Layers,
        simd: Simd,
    ) -> Result<SpikingNet, EngineError> {
        let w = Weights(model);
        let g = model.geometry();
        let neuron = model
            .manifest()
            .neuron
            .as_ref()
            .ok_or_else(|| EngineError::Unsupported {
                reason: format!(
                    "spiking variant {} without neuron parameters",
                    model.variant()
                ),
            })?;
        let time_steps = neuron.time_steps;
        if g.head_dim > i8::MAX as usize {
            // Scores are summed in i8.
            return Err(EngineError::Unsupported {
                reason: format!("head_dim {} above 127", g.head_dim),
            });
        }
        if time_steps > u8::MAX as usize - 1 {
            return Err(EngineError::Unsupported {
                reason: format!("{time_steps} time steps (at most 254)"),
            });
        }
        let binary = Neurons {
            lif: Lif::binary(neuron.tau_m, neuron.threshold),
            simd,
        };
        let ternary = Neurons {
            lif: Lif::ternary(neuron.tau_m, neuron.threshold, neuron.threshold_neg),
            simd,
        };
        let (d, nq, nk) = (g.embed, g.lidar.tokens, g.bev.tokens);
        let bev = build_trunk(model, &w, &g.bev, 0, binary, layers)?;
        let lidar = build_trunk(model, &w, &g.lidar, 1, binary, layers)?;
        let embed_bev = linear(&w, "embed.bev", nk, binary, layers, true)?;
        let embed_lidar = linear(&w, "embed.lidar", nq, binary, layers, true)?;
        let q = linear(&w, "attn.q", nq, ternary, layers, false)?;
        let k = linear(&w, "attn.k", nk, ternary, layers, false)?;
        let v = linear(&w, "attn.v", nk, binary, layers, false)?;
        let shape = AttentionShape {
            heads: g.heads,
            head_dim: g.head_dim,
            queries: nq,
            keys: nk,
        };
        let attention = SpikingAttention::new(
            shape,
            simd,
            binary.lif.beta,
            neuron.threshold,
            neuron.attention_scale,
        );
        let score_layer = layers.register("attn.score", shape.score_neurons(), shape.dense_macs());
        let o = Population::new(
            binary,
            nq * d,
            layers.register("attn.av", nq * d, shape.dense_macs()),
        );
        let proj = linear(&w, "attn.o", nq, binary, layers, false)?;
        let ffn1 = linear(&w, "ffn.1", nq, binary, layers, false)?;
        let ffn2 = linear(&w, "ffn.2", nq, binary, layers, false)?;
        let head = linear(&w, "head.hidden", 1, binary, layers, false)?;
        let out = EventLinear::new(
            "head.out",
            1,
            w.get("head.out.weight")?,
            w.get("head.out.bias")?,
            None,
        )?;
        let out_layer = layers.register("head.out", 0, out.dense_macs());
        let decoder = match g.decoder {
            Some(p) => {
                let dec = PopulationDecoder::new(
                    p.population,
                    w.get("decoder.1.weight")?,
                    w.get("decoder.1.bias")?,
                    w.get("decoder.2.weight")?,
                    w.get("decoder.2.bias")?,
                )?;
                let layer = layers.register("decoder", 0, dec.macs(g.actions));
                Some((dec, layer))
            }
            None => None,
        };
        Ok(SpikingNet {
            time_steps,
            bev,
            lidar,
            embed_bev,
            embed_lidar,
            q,
            k,
            v,
            attention,
            score_layer,
            score_trace: Events::with_capacity(0),
            o,
            proj,
            residual: Events::with_capacity(nq * d),
            ffn1,
            ffn2,
            head,
            y: vec![0.0; out.output_len()],
            lambda: vec![0.0; out.output_len()],
            out,
            out_layer,
            decoder,
        })
    }

    /// Time steps per frame.
    pub(crate) fn time_steps(&self) -> usize {
        self.time_steps
    }

    /// The picture buffers of the two encoders (BEV, pseudo-image), values in [0, 1].
    pub(crate) fn pixels_mut(&mut self) -> (&mut [f32], &mut [f32]) {
        (
            self.bev.encoder.pixels_mut(),
            self.lidar.encoder.pixels_mut(),
        )
    }

    /// Runs one frame on the pictures already in [`SpikingNet::pixels_mut`] and writes the
    /// Q-values into `q`.
    pub(crate) fn run(
        &mut self,
        seed: u64,
        q: &mut [f32],
        layers: &mut Layers,
        mut trace: Option<&mut Trace>,
    ) {
        self.begin_frame(layers, trace.is_some());
        for t0 in (0..self.time_steps).step_by(CHUNK_STEPS) {
            let steps = CHUNK_STEPS.min(self.time_steps - t0);
            let chunk = (t0, steps, t0 + steps == self.time_steps);
            self.bev.chunk(seed, chunk, layers, trace.as_deref_mut());
            self.lidar.chunk(seed, chunk, layers, trace.as_deref_mut());
            for j in 0..steps {
                self.step(t0 + j, j, layers, trace.as_deref_mut());
            }
        }
        match &mut self.decoder {
            Some((dec, layer)) => {
                dec.decode(&self.lambda, q);
                layers[*layer].counts.macs += dec.macs(q.len());
            }
            None => q.copy_from_slice(&self.lambda),
        }
    }

    fn begin_frame(&mut self, layers: &mut Layers, tracing: bool) {
        self.bev.begin_frame(layers);
        self.lidar.begin_frame(layers);
        for layer in [
            &mut self.embed_bev,
            &mut self.embed_lidar,
            &mut self.q,
            &mut self.k,
            &mut self.v,
            &mut self.proj,
            &mut self.ffn1,
            &mut self.ffn2,
            &mut self.head,
        ] {
            layer.membrane.fill(0.0);
        }
        self.o.membrane.fill(0.0);
        self.attention.begin_frame();
        self.lambda.fill(0.0);
        let score_neurons = self.attention.shape().score_neurons();
        if tracing && self.score_trace.capacity() < score_neurons {
            self.score_trace = Events::with_capacity(score_neurons);
        }
    }

    /// Step t (step j of the trunk's chunk) of everything after the trunks.
    fn step(&mut self, t: usize, j: usize, layers: &mut Layers, mut trace: Option<&mut Trace>) {
        self.bev.load_tokens(j);
        self.lidar.load_tokens(j);
        let tr = &mut trace;
        self.embed_bev
            .step(&self.bev.tokens, None, layers, tr.as_deref_mut(), t);
        self.embed_lidar
            .step(&self.lidar.tokens, None, layers, tr.as_deref_mut(), t);
        let (e1, e2) = (&self.embed_bev.out, &self.embed_lidar.out);
        for (layer, input) in [(&mut self.q, e2), (&mut self.k, e1), (&mut self.v, e1)] {
            layer.step(input, None, layers, tr.as_deref_mut(), t);
        }
        self.attend(t, layers, tr.as_deref_mut());
        self.proj
            .step(&self.o.out, None, layers, tr.as_deref_mut(), t);
        merge_counts(&self.proj.out, &self.embed_lidar.out, &mut self.residual);
        self.ffn1
            .step(&self.residual, None, layers, tr.as_deref_mut(), t);
        let residual = Some(&self.residual);
        self.ffn2
            .step(&self.ffn1.out, residual, layers, tr.as_deref_mut(), t);
        // The residual's additions count as synaptic ops of F.
        layers[self.ffn2.layer].counts.synaptic_ops += self.residual.len() as u64;
        self.head
            .step(&self.ffn2.out, None, layers, tr.as_deref_mut(), t);
        self.readout(layers);
    }

    fn attend(&mut self, t: usize, layers: &mut Layers, mut trace: Option<&mut Trace>) {
        let score_trace = trace.is_some().then_some(&mut self.score_trace);
        if let Some(st) = &score_trace {
            debug_assert!(st.is_empty());
        }
        let step = self.attention.step(
            t,
            &self.q.out,
            &self.k.out,
            &self.v.out,
            &mut self.o.current,
            score_trace,
        );
        let counts = &mut layers[self.score_layer].counts;
        counts.input_events += step.query_events;
        counts.synaptic_ops += step.score_ops;
        counts.neuron_updates += step.score_updates;
        counts.spikes += step.score_spikes;
        let av = &mut layers[self.o.layer].counts;
        av.input_events += step.score_spikes;
        av.synaptic_ops += step.value_ops;
        if let Some(trace) = trace.as_deref_mut() {
            trace.record(self.score_layer, t, &self.score_trace);
            self.score_trace.clear();
        }
        self.o.fire(layers, trace, t);
    }

    /// `y_t = W_out G_t + b_out`, accumulated into lambda.
    fn readout(&mut self, layers: &mut Layers) {
        let input = &self.head.out;
        self.out.reset_current(&mut self.y);
        let touched = self.out.scatter(input, &mut self.y);
        let counts = &mut layers[self.out_layer].counts;
        counts.input_events += input.len() as u64;
        counts.synaptic_ops += touched;
        for (l, &y) in self.lambda.iter_mut().zip(&self.y) {
            *l += y;
        }
    }
}

/// R = Z + E2 as spike counts: merges two ascending event lists, summing values at equal indices.
fn merge_counts(a: &Events, b: &Events, out: &mut Events) {
    out.clear();
    let (mut ia, mut ib) = (a.iter().peekable(), b.iter().peekable());
    loop {
        let next = match (ia.peek(), ib.peek()) {
            (Some(&(i, x)), Some(&(j, y))) if i == j => {
                ia.next();
                ib.next();
                (i, x + y)
            }
            (Some(&(i, _)), Some(&(j, _))) if i < j => ia.next().expect("peeked"),
            (Some(_), Some(_)) | (None, Some(_)) => ib.next().expect("peeked"),
            (Some(_), None) => ia.next().expect("peeked"),
            (None, None) => return,
        };
        out.push(next.0, next.1);
    }
}

/// The trunk of `stream` (0: BEV, 1: pseudo-image) with its convs' neurons.
fn build_trunk(
    model: &Model,
    w: &Weights,
    trunk: &Trunk,
    stream: u64,
    Neurons { lif, simd }: Neurons,
    layers: &mut Layers,
) -> Result<TrunkNet, EngineError> {
    let prefix = if stream == 0 { "bev" } else { "lidar" };
    let first = trunk
        .convs
        .first()
        .ok_or_else(|| EngineError::Unsupported {
            reason: format!("{prefix} trunk without convolutions"),
        })?;
    let elements = first.input[0] * first.input[1] * trunk.sensor_channels;
    let encoding = encoding(model, w, prefix, trunk.sensor_channels, stream)?;
    let analog = matches!(encoding, Encoding::Analog);
    let encoder = InputEncoder::new(encoding, elements, trunk.sensor_channels);
    let encoder_layer = layers.register(
        if stream == 0 { "enc.bev" } else { "enc.lidar" },
        encoder.neurons(),
        0,
    );
    let input = vec![0; encoder.output_len()];
    let mut convs: Vec<ConvLayer> = Vec::with_capacity(trunk.convs.len());
    for shape in &trunk.convs {
        let cs = ConvShape {
            in_channels: shape.in_channels,
            out_channels: shape.out_channels,
            kernel: shape.kernel,
            stride: shape.stride,
            input: shape.input,
        };
        let kernel = EventConv::new(
            &shape.name,
            cs,
            w.get(&format!("{}.weight", shape.name))?,
            w.get(&format!("{}.bias", shape.name))?,
        )?;
        let neurons = kernel.output_len();
        let layer = layers.register(&shape.name, neurons, cs.dense_macs(kernel.output()));
        convs.push(ConvLayer {
            lif,
            layer,
            membrane: vec![0.0; neurons],
            raster: vec![0; neurons],
            scratch: kernel.chunk_scratch(simd),
            kernel,
        });
    }
    let (first, last) = (&convs[0].kernel, &convs[convs.len() - 1].kernel);
    let (analog_events, analog_current) = if analog {
        (
            Events::with_capacity(elements),
            vec![0.0; first.output_len()],
        )
    } else {
        (Events::with_capacity(0), Vec::new())
    };
    Ok(TrunkNet {
        encoder,
        encoder_layer,
        analog,
        input,
        analog_events,
        analog_current,
        tokens: Events::with_capacity(last.output_len()),
        convs,
        simd,
    })
}

fn encoding(
    model: &Model,
    w: &Weights,
    prefix: &str,
    channels: usize,
    stream: u64,
) -> Result<Encoding, EngineError> {
    let enc = &model.manifest().encoder;
    let kind = match enc.kind {
        EncoderKind::Analog => return Ok(Encoding::Analog),
        EncoderKind::Rate => return Ok(Encoding::Rate { stream }),
        EncoderKind::Triangular => MembershipKind::Triangular,
        EncoderKind::Gaussian => MembershipKind::Gaussian,
    };
    let name = format!("enc.{prefix}.mf");
    let count = enc.mf_count.ok_or_else(|| EngineError::Unsupported {
        reason: "membership encoder without mf_count".into(),
    })?;
    let threshold = enc.if_threshold.ok_or_else(|| EngineError::Unsupported {
        reason: "membership encoder without if_threshold".into(),
    })?;
    let bank = MembershipBank::new(&name, kind, channels, count, w.get(&name)?)?;
    Ok(Encoding::Membership(bank, threshold as f32))
}

fn linear(
    w: &Weights,
    name: &str,
    tokens: usize,
    Neurons { lif, simd }: Neurons,
    layers: &mut Layers,
    positional: bool,
) -> Result<Synaptic, EngineError> {
    let kernel = EventLinear::from_model(w, name, tokens, positional)?;
    let neurons = kernel.output_len();
    Ok(Synaptic {
        lif,
        layer: layers.register(name, neurons, kernel.dense_macs()),
        membrane: vec![0.0; neurons],
        block: TokenBlock::new(&kernel, simd),
        out: Events::with_capacity(neurons),
        kernel,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(pairs: &[(u32, f32)]) -> Events {
        let mut e = Events::with_capacity(pairs.len().max(1));
        for &(i, v) in pairs {
            e.push(i, v);
        }
        e
    }

    #[test]
    fn merge_of_nothing_is_empty() {
        let mut out = Events::with_capacity(4);
        merge_counts(&ev(&[]), &ev(&[]), &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn merge_sums_coincident_spikes() {
        let mut out = Events::with_capacity(8);
        merge_counts(
            &ev(&[(1, 1.0), (4, 1.0), (9, 1.0)]),
            &ev(&[(0, 1.0), (4, 1.0), (10, 1.0)]),
            &mut out,
        );
        assert_eq!(out.indices(), &[0, 1, 4, 9, 10]);
        assert_eq!(out.values(), &[1.0, 1.0, 2.0, 1.0, 1.0]);
    }
}
