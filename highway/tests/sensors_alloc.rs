//! The sensors' observe/render calls allocate nothing: every sensor of the paper preset runs over the
//! seed-0 reference scenes under a counting global allocator.

mod common;
mod sensors_common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use spikedrive_highway::sensors::ImuSensor;

use sensors_common::{PaperSensors, reference_road, seed0_scenes};

/// Counts the allocations of each thread, so the test harness's own threads do not interfere.
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards every call unchanged to the system allocator; only a counter is added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // try_with: the counter may already be gone while a thread shuts down.
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` above, i.e. from the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn observing_allocates_nothing() {
    let road = reference_road();
    let scenes = seed0_scenes();
    let mut ps = PaperSensors::new(4);
    // The counter does see allocations of this thread.
    let probe = allocations();
    drop(std::hint::black_box(vec![0u8; 16]));
    assert_eq!(allocations(), probe + 1);
    let before = allocations();
    for scene in &scenes {
        ps.gray.render(&road, scene, &mut ps.g).expect("renders");
        ps.lidar.observe(scene, &mut ps.l).expect("observes");
        ps.pseudo
            .render(&ps.l, &scene[0], &mut ps.p)
            .expect("renders");
        ps.kin.observe(&road, scene, &mut ps.k).expect("observes");
        ImuSensor.observe(scene, &mut ps.imu).expect("observes");
    }
    assert_eq!(allocations() - before, 0);
}
