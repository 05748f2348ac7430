//! `timing.png` (`cmt run` only): per task, histograms of wake-up latency, execution and response;
//! p50 and p99 by the crate's nearest-rank rule ([`crate::stats::percentile`]), as in summary.json.

use plotters::prelude::*;
use plotters::style::text_anchor;

use super::chart::{wide_picture, Area, Axis};
use super::data::{Csv, Run};
use super::style::{fmt_num, fmt_us, font, tick, CMT_LINE, RED};
use super::{DynResult, Picture};
use crate::stats::percentile;

/// The task order of the picture (the order of the process table).
const TASKS: [&str; 6] = ["detect", "avoid", "acm", "ivp", "plant", "recorder"];

/// The columns drawn, one histogram each, and their captions.
const METRICS: [(&str, &str); 3] = [
    ("wake_latency_us", "wake-up latency"),
    ("exec_us", "execution"),
    ("response_us", "response"),
];

/// Bins of a histogram, equal on the log axis.
const BINS: usize = 40;

pub(super) fn timing(run: &Run, tm: &Csv) -> DynResult<Picture> {
    let mut tasks: Vec<String> = Vec::new();
    for t in tm.text("task") {
        if !tasks.contains(t) {
            tasks.push(t.clone());
        }
    }
    tasks.sort_by_key(|t| TASKS.iter().position(|o| o == t).unwrap_or(TASKS.len()));
    let speed = run
        .summary
        .as_ref()
        .and_then(|s| s.get("speed"))
        .and_then(|v| v.as_f64())
        .unwrap_or(1.0);
    let period_us = 125_000.0 / speed;
    let h = 70 + 300 * tasks.len().max(1) as u32;
    let title = format!(
        "{}: task timing of the multi-process run (speed {}×, detection period {} µs)",
        run.name,
        fmt_num(speed),
        fmt_num(period_us)
    );
    wide_picture(run, ("timing.png", h), title, (60, 16), |rest| {
        let cells = rest.split_evenly((tasks.len().max(1), METRICS.len()));
        for (ti, task) in tasks.iter().enumerate() {
            // the avoidance task's deadline is its 2 s period, every other task's the 125 ms one
            let deadline = if task == "avoid" {
                16.0 * period_us
            } else {
                period_us
            };
            for (mi, metric) in METRICS.iter().enumerate() {
                let area = &cells[ti * METRICS.len() + mi];
                histogram_cell(area, tm, task, *metric, deadline)?;
            }
        }
        Ok(())
    })
}

/// A task's finite samples of `col` above zero, sorted, and how many were zero.
fn samples(tm: &Csv, task: &str, col: &str) -> (Vec<f64>, usize) {
    let mut v: Vec<f64> = tm
        .text("task")
        .iter()
        .zip(tm.col(col))
        .filter(|(t, x)| *t == task && x.is_finite())
        .map(|(_, x)| *x)
        .collect();
    let total = v.len();
    // zero times (cycles that did not run) have no place on a log axis: counted in the caption
    v.retain(|x| *x > 0.0);
    let zeros = total - v.len();
    v.sort_by(|a, b| a.total_cmp(b));
    (v, zeros)
}

/// Counts of samples in `BINS` bins equal on the log axis from `lo` to `hi`.
struct LogHistogram {
    /// ln of the ends.
    l0: f64,
    l1: f64,
    counts: Vec<usize>,
}

impl LogHistogram {
    fn new(v: &[f64], lo: f64, hi: f64) -> LogHistogram {
        let (l0, l1) = (lo.ln(), hi.ln());
        let mut counts = vec![0usize; BINS];
        for x in v {
            let k = (((x.ln() - l0) / (l1 - l0)) * BINS as f64).floor() as isize;
            counts[k.clamp(0, BINS as isize - 1) as usize] += 1;
        }
        LogHistogram { l0, l1, counts }
    }

    /// The lower edge of bin `k`.
    fn edge(&self, k: usize) -> f64 {
        (self.l0 + (self.l1 - self.l0) * k as f64 / BINS as f64).exp()
    }
}

/// One histogram: a task's samples of one metric on log axes, p50 and p99 marked, the deadline
/// too for the response time.
fn histogram_cell(
    area: &Area,
    tm: &Csv,
    task: &str,
    (col, label): (&str, &str),
    deadline: f64,
) -> DynResult<()> {
    let (v, zeros) = samples(tm, task, col);
    let cap = format!("{task} {label}");
    let (Some(p50), Some(p99)) = (percentile(&v, 50.0), percentile(&v, 99.0)) else {
        area.draw_text(&format!("{cap}: no samples"), &font(17), (40, 40))?;
        return Ok(());
    };
    let (mn, mx) = (v[0], v[v.len() - 1]);
    let show_deadline = col == "response_us";
    let hi_x = if show_deadline {
        mx.max(deadline * 1.2)
    } else {
        mx * 1.5
    };
    let lo_x = (mn / 1.5).max(0.01);
    let hist = LogHistogram::new(&v, lo_x, hi_x);
    let cmax = *hist.counts.iter().max().unwrap_or(&1) as f64;
    let zeros = if zeros > 0 {
        format!(" + {zeros} zero")
    } else {
        String::new()
    };
    let caption = format!(
        "{cap}: p50 {}, p99 {}, max {} µs (n {}{zeros})",
        fmt_us(p50),
        fmt_us(p99),
        fmt_us(mx),
        v.len(),
    );
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .margin_right(20)
        .caption(caption, font(15))
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            Axis::log(lo_x, hi_x),
            Axis::log(0.7, (cmax * 2.0).max(10.0)),
        )?;
    chart
        .configure_mesh()
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .light_line_style(RGBColor(242, 242, 242))
        .x_desc("µs (log)")
        .y_desc("cycles (log)")
        .label_style(font(13))
        .axis_desc_style(font(14))
        .draw()?;
    chart.draw_series(
        hist.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(k, c)| {
                let (a, b) = (hist.edge(k), hist.edge(k + 1));
                Rectangle::new([(a, 0.7), (b, *c as f64)], CMT_LINE.filled())
            }),
    )?;
    let deadline = show_deadline.then_some(deadline);
    draw_marks(&mut chart, (p50, p99), deadline, cmax)
}

/// Lines at p50 and p99, and at the deadline when given, over a histogram whose highest bin is
/// `cmax`.
fn draw_marks(
    chart: &mut ChartContext<BitMapBackend, Cartesian2d<Axis, Axis>>,
    (p50, p99): (f64, f64),
    deadline: Option<f64>,
    cmax: f64,
) -> DynResult<()> {
    for (x, c, name) in [
        (p50, RGBColor(30, 160, 50), "p50"),
        (p99, RGBColor(255, 140, 0), "p99"),
    ] {
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(x, 0.7), (x, cmax * 2.0)],
            c.stroke_width(2),
        )))?;
        chart.draw_series(std::iter::once(Text::new(
            name,
            (x, cmax * 1.6),
            font(13).color(&c),
        )))?;
    }
    if let Some(deadline) = deadline {
        chart.draw_series(DashedLineSeries::new(
            vec![(deadline, 0.7), (deadline, cmax * 2.0)],
            8,
            5,
            RED.stroke_width(2),
        ))?;
        chart.draw_series(std::iter::once(Text::new(
            "deadline",
            (deadline, cmax * 1.2),
            font(13).color(&RED).pos(text_anchor::Pos::new(
                text_anchor::HPos::Right,
                text_anchor::VPos::Top,
            )),
        )))?;
    }
    Ok(())
}
