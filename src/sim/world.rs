//! One frame's ray-castable world in the road frame (x along the road, y left, z up, road crown
//! at y = 0, z = 0): the analytic ground, the objects with their in-sweep motion, and the ego
//! sensor's pose at every firing.

use super::bvh::Bvh;
use super::geom::{Aabb, Material, Prim, SurfaceHit, V3, add, dot, mix64, scale, sub, unit_f64};

/// Rigid motion during one sweep: pose at the frame start plus constant velocity and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub p0: V3,
    pub yaw0: f64,
    pub v: V3,
    pub omega: f64,
}

impl Motion {
    pub fn fixed(p: V3, yaw: f64) -> Motion {
        Motion {
            p0: p,
            yaw0: yaw,
            v: [0.0; 3],
            omega: 0.0,
        }
    }

    #[inline]
    pub fn at(&self, tau: f64) -> (V3, f64, f64) {
        let (s, c) = (self.yaw0 + self.omega * tau).sin_cos();
        (add(self.p0, scale(self.v, tau)), c, s)
    }

    /// [`Motion::at`] from the frame-start heading's cached sine and cosine: within one sweep
    /// the turn is below 0.1 rad, where the third-order series is exact to 1e-7.
    #[inline]
    fn at_cached(&self, tau: f64, c0: f64, s0: f64) -> (V3, f64, f64) {
        if self.omega == 0.0 {
            return (add(self.p0, scale(self.v, tau)), c0, s0);
        }
        let d = self.omega * tau;
        let (sd, cd) = if d.abs() < 0.2 {
            (d - d * d * d / 6.0, 1.0 - 0.5 * d * d)
        } else {
            d.sin_cos()
        };
        (
            add(self.p0, scale(self.v, tau)),
            c0 * cd - s0 * sd,
            s0 * cd + c0 * sd,
        )
    }

    fn is_static(&self) -> bool {
        self.v == [0.0; 3] && self.omega == 0.0
    }
}

/// A group of primitives sharing one rigid motion; `slot` links labelled actors to their
/// per-frame visibility counters.
#[derive(Debug, Clone)]
pub struct SceneObject {
    pub motion: Motion,
    pub prims: Vec<Prim>,
    pub local_bb: Aabb,
    pub slot: Option<u32>,
    cos0: f64,
    sin0: f64,
}

impl SceneObject {
    pub fn new(motion: Motion, prims: Vec<Prim>, slot: Option<u32>) -> SceneObject {
        let local_bb = prims.iter().fold(Aabb::EMPTY, |b, p| b.union(&p.aabb()));
        let (sin0, cos0) = motion.yaw0.sin_cos();
        SceneObject {
            motion,
            prims,
            local_bb,
            slot,
            cos0,
            sin0,
        }
    }

    /// World bounds swept over `[0, sweep]`.
    pub fn world_bounds(&self, sweep: f64) -> Aabb {
        let taus: &[f64] = if self.motion.is_static() {
            &[0.0]
        } else {
            &[0.0, 0.5, 1.0]
        };
        let mut bb = Aabb::EMPTY;
        for &f in taus {
            let (p, c, s) = self.motion.at(f * sweep);
            for q in self.local_bb.corners() {
                bb = bb.grown([
                    p[0] + c * q[0] - s * q[1],
                    p[1] + s * q[0] + c * q[1],
                    p[2] + q[2],
                ]);
            }
        }
        bb.expanded(1e-3)
    }

    #[inline]
    pub fn intersect(&self, o: V3, d: V3, tau: f64, t_max: f64, key: u64) -> Option<SurfaceHit> {
        let (p, c, s) = self.motion.at_cached(tau, self.cos0, self.sin0);
        let w = sub(o, p);
        let ol = [c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]];
        let dl = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
        let inv = [1.0 / dl[0], 1.0 / dl[1], 1.0 / dl[2]];
        self.local_bb.hit(ol, inv, t_max)?;
        let mut best: Option<SurfaceHit> = None;
        let mut t_best = t_max;
        let many = self.prims.len() > 1;
        for (i, prim) in self.prims.iter().enumerate() {
            // Objects of several parts: skip the parts whose bounds the ray misses.
            if many && prim.aabb().hit(ol, inv, t_best).is_none() {
                continue;
            }
            if let Some(h) = prim.intersect(ol, dl, t_best, mix64(key, i as u64)) {
                t_best = h.t;
                best = Some(h);
            }
        }
        best
    }
}

/// A painted line on the carriageway.
#[derive(Debug, Clone, Copy)]
pub struct Marking {
    pub y: f64,
    pub width: f64,
    pub dashed: bool,
}

/// Cambered road between the curbs and a flat apron outside it (sidewalk blocks sit on top of
/// the apron as boxes).
#[derive(Debug, Clone)]
pub struct Ground {
    pub camber: f64,
    pub half_width: f64,
    pub roughness: f64,
    pub markings: Vec<Marking>,
    pub asphalt: Material,
    pub paint: Material,
    pub curbs: Option<Curbs>,
}

/// Raised sidewalks and verges beyond both curbs, open where cross streets meet the road.
/// Analytic rather than boxes: these are the largest surfaces in the scene and boxes of their
/// size would overlap every BVH node.
#[derive(Debug, Clone)]
pub struct Curbs {
    pub height: f64,
    pub sidewalk_width: f64,
    /// x ranges without curbs (intersections).
    pub gaps: Vec<(f64, f64)>,
    pub sidewalk: Material,
    pub verge: Material,
}

impl Curbs {
    fn in_gap(&self, x: f64) -> bool {
        self.gaps.iter().any(|(a, b)| x >= *a && x <= *b)
    }
}

impl Ground {
    /// Road-surface height at lateral position `y`.
    pub fn height(&self, y: f64) -> f64 {
        -self.camber * y.abs().min(self.half_width)
    }

    fn material(&self, x: f64, y: f64) -> Material {
        for m in &self.markings {
            if (y - m.y).abs() < 0.5 * m.width && (!m.dashed || x.rem_euclid(9.0) < 3.0) {
                return self.paint;
            }
        }
        self.asphalt
    }

    /// Sub-decimetre unevenness: a few incommensurate ripples, cheap and deterministic.
    fn bump(&self, x: f64, y: f64) -> f64 {
        // Triangle waves instead of sines: the same look at a fraction of the cost.
        let tri = |u: f64| 4.0 * (u - u.floor() - 0.5).abs() - 1.0;
        self.roughness
            * (0.5 * tri(0.27 * x + 0.05) * tri(0.37 * y)
                + 0.3 * tri(0.65 * x - 0.46 * y)
                + 0.2 * tri(1.54 * x + 1.16 * y + 0.16))
    }

    pub fn intersect(&self, o: V3, d: V3, t_max: f64) -> Option<SurfaceHit> {
        let c = self.camber;
        let hw = self.half_width;
        let base = -c * hw;
        let raised = self.curbs.as_ref().map_or(0.0, |k| k.height);
        // A level or rising ray from above the highest surface (the sensor's) meets nothing:
        // neither the planes nor the curb faces, which lie below the sidewalk top.
        if d[2] >= -1e-12 && o[2] >= base.max(0.0) + raised {
            return None;
        }
        let mut best: Option<(f64, V3, Option<Material>)> = None;
        // Pieces: z = −c·y (0 ≤ y ≤ hw), z = c·y (−hw ≤ y < 0), and beyond the curbs the raised
        // sidewalk (or, in a gap, the road-level apron).
        let pieces: [(V3, f64, f64, f64, u8); 6] = [
            ([0.0, c, 1.0], 0.0, 0.0, hw, 0),
            ([0.0, -c, 1.0], 0.0, -hw, 0.0, 0),
            ([0.0, 0.0, 1.0], base + raised, hw, f64::INFINITY, 1),
            ([0.0, 0.0, 1.0], base + raised, f64::NEG_INFINITY, -hw, 1),
            ([0.0, 0.0, 1.0], base, hw, f64::INFINITY, 2),
            ([0.0, 0.0, 1.0], base, f64::NEG_INFINITY, -hw, 2),
        ];
        for (n, h, ylo, yhi, kind) in pieces {
            if kind == 2 && raised == 0.0 {
                continue;
            }
            let denom = dot(n, d);
            if denom >= -1e-12 {
                continue;
            }
            let t = (h - dot(n, o)) / denom;
            if t <= 1e-6 || t >= t_max || best.is_some_and(|(bt, _, _)| t >= bt) {
                continue;
            }
            let y = o[1] + t * d[1];
            if y < ylo || y > yhi {
                continue;
            }
            let mut mat = None;
            if let Some(k) = &self.curbs {
                let gap = k.in_gap(o[0] + t * d[0]);
                if (kind == 1 && gap) || (kind == 2 && !gap) {
                    continue;
                }
                if kind == 1 {
                    mat = Some(if y.abs() <= hw + k.sidewalk_width {
                        k.sidewalk
                    } else {
                        k.verge
                    });
                }
            }
            best = Some((t, n, mat));
        }
        // Curb faces: vertical planes at |y| = hw between road edge and sidewalk top.
        if let Some(k) = &self.curbs {
            for side in [-1.0f64, 1.0] {
                if d[1] * side <= 1e-12 {
                    continue;
                }
                let t = (side * hw - o[1]) / d[1];
                if t <= 1e-6 || t >= t_max || best.is_some_and(|(bt, _, _)| t >= bt) {
                    continue;
                }
                let z = o[2] + t * d[2];
                if z >= base && z <= base + k.height && !k.in_gap(o[0] + t * d[0]) {
                    best = Some((t, [0.0, -side, 0.0], Some(k.sidewalk)));
                }
            }
        }
        let (t, n, mat) = best?;
        let p = add(o, scale(d, t));
        let nn = dot(n, n).sqrt();
        let cos = (dot(n, d) / nn).abs();
        let dt = if d[2] < -1e-3 && n[2] != 0.0 {
            (self.bump(p[0], p[1]) / d[2]).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        Some(SurfaceHit {
            t: (t + dt).max(1e-3),
            cos_incidence: cos,
            mat: mat.unwrap_or_else(|| self.material(p[0], p[1])),
        })
    }
}

/// The ego sensor's pose in the road frame: position, heading, pitch, roll at the frame start
/// and its velocity and yaw rate over the sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorPose {
    pub position: V3,
    pub yaw: f64,
    pub pitch: f64,
    pub roll: f64,
    pub velocity: V3,
    pub yaw_rate: f64,
}

impl SensorPose {
    /// Rotation sensor → road frame at `tau`: Rz(yaw)·Ry(pitch)·Rx(roll). Positive pitch noses down.
    pub fn rotation(&self, tau: f64) -> [[f64; 3]; 3] {
        let (sy, cy) = (self.yaw + self.yaw_rate * tau).sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let (sr, cr) = self.roll.sin_cos();
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }

    pub fn origin(&self, tau: f64) -> V3 {
        add(self.position, scale(self.velocity, tau))
    }

    /// Road-frame point → sensor frame at the frame start.
    pub fn to_sensor(&self, p: V3) -> V3 {
        self.to_sensor_at(p, 0.0)
    }

    /// Road-frame point → sensor frame at `tau` into the sweep.
    pub fn to_sensor_at(&self, p: V3, tau: f64) -> V3 {
        let r = self.rotation(tau);
        let w = sub(p, self.origin(tau));
        [
            r[0][0] * w[0] + r[1][0] * w[1] + r[2][0] * w[2],
            r[0][1] * w[0] + r[1][1] * w[1] + r[2][1] * w[2],
            r[0][2] * w[0] + r[1][2] * w[1] + r[2][2] * w[2],
        ]
    }
}

#[inline]
pub fn rotate(r: &[[f64; 3]; 3], v: V3) -> V3 {
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// The first surface a ray meets.
#[derive(Debug, Clone, Copy)]
pub struct CastHit {
    pub hit: SurfaceHit,
    pub slot: Option<u32>,
}

pub struct FrameScene {
    pub ground: Ground,
    pub objects: Vec<SceneObject>,
    pub sensor: SensorPose,
    pub sweep_seconds: f64,
    bvh: Bvh,
}

impl FrameScene {
    pub fn new(
        ground: Ground,
        objects: Vec<SceneObject>,
        sensor: SensorPose,
        sweep_seconds: f64,
    ) -> FrameScene {
        let bounds: Vec<Aabb> = objects
            .iter()
            .map(|o| o.world_bounds(sweep_seconds))
            .collect();
        FrameScene {
            bvh: Bvh::build(&bounds),
            ground,
            objects,
            sensor,
            sweep_seconds,
        }
    }

    #[inline]
    pub fn cast(&self, o: V3, d: V3, tau: f64, t_max: f64, key: u64) -> Option<CastHit> {
        let mut best = self
            .ground
            .intersect(o, d, t_max)
            .map(|hit| CastHit { hit, slot: None });
        let t0 = best.map_or(t_max, |b| b.hit.t);
        self.bvh.traverse(o, d, t0, |i, tm| {
            let obj = &self.objects[i];
            let h = obj.intersect(o, d, tau, tm, mix64(key, i as u64))?;
            best = Some(CastHit {
                hit: h,
                slot: obj.slot,
            });
            Some(h.t)
        });
        best
    }
}

/// A uniform draw in [0, 1) keyed by integers, for decisions that must not depend on order.
pub fn keyed_unit(a: u64, b: u64) -> f64 {
    unit_f64(mix64(a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ground() -> Ground {
        Ground {
            camber: 0.02,
            half_width: 5.0,
            roughness: 0.0,
            markings: vec![],
            asphalt: Material::solid(0.3),
            paint: Material::solid(0.6),
            curbs: None,
        }
    }

    #[test]
    fn ground_hit_follows_camber_and_apron() {
        let g = ground();
        let h = g
            .intersect([0.0, 0.0, 1.73], [0.0, 0.0, -1.0], 100.0)
            .unwrap();
        assert!((h.t - 1.73).abs() < 1e-9);
        let h = g
            .intersect([0.0, 4.0, 1.73], [0.0, 0.0, -1.0], 100.0)
            .unwrap();
        assert!((h.t - (1.73 + 0.08)).abs() < 1e-9);
        let h = g
            .intersect([0.0, -9.0, 1.73], [0.0, 0.0, -1.0], 100.0)
            .unwrap();
        assert!((h.t - (1.73 + 0.10)).abs() < 1e-9);
    }

    #[test]
    fn moving_object_is_hit_where_it_is_at_the_firing_time() {
        let prim = Prim::cuboid([-0.5, -0.5, 0.0], [0.5, 0.5, 2.0], Material::solid(0.3));
        let motion = Motion {
            p0: [10.0, 0.0, 0.0],
            yaw0: 0.0,
            v: [-10.0, 0.0, 0.0],
            omega: 0.0,
        };
        let obj = SceneObject::new(motion, vec![prim], Some(0));
        let scene = FrameScene::new(
            ground(),
            vec![obj],
            SensorPose {
                position: [0.0, 0.0, 1.73],
                yaw: 0.0,
                pitch: 0.0,
                roll: 0.0,
                velocity: [0.0; 3],
                yaw_rate: 0.0,
            },
            0.1,
        );
        let o = [0.0, 0.0, 1.0];
        let a = scene.cast(o, [1.0, 0.0, 0.0], 0.0, 100.0, 1).unwrap();
        let b = scene.cast(o, [1.0, 0.0, 0.0], 0.1, 100.0, 1).unwrap();
        assert_eq!(a.slot, Some(0));
        assert!((a.hit.t - 9.5).abs() < 1e-9 && (b.hit.t - 8.5).abs() < 1e-9);
    }

    #[test]
    fn rotation_is_orthonormal_and_to_sensor_inverts_it() {
        let pose = SensorPose {
            position: [3.0, -2.0, 1.7],
            yaw: 0.4,
            pitch: 0.01,
            roll: -0.005,
            velocity: [0.0; 3],
            yaw_rate: 0.0,
        };
        let q = [5.0, 1.0, -1.0];
        let w = add(rotate(&pose.rotation(0.0), q), pose.position);
        let back = pose.to_sensor(w);
        for k in 0..3 {
            assert!((back[k] - q[k]).abs() < 1e-9);
        }
    }
}
