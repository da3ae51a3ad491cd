//! The sensors against the real HighwayEnv on stress scenes (`make_sensor_reference.py`): traffic placed
//! around the ego with quarter-turn, near-2° and random headings, crashed vehicles and reversing speeds,
//! observed with several grayscale geometries (paper preset, HighwayEnv's fallbacks at 5.5 px/m, a
//! non-square 1.75 px/m view and coarse views down to 0.1 px/m), three LiDAR configurations and two
//! Kinematics variants. Configurations
//! are read from the file's metadata through the sensors' serde configs.

mod common;
mod sensors_common;

use serde_json::Value;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, KinematicsConfig, KinematicsObservation, LidarConfig,
    LidarSensor,
};
use spikedrive_highway::vehicle::Vehicle;

use common::load_json;
use sensors_common::{Npy, numbers, reference_road, scene};

/// Grey of lane markings in our palette (docs/highway-v0.md §10.1) and the value this generator's
/// numpy build gave for the same white: `np.dot(rgb, weights)` rounds to 254.99999999999997 or 255.0
/// depending on the BLAS build, and the seed-0 reference (254) fixes ours.
const MARKING_GREY: u8 = 254;
const GENERATOR_MARKING_GREY: u8 = 255;

struct Scenes {
    meta: Value,
    scenes: Vec<Vec<Vehicle>>,
    records: Vec<Value>,
}

fn load() -> Scenes {
    let json = load_json("sensor_scenes.json");
    let records: Vec<Value> = json["scenes"].as_array().expect("scenes").clone();
    let scenes = records.iter().map(|r| scene(&r["vehicles"])).collect();
    Scenes {
        meta: json["meta"].clone(),
        scenes,
        records,
    }
}

/// A config section of the metadata without the keys our configs do not model.
fn config<T: serde::de::DeserializeOwned>(section: &Value, drop: &[&str]) -> T {
    let mut section = section.clone();
    for key in drop {
        section.as_object_mut().expect("object").remove(*key);
    }
    serde_json::from_value(section).expect("config deserialises")
}

#[test]
fn grayscale_stress_frames_are_pixel_exact() {
    let data = load();
    let mut checked = 0;
    for (name, section) in data.meta["gray"].as_object().expect("gray configs") {
        // The RGB weights are fixed at HighwayEnv's [0.299, 0.587, 0.114], which the file uses.
        let cfg: GrayscaleConfig = config(section, &["weights"]);
        let sensor = GrayscaleSensor::new(cfg).expect("valid config");
        let reference = Npy::load(&format!("sensor_scenes_gray_{name}.npy"));
        let frames = reference.u8s().chunks_exact(sensor.len());
        let mut out = vec![0u8; sensor.len()];
        for (i, (scene, want)) in data.scenes.iter().zip(frames).enumerate() {
            sensor
                .render(&reference_road(), scene, &mut out)
                .expect("renders");
            let h = sensor.config().observation_shape[1];
            let bad: Vec<(usize, usize, u8, u8)> = (0..out.len())
                .map(|p| {
                    (
                        p,
                        if want[p] == GENERATOR_MARKING_GREY {
                            MARKING_GREY
                        } else {
                            want[p]
                        },
                    )
                })
                .filter(|&(p, w)| out[p] != w)
                .map(|(p, w)| (p / h, p % h, out[p], w))
                .collect();
            assert!(
                bad.is_empty(),
                "{name} scene {i}: {} pixels differ (x, y, ours, ref): {:?}",
                bad.len(),
                &bad[..bad.len().min(20)]
            );
            checked += 1;
        }
    }
    let configs = data.meta["gray"].as_object().expect("gray configs").len();
    assert_eq!(checked, configs * data.scenes.len());
}

#[test]
fn lidar_stress_scans_match_within_1e_5() {
    let data = load();
    for (name, section) in data.meta["lidar"].as_object().expect("lidar configs") {
        let sensor = LidarSensor::new(config::<LidarConfig>(section, &[])).expect("valid config");
        let reference = Npy::load(&format!("sensor_scenes_lidar_{name}.npy")).f32s();
        let mut out = vec![0f32; sensor.len()];
        for (i, (scene, want)) in data
            .scenes
            .iter()
            .zip(reference.chunks_exact(sensor.len()))
            .enumerate()
        {
            sensor.observe(scene, &mut out).expect("observes");
            for (k, (a, b)) in out.iter().zip(want).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5,
                    "{name} scene {i} ray {} col {}: ours {a} ref {b}",
                    k / 2,
                    k % 2
                );
            }
        }
    }
}

#[test]
fn kinematics_stress_tables_match() {
    let data = load();
    for (name, section) in data.meta["kinematics"]
        .as_object()
        .expect("kinematics configs")
    {
        let obs = KinematicsObservation::new(config::<KinematicsConfig>(section, &[]))
            .expect("valid config");
        let mut out = vec![0f32; obs.len()];
        for (i, (scene, record)) in data.scenes.iter().zip(&data.records).enumerate() {
            obs.observe(&reference_road(), scene, &mut out)
                .expect("observes");
            let want = numbers(&record["kinematics"][name.as_str()]);
            assert_eq!(want.len(), out.len(), "{name} scene {i}: table size");
            for (k, (&a, &b)) in out.iter().zip(&want).enumerate() {
                assert!(
                    (f64::from(a) - b).abs() <= 1e-6 * b.abs().max(1.0),
                    "{name} scene {i} cell {k}: ours {a} ref {b}"
                );
            }
        }
    }
}
