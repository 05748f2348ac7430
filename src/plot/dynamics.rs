//! `dynamics.png`: CMT's (and ACM's) commanded rate and acceleration as ellipsoid norms against 1.

use ipc_types::Controller;
use plotters::prelude::*;

use super::chart::{
    draw_series, legend_fit, max_finite, shade_intervals, time_panel, wide_picture, Area, Mark,
    LEGEND_W, TIME_HEADER, WIDE_W,
};
use super::data::Run;
use super::style::{fmt_num, tick, ACM_LINE, CMT_LINE, RED, SHADE};
use super::{DynResult, Picture};

/// The highest norm drawn; ACM's commands far beyond their limits are clipped there.
const CLIP: f64 = 2.0;

pub(super) fn dynamics(run: &Run) -> DynResult<Picture> {
    let dur = run.duration();
    let rr = run.tel.col("rate_ratio");
    let ar = run.tel.col("accel_ratio");
    let (acm_r, acm_a) = acm_ratios(run);
    let title = format!(
        "{}: commanded rate and acceleration, ellipsoid norm (1 = on the surface)",
        run.name
    );
    wide_picture(run, ("dynamics.png", 1000), title, TIME_HEADER, |rest| {
        let panels = rest.split_evenly((2, 1));
        ratio_panel(&panels[0], run, dur, (rr, &acm_r, "rate"), true)?;
        ratio_panel(&panels[1], run, dur, (ar, &acm_a, "acceleration"), false)
    })
}

/// ACM's rate and acceleration norms under the scenario's limits and each row's controller (none
/// without the scenario).
fn acm_ratios(run: &Run) -> (Vec<f64>, Vec<f64>) {
    let Some(sc) = &run.scenario else {
        return (Vec::new(), Vec::new());
    };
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

/// One quantity's panel: CMT's norm thick, ACM's thin, the surface at 1 dashed; the legend beside
/// (`first` adds the shading's entry).
fn ratio_panel(
    area: &Area,
    run: &Run,
    dur: f64,
    (cmt, acm, what): (&[f64], &[f64], &str),
    first: bool,
) -> DynResult<()> {
    let (plot, leg) = area.split_horizontally(WIDE_W - LEGEND_W);
    let (cmax, amax) = (max_finite(cmt), max_finite(acm));
    let ymax = (cmax.max(amax) * 1.08).clamp(1.15, CLIP);
    let y_desc = format!("{what} ellipsoid norm (–)");
    let mut chart = time_panel(&plot, dur, (0.0..ymax, 90), &y_desc, &tick)?;
    shade_intervals(&mut chart, run, 0.0, ymax)?;
    chart.draw_series(DashedLineSeries::new(
        vec![(0.0, 1.0), (dur, 1.0)],
        12,
        8,
        RED.stroke_width(2),
    ))?;
    let clip = |y: f64| y.min(ymax);
    draw_series(
        &mut chart,
        run,
        (cmt, &clip),
        CMT_LINE.stroke_width(3),
        false,
    )?;
    draw_series(
        &mut chart,
        run,
        (acm, &clip),
        ACM_LINE.stroke_width(1),
        false,
    )?;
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
    ent.push((Mark::Dashed(RED, 2), "ellipsoid surface (1.0)".into()));
    if first {
        ent.push((Mark::Band(SHADE), "avoidance engaged".into()));
    }
    legend_fit(&leg, 5, 30, &ent)?;
    Ok(())
}
