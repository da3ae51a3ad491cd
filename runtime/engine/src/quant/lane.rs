//! The lane types of the integer kernels' vectorised loops: i16 where a layer's bound lets every
//! value it computes fit (sixteen lanes to a 256-bit register), i32 otherwise (eight). The trunk
//! convolutions' currents (`raster`) and the attention's score membranes (`attention`) pick one
//! per layer at load and run the same generic loop in either.

use std::ops::{Add, BitAnd, Mul, Shl, Shr, Sub};

/// An integer lane type (i16 or i32) and the arithmetic the loops use on it.
pub(super) trait Lane:
    'static
    + Copy
    + Default
    + PartialOrd
    + From<i8>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + BitAnd<Output = Self>
    + Shl<u32, Output = Self>
    + Shr<u32, Output = Self>
{
    /// `v` in this type; the caller's bound makes it fit.
    fn narrow(v: i32) -> Self;
    fn widen(self) -> i32;
}

impl Lane for i16 {
    #[inline(always)]
    fn narrow(v: i32) -> i16 {
        debug_assert!(i16::try_from(v).is_ok(), "{v} outside the i16 bound");
        v as i16
    }

    #[inline(always)]
    fn widen(self) -> i32 {
        i32::from(self)
    }
}

impl Lane for i32 {
    #[inline(always)]
    fn narrow(v: i32) -> i32 {
        v
    }

    #[inline(always)]
    fn widen(self) -> i32 {
        self
    }
}
