//! The REST API's JSON request bodies, parsed without holding more than the limits allow: the
//! points of a body are read row by row into the frame's own buffer (or, packed, checked for
//! their announced size before the base64 is decoded), and the row past the point limit stops
//! the parse. A generic parse of `[[x, y, z], ...]` would first build a tree of every value —
//! tens of bytes per number — and only then see how many there were.

use std::fmt;

use base64::Engine as _;
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use crate::geometry::{Box3, PointCloud};

use super::error::ServiceError;
use super::grpc::{check_target_count, parse_class, target_from_proto};
use super::input::{
    InputLimits, MAX_ROW_VALUES, RowsBuilder, decode_packed, packed_len, parse_choice,
    session_candidates, validate_box, validate_session_id, validate_target_id, validate_top_k,
};
use super::proto;
use super::service::{FrameInput, StartInput};
use super::target_input::{TargetInput, TargetSettings};

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JsonBox {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub l: f64,
    pub w: f64,
    pub h: f64,
    pub yaw: f64,
}

impl From<&Box3> for JsonBox {
    fn from(b: &Box3) -> JsonBox {
        JsonBox {
            x: b.x,
            y: b.y,
            z: b.z,
            l: b.l,
            w: b.w,
            h: b.h,
            yaw: b.yaw,
        }
    }
}

impl JsonBox {
    fn into_proto(self) -> proto::Box3D {
        proto::Box3D {
            x: self.x,
            y: self.y,
            z: self.z,
            l: self.l,
            w: self.w,
            h: self.h,
            yaw: self.yaw,
        }
    }

    fn validate(self, field: &str, limits: InputLimits) -> Result<Box3, ServiceError> {
        let b = Box3::new([self.x, self.y, self.z], [self.l, self.w, self.h], self.yaw);
        validate_box(field, b, limits)
    }
}

/// `POST /v1/sessions`. The points stay raw text until [`parse_points`] reads them.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CreateSessionBody<'a> {
    session_id: Option<String>,
    object_class: Option<String>,
    /// A single-target session's box; a multi-target session gives `targets` instead.
    init_box: Option<JsonBox>,
    #[serde(borrow)]
    init_points: &'a RawValue,
    seed: Option<u64>,
    #[serde(default)]
    top_k: u32,
    /// Per-session tracker settings (CLI spellings); unset ones take the server's.
    search: Option<String>,
    candidates: Option<u32>,
    aggregation: Option<String>,
    scorer: Option<String>,
    reacquire: Option<String>,
    /// A multi-target session's targets (the settings above become their defaults).
    targets: Option<Vec<JsonTarget>>,
    /// A multi-target session with no targets yet.
    #[serde(default)]
    multi_target: bool,
}

/// One target of a multi-target session as it joins (the gRPC `Target`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JsonTarget {
    pub target_id: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_class: Option<String>,
    pub init_box: JsonBox,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top_k: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub search: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub candidates: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aggregation: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scorer: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reacquire: Option<String>,
}

impl JsonTarget {
    /// The gRPC message of the same target, checked by the same code.
    fn into_proto(self) -> proto::Target {
        proto::Target {
            target_id: self.target_id,
            object_class: self.object_class.unwrap_or_default(),
            init_box: Some(self.init_box.into_proto()),
            seed: self.seed,
            top_k: self.top_k,
            search: self.search,
            candidates: self.candidates,
            aggregation: self.aggregation,
            scorer: self.scorer,
            reacquire: self.reacquire,
        }
    }
}

/// A multi-target frame's oracle box for one target.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JsonTargetOracle {
    pub target_id: String,
    pub oracle_box: JsonBox,
}

/// `POST /v1/sessions/{id}/frames`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameBody<'a> {
    seq: u64,
    #[serde(default)]
    timestamp_us: i64,
    #[serde(borrow)]
    points: &'a RawValue,
    top_k: Option<u32>,
    /// A multi-target session's changes on this frame.
    #[serde(default)]
    drop_targets: Vec<String>,
    #[serde(default)]
    add_targets: Vec<JsonTarget>,
    #[serde(default)]
    target_oracles: Vec<JsonTargetOracle>,
    #[serde(default)]
    hold_targets: Vec<String>,
}

fn malformed(e: serde_json::Error) -> ServiceError {
    ServiceError::InvalidArgument(format!("malformed JSON body: {e}"))
}

/// A validated start from a `POST /v1/sessions` body.
pub fn parse_create_body(body: &[u8], limits: InputLimits) -> Result<StartInput, ServiceError> {
    let b: CreateSessionBody<'_> = serde_json::from_slice(body).map_err(malformed)?;
    if let Some(id) = &b.session_id {
        validate_session_id(id)?;
    }
    let targets = b.targets.unwrap_or_default();
    let multi_target = b.multi_target || !targets.is_empty();
    check_target_count("targets", targets.len(), limits)?;
    let targets = match (multi_target, b.init_box) {
        (true, Some(_)) => {
            return Err(ServiceError::InvalidArgument(
                "init_box is set beside targets: a multi-target session's boxes are its targets' init_box; leave init_box out".to_string(),
            ));
        }
        (true, None) => targets
            .into_iter()
            .enumerate()
            .map(|(i, t)| target_from_proto(&format!("targets[{i}]"), t.into_proto(), limits))
            .collect::<Result<Vec<_>, _>>()?,
        (false, Some(init_box)) => vec![TargetInput {
            id: String::new(),
            init_box: init_box.validate("init_box", limits)?,
            settings: TargetSettings::default(),
        }],
        (false, None) => {
            return Err(ServiceError::InvalidArgument(
                "init_box is missing: give the object's box in the first frame, or `targets` for a multi-target session".to_string(),
            ));
        }
    };
    Ok(StartInput {
        points: parse_points("init_points", b.init_points, limits)?,
        settings: TargetSettings {
            class: parse_class("object_class", b.object_class.as_deref().unwrap_or(""))?,
            seed: b.seed,
            top_k: Some(validate_top_k("top_k", b.top_k)?),
            search: parse_choice("search", b.search.as_deref())?,
            candidates: b.candidates.map(session_candidates).transpose()?,
            aggregation: parse_choice("aggregation", b.aggregation.as_deref())?,
            scorer: parse_choice("scorer", b.scorer.as_deref())?,
            reacquire: parse_choice("reacquire", b.reacquire.as_deref())?,
        },
        targets,
        multi_target,
        session_id: b.session_id,
    })
}

/// A validated frame from a `POST /v1/sessions/{id}/frames` body.
pub fn parse_frame_body(body: &[u8], limits: InputLimits) -> Result<FrameInput, ServiceError> {
    let b: FrameBody<'_> = serde_json::from_slice(body).map_err(malformed)?;
    check_target_count("add_targets", b.add_targets.len(), limits)?;
    check_target_count("drop_targets", b.drop_targets.len(), limits)?;
    check_target_count("target_oracles", b.target_oracles.len(), limits)?;
    check_target_count("hold_targets", b.hold_targets.len(), limits)?;
    for (field, ids) in [
        ("drop_targets", &b.drop_targets),
        ("hold_targets", &b.hold_targets),
    ] {
        for id in ids {
            validate_target_id(field, id)?;
        }
    }
    let add_targets = b
        .add_targets
        .into_iter()
        .enumerate()
        .map(|(i, t)| target_from_proto(&format!("add_targets[{i}]"), t.into_proto(), limits))
        .collect::<Result<Vec<_>, _>>()?;
    let target_oracles = b
        .target_oracles
        .into_iter()
        .enumerate()
        .map(|(i, o)| {
            validate_target_id(&format!("target_oracles[{i}].target_id"), &o.target_id)?;
            let field = format!("target_oracles[{i}].oracle_box");
            Ok((o.target_id, o.oracle_box.validate(&field, limits)?))
        })
        .collect::<Result<Vec<_>, ServiceError>>()?;
    Ok(FrameInput {
        seq: b.seq,
        timestamp_us: b.timestamp_us,
        points: parse_points("points", b.points, limits)?,
        top_k: b.top_k.map(|k| validate_top_k("top_k", k)).transpose()?,
        oracle: None,
        drop_targets: b.drop_targets,
        add_targets,
        target_oracles,
        hold_targets: b.hold_targets,
    })
}

/// Points as JSON rows `[[x, y, z(, intensity)], ...]`, or packed:
/// `{"data": base64 of little-endian f32 rows, "num_points": N, "point_dim": 3 | 4}`.
fn parse_points(
    field: &str,
    raw: &RawValue,
    limits: InputLimits,
) -> Result<PointCloud, ServiceError> {
    let mut refusal = None;
    let mut parser = serde_json::Deserializer::from_str(raw.get());
    let seed = PointsSeed {
        field,
        limits,
        refusal: &mut refusal,
    };
    let parsed = seed.deserialize(&mut parser);
    // A refusal of our own (limit, dimension, non-finite value) is the message the client
    // needs; the parser's error around it only says where it stopped.
    parsed.map_err(|e| {
        refusal.unwrap_or_else(|| ServiceError::InvalidArgument(format!("{field}: {e}")))
    })
}

struct PointsSeed<'s> {
    field: &'s str,
    limits: InputLimits,
    refusal: &'s mut Option<ServiceError>,
}

impl PointsSeed<'_> {
    fn refuse<E: de::Error>(self, e: ServiceError) -> E {
        let error = E::custom(&e);
        *self.refusal = Some(e);
        error
    }
}

impl<'de> DeserializeSeed<'de> for PointsSeed<'_> {
    type Value = PointCloud;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<PointCloud, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for PointsSeed<'_> {
    type Value = PointCloud;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(
            "an array of [x, y, z(, intensity)] rows, or {\"data\": base64, \"num_points\": N, \"point_dim\": 3 or 4}",
        )
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<PointCloud, A::Error> {
        let mut rows = RowsBuilder::new(self.field, self.limits);
        while let Some((values, len)) = seq.next_element_seed(RowSeed)? {
            if let Err(e) = rows.push(values, len) {
                return Err(self.refuse(e));
            }
        }
        rows.finish().map_err(|e| self.refuse(e))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<PointCloud, A::Error> {
        let (mut data, mut num_points, mut point_dim) = (None::<String>, None, None);
        while let Some(key) = map.next_key::<PackedField>()? {
            let duplicate = match key {
                PackedField::Data => data.replace(map.next_value()?).is_some(),
                PackedField::NumPoints => num_points.replace(map.next_value()?).is_some(),
                PackedField::PointDim => point_dim.replace(map.next_value()?).is_some(),
            };
            if duplicate {
                return Err(de::Error::custom(format_args!("duplicate field `{key:?}`")));
            }
        }
        let data = data.ok_or_else(|| de::Error::missing_field("data"))?;
        let num_points: u32 = num_points.ok_or_else(|| de::Error::missing_field("num_points"))?;
        let point_dim: u32 = point_dim.ok_or_else(|| de::Error::missing_field("point_dim"))?;
        let field = self.field;
        let limits = self.limits;
        let decoded = decode_base64_points(field, &data, num_points, point_dim, limits);
        decoded.map_err(|e| self.refuse(e))
    }
}

/// Checks the count and dimension, then that the text is exactly as long as their base64,
/// before decoding: what is decoded never exceeds what the limits allow.
fn decode_base64_points(
    field: &str,
    data: &str,
    num_points: u32,
    point_dim: u32,
    limits: InputLimits,
) -> Result<PointCloud, ServiceError> {
    let bytes = packed_len(field, num_points.into(), point_dim.into(), limits)?;
    let encoded = bytes.div_ceil(3) * 4;
    if data.len() != encoded {
        return Err(ServiceError::InvalidArgument(format!(
            "{field}.data has {} base64 characters but num_points × point_dim × 4 = {bytes} bytes take {encoded}",
            data.len()
        )));
    }
    let decoded = base64::engine::general_purpose::STANDARD
        .decode(data)
        .map_err(|e| {
            ServiceError::InvalidArgument(format!("{field}.data is not valid base64: {e}"))
        })?;
    decode_packed(field, &decoded, num_points, point_dim, limits)
}

#[derive(Debug, Deserialize)]
#[serde(field_identifier, rename_all = "snake_case")]
enum PackedField {
    Data,
    NumPoints,
    PointDim,
}

/// One row: its first [`MAX_ROW_VALUES`] numbers and how many it had (extra ones are skipped,
/// not stored, and refused by the row's dimension check).
struct RowSeed;

impl<'de> DeserializeSeed<'de> for RowSeed {
    type Value = ([f64; MAX_ROW_VALUES], usize);

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for RowSeed {
    type Value = ([f64; MAX_ROW_VALUES], usize);

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a point row [x, y, z(, intensity)]")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut values = [0.0; MAX_ROW_VALUES];
        let mut len = 0;
        while len < MAX_ROW_VALUES {
            match seq.next_element::<f64>()? {
                Some(v) => values[len] = v,
                None => return Ok((values, len)),
            }
            len += 1;
        }
        while seq.next_element::<IgnoredAny>()?.is_some() {
            len = len.saturating_add(1);
        }
        Ok((values, len))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::input::encode_packed;

    const LIMITS: InputLimits = InputLimits {
        max_points: 10,
        max_box_size_m: 30.0,
        max_box_position_m: 500.0,
        max_targets: 8,
    };

    fn frame(points: &str) -> Result<FrameInput, ServiceError> {
        parse_frame_body(
            format!(r#"{{"seq": 1, "points": {points}}}"#).as_bytes(),
            LIMITS,
        )
    }

    fn refusal(points: &str) -> String {
        match frame(points) {
            Err(ServiceError::InvalidArgument(m)) => m,
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }

    #[test]
    fn rows_and_packed_give_the_same_points() {
        let rows = frame("[[1, 2, 3, 0.5], [-4, 5.5, 6, 0.25]]")
            .unwrap()
            .points;
        let pts = [[1.0, 2.0, 3.0, 0.5], [-4.0, 5.5, 6.0, 0.25]];
        assert_eq!(rows.points, pts);
        let data = base64::engine::general_purpose::STANDARD.encode(encode_packed(&pts, 4));
        let packed = frame(&format!(
            r#"{{"data": "{data}", "num_points": 2, "point_dim": 4}}"#
        ))
        .unwrap()
        .points;
        assert_eq!(packed.points, pts);
        let three = frame("[[1, 2, 3]]").unwrap().points;
        assert_eq!(three.points, [[1.0, 2.0, 3.0, 0.0]]);
    }

    #[test]
    fn rows_need_a_consistent_dim_and_finite_values() {
        let m = refusal("[[1, 2, 3], [4, 5]]");
        assert!(
            m.contains("points: point 1 has 2 values but point 0 has 3"),
            "{m}"
        );
        assert!(refusal("[[1, 2]]").contains("point_dim"));
        assert!(refusal("[[1, 2, 3, 4, 5, 6]]").contains("got 6"));
        assert!(refusal("[]").contains("empty"));
        assert!(refusal(r#"[[1, "x", 3]]"#).starts_with("points: invalid type"));
        assert!(refusal("[[1, 2, 1e999]]").starts_with("points:"));
    }

    #[test]
    fn the_row_past_the_limit_stops_the_parse() {
        let eleven = ["[0, 0, 0]"; 11].join(",");
        let m = refusal(&format!("[{eleven}]"));
        assert_eq!(m, "points has more than the server's limit of 10 points");
        let ten = ["[0, 0, 0]"; 10].join(",");
        assert_eq!(frame(&format!("[{ten}]")).unwrap().points.len(), 10);
    }

    #[test]
    fn packed_sizes_are_checked_before_decoding() {
        let m = refusal(r#"{"data": "AAAA", "num_points": 11, "point_dim": 3}"#);
        assert!(m.contains("limit of 10"), "{m}");
        let m = refusal(r#"{"data": "AAAAAAAA", "num_points": 1, "point_dim": 3}"#);
        assert!(
            m.contains("8 base64 characters") && m.contains("take 16"),
            "{m}"
        );
        let m = refusal(r#"{"data": "!!!!!!!!!!!!!!!!", "num_points": 1, "point_dim": 3}"#);
        assert!(m.contains("not valid base64"), "{m}");
        let m = refusal(r#"{"data": "", "num_points": 1}"#);
        assert!(m.contains("point_dim"), "{m}");
        let m = refusal(r#"{"data": "", "num_points": 1, "point_dim": 3, "extra": 1}"#);
        assert!(m.contains("extra"), "{m}");
    }

    #[test]
    fn create_bodies_are_validated_whole() {
        let body = r#"{"session_id": "a b", "init_box": {"x":0,"y":0,"z":0,"l":4,"w":2,"h":1.5,"yaw":0}, "init_points": [[0,0,0]]}"#;
        match parse_create_body(body.as_bytes(), LIMITS) {
            Err(ServiceError::InvalidArgument(m)) => assert!(m.contains("session_id"), "{m}"),
            other => panic!("{other:?}"),
        }
        let ok = body.replace("a b", "car-1");
        let start = parse_create_body(ok.as_bytes(), LIMITS).unwrap();
        assert_eq!(start.session_id.as_deref(), Some("car-1"));
        assert_eq!(start.points.len(), 1);
        let unknown = ok
            .replace("\"seed\"", "\"sed\"")
            .replace("}, \"init_points", ", \"q\": 1}, \"init_points");
        assert!(parse_create_body(unknown.as_bytes(), LIMITS).is_err());
        match parse_create_body(b"{", LIMITS) {
            Err(ServiceError::InvalidArgument(m)) => {
                assert!(m.starts_with("malformed JSON body"), "{m}")
            }
            other => panic!("{other:?}"),
        }
    }
}
