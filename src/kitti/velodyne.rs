use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::PointCloud;

/// Reads a headerless little-endian float32 `x y z reflectance` file. A size that is not a
/// multiple of 16 bytes or a non-finite coordinate is an error naming the file and the point.
pub fn read_velodyne(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_velodyne(&bytes, path)
}

/// Decodes the bytes of a velodyne file as [`read_velodyne`] does; `path` names it in errors.
pub fn parse_velodyne(bytes: &[u8], path: &Path) -> Result<PointCloud> {
    if !bytes.len().is_multiple_of(16) {
        return Err(Error::invalid_file(
            path,
            format!(
                "size {} bytes is not a multiple of 16 (4 little-endian f32 per point)",
                bytes.len()
            ),
        ));
    }
    let mut points = Vec::with_capacity(bytes.len() / 16);
    for (i, chunk) in bytes.chunks_exact(16).enumerate() {
        let f = |k: usize| {
            f32::from_le_bytes([
                chunk[4 * k],
                chunk[4 * k + 1],
                chunk[4 * k + 2],
                chunk[4 * k + 3],
            ])
        };
        let p = [f(0), f(1), f(2), f(3)];
        if !p.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid_file(
                path,
                format!("point {i} has a non-finite value {p:?}"),
            ));
        }
        points.push(p);
    }
    Ok(PointCloud::new(points))
}

pub fn write_velodyne(path: &Path, cloud: &PointCloud) -> Result<()> {
    let mut bytes = Vec::with_capacity(cloud.len() * 16);
    for p in &cloud.points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bad_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("v/000000.bin");
        let cloud = PointCloud::new(vec![[1.0, -2.0, 0.5, 0.25], [10.0, 0.0, -1.7, 0.0]]);
        write_velodyne(&p, &cloud).expect("write");
        assert_eq!(read_velodyne(&p).expect("read"), cloud);

        std::fs::write(&p, [0u8; 20]).expect("write");
        let e = read_velodyne(&p).unwrap_err().to_string();
        assert!(
            e.contains("000000.bin") && e.contains("multiple of 16"),
            "{e}"
        );

        let mut bytes = Vec::new();
        for v in [1.0f32, f32::NAN, 0.0, 0.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&p, bytes).expect("write");
        assert!(
            read_velodyne(&p)
                .unwrap_err()
                .to_string()
                .contains("point 0")
        );
    }
}
