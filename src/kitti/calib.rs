use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::{Affine3, Box3, wrap_angle};

use super::format::c_exp;

/// A KITTI camera/LIDAR calibration. Matrices are row-major as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Projection matrices P0..P3 (3×4) of the rectified cameras.
    pub p: [[f64; 12]; 4],
    /// Rectifying rotation of cam0 (3×3).
    pub r_rect: [f64; 9],
    /// Velodyne → cam0 (unrectified), 3×4.
    pub tr_velo_cam: [f64; 12],
    /// IMU → velodyne, 3×4.
    pub tr_imu_velo: [f64; 12],
}

/// Key spellings: the official tracking files (no colon) and the detection style that other
/// copies use (AB3DMOT's tracking calibs among them).
const R_RECT_KEYS: [&str; 2] = ["R_rect", "R0_rect"];
const TR_VELO_CAM_KEYS: [&str; 2] = ["Tr_velo_cam", "Tr_velo_to_cam"];
const TR_IMU_VELO_KEYS: [&str; 2] = ["Tr_imu_velo", "Tr_imu_to_velo"];

fn rotation_xyz(rx: f64, ry: f64, rz: f64) -> [[f64; 3]; 3] {
    let (sx, cx) = rx.sin_cos();
    let (sy, cy) = ry.sin_cos();
    let (sz, cz) = rz.sin_cos();
    let rxm = Affine3 {
        m: [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]],
        t: [0.0; 3],
    };
    let rym = Affine3 {
        m: [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]],
        t: [0.0; 3],
    };
    let rzm = Affine3 {
        m: [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]],
        t: [0.0; 3],
    };
    rzm.compose(&rym).compose(&rxm).m
}

impl Calib {
    /// A synthetic calibration with KITTI's geometry (not copied from any KITTI file): cam0 0.27 m
    /// ahead of and 0.07 m below the Velodyne, image_02 0.06 m to its left, fx ≈ 721 px, and a
    /// rectifying rotation of about 0.5° so that the `R_rect` code path is exercised.
    pub fn kitti_default() -> Calib {
        Calib::synthetic(
            721.5,
            [609.5, 172.8],
            [0.0, -0.5372, 0.0600, -0.4730],
            [0.27, 0.0, -0.07],
            [-0.0020, 0.0040, 0.0012],
            [0.0041, -0.0085, 0.0101],
        )
    }

    /// A calibration from rig parameters: focal length and principal point (shared by the four
    /// rectified cameras), each camera's baseline to cam0 in metres (`P_i[0,3] = fx·baseline`),
    /// cam0's origin in the velodyne frame, the velodyne→camera misalignment and the rectifying
    /// rotation as (rx, ry, rz) angles in radians (R = Rz·Ry·Rx).
    pub fn synthetic(
        fx: f64,
        principal: [f64; 2],
        baselines: [f64; 4],
        cam0_in_velo: [f64; 3],
        tilt: [f64; 3],
        rect: [f64; 3],
    ) -> Calib {
        let (cx, cy) = (principal[0], principal[1]);
        let proj = |baseline_m: f64| {
            [
                fx,
                0.0,
                cx,
                fx * baseline_m,
                0.0,
                fx,
                cy,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
            ]
        };
        // Velodyne (x fwd, y left, z up) → camera (x right, y down, z fwd), slightly misaligned
        // as every real rig is.
        let axes = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]];
        let tilt = Affine3 {
            m: rotation_xyz(tilt[0], tilt[1], tilt[2]),
            t: [0.0; 3],
        };
        let velo_cam_rot = tilt.compose(&Affine3 {
            m: axes,
            t: [0.0; 3],
        });
        let t = velo_cam_rot.apply(cam0_in_velo);
        let tr = Affine3 {
            m: velo_cam_rot.m,
            t: [-t[0], -t[1], -t[2]],
        };
        let r = rotation_xyz(rect[0], rect[1], rect[2]);
        Calib {
            p: baselines.map(proj),
            r_rect: [
                r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            ],
            tr_velo_cam: tr.to_3x4(),
            tr_imu_velo: [
                1.0, 0.0, 0.0, -0.81, 0.0, 1.0, 0.0, 0.32, 0.0, 0.0, 1.0, -0.80,
            ],
        }
    }

    /// Reads a calibration, accepting both key spellings with or without a colon. `P2`,
    /// `R_rect` and `Tr_velo_cam` are required; missing other cameras copy P2, a missing IMU
    /// transform is the identity.
    pub fn read(path: &Path) -> Result<Calib> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Calib::parse(&text, path)
    }

    /// Parses the text of a calibration file as [`Calib::read`] does; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Calib> {
        let mut entries: Vec<(String, Vec<f64>, usize)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let mut parts = line.split_whitespace();
            let Some(key) = parts.next() else { continue };
            let key = key.trim_end_matches(':').to_string();
            let mut values = Vec::new();
            for raw in parts {
                let v: f64 = raw.parse().map_err(|_| {
                    Error::parse(path, i + 1, format!("key {key}: '{raw}' is not a number"))
                })?;
                if !v.is_finite() {
                    return Err(Error::parse(
                        path,
                        i + 1,
                        format!("key {key}: {raw} is not finite"),
                    ));
                }
                values.push(v);
            }
            entries.push((key, values, i + 1));
        }
        let find = |keys: &[&str], len: usize| -> Result<Option<Vec<f64>>> {
            match entries.iter().find(|(k, _, _)| keys.contains(&k.as_str())) {
                None => Ok(None),
                Some((k, v, line)) if v.len() != len => Err(Error::parse(
                    path,
                    *line,
                    format!("key {k}: expected {len} values, found {}", v.len()),
                )),
                Some((_, v, _)) => Ok(Some(v.clone())),
            }
        };
        let required = |keys: &[&str], len: usize| -> Result<Vec<f64>> {
            find(keys, len)?.ok_or_else(|| {
                Error::invalid_file(
                    path,
                    format!("missing calibration key {} (or {})", keys[0], keys[1]),
                )
            })
        };
        let to12 = |v: Vec<f64>| -> [f64; 12] { std::array::from_fn(|i| v[i]) };
        let p2 = to12(
            find(&["P2", "P_rect_02"], 12)?
                .ok_or_else(|| Error::invalid_file(path, "missing calibration key P2"))?,
        );
        let mut p = [p2; 4];
        for (cam, slot) in p.iter_mut().enumerate() {
            let name = format!("P{cam}");
            if let Some(v) = find(&[name.as_str()], 12)? {
                *slot = to12(v);
            }
        }
        let r = required(&R_RECT_KEYS, 9)?;
        let calib = Calib {
            p,
            r_rect: std::array::from_fn(|i| r[i]),
            tr_velo_cam: to12(required(&TR_VELO_CAM_KEYS, 12)?),
            tr_imu_velo: find(&TR_IMU_VELO_KEYS, 12)?
                .map(to12)
                .unwrap_or_else(|| Affine3::IDENTITY.to_3x4()),
        };
        if !calib.is_invertible() {
            return Err(Error::invalid_file(
                path,
                "R_rect · Tr_velo_cam is singular: the calibration cannot map camera boxes to the velodyne frame",
            ));
        }
        Ok(calib)
    }

    /// Writes the official tracking flavour: `P0:`…`P3:` with a colon, `R_rect`, `Tr_velo_cam`,
    /// `Tr_imu_velo` without, every value `%.12e`, two trailing spaces on each line.
    pub fn write(&self, path: &Path) -> Result<()> {
        let line = |key: &str, values: &[f64]| {
            let vals: Vec<String> = values.iter().map(|v| c_exp(*v, 12)).collect();
            format!("{key} {}  \n", vals.join(" "))
        };
        let mut s = String::new();
        for (i, p) in self.p.iter().enumerate() {
            s.push_str(&line(&format!("P{i}:"), p));
        }
        s.push_str(&line("R_rect", &self.r_rect));
        s.push_str(&line("Tr_velo_cam", &self.tr_velo_cam));
        s.push_str(&line("Tr_imu_velo", &self.tr_imu_velo));
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        std::fs::write(path, s).map_err(|e| Error::io(path, e))
    }

    /// Velodyne → cam0, rectified when `apply_rect` (geometrically right) or not (what Open3DSOT
    /// and SC3D do, docs/protocol.md#rectification-and-leaderboard-parity: their published numbers use `Tr_velo_cam` alone).
    pub fn velo_to_cam(&self, apply_rect: bool) -> Affine3 {
        let tr = Affine3::from_3x4(&self.tr_velo_cam);
        if apply_rect {
            Affine3::from_3x3(&self.r_rect).compose(&tr)
        } else {
            tr
        }
    }

    fn cam_to_velo(&self, apply_rect: bool) -> Affine3 {
        // `read` rejects singular calibrations, so the identity fallback is unreachable for
        // calibrations that came from a file or from `kitti_default`.
        self.velo_to_cam(apply_rect)
            .inverse()
            .unwrap_or(Affine3::IDENTITY)
    }

    /// Whether the velodyne→camera map is invertible (a corrupt calib is not).
    pub fn is_invertible(&self) -> bool {
        self.velo_to_cam(true).inverse().is_some() && self.velo_to_cam(false).inverse().is_some()
    }

    /// A camera-frame label → the box in the velodyne frame (docs/protocol.md#coordinate-frames).
    pub fn label_to_box(&self, row: &super::LabelRow, apply_rect: bool) -> Box3 {
        let c = self
            .cam_to_velo(apply_rect)
            .apply([row.x, row.y - 0.5 * row.h, row.z]);
        Box3::new(
            c,
            [row.l, row.w, row.h],
            wrap_angle(-row.rotation_y - std::f64::consts::FRAC_PI_2),
        )
    }

    /// A velodyne box → its label pose: bottom-face centre in cam0 and `rotation_y`.
    pub fn box_to_label_pose(&self, b: &Box3, apply_rect: bool) -> ([f64; 3], f64) {
        let c = self.velo_to_cam(apply_rect).apply(b.center());
        (
            [c[0], c[1] + 0.5 * b.h, c[2]],
            wrap_angle(-b.yaw - std::f64::consts::FRAC_PI_2),
        )
    }

    /// Projects a velodyne point into image_02 pixels; `None` behind (or at) the camera plane.
    pub fn project_to_image2(&self, p_velo: [f64; 3], apply_rect: bool) -> Option<[f64; 2]> {
        let c = self.velo_to_cam(apply_rect).apply(p_velo);
        let p = &self.p[2];
        let w = p[8] * c[0] + p[9] * c[1] + p[10] * c[2] + p[11];
        if w <= 0.1 {
            return None;
        }
        let u = p[0] * c[0] + p[1] * c[1] + p[2] * c[2] + p[3];
        let v = p[4] * c[0] + p[5] * c[1] + p[6] * c[2] + p[7];
        Some([u / w, v / w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kitti::{LabelRow, ObjectClass};
    use proptest::prelude::*;

    fn row(x: f64, y: f64, z: f64, ry: f64) -> LabelRow {
        LabelRow {
            frame: 0,
            track_id: 1,
            class: ObjectClass::Car,
            truncated: 0.0,
            occluded: 0,
            alpha: 0.0,
            bbox2d: [0.0; 4],
            h: 1.5,
            w: 1.6,
            l: 3.9,
            x,
            y,
            z,
            rotation_y: ry,
            score: None,
        }
    }

    #[test]
    fn write_read_round_trip_and_both_spellings() {
        let c = Calib::kitti_default();
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("0000.txt");
        c.write(&p).expect("write");
        let text = std::fs::read_to_string(&p).expect("read");
        assert!(
            text.lines()
                .all(|l| l.ends_with("  ") && !l.ends_with("   "))
        );
        assert!(text.contains("R_rect ") && text.contains("P2: "));
        let back = Calib::read(&p).expect("read back");
        for (a, b) in back.tr_velo_cam.iter().zip(c.tr_velo_cam.iter()) {
            assert!((a - b).abs() < 1e-12);
        }
        let detection_style = text
            .replace("R_rect ", "R0_rect: ")
            .replace("Tr_velo_cam ", "Tr_velo_to_cam: ")
            .replace("Tr_imu_velo ", "Tr_imu_to_velo: ");
        std::fs::write(&p, detection_style).expect("write");
        assert_eq!(
            Calib::read(&p).expect("detection style").r_rect,
            back.r_rect
        );
    }

    #[test]
    fn missing_key_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("0001.txt");
        let c = Calib::kitti_default();
        c.write(&p).expect("write");
        let text = std::fs::read_to_string(&p).expect("read");
        let without: String = text
            .lines()
            .filter(|l| !l.starts_with("Tr_velo_cam"))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(&p, without).expect("write");
        let e = Calib::read(&p).unwrap_err().to_string();
        assert!(e.contains("0001.txt") && e.contains("Tr_velo_cam"), "{e}");
    }

    #[test]
    fn label_points_forward_in_velodyne() {
        // A car 20 m ahead of the camera, facing camera +x (ry = 0) → velodyne yaw −π/2.
        let c = Calib::kitti_default();
        let b = c.label_to_box(&row(0.0, 1.65, 20.0, 0.0), true);
        assert!((b.x - 20.27).abs() < 0.3 && b.y.abs() < 0.5, "{b:?}");
        assert!((b.yaw + std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let px = c
            .project_to_image2([20.0, 0.0, -1.0], true)
            .expect("in front");
        assert!((px[0] - 640.0).abs() < 60.0 && px[1] > 172.0, "{px:?}");
        assert!(c.project_to_image2([-5.0, 0.0, 0.0], true).is_none());
    }

    proptest! {
        #[test]
        fn camera_velodyne_camera_round_trip_below_1mm(x in -30.0..30.0f64, y in -1.0..3.0f64,
                                                       z in 1.0..80.0f64, ry in -3.1..3.1f64,
                                                       rect in proptest::bool::ANY) {
            let c = Calib::kitti_default();
            let r = row(x, y, z, ry);
            let b = c.label_to_box(&r, rect);
            let (xyz, ry2) = c.box_to_label_pose(&b, rect);
            let err = ((xyz[0] - x).powi(2) + (xyz[1] - y).powi(2) + (xyz[2] - z).powi(2)).sqrt();
            prop_assert!(err < 1e-3, "round trip error {err}");
            prop_assert!(wrap_angle(ry2 - ry).abs() < 1e-9);
        }
    }
}
