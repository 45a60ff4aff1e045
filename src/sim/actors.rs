//! Low-poly, ray-castable actor bodies (docs/simulator.md#actor-bodies-and-sizes) and their label
//! dimensions. Every body lives in its label box's frame with the origin at the bottom-face centre,
//! x forward, z up, and stays inside the box whatever its pose.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::geom::{Material, Prim, V3};
use super::sensor::sample_std_normal;
use crate::kitti::ObjectClass;

pub const GLASS_KEEP: f32 = 0.35;
const GLASS: Material = Material::glass(0.05, GLASS_KEEP);
const TYRE: Material = Material::solid(0.05);
const PLATE: Material = Material::retro(0.95);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CarStyle {
    Sedan,
    Hatchback,
    Wagon,
    Suv,
}

/// What an actor looks like.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Body {
    Car {
        style: CarStyle,
        paint: f32,
    },
    Van {
        paint: f32,
    },
    Truck {
        paint: f32,
    },
    Pedestrian {
        cloth: f32,
        skin: f32,
    },
    Cyclist {
        cloth: f32,
        frame: f32,
    },
    /// A plain box (KITTI's Misc: trailers, carts), used when replaying real label layouts.
    Misc {
        rho: f32,
    },
}

impl Body {
    pub fn class(&self) -> ObjectClass {
        match self {
            Body::Car { .. } => ObjectClass::Car,
            Body::Van { .. } => ObjectClass::Van,
            Body::Truck { .. } => ObjectClass::Truck,
            Body::Pedestrian { .. } => ObjectClass::Pedestrian,
            Body::Cyclist { .. } => ObjectClass::Cyclist,
            Body::Misc { .. } => ObjectClass::Misc,
        }
    }
}

/// Label dimensions `[l, w, h]`.
pub type Dims = [f64; 3];

fn clipped(mean: f64, sd: f64, lo: f64, hi: f64, z: f64) -> f64 {
    (mean + sd * z).clamp(lo, hi)
}

/// Per-track label size from the KITTI statistics (docs/simulator.md#actor-bodies-and-sizes), l and
/// w correlated with ρ = 0.5.
pub fn sample_dims(class: ObjectClass, rng: &mut ChaCha8Rng) -> Dims {
    let z1 = sample_std_normal(rng);
    let z2 = 0.5 * z1 + 0.75f64.sqrt() * sample_std_normal(rng);
    let z3 = sample_std_normal(rng);
    match class {
        ObjectClass::Van => [
            clipped(4.97, 0.83, 3.18, 6.91, z1),
            clipped(1.90, 0.19, 1.52, 2.52, z2),
            clipped(2.18, 0.38, 1.65, 3.50, z3),
        ],
        ObjectClass::Truck => [
            clipped(9.5, 2.9, 5.4, 16.4, z1),
            clipped(2.53, 0.25, 2.1, 3.0, z2),
            clipped(3.3, 0.5, 2.5, 4.2, z3),
        ],
        ObjectClass::Pedestrian => [
            clipped(0.82, 0.23, 0.45, 1.44, z1),
            clipped(0.68, 0.15, 0.40, 1.06, z2),
            clipped(1.74, 0.13, 1.18, 2.00, z3),
        ],
        ObjectClass::Cyclist => [
            clipped(1.76, 0.14, 1.50, 2.00, z1),
            clipped(0.63, 0.15, 0.40, 0.93, z2),
            clipped(1.74, 0.11, 1.45, 2.09, z3),
        ],
        _ => [
            clipped(3.90, 0.42, 2.80, 5.24, z1),
            clipped(1.62, 0.11, 1.30, 2.04, z2),
            clipped(1.51, 0.12, 1.25, 2.10, z3),
        ],
    }
}

pub fn sample_car_body(rng: &mut ChaCha8Rng, h: f64) -> Body {
    let style = if h > 1.65 {
        CarStyle::Suv
    } else {
        match rng.random_range(0..3) {
            0 => CarStyle::Sedan,
            1 => CarStyle::Hatchback,
            _ => CarStyle::Wagon,
        }
    };
    Body::Car {
        style,
        paint: sample_paint(rng),
    }
}

/// Car paint on the KITTI scale: black, dark colours, grey, silver, white
/// (docs/simulator.md#materials).
pub fn sample_paint(rng: &mut ChaCha8Rng) -> f32 {
    let (lo, hi): (f32, f32) = match rng.random_range(0..20) {
        0..=4 => (0.08, 0.14),
        5..=7 => (0.14, 0.22),
        8..=11 => (0.2, 0.28),
        12..=16 => (0.3, 0.38),
        _ => (0.38, 0.46),
    };
    rng.random_range(lo..hi)
}

/// Clothing reflectivity: dark (30 %), mid-tone (50 %) or light (20 %) garments.
pub fn sample_cloth(rng: &mut ChaCha8Rng) -> f32 {
    let (lo, hi): (f32, f32) = match rng.random_range(0..10) {
        0..=2 => (0.08, 0.15),
        3..=7 => (0.15, 0.3),
        _ => (0.3, 0.45),
    };
    rng.random_range(lo..hi)
}

/// How far inside its label box a vehicle's body stays (m): annotators draw the box around the
/// returns, which scatter by the range noise (σ 2 cm plus a per-laser bias of 1.5 cm), so a body
/// flush with the box would leave a third of its face points outside it.
pub const BOX_MARGIN: f64 = 0.05;

/// Articulation state: gait or pedalling phase (radians) and how far the limbs swing (0 = still).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub phase: f64,
    pub swing: f64,
}

pub fn build(body: &Body, dims: Dims, pose: Pose) -> Vec<Prim> {
    match *body {
        Body::Car { style, paint } => car(dims, style, Material::solid(paint)),
        Body::Van { paint } => van(dims, Material::solid(paint)),
        Body::Truck { paint } => truck(dims, Material::solid(paint)),
        Body::Pedestrian { cloth, skin } => pedestrian(dims, pose, cloth, skin),
        Body::Cyclist { cloth, frame } => cyclist(dims, pose, cloth, frame),
        Body::Misc { rho } => {
            let [l, w, h] = dims;
            let (hl, hw) = (0.5 * l - BOX_MARGIN, 0.5 * w - BOX_MARGIN);
            vec![Prim::cuboid(
                [-hl, -hw, 0.05],
                [hl, hw, h - 0.02],
                Material::solid(rho),
            )]
        }
    }
}

fn wheels(l: f64, w: f64, h: f64, wheelbase_frac: f64) -> Vec<Prim> {
    let r = (0.22 * h).clamp(0.28, 0.45);
    let half_base = 0.5 * wheelbase_frac * l;
    let y = 0.5 * w - 0.15;
    let mut out = Vec::with_capacity(4);
    for x in [-half_base, half_base] {
        for s in [-1.0, 1.0] {
            out.push(Prim::cylinder([x, s * y, r], [0.0, 1.0, 0.0], 0.1, r, TYRE));
        }
    }
    out
}

fn plates(l: f64, h: f64, z_frac: f64) -> Vec<Prim> {
    let (zl, zh) = (z_frac * h, z_frac * h + 0.11);
    let hl = 0.5 * l - BOX_MARGIN;
    vec![
        Prim::cuboid([-hl, -0.26, zl], [-hl + 0.02, 0.26, zh], PLATE),
        Prim::cuboid([hl - 0.02, -0.26, zl], [hl, 0.26, zh], PLATE),
    ]
}

/// Extruded side profile: a convex lower body up to the belt line and a convex greenhouse on top
/// (glass windshield, side windows and rear window; painted roof), wheels and plates.
fn car(dims: Dims, style: CarStyle, paint: Material) -> Vec<Prim> {
    let [l, w, h] = dims;
    let clr = 0.15;
    let belt = if style == CarStyle::Suv {
        0.55 * h
    } else {
        0.58 * h
    };
    let hl = 0.5 * l - BOX_MARGIN;
    let lower = [
        [-0.94 * hl, clr],
        [0.92 * hl, clr],
        [hl, 0.33 * h],
        [0.96 * hl, belt],
        [-0.98 * hl, belt],
        [-hl, 0.35 * h],
    ];
    let body_half = 0.5 * w - BOX_MARGIN;
    let mut prims = vec![Prim::extrusion(&lower, &[paint; 6], 0.0, body_half, paint)];
    // Windshield base, roof front, roof rear and rear-window base, as x positions.
    let (fb, rf, rr, rb) = match style {
        CarStyle::Sedan => (0.22, 0.04, -0.28, -0.42),
        CarStyle::Hatchback => (0.22, 0.04, -0.36, -0.46),
        CarStyle::Wagon => (0.22, 0.04, -0.44, -0.48),
        CarStyle::Suv => (0.26, 0.10, -0.44, -0.48),
    };
    let cabin = [[rb * l, belt], [fb * l, belt], [rf * l, h], [rr * l, h]];
    prims.push(Prim::extrusion(
        &cabin,
        &[paint, GLASS, paint, GLASS],
        0.0,
        0.41 * w,
        GLASS,
    ));
    prims.extend(wheels(l, w, h, 0.64));
    prims.extend(plates(l, h, 0.32));
    prims
}

/// Short bonnet, near-vertical windshield, boxy cargo body with few windows.
fn van(dims: Dims, paint: Material) -> Vec<Prim> {
    let [l, w, h] = dims;
    let clr = 0.17;
    let belt = 0.45 * h;
    let hl = 0.5 * l - BOX_MARGIN;
    let body_half = 0.5 * w - BOX_MARGIN;
    let lower = [
        [-0.98 * hl, clr],
        [0.94 * hl, clr],
        [hl, 0.3 * h],
        [0.98 * hl, belt],
        [-hl, belt],
        [-hl, 0.3 * h],
    ];
    let cab_rear = 0.5 * l - 0.42 * l;
    let cab = [
        [cab_rear, belt],
        [0.5 * l - 0.16 * l, belt],
        [0.5 * l - 0.26 * l, 0.97 * h],
        [cab_rear, 0.97 * h],
    ];
    let mut prims = vec![
        Prim::extrusion(&lower, &[paint; 6], 0.0, body_half, paint),
        Prim::extrusion(&cab, &[paint, GLASS, paint, paint], 0.0, 0.45 * w, GLASS),
        Prim::cuboid(
            [-hl, -body_half, belt],
            [cab_rear, body_half, h - 0.02],
            paint,
        ),
    ];
    prims.extend(wheels(l, w, h, 0.62));
    prims.extend(plates(l, h, 0.25));
    prims
}

fn truck(dims: Dims, paint: Material) -> Vec<Prim> {
    let [l, w, h] = dims;
    let cab_len = 2.2f64.min(0.3 * l);
    let front = 0.5 * l - BOX_MARGIN;
    let half = 0.5 * w - BOX_MARGIN;
    let mut prims = vec![
        Prim::cuboid(
            [front - cab_len, -0.97 * half, 0.45],
            [front, 0.97 * half, 0.8 * h],
            paint,
        ),
        Prim::cuboid(
            [front - cab_len + 0.1, -0.92 * half, 0.6 * h],
            [front - 0.05, 0.92 * half, 0.78 * h],
            GLASS,
        ),
        Prim::cuboid(
            [-front, -half, 0.9],
            [front - cab_len - 0.2, half, h - 0.02],
            Material::solid(0.4),
        ),
    ];
    prims.extend(wheels(l, w, h, 0.7));
    prims
}

fn limb(from: V3, angle_fwd: f64, len: f64) -> V3 {
    [
        from[0] + len * angle_fwd.sin(),
        from[1],
        from[2] - len * angle_fwd.cos(),
    ]
}

/// Ten primitives: head, neck, torso, pelvis, two-segment legs and arms, swinging with the gait
/// inside the fixed label box.
fn pedestrian(dims: Dims, pose: Pose, cloth: f32, skin: f32) -> Vec<Prim> {
    let [l, w, h] = dims;
    let hh = 0.99 * h;
    let cloth_m = Material::solid(cloth);
    let legs_m = Material::solid((cloth * 0.8).max(0.08));
    let skin_m = Material::solid(skin);
    let shoulder = (0.5 * w - 0.05).clamp(0.13, 0.21);
    let hip_z = 0.52 * hh;
    let (thigh, shank) = (0.245 * hh, 0.245 * hh);
    // The foot's forward reach must stay inside the box: cap the hip angle by the box length.
    let max_hip = ((0.5 * l - 0.07).max(0.05) / (thigh + shank))
        .clamp(0.0, 1.0)
        .asin()
        .min(28f64.to_radians());
    let mut prims = vec![
        Prim::sphere([0.0, 0.0, hh - 0.11], 0.11, skin_m),
        Prim::capsule([0.0, 0.0, 0.83 * hh], [0.0, 0.0, hh - 0.2], 0.05, skin_m),
        Prim::ellipsoid(
            [0.0, 0.0, 0.68 * hh],
            [0.11, shoulder - 0.02, 0.15 * hh],
            cloth_m,
        ),
        Prim::ellipsoid(
            [0.0, 0.0, hip_z],
            [0.10, shoulder - 0.04, 0.06 * hh],
            legs_m,
        ),
    ];
    for (side, offset) in [(1.0, 0.0), (-1.0, std::f64::consts::PI)] {
        let phi = pose.phase + offset;
        let hip_angle = pose.swing * max_hip * phi.sin();
        let knee_flex =
            pose.swing * (0.15 + 0.85 * (phi + 1.2).sin().max(0.0)) * 55f64.to_radians();
        let hip = [0.0, side * 0.09, hip_z];
        let knee = limb(hip, hip_angle, thigh);
        let mut knee_flex = knee_flex;
        let mut ankle = limb(knee, hip_angle - knee_flex, shank);
        // A bent knee throws the foot back; short boxes get a flatter gait.
        let reach = 0.5 * l - 0.06;
        for _ in 0..8 {
            if ankle[0].abs() <= reach {
                break;
            }
            knee_flex *= 0.6;
            ankle = limb(knee, hip_angle - knee_flex, shank);
        }
        prims.push(Prim::capsule(hip, knee, 0.075, legs_m));
        prims.push(Prim::capsule(knee, ankle, 0.055, legs_m));
        let arm_angle = -pose.swing * 20f64.to_radians() * phi.sin();
        let sh = [0.0, side * shoulder, 0.81 * hh];
        let hand = limb(
            [sh[0], side * (shoulder + 0.02), sh[2]],
            arm_angle,
            0.36 * hh,
        );
        prims.push(Prim::capsule(sh, hand, 0.045, cloth_m));
    }
    prims
}

/// The bicycle of a cyclist or a parked one: wheels seen through the spokes, frame tubes, a
/// handlebar of half-width `bar_half`; origin on the ground under the bottom bracket, x forward.
fn bicycle(l: f64, bar_half: f64, frame: f32) -> Vec<Prim> {
    let wheel_r = 0.34f64.min(0.2 * l);
    let axle = 0.5 * l - wheel_r - 0.02;
    let wheel = Material::glass(0.2, 0.3);
    let frame_m = Material::solid(frame);
    let bb = [0.0, 0.0, 0.30];
    let seat = [-0.17, 0.0, 0.88];
    let head_tube = [0.36, 0.0, 0.82];
    let rear = [-axle, 0.0, wheel_r];
    let front = [axle, 0.0, wheel_r];
    let bar = [0.40, 0.0, 1.0];
    vec![
        Prim::cylinder(rear, [0.0, 1.0, 0.0], 0.02, wheel_r, wheel),
        Prim::cylinder(front, [0.0, 1.0, 0.0], 0.02, wheel_r, wheel),
        Prim::capsule(bb, seat, 0.025, frame_m),
        Prim::capsule(bb, head_tube, 0.025, frame_m),
        Prim::capsule(seat, head_tube, 0.025, frame_m),
        Prim::capsule(bb, rear, 0.02, frame_m),
        Prim::capsule(head_tube, front, 0.02, frame_m),
        Prim::capsule(
            [bar[0], -bar_half, bar[2]],
            [bar[0], bar_half, bar[2]],
            0.02,
            frame_m,
        ),
    ]
}

/// A bicycle parked on its stand (a static distractor of cyclist size), `len` m long, with a
/// saddle; origin on the ground under its middle, x along it.
pub fn parked_bicycle(len: f64, frame: f32) -> Vec<Prim> {
    let mut prims = bicycle(len, 0.27, frame);
    prims.push(Prim::capsule(
        [-0.26, 0.0, 0.9],
        [-0.08, 0.0, 0.9],
        0.04,
        Material::solid(0.1),
    ));
    prims
}

/// Bicycle and a leaning, pedalling rider.
fn cyclist(dims: Dims, pose: Pose, cloth: f32, frame: f32) -> Vec<Prim> {
    let [l, w, h] = dims;
    let cloth_m = Material::solid(cloth);
    let bb = [0.0, 0.0, 0.30];
    let bar_half = (0.5 * w - 0.03).min(0.28);
    let bar = [0.40, 0.0, 1.0];
    let hip = [-0.14, 0.0, 0.96];
    let shoulder = [0.16, 0.0, h - 0.34];
    let mut prims = bicycle(l, bar_half, frame);
    prims.push(Prim::capsule(hip, shoulder, 0.15, cloth_m));
    prims.push(Prim::sphere(
        [0.24, 0.0, h - 0.11],
        0.11,
        Material::solid(0.3),
    ));
    for (side, offset) in [(1.0, 0.0), (-1.0, std::f64::consts::PI)] {
        let sh = [shoulder[0], side * 0.17, shoulder[2]];
        prims.push(Prim::capsule(
            sh,
            [bar[0], side * (bar_half - 0.05), bar[2]],
            0.045,
            cloth_m,
        ));
        let beta = pose.phase + offset;
        let pedal = [
            bb[0] + 0.17 * beta.cos(),
            side * 0.1,
            bb[2] + 0.17 * beta.sin(),
        ];
        let hp = [hip[0], side * 0.1, hip[2]];
        let knee = knee_between(hp, pedal, 0.45);
        prims.push(Prim::capsule(hp, knee, 0.07, cloth_m));
        prims.push(Prim::capsule(knee, pedal, 0.05, cloth_m));
    }
    prims
}

/// Two-link leg from hip to foot with equal segment lengths, knee bent forward.
fn knee_between(hip: V3, foot: V3, seg: f64) -> V3 {
    let dx = foot[0] - hip[0];
    let dz = foot[2] - hip[2];
    let dist = (dx * dx + dz * dz).sqrt().max(1e-6);
    let mid = [0.5 * (hip[0] + foot[0]), hip[1], 0.5 * (hip[2] + foot[2])];
    let half = (0.5 * dist).min(seg);
    let out = (seg * seg - half * half).max(0.0).sqrt();
    // Perpendicular to hip→foot, pointing forward (+x).
    let (px, pz) = (-dz / dist, dx / dist);
    let (px, pz) = if px < 0.0 { (-px, -pz) } else { (px, pz) };
    [mid[0] + out * px, mid[1], mid[2] + out * pz]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn bodies_stay_inside_their_label_box_in_every_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for class in [
            ObjectClass::Car,
            ObjectClass::Van,
            ObjectClass::Truck,
            ObjectClass::Pedestrian,
            ObjectClass::Cyclist,
        ] {
            for _ in 0..20 {
                let dims = sample_dims(class, &mut rng);
                let body = match class {
                    ObjectClass::Car => sample_car_body(&mut rng, dims[2]),
                    ObjectClass::Van => Body::Van { paint: 0.3 },
                    ObjectClass::Truck => Body::Truck { paint: 0.3 },
                    ObjectClass::Pedestrian => Body::Pedestrian {
                        cloth: 0.3,
                        skin: 0.3,
                    },
                    _ => Body::Cyclist {
                        cloth: 0.3,
                        frame: 0.3,
                    },
                };
                for k in 0..12 {
                    let pose = Pose {
                        phase: k as f64 * 0.55,
                        swing: 1.0,
                    };
                    for p in build(&body, dims, pose) {
                        let b = p.aabb();
                        let tol = 0.08;
                        assert!(
                            b.min[0] >= -0.5 * dims[0] - tol && b.max[0] <= 0.5 * dims[0] + tol,
                            "{class:?} x {b:?} dims {dims:?}"
                        );
                        assert!(
                            b.min[1] >= -0.5 * dims[1] - tol && b.max[1] <= 0.5 * dims[1] + tol,
                            "{class:?} y {b:?} dims {dims:?}"
                        );
                        assert!(
                            b.min[2] >= -tol && b.max[2] <= dims[2] + tol,
                            "{class:?} z {b:?}"
                        );
                    }
                }
            }
        }
    }
}
