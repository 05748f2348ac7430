//! `margins.png`: each constraint's separation − Θ over time, and the timed accumulators against T.

use plotters::prelude::*;

use super::chart::{
    envelope, legend_fit, series_runs, shade_intervals, Axis, Mark, ENVELOPE, LEGEND_W, WIDE_W,
};
use super::data::{ConsInfo, Run};
use super::sphere::margin_text;
use super::style::{bold, cone_color, fmt_num, font, tick, SHADE};
use super::{DynResult, Picture};

pub(super) fn margins(run: &Run) -> DynResult<Picture> {
    let dur = run.duration();
    let mut series = Vec::new();
    let (mut lo, mut hi) = (-1.0f64, 1.0f64);
    for c in &run.cons {
        let sep = run.tel.col(&format!("sep_{}", c.name));
        let m: Vec<f64> = sep.iter().map(|s| (s - c.half_angle) * 1e3).collect();
        for v in m.iter().filter(|v| v.is_finite()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        series.push((c, m));
    }
    let linthresh = 1.0;
    let pad = |v: f64| v * 1.6;
    let yaxis = Axis::symlog(pad(lo), pad(hi), linthresh);
    let timed: Vec<&ConsInfo> = run.cons.iter().filter(|c| c.max_time > 0.0).collect();
    let (w, h) = (WIDE_W, if timed.is_empty() { 760 } else { 1160 });
    let file = "margins.png".to_string();
    let title = format!(
        "{}: constraint margins (separation − Θ, CMT attitude) and timed accumulators",
        run.name
    );
    let path = run.dir.join(&file);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(50);
        top.draw_text(&title, &bold(24), (20, 14))?;
        let (upper, lower) = rest.split_vertically(700);
        let (plot_a, leg_a) = upper.split_horizontally(w - LEGEND_W);
        let mut chart = ChartBuilder::on(&plot_a)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(100)
            .build_cartesian_2d(0.0..dur, yaxis.clone())?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(242, 242, 242))
            .x_desc("t (s)")
            .y_desc("separation − Θ (mrad, symmetric log; linear within ±1)")
            .y_label_formatter(&|v: &f64| {
                if *v == 0.0 {
                    "0".into()
                } else {
                    fmt_num(*v)
                }
            })
            .label_style(font(16))
            .axis_desc_style(font(17))
            .draw()?;
        shade_intervals(&mut chart, run, yaxis.lo, yaxis.hi)?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (dur, 0.0)],
            RGBColor(214, 39, 40).stroke_width(2),
        )))?;
        let mut ent = Vec::new();
        for (c, m) in &series {
            let col = cone_color(run, &c.name);
            let wdt = if c.ctype == "AVOID" { 3 } else { 2 };
            for seg in series_runs(&run.t, m, |y| y) {
                let seg = envelope(&seg, ENVELOPE);
                if c.ctype == "AVOID" {
                    chart.draw_series(LineSeries::new(seg, col.stroke_width(wdt)))?;
                } else {
                    chart.draw_series(DashedLineSeries::new(seg, 10, 6, col.stroke_width(wdt)))?;
                }
            }
            let mark = if c.ctype == "AVOID" {
                Mark::Line(col, wdt)
            } else {
                Mark::Dashed(col, wdt)
            };
            ent.push((
                mark,
                format!("{}: {}\n{}", c.name, c.describe(), margin_text(run, c)),
            ));
        }
        ent.push((
            Mark::Line(RGBColor(214, 39, 40), 2),
            "cone edge (0)".to_string(),
        ));
        ent.push((Mark::Band(SHADE), "avoidance engaged".to_string()));
        legend_fit(&leg_a, 5, 30, &ent)?;
        if !timed.is_empty() {
            let (plot_b, leg_b) = lower.split_horizontally(w - LEGEND_W);
            let tmax = timed.iter().map(|c| c.max_time).fold(0.0, f64::max).max(
                timed
                    .iter()
                    .flat_map(|c| run.tel.col(&format!("tacc_{}", c.name)).iter().copied())
                    .filter(|v| v.is_finite())
                    .fold(0.0, f64::max),
            );
            let mut chart = ChartBuilder::on(&plot_b)
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(100)
                .build_cartesian_2d(0.0..dur, 0.0..tmax * 1.15)?;
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .light_line_style(RGBColor(242, 242, 242))
                .x_desc("t (s)")
                .y_desc("time inside, accumulator (s)")
                .label_style(font(16))
                .axis_desc_style(font(17))
                .draw()?;
            let mut ent = Vec::new();
            for c in &timed {
                let col = cone_color(run, &c.name);
                let acc = run.tel.col(&format!("tacc_{}", c.name));
                for seg in series_runs(&run.t, acc, |y| y) {
                    chart.draw_series(LineSeries::new(
                        envelope(&seg, ENVELOPE),
                        col.stroke_width(3),
                    ))?;
                }
                chart.draw_series(DashedLineSeries::new(
                    vec![(0.0, c.max_time), (dur, c.max_time)],
                    12,
                    8,
                    col.stroke_width(2),
                ))?;
                let peak = acc
                    .iter()
                    .copied()
                    .filter(|v| v.is_finite())
                    .fold(0.0, f64::max);
                ent.push((
                    Mark::Line(col, 3),
                    format!(
                        "t_acc {} (max {} s)\nlimit T = {} s",
                        c.name,
                        fmt_num(peak),
                        fmt_num(c.max_time)
                    ),
                ));
            }
            legend_fit(&leg_b, 5, 30, &ent)?;
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: w,
        height: h,
        title,
    })
}
