//! Ray-castable analytic primitives in an object's local frame (x forward, y left, z up) and the
//! surface materials the sensor model reads.

pub type V3 = [f64; 3];

#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
pub fn normalize(a: V3) -> V3 {
    let n = norm(a);
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
}

/// Surface optics on the KITTI reflectance scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Reflectivity ρ before incidence and range fall-off.
    pub rho: f32,
    /// Probability that a geometric hit produces a return (glass < 1; the ray is then lost).
    pub keep: f32,
    /// Probability that a ray entering the volume hits anything inside (tree crowns, hedges);
    /// 1 for solid surfaces. A ray that misses passes through as if the primitive were absent.
    pub porosity: f32,
    /// Retro-reflectors (plates, signs) keep their brightness at grazing incidence.
    pub retro: bool,
}

impl Material {
    pub const fn solid(rho: f32) -> Material {
        Material {
            rho,
            keep: 1.0,
            porosity: 1.0,
            retro: false,
        }
    }
    pub const fn glass(rho: f32, keep: f32) -> Material {
        Material {
            rho,
            keep,
            porosity: 1.0,
            retro: false,
        }
    }
    pub const fn porous(rho: f32, hit_probability: f32) -> Material {
        Material {
            rho,
            keep: 1.0,
            porosity: hit_probability,
            retro: false,
        }
    }
    pub const fn retro(rho: f32) -> Material {
        Material {
            rho,
            keep: 1.0,
            porosity: 1.0,
            retro: true,
        }
    }
}

/// Axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };

    pub fn from_points(points: &[V3]) -> Aabb {
        points.iter().fold(Aabb::EMPTY, |b, p| b.grown(*p))
    }

    pub fn grown(&self, p: V3) -> Aabb {
        Aabb {
            min: [
                self.min[0].min(p[0]),
                self.min[1].min(p[1]),
                self.min[2].min(p[2]),
            ],
            max: [
                self.max[0].max(p[0]),
                self.max[1].max(p[1]),
                self.max[2].max(p[2]),
            ],
        }
    }

    pub fn union(&self, o: &Aabb) -> Aabb {
        self.grown(o.min).grown(o.max)
    }

    pub fn expanded(&self, m: f64) -> Aabb {
        Aabb {
            min: sub(self.min, [m; 3]),
            max: add(self.max, [m; 3]),
        }
    }

    pub fn center(&self) -> V3 {
        scale(add(self.min, self.max), 0.5)
    }

    pub fn corners(&self) -> [V3; 8] {
        let (a, b) = (self.min, self.max);
        [
            [a[0], a[1], a[2]],
            [b[0], a[1], a[2]],
            [a[0], b[1], a[2]],
            [b[0], b[1], a[2]],
            [a[0], a[1], b[2]],
            [b[0], a[1], b[2]],
            [a[0], b[1], b[2]],
            [b[0], b[1], b[2]],
        ]
    }

    /// Entry parameter of the ray `o + t·d` (`inv_d` = 1/d per axis) if it meets the box within
    /// `[0, t_max]`.
    #[inline]
    pub fn hit(&self, o: V3, inv_d: V3, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for k in 0..3 {
            let a = (self.min[k] - o[k]) * inv_d[k];
            let b = (self.max[k] - o[k]) * inv_d[k];
            let (lo, hi) = if a < b { (a, b) } else { (b, a) };
            // NaN (0·∞ for a ray in the slab plane) compares false and leaves the bounds alone.
            if lo > t0 {
                t0 = lo;
            }
            if hi < t1 {
                t1 = hi;
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

/// One edge of a convex side profile in the x–z plane: inside where `n·(x, z) ≤ c`.
#[derive(Debug, Clone, Copy)]
pub struct ProfileEdge {
    pub n: [f64; 2],
    pub c: f64,
    pub mat: Material,
}

/// A geometric shape in local coordinates.
#[derive(Debug, Clone)]
pub enum Shape {
    Cuboid {
        min: V3,
        max: V3,
    },
    /// A convex x–z polygon extruded over `y ∈ [y_center − y_half, y_center + y_half]`; side faces
    /// take the primitive's material, the profile faces their edge's.
    Extrusion {
        edges: Vec<ProfileEdge>,
        y_center: f64,
        y_half: f64,
        bounds: Aabb,
    },
    Cylinder {
        center: V3,
        axis: V3,
        half_len: f64,
        radius: f64,
    },
    Ellipsoid {
        center: V3,
        radii: V3,
    },
    Capsule {
        a: V3,
        b: V3,
        radius: f64,
    },
}

/// A facade's window grid: glass between floors and window columns.
#[derive(Debug, Clone, Copy)]
pub struct WindowGrid {
    pub glass: Material,
    pub floor_height: f64,
    pub window_height: f64,
    pub column_period: f64,
    pub window_width: f64,
    /// The horizontal axis the facade runs along (0: x, 1: y); windows sit on the faces normal to
    /// the other one.
    pub run_axis: usize,
    /// A shop front: the ground floor is glazed from 0.5 m to 2.8 m over most of each column.
    pub storefront: bool,
}

#[derive(Debug, Clone)]
pub struct Prim {
    pub shape: Shape,
    pub mat: Material,
    pub windows: Option<WindowGrid>,
    /// The shape's bounds, kept for a cheap rejection test before the exact intersection.
    bounds: Aabb,
}

/// A hit: ray parameter, |cos| of the incidence angle, and the surface material.
#[derive(Debug, Clone, Copy)]
pub struct SurfaceHit {
    pub t: f64,
    pub cos_incidence: f64,
    pub mat: Material,
}

const EPS: f64 = 1e-6;

/// Deterministic 64-bit mixing (splitmix64 finaliser), used where a per-ray random decision must
/// not depend on evaluation order.
#[inline]
pub fn mix64(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[inline]
pub fn unit_f64(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

impl Prim {
    pub fn new(shape: Shape, mat: Material) -> Prim {
        let bounds = shape_bounds(&shape);
        Prim {
            shape,
            mat,
            windows: None,
            bounds,
        }
    }

    pub fn cuboid(min: V3, max: V3, mat: Material) -> Prim {
        Prim::new(Shape::Cuboid { min, max }, mat)
    }

    pub fn cylinder(center: V3, axis: V3, half_len: f64, radius: f64, mat: Material) -> Prim {
        Prim::new(
            Shape::Cylinder {
                center,
                axis: normalize(axis),
                half_len,
                radius,
            },
            mat,
        )
    }

    pub fn ellipsoid(center: V3, radii: V3, mat: Material) -> Prim {
        Prim::new(Shape::Ellipsoid { center, radii }, mat)
    }

    pub fn sphere(center: V3, r: f64, mat: Material) -> Prim {
        Prim::ellipsoid(center, [r; 3], mat)
    }

    pub fn capsule(a: V3, b: V3, radius: f64, mat: Material) -> Prim {
        Prim::new(Shape::Capsule { a, b, radius }, mat)
    }

    /// `profile`: convex polygon in (x, z), counter-clockwise with x to the right and z up;
    /// `edge_mats[i]` is the material of the edge from vertex i to i+1.
    pub fn extrusion(
        profile: &[[f64; 2]],
        edge_mats: &[Material],
        y_center: f64,
        y_half: f64,
        side_mat: Material,
    ) -> Prim {
        let n = profile.len();
        let mut edges = Vec::with_capacity(n);
        let mut pts = Vec::with_capacity(2 * n);
        for i in 0..n {
            let p = profile[i];
            let q = profile[(i + 1) % n];
            let (dx, dz) = (q[0] - p[0], q[1] - p[1]);
            // Counter-clockwise in (x, z): the outward normal is the edge direction turned clockwise.
            let len = (dx * dx + dz * dz).sqrt().max(1e-12);
            let nn = [dz / len, -dx / len];
            edges.push(ProfileEdge {
                n: nn,
                c: nn[0] * p[0] + nn[1] * p[1],
                mat: edge_mats[i.min(edge_mats.len().saturating_sub(1))],
            });
            pts.push([p[0], y_center - y_half, p[1]]);
            pts.push([p[0], y_center + y_half, p[1]]);
        }
        Prim::new(
            Shape::Extrusion {
                edges,
                y_center,
                y_half,
                bounds: Aabb::from_points(&pts),
            },
            side_mat,
        )
    }

    /// This primitive turned by `quarter_turns` × 90° counter-clockwise about the vertical axis,
    /// then moved by `offset`. Every shape is exact under quarter turns (boxes and ellipsoid radii
    /// stay axis-aligned), which is all the static world needs: cross streets, parked bicycles
    /// across or along the curb.
    pub fn quarter_turned(&self, quarter_turns: i32, offset: V3) -> Prim {
        let k = quarter_turns.rem_euclid(4);
        let rot = |v: V3| -> V3 {
            match k {
                0 => v,
                1 => [-v[1], v[0], v[2]],
                2 => [-v[0], -v[1], v[2]],
                _ => [v[1], -v[0], v[2]],
            }
        };
        let place = |v: V3| add(rot(v), offset);
        let swap = |v: V3| if k % 2 == 1 { [v[1], v[0], v[2]] } else { v };
        let shape = match &self.shape {
            Shape::Cuboid { min, max } => {
                let (a, b) = (place(*min), place(*max));
                Shape::Cuboid {
                    min: [a[0].min(b[0]), a[1].min(b[1]), a[2].min(b[2])],
                    max: [a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2])],
                }
            }
            Shape::Extrusion {
                edges,
                y_center,
                y_half,
                bounds,
            } if k == 0 => Shape::Extrusion {
                edges: edges.clone(),
                y_center: y_center + offset[1],
                y_half: *y_half,
                bounds: Aabb {
                    min: add(bounds.min, offset),
                    max: add(bounds.max, offset),
                },
            },
            // Extrusions (vehicle bodies) only live in actor frames; a turned one keeps its
            // bounds so that nothing downstream breaks.
            Shape::Extrusion { .. } => self.shape.clone(),
            Shape::Cylinder {
                center,
                axis,
                half_len,
                radius,
            } => Shape::Cylinder {
                center: place(*center),
                axis: rot(*axis),
                half_len: *half_len,
                radius: *radius,
            },
            Shape::Ellipsoid { center, radii } => Shape::Ellipsoid {
                center: place(*center),
                radii: swap(*radii),
            },
            Shape::Capsule { a, b, radius } => Shape::Capsule {
                a: place(*a),
                b: place(*b),
                radius: *radius,
            },
        };
        let windows = self.windows.map(|mut g| {
            if k % 2 == 1 {
                g.run_axis = 1 - g.run_axis.min(1);
            }
            g
        });
        let mut p = Prim::new(shape, self.mat);
        p.windows = windows;
        p
    }

    pub fn aabb(&self) -> Aabb {
        self.bounds
    }
}

fn shape_bounds(shape: &Shape) -> Aabb {
    {
        match shape {
            Shape::Cuboid { min, max } => Aabb {
                min: *min,
                max: *max,
            },
            Shape::Extrusion { bounds, .. } => *bounds,
            Shape::Cylinder {
                center,
                axis,
                half_len,
                radius,
            } => {
                // Disc extent across each world axis is r·sqrt(1 − a_k²).
                let ext = [0, 1, 2].map(|k| {
                    half_len * axis[k].abs() + radius * (1.0 - axis[k] * axis[k]).max(0.0).sqrt()
                });
                Aabb {
                    min: sub(*center, ext),
                    max: add(*center, ext),
                }
            }
            Shape::Ellipsoid { center, radii } => Aabb {
                min: sub(*center, *radii),
                max: add(*center, *radii),
            },
            Shape::Capsule { a, b, radius } => Aabb::from_points(&[*a, *b]).expanded(*radius),
        }
    }
}

impl Prim {
    /// First hit of the unit-direction ray `o + t·d` with `EPS < t < t_max`. `ray_key` drives the
    /// stochastic decisions of porous volumes.
    pub fn intersect(&self, o: V3, d: V3, t_max: f64, ray_key: u64) -> Option<SurfaceHit> {
        match &self.shape {
            Shape::Cuboid { min, max } => {
                let (t0, t1, axis) = slab(o, d, *min, *max)?;
                if self.mat.porosity < 1.0 {
                    return self.porous_hit(t0.max(0.0), t1, t_max, ray_key);
                }
                if t0 <= EPS || t0 >= t_max {
                    return None;
                }
                let mat = match &self.windows {
                    Some(grid) => facade_material(self.mat, grid, add(o, scale(d, t0)), axis),
                    None => self.mat,
                };
                Some(SurfaceHit {
                    t: t0,
                    cos_incidence: d[axis].abs(),
                    mat,
                })
            }
            Shape::Extrusion {
                edges,
                y_center,
                y_half,
                ..
            } => {
                let mut t_in = f64::NEG_INFINITY;
                let mut t_out = f64::INFINITY;
                let mut cos_in = 1.0;
                let mut mat_in = self.mat;
                let oy = o[1] - y_center;
                let sides = [
                    (d[1], y_half - oy, self.mat),
                    (-d[1], y_half + oy, self.mat),
                ];
                let profile = edges.iter().map(|e| {
                    (
                        e.n[0] * d[0] + e.n[1] * d[2],
                        e.c - (e.n[0] * o[0] + e.n[1] * o[2]),
                        e.mat,
                    )
                });
                for (denom, num, mat) in sides.into_iter().chain(profile) {
                    let before = t_in;
                    if !clip(num, denom, &mut t_in, &mut t_out) {
                        return None;
                    }
                    if t_in > before {
                        cos_in = denom.abs();
                        mat_in = mat;
                    }
                }
                if t_in > t_out || t_in <= EPS || t_in >= t_max {
                    return None;
                }
                Some(SurfaceHit {
                    t: t_in,
                    cos_incidence: cos_in,
                    mat: mat_in,
                })
            }
            Shape::Cylinder {
                center,
                axis,
                half_len,
                radius,
            } => cylinder_hit(o, d, *center, *axis, *half_len, *radius, t_max).map(|(t, c)| {
                SurfaceHit {
                    t,
                    cos_incidence: c,
                    mat: self.mat,
                }
            }),
            Shape::Ellipsoid { center, radii } => {
                let inv = [1.0 / radii[0], 1.0 / radii[1], 1.0 / radii[2]];
                let oc = sub(o, *center);
                let os = [oc[0] * inv[0], oc[1] * inv[1], oc[2] * inv[2]];
                let ds = [d[0] * inv[0], d[1] * inv[1], d[2] * inv[2]];
                let a = dot(ds, ds);
                let b = dot(os, ds);
                let c = dot(os, os) - 1.0;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let t0 = (-b - sq) / a;
                let t1 = (-b + sq) / a;
                if self.mat.porosity < 1.0 {
                    return self.porous_hit(t0.max(0.0), t1, t_max, ray_key);
                }
                if t0 <= EPS || t0 >= t_max {
                    return None;
                }
                let p = add(os, scale(ds, t0));
                let n = normalize([p[0] * inv[0], p[1] * inv[1], p[2] * inv[2]]);
                Some(SurfaceHit {
                    t: t0,
                    cos_incidence: dot(n, d).abs(),
                    mat: self.mat,
                })
            }
            Shape::Capsule { a, b, radius } => {
                capsule_hit(o, d, *a, *b, *radius, t_max).map(|(t, c)| SurfaceHit {
                    t,
                    cos_incidence: c,
                    mat: self.mat,
                })
            }
        }
    }

    /// A porous volume returns from a random depth inside the chord with its hit probability.
    fn porous_hit(&self, t0: f64, t1: f64, t_max: f64, ray_key: u64) -> Option<SurfaceHit> {
        if t1 <= t0 || t0 >= t_max {
            return None;
        }
        let h = mix64(ray_key, 0x51ed_270b_a3c1_0f00);
        if unit_f64(h) >= self.mat.porosity as f64 {
            return None;
        }
        // Leaves near the surface are hit more often than deep ones: the square biases depth
        // towards the entry point.
        let u = unit_f64(mix64(h, 7));
        let t = t0 + u * u * (t1 - t0) * 0.8;
        (t > EPS && t < t_max).then_some(SurfaceHit {
            t,
            cos_incidence: 0.6,
            mat: self.mat,
        })
    }
}

/// Cyrus–Beck clip of the parameter interval against one half-space `denom·t ≤ num`.
#[inline]
fn clip(num: f64, denom: f64, t_in: &mut f64, t_out: &mut f64) -> bool {
    if denom.abs() < 1e-15 {
        return num >= 0.0;
    }
    let t = num / denom;
    if denom < 0.0 {
        if t > *t_in {
            *t_in = t;
        }
    } else if t < *t_out {
        *t_out = t;
    }
    *t_in <= *t_out
}

/// Slab test returning (t_enter, t_exit, axis of the entry face).
#[inline]
fn slab(o: V3, d: V3, min: V3, max: V3) -> Option<(f64, f64, usize)> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    let mut axis = 0;
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if o[k] < min[k] || o[k] > max[k] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[k];
        let a = (min[k] - o[k]) * inv;
        let b = (max[k] - o[k]) * inv;
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        if lo > t0 {
            t0 = lo;
            axis = k;
        }
        t1 = t1.min(hi);
        if t0 > t1 {
            return None;
        }
    }
    (t1 > 0.0).then_some((t0, t1, axis))
}

fn facade_material(wall: Material, grid: &WindowGrid, p: V3, axis: usize) -> Material {
    // Windows sit on the faces normal to the horizontal axis the facade does not run along.
    let run = grid.run_axis.min(1);
    if axis != 1 - run {
        return wall;
    }
    let fz = p[2].rem_euclid(grid.floor_height);
    let fx = p[run].rem_euclid(grid.column_period);
    // Heights are measured from the facade's own base (its box starts at the sidewalk top).
    if grid.storefront && p[2] < grid.floor_height {
        return if p[2] > 0.5 && p[2] < 2.8 && fx < 0.85 * grid.column_period {
            grid.glass
        } else {
            wall
        };
    }
    let lower = 0.5 * (grid.floor_height - grid.window_height);
    if p[2] > 1.0 && fz > lower && fz < lower + grid.window_height && fx < grid.window_width {
        grid.glass
    } else {
        wall
    }
}

fn cylinder_hit(
    o: V3,
    d: V3,
    c: V3,
    axis: V3,
    half: f64,
    r: f64,
    t_max: f64,
) -> Option<(f64, f64)> {
    let w = sub(o, c);
    let ad = dot(d, axis);
    let aw = dot(w, axis);
    let dp = sub(d, scale(axis, ad));
    let wp = sub(w, scale(axis, aw));
    let a = dot(dp, dp);
    let mut best: Option<(f64, f64)> = None;
    if a > 1e-12 {
        let b = dot(wp, dp);
        let cc = dot(wp, wp) - r * r;
        let disc = b * b - a * cc;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t > EPS && t < t_max && (aw + t * ad).abs() <= half {
                let radial = add(wp, scale(dp, t));
                let n = scale(radial, 1.0 / r);
                best = Some((t, dot(n, d).abs()));
            }
        }
    }
    if ad.abs() > 1e-12 {
        for s in [-1.0, 1.0] {
            let t = (s * half - aw) / ad;
            if t > EPS && t < t_max && best.is_none_or(|(bt, _)| t < bt) {
                let q = add(wp, scale(dp, t));
                if dot(q, q) <= r * r {
                    best = Some((t, ad.abs()));
                }
            }
        }
    }
    best
}

fn capsule_hit(o: V3, d: V3, a: V3, b: V3, r: f64, t_max: f64) -> Option<(f64, f64)> {
    let ba = sub(b, a);
    let oa = sub(o, a);
    let baba = dot(ba, ba);
    let bard = dot(ba, d);
    let baoa = dot(ba, oa);
    let rdoa = dot(d, oa);
    let oaoa = dot(oa, oa);
    // Infinite cylinder around the segment, in units scaled by |ba|².
    let qa = baba - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let disc = qb * qb - qa * qc;
    if disc < 0.0 {
        return None;
    }
    if qa > 1e-12 {
        let t = (-qb - disc.sqrt()) / qa;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba {
            if t <= EPS || t >= t_max {
                return None;
            }
            let p = add(o, scale(d, t));
            let foot = add(a, scale(ba, y / baba));
            let n = scale(sub(p, foot), 1.0 / r);
            return Some((t, dot(n, d).abs()));
        }
    }
    // End caps: the sphere at whichever end the cylinder hit fell beyond.
    let mut best: Option<(f64, f64)> = None;
    for centre in [a, b] {
        let oc = sub(o, centre);
        let hb = dot(d, oc);
        let hc = dot(oc, oc) - r * r;
        let h = hb * hb - hc;
        if h > 0.0 {
            let t = -hb - h.sqrt();
            if t > EPS && t < t_max && best.is_none_or(|(bt, _)| t < bt) {
                let n = scale(sub(add(o, scale(d, t)), centre), 1.0 / r);
                best = Some((t, dot(n, d).abs()));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: Material = Material::solid(0.3);

    #[test]
    fn cuboid_hit_distance_and_incidence() {
        let p = Prim::cuboid([5.0, -1.0, -1.0], [6.0, 1.0, 1.0], M);
        let h = p.intersect([0.0; 3], [1.0, 0.0, 0.0], 100.0, 0).unwrap();
        assert!((h.t - 5.0).abs() < 1e-9);
        assert!((h.cos_incidence - 1.0).abs() < 1e-9);
        assert!(p.intersect([0.0; 3], [0.0, 1.0, 0.0], 100.0, 0).is_none());
    }

    #[test]
    fn extrusion_equals_box_for_rectangular_profile() {
        let prof = [[-1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [-1.0, 1.0]];
        let p = Prim::extrusion(&prof, &[M; 4], 0.0, 0.5, M);
        let b = Prim::cuboid([-1.0, -0.5, 0.0], [1.0, 0.5, 1.0], M);
        for (o, d) in [
            ([-5.0, 0.1, 0.5], normalize([1.0, 0.05, 0.02])),
            ([0.0, -4.0, 0.3], normalize([0.1, 1.0, 0.05])),
            ([0.3, 0.2, 5.0], normalize([0.0, 0.0, -1.0])),
        ] {
            let a = p.intersect(o, d, 100.0, 0).unwrap().t;
            let c = b.intersect(o, d, 100.0, 0).unwrap().t;
            assert!((a - c).abs() < 1e-9, "{a} vs {c}");
        }
    }

    #[test]
    fn cylinder_capsule_ellipsoid_distances() {
        let cyl = Prim::cylinder([10.0, 0.0, 0.0], [0.0, 0.0, 1.0], 2.0, 0.5, M);
        assert!((cyl.intersect([0.0; 3], [1.0, 0.0, 0.0], 99.0, 0).unwrap().t - 9.5).abs() < 1e-9);
        let cap = Prim::capsule([10.0, 0.0, -1.0], [10.0, 0.0, 1.0], 0.25, M);
        assert!(
            (cap.intersect([0.0, 0.0, 1.1], [1.0, 0.0, 0.0], 99.0, 0)
                .unwrap()
                .t
                - (10.0 - (0.25f64.powi(2) - 0.01).sqrt()))
            .abs()
                < 1e-9
        );
        let e = Prim::ellipsoid([10.0, 0.0, 0.0], [2.0, 1.0, 1.0], M);
        assert!((e.intersect([0.0; 3], [1.0, 0.0, 0.0], 99.0, 0).unwrap().t - 8.0).abs() < 1e-9);
        assert!(e.intersect([0.0; 3], [1.0, 0.0, 0.0], 7.0, 0).is_none());
    }

    #[test]
    fn quarter_turns_move_every_shape_exactly() {
        let prims = [
            Prim::cuboid([1.0, 2.0, 0.0], [3.0, 2.5, 1.0], M),
            Prim::cylinder([2.0, 1.0, 0.5], [0.0, 1.0, 0.0], 0.1, 0.3, M),
            Prim::ellipsoid([2.0, 1.0, 0.5], [0.5, 0.2, 0.3], M),
            Prim::capsule([1.0, 1.0, 0.0], [2.0, 1.5, 1.0], 0.1, M),
        ];
        let offset = [10.0, -3.0, 0.2];
        for p in &prims {
            let q = p.quarter_turned(1, offset);
            // A ray and its turned copy meet the two shapes at the same distance.
            let (o, d) = ([-4.0, 0.3, 0.5], normalize([1.0, 0.25, 0.01]));
            let turn = |v: V3| [-v[1], v[0], v[2]];
            let a = p.intersect(o, d, 100.0, 0).map(|h| h.t);
            let b = q
                .intersect(add(turn(o), offset), turn(d), 100.0, 0)
                .map(|h| h.t);
            match (a, b) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{a} vs {b}"),
                (None, None) => {}
                other => panic!("{other:?} for {p:?}"),
            }
            let back = q
                .quarter_turned(3, [0.0; 3])
                .quarter_turned(0, [3.0, 10.0, -0.2]);
            let (ba, pa) = (back.aabb(), p.aabb());
            for k in 0..3 {
                assert!(
                    (ba.min[k] - pa.min[k]).abs() < 1e-9 && (ba.max[k] - pa.max[k]).abs() < 1e-9
                );
            }
        }
    }

    #[test]
    fn porous_volume_hits_about_its_probability() {
        let crown = Prim::ellipsoid(
            [10.0, 0.0, 0.0],
            [2.0, 2.0, 2.0],
            Material::porous(0.4, 0.5),
        );
        let hits = (0..4000u64)
            .filter(|k| {
                crown
                    .intersect([0.0; 3], [1.0, 0.0, 0.0], 99.0, *k)
                    .is_some()
            })
            .count();
        assert!((1700..2300).contains(&hits), "{hits}");
    }
}
