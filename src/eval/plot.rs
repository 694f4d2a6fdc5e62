//! The figures of `relpose eval plot`, as PNG: the cumulative rotation-error curve per overlap
//! bucket for every method (the paper's Fig. 5), the completion error against the angle from
//! the observed face (Fig. 6), confidence against error (is a confident answer a right
//! one?) and the reliability of the probability (predicted against observed). Text uses an embedded DejaVu Sans, so nothing depends on the machine's fonts.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::Deserialize;

use super::PairResult;
use crate::error::{Error, Result};
use crate::geom::Bucket;
use crate::scan::sheet::{FONT, register_font};

fn colour(k: usize) -> RGBColor {
    // Distinct on white, the first ones strong (ours first in every figure).
    const C: [RGBColor; 12] = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(0, 0, 0),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
        RGBColor(127, 127, 127),
        RGBColor(0, 0, 128),
    ];
    C[k % C.len()]
}

/// relpose's own rows (`ours...`) are drawn solid, everything else dashed.
fn dashed(method: &str) -> bool {
    !method.starts_with("ours")
}

/// Draws into an RGB buffer of `w x h` and writes it as PNG atomically.
fn draw_png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(
        &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    ) -> std::result::Result<(), String>,
) -> Result<()> {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root).map_err(|e| Error::bad_file(path, format!("drawing: {e}")))?;
        root.present()
            .map_err(|e| Error::bad_file(path, format!("drawing: {e:?}")))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| Error::bad_file(path, "drawing: buffer size"))?;
    crate::files::write_png_rgb(path, &img)
}

fn e<T: std::fmt::Debug>(x: T) -> String {
    format!("{x:?}")
}

/// The share of pairs (%) with a rotation error under each x, as a step curve from 0° to 180°.
fn cumulative(errors: &[f64]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = errors.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1) as f64;
    let mut out = vec![(0.0, 0.0)];
    for (k, x) in v.iter().enumerate() {
        out.push((*x, 100.0 * k as f64 / n));
        out.push((*x, 100.0 * (k + 1) as f64 / n));
    }
    out.push((180.0, 100.0 * v.len() as f64 / n));
    out
}

/// Fig. 5: per bucket, the share of pairs under each rotation error, one curve per method
/// (relpose's solid, the others dashed), the legend in a column of its own.
pub(crate) fn rotation_curves(path: &Path, methods: &[(String, Vec<PairResult>)]) -> Result<()> {
    const LEGEND: u32 = 250;
    draw_png(path, (1500 + LEGEND, 500), |root| {
        root.fill(&WHITE).map_err(e)?;
        let (plots, legend) = root.split_horizontally(1500);
        for (panel, bucket) in plots
            .split_evenly((1, Bucket::ALL.len()))
            .iter()
            .zip(Bucket::ALL)
        {
            let mut chart = ChartBuilder::on(panel)
                .caption(format!("overlap {bucket}"), (FONT, 22))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(0f64..180f64, 0f64..100f64)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("rotation error (°)")
                .y_desc("pairs under it (%)")
                .x_labels(7)
                .y_labels(6)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style((FONT, 14))
                .draw()
                .map_err(e)?;
            for (m, (name, results)) in methods.iter().enumerate() {
                let errs: Vec<f64> = results
                    .iter()
                    .filter(|r| r.bucket == Some(bucket))
                    .map(|r| r.rot_err_deg)
                    .collect();
                if errs.is_empty() {
                    continue;
                }
                let style = colour(m).stroke_width(2);
                if dashed(name) {
                    chart
                        .draw_series(DashedLineSeries::new(cumulative(&errs), 8, 4, style))
                        .map_err(e)?;
                } else {
                    chart
                        .draw_series(LineSeries::new(cumulative(&errs), style))
                        .map_err(e)?;
                }
            }
        }
        for (m, (name, results)) in methods.iter().enumerate() {
            let y = 60 + 24 * m as i32;
            let style = colour(m).stroke_width(2);
            let line = vec![(10, y), (40, y)];
            if dashed(name) {
                legend
                    .draw(&PathElement::new(vec![(10, y), (22, y)], style))
                    .map_err(e)?;
                legend
                    .draw(&PathElement::new(vec![(28, y), (40, y)], style))
                    .map_err(e)?;
            } else {
                legend.draw(&PathElement::new(line, style)).map_err(e)?;
            }
            legend
                .draw(&Text::new(
                    format!("{name} ({})", results.len()),
                    (48, y - 8),
                    (FONT, 14).into_font(),
                ))
                .map_err(e)?;
        }
        Ok(())
    })
}

/// Confidence against rotation error, one panel per method whose confidence varies.
pub(crate) fn confidence_scatter(
    path: &Path,
    methods: &[(String, Vec<PairResult>)],
) -> Result<bool> {
    let shown: Vec<(usize, &(String, Vec<PairResult>))> = methods
        .iter()
        .enumerate()
        .filter(|(_, (_, r))| r.iter().any(|x| x.confidence != r[0].confidence))
        .collect();
    if shown.is_empty() {
        return Ok(false);
    }
    let cols = shown.len().min(4);
    let rows = shown.len().div_ceil(cols);
    draw_png(path, (380 * cols as u32, 360 * rows as u32), |root| {
        root.fill(&WHITE).map_err(e)?;
        for (panel, (m, (name, results))) in root.split_evenly((rows, cols)).iter().zip(&shown) {
            // Confidences are 0-1; a peer's may exceed it, so the axis grows with them.
            let top = results.iter().map(|r| r.confidence).fold(0.0f64, f64::max);
            let mut chart = ChartBuilder::on(panel)
                .caption(name.as_str(), (FONT, 20))
                .margin(10)
                .x_label_area_size(38)
                .y_label_area_size(45)
                .build_cartesian_2d(0f64..top.max(1.0), 0f64..180f64)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("confidence")
                .y_desc("rotation error (°)")
                .y_labels(7)
                .x_label_formatter(&|v| format!("{v:.1}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style((FONT, 13))
                .draw()
                .map_err(e)?;
            let c = colour(*m);
            chart
                .draw_series(
                    results.iter().map(|r| {
                        Circle::new((r.confidence, r.rot_err_deg), 3, c.mix(0.6).filled())
                    }),
                )
                .map_err(e)?;
        }
        Ok(())
    })?;
    Ok(true)
}

/// The bins of a reliability figure: predicted probability in tenths.
const RELIABILITY_BINS: usize = 10;

/// A tenth of predicted probability: the mean prediction in it, the share of right answers
/// and how many there were.
type ReliabilityBin = (f64, f64, usize);

/// Per tenth of predicted probability, the mean prediction, the observed share of right
/// answers (rotation error under 10°) and the count; empty bins left out.
pub(crate) fn reliability_bins(results: &[PairResult]) -> Vec<ReliabilityBin> {
    let mut bins = vec![(0.0, 0usize, 0usize); RELIABILITY_BINS];
    for r in results {
        let Some(p) = r.probability.filter(|p| p.is_finite()) else {
            continue;
        };
        let k = ((p * RELIABILITY_BINS as f64) as usize).min(RELIABILITY_BINS - 1);
        bins[k].0 += p;
        bins[k].1 += (r.rot_err_deg < crate::pipeline::calibrate::SUCCESS_DEG) as usize;
        bins[k].2 += 1;
    }
    bins.into_iter()
        .filter(|b| b.2 > 0)
        .map(|(sum, right, n)| (sum / n as f64, right as f64 / n as f64, n))
        .collect()
}

/// Predicted probability against the observed share of right answers, a curve per method
/// with probabilities, each point labelled with its count: a calibrated method lies on the
/// diagonal.
pub(crate) fn reliability(path: &Path, methods: &[(String, Vec<PairResult>)]) -> Result<bool> {
    let shown: Vec<(usize, &str, Vec<ReliabilityBin>)> = methods
        .iter()
        .enumerate()
        .map(|(k, (name, r))| (k, name.as_str(), reliability_bins(r)))
        .filter(|(_, _, bins)| !bins.is_empty())
        .collect();
    if shown.is_empty() {
        return Ok(false);
    }
    draw_png(path, (620, 560), |root| {
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(root)
            .caption(
                "probability of an error under 10° against how often it was",
                (FONT, 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..1f64, 0f64..1.08f64)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("predicted probability (mean of each tenth)")
            .y_desc("share under 10°")
            .label_style((FONT, 13))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(
                [(0.0, 0.0), (1.0, 1.0)],
                ShapeStyle::from(&RGBColor(160, 160, 160)).stroke_width(1),
            ))
            .map_err(e)?;
        for (k, name, bins) in &shown {
            let c = colour(*k);
            let total: usize = bins.iter().map(|b| b.2).sum();
            chart
                .draw_series(LineSeries::new(
                    bins.iter().map(|b| (b.0, b.1)),
                    ShapeStyle::from(&c).stroke_width(2),
                ))
                .map_err(e)?
                .label(format!("{name} ({total} pairs)"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
            chart
                .draw_series(bins.iter().map(|b| {
                    EmptyElement::at((b.0, b.1))
                        + Circle::new((0, 0), 4, c.filled())
                        + Text::new(
                            format!("{}", b.2),
                            (6, -14),
                            (FONT, 12).into_font().color(&c),
                        )
                }))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        Ok(())
    })?;
    Ok(true)
}

/// One bin of `eval completion --json`'s `per_angle`.
#[derive(Deserialize)]
pub(crate) struct AngleBin {
    pub degrees_from_observed: [f64; 2],
    pub model_depth_l1: f64,
    pub nearest_column_depth_l1: f64,
    pub model_normal_deg: f64,
    pub nearest_column_normal_deg: f64,
}

/// Fig. 6: unobserved depth L1 and normal error against the angle from the observed face, the
/// model's and the nearest-column baseline's, one pair of curves per completion file.
pub(crate) fn completion_by_angle(path: &Path, files: &[(String, Vec<AngleBin>)]) -> Result<()> {
    draw_png(path, (1100, 450), |root| {
        root.fill(&WHITE).map_err(e)?;
        let panels = root.split_evenly((1, 2));
        type Get = fn(&AngleBin) -> f64;
        let plots: [(&str, Get, Get); 2] = [
            (
                "unobserved depth L1 (m)",
                |b| b.model_depth_l1,
                |b| b.nearest_column_depth_l1,
            ),
            (
                "normal error (°)",
                |b| b.model_normal_deg,
                |b| b.nearest_column_normal_deg,
            ),
        ];
        for (panel, (what, model, baseline)) in panels.iter().zip(plots) {
            let x_max = files
                .iter()
                .flat_map(|(_, b)| b.iter().map(|b| b.degrees_from_observed[1]))
                .fold(15.0f64, f64::max);
            let y_max = files
                .iter()
                .flat_map(|(_, b)| b.iter().flat_map(|b| [model(b), baseline(b)]))
                .filter(|v| v.is_finite())
                .fold(1e-3f64, f64::max);
            let mut chart = ChartBuilder::on(panel)
                .caption(what, (FONT, 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(55)
                // Headroom above the curves for the legend.
                .build_cartesian_2d(0f64..x_max, 0f64..y_max * 1.5)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("degrees from the observed face")
                .x_labels(10)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| {
                    if y_max < 5.0 {
                        format!("{v:.1}")
                    } else {
                        format!("{v:.0}")
                    }
                })
                .label_style((FONT, 13))
                .draw()
                .map_err(e)?;
            // Runs on the same views share their baseline: each distinct one is drawn once.
            let mut baselines: Vec<Vec<f64>> = Vec::new();
            for (k, (name, bins)) in files.iter().enumerate() {
                let c = colour(k);
                let centre =
                    |b: &AngleBin| 0.5 * (b.degrees_from_observed[0] + b.degrees_from_observed[1]);
                let line = |f: Get| -> Vec<(f64, f64)> {
                    bins.iter()
                        .filter(|b| f(b).is_finite())
                        .map(|b| (centre(b), f(b)))
                        .collect()
                };
                chart
                    .draw_series(LineSeries::new(line(model), c.stroke_width(2)))
                    .map_err(e)?
                    .label(format!("{name}: model"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                let values: Vec<f64> = bins.iter().map(baseline).collect();
                if baselines.iter().any(|d| {
                    d.len() == values.len()
                        && d.iter().zip(&values).all(|(a, b)| (a - b).abs() < 1e-9)
                }) {
                    continue;
                }
                baselines.push(values);
                chart
                    .draw_series(DashedLineSeries::new(
                        line(baseline),
                        6,
                        4,
                        c.stroke_width(1),
                    ))
                    .map_err(e)?
                    .label(format!("{name}: nearest column"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font((FONT, 12))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(e)?;
        }
        Ok(())
    })
}

/// What one input of `eval plot` holds.
pub(crate) enum PlotInput {
    /// Per-pair results (JSON Lines), grouped by method.
    Results(Vec<(String, Vec<PairResult>)>),
    /// `eval completion --json`'s bins.
    Completion(Vec<AngleBin>),
}

/// Reads an input of `eval plot`: a completion file (with `per_angle`) or a results file.
/// A rows file is refused: it has no per-pair errors to draw.
pub(crate) fn read_input(path: &Path) -> Result<PlotInput> {
    let text = crate::files::read_text_limited(path, crate::limits::MAX_LIST_BYTES)?;
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(text.trim_start()) {
        if v.get("per_angle").is_some() {
            #[derive(Deserialize)]
            struct File {
                per_angle: Vec<AngleBin>,
            }
            let f: File = crate::files::parse_json(&text).map_err(|e| Error::bad_file(path, e))?;
            if f.per_angle.is_empty() {
                return Err(Error::bad_file(path, "per_angle is empty"));
            }
            return Ok(PlotInput::Completion(f.per_angle));
        }
        if v.get("rows").is_some() {
            return Err(Error::bad_file(
                path,
                "holds table rows, not per-pair errors: plot the results file it was made from (batch --out, eval align --results, peers.py --out)",
            ));
        }
    }
    let r = crate::pipeline::batch::parse_results(&text, path)?;
    if r.pairs.is_empty() {
        return Err(Error::bad_file(
            path,
            "no result carries ground truth (rot_err, trans_err)",
        ));
    }
    Ok(PlotInput::Results(super::by_method(
        r.pairs,
        &super::table::method_of_file(path),
    )))
}

/// `eval plot`: reads every input and writes the figures they allow into `out`; returns the
/// files written.
pub fn plot(inputs: &[PathBuf], out: &Path) -> Result<Vec<PathBuf>> {
    let mut methods: Vec<(String, Vec<PairResult>)> = Vec::new();
    let mut completions = Vec::new();
    for p in inputs {
        match read_input(p)? {
            PlotInput::Results(by) => {
                for (m, r) in by {
                    // A method given twice (identity in several runs) is drawn once.
                    if !methods.iter().any(|(n, _)| *n == m) {
                        methods.push((m, r));
                    }
                }
            }
            PlotInput::Completion(bins) => {
                let name = super::table::method_of_file(p);
                completions.push((name, bins));
            }
        }
    }
    crate::files::create_out_dir(out)?;
    let mut written = Vec::new();
    if !methods.is_empty() {
        let f = out.join("rotation-error.png");
        rotation_curves(&f, &methods)?;
        written.push(f);
        let f = out.join("confidence.png");
        if confidence_scatter(&f, &methods)? {
            written.push(f);
        }
        let f = out.join("reliability.png");
        if reliability(&f, &methods)? {
            written.push(f);
        }
    }
    if !completions.is_empty() {
        let f = out.join("completion-by-angle.png");
        completion_by_angle(&f, &completions)?;
        written.push(f);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reliability_bins_count_each_tenth() {
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        let results: Vec<PairResult> = (0..500)
            .map(|_| {
                let p = rng.range(0.0, 1.0);
                PairResult {
                    bucket: None,
                    rot_err_deg: if rng.range(0.0, 1.0) < p { 2.0 } else { 50.0 },
                    trans_err_m: 0.0,
                    seconds: 0.0,
                    confidence: 0.0,
                    probability: (rng.below(10) > 0).then_some(p),
                    top_rot_err: None,
                    pool_rot_err: None,
                }
            })
            .collect();
        let bins = reliability_bins(&results);
        let with: Vec<&PairResult> = results.iter().filter(|r| r.probability.is_some()).collect();
        assert_eq!(
            bins.iter().map(|b| b.2).sum::<usize>(),
            with.len(),
            "seed {seed}"
        );
        for (mean, share, n) in &bins {
            let k = (mean * 10.0) as usize;
            let inside: Vec<&&PairResult> = with
                .iter()
                .filter(|r| ((r.probability.unwrap() * 10.0) as usize).min(9) == k)
                .collect();
            assert_eq!(inside.len(), *n, "seed {seed}");
            let right = inside.iter().filter(|r| r.rot_err_deg < 10.0).count();
            assert!(
                (share - right as f64 / *n as f64).abs() < 1e-12,
                "seed {seed}"
            );
        }
        // Drawn from their own chances, the shares follow the predictions.
        let far = bins
            .iter()
            .filter(|b| b.2 >= 30 && (b.0 - b.1).abs() > 0.3)
            .count();
        assert_eq!(far, 0, "seed {seed}: {bins:?}");
        let none: Vec<PairResult> = results
            .iter()
            .cloned()
            .map(|mut r| {
                r.probability = None;
                r
            })
            .collect();
        assert!(reliability_bins(&none).is_empty());
    }
}
