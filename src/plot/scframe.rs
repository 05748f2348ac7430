//! `scframe_<constraint>.png`: the constraint's celestial vector in S/C axes about its body vector.

use cmt_ivp::Ivp;
use cmt_math::{angle_between, rot, Vec3};
use plotters::prelude::*;

use super::chart::{legend_fit, Area, Mark};
use super::data::{ConsInfo, Run};
use super::sphere::{
    dashed_curve, fill_cone, path_legend, project_paths, sphere_picture, Axes, Proj, SphereChart,
    View,
};
use super::style::{bold, cone_color, font};
use super::{file_stem, DynResult, Picture};

/// The colour of the body axes' marks.
const AXIS_GREY: RGBColor = RGBColor(120, 120, 120);

pub(super) fn scframe(run: &Run, ivp: &Ivp, c: &ConsInfo) -> DynResult<Picture> {
    let bname = c.body.as_deref().unwrap_or("");
    let cname = c.celestial.as_deref().unwrap_or("");
    let b = run.body_dir(bname).ok_or("unknown body vector")?;
    let proj = Proj::about(b);
    let cat = |t: f64| ivp.inertial_at(cname, t).ok().map(|x| x.0);
    let ps = project_paths(run, &proj, &|q, t| {
        cat(t).map(|ci| rot(q).inverse_transform_vector(&ci))
    });
    let edge = proj.edge(&b, c.half_angle);
    let mut pts = ps.points();
    pts.extend(edge.iter().flatten());
    pts.push((0.0, 0.0));
    let view = View::around(&pts);
    let color = cone_color(run, &c.name);
    let axes = Axes {
        x: format!("ξ (deg from {bname}, azimuthal equidistant)"),
        y: format!("η (deg), up = body {}", proj.up_name()),
    };
    let title = format!(
        "{}: constraint {}: {} seen in S/C axes about {}",
        run.name, c.name, cname, bname
    );
    let marks = |chart: &mut SphereChart| -> DynResult<()> {
        draw_body_axes(chart, &proj, &view, &b)?;
        fill_cone(chart, &proj, &b, c.half_angle, color)?;
        dashed_curve(chart, &edge, &view, color.stroke_width(3))?;
        chart.draw_series(std::iter::once(
            EmptyElement::at((0.0, 0.0))
                + Cross::new((0, 0), 8, color.stroke_width(2))
                + Text::new(bname.to_string(), (10, 4), bold(20).color(&color)),
        ))?;
        Ok(())
    };
    sphere_picture(
        run,
        format!("scframe_{}.png", file_stem(&c.name)),
        title,
        (&view, &axes, &ps),
        marks,
        |panel| scframe_panel(panel, run, c, color),
    )
}

/// The S/C body axes in view, but the body vector itself (marked at the centre).
fn draw_body_axes(chart: &mut SphereChart, proj: &Proj, view: &View, b: &Vec3) -> DynResult<()> {
    for (name, v) in [
        ("+X", Vec3::x()),
        ("−X", -Vec3::x()),
        ("+Y", Vec3::y()),
        ("−Y", -Vec3::y()),
        ("+Z", Vec3::z()),
        ("−Z", -Vec3::z()),
    ] {
        if angle_between(&v, b) < 1f64.to_radians() {
            continue;
        }
        if let Some(p) = proj.xy(&v).filter(|p| view.contains(*p)) {
            chart.draw_series(std::iter::once(
                EmptyElement::at(p)
                    + Cross::new((0, 0), 6, AXIS_GREY.stroke_width(2))
                    + Text::new(
                        format!("body {name}"),
                        (9, 4),
                        font(15).color(&RGBColor(100, 100, 100)),
                    ),
            ))?;
        }
    }
    Ok(())
}

/// The legend: the celestial vector under each attitude, the cone with its margins, the axes.
fn scframe_panel(panel: &Area, run: &Run, c: &ConsInfo, color: RGBColor) -> DynResult<()> {
    let bname = c.body.as_deref().unwrap_or("");
    let cname = c.celestial.as_deref().unwrap_or("");
    let mut ent = path_legend();
    ent[0].1 = format!("{cname} under ACM's attitude");
    ent[1].1 = format!("{cname} under CMT's attitude");
    ent.push((
        Mark::Dashed(color, 3),
        format!(
            "cone {} about {bname}\n{}\n{}",
            c.name,
            c.describe(),
            run.margin_text(c)
        ),
    ));
    ent.push((Mark::Cross(AXIS_GREY), "S/C body axes".to_string()));
    legend_fit(panel, 10, 40, &ent)?;
    Ok(())
}
