//! PLY files (ASCII and binary, either byte order) through `ply-rs-bw`: the points are the
//! `vertex` element's `x`, `y`, `z` and, when present, its intensity. Every element read
//! (those stored before the vertices, and the vertices) is checked against the point limit
//! before it is read; what follows the vertices (faces) is never read.

use std::io::Cursor;
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, Property};

use super::{INTENSITY_NAMES, check_count, point};
use crate::error::{Error, Result};
use crate::geometry::PointCloud;

/// Decodes a PLY file's bytes; `path` names it in errors.
pub fn parse_ply(bytes: &[u8], path: &Path, max_points: usize) -> Result<PointCloud> {
    let bad = |message: String| Error::invalid_file(path, message);
    let parser = Parser::<DefaultElement>::new();
    let mut reader = Reader::new(Cursor::new(bytes));
    let header = parser
        .read_header(&mut reader)
        .map_err(|e| bad(format!("not a readable PLY header: {e}")))?;
    if !header.elements.contains_key("vertex") {
        let names: Vec<&str> = header.elements.keys().map(String::as_str).collect();
        return Err(bad(format!(
            "has no 'vertex' element (its elements: {})",
            names.join(" ")
        )));
    }
    // Elements are stored one after the other, so those before `vertex` are read and dropped.
    for (name, element) in &header.elements {
        if name == "vertex" {
            check_count(path, element.count as u64, max_points)?;
        } else if element.count > max_points {
            return Err(bad(format!(
                "element '{name}' before the points has {} entries, more than the limit of \
                 {max_points}",
                element.count
            )));
        }
        let rows = parser
            .read_payload_for_element(&mut reader, element, &header)
            .map_err(|e| bad(format!("element '{name}': {e}")))?;
        if name == "vertex" {
            return vertices(&rows, path);
        }
    }
    Err(bad("has no 'vertex' element".to_string()))
}

fn vertices(rows: &[DefaultElement], path: &Path) -> Result<PointCloud> {
    let mut points = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let coordinate = |name: &str| {
            row.get(name).and_then(scalar).ok_or_else(|| {
                let names: Vec<&str> = row.keys().map(String::as_str).collect();
                Error::invalid_file(
                    path,
                    format!(
                        "vertex {i} has no scalar '{name}' property (its properties: {})",
                        names.join(" ")
                    ),
                )
            })
        };
        let xyz = [coordinate("x")?, coordinate("y")?, coordinate("z")?];
        let intensity = INTENSITY_NAMES
            .iter()
            .find_map(|n| row.get(*n).and_then(scalar));
        points.extend(point(path, i, xyz, intensity)?);
    }
    Ok(PointCloud::new(points))
}

/// A scalar property as f64; `None` for lists.
fn scalar(p: &Property) -> Option<f64> {
    match p {
        Property::Double(v) => Some(*v),
        other => other.to_f32_lossy().map(f64::from),
    }
}
