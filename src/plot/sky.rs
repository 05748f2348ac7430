//! `sky_<body>.png`: the protected body vector's inertial path on the celestial sphere, with its cones.

use cmt_ivp::Ivp;
use cmt_math::{angle_between, rot, Vec3};
use plotters::prelude::*;
use plotters::style::text_anchor;

use super::chart::{in_view, legend_fit, polyline, runs, Mark};
use super::data::{ConsInfo, Run};
use super::sphere::*;
use super::style::{bold, cone_color, fmt_num, font, tick};
use super::{file_stem, DynResult, Picture};

pub(super) fn sky(run: &Run, ivp: &Ivp, body: &str) -> DynResult<Picture> {
    let b = run.body_dir(body).ok_or("unknown body vector")?;
    let cons: Vec<&ConsInfo> = run
        .cons
        .iter()
        .filter(|c| c.body.as_deref() == Some(body) && c.half_angle.is_finite())
        .filter(|c| {
            c.celestial
                .as_deref()
                .is_some_and(|n| ivp.inertial_at(n, 0.0).is_ok())
        })
        .collect();
    let t0 = run.t.first().copied().unwrap_or(0.0);
    let t1 = run.t.last().copied().unwrap_or(0.0);
    let cdir = |c: &ConsInfo, t: f64| -> Vec3 {
        ivp.inertial_at(c.celestial.as_deref().unwrap_or(""), t)
            .map(|x| x.0)
            .unwrap_or_else(|_| Vec3::z())
    };
    // centre: mean of the path and the celestial vectors
    let step = (run.t.len() / 500).max(1);
    let path_mean = mean_dir(
        run.cmt_q
            .iter()
            .chain(&run.acm_q)
            .step_by(step)
            .flatten()
            .map(|q| rot(q).transform_vector(&b)),
    );
    let cel_mean = mean_dir(cons.iter().map(|c| cdir(c, t0)));
    let n = match (path_mean, cel_mean) {
        (Some(p), Some(c)) => mean_dir([p, c].into_iter()).unwrap_or(c),
        (Some(p), None) => p,
        (None, Some(c)) => c,
        (None, None) => Vec3::z(),
    };
    let proj = Proj::new(n, &[Vec3::z(), Vec3::y(), Vec3::x()]);
    let up_name = ["+Z", "+Y", "+X"]
        .iter()
        .zip([Vec3::z(), Vec3::y(), Vec3::x()])
        .find(|(_, u)| (u - proj.n * proj.n.dot(u)).norm() > 0.3)
        .map_or("?", |(s, _)| *s);
    let ps = project_paths(run, &proj, &|q, _| Some(rot(q).transform_vector(&b)));
    // cones: at start, and for moving celestial vectors also at CMT's closest approach and the end
    struct ConeDraw {
        name: String,
        color: RGBColor,
        /// (projected edge, drawn strong, label)
        circles: Vec<(Projected, bool, String)>,
        centre: Option<(f64, f64)>,
        track: Vec<Option<(f64, f64)>>,
        /// where the inside is shaded: the start, or a moving vector's closest approach
        fill_at: Vec3,
    }
    let mut cones = Vec::new();
    for c in &cons {
        let color = cone_color(run, &c.name);
        let c0 = cdir(c, t0);
        let c1 = cdir(c, t1);
        let moving = angle_between(&c0, &c1) > 1e-6;
        let circle = |cc: &Vec3| -> Vec<Option<(f64, f64)>> {
            cone_circle(cc, c.half_angle, 720)
                .iter()
                .map(|p| proj.xy(p))
                .collect()
        };
        let mut circles = vec![(circle(&c0), true, String::new())];
        let mut track = Vec::new();
        let mut fill_at = c0;
        if moving {
            let sep = run.tel.col(&format!("sep_{}", c.name));
            let imin = sep
                .iter()
                .enumerate()
                .filter(|(_, s)| s.is_finite())
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| i);
            circles[0].2 = format!("t = {} s", fmt_num(t0));
            if let Some(i) = imin {
                let tm = run.t[i];
                fill_at = cdir(c, tm);
                circles.push((circle(&cdir(c, tm)), true, format!("t = {} s", fmt_num(tm))));
            }
            circles.push((circle(&c1), false, format!("t = {} s", fmt_num(t1))));
            let nt = 400;
            track = (0..=nt)
                .map(|k| proj.xy(&cdir(c, t0 + (t1 - t0) * k as f64 / nt as f64)))
                .collect();
        }
        cones.push(ConeDraw {
            name: c.name.clone(),
            color,
            circles,
            centre: proj.xy(&c0),
            track,
            fill_at,
        });
    }
    // view
    let plot_w = SKY_CHART - 2 * SKY_MARGIN - SKY_YLAB;
    let plot_h = SKY_CHART - 2 * SKY_MARGIN - SKY_XLAB;
    let mut pts: Vec<(f64, f64)> = ps.cmt.iter().chain(&ps.acm).flatten().copied().collect();
    for (cd, c) in cones.iter().zip(&cons) {
        pts.extend(cd.centre);
        if c.half_angle <= 50f64.to_radians() {
            pts.extend(cd.circles[0].0.iter().flatten());
        }
    }
    let (xr, yr) = square_view(&pts, plot_w, plot_h, 0.08);
    let jump = (xr.end - xr.start).max(yr.end - yr.start) * 0.5;

    let file = format!("sky_{}.png", file_stem(body));
    let path = run.dir.join(&file);
    let title = format!(
        "{}: body vector {} on the celestial sphere (inertial)",
        run.name, body
    );
    {
        let root = BitMapBackend::new(&path, (SKY_W, SKY_H)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(SKY_TITLE);
        top.draw_text(&title, &bold(26), (20, 16))?;
        let (left, right) = rest.split_horizontally(SKY_CHART);
        let mut chart = ChartBuilder::on(&left)
            .margin(SKY_MARGIN)
            .x_label_area_size(SKY_XLAB)
            .y_label_area_size(SKY_YLAB)
            .build_cartesian_2d(xr.clone(), yr.clone())?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_desc("ξ (deg from centre, azimuthal equidistant)")
            .y_desc(format!("η (deg), up = inertial {up_name}"))
            .label_style(font(16))
            .axis_desc_style(font(18))
            .draw()?;
        for (cd, c) in cones.iter().zip(&cons) {
            fill_cone(&mut chart, &proj, &cd.fill_at, c.half_angle, cd.color)?;
        }
        for cd in &cones {
            if !cd.track.is_empty() {
                for seg in runs(&cd.track, jump) {
                    polyline(&mut chart, &seg, cd.color.stroke_width(1), Some((3, 4)))?;
                }
            }
            for (k, (circ, strong, label)) in cd.circles.iter().enumerate() {
                let style = if *strong {
                    cd.color.stroke_width(3)
                } else {
                    cd.color.mix(0.5).stroke_width(2)
                };
                for seg in runs(circ, jump) {
                    polyline(&mut chart, &seg, style, Some((14, 8)))?;
                }
                if !label.is_empty() {
                    // label at the circle's top-most visible point
                    if let Some(p) = circ
                        .iter()
                        .flatten()
                        .filter(|p| in_view(**p, &xr, &yr))
                        .max_by(|a, b| a.1.total_cmp(&b.1))
                    {
                        chart.draw_series(std::iter::once(Text::new(
                            format!("{} {label}", cd.name),
                            *p,
                            font(15).color(&cd.color).pos(text_anchor::Pos::new(
                                text_anchor::HPos::Center,
                                text_anchor::VPos::Bottom,
                            )),
                        )))?;
                    }
                }
                let _ = k;
            }
            if let Some(p) = cd.centre {
                if in_view(p, &xr, &yr) {
                    chart.draw_series(std::iter::once(
                        EmptyElement::at(p)
                            + Cross::new((0, 0), 7, cd.color.stroke_width(2))
                            + Text::new(cd.name.clone(), (10, 4), bold(20).color(&cd.color)),
                    ))?;
                }
            }
        }
        draw_paths(&mut chart, run, &ps, jump)?;

        // side panel
        let mut ent = path_legend();
        for (cd, c) in cones.iter().zip(&cons) {
            ent.push((
                Mark::Dashed(cd.color, 3),
                format!(
                    "cone {}: {} about {}\n{}\n{}",
                    c.name,
                    c.celestial.as_deref().unwrap_or("?"),
                    c.body.as_deref().unwrap_or("?"),
                    c.describe(),
                    margin_text(run, c)
                ),
            ));
            if !cd.track.is_empty() {
                ent.push((
                    Mark::Dashed(cd.color, 1),
                    format!(
                        "{} moves: centre track,\ncones at start / closest / end",
                        c.celestial.as_deref().unwrap_or("?")
                    ),
                ));
            }
        }
        let y = legend_fit(&right, 10, 40, &ent)?;
        let note = format!(
            "centre [{:.3}, {:.3}, {:.3}]\n(mean of the path and the\ncelestial vectors)",
            proj.n.x, proj.n.y, proj.n.z
        );
        let mut yy = y + 10;
        for line in note.lines() {
            right.draw_text(line, &font(15), (10, yy))?;
            yy += 20;
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: SKY_W,
        height: SKY_H,
        title,
    })
}
