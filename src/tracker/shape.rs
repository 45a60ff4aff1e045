//! Candidate shapes: the points of a box (enlarged by the crop scale) in the box's canonical frame,
//! resampled to a fixed count, as SC3D feeds its Siamese network.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::TrackerConfig;
use crate::geometry::{Box3, PointCloud};

/// Points of `frame` inside `bbox` enlarged by `scale`, expressed in `bbox`'s canonical frame
/// (centre at the origin, +x along the heading); reflectance kept, frame order kept.
pub fn crop_canonical(frame: &PointCloud, bbox: &Box3, scale: f64) -> PointCloud {
    let mut points = Vec::new();
    crop_into(&frame.points, bbox, scale, &mut points);
    PointCloud { points }
}

fn crop_into(points: &[[f32; 4]], bbox: &Box3, scale: f64, out: &mut Vec<[f32; 4]>) {
    // f32 arithmetic relative to the box centre: at KITTI ranges (< 100 m) its rounding is
    // micrometres, and it halves the cost of the test that every region point goes through.
    let (s, c) = bbox.yaw.sin_cos();
    let (s, c) = (s as f32, c as f32);
    let (bx, by, bz) = (bbox.x as f32, bbox.y as f32, bbox.z as f32);
    let (hl, hw, hh) = (
        (0.5 * bbox.l * scale) as f32,
        (0.5 * bbox.w * scale) as f32,
        (0.5 * bbox.h * scale) as f32,
    );
    for p in points {
        // Height first: it rejects the ground and everything above the box without a rotation.
        let dz = p[2] - bz;
        if dz.abs() > hh {
            continue;
        }
        let (dx, dy) = (p[0] - bx, p[1] - by);
        let lx = c * dx + s * dy;
        let ly = c * dy - s * dx;
        if lx.abs() <= hl && ly.abs() <= hw {
            out.push([lx, ly, dz, p[3]]);
        }
    }
}

/// Resamples to exactly `n` points, SC3D's `regularizePC`: a random subset without replacement
/// when there are more, all points plus random duplicates when there are fewer.
///
/// An empty input gives an **empty** output (not `n` zero points): no points means no shape, and
/// each scorer decides what that is worth (the Chamfer scorer gives it a fixed low score; a
/// network may feed zeros). `n == 0` also gives an empty output.
pub fn resample_points(cloud: &PointCloud, n: usize, rng: &mut ChaCha8Rng) -> PointCloud {
    let len = cloud.len();
    if len == 0 || n == 0 {
        return PointCloud::default();
    }
    if len >= n {
        // Partial Fisher-Yates over indices: the first n slots become a uniform random subset.
        let mut idx: Vec<usize> = (0..len).collect();
        for i in 0..n {
            let j = rng.random_range(i..len);
            idx.swap(i, j);
        }
        PointCloud {
            points: idx[..n].iter().map(|&i| cloud.points[i]).collect(),
        }
    } else {
        let mut points = cloud.points.clone();
        points.reserve(n - len);
        for _ in len..n {
            points.push(cloud.points[rng.random_range(0..len)]);
        }
        PointCloud { points }
    }
}

/// One candidate's shape as scorers receive it: `bbox` cropped at `config.crop_scale`, in its
/// canonical frame, resampled to `config.shape_points` (empty if the crop is empty).
///
/// `frame` may be the whole frame or a [`prefilter`]ed part of it that covers `bbox`.
pub fn candidate_shape(
    frame: &PointCloud,
    bbox: &Box3,
    config: &TrackerConfig,
    rng: &mut ChaCha8Rng,
) -> PointCloud {
    candidate_shape_with(frame, bbox, config.crop_scale, config.shape_points, rng)
}

/// [`candidate_shape`] with an explicit crop scale and point count.
pub fn candidate_shape_with(
    frame: &PointCloud,
    bbox: &Box3,
    scale: f64,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> PointCloud {
    resample_points(&crop_canonical(frame, bbox, scale), n, rng)
}

/// The points of `frame` inside the axis-aligned bounds of every box of `boxes` enlarged by
/// `scale`: one pass over the full frame, after which each candidate crop scans only this part.
pub fn prefilter(frame: &PointCloud, boxes: &[Box3], scale: f64) -> PointCloud {
    if boxes.is_empty() {
        return PointCloud::default();
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for b in boxes {
        let enlarged = Box3 {
            l: b.l * scale,
            w: b.w * scale,
            ..*b
        };
        for [x, y] in enlarged.bev_corners() {
            lo[0] = lo[0].min(x);
            hi[0] = hi[0].max(x);
            lo[1] = lo[1].min(y);
            hi[1] = hi[1].max(y);
        }
        lo[2] = lo[2].min(b.z - 0.5 * b.h * scale);
        hi[2] = hi[2].max(b.z + 0.5 * b.h * scale);
    }
    // f32 bounds widened by a millimetre so the f64 per-candidate test never sees a point the
    // pre-filter dropped through rounding.
    let lo = lo.map(|v| v as f32 - 1e-3);
    let hi = hi.map(|v| v as f32 + 1e-3);
    let points = frame
        .points
        .iter()
        .filter(|p| {
            p[0] >= lo[0]
                && p[0] <= hi[0]
                && p[1] >= lo[1]
                && p[1] <= hi[1]
                && p[2] >= lo[2]
                && p[2] <= hi[2]
        })
        .copied()
        .collect();
    PointCloud { points }
}

/// The part of a frame around a frame's candidates, bucketed on a BEV grid so each candidate
/// crop visits only the cells under its own footprint (about a tenth of the region for the
/// 147-candidate grid) instead of every region point.
#[derive(Debug, Clone)]
pub struct SearchRegion {
    /// Region points ordered by cell (row-major, y outer).
    points: Vec<[f32; 4]>,
    /// Cell c holds `points[cell_start[c]..cell_start[c + 1]]`.
    cell_start: Vec<u32>,
    origin: [f64; 2],
    cells: [usize; 2],
    /// Cell side (m): [`REGION_CELL_M`], or larger for a region so wide that the grid would pass
    /// [`MAX_REGION_CELLS`] cells per axis.
    cell_m: f64,
}

/// BEV cell side (m): small enough to follow a candidate's footprint, large enough that the
/// per-cell bookkeeping stays negligible next to the point tests.
const REGION_CELL_M: f64 = 0.5;

/// Cells per axis at most (1,024² cells, 4 MiB of offsets): the grid is sized by the region,
/// which client boxes and points decide, so it is capped; a KITTI search region (tens of metres)
/// stays far below it at [`REGION_CELL_M`], where results do not depend on the cap.
const MAX_REGION_CELLS: usize = 1024;

impl SearchRegion {
    /// The [`prefilter`]ed part of `frame` for `boxes` at `scale`, bucketed.
    pub fn new(frame: &PointCloud, boxes: &[Box3], scale: f64) -> SearchRegion {
        let region = prefilter(frame, boxes, scale);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &region.points {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        if region.is_empty() {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let widest = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        let cell_m = REGION_CELL_M.max(widest / (MAX_REGION_CELLS - 1) as f64);
        let cells =
            [0, 1].map(|k| (((hi[k] - lo[k]) / cell_m).floor() as usize + 1).min(MAX_REGION_CELLS));
        let cell_of = |p: &[f32; 4]| {
            let cx = (((p[0] as f64 - lo[0]) / cell_m) as usize).min(cells[0] - 1);
            let cy = (((p[1] as f64 - lo[1]) / cell_m) as usize).min(cells[1] - 1);
            cy * cells[0] + cx
        };
        // Counting sort by cell: stable, so points keep frame order within a cell.
        let mut cell_start = vec![0u32; cells[0] * cells[1] + 1];
        for p in &region.points {
            cell_start[cell_of(p) + 1] += 1;
        }
        for c in 1..cell_start.len() {
            cell_start[c] += cell_start[c - 1];
        }
        let mut next: Vec<u32> = cell_start[..cell_start.len() - 1].to_vec();
        let mut points = vec![[0.0f32; 4]; region.len()];
        for p in &region.points {
            let c = cell_of(p);
            points[next[c] as usize] = *p;
            next[c] += 1;
        }
        SearchRegion {
            points,
            cell_start,
            origin: lo,
            cells,
            cell_m,
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// [`crop_canonical`] over the region: the same points, in cell order.
    pub fn crop_canonical(&self, bbox: &Box3, scale: f64) -> PointCloud {
        let mut out = PointCloud::default();
        if self.points.is_empty() {
            return out;
        }
        let enlarged = Box3 {
            l: bbox.l * scale,
            w: bbox.w * scale,
            ..*bbox
        };
        let corners = enlarged.bev_corners();
        let (y_lo, y_hi) = corners
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| {
                (a.min(c[1]), b.max(c[1]))
            });
        // Cell rows the footprint touches, then per row only the cells between the footprint's
        // x extent within that row's band: about the footprint's area instead of its bounding
        // box's (half as many points for a box at 45°). A millimetre of slack absorbs rounding.
        let slack = 1e-3;
        let Some((r0, r1)) = self.cell_range(1, y_lo - slack, y_hi + slack) else {
            return out;
        };
        for cy in r0..=r1 {
            let band_lo = self.origin[1] + cy as f64 * self.cell_m - slack;
            let band_hi = band_lo + self.cell_m + 2.0 * slack;
            let Some((x_lo, x_hi)) = polygon_x_extent_in_band(&corners, band_lo, band_hi) else {
                continue;
            };
            let Some((x0, x1)) = self.cell_range(0, x_lo - slack, x_hi + slack) else {
                continue;
            };
            let row = cy * self.cells[0];
            let (a, b) = (
                self.cell_start[row + x0] as usize,
                self.cell_start[row + x1 + 1] as usize,
            );
            crop_into(&self.points[a..b], bbox, scale, &mut out.points);
        }
        out
    }

    /// The cells along `axis` that cover [lo, hi], clamped to the grid; None if outside it.
    fn cell_range(&self, axis: usize, lo: f64, hi: f64) -> Option<(usize, usize)> {
        let a = ((lo - self.origin[axis]) / self.cell_m).floor();
        let b = ((hi - self.origin[axis]) / self.cell_m).floor();
        let last = (self.cells[axis] - 1) as f64;
        if b < 0.0 || a > last {
            return None;
        }
        Some((a.max(0.0) as usize, b.min(last) as usize))
    }

    /// [`candidate_shape_with`] over the region.
    pub fn candidate_shape(
        &self,
        bbox: &Box3,
        scale: f64,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> PointCloud {
        resample_points(&self.crop_canonical(bbox, scale), n, rng)
    }
}

/// The x extent of a convex polygon within the band y ∈ [y_lo, y_hi]: its vertices inside the
/// band and its edges' crossings of the band's two lines. None if the polygon misses the band.
fn polygon_x_extent_in_band(poly: &[[f64; 2]; 4], y_lo: f64, y_hi: f64) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut take = |x: f64| {
        lo = lo.min(x);
        hi = hi.max(x);
    };
    for (i, a) in poly.iter().enumerate() {
        if a[1] >= y_lo && a[1] <= y_hi {
            take(a[0]);
        }
        let b = poly[(i + 1) % poly.len()];
        for y in [y_lo, y_hi] {
            if (a[1] - y) * (b[1] - y) < 0.0 {
                take(a[0] + (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]));
            }
        }
    }
    (lo <= hi).then_some((lo, hi))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_region_kilometres_wide_keeps_its_grid_capped_and_its_crops_exact() {
        // A 100 km box over points 40 km apart once asked for a 10^11-byte grid.
        let b = Box3::new([0.0, 0.0, 0.0], [1.0e5, 1.0e5, 2.0], 0.0);
        let f = PointCloud::new(vec![
            [-4.0e4, -4.0e4, 0.0, 0.1],
            [4.0e4, 4.0e4, 0.5, 0.2],
            [10.0, -3.0, 0.2, 0.3],
            [4.0e4, -4.0e4, 0.1, 0.4],
        ]);
        let region = SearchRegion::new(&f, &[b], 1.0);
        assert!(
            region.cells.iter().all(|&c| c <= MAX_REGION_CELLS),
            "{:?}",
            region.cells
        );
        assert!(region.cell_start.len() <= MAX_REGION_CELLS * MAX_REGION_CELLS + 1);
        let sorted = |c: PointCloud| {
            let mut p = c.points;
            p.sort_by(|a, b| a.partial_cmp(b).expect("finite points"));
            p
        };
        let exact = crop_canonical(&f, &b, 1.0);
        assert_eq!(exact.len(), 4);
        assert_eq!(sorted(region.crop_canonical(&b, 1.0)), sorted(exact));
    }

    #[test]
    fn an_ordinary_region_keeps_half_metre_cells() {
        let b = Box3::new([10.0, 5.0, 0.0], [4.0, 2.0, 1.5], 0.0);
        let f = PointCloud::new(vec![[9.0, 4.5, 0.0, 0.0], [11.5, 5.5, 0.1, 0.0]]);
        let region = SearchRegion::new(&f, &[b], 2.0);
        assert_eq!(region.cell_m, REGION_CELL_M);
    }

    fn cloud(n: usize) -> PointCloud {
        PointCloud::new((0..n).map(|i| [i as f32, 0.0, 0.0, 0.0]).collect())
    }

    #[test]
    fn crop_canonical_rotates_into_box_frame() {
        let b = Box3::new(
            [10.0, 5.0, 0.0],
            [4.0, 2.0, 2.0],
            std::f64::consts::FRAC_PI_2,
        );
        // 1.5 m ahead of the box along its heading (+y in the world).
        let f = PointCloud::new(vec![[10.0, 6.5, 0.2, 0.7], [11.5, 5.0, 0.0, 0.0]]);
        let c = crop_canonical(&f, &b, 1.0);
        assert_eq!(c.len(), 1);
        let p = c.points[0];
        assert!((p[0] - 1.5).abs() < 1e-5 && p[1].abs() < 1e-5 && (p[2] - 0.2).abs() < 1e-6);
        assert_eq!(p[3], 0.7);
    }

    #[test]
    fn subsample_has_no_repeats_and_upsample_keeps_all() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let down = resample_points(&cloud(100), 30, &mut rng);
        let mut xs: Vec<i64> = down.points.iter().map(|p| p[0] as i64).collect();
        xs.sort_unstable();
        xs.dedup();
        assert_eq!(xs.len(), 30);
        let up = resample_points(&cloud(5), 40, &mut rng);
        assert_eq!(up.len(), 40);
        for i in 0..5 {
            assert!(up.points.iter().any(|p| p[0] == i as f32));
        }
    }

    #[test]
    fn prefilter_keeps_everything_a_candidate_crop_needs() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let frame = PointCloud::new(
            (0..20000)
                .map(|_| {
                    [
                        rng.random_range(-20.0..20.0f32),
                        rng.random_range(-20.0..20.0f32),
                        rng.random_range(-3.0..3.0f32),
                        0.0,
                    ]
                })
                .collect(),
        );
        let reference = Box3::new([2.0, -1.0, 0.0], [4.0, 1.8, 1.5], 0.6);
        let boxes: Vec<Box3> = (0..80)
            .map(|i| {
                reference.offset(
                    (i % 13) as f64 * 0.5 - 3.0,
                    (i % 7) as f64 * 0.8 - 2.4,
                    0.0,
                    0.08 * i as f64,
                )
            })
            .collect();
        let region = prefilter(&frame, &boxes, 1.25);
        assert!(region.len() < frame.len() / 4);
        for b in &boxes {
            assert_eq!(
                crop_canonical(&region, b, 1.25),
                crop_canonical(&frame, b, 1.25)
            );
        }
    }
}
