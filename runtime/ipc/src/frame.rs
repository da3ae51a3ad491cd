//! The zero-copy sensor frame: one `#[repr(C)]` value that the publisher renders straight into shared
//! memory and the daemon reads in place. Capacities are those of the paper preset; the header carries the
//! geometry actually used, and smaller presets fill a prefix of each array. [`validate_frame`] is the
//! daemon's gate: wrong magic, version, geometry or non-finite values are rejected with a typed reason.
//!
//! The layout is part of the wire contract (`tools/highway_bridge.py` mirrors it with ctypes; iceoryx2
//! checks only the type name, size and alignment), so the unit tests pin every offset.

use iceoryx2::prelude::ZeroCopySend;

/// `b"SPKFRAME"` read as a little-endian u64: the first eight bytes of every frame.
pub const FRAME_MAGIC: u64 = u64::from_le_bytes(*b"SPKFRAME");
/// Version of this layout; bump it whenever a field moves.
pub const FRAME_VERSION: u32 = 1;
/// BEV capacity in pixels: the paper preset's 128x128 grayscale view (docs/highway-v0.md §10.1).
pub const BEV_CAPACITY: usize = 128 * 128;
/// Pseudo-image capacity in cells: the paper preset's 150x150 grid of 0.5 m (docs/highway-v0.md §10.4).
pub const PSEUDO_CAPACITY: usize = 150 * 150;
/// LiDAR capacity in rays: the paper preset's 800 rays (`LidarObservation` with cells 800,
/// docs/highway-v0.md §10.2).
pub const LIDAR_CAPACITY: usize = 800;

/// The sensor geometry a frame was rendered with. A daemon accepts a frame only when this equals the
/// geometry of its model, field for field.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("spikedrive::SensorGeometry")]
pub struct SensorGeometry {
    /// BEV width in pixels: the first axis, along the road (x).
    pub bev_width: u32,
    /// BEV height in pixels: the second axis, across the lanes (y).
    pub bev_height: u32,
    /// Pseudo-image width in cells: the first axis, along the road (x).
    pub pseudo_width: u32,
    /// Pseudo-image height in cells: the second axis, across the lanes (y).
    pub pseudo_height: u32,
    /// Number of LiDAR rays.
    pub lidar_cells: u32,
    /// BEV scaling [px/m].
    pub bev_scaling: f32,
    /// Pseudo-image cell size [m].
    pub pseudo_cell: f32,
    /// LiDAR maximum range [m].
    pub lidar_range: f32,
}

impl SensorGeometry {
    /// Number of BEV pixels in use (`bev_width * bev_height`).
    pub fn bev_len(&self) -> usize {
        self.bev_width as usize * self.bev_height as usize
    }

    /// Number of pseudo-image cells in use.
    pub fn pseudo_len(&self) -> usize {
        self.pseudo_width as usize * self.pseudo_height as usize
    }

    /// Number of LiDAR rays in use.
    pub fn lidar_len(&self) -> usize {
        self.lidar_cells as usize
    }

    /// Checks that every array fits the frame's capacity and every scale is finite and positive.
    pub fn check_fits(&self) -> Result<(), FrameError> {
        let fits = self.bev_len() <= BEV_CAPACITY
            && self.pseudo_len() <= PSEUDO_CAPACITY
            && self.lidar_len() <= LIDAR_CAPACITY;
        let nonzero = self.bev_len() > 0 && self.pseudo_len() > 0 && self.lidar_len() > 0;
        let scales = [self.bev_scaling, self.pseudo_cell, self.lidar_range];
        if fits && nonzero && scales.iter().all(|s| s.is_finite() && *s > 0.0) {
            Ok(())
        } else {
            Err(FrameError::GeometryDoesNotFit(*self))
        }
    }
}

impl SensorGeometry {
    /// The frame geometry of a model's sensors (one channel each, sizes as the manifest states).
    pub fn of_model(
        sensors: &spikedrive_model::SensorGeometry,
    ) -> Result<SensorGeometry, ModelGeometryError> {
        for (sensor, channels) in [
            ("BEV", sensors.bev.channels),
            ("pseudo-image", sensors.pseudo.channels),
        ] {
            if channels != 1 {
                return Err(ModelGeometryError::Channels { sensor, channels });
            }
        }
        let dim = |v: usize| u32::try_from(v).map_err(|_| ModelGeometryError::TooLarge);
        let geometry = SensorGeometry {
            bev_width: dim(sensors.bev.size[0])?,
            bev_height: dim(sensors.bev.size[1])?,
            pseudo_width: dim(sensors.pseudo.size[0])?,
            pseudo_height: dim(sensors.pseudo.size[1])?,
            lidar_cells: dim(sensors.lidar.cells)?,
            bev_scaling: sensors.bev.scaling as f32,
            pseudo_cell: sensors.pseudo.cell as f32,
            lidar_range: sensors.lidar.range as f32,
        };
        geometry.check_fits()?;
        Ok(geometry)
    }
}

/// Why a model's sensor geometry cannot be carried by a frame.
#[derive(Debug, thiserror::Error)]
pub enum ModelGeometryError {
    /// Frames carry one channel per picture.
    #[error("the model's {sensor} has {channels} channels; frames carry exactly one")]
    Channels {
        /// `BEV` or `pseudo-image`.
        sensor: &'static str,
        /// The model's channel count.
        channels: usize,
    },
    /// A size exceeds the frame header's 32-bit fields.
    #[error("a sensor size does not fit in 32 bits")]
    TooLarge,
    /// The arrays exceed the frame's capacity or a scale is not positive.
    #[error("the model's sensor geometry does not fit a frame: {0}")]
    DoesNotFit(#[from] FrameError),
}

/// Everything about a frame except the sensor arrays.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("spikedrive::FrameHeader")]
pub struct FrameHeader {
    /// Always [`FRAME_MAGIC`].
    pub magic: u64,
    /// Always [`FRAME_VERSION`].
    pub version: u32,
    /// Episode index within this publisher's run (0-based).
    pub episode: u32,
    /// Identifies one publisher run; frame ids restart when it changes (a restarted publisher).
    pub stream_id: u64,
    /// Frame number within the stream, from 0, one per published frame.
    pub frame_id: u64,
    /// Simulation sub-steps since the episode's reset when this frame was rendered.
    pub sim_substep: u64,
    /// CLOCK_MONOTONIC [ns] when the sensors were sampled (rendering started).
    pub capture_ns: u64,
    /// CLOCK_MONOTONIC [ns] right before `send`; `receive - publish` is the transport latency.
    pub publish_ns: u64,
    /// The geometry the arrays were rendered with; it fixes how much of each array is in use.
    pub geometry: SensorGeometry,
}

/// The ego "IMU" and pose (docs/highway-v0.md §10.3), world frame.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("spikedrive::EgoKinematics")]
pub struct EgoKinematics {
    /// Position along the road [m] (the vehicle's centre).
    pub x: f32,
    /// Lateral position [m], growing towards the right-hand lanes; lane `i`'s centre is at 4·i.
    pub y: f32,
    /// Velocity along x [m/s]: speed · cos(heading).
    pub vx: f32,
    /// Velocity along y [m/s]: speed · sin(heading).
    pub vy: f32,
    /// Heading [rad], not wrapped.
    pub heading: f32,
    /// Speed [m/s].
    pub speed: f32,
}

/// One sensor frame as it lies in shared memory. All-zero bytes are a valid value (used to initialise a
/// loaned sample before rendering into it).
#[derive(ZeroCopySend)]
#[repr(C)]
#[type_name("spikedrive::SensorFrame")]
pub struct SensorFrame {
    /// Identity, timestamps and geometry of the frame; read it before the arrays.
    pub header: FrameHeader,
    /// The ego's pose and velocity when the sensors were sampled.
    pub kinematics: EgoKinematics,
    /// Grayscale BEV, u8 in HighwayEnv's [x, y] layout (index = x * height + y); prefix `bev_len()`.
    pub bev: [u8; BEV_CAPACITY],
    /// LiDAR pseudo-image in [0, 1], [x, y] layout; prefix `pseudo_len()`.
    pub pseudo: [f32; PSEUDO_CAPACITY],
    /// Raw LiDAR, per ray (distance, relative radial velocity) normalised by the range
    /// (docs/highway-v0.md §10.2);
    /// prefix `lidar_len()`.
    pub lidar: [[f32; 2]; LIDAR_CAPACITY],
}

impl core::fmt::Debug for SensorFrame {
    /// Prints the header and kinematics only; the arrays are too large to be useful in a log line.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SensorFrame")
            .field("header", &self.header)
            .field("kinematics", &self.kinematics)
            .finish_non_exhaustive()
    }
}

impl SensorFrame {
    /// The BEV pixels in use.
    pub fn bev(&self) -> &[u8] {
        &self.bev[..self.header.geometry.bev_len().min(BEV_CAPACITY)]
    }

    /// The pseudo-image cells in use.
    pub fn pseudo(&self) -> &[f32] {
        &self.pseudo[..self.header.geometry.pseudo_len().min(PSEUDO_CAPACITY)]
    }

    /// The LiDAR rays in use.
    pub fn lidar(&self) -> &[[f32; 2]] {
        &self.lidar[..self.header.geometry.lidar_len().min(LIDAR_CAPACITY)]
    }

    /// Zero-fills the frame in place (`this` may be uninitialised, e.g. a freshly loaned sample) and
    /// returns it initialised. All-zero is a valid `SensorFrame` because every field is an integer or
    /// float.
    pub fn zeroed_in_place(this: &mut core::mem::MaybeUninit<SensorFrame>) -> &mut SensorFrame {
        // SAFETY: every field of SensorFrame (recursively) is an integer, a float or an array of them,
        // for which the all-zero bit pattern is a valid value; write_bytes initialises every byte.
        unsafe {
            this.as_mut_ptr().write_bytes(0, 1);
            this.assume_init_mut()
        }
    }

    /// A heap-allocated all-zero frame (the frame is ~110 KB: too large for comfortable stack use).
    pub fn boxed_zeroed() -> Box<SensorFrame> {
        let mut frame = Box::<SensorFrame>::new_uninit();
        SensorFrame::zeroed_in_place(&mut frame);
        // SAFETY: zeroed_in_place initialised every byte with a valid value.
        unsafe { frame.assume_init() }
    }

    /// Sets magic, version and geometry; the caller fills the rest.
    pub fn start(&mut self, geometry: SensorGeometry) {
        self.header.magic = FRAME_MAGIC;
        self.header.version = FRAME_VERSION;
        self.header.geometry = geometry;
    }
}

/// Why a frame was rejected. Each variant is one counter in the daemon's summary.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The first eight bytes are not [`FRAME_MAGIC`] (the value found): not a spikedrive frame.
    #[error("bad magic {0:#018x} (expected {FRAME_MAGIC:#018x})")]
    BadMagic(u64),
    /// The header's layout version (the value found) is not [`FRAME_VERSION`].
    #[error("unsupported frame version {0} (expected {FRAME_VERSION})")]
    BadVersion(u32),
    /// The frame was rendered for sensors other than those the model was trained on.
    #[error("geometry {found:?} differs from the model's {expected:?}")]
    GeometryMismatch {
        /// The geometry in the frame's header.
        found: SensorGeometry,
        /// The geometry of the daemon's model.
        expected: SensorGeometry,
    },
    /// The header's geometry (the value found) needs more than the arrays' capacity, has an empty
    /// sensor, or a scale that is not finite and positive ([`SensorGeometry::check_fits`]).
    #[error("geometry {0:?} does not fit the frame's capacity or has a non-positive scale")]
    GeometryDoesNotFit(SensorGeometry),
    /// A float in use is NaN or infinite.
    #[error("non-finite value in {field} at index {index}")]
    NonFinite {
        /// The part holding it: `kinematics`, `lidar` or `pseudo`.
        field: &'static str,
        /// Its index in that part, flattened (kinematics in the order x, y, vx, vy, heading, speed;
        /// LiDAR as distance, velocity per ray).
        index: usize,
    },
    /// A pseudo-image cell lies outside [0, 1], the range the renderer produces.
    #[error("pseudo-image cell {index} = {value} lies outside [0, 1]")]
    PseudoOutOfRange {
        /// Index of the first such cell in the [x, y] layout.
        index: usize,
        /// Its value.
        value: f32,
    },
}

impl FrameError {
    /// Number of distinct rejection reasons ([`FrameError::reason_index`] is below this).
    pub const REASONS: usize = 6;

    /// Stable short names of the reasons, indexed by [`FrameError::reason_index`].
    pub const REASON_NAMES: [&'static str; Self::REASONS] = [
        "bad_magic",
        "bad_version",
        "geometry_mismatch",
        "geometry_does_not_fit",
        "non_finite",
        "pseudo_out_of_range",
    ];

    /// Index of this reason in [`FrameError::REASON_NAMES`].
    pub fn reason_index(&self) -> usize {
        match self {
            FrameError::BadMagic(_) => 0,
            FrameError::BadVersion(_) => 1,
            FrameError::GeometryMismatch { .. } => 2,
            FrameError::GeometryDoesNotFit(_) => 3,
            FrameError::NonFinite { .. } => 4,
            FrameError::PseudoOutOfRange { .. } => 5,
        }
    }
}

/// Accepts `frame` only if its magic, version and geometry are right (geometry equal to `expected`) and
/// every float in use is finite, with pseudo-image cells in [0, 1]. Checks are ordered so that a frame
/// from another program fails on the magic before anything else is read as meaningful.
pub fn validate_frame(frame: &SensorFrame, expected: &SensorGeometry) -> Result<(), FrameError> {
    let header = &frame.header;
    if header.magic != FRAME_MAGIC {
        return Err(FrameError::BadMagic(header.magic));
    }
    if header.version != FRAME_VERSION {
        return Err(FrameError::BadVersion(header.version));
    }
    header.geometry.check_fits()?;
    if header.geometry != *expected {
        return Err(FrameError::GeometryMismatch {
            found: header.geometry,
            expected: *expected,
        });
    }
    let k = &frame.kinematics;
    let kinematics = [k.x, k.y, k.vx, k.vy, k.heading, k.speed];
    check_finite("kinematics", &kinematics)?;
    check_finite("lidar", frame.lidar().as_flattened())?;
    check_finite("pseudo", frame.pseudo())?;
    match frame.pseudo().iter().position(|v| !(0.0..=1.0).contains(v)) {
        Some(index) => Err(FrameError::PseudoOutOfRange {
            index,
            value: frame.pseudo()[index],
        }),
        None => Ok(()),
    }
}

fn check_finite(field: &'static str, values: &[f32]) -> Result<(), FrameError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(FrameError::NonFinite { field, index }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multi_channel_sensors_are_refused() {
        let mut preset = spikedrive_model::Preset::by_name("tiny").unwrap();
        preset.sensors.bev.channels = 3;
        let err = SensorGeometry::of_model(&preset.sensors).unwrap_err();
        assert!(
            matches!(
                err,
                ModelGeometryError::Channels {
                    sensor: "BEV",
                    channels: 3
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn paper_geometry_fills_the_frame_exactly() {
        let g =
            SensorGeometry::of_model(&spikedrive_model::Preset::by_name("paper").unwrap().sensors)
                .unwrap();
        assert_eq!(
            (g.bev_len(), g.pseudo_len(), g.lidar_len()),
            (BEV_CAPACITY, PSEUDO_CAPACITY, LIDAR_CAPACITY)
        );
    }

    use core::mem::{align_of, offset_of, size_of};

    fn geometry() -> SensorGeometry {
        SensorGeometry {
            bev_width: 4,
            bev_height: 3,
            pseudo_width: 5,
            pseudo_height: 5,
            lidar_cells: 8,
            bev_scaling: 2.0,
            pseudo_cell: 0.5,
            lidar_range: 60.0,
        }
    }

    fn good_frame() -> Box<SensorFrame> {
        let mut frame = SensorFrame::boxed_zeroed();
        frame.start(geometry());
        frame
    }

    #[test]
    fn layout_is_pinned() {
        // The Python mirror in tools/highway_bridge.py relies on exactly these numbers.
        assert_eq!(size_of::<SensorGeometry>(), 32);
        assert_eq!(size_of::<FrameHeader>(), 88);
        assert_eq!(offset_of!(FrameHeader, geometry), 56);
        assert_eq!(size_of::<EgoKinematics>(), 24);
        assert_eq!(offset_of!(SensorFrame, kinematics), 88);
        assert_eq!(offset_of!(SensorFrame, bev), 112);
        assert_eq!(offset_of!(SensorFrame, pseudo), 112 + BEV_CAPACITY);
        assert_eq!(
            offset_of!(SensorFrame, lidar),
            112 + BEV_CAPACITY + 4 * PSEUDO_CAPACITY
        );
        assert_eq!(
            size_of::<SensorFrame>(),
            112 + BEV_CAPACITY + 4 * PSEUDO_CAPACITY + 8 * LIDAR_CAPACITY
        );
        assert_eq!(align_of::<SensorFrame>(), 8);
    }

    #[test]
    fn zero_frame_fails_on_magic_first() {
        let frame = SensorFrame::boxed_zeroed();
        assert_eq!(
            validate_frame(&frame, &geometry()),
            Err(FrameError::BadMagic(0))
        );
    }

    #[test]
    fn wrong_version_is_rejected() {
        let mut frame = good_frame();
        frame.header.version = FRAME_VERSION + 1;
        assert_eq!(
            validate_frame(&frame, &geometry()),
            Err(FrameError::BadVersion(FRAME_VERSION + 1))
        );
    }

    #[test]
    fn oversized_geometry_is_rejected_before_comparison() {
        let mut frame = good_frame();
        frame.header.geometry.lidar_cells = LIDAR_CAPACITY as u32 + 1;
        let err = validate_frame(&frame, &geometry()).unwrap_err();
        assert!(matches!(err, FrameError::GeometryDoesNotFit(_)), "{err}");
    }

    #[test]
    fn other_geometry_is_rejected() {
        let mut frame = good_frame();
        frame.header.geometry.bev_scaling = 3.0;
        let err = validate_frame(&frame, &geometry()).unwrap_err();
        assert!(matches!(err, FrameError::GeometryMismatch { .. }), "{err}");
    }

    #[test]
    fn non_finite_values_name_field_and_index() {
        let mut frame = good_frame();
        frame.lidar[3][1] = f32::NAN;
        assert_eq!(
            validate_frame(&frame, &geometry()),
            Err(FrameError::NonFinite {
                field: "lidar",
                index: 7
            })
        );
        let mut frame = good_frame();
        frame.pseudo[24] = f32::INFINITY;
        assert_eq!(
            validate_frame(&frame, &geometry()),
            Err(FrameError::NonFinite {
                field: "pseudo",
                index: 24
            })
        );
        let mut frame = good_frame();
        frame.kinematics.speed = f32::NEG_INFINITY;
        assert_eq!(
            validate_frame(&frame, &geometry()),
            Err(FrameError::NonFinite {
                field: "kinematics",
                index: 5
            })
        );
    }

    #[test]
    fn values_past_the_used_prefix_are_ignored() {
        let mut frame = good_frame();
        frame.pseudo[25] = f32::NAN;
        frame.lidar[8][0] = f32::NAN;
        assert_eq!(validate_frame(&frame, &geometry()), Ok(()));
    }

    #[test]
    fn pseudo_outside_unit_interval_is_rejected() {
        let mut frame = good_frame();
        frame.pseudo[2] = 1.5;
        assert_eq!(
            validate_frame(&frame, &geometry()),
            Err(FrameError::PseudoOutOfRange {
                index: 2,
                value: 1.5
            })
        );
    }

    #[test]
    fn good_frame_passes_and_prefixes_have_geometry_lengths() {
        let frame = good_frame();
        assert_eq!(validate_frame(&frame, &geometry()), Ok(()));
        assert_eq!(
            (frame.bev().len(), frame.pseudo().len(), frame.lidar().len()),
            (12, 25, 8)
        );
    }

    #[test]
    fn reason_indices_match_names() {
        let errors = [
            FrameError::BadMagic(0),
            FrameError::BadVersion(0),
            FrameError::GeometryMismatch {
                found: geometry(),
                expected: geometry(),
            },
            FrameError::GeometryDoesNotFit(geometry()),
            FrameError::NonFinite {
                field: "x",
                index: 0,
            },
            FrameError::PseudoOutOfRange {
                index: 0,
                value: 2.0,
            },
        ];
        let indices: Vec<usize> = errors.iter().map(FrameError::reason_index).collect();
        assert_eq!(indices, (0..FrameError::REASONS).collect::<Vec<_>>());
    }
}
