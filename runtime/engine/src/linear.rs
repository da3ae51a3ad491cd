//! Event-driven linear layers, applied to each token independently (embeddings, Q/K/V/O
//! projections, feed-forward) or to one flattened vector (the head, `tokens = 1`).
//!
//! Input element (token t, feature i) is at `t * in_features + i`; output (t, o) at
//! `t * out_features + o`. The file's weights [out, in] are transposed at load to [in][out], so
//! each input event adds one contiguous row. The current of an output is
//! `rest + sum of value * weight` over its events in ascending input index (the dense order),
//! where `rest` is the bias, plus the positional term per token for the embeddings (summed once at
//! load as `bias + pos`). Each event touches `out_features` connections.

use std::ops::Range;

use crate::error::EngineError;
use crate::events::{Events, IndexSplit, Scatter, add_row};
use crate::neuron::Lif;
use crate::pages::{PREFETCH_AHEAD, Rows};
use crate::simd::Simd;
use crate::tensors::{Weights, expect_len};

/// A token-wise linear layer ready for event-driven evaluation.
#[derive(Clone, Debug)]
pub(crate) struct EventLinear {
    in_features: usize,
    out_features: usize,
    tokens: usize,
    /// [in][out].
    weights: Rows<f32>,
    /// Resting current per output: [tokens][out].
    rest: Vec<f32>,
    feature_split: IndexSplit,
}

impl EventLinear {
    /// Builds layer `name` from the model's `{name}.weight`, `{name}.bias` and, when `positional`,
    /// `{name}.pos` tensors (the tensor names of `runtime/model/FORMAT.md`).
    pub(crate) fn from_model(
        w: &Weights,
        name: &str,
        tokens: usize,
        positional: bool,
    ) -> Result<EventLinear, EngineError> {
        let pos = if positional {
            Some(w.get(&format!("{name}.pos"))?)
        } else {
            None
        };
        EventLinear::new(
            name,
            tokens,
            w.get(&format!("{name}.weight"))?,
            w.get(&format!("{name}.bias"))?,
            pos,
        )
    }

    /// Builds the layer from PyTorch-layout `weight` [out, in] and `bias` [out], for `tokens`
    /// tokens; `pos` ([tokens, out], optional) is a per-token constant current added to the bias.
    pub(crate) fn new(
        name: &str,
        tokens: usize,
        weight: &[f32],
        bias: &[f32],
        pos: Option<&[f32]>,
    ) -> Result<EventLinear, EngineError> {
        let out_features = bias.len();
        if out_features == 0
            || tokens == 0
            || !weight.len().is_multiple_of(out_features)
            || weight.is_empty()
        {
            return Err(EngineError::Shape {
                layer: name.to_owned(),
                reason: format!(
                    "weight of {} values does not fit bias of {out_features}",
                    weight.len()
                ),
            });
        }
        let in_features = weight.len() / out_features;
        let weights = Rows::new(transpose(weight, out_features, in_features));
        let mut rest: Vec<f32> = bias.repeat(tokens);
        if let Some(pos) = pos {
            expect_len(name, "pos", pos.len(), tokens * out_features)?;
            for (r, &p) in rest.iter_mut().zip(pos) {
                *r += p;
            }
        }
        let split = |width: usize, what: &str| {
            IndexSplit::new(width, tokens * width).ok_or_else(|| EngineError::Shape {
                layer: name.to_owned(),
                reason: format!("{tokens} tokens of {width} {what}: too large for u32 indices"),
            })
        };
        let feature_split = split(in_features, "features")?;
        // Output indices (the LIF layer's events) must fit u32 too.
        split(out_features, "outputs")?;
        Ok(EventLinear {
            in_features,
            out_features,
            tokens,
            weights,
            rest,
            feature_split,
        })
    }

    /// Output features per token.
    pub(crate) fn out_features(&self) -> usize {
        self.out_features
    }

    /// Tokens.
    pub(crate) fn tokens(&self) -> usize {
        self.tokens
    }

    /// Elements of the output (tokens x out_features).
    pub(crate) fn output_len(&self) -> usize {
        self.rest.len()
    }

    /// Dense multiply-accumulates of one application: tokens x in x out.
    pub(crate) fn dense_macs(&self) -> u64 {
        (self.tokens * self.in_features * self.out_features) as u64
    }

    /// Sets `current` (length [`EventLinear::output_len`]) to the resting current.
    pub(crate) fn reset_current(&self, current: &mut [f32]) {
        current.copy_from_slice(&self.rest);
    }

    /// Adds `value * weight row` of every event into `current`; returns connections touched.
    pub(crate) fn scatter(&self, events: &Events, current: &mut [f32]) -> u64 {
        let all = 0..events.len();
        if events.all_unit() {
            self.add_events::<true>(events, all, current, 0);
        } else {
            self.add_events::<false>(events, all, current, 0);
        }
        (events.len() * self.out_features) as u64
    }

    /// Adds `value * weight row` of the events `range` of `input` into `current`, which holds
    /// the outputs of the tokens from `first` on (ascending events keep the dense order); the
    /// rows of a large layer are prefetched [`PREFETCH_AHEAD`] events ahead. `UNIT` as in
    /// [`add_row`].
    #[inline(always)]
    fn add_events<const UNIT: bool>(
        &self,
        input: &Events,
        range: Range<usize>,
        current: &mut [f32],
        first: usize,
    ) {
        let fo = self.out_features;
        let (indices, values) = (input.indices(), input.values());
        for e in range {
            if let Some(&ahead) = indices.get(e + PREFETCH_AHEAD) {
                let (_, i) = self.feature_split.split(ahead);
                self.weights.prefetch(i * fo, fo);
            }
            let (t, i) = self.feature_split.split(indices[e]);
            let w = &self.weights[i * fo..][..fo];
            add_row::<UNIT>(&mut current[(t - first) * fo..][..fo], w, values[e]);
        }
    }
}

/// The buffers of [`EventLinear::fire_tokens`]: the currents and spike flags of one block of
/// whole tokens, small enough to stay in the first-level cache, and the copy of the loop to run.
#[derive(Clone, Debug)]
pub(crate) struct TokenBlock {
    simd: Simd,
    /// Tokens per block.
    tokens: usize,
    current: Vec<f32>,
    flags: Vec<i8>,
}

impl TokenBlock {
    /// Currents per block: 8 KiB, a quarter of a typical first-level data cache.
    const OUTPUTS: usize = 2048;

    /// Buffers for `layer`'s tokens: as many whole tokens as fit [`TokenBlock::OUTPUTS`], at
    /// least one; the steps run the copy `simd` selects.
    pub(crate) fn new(layer: &EventLinear, simd: Simd) -> TokenBlock {
        let tokens = (TokenBlock::OUTPUTS / layer.out_features).clamp(1, layer.tokens);
        let len = tokens * layer.out_features;
        TokenBlock {
            simd,
            tokens,
            current: vec![0.0; len],
            flags: vec![0; len],
        }
    }
}

/// What one [`EventLinear::fire_tokens`] step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct TokenStep {
    /// Connections touched by the input events.
    pub(crate) synaptic_ops: u64,
    /// Output events.
    pub(crate) spikes: u64,
}

impl EventLinear {
    simd_copies! {
        /// One time step of this layer driving the LIF neurons `lif` with membranes `membrane` (one
        /// per output), a block of whole tokens at a time: a token's current is its resting current
        /// plus the weight rows of its input events in ascending input order (exactly
        /// [`EventLinear::scatter`]'s sum), then plus the values of its `extra` events (a residual
        /// added after the synaptic sum, indexed like the outputs); its neurons then advance one
        /// step ([`Lif::advance`]) and their spikes are appended to `out` (indices ascending). The
        /// currents and flags of a block stay in the first-level cache between the sum, the LIF
        /// update and the spike scan, and no layer-wide current is kept between steps. Runs the
        /// copy `block` was made for.
        pub(crate) fn fire_tokens(
            &self,
            input: &Events,
            extra: Option<&Events>,
            lif: &Lif,
            membrane: &mut [f32],
            block: &mut TokenBlock,
            out: &mut Events,
        ) -> TokenStep = fire_tokens_avx2 => fire_blocks, by block.simd
    }

    /// The loop of [`EventLinear::fire_tokens`], inlined into each of its copies.
    #[inline(always)]
    fn fire_blocks(
        &self,
        input: &Events,
        extra: Option<&Events>,
        lif: &Lif,
        membrane: &mut [f32],
        block: &mut TokenBlock,
        out: &mut Events,
    ) -> TokenStep {
        assert!(
            membrane.len() == self.output_len()
                && block.current.len() == block.tokens * self.out_features,
            "token buffers do not fit the layer"
        );
        let (fi, fo, unit) = (self.in_features, self.out_features, input.all_unit());
        let before = out.len();
        let mut residual = extra.map(|e| e.iter().peekable());
        let mut cursor = 0;
        let rows = block.tokens * fo;
        let blocks = membrane.chunks_mut(rows).zip(self.rest.chunks(rows));
        for (b, (v, rest)) in blocks.enumerate() {
            let (first, end) = (b * block.tokens, b * block.tokens + v.len() / fo);
            let (current, flags) = (&mut block.current[..v.len()], &mut block.flags[..v.len()]);
            current.copy_from_slice(rest);
            let stop = cursor
                + input.indices()[cursor..].partition_point(|&index| (index as usize) < end * fi);
            if unit {
                self.add_events::<true>(input, cursor..stop, current, first);
            } else {
                self.add_events::<false>(input, cursor..stop, current, first);
            }
            cursor = stop;
            let below = |limit: usize| move |&(index, _): &(u32, f32)| (index as usize) < limit;
            if let Some(residual) = &mut residual {
                while let Some((index, value)) = residual.next_if(below(end * fo)) {
                    current[index as usize - first * fo] += value;
                }
            }
            lif.update_pass(v, current, flags);
            out.push_flags(block.simd, flags, (first * fo) as u32);
        }
        TokenStep {
            synaptic_ops: (input.len() * fo) as u64,
            spikes: (out.len() - before) as u64,
        }
    }
}

impl Scatter for EventLinear {
    fn reset_current(&self, current: &mut [f32]) {
        EventLinear::reset_current(self, current)
    }
    fn scatter(&self, events: &Events, current: &mut [f32]) -> u64 {
        EventLinear::scatter(self, events, current)
    }
}

/// `m` [rows][cols] -> [cols][rows], in square tiles so that both sides stay in cache (the head
/// matrix is 512 x 5408).
fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    const TILE: usize = 32;
    let mut t = vec![0.0; m.len()];
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                for c in c0..(c0 + TILE).min(cols) {
                    t[c * rows + r] = m[r * cols + c];
                }
            }
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Events of `n` candidates: about one in `every`, values from `values` in turn.
    fn sparse(n: usize, every: usize, values: &[f32]) -> Events {
        let mut ev = Events::with_capacity(n);
        let picked = (0..n).filter(|i| (i * 7 + 3) % every == 0);
        for (k, i) in picked.enumerate() {
            ev.push(i as u32, values[k % values.len()]);
        }
        ev
    }

    /// The oracle: a layer-wide scatter, the residual, then one LIF pass and a flag scan.
    fn scatter_then_fire(
        layer: &EventLinear,
        input: &Events,
        extra: Option<&Events>,
        lif: &Lif,
        v: &mut [f32],
    ) -> Events {
        let mut current = vec![0.0; layer.output_len()];
        layer.reset_current(&mut current);
        layer.scatter(input, &mut current);
        for (i, x) in extra.iter().flat_map(|e| e.iter()) {
            current[i as usize] += x;
        }
        let mut out = Events::with_capacity(current.len());
        lif.step(
            Simd::Portable,
            v,
            &current,
            &mut vec![0; current.len()],
            0,
            &mut out,
        );
        out
    }

    #[test]
    fn token_blocks_equal_scatter_then_fire() {
        // 70 tokens of 40 outputs: blocks of 51 tokens, the second one partial.
        let (tokens, fi, fo) = (70, 5, 40);
        let w: Vec<f32> = (0..fi * fo)
            .map(|i| ((i * 37) % 23) as f32 * 0.11 - 1.1)
            .collect();
        let b: Vec<f32> = (0..fo).map(|i| (i % 5) as f32 * 0.2 - 0.3).collect();
        let pos: Vec<f32> = (0..tokens * fo).map(|i| (i % 9) as f32 * 0.05).collect();
        let layer = EventLinear::new("l", tokens, &w, &b, Some(&pos)).unwrap();
        for simd in Simd::available() {
            let mut block = TokenBlock::new(&layer, simd);
            assert!(block.tokens < tokens, "one block tests no block boundary");
            for lif in [Lif::binary(2.0, 1.0), Lif::ternary(2.0, 1.0, -4.0)] {
                let residual = sparse(tokens * fo, 11, &[1.0, 2.0]);
                for (values, extra) in
                    [(&[1.0][..], None), (&[1.0, -1.0, 2.0][..], Some(&residual))]
                {
                    let what = format!("{simd:?}, {lif:?}, values {values:?}");
                    fire_against_oracle(&layer, &mut block, &lif, values, extra, &what);
                }
            }
        }
    }

    /// Four steps of `layer` (so the membranes carry over) in `block`'s copy beside
    /// [`scatter_then_fire`], each with its own membranes: the same spikes, membranes bit for bit
    /// and counts.
    fn fire_against_oracle(
        layer: &EventLinear,
        block: &mut TokenBlock,
        lif: &Lif,
        values: &[f32],
        extra: Option<&Events>,
        what: &str,
    ) {
        let (tokens, fi, fo) = (layer.tokens, layer.in_features, layer.out_features);
        let (mut v, mut want_v) = (vec![0.0; layer.output_len()], vec![0.0; layer.output_len()]);
        let mut out = Events::with_capacity(layer.output_len());
        for step in 0..4 {
            let input = sparse(tokens * fi, [1, 3, 4, 6][step], values);
            let want = scatter_then_fire(layer, &input, extra, lif, &mut want_v);
            out.clear();
            let done = layer.fire_tokens(&input, extra, lif, &mut v, block, &mut out);
            assert_eq!(
                (out.indices(), out.values()),
                (want.indices(), want.values()),
                "{what}, step {step}"
            );
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&v), bits(&want_v), "{what}, step {step}");
            assert_eq!(done.spikes, want.len() as u64);
            assert_eq!(done.synaptic_ops, (input.len() * fo) as u64);
            assert!(!want.is_empty(), "a silent step tests nothing");
        }
    }

    #[test]
    fn transpose_handles_partial_tiles() {
        let (rows, cols) = (37, 70);
        let m: Vec<f32> = (0..rows * cols).map(|v| v as f32).collect();
        let t = transpose(&m, rows, cols);
        for r in 0..rows {
            for c in 0..cols {
                assert_eq!(t[c * rows + r], m[r * cols + c]);
            }
        }
        assert!(transpose(&[], 0, 0).is_empty());
    }

    #[test]
    fn mismatched_tensors_are_rejected() {
        assert!(EventLinear::new("l", 1, &[1.0; 5], &[0.0; 2], None).is_err());
        assert!(EventLinear::new("l", 1, &[], &[], None).is_err());
        assert!(EventLinear::new("l", 2, &[1.0; 4], &[0.0; 2], Some(&[0.0; 2])).is_err());
    }

    #[test]
    fn rest_is_bias_plus_pos_per_token() {
        let l = EventLinear::new(
            "l",
            2,
            &[1.0; 6],
            &[1.0, 2.0],
            Some(&[0.5, 0.25, -1.0, 0.0]),
        )
        .unwrap();
        let mut cur = vec![0.0; 4];
        l.reset_current(&mut cur);
        assert_eq!(cur, vec![1.5, 2.25, 0.0, 2.0]);
    }

    #[test]
    fn scatter_equals_dense_per_token() {
        // 2 tokens, 3 -> 2.
        let w = [0.1f32, 0.2, 0.3, -0.4, 0.5, -0.6];
        let l = EventLinear::new("l", 2, &w, &[0.01, 0.02], None).unwrap();
        let x = [1.0f32, 0.0, -1.0, 0.0, 2.0, 1.0];
        let mut ev = Events::with_capacity(6);
        for (i, &v) in x.iter().enumerate().filter(|(_, v)| **v != 0.0) {
            ev.push(i as u32, v);
        }
        let mut cur = vec![0.0; 4];
        l.reset_current(&mut cur);
        assert_eq!(l.scatter(&ev, &mut cur), 4 * 2);
        for t in 0..2 {
            for o in 0..2 {
                let mut acc = [0.01f32, 0.02][o];
                for i in 0..3 {
                    acc += w[o * 3 + i] * x[t * 3 + i];
                }
                assert_eq!(cur[t * 2 + o], acc);
            }
        }
    }
}
