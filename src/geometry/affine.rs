/// A general 3D affine map `p ↦ m·p + t`. KITTI's calibration matrices are only nearly
/// orthonormal (printed to 7 digits), so the inverse is a true matrix inverse, not a transpose:
/// that keeps camera → velodyne → camera round trips exact to float precision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine3 {
    pub m: [[f64; 3]; 3],
    pub t: [f64; 3],
}

impl Affine3 {
    pub const IDENTITY: Affine3 = Affine3 {
        m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [0.0, 0.0, 0.0],
    };

    /// From a row-major 3×4 matrix `[R | t]` as KITTI stores `Tr_velo_cam`.
    pub fn from_3x4(v: &[f64; 12]) -> Self {
        Affine3 {
            m: [[v[0], v[1], v[2]], [v[4], v[5], v[6]], [v[8], v[9], v[10]]],
            t: [v[3], v[7], v[11]],
        }
    }

    /// From a row-major 3×3 matrix (KITTI's `R_rect`), no translation.
    pub fn from_3x3(v: &[f64; 9]) -> Self {
        Affine3 {
            m: [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]],
            t: [0.0; 3],
        }
    }

    pub fn to_3x4(&self) -> [f64; 12] {
        let (m, t) = (&self.m, &self.t);
        [
            m[0][0], m[0][1], m[0][2], t[0], m[1][0], m[1][1], m[1][2], t[1], m[2][0], m[2][1],
            m[2][2], t[2],
        ]
    }

    /// Rotation about +z by `yaw`, then translation.
    pub fn from_yaw_translation(yaw: f64, t: [f64; 3]) -> Self {
        let (s, c) = yaw.sin_cos();
        Affine3 {
            m: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            t,
        }
    }

    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        [
            m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + self.t[0],
            m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + self.t[1],
            m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + self.t[2],
        ]
    }

    /// Applies only the linear part (for directions).
    pub fn apply_vector(&self, v: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        [
            m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
        ]
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Affine3) -> Affine3 {
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = (0..3).map(|k| self.m[i][k] * other.m[k][j]).sum();
            }
        }
        Affine3 {
            m,
            t: self.apply(other.t),
        }
    }

    /// The inverse map, or `None` when the linear part is singular.
    pub fn inverse(&self) -> Option<Affine3> {
        let m = &self.m;
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        if !det.is_finite() || det.abs() < 1e-12 {
            return None;
        }
        let inv_det = 1.0 / det;
        let inv = [
            [
                (m[1][1] * m[2][2] - m[1][2] * m[2][1]) * inv_det,
                (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * inv_det,
                (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * inv_det,
            ],
            [
                (m[1][2] * m[2][0] - m[1][0] * m[2][2]) * inv_det,
                (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * inv_det,
                (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * inv_det,
            ],
            [
                (m[1][0] * m[2][1] - m[1][1] * m[2][0]) * inv_det,
                (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * inv_det,
                (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * inv_det,
            ],
        ];
        let lin = Affine3 {
            m: inv,
            t: [0.0; 3],
        };
        let t = lin.apply(self.t);
        Some(Affine3 {
            m: inv,
            t: [-t[0], -t[1], -t[2]],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_undoes_map() {
        let a = Affine3::from_3x4(&[
            6.927964e-03,
            -9.999722e-01,
            -2.757829e-03,
            -2.457729e-02,
            -1.162982e-03,
            2.749836e-03,
            -9.999955e-01,
            -6.127237e-02,
            9.999753e-01,
            6.931141e-03,
            -1.143899e-03,
            -3.321029e-01,
        ]);
        let inv = a.inverse().expect("invertible");
        let p = [12.5, -3.25, 0.75];
        let q = inv.apply(a.apply(p));
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() < 1e-9, "{p:?} vs {q:?}");
        }
    }

    #[test]
    fn singular_has_no_inverse() {
        let mut a = Affine3::IDENTITY;
        a.m[2] = [0.0, 0.0, 0.0];
        assert!(a.inverse().is_none());
    }
}
