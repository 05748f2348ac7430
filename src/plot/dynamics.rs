//! `dynamics.png`: CMT's (and ACM's) commanded rate and acceleration as ellipsoid norms against 1.

use ipc_types::Controller;
use plotters::prelude::*;

use super::chart::{
    envelope, legend_fit, series_runs, shade_intervals, Mark, ENVELOPE, LEGEND_W, WIDE_W,
};
use super::data::Run;
use super::style::{bold, fmt_num, font, tick, ACM_LINE, CMT_LINE, SHADE};
use super::{DynResult, Picture};

pub(super) fn dynamics(run: &Run) -> DynResult<Picture> {
    let dur = run.duration();
    let rr = run.tel.col("rate_ratio");
    let ar = run.tel.col("accel_ratio");
    // ACM's ratios under the scenario's limits and the row's controller
    let (acm_r, acm_a): (Vec<f64>, Vec<f64>) = match &run.scenario {
        Some(sc) => {
            let ctrl = run.tel.text("controller");
            let w = run.tel.vec3("acm_w");
            let a = run.tel.vec3("acm_a");
            (0..run.tel.rows)
                .map(|i| {
                    let c = match ctrl.get(i).map(String::as_str) {
                        Some("RWA") => Controller::Rwa,
                        _ => Controller::Rcs,
                    };
                    match (w[i], a[i]) {
                        (Some(w), Some(a)) => crate::record::ratios(&sc.limits, c, &w, &a),
                        _ => (f64::NAN, f64::NAN),
                    }
                })
                .unzip()
        }
        None => (Vec::new(), Vec::new()),
    };
    let (w, h) = (WIDE_W, 1000);
    let file = "dynamics.png".to_string();
    let title = format!(
        "{}: commanded rate and acceleration, ellipsoid norm (1 = on the surface)",
        run.name
    );
    let path = run.dir.join(&file);
    let clip = 2.0;
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(50);
        top.draw_text(&title, &bold(24), (20, 14))?;
        let panels = rest.split_evenly((2, 1));
        for (k, (area, (cmt, acm, what))) in panels
            .iter()
            .zip([(rr, &acm_r, "rate"), (ar, &acm_a, "acceleration")])
            .enumerate()
        {
            let (plot, leg) = area.split_horizontally(w - LEGEND_W);
            let maxv = cmt
                .iter()
                .chain(acm.iter())
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
            let ymax = (maxv * 1.08).clamp(1.15, clip);
            let mut chart = ChartBuilder::on(&plot)
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(90)
                .build_cartesian_2d(0.0..dur, 0.0..ymax)?;
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .light_line_style(RGBColor(242, 242, 242))
                .x_desc("t (s)")
                .y_desc(format!("{what} ellipsoid norm (–)"))
                .label_style(font(16))
                .axis_desc_style(font(17))
                .draw()?;
            shade_intervals(&mut chart, run, 0.0, ymax)?;
            chart.draw_series(DashedLineSeries::new(
                vec![(0.0, 1.0), (dur, 1.0)],
                12,
                8,
                RGBColor(214, 39, 40).stroke_width(2),
            ))?;
            for seg in series_runs(&run.t, cmt, |y| y.min(ymax)) {
                chart.draw_series(LineSeries::new(
                    envelope(&seg, ENVELOPE),
                    CMT_LINE.stroke_width(3),
                ))?;
            }
            for seg in series_runs(&run.t, acm, |y| y.min(ymax)) {
                chart.draw_series(LineSeries::new(
                    envelope(&seg, ENVELOPE),
                    ACM_LINE.stroke_width(1),
                ))?;
            }
            let cmax = cmt
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
            let amax = acm
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
            let mut ent = vec![(
                Mark::Line(CMT_LINE, 3),
                format!("CMT {what}\n(max {})", fmt_num(cmax)),
            )];
            if !acm.is_empty() {
                ent.push((
                    Mark::Line(ACM_LINE, 1),
                    format!(
                        "ACM {what}, scenario limits\n(max {}{})",
                        fmt_num(amax),
                        if amax > ymax { ", clipped" } else { "" }
                    ),
                ));
            }
            ent.push((
                Mark::Dashed(RGBColor(214, 39, 40), 2),
                "ellipsoid surface (1.0)".into(),
            ));
            if k == 0 {
                ent.push((Mark::Band(SHADE), "avoidance engaged".into()));
            }
            legend_fit(&leg, 5, 30, &ent)?;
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
