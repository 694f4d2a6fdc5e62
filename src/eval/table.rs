//! The benchmark table: per overlap bucket and over all pairs, the share of pairs under 3°,
//! 10°, 45° of rotation error and under 0.1, 0.25, 0.5 m of translation error, with means and
//! medians; printed, and written as DESIGN.md §6's JSON.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::synth::camera::BUCKETS;

/// One evaluated pair.
#[derive(Clone, Debug, Serialize)]
pub struct PairResult {
    /// Index into [`BUCKETS`].
    pub bucket: usize,
    pub rot_err_deg: f64,
    pub trans_err_m: f64,
    pub seconds: f64,
    pub confidence: f64,
}

#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Row {
    pub method: String,
    pub bucket: String,
    pub pairs: usize,
    pub rot_lt_3: f64,
    pub rot_lt_10: f64,
    pub rot_lt_45: f64,
    pub rot_mean: f64,
    pub rot_median: f64,
    #[serde(rename = "trans_lt_0.1")]
    pub trans_lt_0_1: f64,
    #[serde(rename = "trans_lt_0.25")]
    pub trans_lt_0_25: f64,
    #[serde(rename = "trans_lt_0.5")]
    pub trans_lt_0_5: f64,
    pub trans_mean: f64,
    pub trans_median: f64,
    pub seconds_per_pair: f64,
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
    }
}

/// Rows for each overlap bucket, then over all pairs.
pub fn rows(method: &str, results: &[PairResult]) -> Vec<Row> {
    let mut out: Vec<Row> = BUCKETS
        .iter()
        .enumerate()
        .map(|(k, name)| {
            row(
                method,
                name,
                &results.iter().filter(|r| r.bucket == k).collect::<Vec<_>>(),
            )
        })
        .collect();
    out.push(row(method, "all", &results.iter().collect::<Vec<_>>()));
    out
}

/// The table as text, one line per row.
pub fn print_table(rows: &[Row]) -> String {
    let mut s = format!(
        "{:<18} {:<10} {:>5} | {:>6} {:>6} {:>6} {:>7} {:>7} | {:>6} {:>6} {:>6} {:>6} {:>6} | {:>6}\n",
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
    for r in rows {
        s += &format!(
            "{:<18} {:<10} {:>5} | {:>6.1} {:>6.1} {:>6.1} {:>7.2} {:>7.2} | {:>6.1} {:>6.1} {:>6.1} {:>6.3} {:>6.3} | {:>6.3}\n",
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
    }
    s
}

/// Writes `{"rows": [...]}` atomically.
pub fn write_json(path: &Path, rows: &[Row]) -> Result<()> {
    #[derive(Serialize)]
    struct Out<'a> {
        rows: &'a [Row],
    }
    let json =
        serde_json::to_vec_pretty(&Out { rows }).map_err(|e| Error::BadInput(e.to_string()))?;
    crate::files::write_bytes_atomic(path, &json)
}
