//! A bounding-volume hierarchy over scene objects, rebuilt every frame (a few hundred to a few
//! thousand leaves).
//!
//! Measured choice: a per-frame BVH over objects keeps a 137k-ray sweep well inside the frame
//! budget, and it handles the long, thin static boxes (facades, guard rails) that a uniform grid
//! would have to insert into many cells. Splits follow the binned surface-area heuristic, which
//! keeps the long facades and the many small props (bicycles, bollards) of a street apart;
//! with it and a bounds test per primitive (`SceneObject::intersect`) a frame of the busier
//! streets costs less than one of the old, emptier ones (docs/simulator.md#throughput).

use super::geom::{Aabb, V3};

#[derive(Debug, Clone, Copy)]
struct Node {
    bb: Aabb,
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    first: u32,
    /// Number of leaf items; 0 for an inner node.
    count: u32,
}

#[derive(Debug, Clone, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

const LEAF_SIZE: usize = 2;

impl Bvh {
    pub fn build(boxes: &[Aabb]) -> Bvh {
        let mut bvh = Bvh {
            nodes: Vec::with_capacity(2 * boxes.len() + 1),
            order: (0..boxes.len() as u32).collect(),
        };
        if boxes.is_empty() {
            return bvh;
        }
        let centers: Vec<V3> = boxes.iter().map(|b| b.center()).collect();
        bvh.nodes.push(Node {
            bb: Aabb::EMPTY,
            first: 0,
            count: 0,
        });
        bvh.split(0, 0, boxes.len(), boxes, &centers, 0);
        bvh
    }

    fn split(
        &mut self,
        node: usize,
        lo: usize,
        hi: usize,
        boxes: &[Aabb],
        centers: &[V3],
        depth: usize,
    ) {
        let bb = self.order[lo..hi]
            .iter()
            .fold(Aabb::EMPTY, |b, &i| b.union(&boxes[i as usize]));
        self.nodes[node].bb = bb;
        if hi - lo <= LEAF_SIZE {
            self.nodes[node].first = lo as u32;
            self.nodes[node].count = (hi - lo) as u32;
            return;
        }
        let cb = self.order[lo..hi]
            .iter()
            .fold(Aabb::EMPTY, |b, &i| b.grown(centers[i as usize]));
        let ext = [
            cb.max[0] - cb.min[0],
            cb.max[1] - cb.min[1],
            cb.max[2] - cb.min[2],
        ];
        let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] {
            0
        } else if ext[1] >= ext[2] {
            1
        } else {
            2
        };
        // Past 40 levels only object medians, which bound the depth (and the traversal stack).
        let mid = if depth < 40 {
            self.sah_split(lo, hi, axis, cb, boxes, centers)
        } else {
            let mid = (hi - lo) / 2;
            self.order[lo..hi].select_nth_unstable_by(mid, |&a, &b| {
                centers[a as usize][axis].total_cmp(&centers[b as usize][axis])
            });
            lo + mid
        };
        let left = self.nodes.len();
        let empty = Node {
            bb: Aabb::EMPTY,
            first: 0,
            count: 0,
        };
        self.nodes.push(empty);
        self.nodes.push(empty);
        self.nodes[node].first = left as u32;
        self.nodes[node].count = 0;
        self.split(left, lo, mid, boxes, centers, depth + 1);
        self.split(left + 1, mid, hi, boxes, centers, depth + 1);
    }

    /// Where to split `order[lo..hi]` along `axis`: the binned surface-area heuristic (12
    /// bins of the centroid range), so that the long facades and the many small props of a
    /// street do not share nodes needlessly; the object median where the bins cannot separate
    /// anything. Partitions `order[lo..hi]` and returns the split index.
    fn sah_split(
        &mut self,
        lo: usize,
        hi: usize,
        axis: usize,
        cb: Aabb,
        boxes: &[Aabb],
        centers: &[V3],
    ) -> usize {
        const BINS: usize = 12;
        let (c0, extent) = (cb.min[axis], cb.max[axis] - cb.min[axis]);
        let median = |order: &mut [u32]| {
            let mid = order.len() / 2;
            order.select_nth_unstable_by(mid, |&a, &b| {
                centers[a as usize][axis].total_cmp(&centers[b as usize][axis])
            });
            mid
        };
        if extent.is_nan() || extent <= 1e-9 {
            return lo + median(&mut self.order[lo..hi]);
        }
        let bin_of = |i: u32| {
            let f = (centers[i as usize][axis] - c0) / extent;
            ((f * BINS as f64) as usize).min(BINS - 1)
        };
        let mut bin_box = [Aabb::EMPTY; BINS];
        let mut bin_count = [0usize; BINS];
        for &i in &self.order[lo..hi] {
            let b = bin_of(i);
            bin_box[b] = bin_box[b].union(&boxes[i as usize]);
            bin_count[b] += 1;
        }
        let area = |b: &Aabb| {
            if b.min[0] > b.max[0] {
                return 0.0;
            }
            let e = [
                b.max[0] - b.min[0],
                b.max[1] - b.min[1],
                b.max[2] - b.min[2],
            ];
            e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
        };
        // Prefix and suffix sweeps over the bins.
        let mut left_area = [0.0; BINS];
        let mut left_count = [0usize; BINS];
        let (mut acc, mut n) = (Aabb::EMPTY, 0usize);
        for k in 0..BINS {
            acc = acc.union(&bin_box[k]);
            n += bin_count[k];
            left_area[k] = area(&acc);
            left_count[k] = n;
        }
        let (mut best, mut best_cost) = (usize::MAX, f64::INFINITY);
        let (mut acc, mut n) = (Aabb::EMPTY, 0usize);
        for k in (1..BINS).rev() {
            acc = acc.union(&bin_box[k]);
            n += bin_count[k];
            let (nl, nr) = (left_count[k - 1], n);
            if nl == 0 || nr == 0 {
                continue;
            }
            let cost = left_area[k - 1] * nl as f64 + area(&acc) * nr as f64;
            if cost < best_cost {
                best_cost = cost;
                best = k;
            }
        }
        if best == usize::MAX {
            return lo + median(&mut self.order[lo..hi]);
        }
        let slice = &mut self.order[lo..hi];
        let mut split = 0;
        for j in 0..slice.len() {
            if bin_of(slice[j]) < best {
                slice.swap(j, split);
                split += 1;
            }
        }
        lo + split
    }

    /// Visits leaves the ray `o + t·d` may hit before `t_max`, nearest box first. `visit(item,
    /// t_max)` returns the new hit distance if the item was hit closer; the search then shrinks.
    #[inline]
    pub fn traverse(
        &self,
        o: V3,
        d: V3,
        mut t_max: f64,
        mut visit: impl FnMut(usize, f64) -> Option<f64>,
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        // Each entry carries the distance at which the ray enters the node: a node whose entry
        // lies beyond a hit found meanwhile is skipped without testing its children.
        let mut stack = [(0u32, 0.0f64); 64];
        let mut sp = 0usize;
        let Some(t0) = self.nodes[0].bb.hit(o, inv, t_max) else {
            return;
        };
        stack[sp] = (0, t0);
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let (index, entry) = stack[sp];
            if entry > t_max {
                continue;
            }
            let node = self.nodes[index as usize];
            if node.count > 0 {
                for k in node.first..node.first + node.count {
                    if let Some(t) = visit(self.order[k as usize] as usize, t_max) {
                        t_max = t_max.min(t);
                    }
                }
                continue;
            }
            let (l, r) = (node.first as usize, node.first as usize + 1);
            let hl = self.nodes[l].bb.hit(o, inv, t_max);
            let hr = self.nodes[r].bb.hit(o, inv, t_max);
            match (hl, hr) {
                (Some(a), Some(b)) => {
                    // Push the far child first so the near one is searched first.
                    let (near, far) = if a <= b {
                        ((l, a), (r, b))
                    } else {
                        ((r, b), (l, a))
                    };
                    stack[sp] = (far.0 as u32, far.1);
                    stack[sp + 1] = (near.0 as u32, near.1);
                    sp += 2;
                }
                (Some(a), None) => {
                    stack[sp] = (l as u32, a);
                    sp += 1;
                }
                (None, Some(b)) => {
                    stack[sp] = (r as u32, b);
                    sp += 1;
                }
                (None, None) => {}
            }
            // The stack holds at most one far sibling per level plus two; a binned SAH tree of the
            // few thousand objects of a frame stays far below 60 levels.
            debug_assert!(sp < 62);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traversal_finds_nearest_of_many_boxes() {
        let boxes: Vec<Aabb> = (0..100)
            .map(|i| {
                let x = 5.0 + i as f64;
                let y = if i % 3 == 0 { 0.0 } else { 10.0 };
                Aabb {
                    min: [x, y - 0.2, -0.2],
                    max: [x + 0.4, y + 0.2, 0.2],
                }
            })
            .collect();
        let bvh = Bvh::build(&boxes);
        let mut best = (f64::INFINITY, usize::MAX);
        bvh.traverse([0.0; 3], [1.0, 0.0, 0.0], 1e9, |i, tmax| {
            let inv = [1.0, f64::INFINITY, f64::INFINITY];
            let t = boxes[i].hit([0.0; 3], inv, tmax)?;
            if t < best.0 {
                best = (t, i);
            }
            Some(t)
        });
        assert_eq!(best.1, 0);
        assert!((best.0 - 5.0).abs() < 1e-9);
    }
}
