//! Output stage: the Q-values from the output layer's values summed over T (paper §IV-B;
//! docs/architecture.md §3).
//!
//! Weighted-sum variants: `Q = lambda` (lambda = sum over t of `W_out G_t + b_out`). Population
//! variants: lambda has `M` values per action (action-major); every action shares one MLP
//! `Q_a = W2 relu(W1 lambda_a + b1) + b2`, W1 [hidden, M], W2 [1, hidden], evaluated densely in f32
//! (sums in ascending input order, bias first).

use crate::error::EngineError;
use crate::tensors::expect_len;

/// The population decoder MLP shared by all actions.
#[derive(Clone, Debug)]
pub(crate) struct PopulationDecoder {
    population: usize,
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: f32,
    hidden: Vec<f32>,
}

impl PopulationDecoder {
    /// From `decoder.1` ([hidden, M], [hidden]) and `decoder.2` ([1, hidden], [1]).
    pub(crate) fn new(
        population: usize,
        w1: &[f32],
        b1: &[f32],
        w2: &[f32],
        b2: &[f32],
    ) -> Result<PopulationDecoder, EngineError> {
        let hidden = b1.len();
        expect_len("decoder.1", "weight", w1.len(), hidden * population)?;
        expect_len("decoder.2", "weight", w2.len(), hidden)?;
        expect_len("decoder.2", "bias", b2.len(), 1)?;
        Ok(PopulationDecoder {
            population,
            w1: w1.to_vec(),
            b1: b1.to_vec(),
            w2: w2.to_vec(),
            b2: b2[0],
            hidden: vec![0.0; hidden],
        })
    }

    /// MACs of one decode of `actions` actions.
    pub(crate) fn macs(&self, actions: usize) -> u64 {
        (actions * self.hidden.len() * (self.population + 1)) as u64
    }

    /// Writes one Q-value per action into `q` from `lambda` (length q.len() x M).
    pub(crate) fn decode(&mut self, lambda: &[f32], q: &mut [f32]) {
        let m = self.population;
        for (q, lam) in q.iter_mut().zip(lambda.chunks_exact(m)) {
            for (h, (w, &b)) in self
                .hidden
                .iter_mut()
                .zip(self.w1.chunks_exact(m).zip(&self.b1))
            {
                let mut acc = b;
                for (&w, &l) in w.iter().zip(lam) {
                    acc += w * l;
                }
                *h = acc.max(0.0);
            }
            let mut acc = self.b2;
            for (&w, &h) in self.w2.iter().zip(&self.hidden) {
                acc += w * h;
            }
            *q = acc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_shapes_are_rejected() {
        assert!(PopulationDecoder::new(2, &[0.0; 3], &[0.0; 2], &[0.0; 2], &[0.0]).is_err());
        assert!(PopulationDecoder::new(2, &[0.0; 4], &[0.0; 2], &[0.0; 2], &[]).is_err());
    }

    #[test]
    fn decode_is_relu_mlp_per_action() {
        // hidden 2, M 2: h = relu([l0 + l1, -l0]), Q = h0 + 2 h1 + 0.5.
        let mut dec =
            PopulationDecoder::new(2, &[1.0, 1.0, -1.0, 0.0], &[0.0, 0.0], &[1.0, 2.0], &[0.5])
                .unwrap();
        let mut q = [0.0; 2];
        dec.decode(&[1.0, 2.0, -3.0, 0.0], &mut q);
        assert_eq!(q, [3.5, 6.5]);
        assert_eq!(dec.macs(2), 2 * 2 * 3);
    }
}
