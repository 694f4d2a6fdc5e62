//! Test pairs: two views of one room with their ground-truth relative pose and overlap ratio,
//! drawn to fill the overlap buckets of the paper's table.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::camera::ObservedCloud;
use super::dataset::is_plain_name;
use super::dataset::{Split, read_view, read_view_depth, rooms_in_split};
use super::observe::Observation;
use crate::error::{Error, Result};
use crate::files::read_text_limited;
use crate::geom::Bucket;
use crate::geom::Pose;
use crate::limits::{MAX_LIST_BYTES, MAX_PAIRS, MAX_VIEWS_PER_ROOM};
use crate::rng::Rng;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// One test pair: two views of a room.
pub struct Pair {
    /// Room folder name inside the dataset.
    pub room: String,
    /// View indices of scan A and scan B.
    pub a: usize,
    /// View index of scan B.
    pub b: usize,
    /// The pair's overlap ratio in [0, 1] (DESIGN.md §5).
    pub overlap: f32,
    /// The overlap bucket.
    pub bucket: Bucket,
    /// Maps points of A's camera frame into B's: `p_B = R p_A + t`.
    pub pose: Pose,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// A pair list (`relpose synth pairs`).
pub struct PairSet {
    /// Its format's version.
    pub format_version: u32,
    /// Face size s of the dataset it was drawn from.
    pub face_size: u32,
    /// The split it was drawn from.
    pub split: Split,
    /// The seed it was drawn with.
    pub seed: u64,
    /// What each view's scan observes (overlaps are of the observed points).
    #[serde(default)]
    pub observation: Observation,
    /// The pairs.
    pub pairs: Vec<Pair>,
}

/// The pair-list format this relpose reads and writes.
pub(crate) const PAIRS_FORMAT_VERSION: u32 = 1;

impl PairSet {
    /// Reads and checks a pair list.
    pub fn read(path: &Path) -> Result<PairSet> {
        PairSet::parse(&read_text_limited(path, MAX_LIST_BYTES)?, path)
    }

    /// A pair list from its text, checked: the format version, a face size within the limits,
    /// 1 to [`MAX_PAIRS`] pairs, each of two different views of a room named by a plain folder
    /// name (so nothing outside the dataset is read), an overlap in [0, 1] and the bucket it
    /// falls in. `path` names the file in messages.
    pub fn parse(text: &str, path: &Path) -> Result<PairSet> {
        let set: PairSet = crate::files::parse_json(text)
            .map_err(|e| Error::bad_file(path, format!("not a pair list: {e}")))?;
        let bad = |p: String| Err(Error::bad_file(path, p));
        if set.format_version != PAIRS_FORMAT_VERSION {
            return bad(format!(
                "format version {} (this relpose reads {PAIRS_FORMAT_VERSION})",
                set.format_version
            ));
        }
        let s = set.face_size;
        if let Some(p) = crate::scan::face_size_problem(s) {
            return bad(p);
        }
        if set.pairs.is_empty() || set.pairs.len() > MAX_PAIRS {
            return bad(format!(
                "lists {} pairs; a pair list has 1 to {MAX_PAIRS}",
                set.pairs.len()
            ));
        }
        for (k, p) in set.pairs.iter().enumerate() {
            let problem = if !is_plain_name(&p.room) {
                Some(format!("room `{}` is not a plain folder name", p.room))
            } else if p.a == p.b {
                Some(format!("pairs view {} with itself", p.a))
            } else if p.a >= MAX_VIEWS_PER_ROOM || p.b >= MAX_VIEWS_PER_ROOM {
                Some(format!("view index beyond {MAX_VIEWS_PER_ROOM}"))
            } else if !(0.0..=1.0).contains(&p.overlap) {
                Some(format!("overlap {} is not in [0, 1]", p.overlap))
            } else if p.bucket != Bucket::of(p.overlap) {
                Some(format!(
                    "bucket `{}` is not the bucket of overlap {} ({})",
                    p.bucket,
                    p.overlap,
                    Bucket::of(p.overlap)
                ))
            } else {
                None
            };
            if let Some(problem) = problem {
                return bad(format!("pair {k} ({} {}-{}): {problem}", p.room, p.a, p.b));
            }
        }
        Ok(set)
    }

    /// Pairs in `bucket`.
    pub fn count(&self, bucket: Bucket) -> usize {
        self.pairs.iter().filter(|p| p.bucket == bucket).count()
    }
}

/// The observed clouds of all views of a room, for overlap queries.
/// Each view's observed points in the room frame; `None` for a view that the observation
/// sees nothing of (such views make no pairs).
fn room_clouds(
    dir: &Path,
    m: &super::dataset::Manifest,
    observation: Observation,
) -> Result<Vec<Option<ObservedCloud>>> {
    if observation != Observation::Full {
        let room = dir.file_name().unwrap_or_default().to_string_lossy();
        return (0..m.views.len())
            .map(|k| {
                let view = read_view(dir, m, k)?;
                let source = dir.join(&m.views[k].name);
                let Ok(scan) = observation.observe_view(&view, &room, k, source) else {
                    return Ok(None);
                };
                // The windowed pixels' rendered depth: where the sensor looked, not its noise.
                let depth: Vec<f32> = (0..view.depth.len())
                    .map(|i| {
                        if scan.mask[i] == 1 {
                            view.depth[i]
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let pose = &m.views[k].camera_to_room;
                Ok(Some(ObservedCloud::new(&depth, m.face_size, pose)))
            })
            .collect();
    }
    (0..m.views.len())
        .map(|k| {
            let depth = read_view_depth(dir, m, k)?;
            Ok(Some(ObservedCloud::new(
                &depth,
                m.face_size,
                &m.views[k].camera_to_room,
            )))
        })
        .collect()
}

/// Draws up to `per_bucket` pairs per overlap bucket from the rooms of `split`, visiting rooms
/// and pairs in a seeded random order. A first pass takes from each room its even share of
/// every bucket (so that the set spans as many rooms as it can); a second pass tops up buckets
/// that are still short. `progress(rooms_done, rooms_to_visit)` after every room.
pub fn sample_pairs(
    root: &Path,
    per_bucket: usize,
    split: Split,
    seed: u64,
    observation: Observation,
    mut progress: impl FnMut(usize, usize),
) -> Result<PairSet> {
    let mut rooms = rooms_in_split(root, split)?;
    let face_size = rooms[0].1.face_size;
    let mut rng = Rng::new(seed);
    rng.shuffle(&mut rooms);
    // Each room's candidate pairs in a fixed random order; a pair is taken at most once.
    let mut candidates: Vec<Vec<(usize, usize)>> = rooms
        .iter()
        .map(|(_, m)| {
            let n = m.views.len();
            let mut c: Vec<(usize, usize)> = (0..n)
                .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
                .collect();
            rng.shuffle(&mut c);
            c
        })
        .collect();
    let share = per_bucket.div_ceil(rooms.len()) + 1;
    let mut pairs: Vec<Pair> = Vec::new();
    let mut counts = [0usize; 3];
    let full = |counts: &[usize; 3]| counts.iter().all(|&c| c >= per_bucket);
    let mut visited = 0;
    for pass in 0..2 {
        let cap = if pass == 0 { share } else { usize::MAX };
        for ((dir, m), cands) in rooms.iter().zip(candidates.iter_mut()) {
            if full(&counts) {
                break;
            }
            let clouds = room_clouds(dir, m, observation)?;
            let mut taken = [0usize; 3];
            cands.retain(|&(a, b)| {
                let room_full = taken
                    .iter()
                    .zip(&counts)
                    .all(|(&t, &c)| t >= cap || c >= per_bucket);
                if room_full {
                    return true;
                }
                let (Some(ca), Some(cb)) = (&clouds[a], &clouds[b]) else {
                    return true;
                };
                let overlap = ca.overlap(cb);
                let bucket = Bucket::of(overlap);
                let k = bucket.index();
                if counts[k] >= per_bucket || taken[k] >= cap {
                    return true;
                }
                counts[k] += 1;
                taken[k] += 1;
                let (ma, mb) = (m.views[a].camera_to_room, m.views[b].camera_to_room);
                pairs.push(Pair {
                    room: dir.file_name().unwrap().to_string_lossy().into_owned(),
                    a,
                    b,
                    overlap,
                    bucket,
                    pose: Pose::between_cameras(&ma, &mb),
                });
                false
            });
            visited += 1;
            progress(visited, 2 * rooms.len());
        }
    }
    // By the bucket's name (the order lists have always had), then room and views.
    let key = |p: &Pair| (p.bucket.name(), p.room.clone(), p.a, p.b);
    pairs.sort_by_key(key);
    Ok(PairSet {
        format_version: PAIRS_FORMAT_VERSION,
        face_size,
        split,
        seed,
        observation,
        pairs,
    })
}
