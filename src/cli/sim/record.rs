//! Sensor files of a drive: per-step `.npy` recordings and the side-by-side scene picture (PNG), both
//! written atomically from a [`SensorSuite`]'s latest observations.

use std::path::Path;

use anyhow::{Context, Result};
use spikedrive_highway::SensorSuite;

use super::npy;

/// Grey of the gap between the two pictures of the scene PNG.
const PNG_GAP_GREY: u8 = 0;
/// Width of that gap in pixels.
const PNG_GAP: usize = 4;

/// Writes `grayscale_{k}.npy` (uint8 [stack, x, y]) and `lidar_{k}.npy` (float32 [cells, 2]) in `dir`.
pub(crate) fn record(suite: &SensorSuite, dir: &Path, k: usize) -> Result<()> {
    let gray = suite.grayscale().config();
    let [w, h] = gray.observation_shape;
    let gray_bytes = npy::encode(&[gray.stack_size, w, h], suite.grayscale_obs())?;
    spikedrive_files::write_file(&dir.join(format!("grayscale_{k}.npy")), &gray_bytes)?;
    let lidar_bytes = npy::encode(&[suite.lidar().config().cells, 2], suite.lidar_obs())?;
    spikedrive_files::write_file(&dir.join(format!("lidar_{k}.npy")), &lidar_bytes)?;
    Ok(())
}

/// Writes the scene picture: the newest BEV frame and the pseudo-image side by side, both with the
/// road's x axis horizontal (the arrays are [x][y], so they are transposed into image rows = y).
pub(crate) fn write_png(suite: &SensorSuite, path: &Path) -> Result<()> {
    let [gw, gh] = suite.grayscale().config().observation_shape;
    let [pr, pc] = suite.pseudo_image().config().size;
    let (width, height) = (gw + PNG_GAP + pr, gh.max(pc));
    let mut pixels = vec![PNG_GAP_GREY; width * height];
    let gray = suite.grayscale_obs();
    let newest = &gray[gray.len() - gw * gh..];
    for x in 0..gw {
        for y in 0..gh {
            pixels[y * width + x] = newest[x * gh + y];
        }
    }
    let pseudo = suite.pseudo_obs();
    for i in 0..pr {
        for j in 0..pc {
            let v = pseudo[i * pc + j].clamp(0.0, 1.0);
            pixels[j * width + gw + PNG_GAP + i] = (v * 255.0).round() as u8;
        }
    }
    spikedrive_files::write_file(path, &encode_png(&pixels, width, height)?)?;
    Ok(())
}

/// 8-bit grayscale PNG of row-major `pixels`.
fn encode_png(pixels: &[u8], width: usize, height: usize) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, u32::try_from(width)?, u32::try_from(height)?);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().context("png header")?;
    writer.write_image_data(pixels).context("png data")?;
    writer.finish().context("png end")?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_signature_and_size() {
        let bytes = encode_png(&[0, 128, 255, 7, 8, 9], 3, 2).expect("valid");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR width and height, big-endian, right after the chunk length and type.
        assert_eq!(&bytes[16..24], &[0, 0, 0, 3, 0, 0, 0, 2]);
        assert!(encode_png(&[0; 5], 3, 2).is_err(), "wrong pixel count");
    }
}
