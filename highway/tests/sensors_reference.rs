//! The sensors against the real HighwayEnv (highway-env 1.12.1) on seed 0: the grayscale frames, LiDAR
//! scans and the three Kinematics variants recorded after reset and after each of the 10 steps, each
//! recomputed from the recorded vehicle states alone (so the dynamics play no part).

mod common;
mod sensors_common;

use serde_json::Value;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, KinematicsConfig, KinematicsObservation, LidarConfig,
    LidarSensor,
};
use spikedrive_highway::vehicle::Vehicle;

use common::load_json;
use sensors_common::{Npy, numbers, reference_road, seed0_scenes};

/// The 11 reference frames of a per-step `.npy` pair: reset file first, then the trajectory file.
fn frames(reset: &Npy, trajectory: &Npy, frame_len: usize) -> Vec<Vec<u8>> {
    let mut all = vec![reset.u8s().to_vec()];
    all.extend(trajectory.u8s().chunks_exact(frame_len).map(<[u8]>::to_vec));
    all
}

#[test]
fn grayscale_frames_are_pixel_exact() {
    let sensor = GrayscaleSensor::new(GrayscaleConfig::paper()).expect("paper preset");
    let reset = Npy::load("grayscale_seed0.npy");
    let trajectory = Npy::load("grayscale_seed0_traj.npy");
    assert_eq!(reset.shape, [1, 128, 128]);
    assert_eq!(trajectory.shape, [10, 128, 128]);
    let expected = frames(&reset, &trajectory, sensor.len());
    let mut out = vec![0u8; sensor.len()];
    for (step, (scene, want)) in seed0_scenes().iter().zip(&expected).enumerate() {
        sensor
            .render(&reference_road(), scene, &mut out)
            .expect("renders");
        let bad: Vec<(usize, usize, u8, u8)> = (0..sensor.len())
            .filter(|&i| out[i] != want[i])
            .map(|i| (i / 128, i % 128, out[i], want[i]))
            .collect();
        assert!(
            bad.is_empty(),
            "step {step}: {} pixels differ (x, y, ours, ref): {:?}",
            bad.len(),
            &bad[..bad.len().min(20)]
        );
    }
}

#[test]
fn lidar_scans_match_within_1e_5() {
    let sensor = LidarSensor::new(LidarConfig::paper()).expect("paper preset");
    let reset = Npy::load("lidar_seed0.npy");
    let trajectory = Npy::load("lidar_seed0_traj.npy");
    assert_eq!(reset.shape, [800, 2]);
    assert_eq!(trajectory.shape, [10, 800, 2]);
    let mut expected = vec![reset.f32s()];
    expected.extend(
        trajectory
            .f32s()
            .chunks_exact(sensor.len())
            .map(<[f32]>::to_vec),
    );
    let mut out = vec![0f32; sensor.len()];
    for (step, (scene, want)) in seed0_scenes().iter().zip(&expected).enumerate() {
        sensor.observe(scene, &mut out).expect("observes");
        let worst = out
            .iter()
            .zip(want)
            .map(|(a, b)| (a - b).abs())
            .enumerate()
            .fold((0, 0.0f32), |m, (i, d)| if d > m.1 { (i, d) } else { m });
        assert!(
            worst.1 <= 1e-5,
            "step {step}: value {} (ray {}) differs by {}: ours {} ref {}",
            worst.0,
            worst.0 / 2,
            worst.1,
            out[worst.0],
            want[worst.0]
        );
        let hits = want.chunks_exact(2).filter(|r| r[0] < 1.0).count();
        assert!(
            hits > 0,
            "step {step}: the reference scan should see traffic"
        );
    }
}

/// One Kinematics variant of `make_highway_reference.py` and the JSON key it was recorded under.
fn kinematics_variants() -> [(&'static str, KinematicsConfig); 3] {
    let heading = KinematicsConfig {
        absolute: true,
        ..KinematicsConfig::with_heading()
    };
    [
        (
            "obs_kin_abs_raw",
            KinematicsConfig {
                normalize: false,
                ..heading.clone()
            },
        ),
        ("obs_kin_abs_norm", heading),
        ("obs_default", KinematicsConfig::default()),
    ]
}

#[test]
fn kinematics_variants_match_the_recorded_observations() {
    let json = load_json("highway_v0_seed0.json");
    let records: Vec<&Value> = std::iter::once(&json["initial"])
        .chain(json["steps"].as_array().expect("steps"))
        .collect();
    let scenes: Vec<Vec<Vehicle>> = seed0_scenes();
    for (key, config) in kinematics_variants() {
        let obs = KinematicsObservation::new(config.clone()).expect("valid");
        let mut out = vec![0f32; obs.len()];
        for (step, (scene, record)) in scenes.iter().zip(&records).enumerate() {
            obs.observe(&reference_road(), scene, &mut out)
                .expect("observes");
            let want = numbers(&record[key]);
            assert_eq!(want.len(), out.len(), "{key} step {step}: table size");
            for (i, (&ours, &theirs)) in out.iter().zip(&want).enumerate() {
                let (row, feature) = (
                    i / config.features.len(),
                    config.features[i % config.features.len()],
                );
                assert!(
                    (f64::from(ours) - theirs).abs() <= 1e-6 * theirs.abs().max(1.0),
                    "{key} step {step} row {row} {feature:?}: ours {ours} ref {theirs}"
                );
            }
        }
    }
}
