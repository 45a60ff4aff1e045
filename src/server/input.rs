//! Decoding and validating what clients send: packed little-endian f32 points, JSON point rows,
//! boxes. Every rejection names the field and what was wrong with it.

use crate::geometry::{Box3, PointCloud};

use super::error::ServiceError;

/// Bounds on one frame's points.
#[derive(Debug, Clone, Copy)]
pub struct InputLimits {
    pub max_points: usize,
    /// Largest box side (m) a client may send: the crops and rasters are sized from boxes.
    pub max_box_size_m: f64,
    /// Largest |x|, |y| or |z| (m) of a box centre.
    pub max_box_position_m: f64,
    /// Most targets one session may follow (a start's list, a frame's additions).
    pub max_targets: usize,
}

/// Smallest box side (m): thinner boxes hold no LIDAR points and make degenerate crops.
pub const MIN_BOX_SIZE_M: f64 = 0.01;

/// Largest |yaw| (rad): KITTI's yaw lies in [−π, π]; one extra turn is tolerated for clients
/// that accumulate headings, anything beyond is a mistake.
pub const MAX_ABS_YAW: f64 = 2.0 * std::f64::consts::PI;

fn check_count_and_dim(
    field: &str,
    num_points: u64,
    point_dim: u64,
    limits: InputLimits,
) -> Result<(usize, usize), ServiceError> {
    if point_dim != 3 && point_dim != 4 {
        return Err(ServiceError::InvalidArgument(format!(
            "{field}.point_dim must be 3 (x, y, z) or 4 (x, y, z, intensity), got {point_dim}"
        )));
    }
    if num_points == 0 {
        return Err(ServiceError::InvalidArgument(format!(
            "{field} is empty (num_points = 0); send at least one point"
        )));
    }
    if num_points > limits.max_points as u64 {
        return Err(ServiceError::InvalidArgument(format!(
            "{field} has {num_points} points, more than the server's limit of {}",
            limits.max_points
        )));
    }
    Ok((num_points as usize, point_dim as usize))
}

fn check_finite(field: &str, index: usize, p: &[f32]) -> Result<(), ServiceError> {
    const AXES: [&str; 4] = ["x", "y", "z", "intensity"];
    for (axis, v) in AXES.iter().zip(p) {
        if !v.is_finite() {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}: point {index} has a non-finite {axis} ({v})"
            )));
        }
    }
    Ok(())
}

/// The bytes `num_points` packed rows of `point_dim` f32 take, once both are checked against
/// the limits.
pub fn packed_len(
    field: &str,
    num_points: u64,
    point_dim: u64,
    limits: InputLimits,
) -> Result<usize, ServiceError> {
    let (n, dim) = check_count_and_dim(field, num_points, point_dim, limits)?;
    Ok(n * dim * 4)
}

/// Points from `num_points` rows of `point_dim` little-endian f32 (x, y, z[, intensity]);
/// intensity is 0 when `point_dim` is 3.
pub fn decode_packed(
    field: &str,
    data: &[u8],
    num_points: u32,
    point_dim: u32,
    limits: InputLimits,
) -> Result<PointCloud, ServiceError> {
    let expected = packed_len(field, num_points.into(), point_dim.into(), limits)?;
    let (n, dim) = (num_points as usize, point_dim as usize);
    if data.len() != expected {
        return Err(ServiceError::InvalidArgument(format!(
            "{field}.data has {} bytes but num_points × point_dim × 4 = {n} × {dim} × 4 = {expected}",
            data.len()
        )));
    }
    // `chunks_exact` knows its length: one allocation of `n` points, not zero-filled first.
    let points: Vec<[f32; 4]> = data
        .chunks_exact(dim * 4)
        .map(|row| {
            let mut p = [0f32; 4];
            for (v, bytes) in p.iter_mut().zip(row.chunks_exact(4)) {
                *v = f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
            }
            p
        })
        .collect();
    // One branch-free pass over every value (intensity is 0 where it was not sent); the
    // culprit is looked for only when there is one.
    let all_finite = points
        .iter()
        .fold(true, |ok, p| ok & p.iter().all(|v| v.is_finite()));
    if !all_finite {
        for (i, p) in points.iter().enumerate() {
            check_finite(field, i, &p[..dim])?;
        }
    }
    Ok(PointCloud { points })
}

/// Collects JSON point rows one at a time as a parser reads them, so a body never holds more
/// than the limit's worth of points: the row past the limit stops the parse.
pub struct RowsBuilder<'a> {
    field: &'a str,
    limits: InputLimits,
    dim: Option<usize>,
    points: Vec<[f32; 4]>,
}

/// Values a JSON point row may hold: x, y, z and optionally intensity.
pub const MAX_ROW_VALUES: usize = 4;

impl<'a> RowsBuilder<'a> {
    pub fn new(field: &'a str, limits: InputLimits) -> RowsBuilder<'a> {
        RowsBuilder {
            field,
            limits,
            dim: None,
            points: Vec::new(),
        }
    }

    /// Adds row `values[..len]`; `len` may exceed [`MAX_ROW_VALUES`] (only the first values
    /// are kept), which the first row's check of `point_dim` refuses.
    pub fn push(&mut self, values: [f64; MAX_ROW_VALUES], len: usize) -> Result<(), ServiceError> {
        let field = self.field;
        let index = self.points.len();
        let dim = match self.dim {
            Some(dim) => dim,
            None => {
                let (_, dim) = check_count_and_dim(field, 1, len as u64, self.limits)?;
                *self.dim.insert(dim)
            }
        };
        if len != dim {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}: point {index} has {len} values but point 0 has {dim}"
            )));
        }
        if index >= self.limits.max_points {
            return Err(ServiceError::InvalidArgument(format!(
                "{field} has more than the server's limit of {} points",
                self.limits.max_points
            )));
        }
        let mut p = [0f32; 4];
        for (v, x) in p.iter_mut().zip(&values[..dim]) {
            *v = *x as f32;
        }
        check_finite(field, index, &p[..dim])?;
        self.points.push(p);
        Ok(())
    }

    pub fn finish(self) -> Result<PointCloud, ServiceError> {
        check_count_and_dim(
            self.field,
            self.points.len() as u64,
            self.dim.unwrap_or(3) as u64,
            self.limits,
        )?;
        Ok(PointCloud {
            points: self.points,
        })
    }
}

/// Packs points as little-endian f32 rows of `dim` values (the wire format clients send).
pub fn encode_packed(points: &[[f32; 4]], dim: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * dim * 4);
    for p in points {
        for v in &p[..dim] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// A box whose coordinates are finite and whose size is positive.
pub fn validate_box(field: &str, b: Box3, limits: InputLimits) -> Result<Box3, ServiceError> {
    let values = [
        ("x", b.x),
        ("y", b.y),
        ("z", b.z),
        ("l", b.l),
        ("w", b.w),
        ("h", b.h),
        ("yaw", b.yaw),
    ];
    for (name, v) in values {
        if !v.is_finite() {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}.{name} is not finite ({v})"
            )));
        }
    }
    let out_of = |name: &str, v: f64, range: String| {
        ServiceError::InvalidArgument(format!("{field}.{name} = {v} m is outside {range}"))
    };
    for (name, v) in [("l", b.l), ("w", b.w), ("h", b.h)] {
        if !(MIN_BOX_SIZE_M..=limits.max_box_size_m).contains(&v) {
            return Err(out_of(
                name,
                v,
                format!(
                    "[{MIN_BOX_SIZE_M}, {}] m (the server's --max-box-size)",
                    limits.max_box_size_m
                ),
            ));
        }
    }
    for (name, v) in [("x", b.x), ("y", b.y), ("z", b.z)] {
        if v.abs() > limits.max_box_position_m {
            return Err(out_of(
                name,
                v,
                format!(
                    "±{} m of the sensor (the server's --max-box-position)",
                    limits.max_box_position_m
                ),
            ));
        }
    }
    if b.yaw.abs() > MAX_ABS_YAW {
        return Err(ServiceError::InvalidArgument(format!(
            "{field}.yaw = {} rad is outside [−2π, 2π]",
            b.yaw
        )));
    }
    Ok(b)
}

/// The longest session id: ids travel in URLs and `x-session-id` headers.
pub const MAX_SESSION_ID_BYTES: usize = 128;

/// A client-chosen session id: non-empty printable ASCII without spaces or '/', at most
/// [`MAX_SESSION_ID_BYTES`].
pub fn validate_session_id(id: &str) -> Result<(), ServiceError> {
    validate_id("session_id", id)
}

/// A multi-target session's target id (`field` names where it came from): the rules of a
/// session id, since target ids travel in the same places.
pub fn validate_target_id(field: &str, id: &str) -> Result<(), ServiceError> {
    validate_id(field, id)
}

fn validate_id(field: &str, id: &str) -> Result<(), ServiceError> {
    let ok_char = |c: char| c.is_ascii_graphic() && c != '/';
    if id.is_empty() || id.len() > MAX_SESSION_ID_BYTES || !id.chars().all(ok_char) {
        // The id is echoed only in part: a megabyte id would make a megabyte error header.
        let shown: String = id.chars().take(40).collect();
        let more = if shown.len() < id.len() {
            format!("… ({} bytes)", id.len())
        } else {
            String::new()
        };
        return Err(ServiceError::InvalidArgument(format!(
            "{field} {shown:?}{more} must be 1 to {MAX_SESSION_ID_BYTES} printable ASCII characters without spaces or '/'"
        )));
    }
    Ok(())
}

/// The most candidates a session may ask for: each costs a crop and a shape score per
/// frame, so an unbounded count would let one client stall a worker.
pub const MAX_SESSION_CANDIDATES: u32 = 4096;

/// A client's `top_k` (candidates sent back per frame): at most the most candidates a session
/// may have, since more could never be filled.
pub fn validate_top_k(field: &str, k: u32) -> Result<u32, ServiceError> {
    if k > MAX_SESSION_CANDIDATES {
        return Err(ServiceError::InvalidArgument(format!(
            "{field} must be 0 to {MAX_SESSION_CANDIDATES}, got {k}"
        )));
    }
    Ok(k)
}

pub fn session_candidates(n: u32) -> Result<usize, ServiceError> {
    if n == 0 || n > MAX_SESSION_CANDIDATES {
        return Err(ServiceError::InvalidArgument(format!(
            "start.candidates must be 1 to {MAX_SESSION_CANDIDATES}, got {n}"
        )));
    }
    Ok(n as usize)
}

/// A tracker setting in its CLI spelling (`kalman`, `first-and-previous`, ...).
pub fn parse_choice<T: clap::ValueEnum>(
    field: &str,
    text: Option<&str>,
) -> Result<Option<T>, ServiceError> {
    let Some(text) = text else { return Ok(None) };
    T::from_str(text, false).map(Some).map_err(|_| {
        let names: Vec<String> = T::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
            .collect();
        ServiceError::InvalidArgument(format!(
            "{field} {text:?} is not one of {}",
            names.join(", ")
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: InputLimits = InputLimits {
        max_points: 10,
        max_box_size_m: 30.0,
        max_box_position_m: 500.0,
        max_targets: 8,
    };

    fn err(r: Result<PointCloud, ServiceError>) -> String {
        match r {
            Err(ServiceError::InvalidArgument(m)) => m,
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }

    #[test]
    fn packed_roundtrip_dim3_and_dim4() {
        let pts = vec![[1.0, 2.0, 3.0, 0.5], [-4.0, 5.5, 6.0, 0.25]];
        let four = decode_packed("p", &encode_packed(&pts, 4), 2, 4, LIMITS).unwrap();
        assert_eq!(four.points, pts);
        let three = decode_packed("p", &encode_packed(&pts, 3), 2, 3, LIMITS).unwrap();
        assert_eq!(three.points[1], [-4.0, 5.5, 6.0, 0.0]);
    }

    #[test]
    fn packed_rejections_name_the_problem() {
        let pts = vec![[1.0, 2.0, 3.0, 0.5]];
        let bytes = encode_packed(&pts, 4);
        assert!(err(decode_packed("frame.points", &bytes, 2, 4, LIMITS)).contains("16 bytes"));
        assert!(err(decode_packed("frame.points", &bytes, 1, 5, LIMITS)).contains("point_dim"));
        assert!(err(decode_packed("frame.points", &[], 0, 4, LIMITS)).contains("empty"));
        let many = encode_packed(&[[0.0; 4]; 11], 3);
        assert!(err(decode_packed("frame.points", &many, 11, 3, LIMITS)).contains("limit of 10"));
        let nan = encode_packed(&[[1.0, f32::NAN, 0.0, 0.0]], 4);
        let m = err(decode_packed("frame.points", &nan, 1, 4, LIMITS));
        assert!(m.contains("point 0") && m.contains("non-finite y"), "{m}");
        let inf = encode_packed(&[[0.0, 0.0, 0.0, f32::INFINITY]], 4);
        assert!(err(decode_packed("f", &inf, 1, 4, LIMITS)).contains("intensity"));
    }

    fn box_error(b: Box3) -> String {
        match validate_box("start.init_box", b, LIMITS) {
            Err(ServiceError::InvalidArgument(m)) => m,
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }

    #[test]
    fn boxes_need_a_physical_size_position_and_heading() {
        let good = Box3::new([1.0, 2.0, 3.0], [4.0, 1.7, 1.5], 0.1);
        assert!(validate_box("b", good, LIMITS).is_ok());
        let flat = Box3::new([1.0, 2.0, 3.0], [4.0, 0.0, 1.5], 0.1);
        assert!(box_error(flat).contains("init_box.w"));
        let nan = Box3::new([f64::NAN, 2.0, 3.0], [4.0, 1.0, 1.5], 0.1);
        assert!(box_error(nan).contains("not finite"));
        // The sizes and positions that once exhausted memory or answered INTERNAL.
        let huge = Box3::new([0.0, 0.0, 0.0], [1.0e5, 1.0e5, 1.5], 0.0);
        let m = box_error(huge);
        assert!(
            m.contains("init_box.l = 100000 m") && m.contains("--max-box-size"),
            "{m}"
        );
        let tiny = Box3::new([0.0, 0.0, 0.0], [1.0e-30, 1.0, 1.5], 0.0);
        assert!(box_error(tiny).contains("init_box.l"));
        let far = Box3::new([0.0, -1.0e30, 0.0], [4.0, 1.7, 1.5], 0.0);
        let m = box_error(far);
        assert!(m.contains("init_box.y") && m.contains("±500 m"), "{m}");
        let spun = Box3::new([0.0, 0.0, 0.0], [4.0, 1.7, 1.5], 1.0e300);
        assert!(box_error(spun).contains("init_box.yaw"));
        let edge = Box3::new([500.0, -500.0, 0.0], [30.0, 0.01, 1.5], -MAX_ABS_YAW);
        assert!(
            validate_box("b", edge, LIMITS).is_ok(),
            "the limits themselves are allowed"
        );
    }

    #[test]
    fn top_k_is_bounded_by_the_candidate_limit() {
        assert_eq!(validate_top_k("top_k", 16), Ok(16));
        assert!(validate_top_k("top_k", MAX_SESSION_CANDIDATES).is_ok());
        match validate_top_k("frame.top_k", 4_000_000_000) {
            Err(ServiceError::InvalidArgument(m)) => assert!(m.contains("frame.top_k"), "{m}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn session_ids_are_url_safe() {
        assert!(validate_session_id("car-0007_a").is_ok());
        assert!(validate_session_id("").is_err());
        assert!(validate_session_id("a b").is_err());
        assert!(validate_session_id("a/b").is_err());
        assert!(validate_session_id(&"x".repeat(129)).is_err());
    }
}
