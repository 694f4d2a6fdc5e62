//! `relpose eval align`: the whole pipeline, its ablations and the identity on synthetic pairs
//! with ground truth (DESIGN.md §6), each pair's result written as `relpose batch` writes it
//! ([`crate::pipeline::batch::ResultLine`]); a pair that fails is reported and the run goes on.

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use super::PairResult;
use crate::error::{Error, Result};
use crate::geom::{Bucket, Pose};
use crate::pipeline::batch::{Outcome, ResultLine};
use crate::pipeline::{AlignOptions, Aligner, Timings};
use crate::pose::MatchMode;
use crate::scan::Scan;
use crate::synth::pairs::PairSet;

/// The method that answers the identity for every pair (what "the scans did not move" gets).
pub const IDENTITY: &str = "identity";

/// One method of the table: its name, and how its options and matcher differ from ours.
#[derive(Clone, Debug)]
pub struct Method {
    /// Its name in the table and the results' `"method"`.
    pub name: String,
    /// Its options.
    pub options: AlignOptions,
    /// The matcher's fit in place of the models' own (the appendix's matching ablations).
    pub mode: Option<MatchMode>,
}

/// Ours, ours-nr and ours-nc; with `ablations` the up check, geometric hypotheses and matching
/// ablations too; then the identity. `base` is ours.
pub fn methods(base: &AlignOptions, ablations: bool) -> Vec<Method> {
    let with = |name: &str, change: &dyn Fn(&mut AlignOptions)| {
        let mut options = base.clone();
        change(&mut options);
        Method {
            name: name.into(),
            options,
            mode: None,
        }
    };
    let mut v = vec![
        with("ours", &|_| {}),
        with("ours-nr", &|o| o.steps = Some(1)),
        with("ours-nc", &|o| o.completion = false),
    ];
    if ablations {
        v.push(with("ours-no-up", &|o| o.up_tolerance_deg = None));
        v.push(with("ours-no-geometric", &|o| o.geometric = None));
        for (name, mode) in [
            ("ours-closed-form", MatchMode::ClosedForm),
            ("ours-irls-only", MatchMode::IrlsOnly),
            ("ours-spectral-only", MatchMode::SpectralOnly),
        ] {
            v.push(Method {
                mode: Some(mode),
                ..with(name, &|_| {})
            });
        }
    }
    v.push(with(IDENTITY, &|_| {}));
    v
}

/// `all` cut to the methods named in `wanted` (in `all`'s order); an unknown name is an error.
pub fn chosen(all: Vec<Method>, wanted: Option<&[String]>) -> Result<Vec<Method>> {
    let Some(wanted) = wanted else {
        return Ok(all);
    };
    if let Some(bad) = wanted.iter().find(|n| !all.iter().any(|m| &m.name == *n)) {
        return Err(Error::BadInput(format!("--methods: no method `{bad}`")));
    }
    Ok(all
        .into_iter()
        .filter(|m| wanted.contains(&m.name))
        .collect())
}

/// A synthetic pair as the cameras observe it, with what its results line records of it.
pub struct SyntheticPair {
    /// Its overlap bucket.
    pub bucket: Bucket,
    /// View A, named `ROOM/view N`.
    pub a: Scan,
    /// View B.
    pub b: Scan,
    /// A→B.
    pub truth: Pose,
    /// Its results line's own fields: `room`, `a` and `b` (view indices), `bucket`, `overlap`.
    pub fields: Map<String, Value>,
}

/// Up to `per_bucket` pairs of each bucket of `set` (all without), read from `data` and
/// observed as the list says.
pub fn synthetic_pairs(
    set: &PairSet,
    data: &Path,
    per_bucket: Option<usize>,
) -> Result<Vec<SyntheticPair>> {
    let loaded = super::oracle::load_pairs(data, set, per_bucket)?;
    let chosen = super::oracle::select(set, per_bucket);
    chosen
        .iter()
        .zip(loaded)
        .map(|(&i, (bucket, va, vb, truth))| {
            let p = &set.pairs[i];
            let observe = |view, index: usize| {
                let name = PathBuf::from(format!("{}/view {index}", p.room));
                set.observation.observe_view(view, &p.room, index, name)
            };
            let fields = serde_json::json!({"room": p.room, "a": p.a, "b": p.b,
                "bucket": bucket.name(), "overlap": p.overlap});
            Ok(SyntheticPair {
                bucket,
                a: observe(&va, p.a)?,
                b: observe(&vb, p.b)?,
                truth,
                fields: match fields {
                    Value::Object(m) => m,
                    _ => unreachable!("a JSON object"),
                },
            })
        })
        .collect()
}

/// What one method gave on every pair.
pub struct MethodRun {
    /// The scored pairs, for the table (failed pairs are not among them).
    pub results: Vec<PairResult>,
    /// Each pair's results line, failed ones with their `"error"`.
    pub lines: Vec<Value>,
    /// Seconds by stage, summed over the pairs.
    pub stages: Timings,
    /// Pairs that failed.
    pub failed: usize,
}

/// Runs `method` on every pair with `aligner` (its options and matchers are set for the
/// method and put back after); `progress(done)` after each pair. The `ours` lines carry every
/// refined candidate with its evidence, for `relpose select`.
pub fn run_method(
    aligner: &mut Aligner,
    method: &Method,
    pairs: &[SyntheticPair],
    mut progress: impl FnMut(usize),
) -> Result<MethodRun> {
    let saved = (
        aligner.options.clone(),
        aligner.model.params.matcher.clone(),
        aligner
            .window
            .as_ref()
            .map(|w| w.model.params.matcher.clone()),
    );
    aligner.options = method.options.clone();
    if let Some(mode) = method.mode {
        aligner.model.params.matcher.fit.mode = mode;
        if let Some(w) = &mut aligner.window {
            w.model.params.matcher.fit.mode = mode;
        }
    }
    let mut run = MethodRun {
        results: Vec::new(),
        lines: Vec::new(),
        stages: Timings::default(),
        failed: 0,
    };
    for (i, pair) in pairs.iter().enumerate() {
        let centroid = pair.a.observed_centroid();
        let outcome = if method.name == IDENTITY {
            Ok(Outcome::identity(centroid))
        } else {
            aligner.align(&pair.a, &pair.b).map(|r| {
                run.stages.add(&r.timings);
                Outcome::of(r, centroid, method.name == "ours")
            })
        };
        let mut fields = pair.fields.clone();
        fields.insert("method".into(), method.name.clone().into());
        let line = match &outcome {
            Ok(r) => {
                run.results.push(r.result(Some(pair.bucket), &pair.truth));
                ResultLine {
                    fields: &fields,
                    line: i,
                    outcome: Ok((r, Some(&pair.truth))),
                }
            }
            Err(e) => {
                run.failed += 1;
                ResultLine {
                    fields: &fields,
                    line: i,
                    outcome: Err(e.to_string()),
                }
            }
        };
        run.lines.push(line.to_value());
        progress(i + 1);
    }
    aligner.options = saved.0;
    aligner.model.params.matcher = saved.1;
    if let (Some(w), Some(m)) = (&mut aligner.window, saved.2) {
        w.model.params.matcher = m;
    }
    Ok(run)
}
