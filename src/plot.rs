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

use std::collections::HashMap;
use std::error::Error;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use cmt_ivp::Ivp;
use cmt_math::{angle_between, attitude_angle, rot, v3, Vec3};
use ipc_types::Controller;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, text_anchor, FontStyle};
use serde_json::Value;

use crate::scenario::Scenario;

/// Font family name the pictures use (registered from the bundled files).
pub const FONT: &str = "sans-serif";
static FONT_REGULAR: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
static FONT_BOLD: &[u8] = include_bytes!("../assets/fonts/DejaVuSans-Bold.ttf");

/// Register the bundled fonts with plotters (idempotent).
pub fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // the files are compiled in and known good; a failure would show as missing text, never a crash
        let _ = register_font(FONT, FontStyle::Normal, FONT_REGULAR);
        let _ = register_font(FONT, FontStyle::Bold, FONT_BOLD);
    });
}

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

// ---------------------------------------------------------------------------------------------------
// reading a run directory

/// A CSV file as columns: numbers (NaN where a cell is empty) and, for the text columns, the text.
#[derive(Debug, Clone, Default)]
pub struct Csv {
    pub header: Vec<String>,
    idx: HashMap<String, usize>,
    num: Vec<Vec<f64>>,
    text: HashMap<usize, Vec<String>>,
    pub rows: usize,
}

/// The magnitude no number of a run's files comes near (angles, rates, ratios, seconds, flags).
const MAX_CELL: f64 = 1e12;

/// What a column of a run file holds.
pub struct ColumnRule<'a> {
    pub name: &'a str,
    /// The values a text column may take (an empty cell is allowed); `None`: a number column.
    pub text: Option<&'a [&'a str]>,
    pub required: bool,
}

impl Csv {
    /// Read a run file strictly: the header names every `required` column once; every row has as many
    /// cells as the header; a number cell is empty or a finite number of sane size, a text cell one
    /// of its values. An error names the file, the line and the column.
    pub fn parse(src: &str, file: &str, rules: &[ColumnRule]) -> Result<Csv, String> {
        let mut lines = src.lines().enumerate();
        let header: Vec<String> = lines
            .next()
            .map(|(_, l)| l.split(',').map(|s| s.trim().to_string()).collect())
            .unwrap_or_default();
        let mut idx: HashMap<String, usize> = HashMap::new();
        for (i, h) in header.iter().enumerate() {
            if idx.insert(h.clone(), i).is_some() {
                return Err(format!("{file}:1: column `{h}` appears twice"));
            }
        }
        if let Some(r) = rules
            .iter()
            .find(|r| r.required && !idx.contains_key(r.name))
        {
            return Err(format!("{file}:1: no column `{}`", r.name));
        }
        let allowed: Vec<Option<&[&str]>> = header
            .iter()
            .map(|h| rules.iter().find(|r| r.name == h).and_then(|r| r.text))
            .collect();
        let mut num = vec![Vec::new(); header.len()];
        let mut text: HashMap<usize, Vec<String>> = (0..header.len())
            .filter(|i| allowed[*i].is_some())
            .map(|i| (i, Vec::new()))
            .collect();
        let mut rows = 0;
        for (n, line) in lines {
            let at = |i: usize| format!("{file}:{}: column `{}`", n + 1, header[i]);
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != header.len() {
                return Err(format!(
                    "{file}:{}: {} cells, the header has {}",
                    n + 1,
                    cells.len(),
                    header.len()
                ));
            }
            for (i, cell) in cells.iter().enumerate() {
                if let Some(values) = allowed[i] {
                    if !cell.is_empty() && !values.contains(cell) {
                        return Err(format!(
                            "{}: `{}` is not one of {}",
                            at(i),
                            printable(cell),
                            values.join(", ")
                        ));
                    }
                    text.entry(i).or_default().push(cell.to_string());
                }
                let x = match cell.parse::<f64>() {
                    _ if cell.is_empty() || allowed[i].is_some() => f64::NAN,
                    Ok(x) if x.is_finite() && x.abs() <= MAX_CELL => x,
                    _ => {
                        return Err(format!("{}: `{}` is not a number", at(i), printable(cell)));
                    }
                };
                num[i].push(x);
            }
            rows += 1;
        }
        Ok(Csv {
            header,
            idx,
            num,
            text,
            rows,
        })
    }

    pub fn has(&self, name: &str) -> bool {
        self.idx.contains_key(name)
    }

    /// A numeric column (empty slice when absent).
    pub fn col(&self, name: &str) -> &[f64] {
        self.idx.get(name).map_or(&[][..], |&i| &self.num[i][..])
    }

    /// A text column (asked for at parse time; empty when absent).
    pub fn text(&self, name: &str) -> &[String] {
        self.idx
            .get(name)
            .and_then(|i| self.text.get(i))
            .map_or(&[][..], |v| &v[..])
    }

    fn vec4(&self, prefix: &str) -> Vec<Option<[f64; 4]>> {
        let c: Vec<&[f64]> = (1..=4).map(|i| self.col(&format!("{prefix}{i}"))).collect();
        (0..self.rows)
            .map(|r| {
                let q = [*c[0].get(r)?, *c[1].get(r)?, *c[2].get(r)?, *c[3].get(r)?];
                (q.iter().all(|x| x.is_finite()) && q.iter().any(|x| *x != 0.0)).then_some(q)
            })
            .collect()
    }

    fn vec3(&self, prefix: &str) -> Vec<Option<[f64; 3]>> {
        let c: Vec<&[f64]> = (1..=3).map(|i| self.col(&format!("{prefix}{i}"))).collect();
        (0..self.rows)
            .map(|r| {
                let v = [*c[0].get(r)?, *c[1].get(r)?, *c[2].get(r)?];
                v.iter().all(|x| x.is_finite()).then_some(v)
            })
            .collect()
    }
}

/// What the pictures know about a constraint (a `sep_<name>` column).
#[derive(Debug, Clone)]
pub struct ConsInfo {
    pub name: String,
    pub celestial: Option<String>,
    pub body: Option<String>,
    /// Θ, rad.
    pub half_angle: f64,
    /// T, s (0 = hard).
    pub max_time: f64,
    /// `AVOID`, `DETECT`, `OFF`.
    pub ctype: String,
}

impl ConsInfo {
    pub fn describe(&self) -> String {
        let rule = if self.max_time > 0.0 {
            format!("timed {} s", fmt_num(self.max_time))
        } else {
            "hard".to_string()
        };
        format!(
            "Θ {}°, {rule}, {}",
            fmt_num(self.half_angle.to_degrees()),
            self.ctype
        )
    }
}

/// A finished run directory, read for the pictures and the report.
pub struct Run {
    pub dir: PathBuf,
    /// Scenario name (summary.json, else scenario.toml, else the directory name).
    pub name: String,
    pub tel: Csv,
    pub t: Vec<f64>,
    pub modes: Vec<String>,
    pub scenario: Option<Scenario>,
    /// Why scenario.toml could not be used, if so.
    pub scenario_note: Option<String>,
    pub summary: Option<Value>,
    /// events.jsonl, each a JSON object with `t`, `severity`, `kind`.
    pub events: Vec<Value>,
    pub cons: Vec<ConsInfo>,
    pub timing: Option<Csv>,
    cmt_q: Vec<Option<[f64; 4]>>,
    acm_q: Vec<Option<[f64; 4]>>,
}

/// A run file's text: `None` when it does not exist, an error when it cannot be read or is not a
/// regular file.
fn read_run_file(path: &Path) -> Result<Option<String>, PlotError> {
    let bad = |why: String| PlotError::Input(format!("{}: {why}", path.display()));
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(bad(format!("cannot read: {e}"))),
        Ok(m) if !m.is_file() => return Err(bad("not a regular file".into())),
        Ok(_) => {}
    }
    std::fs::read_to_string(path)
        .map(Some)
        .map_err(|e| bad(format!("cannot read: {e}")))
}

/// Text shown in a message: control characters escaped, at most 40 characters.
fn printable(s: &str) -> String {
    let e: String = s.chars().flat_map(char::escape_debug).collect();
    match e.char_indices().nth(40) {
        Some((i, _)) => format!("{}…", &e[..i]),
        None => e,
    }
}

/// The columns of telemetry.csv that INTERFACES.md requires, and the text ones.
fn telemetry_rules() -> Vec<ColumnRule<'static>> {
    const REQUIRED: &[&str] = &[
        "t", "cmt_q1", "cmt_q2", "cmt_q3", "cmt_q4", "cmt_w1", "cmt_w2", "cmt_w3", "cmt_a1",
        "cmt_a2", "cmt_a3", "acm_q1", "acm_q2", "acm_q3", "acm_q4", "acm_w1", "acm_w2", "acm_w3",
        "acm_a1", "acm_a2", "acm_a3",
    ];
    let mut rules: Vec<ColumnRule> = REQUIRED
        .iter()
        .map(|name| ColumnRule {
            name,
            text: None,
            required: true,
        })
        .collect();
    rules.push(ColumnRule {
        name: "mode",
        text: Some(&MODES),
        required: true,
    });
    rules.push(ColumnRule {
        name: "controller",
        text: Some(&["RWA", "RCS"]),
        required: false,
    });
    rules
}

/// `t` of a telemetry file: every row has one, from 0 on, strictly increasing.
fn check_times(t: &[f64], file: &str) -> Result<(), String> {
    let mut last = -f64::INFINITY;
    for (i, x) in t.iter().enumerate() {
        if !(x.is_finite() && *x >= 0.0 && *x > last) {
            return Err(format!(
                "{file}:{}: column `t`: `{x}` does not follow {last} (times are at least 0 and \
                 increase)",
                i + 2
            ));
        }
        last = *x;
    }
    Ok(())
}

/// summary.json: a JSON object whose `duration_s`, if there, is a positive number.
fn read_summary(text: &str, path: &Path) -> Result<Value, PlotError> {
    let bad = |why: String| PlotError::Input(format!("{}: {why}", path.display()));
    let v: Value = serde_json::from_str(text).map_err(|e| bad(format!("not JSON: {e}")))?;
    if !v.is_object() {
        return Err(bad("not a run summary (a JSON object)".into()));
    }
    let d = &v["duration_s"];
    if !d.is_null() && !d.as_f64().is_some_and(|d| d > 0.0 && d <= MAX_CELL) {
        return Err(bad(format!("`duration_s` {d} is not a positive number")));
    }
    Ok(v)
}

/// The events of events.jsonl: each line a JSON object with `t`, `severity` and `kind`.
fn read_events(path: &Path) -> Result<Vec<Value>, PlotError> {
    let Some(text) = read_run_file(path)? else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for (n, l) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = |why: String| PlotError::Input(format!("{}:{}: {why}", path.display(), n + 1));
        let v: Value = serde_json::from_str(l).map_err(|e| bad(format!("not JSON: {e}")))?;
        let ok = v["t"].as_f64().is_some_and(f64::is_finite)
            && v["severity"].is_string()
            && v["kind"].is_string();
        if !ok {
            return Err(bad(
                "an event needs a number `t` and strings `severity`, `kind`".into(),
            ));
        }
        out.push(v);
    }
    Ok(out)
}

impl Run {
    pub fn load(dir: &Path) -> Result<Run, PlotError> {
        let tpath = dir.join("telemetry.csv");
        let tname = tpath.display().to_string();
        let src = read_run_file(&tpath)?
            .ok_or_else(|| PlotError::Input(format!("{tname}: cannot read: no such file")))?;
        let tel = Csv::parse(&src, &tname, &telemetry_rules()).map_err(PlotError::Input)?;
        if tel.rows == 0 {
            return Err(PlotError::Input(format!("{tname}: no telemetry rows")));
        }
        check_times(tel.col("t"), &tname).map_err(PlotError::Input)?;
        let spath = dir.join("summary.json");
        let summary = read_run_file(&spath)?
            .map(|s| read_summary(&s, &spath))
            .transpose()?;
        let events = read_events(&dir.join("events.jsonl"))?;
        let (scenario, scenario_note) = match std::fs::read_to_string(dir.join("scenario.toml")) {
            Ok(s) => match Scenario::from_str(&s, &dir.join("scenario.toml").display().to_string())
            {
                Ok(sc) => (Some(sc), None),
                Err(e) => (None, Some(format!("scenario.toml unusable: {e}"))),
            },
            Err(e) => (None, Some(format!("no scenario.toml: {e}"))),
        };
        let tm_path = dir.join("timing.csv");
        let timing = match read_run_file(&tm_path)? {
            Some(s) => Some(
                Csv::parse(&s, &tm_path.display().to_string(), &timing_rules())
                    .map_err(PlotError::Input)?,
            )
            .filter(|c| c.rows > 0),
            None => None,
        };
        let name = summary
            .as_ref()
            .and_then(|s| s.get("scenario"))
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .or_else(|| scenario.as_ref().map(|s| s.name.clone()))
            .unwrap_or_else(|| {
                dir.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "run".into())
            });
        let cons = constraint_infos(&tel, scenario.as_ref(), summary.as_ref());
        let t = tel.col("t").to_vec();
        let modes = tel.text("mode").to_vec();
        let cmt_q = tel.vec4("cmt_q");
        let acm_q = tel.vec4("acm_q");
        Ok(Run {
            dir: dir.to_path_buf(),
            name,
            tel,
            t,
            modes,
            scenario,
            scenario_note,
            summary,
            events,
            cons,
            timing,
            cmt_q,
            acm_q,
        })
    }

    fn ivp(&self) -> Option<Ivp> {
        let sc = self.scenario.as_ref()?;
        Ivp::new(sc.inertial.clone(), sc.body.clone()).ok()
    }

    fn body_dir(&self, name: &str) -> Option<Vec3> {
        let sc = self.scenario.as_ref()?;
        sc.body
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, d)| v3(d).normalize())
    }

    /// Body vectors used by some constraint (with a known celestial vector), first-use order.
    pub fn protected_bodies(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for c in &self.cons {
            if let (Some(b), Some(_)) = (&c.body, &c.celestial) {
                if !out.contains(b) && self.body_dir(b).is_some() {
                    out.push(b.clone());
                }
            }
        }
        out
    }

    fn duration(&self) -> f64 {
        self.summary
            .as_ref()
            .and_then(|s| s.get("duration_s"))
            .and_then(|v| v.as_f64())
            .unwrap_or_else(|| self.t.last().copied().unwrap_or(0.0) + 0.125)
    }

    fn avoidance_intervals(&self) -> Vec<(f64, f64)> {
        self.summary
            .as_ref()
            .and_then(|s| s.get("avoidance_intervals"))
            .and_then(|v| v.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|iv| Some((iv.get(0)?.as_f64()?, iv.get(1)?.as_f64()?)))
                    .collect()
            })
            .unwrap_or_default()
    }
}

fn constraint_infos(tel: &Csv, sc: Option<&Scenario>, summary: Option<&Value>) -> Vec<ConsInfo> {
    let mut known: Vec<ConsInfo> = Vec::new();
    if let Some(sc) = sc {
        let entries = sc.constraints.iter().copied().chain(
            sc.ground
                .iter()
                .filter(|g| g.cmd.op == ipc_types::GroundOp::AddConstraint.code())
                .map(|g| g.cmd.entry),
        );
        for e in entries {
            if known.iter().any(|k| k.name == e.name.as_str()) {
                continue;
            }
            known.push(ConsInfo {
                name: e.name.as_str().to_string(),
                celestial: Some(e.celestial.as_str().to_string()),
                body: Some(e.body.as_str().to_string()),
                half_angle: e.half_angle,
                max_time: e.max_time,
                ctype: ipc_types::ConstraintType::try_from(e.ctype)
                    .map(|t| t.as_str().to_string())
                    .unwrap_or_else(|_| "AVOID".into()),
            });
        }
    }
    let mut out = Vec::new();
    for h in &tel.header {
        let Some(name) = h.strip_prefix("sep_") else {
            continue;
        };
        if let Some(k) = known.iter().find(|k| k.name == name) {
            out.push(k.clone());
            continue;
        }
        let s = summary
            .and_then(|s| s.get("constraints"))
            .and_then(|c| c.get(name));
        let f = |k: &str| s.and_then(|s| s.get(k)).and_then(|v| v.as_f64());
        out.push(ConsInfo {
            name: name.to_string(),
            celestial: None,
            body: None,
            half_angle: f("half_angle_rad").unwrap_or(f64::NAN),
            max_time: f("max_time_s").unwrap_or(0.0),
            ctype: s
                .and_then(|s| s.get("type"))
                .and_then(|v| v.as_str())
                .unwrap_or("?")
                .to_string(),
        });
    }
    out
}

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

/// The columns of timing.csv a picture uses.
fn timing_rules() -> Vec<ColumnRule<'static>> {
    let mut rules = vec![ColumnRule {
        name: "task",
        text: Some(&["detect", "avoid", "acm", "ivp", "plant", "recorder"]),
        required: true,
    }];
    for name in ["wake_latency_us", "exec_us", "response_us"] {
        rules.push(ColumnRule {
            name,
            text: None,
            required: true,
        });
    }
    rules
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

/// Write every picture for the run directory `dir`; returns what was written.
/// The pictures every run gets, whatever its constraints: separations, margins, dynamics.
pub const STANDARD_PICTURES: [&str; 3] = ["separation.png", "margins.png", "dynamics.png"];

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
            pics.push(draw(sky(run, &ivp, &b))?);
        }
        for c in scframe_constraints(run) {
            pics.push(draw(scframe(run, &ivp, c))?);
        }
    }
    pics.push(draw(separation(run))?);
    pics.push(draw(margins(run))?);
    pics.push(draw(dynamics(run))?);
    if let Some(tm) = &run.timing {
        pics.push(draw(timing(run, tm))?);
    }
    Ok(pics)
}

// ---------------------------------------------------------------------------------------------------
// style

const CMT_LINE: RGBColor = RGBColor(60, 120, 220);
const ACM_LINE: RGBColor = RGBColor(0, 0, 0);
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
const SHADE: RGBColor = RGBColor(235, 235, 245);
const MODES: [&str; 5] = ["PASS", "ESCAPE", "CIRCULATE", "CLEAR", "GAP"];

fn mode_color(m: &str) -> RGBColor {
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

fn cone_color(run: &Run, name: &str) -> RGBColor {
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

/// Axis with explicit ticks: linear, logarithmic or symmetric-logarithmic (linear within ±c).
#[derive(Clone, Debug)]
pub(crate) struct Axis {
    lo: f64,
    hi: f64,
    scale: Scale,
    ticks: Vec<f64>,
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

    fn symlog(lo: f64, hi: f64, c: f64) -> Axis {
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

    fn fixed(lo: f64, hi: f64, ticks: Vec<f64>) -> Axis {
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
fn runs(pts: &[Option<(f64, f64)>], max_jump: f64) -> Vec<Vec<(f64, f64)>> {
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
fn thin(seg: &[(f64, f64)], n: usize) -> Vec<(f64, f64)> {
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
fn clip(seg: &[(f64, f64)], xr: &Range<f64>, yr: &Range<f64>) -> Vec<Vec<(f64, f64)>> {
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
fn clip_polygon(poly: &[(f64, f64)], xr: &Range<f64>, yr: &Range<f64>) -> Vec<(f64, f64)> {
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

/// Fill the inside of a projected cone edge lightly, when the projection keeps it a simple closed curve
/// around the inside (every edge point projected and the cone not containing the view's antipode).
fn fill_cone<DB: DrawingBackend>(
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

type XY =
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>;

/// Draw a polyline clipped to the chart's ranges, solid or dashed (`Some((dash, gap))` pixels).
fn polyline<DB: DrawingBackend>(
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

/// Is row `i` on the 2 s avoidance grid?
fn on_2s(t: f64) -> bool {
    let k = (t / 0.125).round() as i64;
    k % 16 == 0 && (t / 0.125 - k as f64).abs() < 1e-6
}

/// Draw a legend entry's mark at pixel `(x, y)` of a plain drawing area.
enum Mark {
    Line(RGBColor, u32),
    Dashed(RGBColor, u32),
    Dot(RGBColor),
    Start,
    End(RGBColor, bool),
    Band(RGBColor),
    Cross(RGBColor),
}

fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x: i32,
    y: i32,
    entries: &[(Mark, String)],
) -> DynResult<i32>
where
    DB::ErrorType: 'static,
{
    legend_sized(area, x, y, entries, 17, 22, 30)
}

/// Legend that fits the area's height: the normal size, else smaller type and spacing.
fn legend_fit<DB: DrawingBackend>(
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
    for (size, line, gap) in [(17, 22, 30), (15, 18, 25), (13, 15, 20)] {
        if n * gap + lines * line <= avail {
            return legend_sized(area, x, y, entries, size, line, gap);
        }
    }
    legend_sized(area, x, y, entries, 12, 13, 17)
}

/// Legend with a font size, a line step within an entry and a step between entries (pixels).
fn legend_sized<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x: i32,
    mut y: i32,
    entries: &[(Mark, String)],
    size: u32,
    line_step: i32,
    gap: i32,
) -> DynResult<i32>
where
    DB::ErrorType: 'static,
{
    for (m, text) in entries {
        let c = (x + 20, y);
        match m {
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

fn png_size(path: &Path) -> Option<(u32, u32)> {
    let b = std::fs::read(path).ok()?;
    if b.len() < 24 || &b[..8] != b"\x89PNG\r\n\x1a\n" || &b[12..16] != b"IHDR" {
        return None;
    }
    let w = u32::from_be_bytes([b[16], b[17], b[18], b[19]]);
    let h = u32::from_be_bytes([b[20], b[21], b[22], b[23]]);
    Some((w, h))
}

/// Width and height from a PNG file's IHDR (None if not a PNG).
pub fn png_dimensions(path: &Path) -> Option<(u32, u32)> {
    png_size(path)
}

// ---------------------------------------------------------------------------------------------------
// projection

/// Azimuthal-equidistant projection about `n`: a direction at angle ρ from `n` lands at distance ρ (deg)
/// from the origin, in the direction of its tangent component; `e1 × e2 = n` (looking at the sphere
/// from outside along −n).
struct Proj {
    n: Vec3,
    e1: Vec3,
    e2: Vec3,
}

impl Proj {
    fn new(n: Vec3, up: &[Vec3]) -> Proj {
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

    fn xy(&self, p: &Vec3) -> Option<(f64, f64)> {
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

fn in_view(p: (f64, f64), xr: &Range<f64>, yr: &Range<f64>) -> bool {
    p.0 >= xr.start && p.0 <= xr.end && p.1 >= yr.start && p.1 <= yr.end
}

// ---------------------------------------------------------------------------------------------------
// sky_<body>.png

const SKY_W: u32 = 1500;
const SKY_H: u32 = 1060;
const SKY_CHART: u32 = 1000;
const SKY_TITLE: u32 = 60;
const SKY_MARGIN: u32 = 15;
const SKY_XLAB: u32 = 55;
const SKY_YLAB: u32 = 70;

/// Projected points of a path or curve, `None` where not projectable.
type Projected = Vec<Option<(f64, f64)>>;

struct PathSet {
    cmt: Vec<Option<(f64, f64)>>,
    acm: Vec<Option<(f64, f64)>>,
}

/// Both paths' rows projected; `f(q, t)` gives the unit vector to project for a row.
fn project_paths(run: &Run, proj: &Proj, f: &dyn Fn(&[f64; 4], f64) -> Option<Vec3>) -> PathSet {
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

fn mean_dir(vs: impl Iterator<Item = Vec3>) -> Option<Vec3> {
    let mut s = Vec3::zeros();
    let mut n = 0usize;
    for v in vs {
        s += v;
        n += 1;
    }
    (n > 0 && s.norm() > 1e-6 * n as f64).then(|| s.normalize())
}

/// Draw both paths, dots, start/end markers into a chart.
fn draw_paths<DB: DrawingBackend>(
    chart: &mut ChartContext<
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    run: &Run,
    ps: &PathSet,
    jump: f64,
) -> DynResult<()>
where
    DB::ErrorType: 'static,
{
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
            EmptyElement::at(p)
                + Rectangle::new([(-5, -5), (5, 5)], RGBColor(214, 39, 40).filled()),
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

fn path_legend() -> Vec<(Mark, String)> {
    let mut v = vec![
        (Mark::Line(ACM_LINE, 1), "ACM command (thin)".to_string()),
        (Mark::Line(CMT_LINE, 4), "CMT command (thick)".to_string()),
    ];
    for m in &MODES[..4] {
        v.push((Mark::Dot(mode_color(m)), format!("CMT every 2 s, mode {m}")));
    }
    v.push((Mark::Start, "start".into()));
    v.push((Mark::End(RGBColor(214, 39, 40), true), "CMT end".into()));
    v.push((Mark::End(ACM_LINE, false), "ACM end".into()));
    v
}

fn summary_cons<'a>(run: &'a Run, name: &str) -> Option<&'a Value> {
    run.summary.as_ref()?.get("constraints")?.get(name)
}

fn margin_text(run: &Run, c: &ConsInfo) -> String {
    let s = summary_cons(run, &c.name);
    let m = s
        .and_then(|s| s.get("min_margin_rad"))
        .and_then(|v| v.as_f64());
    let ti = s
        .and_then(|s| s.get("max_time_inside_s"))
        .and_then(|v| v.as_f64());
    let mut out = match m {
        Some(m) => format!("min margin {:+.2} mrad", m * 1e3),
        None => "min margin n/a".into(),
    };
    if c.max_time > 0.0 {
        if let Some(ti) = ti {
            out += &if ti <= c.max_time {
                format!(
                    "\ninside {} of {} s ({} s spare)",
                    fmt_num(ti),
                    fmt_num(c.max_time),
                    fmt_num(c.max_time - ti)
                )
            } else {
                format!(
                    "\ninside {} s, over T = {} s",
                    fmt_num(ti),
                    fmt_num(c.max_time)
                )
            };
        }
    }
    if let Some(d) = s
        .and_then(|s| s.get("demoted_at_s"))
        .and_then(|v| v.as_f64())
    {
        out += &format!("\ndemoted to DETECT at {} s", fmt_num(d));
    }
    out
}

fn sky(run: &Run, ivp: &Ivp, body: &str) -> DynResult<Picture> {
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

// ---------------------------------------------------------------------------------------------------
// scframe_<constraint>.png

fn scframe(run: &Run, ivp: &Ivp, c: &ConsInfo) -> DynResult<Picture> {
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

// ---------------------------------------------------------------------------------------------------
// time plots

const WIDE_W: u32 = 1500;
/// Buckets of the min/max envelope of time series (about one per two pixels).
const ENVELOPE: usize = 600;
/// Width of the legend column beside time plots.
const LEGEND_W: u32 = 380;

fn shade_intervals<DB: DrawingBackend, Y: Ranged<ValueType = f64>>(
    chart: &mut ChartContext<DB, Cartesian2d<plotters::coord::types::RangedCoordf64, Y>>,
    run: &Run,
    y0: f64,
    y1: f64,
) -> DynResult<()>
where
    DB::ErrorType: 'static,
{
    for (a, b) in run.avoidance_intervals() {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(a, y0), (b, y1)],
            SHADE.mix(0.6).filled(),
        )))?;
    }
    Ok(())
}

fn series_runs(t: &[f64], y: &[f64], f: impl Fn(f64) -> f64) -> Vec<Vec<(f64, f64)>> {
    let pts: Vec<Option<(f64, f64)>> = t
        .iter()
        .zip(y)
        .map(|(&t, &y)| (t.is_finite() && y.is_finite()).then(|| (t, f(y))))
        .collect();
    runs(&pts, f64::INFINITY)
}

fn separation(run: &Run) -> DynResult<Picture> {
    let sep_deg: Vec<f64> = run
        .cmt_q
        .iter()
        .zip(&run.acm_q)
        .map(|(c, a)| match (c, a) {
            (Some(c), Some(a)) => attitude_angle(&rot(c), &rot(a)).to_degrees(),
            _ => f64::NAN,
        })
        .collect();
    let dur = run.duration();
    let ymax = sep_deg
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let ymax = if ymax > 0.0 { ymax * 1.1 } else { 1.0 };
    let (w, h) = (WIDE_W, 860);
    let file = "separation.png".to_string();
    let title = format!(
        "{}: angle between ACM's and CMT's commanded attitude, and CMT's mode",
        run.name
    );
    let path = run.dir.join(&file);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(50);
        top.draw_text(&title, &bold(24), (20, 14))?;
        let (upper, lower) = rest.split_vertically(560);
        let mut chart = ChartBuilder::on(&upper)
            .margin(15)
            .margin_right(45)
            .x_label_area_size(40)
            .y_label_area_size(150)
            .build_cartesian_2d(0.0..dur, 0.0..ymax)?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(242, 242, 242))
            .x_desc("t (s)")
            .y_desc("ACM–CMT attitude angle (deg)")
            .label_style(font(16))
            .axis_desc_style(font(18))
            .draw()?;
        shade_intervals(&mut chart, run, 0.0, ymax)?;
        for seg in series_runs(&run.t, &sep_deg, |y| y) {
            chart.draw_series(LineSeries::new(
                envelope(&seg, ENVELOPE),
                CMT_LINE.stroke_width(3),
            ))?;
        }
        // peak annotation
        if let Some((i, m)) = sep_deg
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
        {
            if *m > 0.0 {
                chart.draw_series(std::iter::once(Text::new(
                    format!("max {} deg at t = {} s", fmt_num(*m), fmt_num(run.t[i])),
                    (run.t[i], *m),
                    font(17).pos(text_anchor::Pos::new(
                        text_anchor::HPos::Left,
                        text_anchor::VPos::Bottom,
                    )),
                )))?;
            }
        }
        let (tl, leg) = lower.split_vertically(190);
        timeline(&tl, run, dur)?;
        let mut ent: Vec<(Mark, String)> = MODES
            .iter()
            .filter(|m| **m != "GAP" || run.modes.iter().any(|x| x == *m))
            .map(|m| (Mark::Band(mode_color(m)), m.to_string()))
            .collect();
        ent.push((
            Mark::Band(RGBColor(90, 90, 90)),
            "ACM rows: imminent (any type) / beyond limits".into(),
        ));
        ent.push((Mark::Band(SHADE), "avoidance engaged (shaded)".into()));
        // legend in one row
        let mut x = 100;
        for e in &ent {
            legend(&leg, x, 25, std::slice::from_ref(e))?;
            let tw = leg.estimate_text_size(&e.1, &font(17))?.0 as i32;
            x += 52 + tw + 30;
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: w,
        height: h,
        title,
    })
}

/// Mode and ACM-illegal bands over time.
fn timeline<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, run: &Run, dur: f64) -> DynResult<()>
where
    DB::ErrorType: 'static,
{
    // rows from the bottom: ACM unrealizable, ACM imminent, CMT mode
    let names = ["ACM unrealizable", "ACM imminent", "CMT mode"];
    let yaxis = Axis::fixed(0.0, 3.0, vec![0.5, 1.5, 2.5]);
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .margin_right(45)
        .x_label_area_size(40)
        .y_label_area_size(150)
        .build_cartesian_2d(0.0..dur, yaxis)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("t (s)")
        .x_label_formatter(&tick)
        .y_label_formatter(&|v: &f64| names[(*v as usize).min(2)].to_string())
        .label_style(font(15))
        .axis_desc_style(font(17))
        .draw()?;
    let dt = 0.125;
    let n = run.t.len();
    // runs of rows where `key` is equal; draws `color(key)` when it is Some
    let mut bands = |row: f64, key: &dyn Fn(usize) -> Option<RGBColor>| -> DynResult<()> {
        let mut i = 0;
        while i < n {
            let k = key(i);
            let mut j = i + 1;
            while j < n && key(j) == k {
                j += 1;
            }
            if let Some(c) = k {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(run.t[i], row + 0.12), (run.t[j - 1] + dt, row + 0.88)],
                    c.filled(),
                )))?;
            }
            i = j;
        }
        Ok(())
    };
    bands(2.0, &|i| Some(mode_color(&run.modes[i])))?;
    let imm = run.tel.col("imminent");
    let dynv = run.tel.col("dynamic_violation");
    let grey = RGBColor(90, 90, 90);
    bands(1.0, &|i| {
        imm.get(i).is_some_and(|v| *v > 0.0).then_some(grey)
    })?;
    bands(0.0, &|i| {
        dynv.get(i).is_some_and(|v| *v > 0.0).then_some(grey)
    })?;
    Ok(())
}

fn margins(run: &Run) -> DynResult<Picture> {
    let dur = run.duration();
    let mut series = Vec::new();
    let (mut lo, mut hi) = (-1.0f64, 1.0f64);
    for c in &run.cons {
        let sep = run.tel.col(&format!("sep_{}", c.name));
        let m: Vec<f64> = sep.iter().map(|s| (s - c.half_angle) * 1e3).collect();
        for v in m.iter().filter(|v| v.is_finite()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        series.push((c, m));
    }
    let linthresh = 1.0;
    let pad = |v: f64| v * 1.6;
    let yaxis = Axis::symlog(pad(lo), pad(hi), linthresh);
    let timed: Vec<&ConsInfo> = run.cons.iter().filter(|c| c.max_time > 0.0).collect();
    let (w, h) = (WIDE_W, if timed.is_empty() { 760 } else { 1160 });
    let file = "margins.png".to_string();
    let title = format!(
        "{}: constraint margins (separation − Θ, CMT attitude) and timed accumulators",
        run.name
    );
    let path = run.dir.join(&file);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(50);
        top.draw_text(&title, &bold(24), (20, 14))?;
        let (upper, lower) = rest.split_vertically(700);
        let (plot_a, leg_a) = upper.split_horizontally(w - LEGEND_W);
        let mut chart = ChartBuilder::on(&plot_a)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(100)
            .build_cartesian_2d(0.0..dur, yaxis.clone())?;
        chart
            .configure_mesh()
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(242, 242, 242))
            .x_desc("t (s)")
            .y_desc("separation − Θ (mrad, symmetric log; linear within ±1)")
            .y_label_formatter(&|v: &f64| {
                if *v == 0.0 {
                    "0".into()
                } else {
                    fmt_num(*v)
                }
            })
            .label_style(font(16))
            .axis_desc_style(font(17))
            .draw()?;
        shade_intervals(&mut chart, run, yaxis.lo, yaxis.hi)?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (dur, 0.0)],
            RGBColor(214, 39, 40).stroke_width(2),
        )))?;
        let mut ent = Vec::new();
        for (c, m) in &series {
            let col = cone_color(run, &c.name);
            let wdt = if c.ctype == "AVOID" { 3 } else { 2 };
            for seg in series_runs(&run.t, m, |y| y) {
                let seg = envelope(&seg, ENVELOPE);
                if c.ctype == "AVOID" {
                    chart.draw_series(LineSeries::new(seg, col.stroke_width(wdt)))?;
                } else {
                    chart.draw_series(DashedLineSeries::new(seg, 10, 6, col.stroke_width(wdt)))?;
                }
            }
            let mark = if c.ctype == "AVOID" {
                Mark::Line(col, wdt)
            } else {
                Mark::Dashed(col, wdt)
            };
            ent.push((
                mark,
                format!("{}: {}\n{}", c.name, c.describe(), margin_text(run, c)),
            ));
        }
        ent.push((
            Mark::Line(RGBColor(214, 39, 40), 2),
            "cone edge (0)".to_string(),
        ));
        ent.push((Mark::Band(SHADE), "avoidance engaged".to_string()));
        legend_fit(&leg_a, 5, 30, &ent)?;
        if !timed.is_empty() {
            let (plot_b, leg_b) = lower.split_horizontally(w - LEGEND_W);
            let tmax = timed.iter().map(|c| c.max_time).fold(0.0, f64::max).max(
                timed
                    .iter()
                    .flat_map(|c| run.tel.col(&format!("tacc_{}", c.name)).iter().copied())
                    .filter(|v| v.is_finite())
                    .fold(0.0, f64::max),
            );
            let mut chart = ChartBuilder::on(&plot_b)
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(100)
                .build_cartesian_2d(0.0..dur, 0.0..tmax * 1.15)?;
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .light_line_style(RGBColor(242, 242, 242))
                .x_desc("t (s)")
                .y_desc("time inside, accumulator (s)")
                .label_style(font(16))
                .axis_desc_style(font(17))
                .draw()?;
            let mut ent = Vec::new();
            for c in &timed {
                let col = cone_color(run, &c.name);
                let acc = run.tel.col(&format!("tacc_{}", c.name));
                for seg in series_runs(&run.t, acc, |y| y) {
                    chart.draw_series(LineSeries::new(
                        envelope(&seg, ENVELOPE),
                        col.stroke_width(3),
                    ))?;
                }
                chart.draw_series(DashedLineSeries::new(
                    vec![(0.0, c.max_time), (dur, c.max_time)],
                    12,
                    8,
                    col.stroke_width(2),
                ))?;
                let peak = acc
                    .iter()
                    .copied()
                    .filter(|v| v.is_finite())
                    .fold(0.0, f64::max);
                ent.push((
                    Mark::Line(col, 3),
                    format!(
                        "t_acc {} (max {} s)\nlimit T = {} s",
                        c.name,
                        fmt_num(peak),
                        fmt_num(c.max_time)
                    ),
                ));
            }
            legend_fit(&leg_b, 5, 30, &ent)?;
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: w,
        height: h,
        title,
    })
}

fn dynamics(run: &Run) -> DynResult<Picture> {
    let dur = run.duration();
    let rr = run.tel.col("rate_ratio");
    let ar = run.tel.col("accel_ratio");
    // ACM's ratios under the scenario's limits and the row's controller
    let (acm_r, acm_a): (Vec<f64>, Vec<f64>) = match &run.scenario {
        Some(sc) => {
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
        None => (Vec::new(), Vec::new()),
    };
    let (w, h) = (WIDE_W, 1000);
    let file = "dynamics.png".to_string();
    let title = format!(
        "{}: commanded rate and acceleration, ellipsoid norm (1 = on the surface)",
        run.name
    );
    let path = run.dir.join(&file);
    let clip = 2.0;
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(50);
        top.draw_text(&title, &bold(24), (20, 14))?;
        let panels = rest.split_evenly((2, 1));
        for (k, (area, (cmt, acm, what))) in panels
            .iter()
            .zip([(rr, &acm_r, "rate"), (ar, &acm_a, "acceleration")])
            .enumerate()
        {
            let (plot, leg) = area.split_horizontally(w - LEGEND_W);
            let maxv = cmt
                .iter()
                .chain(acm.iter())
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
            let ymax = (maxv * 1.08).clamp(1.15, clip);
            let mut chart = ChartBuilder::on(&plot)
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(90)
                .build_cartesian_2d(0.0..dur, 0.0..ymax)?;
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .light_line_style(RGBColor(242, 242, 242))
                .x_desc("t (s)")
                .y_desc(format!("{what} ellipsoid norm (–)"))
                .label_style(font(16))
                .axis_desc_style(font(17))
                .draw()?;
            shade_intervals(&mut chart, run, 0.0, ymax)?;
            chart.draw_series(DashedLineSeries::new(
                vec![(0.0, 1.0), (dur, 1.0)],
                12,
                8,
                RGBColor(214, 39, 40).stroke_width(2),
            ))?;
            for seg in series_runs(&run.t, cmt, |y| y.min(ymax)) {
                chart.draw_series(LineSeries::new(
                    envelope(&seg, ENVELOPE),
                    CMT_LINE.stroke_width(3),
                ))?;
            }
            for seg in series_runs(&run.t, acm, |y| y.min(ymax)) {
                chart.draw_series(LineSeries::new(
                    envelope(&seg, ENVELOPE),
                    ACM_LINE.stroke_width(1),
                ))?;
            }
            let cmax = cmt
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
            let amax = acm
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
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
            ent.push((
                Mark::Dashed(RGBColor(214, 39, 40), 2),
                "ellipsoid surface (1.0)".into(),
            ));
            if k == 0 {
                ent.push((Mark::Band(SHADE), "avoidance engaged".into()));
            }
            legend_fit(&leg, 5, 30, &ent)?;
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: w,
        height: h,
        title,
    })
}

// ---------------------------------------------------------------------------------------------------
// timing.png

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Microseconds, short: whole numbers from 10 µs on.
fn fmt_us(x: f64) -> String {
    if x >= 10.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.1}")
    }
}

fn timing(run: &Run, tm: &Csv) -> DynResult<Picture> {
    let tasks_all = tm.text("task");
    let mut tasks: Vec<String> = Vec::new();
    for t in tasks_all {
        if !tasks.contains(t) {
            tasks.push(t.clone());
        }
    }
    let order = ["detect", "avoid", "acm", "ivp", "plant", "recorder"];
    tasks.sort_by_key(|t| order.iter().position(|o| o == t).unwrap_or(order.len()));
    let metrics = [
        ("wake_latency_us", "wake-up latency"),
        ("exec_us", "execution"),
        ("response_us", "response"),
    ];
    let speed = run
        .summary
        .as_ref()
        .and_then(|s| s.get("speed"))
        .and_then(|v| v.as_f64())
        .unwrap_or(1.0);
    let period_us = 125_000.0 / speed;
    let (w, h) = (WIDE_W, 70 + 300 * tasks.len().max(1) as u32);
    let file = "timing.png".to_string();
    let title = format!(
        "{}: task timing of the multi-process run (speed {}×, detection period {} µs)",
        run.name,
        fmt_num(speed),
        fmt_num(period_us)
    );
    let path = run.dir.join(&file);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(60);
        top.draw_text(&title, &bold(24), (20, 16))?;
        let cells = rest.split_evenly((tasks.len().max(1), metrics.len()));
        for (ti, task) in tasks.iter().enumerate() {
            let deadline = if task == "avoid" {
                16.0 * period_us
            } else {
                period_us
            };
            for (mi, (col, label)) in metrics.iter().enumerate() {
                let area = &cells[ti * metrics.len() + mi];
                let data = tm.col(col);
                let mut v: Vec<f64> = tasks_all
                    .iter()
                    .zip(data)
                    .filter(|(t, x)| *t == task && x.is_finite())
                    .map(|(_, x)| *x)
                    .collect();
                let total = v.len();
                // zero times (cycles that did not run) have no place on a log axis: counted in the caption
                v.retain(|x| *x > 0.0);
                let zeros = total - v.len();
                v.sort_by(|a, b| a.total_cmp(b));
                let cap = format!("{task} {label}");
                if v.is_empty() {
                    area.draw_text(&format!("{cap}: no samples"), &font(17), (40, 40))?;
                    continue;
                }
                let (mn, mx) = (v[0], v[v.len() - 1]);
                let show_deadline = *col == "response_us";
                let hi_x = if show_deadline {
                    mx.max(deadline * 1.2)
                } else {
                    mx * 1.5
                };
                let lo_x = (mn / 1.5).max(0.01);
                let nb = 40usize;
                let (l0, l1) = (lo_x.ln(), hi_x.ln());
                let mut counts = vec![0usize; nb];
                for x in &v {
                    let k = (((x.ln() - l0) / (l1 - l0)) * nb as f64).floor() as isize;
                    counts[k.clamp(0, nb as isize - 1) as usize] += 1;
                }
                let cmax = *counts.iter().max().unwrap_or(&1) as f64;
                let xaxis = Axis::log(lo_x, hi_x);
                let yaxis = Axis::log(0.7, (cmax * 2.0).max(10.0));
                let p50 = percentile(&v, 50.0);
                let p99 = percentile(&v, 99.0);
                let mut chart = ChartBuilder::on(area)
                    .margin(10)
                    .margin_right(20)
                    .caption(
                        format!(
                            "{cap}: p50 {}, p99 {}, max {} µs (n {}{})",
                            fmt_us(p50),
                            fmt_us(p99),
                            fmt_us(mx),
                            v.len(),
                            if zeros > 0 {
                                format!(" + {zeros} zero")
                            } else {
                                String::new()
                            },
                        ),
                        font(15),
                    )
                    .x_label_area_size(40)
                    .y_label_area_size(60)
                    .build_cartesian_2d(xaxis, yaxis)?;
                chart
                    .configure_mesh()
                    .x_label_formatter(&tick)
                    .y_label_formatter(&tick)
                    .light_line_style(RGBColor(242, 242, 242))
                    .x_desc("µs (log)")
                    .y_desc("cycles (log)")
                    .label_style(font(13))
                    .axis_desc_style(font(14))
                    .draw()?;
                chart.draw_series(counts.iter().enumerate().filter(|(_, c)| **c > 0).map(
                    |(k, c)| {
                        let a = (l0 + (l1 - l0) * k as f64 / nb as f64).exp();
                        let b = (l0 + (l1 - l0) * (k + 1) as f64 / nb as f64).exp();
                        Rectangle::new([(a, 0.7), (b, *c as f64)], CMT_LINE.filled())
                    },
                ))?;
                for (x, c, name) in [
                    (p50, RGBColor(30, 160, 50), "p50"),
                    (p99, RGBColor(255, 140, 0), "p99"),
                ] {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(x, 0.7), (x, cmax * 2.0)],
                        c.stroke_width(2),
                    )))?;
                    chart.draw_series(std::iter::once(Text::new(
                        name,
                        (x, cmax * 1.6),
                        font(13).color(&c),
                    )))?;
                }
                if show_deadline {
                    chart.draw_series(DashedLineSeries::new(
                        vec![(deadline, 0.7), (deadline, cmax * 2.0)],
                        8,
                        5,
                        RGBColor(214, 39, 40).stroke_width(2),
                    ))?;
                    chart.draw_series(std::iter::once(Text::new(
                        "deadline",
                        (deadline, cmax * 1.2),
                        font(13)
                            .color(&RGBColor(214, 39, 40))
                            .pos(text_anchor::Pos::new(
                                text_anchor::HPos::Right,
                                text_anchor::VPos::Top,
                            )),
                    )))?;
                }
            }
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: w,
        height: h,
        title,
    })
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

    #[test]
    fn numbers_print_short() {
        assert_eq!(fmt_num(568.75), "568.75");
        assert_eq!(fmt_num(30.0), "30");
        assert_eq!(fmt_num(0.0005), "5.000e-4");
        assert_eq!(tick(&200.0), "200");
        assert_eq!(tick(&20000.0), "20k");
        assert_eq!(tick(&0.5), "0.5");
    }

    #[test]
    fn two_second_grid() {
        assert!(on_2s(0.0) && on_2s(2.0) && on_2s(1200.0));
        assert!(!on_2s(0.125) && !on_2s(1.875));
    }
}
