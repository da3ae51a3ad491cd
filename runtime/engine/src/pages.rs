//! Large weight arrays in transparent huge pages. An event-driven layer reads the weight rows of
//! its input events in the order the events come, so the rows of a large layer (the `paper`
//! head's 512 x 5408 weights: 11 MB as f32) lie on thousands of 4 KiB pages, more than the TLB
//! holds, and a row can cost a page walk (a nested one under a hypervisor); in 2 MiB pages a
//! handful of entries cover them. Measured: 1-15 % less time per frame (p50, six rounds) at the
//! `paper` preset's busy end on the development VM, none at its calibrated gain
//! (docs/bench/engine-ab.txt, "Huge pages for large weight arrays").
//!
//! [`Rows::new`] keeps an array of at least [`HUGE_MIN`] bytes in an allocation aligned to
//! [`HUGE_PAGE`], advised `MADV_HUGEPAGE` before it is written (Linux with transparent huge pages
//! in `madvise` or `always` mode; elsewhere the advice is skipped and the array is just aligned);
//! smaller arrays stay plain vectors.
//!
//! An array larger than a core's second-level cache does not stay there between the frames, or
//! even the time steps, that read its rows, so the first load of each row an event reads would
//! wait for the third level or memory: from [`PREFETCH_MIN`] bytes on (huge or not),
//! [`Rows::prefetch`] asks for a row [`PREFETCH_AHEAD`] events before it is added. What it
//! gained: docs/bench/engine-ab.txt, "Session 15" (the paper head, in the hot loop), and
//! docs/bench/README.md, "Cold frames" (the shipped model's 1.6 MB head, in the daemon at 10 Hz).

use std::alloc::{Layout, alloc, dealloc};
use std::ops::Deref;
use std::ptr::NonNull;

/// The huge page size of x86-64 and aarch64 (4 KiB granule).
pub(crate) const HUGE_PAGE: usize = 2 << 20;
/// Arrays from this size on are allocated aligned to a huge page, so they fill at least one.
pub(crate) const HUGE_MIN: usize = HUGE_PAGE;

/// Arrays from this size on have their rows prefetched ([`Rows::prefetch`]): the smallest
/// second-level cache of current x86-64 cores (256 KiB to 2 MiB per core; 512 KiB on the
/// development host), so an array that may not stay there is prefetched. Below it the hint would
/// only cost instructions (prefetching every layer's rows made no difference in the hot loop).
pub(crate) const PREFETCH_MIN: usize = 256 << 10;

/// Events ahead whose weight rows an event-driven layer on a large array prefetches
/// ([`Rows::prefetch`]): far enough for a row to arrive from memory while the rows before it are
/// added.
pub(crate) const PREFETCH_AHEAD: usize = 8;

/// A read-only array of weights, in huge pages when large ([`Rows::new`]).
pub(crate) struct Rows<T: Copy>(Store<T>);

enum Store<T> {
    Plain(Vec<T>),
    Huge(Aligned<T>),
}

/// `len` values of `T` at `ptr`, owned, in an allocation of `layout`.
struct Aligned<T> {
    ptr: NonNull<T>,
    len: usize,
    layout: Layout,
}

// SAFETY: `Aligned` owns its allocation exclusively (like a `Box<[T]>`), so it can move to and be
// shared between threads as `T` can.
unsafe impl<T: Send> Send for Aligned<T> {}
// SAFETY: as above; it hands out only shared references to its values.
unsafe impl<T: Sync> Sync for Aligned<T> {}

impl<T: Copy> Rows<T> {
    /// The values of `data`: moved into a huge-page-aligned allocation when they take at least
    /// [`HUGE_MIN`] bytes (and that allocation succeeds), else kept as they are.
    pub(crate) fn new(data: Vec<T>) -> Rows<T> {
        let bytes = std::mem::size_of_val(data.as_slice());
        if bytes < HUGE_MIN {
            return Rows(Store::Plain(data));
        }
        match Aligned::copy_of(&data) {
            Some(aligned) => Rows(Store::Huge(aligned)),
            None => Rows(Store::Plain(data)),
        }
    }

    /// Asks the CPU to bring the values `start..start + len` into the first-level cache ahead
    /// of their use, when the array is large (at least [`PREFETCH_MIN`] bytes, so it may not stay
    /// in the second-level cache and every row an event reads would start with a miss). A hint:
    /// it reads and changes nothing; no instruction outside x86-64.
    #[inline(always)]
    pub(crate) fn prefetch(&self, start: usize, len: usize) {
        #[cfg(target_arch = "x86_64")]
        if std::mem::size_of_val::<[T]>(self) >= PREFETCH_MIN {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            let per_line = (64 / std::mem::size_of::<T>()).max(1);
            for line in self[start..][..len].chunks(per_line) {
                // SAFETY: a prefetch of an address inside the array; it dereferences nothing.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(line.as_ptr().cast()) };
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (start, len);
    }

    /// Whether the values are in the huge-page-aligned allocation.
    #[cfg(test)]
    fn is_aligned(&self) -> bool {
        matches!(self.0, Store::Huge(_))
    }
}

impl<T: Copy> Aligned<T> {
    /// A copy of `data` in a new allocation aligned to [`HUGE_PAGE`], advised for huge pages
    /// before the copy touches it; `None` if the allocation fails.
    fn copy_of(data: &[T]) -> Option<Aligned<T>> {
        let layout = Layout::from_size_align(std::mem::size_of_val(data), HUGE_PAGE).ok()?;
        debug_assert!(
            layout.size() >= HUGE_MIN,
            "only arrays of HUGE_MIN bytes come here"
        );
        // SAFETY: the layout has a nonzero size (at least HUGE_MIN bytes).
        let raw = unsafe { alloc(layout) };
        let ptr = NonNull::new(raw.cast::<T>())?;
        advise_huge(raw, layout.size());
        // SAFETY: `ptr` is valid for `data.len()` writes of T (the layout's size, and its alignment
        // is a multiple of T's), and a fresh allocation does not overlap `data`.
        unsafe { std::ptr::copy_nonoverlapping(data.as_ptr(), ptr.as_ptr(), data.len()) };
        Some(Aligned {
            ptr,
            len: data.len(),
            layout,
        })
    }
}

/// Asks the kernel to back `len` bytes from `start` (aligned to [`HUGE_PAGE`]) with huge pages.
/// Advice only: where it is refused (transparent huge pages off) the pages are normal ones.
#[cfg(target_os = "linux")]
fn advise_huge(start: *mut u8, len: usize) {
    // SAFETY: madvise reads no memory; the range is this allocation's, page-aligned at its start.
    let _ = unsafe { libc::madvise(start.cast(), len, libc::MADV_HUGEPAGE) };
}

#[cfg(not(target_os = "linux"))]
fn advise_huge(_start: *mut u8, _len: usize) {}

impl<T> Drop for Aligned<T> {
    fn drop(&mut self) {
        // SAFETY: `ptr` came from `alloc` with `layout`, and T is Copy (nothing to drop in place).
        unsafe { dealloc(self.ptr.as_ptr().cast(), self.layout) };
    }
}

impl<T: Copy> Deref for Rows<T> {
    type Target = [T];

    fn deref(&self) -> &[T] {
        match &self.0 {
            Store::Plain(v) => v,
            // SAFETY: `ptr` holds `len` initialised values (written by `copy_of`), alive as long
            // as `self`.
            Store::Huge(a) => unsafe { std::slice::from_raw_parts(a.ptr.as_ptr(), a.len) },
        }
    }
}

impl<T: Copy> Clone for Rows<T> {
    fn clone(&self) -> Rows<T> {
        Rows::new(self.to_vec())
    }
}

impl<T: Copy> std::fmt::Debug for Rows<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match self.0 {
            Store::Plain(_) => "plain",
            Store::Huge(_) => "huge-page aligned",
        };
        write!(f, "Rows({} values, {kind})", self.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_arrays_are_aligned_copies_and_small_ones_stay_plain() {
        let n = HUGE_MIN / 4 + 1000;
        let data: Vec<f32> = (0..n).map(|i| i as f32 * 0.5 - 7.0).collect();
        let rows = Rows::new(data.clone());
        assert!(rows.is_aligned());
        assert_eq!(rows.as_ptr() as usize % HUGE_PAGE, 0);
        assert_eq!(&rows[..], &data[..]);
        let copy = rows.clone();
        assert!(copy.is_aligned());
        assert_eq!(&copy[..], &data[..]);
        drop(rows);
        assert_eq!(&copy[..], &data[..], "a clone owns its values");
        let small = Rows::new(vec![1i8, -2, 3]);
        assert!(!small.is_aligned());
        assert_eq!(&small[..], &[1, -2, 3]);
        let bytes = Rows::new(vec![5i8; HUGE_MIN]);
        assert!(bytes.is_aligned());
        assert!(bytes.iter().all(|&b| b == 5));
    }
}
