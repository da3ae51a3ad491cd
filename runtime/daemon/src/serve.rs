//! The inference daemon's loop as a library: sleep in a WaitSet until a frame notification arrives (no
//! busy polling, except a window of a few milliseconds around each expected frame when spinning is on,
//! [`crate::anticipate`]), take the newest frame and drop older ones (never queue stale work; the dropped and the
//! transport-lost frames are counted as skipped), validate it, infer, publish one decision, repeat. Bad
//! frames get a Rejected decision, a counted reason and a log line, and the loop keeps going. A publisher
//! that dies (even kill -9) and comes back is a new stream; the loop never notices more than a pause.
//! SIGINT/SIGTERM end the loop cleanly (iceoryx2's node signal handling reports them to the WaitSet).
//! Before the first frame the policy is warmed up on synthetic frames and, on request, the process's
//! memory is locked and the serving thread made SCHED_FIFO ([`spikedrive_ipc::host`]), so the first frames cost
//! what every later one does; between frames, [`crate::anticipate`] warms the policy and keeps the core
//! awake shortly before the next frame is due, so each frame costs what it does in a back-to-back loop.
//!
//! The policy is a trait so the loop is testable without a model; the daemon binary drives the runtime's
//! engine through it.

use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Serialize;

use spikedrive_ipc::decision::{ACTIONS, Decision, DecisionStatus, OpTotals};
use spikedrive_ipc::frame::{FrameError, SensorFrame, SensorGeometry, validate_frame};
use spikedrive_ipc::host::{self, MemoryUse, RealtimeOutcome, ThreadUsage};
use spikedrive_ipc::monotonic_ns;
use spikedrive_ipc::services::{self, Receiver, Sender, ServiceError, ServiceNames};
use spikedrive_ipc::stats::{Histogram, LatencySummary};

use crate::anticipate::{
    Anticipation, AnticipationCounts, ArrivalClock, LastFrame, LeadBy, NAP, Plan,
};

/// What a policy computes for one valid frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyOutput {
    /// Q-value of each meta-action, in `DiscreteMetaAction` index order.
    pub q: [f32; ACTIONS],
    /// The chosen meta-action's index (LANE_LEFT = 0 ... SLOWER = 4), sent as [`Decision::action`].
    pub action: u32,
    /// What the inference computed, sent as [`Decision::ops`].
    pub ops: OpTotals,
}

/// A decision maker the daemon can drive.
pub trait Policy {
    /// The error an inference can return; the daemon logs it and answers with an EngineError decision.
    type Error: core::fmt::Display;

    /// The sensor geometry frames must have (the model's).
    fn geometry(&self) -> SensorGeometry;

    /// Decides on a frame that passed [`validate_frame`] against [`Policy::geometry`].
    fn decide(&mut self, frame: &SensorFrame) -> Result<PolicyOutput, Self::Error>;

    /// Decides on [`WARM_UP_FRAMES`] synthetic frames ([`warm_up_frame`]) and discards the results, so
    /// that the first real frame finds code, caches and every buffer the policy touches warm. The daemon
    /// calls it once before it serves.
    fn warm_up(&mut self) -> Result<(), Self::Error> {
        let frame = warm_up_frame(self.geometry());
        for _ in 0..WARM_UP_FRAMES {
            self.decide(&frame)?;
        }
        Ok(())
    }
}

/// Synthetic frames a policy decides on before serving: the first measured frames of a cold daemon
/// took up to 4x the steady-state time.
pub const WARM_UP_FRAMES: u32 = 3;

/// A valid frame of `geometry` whose BEV sweeps every grey level and whose pseudo-image every value in
/// [0, 1), so every membership function and spike path of a model fires during warm-up.
pub fn warm_up_frame(geometry: SensorGeometry) -> Box<SensorFrame> {
    let mut frame = SensorFrame::boxed_zeroed();
    frame.start(geometry);
    for (i, p) in frame.bev[..geometry.bev_len()].iter_mut().enumerate() {
        // 37 is prime to 256: neighbouring pixels differ, every level occurs.
        *p = (i * 37 % 256) as u8;
    }
    for (i, p) in frame.pseudo[..geometry.pseudo_len()].iter_mut().enumerate() {
        *p = (i * 13 % 100) as f32 / 100.0;
    }
    frame
}

/// How the loop runs.
#[derive(Debug, Clone)]
pub struct DaemonConfig {
    /// The frame channel the daemon subscribes to and the decision channel it publishes on.
    pub names: ServiceNames,
    /// iceoryx2 node name (shows up in introspection).
    pub node_name: String,
    /// Stop after this many processed frames (decisions of any status); `None` runs until a signal.
    pub max_frames: Option<u64>,
    /// Log rejections, engine errors and new streams to stderr.
    pub log: bool,
    /// In-process stop request: checked at every wake-up (a frame notification or the safety tick);
    /// whoever sets it should notify the frame channel ([`services::frame_waker`]) to stop at once.
    pub shutdown: Option<Arc<AtomicBool>>,
    /// SCHED_FIFO priority for the serving thread, with all memory locked after warm-up
    /// ([`host::enter_realtime`]); `None` keeps the normal scheduling.
    pub realtime: Option<i32>,
    /// What the loop does before each expected frame ([`crate::anticipate`]).
    pub anticipation: Anticipation,
    /// The CPU to pin the serving thread to before its warm-up ([`host::pin_thread`]); `None` lets
    /// the scheduler place it.
    pub cpu: Option<usize>,
}

/// Why the loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The node or a channel could not be created or opened.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// An iceoryx2 call of the serving loop failed.
    #[error("iceoryx2 {what} failed: {reason}")]
    Iceoryx {
        /// The operation that failed, e.g. `WaitSet wait`, `receive`, `loan` or `send`.
        what: &'static str,
        /// iceoryx2's error, as its `Debug` form.
        reason: String,
    },
    /// The serving thread could not be pinned to the CPU asked for.
    #[error("cannot pin the serving thread: {0}")]
    Pin(host::HostError),
    /// The policy failed on a synthetic warm-up frame, before serving began; its error message.
    #[error("the policy failed on a warm-up frame: {0}")]
    WarmUp(String),
}

fn iox<T, E: core::fmt::Debug>(what: &'static str, r: Result<T, E>) -> Result<T, DaemonError> {
    r.map_err(|e| DaemonError::Iceoryx {
        what,
        reason: format!("{e:?}"),
    })
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// `max_frames` frames were processed.
    FrameLimit,
    /// The in-process shutdown flag was set.
    Shutdown,
}

/// Counters and latency percentiles of one daemon run.
#[derive(Debug, Clone, Serialize)]
pub struct DaemonSummary {
    /// Why the loop ended.
    pub stopped_by: StopReason,
    /// Samples taken from the channel (processed + dropped as stale).
    pub frames: u64,
    /// Decisions with status OK.
    pub decisions: u64,
    /// Frames that failed validation.
    pub rejected: u64,
    /// The rejections per reason: every name of `FrameError::REASON_NAMES`, in its order, with its
    /// count (zeros included).
    pub rejected_by_reason: Vec<(&'static str, u64)>,
    /// Stale frames dropped unprocessed plus frames lost in the queue before the daemon saw them.
    pub skipped: u64,
    /// Valid frames the policy failed on (answered with an EngineError decision).
    pub engine_errors: u64,
    /// Distinct publisher runs seen (a restarted publisher starts a new stream).
    pub streams: u64,
    /// Publisher `send` to daemon receive [µs].
    pub transport_us: LatencySummary,
    /// Frame capture to decision sent [µs].
    pub frame_to_decision_us: LatencySummary,
    /// Time inside the policy [µs].
    pub inference_us: LatencySummary,
    /// From the end of a complete warming to the arrival of the next frame [µs]: the time in which
    /// the caches cool again (`crate::anticipate`); empty when warming is off.
    pub warm_to_frame_us: LatencySummary,
    /// Mean synaptic ops per OK decision.
    pub sops_per_frame: f64,
    /// Time the warm-up on synthetic frames took [µs].
    pub warm_up_us: f64,
    /// What `realtime` got from the OS (`None`: not requested).
    pub realtime: Option<RealtimeOutcome>,
    /// Resident memory after the warm-up frames and at the end.
    pub memory: MemoryUse,
    /// Page faults, preemptions and CPU time of the serving thread from its first wait to the
    /// summary.
    pub thread_usage: ThreadUsage,
    /// Wall time from the serving thread's first wait to the summary [µs]: with
    /// `thread_usage.cpu_us`, the share of a core the daemon used (warming and spinning included).
    pub serving_us: f64,
    /// The levers pulled before each expected frame.
    pub anticipation: Anticipation,
    /// The CPU the serving thread was pinned to (`None`: not pinned).
    pub pinned_cpu: Option<usize>,
    /// The CPU the serving thread ran on when the summary was taken: where a hot loop compared
    /// with this run should run (`spikedrive report` runs its own there).
    pub serving_cpu: Option<usize>,
    /// How often they were pulled.
    pub anticipated: AnticipationCounts,
}

/// Tracks frame ids of the current stream to count frames that never reached the daemon.
#[derive(Default)]
struct StreamTracker {
    current: Option<(u64, u64)>,
    streams: u64,
    /// Frames seen since the last identified one whose ids cannot be trusted (bad magic): they fill the
    /// next id gap before anything counts as lost.
    unidentified: u64,
}

impl StreamTracker {
    /// Notes a frame whose header is not ours.
    fn observe_unidentified(&mut self) {
        self.unidentified += 1;
    }

    /// Notes a frame seen (processed or dropped); returns (frames lost before it, is a new stream).
    fn observe(&mut self, stream_id: u64, frame_id: u64) -> (u64, bool) {
        let unidentified = core::mem::take(&mut self.unidentified);
        match self.current {
            Some((s, last)) if s == stream_id => {
                let gap = frame_id.saturating_sub(last).saturating_sub(1);
                let lost = gap.saturating_sub(unidentified);
                self.current = Some((s, last.max(frame_id)));
                (lost, false)
            }
            _ => {
                self.current = Some((stream_id, frame_id));
                self.streams += 1;
                (0, true)
            }
        }
    }
}

/// The running state of the loop (also what the summary is built from).
struct Counters {
    frames: u64,
    processed: u64,
    decisions: u64,
    rejected: [u64; FrameError::REASONS],
    skipped: u64,
    skipped_since_decision: u64,
    engine_errors: u64,
    sops: u128,
    transport: Histogram,
    frame_to_decision: Histogram,
    inference: Histogram,
    warm_to_frame: Histogram,
    tracker: StreamTracker,
    memory: MemoryUse,
}

impl Counters {
    fn new() -> Counters {
        Counters {
            frames: 0,
            processed: 0,
            decisions: 0,
            rejected: [0; FrameError::REASONS],
            skipped: 0,
            skipped_since_decision: 0,
            engine_errors: 0,
            sops: 0,
            transport: Histogram::default(),
            frame_to_decision: Histogram::default(),
            inference: Histogram::default(),
            warm_to_frame: Histogram::default(),
            tracker: StreamTracker::default(),
            memory: MemoryUse::default(),
        }
    }

    /// The summary so far; the caller fills in what the counters do not know (warm-up, real-time).
    fn summary(&self, stopped_by: StopReason) -> DaemonSummary {
        let rejected_by_reason = FrameError::REASON_NAMES
            .iter()
            .copied()
            .zip(self.rejected)
            .collect();
        DaemonSummary {
            stopped_by,
            frames: self.frames,
            decisions: self.decisions,
            rejected: self.rejected.iter().sum(),
            rejected_by_reason,
            skipped: self.skipped,
            engine_errors: self.engine_errors,
            streams: self.tracker.streams,
            transport_us: self.transport.summary_us(),
            frame_to_decision_us: self.frame_to_decision.summary_us(),
            inference_us: self.inference.summary_us(),
            warm_to_frame_us: self.warm_to_frame.summary_us(),
            sops_per_frame: if self.decisions == 0 {
                0.0
            } else {
                self.sops as f64 / self.decisions as f64
            },
            warm_up_us: 0.0,
            realtime: None,
            memory: self.memory,
            thread_usage: ThreadUsage::default(),
            serving_us: 0.0,
            anticipation: Anticipation::OFF,
            pinned_cpu: None,
            serving_cpu: None,
            anticipated: AnticipationCounts::default(),
        }
    }

    /// Counts a sample taken from the channel; frames that are not ours (bad magic) carry no usable ids.
    fn observe(&mut self, frame: &SensorFrame, log: bool) {
        self.frames += 1;
        if frame.header.magic != spikedrive_ipc::frame::FRAME_MAGIC {
            self.tracker.observe_unidentified();
            return;
        }
        let (lost, new_stream) = self
            .tracker
            .observe(frame.header.stream_id, frame.header.frame_id);
        self.add_skipped(lost);
        if new_stream && log {
            eprintln!(
                "daemon: new frame stream {:#x} starting at frame {}",
                frame.header.stream_id, frame.header.frame_id
            );
        }
    }

    fn add_skipped(&mut self, n: u64) {
        self.skipped += n;
        self.skipped_since_decision += n;
    }
}

/// The daemon: its ports, WaitSet wiring and counters.
pub struct Daemon<P: Policy> {
    policy: P,
    config: DaemonConfig,
    counters: Counters,
    warm_up_ns: u64,
    realtime: Option<RealtimeOutcome>,
    /// The serving thread's counters when serving began, and the time (CLOCK_MONOTONIC).
    serving_from: ThreadUsage,
    serving_from_ns: u64,
    /// Arrivals of the frames served, for the next one's expected time.
    clock: ArrivalClock,
    /// What to do before the next frame, until it is done or the frame has come.
    plan: Option<Plan>,
    /// The copy of the last valid frame that warming decides on (`None` when warming is off).
    last_frame: Option<LastFrame>,
    /// Inference time of the last valid frame, and how long the last warming took (complete, or
    /// until a frame arrived during it) and its decisions: what the next warming is expected to
    /// take.
    last_inference_ns: u64,
    last_warming: Option<(u64, u32)>,
    /// When the last complete warming ended, until the next frame arrives.
    warm_ended_ns: Option<u64>,
    anticipated: AnticipationCounts,
}

/// Period of the WaitSet's safety tick: a frame that arrives together with a lost wake-up (a notifier
/// that died between `send` and `notify`) is picked up within this time. It is not a poll loop: at 10 Hz
/// the daemon sleeps in the WaitSet between frames.
const SAFETY_TICK: Duration = Duration::from_secs(1);
/// How much earlier than needed the loop asks the WaitSet to wake it for the plan of the next frame:
/// iceoryx2 rounds a WaitSet timeout up to whole milliseconds (epoll), so the loop polls the channel
/// for the rest ([`crate::anticipate`]).
const WAITSET_EARLY: Duration = Duration::from_millis(1);

impl<P: Policy> Daemon<P> {
    /// A daemon for `policy`; nothing is opened until [`Daemon::run`].
    pub fn new(policy: P, config: DaemonConfig) -> Daemon<P> {
        Daemon {
            policy,
            config,
            counters: Counters::new(),
            warm_up_ns: 0,
            realtime: None,
            serving_from: ThreadUsage::default(),
            serving_from_ns: 0,
            clock: ArrivalClock::default(),
            plan: None,
            last_frame: None,
            last_inference_ns: 0,
            last_warming: None,
            warm_ended_ns: None,
            anticipated: AnticipationCounts::default(),
        }
    }

    /// Pins the thread if configured, warms the policy up (on that core), then enters real-time
    /// mode if configured; all before any port exists, because a publisher starts sending as soon
    /// as it sees the daemon subscribed (frames sent during a warm-up went stale and were
    /// skipped). The memory lock covers the ports' shared memory too: with MCL_FUTURE every later
    /// mapping is faulted in and locked when it is made.
    fn prepare(&mut self) -> Result<(), DaemonError> {
        if let Some(cpu) = self.config.cpu {
            host::pin_thread(cpu).map_err(DaemonError::Pin)?;
        }
        let start = monotonic_ns();
        self.policy
            .warm_up()
            .map_err(|e| DaemonError::WarmUp(e.to_string()))?;
        self.warm_up_ns = monotonic_ns() - start;
        let levers = self.config.anticipation;
        let warms_in_lead = levers.lead_us > 0 && levers.lead_by == LeadBy::Warm;
        self.last_frame = (levers.warm > 0 || warms_in_lead).then(LastFrame::new);
        let Some(priority) = self.config.realtime else {
            return Ok(());
        };
        let outcome = host::enter_realtime("daemon", priority);
        if self.config.log && outcome.refused.is_empty() {
            eprintln!("daemon: real-time: SCHED_FIFO priority {priority}, memory locked");
        }
        self.realtime = Some(outcome);
        Ok(())
    }

    /// The summary of the run so far.
    fn summary(&self, stopped_by: StopReason) -> DaemonSummary {
        DaemonSummary {
            warm_up_us: self.warm_up_ns as f64 / 1000.0,
            realtime: self.realtime.clone(),
            thread_usage: ThreadUsage::now().since(self.serving_from),
            serving_us: monotonic_ns().saturating_sub(self.serving_from_ns) as f64 / 1000.0,
            anticipation: self.config.anticipation,
            pinned_cpu: self.config.cpu,
            serving_cpu: host::current_cpu(),
            anticipated: self.anticipated,
            ..self.counters.summary(stopped_by)
        }
    }

    /// Opens the services and serves frames until a signal or the frame limit; returns the summary.
    pub fn run(mut self) -> Result<DaemonSummary, DaemonError> {
        self.prepare()?;
        let node = services::create_node(&self.config.node_name)?;
        // The frame subscriber comes last: a publisher starts sending once it sees it.
        let decisions = services::decision_sender(&node, &self.config.names)?;
        let frames = services::frame_receiver(&node, &self.config.names)?;
        let waitset = iox(
            "WaitSet creation",
            WaitSetBuilder::new().create::<ipc::Service>(),
        )?;
        let frame_guard = iox(
            "WaitSet attach",
            waitset.attach_notification(&frames.listener),
        )?;
        let tick_guard = iox("WaitSet interval", waitset.attach_interval(SAFETY_TICK))?;
        self.serving_from = ThreadUsage::now();
        self.serving_from_ns = monotonic_ns();
        let mut failure = None;
        let mut stop = None;
        let shutdown = self.config.shutdown.clone();
        let shutdown_requested = || shutdown.as_ref().is_some_and(|f| f.load(Ordering::Acquire));
        loop {
            let timeout = self.until_plan();
            let on_event = |id: WaitSetAttachmentId<ipc::Service>| {
                if shutdown_requested() {
                    stop = Some(StopReason::Shutdown);
                    return CallbackProgression::Stop;
                }
                if id.has_event_from(&frame_guard) || id.has_event_from(&tick_guard) {
                    match self.serve_pending(&frames, &decisions) {
                        Ok(true) => {}
                        Ok(false) => {
                            stop = Some(StopReason::FrameLimit);
                            return CallbackProgression::Stop;
                        }
                        Err(e) => {
                            failure = Some(e);
                            return CallbackProgression::Stop;
                        }
                    }
                }
                CallbackProgression::Continue
            };
            let result = iox(
                "WaitSet wait",
                waitset.wait_and_process_once_with_timeout(on_event, timeout),
            )?;
            if let Some(e) = failure {
                return Err(e);
            }
            match result {
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => {
                    return Ok(self.summary(StopReason::Signal));
                }
                WaitSetRunResult::StopRequest if let Some(reason) = stop => {
                    return Ok(self.summary(reason));
                }
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
            if !self.anticipate(&frames, &decisions)? {
                return Ok(self.summary(StopReason::FrameLimit));
            }
        }
    }

    /// How long the WaitSet may sleep before the plan for the next frame starts: [`WAITSET_EARLY`]
    /// less, since it wakes up to a millisecond late.
    fn until_plan(&self) -> Duration {
        self.plan.map_or(Duration::MAX, |p| {
            let wake = p.start_ns().saturating_sub(WAITSET_EARLY.as_nanos() as u64);
            Duration::from_nanos(wake.saturating_sub(monotonic_ns()))
        })
    }

    /// Carries out the plan for the next frame once its start is near: polls the frame channel up to
    /// the start, warms the policy on the last frame, then polls until the frame arrives (and serves
    /// it) or the spin window closes. Returns false once the frame limit is reached.
    fn anticipate(
        &mut self,
        frames: &Receiver<SensorFrame>,
        decisions: &Sender<Decision>,
    ) -> Result<bool, DaemonError> {
        let Some(plan) = self.plan else {
            return Ok(true);
        };
        if monotonic_ns() + (WAITSET_EARLY.as_nanos() as u64) < plan.start_ns() {
            return Ok(true);
        }
        self.plan = None;
        if let Some(served) = self.lead(frames, decisions, plan.work_ns())? {
            return Ok(served);
        }
        if let Some(served) = self.poll_until(frames, decisions, plan.work_ns(), false)? {
            return Ok(served);
        }
        if plan.warm_at_ns.is_some()
            && monotonic_ns() < plan.expected_ns
            && !self.warm(frames, plan.expected_ns)?
        {
            self.anticipated.caught_warming += 1;
            return self.serve_pending(frames, decisions);
        }
        let Some((_, until)) = plan.spin_ns else {
            return Ok(true);
        };
        self.anticipated.spins += 1;
        Ok(self
            .poll_until(frames, decisions, until, false)?
            .unwrap_or(true))
    }

    /// The lead up to `until_ns`, the start of the work: by napping ([`LeadBy::Nap`]), or by
    /// warming ([`LeadBy::Warm`]): decisions on the copy of the last frame, results discarded,
    /// while the next one (expected to take as long as the last inference) would end before
    /// `until_ns`; a frame that arrives meanwhile is served after the decision under way. Returns
    /// what [`Daemon::serve_pending`] returned then, else `None` (the caller polls the rest of the
    /// lead; all of it by [`LeadBy::Poll`]).
    fn lead(
        &mut self,
        frames: &Receiver<SensorFrame>,
        decisions: &Sender<Decision>,
        until_ns: u64,
    ) -> Result<Option<bool>, DaemonError> {
        let kept = self.last_frame.as_ref().and_then(LastFrame::get).is_some();
        let levers = self.config.anticipation;
        // Without a lead the plan is entered early only by the WaitSet's rounding: nothing to do.
        if levers.lead_us == 0 {
            return Ok(None);
        }
        match levers.lead_by {
            LeadBy::Warm if kept => {}
            LeadBy::Warm | LeadBy::Poll => return Ok(None),
            // A nap may end late: the naps stop two before the work, the caller polls the rest.
            LeadBy::Nap => {
                let naps_end_ns = until_ns.saturating_sub(2 * NAP.as_nanos() as u64);
                return self.poll_until(frames, decisions, naps_end_ns, true);
            }
        }
        let deadline_ns = until_ns.saturating_sub(self.last_inference_ns);
        let arrived = self.frame_before(frames, deadline_ns, |d| {
            if let Some(frame) = d.last_frame.as_ref().and_then(LastFrame::get) {
                let _ = d.policy.decide(frame);
                d.anticipated.lead_decisions += 1;
            }
        })?;
        if !arrived {
            return Ok(None);
        }
        self.anticipated.caught_warming += 1;
        self.serve_pending(frames, decisions).map(Some)
    }

    /// Polls the frame channel until `deadline_ns`, spinning between polls or, with `nap`, sleeping
    /// [`NAP`] (the lead by napping, [`LeadBy::Nap`]): serves a frame that arrives and returns what
    /// [`Daemon::serve_pending`] returned, or `None` when none came.
    fn poll_until(
        &mut self,
        frames: &Receiver<SensorFrame>,
        decisions: &Sender<Decision>,
        deadline_ns: u64,
        nap: bool,
    ) -> Result<Option<bool>, DaemonError> {
        let pause = |_: &mut Self| {
            if nap {
                std::thread::sleep(NAP);
            } else {
                core::hint::spin_loop();
            }
        };
        if !self.frame_before(frames, deadline_ns, pause)? {
            return Ok(None);
        }
        self.anticipated.caught_spinning += 1;
        self.serve_pending(frames, decisions).map(Some)
    }

    /// Until `deadline_ns` or a shutdown request (which the next WaitSet wait sees): checks the
    /// frame channel and, while nothing has come, runs `between` once (a spin hint, a decision).
    /// Returns whether a frame arrived.
    fn frame_before(
        &mut self,
        frames: &Receiver<SensorFrame>,
        deadline_ns: u64,
        mut between: impl FnMut(&mut Self),
    ) -> Result<bool, DaemonError> {
        let shutdown = self.config.shutdown.clone();
        while monotonic_ns() < deadline_ns {
            if shutdown.as_ref().is_some_and(|f| f.load(Ordering::Acquire)) {
                break;
            }
            if iox("has_samples", frames.subscriber.has_samples())? {
                return Ok(true);
            }
            between(self);
        }
        Ok(false)
    }

    /// Decides on the copy of the last frame as often as configured and discards the results (errors
    /// too: the same frame was decided on before, and the next real frame reports its own), but
    /// beyond the set minimum ([`Anticipation::warm`]) starts no decision that would end after
    /// `due_ns`, when the next frame is due (at the time the last decision took): a frame that
    /// arrives during a decision waits for it. Stops early,
    /// returning false, when the next frame arrives in between. Either way the decisions made time
    /// the next warming (only complete warmings used to, so a warming that ran long never
    /// corrected the estimate and the next ones ran into their frames too).
    fn warm(&mut self, frames: &Receiver<SensorFrame>, due_ns: u64) -> Result<bool, DaemonError> {
        let Some(frame) = self.last_frame.as_ref().and_then(LastFrame::get) else {
            return Ok(true);
        };
        let start = monotonic_ns();
        let levers = self.config.anticipation;
        let passes = levers.warm_passes(self.last_inference_ns);
        let (mut done, mut decision_ns, mut now) = (0, self.last_inference_ns, start);
        while done < passes && (done < levers.warm || now + decision_ns <= due_ns) {
            if iox("has_samples", frames.subscriber.has_samples())? {
                self.time_warming(now - start, done);
                return Ok(false);
            }
            let _ = self.policy.decide(frame);
            let end = monotonic_ns();
            (done, decision_ns, now) = (done + 1, end - now, end);
        }
        self.time_warming(now - start, done);
        self.warm_ended_ns = Some(now);
        self.anticipated.warms += 1;
        self.anticipated.warm_decisions += u64::from(done);
        Ok(true)
    }

    /// Keeps the time of a warming that took `took_ns` for `done` decisions (none: nothing to
    /// learn) for the next one's estimate.
    fn time_warming(&mut self, took_ns: u64, done: u32) {
        if done > 0 {
            self.last_warming = Some((took_ns, done));
        }
    }

    /// Drains wake-ups, then serves the newest pending frame if any. Returns false once the frame limit
    /// is reached.
    fn serve_pending(
        &mut self,
        frames: &Receiver<SensorFrame>,
        decisions: &Sender<Decision>,
    ) -> Result<bool, DaemonError> {
        frames.drain_wakeups()?;
        let mut newest = None;
        while let Some(sample) = iox("receive", frames.subscriber.receive())? {
            let receive_ns = monotonic_ns();
            self.counters.observe(sample.payload(), self.config.log);
            if newest.replace((sample, receive_ns)).is_some() {
                self.counters.add_skipped(1);
            }
        }
        let Some((sample, receive_ns)) = newest else {
            return Ok(true);
        };
        if let Some(end) = self.warm_ended_ns.take() {
            self.counters
                .warm_to_frame
                .record(receive_ns.saturating_sub(end));
        }
        let decision = self.decide(sample.payload(), receive_ns);
        let sent = iox("loan", decisions.publisher.loan_uninit())?;
        let mut decision = decision;
        decision.decide_ns = monotonic_ns();
        iox("send", sent.write_payload(decision).send())?;
        decisions.notify()?;
        // After the decision is out, so the copy for warming adds nothing to its latency.
        if decision.status == DecisionStatus::Ok.code() {
            if let Some(last) = &mut self.last_frame {
                last.keep(sample.payload());
            }
            self.last_inference_ns = decision.inference_ns;
        }
        drop(sample);
        self.clock.arrived(receive_ns);
        let levers = self.config.anticipation;
        let warming_ns = levers.warming_estimate_ns(self.last_inference_ns, self.last_warming);
        self.plan = Plan::next(levers, &self.clock, warming_ns);
        self.record(&decision);
        Ok(self
            .config
            .max_frames
            .is_none_or(|max| self.counters.processed < max))
    }

    /// Validates and decides on one frame; never fails (a bad frame or engine error is a decision).
    fn decide(&mut self, frame: &SensorFrame, receive_ns: u64) -> Decision {
        let mut decision = Decision::for_frame(&frame.header, receive_ns);
        decision.skipped_before = core::mem::take(&mut self.counters.skipped_since_decision);
        if let Err(e) = validate_frame(frame, &self.policy.geometry()) {
            decision.status = DecisionStatus::Rejected.code();
            decision.reject_reason = e.reason_index() as u32;
            self.counters.rejected[e.reason_index()] += 1;
            if self.config.log {
                eprintln!(
                    "daemon: rejected frame {} of stream {:#x}: {e}",
                    frame.header.frame_id, frame.header.stream_id
                );
            }
            return decision;
        }
        let start = monotonic_ns();
        match self.policy.decide(frame) {
            Ok(out) => {
                decision.inference_ns = monotonic_ns().saturating_sub(start);
                decision.q = out.q;
                decision.action = out.action;
                decision.ops = out.ops;
            }
            Err(e) => {
                decision.status = DecisionStatus::EngineError.code();
                self.counters.engine_errors += 1;
                if self.config.log {
                    eprintln!(
                        "daemon: engine error on frame {}: {e}",
                        frame.header.frame_id
                    );
                }
            }
        }
        decision
    }

    /// Books a sent decision into the counters and histograms.
    fn record(&mut self, d: &Decision) {
        self.counters.processed += 1;
        self.counters.memory.on_frame(self.counters.processed);
        if d.status != DecisionStatus::Ok.code() {
            return;
        }
        let c = &mut self.counters;
        c.decisions += 1;
        c.sops += d.ops.synaptic_ops as u128;
        c.transport
            .record(d.receive_ns.saturating_sub(d.publish_ns));
        c.frame_to_decision
            .record(d.decide_ns.saturating_sub(d.capture_ns));
        c.inference.record(d.inference_ns);
    }
}

/// Sending a frame and waiting for the decision, shared with the integration tests.
#[cfg(test)]
#[path = "../tests/common/exchange.rs"]
mod test_exchange;

#[cfg(test)]
mod tests {
    use super::test_exchange as exchange;
    use super::*;
    use spikedrive_ipc::decision::DECISION_MAGIC;
    use spikedrive_ipc::frame::FRAME_MAGIC;

    /// A deterministic stand-in for the engine, for exercising the transport only.
    struct EchoPolicy;

    fn geometry() -> SensorGeometry {
        SensorGeometry {
            bev_width: 6,
            bev_height: 6,
            pseudo_width: 7,
            pseudo_height: 7,
            lidar_cells: 16,
            bev_scaling: 2.0,
            pseudo_cell: 0.5,
            lidar_range: 60.0,
        }
    }

    impl Policy for EchoPolicy {
        type Error = String;
        fn geometry(&self) -> SensorGeometry {
            geometry()
        }
        fn decide(&mut self, frame: &SensorFrame) -> Result<PolicyOutput, String> {
            if frame.bev()[0] == 255 {
                return Err("policy refuses white frames".into());
            }
            let action = (frame.header.frame_id % ACTIONS as u64) as u32;
            let mut q = [0.0; ACTIONS];
            q[action as usize] = 1.0;
            let ops = OpTotals {
                synaptic_ops: 10,
                ..OpTotals::default()
            };
            Ok(PolicyOutput { q, action, ops })
        }
    }

    /// Sends frame `id` (spoiled by `spoil`) and returns the daemon's answer.
    fn exchange(
        frames: &Sender<SensorFrame>,
        decisions: &Receiver<Decision>,
        id: u64,
        spoil: impl FnOnce(&mut SensorFrame),
    ) -> Decision {
        let mut frame = SensorFrame::boxed_zeroed();
        frame.start(geometry());
        frame.header.stream_id = 0xabc;
        frame.header.frame_id = id;
        spoil(&mut frame);
        exchange::exchange(frames, decisions, &frame)
    }

    #[test]
    fn daemon_answers_rejects_and_stops_at_the_frame_limit() {
        let last_cpu = *host::allowed_cpus().unwrap().last().unwrap();
        let names = ServiceNames::new(&format!("spikedrive-unit/{}", std::process::id())).unwrap();
        let config = DaemonConfig {
            names: names.clone(),
            node_name: "unit-daemon".into(),
            max_frames: Some(5),
            log: false,
            shutdown: None,
            realtime: None,
            anticipation: Anticipation::ON,
            cpu: Some(last_cpu),
        };
        let node = services::create_node("unit-publisher").unwrap();
        let decisions = services::decision_receiver(&node, &names).unwrap();
        let frames = services::frame_sender(&node, &names).unwrap();
        let daemon = std::thread::spawn(move || Daemon::new(EchoPolicy, config).run());
        while frames.subscribers() == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
        let d = exchange(&frames, &decisions, 0, |_| {});
        assert_eq!(
            (d.magic, d.decoded_status(), d.frame_id, d.action),
            (DECISION_MAGIC, Some(DecisionStatus::Ok), 0, 0)
        );
        let d = exchange(&frames, &decisions, 1, |f| f.header.magic = !FRAME_MAGIC);
        assert_eq!(
            (d.decoded_status(), d.reject_reason),
            (Some(DecisionStatus::Rejected), 0)
        );
        let d = exchange(&frames, &decisions, 2, |f| f.pseudo[3] = f32::NAN);
        assert_eq!(
            (d.decoded_status(), d.reject_reason),
            (Some(DecisionStatus::Rejected), 4)
        );
        let d = exchange(&frames, &decisions, 3, |f| f.bev[0] = 255);
        assert_eq!(d.decoded_status(), Some(DecisionStatus::EngineError));
        let d = exchange(&frames, &decisions, 7, |_| {});
        assert_eq!(
            (d.decoded_status(), d.action, d.skipped_before),
            (Some(DecisionStatus::Ok), 2, 3)
        );
        assert!(d.receive_ns >= d.publish_ns && d.decide_ns >= d.receive_ns);
        let summary = daemon.join().unwrap().unwrap();
        assert_eq!(summary.stopped_by, StopReason::FrameLimit);
        assert_eq!(
            (
                summary.frames,
                summary.decisions,
                summary.rejected,
                summary.engine_errors
            ),
            (5, 2, 2, 1)
        );
        assert_eq!(
            (summary.skipped, summary.streams, summary.sops_per_frame),
            (3, 1, 10.0)
        );
        assert_eq!(summary.rejected_by_reason[0], ("bad_magic", 1));
        assert_eq!(summary.transport_us.count, 2);
        assert!(summary.warm_up_us > 0.0 && summary.realtime.is_none());
        assert_eq!(
            (summary.pinned_cpu, summary.serving_cpu),
            (Some(last_cpu), Some(last_cpu))
        );
    }

    #[test]
    fn the_warm_up_frame_is_valid_and_sweeps_every_value() {
        let g = geometry();
        let frame = warm_up_frame(g);
        validate_frame(&frame, &g).unwrap();
        let large = SensorGeometry {
            bev_width: 16,
            bev_height: 16,
            ..g
        };
        let frame = warm_up_frame(large);
        let mut levels = [false; 256];
        for &p in frame.bev() {
            levels[p as usize] = true;
        }
        assert!(
            levels.iter().all(|&l| l),
            "every grey level occurs in 256 pixels"
        );
        assert!(frame.pseudo().iter().all(|v| (0.0..1.0).contains(v)));
    }

    #[test]
    fn a_policy_that_fails_on_the_warm_up_frames_stops_the_daemon_before_it_subscribes() {
        struct Broken;
        impl Policy for Broken {
            type Error = &'static str;
            fn geometry(&self) -> SensorGeometry {
                geometry()
            }
            fn decide(&mut self, _: &SensorFrame) -> Result<PolicyOutput, &'static str> {
                Err("broken")
            }
        }
        let names =
            ServiceNames::new(&format!("spikedrive-unit/broken-{}", std::process::id())).unwrap();
        let config = DaemonConfig {
            names,
            node_name: "unit-broken".into(),
            max_frames: None,
            log: false,
            shutdown: None,
            realtime: None,
            anticipation: Anticipation::ON,
            cpu: None,
        };
        let err = Daemon::new(Broken, config).run().unwrap_err();
        assert_eq!(
            err.to_string(),
            "the policy failed on a warm-up frame: broken"
        );
    }

    #[test]
    fn a_cpu_the_thread_may_not_use_stops_the_daemon_before_it_subscribes() {
        let names =
            ServiceNames::new(&format!("spikedrive-unit/pin-{}", std::process::id())).unwrap();
        let cpu = host::allowed_cpus().unwrap().last().unwrap() + 1;
        let config = DaemonConfig {
            names,
            node_name: "unit-pin".into(),
            max_frames: None,
            log: false,
            shutdown: None,
            realtime: None,
            anticipation: Anticipation::ON,
            cpu: Some(cpu),
        };
        let err = Daemon::new(EchoPolicy, config).run().unwrap_err();
        assert!(
            matches!(err, DaemonError::Pin(host::HostError::CpuNotAllowed { .. })),
            "{err:?}"
        );
        let message = err.to_string();
        assert!(
            message.starts_with(&format!(
                "cannot pin the serving thread: CPU {cpu} is not one"
            )),
            "{message}"
        );
    }

    #[test]
    fn first_frame_starts_a_stream_without_loss() {
        let mut t = StreamTracker::default();
        assert_eq!(t.observe(7, 40), (0, true));
        assert_eq!(t.streams, 1);
    }

    #[test]
    fn gaps_count_as_lost_and_repeats_do_not() {
        let mut t = StreamTracker::default();
        t.observe(1, 0);
        assert_eq!(t.observe(1, 1), (0, false));
        assert_eq!(t.observe(1, 5), (3, false));
        assert_eq!(t.observe(1, 5), (0, false));
        assert_eq!(
            t.observe(1, 2),
            (0, false),
            "an old id neither loses nor rewinds"
        );
        assert_eq!(t.observe(1, 6), (0, false));
    }

    #[test]
    fn unidentified_frames_fill_the_next_gap() {
        let mut t = StreamTracker::default();
        t.observe(1, 0);
        t.observe_unidentified();
        assert_eq!(t.observe(1, 2), (0, false));
        t.observe_unidentified();
        assert_eq!(t.observe(1, 6), (2, false));
    }

    #[test]
    fn a_new_stream_id_restarts_counting() {
        let mut t = StreamTracker::default();
        t.observe(1, 100);
        assert_eq!(t.observe(2, 0), (0, true));
        assert_eq!(t.observe(2, 1), (0, false));
        assert_eq!(t.streams, 2);
    }
}
