//! `cmt report DIR`: one self-contained `DIR/report.html` of a finished run.
//!
//! The page has no external resources (no CSS, JavaScript, fonts or images from anywhere else): the
//! pictures of [`crate::plot`] are embedded as base64 `data:image/png` URIs (drawn first if any is
//! missing), the style sheet and a small script are inline. From the top: the SPEC §8 properties verdict
//! and what it rests on, the run summary, the constraint table, task timing (`cmt run`), the pictures,
//! the events of `events.jsonl`, and every field of `summary.json`.
//!
//! The inline script only checks the page itself: once loaded it sets `#selfcheck` to
//! `images decoded: N/N` with `data-status="ok"` when every `<img>` decoded (`naturalWidth > 0`) and no
//! script or resource error was seen, else `data-status="fail"` with the reason, and it mirrors the
//! status into the attribute `data-selfcheck` of `<body>`. The test (`tests/plot.rs`) reads that back
//! from the DOM a headless browser dumps.
//!
//! `html` holds the escaping, the JSON tables, the style sheet and the script; `verdict` the
//! properties section; `sections` the others.

use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

use base64::Engine as _;
use serde_json::Value;

use crate::plot::{self, PlotError, Run};

mod html;
mod sections;
mod verdict;

pub use html::esc;
use html::{SCRIPT, STYLE};
use sections::Figure;

/// Write `DIR/report.html`; returns its path.
pub fn report_dir(dir: &Path) -> Result<PathBuf, PlotError> {
    plot::register_fonts();
    let run = Run::load(dir)?;
    let files = plot::expected_files(&run);
    // draw the pictures when one is missing, unreadable or older than the telemetry (a re-run into
    // the same directory)
    let mtime = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let tel_time = mtime(&dir.join("telemetry.csv"));
    let missing = files.iter().any(|f| {
        let p = dir.join(f);
        plot::png_dimensions(&p).is_none() || mtime(&p) < tel_time
    });
    let titles: Vec<(String, String)> = if missing {
        plot::plot_run(&run)?
            .into_iter()
            .map(|p| (p.file, p.title))
            .collect()
    } else {
        files.iter().map(|f| (f.clone(), caption_for(f))).collect()
    };
    let html = render(&run, &titles)?;
    let out = dir.join("report.html");
    std::fs::write(&out, html)
        .map_err(|e| PlotError::Draw(format!("{}: cannot write: {e}", out.display())))?;
    Ok(out)
}

/// The caption of a picture already drawn, from its file name (when the pictures are not redrawn).
fn caption_for(file: &str) -> String {
    let stem = file.trim_end_matches(".png");
    if let Some(b) = stem.strip_prefix("sky_") {
        format!("body vector {b} on the celestial sphere")
    } else if let Some(c) = stem.strip_prefix("scframe_") {
        format!("constraint {c}: celestial vector in S/C axes")
    } else {
        match stem {
            "separation" => "angle between ACM's and CMT's attitude, mode timeline".into(),
            "margins" => "constraint margins and timed accumulators".into(),
            "dynamics" => "rate and acceleration ellipsoid norms".into(),
            "timing" => "task timing histograms".into(),
            _ => stem.to_string(),
        }
    }
}

/// The page of the run, with `pics` (file, caption) embedded.
fn render(run: &Run, pics: &[(String, String)]) -> Result<String, PlotError> {
    let figures = pics
        .iter()
        .map(|(file, title)| embed(run, file, title))
        .collect::<Result<Vec<_>, _>>()?;
    let s = run.summary.clone().unwrap_or(Value::Null);
    let mut h = String::with_capacity(1 << 20);
    page(&mut h, run, &s, &figures)
        .map_err(|e| PlotError::Draw(format!("report.html: cannot format: {e}")))?;
    Ok(h)
}

/// A picture of the run directory, read for embedding.
fn embed(run: &Run, file: &str, title: &str) -> Result<Figure, PlotError> {
    let path = run.dir.join(file);
    let bytes = std::fs::read(&path)
        .map_err(|e| PlotError::Draw(format!("{}: cannot read: {e}", path.display())))?;
    let (width, height) = plot::png_dimensions(&path).unwrap_or((0, 0));
    Ok(Figure {
        file: file.to_string(),
        title: title.to_string(),
        width,
        height,
        base64: base64::engine::general_purpose::STANDARD.encode(&bytes),
    })
}

/// The sections in page order, then the self-check line and the script.
fn page(h: &mut String, run: &Run, s: &Value, figures: &[Figure]) -> fmt::Result {
    head(h, run, s)?;
    verdict::verdict(h, s)?;
    sections::summary(h, s)?;
    sections::constraints(h, run, s)?;
    sections::timing(h, s)?;
    sections::pictures(h, run, figures)?;
    sections::events(h, &run.events)?;
    sections::all_fields(h, s)?;
    writeln!(
        h,
        "<p class=\"small\">Self-check: <span id=\"selfcheck\" data-status=\"pending\">not run \
         (scripts disabled)</span></p>"
    )?;
    write!(h, "<script>{SCRIPT}</script>\n</body>\n</html>\n")
}

/// The document head, the title, where the run is, and the navigation.
fn head(h: &mut String, run: &Run, s: &Value) -> fmt::Result {
    let name = esc(&run.name);
    write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>CMT run report: {name}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
    )?;
    writeln!(h, "<h1>CMT run report: {name}</h1>")?;
    writeln!(
        h,
        "<p class=\"small\">Run directory <code>{}</code>. Generated by <code>cmt report</code>; \
         every picture and table below is embedded in this file.</p>",
        esc(&run.dir.display().to_string())
    )?;
    writeln!(
        h,
        "<nav class=\"small\"><a href=\"#properties\">properties</a><a href=\"#summary\">summary</a>\
         <a href=\"#constraints\">constraints</a>{}<a href=\"#pictures\">pictures</a>\
         <a href=\"#events\">events</a><a href=\"#summary-json\">summary.json</a></nav>",
        if s.get("timing").is_some() {
            "<a href=\"#timing\">timing</a>"
        } else {
            ""
        }
    )
}
