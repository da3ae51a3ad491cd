//! Helpers of the unit tests.

/// A deterministic draw in 0..n for (seed, i): one round of a 64-bit mix of the two.
pub(crate) fn draw(seed: u64, i: usize, n: u64) -> u64 {
    let z =
        (seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    (z ^ (z >> 31)) % n
}
