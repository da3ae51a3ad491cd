//! The zero-copy sensor publisher: on a fixed frame clock it advances the simulator (or reads the next
//! frame of a recording), renders the frame straight into a loaned iceoryx2 sample, sends it, wakes the
//! daemon, and books the decisions that come back: latency from capture to decision, deadline misses
//! (no decision within one frame period of the capture, i.e. before the next frame was due), rejects and
//! skips reported by the daemon. Decisions are applied to the simulator at the model's policy frequency
//! (see [`sim`](crate::sim)). Before the first frame the sensors render once into a scratch frame
//! and, on request, memory is locked and the publishing thread made SCHED_FIFO.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use serde::Serialize;
use spikedrive_highway::Action;
use spikedrive_ipc::decision::{Decision, DecisionStatus};
use spikedrive_ipc::frame::{SensorFrame, SensorGeometry};
use spikedrive_ipc::host::{self, MemoryUse, RealtimeOutcome, ThreadUsage};
use spikedrive_ipc::monotonic_ns;
use spikedrive_ipc::services::{self, Receiver, Sender, ServiceNames};
use spikedrive_ipc::stats::{Histogram, LatencySummary};

use crate::recording::{Recorder, Replay};
use crate::sim::{Latest, Simulation};

/// Where frames come from.
pub enum Source {
    /// The native simulator, closed loop: decisions steer the ego.
    Sim(Box<Simulation>),
    /// A recorded drive, open loop: decisions are booked but steer nothing.
    Replay(Replay),
}

impl Source {
    fn geometry(&self, sim_geometry: SensorGeometry) -> SensorGeometry {
        match self {
            Source::Sim(_) => sim_geometry,
            Source::Replay(r) => r.geometry(),
        }
    }
}

/// How a drive runs.
pub struct PublisherConfig {
    /// The frame channel the publisher sends on and the decision channel it subscribes to.
    pub names: ServiceNames,
    /// iceoryx2 node name (shows up in introspection).
    pub node_name: String,
    /// Frames per second of wall-clock time.
    pub rate: f64,
    /// Stop after this many frames (`None`: until a signal, or the end of a replay).
    pub frames: Option<u64>,
    /// Lockstep: wait up to this long for each frame's decision before the next frame, and start the
    /// next frame period when it arrives (deterministic closed loop even when inference is slower than
    /// the frame period). `None` keeps the wall-clock schedule whatever the decisions do.
    pub lockstep: Option<Duration>,
    /// How long to wait for a daemon to subscribe before the first frame (zero: do not wait).
    pub wait_for_daemon: Duration,
    /// Record every published frame to this file.
    pub record: Option<PathBuf>,
    /// SCHED_FIFO priority for the publishing thread, with all memory locked after warm-up
    /// ([`host::enter_realtime`]); `None` keeps the normal scheduling.
    pub realtime: Option<i32>,
}

/// The drive's counters, as `drive --json` prints them.
#[derive(Debug, Clone, Serialize)]
pub struct DriveSummary {
    /// Frames published and what became of them.
    #[serde(flatten)]
    pub counts: FrameCounts,
    /// Capture to decision received by the publisher [µs].
    pub latency_us: LatencySummary,
    /// From each frame's tick on the publisher's clock to its send [µs]: the wake-up, the
    /// simulator's step, rendering and recording. Its spread is the arrival jitter the daemon sees.
    pub tick_to_send_us: LatencySummary,
    /// Mean synaptic ops per OK decision.
    pub sops_per_frame: f64,
    /// Episodes completed (crash or time limit).
    pub episodes: u64,
    /// Mean return of the completed episodes (`None` when none completed).
    pub mean_return: Option<f64>,
    /// Return of the episode still running at the end.
    pub running_return: f64,
    /// Frames recorded (when recording).
    pub recorded: Option<u64>,
    /// What `realtime` got from the OS (`None`: not requested).
    pub realtime: Option<RealtimeOutcome>,
    /// Resident memory after the warm-up frames and at the end.
    pub memory: MemoryUse,
    /// Page faults and preemptions of the publishing thread from the first frame to the summary.
    pub thread_usage: ThreadUsage,
}

/// How much earlier than `until` [`Publisher::await_decision`] stops sleeping on the decision
/// listener: the listener's timeout ended up to 10 ms late (frames left 0-10 ms after their tick,
/// p50 6.8 ms: docs/bench/README.md, "Cold frames"), so the last stretch before a tick is slept in
/// short steps of [`FINE_STEP`] instead.
const LISTENER_SLACK: Duration = Duration::from_millis(12);
/// One sleep of that last stretch: about the most a decision arriving in it is booked late.
const FINE_STEP: Duration = Duration::from_micros(200);

/// One line of live status, handed to the caller after every frame.
#[derive(Clone, Copy)]
pub struct Status<'a> {
    /// Id of the frame just published (0-based, the header's `frame_id`).
    pub frame: u64,
    /// The simulator's episode index (0 for a replay).
    pub episode: u32,
    /// The meta-action the simulator is driving with (`None` for a replay).
    pub action: Option<Action>,
    /// The ego's speed [m/s] (0 for a replay).
    pub speed: f64,
    /// Reward of the policy steps that ended while advancing to this frame, summed (`None` when no
    /// step ended, and for a replay).
    pub reward: Option<f64>,
    /// The drive's counters so far.
    pub summary: &'a Counters,
}

/// Size of the window of recent frames kept for correlating decisions (frames older than this many
/// periods are long past their deadline).
const WINDOW: usize = 64;

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    frame_id: u64,
    episode: u32,
    used: bool,
    answered: bool,
    /// CLOCK_MONOTONIC [ns] by which the decision must arrive: capture time plus one frame period.
    deadline_ns: u64,
}

/// What became of a drive's frames, counted by the publisher.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FrameCounts {
    /// Frames published.
    pub frames: u64,
    /// Decisions with status OK received for this stream's frames.
    pub decisions: u64,
    /// Frames the daemon answered with a Rejected or EngineError decision.
    pub rejected: u64,
    /// Frames the daemon dropped unprocessed because a newer one was waiting, summed from its
    /// decisions' `skipped_before`.
    pub skipped: u64,
    /// Frames whose decision arrived after its deadline (capture plus one frame period, on
    /// CLOCK_MONOTONIC, which both processes share), plus frames that left the window of recent
    /// frames unanswered.
    pub deadline_misses: u64,
    /// Policy boundaries that had to use an older decision, or none (IDLE), because the current one
    /// was late.
    pub late_actions: u64,
}

/// Running counters of a drive.
#[derive(Clone, Default)]
pub struct Counters {
    /// Frames published and what became of them.
    pub counts: FrameCounts,
    /// Capture-to-decision-received latency of the OK decisions [ns].
    pub latency: Histogram,
    /// From each frame's tick to its send [ns].
    pub tick_to_send: Histogram,
    /// Synaptic ops summed over the OK decisions.
    pub sops: u128,
    /// Episodes completed (crash or time limit).
    pub episodes: u64,
    /// Sum of the completed episodes' returns.
    pub returns: f64,
    /// Reward summed so far in the episode that is running.
    pub running_return: f64,
    /// Resident memory, sampled every [`host::MEMORY_WARMUP_FRAMES`] published frames.
    pub memory: MemoryUse,
}

impl Counters {
    /// Mean synaptic ops per OK decision so far.
    pub fn sops_per_frame(&self) -> f64 {
        if self.counts.decisions == 0 {
            0.0
        } else {
            self.sops as f64 / self.counts.decisions as f64
        }
    }
}

/// The newest Ok decision received: which frame it answered, that frame's episode, its action.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Answered {
    frame_id: u64,
    episode: u32,
    action: Action,
}

/// What publishing one frame did to the simulator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Published {
    /// Reward of the policy steps that ended while advancing to the frame (none from a replay).
    reward: Option<f64>,
    /// The action the simulator is driving with (none from a replay).
    action: Option<Action>,
}

/// The publisher: its ports, frame source and bookkeeping.
pub struct Publisher {
    config: PublisherConfig,
    source: Source,
    stream_id: u64,
    window: [Slot; WINDOW],
    latest: Option<Answered>,
    counters: Counters,
    recorder: Option<Recorder>,
    realtime: Option<RealtimeOutcome>,
    /// The publishing thread's counters when the first frame was due.
    publishing_from: ThreadUsage,
}

/// A stream id unique to this publisher run: a restarted publisher must not continue the old stream.
fn new_stream_id() -> u64 {
    let pid = u64::from(std::process::id());
    monotonic_ns().rotate_left(20) ^ pid.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

impl Publisher {
    /// A publisher of `source`; `geometry` is the frame geometry of a simulator source.
    pub fn new(
        config: PublisherConfig,
        source: Source,
        geometry: SensorGeometry,
    ) -> anyhow::Result<Publisher> {
        if !(config.rate.is_finite() && config.rate > 0.0) {
            bail!("frame rate {} Hz must be positive", config.rate);
        }
        let geometry = source.geometry(geometry);
        geometry.check_fits()?;
        let recorder = match &config.record {
            Some(path) => {
                crate::recording::check_writable(path)?;
                Some(Recorder::create(path, geometry)?)
            }
            None => None,
        };
        Ok(Publisher {
            config,
            source,
            stream_id: new_stream_id(),
            window: [Slot::default(); WINDOW],
            latest: None,
            counters: Counters::default(),
            recorder,
            realtime: None,
            publishing_from: ThreadUsage::default(),
        })
    }

    /// Renders the current scene once into a scratch frame (sensor code and tables warm before the first
    /// real frame), then enters real-time mode if configured. The memory lock covers the ports opened
    /// afterwards too: with MCL_FUTURE every later mapping is faulted in and locked when it is made.
    fn prepare(&mut self) -> anyhow::Result<()> {
        if let Source::Sim(sim) = &self.source {
            sim.render(&mut SensorFrame::boxed_zeroed())?;
        }
        let Some(priority) = self.config.realtime else {
            return Ok(());
        };
        self.realtime = Some(host::enter_realtime("publisher", priority));
        Ok(())
    }

    /// Runs the drive until the frame limit, the end of a replay or SIGINT/SIGTERM, calling `status`
    /// after every frame; returns the summary.
    pub fn run(mut self, mut status: impl FnMut(&Status)) -> anyhow::Result<DriveSummary> {
        self.prepare()?;
        let node = services::create_node(&self.config.node_name)?;
        let frames = services::frame_sender(&node, &self.config.names)?;
        let decisions = services::decision_receiver(&node, &self.config.names)?;
        if !wait_for_subscriber(&node, &frames, self.config.wait_for_daemon)? {
            return self.finish();
        }
        let period = Duration::from_secs_f64(1.0 / self.config.rate);
        self.publishing_from = ThreadUsage::now();
        let mut start = Instant::now();
        let mut next_due = start;
        let mut k = 0u64;
        while self.config.frames.is_none_or(|n| k < n) {
            // Decisions are booked the moment they arrive (the wait wakes on them), so latency and
            // deadlines are measured at arrival, not at the next frame tick.
            if !self.await_decision(&node, &decisions, None, next_due)? {
                break;
            }
            let Some(Published { reward, action }) = self.publish(&frames, k, next_due)? else {
                break;
            };
            k += 1;
            next_due = start + period.mul_f64(k as f64);
            if let Some(timeout) = self.config.lockstep {
                if !self.await_decision(&node, &decisions, Some(k - 1), Instant::now() + timeout)? {
                    break;
                }
                // A slow decision shifts the schedule instead of making the next frames catch up.
                let now = Instant::now();
                if now > next_due {
                    start += now - next_due;
                    next_due = now;
                }
            }
            let (episode, speed) = match &self.source {
                Source::Sim(sim) => (sim.episode(), sim.speed()),
                Source::Replay(_) => (0, 0.0),
            };
            status(&Status {
                frame: k - 1,
                episode,
                action,
                speed,
                reward,
                summary: &self.counters,
            });
        }
        // The last frame's decision gets its deadline plus one period to arrive (late rather than never).
        if k > 0 {
            let end = Instant::now() + period * 2;
            self.await_decision(&node, &decisions, Some(k - 1), end)?;
        }
        self.finish()
    }

    /// Advances the source, renders frame `k` (due at `tick`) into a loaned sample and sends it.
    /// Returns `None` at the end of a replay, else the reward of any policy step that ended and the
    /// action being driven.
    fn publish(
        &mut self,
        frames: &Sender<SensorFrame>,
        k: u64,
        tick: Instant,
    ) -> anyhow::Result<Option<Published>> {
        let mut published = Published::default();
        if let Source::Sim(sim) = &mut self.source {
            let window = &self.window;
            let latest = self.latest;
            let newest_published = k.checked_sub(1);
            let advance = sim.advance(|| {
                let answered = latest?;
                (answered.episode == sim_episode_of(window, newest_published)?).then_some(())?;
                Some(Latest {
                    action: answered.action,
                    current: Some(answered.frame_id) == newest_published,
                })
            });
            self.counters.counts.late_actions += u64::from(advance.late_boundaries);
            if let Some(r) = advance.episode_return {
                self.counters.episodes += 1;
                self.counters.returns += r;
                self.counters.running_return = 0.0;
            } else if let Some(r) = advance.reward {
                self.counters.running_return += r;
            }
            published = Published {
                reward: advance.reward,
                action: Some(sim.action()),
            };
        }
        let mut sample = frames
            .publisher
            .loan_uninit()
            .context("cannot loan a frame sample")?;
        let frame = SensorFrame::zeroed_in_place(sample.payload_mut());
        frame.header.capture_ns = monotonic_ns();
        match &mut self.source {
            Source::Sim(sim) => sim.render(frame)?,
            Source::Replay(replay) => {
                if !replay.next_into(frame)? {
                    return Ok(None);
                }
            }
        }
        frame.header.stream_id = self.stream_id;
        frame.header.frame_id = k;
        if let Some(rec) = &mut self.recorder {
            rec.write(frame)?;
        }
        self.expect_decision(k, frame.header.episode, frame.header.capture_ns);
        frame.header.publish_ns = monotonic_ns();
        self.counters
            .tick_to_send
            .record(tick.elapsed().as_nanos() as u64);
        // SAFETY: zeroed_in_place initialised every byte of the payload before rendering.
        unsafe { sample.assume_init() }
            .send()
            .context("cannot send a frame")?;
        frames.notify()?;
        self.counters.counts.frames += 1;
        self.counters.memory.on_frame(self.counters.counts.frames);
        Ok(Some(published))
    }

    /// Opens the window slot of frame `k`, captured at `capture_ns`: its decision is due one frame
    /// period later. The frame that held the slot before and was never answered missed its deadline.
    fn expect_decision(&mut self, k: u64, episode: u32, capture_ns: u64) {
        let slot = Slot {
            frame_id: k,
            episode,
            used: true,
            answered: false,
            deadline_ns: capture_ns + self.period_ns(),
        };
        let old = core::mem::replace(&mut self.window[(k % WINDOW as u64) as usize], slot);
        self.count_if_unanswered(old);
    }

    /// Books every decision waiting in the channel.
    fn drain(&mut self, decisions: &Receiver<Decision>) -> anyhow::Result<()> {
        decisions.drain_wakeups()?;
        while let Some(sample) = decisions
            .subscriber
            .receive()
            .context("cannot receive a decision")?
        {
            self.book(sample.payload(), monotonic_ns());
        }
        Ok(())
    }

    fn book(&mut self, d: &Decision, now: u64) {
        if d.stream_id != self.stream_id {
            return;
        }
        let slot = &mut self.window[(d.frame_id % WINDOW as u64) as usize];
        if !slot.used || slot.frame_id != d.frame_id || slot.answered {
            return;
        }
        slot.answered = true;
        let episode = slot.episode;
        let c = &mut self.counters;
        if now > slot.deadline_ns {
            c.counts.deadline_misses += 1;
        }
        c.counts.skipped += d.skipped_before;
        match d.decoded_status() {
            Some(DecisionStatus::Ok) => {
                c.counts.decisions += 1;
                c.sops += u128::from(d.ops.synaptic_ops);
                c.latency.record(now.saturating_sub(d.capture_ns));
                if let Ok(action) = Action::try_from(d.action as usize)
                    && self.latest.is_none_or(|a| a.frame_id < d.frame_id)
                {
                    self.latest = Some(Answered {
                        frame_id: d.frame_id,
                        episode,
                        action,
                    });
                }
            }
            _ => c.counts.rejected += 1,
        }
    }

    fn period_ns(&self) -> u64 {
        (1e9 / self.config.rate) as u64
    }

    /// A frame that leaves the window (or the drive ends) without a decision missed its deadline.
    fn count_if_unanswered(&mut self, slot: Slot) {
        if slot.used && !slot.answered {
            self.counters.counts.deadline_misses += 1;
        }
    }

    /// Books decisions as they arrive until `until` passes or, with `Some(id)`, frame `id` is answered;
    /// false on a termination signal.
    fn await_decision(
        &mut self,
        node: &Node<ipc::Service>,
        decisions: &Receiver<Decision>,
        id: Option<u64>,
        until: Instant,
    ) -> anyhow::Result<bool> {
        loop {
            self.drain(decisions)?;
            if let Some(id) = id {
                let slot = self.window[(id % WINDOW as u64) as usize];
                if slot.frame_id == id && slot.answered {
                    return Ok(true);
                }
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(true);
            }
            if node.wait(Duration::ZERO).is_err() {
                return Ok(false);
            }
            match left.checked_sub(LISTENER_SLACK) {
                Some(coarse) if !coarse.is_zero() => {
                    decisions.wait(coarse.min(Duration::from_millis(100)))?
                }
                _ => std::thread::sleep(left.min(FINE_STEP)),
            }
        }
    }

    fn finish(mut self) -> anyhow::Result<DriveSummary> {
        for slot in self.window {
            self.count_if_unanswered(slot);
        }
        let recorded = self.recorder.map(Recorder::finish).transpose()?;
        let c = &self.counters;
        Ok(DriveSummary {
            counts: c.counts,
            latency_us: c.latency.summary_us(),
            tick_to_send_us: c.tick_to_send.summary_us(),
            sops_per_frame: c.sops_per_frame(),
            episodes: c.episodes,
            mean_return: (c.episodes > 0).then(|| c.returns / c.episodes as f64),
            running_return: c.running_return,
            recorded,
            realtime: self.realtime.clone(),
            memory: c.memory,
            thread_usage: ThreadUsage::now().since(self.publishing_from),
        })
    }
}

/// The episode of published frame `id`, if it is still in the window.
fn sim_episode_of(window: &[Slot; WINDOW], id: Option<u64>) -> Option<u32> {
    let id = id?;
    let slot = window[(id % WINDOW as u64) as usize];
    (slot.used && slot.frame_id == id).then_some(slot.episode)
}

/// Waits up to `timeout` for a subscriber on the frame channel; false on a signal. A timeout is an error
/// unless `timeout` is zero (then frames go out whether or not anyone listens).
fn wait_for_subscriber(
    node: &Node<ipc::Service>,
    frames: &Sender<SensorFrame>,
    timeout: Duration,
) -> anyhow::Result<bool> {
    if timeout.is_zero() {
        return Ok(true);
    }
    let until = Instant::now() + timeout;
    while frames.subscribers() == 0 {
        if Instant::now() >= until {
            bail!("no daemon subscribed to the frame channel within {timeout:?}");
        }
        if node.wait(Duration::from_millis(10)).is_err() {
            return Ok(false);
        }
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A publisher at 10 Hz (100 ms period) over a small simulator; nothing is opened until `run`.
    fn publisher() -> Publisher {
        let geometry = crate::sim::tests::geometry();
        let config = spikedrive_highway::HighwayConfig {
            vehicles_count: 2,
            ..spikedrive_scene::highway_config(1.0).unwrap()
        };
        let sim = Simulation::new(config, &crate::sim::tests::sensors(), 10.0, 0).unwrap();
        let config = PublisherConfig {
            names: ServiceNames::new("spikedrive-unit/publisher").unwrap(),
            node_name: "unit-publisher".into(),
            rate: 10.0,
            frames: None,
            lockstep: None,
            wait_for_daemon: Duration::ZERO,
            record: None,
            realtime: None,
        };
        Publisher::new(config, Source::Sim(Box::new(sim)), geometry).unwrap()
    }

    /// The daemon's OK answer to frame `id` of `p`'s stream, captured at `capture_ns`.
    fn answer(p: &Publisher, id: u64, capture_ns: u64) -> Decision {
        let mut d = Decision::for_frame(&SensorFrame::boxed_zeroed().header, 0);
        (d.stream_id, d.frame_id, d.capture_ns) = (p.stream_id, id, capture_ns);
        d
    }

    const PERIOD: u64 = 100_000_000;

    #[test]
    fn a_decision_is_late_once_a_frame_period_has_passed_since_capture() {
        let mut p = publisher();
        let capture = 5_000_000_000;
        for (id, arrival) in [(0, capture + PERIOD), (1, capture + PERIOD + 1)] {
            p.expect_decision(id, 0, capture);
            p.book(&answer(&p, id, capture), arrival);
        }
        let c = &p.counters;
        assert_eq!((c.counts.decisions, c.counts.deadline_misses), (2, 1));
        assert_eq!(c.latency.max(), PERIOD + 1);
    }

    #[test]
    fn unanswered_frames_miss_when_their_slot_is_reused_or_the_drive_ends() {
        let mut p = publisher();
        p.expect_decision(0, 0, 1);
        p.expect_decision(WINDOW as u64, 0, 2);
        assert_eq!(
            p.counters.counts.deadline_misses, 1,
            "frame 0 left the window"
        );
        p.expect_decision(WINDOW as u64 + 1, 0, 3);
        p.book(&answer(&p, WINDOW as u64 + 1, 3), 4);
        let summary = p.finish().unwrap();
        assert_eq!(
            (summary.counts.deadline_misses, summary.counts.decisions),
            (2, 1)
        );
    }

    #[test]
    fn answers_to_other_streams_repeats_and_unknown_frames_are_ignored() {
        let mut p = publisher();
        p.expect_decision(3, 0, 10);
        let mut foreign = answer(&p, 3, 10);
        foreign.stream_id ^= 1;
        p.book(&foreign, 20);
        p.book(&answer(&p, 4, 10), 20);
        p.book(&answer(&p, 3, 10), 20);
        p.book(&answer(&p, 3, 10), 30);
        let c = &p.counters;
        assert_eq!(
            (
                c.counts.decisions,
                c.counts.deadline_misses,
                c.latency.count()
            ),
            (1, 0, 1)
        );
    }
}
