//! Getting ready for the next frame. At 10 Hz a frame finds the serving core idle for ~100 ms: the
//! weights and per-frame state have left the caches and the core may sit in a deep sleep state, so
//! an inference takes longer than in a back-to-back loop (docs/bench/README.md, "cold frames"). The
//! daemon knows when the next frame is due (the last arrival plus the period the recent arrivals
//! show), so shortly before that it can
//! - **warm**: decide on a copy of the last frame again, [`DEFAULT_WARM_PASSES`] times or as many
//!   as fill [`Anticipation::warm_for_us`] (4 ms by default), if more, and discard the results.
//!   The engine's results depend only on the model, the frame and its seed
//!   (`spikedrive_engine`), so this changes no decision; it brings the weights, state and code the
//!   next frame reads back into the caches (a second pass gets closer to the hot loop than one,
//!   docs/bench/README.md);
//! - **spin**: poll the frame channel instead of sleeping from shortly before the frame is due until
//!   shortly after, so the core stays awake; past that window the daemon sleeps in its WaitSet
//!   again, so a stalled publisher costs at most one short window per expected frame. (Warming alone
//!   polls too, for at most a millisecond before it starts: the WaitSet wakes to the millisecond.)
//! - **lead**: keep the core from idling for a set time before the warming
//!   ([`Anticipation::lead_us`]), by polling the frame channel between naps of [`NAP`]
//!   ([`LeadBy::Nap`], the default, through the whole period), by deciding on the last frame again
//!   and again ([`LeadBy::Warm`]) or by polling without a pause ([`LeadBy::Poll`]). On the host
//!   measured a core that had slept 100 ms ran a register-only loop 1.16-1.23x slower than a busy
//!   one, and one that had napped as fast; napping through the period took the `paper` preset's cold
//!   frames from 1.14x to 1.04x the back-to-back time and the `cpu` preset's from 1.21x to 1.13x,
//!   for 1-4 % more of a core, about what a 40 ms lead by warming or polling did for 40 % of one
//!   (docs/bench/README.md, "Cold frames").
//!
//! [`Anticipation`] says which of them a daemon does; [`ArrivalClock`] predicts the next arrival;
//! [`Plan`] is the schedule for one expected frame; [`LastFrame`] holds the copy warming decides on.

use serde::Serialize;
use spikedrive_ipc::frame::SensorFrame;

/// Warming decisions before each frame unless configured otherwise.
pub const DEFAULT_WARM_PASSES: u32 = 2;

/// The [`Anticipation::lead_us`] default: 100 ms, the whole period at the 10 Hz of the sensors
/// (capped to the period at higher rates), by napping ([`LeadBy::Nap`]).
pub const DEFAULT_LEAD_US: u32 = 100_000;

/// The [`Anticipation::warm_for_us`] default: 4 ms, so a fast model makes more than the
/// [`DEFAULT_WARM_PASSES`] decisions (8-10 at the `cpu` preset's 0.4-0.5 ms, still 2 at the `paper`
/// preset's 2-3 ms). With napping through the period, 20-round runs of the latency benchmark read
/// at the cpu preset 1.07x (1.04-1.12) the back-to-back time with it against 1.19x (1.07-1.25)
/// with exactly 2 decisions, for 3 % more of a core; at the paper preset 1.03x against 1.02x
/// (docs/bench/latency-margin-amd.txt, run 27; the defaults in runs 28-30: docs/bench/README.md,
/// "Cold frames"). Before the naps it did not separate from 2 decisions (runs 17-20).
pub const DEFAULT_WARM_FOR_US: u32 = 4_000;

/// What the daemon does before a frame is due (all on by default; `--warm-passes N`, `--no-warm`,
/// `--no-spin`, `--lead-ms MS`, `--lead-by HOW`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Anticipation {
    /// Decisions on a copy of the last frame shortly before the next one is due, results discarded
    /// (0: no warming), at least...
    pub warm: u32,
    /// ...and more while the warming, at the last inference's time per decision, would last no
    /// longer than this [us] ([`Anticipation::warm_passes`]; 0: exactly `warm`).
    pub warm_for_us: u32,
    /// Poll the frame channel instead of sleeping around the time the next frame is due.
    pub spin: bool,
    /// Keep the core from idling for this long [µs] before the warming starts (before the spin
    /// window without warming), in the way [`Anticipation::lead_by`] says: on the host measured
    /// the engine ran slower on a core that had idled (docs/bench/README.md, "Cold frames"). By
    /// warming or polling it costs this much CPU time per frame (at most half the period is
    /// used), by napping a fraction of it (the whole period may be used; [`DEFAULT_LEAD_US`]);
    /// 0 keeps the core free until the warming.
    pub lead_us: u32,
    /// What the daemon does during the lead.
    pub lead_by: LeadBy,
}

/// How the daemon keeps its core from idling during [`Anticipation::lead_us`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LeadBy {
    /// Decide on the copy of the last frame again until the next decision would run into the
    /// warming (results discarded, as for warming); polls instead until a frame was kept.
    Warm,
    /// Poll the frame channel.
    Poll,
    /// Poll the frame channel between naps of [`NAP`]: the core idles only that long at a time, so
    /// it stays out of deep sleep states (a cpuidle governor picks a shallow one for a short
    /// predicted idle; a KVM host polls a halted vCPU for a while before giving its core away) at a
    /// small share of the CPU time of polling.
    #[default]
    Nap,
}

/// How long the thread sleeps between polls in a lead by napping ([`LeadBy::Nap`]). On the host
/// measured a register-only loop ran at its busy speed after napping in steps of 50-200 µs and
/// was slower now and then after steps of 500 µs and 1 ms (docs/bench/README.md, "Cold frames").
pub const NAP: std::time::Duration = std::time::Duration::from_micros(200);

impl Anticipation {
    /// The defaults: napping through the period, warming for 4 ms (at least two decisions),
    /// spinning.
    pub const ON: Anticipation = Anticipation {
        warm: DEFAULT_WARM_PASSES,
        warm_for_us: DEFAULT_WARM_FOR_US,
        spin: true,
        lead_us: DEFAULT_LEAD_US,
        lead_by: LeadBy::Nap,
    };
    /// Neither: the daemon sleeps in its WaitSet until a frame arrives.
    pub const OFF: Anticipation = Anticipation {
        warm: 0,
        warm_for_us: 0,
        spin: false,
        lead_us: 0,
        lead_by: LeadBy::Warm,
    };

    /// Whether either lever is on.
    pub fn any(self) -> bool {
        self.warm > 0 || self.spin
    }

    /// Warming decisions before a frame when one decision takes `inference_ns`: `warm`, or as
    /// many as fill [`Anticipation::warm_for_us`] if more (none without warming; `warm` before
    /// any inference was timed).
    pub fn warm_passes(self, inference_ns: u64) -> u32 {
        if self.warm == 0 || inference_ns == 0 {
            return self.warm;
        }
        let fill = (u64::from(self.warm_for_us) * 1000).div_ceil(inference_ns);
        self.warm.max(u32::try_from(fill).unwrap_or(u32::MAX))
    }

    /// What the next warming is expected to take when one decision takes `inference_ns`: the last
    /// warming (`last`: its duration and decisions, up to a frame's arrival if one cut it short)
    /// scaled to the next one's decisions (a warming planned by time makes as many as the last
    /// inference's time fits, so two warmings may differ), or before any warming the decisions at
    /// `inference_ns` with half again for the first, cold one.
    pub fn warming_estimate_ns(self, inference_ns: u64, last: Option<(u64, u32)>) -> u64 {
        let passes = u64::from(self.warm_passes(inference_ns));
        match last {
            Some((ns, then)) => ns * passes / u64::from(then.max(1)),
            None => passes * inference_ns + inference_ns / 2,
        }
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
    /// Frames warmed for (each with [`Anticipation::warm_passes`] decisions on the last frame).
    pub warms: u64,
    /// The decisions of those warmings.
    pub warm_decisions: u64,
    /// Spin windows entered.
    pub spins: u64,
    /// Frames that arrived while the daemon polled the channel: in the spin window, in a lead by
    /// polling or napping, or in the last millisecond before warming (the WaitSet wakes to the
    /// millisecond, so the daemon asks to wake a millisecond early and polls for the rest); the
    /// others arrived while it slept or warmed.
    pub caught_spinning: u64,
    /// Frames that arrived while the daemon was warming, in the lead or after it (it stopped
    /// warming and served them).
    pub caught_warming: u64,
    /// Decisions made during leads ([`LeadBy::Warm`]), results discarded.
    pub lead_decisions: u64,
}

/// Spin from this long before the frame is due...
const SPIN_BEFORE_NS: u64 = 500_000;
/// ...until this long after it, then sleep in the WaitSet.
const SPIN_AFTER_NS: u64 = 3_000_000;
/// Time between the end of the warming decisions and the frame's expected arrival, on top of their
/// expected duration. Short, because the caches cool down even while the daemon spins: with a
/// quarter of the warming's duration instead (2 ms at the `paper` preset) the cold-frame penalty
/// there was 1.40x-1.44x, with this 1.12x-1.19x in the same benchmark, and no more frames arrived
/// during warming (docs/bench/README.md, "Cold frames").
const WARM_MARGIN_NS: u64 = 500_000;
/// Recent arrivals the clock looks at.
const ARRIVALS: usize = 8;
/// Intervals outside this range [ns] (a paused publisher, a burst) say nothing about the period.
const PLAUSIBLE_INTERVAL_NS: core::ops::RangeInclusive<u64> = 1_000_000..=2_000_000_000;

/// Predicts the next frame's arrival from the recent ones. A publisher sends on a fixed clock and
/// a frame can arrive late (the sender woke late, the transport waited) but never early, so the
/// period is the median of the recent intervals and the phase comes from the least late of the
/// recent arrivals: each of them, moved on by whole periods to the next frame, bounds the next
/// arrival from below, and the earliest of these bounds is the prediction.
#[derive(Debug, Default)]
pub struct ArrivalClock {
    /// The last [`ARRIVALS`] arrivals since the last implausible interval, oldest first, in a
    /// ring: arrival `count - 1` is the newest.
    arrivals: [u64; ARRIVALS],
    count: usize,
}

impl ArrivalClock {
    /// Notes a frame received at `ns` (CLOCK_MONOTONIC).
    pub fn arrived(&mut self, ns: u64) {
        let plausible = self
            .newest()
            .is_some_and(|last| PLAUSIBLE_INTERVAL_NS.contains(&ns.saturating_sub(last)));
        if !plausible {
            self.count = 0;
        }
        self.arrivals[self.count % ARRIVALS] = ns;
        self.count += 1;
    }

    fn newest(&self) -> Option<u64> {
        self.count
            .checked_sub(1)
            .map(|i| self.arrivals[i % ARRIVALS])
    }

    /// The recent arrivals, oldest first.
    fn recent(&self) -> impl Iterator<Item = u64> + '_ {
        let n = self.count.min(ARRIVALS);
        (self.count - n..self.count).map(|i| self.arrivals[i % ARRIVALS])
    }

    /// The period: the median of the recent intervals (the upper median of an even count); `None`
    /// until one plausible interval was seen.
    pub fn period_ns(&self) -> Option<u64> {
        let mut intervals = [0u64; ARRIVALS];
        let mut n = 0;
        let mut prev = None;
        for a in self.recent() {
            if let Some(p) = prev {
                intervals[n] = a - p;
                n += 1;
            }
            prev = Some(a);
        }
        let intervals = &mut intervals[..n];
        intervals.sort_unstable();
        intervals.get(n / 2).copied()
    }

    /// When the next frame is due: the earliest of the recent arrivals moved on by whole periods to
    /// the next frame.
    pub fn expected_ns(&self) -> Option<u64> {
        let period = self.period_ns()?;
        let n = self.count.min(ARRIVALS) as u64;
        self.recent()
            .zip((1..=n).rev())
            .map(|(a, periods)| a + periods * period)
            .min()
    }
}

/// The schedule for one expected frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// When the frame is due.
    pub expected_ns: u64,
    /// When to start the warming decisions (`None`: no warming for this frame).
    pub warm_at_ns: Option<u64>,
    /// The spin window (`None`: sleep until the frame arrives).
    pub spin_ns: Option<(u64, u64)>,
    /// How long before the warming (or the spin window) the lead starts ([`Anticipation::lead_us`]).
    pub lead_ns: u64,
}

impl Plan {
    /// The schedule for the next frame under `levers`, given the clock and how long the warming
    /// (all its decisions) is expected to take; `None` when there is nothing to do (no lever on, or no period
    /// known yet). Warming is left out when it would fill more than half the period: it must end
    /// before the frame is due, and it must not take the core from other work for most of the time.
    pub fn next(levers: Anticipation, clock: &ArrivalClock, warming_ns: u64) -> Option<Plan> {
        if !levers.any() {
            return None;
        }
        let (expected_ns, period) = (clock.expected_ns()?, clock.period_ns()?);
        let ahead = warming_ns + WARM_MARGIN_NS;
        let warm_at_ns = (levers.warm > 0 && 2 * ahead <= period).then(|| expected_ns - ahead);
        let spin_ns = levers.spin.then(|| {
            // At most a quarter of the period on each side, for high frame rates.
            let before = SPIN_BEFORE_NS.min(period / 4);
            let after = SPIN_AFTER_NS.min(period / 4);
            (expected_ns - before, expected_ns + after)
        });
        // Napping leaves the core to other work between naps, so its lead may fill the period;
        // a lead by warming or polling holds the core and gets at most half of it.
        let lead_cap = if levers.lead_by == LeadBy::Nap {
            period
        } else {
            period / 2
        };
        (warm_at_ns.is_some() || spin_ns.is_some()).then_some(Plan {
            expected_ns,
            warm_at_ns,
            spin_ns,
            lead_ns: (u64::from(levers.lead_us) * 1000).min(lead_cap),
        })
    }

    /// When the work starts: the warming, else the spin window.
    pub fn work_ns(&self) -> u64 {
        match (self.warm_at_ns, self.spin_ns) {
            (Some(w), Some((s, _))) => w.min(s),
            (Some(w), None) => w,
            (None, Some((s, _))) => s,
            (None, None) => self.expected_ns,
        }
    }

    /// The first moment something is to be done: the lead before the work.
    pub fn start_ns(&self) -> u64 {
        self.work_ns().saturating_sub(self.lead_ns)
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
    fn the_period_is_the_median_interval_and_the_phase_the_least_late_arrival() {
        assert_eq!(clock(&[]).expected_ns(), None);
        assert_eq!(clock(&[5 * MS]).expected_ns(), None);
        // A 100 ms clock; the third frame came 4 ms late, the fourth 1 ms late.
        let c = clock(&[0, 100 * MS, 204 * MS, 301 * MS]);
        assert_eq!(c.period_ns(), Some(100 * MS));
        assert_eq!(c.expected_ns(), Some(400 * MS));
        let late_start = clock(&[3 * MS, 102 * MS, 200 * MS, 301 * MS]);
        assert_eq!(late_start.period_ns(), Some(99 * MS));
        assert_eq!(late_start.expected_ns(), Some(398 * MS));
    }

    #[test]
    fn a_pause_restarts_the_clock_and_old_arrivals_are_forgotten() {
        let mut c = clock(&[0, 50 * MS, 50 * MS + 10]);
        assert_eq!(c.period_ns(), None, "a 10 ns burst restarts the clock");
        let mut t = 50 * MS + 10;
        for _ in 0..ARRIVALS {
            t += 100 * MS;
            c.arrived(t);
        }
        assert_eq!(c.period_ns(), Some(100 * MS));
        assert_eq!(c.expected_ns(), Some(t + 100 * MS));
        c.arrived(t + 10_000 * MS);
        assert_eq!(c.period_ns(), None, "a pause restarts the clock");
    }

    #[test]
    fn the_plan_warms_before_the_spin_window_and_ends_after_the_due_time() {
        let c = clock(&[0, 100 * MS]);
        let p = Plan::next(Anticipation::ON, &c, 8 * MS).unwrap();
        assert_eq!(p.expected_ns, 200 * MS);
        assert_eq!(
            p.warm_at_ns,
            Some(191 * MS + MS / 2),
            "8 ms of warming + the margin"
        );
        assert_eq!(p.spin_ns, Some((199 * MS + MS / 2, 203 * MS)));
        assert_eq!(
            p.start_ns(),
            91 * MS + MS / 2,
            "the default lead naps through the period: from before the last arrival, so at once"
        );
        assert_eq!(p.end_ns(), 203 * MS);
        let no_lead = Anticipation {
            lead_us: 0,
            ..Anticipation::ON
        };
        let p = Plan::next(no_lead, &c, 8 * MS).unwrap();
        assert_eq!(
            p.start_ns(),
            191 * MS + MS / 2,
            "without a lead: the warming"
        );
    }

    #[test]
    fn warming_fills_its_time_with_at_least_the_set_decisions() {
        let on = Anticipation {
            warm_for_us: 4_000,
            ..Anticipation::ON
        };
        // 4 ms at 0.5 ms per decision: 8; at 3 ms: still the 2; before any inference: 2.
        assert_eq!(on.warm_passes(500_000), 8);
        assert_eq!(on.warm_passes(3_000_000), DEFAULT_WARM_PASSES);
        assert_eq!(on.warm_passes(0), DEFAULT_WARM_PASSES);
        assert_eq!(
            on.warm_passes(1_300_000),
            4,
            "3.08 decisions fill 4 ms: rounded up"
        );
        let exact = Anticipation {
            warm_for_us: 0,
            ..on
        };
        assert_eq!(exact.warm_passes(500_000), DEFAULT_WARM_PASSES);
        assert_eq!(
            Anticipation::ON.warm_passes(500_000),
            8,
            "the default fills 4 ms"
        );
        assert_eq!(
            Anticipation::OFF.warm_passes(500_000),
            0,
            "no warming, no budget"
        );
    }

    #[test]
    fn the_warming_estimate_scales_the_last_warming_to_the_next_decisions() {
        let by_time = Anticipation {
            warm_for_us: 4_000,
            ..Anticipation::ON
        };
        // The last warming: 5 decisions in 3 ms; the next, at 0.5 ms per inference, makes 8.
        assert_eq!(
            by_time.warming_estimate_ns(500_000, Some((3_000_000, 5))),
            4_800_000
        );
        let exact = Anticipation {
            warm_for_us: 0,
            ..Anticipation::ON
        };
        assert_eq!(
            exact.warming_estimate_ns(500_000, Some((1_300_000, 2))),
            1_300_000,
            "the same decisions: the last warming's time"
        );
        assert_eq!(
            exact.warming_estimate_ns(500_000, None),
            1_250_000,
            "before any warming: 2 decisions and half of one for the cold first"
        );
    }

    #[test]
    fn a_lead_starts_before_the_work_for_at_most_half_the_period_or_all_of_it_napping() {
        let c = clock(&[0, 100 * MS]);
        let levers = |lead_us| Anticipation {
            lead_us,
            lead_by: LeadBy::Warm,
            ..Anticipation::ON
        };
        let p = Plan::next(levers(20_000), &c, 8 * MS).unwrap();
        assert_eq!(p.work_ns(), 191 * MS + MS / 2, "the warming does not move");
        assert_eq!(p.start_ns(), 171 * MS + MS / 2);
        let spin_only = Anticipation {
            warm: 0,
            ..levers(5_000)
        };
        let p = Plan::next(spin_only, &c, 0).unwrap();
        assert_eq!(
            (p.work_ns(), p.start_ns()),
            (199 * MS + MS / 2, 194 * MS + MS / 2)
        );
        let p = Plan::next(levers(90_000), &c, 8 * MS).unwrap();
        assert_eq!(p.start_ns(), 141 * MS + MS / 2, "half of the 100 ms period");
        let napping = Anticipation {
            lead_by: LeadBy::Nap,
            ..levers(150_000)
        };
        let p = Plan::next(napping, &c, 8 * MS).unwrap();
        assert_eq!(
            p.start_ns(),
            91 * MS + MS / 2,
            "napping: the whole period, from before the last arrival (so at once)"
        );
    }

    #[test]
    fn no_lever_no_plan_and_warming_is_dropped_when_it_would_fill_the_period() {
        let c = clock(&[0, 100 * MS]);
        assert_eq!(Plan::next(Anticipation::OFF, &c, 0), None);
        let spin_only = Plan::next(Anticipation::ON, &c, 50 * MS).unwrap();
        assert_eq!(spin_only.warm_at_ns, None);
        let warm = Anticipation {
            warm: 1,
            spin: false,
            ..Anticipation::OFF
        };
        assert_eq!(Plan::next(warm, &c, 60 * MS), None);
        let p = Plan::next(warm, &c, 2 * MS).unwrap();
        assert_eq!((p.start_ns(), p.end_ns()), (197 * MS + MS / 2, 200 * MS));
        let fast = clock(&[0, 4 * MS]);
        let p = Plan::next(Anticipation::ON, &fast, 0).unwrap();
        assert_eq!(
            p.spin_ns,
            Some((8 * MS - MS / 2, 9 * MS)),
            "at most a quarter period each side"
        );
    }
}
