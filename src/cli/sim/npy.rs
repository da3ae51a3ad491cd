//! A minimal NumPy `.npy` (format 1.0) encoder for C-ordered uint8 and float32 arrays.

use anyhow::{Context, Result, ensure};

/// `.npy` magic string and format version 1.0 (NumPy's `format.py`).
const MAGIC: &[u8] = b"\x93NUMPY\x01\x00";
/// NumPy pads the header so that the data starts on a multiple of 64 bytes.
const ALIGN: usize = 64;

/// Element types the writer supports.
pub(crate) trait Element: Copy {
    /// NumPy dtype descriptor (little-endian where it matters).
    const DESCR: &'static str;
    fn append_le(self, out: &mut Vec<u8>);
}

impl Element for u8 {
    const DESCR: &'static str = "|u1";
    fn append_le(self, out: &mut Vec<u8>) {
        out.push(self);
    }
}

impl Element for f32 {
    const DESCR: &'static str = "<f4";
    fn append_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// Encodes `data` with `shape` (C order) as a complete `.npy` file.
pub(crate) fn encode<T: Element>(shape: &[usize], data: &[T]) -> Result<Vec<u8>> {
    let count: usize = shape.iter().product();
    ensure!(
        count == data.len(),
        "npy: shape {shape:?} holds {count} values, got {}",
        data.len()
    );
    let dims: String = match shape {
        [one] => format!("{one},"),
        _ => shape
            .iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(", "),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': ({dims}), }}",
        T::DESCR
    );
    let unpadded = MAGIC.len() + 2 + header.len() + 1;
    header.extend(std::iter::repeat_n(' ', (ALIGN - unpadded % ALIGN) % ALIGN));
    header.push('\n');
    let header_len = u16::try_from(header.len()).context("npy header longer than 65535 bytes")?;
    let mut out = Vec::with_capacity(MAGIC.len() + 2 + header.len() + std::mem::size_of_val(data));
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for &v in data {
        v.append_le(&mut out);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_mismatch_is_an_error() {
        assert!(encode::<u8>(&[2, 2], &[1, 2, 3]).is_err());
    }

    #[test]
    fn one_dimensional_shape_has_trailing_comma() {
        let bytes = encode::<u8>(&[3], &[7, 8, 9]).expect("valid");
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.contains("'shape': (3,), }"), "{text}");
        assert_eq!(&bytes[bytes.len() - 3..], &[7, 8, 9]);
    }

    #[test]
    fn header_is_aligned_and_data_little_endian() {
        let bytes = encode::<f32>(&[1, 2], &[1.0, -2.5]).expect("valid");
        assert_eq!(&bytes[..8], MAGIC);
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % ALIGN, 0);
        assert_eq!(bytes[10 + header_len - 1], b'\n');
        assert!(String::from_utf8_lossy(&bytes[10..10 + header_len]).contains("'descr': '<f4'"));
        assert_eq!(
            &bytes[10 + header_len..],
            [1.0f32.to_le_bytes(), (-2.5f32).to_le_bytes()].concat()
        );
    }
}
