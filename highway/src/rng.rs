//! numpy-compatible random numbers: `SeedSequence` → `PCG64` → `Generator`, bit-exact with numpy 2.x
//! for the calls highway-v0 makes (docs/highway-v0.md §6). `choice(n)` is numpy's buffered 32-bit
//! Lemire draw (no draw at all for n == 1) and `uniform(a, b)` is `a + (b - a) · next_double`.

use std::num::NonZeroU32;

/// SeedSequence hash constants (numpy `numpy/random/bit_generator.pyx`).
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
/// numpy's default SeedSequence pool size (4 words of 32 bits).
const POOL_SIZE: usize = 4;
/// PCG64 LCG multiplier (numpy `numpy/random/src/pcg64/pcg64.h`).
const PCG_MULT: u128 = 0x2360_ed05_1fc6_5da4_4385_df64_9fcc_f645;
/// 2⁻⁵³: numpy's `next_double` scale for the top 53 bits of a u64.
const DOUBLE_SCALE: f64 = 1.0 / 9_007_199_254_740_992.0;

/// numpy's `SeedSequence(entropy)` for a non-negative integer entropy, no spawn key, pool size 4.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

impl SeedSequence {
    /// Hashes `entropy` (split into little-endian 32-bit words) into the 4-word pool.
    pub fn new(entropy: u64) -> Self {
        // At most two entropy words, so every pool slot beyond them hashes a 0 and the numpy loop over
        // extra entropy words (i >= POOL_SIZE) never runs.
        let words = [entropy as u32, (entropy >> 32) as u32, 0, 0];
        let mut hash_const = INIT_A;
        let mut hashmix = |value: u32| {
            let mut v = value ^ hash_const;
            hash_const = hash_const.wrapping_mul(MULT_A);
            v = v.wrapping_mul(hash_const);
            v ^ (v >> XSHIFT)
        };
        let mut pool = words.map(&mut hashmix);
        for src in 0..POOL_SIZE {
            for dst in 0..POOL_SIZE {
                if src != dst {
                    let hashed = hashmix(pool[src]);
                    pool[dst] = mix(pool[dst], hashed);
                }
            }
        }
        Self { pool }
    }

    /// The mixed entropy pool (seed 0's is a test vector of docs/highway-v0.md §6).
    pub fn pool(&self) -> [u32; POOL_SIZE] {
        self.pool
    }

    /// `generate_state(4, np.uint64)`: 8 hashed 32-bit words paired little-endian into 4 u64.
    pub fn generate_state_u64x4(&self) -> [u64; 4] {
        let mut hash_const = INIT_B;
        let mut words = [0u32; 8];
        for (i, w) in words.iter_mut().enumerate() {
            let mut v = self.pool[i % POOL_SIZE] ^ hash_const;
            hash_const = hash_const.wrapping_mul(MULT_B);
            v = v.wrapping_mul(hash_const);
            *w = v ^ (v >> XSHIFT);
        }
        std::array::from_fn(|k| u64::from(words[2 * k]) | (u64::from(words[2 * k + 1]) << 32))
    }
}

fn mix(x: u32, y: u32) -> u32 {
    let r = MIX_MULT_L
        .wrapping_mul(x)
        .wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    r ^ (r >> XSHIFT)
}

/// The complete state of a [`Pcg64`], as numpy's `bit_generator.state` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pcg64State {
    /// The 128-bit LCG state (numpy's `state["state"]["state"]`).
    pub state: u128,
    /// The LCG increment, always odd (numpy's `state["state"]["inc"]`); it selects the stream.
    pub inc: u128,
    /// The buffered high half of the last u64 (numpy's `has_uint32`/`uinteger`), if any.
    pub buffered_u32: Option<u32>,
}

/// numpy's PCG64: 128-bit LCG with XSL-RR output and numpy's 32-bit half-word buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pcg64 {
    state: u128,
    inc: u128,
    buffered_u32: Option<u32>,
}

impl Pcg64 {
    /// Seeds like `numpy.random.PCG64(seed_seq)` (`pcg_setseq_128_srandom_r`).
    pub fn from_seed_sequence(seq: &SeedSequence) -> Self {
        let v = seq.generate_state_u64x4();
        let init_state = (u128::from(v[0]) << 64) | u128::from(v[1]);
        let init_seq = (u128::from(v[2]) << 64) | u128::from(v[3]);
        let mut g = Self {
            state: 0,
            inc: (init_seq << 1) | 1,
            buffered_u32: None,
        };
        g.advance();
        g.state = g.state.wrapping_add(init_state);
        g.advance();
        g
    }

    /// A snapshot of the state, for comparison with numpy's `bit_generator.state`.
    pub fn state(&self) -> Pcg64State {
        Pcg64State {
            state: self.state,
            inc: self.inc,
            buffered_u32: self.buffered_u32,
        }
    }

    fn advance(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    /// Steps the LCG, then outputs XSL-RR of the new state. Leaves the 32-bit buffer alone.
    pub fn next_u64(&mut self) -> u64 {
        self.advance();
        let s = self.state;
        let rot = (s >> 122) as u32;
        let x = ((s >> 64) as u64) ^ (s as u64);
        x.rotate_right(rot)
    }

    /// numpy's `next_uint32`: the low half of a fresh u64, then its high half on the next call.
    pub fn next_u32(&mut self) -> u32 {
        if let Some(hi) = self.buffered_u32.take() {
            return hi;
        }
        let n = self.next_u64();
        self.buffered_u32 = Some((n >> 32) as u32);
        n as u32
    }

    /// numpy's `next_double`: the top 53 bits of a u64 scaled to [0, 1).
    pub fn next_double(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * DOUBLE_SCALE
    }
}

/// The subset of `numpy.random.Generator` that highway-v0 and its baseline policies use.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Generator {
    bits: Pcg64,
}

impl Generator {
    /// `numpy.random.default_rng(seed)` = `Generator(PCG64(SeedSequence(seed)))`.
    pub fn from_seed(seed: u64) -> Self {
        Self {
            bits: Pcg64::from_seed_sequence(&SeedSequence::new(seed)),
        }
    }

    /// The underlying bit generator.
    pub fn bit_generator(&mut self) -> &mut Pcg64 {
        &mut self.bits
    }

    /// The bit generator's state (read-only).
    pub fn state(&self) -> Pcg64State {
        self.bits.state()
    }

    /// `Generator.choice(n)` = `integers(0, n)`: uniform in 0..n. For n == 1 nothing is drawn;
    /// otherwise numpy's buffered 32-bit Lemire rejection method.
    pub fn choice(&mut self, n: NonZeroU32) -> u32 {
        let range = n.get() - 1;
        if range == 0 {
            return 0;
        }
        if range == u32::MAX {
            return self.bits.next_u32();
        }
        let n = u64::from(n.get());
        let mut m = u64::from(self.bits.next_u32()) * n;
        let mut leftover = m as u32;
        if u64::from(leftover) < n {
            let threshold = ((u64::from(u32::MAX) - u64::from(range)) % n) as u32;
            while leftover < threshold {
                m = u64::from(self.bits.next_u32()) * n;
                leftover = m as u32;
            }
        }
        (m >> 32) as u32
    }

    /// `Generator.uniform(low, high)` = `low + (high - low) · next_double()`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.bits.next_double()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nz(n: u32) -> NonZeroU32 {
        NonZeroU32::new(n).expect("test sizes are non-zero")
    }

    #[test]
    fn choice_of_one_draws_nothing() {
        let mut g = Generator::from_seed(0);
        let before = g.state();
        assert_eq!(g.choice(nz(1)), 0);
        assert_eq!(g.state(), before);
    }

    #[test]
    fn seed_zero_seed_sequence_pool() {
        // Seed 0's pool as numpy computes it (docs/highway-v0.md §6).
        assert_eq!(
            SeedSequence::new(0).pool(),
            [0xfe40eb07, 0x4f363a36, 0x4eb2009d, 0xc89a7aa7]
        );
    }

    #[test]
    fn two_word_seed_matches_numpy() {
        // numpy 2.4.6: SeedSequence(2**40 + 7).pool and default_rng(2**40 + 7).bit_generator.random_raw(2).
        let seed = (1u64 << 40) + 7;
        assert_eq!(
            SeedSequence::new(seed).pool(),
            [3471921077, 2386518146, 3093627787, 1793934184]
        );
        let mut g = Generator::from_seed(seed);
        assert_eq!(g.bit_generator().next_u64(), 0xd46e9e2034de21aa);
        assert_eq!(g.bit_generator().next_u64(), 0x415badc99c087675);
    }

    #[test]
    fn seed_zero_first_raw_outputs() {
        // Seed 0's first raw outputs as numpy computes them (docs/highway-v0.md §6).
        let mut g = Generator::from_seed(0);
        let raw: Vec<u64> = (0..4).map(|_| g.bit_generator().next_u64()).collect();
        assert_eq!(
            raw,
            [
                0xa30febcfd9c2825f,
                0x4510bdf882d9d721,
                0x0a7d3da94ecde8b8,
                0x043b27b61342f01d
            ]
        );
    }

    #[test]
    fn u32_buffer_survives_64_bit_draws() {
        let mut a = Generator::from_seed(3);
        let mut b = a.clone();
        let first = b.bit_generator().next_u64();
        let lo = a.bit_generator().next_u32();
        let _ = a.uniform(0.0, 1.0);
        let hi = a.bit_generator().next_u32();
        assert_eq!(u64::from(lo) | (u64::from(hi) << 32), first);
    }

    #[test]
    fn mixed_choice_and_uniform_match_numpy() {
        // numpy 2.4.6, default_rng(0): alternate choice((4, 3, 5, 7)[k % 4]) and uniform(21, 24).
        let expected: [(u32, f64); 8] = [
            (3, 21.80936014129161),
            (1, 21.122920571808585),
            (0, 23.439810717600817),
            (0, 23.738266731833164),
            (2, 23.188489682951996),
            (1, 22.630874974396267),
            (2, 23.447560662364594),
            (6, 21.008215500510445),
        ];
        let mut g = Generator::from_seed(0);
        for (k, (c, u)) in expected.into_iter().enumerate() {
            assert_eq!(g.choice(nz([4, 3, 5, 7][k % 4])), c, "choice {k}");
            assert_eq!(g.uniform(21.0, 24.0), u, "uniform {k}");
        }
    }

    #[test]
    fn integers_below_five_match_numpy() {
        // numpy 2.4.6: default_rng(1000).integers(5), twelve times (the random baseline policy).
        let mut g = Generator::from_seed(1000);
        let drawn: Vec<u32> = (0..12).map(|_| g.choice(nz(5))).collect();
        assert_eq!(drawn, [1, 2, 4, 3, 4, 2, 1, 1, 2, 2, 1, 0]);
    }
}
