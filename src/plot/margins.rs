//! `margins.png`: each constraint's separation − Θ over time, and the timed accumulators against T.

use plotters::prelude::*;

use super::chart::{
    draw_series, legend_fit, max_finite, shade_intervals, time_panel, wide_picture, Area, Axis,
    Mark, LEGEND_W, TIME_HEADER, WIDE_W,
};
use super::data::{ConsInfo, Run};
use super::style::{cone_color, fmt_num, tick, RED, SHADE};
use super::{DynResult, Picture};

pub(super) fn margins(run: &Run) -> DynResult<Picture> {
    let dur = run.duration();
    let timed: Vec<&ConsInfo> = run.cons.iter().filter(|c| c.max_time > 0.0).collect();
    let h = if timed.is_empty() { 760 } else { 1160 };
    let title = format!(
        "{}: constraint margins (separation − Θ, CMT attitude) and timed accumulators",
        run.name
    );
    wide_picture(run, ("margins.png", h), title, TIME_HEADER, |rest| {
        let (upper, lower) = rest.split_vertically(700);
        margin_panel(&upper, run, dur)?;
        if !timed.is_empty() {
            accumulator_panel(&lower, run, &timed, dur)?;
        }
        Ok(())
    })
}

/// Every constraint's margin (mrad) on a symmetric-log axis, the cone edge at 0, and the legend.
fn margin_panel(area: &Area, run: &Run, dur: f64) -> DynResult<()> {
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
    let (plot, leg) = area.split_horizontally(WIDE_W - LEGEND_W);
    let label = |v: &f64| {
        if *v == 0.0 {
            "0".into()
        } else {
            fmt_num(*v)
        }
    };
    let mut chart = time_panel(
        &plot,
        dur,
        (yaxis.clone(), 100),
        "separation − Θ (mrad, symmetric log; linear within ±1)",
        &label,
    )?;
    shade_intervals(&mut chart, run, yaxis.lo, yaxis.hi)?;
    chart.draw_series(std::iter::once(PathElement::new(
        vec![(0.0, 0.0), (dur, 0.0)],
        RED.stroke_width(2),
    )))?;
    let mut ent = Vec::new();
    for (c, m) in &series {
        let col = cone_color(run, &c.name);
        // AVOID constraints solid and thicker, DETECT and OFF ones dashed
        let avoid = c.ctype == "AVOID";
        let wdt = if avoid { 3 } else { 2 };
        draw_series(&mut chart, run, (m, &|y| y), col.stroke_width(wdt), !avoid)?;
        let mark = if avoid {
            Mark::Line(col, wdt)
        } else {
            Mark::Dashed(col, wdt)
        };
        ent.push((
            mark,
            format!("{}: {}\n{}", c.name, c.describe(), run.margin_text(c)),
        ));
    }
    ent.push((Mark::Line(RED, 2), "cone edge (0)".to_string()));
    ent.push((Mark::Band(SHADE), "avoidance engaged".to_string()));
    legend_fit(&leg, 5, 30, &ent)?;
    Ok(())
}

/// The timed constraints' accumulators against their limits T.
fn accumulator_panel(area: &Area, run: &Run, timed: &[&ConsInfo], dur: f64) -> DynResult<()> {
    let (plot, leg) = area.split_horizontally(WIDE_W - LEGEND_W);
    let acc_max = timed
        .iter()
        .map(|c| max_finite(run.tel.col(&format!("tacc_{}", c.name))))
        .fold(0.0, f64::max);
    let tmax = timed
        .iter()
        .map(|c| c.max_time)
        .fold(0.0, f64::max)
        .max(acc_max);
    let mut chart = time_panel(
        &plot,
        dur,
        (0.0..tmax * 1.15, 100),
        "time inside, accumulator (s)",
        &tick,
    )?;
    let mut ent = Vec::new();
    for c in timed {
        let col = cone_color(run, &c.name);
        let acc = run.tel.col(&format!("tacc_{}", c.name));
        draw_series(&mut chart, run, (acc, &|y| y), col.stroke_width(3), false)?;
        chart.draw_series(DashedLineSeries::new(
            vec![(0.0, c.max_time), (dur, c.max_time)],
            12,
            8,
            col.stroke_width(2),
        ))?;
        ent.push((
            Mark::Line(col, 3),
            format!(
                "t_acc {} (max {} s)\nlimit T = {} s",
                c.name,
                fmt_num(max_finite(acc)),
                fmt_num(c.max_time)
            ),
        ));
    }
    legend_fit(&leg, 5, 30, &ent)?;
    Ok(())
}
