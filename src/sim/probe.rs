//! Single-object scenes built straight from the library (docs/simulator.md#points-on-real-objects):
//! one actor on flat, open ground in front of a stationary sensor.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::actors::{self, Body, Dims, Pose};
use super::geom::{Material, mix64};
use super::scan::{firing_poses, scan, unoccluded_hits};
use super::sensor::{SensorConfig, SensorUnit};
use super::world::{FrameScene, Ground, Motion, SceneObject, SensorPose};
use crate::geometry::{Box3, PointCloud};

pub struct ProbeResult {
    pub cloud: PointCloud,
    /// The label box in the velodyne frame.
    pub velo_box: Box3,
    /// Points inside the label box.
    pub points_in_box: usize,
    /// Firings that hit the object first / would hit it alone.
    pub visible_rays: u32,
    pub unoccluded_rays: u32,
}

/// Scans `body` with label size `dims`, bottom-centre at (x, y) on the ground in the velodyne
/// frame, heading `yaw`, with the default KITTI sensor and the given seed.
pub fn scan_single_actor(
    body: Body,
    dims: Dims,
    pose: Pose,
    x: f64,
    y: f64,
    yaw: f64,
    seed: u64,
) -> ProbeResult {
    let config = SensorConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(seed, 0x9e0b));
    let unit = SensorUnit::new(&config, &mut rng);
    let ground = Ground {
        camber: 0.0,
        half_width: 1e4,
        roughness: 0.02,
        markings: vec![],
        asphalt: Material::solid(0.3),
        paint: Material::solid(0.6),
        curbs: None,
    };
    let object = SceneObject::new(
        Motion::fixed([x, y, 0.0], yaw),
        actors::build(&body, dims, pose),
        Some(0),
    );
    let sensor = SensorPose {
        position: [0.0, 0.0, config.height],
        yaw: 0.0,
        pitch: 0.0,
        roll: 0.0,
        velocity: [0.0; 3],
        yaw_rate: 0.0,
    };
    let scene = FrameScene::new(ground, vec![object], sensor, config.sweep_seconds);
    let poses = firing_poses(&unit, &scene);
    let result = scan(&unit, &scene, &poses, &[f64::INFINITY], mix64(seed, 1));
    let velo_box = Box3::new([x, y, -config.height + 0.5 * dims[2]], dims, yaw);
    ProbeResult {
        points_in_box: result.cloud.count_in(&velo_box),
        visible_rays: result.first_hits[0],
        unoccluded_rays: unoccluded_hits(&unit, &scene, &poses, 0, f64::INFINITY).all,
        cloud: result.cloud,
        velo_box,
    }
}
