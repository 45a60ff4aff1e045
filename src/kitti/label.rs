use std::io::Write;
use std::path::Path;

use super::ObjectClass;
use crate::error::{Error, Result};

/// One row of a KITTI label file. Tracking rows carry `frame` and `track_id`; detection rows
/// (object benchmark, `label_2`) read with frame 0 and track id −1. Positions are the bottom-face
/// centre in rectified cam0 coordinates, as KITTI stores them.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelRow {
    pub frame: u32,
    pub track_id: i64,
    pub class: ObjectClass,
    /// Integer 0/1/2 in tracking files, a float in [0, 1] in detection files.
    pub truncated: f64,
    pub occluded: i32,
    pub alpha: f64,
    pub bbox2d: [f64; 4],
    pub h: f64,
    pub w: f64,
    pub l: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub rotation_y: f64,
    /// The 18th column of results files.
    pub score: Option<f64>,
}

const COLUMN_NAMES: [&str; 15] = [
    "truncated",
    "occluded",
    "alpha",
    "x1",
    "y1",
    "x2",
    "y2",
    "h",
    "w",
    "l",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
];

impl LabelRow {
    /// The exact DontCare row of the real tracking labels (all 18,039 of them).
    pub fn dont_care(frame: u32, bbox2d: [f64; 4]) -> LabelRow {
        LabelRow {
            frame,
            track_id: -1,
            class: ObjectClass::DontCare,
            truncated: -1.0,
            occluded: -1,
            alpha: -10.0,
            bbox2d,
            h: -1000.0,
            w: -1000.0,
            l: -1000.0,
            x: -10.0,
            y: -1.0,
            z: -1.0,
            rotation_y: -1.0,
            score: None,
        }
    }

    /// The tracking-format line: `%.6f` floats, integers plain, single spaces, no trailing space.
    pub fn to_line(&self) -> String {
        let truncated = if self.truncated.fract() == 0.0 {
            format!("{}", self.truncated as i64)
        } else {
            format!("{:.2}", self.truncated)
        };
        let mut s = format!(
            "{} {} {} {} {} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6}",
            self.frame as i64,
            self.track_id,
            self.class.tracking_name(),
            truncated,
            self.occluded,
            self.alpha,
            self.bbox2d[0],
            self.bbox2d[1],
            self.bbox2d[2],
            self.bbox2d[3],
            self.h,
            self.w,
            self.l,
            self.x,
            self.y,
            self.z,
            self.rotation_y
        );
        if let Some(score) = self.score {
            s.push_str(&format!(" {score:.6}"));
        }
        s
    }

    /// Parses the 15 (or 16 with score) columns that follow `frame track_id` in tracking rows and
    /// make up a whole detection row.
    fn parse_body(
        fields: &[&str],
        frame: u32,
        track_id: i64,
        path: &Path,
        line_no: usize,
        first_column: usize,
    ) -> Result<LabelRow> {
        let class: ObjectClass = fields[0]
            .parse()
            .map_err(|e: String| Error::parse(path, line_no, e))?;
        let mut nums = [0.0f64; 15];
        for (i, raw) in fields[1..].iter().enumerate() {
            let v: f64 = raw.parse().map_err(|_| {
                Error::parse(
                    path,
                    line_no,
                    format!(
                        "column {} ({}): '{raw}' is not a number",
                        first_column + i + 2,
                        COLUMN_NAMES[i]
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::parse(
                    path,
                    line_no,
                    format!(
                        "column {} ({}): {raw} is not finite",
                        first_column + i + 2,
                        COLUMN_NAMES[i]
                    ),
                ));
            }
            nums[i] = v;
        }
        Ok(LabelRow {
            frame,
            track_id,
            class,
            truncated: nums[0],
            occluded: nums[1] as i32,
            alpha: nums[2],
            bbox2d: [nums[3], nums[4], nums[5], nums[6]],
            h: nums[7],
            w: nums[8],
            l: nums[9],
            x: nums[10],
            y: nums[11],
            z: nums[12],
            rotation_y: nums[13],
            score: (fields.len() == 16).then_some(nums[14]),
        })
    }
}

fn read_lines(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// Reads a tracking label file (`label_02/SSSS.txt`): 17 columns, 18 for results with a score.
pub fn read_label_file(path: &Path) -> Result<Vec<LabelRow>> {
    parse_label_text(&read_lines(path)?, path)
}

/// Parses the text of a tracking label file; `path` names it in errors.
pub fn parse_label_text(text: &str, path: &Path) -> Result<Vec<LabelRow>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 17 && fields.len() != 18 {
            return Err(Error::parse(
                path,
                line_no,
                format!(
                    "expected 17 columns (18 with a score), found {}",
                    fields.len()
                ),
            ));
        }
        let frame: u32 = fields[0].parse().map_err(|_| {
            Error::parse(
                path,
                line_no,
                format!("column 1 (frame): '{}' is not a frame number", fields[0]),
            )
        })?;
        let track_id: i64 = fields[1].parse().map_err(|_| {
            Error::parse(
                path,
                line_no,
                format!("column 2 (track_id): '{}' is not an integer", fields[1]),
            )
        })?;
        rows.push(LabelRow::parse_body(
            &fields[2..],
            frame,
            track_id,
            path,
            line_no,
            2,
        )?);
    }
    Ok(rows)
}

/// Reads an object-benchmark label file (`label_2/NNNNNN.txt`): 15 columns, 16 with a score.
pub fn read_detection_label_file(path: &Path) -> Result<Vec<LabelRow>> {
    parse_detection_label_text(&read_lines(path)?, path)
}

/// Parses the text of an object-benchmark label file; `path` names it in errors.
pub fn parse_detection_label_text(text: &str, path: &Path) -> Result<Vec<LabelRow>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 15 && fields.len() != 16 {
            return Err(Error::parse(
                path,
                i + 1,
                format!(
                    "expected 15 columns (16 with a score), found {}",
                    fields.len()
                ),
            ));
        }
        rows.push(LabelRow::parse_body(&fields, 0, -1, path, i + 1, 0)?);
    }
    Ok(rows)
}

/// Writes a tracking label file, one row per line with a final newline.
pub fn write_label_file(path: &Path, rows: &[LabelRow]) -> Result<()> {
    let mut out = Vec::with_capacity(rows.len() * 160);
    for row in rows {
        out.extend_from_slice(row.to_line().as_bytes());
        out.push(b'\n');
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let mut f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(&out).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    const REAL_VAN: &str = "0 0 Van 0 0 -1.793451 296.744956 161.752147 455.226042 292.372804 2.000000 1.823255 4.433886 -4.552284 1.858523 13.410495 -2.115488";
    const REAL_DONT_CARE: &str = "0 -1 DontCare -1 -1 -10.000000 375.290000 175.410000 399.460000 221.840000 -1000.000000 -1000.000000 -1000.000000 -10.000000 -1.000000 -1.000000 -1.000000";

    fn parse_one(line: &str) -> Result<Vec<LabelRow>> {
        let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("tmp"), e))?;
        let p = dir.path().join("0000.txt");
        std::fs::write(&p, format!("{line}\n")).map_err(|e| Error::io(&p, e))?;
        read_label_file(&p)
    }

    #[test]
    fn real_rows_round_trip_byte_for_byte() {
        for line in [REAL_VAN, REAL_DONT_CARE] {
            let rows = parse_one(line).expect("parses");
            assert_eq!(rows[0].to_line(), line);
        }
        let dc = LabelRow::dont_care(0, [375.29, 175.41, 399.46, 221.84]);
        assert_eq!(dc.to_line(), REAL_DONT_CARE);
    }

    #[test]
    fn score_column_is_kept() {
        let rows = parse_one(&format!("{REAL_VAN} 0.875000")).expect("parses");
        assert_eq!(rows[0].score, Some(0.875));
        assert!(rows[0].to_line().ends_with(" 0.875000"));
    }

    #[test]
    fn bad_rows_name_file_line_and_column() {
        let short = parse_one("0 0 Car 0 0 1.0").unwrap_err().to_string();
        assert!(
            short.contains("0000.txt:1") && short.contains("17 columns"),
            "{short}"
        );
        let bad = REAL_VAN.replace("13.410495", "abc");
        let e = parse_one(&bad).unwrap_err().to_string();
        assert!(e.contains("column 16 (z)") && e.contains("'abc'"), "{e}");
        let nan = REAL_VAN.replace("13.410495", "nan");
        assert!(
            parse_one(&nan)
                .unwrap_err()
                .to_string()
                .contains("not finite")
        );
        let unknown = REAL_VAN.replace("Van", "Bus");
        assert!(
            parse_one(&unknown)
                .unwrap_err()
                .to_string()
                .contains("unknown object class 'Bus'")
        );
    }
}
