use super::Box3;

/// Signed area of a polygon (positive when counter-clockwise), shoelace formula.
pub fn polygon_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        s += a[0] * b[1] - a[1] * b[0];
    }
    0.5 * s
}

/// Area of the intersection of two convex counter-clockwise polygons (Sutherland–Hodgman).
pub fn convex_polygon_intersection_area(subject: &[[f64; 2]], clip: &[[f64; 2]]) -> f64 {
    let mut output: Vec<[f64; 2]> = subject.to_vec();
    let n = clip.len();
    for i in 0..n {
        if output.is_empty() {
            return 0.0;
        }
        let (a, b) = (clip[i], clip[(i + 1) % n]);
        // Positive cross product: on the inner (left) side of the CCW edge a→b.
        let side = |p: [f64; 2]| (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        let input = std::mem::take(&mut output);
        let m = input.len();
        for j in 0..m {
            let (p, q) = (input[j], input[(j + 1) % m]);
            let (sp, sq) = (side(p), side(q));
            if sp >= 0.0 {
                output.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                output.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
    }
    polygon_area(&output).max(0.0)
}

fn footprint_intersection(a: &Box3, b: &Box3) -> f64 {
    // Footprints that cannot touch (circumscribed circles apart) skip the clipping.
    let reach = 0.5 * ((a.l * a.l + a.w * a.w).sqrt() + (b.l * b.l + b.w * b.w).sqrt());
    let (dx, dy) = (a.x - b.x, a.y - b.y);
    if dx * dx + dy * dy > reach * reach {
        return 0.0;
    }
    convex_polygon_intersection_area(&a.bev_corners(), &b.bev_corners())
}

fn ratio(inter: f64, union: f64) -> f64 {
    if union.is_nan() || union <= 0.0 || !inter.is_finite() {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

/// Oriented bird's-eye-view IoU of the two footprints.
pub fn bev_iou(a: &Box3, b: &Box3) -> f64 {
    let inter = footprint_intersection(a, b);
    ratio(inter, a.l * a.w + b.l * b.w - inter)
}

fn volume_iou(a: &Box3, b: &Box3, vertical_overlap: f64) -> f64 {
    let inter = footprint_intersection(a, b) * vertical_overlap.max(0.0);
    ratio(inter, a.volume() + b.volume() - inter)
}

/// 3D IoU exactly as the published SOT evaluators compute it (docs/protocol.md#3d-iou): each box is
/// taken to span `[c − h, c]` on the up axis, where `c` is its centre height. Equal to the true
/// IoU when the heights agree, which the trackers guarantee by keeping the first-frame size.
pub fn iou3d(a: &Box3, b: &Box3) -> f64 {
    let overlap = a.z.min(b.z) - (a.z - a.h).max(b.z - b.h);
    volume_iou(a, b, overlap)
}

/// Geometrically exact 3D IoU (boxes span `[c − h/2, c + h/2]`).
pub fn iou3d_exact(a: &Box3, b: &Box3) -> f64 {
    let overlap = (a.z + 0.5 * a.h).min(b.z + 0.5 * b.h) - (a.z - 0.5 * a.h).max(b.z - 0.5 * b.h);
    volume_iou(a, b, overlap)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Affine3;
    use proptest::prelude::*;

    fn arb_box() -> impl Strategy<Value = Box3> {
        (
            -20.0..20.0f64,
            -20.0..20.0f64,
            -2.0..2.0f64,
            0.3..6.0f64,
            0.3..3.0f64,
            0.3..3.0f64,
            -3.2..3.2f64,
        )
            .prop_map(|(x, y, z, l, w, h, yaw)| Box3::new([x, y, z], [l, w, h], yaw))
    }

    /// A box near `a`, so that overlaps are common in the property tests.
    fn arb_pair() -> impl Strategy<Value = (Box3, Box3)> {
        (
            arb_box(),
            -2.0..2.0f64,
            -2.0..2.0f64,
            -0.5..0.5f64,
            -1.0..1.0f64,
            0.5..1.5f64,
        )
            .prop_map(|(a, dx, dy, dz, dyaw, s)| {
                let b = Box3 {
                    l: a.l * s,
                    ..a.offset(dx, dy, dz, dyaw)
                };
                (a, b)
            })
    }

    #[test]
    fn known_axis_aligned_overlap() {
        let a = Box3::new([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
        let b = Box3::new([1.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
        assert!((bev_iou(&a, &b) - 2.0 / 6.0).abs() < 1e-12);
        assert!((iou3d(&a, &b) - 4.0 / 12.0).abs() < 1e-12);
    }

    #[test]
    fn rotated_square_overlap() {
        // A unit square and the same square turned 45°: intersection is a regular octagon.
        let a = Box3::new([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 0.0);
        let b = Box3::new(
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            std::f64::consts::FRAC_PI_4,
        );
        let octagon = 2.0 * (2.0f64.sqrt() - 1.0);
        assert!((bev_iou(&a, &b) - octagon / (2.0 - octagon)).abs() < 1e-9);
    }

    #[test]
    fn protocol_vertical_overlap_uses_c_minus_h() {
        // Same footprint; heights 2 and 1 with equal centres. The protocol's [c-h, c] spans give
        // an overlap of 1 (IoU 0.5) where the exact spans also give 1 — shift b to separate them.
        let a = Box3::new([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
        let b = Box3::new([0.0, 0.0, 0.75], [2.0, 2.0, 1.0], 0.0);
        // Protocol: a spans [-2, 0], b spans [-0.25, 0.75] → overlap 0.25.
        let protocol = 4.0 * 0.25 / (8.0 + 4.0 - 1.0);
        // Exact: a spans [-1, 1], b spans [0.25, 1.25] → overlap 0.75.
        let exact = 4.0 * 0.75 / (8.0 + 4.0 - 3.0);
        assert!((iou3d(&a, &b) - protocol).abs() < 1e-12);
        assert!((iou3d_exact(&a, &b) - exact).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn iou_is_symmetric_and_bounded((a, b) in arb_pair()) {
            for f in [bev_iou, iou3d, iou3d_exact] {
                let (ab, ba) = (f(&a, &b), f(&b, &a));
                prop_assert!((0.0..=1.0).contains(&ab));
                prop_assert!((ab - ba).abs() < 1e-9, "{ab} vs {ba}");
            }
        }

        #[test]
        fn identical_boxes_have_iou_one(a in arb_box()) {
            prop_assert!((bev_iou(&a, &a) - 1.0).abs() < 1e-9);
            prop_assert!((iou3d(&a, &a) - 1.0).abs() < 1e-9);
            prop_assert!((iou3d_exact(&a, &a) - 1.0).abs() < 1e-9);
        }

        #[test]
        fn disjoint_boxes_have_iou_zero(a in arb_box(), gap in 0.01..5.0f64, dyaw in -3.2..3.2f64) {
            let reach = 0.5 * (a.l * a.l + a.w * a.w).sqrt();
            let b = Box3 { x: a.x + 2.0 * reach + gap, yaw: a.yaw + dyaw, ..a };
            prop_assert_eq!(bev_iou(&a, &b), 0.0);
            prop_assert_eq!(iou3d(&a, &b), 0.0);
        }

        #[test]
        fn iou_invariant_to_shared_rigid_motion((a, b) in arb_pair(), yaw in -3.2..3.2f64,
                                                 tx in -50.0..50.0f64, ty in -50.0..50.0f64,
                                                 tz in -3.0..3.0f64) {
            let motion = Affine3::from_yaw_translation(yaw, [tx, ty, tz]);
            let (ma, mb) = (a.transformed(&motion, yaw), b.transformed(&motion, yaw));
            for f in [bev_iou, iou3d, iou3d_exact] {
                prop_assert!((f(&a, &b) - f(&ma, &mb)).abs() < 1e-7);
            }
        }
    }
}
