//! `cmt plot DIR`: pictures of a finished run, PNG files written into the run directory.
//!
//! | file | what (paper figure) |
//! |---|---|
//! | `sky_<body>.png` | the protected body vector's inertial path (ACM thin, CMT thick with a dot every 2 s coloured by mode), its cones dashed, azimuthal-equidistant projection about the mean of the path and the celestial vectors (Figures 3–4) |
//! | `scframe_<constraint>.png` | the constraint's celestial vector in S/C axes about the body vector, cone edge dashed, ACM vs CMT (Figures 6–7) |
//! | `separation.png` | the angle between ACM's and CMT's attitude, mode timeline beneath (Figure 5) |
//! | `margins.png` | each constraint's separation − Θ (mrad, symmetric-log axis), timed accumulators against T |
//! | `dynamics.png` | CMT's (and ACM's) rate and acceleration ellipsoid norms against 1.0 |
//! | `timing.png` | `cmt run` only (`timing.csv`): wake-up latency, execution and response histograms per task |
//!
//! Inputs: `telemetry.csv`, `summary.json`, `scenario.toml` (the copy of the scenario the recorder writes;
//! without it the sky and S/C-frame pictures are skipped), `timing.csv` when present. Body directions come
//! from the telemetry quaternions (`[q1,q2,q3,q4]` inertial-to-body, `rot(q)` body-to-inertial), the
//! celestial directions from the scenario's IVP tables at each row's time. A constraint's Θ is its value at
//! the start (or when a scenario ground command adds it); a later `modify` is not drawn.
//!
//! Text is drawn with DejaVu Sans compiled into the binary (`assets/fonts/`, registered with plotters'
//! `ab_glyph` backend), so no system font or fontconfig is needed.
//!
//! The parts: [`data`] reads the run directory (strictly: an error names the file, the line and the
//! column); `style` holds colours, fonts and number formats; `chart` the drawing helpers every figure
//! shares (axes, clipping, envelopes, legends); `sphere` the projection and the path drawing of the two
//! pictures on the sphere; one file per figure draws it.

use std::error::Error;
use std::fmt;
use std::path::Path;

mod chart;
pub mod data;
mod dynamics;
mod margins;
mod scframe;
mod separation;
mod sky;
mod sphere;
mod style;
mod timing;

pub use chart::png_dimensions;
pub(crate) use chart::Axis;
pub use data::{ColumnRule, ConsInfo, Csv, Run};
pub(crate) use style::{bold, font, tick};
pub use style::{fmt_num, register_fonts, FONT};

/// Why plotting failed.
#[derive(Debug)]
pub enum PlotError {
    /// The run directory is missing or its files cannot be read (bad input).
    Input(String),
    /// Drawing or writing a picture failed (internal).
    Draw(String),
}

impl fmt::Display for PlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PlotError::Input(m) | PlotError::Draw(m) => f.write_str(m),
        }
    }
}

impl Error for PlotError {}

/// One picture written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Picture {
    /// File name inside the run directory.
    pub file: String,
    /// Pixel size of the PNG.
    pub width: u32,
    pub height: u32,
    /// What it shows (for captions).
    pub title: String,
}

type DynResult<T> = Result<T, Box<dyn Error>>;

/// A file-name-safe form of a vector or constraint name.
pub fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The file names `plot_dir` writes for this run, in report order.
pub fn expected_files(run: &Run) -> Vec<String> {
    let mut v = Vec::new();
    if run.scenario.is_some() {
        for b in run.protected_bodies() {
            v.push(format!("sky_{}.png", file_stem(&b)));
        }
        for c in scframe_constraints(run) {
            v.push(format!("scframe_{}.png", file_stem(&c.name)));
        }
    }
    v.extend(STANDARD_PICTURES.iter().map(|f| f.to_string()));
    if run.timing.is_some() {
        v.push("timing.png".into());
    }
    v
}

fn scframe_constraints(run: &Run) -> Vec<&ConsInfo> {
    let mut seen: Vec<String> = Vec::new();
    run.cons
        .iter()
        .filter(|c| {
            c.celestial.is_some()
                && c.half_angle.is_finite()
                && c.body.as_deref().and_then(|b| run.body_dir(b)).is_some()
        })
        .filter(|c| {
            // two constraints whose names map to the same file: keep the first
            let stem = file_stem(&c.name);
            if seen.contains(&stem) {
                false
            } else {
                seen.push(stem);
                true
            }
        })
        .collect()
}

/// The pictures every run gets, whatever its constraints: separations, margins, dynamics.
pub const STANDARD_PICTURES: [&str; 3] = ["separation.png", "margins.png", "dynamics.png"];

/// Write every picture for the run directory `dir`; returns what was written.
pub fn plot_dir(dir: &Path) -> Result<Vec<Picture>, PlotError> {
    register_fonts();
    let run = Run::load(dir)?;
    plot_run(&run)
}

/// Write every picture for a loaded run.
pub fn plot_run(run: &Run) -> Result<Vec<Picture>, PlotError> {
    register_fonts();
    let mut pics = Vec::new();
    let draw = |r: DynResult<Picture>| r.map_err(|e| PlotError::Draw(e.to_string()));
    if let Some(ivp) = run.ivp() {
        for b in run.protected_bodies() {
            pics.push(draw(sky::sky(run, &ivp, &b))?);
        }
        for c in scframe_constraints(run) {
            pics.push(draw(scframe::scframe(run, &ivp, c))?);
        }
    }
    pics.push(draw(separation::separation(run))?);
    pics.push(draw(margins::margins(run))?);
    pics.push(draw(dynamics::dynamics(run))?);
    if let Some(tm) = &run.timing {
        pics.push(draw(timing::timing(run, tm))?);
    }
    Ok(pics)
}
