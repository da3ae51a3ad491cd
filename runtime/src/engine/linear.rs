//! Event-driven linear layers, applied to each token independently (embeddings, Q/K/V/O
//! projections, feed-forward) or to one flattened vector (the head, `tokens = 1`).
//!
//! Input element (token t, feature i) is at `t * in_features + i`; output (t, o) at
//! `t * out_features + o`. The file's weights [out, in] are transposed at load to [in][out], so
//! each input event adds one contiguous row. The current of an output is
//! `rest + sum of value * weight` over its events in ascending input index (the dense order),
//! where `rest` is the bias, plus the positional term per token for the embeddings (summed once at
//! load as `bias + pos`). Each event touches `out_features` connections.

use super::conv::expect_len;
use super::events::{Events, IndexSplit, add_row};
use super::{EngineError, Weights};

/// A token-wise linear layer ready for event-driven evaluation.
#[derive(Clone, Debug)]
pub struct EventLinear {
    in_features: usize,
    out_features: usize,
    tokens: usize,
    /// [in][out].
    weights: Vec<f32>,
    /// Resting current per output: [tokens][out].
    rest: Vec<f32>,
    feature_split: IndexSplit,
}

impl EventLinear {
    /// Builds layer `name` from the model's `{name}.weight`, `{name}.bias` and, when `positional`,
    /// `{name}.pos` tensors (DESIGN.md "Model format" names).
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
    pub fn new(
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
        let weights = transpose(weight, out_features, in_features);
        let mut rest: Vec<f32> = bias.repeat(tokens);
        if let Some(pos) = pos {
            expect_len(name, "pos", pos.len(), tokens * out_features)?;
            for (r, &p) in rest.iter_mut().zip(pos) {
                *r += p;
            }
        }
        let feature_split =
            IndexSplit::new(in_features, tokens * in_features).ok_or_else(|| {
                EngineError::Shape {
                    layer: name.to_owned(),
                    reason: format!(
                        "{tokens} tokens of {in_features} features: too large for u32 indices"
                    ),
                }
            })?;
        Ok(EventLinear {
            in_features,
            out_features,
            tokens,
            weights,
            rest,
            feature_split,
        })
    }

    /// Input features per token.
    pub fn in_features(&self) -> usize {
        self.in_features
    }

    /// Output features per token.
    pub fn out_features(&self) -> usize {
        self.out_features
    }

    /// Tokens.
    pub fn tokens(&self) -> usize {
        self.tokens
    }

    /// Elements of the output (tokens x out_features).
    pub fn output_len(&self) -> usize {
        self.rest.len()
    }

    /// Dense multiply-accumulates of one application: tokens x in x out.
    pub fn dense_macs(&self) -> u64 {
        (self.tokens * self.in_features * self.out_features) as u64
    }

    /// The resting current of every output, [tokens][out].
    pub fn rest(&self) -> &[f32] {
        &self.rest
    }

    /// Sets `current` (length [`EventLinear::output_len`]) to the resting current.
    pub fn reset_current(&self, current: &mut [f32]) {
        current.copy_from_slice(&self.rest);
    }

    /// Adds `value * weight row` of every event into `current`; returns connections touched.
    pub fn scatter(&self, events: &Events, current: &mut [f32]) -> u64 {
        if events.all_unit() {
            self.scatter_rows::<true>(events, current)
        } else {
            self.scatter_rows::<false>(events, current)
        }
    }

    fn scatter_rows<const UNIT: bool>(&self, events: &Events, current: &mut [f32]) -> u64 {
        let fo = self.out_features;
        for (index, value) in events.iter() {
            let (t, i) = self.feature_split.split(index);
            let w = &self.weights[i * fo..][..fo];
            add_row::<UNIT>(&mut current[t * fo..][..fo], w, value);
        }
        (events.len() * fo) as u64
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
