//! Criterion benchmark of the native highway-v0: one env step alone and one full multimodal step
//! (env step + the paper sensor suite). Prints the cost ratio of the two and the multimodal speed-up
//! over Python HighwayEnv's lockstep figure (1.72 steps/s, docs/highway-v0.md §11).

use std::hint::black_box;
use std::num::NonZeroU32;
use std::time::Instant;

use criterion::Criterion;
use spikedrive_highway::rng::Generator;
use spikedrive_highway::{Action, Env, HighwayConfig, SensorSuite};

/// Python lockstep grayscale + lidar + kinematics, median steps/s (docs/highway-v0.md §11).
const PYTHON_LOCKSTEP_STEPS_PER_S: f64 = 1.72;
/// Steps timed for the printed ratio (outside criterion's own sampling).
const RATIO_STEPS: usize = 1000;
const ACTIONS: NonZeroU32 = NonZeroU32::new(Action::ALL.len() as u32).unwrap();

/// A driving loop with seeded random actions that resets finished episodes on the next seed.
struct Drive {
    env: Env,
    actions: Generator,
    seed: u64,
}

impl Drive {
    fn new() -> Self {
        let mut env = Env::new(HighwayConfig::default()).expect("default config is valid");
        env.reset(Some(0));
        Self {
            env,
            actions: Generator::from_seed(0),
            seed: 0,
        }
    }

    fn step(&mut self) {
        let action = Action::ALL[self.actions.choice(ACTIONS) as usize];
        let out = self.env.step(action);
        if out.terminated || out.truncated {
            self.seed += 1;
            self.env.reset(Some(self.seed));
        }
    }
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("highway-v0");
    let mut drive = Drive::new();
    group.bench_function("step", |b| b.iter(|| drive.step()));
    let mut drive = Drive::new();
    let mut suite = SensorSuite::paper().expect("paper preset is valid");
    group.bench_function("step+sensors", |b| {
        b.iter(|| {
            drive.step();
            suite.observe(black_box(&drive.env)).expect("valid scene");
        })
    });
    group.finish();
}

/// Median seconds per step over RATIO_STEPS steps, with or without the sensors (the median, as in
/// the Python baseline, so that preemption on a busy machine does not skew the ratio).
fn seconds_per_step(with_sensors: bool) -> f64 {
    let mut drive = Drive::new();
    let mut suite = SensorSuite::paper().expect("paper preset is valid");
    let mut times: Vec<f64> = (0..RATIO_STEPS)
        .map(|_| {
            let start = Instant::now();
            drive.step();
            if with_sensors {
                suite.observe(black_box(&drive.env)).expect("valid scene");
            }
            start.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_unstable_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
    c.final_summary();
    let (step, full) = (seconds_per_step(false), seconds_per_step(true));
    println!(
        "highway-v0 ratio: step+sensors costs {:.2}x a step alone; {:.0} multimodal steps/s = {:.0}x Python lockstep ({PYTHON_LOCKSTEP_STEPS_PER_S} steps/s)",
        full / step,
        1.0 / full,
        1.0 / full / PYTHON_LOCKSTEP_STEPS_PER_S
    );
}
