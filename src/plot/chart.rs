//! Drawing helpers every figure shares: axes with explicit ticks, polylines split at gaps and clipped
//! to the frame, min/max envelopes of long series, legends, and the time-plot frame.

use std::ops::Range;
use std::path::Path;

use plotters::coord::ranged1d::{
    AsRangedCoord, DefaultFormatting, KeyPointHint, Ranged, ValueFormatter,
};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor;

use super::data::Run;
use super::style::{bold, font, tick, SHADE};
use super::{DynResult, Picture};

/// Axis with explicit ticks: linear, logarithmic or symmetric-logarithmic (linear within ±c).
#[derive(Clone, Debug)]
pub(crate) struct Axis {
    pub(super) lo: f64,
    pub(super) hi: f64,
    scale: Scale,
    pub(super) ticks: Vec<f64>,
}

#[derive(Clone, Copy, Debug)]
enum Scale {
    Linear,
    Log,
    SymLog(f64),
}

impl Axis {
    fn f(&self, v: f64) -> f64 {
        match self.scale {
            Scale::Linear => v,
            Scale::Log => v.max(1e-300).log10(),
            Scale::SymLog(c) => v.signum() * (1.0 + v.abs() / c).log10(),
        }
    }

    pub(crate) fn log(lo: f64, hi: f64) -> Axis {
        let mut ticks = Vec::new();
        let (e0, e1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        let decades = hi.log10() - lo.log10();
        let mults: &[f64] = if decades <= 0.9 {
            &[1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
        } else if decades <= 1.5 {
            &[1.0, 2.0, 5.0]
        } else if decades <= 3.0 {
            &[1.0, 3.0]
        } else {
            &[1.0]
        };
        for e in e0..=e1 {
            for &m in mults {
                let v = m * 10f64.powi(e);
                if v >= lo * 0.999 && v <= hi * 1.001 {
                    ticks.push(v);
                }
            }
        }
        Axis {
            lo,
            hi,
            scale: Scale::Log,
            ticks,
        }
    }

    pub(super) fn symlog(lo: f64, hi: f64, c: f64) -> Axis {
        let mut ticks = vec![0.0];
        let mut m = c;
        while m <= hi.abs().max(lo.abs()) * 1.001 {
            ticks.push(m);
            ticks.push(-m);
            m *= 10.0;
        }
        ticks.retain(|v| *v >= lo && *v <= hi);
        ticks.sort_by(|a, b| a.total_cmp(b));
        Axis {
            lo,
            hi,
            scale: Scale::SymLog(c),
            ticks,
        }
    }

    pub(super) fn fixed(lo: f64, hi: f64, ticks: Vec<f64>) -> Axis {
        Axis {
            lo,
            hi,
            scale: Scale::Linear,
            ticks,
        }
    }
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let (a, b) = (self.f(self.lo), self.f(self.hi));
        let x = (self.f(*value) - a) / (b - a);
        let p = limit.0 as f64 + (limit.1 - limit.0) as f64 * x;
        p.clamp(-1e6, 1e6).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            return Vec::new();
        }
        self.ticks.clone()
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

/// Split a sequence of optional points into runs of consecutive present points; also break where two
/// neighbours are farther apart than `max_jump` (a wrap in a projection).
pub(super) fn runs(pts: &[Option<(f64, f64)>], max_jump: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for p in pts {
        match p {
            Some(p) if p.0.is_finite() && p.1.is_finite() => {
                if let Some(l) = cur.last() {
                    if (l.0 - p.0).hypot(l.1 - p.1) > max_jump {
                        out.push(std::mem::take(&mut cur));
                    }
                }
                cur.push(*p);
            }
            _ => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out.retain(|r| !r.is_empty());
    out
}

/// Thin a dense polyline to at most about `n` points (keeps the ends).
pub(super) fn thin(seg: &[(f64, f64)], n: usize) -> Vec<(f64, f64)> {
    if seg.len() <= n || n < 2 {
        return seg.to_vec();
    }
    let step = seg.len().div_ceil(n);
    let mut v: Vec<(f64, f64)> = seg.iter().step_by(step).copied().collect();
    if let Some(l) = seg.last() {
        if v.last() != Some(l) {
            v.push(*l);
        }
    }
    v
}

/// Min/max envelope of a time series: per bucket of consecutive points, the lowest and the highest in
/// their order, so spikes and steps survive while the point count drops to about `2·buckets`.
fn envelope(seg: &[(f64, f64)], buckets: usize) -> Vec<(f64, f64)> {
    if seg.len() <= 2 * buckets || buckets == 0 {
        return seg.to_vec();
    }
    let size = seg.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 2);
    out.push(seg[0]);
    for chunk in seg.chunks(size) {
        let (mut imin, mut imax) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[imin].1 {
                imin = i;
            }
            if p.1 > chunk[imax].1 {
                imax = i;
            }
        }
        let (a, b) = (imin.min(imax), imin.max(imax));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    if let Some(l) = seg.last() {
        out.push(*l);
    }
    out
}

/// Clip a polyline to the rectangle `xr × yr` (Liang–Barsky per segment): the pieces inside, with
/// the crossing points added, so nothing is drawn along the frame.
pub(super) fn clip(seg: &[(f64, f64)], xr: &Range<f64>, yr: &Range<f64>) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let inside = |p: (f64, f64)| in_view(p, xr, yr);
    if seg.len() == 1 && inside(seg[0]) {
        return vec![seg.to_vec()];
    }
    for w in seg.windows(2) {
        let (p, q) = (w[0], w[1]);
        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let mut visible = true;
        for (pp, qq) in [
            (-dx, p.0 - xr.start),
            (dx, xr.end - p.0),
            (-dy, p.1 - yr.start),
            (dy, yr.end - p.1),
        ] {
            if pp == 0.0 {
                if qq < 0.0 {
                    visible = false;
                    break;
                }
            } else {
                let r = qq / pp;
                if pp < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
                if t0 > t1 {
                    visible = false;
                    break;
                }
            }
        }
        if !visible {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        let a = (p.0 + t0 * dx, p.1 + t0 * dy);
        let b = (p.0 + t1 * dx, p.1 + t1 * dy);
        if t0 > 0.0 && !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
        if cur.is_empty() {
            cur.push(a);
        }
        cur.push(b);
        if t1 < 1.0 {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    // drop pieces of no length (a segment that only touches a corner)
    out.retain(|r| r.len() >= 2 && r.iter().any(|p| *p != r[0]));
    out
}

/// Clip a closed polygon to the rectangle `xr × yr` (Sutherland–Hodgman).
pub(super) fn clip_polygon(
    poly: &[(f64, f64)],
    xr: &Range<f64>,
    yr: &Range<f64>,
) -> Vec<(f64, f64)> {
    let mut pts = poly.to_vec();
    // (axis 0 = x / 1 = y, bound, keep values >= bound when true)
    for (axis, bound, keep_ge) in [
        (0, xr.start, true),
        (0, xr.end, false),
        (1, yr.start, true),
        (1, yr.end, false),
    ] {
        if pts.is_empty() {
            break;
        }
        let val = |p: &(f64, f64)| if axis == 0 { p.0 } else { p.1 };
        let inside = |p: &(f64, f64)| {
            if keep_ge {
                val(p) >= bound
            } else {
                val(p) <= bound
            }
        };
        let mut out = Vec::with_capacity(pts.len() + 4);
        for i in 0..pts.len() {
            let cur = pts[i];
            let prev = pts[(i + pts.len() - 1) % pts.len()];
            let cross = |a: (f64, f64), b: (f64, f64)| {
                let t = (bound - val(&a)) / (val(&b) - val(&a));
                (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
            };
            match (inside(&prev), inside(&cur)) {
                (true, true) => out.push(cur),
                (true, false) => out.push(cross(prev, cur)),
                (false, true) => {
                    out.push(cross(prev, cur));
                    out.push(cur);
                }
                (false, false) => {}
            }
        }
        pts = out;
    }
    pts
}

/// The coordinates of a chart with two `f64` ranges.
pub(super) type XY = Cartesian2d<RangedCoordf64, RangedCoordf64>;

/// Draw a polyline clipped to the chart's ranges, solid or dashed (`Some((dash, gap))` pixels).
pub(super) fn polyline<DB: DrawingBackend>(
    chart: &mut ChartContext<DB, XY>,
    seg: &[(f64, f64)],
    style: ShapeStyle,
    dash: Option<(i32, i32)>,
) -> DynResult<()>
where
    DB::ErrorType: 'static,
{
    let (xr, yr) = (chart.x_range(), chart.y_range());
    for piece in clip(seg, &xr, &yr) {
        match dash {
            None => {
                chart.draw_series(LineSeries::new(piece, style))?;
            }
            Some((d, g)) => {
                chart.draw_series(DashedLineSeries::new(piece, d, g, style))?;
            }
        }
    }
    Ok(())
}

/// The mark a legend entry draws before its text.
pub(super) enum Mark {
    Line(RGBColor, u32),
    Dashed(RGBColor, u32),
    Dot(RGBColor),
    Start,
    End(RGBColor, bool),
    Band(RGBColor),
    Cross(RGBColor),
}

/// The legend's type size, the step between the lines of an entry and between entries (pixels).
pub(super) const LEGEND_SIZE: (u32, i32, i32) = (17, 22, 30);

/// Legend that fits the area's height: the normal size, else smaller type and spacing.
pub(super) fn legend_fit<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x: i32,
    y: i32,
    entries: &[(Mark, String)],
) -> DynResult<i32>
where
    DB::ErrorType: 'static,
{
    let avail = area.dim_in_pixel().1 as i32 - y - 10;
    let lines: i32 = entries
        .iter()
        .map(|e| e.1.lines().count().max(1) as i32 - 1)
        .sum();
    let n = entries.len() as i32;
    for (size, line, gap) in [LEGEND_SIZE, (15, 18, 25), (13, 15, 20)] {
        if n * gap + lines * line <= avail {
            return legend_sized(area, (x, y), entries, (size, line, gap));
        }
    }
    legend_sized(area, (x, y), entries, (12, 13, 17))
}

/// Legend entries at pixel `(x, y)` of a plain drawing area, one under another, in type of `size`
/// pixels, lines of an entry `line_step` apart and entries `gap` apart; returns the `y` below the last.
pub(super) fn legend_sized<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (x, mut y): (i32, i32),
    entries: &[(Mark, String)],
    (size, line_step, gap): (u32, i32, i32),
) -> DynResult<i32>
where
    DB::ErrorType: 'static,
{
    for (m, text) in entries {
        m.draw(area, (x, y))?;
        let mut first = true;
        for text_line in text.lines() {
            if !first {
                y += line_step;
            }
            first = false;
            area.draw_text(
                text_line,
                &font(size).pos(text_anchor::Pos::new(
                    text_anchor::HPos::Left,
                    text_anchor::VPos::Center,
                )),
                (x + 52, y),
            )?;
        }
        y += gap;
    }
    Ok(y)
}

impl Mark {
    /// Draw the mark in the 40 pixels right of `(x, y)`.
    fn draw<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        (x, y): (i32, i32),
    ) -> DynResult<()>
    where
        DB::ErrorType: 'static,
    {
        let c = (x + 20, y);
        match self {
            Mark::Line(col, w) => {
                area.draw(&PathElement::new(
                    vec![(x, y), (x + 40, y)],
                    col.stroke_width(*w),
                ))?;
            }
            Mark::Dashed(col, w) => {
                for k in 0..3 {
                    area.draw(&PathElement::new(
                        vec![(x + k * 15, y), (x + k * 15 + 9, y)],
                        col.stroke_width(*w),
                    ))?;
                }
            }
            Mark::Dot(col) => {
                area.draw(&Circle::new(c, 5, col.filled()))?;
            }
            Mark::Start => {
                area.draw(&TriangleMarker::new(c, 9, RGBColor(0, 150, 0).filled()))?;
            }
            Mark::End(col, filled) => {
                let style = if *filled {
                    col.filled()
                } else {
                    col.stroke_width(2)
                };
                area.draw(&Rectangle::new(
                    [(c.0 - 6, c.1 - 6), (c.0 + 6, c.1 + 6)],
                    style,
                ))?;
            }
            Mark::Band(col) => {
                area.draw(&Rectangle::new([(x, y - 7), (x + 40, y + 7)], col.filled()))?;
            }
            Mark::Cross(col) => {
                area.draw(&Cross::new(c, 6, col.stroke_width(2)))?;
            }
        }
        Ok(())
    }
}

/// Width and height from a PNG file's IHDR (None if not a PNG).
pub fn png_dimensions(path: &Path) -> Option<(u32, u32)> {
    let b = std::fs::read(path).ok()?;
    if b.len() < 24 || &b[..8] != b"\x89PNG\r\n\x1a\n" || &b[12..16] != b"IHDR" {
        return None;
    }
    let w = u32::from_be_bytes([b[16], b[17], b[18], b[19]]);
    let h = u32::from_be_bytes([b[20], b[21], b[22], b[23]]);
    Some((w, h))
}

/// Is `p` inside the rectangle `xr × yr` (edges included)?
pub(super) fn in_view(p: (f64, f64), xr: &Range<f64>, yr: &Range<f64>) -> bool {
    p.0 >= xr.start && p.0 <= xr.end && p.1 >= yr.start && p.1 <= yr.end
}

// time plots

pub(super) const WIDE_W: u32 = 1500;
/// Buckets of the min/max envelope of time series (about one per two pixels).
const ENVELOPE: usize = 600;
/// Width of the legend column beside time plots.
pub(super) const LEGEND_W: u32 = 380;

/// A drawing area of a picture.
pub(super) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
/// A chart with time (s) along x.
pub(super) type TimeChart<'a, Y> =
    ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, Y>>;

/// Draw a picture `WIDE_W` pixels wide and `h` high into `file` of the run directory: `title` along
/// the top (`header`: its band's height and the text's offset), `body` in the area beneath.
pub(super) fn wide_picture(
    run: &Run,
    (file, h): (&str, u32),
    title: String,
    header: (u32, i32),
    body: impl FnOnce(&Area) -> DynResult<()>,
) -> DynResult<Picture> {
    let path = run.dir.join(file);
    {
        let root = BitMapBackend::new(&path, (WIDE_W, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(header.0);
        top.draw_text(&title, &bold(24), (20, header.1))?;
        body(&rest)?;
        root.present()?;
    }
    Ok(Picture {
        file: file.to_string(),
        width: WIDE_W,
        height: h,
        title,
    })
}

/// The title band of the time pictures.
pub(super) const TIME_HEADER: (u32, i32) = (50, 14);

/// A time panel on `area`: t over `0..dur`, `y` up (labelled by `y_fmt`, titled `y_desc`, in a
/// label area `y_label` pixels wide), a light mesh.
pub(super) fn time_panel<'a, R>(
    area: &Area<'a>,
    dur: f64,
    (y, y_label): (R, u32),
    y_desc: &str,
    y_fmt: &dyn Fn(&f64) -> String,
) -> DynResult<TimeChart<'a, R::CoordDescType>>
where
    R: AsRangedCoord<Value = f64>,
    R::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(y_label)
        .build_cartesian_2d(0.0..dur, y)?;
    chart
        .configure_mesh()
        .x_label_formatter(&tick)
        .y_label_formatter(y_fmt)
        .light_line_style(RGBColor(242, 242, 242))
        .x_desc("t (s)")
        .y_desc(y_desc)
        .label_style(font(16))
        .axis_desc_style(font(17))
        .draw()?;
    Ok(chart)
}

/// Shade the run's avoidance intervals over the full height `y0..y1` of a time chart.
pub(super) fn shade_intervals<Y: Ranged<ValueType = f64>>(
    chart: &mut TimeChart<Y>,
    run: &Run,
    y0: f64,
    y1: f64,
) -> DynResult<()> {
    for (a, b) in run.avoidance_intervals() {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(a, y0), (b, y1)],
            SHADE.mix(0.6).filled(),
        )))?;
    }
    Ok(())
}

/// A time series as runs of finite points, `f` applied to the values.
fn series_runs(t: &[f64], y: &[f64], f: impl Fn(f64) -> f64) -> Vec<Vec<(f64, f64)>> {
    let pts: Vec<Option<(f64, f64)>> = t
        .iter()
        .zip(y)
        .map(|(&t, &y)| (t.is_finite() && y.is_finite()).then(|| (t, f(y))))
        .collect();
    runs(&pts, f64::INFINITY)
}

/// Draw the series `y` of the run's rows (`f` applied) as a line, or dashed, through the min/max
/// envelope of each run of finite points.
pub(super) fn draw_series<Y: Ranged<ValueType = f64>>(
    chart: &mut TimeChart<Y>,
    run: &Run,
    (y, f): (&[f64], &dyn Fn(f64) -> f64),
    style: ShapeStyle,
    dashed: bool,
) -> DynResult<()> {
    for seg in series_runs(&run.t, y, f) {
        let seg = envelope(&seg, ENVELOPE);
        if dashed {
            chart.draw_series(DashedLineSeries::new(seg, 10, 6, style))?;
        } else {
            chart.draw_series(LineSeries::new(seg, style))?;
        }
    }
    Ok(())
}

/// The largest finite value, at least 0.
pub(super) fn max_finite(v: &[f64]) -> f64 {
    v.iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symlog_axis_is_monotonic_and_symmetric() {
        let a = Axis::symlog(-100.0, 100.0, 1.0);
        let m = |v: f64| a.map(&v, (0, 1000));
        assert_eq!(m(0.0), 500);
        assert_eq!(m(-100.0), 0);
        assert_eq!(m(100.0), 1000);
        assert!(m(0.5) < m(1.0) && m(1.0) < m(10.0));
        assert_eq!(m(10.0) - 500, 500 - m(-10.0));
        assert!(a.ticks.contains(&0.0) && a.ticks.contains(&-10.0) && a.ticks.contains(&100.0));
    }

    #[test]
    fn runs_break_on_gaps_and_jumps() {
        let pts = [
            Some((0.0, 0.0)),
            Some((1.0, 0.0)),
            None,
            Some((2.0, 0.0)),
            Some((50.0, 0.0)),
        ];
        let r = runs(&pts, 10.0);
        assert_eq!(r.len(), 3);
        assert_eq!(r[0].len(), 2);
    }

    #[test]
    fn polylines_are_clipped_at_the_frame_not_clamped() {
        let (xr, yr) = (0.0..10.0, 0.0..10.0);
        // in, out through the right edge, back in through the top
        let seg = [(5.0, 5.0), (15.0, 5.0), (5.0, 15.0), (5.0, 8.0)];
        let p = clip(&seg, &xr, &yr);
        assert_eq!(p.len(), 2, "{p:?}");
        assert_eq!(p[0], vec![(5.0, 5.0), (10.0, 5.0)]);
        assert_eq!(p[1], vec![(5.0, 10.0), (5.0, 8.0)]);
        // entirely outside
        assert!(clip(&[(20.0, 20.0), (30.0, 20.0)], &xr, &yr).is_empty());
        // a square bigger than the frame is cut to the frame
        let sq = [(-5.0, -5.0), (15.0, -5.0), (15.0, 15.0), (-5.0, 15.0)];
        let c = clip_polygon(&sq, &xr, &yr);
        assert!(
            c.iter().all(|p| in_view(*p, &xr, &yr)) && c.len() >= 4,
            "{c:?}"
        );
    }

    #[test]
    fn envelope_keeps_extremes() {
        let seg: Vec<(f64, f64)> = (0..10_000)
            .map(|i| (i as f64, if i == 4321 { 9.0 } else { 0.0 }))
            .collect();
        let e = envelope(&seg, 100);
        assert!(e.len() <= 204);
        assert!(e.contains(&(4321.0, 9.0)));
        assert_eq!(e.first(), seg.first());
        assert_eq!(e.last(), seg.last());
    }
}
