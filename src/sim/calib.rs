//! Per-sequence calibrations drawn around KITTI's four calibration groups
//! (docs/simulator.md#output-format). KITTI calibrated its rig per recording day; the 21 tracking
//! sequences fall into four groups (scenes 0–13, 14–17, 18–19, 20). Each group here is a rounded
//! summary of that day's geometry (intrinsics, camera offset from the Velodyne, the small
//! velodyne→camera misalignment and rectification angles); a sequence draws its group and then a
//! small per-sequence jitter, so that no two sequences share a file and none copies KITTI's.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::geom::mix64;
use super::sensor::centered_normal;
use crate::kitti::Calib;

/// One calibration group: focal length, principal point, cam0 origin in the velodyne frame,
/// velodyne→camera misalignment and rectification (rx, ry, rz in radians), and the shares of
/// KITTI's tracking sequences it covers (weights for ids past the table).
struct Group {
    fx: f64,
    cx: f64,
    cy: f64,
    cam0_in_velo: [f64; 3],
    tilt: [f64; 3],
    rect: [f64; 3],
    /// Baselines of P1, P2, P3 in metres (P0 has none).
    baselines: [f64; 3],
    weight: f64,
}

const GROUPS: [Group; 4] = [
    Group {
        fx: 721.54,
        cx: 609.56,
        cy: 172.85,
        cam0_in_velo: [0.273, -0.002, -0.072],
        tilt: [-0.0148, 0.0075, -0.0007],
        rect: [0.0044, -0.0074, -0.0099],
        baselines: [-0.537, 0.062, -0.471],
        weight: 14.0,
    },
    Group {
        fx: 707.05,
        cx: 604.08,
        cy: 180.51,
        cam0_in_velo: [0.332, -0.022, -0.062],
        tilt: [0.0011, 0.0069, -0.0028],
        rect: [0.0041, -0.0085, -0.0101],
        baselines: [-0.537, 0.065, -0.473],
        weight: 4.0,
    },
    Group {
        fx: 718.34,
        cx: 600.39,
        cy: 181.51,
        cam0_in_velo: [0.267, -0.005, -0.063],
        tilt: [-0.0023, 0.0078, -0.0010],
        rect: [0.0053, -0.0029, -0.0098],
        baselines: [-0.537, 0.062, -0.468],
        weight: 2.0,
    },
    Group {
        fx: 718.86,
        cx: 607.19,
        cy: 185.22,
        cam0_in_velo: [0.292, -0.011, -0.056],
        tilt: [0.0028, 0.0080, -0.0008],
        rect: [0.0044, -0.0075, -0.0073],
        baselines: [-0.537, 0.063, -0.469],
        weight: 1.0,
    },
];

/// The calibration group KITTI used for tracking sequence `id`; later ids draw one by KITTI's
/// sequence shares.
fn group_of(id: u32, rng: &mut ChaCha8Rng) -> usize {
    match id {
        0..=13 => 0,
        14..=17 => 1,
        18..=19 => 2,
        20 => 3,
        _ => {
            let total: f64 = GROUPS.iter().map(|g| g.weight).sum();
            let mut u = rng.random_range(0.0..total);
            for (i, g) in GROUPS.iter().enumerate() {
                if u < g.weight {
                    return i;
                }
                u -= g.weight;
            }
            0
        }
    }
}

/// The calibration of sequence `id` with sequence seed `seed`: its group's geometry plus a
/// per-sequence jitter (focal length σ 0.3 px, principal point σ 0.5 px, camera offset σ 5 mm,
/// angles σ 0.5 mrad and 0.3 mrad for the rectification).
pub fn sequence_calib(id: u32, seed: u64) -> Calib {
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(seed, 0xca11_b000));
    let g = &GROUPS[group_of(id, &mut rng)];
    let mut n = |sigma: f64| rand_distr::Distribution::sample(&centered_normal(sigma), &mut rng);
    let fx = g.fx + n(0.3);
    let cx = g.cx + n(0.5);
    let cy = g.cy + n(0.5);
    let cam = [
        g.cam0_in_velo[0] + n(0.005),
        g.cam0_in_velo[1] + n(0.005),
        g.cam0_in_velo[2] + n(0.005),
    ];
    let tilt = [
        g.tilt[0] + n(5e-4),
        g.tilt[1] + n(5e-4),
        g.tilt[2] + n(5e-4),
    ];
    let rect = [
        g.rect[0] + n(3e-4),
        g.rect[1] + n(3e-4),
        g.rect[2] + n(3e-4),
    ];
    Calib::synthetic(
        fx,
        [cx, cy],
        [0.0, g.baselines[0], g.baselines[1], g.baselines[2]],
        cam,
        tilt,
        rect,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_get_their_groups_geometry_and_differ_from_each_other() {
        let a = sequence_calib(3, 11);
        let b = sequence_calib(4, 12);
        let c = sequence_calib(20, 13);
        assert_ne!(a, b, "every sequence draws its own jitter");
        assert!((a.p[2][0] - 721.54).abs() < 2.0 && (c.p[2][0] - 718.86).abs() < 2.0);
        for k in [a, b, c] {
            assert!(k.is_invertible());
            // cam0 sits ≈0.27–0.33 m ahead of the Velodyne.
            let origin = k
                .velo_to_cam(false)
                .inverse()
                .expect("invertible")
                .apply([0.0; 3]);
            assert!((0.25..0.36).contains(&origin[0]), "{origin:?}");
        }
        assert_eq!(sequence_calib(5, 99), sequence_calib(5, 99), "seeded");
    }
}
