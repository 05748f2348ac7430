//! `scframe_<constraint>.png`: the constraint's celestial vector in S/C axes about its body vector.

use cmt_ivp::Ivp;
use cmt_math::{angle_between, rot, Vec3};
use plotters::prelude::*;

use super::chart::{in_view, legend_fit, polyline, runs, Mark};
use super::data::{ConsInfo, Run};
use super::sphere::*;
use super::style::{bold, cone_color, font, tick};
use super::{file_stem, DynResult, Picture};

pub(super) fn scframe(run: &Run, ivp: &Ivp, c: &ConsInfo) -> DynResult<Picture> {
    let bname = c.body.as_deref().unwrap_or("");
    let cname = c.celestial.as_deref().unwrap_or("");
    let b = run.body_dir(bname).ok_or("unknown body vector")?;
    let proj = Proj::new(b, &[Vec3::z(), Vec3::y(), Vec3::x()]);
    let up_name = ["+Z", "+Y", "+X"]
        .iter()
        .zip([Vec3::z(), Vec3::y(), Vec3::x()])
        .find(|(_, u)| (u - proj.n * proj.n.dot(u)).norm() > 0.3)
        .map_or("?", |(s, _)| *s);
    let cat = |t: f64| ivp.inertial_at(cname, t).ok().map(|x| x.0);
    let ps = project_paths(run, &proj, &|q, t| {
        cat(t).map(|ci| rot(q).inverse_transform_vector(&ci))
    });
    let circle: Vec<Option<(f64, f64)>> = cone_circle(&b, c.half_angle, 720)
        .iter()
        .map(|p| proj.xy(p))
        .collect();
    let plot_w = SKY_CHART - 2 * SKY_MARGIN - SKY_YLAB;
    let plot_h = SKY_CHART - 2 * SKY_MARGIN - SKY_XLAB;
    let mut pts: Vec<(f64, f64)> = ps.cmt.iter().chain(&ps.acm).flatten().copied().collect();
    pts.extend(circle.iter().flatten());
    pts.push((0.0, 0.0));
    let (xr, yr) = square_view(&pts, plot_w, plot_h, 0.08);
    let jump = (xr.end - xr.start).max(yr.end - yr.start) * 0.5;
    let color = cone_color(run, &c.name);

    let file = format!("scframe_{}.png", file_stem(&c.name));
    let path = run.dir.join(&file);
    let title = format!(
        "{}: constraint {}: {} seen in S/C axes about {}",
        run.name, c.name, cname, bname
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
            .x_desc(format!("ξ (deg from {bname}, azimuthal equidistant)"))
            .y_desc(format!("η (deg), up = body {up_name}"))
            .label_style(font(16))
            .axis_desc_style(font(18))
            .draw()?;
        // body axes
        for (name, v) in [
            ("+X", Vec3::x()),
            ("−X", -Vec3::x()),
            ("+Y", Vec3::y()),
            ("−Y", -Vec3::y()),
            ("+Z", Vec3::z()),
            ("−Z", -Vec3::z()),
        ] {
            if angle_between(&v, &b) < 1f64.to_radians() {
                // the body vector itself is marked at the centre
                continue;
            }
            if let Some(p) = proj.xy(&v) {
                if in_view(p, &xr, &yr) {
                    chart.draw_series(std::iter::once(
                        EmptyElement::at(p)
                            + Cross::new((0, 0), 6, RGBColor(120, 120, 120).stroke_width(2))
                            + Text::new(
                                format!("body {name}"),
                                (9, 4),
                                font(15).color(&RGBColor(100, 100, 100)),
                            ),
                    ))?;
                }
            }
        }
        fill_cone(&mut chart, &proj, &b, c.half_angle, color)?;
        for seg in runs(&circle, jump) {
            polyline(&mut chart, &seg, color.stroke_width(3), Some((14, 8)))?;
        }
        chart.draw_series(std::iter::once(
            EmptyElement::at((0.0, 0.0))
                + Cross::new((0, 0), 8, color.stroke_width(2))
                + Text::new(bname.to_string(), (10, 4), bold(20).color(&color)),
        ))?;
        draw_paths(&mut chart, run, &ps, jump)?;
        let mut ent = path_legend();
        ent[0].1 = format!("{cname} under ACM's attitude");
        ent[1].1 = format!("{cname} under CMT's attitude");
        ent.push((
            Mark::Dashed(color, 3),
            format!(
                "cone {} about {bname}\n{}\n{}",
                c.name,
                c.describe(),
                margin_text(run, c)
            ),
        ));
        ent.push((
            Mark::Cross(RGBColor(120, 120, 120)),
            "S/C body axes".to_string(),
        ));
        legend_fit(&right, 10, 40, &ent)?;
        root.present()?;
    }
    Ok(Picture {
        file,
        width: SKY_W,
        height: SKY_H,
        title,
    })
}
