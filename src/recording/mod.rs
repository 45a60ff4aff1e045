//! Recordings of a track for robotics viewers: an MCAP file (Foxglove's open container) with
//! JSON-encoded messages on three topics — `/lidar` (`foxglove.PointCloud`), `/boxes`
//! (`foxglove.SceneUpdate`: ground truth, prediction and candidates as cubes) and
//! `/track/score` (the frame's score, IoU and distance, for a plot) — on one timeline.
//!
//! MCAP rather than Rerun's `.rrd`: the `mcap` crate is small and its container and Foxglove's
//! schemas are open and stable, whereas `.rrd` ties a file to the Rerun SDK version that wrote
//! it and the SDK would add hundreds of crates to the build.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use base64::Engine;
use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};
use crate::picture::{PALETTE, colour};

/// The topics, in the order each frame writes them.
pub const TOPICS: [&str; 3] = ["/lidar", "/boxes", "/track/score"];
/// The frame every message is expressed in.
pub const FRAME_ID: &str = "velodyne";
/// Time between frames on the timeline (KITTI's 10 Hz).
pub const FRAME_PERIOD_NS: u64 = 100_000_000;

const POINT_CLOUD_SCHEMA: &str = include_str!("schemas/PointCloud.json");
const SCENE_UPDATE_SCHEMA: &str = include_str!("schemas/SceneUpdate.json");
const TRACK_SCORE_SCHEMA: &str = include_str!("schemas/TrackScore.json");

/// One frame of a track.
#[derive(Debug, Clone, Copy)]
pub struct RecordedFrame<'a> {
    pub frame: u32,
    pub points: &'a PointCloud,
    pub ground_truth: Option<&'a Box3>,
    pub prediction: &'a Box3,
    /// Scored candidates (any subset, e.g. the best few).
    pub candidates: &'a [(Box3, f64)],
    pub score: Option<f64>,
    pub iou3d: Option<f64>,
    pub distance: Option<f64>,
    /// How many candidates the tracker scored (may exceed `candidates.len()`).
    pub num_candidates: usize,
}

/// An MCAP file being written; [`Recording::finish`] writes its summary.
pub struct Recording<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: [u16; 3],
    sequence: u32,
}

fn mcap_error(e: mcap::McapError) -> Error {
    Error::InvalidArgument(format!("cannot write the MCAP recording: {e}"))
}

impl<W: Write + Seek> Recording<W> {
    pub fn new(out: W) -> Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(out)
            .map_err(mcap_error)?;
        let mut channel = |name: &str, schema: &str, topic: &str| -> Result<u16> {
            let id = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(mcap_error)?;
            writer
                .add_channel(id, topic, "json", &BTreeMap::new())
                .map_err(mcap_error)
        };
        let channels = [
            channel("foxglove.PointCloud", POINT_CLOUD_SCHEMA, TOPICS[0])?,
            channel("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA, TOPICS[1])?,
            channel("bevtrack.TrackScore", TRACK_SCORE_SCHEMA, TOPICS[2])?,
        ];
        Ok(Recording {
            writer,
            channels,
            sequence: 0,
        })
    }

    /// Writes the frame's three messages at its place on the timeline.
    pub fn frame(&mut self, f: &RecordedFrame<'_>) -> Result<()> {
        let time_ns = u64::from(f.frame) * FRAME_PERIOD_NS;
        let stamp = json!({ "sec": time_ns / 1_000_000_000, "nsec": time_ns % 1_000_000_000 });
        let messages = [
            point_cloud(f.points, &stamp),
            scene_update(f, &stamp),
            json!({
                "frame": f.frame,
                "score": f.score,
                "iou3d": f.iou3d,
                "distance": f.distance,
                "candidates": f.num_candidates,
            }),
        ];
        for (channel, message) in self.channels.iter().zip(messages) {
            let data = serde_json::to_vec(&message)
                .map_err(|e| Error::InvalidArgument(format!("cannot encode a message: {e}")))?;
            let header = mcap::records::MessageHeader {
                channel_id: *channel,
                sequence: self.sequence,
                log_time: time_ns,
                publish_time: time_ns,
            };
            self.writer
                .write_to_known_channel(&header, &data)
                .map_err(mcap_error)?;
            self.sequence += 1;
        }
        Ok(())
    }

    /// Writes the summary (message counts, indexes) and the footer.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().map_err(mcap_error)?;
        Ok(())
    }
}

fn point_cloud(points: &PointCloud, stamp: &Value) -> Value {
    let mut bytes = Vec::with_capacity(points.len() * 16);
    for p in &points.points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let field = |name: &str, offset: u32| json!({ "name": name, "offset": offset, "type": 7 });
    json!({
        "timestamp": stamp,
        "frame_id": FRAME_ID,
        "pose": identity_pose(),
        "point_stride": 16,
        "fields": [field("x", 0), field("y", 4), field("z", 8), field("intensity", 12)],
        "data": base64::engine::general_purpose::STANDARD.encode(bytes),
    })
}

fn identity_pose() -> Value {
    json!({
        "position": { "x": 0.0, "y": 0.0, "z": 0.0 },
        "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 },
    })
}

fn scene_update(f: &RecordedFrame<'_>, stamp: &Value) -> Value {
    let (lo, hi) = f
        .candidates
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
            (lo.min(c.1), hi.max(c.1))
        });
    let candidate_cubes: Vec<Value> = f
        .candidates
        .iter()
        .map(|(b, s)| {
            let level = if hi > lo { (s - lo) / (hi - lo) } else { 1.0 };
            let step = (level * f64::from(colour::CANDIDATE_LEVELS - 1)).round() as u8;
            cube(b, colour::CANDIDATES + step, 0.25)
        })
        .collect();
    let entity = |id: &str, cubes: Vec<Value>| {
        json!({
            "timestamp": stamp,
            "frame_id": FRAME_ID,
            "id": id,
            "lifetime": { "sec": 0, "nsec": 0 },
            "frame_locked": false,
            "metadata": [],
            "cubes": cubes,
        })
    };
    let mut entities = vec![
        entity(
            "prediction",
            vec![cube(f.prediction, colour::PREDICTION, 0.5)],
        ),
        entity("candidates", candidate_cubes),
    ];
    if let Some(gt) = f.ground_truth {
        entities.push(entity(
            "ground_truth",
            vec![cube(gt, colour::GROUND_TRUTH, 0.5)],
        ));
    }
    json!({ "deletions": [], "entities": entities })
}

/// A box as a Foxglove cube of palette colour `index`.
fn cube(b: &Box3, index: u8, alpha: f64) -> Value {
    let [r, g, bl] = PALETTE[usize::from(index) % PALETTE.len()].map(|c| f64::from(c) / 255.0);
    let (s, c) = (0.5 * b.yaw).sin_cos();
    json!({
        "pose": {
            "position": { "x": b.x, "y": b.y, "z": b.z },
            "orientation": { "x": 0.0, "y": 0.0, "z": s, "w": c },
        },
        "size": { "x": b.l, "y": b.w, "z": b.h },
        "color": { "r": r, "g": g, "b": bl, "a": alpha },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_reads_back_with_its_topics_and_message_counts() {
        let mut out = std::io::Cursor::new(Vec::new());
        let mut rec = Recording::new(&mut out).expect("recording");
        let points = PointCloud::new(vec![[1.0, 2.0, 3.0, 0.5], [4.0, 5.0, 6.0, 0.0]]);
        let b = Box3::new([1.0, 2.0, 0.0], [4.0, 2.0, 1.5], 0.3);
        for frame in 0..5 {
            rec.frame(&RecordedFrame {
                frame,
                points: &points,
                ground_truth: Some(&b),
                prediction: &b,
                candidates: &[(b, 1.0), (b.offset(1.0, 0.0, 0.0, 0.0), 0.5)],
                score: (frame > 0).then_some(0.9),
                iou3d: Some(1.0),
                distance: Some(0.0),
                num_candidates: 147,
            })
            .expect("frame");
        }
        rec.finish().expect("finish");
        let bytes = out.into_inner();
        let mut counts = BTreeMap::new();
        let mut last_cloud = None;
        for message in mcap::MessageStream::new(&bytes).expect("stream") {
            let message = message.expect("message");
            *counts.entry(message.channel.topic.clone()).or_insert(0) += 1;
            if message.channel.topic == "/lidar" {
                last_cloud = Some(serde_json::from_slice::<Value>(&message.data).expect("json"));
            }
        }
        assert_eq!(counts.values().sum::<i32>(), 15);
        assert!(
            TOPICS.iter().all(|t| counts.get(*t) == Some(&5)),
            "{counts:?}"
        );
        let data = last_cloud.expect("a cloud")["data"]
            .as_str()
            .map(str::to_string);
        let decoded = base64::engine::general_purpose::STANDARD
            .decode(data.expect("data"))
            .expect("base64");
        assert_eq!(decoded.len(), 32);
        assert_eq!(
            f32::from_le_bytes([decoded[16], decoded[17], decoded[18], decoded[19]]),
            4.0
        );
    }
}
