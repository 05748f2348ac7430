//! Reading a run directory: `telemetry.csv`, `summary.json`, `events.jsonl`, `scenario.toml` and
//! `timing.csv`, strictly (an error names the file, the line and the column).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use cmt_ivp::Ivp;
use cmt_math::{v3, Vec3};
use serde_json::Value;

use super::style::fmt_num;
use super::PlotError;
use crate::scenario::Scenario;

/// The values of telemetry's `mode` column.
pub(super) const MODES: [&str; 5] = ["PASS", "ESCAPE", "CIRCULATE", "CLEAR", "GAP"];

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

    pub(super) fn vec3(&self, prefix: &str) -> Vec<Option<[f64; 3]>> {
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
    pub(super) cmt_q: Vec<Option<[f64; 4]>>,
    pub(super) acm_q: Vec<Option<[f64; 4]>>,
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

    pub(super) fn ivp(&self) -> Option<Ivp> {
        let sc = self.scenario.as_ref()?;
        Ivp::new(sc.inertial.clone(), sc.body.clone()).ok()
    }

    pub(super) fn body_dir(&self, name: &str) -> Option<Vec3> {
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

    pub(super) fn duration(&self) -> f64 {
        self.summary
            .as_ref()
            .and_then(|s| s.get("duration_s"))
            .and_then(|v| v.as_f64())
            .unwrap_or_else(|| self.t.last().copied().unwrap_or(0.0) + 0.125)
    }

    pub(super) fn avoidance_intervals(&self) -> Vec<(f64, f64)> {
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

    /// A constraint's results from summary.json for a legend: its least margin, its time inside
    /// against T (timed), when it was demoted.
    pub(super) fn margin_text(&self, c: &ConsInfo) -> String {
        let s = self
            .summary
            .as_ref()
            .and_then(|s| s.get("constraints")?.get(&c.name));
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
