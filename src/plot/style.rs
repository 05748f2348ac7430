//! The pictures' style: fonts, colours, and the short number formats of labels and captions.

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::data::Run;

/// Font family name the pictures use (registered from the bundled files).
pub const FONT: &str = "sans-serif";
static FONT_REGULAR: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static FONT_BOLD: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-Bold.ttf");

/// Register the bundled fonts with plotters (idempotent).
pub fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // the files are compiled in and known good; a failure would show as missing text, never a crash
        let _ = register_font(FONT, FontStyle::Normal, FONT_REGULAR);
        let _ = register_font(FONT, FontStyle::Bold, FONT_BOLD);
    });
}

pub(super) const CMT_LINE: RGBColor = RGBColor(60, 120, 220);
pub(super) const ACM_LINE: RGBColor = RGBColor(0, 0, 0);
const CONE_COLORS: [RGBColor; 10] = [
    RGBColor(148, 60, 189),
    RGBColor(140, 86, 45),
    RGBColor(0, 128, 128),
    RGBColor(200, 40, 160),
    RGBColor(110, 110, 0),
    RGBColor(70, 70, 70),
    RGBColor(0, 0, 128),
    RGBColor(200, 150, 0),
    RGBColor(23, 170, 190),
    RGBColor(170, 110, 160),
];
/// The red of limits (cone edges, the ellipsoid surface, deadlines) and of CMT's end mark.
pub(super) const RED: RGBColor = RGBColor(214, 39, 40);
pub(super) const SHADE: RGBColor = RGBColor(235, 235, 245);

pub(super) fn mode_color(m: &str) -> RGBColor {
    match m {
        "PASS" => RGBColor(25, 45, 110),
        "ESCAPE" => RGBColor(214, 39, 40),
        "CIRCULATE" => RGBColor(255, 140, 0),
        "CLEAR" => RGBColor(30, 160, 50),
        _ => RGBColor(150, 150, 150),
    }
}

pub(crate) fn font(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

pub(crate) fn bold(size: u32) -> TextStyle<'static> {
    (FONT, size, FontStyle::Bold).into_font().color(&BLACK)
}

pub(super) fn cone_color(run: &Run, name: &str) -> RGBColor {
    let i = run.cons.iter().position(|c| c.name == name).unwrap_or(0);
    CONE_COLORS[i % CONE_COLORS.len()]
}

/// Number in a short human form.
pub fn fmt_num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    let a = x.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{x:.3e}")
    } else if x.fract() == 0.0 {
        format!("{x:.0}")
    } else if a >= 1.0 {
        // up to 3 decimals (times on the 125 ms grid print exactly)
        trim0(&format!("{x:.3}"))
    } else {
        trim0(&format!("{x:.4}"))
    }
}

/// Axis tick label: short, no trailing zeros, `k` for thousands from 10 000 on.
pub(crate) fn tick(v: &f64) -> String {
    let x = *v;
    let a = x.abs();
    if (1e4..1e9).contains(&a) && (x / 1000.0).fract() == 0.0 {
        format!("{}k", x / 1000.0)
    } else if a >= 1e4 {
        format!("{x:.0}")
    } else if (x * 1e6).round() / 1e6 == x.round() {
        format!("{:.0}", x.round())
    } else {
        trim0(&format!("{x:.4}"))
    }
}

fn trim0(s: &str) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s.to_string()
    }
}

/// Microseconds, short: whole numbers from 10 µs on.
pub(super) fn fmt_us(x: f64) -> String {
    if x >= 10.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.1}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_short() {
        assert_eq!(fmt_num(568.75), "568.75");
        assert_eq!(fmt_num(30.0), "30");
        assert_eq!(fmt_num(0.0005), "5.000e-4");
        assert_eq!(tick(&200.0), "200");
        assert_eq!(tick(&20000.0), "20k");
        assert_eq!(tick(&0.5), "0.5");
    }
}
