//! Packing flag bytes into event lists: the events of a layer's step are the nonzero entries of
//! its flags (0 silent, +1 or -1 a spike, one byte per neuron), written as (index, value) pairs to
//! the end of a list, ascending.
//!
//! Both event lists (the f32 engine's `Events`, the integer engine's `Spikes`) pack through
//! [`pack_words`]. Its portable copy visits the set bytes of each eight-byte word with
//! `trailing_zeros`, one branch per spike and per word; at the 5-30 % firing of the paper preset
//! about every second word holds a spike, so those branches mispredict often, and the scan cost
//! more than the neuron update it follows (docs/bench/engine-ab.txt). The AVX2 copy has no branch
//! per word: eight flags at a time, the set lanes' positions come from a table indexed by the
//! word's mask of nonzero bytes, and one shuffle packs the values, one vector store writes eight
//! indices and eight values (those past the spikes are overwritten by the next word or lie beyond
//! the list's length).

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m128i, _mm_cmpeq_epi8, _mm_cvtsi64_si128, _mm_movemask_epi8, _mm_set1_epi8,
    _mm_setzero_si128, _mm_shuffle_epi8, _mm_storel_epi64, _mm256_add_epi32, _mm256_cvtepi8_epi32,
    _mm256_cvtepi32_ps, _mm256_cvtepu8_epi32, _mm256_set1_epi32, _mm256_storeu_ps,
    _mm256_storeu_si256,
};

use crate::simd::Simd;

/// Slots a list must hold beyond its events for [`pack_words`]' vector stores: the last word's
/// store writes eight, whatever its spikes.
pub(crate) const PACK_SLACK: usize = 8;

/// A list's value type: the flag's value as a number.
pub(crate) trait PackValue: Copy {
    fn from_flag(flag: i8) -> Self;

    /// Stores the eight flag bytes in the low half of `flags` as eight values at `at`.
    ///
    /// # Safety
    /// `at` is valid for writing eight values; the CPU has AVX2.
    #[cfg(target_arch = "x86_64")]
    unsafe fn store8(flags: __m128i, at: *mut Self);
}

/// The byte types hold a flag's byte as it is.
macro_rules! byte_value {
    ($t:ty) => {
        impl PackValue for $t {
            #[inline(always)]
            fn from_flag(flag: i8) -> $t {
                flag as $t
            }

            #[cfg(target_arch = "x86_64")]
            #[inline(always)]
            unsafe fn store8(flags: __m128i, at: *mut $t) {
                // SAFETY: the caller's promise: eight bytes writable at `at`.
                unsafe { _mm_storel_epi64(at.cast(), flags) }
            }
        }
    };
}

byte_value!(i8);
byte_value!(u8);

impl PackValue for f32 {
    #[inline(always)]
    fn from_flag(flag: i8) -> f32 {
        f32::from(flag)
    }

    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn store8(flags: __m128i, at: *mut f32) {
        // SAFETY: the caller's promises: eight f32 writable at `at`, AVX2.
        unsafe { _mm256_storeu_ps(at, _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(flags))) }
    }
}

/// For each mask of eight lanes, the positions of its set lanes, ascending, one per byte from
/// the lowest (the remaining bytes 0).
#[cfg(target_arch = "x86_64")]
static LANES: [u64; 256] = lane_table();

/// The positions of the set lanes of the eight-lane mask `set`, one per byte from the lowest
/// (for packers that compute their masks themselves, `crate::quant::layer`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn lane_positions(set: u8) -> u64 {
    LANES[usize::from(set)]
}

#[cfg(target_arch = "x86_64")]
const fn lane_table() -> [u64; 256] {
    let mut table = [0; 256];
    let mut mask = 0;
    while mask < 256 {
        let (mut lane, mut n, mut packed) = (0, 0, 0u64);
        while lane < 8 {
            if mask & (1 << lane) != 0 {
                packed |= (lane as u64) << (8 * n);
                n += 1;
            }
            lane += 1;
        }
        table[mask] = packed;
        mask += 1;
    }
    table
}

/// Appends the events of `bytes` to `index[..len]` / `value[..len]`: the entries read eight at a
/// time by `word` as words of eight bytes (byte k of the word for entry k of the eight: 0x00 no
/// event, any other byte an event with that byte as its value: 0x01 a +1 spike, 0xFF a -1 spike,
/// or a raster byte), entry i with index `base + i`. `index` and `value` must have room for
/// `len + bytes.len()` events plus [`PACK_SLACK`]. Returns the new length and the number of 0xFF
/// (-1) events appended.
#[inline(always)]
pub(crate) fn pack_words<B: Copy + Default, V: PackValue>(
    simd: Simd,
    bytes: &[B],
    base: u32,
    word: impl Fn(&[B; 8]) -> u64,
    (index, value): (&mut [u32], &mut [V]),
    len: usize,
) -> (usize, usize) {
    let room = len + bytes.len() + PACK_SLACK;
    assert!(
        index.len() >= room && value.len() >= room,
        "event list without room for {} entries and the packing slack",
        bytes.len()
    );
    let (whole, rest) = bytes.as_chunks::<8>();
    let mut padded = [B::default(); 8];
    padded[..rest.len()].copy_from_slice(rest);
    let tail = (!rest.is_empty()).then_some(&padded);
    // Whole words by index, then the padded tail (a chained iterator tests which half it is in
    // at every word).
    let words = Words { whole, tail, word };
    let slots = Slots { index, value, len };
    match simd {
        Simd::Portable => pack_portable(words, base, slots),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Simd::Avx2` is only made on a CPU with AVX2, BMI1 and POPCNT; the room for
        // every word's eight slots was checked above (each word adds at most eight events).
        Simd::Avx2 => unsafe { pack_avx2(words, base, slots) },
    }
}

/// The event list [`pack_words`] appends to: its slots and the events held.
struct Slots<'a, V> {
    index: &'a mut [u32],
    value: &'a mut [V],
    len: usize,
}

/// The words of [`pack_words`]' entries: `whole` ones, then the padded `tail`, each read by
/// `word`.
struct Words<'a, B, F> {
    whole: &'a [[B; 8]],
    tail: Option<&'a [B; 8]>,
    word: F,
}

impl<B, F: Fn(&[B; 8]) -> u64> Words<'_, B, F> {
    /// Calls `f(k, word k)` for every word in order.
    #[inline(always)]
    fn for_each(&self, mut f: impl FnMut(usize, u64)) {
        for k in 0..self.whole.len() {
            f(k, (self.word)(&self.whole[k]));
        }
        if let Some(tail) = self.tail {
            f(self.whole.len(), (self.word)(tail));
        }
    }
}

/// [`pack_words`]' portable loop: per word, its nonzero bytes by `trailing_zeros`.
#[inline(always)]
fn pack_portable<B, V: PackValue>(
    words: Words<'_, B, impl Fn(&[B; 8]) -> u64>,
    base: u32,
    slots: Slots<'_, V>,
) -> (usize, usize) {
    let Slots {
        index,
        value,
        mut len,
    } = slots;
    let mut negative = 0;
    words.for_each(|k, w| {
        if w == 0 {
            return;
        }
        // 0xFF bytes: the zero bytes of !w (most words have none: no popcount, which is
        // software on baseline x86-64).
        let minus = !nonzero_bytes(!w) & HIGH_BITS;
        if minus != 0 {
            negative += minus.count_ones() as usize;
        }
        let mut set = nonzero_bytes(w);
        while set != 0 {
            let b = set.trailing_zeros() / 8;
            index[len] = base + 8 * k as u32 + b;
            value[len] = V::from_flag((w >> (8 * b)) as u8 as i8);
            len += 1;
            set &= set - 1;
        }
    });
    (len, negative)
}

/// Bit 7 of each nonzero byte of `w`: the low seven bits plus 0x7F carry into bit 7 exactly when
/// one of them is set (never into the next byte), and bit 7 itself is or-ed in.
#[inline(always)]
fn nonzero_bytes(w: u64) -> u64 {
    ((w & !HIGH_BITS).wrapping_add(!HIGH_BITS) | w) & HIGH_BITS
}

/// Bit 7 of each byte of a word.
const HIGH_BITS: u64 = 0x8080_8080_8080_8080;

/// [`pack_words`]' AVX2 loop: eight flags per step without a branch.
///
/// # Safety
/// The CPU has AVX2, BMI1 and POPCNT; `index` and `value` have room for eight slots past every
/// length the loop reaches before its last word, i.e. `len + 8 * words` slots.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,bmi1,popcnt")]
unsafe fn pack_avx2<B, V: PackValue>(
    words: Words<'_, B, impl Fn(&[B; 8]) -> u64>,
    base: u32,
    slots: Slots<'_, V>,
) -> (usize, usize) {
    let (index, value) = (slots.index.as_mut_ptr(), slots.value.as_mut_ptr());
    let (mut len, mut negative) = (slots.len, 0);
    let (zero, minus_one) = (_mm_setzero_si128(), _mm_set1_epi8(-1));
    let (mut offset, eight) = (_mm256_set1_epi32(base as i32), _mm256_set1_epi32(8));
    words.for_each(|_, w| {
        let flags = _mm_cvtsi64_si128(w as i64);
        let silent = _mm_movemask_epi8(_mm_cmpeq_epi8(flags, zero)) as u32;
        let set = !silent & 0xFF;
        // The upper eight bytes are zero, never -1: no mask needed.
        let minus = _mm_movemask_epi8(_mm_cmpeq_epi8(flags, minus_one)) as u32;
        let lanes = _mm_cvtsi64_si128(LANES[set as usize] as i64);
        let indices = _mm256_add_epi32(_mm256_cvtepu8_epi32(lanes), offset);
        // SAFETY: the caller's room: eight slots from `len` (at most 8 k events so far).
        unsafe {
            _mm256_storeu_si256(index.add(len).cast(), indices);
            V::store8(_mm_shuffle_epi8(flags, lanes), value.add(len));
        }
        len += set.count_ones() as usize;
        negative += minus.count_ones() as usize;
        offset = _mm256_add_epi32(offset, eight);
    });
    (len, negative)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::draw;

    /// Every copy packs the same events as a plain filter, for lengths around the word size,
    /// densities from silent to full, both value types, after events already held.
    #[test]
    fn every_copy_packs_the_nonzero_flags_in_order() {
        for len in [0, 1, 7, 8, 9, 16, 37, 64, 100] {
            for percent in [0, 5, 30, 70, 100] {
                let seed = (len * 101 + percent) as u64;
                let flags: Vec<i8> = (0..len)
                    .map(|i| match draw(seed, i, 100) < percent as u64 {
                        false => 0,
                        true if draw(seed ^ 3, i, 4) == 0 => -1,
                        true => 1,
                    })
                    .collect();
                let held = 3;
                let expect: Vec<(u32, i8)> = (0..held as u32)
                    .map(|i| (i, 1))
                    .chain(
                        (flags.iter().enumerate())
                            .filter(|&(_, &f)| f != 0)
                            .map(|(i, &f)| (50 + i as u32, f)),
                    )
                    .collect();
                let negatives = flags.iter().filter(|&&f| f == -1).count();
                for simd in Simd::available() {
                    let room = held + len + PACK_SLACK;
                    let (mut index, mut value) = (vec![0u32; room], vec![0f32; room]);
                    for i in 0..held {
                        (index[i], value[i]) = (i as u32, 1.0);
                    }
                    let word = |w: &[i8; 8]| u64::from_le_bytes(w.map(|f| f as u8));
                    let lists = (&mut index[..], &mut value[..]);
                    let (n, minus) = pack_words(simd, &flags, 50, word, lists, held);
                    let got: Vec<(u32, i8)> = (index[..n].iter().zip(&value[..n]))
                        .map(|(&i, &v)| (i, v as i8))
                        .collect();
                    let what = format!("{simd:?} len {len} at {percent} %");
                    assert_eq!(got, expect, "{what}");
                    assert_eq!(minus, negatives, "{what}: negatives");
                    let mut bytes = vec![0i8; room];
                    let lists = (&mut index[..], &mut bytes[..]);
                    let (n8, minus8) = pack_words(simd, &flags, 50, word, lists, held);
                    assert_eq!((n8, minus8), (n, minus), "{what}: i8 values");
                    assert_eq!(
                        &bytes[held..n],
                        &flags_nonzero(&flags)[..],
                        "{what}: i8 values"
                    );
                }
            }
        }
    }

    /// Any nonzero byte is an event with its value (raster bytes, 0x80 and 0xFF included), in
    /// every copy; the count of 0xFF bytes comes back.
    #[test]
    fn every_copy_packs_any_nonzero_byte() {
        for len in [5, 8, 21, 64, 147] {
            let bytes: Vec<u8> = (0..len)
                .map(|i| match draw(len as u64, i, 6) {
                    0 | 1 => 0,
                    2 => 0xFF,
                    3 => 0x80,
                    _ => draw(len as u64 ^ 9, i, 256) as u8,
                })
                .collect();
            let expect: Vec<(u32, u8)> = (bytes.iter().enumerate())
                .filter(|&(_, &b)| b != 0)
                .map(|(i, &b)| (7 + i as u32, b))
                .collect();
            let ff = bytes.iter().filter(|&&b| b == 0xFF).count();
            for simd in Simd::available() {
                let room = len + PACK_SLACK;
                let (mut index, mut value) = (vec![0u32; room], vec![0u8; room]);
                let word = |w: &[u8; 8]| u64::from_le_bytes(*w);
                let lists = (&mut index[..], &mut value[..]);
                let (n, minus) = pack_words(simd, &bytes, 7, word, lists, 0);
                let got: Vec<(u32, u8)> = index[..n]
                    .iter()
                    .copied()
                    .zip(value[..n].iter().copied())
                    .collect();
                assert_eq!(got, expect, "{simd:?} len {len}");
                assert_eq!(minus, ff, "{simd:?} len {len}: 0xFF bytes");
            }
        }
    }

    fn flags_nonzero(flags: &[i8]) -> Vec<i8> {
        flags.iter().copied().filter(|&f| f != 0).collect()
    }

    #[test]
    fn a_list_without_room_is_refused() {
        let result = std::panic::catch_unwind(|| {
            let (mut index, mut value) = (vec![0u32; 10], vec![0i8; 10]);
            let word = |w: &[i8; 8]| u64::from_le_bytes(w.map(|f| f as u8));
            pack_words(
                Simd::Portable,
                &[1; 4],
                0,
                word,
                (&mut index, &mut value),
                0,
            )
        });
        assert!(
            result.is_err(),
            "10 slots hold 4 entries but not the slack of 8"
        );
    }
}
