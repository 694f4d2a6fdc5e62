//! The benchmark table: per overlap bucket and over all pairs, the share of pairs under 3°,
//! 10°, 45° of rotation error and under 0.1, 0.25, 0.5 m of translation error, with means and
//! medians; printed, and written as DESIGN.md §6's JSON.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::geom::Bucket;

pub use crate::pipeline::batch::PairResult;

/// How the pairs whose calibrated probability is at least `threshold` fared, beside the rest:
/// a line for the table's reader, or `None` when no pair has a probability.
pub fn probability_split(results: &[PairResult], threshold: f64) -> Option<String> {
    let with: Vec<(f64, f64)> = results
        .iter()
        .filter_map(|r| r.probability.map(|p| (p, r.rot_err_deg)))
        .collect();
    if with.is_empty() {
        return None;
    }
    use crate::pipeline::calibrate::SUCCESS_DEG;
    let part = |above: bool| {
        let errs: Vec<f64> = with
            .iter()
            .filter(|(p, _)| (*p >= threshold) == above)
            .map(|(_, e)| *e)
            .collect();
        let n = errs.len();
        if n == 0 {
            return "0 pairs".to_string();
        }
        let right = errs.iter().filter(|&&e| e < SUCCESS_DEG).count();
        format!(
            "{n} pairs, mean rotation error {:.2}°, {:.0}% under {SUCCESS_DEG}°",
            errs.iter().sum::<f64>() / n as f64,
            100.0 * right as f64 / n as f64
        )
    };
    Some(format!(
        "probability of an error under {SUCCESS_DEG}° at or above {threshold}: {}; below: {}",
        part(true),
        part(false)
    ))
}

#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
/// One line of a results table: a method on one bucket (DESIGN.md §6).
pub struct Row {
    /// The method's name.
    pub method: String,
    /// The bucket's name, or `all`.
    pub bucket: String,
    /// Pairs counted.
    pub pairs: usize,
    #[serde(deserialize_with = "nan_if_null")]
    /// Share of pairs with a rotation error under 3°.
    pub rot_lt_3: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Share under 10°.
    pub rot_lt_10: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Share under 45°.
    pub rot_lt_45: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Mean rotation error, degrees.
    pub rot_mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Median rotation error, degrees.
    pub rot_median: f64,
    #[serde(rename = "trans_lt_0.1")]
    #[serde(deserialize_with = "nan_if_null")]
    /// Share of pairs with a translation error under 0.1 m.
    pub trans_lt_0_1: f64,
    #[serde(rename = "trans_lt_0.25")]
    #[serde(deserialize_with = "nan_if_null")]
    /// Share under 0.25 m.
    pub trans_lt_0_25: f64,
    #[serde(rename = "trans_lt_0.5")]
    #[serde(deserialize_with = "nan_if_null")]
    /// Share under 0.5 m.
    pub trans_lt_0_5: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Mean translation error, metres.
    pub trans_mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Median translation error, metres.
    pub trans_median: f64,
    #[serde(deserialize_with = "nan_if_null")]
    /// Mean seconds per pair.
    pub seconds_per_pair: f64,
    /// Share of pairs with one of the method's best three distinct answers under 10°, where it
    /// gives them (every pair of the row).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub top3_lt_10: Option<f64>,
    /// Share of pairs whose pool of candidates held one under 10° (how often the right answer
    /// was there to choose), where the method records its pool.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pool_lt_10: Option<f64>,
}

/// Rows of empty buckets hold NaN, which JSON writes as null: read null back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn row(method: &str, bucket: &str, results: &[&PairResult]) -> Row {
    let n = results.len();
    let share = |f: &dyn Fn(&PairResult) -> bool| {
        if n == 0 {
            f64::NAN
        } else {
            100.0 * results.iter().filter(|r| f(r)).count() as f64 / n as f64
        }
    };
    let mean = |f: &dyn Fn(&PairResult) -> f64| {
        if n == 0 {
            f64::NAN
        } else {
            results.iter().map(|r| f(r)).sum::<f64>() / n as f64
        }
    };
    Row {
        method: method.to_string(),
        bucket: bucket.to_string(),
        pairs: n,
        rot_lt_3: share(&|r| r.rot_err_deg < 3.0),
        rot_lt_10: share(&|r| r.rot_err_deg < 10.0),
        rot_lt_45: share(&|r| r.rot_err_deg < 45.0),
        rot_mean: mean(&|r| r.rot_err_deg),
        rot_median: median(results.iter().map(|r| r.rot_err_deg).collect()),
        trans_lt_0_1: share(&|r| r.trans_err_m < 0.1),
        trans_lt_0_25: share(&|r| r.trans_err_m < 0.25),
        trans_lt_0_5: share(&|r| r.trans_err_m < 0.5),
        trans_mean: mean(&|r| r.trans_err_m),
        trans_median: median(results.iter().map(|r| r.trans_err_m).collect()),
        seconds_per_pair: mean(&|r| r.seconds),
        top3_lt_10: share_of_given(results, |r| r.top_rot_err),
        pool_lt_10: share_of_given(results, |r| r.pool_rot_err),
    }
}

/// The share (0-100) of `results` whose `err` is under 10°, where every one of them has it.
fn share_of_given(
    results: &[&PairResult],
    err: impl Fn(&PairResult) -> Option<f64>,
) -> Option<f64> {
    let errs: Option<Vec<f64>> = results.iter().map(|r| err(r)).collect();
    let errs = errs.filter(|e| !e.is_empty())?;
    Some(100.0 * errs.iter().filter(|e| **e < 10.0).count() as f64 / errs.len() as f64)
}

/// Rows for each overlap bucket, then over all pairs.
pub fn rows(method: &str, results: &[PairResult]) -> Vec<Row> {
    let mut out: Vec<Row> = Bucket::ALL
        .iter()
        .map(|&b| {
            row(
                method,
                b.name(),
                &results
                    .iter()
                    .filter(|r| r.bucket == Some(b))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    out.push(row(method, "all", &results.iter().collect::<Vec<_>>()));
    out
}

/// A share that a row may lack, as text of `width` (a dash where it is missing).
fn optional_share(v: Option<f64>, width: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:>width$.1}"),
        _ => format!("{:>width$}", "-"),
    }
}

/// The table as text, one line per row; with the top-3 and pool shares under 10° where any
/// row has them.
pub fn print_table(rows: &[Row]) -> String {
    let extra = rows
        .iter()
        .any(|r| r.top3_lt_10.is_some() || r.pool_lt_10.is_some());
    let tail = |top: String, pool: String| {
        if extra {
            format!(" | {top} {pool}\n")
        } else {
            "\n".to_string()
        }
    };
    let mut s = format!(
        "{:<18} {:<10} {:>5} | {:>6} {:>6} {:>6} {:>7} {:>7} | {:>6} {:>6} {:>6} {:>6} {:>6} | {:>6}",
        "method",
        "overlap",
        "pairs",
        "<3°",
        "<10°",
        "<45°",
        "mean°",
        "med°",
        "<0.1m",
        "<.25m",
        "<0.5m",
        "mean",
        "med",
        "s/pair"
    );
    s += &tail(format!("{:>6}", "top3"), format!("{:>6}", "pool"));
    for r in rows {
        s += &format!(
            "{:<18} {:<10} {:>5} | {:>6.1} {:>6.1} {:>6.1} {:>7.2} {:>7.2} | {:>6.1} {:>6.1} {:>6.1} {:>6.3} {:>6.3} | {:>6.3}",
            r.method,
            r.bucket,
            r.pairs,
            r.rot_lt_3,
            r.rot_lt_10,
            r.rot_lt_45,
            r.rot_mean,
            r.rot_median,
            r.trans_lt_0_1,
            r.trans_lt_0_25,
            r.trans_lt_0_5,
            r.trans_mean,
            r.trans_median,
            r.seconds_per_pair
        );
        s += &tail(
            optional_share(r.top3_lt_10, 6),
            optional_share(r.pool_lt_10, 6),
        );
    }
    if extra {
        s += "top3: share with one of the best three distinct answers under 10°; pool: share whose \
              candidates held one under 10° (what a perfect choice would get)\n";
    }
    s
}

/// Writes `{"rows": [...]}` atomically.
pub fn write_json(path: &Path, rows: &[Row]) -> Result<()> {
    #[derive(Serialize)]
    struct Out<'a> {
        rows: &'a [Row],
    }
    crate::files::write_json(path, &Out { rows }, "rows")
}

/// What is wrong with a row read from a file, if anything: shares are 0-100, errors and
/// times at least 0 (NaN where a bucket is empty), the rotation at most 180°.
fn row_problem(r: &Row) -> Option<String> {
    let ok = |v: f64, hi: f64| v.is_nan() || (0.0..=hi).contains(&v);
    let shares = [
        r.rot_lt_3,
        r.rot_lt_10,
        r.rot_lt_45,
        r.trans_lt_0_1,
        r.trans_lt_0_25,
        r.trans_lt_0_5,
    ];
    if r.method.trim().is_empty() || r.method.len() > 64 {
        return Some("the method must be a name of 1-64 characters".into());
    }
    if shares.iter().any(|v| !ok(*v, 100.0)) {
        return Some(format!("`{}`: a share outside 0-100%", r.method));
    }
    if !ok(r.rot_mean, 180.0) || !ok(r.rot_median, 180.0) {
        return Some(format!("`{}`: a rotation error outside 0-180°", r.method));
    }
    if [r.trans_mean, r.trans_median, r.seconds_per_pair]
        .iter()
        .any(|v| !ok(*v, f64::MAX))
    {
        return Some(format!(
            "`{}`: a negative translation error or time",
            r.method
        ));
    }
    None
}

/// The method of a results file's lines that name none: the file's name (`ours.jsonl` ->
/// `ours`).
pub fn method_of_file(path: &Path) -> String {
    path.file_stem()
        .map_or("ours".into(), |s| s.to_string_lossy().into_owned())
}

/// Pairs grouped by method, in the order the methods first appear; pairs that name no method
/// go to `default`.
pub fn by_method(
    pairs: Vec<(Option<String>, PairResult)>,
    default: &str,
) -> Vec<(String, Vec<PairResult>)> {
    let mut out: Vec<(String, Vec<PairResult>)> = Vec::new();
    for (m, r) in pairs {
        let m = m.unwrap_or_else(|| default.to_string());
        match out.iter_mut().find(|(n, _)| *n == m) {
            Some((_, v)) => v.push(r),
            None => out.push((m, vec![r])),
        }
    }
    out
}

/// The rows a file holds: DESIGN.md §6's `{"rows": [...]}`, or a results file (JSON Lines of
/// `relpose batch`, `eval align --results` or the peers' scripts) tabled per method, with
/// `default_method` for lines that name none.
pub fn read_rows(path: &Path, default_method: &str) -> Result<Vec<Row>> {
    let text = crate::files::read_text_limited(path, crate::limits::MAX_LIST_BYTES)?;
    let first = text.trim_start();
    // A rows file is one JSON object with "rows"; a results file is one object per line.
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(first) {
        if v.get("rows").is_some() {
            #[derive(serde::Deserialize)]
            struct File {
                rows: Vec<Row>,
            }
            let f: File = crate::files::parse_json(&text).map_err(|e| Error::bad_file(path, e))?;
            for (k, r) in f.rows.iter().enumerate() {
                if let Some(p) = row_problem(r) {
                    return Err(Error::bad_file(path, format!("rows[{k}]: {p}")));
                }
            }
            return Ok(f.rows);
        }
    }
    let r = crate::pipeline::batch::parse_results(&text, path)?;
    if r.pairs.is_empty() {
        return Err(Error::bad_file(
            path,
            format!(
                "neither rows ({{\"rows\": [...]}}) nor results with ground truth (rot_err, trans_err); {} lines without, {} failed",
                r.no_truth, r.failed
            ),
        ));
    }
    Ok(by_method(r.pairs, default_method)
        .into_iter()
        .flat_map(|(m, v)| rows(&m, &v))
        .collect())
}

/// Several files' rows as one table: by bucket (the protocol's order, then "all"), methods in
/// the order they first appear. A method that an earlier file already gave is left out, with
/// a note that says so.
pub fn merge(files: &[(std::path::PathBuf, Vec<Row>)]) -> (Vec<Row>, Vec<String>) {
    let mut methods: Vec<(String, &Path)> = Vec::new();
    let mut kept: Vec<&Row> = Vec::new();
    let mut notes = Vec::new();
    for (path, rs) in files {
        let mut here: Vec<&str> = Vec::new();
        for r in rs {
            match methods.iter().find(|(m, _)| *m == r.method) {
                Some((_, from)) if *from != path.as_path() => {
                    if !here.contains(&r.method.as_str()) {
                        notes.push(format!(
                            "left out {}'s `{}`: {} gave it first",
                            path.display(),
                            r.method,
                            from.display()
                        ));
                        here.push(&r.method);
                    }
                    continue;
                }
                Some(_) => {}
                None => methods.push((r.method.clone(), path)),
            }
            kept.push(r);
        }
    }
    let order = |b: &str| Bucket::parse(b).map_or(Bucket::ALL.len(), Bucket::index);
    let method_at = |m: &str| methods.iter().position(|(n, _)| n == m).unwrap_or(0);
    let mut out: Vec<Row> = kept.into_iter().cloned().collect();
    out.sort_by_key(|r| (order(&r.bucket), method_at(&r.method)));
    (out, notes)
}

/// Decimals for a rotation error in Markdown: two under 1° (an exact pair's median), else one.
fn rot_digits(v: f64) -> usize {
    if v.abs() < 1.0 { 2 } else { 1 }
}

/// The table as Markdown (one line per method and bucket); with the top-3 and pool shares
/// under 10° where any row has them.
pub fn print_markdown(rows: &[Row]) -> String {
    let extra = rows
        .iter()
        .any(|r| r.top3_lt_10.is_some() || r.pool_lt_10.is_some());
    let mut s = String::from(
        "| overlap | method | pairs | <3° | <10° | <45° | mean° | median° | <0.1 m | <0.25 m | <0.5 m | mean m | s/pair |",
    );
    s += if extra {
        " top-3 <10° | pool <10° |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    } else {
        "\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    };
    // An empty bucket's NaNs show as a dash.
    let f = |v: f64, digits: usize| {
        if v.is_nan() {
            "–".to_string()
        } else {
            format!("{v:.digits$}")
        }
    };
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.bucket,
            r.method,
            r.pairs,
            f(r.rot_lt_3, 0),
            f(r.rot_lt_10, 0),
            f(r.rot_lt_45, 0),
            f(r.rot_mean, rot_digits(r.rot_mean)),
            f(r.rot_median, rot_digits(r.rot_median)),
            f(r.trans_lt_0_1, 0),
            f(r.trans_lt_0_25, 0),
            f(r.trans_lt_0_5, 0),
            f(r.trans_mean, 2),
            f(r.seconds_per_pair, 2)
        );
        if extra {
            let g = |v: Option<f64>| v.map_or("–".to_string(), |v| f(v, 0));
            s.pop();
            s += &format!(" {} | {} |\n", g(r.top3_lt_10), g(r.pool_lt_10));
        }
    }
    s
}

/// The table as Markdown, one line per method and a column per bucket: mean (median) rotation
/// error, share under 10°, mean translation error; then seconds per pair over all pairs.
pub fn print_summary_markdown(rows: &[Row]) -> String {
    let mut methods: Vec<&str> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    let mut s = String::from("| method |");
    for b in Bucket::ALL {
        s += &format!(" {b} |");
    }
    s += " s/pair |\n|---|";
    s += &"---|".repeat(Bucket::ALL.len() + 1);
    s.push('\n');
    for m in methods {
        let find = |b: &str| rows.iter().find(|r| r.method == m && r.bucket == b);
        s += &format!("| {m} |");
        for b in Bucket::ALL {
            match find(b.name()).filter(|r| r.pairs > 0) {
                Some(r) => {
                    s += &format!(
                        " {:.*}° ({:.*}), {:.0}%, {:.2} m |",
                        rot_digits(r.rot_mean),
                        r.rot_mean,
                        rot_digits(r.rot_median),
                        r.rot_median,
                        r.rot_lt_10,
                        r.trans_mean
                    )
                }
                None => s += " – |",
            }
        }
        match find("all").filter(|r| r.pairs > 0) {
            Some(r) => s += &format!(" {:.2} |\n", r.seconds_per_pair),
            None => s += " – |\n",
        }
    }
    s
}
