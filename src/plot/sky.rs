//! `sky_<body>.png`: the protected body vector's inertial path on the celestial sphere, with its cones.

use cmt_ivp::Ivp;
use cmt_math::{angle_between, rot, Vec3};
use plotters::prelude::*;
use plotters::style::text_anchor;

use super::chart::{legend_fit, polyline, runs, Area, Mark};
use super::data::{ConsInfo, Run};
use super::sphere::{
    dashed_curve, fill_cone, mean_dir, path_legend, project_paths, sphere_picture, Axes, PathSet,
    Proj, Projected, SphereChart, View,
};
use super::style::{bold, cone_color, fmt_num, font};
use super::{file_stem, DynResult, Picture};

pub(super) fn sky(run: &Run, ivp: &Ivp, body: &str) -> DynResult<Picture> {
    let b = run.body_dir(body).ok_or("unknown body vector")?;
    let sky = Sky {
        run,
        ivp,
        t0: run.t.first().copied().unwrap_or(0.0),
        t1: run.t.last().copied().unwrap_or(0.0),
    };
    let cons = sky.constraints(body);
    let proj = Proj::about(sky.centre(&b, &cons));
    let ps = project_paths(run, &proj, &|q, _| Some(rot(q).transform_vector(&b)));
    let cones: Vec<Cone> = cons.iter().map(|c| sky.cone(c, &proj)).collect();
    let view = View::around(&view_points(&ps, &cones));
    let axes = Axes {
        x: "ξ (deg from centre, azimuthal equidistant)".into(),
        y: format!("η (deg), up = inertial {}", proj.up_name()),
    };
    let title = format!(
        "{}: body vector {} on the celestial sphere (inertial)",
        run.name, body
    );
    sphere_picture(
        run,
        format!("sky_{}.png", file_stem(body)),
        title,
        (&view, &axes, &ps),
        |chart| draw_cones(chart, &proj, &view, &cones),
        |panel| sky_panel(panel, run, &proj, &cones),
    )
}

/// The run and the celestial vectors' motion the sky picture is drawn from.
struct Sky<'a> {
    run: &'a Run,
    ivp: &'a Ivp,
    /// The first and the last row's time.
    t0: f64,
    t1: f64,
}

/// A cone as the sky picture draws it.
struct Cone<'a> {
    info: &'a ConsInfo,
    color: RGBColor,
    /// (projected edge, drawn strong, label)
    circles: Vec<(Projected, bool, String)>,
    centre: Option<(f64, f64)>,
    /// A moving celestial vector's centre track (empty when it does not move).
    track: Projected,
    /// Where the inside is shaded: the start, or a moving vector's closest approach.
    fill_at: Vec3,
}

impl<'a> Sky<'a> {
    /// The constraints on `body` whose cone can be drawn (a known celestial vector and Θ).
    fn constraints(&self, body: &str) -> Vec<&'a ConsInfo> {
        self.run
            .cons
            .iter()
            .filter(|c| c.body.as_deref() == Some(body) && c.half_angle.is_finite())
            .filter(|c| {
                c.celestial
                    .as_deref()
                    .is_some_and(|n| self.ivp.inertial_at(n, 0.0).is_ok())
            })
            .collect()
    }

    /// The celestial vector of `c` at time `t`.
    fn dir(&self, c: &ConsInfo, t: f64) -> Vec3 {
        self.ivp
            .inertial_at(c.celestial.as_deref().unwrap_or(""), t)
            .map(|x| x.0)
            .unwrap_or_else(|_| Vec3::z())
    }

    /// The centre of the picture: the mean of the body vector's path and the celestial vectors.
    fn centre(&self, b: &Vec3, cons: &[&ConsInfo]) -> Vec3 {
        let run = self.run;
        let step = (run.t.len() / 500).max(1);
        let path_mean = mean_dir(
            run.cmt_q
                .iter()
                .chain(&run.acm_q)
                .step_by(step)
                .flatten()
                .map(|q| rot(q).transform_vector(b)),
        );
        let cel_mean = mean_dir(cons.iter().map(|c| self.dir(c, self.t0)));
        match (path_mean, cel_mean) {
            (Some(p), Some(c)) => mean_dir([p, c].into_iter()).unwrap_or(c),
            (Some(p), None) => p,
            (None, Some(c)) => c,
            (None, None) => Vec3::z(),
        }
    }

    /// The cone at the start; a moving celestial vector's also at CMT's closest approach and the end.
    fn cone(&self, c: &'a ConsInfo, proj: &Proj) -> Cone<'a> {
        let c0 = self.dir(c, self.t0);
        let mut cone = Cone {
            info: c,
            color: cone_color(self.run, &c.name),
            circles: vec![(proj.edge(&c0, c.half_angle), true, String::new())],
            centre: proj.xy(&c0),
            track: Vec::new(),
            fill_at: c0,
        };
        if angle_between(&c0, &self.dir(c, self.t1)) > 1e-6 {
            self.add_motion(&mut cone, proj);
        }
        cone
    }

    /// A moving cone's edges at its closest approach and at the end, and its centre's track.
    fn add_motion(&self, cone: &mut Cone, proj: &Proj) {
        let c = cone.info;
        let at = |t: f64| format!("t = {} s", fmt_num(t));
        cone.circles[0].2 = at(self.t0);
        if let Some(tm) = self.closest_approach(c) {
            cone.fill_at = self.dir(c, tm);
            let edge = proj.edge(&cone.fill_at, c.half_angle);
            cone.circles.push((edge, true, at(tm)));
        }
        let end = proj.edge(&self.dir(c, self.t1), c.half_angle);
        cone.circles.push((end, false, at(self.t1)));
        let nt = 400;
        cone.track = (0..=nt)
            .map(|k| {
                let t = self.t0 + (self.t1 - self.t0) * k as f64 / nt as f64;
                proj.xy(&self.dir(c, t))
            })
            .collect();
    }

    /// The time of the row of least separation from `c`'s cone.
    fn closest_approach(&self, c: &ConsInfo) -> Option<f64> {
        let sep = self.run.tel.col(&format!("sep_{}", c.name));
        sep.iter()
            .enumerate()
            .filter(|(_, s)| s.is_finite())
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| self.run.t[i])
    }
}

/// What the view must hold: both paths, every cone's centre and the start edges of cones up to 50°.
fn view_points(ps: &PathSet, cones: &[Cone]) -> Vec<(f64, f64)> {
    let mut pts = ps.points();
    for cd in cones {
        pts.extend(cd.centre);
        if cd.info.half_angle <= 50f64.to_radians() {
            pts.extend(cd.circles[0].0.iter().flatten());
        }
    }
    pts
}

/// Every cone: the insides shaded first, then tracks, edges, labels and centres over them.
fn draw_cones(chart: &mut SphereChart, proj: &Proj, view: &View, cones: &[Cone]) -> DynResult<()> {
    for cd in cones {
        fill_cone(chart, proj, &cd.fill_at, cd.info.half_angle, cd.color)?;
    }
    for cd in cones {
        for seg in runs(&cd.track, view.jump) {
            polyline(chart, &seg, cd.color.stroke_width(1), Some((3, 4)))?;
        }
        for (circ, strong, label) in &cd.circles {
            let style = if *strong {
                cd.color.stroke_width(3)
            } else {
                cd.color.mix(0.5).stroke_width(2)
            };
            dashed_curve(chart, circ, view, style)?;
            if !label.is_empty() {
                edge_label(chart, view, cd, circ, label)?;
            }
        }
        if let Some(p) = cd.centre.filter(|p| view.contains(*p)) {
            chart.draw_series(std::iter::once(
                EmptyElement::at(p)
                    + Cross::new((0, 0), 7, cd.color.stroke_width(2))
                    + Text::new(cd.info.name.clone(), (10, 4), bold(20).color(&cd.color)),
            ))?;
        }
    }
    Ok(())
}

/// A label at the edge's top-most visible point.
fn edge_label(
    chart: &mut SphereChart,
    view: &View,
    cd: &Cone,
    edge: &[Option<(f64, f64)>],
    label: &str,
) -> DynResult<()> {
    let top = edge
        .iter()
        .flatten()
        .filter(|p| view.contains(**p))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    if let Some(p) = top {
        chart.draw_series(std::iter::once(Text::new(
            format!("{} {label}", cd.info.name),
            *p,
            font(15).color(&cd.color).pos(text_anchor::Pos::new(
                text_anchor::HPos::Center,
                text_anchor::VPos::Bottom,
            )),
        )))?;
    }
    Ok(())
}

/// The legend (paths, then each cone with its margins) and a note of the picture's centre.
fn sky_panel(panel: &Area, run: &Run, proj: &Proj, cones: &[Cone]) -> DynResult<()> {
    let mut ent = path_legend();
    for cd in cones {
        let c = cd.info;
        let celestial = c.celestial.as_deref().unwrap_or("?");
        ent.push((
            Mark::Dashed(cd.color, 3),
            format!(
                "cone {}: {celestial} about {}\n{}\n{}",
                c.name,
                c.body.as_deref().unwrap_or("?"),
                c.describe(),
                run.margin_text(c)
            ),
        ));
        if !cd.track.is_empty() {
            ent.push((
                Mark::Dashed(cd.color, 1),
                format!("{celestial} moves: centre track,\ncones at start / closest / end"),
            ));
        }
    }
    let y = legend_fit(panel, 10, 40, &ent)?;
    let note = format!(
        "centre [{:.3}, {:.3}, {:.3}]\n(mean of the path and the\ncelestial vectors)",
        proj.n.x, proj.n.y, proj.n.z
    );
    let mut yy = y + 10;
    for line in note.lines() {
        panel.draw_text(line, &font(15), (10, yy))?;
        yy += 20;
    }
    Ok(())
}
