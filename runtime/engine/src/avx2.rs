//! The run-time choice of an AVX2 copy, shared by the loops that gain from eight-lane vectors.
//!
//! [`avx2_copy!`] defines a method that runs its loop, an `#[inline(always)]` method of the same
//! receiver and arguments, in a copy compiled for AVX2 when the CPU has it (checked per call: a
//! cached flag) and in the target's baseline copy otherwise. Both copies run the same IEEE
//! operations, so they return the same results bit for bit; tests call the loop directly to run
//! the baseline copy on AVX2 machines too.

/// `avx2_copy! { /// docs  vis fn name(&self or &mut self, args) -> Ret = name_avx2 => loop_fn }`
/// defines `name` (dispatching) and `name_avx2` (the AVX2 copy) around `loop_fn`.
macro_rules! avx2_copy {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident(&mut $s:ident $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty
            = $avx2:ident => $pass:ident
    ) => {
        avx2_copy!(@emit [&mut $s] $s, $(#[$attr])* $vis fn $name($($arg: $ty),*) -> $ret
            = $avx2 => $pass);
    };
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident(&$s:ident $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty
            = $avx2:ident => $pass:ident
    ) => {
        avx2_copy!(@emit [&$s] $s, $(#[$attr])* $vis fn $name($($arg: $ty),*) -> $ret
            = $avx2 => $pass);
    };
    (
        @emit [$($receiver:tt)*] $s:ident,
        $(#[$attr:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $avx2:ident => $pass:ident
    ) => {
        $(#[$attr])*
        $vis fn $name($($receiver)* $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: this CPU has AVX2, the only feature the copy is compiled for.
                return unsafe { $s.$avx2($($arg),*) };
            }
            $s.$pass($($arg),*)
        }

        #[doc = concat!("[`Self::", stringify!($name), "`] compiled for AVX2.")]
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx2($($receiver)* $(, $arg: $ty)*) -> $ret {
            $s.$pass($($arg),*)
        }
    };
}
