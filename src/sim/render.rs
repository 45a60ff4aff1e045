//! One frame of a planned sequence: the ray-cast sweep and the label observations (camera FOV,
//! 2D box, truncation, occlusion from the visible ray fraction, DontCare regions;
//! docs/simulator.md#labels).

use super::scan::{ScanResult, Unoccluded, firing_poses, scan, unoccluded_hits};
use super::scene::SequencePlan;
use super::sensor::SensorUnit;
use super::world::{FrameScene, SceneObject, SensorPose};
use crate::geometry::{Box3, PointCloud, wrap_angle};
use crate::kitti::{Calib, ObjectClass};

pub const IMAGE_WIDTH: f64 = 1242.0;
pub const IMAGE_HEIGHT: f64 = 375.0;
/// Objects and static clutter farther than this from the sensor cannot return a point.
const RENDER_RADIUS: f64 = 110.0;

/// Camera azimuth (from the optical axis) beyond which KITTI labels nothing: its labelled
/// objects sit within ±44° (p1/p99), the image's edge.
const LABEL_AZIMUTH_DEG: f64 = 45.0;

/// Height above its base up to which the annotator model judges a vehicle's visibility: KITTI's
/// annotators rated a vehicle by its body, so a van whose body is hidden behind a parked car is
/// "largely occluded" though its roof shows above the car. Measured on KITTI's labels (the
/// camera's view of the labelled boxes): with the visible fraction of the whole box, vans that
/// show 60–80 % of it are largely occluded in 58 % of the cases (cars in 10 %); with the fraction
/// below 1.5 m, KITTI's mean car height, 30 % against 10 %
/// (docs/simulator.md#occlusion-of-tall-objects). Cars lie under it almost entirely, so only vans
/// and trucks are judged on a part of themselves.
pub const LOWER_BODY_M: f64 = 1.5;

/// What the label file may say about one actor in one frame; `sim::label_rows` decides
/// which of these become labels (the annotator model, docs/simulator.md#labels).
#[derive(Debug, Clone, PartialEq)]
pub enum Observation {
    Label {
        actor: usize,
        class: ObjectClass,
        truncated: i32,
        occluded: i32,
        bbox2d: [f64; 4],
        velo_box: Box3,
        /// Firings whose first hit is the object (before any drop).
        visible_rays: u32,
        /// Rays would reach it, but none does.
        hidden: bool,
    },
    DontCare {
        bbox2d: [f64; 4],
    },
}

pub struct RenderedFrame {
    pub cloud: PointCloud,
    pub observations: Vec<Observation>,
}

pub fn sensor_pose(plan: &SequencePlan, frame: usize, height: f64) -> SensorPose {
    let e = plan.ego[frame];
    let z = plan.layout.surface_height(e.x, e.y) + height + e.bounce;
    SensorPose {
        position: [e.x, e.y, z],
        yaw: e.yaw,
        pitch: e.pitch,
        roll: e.roll,
        velocity: [e.v * e.yaw.cos(), e.v * e.yaw.sin(), 0.0],
        yaw_rate: e.omega,
    }
}

/// The label box of an actor in the velodyne frame at the frame start (the camera trigger).
pub fn velo_box(plan: &SequencePlan, pose: &SensorPose, actor: usize, frame: usize) -> Box3 {
    velo_box_at(plan, pose, actor, frame, 0.0)
}

/// The label box of an actor as the sweep sees it at `tau` into the frame: the actor where it is
/// then, in the sensor frame of that moment.
pub fn velo_box_at(
    plan: &SequencePlan,
    pose: &SensorPose,
    actor: usize,
    frame: usize,
    tau: f64,
) -> Box3 {
    let t = &plan.actors[actor];
    let s = t.states[frame];
    let [l, w, h] = t.dims;
    let (x, y) = (s.x + s.v * s.yaw.cos() * tau, s.y + s.v * s.yaw.sin() * tau);
    let z = plan.layout.surface_height(x, y) + 0.5 * h;
    let c = pose.to_sensor_at([x, y, z], tau);
    let yaw = s.yaw + s.omega * tau - (pose.yaw + pose.yaw_rate * tau);
    Box3::new(c, [l, w, h], wrap_angle(yaw))
}

/// The label box of an actor where the sweep scans it: KITTI's boxes were annotated on the
/// scans, which are not motion-compensated, so a box sits on its object's points, i.e. at the
/// moment the rotating sensor passes the object (azimuth / 360° of the sweep after the trigger),
/// in the sensor frame of that moment (docs/simulator.md#labels).
pub fn scanned_box(
    plan: &SequencePlan,
    pose: &SensorPose,
    actor: usize,
    frame: usize,
    unit: &SensorUnit,
) -> Box3 {
    let mut b = velo_box(plan, pose, actor, frame);
    if !unit.config.rolling_shutter {
        return b;
    }
    for _ in 0..2 {
        let az = b.y.atan2(b.x).rem_euclid(std::f64::consts::TAU);
        let tau = az / std::f64::consts::TAU * unit.config.sweep_seconds;
        b = velo_box_at(plan, pose, actor, frame, tau);
    }
    b
}

/// Clipped 2D box and truncation level, or None when the box is not in image_02 at all.
pub fn image_box(calib: &Calib, b: &Box3) -> Option<([f64; 4], i32)> {
    let (hl, hw, hh) = (0.5 * b.l, 0.5 * b.w, 0.5 * b.h);
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut behind = 0;
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let p = b.to_world([sx * hl, sy * hw, sz * hh]);
                match calib.project_to_image2(p, true) {
                    Some(uv) => {
                        for k in 0..2 {
                            lo[k] = lo[k].min(uv[k]);
                            hi[k] = hi[k].max(uv[k]);
                        }
                    }
                    None => behind += 1,
                }
            }
        }
    }
    if behind == 8 || !lo[0].is_finite() {
        return None;
    }
    let clipped = [
        lo[0].clamp(0.0, IMAGE_WIDTH - 1.0),
        lo[1].clamp(0.0, IMAGE_HEIGHT - 1.0),
        hi[0].clamp(0.0, IMAGE_WIDTH - 1.0),
        hi[1].clamp(0.0, IMAGE_HEIGHT - 1.0),
    ];
    let area = (hi[0] - lo[0]).max(0.0) * (hi[1] - lo[1]).max(0.0);
    let area_in = (clipped[2] - clipped[0]).max(0.0) * (clipped[3] - clipped[1]).max(0.0);
    if area_in < 1.0 {
        return None;
    }
    let cut = if area > 0.0 {
        1.0 - area_in / area
    } else {
        1.0
    };
    let truncated = if behind > 0 || cut >= 0.5 {
        2
    } else if cut > 0.005 {
        1
    } else {
        0
    };
    Some((clipped, truncated))
}

/// KITTI occlusion level from the visible fraction of the object's rays, with the spec's
/// thresholds: v ≥ 0.8 fully visible, v ≥ 0.4 partly, else largely occluded; 3 (unknown) when
/// no ray could reach it (docs/simulator.md#labels).
pub fn occlusion_level(visible: u32, unoccluded: u32) -> i32 {
    if unoccluded == 0 {
        return 3;
    }
    let v = visible as f64 / unoccluded as f64;
    if v >= 0.8 {
        0
    } else if v >= 0.4 {
        1
    } else {
        2
    }
}

/// The occlusion level the annotator model gives: judged on the lower body
/// ([`LOWER_BODY_M`]) when rays reach it, else on the whole object (a lower body below the
/// lowest laser, or a near object seen only from above).
pub fn body_occlusion(visible: u32, visible_lower: u32, alone: Unoccluded) -> i32 {
    if alone.lower > 0 {
        occlusion_level(visible_lower.min(alone.lower), alone.lower)
    } else {
        occlusion_level(visible.min(alone.all), alone.all)
    }
}

pub fn render_frame(
    plan: &SequencePlan,
    unit: &SensorUnit,
    calib: &Calib,
    frame: usize,
    frame_key: u64,
) -> RenderedFrame {
    let mut pose = sensor_pose(plan, frame, unit.config.height);
    pose.pitch += unit.pitch_offset;
    let ex = pose.position[0];
    let ey = pose.position[1];
    let near = |bx: f64, by: f64, r: f64| (bx - ex).hypot(by - ey) < RENDER_RADIUS + r;
    let mut objects: Vec<SceneObject> = plan
        .statics
        .iter()
        .filter(|o| {
            let b = o.local_bb;
            // Static prims are in road coordinates; test the nearest point of their bounds.
            let cx = ex.clamp(b.min[0], b.max[0]);
            let cy = ey.clamp(b.min[1], b.max[1]);
            near(cx, cy, 0.0)
        })
        .cloned()
        .collect();
    // Candidates for labels: actors whose box reaches into image_02.
    struct Candidate {
        actor: usize,
        object: usize,
        velo_box: Box3,
        bbox2d: [f64; 4],
        truncated: i32,
    }
    let mut candidates: Vec<Candidate> = Vec::new();
    for (i, track) in plan.actors.iter().enumerate() {
        let s = track.states[frame];
        if !near(s.x, s.y, track.dims[0]) {
            continue;
        }
        let b = scanned_box(plan, &pose, i, frame, unit);
        let slot = if b.x > -2.0 {
            image_box(calib, &b).map(|(bbox2d, truncated)| {
                candidates.push(Candidate {
                    actor: i,
                    object: objects.len(),
                    velo_box: b,
                    bbox2d,
                    truncated,
                });
                (candidates.len() - 1) as u32
            })
        } else {
            None
        };
        objects.push(plan.actor_object(i, frame, slot));
    }
    let scene = FrameScene::new(
        plan.ground.clone(),
        objects,
        pose,
        unit.config.sweep_seconds,
    );
    let poses = firing_poses(unit, &scene);
    let lower_z: Vec<f64> = candidates
        .iter()
        .map(|c| {
            let track = &plan.actors[c.actor];
            let s = track.states[frame];
            match track.class() {
                ObjectClass::Car | ObjectClass::Van | ObjectClass::Truck => {
                    plan.layout.surface_height(s.x, s.y) + LOWER_BODY_M
                }
                // The labels measured are the vehicles'; people are judged as a whole.
                _ => f64::INFINITY,
            }
        })
        .collect();
    let ScanResult {
        cloud,
        first_hits,
        lower_hits,
    } = scan(unit, &scene, &poses, &lower_z, frame_key);
    let mut observations = Vec::new();
    for (slot, c) in candidates.iter().enumerate() {
        let track = &plan.actors[c.actor];
        let cam = calib.velo_to_cam(true).apply(c.velo_box.center());
        let range = (cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2]).sqrt();
        let azimuth = cam[0].atan2(cam[2]).to_degrees().abs();
        if range > track.label_range || cam[2] <= 0.5 {
            if c.bbox2d[3] - c.bbox2d[1] >= 3.0 {
                observations.push(Observation::DontCare { bbox2d: c.bbox2d });
            }
            continue;
        }
        if azimuth > LABEL_AZIMUTH_DEG {
            continue;
        }
        let alone = unoccluded_hits(unit, &scene, &poses, c.object, lower_z[slot]);
        observations.push(Observation::Label {
            actor: c.actor,
            class: track.class(),
            truncated: c.truncated,
            occluded: body_occlusion(first_hits[slot], lower_hits[slot], alone),
            bbox2d: c.bbox2d,
            velo_box: c.velo_box,
            visible_rays: first_hits[slot],
            hidden: first_hits[slot] == 0 && alone.all > 0,
        });
    }
    RenderedFrame {
        cloud,
        observations,
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::sim::actors::{self, Body, CarStyle, Pose};
    use crate::sim::geom::Material;
    use crate::sim::scan::{firing_poses, scan, unoccluded_hits};
    use crate::sim::sensor::SensorConfig;
    use crate::sim::world::{FrameScene, Ground, Motion, SceneObject, SensorPose};

    /// Occlusion levels (whole object, annotator model) of `target` (slot 1) behind a sedan
    /// parked 8 m ahead in the sensor's line of sight (slot 0).
    fn levels_behind_a_car(target: Body, dims: [f64; 3], x: f64) -> (i32, i32, Unoccluded) {
        let config = SensorConfig::default();
        let unit = SensorUnit::new(&config, &mut ChaCha8Rng::seed_from_u64(3));
        let ground = Ground {
            camber: 0.0,
            half_width: 1e4,
            roughness: 0.0,
            markings: vec![],
            asphalt: Material::solid(0.3),
            paint: Material::solid(0.6),
            curbs: None,
        };
        let pose = Pose {
            phase: 0.0,
            swing: 0.0,
        };
        let sedan = Body::Car {
            style: CarStyle::Sedan,
            paint: 0.3,
        };
        let objects = vec![
            SceneObject::new(
                Motion::fixed([8.0, 0.0, 0.0], 0.0),
                actors::build(&sedan, [3.9, 1.62, 1.51], pose),
                Some(0),
            ),
            SceneObject::new(
                Motion::fixed([x, 0.0, 0.0], 0.0),
                actors::build(&target, dims, pose),
                Some(1),
            ),
        ];
        let sensor = SensorPose {
            position: [0.0, 0.0, config.height],
            yaw: 0.0,
            pitch: 0.0,
            roll: 0.0,
            velocity: [0.0; 3],
            yaw_rate: 0.0,
        };
        let scene = FrameScene::new(ground, objects, sensor, config.sweep_seconds);
        let poses = firing_poses(&unit, &scene);
        let lower_z = [LOWER_BODY_M; 2];
        let r = scan(&unit, &scene, &poses, &lower_z, 11);
        let alone = unoccluded_hits(&unit, &scene, &poses, 1, LOWER_BODY_M);
        let whole = occlusion_level(r.first_hits[1].min(alone.all), alone.all);
        let body = body_occlusion(r.first_hits[1], r.lower_hits[1], alone);
        (whole, body, alone)
    }

    #[test]
    fn a_van_whose_body_hides_behind_a_car_is_largely_occluded_though_its_roof_shows() {
        let (whole, body, alone) =
            levels_behind_a_car(Body::Van { paint: 0.3 }, [5.0, 1.9, 2.2], 20.0);
        assert!(alone.lower > 0 && alone.lower < alone.all, "{alone:?}");
        assert_eq!(
            whole, 1,
            "the roof above the car is 40 % or more of the van's rays"
        );
        assert_eq!(body, 2, "below 1.5 m the van is hidden");
    }

    #[test]
    fn a_car_behind_a_car_is_judged_as_a_whole() {
        let hatch = Body::Car {
            style: CarStyle::Hatchback,
            paint: 0.3,
        };
        let (whole, body, alone) = levels_behind_a_car(hatch, [3.9, 1.62, 1.45], 15.0);
        assert_eq!(alone.lower, alone.all, "a car lies below 1.5 m");
        assert_eq!(whole, body);
        assert!(whole >= 1, "the hatchback is partly hidden");
    }
}
