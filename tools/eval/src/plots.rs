//! The evaluation's PNG plots ([`write_plots`]), drawn with [`crate::plot`]:
//! the PCK curve, the error histogram and the error against each motion.

use crate::error::EvalError;
use crate::metrics::{self, Motion};
use crate::plot::{self, Chart, Series, Style, PALETTE};
use crate::report::Evaluation;
use std::path::{Path, PathBuf};

/// The per-pair median error, px (NaN for a pair without valid keypoints).
fn pair_median(e: &[f64]) -> f64 {
    let mut s = e.to_vec();
    s.sort_unstable_by(f64::total_cmp);
    metrics::quantile_sorted(&s, 0.5)
}

/// Write the plots into `dir`: `pck.png` (PCK@1…100, overall and per fold),
/// `error_hist.png` (errors in 1-px bins up to 100 px), and
/// `error_vs_{twist,tilt,zoom}.png` (per-pair median error against the
/// motion, with the per-bin median). Returns the files written.
pub fn write_plots(ev: &Evaluation, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    let (w, h) = (720, 480);
    let mut written = Vec::new();
    let mut save = |img: image::RgbImage, name: &str| -> Result<(), EvalError> {
        let p = dir.join(name);
        plot::write_png(&img, &p)?;
        written.push(p);
        Ok(())
    };
    // PCK curve.
    let curve = |c: &[f64]| c.iter().enumerate().map(|(i, &y)| ((i + 1) as f64, y)).collect::<Vec<_>>();
    let mut series = vec![Series {
        label: "ALL".into(),
        color: PALETTE[0],
        points: curve(&ev.report.pck_curve),
        style: Style::Line,
    }];
    if ev.report.folds.len() > 1 {
        for (i, f) in ev.report.folds.iter().enumerate() {
            let idx: Vec<usize> = (0..ev.scenes.len()).filter(|&s| ev.scenes[s].0 == Some(f.fold)).collect();
            let mut e: Vec<f64> = ev
                .pairs
                .iter()
                .filter(|p| idx.contains(&p.scene))
                .flat_map(|p| ev.errors_px[p.errors.clone()].to_vec())
                .collect();
            e.sort_unstable_by(f64::total_cmp);
            let c = metrics::pck_curve(&e, metrics::AUC_MAX_PX);
            series.push(Series {
                label: format!("FOLD {}", f.fold),
                color: PALETTE[1 + i % 7],
                points: curve(&c),
                style: Style::Line,
            });
        }
    }
    let auc = ev.report.overall.auc.map_or("-".into(), |a| format!("{a:.3}"));
    save(
        plot::render(
            &Chart {
                title: format!("PCK CURVE, AUC {auc}"),
                x_label: "THRESHOLD K PX".into(),
                y_label: "PCK@K".into(),
                x_range: (0.0, 100.0),
                y_range: (0.0, 1.0),
                series,
                legend_bottom: true,
            },
            w,
            h,
        ),
        "pck.png",
    )?;
    // Error histogram, 1-px bins.
    let n = ev.errors_px.len().max(1) as f64;
    let mut counts = [0usize; 100];
    let mut over = 0usize;
    for &e in &ev.errors_px {
        match e.floor() as usize {
            b if b < 100 => counts[b] += 1,
            _ => over += 1,
        }
    }
    let ymax = counts.iter().map(|&c| c as f64 / n).fold(0.0, f64::max).max(1e-3) * 1.1;
    save(
        plot::render(
            &Chart {
                title: format!("ERROR HISTOGRAM, {:.1}% AT 100 PX OR MORE", over as f64 / n * 100.0),
                x_label: "ERROR PX".into(),
                y_label: "FRACTION".into(),
                x_range: (0.0, 100.0),
                y_range: (0.0, ymax),
                series: vec![Series {
                    label: String::new(),
                    color: PALETTE[0],
                    points: counts.iter().enumerate().map(|(i, &c)| (i as f64 + 0.5, c as f64 / n)).collect(),
                    style: Style::Bars { width: 0.9 },
                }],
                legend_bottom: false,
            },
            w,
            h,
        ),
        "error_hist.png",
    )?;
    // Error against each motion.
    let medians: Vec<f64> = ev.pairs.iter().map(|p| pair_median(&ev.errors_px[p.errors.clone()])).collect();
    let mut finite_med: Vec<f64> = medians.iter().copied().filter(|x| x.is_finite()).collect();
    finite_med.sort_unstable_by(f64::total_cmp);
    let ytop = (metrics::quantile_sorted(&finite_med, 0.98) * 1.2).max(5.0);
    for (mi, m) in Motion::ALL.iter().enumerate() {
        let xs: Vec<f64> = ev.pairs.iter().map(|p| m.value(p.motion)).collect();
        let (lo, hi) = xs
            .iter()
            .filter(|x| x.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        let (lo, hi) = if lo.is_finite() && hi > lo { (lo, hi) } else { (lo.min(0.0), lo.max(0.0) + 1.0) };
        let pad = (hi - lo) * 0.05;
        let summary = &ev.report.motion[mi];
        let binned: Vec<(f64, f64)> = summary
            .bins
            .iter()
            .filter(|b| b.pairs > 0)
            .filter_map(|b| {
                let top = b.hi.min(hi);
                let bot = b.lo.max(lo);
                b.summary.median_px.map(|med| (f64::midpoint(bot, top), med))
            })
            .collect();
        save(
            plot::render(
                &Chart {
                    title: format!("MEDIAN ERROR PER PAIR VS {}", m.name().to_uppercase()),
                    x_label: m.label().into(),
                    y_label: "ERROR PX".into(),
                    x_range: (lo - pad, hi + pad),
                    y_range: (0.0, ytop),
                    series: vec![
                        Series {
                            label: "PAIR".into(),
                            color: PALETTE[5],
                            points: xs.iter().copied().zip(medians.iter().copied()).collect(),
                            style: Style::Points,
                        },
                        Series {
                            label: "BIN MEDIAN".into(),
                            color: PALETTE[1],
                            points: binned,
                            style: Style::LineMarkers,
                        },
                    ],
                    legend_bottom: false,
                },
                w,
                h,
            ),
            &format!("error_vs_{}.png", m.name()),
        )?;
    }
    Ok(written)
}
