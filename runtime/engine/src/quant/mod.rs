//! The network of a quantized model (format version 2; `runtime/model/FORMAT.md`, "Quantized
//! models"; docs/quantization.md): the order of operations of every spiking variant (crate doc),
//! in integers from the encoder's pixels to the head's output. Only the two ends touch floats:
//! the pseudo-image's f32 values are converted to fixed point once per frame, and the head's
//! integer output lambda (summed over T in i64) is turned into f32 by its scale for the f32
//! decoder (or directly into the Q-values of `fuzzy-nodec`).
//!
//! Layers are registered under the f32 network's names and in its order, and count their work
//! by the same definitions (`crate::ledger`), so the two ledgers compare layer by layer.

mod attention;
mod encoder;
mod lane;
mod layer;
mod raster;

use attention::IntAttention;
use encoder::IntEncoder;
use layer::{IntLinear, IntNeurons, Rest, Spikes, Sums, merge_counts};
use raster::{MAX_STEPS, RasterConv, Word, step_events};

use crate::attention::AttentionShape;
use crate::decoder::PopulationDecoder;
use crate::error::EngineError;
use crate::ledger::{Layers, Trace};
use crate::simd::Simd;
use spikedrive_model::{Model, QuantTensors, Quantization, Trunk};

/// A token-wise linear layer with its neurons and ledger index.
#[derive(Clone, Debug)]
struct Synaptic {
    kernel: IntLinear,
    neurons: IntNeurons,
    layer: usize,
}

/// One trunk convolution and its ledger index.
#[derive(Clone, Debug)]
struct TrunkConv {
    kernel: RasterConv,
    layer: usize,
}

/// One modality: encoder and conv stack, run over the whole frame before the other layers (they
/// depend on it, it on nothing after it), and the last conv's spikes of the current step.
#[derive(Clone, Debug)]
struct IntTrunk {
    encoder: IntEncoder,
    encoder_layer: usize,
    convs: Vec<TrunkConv>,
    rasters: TrunkRasters,
    tokens: Spikes,
    /// The copy of the tokens' packing to run.
    simd: Simd,
}

/// A trunk's rasters of the frame, the encoder's and then each conv's: bytes when the frame's
/// steps fit (an eighth of the memory of words, and the trunk's layers are the network's
/// largest), else u64 words. One width for the whole trunk, so that each conv reads and writes
/// rasters of the same width.
#[derive(Clone, Debug)]
enum TrunkRasters {
    Bytes(Vec<Vec<u8>>),
    Words(Vec<Vec<u64>>),
}

impl IntTrunk {
    /// Makes the first conv sum its input per pixel class where it can, and the encoder write
    /// the classes then (`raster::classes`).
    fn sum_first_conv_by_class(&mut self, steps: usize) {
        let (Some((trains, of_byte)), Some(first)) =
            (self.encoder.class_trains(), self.convs.first_mut())
        else {
            return;
        };
        if first.kernel.sum_by_class(&trains, steps) {
            self.encoder.write_classes(of_byte);
        }
    }
}

impl TrunkRasters {
    /// Rasters of `steps` steps for layers of `neurons` neurons each.
    fn new(neurons: &[usize], steps: usize) -> TrunkRasters {
        fn layers<W: Word>(neurons: &[usize]) -> Vec<Vec<W>> {
            neurons.iter().map(|&n| vec![W::default(); n]).collect()
        }
        if steps <= u8::BITS as usize {
            TrunkRasters::Bytes(layers(neurons))
        } else {
            TrunkRasters::Words(layers(neurons))
        }
    }

    /// The spikes of step `t` of the last layer into `tokens`.
    fn last_step(&self, simd: Simd, tokens: &mut Spikes, t: usize) {
        match self {
            TrunkRasters::Bytes(r) => tokens.set_step(simd, r.last().map_or(&[], Vec::as_slice), t),
            TrunkRasters::Words(r) => tokens.set_step(simd, r.last().map_or(&[], Vec::as_slice), t),
        }
    }
}

/// The integer network with its preallocated per-frame state.
#[derive(Clone, Debug)]
pub(crate) struct QuantNet {
    time_steps: usize,
    /// The model's membrane shift (fraction bits below one weight unit).
    shift: u32,
    /// Pseudo-image value -> units of 2^-16: lidar_input_scale * 2^16.
    pseudo_unit: f64,
    bev: IntTrunk,
    lidar: IntTrunk,
    embed_bev: Synaptic,
    embed_lidar: Synaptic,
    q: Synaptic,
    k: Synaptic,
    v: Synaptic,
    attention: IntAttention,
    score_layer: usize,
    score_trace: Spikes,
    o: IntNeurons,
    o_layer: usize,
    proj: Synaptic,
    residual: Spikes,
    residual_unit: Vec<i32>,
    ffn1: Synaptic,
    ffn2: Synaptic,
    head: Synaptic,
    out: IntLinear,
    out_bias: Vec<i32>,
    out_sums: Sums,
    out_layer: usize,
    /// The head's output summed over the frame's steps, membrane units of `head.out`.
    lambda: Vec<i64>,
    /// Per output row: scale / 2^shift, the real value of one unit of lambda.
    lambda_unit: Vec<f64>,
    lambda_f32: Vec<f32>,
    decoder: Option<(PopulationDecoder, usize)>,
}

/// The resting current of a token-wise linear layer's neurons.
#[derive(Clone, Copy)]
enum RestKind {
    /// Its bias.
    Bias,
    /// Bias plus its positional term per token.
    Positional,
    /// Its bias, per neuron: a residual is added to it step by step.
    Residual,
}

/// Reads a quantized model's tensors and builds its layers.
struct Builder<'a> {
    simd: Simd,
    /// Time steps per frame.
    steps: usize,
    model: &'a Model,
    store: &'a QuantTensors,
    params: &'a Quantization,
}

impl Builder<'_> {
    fn i32(&self, name: &str) -> Result<&[i32], EngineError> {
        Ok(self.store.i32(name)?)
    }

    /// The token-wise linear layer `name` over `tokens` tokens on inputs of magnitude at most
    /// `max_value`, with the resting currents `rest`.
    fn linear(
        &self,
        name: &str,
        (tokens, max_value): (usize, i8),
        rest: RestKind,
        layers: &mut Layers,
    ) -> Result<Synaptic, EngineError> {
        let bias = self.i32(&format!("{name}.bias"))?;
        let weight = self.store.i8(&format!("{name}.weight"))?;
        let kernel = IntLinear::new(self.simd, weight, bias.len(), tokens, max_value)?;
        let m = kernel.outputs();
        let per_neuron = || (0..tokens * m).map(|i| bias[i % m]).collect::<Vec<_>>();
        let rest = match rest {
            RestKind::Bias => Rest::Channel(bias.to_vec()),
            RestKind::Residual => Rest::Neuron(per_neuron()),
            RestKind::Positional => {
                let mut rest = per_neuron();
                for (r, &p) in rest.iter_mut().zip(self.i32(&format!("{name}.pos"))?) {
                    *r += p;
                }
                Rest::Neuron(rest)
            }
        };
        let threshold = self.i32(&format!("{name}.threshold"))?;
        let negative = self.store.i32(&format!("{name}.threshold_neg")).ok();
        let neurons = IntNeurons::new(
            self.simd,
            (self.params.leak, self.params.membrane_shift),
            (tokens * m, m),
            rest,
            (threshold, negative),
            kernel.flushes(),
        );
        let dense = (tokens * kernel.inputs() * m) as u64;
        Ok(Synaptic {
            neurons,
            layer: layers.register(name, tokens * m, dense),
            kernel,
        })
    }

    fn trunk(
        &self,
        trunk: &Trunk,
        prefix: &str,
        pixels: usize,
        layers: &mut Layers,
    ) -> Result<IntTrunk, EngineError> {
        let count = self.model.geometry().mf_count.unwrap_or(1);
        let encoder = IntEncoder::new(
            pixels,
            trunk.sensor_channels,
            count,
            self.i32(&format!("enc.{prefix}.mf"))?,
            self.params.if_threshold,
        );
        let encoder_layer = layers.register(&format!("enc.{prefix}"), encoder.neurons(), 0);
        let mut convs = Vec::with_capacity(trunk.convs.len());
        // The encoder's neurons, then each conv's.
        let mut neurons = vec![encoder.neurons()];
        for shape in &trunk.convs {
            let tensor = |kind: &str| format!("{}.{kind}", shape.name);
            let kernel = RasterConv::new(
                (self.simd, self.params.leak, self.params.membrane_shift),
                shape,
                self.store.i8(&tensor("weight"))?,
                self.i32(&tensor("bias"))?,
                self.i32(&tensor("threshold"))?,
            )?;
            let n = kernel.output_len();
            let k2 = shape.kernel * shape.kernel;
            let dense = (n * shape.in_channels * k2) as u64;
            convs.push(TrunkConv {
                kernel,
                layer: layers.register(&shape.name, n, dense),
            });
            neurons.push(n);
        }
        Ok(IntTrunk {
            rasters: TrunkRasters::new(&neurons, self.steps),
            tokens: Spikes::with_capacity(neurons.last().copied().unwrap_or(0)),
            encoder,
            encoder_layer,
            convs,
            simd: self.simd,
        })
    }
}

impl QuantNet {
    /// Builds the integer network of a quantized `model`, registering its layers in `layers`.
    /// The kernels run the copies `simd` selects.
    pub(crate) fn new(
        model: &Model,
        layers: &mut Layers,
        simd: Simd,
    ) -> Result<QuantNet, EngineError> {
        let unsupported = |reason: String| EngineError::Unsupported { reason };
        let store = model
            .quantized()
            .ok_or_else(|| unsupported("not a quantized model".into()))?;
        let params = store.params();
        let m = model.manifest();
        let neuron = m
            .neuron
            .as_ref()
            .ok_or_else(|| unsupported("quantized model without neuron parameters".into()))?;
        if neuron.time_steps > MAX_STEPS {
            return Err(unsupported(format!(
                "{} time steps (the integer engine runs at most {MAX_STEPS})",
                neuron.time_steps
            )));
        }
        let b = Builder {
            simd,
            steps: neuron.time_steps,
            model,
            store,
            params,
        };
        let g = model.geometry();
        let pixels = |size: [usize; 2], channels: usize| size[0] * size[1] * channels;
        let mut bev = b.trunk(
            &g.bev,
            "bev",
            pixels(m.sensors.bev.size, m.sensors.bev.channels),
            layers,
        )?;
        let mut lidar = b.trunk(
            &g.lidar,
            "lidar",
            pixels(m.sensors.pseudo.size, m.sensors.pseudo.channels),
            layers,
        )?;
        let (d, nq, nk) = (g.embed, g.lidar.tokens, g.bev.tokens);
        let embed_bev = b.linear("embed.bev", (nk, 1), RestKind::Positional, layers)?;
        let embed_lidar = b.linear("embed.lidar", (nq, 1), RestKind::Positional, layers)?;
        let q = b.linear("attn.q", (nq, 1), RestKind::Bias, layers)?;
        let k = b.linear("attn.k", (nk, 1), RestKind::Bias, layers)?;
        let v = b.linear("attn.v", (nk, 1), RestKind::Bias, layers)?;
        let shape = AttentionShape {
            heads: g.heads,
            head_dim: g.head_dim,
            queries: nq,
            keys: nk,
        };
        let attention = IntAttention::new(
            simd,
            shape,
            params.leak,
            params.membrane_shift,
            params.score_threshold,
        )?;
        let score_layer = layers.register("attn.score", shape.score_neurons(), shape.dense_macs());
        // O's sums are the attention's counts, in the wide sums.
        let o = IntNeurons::new(
            simd,
            (params.leak, params.membrane_shift),
            (nq * d, d),
            Rest::Channel(vec![0; d]),
            (&[params.value_threshold], None),
            true,
        );
        let o_layer = layers.register("attn.av", nq * d, shape.dense_macs());
        let proj = b.linear("attn.o", (nq, 1), RestKind::Bias, layers)?;
        // Its input is the residual R = Z + E2: counts up to 2.
        let ffn1 = b.linear("ffn.1", (nq, 2), RestKind::Bias, layers)?;
        let ffn2 = b.linear("ffn.2", (nq, 1), RestKind::Residual, layers)?;
        let head = b.linear("head.hidden", (1, 1), RestKind::Bias, layers)?;
        let out_bias = b.i32("head.out.bias")?.to_vec();
        let out = IntLinear::new(simd, store.i8("head.out.weight")?, out_bias.len(), 1, 1)?;
        let out_layer = layers.register("head.out", 0, (out.inputs() * out.outputs()) as u64);
        let unit = f64::from(1u32 << params.membrane_shift);
        let lambda_unit = store
            .f32("head.out.scale")?
            .iter()
            .map(|&s| f64::from(s) / unit)
            .collect();
        let decoder = match g.decoder {
            Some(p) => {
                let w = |name: &str| model.tensor(name).map(|t| t.data.as_slice());
                let dec = PopulationDecoder::new(
                    p.population,
                    w("decoder.1.weight")?,
                    w("decoder.1.bias")?,
                    w("decoder.2.weight")?,
                    w("decoder.2.bias")?,
                )?;
                let layer = layers.register("decoder", 0, dec.macs(g.actions));
                Some((dec, layer))
            }
            None => None,
        };
        let input_unit = f64::from(1u32 << params.input_fraction_bits);
        let bev_scale = m.encoder.bev_input_scale * input_unit;
        // BEV byte b is the pixel round(b * bev_input_scale * 2^16).
        let pixel_of_byte = std::array::from_fn(|b| (b as f64 * bev_scale).round() as i32);
        bev.encoder.read_bytes(&pixel_of_byte, neuron.time_steps);
        // Pseudo-image pixels are in 0..=2^16 (values in [0, 1] after scaling).
        lidar
            .encoder
            .tabulate(0..=input_unit as i32, neuron.time_steps);
        for trunk in [&mut bev, &mut lidar] {
            trunk.sum_first_conv_by_class(neuron.time_steps);
        }
        let rows = out_bias.len();
        let out_sums = Sums::new(rows, out.flushes());
        Ok(QuantNet {
            time_steps: neuron.time_steps,
            shift: params.membrane_shift,
            pseudo_unit: m.encoder.lidar_input_scale * input_unit,
            bev,
            lidar,
            embed_bev,
            embed_lidar,
            q,
            k,
            v,
            attention,
            score_layer,
            score_trace: Spikes::default(),
            o,
            o_layer,
            proj,
            residual: Spikes::with_capacity(nq * d),
            residual_unit: b.i32("ffn.2.residual")?.to_vec(),
            ffn1,
            ffn2,
            head,
            out,
            out_bias,
            out_sums,
            out_layer,
            lambda: vec![0; rows],
            lambda_unit,
            lambda_f32: vec![0.0; rows],
            decoder,
        })
    }

    /// Time steps per frame.
    pub(crate) fn time_steps(&self) -> usize {
        self.time_steps
    }

    /// Runs one frame (inputs already validated by the engine) and writes the Q-values into `q`.
    /// The trace, if given, gets every layer's spikes and the integer head output.
    pub(crate) fn run(
        &mut self,
        bev: &[u8],
        pseudo: &[f32],
        q: &mut [f32],
        layers: &mut Layers,
        mut trace: Option<&mut Trace>,
    ) {
        // The BEV encoder reads bytes (its trains per byte value are tabled at load).
        for (p, &b) in self.bev.encoder.pixels.iter_mut().zip(bev) {
            *p = i32::from(b);
        }
        for (p, &v) in self.lidar.encoder.pixels.iter_mut().zip(pseudo) {
            // v is in [0, 1] after scaling (checked by the engine): x is in 0..=2^16.
            *p = round_half_up(f64::from(v) * self.pseudo_unit);
        }
        self.begin_frame();
        for trunk in [&mut self.bev, &mut self.lidar] {
            trunk_frame(trunk, self.time_steps, layers, trace.as_deref_mut());
        }
        for t in 0..self.time_steps {
            self.step(t, layers, trace.as_deref_mut());
        }
        for ((l, &n), unit) in self
            .lambda_f32
            .iter_mut()
            .zip(&self.lambda)
            .zip(&self.lambda_unit)
        {
            *l = (n as f64 * unit) as f32;
        }
        match &mut self.decoder {
            Some((dec, layer)) => {
                dec.decode(&self.lambda_f32, q);
                layers[*layer].counts.macs += dec.macs(q.len());
            }
            None => q.copy_from_slice(&self.lambda_f32),
        }
        if let Some(trace) = trace {
            trace.head_output.clone_from(&self.lambda);
        }
    }

    fn begin_frame(&mut self) {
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
            layer.neurons.reset();
        }
        self.o.reset();
        self.attention.begin_frame();
        self.lambda.fill(0);
    }

    /// Step t of the whole network.
    fn step(&mut self, t: usize, layers: &mut Layers, mut trace: Option<&mut Trace>) {
        let tr = &mut trace;
        for trunk in [&mut self.bev, &mut self.lidar] {
            trunk.rasters.last_step(trunk.simd, &mut trunk.tokens, t);
        }
        linear_step(
            &mut self.embed_bev,
            &self.bev.tokens,
            None,
            t,
            layers,
            tr.as_deref_mut(),
        );
        let lidar_tokens = &self.lidar.tokens;
        linear_step(
            &mut self.embed_lidar,
            lidar_tokens,
            None,
            t,
            layers,
            tr.as_deref_mut(),
        );
        let (e1, e2) = (&self.embed_bev.neurons.out, &self.embed_lidar.neurons.out);
        for (layer, input) in [(&mut self.q, e2), (&mut self.k, e1), (&mut self.v, e1)] {
            linear_step(layer, input, None, t, layers, tr.as_deref_mut());
        }
        self.attend(t, layers, tr.as_deref_mut());
        linear_step(
            &mut self.proj,
            &self.o.out,
            None,
            t,
            layers,
            tr.as_deref_mut(),
        );
        merge_counts(
            &self.proj.neurons.out,
            &self.embed_lidar.neurons.out,
            &mut self.residual,
        );
        linear_step(
            &mut self.ffn1,
            &self.residual,
            None,
            t,
            layers,
            tr.as_deref_mut(),
        );
        let residual = Some((&self.residual, self.residual_unit.as_slice()));
        let ffn1_out = &self.ffn1.neurons.out;
        linear_step(
            &mut self.ffn2,
            ffn1_out,
            residual,
            t,
            layers,
            tr.as_deref_mut(),
        );
        // The residual's additions count as synaptic ops of F.
        layers[self.ffn2.layer].counts.synaptic_ops += self.residual.len() as u64;
        linear_step(
            &mut self.head,
            &self.ffn2.neurons.out,
            None,
            t,
            layers,
            tr.as_deref_mut(),
        );
        self.readout(layers);
    }

    fn attend(&mut self, t: usize, layers: &mut Layers, trace: Option<&mut Trace>) {
        let score_trace = trace.is_some().then_some(&mut self.score_trace);
        let inputs = (
            &self.q.neurons.out,
            &self.k.neurons.out,
            &self.v.neurons.out,
        );
        let step = self
            .attention
            .step(t, inputs, &mut self.o.sums.wide, score_trace);
        let counts = &mut layers[self.score_layer].counts;
        counts.input_events += step.query_events;
        counts.synaptic_ops += step.score_ops;
        counts.neuron_updates += step.score_updates;
        counts.spikes += step.score_spikes;
        let av = &mut layers[self.o_layer].counts;
        av.input_events += step.score_spikes;
        av.synaptic_ops += step.value_ops;
        let spikes = self.o.fire(None);
        booked(layers, self.o_layer, self.o.len(), spikes);
        if let Some(trace) = trace {
            trace.record_pairs(self.score_layer, t, self.score_trace.pairs());
            self.score_trace.clear();
            trace.record_pairs(self.o_layer, t, self.o.out.pairs());
        }
    }

    /// `y_t = W_out G_t + b_out` in membrane units, summed into lambda.
    fn readout(&mut self, layers: &mut Layers) {
        let input = &self.head.neurons.out;
        let ops = self.out.scatter(input, &mut self.out_sums);
        let counts = &mut layers[self.out_layer].counts;
        counts.input_events += input.len() as u64;
        counts.synaptic_ops += ops;
        let shift = self.shift;
        for (i, (l, &b)) in self.lambda.iter_mut().zip(&self.out_bias).enumerate() {
            *l += i64::from((self.out_sums.take(i) << shift) + b);
        }
    }
}

/// Books one step of a neuron layer: `neurons` updates and `spikes` spikes.
fn booked(layers: &mut Layers, layer: usize, neurons: usize, spikes: u64) {
    let counts = &mut layers[layer].counts;
    counts.neuron_updates += neurons as u64;
    counts.spikes += spikes;
}

/// All `steps` of one trunk: the encoder's rasters, then each conv on the rasters before.
fn trunk_frame(trunk: &mut IntTrunk, steps: usize, layers: &mut Layers, trace: Option<&mut Trace>) {
    let IntTrunk {
        encoder,
        encoder_layer,
        convs,
        rasters,
        ..
    } = trunk;
    let trunk = (encoder, *encoder_layer, &mut convs[..]);
    match rasters {
        TrunkRasters::Bytes(r) => trunk_frame_on(trunk, r, steps, layers, trace),
        TrunkRasters::Words(r) => trunk_frame_on(trunk, r, steps, layers, trace),
    }
}

/// [`trunk_frame`] on rasters of type `W`: `rasters[0]` the encoder's, `rasters[i + 1]` conv i's.
fn trunk_frame_on<W: Word>(
    (encoder, encoder_layer, convs): (&mut IntEncoder, usize, &mut [TrunkConv]),
    rasters: &mut [Vec<W>],
    steps: usize,
    layers: &mut Layers,
    mut trace: Option<&mut Trace>,
) {
    let (encoded, outputs) = rasters.split_at_mut(1);
    let encoded = &mut encoded[0];
    // A first conv that sums by class reads the classes, not the rasters (the trace does).
    let by_class = convs.first().is_some_and(|c| c.kernel.sums_by_class(steps));
    let classes_only = (by_class && trace.is_none()).then(|| encoder.encode_classes());
    let (degrees, mut input_spikes) = match classes_only.flatten() {
        Some(counts) => counts,
        None => encoder.encode(steps, encoded),
    };
    layers[encoder_layer].counts.macs += degrees;
    booked(layers, encoder_layer, encoded.len() * steps, input_spikes);
    record_rasters(trace.as_deref_mut(), encoder_layer, steps, encoded);
    let mut input: &[W] = encoded;
    // The first conv may sum by pixel class.
    let mut ids = encoder.class_ids();
    for (conv, out) in convs.iter_mut().zip(outputs) {
        let (ops, spikes) = conv
            .kernel
            .fire_frame(W::frame(input, out), ids.take(), steps);
        let counts = &mut layers[conv.layer].counts;
        counts.input_events += input_spikes;
        counts.synaptic_ops += ops;
        input_spikes = spikes;
        booked(layers, conv.layer, out.len() * steps, input_spikes);
        record_rasters(trace.as_deref_mut(), conv.layer, steps, out);
        input = out;
    }
}

/// `x.round()` (half away from zero) for 0 <= x < 2^31, in arithmetic the compiler vectorises:
/// no call to libm's `round` (the portable build's, per pixel) and no saturating cast. Adding and
/// removing 2^52 rounds x to an integer r (to nearest: the sum's unit is 1); r - 1 where that
/// overshot is trunc(x), exact, and so is x - trunc(x); an integer below 2^31 plus 2^52 holds it in
/// the low bits of its representation.
fn round_half_up(x: f64) -> i32 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let r = (x + TWO_52) - TWO_52;
    let t = if r > x { r - 1.0 } else { r };
    (t + TWO_52).to_bits() as i32 + i32::from(x - t >= 0.5)
}

/// Records a layer's rasters step by step in the trace, if tracing (which allocates anyway).
fn record_rasters<W: Word>(trace: Option<&mut Trace>, layer: usize, steps: usize, raster: &[W]) {
    let Some(trace) = trace else {
        return;
    };
    for t in 0..steps {
        let mut events = Vec::new();
        step_events(raster, t, |i| events.push((i, 1.0)));
        trace.record_pairs(layer, t, events.into_iter());
    }
}

/// One step of a token-wise linear layer on `input` (+ the residual `extra`).
fn linear_step(
    layer: &mut Synaptic,
    input: &Spikes,
    extra: Option<(&Spikes, &[i32])>,
    t: usize,
    layers: &mut Layers,
    trace: Option<&mut Trace>,
) {
    let ops = layer.kernel.scatter(input, &mut layer.neurons.sums);
    let counts = &mut layers[layer.layer].counts;
    counts.input_events += input.len() as u64;
    counts.synaptic_ops += ops;
    let spikes = layer.neurons.fire(extra);
    booked(layers, layer.layer, layer.neurons.len(), spikes);
    if let Some(trace) = trace {
        trace.record_pairs(layer.layer, t, layer.neurons.out.pairs());
    }
}

#[cfg(test)]
mod tests {
    use super::round_half_up;

    /// Equal to `f64::round` over the pseudo-image's range and up to 2^31: every half, the
    /// values next to it, integers, and a sweep.
    #[test]
    fn rounding_is_half_away_from_zero() {
        let mut xs = vec![
            0.0,
            0.25,
            2f64.powi(31) - 1.0,
            2f64.powi(31) - 0.5 - 1e-6,
            1e-300,
        ];
        xs.extend((0..=200_000).map(|k| f64::from(k) * 0.327_71));
        for i in 0..=(1 << 16) + 2 {
            let half = f64::from(i) + 0.5;
            xs.extend([half, half.next_down(), half.next_up(), f64::from(i)]);
        }
        for x in xs {
            assert_eq!(round_half_up(x), x.round() as i32, "{x}");
        }
    }
}
