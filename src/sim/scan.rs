//! One sweep: every firing cast against the frame's world at its own time, then the sensor's
//! drop, noise and reflectance models. Points come out in KITTI storage order.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::geom::{V3, mix64, scale};
use super::sensor::{N_LASERS, SensorUnit, sample_std_normal};
use super::world::{FrameScene, rotate};
use crate::geometry::PointCloud;

/// Longest ray worth casting: past the KITTI cut nothing comes back, and the noise model never
/// moves a return by metres.
const CAST_LIMIT: f64 = 125.0;

pub struct ScanResult {
    pub cloud: PointCloud,
    /// Per visibility slot: firings whose first geometric hit was the slot's object (before any
    /// drop), the numerator of the visible fraction.
    pub first_hits: Vec<u32>,
    /// Per visibility slot: those of `first_hits` that met the object below its slot's
    /// `lower_z` (the lower body the annotator model judges, `render::LOWER_BODY_M`).
    pub lower_hits: Vec<u32>,
}

/// Firings that would meet one object if it were alone: all of them, and those that meet it
/// below a height (the lower body).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unoccluded {
    pub all: u32,
    pub lower: u32,
}

/// Per-firing ray origin and direction rotation, shared by all lasers.
pub struct FiringPoses {
    origin: Vec<V3>,
    rot: Vec<[[f64; 3]; 3]>,
}

pub fn firing_poses(unit: &SensorUnit, scene: &FrameScene) -> FiringPoses {
    let n = unit.n_firings();
    let mut origin = Vec::with_capacity(n);
    let mut rot = Vec::with_capacity(n);
    for k in 0..n {
        let tau = unit.fire_time[k];
        origin.push(scene.sensor.origin(tau));
        rot.push(scene.sensor.rotation(tau));
    }
    FiringPoses { origin, rot }
}

/// One sweep. `lower_z[s]` is the world height below which a first hit on slot `s` also counts
/// as a lower-body hit; its length is the number of visibility slots.
pub fn scan(
    unit: &SensorUnit,
    scene: &FrameScene,
    poses: &FiringPoses,
    lower_z: &[f64],
    frame_key: u64,
) -> ScanResult {
    let n = unit.n_firings();
    let n_slots = lower_z.len();
    let cfg = &unit.config;
    let per_laser: Vec<(Vec<[f32; 4]>, Vec<u32>)> = (0..N_LASERS)
        .into_par_iter()
        .map(|laser| {
            let mut rng = ChaCha8Rng::seed_from_u64(mix64(frame_key, laser as u64));
            let mut pts = Vec::with_capacity(n);
            // First hits of every slot, then lower-body first hits.
            let mut hits = vec![0u32; 2 * n_slots];
            if unit.dead[laser] {
                return (pts, hits);
            }
            for k in 0..n {
                if unit.ego_mask[laser * n + k] {
                    continue;
                }
                let ds = unit.direction(laser, k);
                let dw = rotate(&poses.rot[k], ds);
                let key = mix64(frame_key, (laser * n + k) as u64 + 1);
                let Some(h) = scene.cast(poses.origin[k], dw, unit.fire_time[k], CAST_LIMIT, key)
                else {
                    continue;
                };
                if let Some(s) = h.slot {
                    let s = s as usize;
                    hits[s] += 1;
                    if poses.origin[k][2] + h.hit.t * dw[2] < lower_z[s] {
                        hits[n_slots + s] += 1;
                    }
                }
                let drop: f64 = rng.random();
                if drop < unit.random_drop {
                    continue;
                }
                let r_true = h.hit.t;
                if !unit.keeps_return(&h.hit.mat, r_true, h.hit.cos_incidence, &mut rng) {
                    continue;
                }
                let refl = unit.reflectance(
                    &h.hit.mat,
                    r_true,
                    h.hit.cos_incidence,
                    unit.gain[laser],
                    &mut rng,
                );
                let r = r_true
                    + unit.range_bias[laser]
                    + unit.range_noise_sigma * sample_std_normal(&mut rng);
                if r > cfg.max_range || r < cfg.min_range {
                    continue;
                }
                let p = scale(ds, r);
                pts.push([p[0] as f32, p[1] as f32, p[2] as f32, refl]);
            }
            (pts, hits)
        })
        .collect();
    let total: usize = per_laser.iter().map(|(p, _)| p.len()).sum();
    let mut points = Vec::with_capacity(total);
    let mut hits = vec![0u32; 2 * n_slots];
    for (p, h) in per_laser {
        points.extend_from_slice(&p);
        for (a, b) in hits.iter_mut().zip(h) {
            *a += b;
        }
    }
    let lower_hits = hits.split_off(n_slots);
    ScanResult {
        cloud: PointCloud::new(points),
        first_hits: hits,
        lower_hits,
    }
}

/// Firings that would hit object `index` if it were alone in the world (the denominator of the
/// visible fraction), restricted to the object's angular window; `lower` counts those meeting it
/// below the world height `lower_z`.
pub fn unoccluded_hits(
    unit: &SensorUnit,
    scene: &FrameScene,
    poses: &FiringPoses,
    index: usize,
    lower_z: f64,
) -> Unoccluded {
    let obj = &scene.objects[index];
    let bb = obj.world_bounds(scene.sweep_seconds);
    let corners: Vec<V3> = bb
        .corners()
        .iter()
        .map(|c| scene.sensor.to_sensor(*c))
        .collect();
    let center = scene.sensor.to_sensor(bb.center());
    let horizontal = (center[0] * center[0] + center[1] * center[1]).sqrt();
    if horizontal < 1.0 {
        return Unoccluded { all: 0, lower: 0 };
    }
    let az_c = center[1].atan2(center[0]);
    let mut spread = 0.0f64;
    let (mut el_lo, mut el_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for c in &corners {
        let da = crate::geometry::wrap_angle(c[1].atan2(c[0]) - az_c).abs();
        spread = spread.max(da);
        let el = c[2].atan2((c[0] * c[0] + c[1] * c[1]).sqrt());
        el_lo = el_lo.min(el);
        el_hi = el_hi.max(el);
    }
    // Ego rotation during the sweep shifts the window a little.
    let margin = 0.02 + (scene.sensor.yaw_rate * scene.sweep_seconds).abs();
    spread = (spread + margin).min(std::f64::consts::PI);
    let (el_lo, el_hi) = (el_lo - 0.01, el_hi + 0.01);
    let n = unit.n_firings();
    // Firing azimuths increase from 0 to 2π: the window is one or two index ranges.
    let tau = std::f64::consts::TAU;
    let lo = (az_c - spread).rem_euclid(tau);
    let hi = (az_c + spread).rem_euclid(tau);
    let idx = |a: f64| unit.azimuth.partition_point(|x| *x < a);
    // Two index ranges (the second empty unless the window wraps through azimuth 0).
    let ranges: [std::ops::Range<usize>; 2] = if spread >= std::f64::consts::PI {
        [0..n, 0..0]
    } else if lo <= hi {
        [idx(lo)..idx(hi), 0..0]
    } else {
        [idx(lo)..n, 0..idx(hi)]
    };
    let mut count = Unoccluded { all: 0, lower: 0 };
    for laser in 0..N_LASERS {
        let el = unit.elevation[laser];
        if el < el_lo || el > el_hi {
            continue;
        }
        for k in ranges.iter().flat_map(|r| r.clone()) {
            if unit.ego_mask[laser * n + k] {
                continue;
            }
            let dw = rotate(&poses.rot[k], unit.direction(laser, k));
            if let Some(h) = obj.intersect(poses.origin[k], dw, unit.fire_time[k], CAST_LIMIT, 0) {
                count.all += 1;
                if poses.origin[k][2] + h.t * dw[2] < lower_z {
                    count.lower += 1;
                }
            }
        }
    }
    count
}
