//! The nearest point within a bound, for the ICP: a static k-d tree whose query allocates
//! nothing, skips nodes by the box of their points and shrinks its bound as it finds points
//! (kiddo's `nearest_n_within` keeps a heap and returns a vector for every query, which was
//! most of the ICP's time).

use nalgebra::Vector3;

/// Points per leaf: a leaf's points are scanned one after another.
const LEAF: usize = 12;

/// A k-d tree over a fixed set of points: split at the median of the widest axis of each
/// node's range, so the nodes need no pointers (node k's children are 2k + 1 and 2k + 2).
pub struct NearestTree {
    /// The points in tree order.
    points: Vec<[f64; 3]>,
    /// Index in the caller's order of each point in tree order.
    index: Vec<u32>,
    /// Per inner node: the split axis and value.
    splits: Vec<(u8, f64)>,
    /// Per node (inner and leaf): the least and greatest coordinates of its points, so a
    /// search skips a node whose points all lie beyond its bound.
    boxes: Vec<([f64; 3], [f64; 3])>,
}

/// Where the node whose range is `lo..hi` splits: its left child takes `lo..mid`, its right
/// `mid..hi`.
fn middle(lo: usize, hi: usize) -> usize {
    lo + (hi - lo) / 2
}

impl NearestTree {
    /// A tree over `points` (at most u32::MAX of them).
    pub fn new(points: &[Vector3<f64>]) -> NearestTree {
        let mut order: Vec<([f64; 3], u32)> = points
            .iter()
            .enumerate()
            .map(|(k, p)| ([p.x, p.y, p.z], k as u32))
            .collect();
        // Inner nodes of a tree whose leaves hold at most LEAF points, numbered breadth-first,
        // and every node's box (a node's points stay in its range as its children split it).
        let mut splits = Vec::new();
        let mut boxes = Vec::new();
        let mut stack = vec![(0usize, 0usize, order.len())];
        while let Some((node, lo, hi)) = stack.pop() {
            let range = &mut order[lo..hi];
            // Each axis's extent once (a comparison of two axes would measure both again).
            let (mut mn, mut mx) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for (p, _) in range.iter() {
                for k in 0..3 {
                    mn[k] = mn[k].min(p[k]);
                    mx[k] = mx[k].max(p[k]);
                }
            }
            if boxes.len() <= node {
                boxes.resize(node + 1, ([0.0; 3], [0.0; 3]));
            }
            boxes[node] = (mn, mx);
            if hi - lo <= LEAF {
                continue;
            }
            let extent = [0, 1, 2].map(|k| mx[k] - mn[k]);
            let axis = (0..3)
                .max_by(|&a, &b| extent[a].total_cmp(&extent[b]))
                .expect("three axes");
            let mid = middle(lo, hi);
            range.select_nth_unstable_by(mid - lo, |a, b| a.0[axis].total_cmp(&b.0[axis]));
            if splits.len() <= node {
                splits.resize(node + 1, (0u8, 0.0));
            }
            splits[node] = (axis as u8, order[mid].0[axis]);
            stack.push((2 * node + 1, lo, mid));
            stack.push((2 * node + 2, mid, hi));
        }
        let points: Vec<[f64; 3]> = order.iter().map(|(p, _)| *p).collect();
        NearestTree {
            points,
            index: order.iter().map(|(_, k)| *k).collect(),
            splits,
            boxes,
        }
    }

    /// A lower bound on the squared distance from `q` to every point of `node`: per axis how
    /// far `q` lies outside the node's box, squared and summed x, y, z in order as a point's
    /// squared distance is. Each axis's gap is at most that axis's difference to any point
    /// inside (rounding keeps the order), so the bound is never above a point's own squared
    /// distance and a search that skips nodes beyond its bound skips no point within it.
    #[inline(always)]
    fn box_gap(&self, node: usize, q: &[f64; 3]) -> f64 {
        let (mn, mx) = &self.boxes[node];
        let mut d2 = 0.0;
        for k in 0..3 {
            // Without branches: at most one of the two differences is positive.
            let g = (mn[k] - q[k]).max(q[k] - mx[k]).max(0.0);
            d2 += g * g;
        }
        d2
    }

    /// The nearest point to `q` with a squared distance at most `max_d2` (inclusive): its index
    /// in the caller's order and that squared distance, `(p - q)` summed over x, y, z in order.
    /// Of points at the same distance the first in the caller's order is kept, as a scan of
    /// every point finds it (on a real frame's cloud equal distances do occur).
    pub fn nearest_within(&self, q: &Vector3<f64>, max_d2: f64) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        self.walk(q, max_d2, |k, d2, bound| {
            let better = match best {
                Some((b, bd2)) => d2 < bd2 || (d2 == bd2 && self.index[k] < self.index[b]),
                None => d2 <= *bound,
            };
            if better {
                best = Some((k, d2));
                *bound = d2;
            }
            false
        });
        best.map(|(k, d2)| (self.index[k] as usize, d2))
    }

    /// Whether some point has a squared distance to `q` at most `max_d2` (inclusive): whether
    /// [`NearestTree::nearest_within`] finds one, stopping at the first such point.
    pub fn any_within(&self, q: &Vector3<f64>, max_d2: f64) -> bool {
        let mut found = false;
        self.walk(q, max_d2, |_, d2, bound| {
            found = d2 <= *bound;
            found
        });
        found
    }

    /// Every point with a squared distance to `q` at most `max_d2` (inclusive), as (index in
    /// the caller's order, squared distance), into `out` (cleared first), sorted by distance
    /// (ties by index) and cut to the `max_count` nearest: a hybrid radius search, as local
    /// features and normals take their neighbourhoods.
    pub fn within(
        &self,
        q: &Vector3<f64>,
        max_d2: f64,
        max_count: usize,
        out: &mut Vec<(usize, f64)>,
    ) {
        out.clear();
        self.walk(q, max_d2, |k, d2, bound| {
            if d2 <= *bound {
                out.push((self.index[k] as usize, d2));
            }
            false
        });
        out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        out.truncate(max_count);
    }

    /// The walk the searches share: the near side of each split first, skipping nodes whose
    /// box lies beyond the bound ([`NearestTree::box_gap`]). `visit(k, d2, bound)` sees each
    /// point of a visited leaf (tree order `k`, squared distance `d2`), may lower the bound,
    /// and returns true to stop.
    #[inline(always)]
    fn walk(
        &self,
        q: &Vector3<f64>,
        max_d2: f64,
        mut visit: impl FnMut(usize, f64, &mut f64) -> bool,
    ) {
        let q = [q.x, q.y, q.z];
        let mut bound = max_d2;
        if self.points.is_empty() {
            return;
        }
        // (node, lo, hi, a lower bound on the squared distance from q to the node's points).
        let mut stack: [(usize, usize, usize, f64); 64] = [(0, 0, 0, 0.0); 64];
        let mut top = 1;
        stack[0] = (0, 0, self.points.len(), self.box_gap(0, &q));
        while top > 0 {
            top -= 1;
            let (node, lo, hi, gap) = stack[top];
            if gap > bound {
                continue;
            }
            if hi - lo <= LEAF {
                for k in lo..hi {
                    let p = &self.points[k];
                    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                    if visit(k, dx * dx + dy * dy + dz * dz, &mut bound) {
                        return;
                    }
                }
                continue;
            }
            let (axis, split) = self.splits[node];
            let mid = middle(lo, hi);
            let diff = q[axis as usize] - split;
            let (near, far) = if diff < 0.0 {
                ((2 * node + 1, lo, mid), (2 * node + 2, mid, hi))
            } else {
                ((2 * node + 2, mid, hi), (2 * node + 1, lo, mid))
            };
            // The far side first on the stack, so that the near side is searched first. A tree
            // of u32::MAX points is 29 levels deep, one far side per level: 64 slots suffice.
            stack[top] = (far.0, far.1, far.2, self.box_gap(far.0, &q));
            stack[top + 1] = (near.0, near.1, near.2, self.box_gap(near.0, &q));
            top += 2;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nearest within the bound (inclusive) of a scan of every point, at several bounds,
    /// on clustered points (many queries far from all), with duplicates and tiny clouds.
    #[test]
    fn nearest_within_equals_brute_force() {
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        for n in [0usize, 1, 5, 13, 2000] {
            let mut points: Vec<Vector3<f64>> = (0..n)
                .map(|_| {
                    let c = rng.below(4) as f64;
                    Vector3::new(
                        c + rng.range(-0.2, 0.2),
                        rng.range(-0.2, 0.2),
                        rng.range(0.0, 0.05),
                    )
                })
                .collect();
            if n > 10 {
                points[3] = points[9];
                // Points on a coarse lattice, so that many queries have equally near ones.
                for p in points.iter_mut().skip(n / 2) {
                    *p = p.map(|v| (v * 20.0).round() / 20.0);
                }
            }
            let tree = NearestTree::new(&points);
            for _ in 0..1000 {
                let mut q = Vector3::new(
                    rng.range(-1.0, 4.0),
                    rng.range(-0.5, 0.5),
                    rng.range(-0.3, 0.3),
                );
                if rng.below(2) == 0 {
                    // Halfway between lattice points.
                    q = q.map(|v| (v * 20.0).round() / 20.0 + 0.025);
                }
                for max_d in [0.0, 0.01, 0.05, 0.2, 10.0] {
                    let max_d2: f64 = max_d * max_d;
                    // The first of the nearest, as min_by keeps it.
                    let (first, want) = points
                        .iter()
                        .map(|p| (p - q).norm_squared())
                        .enumerate()
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .unwrap_or((usize::MAX, f64::INFINITY));
                    assert_eq!(tree.any_within(&q, max_d2), want <= max_d2, "seed {seed}");
                    match tree.nearest_within(&q, max_d2) {
                        Some((k, d2)) => {
                            assert_eq!(d2, (points[k] - q).norm_squared(), "seed {seed}");
                            assert_eq!(d2, want, "seed {seed}: not the nearest");
                            assert_eq!(k, first, "seed {seed}: not the first of the nearest");
                            assert!(d2 <= max_d2, "seed {seed}: beyond the bound");
                        }
                        None => assert!(want > max_d2, "seed {seed}: missed one within"),
                    }
                }
            }
            // The radius search against a scan of every point, cut at several counts.
            let mut found = Vec::new();
            for _ in 0..200 {
                let q = Vector3::new(
                    rng.range(-1.0, 4.0),
                    rng.range(-0.5, 0.5),
                    rng.range(-0.3, 0.3),
                );
                for (max_d, count) in [(0.05, usize::MAX), (0.2, 7), (10.0, 30), (0.0, 5)] {
                    let max_d2: f64 = max_d * max_d;
                    let mut want: Vec<(usize, f64)> = points
                        .iter()
                        .map(|p| (p - q).norm_squared())
                        .enumerate()
                        .filter(|(_, d2)| *d2 <= max_d2)
                        .collect();
                    want.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                    want.truncate(count);
                    tree.within(&q, max_d2, count, &mut found);
                    assert_eq!(found, want, "seed {seed}: radius {max_d}, count {count}");
                }
            }
            // A point exactly on the bound is found.
            if n > 0 {
                let q = points[0] + Vector3::new(0.0, 0.0, 0.1);
                let d2 = (points[0] - q).norm_squared();
                assert!(tree.nearest_within(&q, d2).is_some(), "seed {seed}");
                assert!(tree.any_within(&q, d2), "seed {seed}");
            }
        }
    }
}
