//! The neuron recurrences of [`super::surrogate`] evaluated off the autograd graph, one pass over
//! host memory per population: every step's spikes and, where a gradient is needed, the two
//! coefficients per neuron and step through which the graph carries the surrogate gradient.
//!
//! A population's spikes `s_t` are a function of its inputs whose surrogate derivative is linear in
//! the input tangent. With `u_t` the membrane after integration (before the threshold test) and
//! `dx_t` the input's tangent, every neuron here satisfies
//! ```text
//! du_t = carry_{t-1} du_{t-1} + k dx_t        ds_t = g_t du_t
//! ```
//! where `k` is the constant factor of the input in `u_t`, `g_t` the derivative of the spike (the
//! arctangent surrogate at the threshold test, [`atan_grad`]) and `carry_t = du_{t+1} / du_t`
//! through the leak and the reset. [`Scan`] holds `gain_t = k g_t` and `carry_t`; the graph then
//! needs only those multiplies and adds instead of every elementwise op of the forward pass.

use std::f64::consts::PI;
use std::ops::{Add, Div, Mul, Neg, Sub};

use tch::kind::Element;
use tch::{Device, Kind, Tensor};

/// Slope of the arctangent surrogate: spikingjelly's `ATan` default (alpha = 2), the surrogate the
/// paper names (paper §VI-C "arctangent surrogate gradients").
pub const ATAN_ALPHA: f64 = 2.0;

/// Element types a scan runs on: the networks train in f32, the gradient tests run in f64.
pub(crate) trait Real:
    Element
    + Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// `x` rounded to this type.
    fn of(x: f64) -> Self;
    /// This value in f64 (exact).
    fn to_f64(self) -> f64;
    /// `self * a + b` rounded once.
    fn mul_add(self, a: Self, b: Self) -> Self;
}

impl Real for f32 {
    fn of(x: f64) -> f32 {
        x as f32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn mul_add(self, a: f32, b: f32) -> f32 {
        f32::mul_add(self, a, b)
    }
}

impl Real for f64 {
    fn of(x: f64) -> f64 {
        x
    }
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn mul_add(self, a: f64, b: f64) -> f64 {
        f64::mul_add(self, a, b)
    }
}

/// Derivative of `atan(pi/2 alpha m)/pi + 1/2` at `m`: `alpha/2 / (1 + (pi/2 alpha m)^2)`.
#[inline(always)]
pub(crate) fn atan_grad<R: Real>(m: R) -> R {
    let one = R::of(1.0);
    let km = m * R::of(PI / 2.0 * ATAN_ALPHA);
    one / (km * km + one) * R::of(ATAN_ALPHA / 2.0)
}

/// `H(m) = [m >= 0]` as 0.0 or 1.0.
#[inline(always)]
fn step<R: Real>(m: R) -> R {
    if m >= R::of(0.0) {
        R::of(1.0)
    } else {
        R::of(0.0)
    }
}

/// One neuron's update, evaluated per neuron and step by [`scan`].
pub(crate) trait Neuron<R: Real>: Copy {
    /// Advances a neuron with membrane `v` and tangent state `d` (both zero at the first step) by
    /// one step of input `x`; returns the spike and, where `GRAD` is set, `gain` and `carry`
    /// (module docs; zero otherwise).
    fn advance<const GRAD: bool>(&self, v: &mut R, d: &mut R, x: R) -> [R; 3];
}

/// The spikes of a population over T steps and, for a gradient, its coefficients (module docs),
/// each `[T, ...]` on the CPU.
pub(crate) struct Scan {
    /// Spikes.
    pub(crate) spikes: Tensor,
    /// `k g_t` and `carry_t` (absent off the graph).
    pub(crate) coefficients: Option<(Tensor, Tensor)>,
}

/// Runs `neuron` over `steps` steps of `x` (a CPU tensor): `x` is `[T, ...]`, or (`constant`) one
/// input `[...]` given at every step. Coefficients are computed where `grad` is set.
pub(crate) fn scan<R: Real>(
    x: &Tensor,
    steps: i64,
    constant: bool,
    grad: bool,
    neuron: impl Neuron<R>,
) -> Scan {
    let input = x.detach().contiguous();
    let mut shape = input.size();
    if constant {
        shape.insert(0, steps);
    }
    assert_eq!(shape[0], steps, "input of {steps} steps");
    let empty = || Tensor::empty(&shape, (R::KIND, Device::Cpu));
    let mut spikes = empty();
    let mut coefficients = grad.then(|| (empty(), empty()));
    {
        let mut out = Outputs {
            spikes: host_mut(&mut spikes),
            coefficients: coefficients
                .as_mut()
                .map(|(g, c)| (host_mut(g), host_mut(c))),
        };
        let (x, steps) = (host(&input), steps as usize);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: this CPU has AVX2, the only feature the copy is compiled for.
            unsafe { run_avx2(neuron, x, steps, &mut out) };
            return Scan {
                spikes,
                coefficients,
            };
        }
        run(neuron, x, steps, &mut out);
    }
    Scan {
        spikes,
        coefficients,
    }
}

/// The output buffers of [`run`], each `[T * n]` for n neurons.
struct Outputs<'a, R> {
    spikes: &'a mut [R],
    coefficients: Option<(&'a mut [R], &'a mut [R])>,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx2<R: Real>(neuron: impl Neuron<R>, x: &[R], steps: usize, out: &mut Outputs<R>) {
    run(neuron, x, steps, out);
}

/// The loops of [`scan`], step by step over all neurons (branch-free bodies, so they vectorise);
/// inlined into a baseline and an AVX2 copy (the same IEEE operations, so the same results).
#[inline(always)]
fn run<R: Real>(neuron: impl Neuron<R>, x: &[R], steps: usize, out: &mut Outputs<R>) {
    let n = out.spikes.len() / steps;
    let constant = x.len() == n;
    let (mut v, mut d) = (vec![R::of(0.0); n], vec![R::of(0.0); n]);
    for t in 0..steps {
        let x = if constant { x } else { &x[t * n..(t + 1) * n] };
        let s = &mut out.spikes[t * n..(t + 1) * n];
        match &mut out.coefficients {
            Some((g, c)) => {
                let (g, c) = (&mut g[t * n..(t + 1) * n], &mut c[t * n..(t + 1) * n]);
                for i in 0..n {
                    [s[i], g[i], c[i]] = neuron.advance::<true>(&mut v[i], &mut d[i], x[i]);
                }
            }
            None => {
                for i in 0..n {
                    s[i] = neuron.advance::<false>(&mut v[i], &mut d[i], x[i])[0];
                }
            }
        }
    }
}

/// The transpose of a LIF population's tangent map (module docs), for the gradient `g` of its
/// spikes `[T, ...]`: the gradient of its input, `l_t = gain_t g_t + carry_t l_{t+1}` from the last
/// step back to the first. All three are contiguous CPU tensors of one element type.
pub(crate) fn leaky_vjp(g: &Tensor, gain: &Tensor, carry: &Tensor) -> Tensor {
    fn typed<R: Real>(g: &Tensor, gain: &Tensor, carry: &Tensor) -> Tensor {
        let mut out = Tensor::empty(g.size(), (R::KIND, Device::Cpu));
        let steps = g.size()[0] as usize;
        let (g, gain, carry) = (host::<R>(g), host::<R>(gain), host::<R>(carry));
        let o = host_mut::<R>(&mut out);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: this CPU has AVX2, the only feature the copy is compiled for.
            unsafe { leaky_vjp_avx2(g, gain, carry, steps, o) };
            return out;
        }
        leaky_vjp_loop(g, gain, carry, steps, o);
        out
    }
    by_kind(
        g,
        || typed::<f32>(g, gain, carry),
        || typed::<f64>(g, gain, carry),
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn leaky_vjp_avx2<R: Real>(g: &[R], gain: &[R], carry: &[R], steps: usize, out: &mut [R]) {
    leaky_vjp_loop(g, gain, carry, steps, out);
}

/// The loop of [`leaky_vjp`] over `[T * n]` slices.
#[inline(always)]
fn leaky_vjp_loop<R: Real>(g: &[R], gain: &[R], carry: &[R], steps: usize, out: &mut [R]) {
    let n = out.len() / steps;
    let last = (steps - 1) * n;
    for i in 0..n {
        out[last + i] = gain[last + i] * g[last + i];
    }
    for t in (0..steps - 1).rev() {
        let (now, later) = out[t * n..].split_at_mut(n);
        let at = t * n;
        for i in 0..n {
            now[i] = gain[at + i] * g[at + i] + carry[at + i] * later[i];
        }
    }
}

/// Runs `f` on the element type of `x` (f32 or f64).
pub(crate) fn by_kind<T>(x: &Tensor, f32: impl FnOnce() -> T, f64: impl FnOnce() -> T) -> T {
    match x.kind() {
        Kind::Float => f32(),
        Kind::Double => f64(),
        k => panic!("spiking neurons run on f32 or f64 tensors, not {k:?}"),
    }
}

/// The values of a contiguous CPU tensor of element type `R`.
pub(crate) fn host<R: Real>(t: &Tensor) -> &[R] {
    check_host::<R>(t);
    if t.numel() == 0 {
        return &[];
    }
    // SAFETY: a contiguous CPU tensor of kind R holds numel() values of R at data_ptr(), and the
    // storage lives while `t` is borrowed.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const R, t.numel()) }
}

/// As [`host`], writable; `t` must be a tensor no other handle reads while the slice lives (the
/// scans' own freshly allocated outputs).
pub(crate) fn host_mut<R: Real>(t: &mut Tensor) -> &mut [R] {
    check_host::<R>(t);
    if t.numel() == 0 {
        return &mut [];
    }
    // SAFETY: as in `host`; the exclusive borrow of the only handle rules out other access.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut R, t.numel()) }
}

fn check_host<R: Real>(t: &Tensor) {
    assert!(
        t.device() == Device::Cpu && t.is_contiguous() && t.kind() == R::KIND,
        "scan buffers are contiguous CPU tensors of {:?}",
        R::KIND
    );
}

/// The Heaviside step alone (no state): gain is the surrogate derivative, no carry.
#[derive(Clone, Copy)]
pub(crate) struct Heaviside;

impl<R: Real> Neuron<R> for Heaviside {
    #[inline(always)]
    fn advance<const GRAD: bool>(&self, _: &mut R, _: &mut R, m: R) -> [R; 3] {
        let g = if GRAD { atan_grad(m) } else { R::of(0.0) };
        [step(m), g, R::of(0.0)]
    }
}

/// LIF `v <- v + (x scale - v) beta`, +1 at `v - threshold >= 0`, and (`TERNARY`) -1 at
/// `threshold_neg - v >= 0`, subtractive reset. `scale` is applied as a multiply even where it is
/// 1.0 (`x * 1.0 == x` exactly).
#[derive(Clone, Copy)]
pub(crate) struct Leaky<R, const TERNARY: bool> {
    pub(crate) beta: R,
    pub(crate) scale: R,
    pub(crate) threshold: R,
    pub(crate) threshold_neg: R,
}

impl<R: Real, const TERNARY: bool> Neuron<R> for Leaky<R, TERNARY> {
    #[inline(always)]
    fn advance<const GRAD: bool>(&self, v: &mut R, _: &mut R, x: R) -> [R; 3] {
        let (one, zero) = (R::of(1.0), R::of(0.0));
        let u = *v + (x * self.scale - *v) * self.beta;
        let mp = u - self.threshold;
        let pos = step(mp);
        let (mn, neg) = if TERNARY {
            let mn = -u + self.threshold_neg;
            (mn, step(mn))
        } else {
            (zero, zero)
        };
        *v = if TERNARY {
            u - pos * self.threshold + neg * -self.threshold_neg
        } else {
            u - pos * self.threshold
        };
        if !GRAD {
            return [pos - neg, zero, zero];
        }
        // The spike's input gain k = beta * scale: u's derivative w.r.t. the unscaled input.
        let k = self.beta * self.scale;
        let leak = one - self.beta;
        let gp = atan_grad(mp);
        if TERNARY {
            let gn = atan_grad(mn);
            let reset = one - self.threshold * gp + self.threshold_neg * gn;
            [pos - neg, k * (gp + gn), leak * reset]
        } else {
            [pos, k * gp, leak * (one - self.threshold * gp)]
        }
    }
}

/// IF encoder neuron: `v += x`, 1.0 at `v - 1 >= 0`, `v -= 1`, with the same input every step.
/// Its tangent `du_t = D_t dx` with `D_0 = 1`, `D_t = 1 + (1 - g_{t-1}) D_{t-1}` (`d` holds
/// `D_t - 1`) is diagonal in the input, so gain is `g_t D_t` and carry unused.
#[derive(Clone, Copy)]
pub(crate) struct IntegrateFire;

impl<R: Real> Neuron<R> for IntegrateFire {
    #[inline(always)]
    fn advance<const GRAD: bool>(&self, v: &mut R, d: &mut R, x: R) -> [R; 3] {
        let one = R::of(1.0);
        let u = *v + x;
        let m = u - one;
        let s = step(m);
        *v = u - s;
        if !GRAD {
            return [s, R::of(0.0), R::of(0.0)];
        }
        let g = atan_grad(m);
        let dt = *d + one;
        *d = (one - g) * dt;
        [s, g * dt, R::of(0.0)]
    }
}
