//! The one choice of vector instructions: a [`Simd`] value picked when the engine is built
//! ([`Simd::detect`], or [`Simd::Portable`] to force the baseline) and kept by every layer whose
//! kernel has a vector copy, and [`simd_copies!`], which compiles such a kernel's loop once per
//! choice.
//!
//! Every copy runs the same IEEE operations in the same order, so all copies return the same
//! results bit for bit; the tests run each kernel with every choice this CPU offers
//! ([`Simd::available`]) and compare.

/// Which compiled copy of the vector kernels runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Simd {
    /// The target's baseline instructions (SSE2 on x86-64, NEON on aarch64).
    Portable,
    /// x86-64 with AVX2, BMI1 and POPCNT ([`simd_copies!`]'s feature list); only
    /// [`Simd::detect`] makes this value, which the copies' safety rests on.
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Simd {
    /// The fastest copy this CPU runs.
    pub(crate) fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("bmi1")
            && is_x86_feature_detected!("popcnt")
        {
            return Simd::Avx2;
        }
        Simd::Portable
    }

    /// Every copy this CPU runs, the portable one first.
    #[cfg(test)]
    pub(crate) fn available() -> Vec<Simd> {
        let mut all = vec![Simd::Portable];
        if Simd::detect() != Simd::Portable {
            all.push(Simd::detect());
        }
        all
    }
}

/// Defines a kernel method `name` that runs its loop `pass` (an `#[inline(always)]` method of the
/// same receiver and arguments) in the copy a [`Simd`] value selects, and `name_avx2`, the copy
/// compiled for AVX2, BMI1 and POPCNT. The value comes either from an expression over the
/// receiver and arguments (`, by expr`: a kernel that stores its choice) or from the method's own
/// first parameter (`name(&self, simd: Simd, ...)`, not passed on to the loop). Generic
/// parameters go in brackets after the name.
///
/// ```text
/// simd_copies! { /// docs
///     vis fn name(&self or &mut self, args) -> Ret = name_avx2 => pass, by expr }
/// simd_copies! { /// docs
///     vis fn name[X: Bound](&self, simd: Simd, args) -> Ret = name_avx2 => pass }
/// ```
macro_rules! simd_copies {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident $([$($gen:tt)*])?
            (&$s:ident, $simd:ident: Simd $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?
            = $avx2:ident => $pass:ident
    ) => {
        simd_copies!(@emit [&$s] $s, [$($($gen)*)?], [, $simd: $crate::simd::Simd], $simd,
            $(#[$attr])* $vis fn $name($($arg: $ty),*) [$($ret)?] = $avx2 => $pass);
    };
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident(&mut $s:ident $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?
            = $avx2:ident => $pass:ident, by $selector:expr
    ) => {
        simd_copies!(@emit [&mut $s] $s, [], [], $selector,
            $(#[$attr])* $vis fn $name($($arg: $ty),*) [$($ret)?] = $avx2 => $pass);
    };
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident(&$s:ident $(, $arg:ident: $ty:ty)* $(,)?) $(-> $ret:ty)?
            = $avx2:ident => $pass:ident, by $selector:expr
    ) => {
        simd_copies!(@emit [&$s] $s, [], [], $selector,
            $(#[$attr])* $vis fn $name($($arg: $ty),*) [$($ret)?] = $avx2 => $pass);
    };
    (
        @emit [$($receiver:tt)*] $s:ident, [$($gen:tt)*], [$($choice:tt)*], $selector:expr,
        $(#[$attr:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) [$($ret:ty)?]
            = $avx2:ident => $pass:ident
    ) => {
        $(#[$attr])*
        $vis fn $name<$($gen)*>($($receiver)* $($choice)* $(, $arg: $ty)*) $(-> $ret)? {
            let simd: $crate::simd::Simd = $selector;
            match simd {
                $crate::simd::Simd::Portable => $s.$pass($($arg),*),
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `Simd::Avx2` is only made by `Simd::detect`, on a CPU with AVX2, BMI1
                // and POPCNT, the features the copy is compiled for.
                $crate::simd::Simd::Avx2 => unsafe { $s.$avx2($($arg),*) },
            }
        }

        #[doc = concat!("[`Self::", stringify!($name), "`] compiled for AVX2, BMI1 and POPCNT.")]
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,bmi1,popcnt")]
        fn $avx2<$($gen)*>($($receiver)* $(, $arg: $ty)*) $(-> $ret)? {
            $s.$pass($($arg),*)
        }
    };
}
