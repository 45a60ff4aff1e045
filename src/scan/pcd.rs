//! PCD files (PCL's format, version 0.7) through `pcd-rs`. The header is read first so that
//! the point count and the data section's sizes are checked before the crate allocates them.

use std::io::{Cursor, Read};
use std::path::Path;

use pcd_rs::{DataKind, DynReader, Field, PcdMeta};

use super::{INTENSITY_NAMES, check_count, point};
use crate::error::{Error, Result};
use crate::geometry::PointCloud;

/// Decodes a PCD file's bytes; `path` names it in errors.
pub fn parse_pcd(bytes: &[u8], path: &Path, max_points: usize) -> Result<PointCloud> {
    let bad = |message: String| Error::invalid_file(path, message);
    let mut cursor = Cursor::new(bytes);
    let meta = PcdMeta::from_reader(&mut cursor)
        .map_err(|e| bad(format!("not a readable PCD header: {e}")))?;
    check_count(path, meta.num_points, max_points)?;
    let n = meta.num_points as usize;
    let columns = Columns::find(&meta, path)?;
    let record_bytes: usize = meta
        .field_defs
        .iter()
        .map(|f| f.kind.byte_size() * f.count as usize)
        .sum();
    let data = &bytes[cursor.position() as usize..];
    check_data_size(&meta, data, n * record_bytes, path)?;

    let reader =
        DynReader::from_bytes(bytes).map_err(|e| bad(format!("not a readable PCD file: {e}")))?;
    let mut points = Vec::with_capacity(n);
    let mut seen = 0;
    for (i, record) in reader.enumerate() {
        seen += 1;
        let record = record.map_err(|e| bad(format!("point {i}: {e}")))?;
        let value = |k: usize| record.0.get(k).and_then(first_value);
        let (Some(x), Some(y), Some(z)) = (value(columns.x), value(columns.y), value(columns.z))
        else {
            return Err(bad(format!("point {i} lacks a coordinate")));
        };
        let intensity = columns.intensity.and_then(value);
        points.extend(point(path, i, [x, y, z], intensity)?);
    }
    if seen != n {
        return Err(bad(format!(
            "the header declares {n} points but the data holds {seen}"
        )));
    }
    Ok(PointCloud::new(points))
}

/// The binary sections' sizes, against what the header declares: a truncated file, or a
/// compressed section claiming more than the file holds, is refused before it is read.
fn check_data_size(meta: &PcdMeta, data: &[u8], expected: usize, path: &Path) -> Result<()> {
    let bad = |message: String| Err(Error::invalid_file(path, message));
    match meta.data {
        DataKind::Ascii => Ok(()),
        DataKind::Binary if data.len() < expected => bad(format!(
            "binary data holds {} bytes, the header's {} points need {expected}",
            data.len(),
            meta.num_points
        )),
        DataKind::Binary => Ok(()),
        DataKind::BinaryCompressed => {
            let mut sizes = [0u8; 8];
            if (&data[..data.len().min(8)]).read_exact(&mut sizes).is_err() {
                return bad("binary_compressed data lacks its two size words".to_string());
            }
            let compressed = u32::from_le_bytes([sizes[0], sizes[1], sizes[2], sizes[3]]) as usize;
            let raw = u32::from_le_bytes([sizes[4], sizes[5], sizes[6], sizes[7]]) as usize;
            if compressed > data.len() - 8 {
                return bad(format!(
                    "binary_compressed data claims {compressed} compressed bytes, the file holds {}",
                    data.len() - 8
                ));
            }
            if raw != expected {
                return bad(format!(
                    "binary_compressed data claims {raw} uncompressed bytes, the header's {} \
                     points are {expected}",
                    meta.num_points
                ));
            }
            Ok(())
        }
    }
}

/// Where x, y, z and the intensity sit among a record's fields.
struct Columns {
    x: usize,
    y: usize,
    z: usize,
    intensity: Option<usize>,
}

impl Columns {
    fn find(meta: &PcdMeta, path: &Path) -> Result<Columns> {
        let index = |name: &str| {
            meta.field_defs
                .iter()
                .position(|f| f.name.eq_ignore_ascii_case(name))
        };
        let names: Vec<&str> = meta.field_defs.iter().map(|f| f.name.as_str()).collect();
        let need = |name: &str| {
            index(name).ok_or_else(|| {
                Error::invalid_file(
                    path,
                    format!("has no '{name}' field (its fields: {})", names.join(" ")),
                )
            })
        };
        Ok(Columns {
            x: need("x")?,
            y: need("y")?,
            z: need("z")?,
            intensity: INTENSITY_NAMES.iter().find_map(|n| index(n)),
        })
    }
}

/// The first value of a field as f64 (every PCD scalar type fits).
fn first_value(field: &Field) -> Option<f64> {
    match field {
        Field::I8(v) => v.first().map(|&x| f64::from(x)),
        Field::I16(v) => v.first().map(|&x| f64::from(x)),
        Field::I32(v) => v.first().map(|&x| f64::from(x)),
        Field::I64(v) => v.first().map(|&x| x as f64),
        Field::U8(v) => v.first().map(|&x| f64::from(x)),
        Field::U16(v) => v.first().map(|&x| f64::from(x)),
        Field::U32(v) => v.first().map(|&x| f64::from(x)),
        Field::U64(v) => v.first().map(|&x| x as f64),
        Field::F32(v) => v.first().map(|&x| f64::from(x)),
        Field::F64(v) => v.first().copied(),
    }
}
