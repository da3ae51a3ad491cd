//! Helpers of the sensor integration tests: a minimal `.npy` reader and scenes built from the
//! vehicle states recorded in the reference JSON files (independent of the dynamics). Test crates
//! using it declare `mod common;` (the shared data-file helpers) next to `mod sensors_common;`.
#![allow(dead_code, reason = "each test crate uses a subset of these helpers")]

use serde_json::Value;
use spikedrive_highway::road::Road;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, KinematicsConfig, KinematicsObservation, LidarConfig,
    LidarSensor, PseudoImageConfig, PseudoImageSensor,
};
use spikedrive_highway::vehicle::{Vehicle, VehicleKind};

use crate::common::{data_path, load_json};

/// A C-order `.npy` array: its shape and raw little-endian payload.
pub(crate) struct Npy {
    pub(crate) shape: Vec<usize>,
    pub(crate) descr: String,
    pub(crate) data: Vec<u8>,
}

impl Npy {
    /// Reads a version 1/2 `.npy` file from `highway/tests/data/` (C order only).
    pub(crate) fn load(name: &str) -> Npy {
        let path = data_path(name);
        let bytes =
            std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        assert_eq!(&bytes[..6], b"\x93NUMPY", "{name}: not an npy file");
        let (header_len, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
            _ => (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            ),
        };
        let header = std::str::from_utf8(&bytes[start..start + header_len]).expect("ascii header");
        assert!(
            header.contains("'fortran_order': False"),
            "{name}: Fortran order unsupported"
        );
        let descr = between(header, "'descr': '", "'").to_string();
        let shape = between(header, "'shape': (", ")")
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().expect("shape entry"))
            .collect();
        Npy {
            shape,
            descr,
            data: bytes[start + header_len..].to_vec(),
        }
    }

    /// The payload as bytes (`|u1`).
    pub(crate) fn u8s(&self) -> &[u8] {
        assert_eq!(self.descr, "|u1");
        &self.data
    }

    /// The payload as float32 (`<f4`).
    pub(crate) fn f32s(&self) -> Vec<f32> {
        assert_eq!(self.descr, "<f4");
        self.data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }
}

fn between<'a>(text: &'a str, open: &str, close: &str) -> &'a str {
    let from = text
        .find(open)
        .unwrap_or_else(|| panic!("{open} missing in {text}"))
        + open.len();
    let len = text[from..]
        .find(close)
        .unwrap_or_else(|| panic!("{close} missing in {text}"));
    &text[from..from + len]
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

/// The scene (`road.vehicles` order, ego first) of a JSON list of vehicle states as written by
/// `make_highway_reference.py` (`cls`, `x`, `y`, `heading`, `speed`, `crashed`).
pub(crate) fn scene(vehicles: &Value) -> Vec<Vehicle> {
    let list = vehicles.as_array().expect("a vehicle list");
    list.iter()
        .enumerate()
        .map(|(i, v)| {
            assert_eq!(
                v["index"].as_u64(),
                Some(i as u64),
                "vehicles out of road order"
            );
            let kind = match v["cls"].as_str() {
                Some("MDPVehicle") => VehicleKind::Ego,
                Some("IDMVehicle") => VehicleKind::Idm,
                other => panic!("unexpected vehicle class {other:?}"),
            };
            Vehicle {
                kind,
                position: [num(v, "x"), num(v, "y")],
                heading: num(v, "heading"),
                speed: num(v, "speed"),
                crashed: v["crashed"].as_bool().expect("crashed flag"),
            }
        })
        .collect()
}

/// The reset scene and the scene after each of the 10 steps of `highway_v0_seed0.json`.
pub(crate) fn seed0_scenes() -> Vec<Vec<Vehicle>> {
    let json = load_json("highway_v0_seed0.json");
    let steps = json["steps"].as_array().expect("steps");
    std::iter::once(scene(&json["initial"]["vehicles"]))
        .chain(steps.iter().map(|s| scene(&s["all_vehicles"])))
        .collect()
}

/// The road of the reference scenes (highway-v0 defaults: 4 lanes, 30 m/s limit).
pub(crate) fn reference_road() -> Road {
    Road {
        lanes_count: 4,
        speed_limit: 30.0,
    }
}

/// A reference table (rows of numbers) flattened row-major.
pub(crate) fn numbers(table: &Value) -> Vec<f64> {
    table
        .as_array()
        .expect("rows")
        .iter()
        .flat_map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|v| v.as_f64().expect("number"))
        })
        .collect()
}

/// The paper preset's sensors with an output buffer each (the IMU is stateless: `ImuSensor`).
pub(crate) struct PaperSensors {
    pub(crate) gray: GrayscaleSensor,
    pub(crate) lidar: LidarSensor,
    pub(crate) pseudo: PseudoImageSensor,
    pub(crate) kin: KinematicsObservation,
    pub(crate) g: Vec<u8>,
    pub(crate) l: Vec<f32>,
    pub(crate) p: Vec<f32>,
    pub(crate) k: Vec<f32>,
    pub(crate) imu: [f32; 2],
}

impl PaperSensors {
    /// The paper preset, with the grayscale view stacking `stack_size` frames.
    pub(crate) fn new(stack_size: usize) -> PaperSensors {
        let gray = GrayscaleSensor::new(GrayscaleConfig {
            stack_size,
            ..GrayscaleConfig::paper()
        })
        .expect("valid");
        let lidar = LidarSensor::new(LidarConfig::paper()).expect("valid");
        let pseudo = PseudoImageSensor::new(PseudoImageConfig::paper(), LidarConfig::paper())
            .expect("valid");
        let kin = KinematicsObservation::new(KinematicsConfig::with_heading()).expect("valid");
        PaperSensors {
            g: vec![0; gray.len()],
            l: vec![0.0; lidar.len()],
            p: vec![0.0; pseudo.len()],
            k: vec![0.0; kin.len()],
            imu: [0.0; 2],
            gray,
            lidar,
            pseudo,
            kin,
        }
    }
}
