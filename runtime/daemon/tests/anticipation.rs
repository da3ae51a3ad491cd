//! Warming and spinning change no decision: the shipped model's policy gives the same Q-values,
//! actions and op counts on a sequence of frames whether or not it decided on the previous frame
//! again in between (what warming does), and the real daemon over real iceoryx2 sends the same
//! decisions with its levers on (without a lead, with a lead of polling, napping or warming, with
//! warming by time, with its serving thread pinned to a CPU) as with them off.

mod common;

use std::time::Duration;

use common::exchange::exchange;

use spikedrive_daemon::anticipate::AnticipationCounts;
use spikedrive_daemon::anticipate::DEFAULT_WARM_PASSES;
use spikedrive_daemon::serve::Policy;
use spikedrive_daemon::{Anticipation, Daemon, DaemonConfig, EnginePolicy, LeadBy};
use spikedrive_ipc::decision::{Decision, DecisionStatus};
use spikedrive_ipc::frame::{SensorFrame, SensorGeometry};
use spikedrive_ipc::services::{self, ServiceNames};
use spikedrive_model::Model;

/// Frames per sequence.
const FRAMES: u64 = 16;
/// The drive's frame period: long enough that the daemon plans, warms and spins before each frame.
const PERIOD: Duration = Duration::from_millis(40);

fn shipped() -> Model {
    Model::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default"))
        .unwrap()
}

/// Frame `k`: sparse BEV and pseudo-image patterns that differ from frame to frame, so state left
/// over from the frame before would show.
fn frame(geometry: SensorGeometry, k: u64) -> Box<SensorFrame> {
    let mut f = SensorFrame::boxed_zeroed();
    f.start(geometry);
    f.header.stream_id = 0x5eed;
    f.header.frame_id = k;
    let k = k as usize;
    for (i, p) in f.bev[..geometry.bev_len()].iter_mut().enumerate() {
        if (i + 3 * k).is_multiple_of(5) {
            *p = ((i * 37 + k * 101) % 256) as u8;
        }
    }
    for (i, p) in f.pseudo[..geometry.pseudo_len()].iter_mut().enumerate() {
        if (i + k).is_multiple_of(4) {
            *p = ((i * 13 + k * 7) % 100) as f32 / 100.0;
        }
    }
    f
}

#[test]
fn deciding_on_the_last_frame_again_changes_no_later_decision() {
    let model = shipped();
    let mut cold = EnginePolicy::new(&model).unwrap();
    let mut warmed = EnginePolicy::new(&model).unwrap();
    let frames: Vec<_> = (0..FRAMES).map(|k| frame(cold.geometry(), k)).collect();
    let mut nonzero = false;
    for (k, f) in frames.iter().enumerate() {
        if k > 0 {
            for _ in 0..DEFAULT_WARM_PASSES {
                warmed.decide(&frames[k - 1]).unwrap();
            }
        }
        let (a, b) = (cold.decide(f).unwrap(), warmed.decide(f).unwrap());
        assert_eq!(a, b, "frame {k}: Q-values, action and op counts");
        nonzero |= a.ops.synaptic_ops > 0 && a.q.iter().any(|&q| q != a.q[0]);
    }
    assert!(nonzero, "the frames drive the network");
}

/// Serves [`FRAMES`] frames at [`PERIOD`] through a daemon with `levers`, its serving thread pinned
/// to `cpu` if given; returns its decisions and what its levers did.
fn drive(
    levers: Anticipation,
    cpu: Option<usize>,
    tag: &str,
) -> (Vec<Decision>, AnticipationCounts) {
    let model = shipped();
    let policy = EnginePolicy::new(&model).unwrap();
    let geometry = policy.geometry();
    let names = ServiceNames::new(&format!(
        "spikedrive-anticipation/{tag}-{}",
        std::process::id()
    ))
    .unwrap();
    let config = DaemonConfig {
        names: names.clone(),
        node_name: format!("anticipation-{tag}"),
        max_frames: Some(FRAMES),
        log: false,
        shutdown: None,
        realtime: None,
        anticipation: levers,
        cpu,
    };
    let node = services::create_node(&format!("anticipation-publisher-{tag}")).unwrap();
    let decisions = services::decision_receiver(&node, &names).unwrap();
    let frames = services::frame_sender(&node, &names).unwrap();
    let daemon = std::thread::spawn(move || Daemon::new(policy, config).run());
    while frames.subscribers() == 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut answers = vec![];
    for k in 0..FRAMES {
        let due = std::time::Instant::now() + PERIOD;
        let answer = exchange(&frames, &decisions, &frame(geometry, k));
        assert_eq!(answer.decoded_status(), Some(DecisionStatus::Ok));
        assert_eq!(answer.frame_id, k);
        answers.push(answer);
        std::thread::sleep(due.saturating_duration_since(std::time::Instant::now()));
    }
    let summary = daemon.join().unwrap().unwrap();
    assert_eq!(summary.anticipation, levers);
    assert_eq!(summary.pinned_cpu, cpu);
    if cpu.is_some() {
        assert_eq!(summary.serving_cpu, cpu, "a pinned thread stays on its CPU");
    }
    assert_eq!(
        summary.warm_to_frame_us.count, summary.anticipated.warms,
        "every complete warming is followed by one frame, whose wait is booked"
    );
    (answers, summary.anticipated)
}

#[test]
fn the_daemon_sends_the_same_decisions_with_and_without_warming_and_spinning() {
    let (off, off_counts) = drive(Anticipation::OFF, None, "off");
    let (on, on_counts) = drive(Anticipation::ON, None, "on");
    let lead = |lead_by| Anticipation {
        lead_us: 15_000,
        lead_by,
        ..Anticipation::ON
    };
    let (polled, polled_counts) = drive(lead(LeadBy::Poll), None, "lead-poll");
    let (napped, napped_counts) = drive(lead(LeadBy::Nap), None, "lead-nap");
    let (warmed, warmed_counts) = drive(lead(LeadBy::Warm), None, "lead-warm");
    let last_cpu = spikedrive_ipc::host::allowed_cpus().unwrap().pop();
    let (pinned, pinned_counts) = drive(Anticipation::ON, last_cpu, "pinned");
    // Warming planned by time: at least the set decisions per frame (how many more depends on
    // the build's speed: `Anticipation::warm_passes`' unit test counts them), and none outside
    // the warming without a lead (which an optimised build's fast policy used to show).
    let timed = Anticipation {
        warm_for_us: 4_000,
        ..Anticipation::ON
    };
    let (by_time, by_time_counts) = drive(timed, None, "warm-for");
    assert!(
        by_time_counts.warm_decisions >= 2 * by_time_counts.warms,
        "{by_time_counts:?}: at least the set decisions"
    );
    assert_eq!(off_counts.warms, 0);
    for (counts, what) in [
        (on_counts, "no lead"),
        (polled_counts, "polling lead"),
        (napped_counts, "napping lead"),
        (by_time_counts, "warming by time"),
        (pinned_counts, "pinned"),
    ] {
        assert!(
            counts.warms > 0,
            "{what}: the daemon warmed before some frame"
        );
        assert_eq!(counts.lead_decisions, 0, "{what}: no decisions in a lead");
    }
    assert!(warmed_counts.warms > 0, "the daemon warmed after its leads");
    assert!(
        warmed_counts.lead_decisions > 0,
        "the daemon decided during its leads"
    );
    let with_levers = [&on, &polled, &napped, &warmed, &by_time, &pinned];
    for (a, b) in with_levers
        .iter()
        .flat_map(|run| off.iter().zip(run.iter()))
    {
        assert_eq!(
            (a.q, a.action, a.ops),
            (b.q, b.action, b.ops),
            "frame {}",
            a.frame_id
        );
    }
}
