//! `separation.png`: the angle between ACM's and CMT's attitude, with the mode timeline beneath.

use cmt_math::{attitude_angle, rot};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor;

use super::chart::{envelope, legend, series_runs, shade_intervals, Axis, Mark, ENVELOPE, WIDE_W};
use super::data::{Run, MODES};
use super::style::{bold, fmt_num, font, mode_color, tick, CMT_LINE, SHADE};
use super::{DynResult, Picture};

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
    let ymax = sep_deg
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let ymax = if ymax > 0.0 { ymax * 1.1 } else { 1.0 };
    let (w, h) = (WIDE_W, 860);
    let file = "separation.png".to_string();
    let title = format!(
        "{}: angle between ACM's and CMT's commanded attitude, and CMT's mode",
        run.name
    );
    let path = run.dir.join(&file);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(50);
        top.draw_text(&title, &bold(24), (20, 14))?;
        let (upper, lower) = rest.split_vertically(560);
        let mut chart = ChartBuilder::on(&upper)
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
        for seg in series_runs(&run.t, &sep_deg, |y| y) {
            chart.draw_series(LineSeries::new(
                envelope(&seg, ENVELOPE),
                CMT_LINE.stroke_width(3),
            ))?;
        }
        // peak annotation
        if let Some((i, m)) = sep_deg
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
        {
            if *m > 0.0 {
                chart.draw_series(std::iter::once(Text::new(
                    format!("max {} deg at t = {} s", fmt_num(*m), fmt_num(run.t[i])),
                    (run.t[i], *m),
                    font(17).pos(text_anchor::Pos::new(
                        text_anchor::HPos::Left,
                        text_anchor::VPos::Bottom,
                    )),
                )))?;
            }
        }
        let (tl, leg) = lower.split_vertically(190);
        timeline(&tl, run, dur)?;
        let mut ent: Vec<(Mark, String)> = MODES
            .iter()
            .filter(|m| **m != "GAP" || run.modes.iter().any(|x| x == *m))
            .map(|m| (Mark::Band(mode_color(m)), m.to_string()))
            .collect();
        ent.push((
            Mark::Band(RGBColor(90, 90, 90)),
            "ACM rows: imminent (any type) / beyond limits".into(),
        ));
        ent.push((Mark::Band(SHADE), "avoidance engaged (shaded)".into()));
        // legend in one row
        let mut x = 100;
        for e in &ent {
            legend(&leg, x, 25, std::slice::from_ref(e))?;
            let tw = leg.estimate_text_size(&e.1, &font(17))?.0 as i32;
            x += 52 + tw + 30;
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

/// Mode and ACM-illegal bands over time.
fn timeline<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, run: &Run, dur: f64) -> DynResult<()>
where
    DB::ErrorType: 'static,
{
    // rows from the bottom: ACM unrealizable, ACM imminent, CMT mode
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
    let dt = 0.125;
    let n = run.t.len();
    // runs of rows where `key` is equal; draws `color(key)` when it is Some
    let mut bands = |row: f64, key: &dyn Fn(usize) -> Option<RGBColor>| -> DynResult<()> {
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
    };
    bands(2.0, &|i| Some(mode_color(&run.modes[i])))?;
    let imm = run.tel.col("imminent");
    let dynv = run.tel.col("dynamic_violation");
    let grey = RGBColor(90, 90, 90);
    bands(1.0, &|i| {
        imm.get(i).is_some_and(|v| *v > 0.0).then_some(grey)
    })?;
    bands(0.0, &|i| {
        dynv.get(i).is_some_and(|v| *v > 0.0).then_some(grey)
    })?;
    Ok(())
}
