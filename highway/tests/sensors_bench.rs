//! Micro-benchmark of the four sensors on the seed-0 reference scenes (51 vehicles). Not a test: run
//! `cargo test -p spikedrive-highway --test sensors_bench -- --ignored --nocapture` (the test profile
//! is optimised). The official simulator benchmark is `spikedrive sim --bench`.

mod common;
mod sensors_common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use spikedrive_highway::sensors::ImuSensor;
use spikedrive_highway::vehicle::Vehicle;

use sensors_common::{PaperSensors, reference_road, seed0_scenes};

/// Timed batches per sensor; each batch calls the sensor once per scene (11 scenes).
const BATCHES: usize = 2000;

/// Time per call of `f`: the fastest batch over all scenes, divided by the scene count. The minimum is
/// the least disturbed by other processes on a shared machine.
fn time(scenes: &[Vec<Vehicle>], mut f: impl FnMut(&[Vehicle])) -> Duration {
    let mut best = Duration::MAX;
    for _ in 0..BATCHES {
        let start = Instant::now();
        for scene in scenes {
            f(black_box(scene));
        }
        best = best.min(start.elapsed());
    }
    best / scenes.len() as u32
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn sensor_timings() {
    let road = reference_road();
    let scenes = seed0_scenes();
    let mut ps = PaperSensors::new(1);
    let t_gray = time(&scenes, |s| {
        ps.gray.render(&road, s, &mut ps.g).expect("renders")
    });
    let t_lidar = time(&scenes, |s| {
        ps.lidar.observe(s, &mut ps.l).expect("observes")
    });
    let t_pseudo = time(&scenes, |s| {
        ps.lidar.observe(s, &mut ps.l).expect("observes");
        ps.pseudo.render(&ps.l, &s[0], &mut ps.p).expect("renders")
    });
    let scans: Vec<Vec<f32>> = scenes
        .iter()
        .map(|s| {
            ps.lidar.observe(s, &mut ps.l).expect("observes");
            ps.l.clone()
        })
        .collect();
    let mut scan = scans.iter().cycle();
    let t_pseudo_only = time(&scenes, |s| {
        ps.pseudo
            .render(scan.next().expect("cycle"), &s[0], &mut ps.p)
            .expect("renders")
    });
    let t_kin = time(&scenes, |s| {
        ps.kin.observe(&road, s, &mut ps.k).expect("observes")
    });
    let t_imu = time(&scenes, |s| {
        ImuSensor.observe(s, &mut ps.imu).expect("observes")
    });
    println!("grayscale 128x128        {:>8.2?}", t_gray);
    println!("lidar 800 rays           {:>8.2?}", t_lidar);
    println!("lidar + pseudo 150x150   {:>8.2?}", t_pseudo);
    println!("pseudo 150x150 only      {:>8.2?}", t_pseudo_only);
    println!("kinematics 5x6           {:>8.2?}", t_kin);
    println!("imu                      {:>8.2?}", t_imu);
    println!(
        "all sensors              {:>8.2?}",
        t_gray + t_pseudo + t_kin + t_imu
    );
}
