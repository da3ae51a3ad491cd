//! Property tests of the sensors on random scenes, including far-away, reversing and spinning vehicles:
//! nothing panics, outputs stay in their documented domains, and the LiDAR agrees with the geometry.

use proptest::prelude::*;
use spikedrive_highway::road::Road;
use spikedrive_highway::sensors::{
    GrayscaleConfig, GrayscaleSensor, LidarConfig, LidarSensor, PseudoImageConfig,
    PseudoImageSensor,
};
use spikedrive_highway::vehicle::{Vehicle, VehicleKind};

/// Every grey the renderer may produce (the palette of docs/highway-v0.md §10.1).
const PALETTE: [u8; 9] = [100, 254, 60, 132, 171, 176, 222, 146, 179];

fn vehicle(kind: VehicleKind) -> impl Strategy<Value = Vehicle> {
    (
        prop_oneof![-1e6..1e6f64, 100.0..260.0f64],
        -20.0..30.0f64,
        prop_oneof![
            -1e3..1e3f64,
            -0.05..0.05f64,
            Just(std::f64::consts::FRAC_PI_2)
        ],
        -40.0..40.0f64,
        any::<bool>(),
    )
        .prop_map(move |(x, y, heading, speed, crashed)| Vehicle {
            kind,
            position: [x, y],
            heading,
            speed,
            crashed,
        })
}

/// An ego near x = 180 followed by up to 30 IDM vehicles, many of them in view.
fn scene() -> impl Strategy<Value = Vec<Vehicle>> {
    let ego = (150.0..200.0f64, -2.0..14.0f64, -0.5..0.5f64, 0.0..40.0f64).prop_map(
        |(x, y, heading, speed)| Vehicle {
            kind: VehicleKind::Ego,
            position: [x, y],
            heading,
            speed,
            crashed: false,
        },
    );
    (ego, prop::collection::vec(vehicle(VehicleKind::Idm), 0..30))
        .prop_map(|(ego, others)| std::iter::once(ego).chain(others).collect())
}

fn road() -> Road {
    Road {
        lanes_count: 4,
        speed_limit: 30.0,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn grayscale_uses_only_palette_greys(scene in scene(), scaling in 0.1..6.6f64, w in 1..90usize, h in 1..90usize) {
        let config = GrayscaleConfig { observation_shape: [w, h], scaling, centering_position: [0.5, 0.5], stack_size: 1 };
        let sensor = GrayscaleSensor::new(config).expect("valid");
        let mut out = vec![0u8; sensor.len()];
        sensor.render(&road(), &scene, &mut out).expect("renders");
        prop_assert!(out.iter().all(|g| PALETTE.contains(g)));
    }

    #[test]
    fn lidar_readings_stay_in_range_and_see_every_near_centre(scene in scene()) {
        let sensor = LidarSensor::new(LidarConfig { normalize: false, ..LidarConfig::paper() }).expect("valid");
        let mut out = vec![0f32; sensor.len()];
        sensor.observe(&scene, &mut out).expect("observes");
        prop_assert!(out.chunks_exact(2).all(|r| r[0] <= 60.0 && r[0].is_finite() && r[1].is_finite()));
        let ego = scene[0].position;
        for v in &scene[1..] {
            let (dx, dy) = (v.position[0] - ego[0], v.position[1] - ego[1]);
            let d = dx.hypot(dy);
            if d <= 60.0 {
                // The centre ray holds the centre distance − 1 m or something nearer.
                let angle = dy.atan2(dx) + std::f64::consts::PI / 800.0;
                let ray = ((angle / (2.0 * std::f64::consts::PI / 800.0)).floor() as i64).rem_euclid(800) as usize;
                prop_assert!(f64::from(out[2 * ray]) <= d - 1.0 + 1e-4, "ray {ray}: {} vs {}", out[2 * ray], d - 1.0);
            }
        }
    }

    #[test]
    fn pseudo_image_values_stay_in_unit_interval(scene in scene()) {
        let lidar = LidarSensor::new(LidarConfig::paper()).expect("valid");
        let pseudo = PseudoImageSensor::new(PseudoImageConfig::paper(), LidarConfig::paper()).expect("valid");
        let mut scan = vec![0f32; lidar.len()];
        lidar.observe(&scene, &mut scan).expect("observes");
        let mut out = vec![0f32; pseudo.len()];
        pseudo.render(&scan, &scene[0], &mut out).expect("renders");
        prop_assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
        // A hit nearer than 37 m lies inside the ±37.5 m grid, so its cell holds at least 0.1.
        let hits = scan.chunks_exact(2).any(|r| r[0] < 1.0 && r[0] * 60.0 < 37.0);
        if hits {
            prop_assert!(out.iter().any(|&v| v >= 0.1));
        }
    }

    #[test]
    fn pseudo_image_accepts_any_finite_scan(values in prop::collection::vec(-1e30..1e30f32, 32)) {
        let lidar = LidarConfig { cells: 16, ..LidarConfig::default() };
        let pseudo = PseudoImageSensor::new(PseudoImageConfig { size: [20, 12], cell_size: 0.7 }, lidar).expect("valid");
        let ego = Vehicle { kind: VehicleKind::Ego, position: [0.0, 0.0], heading: 0.3, speed: 12.0, crashed: false };
        let mut out = vec![0f32; pseudo.len()];
        pseudo.render(&values, &ego, &mut out).expect("renders");
        prop_assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}

#[test]
fn bev_and_pseudo_image_share_their_axes() {
    // One car 12 m ahead and 4 m to the right (+y, the next lane): both pictures put it at larger
    // first-axis (x) and second-axis (y) indices than the ego.
    let ego = Vehicle {
        kind: VehicleKind::Ego,
        position: [200.0, 4.0],
        heading: 0.0,
        speed: 0.0,
        crashed: false,
    };
    let car = Vehicle {
        kind: VehicleKind::Idm,
        position: [212.0, 8.0],
        heading: 0.0,
        speed: 20.0,
        crashed: false,
    };
    let scene = [ego, car];
    let gray = GrayscaleSensor::new(GrayscaleConfig::paper()).expect("valid");
    let mut bev = vec![0u8; gray.len()];
    gray.render(&road(), &scene, &mut bev).expect("renders");
    let car_pixels: Vec<(usize, usize)> = (0..bev.len())
        .filter(|&i| bev[i] == 176)
        .map(|i| (i / 128, i % 128))
        .collect();
    assert!(!car_pixels.is_empty());
    // pix(212 - 168) = 88 is the centre column; the body spans 83..=92 and rows 71..=74.
    assert!(
        car_pixels
            .iter()
            .all(|&(x, y)| (83..=92).contains(&x) && (71..=74).contains(&y)),
        "{car_pixels:?}"
    );

    let lidar = LidarSensor::new(LidarConfig::paper()).expect("valid");
    let pseudo =
        PseudoImageSensor::new(PseudoImageConfig::paper(), LidarConfig::paper()).expect("valid");
    let mut scan = vec![0f32; lidar.len()];
    lidar.observe(&scene, &mut scan).expect("observes");
    let mut grid = vec![0f32; pseudo.len()];
    pseudo.render(&scan, &scene[0], &mut grid).expect("renders");
    let lit: Vec<(usize, usize)> = (0..grid.len())
        .filter(|&i| grid[i] > 0.0)
        .map(|i| (i / 150, i % 150))
        .collect();
    assert!(!lit.is_empty());
    // The car's rear face is at x = +9.5 m, its left side at y = +3 m: with cells of 0.5 m that is row
    // 75 + 19 and column 75 + 6, give or take the cell a hit exactly on a face rounds into; shadows
    // only lie further out.
    assert!(
        lit.iter().all(|&(i, j)| i >= 93 && j >= 80),
        "{:?}",
        &lit[..lit.len().min(10)]
    );
}
