//! Descriptor recall without the matcher (issue 15; beside DESIGN.md §6): for pixels of A whose
//! rendered surface point has a partner in B (B's nearest surface point, room frame, within
//! [`PARTNER_MAX_M`], on any face, observed or completed), is B's pixel with the nearest
//! descriptor within r pixels of that partner? r is measured as the angle between the two
//! pixels' rays in units of 90° / s (a face's mean pixel angle), so it means the same on every
//! face and across seams. Queries are split by whether the pixel of A and its partner in B were observed.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};

use crate::geom::cube::pixel_ray;
use crate::pose::FeatureMap;
use crate::rng::Rng;
use crate::scan::Scan;
use crate::synth::View;

/// A partner is B's surface point nearest to A's, if it is this close (m): the descriptor
/// loss's positive radius.
pub const PARTNER_MAX_M: f32 = 0.08;
/// The radii (pixels) the recall is counted at.
pub(crate) const RADII_PX: [f64; 3] = [1.0, 5.0, 20.0];

/// Which sides of a query were observed: A's pixel, then its partner in B.
pub const CLASSES: [&str; 4] = ["obs-obs", "obs-unobs", "unobs-obs", "unobs-unobs"];

/// One query: a pixel of A, its partner pixel of B, and its class (index into [`CLASSES`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Query {
    /// Pixel of A.
    pub a: usize,
    /// Its ground-truth partner pixel in B.
    pub b: usize,
    /// Index into [`CLASSES`].
    pub class: usize,
}

/// Up to `per_class` queries of each class, drawn at random from A's rendered pixels that have
/// a partner in B. `observed_a` / `observed_b`: the scans' observed masks.
pub fn queries(
    a: &View,
    b: &View,
    observed_a: &[u8],
    observed_b: &[u8],
    per_class: usize,
    rng: &mut Rng,
) -> Vec<Query> {
    let valid_b: Vec<usize> = (0..b.depth.len()).filter(|&j| b.depth[j] > 0.0).collect();
    let mut valid_a: Vec<usize> = (0..a.depth.len()).filter(|&i| a.depth[i] > 0.0).collect();
    if valid_b.is_empty() || per_class == 0 {
        return Vec::new();
    }
    let cloud: Vec<[f32; 3]> = valid_b.iter().map(|&j| b.surface[j]).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&cloud);
    // A random order, taken until every class is full.
    rng.shuffle(&mut valid_a);
    let mut counts = [0usize; 4];
    let mut out = Vec::new();
    for i in valid_a {
        if counts.iter().all(|&c| c >= per_class) {
            break;
        }
        let nn = tree.nearest_one::<SquaredEuclidean>(&a.surface[i]);
        if nn.distance > PARTNER_MAX_M * PARTNER_MAX_M {
            continue;
        }
        let j = valid_b[nn.item as usize];
        let class = 2 * (observed_a[i] != 1) as usize + (observed_b[j] != 1) as usize;
        if counts[class] < per_class {
            counts[class] += 1;
            out.push(Query { a: i, b: j, class });
        }
    }
    out
}

/// Hits per radius and the ranks of the true partners, per class.
#[derive(Clone, Debug, Default)]
pub struct Tally {
    /// Per class, queries whose nearest descriptor lies within 1, 5 and 20 pixels.
    pub hits: [[usize; 3]; 4],
    /// Per class, each query's partner rank (1 = nearest descriptor).
    pub ranks: [Vec<usize>; 4],
    /// Per class, queries whose nearest descriptor is on a pixel B observed.
    pub nearest_observed: [usize; 4],
}

/// The angle between two panorama pixels' rays in pixels of 90° / s (a face's mean pixel
/// angle: a pixel at the face's centre spans 1.27 of them, one at its edge 0.64).
pub fn pixel_distance(i: usize, j: usize, s: u32) -> f64 {
    let ray = |k: usize| pixel_ray(k as u32 % (4 * s), k as u32 / (4 * s), s).as_dvec3();
    let (p, q) = (ray(i), ray(j));
    // atan2 of sine and cosine: exact at 0, where acos of a rounded cosine is not.
    let angle = p.cross(q).length().atan2(p.dot(q));
    angle / (std::f64::consts::FRAC_PI_2 / s as f64)
}

impl Tally {
    /// Scores `queries` with A's and B's descriptors: B's candidates are its pixels with depth
    /// (observed or completed), as the matcher's.
    pub fn add(&mut self, fa: &FeatureMap, fb: &FeatureMap, queries: &[Query]) {
        assert_eq!(fa.dim, fb.dim, "descriptor dims differ");
        let candidates: Vec<usize> = (0..fb.depth.len()).filter(|&k| fb.depth[k] > 0.0).collect();
        let dist = |x: &[f32], k: usize| -> f32 {
            x.iter()
                .zip(fb.descriptor_of(k))
                .map(|(p, q)| (p - q) * (p - q))
                .sum()
        };
        for q in queries {
            let x = fa.descriptor_of(q.a);
            let truth = dist(x, q.b);
            let (mut best, mut best_d, mut closer) = (q.b, truth, 0usize);
            for &k in &candidates {
                let d = dist(x, k);
                if d < truth {
                    closer += 1;
                }
                if d < best_d {
                    (best, best_d) = (k, d);
                }
            }
            let px = pixel_distance(best, q.b, fb.size);
            self.nearest_observed[q.class] += (fb.observed[best] == 1) as usize;
            for (r, radius) in RADII_PX.iter().enumerate() {
                if px <= *radius + 1e-6 {
                    self.hits[q.class][r] += 1;
                }
            }
            self.ranks[q.class].push(closer + 1);
        }
    }

    /// The rows: one per class, then "obs-any" (A observed) and "all".
    pub fn rows(&self, descriptors: &str) -> Vec<RecallRow> {
        let row = |name: &str, classes: &[usize]| {
            let n: usize = classes.iter().map(|&c| self.ranks[c].len()).sum();
            let percent = |h: usize| {
                if n == 0 {
                    f64::NAN
                } else {
                    100.0 * h as f64 / n as f64
                }
            };
            let share = |r: usize| percent(classes.iter().map(|&c| self.hits[c][r]).sum());
            let mut ranks: Vec<usize> = classes
                .iter()
                .flat_map(|&c| self.ranks[c].iter().copied())
                .collect();
            ranks.sort_unstable();
            RecallRow {
                descriptors: descriptors.to_string(),
                class: name.to_string(),
                queries: n,
                recall_1px: share(0),
                recall_5px: share(1),
                recall_20px: share(2),
                median_rank: ranks.get(n / 2).map_or(f64::NAN, |&r| r as f64),
                nearest_observed: percent(classes.iter().map(|&c| self.nearest_observed[c]).sum()),
            }
        };
        let mut out: Vec<RecallRow> = (0..4).map(|c| row(CLASSES[c], &[c])).collect();
        out.push(row("all", &[0, 1, 2, 3]));
        out
    }
}

/// One line of the recall table: shares in percent; the median rank of the true partner among
/// B's candidates by descriptor distance (1 = nearest).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RecallRow {
    /// Which descriptors (`plain`, `learned`, `both`).
    pub descriptors: String,
    /// One of [`CLASSES`], or `all`.
    pub class: String,
    /// Queries counted.
    pub queries: usize,
    /// Share of queries whose nearest descriptor lies within 1 pixel of the partner.
    pub recall_1px: f64,
    /// The same within 5 pixels.
    pub recall_5px: f64,
    /// The same within 20 pixels.
    pub recall_20px: f64,
    /// The partners' median rank among B's pixels (1 = nearest).
    pub median_rank: f64,
    /// Share of queries whose nearest descriptor is on a pixel B observed (in percent): an
    /// observed pixel of A whose partner B completed is drawn to B's observed face when this is
    /// far above B's observed share of pixels. Absent (NaN) in files written before it.
    #[serde(default = "not_measured")]
    pub nearest_observed: f64,
}

fn not_measured() -> f64 {
    f64::NAN
}

/// The rows as a text table.
pub fn print_recall(rows: &[RecallRow]) -> String {
    let mut s = format!(
        "{:<14} {:<12} {:>7} {:>8} {:>8} {:>8} {:>11} {:>13}\n",
        "descriptors",
        "A-B",
        "queries",
        "@1px %",
        "@5px %",
        "@20px %",
        "median rank",
        "on B's obs. %"
    );
    for r in rows {
        s += &format!(
            "{:<14} {:<12} {:>7} {:>8.1} {:>8.1} {:>8.1} {:>11.0} {:>13.1}\n",
            r.descriptors,
            r.class,
            r.queries,
            r.recall_1px,
            r.recall_5px,
            r.recall_20px,
            r.median_rank,
            r.nearest_observed
        );
    }
    s
}

/// The pair's two scans and their feature maps for each descriptor kind, scored into `tallies`
/// (one per kind, in the same order).
pub fn score_pair(
    views: (&View, &View),
    scans: (&Scan, &Scan),
    maps: &[(FeatureMap, FeatureMap)],
    per_class: usize,
    rng: &mut Rng,
    tallies: &mut [Tally],
) {
    let q = queries(
        views.0,
        views.1,
        &scans.0.mask,
        &scans.1.mask,
        per_class,
        rng,
    );
    for ((fa, fb), t) in maps.iter().zip(tallies.iter_mut()) {
        t.add(fa, fb, &q);
    }
}

/// The descriptor kinds `relpose eval descriptors` compares, with their names in the table.
pub const KINDS: [(&str, crate::pipeline::Descriptors); 3] = [
    ("plain", crate::pipeline::Descriptors::ColorSemantic),
    ("learned", crate::pipeline::Descriptors::Learned),
    ("both", crate::pipeline::Descriptors::Both),
];

/// What `relpose eval descriptors` measures: for every pair, each view completed alone by
/// `completer` (its observed pixels kept; a `describer` gives the descriptors of the completed
/// panorama where given) or, with `ground_truth`, given its whole ground-truth panorama; then
/// the recall of each of [`KINDS`] over `per_class` queries per class, drawn from `seed` and
/// the pair's index in its list (`chosen`). `progress(done)` after each pair.
#[allow(clippy::too_many_arguments)]
pub fn recall(
    completer: &crate::net::complete::Completer,
    describer: Option<&crate::net::complete::Completer>,
    pairs: &[super::align::SyntheticPair],
    loaded: &[(crate::geom::Bucket, View, View, crate::geom::Pose)],
    chosen: &[usize],
    ground_truth: bool,
    (per_class, seed): (usize, u64),
    mut progress: impl FnMut(usize),
) -> crate::Result<Vec<RecallRow>> {
    use super::oracle::learned_feature_map;
    use crate::net::complete::{NetInput, Planes, ground_truth_input};
    use crate::pipeline::{describe_completion, feature_map};
    let mut tallies = vec![Tally::default(); KINDS.len()];
    for (i, (pair, (_, va, vb, _))) in pairs.iter().zip(loaded).enumerate() {
        let (sa, sb) = (&pair.a, &pair.b);
        let maps: Vec<_> = if ground_truth {
            let complete = |v| completer.complete_named(&ground_truth_input(v)?);
            let (ca, cb) = (complete(va)?, complete(vb)?);
            KINDS
                .iter()
                .map(|&(_, k)| {
                    (
                        learned_feature_map(va, &ca, k),
                        learned_feature_map(vb, &cb, k),
                    )
                })
                .collect()
        } else {
            let complete = |s: &Scan| {
                let c = completer.complete(&NetInput::alone(Planes::of_scan(s)))?;
                match describer {
                    Some(d) => describe_completion(d, s, c),
                    None => Ok(c),
                }
            };
            let (ca, cb) = (complete(sa)?, complete(sb)?);
            KINDS
                .iter()
                .map(|&(_, k)| (feature_map(sa, Some(&ca), k), feature_map(sb, Some(&cb), k)))
                .collect()
        };
        let mut rng = Rng::new(seed ^ (chosen[i] as u64).wrapping_mul(0x9E37_79B9));
        score_pair((va, vb), (sa, sb), &maps, per_class, &mut rng, &mut tallies);
        progress(i + 1);
    }
    Ok(KINDS
        .iter()
        .zip(&tallies)
        .flat_map(|((name, _), t)| t.rows(name))
        .collect())
}
