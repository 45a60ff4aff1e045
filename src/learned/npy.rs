//! A reader of the `.npy` files the exporter writes: little-endian float32 (`<f4`), C order.
//! Anything else is an error naming the file, not a silent conversion.

use std::path::Path;

use crate::error::{Error, Result};
use crate::infer::Tensor;

const MAGIC: &[u8] = b"\x93NUMPY";

/// Reads `path` into a tensor (shape, row-major data).
pub fn read_npy(path: &Path) -> Result<Tensor> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_npy(&bytes).map_err(|m| Error::invalid_file(path, m))
}

fn parse_npy(bytes: &[u8]) -> std::result::Result<Tensor, String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not a .npy file (bad magic)".into());
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!(".npy format version {v} is not supported")),
    };
    let end = start + header_len;
    let header = bytes
        .get(start..end)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or("truncated or non-text .npy header")?;
    let descr = field(header, "descr").ok_or("header has no descr")?;
    if !descr.contains("<f4") {
        return Err(format!(
            "dtype {descr}: only little-endian float32 ('<f4') is read"
        ));
    }
    let fortran = field(header, "fortran_order").ok_or("header has no fortran_order")?;
    if !fortran.starts_with("False") {
        return Err("Fortran-order arrays are not read (C order only)".into());
    }
    let shape_text = field(header, "shape").ok_or("header has no shape")?;
    let inner = shape_text
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| format!("unreadable shape {shape_text}"))?;
    let shape: Vec<i64> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<i64>()
                .map_err(|_| format!("unreadable shape {inner}"))
        })
        .collect::<std::result::Result<_, _>>()?;
    let count: i64 = shape.iter().product();
    let data_bytes = &bytes[end..];
    if data_bytes.len() != count as usize * 4 {
        return Err(format!(
            "shape {shape:?} needs {} data bytes, the file has {}",
            count * 4,
            data_bytes.len()
        ));
    }
    let data = data_bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Tensor::new(shape, data).map_err(|e| e.to_string())
}

/// The text after `'key':` in a header dict, up to the end of the header.
fn field<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))?;
    let rest = &header[at + key.len() + 2..];
    Some(rest.trim_start().strip_prefix(':')?.trim_start())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, fortran: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = MAGIC.to_vec();
        out.extend([1, 0]);
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        out.extend(data);
        out
    }

    #[test]
    fn reads_f32_c_order_and_rejects_everything_else() {
        let data: Vec<u8> = [1.0f32, -2.5, 3.0, 4.0, 5.0, 6.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let t = parse_npy(&npy("<f4", "False", "(2, 3)", &data)).expect("reads");
        assert_eq!(t.shape, vec![2, 3]);
        assert_eq!(t.data[1], -2.5);
        let t = parse_npy(&npy("<f4", "False", "(6,)", &data)).expect("1-d");
        assert_eq!(t.shape, vec![6]);
        let e = parse_npy(&npy("<f8", "False", "(3,)", &data)).unwrap_err();
        assert!(e.contains("<f8"), "{e}");
        let e = parse_npy(&npy("<f4", "True", "(2, 3)", &data)).unwrap_err();
        assert!(e.contains("Fortran"), "{e}");
        let e = parse_npy(&npy("<f4", "False", "(2, 4)", &data)).unwrap_err();
        assert!(e.contains("32 data bytes"), "{e}");
        assert!(parse_npy(b"garbage!!!!").is_err());
    }
}
