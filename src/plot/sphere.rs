//! The two pictures on the sphere (`sky_<body>.png`, `scframe_<constraint>.png`): the
//! azimuthal-equidistant projection, cone edges, both commanded paths and their legend.

use std::ops::Range;

use cmt_math::{angle_between, Vec3};
use plotters::prelude::*;

use super::chart::{clip_polygon, in_view, polyline, runs, thin, Area, Mark, XY};
use super::data::{Run, MODES};
use super::style::{bold, font, mode_color, tick, ACM_LINE, CMT_LINE, RED};
use super::{DynResult, Picture};

/// Fill the inside of a projected cone edge lightly, when the projection keeps it a simple closed curve
/// around the inside (every edge point projected and the cone not containing the view's antipode).
pub(super) fn fill_cone<DB: DrawingBackend>(
    chart: &mut ChartContext<DB, XY>,
    proj: &Proj,
    c: &Vec3,
    theta: f64,
    color: RGBColor,
) -> DynResult<()>
where
    DB::ErrorType: 'static,
{
    if angle_between(&c.normalize(), &(-proj.n)) < theta + 2f64.to_radians() {
        return Ok(());
    }
    let pts: Option<Vec<(f64, f64)>> = cone_circle(c, theta, 360)
        .iter()
        .map(|p| proj.xy(p))
        .collect();
    let Some(pts) = pts else {
        return Ok(());
    };
    let (xr, yr) = (chart.x_range(), chart.y_range());
    let poly = clip_polygon(&pts, &xr, &yr);
    if poly.len() >= 3 {
        chart.draw_series(std::iter::once(Polygon::new(
            poly,
            color.mix(0.10).filled(),
        )))?;
    }
    Ok(())
}

/// Is time `t` on the 2 s avoidance grid?
fn on_2s(t: f64) -> bool {
    let k = (t / 0.125).round() as i64;
    k % 16 == 0 && (t / 0.125 - k as f64).abs() < 1e-6
}

/// Azimuthal-equidistant projection about `n`: a direction at angle ρ from `n` lands at distance ρ (deg)
/// from the origin, in the direction of its tangent component; `e1 × e2 = n` (looking at the sphere
/// from outside along −n).
pub(super) struct Proj {
    pub(super) n: Vec3,
    e1: Vec3,
    e2: Vec3,
}

impl Proj {
    pub(super) fn new(n: Vec3, up: &[Vec3]) -> Proj {
        let n = n.normalize();
        let mut e2 = Vec3::zeros();
        for u in up {
            let p = u - n * n.dot(u);
            if p.norm() > 0.3 {
                e2 = p.normalize();
                break;
            }
        }
        if e2.norm() < 0.5 {
            let a = if n.x.abs() < 0.9 {
                Vec3::x()
            } else {
                Vec3::y()
            };
            e2 = (a - n * n.dot(&a)).normalize();
        }
        let e1 = e2.cross(&n);
        Proj { n, e1, e2 }
    }

    /// The projection about `n` with up along the first of +Z, +Y, +X not too close to `n`.
    pub(super) fn about(n: Vec3) -> Proj {
        Proj::new(n, &UP.map(|(_, u)| u))
    }

    /// Which of +Z, +Y, +X points up in the picture of [`Proj::about`].
    pub(super) fn up_name(&self) -> &'static str {
        UP.iter()
            .find(|(_, u)| (u - self.n * self.n.dot(u)).norm() > 0.3)
            .map_or("?", |(s, _)| *s)
    }

    /// The edge of the cone of half-angle `theta` about `c`, projected.
    pub(super) fn edge(&self, c: &Vec3, theta: f64) -> Projected {
        cone_circle(c, theta, 720)
            .iter()
            .map(|p| self.xy(p))
            .collect()
    }

    pub(super) fn xy(&self, p: &Vec3) -> Option<(f64, f64)> {
        let p = p.normalize();
        let rho = angle_between(&p, &self.n);
        if !(rho.is_finite()) || rho > 179f64.to_radians() {
            return None;
        }
        let d = p - self.n * p.dot(&self.n);
        let s = d.norm();
        if s < 1e-15 {
            return Some((0.0, 0.0));
        }
        let r = rho.to_degrees() / s;
        Some((r * d.dot(&self.e1), r * d.dot(&self.e2)))
    }
}

/// The axes tried in turn as "up" of a picture.
const UP: [(&str, Vec3); 3] = [
    ("+Z", Vec3::new(0.0, 0.0, 1.0)),
    ("+Y", Vec3::new(0.0, 1.0, 0.0)),
    ("+X", Vec3::new(1.0, 0.0, 0.0)),
];

/// Points of the circle at angle `theta` around unit `c`.
fn cone_circle(c: &Vec3, theta: f64, n: usize) -> Vec<Vec3> {
    let c = c.normalize();
    let a = if c.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let u = (a - c * c.dot(&a)).normalize();
    let v = c.cross(&u);
    (0..=n)
        .map(|k| {
            let phi = std::f64::consts::TAU * k as f64 / n as f64;
            c * theta.cos() + (u * phi.cos() + v * phi.sin()) * theta.sin()
        })
        .collect()
}

/// Square view (equal scale on both axes) containing `pts`, for a plot area of `w × h` pixels.
fn square_view(pts: &[(f64, f64)], w: u32, h: u32, pad: f64) -> (Range<f64>, Range<f64>) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in pts {
        x0 = x0.min(p.0);
        x1 = x1.max(p.0);
        y0 = y0.min(p.1);
        y1 = y1.max(p.1);
    }
    if x0 > x1 {
        return (-10.0..10.0, -10.0..10.0);
    }
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let aspect = w as f64 / h as f64;
    let mut sx = (x1 - x0).max(0.5) * (1.0 + pad);
    let mut sy = (y1 - y0).max(0.5) * (1.0 + pad);
    if sx / sy > aspect {
        sy = sx / aspect;
    } else {
        sx = sy * aspect;
    }
    (cx - sx / 2.0..cx + sx / 2.0, cy - sy / 2.0..cy + sy / 2.0)
}

// the frame of the two pictures on the sphere: a title, the square chart, a legend panel on the right

const SKY_W: u32 = 1500;
const SKY_H: u32 = 1060;
const SKY_CHART: u32 = 1000;
const SKY_TITLE: u32 = 60;
const SKY_MARGIN: u32 = 15;
const SKY_XLAB: u32 = 55;
const SKY_YLAB: u32 = 70;

/// The chart of a picture on the sphere.
pub(super) type SphereChart<'a> = ChartContext<'a, BitMapBackend<'a>, XY>;

/// The region of the projection a picture on the sphere shows.
pub(super) struct View {
    pub(super) xr: Range<f64>,
    pub(super) yr: Range<f64>,
    /// Neighbouring points farther apart than this are a wrap of the projection, not a line.
    pub(super) jump: f64,
}

impl View {
    /// The square view that holds `pts`, sized for the chart of the picture.
    pub(super) fn around(pts: &[(f64, f64)]) -> View {
        let plot_w = SKY_CHART - 2 * SKY_MARGIN - SKY_YLAB;
        let plot_h = SKY_CHART - 2 * SKY_MARGIN - SKY_XLAB;
        let (xr, yr) = square_view(pts, plot_w, plot_h, 0.08);
        let jump = (xr.end - xr.start).max(yr.end - yr.start) * 0.5;
        View { xr, yr, jump }
    }

    pub(super) fn contains(&self, p: (f64, f64)) -> bool {
        in_view(p, &self.xr, &self.yr)
    }
}

/// Axis titles of a picture on the sphere.
pub(super) struct Axes {
    pub(super) x: String,
    pub(super) y: String,
}

/// Draw a picture on the sphere into `file` of the run directory: the title, the chart of `view`
/// with its mesh, `marks` (cones, vectors), both paths on top, then `panel` beside the chart.
pub(super) fn sphere_picture(
    run: &Run,
    file: String,
    title: String,
    (view, axes, paths): (&View, &Axes, &PathSet),
    marks: impl FnOnce(&mut SphereChart) -> DynResult<()>,
    panel: impl FnOnce(&Area) -> DynResult<()>,
) -> DynResult<Picture> {
    let path = run.dir.join(&file);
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
            .build_cartesian_2d(view.xr.clone(), view.yr.clone())?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_desc(&axes.x)
            .y_desc(&axes.y)
            .label_style(font(16))
            .axis_desc_style(font(18))
            .draw()?;
        marks(&mut chart)?;
        draw_paths(&mut chart, run, paths, view.jump)?;
        panel(&right)?;
        root.present()?;
    }
    Ok(Picture {
        file,
        width: SKY_W,
        height: SKY_H,
        title,
    })
}

/// Dashed cone edge (or any projected curve), split where the projection wraps.
pub(super) fn dashed_curve(
    chart: &mut SphereChart,
    curve: &[Option<(f64, f64)>],
    view: &View,
    style: ShapeStyle,
) -> DynResult<()> {
    for seg in runs(curve, view.jump) {
        polyline(chart, &seg, style, Some((14, 8)))?;
    }
    Ok(())
}

/// Projected points of a path or curve, `None` where not projectable.
pub(super) type Projected = Vec<Option<(f64, f64)>>;

/// The projected rows of CMT's and ACM's commanded attitude.
pub(super) struct PathSet {
    pub(super) cmt: Projected,
    pub(super) acm: Projected,
}

impl PathSet {
    /// Every projected point of both paths.
    pub(super) fn points(&self) -> Vec<(f64, f64)> {
        self.cmt
            .iter()
            .chain(&self.acm)
            .flatten()
            .copied()
            .collect()
    }
}

/// Both paths' rows projected; `f(q, t)` gives the unit vector to project for a row.
pub(super) fn project_paths(
    run: &Run,
    proj: &Proj,
    f: &dyn Fn(&[f64; 4], f64) -> Option<Vec3>,
) -> PathSet {
    let one = |qs: &[Option<[f64; 4]>]| -> Vec<Option<(f64, f64)>> {
        qs.iter()
            .zip(&run.t)
            .map(|(q, &t)| q.as_ref().and_then(|q| f(q, t)).and_then(|v| proj.xy(&v)))
            .collect()
    };
    PathSet {
        cmt: one(&run.cmt_q),
        acm: one(&run.acm_q),
    }
}

/// The mean direction of unit vectors, if they do not cancel out.
pub(super) fn mean_dir(vs: impl Iterator<Item = Vec3>) -> Option<Vec3> {
    let mut s = Vec3::zeros();
    let mut n = 0usize;
    for v in vs {
        s += v;
        n += 1;
    }
    (n > 0 && s.norm() > 1e-6 * n as f64).then(|| s.normalize())
}

/// Draw both paths, dots, start/end markers into a chart.
fn draw_paths(chart: &mut SphereChart, run: &Run, ps: &PathSet, jump: f64) -> DynResult<()> {
    for seg in runs(&ps.acm, jump) {
        polyline(chart, &thin(&seg, 3000), ACM_LINE.stroke_width(1), None)?;
    }
    for seg in runs(&ps.cmt, jump) {
        polyline(chart, &thin(&seg, 3000), CMT_LINE.stroke_width(4), None)?;
    }
    // ACM drawn again, thin, on top, so it stays visible where the two coincide
    for seg in runs(&ps.acm, jump) {
        polyline(chart, &thin(&seg, 3000), ACM_LINE.stroke_width(1), None)?;
    }
    let dots = ps
        .cmt
        .iter()
        .zip(&run.t)
        .zip(&run.modes)
        .filter(|((p, t), _)| p.is_some() && on_2s(**t))
        .map(|((p, _), m)| (p.unwrap_or_default(), mode_color(m)));
    chart.draw_series(dots.map(|(p, c)| Circle::new(p, 3, c.filled())))?;
    let first = |v: &[Option<(f64, f64)>]| v.iter().flatten().next().copied();
    let last = |v: &[Option<(f64, f64)>]| v.iter().rev().flatten().next().copied();
    if let Some(p) = last(&ps.acm) {
        chart.draw_series(std::iter::once(
            EmptyElement::at(p) + Rectangle::new([(-8, -8), (8, 8)], ACM_LINE.stroke_width(2)),
        ))?;
    }
    if let Some(p) = last(&ps.cmt) {
        chart.draw_series(std::iter::once(
            EmptyElement::at(p) + Rectangle::new([(-5, -5), (5, 5)], RED.filled()),
        ))?;
    }
    if let Some(p) = first(&ps.cmt).or(first(&ps.acm)) {
        chart.draw_series(std::iter::once(TriangleMarker::new(
            p,
            10,
            RGBColor(0, 150, 0).filled(),
        )))?;
        chart.draw_series(std::iter::once(
            EmptyElement::at(p) + Text::new("start", (12, -22), font(18)),
        ))?;
    }
    Ok(())
}

pub(super) fn path_legend() -> Vec<(Mark, String)> {
    let mut v = vec![
        (Mark::Line(ACM_LINE, 1), "ACM command (thin)".to_string()),
        (Mark::Line(CMT_LINE, 4), "CMT command (thick)".to_string()),
    ];
    for m in &MODES[..4] {
        v.push((Mark::Dot(mode_color(m)), format!("CMT every 2 s, mode {m}")));
    }
    v.push((Mark::Start, "start".into()));
    v.push((Mark::End(RED, true), "CMT end".into()));
    v.push((Mark::End(ACM_LINE, false), "ACM end".into()));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_is_equidistant() {
        let p = Proj::new(Vec3::z(), &[Vec3::z(), Vec3::y()]);
        let (x, y) = p.xy(&Vec3::x()).unwrap();
        assert!((x - 90.0).abs() < 1e-9 && y.abs() < 1e-9, "{x} {y}");
        let (x, y) = p.xy(&Vec3::y()).unwrap();
        assert!(x.abs() < 1e-9 && (y - 90.0).abs() < 1e-9, "{x} {y}");
        let c = cone_circle(&Vec3::z(), 0.5, 36);
        for q in &c {
            let (x, y) = p.xy(q).unwrap();
            assert!((x.hypot(y) - 0.5f64.to_degrees()).abs() < 1e-9);
        }
    }

    #[test]
    fn two_second_grid() {
        assert!(on_2s(0.0) && on_2s(2.0) && on_2s(1200.0));
        assert!(!on_2s(0.125) && !on_2s(1.875));
    }
}
