//! The raster itself: float64 arithmetic on float32 canonical points, exactly in the order of
//! the Python `rasterise`, so both languages produce the same tensor.

use crate::geometry::{Box3, PointCloud};

use super::config::BevConfig;

/// A frame point in `reference`'s canonical frame, rounded to float32 as the Python
/// `to_canonical` (and `PointCloud::to_local`) do: the rounding is part of the definition.
pub fn to_canonical_xyz(p: &[f32; 4], reference: &Box3) -> [f32; 3] {
    let q = reference.to_local([p[0] as f64, p[1] as f64, p[2] as f64]);
    [q[0] as f32, q[1] as f32, q[2] as f32]
}

/// The search raster (C × S × S, row-major): `frame` around the reference (previous) box, in
/// its canonical frame, S = `search_size_px`.
pub fn search_bev(frame: &PointCloud, reference: &Box3, cfg: &BevConfig) -> Vec<f32> {
    let mut raster = Raster::new(cfg.search_size_px, cfg);
    // Most of a frame lies outside the raster: two cheap rejections before the rotation. Both
    // are conservative, so the result is the same as transforming every point.
    let reach = -raster.lo * std::f64::consts::SQRT_2 + 1.0;
    let reach2 = reach * reach;
    for p in &frame.points {
        // The canonical z is exactly this (rotation leaves z alone), so the test is exact.
        let z = ((p[2] as f64 - reference.z) as f32) as f64;
        if !(z >= cfg.z_min_m && z < cfg.z_max_m) {
            continue;
        }
        let (dx, dy) = (p[0] as f64 - reference.x, p[1] as f64 - reference.y);
        if dx * dx + dy * dy > reach2 {
            continue;
        }
        raster.add(to_canonical_xyz(p, reference));
    }
    raster.finish()
}

/// The model raster (C × S × S, S = `model_size_px`) of a model cloud stored canonical already.
pub fn model_bev(model_canonical: &PointCloud, cfg: &BevConfig) -> Vec<f32> {
    rasterise(
        model_canonical.points.iter().map(|p| [p[0], p[1], p[2]]),
        cfg.model_size_px,
        cfg,
    )
}

/// The (C × size_px × size_px) raster of canonical float32 points.
pub fn rasterise(
    canonical: impl IntoIterator<Item = [f32; 3]>,
    size_px: usize,
    cfg: &BevConfig,
) -> Vec<f32> {
    let mut raster = Raster::new(size_px, cfg);
    for q in canonical {
        raster.add(q);
    }
    raster.finish()
}

/// Accumulates points one at a time; every channel is an order-independent reduction.
struct Raster<'a> {
    cfg: &'a BevConfig,
    size: usize,
    size_f: f64,
    cell: f64,
    lo: f64,
    span: f64,
    slice_height: f64,
    /// C × S × S; slices hold occupancy and the max-height channel its running maximum.
    out: Vec<f32>,
    counts: Vec<u32>,
}

impl<'a> Raster<'a> {
    fn new(size: usize, cfg: &'a BevConfig) -> Self {
        let cell = cfg.search_extent_m / cfg.search_size_px as f64;
        let size_f = size as f64;
        // (−0.5 · S) · cell, in the Python's evaluation order.
        let lo = -0.5 * size_f * cell;
        let span = cfg.z_max_m - cfg.z_min_m;
        Raster {
            cfg,
            size,
            size_f,
            cell,
            lo,
            span,
            slice_height: span / cfg.vertical_slices as f64,
            out: vec![0.0; cfg.channels() * size * size],
            counts: vec![0; size * size],
        }
    }

    fn add(&mut self, q: [f32; 3]) {
        let (x, y, z) = (q[0] as f64, q[1] as f64, q[2] as f64);
        // Comparisons written so that NaN fails them all, as in numpy's mask.
        if !(z >= self.cfg.z_min_m && z < self.cfg.z_max_m) {
            return;
        }
        let row = ((x - self.lo) / self.cell).floor();
        let col = ((y - self.lo) / self.cell).floor();
        if !(row >= 0.0 && row < self.size_f && col >= 0.0 && col < self.size_f) {
            return;
        }
        // In range [0, S) by the test above, so the casts are exact.
        let flat = row as usize * self.size + col as usize;
        let n = self.cfg.vertical_slices;
        let plane = self.size * self.size;
        let dz = z - self.cfg.z_min_m;
        let slice = ((dz / self.slice_height).floor() as usize).min(n - 1);
        self.out[slice * plane + flat] = 1.0;
        // Rounding to f32 is monotonic, so the max of the rounded heights is the rounded max.
        let height = (dz / self.span) as f32;
        let cell = &mut self.out[n * plane + flat];
        if height > *cell {
            *cell = height;
        }
        self.counts[flat] += 1;
    }

    fn finish(mut self) -> Vec<f32> {
        let n = self.cfg.vertical_slices;
        let plane = self.size * self.size;
        let log_norm = self.cfg.density_log_norm.ln();
        let density = &mut self.out[(n + 1) * plane..(n + 2) * plane];
        for (d, &c) in density.iter_mut().zip(&self.counts) {
            if c > 0 {
                *d = ((c as f64).ln_1p() / log_norm).min(1.0) as f32;
            }
        }
        self.out
    }
}
