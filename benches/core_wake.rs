//! How fast a core runs right after it idled: a register-only chain of dependent multiply-adds
//! (no memory traffic, so caches play no part) timed back to back, after the thread slept 100 ms,
//! after it napped for 100 ms in steps of 50 µs to 1 ms (`spikedrive_daemon::anticipate::NAP`),
//! and after 40 or 100 ms of busy waiting. What differs between them is the core's own state
//! after idling (its clock, or, in a virtual machine, whether the host kept the vCPU on its
//! core), which is what the daemon's lead by napping acts on (docs/bench/README.md, "Cold
//! frames"). Each setting runs 20 chains per round, rounds alternate the settings; prints each
//! setting's median over the rounds of its chains' median, the range over the rounds, and its
//! ratio to the back-to-back chain.
//!
//! Runs on one thread at SCHED_FIFO 50 where granted (as the daemon's serving thread does); pin it
//! to a core: `taskset -c 1 cargo bench --bench core_wake [-- --rounds N]` (default 8). Not part
//! of CI.

#[path = "common/bench.rs"]
mod bench;

use std::hint::black_box;
use std::time::{Duration, Instant};

/// Dependent multiply-adds per chain: ~0.1 ms on a 2-3 GHz core.
const CHAIN: u64 = 200_000;
/// Chains per setting and round.
const REPS: usize = 20;
/// How long a setting idles (or works) before each chain.
const IDLE: Duration = Duration::from_millis(100);

/// What the thread does for [`IDLE`] before a timed chain.
#[derive(Clone, Copy)]
enum Before {
    Nothing,
    Sleep,
    Nap(Duration),
    /// Sleeps for the rest of [`IDLE`], then waits busily this long.
    Busy(Duration),
}

impl Before {
    fn label(self) -> String {
        match self {
            Before::Nothing => "back to back".into(),
            Before::Sleep => "after 100 ms asleep".into(),
            Before::Nap(d) => format!("after 100 ms napping {} us", d.as_micros()),
            Before::Busy(d) if d == IDLE => "after 100 ms busy".into(),
            Before::Busy(d) => format!(
                "after {} ms asleep + {} ms busy",
                (IDLE - d).as_millis(),
                d.as_millis()
            ),
        }
    }

    fn run(self) {
        let start = Instant::now();
        match self {
            Before::Nothing => {}
            Before::Sleep => std::thread::sleep(IDLE),
            Before::Nap(step) => {
                while start.elapsed() < IDLE {
                    std::thread::sleep(step);
                }
            }
            Before::Busy(busy) => {
                std::thread::sleep(IDLE - busy);
                let until = Instant::now() + busy;
                while Instant::now() < until {
                    std::hint::spin_loop();
                }
            }
        }
    }
}

/// The time of one chain of [`CHAIN`] dependent multiply-adds.
fn chain() -> Duration {
    let start = Instant::now();
    let mut x = black_box(1u64);
    for _ in 0..CHAIN {
        x = x.wrapping_mul(3).wrapping_add(1);
        // SAFETY: an empty instruction block that reads and writes `x` in a register and touches
        // nothing else; it only keeps the compiler from folding the chain.
        unsafe { std::arch::asm!("/* {0} */", inout(reg) x, options(nomem, nostack)) };
    }
    black_box(x);
    start.elapsed()
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// What a core does after idling: a register-only chain timed after each way of spending the time
/// before it.
#[derive(clap::Parser)]
#[command(
    after_help = "Not part of CI. Pin it to a core: taskset -c 1 cargo bench --bench core_wake"
)]
struct Args {
    /// Rounds; each runs every setting's chains once.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..))]
    rounds: u64,
    #[command(flatten)]
    cargo: bench::CargoBench,
}

fn main() {
    let rounds = <Args as clap::Parser>::parse().rounds;
    let fifo = spikedrive_ipc::host::enter_realtime("core_wake", 50).fifo;
    let settings = [
        Before::Nothing,
        Before::Sleep,
        Before::Nap(Duration::from_micros(50)),
        Before::Nap(Duration::from_micros(200)),
        Before::Nap(Duration::from_micros(500)),
        Before::Nap(Duration::from_millis(1)),
        Before::Busy(Duration::from_millis(40)),
        Before::Busy(IDLE),
    ];
    let mut per_round = vec![vec![]; settings.len()];
    for _ in 0..rounds {
        for (s, times) in settings.iter().zip(&mut per_round) {
            let chains = (0..REPS)
                .map(|_| {
                    s.run();
                    chain()
                })
                .collect();
            times.push(median(chains));
        }
    }
    println!(
        "core wake-up: {CHAIN} dependent multiply-adds per chain, {REPS} chains per setting and round, {rounds} rounds; host {}; SCHED_FIFO {}",
        bench::host(),
        if fifo { "granted" } else { "refused" }
    );
    let hot = median(per_round[0].clone());
    for (s, times) in settings.iter().zip(per_round) {
        let (lo, hi) = (*times.iter().min().unwrap(), *times.iter().max().unwrap());
        let m = median(times);
        println!(
            "  {:<34} {:>6.3}x  median {:>7.1} us [{:.1}-{:.1}]",
            s.label(),
            m.as_secs_f64() / hot.as_secs_f64(),
            m.as_secs_f64() * 1e6,
            lo.as_secs_f64() * 1e6,
            hi.as_secs_f64() * 1e6
        );
    }
}
