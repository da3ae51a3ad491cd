//! The sensors' observe/render calls allocate nothing: every sensor of the paper preset runs over the
//! seed-0 reference scenes under a counting global allocator.

mod common;
mod sensors_common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use spikedrive_highway::road::Road;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, ImuSensor, KinematicsConfig, KinematicsObservation,
    LidarConfig, LidarSensor, PseudoImageConfig, PseudoImageSensor,
};

use sensors_common::seed0_scenes;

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
    let road = Road {
        lanes_count: 4,
        speed_limit: 30.0,
    };
    let scenes = seed0_scenes();
    let gray = GrayscaleSensor::new(GrayscaleConfig {
        stack_size: 4,
        ..GrayscaleConfig::paper()
    })
    .expect("valid");
    let lidar = LidarSensor::new(LidarConfig::paper()).expect("valid");
    let pseudo =
        PseudoImageSensor::new(PseudoImageConfig::paper(), LidarConfig::paper()).expect("valid");
    let kin = KinematicsObservation::new(KinematicsConfig::with_heading()).expect("valid");
    let (mut g, mut l, mut p, mut k, mut imu) = (
        vec![0u8; gray.len()],
        vec![0f32; lidar.len()],
        vec![0f32; pseudo.len()],
        vec![0f32; kin.len()],
        [0f32; 2],
    );
    // The counter does see allocations of this thread.
    let probe = allocations();
    drop(std::hint::black_box(vec![0u8; 16]));
    assert_eq!(allocations(), probe + 1);
    let before = allocations();
    for scene in &scenes {
        gray.render(&road, scene, &mut g).expect("renders");
        lidar.observe(scene, &mut l).expect("observes");
        pseudo.render(&l, &scene[0], &mut p).expect("renders");
        kin.observe(&road, scene, &mut k).expect("observes");
        ImuSensor.observe(scene, &mut imu).expect("observes");
    }
    assert_eq!(allocations() - before, 0);
}
