//! Getting ready for the next frame. At 10 Hz a frame finds the serving core idle for ~100 ms: the
//! weights and per-frame state have left the caches and the core may sit in a deep sleep state, so
//! an inference takes longer than in a back-to-back loop (docs/bench/README.md, "cold frames"). The
//! daemon knows when the next frame is due (the last arrival plus the period the recent arrivals
//! show), so shortly before that it can
//! - **warm**: decide once more on a copy of the last frame and discard the result. The engine's
//!   results depend only on the model, the frame and its seed (`spikedrive_engine`), so this changes
//!   no decision; it brings the weights, state and code the next frame reads back into the caches;
//! - **spin**: poll the frame channel instead of sleeping from shortly before the frame is due until
//!   shortly after, so the core stays awake; past that window the daemon sleeps in its WaitSet
//!   again, so a stalled publisher costs at most one short window per expected frame.
//!
//! [`Anticipation`] says which of the two a daemon does; [`ArrivalClock`] predicts the next arrival;
//! [`Plan`] is the schedule for one expected frame; [`LastFrame`] holds the copy warming decides on.

use serde::Serialize;
use spikedrive_ipc::frame::SensorFrame;

/// What the daemon does before a frame is due (both on by default; `--no-warm`, `--no-spin`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Anticipation {
    /// Decide on a copy of the last frame shortly before the next one is due, discarding the result.
    pub warm: bool,
    /// Poll the frame channel instead of sleeping around the time the next frame is due.
    pub spin: bool,
}

impl Anticipation {
    /// Both levers.
    pub const ON: Anticipation = Anticipation {
        warm: true,
        spin: true,
    };
    /// Neither: the daemon sleeps in its WaitSet until a frame arrives.
    pub const OFF: Anticipation = Anticipation {
        warm: false,
        spin: false,
    };

    /// Whether either lever is on.
    pub fn any(self) -> bool {
        self.warm || self.spin
    }
}

impl Default for Anticipation {
    fn default() -> Anticipation {
        Anticipation::ON
    }
}

/// What anticipation did during a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct AnticipationCounts {
    /// Warming decisions on the last frame.
    pub warms: u64,
    /// Spin windows entered.
    pub spins: u64,
    /// Frames that arrived while the daemon was spinning (the rest arrived while it slept).
    pub caught_spinning: u64,
}

/// Spin from this long before the frame is due...
const SPIN_BEFORE_NS: u64 = 1_000_000;
/// ...until this long after it, then sleep in the WaitSet.
const SPIN_AFTER_NS: u64 = 2_000_000;
/// Time between the end of the warming decision and the frame's expected arrival, on top of the
/// warming's own expected duration.
const WARM_MARGIN_NS: u64 = 1_000_000;
/// Recent arrival intervals the period estimate looks at.
const INTERVALS: usize = 8;
/// Intervals outside this range [ns] (a paused publisher, a burst) say nothing about the period.
const PLAUSIBLE_INTERVAL_NS: core::ops::RangeInclusive<u64> = 1_000_000..=2_000_000_000;

/// Predicts the next frame's arrival from the recent ones.
#[derive(Debug, Default)]
pub struct ArrivalClock {
    last_ns: Option<u64>,
    intervals: [u64; INTERVALS],
    count: usize,
}

impl ArrivalClock {
    /// Notes a frame received at `ns` (CLOCK_MONOTONIC).
    pub fn arrived(&mut self, ns: u64) {
        if let Some(last) = self.last_ns {
            let interval = ns.saturating_sub(last);
            if PLAUSIBLE_INTERVAL_NS.contains(&interval) {
                self.intervals[self.count % INTERVALS] = interval;
                self.count += 1;
            }
        }
        self.last_ns = Some(ns);
    }

    /// The period: the shortest of the recent intervals, so one dropped or late frame does not
    /// stretch it; `None` until one plausible interval was seen.
    pub fn period_ns(&self) -> Option<u64> {
        let seen = &self.intervals[..self.count.min(INTERVALS)];
        seen.iter().copied().min()
    }

    /// When the next frame is due: the last arrival plus the period.
    pub fn expected_ns(&self) -> Option<u64> {
        Some(self.last_ns? + self.period_ns()?)
    }
}

/// The schedule for one expected frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// When the frame is due.
    pub expected_ns: u64,
    /// When to start the warming decision (`None`: no warming for this frame).
    pub warm_at_ns: Option<u64>,
    /// The spin window (`None`: sleep until the frame arrives).
    pub spin_ns: Option<(u64, u64)>,
}

impl Plan {
    /// The schedule for the next frame under `levers`, given the clock and how long a warming
    /// decision is expected to take; `None` when there is nothing to do (no lever on, or no period
    /// known yet). Warming is left out when it would fill more than half the period: it must end
    /// before the frame is due, and it must not take the core from other work for most of the time.
    pub fn next(levers: Anticipation, clock: &ArrivalClock, warm_cost_ns: u64) -> Option<Plan> {
        if !levers.any() {
            return None;
        }
        let (expected_ns, period) = (clock.expected_ns()?, clock.period_ns()?);
        let lead = warm_cost_ns + WARM_MARGIN_NS;
        let warm_at_ns = (levers.warm && 2 * lead <= period).then(|| expected_ns - lead);
        let spin_ns = levers.spin.then(|| {
            // At most a quarter of the period on each side, for high frame rates.
            let before = SPIN_BEFORE_NS.min(period / 4);
            let after = SPIN_AFTER_NS.min(period / 4);
            (expected_ns - before, expected_ns + after)
        });
        (warm_at_ns.is_some() || spin_ns.is_some()).then_some(Plan {
            expected_ns,
            warm_at_ns,
            spin_ns,
        })
    }

    /// The first moment something is to be done.
    pub fn start_ns(&self) -> u64 {
        match (self.warm_at_ns, self.spin_ns) {
            (Some(w), Some((s, _))) => w.min(s),
            (Some(w), None) => w,
            (None, Some((s, _))) => s,
            (None, None) => self.expected_ns,
        }
    }

    /// When the plan is over: the end of the spin window, or the expected arrival.
    pub fn end_ns(&self) -> u64 {
        self.spin_ns.map_or(self.expected_ns, |(_, end)| end)
    }
}

/// A copy of the last frame decided on, for warming. Allocated once, before serving.
pub struct LastFrame {
    frame: Box<SensorFrame>,
    held: bool,
}

impl LastFrame {
    /// An empty holder.
    pub fn new() -> LastFrame {
        LastFrame {
            frame: SensorFrame::boxed_zeroed(),
            held: false,
        }
    }

    /// Copies what a policy reads of `src`: header, kinematics and the prefixes of its geometry.
    pub fn keep(&mut self, src: &SensorFrame) {
        let dst = &mut *self.frame;
        dst.header = src.header;
        dst.kinematics = src.kinematics;
        dst.bev[..src.bev().len()].copy_from_slice(src.bev());
        dst.pseudo[..src.pseudo().len()].copy_from_slice(src.pseudo());
        dst.lidar[..src.lidar().len()].copy_from_slice(src.lidar());
        self.held = true;
    }

    /// The copy, once a frame was kept.
    pub fn get(&self) -> Option<&SensorFrame> {
        self.held.then_some(&*self.frame)
    }
}

impl Default for LastFrame {
    fn default() -> LastFrame {
        LastFrame::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn clock(arrivals: &[u64]) -> ArrivalClock {
        let mut c = ArrivalClock::default();
        for &a in arrivals {
            c.arrived(a);
        }
        c
    }

    #[test]
    fn the_kept_frame_reads_as_the_original() {
        use spikedrive_ipc::frame::SensorGeometry;
        let mut src = SensorFrame::boxed_zeroed();
        src.start(SensorGeometry {
            bev_width: 4,
            bev_height: 3,
            pseudo_width: 2,
            pseudo_height: 5,
            lidar_cells: 6,
            bev_scaling: 2.0,
            pseudo_cell: 0.5,
            lidar_range: 60.0,
        });
        src.header.frame_id = 17;
        src.bev[..12].copy_from_slice(&[9; 12]);
        src.pseudo[..10].copy_from_slice(&[0.25; 10]);
        src.lidar[5] = [0.5, -0.5];
        let mut last = LastFrame::new();
        assert!(last.get().is_none());
        last.keep(&src);
        let copy = last.get().unwrap();
        assert_eq!(copy.header.frame_id, 17);
        assert_eq!(
            (copy.bev(), copy.pseudo(), copy.lidar()),
            (src.bev(), src.pseudo(), src.lidar())
        );
    }

    #[test]
    fn the_period_is_the_shortest_recent_interval() {
        assert_eq!(clock(&[]).expected_ns(), None);
        assert_eq!(clock(&[5 * MS]).expected_ns(), None);
        let c = clock(&[0, 100 * MS, 300 * MS, 401 * MS]);
        assert_eq!(c.period_ns(), Some(100 * MS));
        assert_eq!(c.expected_ns(), Some(501 * MS));
    }

    #[test]
    fn implausible_intervals_are_ignored_and_old_ones_forgotten() {
        let mut c = clock(&[0, 50 * MS, 50 * MS + 10]);
        assert_eq!(c.period_ns(), Some(50 * MS), "a 10 ns burst is no period");
        let mut t = 50 * MS + 10;
        for _ in 0..INTERVALS {
            t += 100 * MS;
            c.arrived(t);
        }
        assert_eq!(c.period_ns(), Some(100 * MS));
        c.arrived(t + 10_000 * MS);
        assert_eq!(c.period_ns(), Some(100 * MS), "a pause is no period");
    }

    #[test]
    fn the_plan_warms_before_the_spin_window_and_ends_after_the_due_time() {
        let c = clock(&[0, 100 * MS]);
        let p = Plan::next(Anticipation::ON, &c, 5 * MS).unwrap();
        assert_eq!(p.expected_ns, 200 * MS);
        assert_eq!(p.warm_at_ns, Some(194 * MS));
        assert_eq!(p.spin_ns, Some((199 * MS, 202 * MS)));
        assert_eq!((p.start_ns(), p.end_ns()), (194 * MS, 202 * MS));
    }

    #[test]
    fn no_lever_no_plan_and_warming_is_dropped_when_it_would_fill_the_period() {
        let c = clock(&[0, 100 * MS]);
        assert_eq!(Plan::next(Anticipation::OFF, &c, 0), None);
        let spin_only = Plan::next(Anticipation::ON, &c, 60 * MS).unwrap();
        assert_eq!(spin_only.warm_at_ns, None);
        let warm = Anticipation {
            warm: true,
            spin: false,
        };
        assert_eq!(Plan::next(warm, &c, 60 * MS), None);
        let p = Plan::next(warm, &c, 2 * MS).unwrap();
        assert_eq!((p.start_ns(), p.end_ns()), (197 * MS, 200 * MS));
        let fast = clock(&[0, 4 * MS]);
        let p = Plan::next(Anticipation::ON, &fast, 0).unwrap();
        assert_eq!(
            p.spin_ns,
            Some((7 * MS, 9 * MS)),
            "a quarter period each side"
        );
    }
}
