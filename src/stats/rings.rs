//! Laser-ring recovery from KITTI's storage order: laser by laser, top to bottom, each laser's
//! points in firing order starting just left of +x and turning counter-clockwise. A new laser
//! therefore begins where the azimuth steps from just right of +x (small negative) to just left
//! of it (small positive); the ±180° wrap sits mid-laser and is *not* a ring boundary.

/// Azimuth (degrees, CCW from +x) of a point.
pub fn azimuth_deg(p: &[f32; 4]) -> f64 {
    (p[1] as f64).atan2(p[0] as f64).to_degrees()
}

/// Elevation (degrees) of a point seen from the sensor origin.
pub fn elevation_deg(p: &[f32; 4]) -> f64 {
    let r_xy = ((p[0] * p[0] + p[1] * p[1]) as f64).sqrt();
    (p[2] as f64).atan2(r_xy).to_degrees()
}

/// Index ranges of the recovered rings, in storage order. Within a laser the counter-clockwise
/// angle from +x only grows (0 → 360°); a drop of more than 20° starts the next laser. That also
/// finds boundaries where a laser has no returns straight ahead (sky, open road).
pub fn split_rings(points: &[[f32; 4]]) -> Vec<std::ops::Range<usize>> {
    let ccw = |p: &[f32; 4]| azimuth_deg(p).rem_euclid(360.0);
    let mut rings = Vec::new();
    let mut start = 0;
    for i in 1..points.len() {
        if ccw(&points[i]) < ccw(&points[i - 1]) - 20.0 {
            rings.push(start..i);
            start = i;
        }
    }
    if start < points.len() {
        rings.push(start..points.len());
    }
    // Fragments come from a laser with very few returns around +x; merge them into the
    // previous ring rather than count them as lasers.
    let mut merged: Vec<std::ops::Range<usize>> = Vec::new();
    for r in rings {
        match merged.last_mut() {
            Some(last) if r.len() < 50 => last.end = r.end,
            _ => merged.push(r),
        }
    }
    merged
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_at_forward_seam_not_at_rear_wrap() {
        let mut pts = Vec::new();
        for ring in 0..3 {
            let z = -0.1 * ring as f32;
            for k in 0..400 {
                // 0.5° … 359.5° CCW: crosses the ±180° wrap mid-ring.
                let a = (0.5 + 0.9 * k as f64).to_radians();
                pts.push([10.0 * a.cos() as f32, 10.0 * a.sin() as f32, z, 0.0]);
            }
        }
        let rings = split_rings(&pts);
        assert_eq!(rings.len(), 3);
        assert!(rings.iter().all(|r| r.len() == 400));
    }
}
