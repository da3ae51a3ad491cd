//! The engine: one model loaded for repeated per-frame inference, with input validation, the
//! per-frame totals of the op ledger, the energy estimate and an optional spike trace for tests.

use crate::ann::AnnNet;
use crate::error::EngineError;
use crate::ledger::{Energy, LayerOps, Layers, OpCounts, Trace};
use crate::quant::QuantNet;
use crate::simd::Simd;
use crate::spiking::SpikingNet;
use spikedrive_model::{Model, Variant};

/// Most actions a model may have (the Q-values live in a fixed-capacity vector).
pub const MAX_ACTIONS: usize = 16;

/// One frame's sensor input.
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// BEV picture, `[first][second][channels]`, bytes 0..=255 (scaled by the manifest's
    /// `bev_input_scale`, 1/255).
    pub bev: &'a [u8],
    /// LiDAR pseudo-image, `[first][second][channels]`, values in [0, 1] after the manifest's
    /// `lidar_input_scale`.
    pub pseudo: &'a [f32],
    /// Seed of the rate encoder's draws for this frame (ignored by the other encoders).
    pub seed: u64,
}

/// The result of one frame. Held by the engine and overwritten by the next frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Inference {
    /// One Q-value per action.
    #[serde(serialize_with = "as_sequence")]
    pub q: heapless::Vec<f32, MAX_ACTIONS>,
    /// The greedy action: index of the largest Q-value (the first on ties).
    pub action: usize,
    /// Per-layer counts, in dataflow order.
    pub layers: Vec<LayerOps>,
    /// Sum over layers.
    pub total: OpCounts,
    /// Dense-ANN MACs of the same network, one pass.
    pub dense_macs: u64,
    /// Energy estimate.
    pub energy: Energy,
    /// Time steps of the frame (1 for `ann`).
    pub time_steps: usize,
    /// All spikes / (all neurons x T).
    pub firing_rate: f64,
    /// The weight width of a quantized model, whose engine runs in integers (its energy is then
    /// [`Energy::int8_pj`]); `None` for f32 models.
    pub quantized_bits: Option<u8>,
}

fn as_sequence<S: serde::Serializer>(
    q: &heapless::Vec<f32, MAX_ACTIONS>,
    s: S,
) -> Result<S::Ok, S::Error> {
    s.collect_seq(q.iter())
}

#[derive(Clone, Debug)]
enum Net {
    Spiking(Box<SpikingNet>),
    Ann(Box<AnnNet>),
    /// A quantized model's integer network.
    Quant(Box<QuantNet>),
}

/// A model ready for inference: weights re-laid out and all per-frame state allocated at load, so
/// [`Engine::infer`] does not allocate (unless tracing). Results depend only on the model, the
/// frame and its seed.
#[derive(Clone, Debug)]
pub struct Engine {
    variant: Variant,
    net: Net,
    bev_len: usize,
    pseudo_len: usize,
    bev_scale: f32,
    pseudo_scale: f32,
    inference: Inference,
    trace: Option<Trace>,
}

impl Engine {
    /// Builds the engine of `model` (any variant), running the fastest vector instructions this
    /// CPU has. Fails on shapes the engine cannot run.
    pub fn new(model: &Model) -> Result<Engine, EngineError> {
        Engine::build(model, Simd::detect())
    }

    /// [`Engine::new`] with the target's baseline instructions only, whatever the CPU: the same
    /// results bit for bit, so this is the reference the faster copies are tested against.
    pub fn new_portable(model: &Model) -> Result<Engine, EngineError> {
        Engine::build(model, Simd::Portable)
    }

    fn build(model: &Model, simd: Simd) -> Result<Engine, EngineError> {
        let g = model.geometry();
        if g.actions > MAX_ACTIONS {
            return Err(EngineError::Unsupported {
                reason: format!("{} actions (at most {MAX_ACTIONS})", g.actions),
            });
        }
        let sensors = &model.manifest().sensors;
        let mut layers = Layers(Vec::new());
        let (net, time_steps) = if model.quantized().is_some() {
            let net = QuantNet::new(model, &mut layers, simd)?;
            let t = net.time_steps();
            (Net::Quant(Box::new(net)), t)
        } else if model.variant().is_spiking() {
            let net = SpikingNet::new(model, &mut layers, simd)?;
            let t = net.time_steps();
            (Net::Spiking(Box::new(net)), t)
        } else {
            (Net::Ann(Box::new(AnnNet::new(model, &mut layers)?)), 1)
        };
        let dense_macs = layers.0.iter().map(|l| l.dense_macs).sum();
        let mut q = heapless::Vec::new();
        q.resize(g.actions, 0.0)
            .expect("actions checked against MAX_ACTIONS");
        let enc = &model.manifest().encoder;
        Ok(Engine {
            variant: model.variant(),
            net,
            bev_len: sensors.bev.size[0] * sensors.bev.size[1] * sensors.bev.channels,
            pseudo_len: sensors.pseudo.size[0] * sensors.pseudo.size[1] * sensors.pseudo.channels,
            bev_scale: enc.bev_input_scale as f32,
            pseudo_scale: enc.lidar_input_scale as f32,
            inference: Inference {
                q,
                action: 0,
                layers: layers.0,
                total: OpCounts::default(),
                dense_macs,
                energy: Energy::default(),
                time_steps,
                firing_rate: 0.0,
                quantized_bits: model.quantized().map(|q| q.params().bits),
            },
            trace: None,
        })
    }

    /// The model's variant.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// Values expected in [`FrameInput::bev`] and [`FrameInput::pseudo`].
    pub fn input_lens(&self) -> (usize, usize) {
        (self.bev_len, self.pseudo_len)
    }

    /// Turns recording of every layer's spikes on or off (recording allocates).
    pub fn set_trace(&mut self, on: bool) {
        self.trace = on.then(Trace::default);
    }

    /// The spikes of the last frame, if tracing is on.
    pub fn trace(&self) -> Option<&Trace> {
        self.trace.as_ref()
    }

    /// Runs one frame. Fails, leaving no partial result visible, if an input has the wrong
    /// length or a pseudo-image value is not finite or falls outside [0, 1] after scaling.
    pub fn infer(&mut self, frame: &FrameInput) -> Result<&Inference, EngineError> {
        if frame.bev.len() != self.bev_len {
            return Err(EngineError::InputLength {
                input: "bev",
                expected: self.bev_len,
                got: frame.bev.len(),
            });
        }
        if frame.pseudo.len() != self.pseudo_len {
            return Err(EngineError::InputLength {
                input: "pseudo",
                expected: self.pseudo_len,
                got: frame.pseudo.len(),
            });
        }
        if let Some((index, &value)) = frame
            .pseudo
            .iter()
            .enumerate()
            .find(|(_, v)| !(0.0..=1.0).contains(&(**v * self.pseudo_scale)))
        {
            return Err(EngineError::InputValue {
                input: "pseudo",
                index,
                value,
            });
        }
        for layer in &mut self.inference.layers {
            layer.counts = OpCounts::default();
        }
        let mut layers = Layers(std::mem::take(&mut self.inference.layers));
        let (bev_scale, pseudo_scale) = (self.bev_scale, self.pseudo_scale);
        let scale = |bev: &mut [f32], pseudo: &mut [f32]| {
            for (p, &b) in bev.iter_mut().zip(frame.bev) {
                *p = f32::from(b) * bev_scale;
            }
            for (p, &v) in pseudo.iter_mut().zip(frame.pseudo) {
                *p = v * pseudo_scale;
            }
        };
        if let Some(trace) = &mut self.trace {
            trace.steps.clear();
        }
        match &mut self.net {
            Net::Spiking(net) => {
                let (bev, pseudo) = net.pixels_mut();
                scale(bev, pseudo);
                net.run(
                    frame.seed,
                    &mut self.inference.q,
                    &mut layers,
                    self.trace.as_mut(),
                );
            }
            Net::Ann(net) => {
                let (bev, pseudo) = net.pixels_mut();
                scale(bev, pseudo);
                net.run(&mut self.inference.q, &mut layers);
            }
            Net::Quant(net) => net.run(
                frame.bev,
                frame.pseudo,
                &mut self.inference.q,
                &mut layers,
                self.trace.as_mut(),
            ),
        }
        self.inference.layers = layers.0;
        self.finish_frame();
        Ok(&self.inference)
    }

    fn finish_frame(&mut self) {
        let inf = &mut self.inference;
        let t = inf.time_steps as f64;
        let (mut total, mut neurons) = (OpCounts::default(), 0u64);
        for layer in &mut inf.layers {
            layer.firing_rate = if layer.neurons == 0 {
                0.0
            } else {
                layer.counts.spikes as f64 / (layer.neurons as f64 * t)
            };
            total.add(&layer.counts);
            neurons += layer.neurons;
        }
        inf.firing_rate = if neurons == 0 {
            0.0
        } else {
            total.spikes as f64 / (neurons as f64 * t)
        };
        inf.total = total;
        inf.energy = Energy::estimate(&total, inf.dense_macs);
        inf.action = argmax(&inf.q);
    }
}

/// Index of the largest value, the first on ties; NaN never wins.
fn argmax(q: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in q.iter().enumerate() {
        if v > q[best] || q[best].is_nan() {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_maximum_and_skips_nan() {
        assert_eq!(argmax(&[]), 0);
        assert_eq!(argmax(&[1.0, 3.0, 3.0]), 1);
        assert_eq!(argmax(&[f32::NAN, -1.0]), 1);
    }
}
