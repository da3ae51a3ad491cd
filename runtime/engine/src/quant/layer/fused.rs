//! The neuron update of a token layer fused with the packing of its spikes, eight neurons at a
//! time with AVX2, for the shift leak `v + ((x - v) >> k)` (tau_m a power of two: the paper's 2).
//! The portable pass ([`TokenNeurons::pass`]) writes a flag byte per neuron that
//! [`Spikes::push_flags`] then reads back and compares with zero to find the spikes; here the
//! compares that decide the spikes already give their lanes' mask, which indexes the lane table of
//! `crate::pack` directly: the events' indices and values are stored from registers, no flag is
//! written or read. The arithmetic is the portable pass's, lane by lane (module doc of
//! [`super`]: `x - v` fits i32), so the membranes and spikes are equal.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m128i, __m256i, _mm_cvtsi32_si128, _mm_cvtsi64_si128, _mm_loadu_si128, _mm_packs_epi16,
    _mm_packs_epi32, _mm_setzero_si128, _mm_shuffle_epi8, _mm_storel_epi64, _mm_storeu_si128,
    _mm256_add_epi32, _mm256_and_si256, _mm256_andnot_si256, _mm256_castsi256_ps,
    _mm256_castsi256_si128, _mm256_cmpgt_epi32, _mm256_cvtepi16_epi32, _mm256_cvtepu8_epi32,
    _mm256_extracti128_si256, _mm256_loadu_si256, _mm256_movemask_ps, _mm256_or_si256,
    _mm256_set1_epi32, _mm256_setzero_si256, _mm256_sll_epi32, _mm256_sra_epi32,
    _mm256_storeu_si256, _mm256_sub_epi32,
};

use super::{Spikes, TokenNeurons};
use crate::pack::{PACK_SLACK, lane_positions};

impl TokenNeurons<'_> {
    /// The update with leak shift `k`, negative thresholds `down` (ternary neurons) and wide
    /// sums `wide`, its spikes appended to `out` with indices from `first`.
    ///
    /// # Safety
    /// The CPU has AVX2, BMI1 and POPCNT.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,popcnt")]
    pub(super) unsafe fn fused_shift_avx2(
        self,
        k: u32,
        (down, wide): (Option<&[i32]>, Option<&mut [i32]>),
        out: &mut Spikes,
        first: usize,
    ) {
        // SAFETY: the caller's promise (AVX2); each copy checks its slices' lengths.
        unsafe {
            match down {
                None => self.fused::<false>(k, (&[], wide), out, first),
                Some(down) => self.fused::<true>(k, (down, wide), out, first),
            }
        }
    }

    /// [`TokenNeurons::fused_shift_avx2`] for binary or `TERNARY` neurons.
    ///
    /// # Safety
    /// The CPU has AVX2, BMI1 and POPCNT.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,popcnt")]
    unsafe fn fused<const TERNARY: bool>(
        mut self,
        k: u32,
        (down, mut wide): (&[i32], Option<&mut [i32]>),
        out: &mut Spikes,
        first: usize,
    ) {
        let shift_by = self.shift;
        let (partial, rest, membrane, up, flags) = self.slices();
        let n = flags.len();
        assert!(
            !TERNARY || down.len() >= n,
            "a negative threshold per neuron"
        );
        assert!(
            wide.as_ref().is_none_or(|w| w.len() >= n),
            "a wide sum per neuron"
        );
        out.reserve(n + PACK_SLACK);
        let (index, value) = (out.index.as_mut_ptr(), out.value.as_mut_ptr());
        let mut len = out.len;
        let (shift, leak) = (
            _mm_cvtsi32_si128(shift_by as i32),
            _mm_cvtsi32_si128(k as i32),
        );
        let (ones, minus_one) = (_mm256_set1_epi32(1), _mm256_set1_epi32(-1));
        let whole = n - n % 8;
        for i in (0..whole).step_by(8) {
            // SAFETY: i + 8 <= n, the length of every slice read or written (asserted above for
            // `down` and `wide`); `out` has room for the eight slots at `len` <= its events + i.
            unsafe {
                let at = |s: &[i32]| s.as_ptr().add(i).cast::<__m256i>();
                let partial_at = partial.as_mut_ptr().add(i).cast::<__m128i>();
                let mut sum = _mm256_cvtepi16_epi32(_mm_loadu_si128(partial_at));
                _mm_storeu_si128(partial_at, _mm_setzero_si128());
                if let Some(wide) = wide.as_deref_mut() {
                    let w = wide.as_mut_ptr().add(i).cast::<__m256i>();
                    sum = _mm256_add_epi32(sum, _mm256_loadu_si256(w));
                    _mm256_storeu_si256(w, _mm256_setzero_si256());
                }
                let x =
                    _mm256_add_epi32(_mm256_sll_epi32(sum, shift), _mm256_loadu_si256(at(rest)));
                let m = membrane.as_mut_ptr().add(i).cast::<__m256i>();
                let v0 = _mm256_loadu_si256(m);
                let v = _mm256_add_epi32(v0, _mm256_sra_epi32(_mm256_sub_epi32(x, v0), leak));
                let up = _mm256_loadu_si256(at(up));
                // v < up: silent upward; its complement fires (reset by up).
                let below = _mm256_cmpgt_epi32(up, v);
                let mut reset = _mm256_andnot_si256(below, up);
                let mut set = !_mm256_movemask_ps(_mm256_castsi256_ps(below)) as u32 & 0xFF;
                // Binary neurons' events are all +1; ternary ones' +1, -1 or 0 per lane.
                let mut flags = _mm256_set1_epi32(1);
                if TERNARY {
                    // v < up and v <= down: fires downward (reset by down).
                    let down = _mm256_loadu_si256(at(down));
                    let fire_down = _mm256_andnot_si256(_mm256_cmpgt_epi32(v, down), below);
                    reset = _mm256_or_si256(reset, _mm256_and_si256(fire_down, down));
                    set |= _mm256_movemask_ps(_mm256_castsi256_ps(fire_down)) as u32;
                    let fire_up = _mm256_andnot_si256(below, minus_one);
                    flags = _mm256_or_si256(_mm256_and_si256(fire_up, ones), fire_down);
                }
                // The set lanes' positions; their values packed to bytes in lane order.
                let lanes = _mm_cvtsi64_si128(lane_positions(set as u8) as i64);
                let words = _mm_packs_epi32(
                    _mm256_castsi256_si128(flags),
                    _mm256_extracti128_si256::<1>(flags),
                );
                let values = _mm_shuffle_epi8(_mm_packs_epi16(words, words), lanes);
                _mm256_storeu_si256(m, _mm256_sub_epi32(v, reset));
                let first = _mm256_set1_epi32((first + i) as i32);
                let indices = _mm256_add_epi32(_mm256_cvtepu8_epi32(lanes), first);
                _mm256_storeu_si256(index.add(len).cast(), indices);
                _mm_storel_epi64(value.add(len).cast(), values);
                len += set.count_ones() as usize;
            }
        }
        out.len = len;
        // The last neurons of a pass that is not whole words, one at a time.
        let tail = TokenNeurons {
            partial: &mut partial[whole..],
            rest: &rest[whole..],
            membrane: &mut membrane[whole..],
            up: &up[whole..],
            flags: &mut flags[whole..],
            shift: shift_by,
        };
        let down_at = |j: usize| if TERNARY { down[whole + j] } else { i32::MIN };
        let leak = move |v: i32, x: i32| v + ((x - v) >> k);
        tail.with_wide::<TERNARY>(leak, down_at, wide.map(|w| &mut w[whole..]));
        out.push_flags(crate::simd::Simd::Avx2, &flags[whole..n], first + whole);
    }
}
