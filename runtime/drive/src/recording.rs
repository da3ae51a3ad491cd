//! Drive recordings: the frames a publisher sent, in order, so a drive can be replayed exactly. The file
//! is written under a temporary name and renamed onto `path` when the recording is finished
//! ([`spikedrive_files::AtomicFile`]), so a reader never sees half a file.
//!
//! Format (all little-endian): magic `b"SPKREC01"`, the frame layout version (u32), the geometry (5 u32:
//! bev width, bev height, pseudo width, pseudo height, lidar cells; then 3 f32: bev scaling, pseudo cell,
//! lidar range), then one record per frame: episode (u32), frame id (u64), sim sub-step (u64), the six
//! kinematics f32 (x, y, vx, vy, heading, speed), the BEV bytes, the pseudo-image f32 and the LiDAR f32
//! pairs, each exactly as long as the geometry says. The file ends after the last complete record.

use std::fs::File;
use std::io::{BufReader, ErrorKind, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use spikedrive_files::AtomicFile;
use spikedrive_ipc::frame::{FRAME_VERSION, SensorFrame, SensorGeometry};

const MAGIC: &[u8; 8] = b"SPKREC01";

fn write_geometry(out: &mut impl Write, g: &SensorGeometry) -> std::io::Result<()> {
    for v in [
        g.bev_width,
        g.bev_height,
        g.pseudo_width,
        g.pseudo_height,
        g.lidar_cells,
    ] {
        out.write_all(&v.to_le_bytes())?;
    }
    for v in [g.bev_scaling, g.pseudo_cell, g.lidar_range] {
        out.write_all(&v.to_le_bytes())?;
    }
    Ok(())
}

fn read_u32(input: &mut impl Read) -> std::io::Result<u32> {
    let mut b = [0; 4];
    input.read_exact(&mut b)?;
    Ok(u32::from_le_bytes(b))
}

fn read_u64(input: &mut impl Read) -> std::io::Result<u64> {
    let mut b = [0; 8];
    input.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

fn read_f32s(input: &mut impl Read, out: &mut [f32]) -> std::io::Result<()> {
    let mut b = [0; 4];
    for v in out {
        input.read_exact(&mut b)?;
        *v = f32::from_le_bytes(b);
    }
    Ok(())
}

fn read_geometry(input: &mut impl Read) -> std::io::Result<SensorGeometry> {
    let mut u = [0u32; 5];
    for v in &mut u {
        *v = read_u32(input)?;
    }
    let mut f = [0f32; 3];
    read_f32s(input, &mut f)?;
    Ok(SensorGeometry {
        bev_width: u[0],
        bev_height: u[1],
        pseudo_width: u[2],
        pseudo_height: u[3],
        lidar_cells: u[4],
        bev_scaling: f[0],
        pseudo_cell: f[1],
        lidar_range: f[2],
    })
}

/// Writes frames to a recording; [`Recorder::finish`] makes the file appear under its final name.
pub struct Recorder {
    out: AtomicFile,
    geometry: SensorGeometry,
    frames: u64,
}

impl Recorder {
    /// Starts a recording of frames with `geometry` that will be named `path`.
    pub fn create(path: &Path, geometry: SensorGeometry) -> anyhow::Result<Recorder> {
        let mut out = AtomicFile::create(path)?;
        out.write_all(MAGIC)?;
        out.write_all(&FRAME_VERSION.to_le_bytes())?;
        write_geometry(&mut out, &geometry)?;
        Ok(Recorder {
            out,
            geometry,
            frames: 0,
        })
    }

    /// Appends one frame (its geometry must be the recording's).
    pub fn write(&mut self, frame: &SensorFrame) -> anyhow::Result<()> {
        ensure!(
            frame.header.geometry == self.geometry,
            "frame geometry differs from the recording's"
        );
        let h = &frame.header;
        let k = &frame.kinematics;
        let out = &mut self.out;
        out.write_all(&h.episode.to_le_bytes())?;
        out.write_all(&h.frame_id.to_le_bytes())?;
        out.write_all(&h.sim_substep.to_le_bytes())?;
        for v in [k.x, k.y, k.vx, k.vy, k.heading, k.speed] {
            out.write_all(&v.to_le_bytes())?;
        }
        out.write_all(frame.bev())?;
        for v in frame.pseudo().iter().chain(frame.lidar().as_flattened()) {
            out.write_all(&v.to_le_bytes())?;
        }
        self.frames += 1;
        Ok(())
    }

    /// Flushes, syncs and renames the file onto its final name; returns the number of frames.
    pub fn finish(self) -> anyhow::Result<u64> {
        let path = self.out.path().to_owned();
        self.out
            .commit()
            .with_context(|| format!("cannot finish the recording {}", path.display()))?;
        Ok(self.frames)
    }
}

/// Reads a recording frame by frame.
pub struct Replay {
    input: BufReader<File>,
    geometry: SensorGeometry,
    path: PathBuf,
}

impl Replay {
    /// Opens `path` and checks its magic, version and geometry.
    pub fn open(path: &Path) -> anyhow::Result<Replay> {
        let file = File::open(path)
            .with_context(|| format!("cannot open recording {}", path.display()))?;
        let mut input = BufReader::new(file);
        let mut magic = [0; 8];
        input
            .read_exact(&mut magic)
            .with_context(|| format!("{}: too short for a recording", path.display()))?;
        ensure!(
            &magic == MAGIC,
            "{}: not a spikedrive recording (bad magic)",
            path.display()
        );
        let version = read_u32(&mut input)?;
        ensure!(
            version == FRAME_VERSION,
            "{}: recorded with frame version {version}, this build reads {FRAME_VERSION}",
            path.display()
        );
        let geometry = read_geometry(&mut input)?;
        geometry
            .check_fits()
            .with_context(|| format!("{}: bad geometry", path.display()))?;
        Ok(Replay {
            input,
            geometry,
            path: path.to_path_buf(),
        })
    }

    /// The geometry of every frame in the recording.
    pub fn geometry(&self) -> SensorGeometry {
        self.geometry
    }

    /// Fills the next recorded frame into `frame` (episode, frame id, sub-step, kinematics and sensor
    /// arrays; magic, version and geometry too). Returns false at the clean end of the file; a record cut
    /// short is an error.
    pub fn next_into(&mut self, frame: &mut SensorFrame) -> anyhow::Result<bool> {
        let episode = match read_u32(&mut self.input) {
            Ok(v) => v,
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(false),
            Err(e) => return Err(e.into()),
        };
        self.read_rest(frame, episode).with_context(|| {
            format!(
                "{}: truncated or unreadable frame record",
                self.path.display()
            )
        })?;
        Ok(true)
    }

    fn read_rest(&mut self, frame: &mut SensorFrame, episode: u32) -> anyhow::Result<()> {
        frame.start(self.geometry);
        let input = &mut self.input;
        frame.header.episode = episode;
        frame.header.frame_id = read_u64(input)?;
        frame.header.sim_substep = read_u64(input)?;
        let mut k = [0f32; 6];
        read_f32s(input, &mut k)?;
        let kin = &mut frame.kinematics;
        [kin.x, kin.y, kin.vx, kin.vy, kin.heading, kin.speed] = k;
        let g = self.geometry;
        input.read_exact(&mut frame.bev[..g.bev_len()])?;
        read_f32s(input, &mut frame.pseudo[..g.pseudo_len()])?;
        read_f32s(input, frame.lidar[..g.lidar_len()].as_flattened_mut())?;
        Ok(())
    }
}

/// Fails unless `path`'s parent folder exists (checked before a long drive starts, not at its end).
pub fn check_writable(path: &Path) -> anyhow::Result<()> {
    let parent = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !parent.is_dir() {
        bail!(
            "cannot record to {}: folder {} does not exist",
            path.display(),
            parent.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> SensorGeometry {
        SensorGeometry {
            bev_width: 3,
            bev_height: 2,
            pseudo_width: 2,
            pseudo_height: 2,
            lidar_cells: 3,
            bev_scaling: 2.0,
            pseudo_cell: 0.5,
            lidar_range: 60.0,
        }
    }

    fn frame(id: u64) -> Box<SensorFrame> {
        let mut f = SensorFrame::boxed_zeroed();
        f.start(geometry());
        f.header.frame_id = id;
        f.header.episode = 2;
        f.header.sim_substep = 3 * id;
        f.kinematics.speed = 25.0 + id as f32;
        f.bev[..6].copy_from_slice(&[1, 2, 3, 4, 5, id as u8]);
        f.pseudo[3] = 0.25;
        f.lidar[2] = [0.5, -0.125];
        f
    }

    fn temp_path(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("spikedrive-rec-{}-{name}", std::process::id()))
    }

    #[test]
    fn empty_recording_replays_nothing() {
        let path = temp_path("empty");
        Recorder::create(&path, geometry())
            .unwrap()
            .finish()
            .unwrap();
        let mut replay = Replay::open(&path).unwrap();
        assert!(!replay.next_into(&mut SensorFrame::boxed_zeroed()).unwrap());
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn unfinished_recording_has_no_final_file() {
        let path = temp_path("unfinished");
        let rec = Recorder::create(&path, geometry()).unwrap();
        assert!(!path.exists());
        drop(rec);
        assert!(!path.exists());
        let leftovers = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains("unfinished")
            })
            .count();
        assert_eq!(leftovers, 0, "a dropped recording leaves no temporary");
    }

    #[test]
    fn foreign_and_truncated_files_are_errors() {
        let path = temp_path("foreign");
        std::fs::write(&path, b"NOTAREC0").unwrap();
        assert!(
            Replay::open(&path)
                .err()
                .unwrap()
                .to_string()
                .contains("bad magic")
        );
        let mut rec = Recorder::create(&path, geometry()).unwrap();
        rec.write(&frame(0)).unwrap();
        rec.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        let mut replay = Replay::open(&path).unwrap();
        let err = replay
            .next_into(&mut SensorFrame::boxed_zeroed())
            .unwrap_err();
        assert!(format!("{err:#}").contains("truncated"), "{err:#}");
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn frames_round_trip_in_order() {
        let path = temp_path("roundtrip");
        let mut rec = Recorder::create(&path, geometry()).unwrap();
        for id in 0..3 {
            rec.write(&frame(id)).unwrap();
        }
        assert_eq!(rec.finish().unwrap(), 3);
        let mut replay = Replay::open(&path).unwrap();
        assert_eq!(replay.geometry(), geometry());
        let mut got = SensorFrame::boxed_zeroed();
        for id in 0..3 {
            assert!(replay.next_into(&mut got).unwrap());
            let want = frame(id);
            assert_eq!(got.header, want.header);
            assert_eq!(got.kinematics, want.kinematics);
            assert_eq!(
                (got.bev(), got.pseudo(), got.lidar()),
                (want.bev(), want.pseudo(), want.lidar())
            );
        }
        assert!(!replay.next_into(&mut got).unwrap());
        std::fs::remove_file(path).unwrap();
    }
}
