//! Scans of your own data: a folder of KITTI `.bin`, PCD (`ascii`, `binary`,
//! `binary_compressed`) or PLY (`ascii`, binary little/big endian) point clouds, read into the
//! velodyne layout `[x, y, z, intensity]` under a point limit. The parsing is the crates'
//! (`pcd-rs`, `ply-rs-bw`); this module checks sizes before they allocate, picks the fields and
//! turns every problem into an error naming the file.

mod pcd;
mod ply;

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::geometry::PointCloud;

pub use pcd::parse_pcd;
pub use ply::parse_ply;

/// The extensions `list_scans` picks up, lower case.
pub const EXTENSIONS: [&str; 3] = ["bin", "pcd", "ply"];

/// Bytes a scan file may hold per allowed point beyond its header: generous for an ASCII line
/// of a dozen fields, and it bounds what is read before any header is trusted.
const MAX_BYTES_PER_POINT: u64 = 256;
/// Room for a header (PCD, PLY) in front of the points.
const MAX_HEADER_BYTES: u64 = 64 * 1024;

/// The names an intensity field goes by in the wild (PCL, Ouster, Velodyne drivers, CloudCompare).
const INTENSITY_NAMES: [&str; 4] = ["intensity", "reflectance", "i", "scalar_intensity"];

/// The scan files of `dir` (extensions of [`EXTENSIONS`], any case), in name order. A folder
/// with none, or with several formats mixed, is an error saying what was found.
pub fn list_scans(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut scans = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        if path.is_file() && extension(&path).is_some() {
            scans.push(path);
        }
    }
    scans.sort();
    let Some(first) = scans.first() else {
        return Err(Error::invalid_file(
            dir,
            format!(
                "no scan files in this folder (expected files ending in .{})",
                EXTENSIONS.join(", .")
            ),
        ));
    };
    let kind = extension(first);
    if let Some(other) = scans.iter().find(|p| extension(p) != kind) {
        return Err(Error::invalid_file(
            dir,
            format!(
                "mixes scan formats ({} and {}): keep one format per folder",
                first.display(),
                other.display()
            ),
        ));
    }
    Ok(scans)
}

/// The lower-case scan extension of `path`, if it is one of [`EXTENSIONS`].
fn extension(path: &Path) -> Option<&'static str> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    EXTENSIONS.into_iter().find(|e| *e == ext)
}

/// Reads one scan by its extension. More than `max_points` points, a file too large to hold
/// that many, a missing x/y/z field or a non-finite coordinate is an error naming the file.
pub fn read_scan(path: &Path, max_points: usize) -> Result<PointCloud> {
    let Some(kind) = extension(path) else {
        return Err(Error::invalid_file(
            path,
            format!("not a scan file (expected .{})", EXTENSIONS.join(", .")),
        ));
    };
    let bytes = read_capped(path, max_points, kind == "bin")?;
    let cloud = match kind {
        "bin" => crate::kitti::parse_velodyne(&bytes, path)?,
        "pcd" => parse_pcd(&bytes, path, max_points)?,
        _ => parse_ply(&bytes, path, max_points)?,
    };
    check_count(path, cloud.len() as u64, max_points)?;
    Ok(cloud)
}

/// The file's bytes, refused unread when it is larger than `max_points` points can be.
fn read_capped(path: &Path, max_points: usize, headerless: bool) -> Result<Vec<u8>> {
    let size = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    let limit = if headerless {
        max_points as u64 * 16
    } else {
        MAX_HEADER_BYTES + max_points as u64 * MAX_BYTES_PER_POINT
    };
    if size > limit {
        return Err(Error::invalid_file(
            path,
            format!(
                "{size} bytes is more than {max_points} points can take ({limit} bytes); \
                 raise the point limit (--max-points) or thin the scan"
            ),
        ));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

fn check_count(path: &Path, count: u64, max_points: usize) -> Result<()> {
    if count > max_points as u64 {
        return Err(Error::invalid_file(
            path,
            format!(
                "{count} points is more than the limit of {max_points}; raise it (--max-points) \
                 or thin the scan"
            ),
        ));
    }
    Ok(())
}

/// One point from its coordinates and optional intensity: NaN coordinates mark a missing
/// return in organised clouds (PCL's `is_dense false`) and are dropped (`None`); an infinite
/// one is an error.
fn point(
    path: &Path,
    index: usize,
    xyz: [f64; 3],
    intensity: Option<f64>,
) -> Result<Option<[f32; 4]>> {
    if xyz.iter().any(|v| v.is_nan()) {
        return Ok(None);
    }
    let p = [
        xyz[0] as f32,
        xyz[1] as f32,
        xyz[2] as f32,
        intensity.filter(|v| v.is_finite()).unwrap_or(0.0) as f32,
    ];
    if !p.iter().all(|v| v.is_finite()) {
        return Err(Error::invalid_file(
            path,
            format!("point {index} has a non-finite coordinate {xyz:?}"),
        ));
    }
    Ok(Some(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_list_one_format_in_name_order_and_say_what_is_wrong() {
        let dir = tempfile::tempdir().expect("tempdir");
        let err = list_scans(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("no scan files") && err.contains(".pcd"),
            "{err}"
        );
        for name in ["b.PCD", "a.pcd", "notes.txt"] {
            std::fs::write(dir.path().join(name), b"").expect("write");
        }
        let names: Vec<_> = list_scans(dir.path())
            .expect("listed")
            .iter()
            .map(|p| {
                p.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        assert_eq!(names, ["a.pcd", "b.PCD"]);
        std::fs::write(dir.path().join("c.ply"), b"").expect("write");
        let err = list_scans(dir.path()).unwrap_err().to_string();
        assert!(err.contains("mixes scan formats"), "{err}");
    }

    #[test]
    fn files_larger_than_the_limit_allows_are_refused_unread() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("big.bin");
        std::fs::write(&p, vec![0u8; 16 * 11]).expect("write");
        let err = read_scan(&p, 10).unwrap_err().to_string();
        assert!(
            err.contains("big.bin") && err.contains("--max-points"),
            "{err}"
        );
        assert_eq!(read_scan(&p, 11).expect("read").len(), 11);
        let err = read_scan(&dir.path().join("x.las"), 10)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a scan file"), "{err}");
    }
}
