//! What the deployment asks of the host OS, the way on-board software is run: a real-time scheduling
//! class for the time-critical thread (SCHED_FIFO, so builds, training runs or a desktop on the same
//! cores cannot delay a frame by a time slice), all memory locked in RAM (`mlockall`, so no page fault or
//! swap-in ever lands in a frame's critical path), the time-critical thread pinned to one CPU where
//! asked (`sched_setaffinity`), and the process's resident memory, sampled after
//! warm-up and at the end of a run to show that a long drive does not grow. Linux only, like iceoryx2's
//! `ipc` services it sits beside.

use serde::Serialize;

/// Why a real-time request was refused.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// The priority lies outside `sched_get_priority_min/max(SCHED_FIFO)` (1..=99 on Linux).
    #[error("SCHED_FIFO priority {priority} is outside this OS's range {min}..={max}")]
    PriorityRange {
        /// The SCHED_FIFO priority asked for.
        priority: i32,
        /// The lowest SCHED_FIFO priority this OS accepts.
        min: i32,
        /// The highest SCHED_FIFO priority this OS accepts.
        max: i32,
    },
    /// `pthread_setschedparam` refused SCHED_FIFO, usually for lack of privilege.
    #[error(
        "the OS refused SCHED_FIFO priority {priority}: {source}{}",
        privilege_hint(source, FIFO_HINT)
    )]
    Fifo {
        /// The SCHED_FIFO priority asked for.
        priority: i32,
        /// The OS error (EPERM when the caller lacks CAP_SYS_NICE or a high enough rtprio limit).
        source: std::io::Error,
    },
    /// A CPU was asked for that the calling thread may not run on (its affinity mask, set by
    /// `taskset`, a cpuset or the CPUs online, does not hold it).
    #[error("CPU {cpu} is not one this thread may run on (allowed: {allowed})")]
    CpuNotAllowed {
        /// The CPU asked for.
        cpu: usize,
        /// The CPUs allowed, as a list such as `0-3,6`.
        allowed: String,
    },
    /// `sched_getaffinity` or `sched_setaffinity` failed.
    #[error("the OS refused to {what} the thread's CPU affinity: {source}")]
    Affinity {
        /// `read` or `set`.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// `mlockall` refused to lock the process's memory, usually for lack of privilege.
    #[error(
        "the OS refused to lock the process's memory (mlockall): {source}{}",
        privilege_hint(source, LOCK_HINT)
    )]
    Lock {
        /// The OS error (EPERM without CAP_IPC_LOCK, ENOMEM when the memlock limit is too low).
        source: std::io::Error,
    },
}

/// What an unprivileged user needs for SCHED_FIFO.
const FIFO_HINT: &str =
    "run as root, grant CAP_SYS_NICE, or raise the rtprio limit (`ulimit -r`) to the priority";
/// What an unprivileged user needs for mlockall.
const LOCK_HINT: &str = "run as root, grant CAP_IPC_LOCK, or raise the memlock limit (`ulimit -l`) above the process size";

/// The remedy for a missing privilege (EPERM, or ENOMEM from a memlock limit), else nothing.
fn privilege_hint(e: &std::io::Error, hint: &'static str) -> String {
    match e.raw_os_error() {
        Some(libc::EPERM | libc::ENOMEM) => format!(" ({hint})"),
        _ => String::new(),
    }
}

/// Switches the calling thread (only it: other threads keep their class) to SCHED_FIFO at `priority`.
pub fn set_fifo(priority: i32) -> Result<(), HostError> {
    // SAFETY: plain queries of constants.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    if !(min..=max).contains(&priority) {
        return Err(HostError::PriorityRange { priority, min, max });
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread; `param` is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc != 0 {
        // pthread functions return the error number instead of setting errno.
        return Err(HostError::Fifo {
            priority,
            source: std::io::Error::from_raw_os_error(rc),
        });
    }
    Ok(())
}

/// Locks every page the process has mapped and will map (MCL_CURRENT | MCL_FUTURE) into RAM; locking
/// also faults the current pages in, so call it after the working set (model, buffers, shared-memory
/// segments) exists.
pub fn lock_memory() -> Result<(), HostError> {
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(HostError::Lock {
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// What a `--realtime` request got from the OS.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RealtimeOutcome {
    /// The SCHED_FIFO priority asked for.
    pub priority: i32,
    /// The calling thread runs SCHED_FIFO at `priority`.
    pub fifo: bool,
    /// The process's memory is locked in RAM.
    pub memory_locked: bool,
    /// Why each refused part was refused (empty when everything was granted).
    pub refused: Vec<String>,
}

/// Locks memory, then makes the calling thread SCHED_FIFO at `priority`. A refusal is reported, not
/// fatal: a warning naming `who` and the missing privilege goes to stderr, and the caller runs on at
/// normal priority.
pub fn enter_realtime(who: &str, priority: i32) -> RealtimeOutcome {
    let mut refused = Vec::new();
    let memory_locked = lock_memory()
        .map_err(|e| refused.push(e.to_string()))
        .is_ok();
    let fifo = set_fifo(priority)
        .map_err(|e| refused.push(e.to_string()))
        .is_ok();
    for reason in &refused {
        eprintln!("{who}: warning: real-time mode incomplete: {reason}");
    }
    RealtimeOutcome {
        priority,
        fifo,
        memory_locked,
        refused,
    }
}

/// The CPUs the calling thread may run on (its affinity mask), ascending.
pub fn allowed_cpus() -> Result<Vec<usize>, HostError> {
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; `set` is a writable cpu_set_t of the size passed.
    let rc = unsafe { libc::sched_getaffinity(0, core::mem::size_of_val(&set), &mut set) };
    if rc != 0 {
        return Err(HostError::Affinity {
            what: "read",
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: CPU_ISSET reads the set for indexes below CPU_SETSIZE.
    Ok((0..libc::CPU_SETSIZE as usize)
        .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
        .collect())
}

/// Restricts the calling thread to `cpus` (to undo [`pin_thread`], pass what [`allowed_cpus`]
/// returned before). The OS keeps only the CPUs online in the process's cpuset and refuses a set
/// that keeps none (EINVAL).
pub fn set_thread_cpus(cpus: &[usize]) -> Result<(), HostError> {
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    for &cpu in cpus {
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(HostError::CpuNotAllowed {
                cpu,
                allowed: cpu_list(&allowed_cpus()?),
            });
        }
        // SAFETY: `cpu` is below CPU_SETSIZE, checked above.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: pid 0 is the calling thread; `set` is a valid cpu_set_t of the size passed.
    if unsafe { libc::sched_setaffinity(0, core::mem::size_of_val(&set), &set) } != 0 {
        return Err(HostError::Affinity {
            what: "set",
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// Refuses a CPU outside the calling thread's affinity mask (which threads it starts inherit),
/// naming the CPUs allowed.
pub fn check_cpu(cpu: usize) -> Result<(), HostError> {
    let allowed = allowed_cpus()?;
    if allowed.contains(&cpu) {
        return Ok(());
    }
    Err(HostError::CpuNotAllowed {
        cpu,
        allowed: cpu_list(&allowed),
    })
}

/// Pins the calling thread (only it) to `cpu`, which must be in its affinity mask: the thread then
/// never migrates, so its caches and predictors stay on one core between frames (with the kernel's
/// `isolcpus=` or a cpuset, a core no other task uses).
pub fn pin_thread(cpu: usize) -> Result<(), HostError> {
    check_cpu(cpu)?;
    set_thread_cpus(&[cpu])
}

/// Runs `f` with the calling thread restricted to `cpus` ([`set_thread_cpus`]), then gives the
/// thread back the CPUs it had, whatever `f` returned: for work that must run on given CPUs (a
/// hot loop on a daemon's core) or start a thread there (a thread starts with its creator's CPUs).
pub fn with_thread_cpus<T>(cpus: &[usize], f: impl FnOnce() -> T) -> Result<T, HostError> {
    let before = allowed_cpus()?;
    set_thread_cpus(cpus)?;
    let out = f();
    set_thread_cpus(&before)?;
    Ok(out)
}

/// The CPU the calling thread runs on now (`sched_getcpu`), `None` where the OS cannot say.
pub fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu takes no arguments.
    usize::try_from(unsafe { libc::sched_getcpu() }).ok()
}

/// `cpus` (ascending) as a CPU list in the kernel's notation: `0-3,6`.
fn cpu_list(cpus: &[usize]) -> String {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for &cpu in cpus {
        match runs.last_mut() {
            Some((_, end)) if *end + 1 == cpu => *end = cpu,
            _ => runs.push((cpu, cpu)),
        }
    }
    let run = |&(a, b): &(usize, usize)| {
        if a == b {
            a.to_string()
        } else {
            format!("{a}-{b}")
        }
    };
    runs.iter().map(run).collect::<Vec<_>>().join(",")
}

/// Resident set size of this process [KiB] (VmRSS in /proc/self/status; locked and shared-memory pages
/// included), or `None` where /proc is not readable.
pub fn resident_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// What the kernel counted for the calling thread: page faults (a minor one maps a page already in RAM,
/// a major one reads it from disk) and involuntary context switches (the thread was runnable and had to
/// give up its CPU). While serving, the first two stay at zero with memory locked and the last one with
/// SCHED_FIFO; what is left of a latency tail then comes from outside the process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ThreadUsage {
    /// Page faults served without disk I/O (`ru_minflt`).
    pub minor_faults: u64,
    /// Page faults that had to read from disk or swap (`ru_majflt`).
    pub major_faults: u64,
    /// Times the scheduler took the CPU from the runnable thread (`ru_nivcsw`).
    pub involuntary_switches: u64,
    /// CPU time the thread ran, user and system [µs] (`ru_utime + ru_stime`).
    pub cpu_us: u64,
}

impl ThreadUsage {
    /// The counters of the calling thread since it started (zero where getrusage is unavailable).
    pub fn now() -> ThreadUsage {
        // SAFETY: an all-zero rusage is a valid value of the plain C struct.
        let mut usage: libc::rusage = unsafe { core::mem::zeroed() };
        // SAFETY: `usage` is a valid, writable rusage; RUSAGE_THREAD is Linux's calling-thread selector.
        if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) } != 0 {
            return ThreadUsage::default();
        }
        let count = |v: libc::c_long| u64::try_from(v).unwrap_or(0);
        let micros = |t: libc::timeval| {
            u64::try_from(t.tv_sec).unwrap_or(0) * 1_000_000 + u64::try_from(t.tv_usec).unwrap_or(0)
        };
        ThreadUsage {
            minor_faults: count(usage.ru_minflt),
            major_faults: count(usage.ru_majflt),
            involuntary_switches: count(usage.ru_nivcsw),
            cpu_us: micros(usage.ru_utime) + micros(usage.ru_stime),
        }
    }

    /// The counts between `earlier` and `self`.
    pub fn since(self, earlier: ThreadUsage) -> ThreadUsage {
        ThreadUsage {
            minor_faults: self.minor_faults.saturating_sub(earlier.minor_faults),
            major_faults: self.major_faults.saturating_sub(earlier.major_faults),
            involuntary_switches: self
                .involuntary_switches
                .saturating_sub(earlier.involuntary_switches),
            cpu_us: self.cpu_us.saturating_sub(earlier.cpu_us),
        }
    }
}

/// Frames after which a run's memory counts as warmed up, and the interval of the later samples: by
/// then every chunk of the shared-memory pools (frames: 18 chunks, decisions: fewer) has been used at
/// least once and every lazily built structure exists, so what comes later is growth per frame.
pub const MEMORY_WARMUP_FRAMES: u64 = 100;

/// Resident memory of one run, sampled while it serves (every [`MEMORY_WARMUP_FRAMES`] frames; not at
/// shutdown, when a departed peer's shared memory has already been unmapped).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct MemoryUse {
    /// RSS [KiB] once the warm-up frames were handled (`None` if the run was shorter or /proc is absent).
    pub after_warmup_kib: Option<u64>,
    /// The latest sample [KiB].
    pub last_kib: Option<u64>,
    /// The largest sample [KiB].
    pub peak_kib: Option<u64>,
}

impl MemoryUse {
    /// Call after each handled frame with the count so far; samples every [`MEMORY_WARMUP_FRAMES`].
    pub fn on_frame(&mut self, handled: u64) {
        if handled > 0 && handled.is_multiple_of(MEMORY_WARMUP_FRAMES) {
            self.record(resident_kib());
        }
    }

    fn record(&mut self, kib: Option<u64>) {
        let Some(kib) = kib else { return };
        self.after_warmup_kib.get_or_insert(kib);
        self.last_kib = Some(kib);
        self.peak_kib = Some(self.peak_kib.map_or(kib, |p| p.max(kib)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Held by the tests that lock the process's memory or count page faults: while `mlockall` with
    /// MCL_FUTURE is in force, new mappings are faulted in at once and a fault count reads zero.
    static PROCESS_MEMORY: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn a_pinned_thread_runs_on_its_cpu_and_can_be_released() {
        let thread = std::thread::spawn(|| {
            let allowed = allowed_cpus().unwrap();
            assert!(!allowed.is_empty());
            let cpu = *allowed.last().unwrap();
            pin_thread(cpu).unwrap();
            assert_eq!(allowed_cpus().unwrap(), vec![cpu]);
            let seen: Vec<Option<usize>> = (0..50)
                .map(|_| {
                    std::thread::yield_now();
                    current_cpu()
                })
                .collect();
            set_thread_cpus(&allowed).unwrap();
            (cpu, seen, allowed_cpus().unwrap(), allowed)
        });
        let (cpu, seen, after, before) = thread.join().unwrap();
        assert!(
            seen.iter().all(|&c| c == Some(cpu)),
            "{seen:?} pinned to {cpu}"
        );
        assert_eq!(after, before);
    }

    #[test]
    fn work_on_given_cpus_runs_there_and_the_thread_gets_its_cpus_back() {
        let thread = std::thread::spawn(|| {
            let before = allowed_cpus().unwrap();
            let cpu = *before.last().unwrap();
            let inside = with_thread_cpus(&[cpu], || (allowed_cpus().unwrap(), current_cpu()));
            (cpu, inside.unwrap(), allowed_cpus().unwrap(), before)
        });
        let (cpu, (mask, ran_on), after, before) = thread.join().unwrap();
        assert_eq!((mask, ran_on), (vec![cpu], Some(cpu)));
        assert_eq!(after, before);
    }

    #[test]
    fn a_cpu_outside_the_mask_is_refused_with_the_allowed_list() {
        let allowed = allowed_cpus().unwrap();
        for cpu in [
            *allowed.last().unwrap() + 1,
            libc::CPU_SETSIZE as usize,
            usize::MAX,
        ] {
            match pin_thread(cpu) {
                Err(e @ HostError::CpuNotAllowed { .. }) => {
                    assert!(e.to_string().contains(&cpu_list(&allowed)), "{e}")
                }
                other => panic!("CPU {cpu}: {other:?}"),
            }
        }
        // set_thread_cpus leaves the rest to the OS (which grants any online CPU of the cpuset,
        // past the mask or not): it refuses itself only CPUs no CPU set can name.
        for cpu in [libc::CPU_SETSIZE as usize, usize::MAX] {
            assert!(matches!(
                set_thread_cpus(&[cpu]),
                Err(HostError::CpuNotAllowed { .. })
            ));
        }
        assert_eq!(
            allowed_cpus().unwrap(),
            allowed,
            "a refusal changes nothing"
        );
    }

    #[test]
    fn cpu_lists_use_the_kernel_notation() {
        assert_eq!(cpu_list(&[]), "");
        assert_eq!(cpu_list(&[0]), "0");
        assert_eq!(cpu_list(&[0, 1, 2, 3, 6]), "0-3,6");
        assert_eq!(cpu_list(&[1, 3, 4, 5, 9, 10]), "1,3-5,9-10");
    }

    #[test]
    fn priorities_outside_the_fifo_range_are_refused_before_asking() {
        for priority in [0, -1, 100] {
            assert!(
                matches!(set_fifo(priority), Err(HostError::PriorityRange { .. })),
                "{priority}"
            );
        }
    }

    /// The calling thread's (policy, priority).
    fn own_schedule() -> (i32, i32) {
        let mut policy = 0;
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: valid out-pointers for the calling thread.
        let rc =
            unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
        assert_eq!(rc, 0);
        (policy, param.sched_priority)
    }

    #[test]
    fn fifo_is_granted_to_the_calling_thread_only_or_refused_with_the_remedy() {
        let before = own_schedule();
        let thread = std::thread::spawn(|| (set_fifo(1), own_schedule()));
        let (result, inside) = thread.join().unwrap();
        match result {
            Ok(()) => assert_eq!(inside, (libc::SCHED_FIFO, 1)),
            Err(e) => {
                assert!(matches!(e, HostError::Fifo { priority: 1, .. }), "{e}");
                assert_ne!(inside.0, libc::SCHED_FIFO);
            }
        }
        assert_eq!(
            own_schedule(),
            before,
            "the spawning thread keeps its class"
        );
    }

    /// VmLck of this process [KiB].
    fn locked_kib() -> u64 {
        let status = std::fs::read_to_string("/proc/self/status").unwrap();
        let line = status.lines().find(|l| l.starts_with("VmLck:")).unwrap();
        line.split_whitespace().nth(1).unwrap().parse().unwrap()
    }

    #[test]
    fn memory_is_locked_or_refused_with_the_remedy() {
        let _memory = PROCESS_MEMORY.lock().unwrap_or_else(|e| e.into_inner());
        match lock_memory() {
            Ok(()) => {
                assert!(locked_kib() > 0);
                // SAFETY: undoes the lock for the rest of the test process.
                assert_eq!(unsafe { libc::munlockall() }, 0);
            }
            Err(e) => assert!(matches!(e, HostError::Lock { .. }), "{e}"),
        }
    }

    #[test]
    fn refusals_name_the_missing_privilege() {
        let e = HostError::Lock {
            source: std::io::Error::from_raw_os_error(libc::EPERM),
        };
        assert!(e.to_string().contains("CAP_IPC_LOCK"), "{e}");
        let e = HostError::Fifo {
            priority: 50,
            source: std::io::Error::from_raw_os_error(libc::EINVAL),
        };
        assert!(!e.to_string().contains("CAP_SYS_NICE"), "{e}");
    }

    #[test]
    fn the_calling_threads_page_faults_are_counted() {
        let _memory = PROCESS_MEMORY.lock().unwrap_or_else(|e| e.into_inner());
        // A fresh anonymous mapping: each first write to one of its pages is a minor fault. (A
        // Vec could reuse pages the allocator already holds, faulted in by earlier tests.)
        let len = 64 * 4096;
        // SAFETY: a private anonymous mapping of `len` bytes, unmapped below; no other
        // references to it exist.
        let pages = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        assert_ne!(pages, libc::MAP_FAILED);
        let before = ThreadUsage::now();
        for page in (0..len).step_by(4096) {
            // SAFETY: `page` < `len`, inside the mapping.
            unsafe { pages.cast::<u8>().add(page).write_volatile(1) };
        }
        let delta = ThreadUsage::now().since(before);
        // SAFETY: the mapping made above, no longer used.
        unsafe { libc::munmap(pages, len) };
        assert!(delta.minor_faults > 0, "{delta:?}");
        assert_eq!(before.since(ThreadUsage::now()), ThreadUsage::default());
    }

    #[test]
    fn resident_memory_is_read_and_sampled_every_warm_up_interval() {
        assert!(resident_kib().is_some_and(|kib| kib > 0));
        let mut m = MemoryUse::default();
        m.on_frame(0);
        m.on_frame(MEMORY_WARMUP_FRAMES - 1);
        assert_eq!(m, MemoryUse::default());
        m.on_frame(MEMORY_WARMUP_FRAMES);
        let warm = m.after_warmup_kib.unwrap();
        assert_eq!((m.last_kib, m.peak_kib), (Some(warm), Some(warm)));
        m.record(Some(warm + 100));
        m.record(None);
        m.record(Some(warm + 40));
        assert_eq!(
            m,
            MemoryUse {
                after_warmup_kib: Some(warm),
                last_kib: Some(warm + 40),
                peak_kib: Some(warm + 100),
            }
        );
    }
}
