//! The training pass of the spiking networks with a hand-written backward through their neurons.
//!
//! [`super::surrogate`] puts the linear map of every population's surrogate derivative on the
//! autograd graph: a few elementwise nodes per time step, each a pass over the population in the
//! forward and in the backward pass. A [`Tape`] instead cuts the graph at every population: its
//! spikes become a new leaf, the scan's coefficients are kept, and [`Tape::backward`] carries the
//! gradient across each cut in one pass over host memory (the transpose of the tangent map,
//! [`scan::leaky_vjp`]), then lets autograd run the synaptic layer before it (convolutions, linears,
//! attention products). A convolution that reads a cut's spikes is cut too: autograd computes only its weights'
//! gradient, and [`conv_input_grad`] the gradient of the spikes it read, which libtorch's strided
//! backward computes slowly (docs/training.md, "Throughput"). A membership encoder and the first
//! convolution are one cut of their own, computed off the graph from the pixels that differ from
//! the frames' background ([`encoded_conv`]), whose transpose adds the gradients of the weights,
//! bias and membership parameters itself.
//!
//! The forward values are those of the graph formulation bit for bit but for the first
//! convolutions' sums, which [`encoded_conv`] takes in another order (the same spikes where no
//! membrane lies within rounding of a threshold); the gradients are the same chain rule with sums
//! in another order (the tests compare both formulations through every variant's network in f64).

use std::cell::RefCell;

use tch::{Tensor, nn};

use super::conv::{conv_input_grad, conv_time};
use super::encoded_conv::{self, EncodedConv, Membership};
use super::scan;
use super::surrogate::{self, LifParams};

/// The cuts of one forward pass, in the order they were made; consumed by [`Tape::backward`].
#[derive(Default)]
pub struct Tape {
    cuts: RefCell<Vec<Cut>>,
}

/// One population (or the encoder and first convolution) between two graph segments.
struct Cut {
    /// The input on the graph of the segment before the cut (none where that segment runs off
    /// the graph and its transpose adds the parameters' gradients itself).
    input: Option<Tensor>,
    /// The output: a leaf whose gradient collects that of every consumer.
    output: Tensor,
    transpose: Transpose,
}

/// How the gradient of a cut's output becomes that of its input.
enum Transpose {
    /// A (ternary) LIF over `[T, ...]`: [`scan::leaky_vjp`].
    Leaky { gain: Tensor, carry: Tensor },
    /// The output is the input (a sum of two populations that two layers read).
    Identity,
    /// A convolution over `[T, B, ...]` of the output of cut `read` (input: the convolution of the
    /// detached spikes, on the graph for the weights only): the spikes' gradient by
    /// [`conv_input_grad`], handed to that cut.
    Conv {
        read: usize,
        weight: Tensor,
        stride: i64,
        /// The spikes' shape `[T, B, C, X, Y]`.
        input: Vec<i64>,
    },
    /// The membership encoder and first convolution of [`encoded_conv`]: the gradients of the
    /// parameters (accumulated into them: weights, bias, membership parameters).
    EncodedConv {
        conv: EncodedConv,
        weight: Tensor,
        bias: Option<Tensor>,
    },
}

impl Tape {
    /// An empty tape.
    pub fn new() -> Tape {
        Tape::default()
    }

    /// [`surrogate::lif`] / [`surrogate::ternary_lif`], cut here when `x` needs a gradient.
    pub(crate) fn leaky(&self, x: &Tensor, p: &LifParams, scale: f64, ternary: bool) -> Tensor {
        if !self.cuts_at(x) {
            return match ternary {
                true => surrogate::ternary_lif(x, p),
                false => surrogate::lif(x, p, scale),
            };
        }
        let s = surrogate::leaky_scan(x, p, scale, ternary);
        let (gain, carry) = s
            .coefficients
            .expect("a scan with a gradient has coefficients");
        self.cut(x, s.spikes, Transpose::Leaky { gain, carry })
    }

    /// [`conv_time`] of `x`, cut here when `x` is the output of a cut of this tape (the spikes of
    /// a population); `stride` is the convolution's.
    pub(crate) fn conv(&self, conv: &nn::Conv2D, stride: i64, x: &Tensor) -> Tensor {
        let read = self.cuts.borrow().iter().rposition(|c| same(&c.output, x));
        let Some(read) = read.filter(|_| self.cuts_at(x)) else {
            return conv_time(conv, x);
        };
        let y = conv_time(conv, &x.detach());
        let transpose = Transpose::Conv {
            read,
            weight: conv.ws.detach(),
            stride,
            input: x.size(),
        };
        self.cut(&y, y.detach(), transpose)
    }

    /// [`encoded_conv`] of `pixels` with the membership function and its parameters `encoder` and
    /// the convolution `conv` (stride `stride`), cut here when the parameters need a gradient.
    pub(crate) fn encoded_conv(
        &self,
        pixels: &Tensor,
        encoder: (Membership, &Tensor),
        conv: (&nn::Conv2D, i64),
        steps: i64,
    ) -> Option<Tensor> {
        if !self.cuts_at(encoder.1) {
            return None;
        }
        let fused = encoded_conv::forward(pixels, encoder, conv, steps, true);
        let output = fused.output.shallow_clone();
        let transpose = Transpose::EncodedConv {
            conv: fused,
            weight: conv.0.ws.shallow_clone(),
            bias: conv.0.bs.as_ref().map(Tensor::shallow_clone),
        };
        Some(self.push(None, output, transpose))
    }

    /// `a + b`, cut here when it needs a gradient (so that the two layers reading it do not share a
    /// graph node across cuts).
    pub(crate) fn join(&self, a: &Tensor, b: &Tensor) -> Tensor {
        let sum = a + b;
        if !self.cuts_at(&sum) {
            return sum;
        }
        self.cut(&sum, sum.detach(), Transpose::Identity)
    }

    /// Backpropagates `loss` (a scalar of the pass that filled the tape) into the gradients of
    /// every parameter: autograd from the loss to the last cuts, then each cut from the last to the
    /// first. A cut's consumers were all made after it, so its output's gradient is complete when
    /// its turn comes.
    pub fn backward(self, loss: &Tensor) {
        loss.backward();
        let cuts = self.cuts.into_inner();
        // Gradients a later cut computed for an earlier cut's output outside autograd.
        let mut handed: Vec<Option<Tensor>> = cuts.iter().map(|_| None).collect();
        for (i, cut) in cuts.into_iter().enumerate().rev() {
            let g = match (cut.output.grad(), handed[i].take()) {
                (g, Some(h)) if g.defined() => g + h,
                (_, Some(h)) => h,
                (g, None) if g.defined() => g,
                (_, None) => continue,
            };
            let g = g.contiguous();
            let input_grad = match &cut.transpose {
                Transpose::Leaky { gain, carry } => scan::leaky_vjp(&g, gain, carry),
                Transpose::Identity => g,
                Transpose::Conv {
                    read,
                    weight,
                    stride,
                    input,
                } => {
                    let gx = spikes_grad(&g, weight, *stride, input);
                    let before = handed[*read].take();
                    handed[*read] = Some(before.map_or(gx.shallow_clone(), |b| b + &gx));
                    g
                }
                Transpose::EncodedConv { conv, weight, bias } => {
                    let [dw, db, membership] = conv.gradients(&g);
                    let mut sum = weight.flatten(0, -1).dot(&dw.flatten(0, -1)) + membership;
                    if let Some(b) = bias {
                        sum += b.dot(&db);
                    }
                    sum.backward();
                    continue;
                }
            };
            // The segment before the cut, backpropagated from the gradient of <input, input_grad>
            // w.r.t. input (one pass forward, one backward).
            cut.input
                .expect("a cut on the graph has its input")
                .flatten(0, -1)
                .dot(&input_grad.flatten(0, -1))
                .backward();
        }
    }

    /// Whether a population with input `x` is cut (it needs a gradient and lives on host memory,
    /// where the scans run; on CUDA the graph formulation keeps the work on the device).
    fn cuts_at(&self, x: &Tensor) -> bool {
        x.requires_grad() && surrogate::on_host(x)
    }

    fn cut(&self, input: &Tensor, output: Tensor, transpose: Transpose) -> Tensor {
        self.push(Some(input.shallow_clone()), output, transpose)
    }

    fn push(&self, input: Option<Tensor>, output: Tensor, transpose: Transpose) -> Tensor {
        let output = output.set_requires_grad(true);
        self.cuts.borrow_mut().push(Cut {
            input,
            output: output.shallow_clone(),
            transpose,
        });
        output
    }
}

/// Whether an op on `w` would be recorded on the graph (`w` needs a gradient and gradients are on,
/// i.e. not inside `tch::no_grad`).
fn tracked(w: &Tensor) -> bool {
    w.view_as(w).requires_grad()
}

/// Whether `a` and `b` are the same tensor (storage, offset and shape).
fn same(a: &Tensor, b: &Tensor) -> bool {
    a.data_ptr() == b.data_ptr() && a.size() == b.size() && a.stride() == b.stride()
}

/// The gradient of a convolution's input spikes `[T, B, C, X, Y]` (`input`) for the gradient `g`
/// `[T, B, O, X', Y']` of its output.
fn spikes_grad(g: &Tensor, weight: &Tensor, stride: i64, input: &[i64]) -> Tensor {
    let s = g.size();
    let g = g.reshape([s[0] * s[1], s[2], s[3], s[4]]);
    conv_input_grad(&g, weight, stride, [input[3], input[4]]).reshape(input)
}

/// Where a forward pass's neuron populations put their surrogate derivative.
#[derive(Clone, Copy)]
pub(crate) enum Neurons<'a> {
    /// On the autograd graph ([`surrogate`]): the result backpropagates with `backward()`.
    Graph,
    /// Cut onto a tape: the result backpropagates with [`Tape::backward`].
    Tape(&'a Tape),
    /// Every neuron update, spike and reset a tensor op of its own, as a network written in
    /// PyTorch runs ([`surrogate::per_op`]; what a CUDA device runs); the same spikes as the
    /// others, slower on CPU. For comparisons with the runtime (`benches/libtorch.rs`).
    PerOp,
}

impl Neurons<'_> {
    /// A binary LIF population ([`surrogate::lif`]).
    pub(crate) fn lif(self, x: &Tensor, p: &LifParams, scale: f64) -> Tensor {
        match self {
            Neurons::Graph => surrogate::lif(x, p, scale),
            Neurons::Tape(tape) => tape.leaky(x, p, scale, false),
            Neurons::PerOp => surrogate::per_op::leaky(x, p, scale, false),
        }
    }

    /// A ternary LIF population ([`surrogate::ternary_lif`]).
    pub(crate) fn ternary_lif(self, x: &Tensor, p: &LifParams) -> Tensor {
        match self {
            Neurons::Graph => surrogate::ternary_lif(x, p),
            Neurons::Tape(tape) => tape.leaky(x, p, 1.0, true),
            Neurons::PerOp => surrogate::per_op::leaky(x, p, 1.0, true),
        }
    }

    /// The IF encoder ([`surrogate::if_encode`]).
    pub(crate) fn if_encode(self, x: &Tensor, steps: i64) -> Tensor {
        match self {
            Neurons::Graph | Neurons::Tape(_) => surrogate::if_encode(x, steps),
            Neurons::PerOp => surrogate::per_op::if_encode(x, steps),
        }
    }

    /// A convolution over `[T, B, ...]` ([`conv_time`]) with stride `stride`.
    pub(crate) fn conv(self, conv: &nn::Conv2D, stride: i64, x: &Tensor) -> Tensor {
        match self {
            Neurons::Graph | Neurons::PerOp => conv_time(conv, x),
            Neurons::Tape(tape) => tape.conv(conv, stride, x),
        }
    }

    /// A membership encoder (`encoder`: the membership function and its parameters) and the
    /// convolution `conv` in one pass ([`encoded_conv`]), where it applies: on host, and off the
    /// graph or cut onto a tape; `None` where the caller runs the encoder and the convolution
    /// themselves.
    pub(crate) fn encoded_conv(
        self,
        pixels: &Tensor,
        encoder: (Membership, &Tensor),
        conv: (&nn::Conv2D, i64),
        steps: i64,
    ) -> Option<Tensor> {
        if !surrogate::on_host(pixels) {
            return None;
        }
        match self {
            Neurons::Graph if !tracked(encoder.1) && !tracked(&conv.0.ws) => {
                Some(encoded_conv::forward(pixels, encoder, conv, steps, false).output)
            }
            Neurons::Graph | Neurons::PerOp => None,
            Neurons::Tape(tape) => tape.encoded_conv(pixels, encoder, conv, steps),
        }
    }

    /// The sum of two populations' spikes that two layers read.
    pub(crate) fn join(self, a: &Tensor, b: &Tensor) -> Tensor {
        match self {
            Neurons::Graph | Neurons::PerOp => a + b,
            Neurons::Tape(tape) => tape.join(a, b),
        }
    }
}

#[cfg(test)]
mod tests;
