//! Experience replay that stores every observation once, as u8. An episode of n steps occupies n + 1
//! consecutive entries (its n + 1 observations); entry g carries the action, reward and `terminated`
//! flag of the step taken from observation g, and its next observation is entry g + 1. The entry
//! holding an episode's final observation has no action and is never sampled. The buffer is a ring
//! over entries: when entry g is overwritten, the transition ending there (g - 1) leaves with it.
//! Pseudo-images are quantised to u8 (`round(255 p)`), so a stored frame costs one byte per pixel.

use std::io::{self, Read, Write};

use crate::rng::Rng;

const MAGIC: &[u8; 8] = b"SDREPLY1";
const HAS_ACTION: u8 = 1;
const TERMINATED: u8 = 2;

/// Why a replay operation was refused.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A frame has the wrong number of pixels.
    #[error("replay frame {what} has {got} values, the buffer stores {want}")]
    FrameSize {
        /// `bev` or `pseudo`.
        what: &'static str,
        /// Values given.
        got: usize,
        /// Values per frame of this buffer.
        want: usize,
    },
    /// `push_step` before any `push_start`.
    #[error("replay: push_step without an episode start")]
    NoEpisode,
    /// Sampling from a buffer without transitions.
    #[error("replay: no transition to sample yet")]
    Empty,
    /// Reading or writing a saved buffer failed.
    #[error("replay file: {0}")]
    Io(#[from] io::Error),
    /// A saved buffer is not one or does not match this configuration.
    #[error("replay file is invalid: {0}")]
    Invalid(String),
}

/// A sampled minibatch, frames flattened row-major (`[batch, frame_len]`), pseudo-images still u8.
#[derive(Debug, Default)]
pub struct Batch {
    /// BEV of s.
    pub bev: Vec<u8>,
    /// Pseudo-image (u8-quantised) of s.
    pub pseudo: Vec<u8>,
    /// BEV of s'.
    pub next_bev: Vec<u8>,
    /// Pseudo-image of s'.
    pub next_pseudo: Vec<u8>,
    /// Action index taken in s.
    pub actions: Vec<i64>,
    /// Reward of the step.
    pub rewards: Vec<f32>,
    /// 1.0 where s' is terminal (no bootstrap), else 0.0.
    pub terminated: Vec<f32>,
}

/// The replay ring. Capacity counts observations (entries), not transitions.
#[derive(Debug, PartialEq)]
pub struct Replay {
    capacity: usize,
    bev_len: usize,
    pseudo_len: usize,
    bev: Vec<u8>,
    pseudo: Vec<u8>,
    action: Vec<u8>,
    reward: Vec<f32>,
    flags: Vec<u8>,
    /// Entries written since creation (global index of the next entry).
    written: u64,
    /// Whether the newest entry is an observation an action can still follow.
    open: bool,
}

/// Quantises a pseudo-image value in [0, 1] to u8.
pub fn quantise(p: f32) -> u8 {
    (p.clamp(0.0, 1.0) * 255.0).round() as u8
}

impl Replay {
    /// An empty buffer for `capacity` (>= 2) observations of the given frame sizes.
    pub fn new(capacity: usize, bev_len: usize, pseudo_len: usize) -> Replay {
        let capacity = capacity.max(2);
        Replay {
            capacity,
            bev_len,
            pseudo_len,
            bev: vec![0; capacity * bev_len],
            pseudo: vec![0; capacity * pseudo_len],
            action: vec![0; capacity],
            reward: vec![0.0; capacity],
            flags: vec![0; capacity],
            written: 0,
            open: false,
        }
    }

    /// Stores the first observation of an episode.
    pub fn push_start(&mut self, bev: &[u8], pseudo: &[u8]) -> Result<(), ReplayError> {
        self.write_entry(bev, pseudo)?;
        self.open = true;
        Ok(())
    }

    /// Stores the step taken from the newest observation and the observation it led to. After a
    /// terminal or truncated step the next call must be [`Replay::push_start`].
    pub fn push_step(
        &mut self,
        action: u8,
        reward: f32,
        terminated: bool,
        next_bev: &[u8],
        next_pseudo: &[u8],
    ) -> Result<(), ReplayError> {
        if !self.open {
            return Err(ReplayError::NoEpisode);
        }
        self.check(next_bev, next_pseudo)?;
        let last = self.slot(self.written - 1);
        self.action[last] = action;
        self.reward[last] = reward;
        self.flags[last] = HAS_ACTION | if terminated { TERMINATED } else { 0 };
        self.write_entry(next_bev, next_pseudo)
    }

    /// Marks the episode as over (its last observation stays, without an action).
    pub fn end_episode(&mut self) {
        self.open = false;
    }

    /// Number of transitions that can be sampled.
    pub fn len(&self) -> usize {
        let (first, end) = self.window();
        (first..end)
            .filter(|&g| self.flags[self.slot(g)] & HAS_ACTION != 0)
            .count()
    }

    /// True when no transition can be sampled.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Samples `n` transitions uniformly (with replacement) into `out`, reusing its allocations.
    pub fn sample(&self, rng: &mut Rng, n: usize, out: &mut Batch) -> Result<(), ReplayError> {
        let (first, end) = self.window();
        if end <= first || self.is_empty() {
            return Err(ReplayError::Empty);
        }
        for v in [
            &mut out.bev,
            &mut out.pseudo,
            &mut out.next_bev,
            &mut out.next_pseudo,
        ] {
            v.clear();
        }
        out.actions.clear();
        out.rewards.clear();
        out.terminated.clear();
        while out.actions.len() < n {
            let g = first + rng.below(end - first);
            let s = self.slot(g);
            if self.flags[s] & HAS_ACTION == 0 {
                continue;
            }
            let next = self.slot(g + 1);
            out.bev.extend_from_slice(self.bev_of(s));
            out.pseudo.extend_from_slice(self.pseudo_of(s));
            out.next_bev.extend_from_slice(self.bev_of(next));
            out.next_pseudo.extend_from_slice(self.pseudo_of(next));
            out.actions.push(i64::from(self.action[s]));
            out.rewards.push(self.reward[s]);
            out.terminated.push(if self.flags[s] & TERMINATED != 0 {
                1.0
            } else {
                0.0
            });
        }
        Ok(())
    }

    /// Writes the whole buffer (for checkpoints).
    pub fn write_to(&self, w: &mut impl Write) -> Result<(), ReplayError> {
        w.write_all(MAGIC)?;
        for v in [
            self.capacity as u64,
            self.bev_len as u64,
            self.pseudo_len as u64,
            self.written,
        ] {
            w.write_all(&v.to_le_bytes())?;
        }
        w.write_all(&[u8::from(self.open)])?;
        w.write_all(&self.bev)?;
        w.write_all(&self.pseudo)?;
        w.write_all(&self.action)?;
        for r in &self.reward {
            w.write_all(&r.to_le_bytes())?;
        }
        w.write_all(&self.flags)?;
        Ok(())
    }

    /// Reads a buffer written by [`Replay::write_to`]; its sizes must equal this configuration's.
    pub fn read_from(
        r: &mut impl Read,
        capacity: usize,
        bev_len: usize,
        pseudo_len: usize,
    ) -> Result<Replay, ReplayError> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(ReplayError::Invalid(
                "not a spikedrive replay file (bad magic)".into(),
            ));
        }
        let mut head = [0u64; 4];
        for h in &mut head {
            let mut b = [0u8; 8];
            r.read_exact(&mut b)?;
            *h = u64::from_le_bytes(b);
        }
        let mut out = Replay::new(capacity, bev_len, pseudo_len);
        let want = [out.capacity as u64, bev_len as u64, pseudo_len as u64];
        if head[..3] != want {
            return Err(ReplayError::Invalid(format!(
                "saved capacity/bev/pseudo sizes {:?} differ from the configuration's {want:?}",
                &head[..3]
            )));
        }
        out.written = head[3];
        let mut open = [0u8; 1];
        r.read_exact(&mut open)?;
        out.open = open[0] != 0;
        r.read_exact(&mut out.bev)?;
        r.read_exact(&mut out.pseudo)?;
        r.read_exact(&mut out.action)?;
        for x in &mut out.reward {
            let mut b = [0u8; 4];
            r.read_exact(&mut b)?;
            *x = f32::from_le_bytes(b);
        }
        r.read_exact(&mut out.flags)?;
        Ok(out)
    }

    /// Global indices [first, end) of entries that can start a transition: still stored, and not the
    /// newest (whose successor does not exist yet).
    fn window(&self) -> (u64, u64) {
        let first = self.written.saturating_sub(self.capacity as u64);
        (first, self.written.saturating_sub(1).max(first))
    }

    fn slot(&self, g: u64) -> usize {
        (g % self.capacity as u64) as usize
    }

    fn bev_of(&self, s: usize) -> &[u8] {
        &self.bev[s * self.bev_len..(s + 1) * self.bev_len]
    }

    fn pseudo_of(&self, s: usize) -> &[u8] {
        &self.pseudo[s * self.pseudo_len..(s + 1) * self.pseudo_len]
    }

    fn check(&self, bev: &[u8], pseudo: &[u8]) -> Result<(), ReplayError> {
        if bev.len() != self.bev_len {
            return Err(ReplayError::FrameSize {
                what: "bev",
                got: bev.len(),
                want: self.bev_len,
            });
        }
        if pseudo.len() != self.pseudo_len {
            return Err(ReplayError::FrameSize {
                what: "pseudo",
                got: pseudo.len(),
                want: self.pseudo_len,
            });
        }
        Ok(())
    }

    fn write_entry(&mut self, bev: &[u8], pseudo: &[u8]) -> Result<(), ReplayError> {
        self.check(bev, pseudo)?;
        let s = self.slot(self.written);
        self.bev[s * self.bev_len..(s + 1) * self.bev_len].copy_from_slice(bev);
        self.pseudo[s * self.pseudo_len..(s + 1) * self.pseudo_len].copy_from_slice(pseudo);
        self.flags[s] = 0;
        self.written += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(v: u8) -> ([u8; 2], [u8; 1]) {
        ([v, v], [v])
    }

    fn episode(r: &mut Replay, start: u8, steps: u8, terminated: bool) {
        let (b, p) = frame(start);
        r.push_start(&b, &p).unwrap();
        for i in 1..=steps {
            let (b, p) = frame(start + i);
            r.push_step(i, f32::from(start + i), terminated && i == steps, &b, &p)
                .unwrap();
        }
        r.end_episode();
    }

    #[test]
    fn empty_buffer_refuses_to_sample() {
        let r = Replay::new(4, 2, 1);
        assert!(r.is_empty());
        assert!(matches!(
            r.sample(&mut Rng::new(0), 1, &mut Batch::default()),
            Err(ReplayError::Empty)
        ));
    }

    #[test]
    fn step_without_start_and_wrong_sizes_are_errors() {
        let mut r = Replay::new(4, 2, 1);
        assert!(matches!(
            r.push_step(0, 0.0, false, &[0, 0], &[0]),
            Err(ReplayError::NoEpisode)
        ));
        assert!(matches!(
            r.push_start(&[0], &[0]),
            Err(ReplayError::FrameSize { what: "bev", .. })
        ));
    }

    #[test]
    fn each_observation_is_stored_once_and_links_to_its_successor() {
        let mut r = Replay::new(16, 2, 1);
        episode(&mut r, 10, 3, true);
        assert_eq!(r.written, 4, "3 steps store 4 observations");
        assert_eq!(r.len(), 3);
        let mut b = Batch::default();
        r.sample(&mut Rng::new(1), 200, &mut b).unwrap();
        for i in 0..200 {
            assert_eq!(b.next_pseudo[i], b.pseudo[i] + 1);
            assert_eq!(b.rewards[i], f32::from(b.next_pseudo[i]));
            assert_eq!(b.terminated[i] == 1.0, b.next_pseudo[i] == 13);
        }
    }

    #[test]
    fn episode_boundaries_are_never_crossed() {
        let mut r = Replay::new(16, 2, 1);
        episode(&mut r, 0, 2, false);
        episode(&mut r, 100, 2, false);
        let mut b = Batch::default();
        r.sample(&mut Rng::new(2), 300, &mut b).unwrap();
        assert!(b.pseudo.iter().zip(&b.next_pseudo).all(|(s, n)| n - s == 1));
        assert_eq!(r.len(), 4);
    }

    #[test]
    fn overwritten_entries_take_their_transitions_with_them() {
        let mut r = Replay::new(4, 2, 1);
        episode(&mut r, 0, 6, false);
        // Entries 3..=6 remain; transitions 3->4, 4->5, 5->6.
        assert_eq!(r.len(), 3);
        let mut b = Batch::default();
        r.sample(&mut Rng::new(3), 100, &mut b).unwrap();
        assert!(b.pseudo.iter().all(|&s| (3..=5).contains(&s)));
    }

    #[test]
    fn save_and_load_round_trip_and_mismatch_is_rejected() {
        let mut r = Replay::new(8, 2, 1);
        episode(&mut r, 5, 3, true);
        let mut bytes = vec![];
        r.write_to(&mut bytes).unwrap();
        assert_eq!(
            Replay::read_from(&mut bytes.as_slice(), 8, 2, 1).unwrap(),
            r
        );
        assert!(matches!(
            Replay::read_from(&mut bytes.as_slice(), 9, 2, 1),
            Err(ReplayError::Invalid(_))
        ));
        assert!(Replay::read_from(&mut &bytes[..bytes.len() - 1], 8, 2, 1).is_err());
    }

    #[test]
    fn quantise_clamps_and_rounds() {
        assert_eq!(
            [
                quantise(-1.0),
                quantise(0.0),
                quantise(0.5),
                quantise(1.0),
                quantise(7.0)
            ],
            [0, 0, 128, 255, 255]
        );
    }
}
