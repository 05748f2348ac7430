//! `separation.png`: the angle between ACM's and CMT's attitude, with the mode timeline beneath.

use cmt_math::{attitude_angle, rot};
use plotters::prelude::*;
use plotters::style::text_anchor;

use super::chart::{
    draw_series, legend_sized, max_finite, shade_intervals, wide_picture, Area, Axis, Mark,
    TimeChart, LEGEND_SIZE, TIME_HEADER,
};
use super::data::{Run, MODES};
use super::style::{fmt_num, font, mode_color, tick, CMT_LINE, SHADE};
use super::{DynResult, Picture};

/// The colour of the ACM rows' bands.
const ACM_GREY: RGBColor = RGBColor(90, 90, 90);

pub(super) fn separation(run: &Run) -> DynResult<Picture> {
    let sep_deg: Vec<f64> = run
        .cmt_q
        .iter()
        .zip(&run.acm_q)
        .map(|(c, a)| match (c, a) {
            (Some(c), Some(a)) => attitude_angle(&rot(c), &rot(a)).to_degrees(),
            _ => f64::NAN,
        })
        .collect();
    let dur = run.duration();
    let title = format!(
        "{}: angle between ACM's and CMT's commanded attitude, and CMT's mode",
        run.name
    );
    wide_picture(run, ("separation.png", 860), title, TIME_HEADER, |rest| {
        let (upper, lower) = rest.split_vertically(560);
        angle_panel(&upper, run, &sep_deg, dur)?;
        let (tl, leg) = lower.split_vertically(190);
        timeline(&tl, run, dur)?;
        mode_legend(&leg, run)
    })
}

/// The angle over time, its peak annotated.
fn angle_panel(area: &Area, run: &Run, sep_deg: &[f64], dur: f64) -> DynResult<()> {
    let ymax = max_finite(sep_deg);
    let ymax = if ymax > 0.0 { ymax * 1.1 } else { 1.0 };
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .margin_right(45)
        .x_label_area_size(40)
        .y_label_area_size(150)
        .build_cartesian_2d(0.0..dur, 0.0..ymax)?;
    chart
        .configure_mesh()
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .light_line_style(RGBColor(242, 242, 242))
        .x_desc("t (s)")
        .y_desc("ACM–CMT attitude angle (deg)")
        .label_style(font(16))
        .axis_desc_style(font(18))
        .draw()?;
    shade_intervals(&mut chart, run, 0.0, ymax)?;
    draw_series(
        &mut chart,
        run,
        (sep_deg, &|y| y),
        CMT_LINE.stroke_width(3),
        false,
    )?;
    let peak = sep_deg
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1));
    if let Some((i, m)) = peak.filter(|(_, m)| **m > 0.0) {
        chart.draw_series(std::iter::once(Text::new(
            format!("max {} deg at t = {} s", fmt_num(*m), fmt_num(run.t[i])),
            (run.t[i], *m),
            font(17).pos(text_anchor::Pos::new(
                text_anchor::HPos::Left,
                text_anchor::VPos::Bottom,
            )),
        )))?;
    }
    Ok(())
}

/// The legend of the modes and bands, in one row.
fn mode_legend(area: &Area, run: &Run) -> DynResult<()> {
    let mut ent: Vec<(Mark, String)> = MODES
        .iter()
        .filter(|m| **m != "GAP" || run.modes.iter().any(|x| x == *m))
        .map(|m| (Mark::Band(mode_color(m)), m.to_string()))
        .collect();
    ent.push((
        Mark::Band(ACM_GREY),
        "ACM rows: imminent (any type) / beyond limits".into(),
    ));
    ent.push((Mark::Band(SHADE), "avoidance engaged (shaded)".into()));
    let mut x = 100;
    for e in &ent {
        legend_sized(area, (x, 25), std::slice::from_ref(e), LEGEND_SIZE)?;
        let tw = area.estimate_text_size(&e.1, &font(LEGEND_SIZE.0))?.0 as i32;
        x += 52 + tw + 30;
    }
    Ok(())
}

/// Mode and ACM-illegal bands over time; rows from the bottom: ACM unrealizable, ACM imminent, CMT
/// mode.
fn timeline(area: &Area, run: &Run, dur: f64) -> DynResult<()> {
    let names = ["ACM unrealizable", "ACM imminent", "CMT mode"];
    let yaxis = Axis::fixed(0.0, 3.0, vec![0.5, 1.5, 2.5]);
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .margin_right(45)
        .x_label_area_size(40)
        .y_label_area_size(150)
        .build_cartesian_2d(0.0..dur, yaxis)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("t (s)")
        .x_label_formatter(&tick)
        .y_label_formatter(&|v: &f64| names[(*v as usize).min(2)].to_string())
        .label_style(font(15))
        .axis_desc_style(font(17))
        .draw()?;
    bands(&mut chart, run, 2.0, &|i| Some(mode_color(&run.modes[i])))?;
    let flagged = |col: &'static str| {
        let v = run.tel.col(col);
        move |i: usize| v.get(i).is_some_and(|v| *v > 0.0).then_some(ACM_GREY)
    };
    bands(&mut chart, run, 1.0, &flagged("imminent"))?;
    bands(&mut chart, run, 0.0, &flagged("dynamic_violation"))?;
    Ok(())
}

/// One band of the timeline at `row`: a box over each run of rows where `key` is the same colour
/// (none where it is `None`), each row 125 ms wide.
fn bands(
    chart: &mut TimeChart<Axis>,
    run: &Run,
    row: f64,
    key: &dyn Fn(usize) -> Option<RGBColor>,
) -> DynResult<()> {
    let dt = 0.125;
    let n = run.t.len();
    let mut i = 0;
    while i < n {
        let k = key(i);
        let mut j = i + 1;
        while j < n && key(j) == k {
            j += 1;
        }
        if let Some(c) = k {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(run.t[i], row + 0.12), (run.t[j - 1] + dt, row + 0.88)],
                c.filled(),
            )))?;
        }
        i = j;
    }
    Ok(())
}
