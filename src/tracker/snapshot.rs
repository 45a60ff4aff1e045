//! A [`TrackerState`] as bytes: protobuf (prost), points as packed little-endian `f32`, so a
//! car's track of 8,192 model points is about 130 KB. Reading one back checks every field
//! against the settings it will run under and names what is wrong: a snapshot comes from a
//! store another process wrote, and a corrupt one must fail its session, never the server.
//! The version lives in the envelope that carries this message (the server's session record).

use prost::Message;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::confidence::FeatureState;
use super::lost::LostMonitor;
use super::model::{ModelAggregator, ModelParts};
use super::watch::{Anchor, LostWatch};
use super::{
    Aggregation, GeneratorState, KalmanState, ParticleState, ScorerKind, SearchKind, TrackState,
    TrackerConfig, TrackerOptions, TrackerState, cli_name,
};
use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};

/// The most particles or candidates a snapshot's generator state may hold.
pub const MAX_GENERATOR_SAMPLES: usize = 1 << 16;

#[derive(Clone, PartialEq, Message)]
pub struct TrackMessage {
    #[prost(message, optional, tag = "1")]
    pub options: Option<OptionsMessage>,
    /// x, y, z, l, w, h, yaw.
    #[prost(double, repeated, tag = "2")]
    pub last_box: Vec<f64>,
    #[prost(message, optional, tag = "3")]
    pub rng: Option<RngMessage>,
    #[prost(message, optional, tag = "4")]
    pub model: Option<ModelMessage>,
    #[prost(oneof = "GeneratorMessage", tags = "5, 6")]
    pub generator: Option<GeneratorMessage>,
    #[prost(message, optional, tag = "7")]
    pub watch: Option<WatchMessage>,
}

#[derive(Clone, PartialEq, Message)]
pub struct OptionsMessage {
    #[prost(string, tag = "1")]
    pub search: String,
    #[prost(uint64, tag = "2")]
    pub candidates: u64,
    #[prost(string, tag = "3")]
    pub aggregation: String,
    #[prost(string, tag = "4")]
    pub scorer: String,
}

/// A ChaCha8 generator: its seed, stream and position in the stream.
#[derive(Clone, PartialEq, Message)]
pub struct RngMessage {
    #[prost(bytes = "vec", tag = "1")]
    pub seed: Vec<u8>,
    #[prost(uint64, tag = "2")]
    pub stream: u64,
    #[prost(uint64, tag = "3")]
    pub word_pos_high: u64,
    #[prost(uint64, tag = "4")]
    pub word_pos_low: u64,
}

/// The model's stored crops (points as x, y, z, reflectance `f32` rows).
#[derive(Clone, PartialEq, Message)]
pub struct ModelMessage {
    #[prost(bytes = "vec", tag = "1")]
    pub first: Vec<u8>,
    #[prost(bytes = "vec", tag = "2")]
    pub previous: Vec<u8>,
    #[prost(bytes = "vec", tag = "3")]
    pub reservoir: Vec<u8>,
    #[prost(uint64, tag = "4")]
    pub seen: u64,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum GeneratorMessage {
    #[prost(message, tag = "5")]
    Kalman(KalmanMessage),
    #[prost(message, tag = "6")]
    Particle(ParticleMessage),
}

#[derive(Clone, PartialEq, Message)]
pub struct KalmanMessage {
    #[prost(double, tag = "1")]
    pub sum_w: f64,
    #[prost(double, repeated, tag = "2")]
    pub sum_wx: Vec<f64>,
    /// Row-major 3 × 3.
    #[prost(double, repeated, tag = "3")]
    pub sum_wxx: Vec<f64>,
    #[prost(uint64, tag = "4")]
    pub samples: u64,
    #[prost(message, optional, tag = "5")]
    pub rng: Option<RngMessage>,
}

#[derive(Clone, PartialEq, Message)]
pub struct ParticleMessage {
    /// Three per particle: dx, dy, dyaw.
    #[prost(double, repeated, tag = "1")]
    pub particles: Vec<f64>,
    #[prost(double, repeated, tag = "2")]
    pub weights: Vec<f64>,
    #[prost(message, optional, tag = "3")]
    pub rng: Option<RngMessage>,
}

#[derive(Clone, PartialEq, Message)]
pub struct WatchMessage {
    #[prost(double, optional, tag = "1")]
    pub score_mean: Option<f64>,
    #[prost(double, optional, tag = "2")]
    pub proposal_mean: Option<f64>,
    #[prost(double, optional, tag = "3")]
    pub points_mean: Option<f64>,
    /// Empty, or the last motion's dx, dy.
    #[prost(double, repeated, tag = "4")]
    pub last_motion: Vec<f64>,
    #[prost(uint64, tag = "5")]
    pub first_points: u64,
    #[prost(uint64, tag = "6")]
    pub frames: u64,
    /// TRACKING, LOST or REACQUIRED.
    #[prost(string, tag = "7")]
    pub state: String,
    #[prost(uint32, tag = "8")]
    pub low_run: u32,
    #[prost(uint32, tag = "9")]
    pub high_run: u32,
    /// The last trusted box (7 values, or none), its velocity (dx, dy per frame) and age.
    #[prost(double, repeated, tag = "10")]
    pub anchor_box: Vec<f64>,
    #[prost(double, repeated, tag = "11")]
    pub anchor_velocity: Vec<f64>,
    #[prost(uint32, tag = "12")]
    pub anchor_since: u32,
    #[prost(uint32, tag = "13")]
    pub lost_steps: u32,
}

fn bad(message: impl Into<String>) -> Error {
    Error::Snapshot(message.into())
}

fn kind_of<T: clap::ValueEnum>(field: &str, name: &str) -> Result<T> {
    T::from_str(name, false)
        .map_err(|_| bad(format!("{field} {name:?} is not one this server knows")))
}

/// A box as the snapshots store it: x, y, z, l, w, h, yaw.
pub fn box_values(b: &Box3) -> Vec<f64> {
    vec![b.x, b.y, b.z, b.l, b.w, b.h, b.yaw]
}

/// The box [`box_values`] stored, refused (naming `field`) unless it is 7 finite values.
pub fn box_of(field: &str, v: &[f64]) -> Result<Box3> {
    let [x, y, z, l, w, h, yaw] = v else {
        return Err(bad(format!("{field} holds {} values, not 7", v.len())));
    };
    let b = Box3 {
        x: *x,
        y: *y,
        z: *z,
        l: *l,
        w: *w,
        h: *h,
        yaw: *yaw,
    };
    if !b.is_finite() {
        return Err(bad(format!("{field} is not finite: {b:?}")));
    }
    Ok(b)
}

fn finite(field: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(bad(format!("{field}[{i}] is not finite"))),
        None => Ok(()),
    }
}

fn fixed<const N: usize>(field: &str, values: &[f64]) -> Result<[f64; N]> {
    finite(field, values)?;
    values
        .try_into()
        .map_err(|_| bad(format!("{field} holds {} values, not {N}", values.len())))
}

fn rng_message(rng: &ChaCha8Rng) -> RngMessage {
    let pos = rng.get_word_pos();
    RngMessage {
        seed: rng.get_seed().to_vec(),
        stream: rng.get_stream(),
        word_pos_high: (pos >> 64) as u64,
        word_pos_low: pos as u64,
    }
}

fn rng_of(field: &str, m: Option<&RngMessage>) -> Result<ChaCha8Rng> {
    let m = m.ok_or_else(|| bad(format!("{field} is missing")))?;
    let seed: [u8; 32] = m
        .seed
        .as_slice()
        .try_into()
        .map_err(|_| bad(format!("{field}.seed holds {} bytes, not 32", m.seed.len())))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(m.stream);
    rng.set_word_pos((u128::from(m.word_pos_high) << 64) | u128::from(m.word_pos_low));
    Ok(rng)
}

fn points_bytes(cloud: &PointCloud) -> Vec<u8> {
    cloud
        .points
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

fn points_of(field: &str, bytes: &[u8], max: usize) -> Result<PointCloud> {
    if !bytes.len().is_multiple_of(16) {
        return Err(bad(format!(
            "{field} holds {} bytes, not a whole number of 16-byte points",
            bytes.len()
        )));
    }
    let n = bytes.len() / 16;
    if n > max {
        return Err(bad(format!("{field} holds {n} points, more than {max}")));
    }
    let points: Vec<[f32; 4]> = bytes
        .chunks_exact(16)
        .map(|p| {
            let v = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
            [v(0), v(4), v(8), v(12)]
        })
        .collect();
    if let Some(i) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(bad(format!("{field} point {i} is not finite")));
    }
    Ok(PointCloud { points })
}

fn state_name(s: TrackState) -> String {
    s.as_str().to_string()
}

fn state_of(name: &str) -> Result<TrackState> {
    [
        TrackState::Tracking,
        TrackState::Lost,
        TrackState::Reacquired,
    ]
    .into_iter()
    .find(|s| s.as_str() == name)
    .ok_or_else(|| {
        bad(format!(
            "watch.state {name:?} is not TRACKING, LOST or REACQUIRED"
        ))
    })
}

impl TrackerState {
    /// The state as protobuf bytes.
    pub fn encode(&self) -> Vec<u8> {
        self.to_message().encode_to_vec()
    }

    /// The state `bytes` hold, checked against the settings it will run under (`config`:
    /// the model cap, the candidate bounds of the search); `max_crop_points` bounds each
    /// stored crop.
    pub fn decode(bytes: &[u8], config: &TrackerConfig, max_crop_points: usize) -> Result<Self> {
        let message = TrackMessage::decode(bytes)
            .map_err(|e| bad(format!("the tracker state does not parse: {e}")))?;
        Self::from_message(&message, config, max_crop_points)
    }

    pub fn to_message(&self) -> TrackMessage {
        let o = &self.options;
        let parts = self.model.parts();
        TrackMessage {
            options: Some(OptionsMessage {
                search: cli_name(&o.search),
                candidates: o.candidates as u64,
                aggregation: cli_name(&o.aggregation),
                scorer: cli_name(&o.scorer),
            }),
            last_box: box_values(&self.last_box),
            rng: Some(rng_message(&self.rng)),
            model: Some(ModelMessage {
                first: points_bytes(&parts.first),
                previous: points_bytes(&parts.previous),
                reservoir: points_bytes(&parts.reservoir),
                seen: parts.seen,
            }),
            generator: match &self.generator {
                GeneratorState::Stateless => None,
                GeneratorState::Kalman(k) => Some(GeneratorMessage::Kalman(KalmanMessage {
                    sum_w: k.sum_w,
                    sum_wx: k.sum_wx.to_vec(),
                    sum_wxx: k.sum_wxx.iter().flatten().copied().collect(),
                    samples: k.samples,
                    rng: Some(rng_message(&k.rng)),
                })),
                GeneratorState::Particle(p) => Some(GeneratorMessage::Particle(ParticleMessage {
                    particles: p.particles.iter().flatten().copied().collect(),
                    weights: p.weights.clone(),
                    rng: Some(rng_message(&p.rng)),
                })),
            },
            watch: self.watch.as_ref().map(watch_message),
        }
    }

    pub fn from_message(
        m: &TrackMessage,
        config: &TrackerConfig,
        max_crop_points: usize,
    ) -> Result<Self> {
        let o = m
            .options
            .as_ref()
            .ok_or_else(|| bad("options are missing"))?;
        let options = TrackerOptions {
            search: kind_of::<SearchKind>("options.search", &o.search)?,
            candidates: usize::try_from(o.candidates)
                .ok()
                .filter(|&c| (1..=MAX_GENERATOR_SAMPLES).contains(&c))
                .ok_or_else(|| {
                    bad(format!(
                        "options.candidates {} is not in 1..={MAX_GENERATOR_SAMPLES}",
                        o.candidates
                    ))
                })?,
            aggregation: kind_of::<Aggregation>("options.aggregation", &o.aggregation)?,
            scorer: kind_of::<ScorerKind>("options.scorer", &o.scorer)?,
        };
        let model = m.model.as_ref().ok_or_else(|| bad("model is missing"))?;
        let reservoir = points_of("model.reservoir", &model.reservoir, config.model_max_points)?;
        if model.seen < reservoir.len() as u64 {
            return Err(bad(format!(
                "model.seen {} is fewer than the reservoir's {} points",
                model.seen,
                reservoir.len()
            )));
        }
        let parts = ModelParts {
            first: points_of("model.first", &model.first, max_crop_points)?,
            previous: points_of("model.previous", &model.previous, max_crop_points)?,
            reservoir,
            seen: model.seen,
        };
        let generator = generator_of(m.generator.as_ref())?;
        let expected = match options.search {
            SearchKind::Kalman => GeneratorState::Kalman(KalmanState::default()),
            SearchKind::Particle => GeneratorState::Particle(ParticleState::default()),
            SearchKind::Exhaustive | SearchKind::Rpn => GeneratorState::Stateless,
        };
        if std::mem::discriminant(&generator) != std::mem::discriminant(&expected) {
            return Err(bad(format!(
                "the generator state is that of {}, but search {} keeps that of {}",
                generator.kind(),
                cli_name(&options.search),
                expected.kind()
            )));
        }
        Ok(TrackerState {
            options,
            last_box: box_of("last_box", &m.last_box)?,
            rng: rng_of("rng", m.rng.as_ref())?,
            model: ModelAggregator::restore(options.aggregation, config.model_max_points, parts),
            generator,
            watch: m.watch.as_ref().map(watch_of).transpose()?,
        })
    }
}

fn generator_of(m: Option<&GeneratorMessage>) -> Result<GeneratorState> {
    Ok(match m {
        None => GeneratorState::Stateless,
        Some(GeneratorMessage::Kalman(k)) => {
            let flat: [f64; 9] = fixed("kalman.sum_wxx", &k.sum_wxx)?;
            finite("kalman.sum_w", &[k.sum_w])?;
            GeneratorState::Kalman(KalmanState {
                sum_w: k.sum_w,
                sum_wx: fixed("kalman.sum_wx", &k.sum_wx)?,
                sum_wxx: [0, 1, 2].map(|i| [flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]]),
                samples: k.samples,
                rng: rng_of("kalman.rng", k.rng.as_ref())?,
            })
        }
        Some(GeneratorMessage::Particle(p)) => {
            let n = p.weights.len();
            if n > MAX_GENERATOR_SAMPLES || p.particles.len() != 3 * n {
                return Err(bad(format!(
                    "particle filter: {} particle values for {n} weights (3 each, at most {MAX_GENERATOR_SAMPLES} particles)",
                    p.particles.len()
                )));
            }
            finite("particle.particles", &p.particles)?;
            finite("particle.weights", &p.weights)?;
            GeneratorState::Particle(ParticleState {
                particles: p
                    .particles
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect(),
                weights: p.weights.clone(),
                rng: rng_of("particle.rng", p.rng.as_ref())?,
            })
        }
    })
}

fn watch_message(w: &LostWatch) -> WatchMessage {
    let f = &w.features;
    WatchMessage {
        score_mean: f.score_mean,
        proposal_mean: f.proposal_mean,
        points_mean: f.points_mean,
        last_motion: f.last_motion.map(|m| m.to_vec()).unwrap_or_default(),
        first_points: f.first_points as u64,
        frames: f.frames,
        state: state_name(w.monitor.state),
        low_run: w.monitor.low_run,
        high_run: w.monitor.high_run,
        anchor_box: w.anchor.map(|a| box_values(&a.bbox)).unwrap_or_default(),
        anchor_velocity: w.anchor.map(|a| a.velocity.to_vec()).unwrap_or_default(),
        anchor_since: w.anchor.map_or(0, |a| a.since),
        lost_steps: w.lost_steps,
    }
}

fn watch_of(m: &WatchMessage) -> Result<LostWatch> {
    let means = [m.score_mean, m.proposal_mean, m.points_mean];
    finite(
        "watch means",
        &means.iter().flatten().copied().collect::<Vec<_>>(),
    )?;
    let last_motion = match m.last_motion.as_slice() {
        [] => None,
        v => Some(fixed::<2>("watch.last_motion", v)?),
    };
    let anchor = if m.anchor_box.is_empty() {
        None
    } else {
        Some(Anchor {
            bbox: box_of("watch.anchor_box", &m.anchor_box)?,
            velocity: fixed("watch.anchor_velocity", &m.anchor_velocity)?,
            since: m.anchor_since,
        })
    };
    Ok(LostWatch {
        features: FeatureState {
            score_mean: m.score_mean,
            proposal_mean: m.proposal_mean,
            points_mean: m.points_mean,
            last_motion,
            first_points: usize::try_from(m.first_points)
                .map_err(|_| bad("watch.first_points does not fit this machine"))?,
            frames: m.frames,
        },
        monitor: LostMonitor {
            state: state_of(&m.state)?,
            low_run: m.low_run,
            high_run: m.high_run,
        },
        anchor,
        lost_steps: m.lost_steps,
    })
}
