//! The nonzero raster bytes of one chunk of a trunk conv's input (`super::raster`), listed once
//! per frame so that a receptive field reads ranges of a list instead of testing each of its taps.
//!
//! A chunk is up to eight steps, the bits of one raster byte (`(raster >> first) as u8`). Each
//! nonzero byte goes to one of two ascending lists: `full` when the input fires at every step of
//! the chunk, `partial` otherwise (with its byte). Per input position, prefix counts of both lists
//! (and of the spikes) make the bytes of any run of whole positions - one kernel row of one
//! receptive field - one range of each list. A full byte adds its weight row once into a current
//! that serves every step of the chunk; only partial ones need a masked add per step. Integer
//! addition is associative while nothing overflows, so splitting a field's sum this way changes
//! no current.
//!
//! Frames are mostly background: a position whose rasters equal an earlier position's (the
//! caller knows which: `super::raster`'s twin test compares each position with the one a stride
//! to its left and above) copies that position's entries, moved, without testing its bytes.

use super::raster::Word;

/// Most input rasters of a conv: a partial entry is `raster index << 8 | byte` in a u32.
pub(crate) const MAX_INPUT: usize = 1 << 24;

/// One chunk's index of a conv's input rasters (length and width fixed at construction).
#[derive(Clone, Debug)]
pub(crate) struct ChunkIndex {
    /// Raster index of each byte that fires at every step of the chunk.
    full: Vec<u32>,
    /// `raster index << 8 | byte` of each other nonzero byte.
    partial: Vec<u32>,
    /// `before[p]`: the full entries, partial entries and spikes of positions before p.
    before: Vec<Counts>,
    /// The chunk being built: its first step and the byte of an input firing at all its steps.
    chunk: (usize, u8),
    /// The totals so far of the build.
    counts: Counts,
}

/// Running totals of an index: full entries, partial entries, spikes.
type Counts = [u32; 3];

/// The entries of one receptive-field row: the full bytes' raster indices, the partial bytes'
/// entries, and their spikes.
pub(crate) struct RowEntries<'a> {
    pub(crate) full: &'a [u32],
    pub(crate) partial: &'a [u32],
    pub(crate) spikes: u32,
}

impl ChunkIndex {
    /// An index of `len` rasters (< [`MAX_INPUT`]) in `positions` positions of equal width.
    pub(crate) fn new(len: usize, positions: usize) -> ChunkIndex {
        debug_assert!(len < MAX_INPUT, "raster indices leave 24 bits");
        ChunkIndex {
            full: vec![0; len],
            partial: vec![0; len],
            before: vec![[0; 3]; positions + 1],
            chunk: (0, 0),
            counts: [0; 3],
        }
    }

    /// Starts a build of bits `first..first + steps` (`steps` <= 8) of the rasters; the
    /// positions follow in order ([`ChunkIndex::position`]), then [`ChunkIndex::end`].
    #[inline(always)]
    pub(crate) fn begin(&mut self, first: usize, steps: usize) {
        debug_assert!((1..=8).contains(&steps), "a chunk is one raster byte");
        self.chunk = (first, ((1u16 << steps) - 1) as u8);
        self.counts = [0; 3];
    }

    /// Indexes position `p`, whose rasters are `rasters` (the width of every position); `source`,
    /// if given, is an earlier position with the same rasters, whose entries are copied instead
    /// of testing the bytes again.
    #[inline(always)]
    pub(crate) fn position<W: Word>(&mut self, p: usize, rasters: &[W], source: Option<usize>) {
        self.before[p] = self.counts;
        // Local slices and counts: a store through `self.full` could otherwise alias the counts
        // and the vectors' own pointers, which would then be reloaded for every byte.
        let mut lists = Lists {
            full: &mut self.full[..],
            partial: &mut self.partial[..],
            counts: self.counts,
        };
        match source {
            Some(q) => lists.copy((self.before[q], self.before[q + 1]), p - q, rasters.len()),
            None => {
                let (first, full) = self.chunk;
                for (c, &r) in rasters.iter().enumerate() {
                    let i = p * rasters.len() + c;
                    lists.push_byte(i, (r.into() >> first) as u8, full);
                }
            }
        }
        self.counts = lists.counts;
    }

    /// Ends a build of `positions` positions.
    #[inline(always)]
    pub(crate) fn end(&mut self, positions: usize) {
        self.before[positions] = self.counts;
    }

    /// The entries of input positions `start..end`.
    #[inline(always)]
    pub(crate) fn row(&self, start: usize, end: usize) -> RowEntries<'_> {
        let ([f0, p0, s0], [f1, p1, s1]) = (self.before[start], self.before[end]);
        RowEntries {
            full: &self.full[f0 as usize..f1 as usize],
            partial: &self.partial[p0 as usize..p1 as usize],
            spikes: s1 - s0,
        }
    }
}

/// The lists of an index being built, with their totals.
struct Lists<'a> {
    full: &'a mut [u32],
    partial: &'a mut [u32],
    counts: Counts,
}

impl Lists<'_> {
    /// Lists byte `b` of raster `i` (branch-free: both slots written, each count advanced only
    /// if the byte belongs to its list).
    #[inline(always)]
    fn push_byte(&mut self, i: usize, b: u8, full: u8) {
        let [nf, np, _] = self.counts.map(|n| n as usize);
        self.full[nf] = i as u32;
        self.partial[np] = (i as u32) << 8 | u32::from(b);
        self.counts[0] += u32::from(b == full);
        self.counts[1] += u32::from((b != 0) & (b != full));
        self.counts[2] += b.count_ones();
    }

    /// Lists a position of `ci` rasters as a copy of the position `distance` positions before it,
    /// whose counts before and after it are `(own, next)`: `ci` slots of each list are copied
    /// from its first entries, moved by the rasters between them (the slots past its entries are
    /// overwritten by the next position's), and the counts advance by its own.
    #[inline(always)]
    fn copy(&mut self, (own, next): (Counts, Counts), distance: usize, ci: usize) {
        let [nf, np, _] = self.counts.map(|n| n as usize);
        let [af, ap, _] = own.map(|n| n as usize);
        let delta = (distance * ci) as u32;
        // The source's entries lie before `nf` / `np` (they were listed earlier), so a forward
        // copy reads each of them before any slot it writes; every count is at most the rasters
        // before its position, so `count + ci` stays within the lists.
        for j in 0..ci {
            self.full[nf + j] = self.full[af + j] + delta;
            self.partial[np + j] = self.partial[ap + j] + (delta << 8);
        }
        for ((n, &a), &b) in self.counts.iter_mut().zip(&own).zip(&next) {
            *n += b - a;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hash(seed: u64, i: usize) -> u64 {
        let mut z = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z ^ (z >> 27)
    }

    /// The entries of positions `start..end` byte by byte: (full indices, partial entries,
    /// spikes).
    fn listed(
        input: &[u64],
        ci: usize,
        (first, steps): (usize, usize),
        (start, end): (usize, usize),
    ) -> (Vec<u32>, Vec<u32>, u32) {
        let full = ((1u16 << steps) - 1) as u8;
        let (mut f, mut p, mut spikes) = (Vec::new(), Vec::new(), 0);
        for (i, &r) in input.iter().enumerate().take(end * ci).skip(start * ci) {
            let b = (r >> first) as u8;
            spikes += b.count_ones();
            if b == full {
                f.push(i as u32);
            } else if b != 0 {
                p.push((i as u32) << 8 | u32::from(b));
            }
        }
        (f, p, spikes)
    }

    /// Builds an index of chunk `first..first + steps` of `input`, copying position p from
    /// `sources[p]`.
    fn built<W: Word>(
        input: &[W],
        ci: usize,
        (first, steps): (usize, usize),
        sources: &[Option<usize>],
    ) -> ChunkIndex {
        let mut index = ChunkIndex::new(input.len(), sources.len());
        index.begin(first, steps);
        for (p, &source) in sources.iter().enumerate() {
            index.position(p, &input[p * ci..][..ci], source);
        }
        index.end(sources.len());
        index
    }

    /// Rasters of `bits` bits where each position is a background, a second repeated pattern or
    /// random (each raster 0, all ones or random bits); positions equal to the one 1, 2 or 4
    /// before them are copied from it. Every chunk of every position range, in words and (up to
    /// 8 bits) bytes, against the byte-by-byte listing.
    #[test]
    fn rows_list_exactly_the_nonzero_bytes_of_their_positions() {
        for (ci, positions, bits) in [(3, 60, 5), (8, 40, 8), (16, 30, 13), (5, 40, 3)] {
            let ones = u64::MAX >> (64 - bits);
            let draw = |i: usize| match hash(7, i) % 3 {
                0 => 0,
                1 => ones,
                _ => hash(8, i) & ones,
            };
            let input: Vec<u64> = (0..positions * ci)
                .map(|i| match hash(9, i / ci) % 4 {
                    0 => draw(i),
                    1 => draw(ci + i % ci),
                    _ => draw(i % ci),
                })
                .collect();
            let bytes: Vec<u8> = input.iter().map(|&r| r as u8).collect();
            let same = |p: usize, q: usize| input[p * ci..][..ci] == input[q * ci..][..ci];
            let sources: Vec<Option<usize>> = (0..positions)
                .map(|p| {
                    [1, 2, 4]
                        .into_iter()
                        .filter(|&d| d <= p)
                        .map(|d| p - d)
                        .find(|&q| same(p, q))
                })
                .collect();
            let copies = sources.iter().flatten().count();
            for first in (0..bits).step_by(8) {
                let chunk = (first, (bits - first).min(8));
                let mut indexes = vec![built(&input, ci, chunk, &sources)];
                if bits <= 8 {
                    indexes.push(built(&bytes, ci, chunk, &sources));
                }
                for start in 0..positions {
                    for end in start..=positions.min(start + 7) {
                        let want = listed(&input, ci, chunk, (start, end));
                        for index in &indexes {
                            let row = index.row(start, end);
                            let got = (row.full.to_vec(), row.partial.to_vec(), row.spikes);
                            assert_eq!(got, want, "ci {ci} chunk {first} {start}..{end}");
                        }
                    }
                }
            }
            assert!(
                copies > positions / 4 && copies < positions * 3 / 4,
                "ci {ci}: {copies} copies test nothing"
            );
        }
    }
}
