//! Convolutions over time-folded batches, and the gradient of a convolution's input computed on
//! host for [`super::tape::Tape`].
//!
//! libtorch's CPU backward of a strided convolution with few input channels (oneDNN's strided
//! backward-data kernel) is slow, and every trunk's first convolution reads the encoder's 3
//! channels at stride 3 (docs/training.md, "Throughput", has the measurement). This pass computes
//! the same sum,
//! `dx[n, c, s i + ki, s j + kj] += sum_o g[n, o, i, j] w[o, c, ki, kj]` (no padding, dilation 1,
//! one group: the networks' convolutions), with the images of a block of the batch in the
//! innermost axis, so that every multiply-add is a full vector over images.

use tch::nn::Module;
use tch::{Device, Tensor, nn};

use super::scan::{Real, by_kind, host, host_mut};

/// Runs a convolution over `[T, B, C, X, Y]` (the time axis folded into the batch).
pub(crate) fn conv_time(c: &nn::Conv2D, x: &Tensor) -> Tensor {
    let s = x.size();
    let y = c.forward(&x.reshape([s[0] * s[1], s[2], s[3], s[4]]));
    let o = y.size();
    y.reshape([s[0], s[1], o[1], o[2], o[3]])
}

/// Images per block: four AVX2 registers of f32.
const BLOCK: usize = 32;

/// The gradient `[N, C, H, W]` of a convolution's input of size `input` (H, W) for the gradient `g`
/// `[N, O, OH, OW]` of its output, with weights `weight` `[O, C, KH, KW]` and stride `stride`.
/// Both are CPU tensors of one element type (f32 or f64).
pub(crate) fn conv_input_grad(g: &Tensor, weight: &Tensor, stride: i64, input: [i64; 2]) -> Tensor {
    let (gs, ws) = (g.size(), weight.size());
    assert!(
        gs.len() == 4 && ws.len() == 4 && gs[1] == ws[0],
        "g [N, O, OH, OW], weight [O, C, KH, KW]"
    );
    let shape = Shape {
        outputs: ws[0] as usize,
        inputs: ws[1] as usize,
        kernel: [ws[2] as usize, ws[3] as usize],
        stride: stride as usize,
        out: [gs[2] as usize, gs[3] as usize],
        size: input.map(|d| d as usize),
    };
    for a in 0..2 {
        assert_eq!(
            (shape.size[a] - shape.kernel[a]) / shape.stride + 1,
            shape.out[a],
            "output size of a valid convolution"
        );
    }
    let dims = [gs[0], ws[1], input[0], input[1]];
    let (g, weight) = (g.contiguous(), weight.contiguous());
    by_kind(
        &g,
        || typed::<f32>(&g, &weight, &shape, dims),
        || typed::<f64>(&g, &weight, &shape, dims),
    )
}

/// Sizes of one convolution (no padding, dilation 1).
struct Shape {
    outputs: usize,
    inputs: usize,
    kernel: [usize; 2],
    stride: usize,
    out: [usize; 2],
    size: [usize; 2],
}

fn typed<R: Real>(g: &Tensor, weight: &Tensor, s: &Shape, dims: [i64; 4]) -> Tensor {
    // Every element is written when its block of images is copied out.
    let mut dx = Tensor::empty(dims, (R::KIND, Device::Cpu));
    run_dispatch(host::<R>(g), host::<R>(weight), s, host_mut::<R>(&mut dx));
    dx
}

fn run_dispatch<R: Real>(g: &[R], w: &[R], s: &Shape, dx: &mut [R]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: this CPU has AVX2 and FMA, the only features the copy is compiled for.
        unsafe { run_avx2(g, w, s, dx) };
        return;
    }
    run(g, w, s, dx);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_avx2<R: Real>(g: &[R], w: &[R], s: &Shape, dx: &mut [R]) {
    run(g, w, s, dx);
}

/// The loops of [`conv_input_grad`], a block of images at a time: the block's output gradient
/// and input gradient are transposed to images-innermost buffers, and for every output position
/// the gradient of each tap it read is one vector multiply-add per output channel (the output
/// gradients of the position stay in the L1 cache while its taps run).
#[inline(always)]
fn run<R: Real>(g: &[R], w: &[R], s: &Shape, dx: &mut [R]) {
    let ([oh, ow], [height, width], [kh, kw]) = (s.out, s.size, s.kernel);
    let (taps, plane) = (s.inputs * kh * kw, s.inputs * height * width);
    let per_image = s.outputs * oh * ow;
    let images = g.len() / per_image;
    // Weights as [C][KH][KW][O]: one tap's weights of every output channel side by side.
    let mut wt = vec![R::of(0.0); taps * s.outputs];
    for o in 0..s.outputs {
        for t in 0..taps {
            wt[t * s.outputs + o] = w[o * taps + t];
        }
    }
    let mut gb = vec![R::of(0.0); per_image * BLOCK];
    let mut db = vec![R::of(0.0); plane * BLOCK];
    for b in (0..images).step_by(BLOCK) {
        let count = BLOCK.min(images - b);
        // [O, OH, OW, BLOCK], zero past the last image.
        gb.fill(R::of(0.0));
        for l in 0..count {
            for (p, &v) in g[(b + l) * per_image..][..per_image].iter().enumerate() {
                gb[p * BLOCK + l] = v;
            }
        }
        db.fill(R::of(0.0));
        for i in 0..oh {
            for j in 0..ow {
                let column = &gb[(i * ow + j) * BLOCK..];
                for (t, tw) in wt.chunks_exact(s.outputs).enumerate() {
                    let (c, ki, kj) = (t / (kh * kw), t / kw % kh, t % kw);
                    let (y, x) = (s.stride * i + ki, s.stride * j + kj);
                    let at = ((c * height + y) * width + x) * BLOCK;
                    add_tap(&mut db[at..][..BLOCK], column, oh * ow * BLOCK, tw);
                }
            }
        }
        for l in 0..count {
            for (p, d) in dx[(b + l) * plane..][..plane].iter_mut().enumerate() {
                *d = db[p * BLOCK + l];
            }
        }
    }
}

/// `dst += sum_o w[o] column[o * pitch..][..BLOCK]` for one block of images.
#[inline(always)]
fn add_tap<R: Real>(dst: &mut [R], column: &[R], pitch: usize, w: &[R]) {
    let mut acc = [R::of(0.0); BLOCK];
    for (o, &wo) in w.iter().enumerate() {
        let col = &column[o * pitch..][..BLOCK];
        for l in 0..BLOCK {
            acc[l] = wo.mul_add(col[l], acc[l]);
        }
    }
    for l in 0..BLOCK {
        dst[l] = dst[l] + acc[l];
    }
}

#[cfg(test)]
mod tests {
    use tch::Kind;

    use super::*;

    /// Autograd's input gradient of `conv2d` for the same `g` and weights.
    fn autograd(g: &Tensor, w: &Tensor, stride: i64, x_shape: [i64; 4]) -> Tensor {
        let x = Tensor::zeros(x_shape, (w.kind(), Device::Cpu)).set_requires_grad(true);
        let y = x.conv2d::<Tensor>(w, None, [stride, stride], [0, 0], [1, 1], 1);
        (y * g).sum(w.kind()).backward();
        x.grad()
    }

    #[test]
    fn the_input_gradient_is_autograds_for_every_layer_shape() {
        tch::manual_seed(3);
        // (images, inputs, outputs, kernel, stride, size): the cpu preset's trunks, non-square
        // inputs and kernels, a partial block of images and several blocks with a partial last.
        let cases = [
            (2, 3, 8, [5, 5], 3, [64, 64]),
            (3, 3, 8, [7, 7], 3, [75, 75]),
            (BLOCK as i64 * 2 + 3, 8, 16, [3, 3], 2, [20, 20]),
            (BLOCK as i64, 16, 16, [3, 3], 1, [9, 9]),
            (5, 2, 3, [4, 11], 2, [13, 30]),
            (1, 1, 2, [1, 1], 1, [3, 5]),
        ];
        for (n, ci, co, [kh, kw], s, [h, wd]) in cases {
            let w = Tensor::randn([co, ci, kh, kw], (Kind::Double, Device::Cpu));
            let out = [(h - kh) / s + 1, (wd - kw) / s + 1];
            let g = Tensor::randn([n, co, out[0], out[1]], (Kind::Double, Device::Cpu));
            let want = autograd(&g, &w, s, [n, ci, h, wd]);
            let got = conv_input_grad(&g, &w, s, [h, wd]);
            assert_eq!(got.size(), want.size());
            let err = (&got - &want).abs().max().double_value(&[]);
            assert!(
                err < 1e-12,
                "{ci}->{co} k{kh}x{kw} s{s} {h}x{wd}: max error {err}"
            );
            let got32 =
                conv_input_grad(&g.to_kind(Kind::Float), &w.to_kind(Kind::Float), s, [h, wd]);
            let err32 = (got32.to_kind(Kind::Double) - &want)
                .abs()
                .max()
                .double_value(&[]);
            assert!(err32 < 1e-4, "f32 {ci}->{co}: max error {err32}");
        }
    }
}
