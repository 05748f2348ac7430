//! Scenario files (TOML): loading and validation.
//!
//! The base schema is the one of `INTERFACES.md` (the contract); this module reads it, checks every
//! value and converts the file's units (degrees, deg/s, deg/s², milliradians) to the radians used
//! everywhere inside. Every problem is a [`ScenarioError`] that reads `PATH:LINE:COL: KEY: message`, KEY
//! being the dotted path of the offending key (`constraint[2].half_angle_deg`,
//! `limits.RCS.rate_deg_s[1]`; indices count from 0 in file order). Loading never panics.
//!
//! # Rules and extensions beyond INTERFACES.md
//!
//! General:
//! - The file is a regular file of at most 4 MiB ([`MAX_SCENARIO_BYTES`]); `name` is printable text
//!   of at most 100 characters; `duration_s` is in (0, 86400] s ([`MAX_DURATION_S`]).
//! - One validation: after its own checks the loader runs those of the services (ACM's planner, the
//!   plant's configuration, IVP's tables, CMT's table, ellipsoid and parameter ranges) and reports
//!   their errors at the key concerned, so `validate` rejects exactly what `sim` and `run` would.
//!   Numbers in messages are printed short ([`ipc_types::compact`]: `1e308`).
//! - Unknown keys are errors everywhere (with a "did you mean" for near misses), so a misspelt optional
//!   key never silently falls back to its default.
//! - Numbers may be written as TOML integers or floats; `inf` and `nan` are rejected.
//! - Directions and quaternions must have exactly 3 / 4 finite numbers and must not be zero
//!   (norm < 1e-12); they are normalised.
//! - Names (`name`, `celestial`, `body`, vector names) follow [`ipc_types::Name`]: 1–23 bytes of
//!   letters, digits, `_ - .` and space. Inertial vector names are unique among inertial vectors, body
//!   vector names among body vectors, constraint names among constraints.
//! - At most 16 inertial and 16 body vectors (message capacity), at least one of each; at most 10
//!   constraints.
//! - `[limits]` ellipsoid semi-axes: rate in [1e-4, 90] deg/s, acceleration in [1e-6, 90] deg/s²
//!   (`cmt_core::table::validate_ellipsoids`, also for the ground command `ellipsoid`).
//!
//! `[[constraint]]`:
//! - `max_time_s` (default 0 = hard cone), `decay_rate` (default 0), `type` (default `"AVOID"`) and
//!   `drop_keep` (default `"KEEP"`) are optional, with the defaults of the ground command `add`.
//!   `sun` defaults to true exactly when `celestial` is named `"SUN"`.
//! - Every entry is checked by the constraint table's own rules (`cmt_core::table::Table::add`):
//!   unknown vector names, duplicate names, Θ ∉ (0, 180) deg, negative T or R, an 11th entry.
//! - `type`, `drop_keep` and `limits.controller` are exact upper case (`AVOID`, not `avoid`).
//!
//! `[[inertial_vector]]`: exactly one of
//! - `direction = [x, y, z]` with optional `angular_velocity_deg_s = [x, y, z]` (deg/s, inertial axis
//!   times rate, each component at most 360 deg/s; absent or zero: fixed direction), or
//! - `table = [{ t_s = 0.0, direction = [..] }, …]` (or `[[inertial_vector.table]]` sub-tables): at
//!   least one knot, `t_s` ≥ 0 s and strictly increasing, consecutive directions not opposite;
//!   interpolated along great circles, held before the first and after the last knot.
//!   `angular_velocity_deg_s` is not allowed with `table`.
//!
//! `[[acm.segment]]` (zero or more; after the last one ACM holds), `kind` is one of:
//! - Rates and accelerations of every segment are at most 360 deg/s and 360 deg/s² ([`MAX_RATE_DEG_S`]).
//! - `slew`: `to` (quaternion), `max_rate_deg_s` > 0, `max_accel_deg_s2` > 0.
//! - `hold`: `duration_s` > 0.
//! - `point`: rest-to-rest slew bringing body vector `body` (a `[[body_vector]]` name) onto an inertial
//!   direction: `target` (an `[[inertial_vector]]` name, its direction at t = 0 is used) or
//!   `target_direction = [x, y, z]` (exactly one of the two); `max_rate_deg_s` > 0,
//!   `max_accel_deg_s2` > 0.
//! - `scan`: constant body rate `rate_deg_s = [x, y, z]` (deg/s) for `duration_s` > 0 s; optional
//!   `accel_deg_s2` ≥ 0 (deg/s², default 0: the rate steps, which provokes a dynamic violation).
//!
//! `[cmt]` (optional): tuning parameters, keys exactly the `ipc_types::ParamId` names, starting from
//! `CmtParams::default()` and each range-checked by `cmt_core::table::set_param` (the check ground
//! commands meet; e.g. `drop_timeout_s` in [0.125, 86400] s):
//! `k_gain` (1/s), `lookahead_s` (s), `goal_margin_mrad`, `keep_margin_mrad`, `follow_margin_mrad`
//! (mrad), `timed_margin_s` (s), `merge_angle_mrad`, `goal_tolerance_mrad` (mrad), `drop_timeout_s`
//! (s), `radial_gain` (1/s). `_mrad` values are milliradians in the file and radians in
//! [`CmtParams`]. Order in the file does not matter (parameters that are checked against each other,
//! like `follow_margin_mrad` > `keep_margin_mrad`, are applied in whatever order succeeds).
//!
//! `[plant]` (optional; without it there is no plant): `enabled` (default true), `inertia_kg_m2 = [3]`
//! (kg·m²), `bandwidth_rad_s` (rad/s), `damping` (ratio), `torque_limit_rwa_nm = [3]`,
//! `torque_limit_rcs_nm = [3]` (N·m); every number finite and > 0, and the plant model's own checks
//! (a rigid body's inertia, a bandwidth its 25 sub-steps per cycle keep stable); absent keys keep the
//! plant's defaults ([`PlantSection`] has `None` for them).
//!
//! `[[ground_command]]` (optional): `t_s` (s, 0 ≤ t_s ≤ duration_s), `command` (text in the syntax of
//! [`crate::ground`], checked for syntax and converted here; whether CMT accepts it is decided when it
//! runs), optional `expect = "accept" | "reject"` (what the scenario's author expects CMT to answer).
//! Commands are sorted by `t_s`, stably (same-time commands keep file order).
//!
//! `[[fault]]` (optional): `t_s` (s, 0 ≤ t_s ≤ duration_s) and `fault` (text in the syntax of
//! [`crate::faults`], e.g. `"kill avoid"`, `"drop acm 5"`, `"corrupt ivp nan 3"`), sorted by `t_s`.

use std::borrow::Cow;
use std::fmt;
use std::ops::Range;
use std::path::Path;

use cmt_acm::{Acm, Segment, Where as AcmWhere};
use cmt_core::table::{
    set_param, validate_ellipsoids, validate_limits, NameLists, Table, TableError,
};
use cmt_ivp::InertialModel;
use ipc_types::{
    compact, CmtParams, ConstraintEntry, ConstraintType, Controller, DropKeep, Ellipsoids,
    GroundCommand, Limits, Name, ParamId, MAX_BODY, MAX_CONSTRAINTS, MAX_INERTIAL,
};
use toml::de::{DeArray, DeTable, DeValue};
use toml::Spanned;

use crate::ground::{closest, deg_to_rad, did_you_mean, param_to_si, parse_ground_str};

/// A problem with a scenario file: where (file, line, column, key) and what.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioError {
    /// The file as given for messages.
    pub path: String,
    /// 1-based line, 0 when unknown (the file could not be read).
    pub line: usize,
    /// 1-based column (characters), 0 when unknown.
    pub col: usize,
    /// Dotted key path, e.g. `constraint[2].half_angle_deg`; `syntax` for TOML syntax errors, `file` for
    /// I/O errors.
    pub key: String,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(
                f,
                "{}:{}:{}: {}: {}",
                self.path, self.line, self.col, self.key, self.message
            )
        } else {
            write!(f, "{}: {}: {}", self.path, self.key, self.message)
        }
    }
}

impl std::error::Error for ScenarioError {}

/// The `[plant]` section as written; `None` keeps the plant model's default.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlantSection {
    pub enabled: bool,
    /// Principal inertia, kg·m².
    pub inertia_kg_m2: Option<[f64; 3]>,
    /// Controller bandwidth, rad/s.
    pub bandwidth_rad_s: Option<f64>,
    /// Controller damping ratio.
    pub damping: Option<f64>,
    /// Per-axis torque limit with reaction wheels, N·m.
    pub torque_limit_rwa_nm: Option<[f64; 3]>,
    /// Per-axis torque limit with thrusters, N·m.
    pub torque_limit_rcs_nm: Option<[f64; 3]>,
}

/// A ground command to send at a scenario time.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedGround {
    /// Send time, s from start.
    pub t_s: f64,
    /// The command as written.
    pub text: String,
    pub cmd: GroundCommand,
    /// The author's expectation: `Some(true)` accept, `Some(false)` reject.
    pub expect: Option<bool>,
    /// Line of the `command` key in the file.
    pub line: usize,
}

/// A fault to inject at a scenario time (`[[fault]]`: `t_s`, `fault` = text in the syntax of
/// [`crate::faults`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TimedFault {
    pub t_s: f64,
    pub text: String,
    pub spec: crate::faults::FaultSpec,
}

/// A validated scenario, SI units (rad, rad/s, rad/s², s).
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub duration_s: f64,
    /// Both ellipsoid sets (rad/s, rad/s²) and the controller active at start.
    pub limits: Limits,
    /// Inertial vectors by name, file order.
    pub inertial: Vec<(String, InertialModel)>,
    /// Body vectors by name, file order, unit length.
    pub body: Vec<(String, [f64; 3])>,
    /// The constraint table at start, file order (each accepted by `Table::add`).
    pub constraints: Vec<ConstraintEntry>,
    /// ACM's attitude at t = 0, `[q1, q2, q3, q4]` inertial-to-body, unit length.
    pub acm_initial: [f64; 4],
    pub segments: Vec<Segment>,
    pub params: CmtParams,
    /// `Some` when the file has a `[plant]` section.
    pub plant: Option<PlantSection>,
    /// Timed ground commands, sorted by time (stable).
    pub ground: Vec<TimedGround>,
    /// The fault timeline, sorted by time (stable).
    pub faults: Vec<TimedFault>,
    /// The text of the file, for copying into run directories.
    pub source: String,
}

impl Scenario {
    /// Read and validate a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let shown = path.display().to_string();
        let text = read_input(path).map_err(|message| ScenarioError {
            path: shown.clone(),
            line: 0,
            col: 0,
            key: "file".into(),
            message,
        })?;
        Scenario::from_str(&text, &shown)
    }

    /// Validate scenario text; `path` only names the file in messages.
    #[allow(clippy::should_implement_trait)]
    pub fn from_str(text: &str, path: &str) -> Result<Scenario, ScenarioError> {
        let cx = Cx { path, text };
        parse(&cx)
    }

    /// Inertial vector names, file order.
    pub fn inertial_names(&self) -> Vec<String> {
        self.inertial.iter().map(|(n, _)| n.clone()).collect()
    }

    /// Body vector names, file order.
    pub fn body_names(&self) -> Vec<String> {
        self.body.iter().map(|(n, _)| n.clone()).collect()
    }

    /// The constraint table at start.
    pub fn table(&self) -> Table {
        let inertial = self.inertial_names();
        let body = self.body_names();
        let names = NameLists {
            inertial: &inertial,
            body: &body,
        };
        let mut t = Table::new();
        for e in &self.constraints {
            // every entry was accepted by the same call at load time
            let _ = t.add(e, &names);
        }
        t
    }
}

/// The largest scenario file read (the included ones are under 20 KiB).
pub const MAX_SCENARIO_BYTES: u64 = 4 << 20;

/// The text of an input file: a regular file (not a device, FIFO or directory) of at most
/// [`MAX_SCENARIO_BYTES`], UTF-8.
fn read_input(path: &Path) -> Result<String, String> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| format!("cannot read: {e}"))?;
    let m = f.metadata().map_err(|e| format!("cannot read: {e}"))?;
    if !m.is_file() {
        return Err("not a regular file".into());
    }
    if m.len() > MAX_SCENARIO_BYTES {
        return Err(format!(
            "too large ({} bytes; a scenario is at most {MAX_SCENARIO_BYTES})",
            m.len()
        ));
    }
    let mut text = String::new();
    f.take(MAX_SCENARIO_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| format!("cannot read: {e}"))?;
    if text.len() as u64 > MAX_SCENARIO_BYTES {
        return Err(format!("too large (more than {MAX_SCENARIO_BYTES} bytes)"));
    }
    Ok(text)
}

/// The direction of an inertial vector at t = 0.
pub fn direction_at_start(m: &InertialModel) -> Option<[f64; 3]> {
    match m {
        InertialModel::Fixed { dir } => Some(*dir),
        InertialModel::Rotating { dir0, .. } => Some(*dir0),
        // knot times are >= 0 and the first knot is held before its time
        InertialModel::Table { dirs, .. } => dirs.first().copied(),
    }
}

// ---------------------------------------------------------------------------------------------------
// spans and errors

type Res<T> = Result<T, ScenarioError>;
type Val<'i> = Spanned<DeValue<'i>>;

struct Cx<'t> {
    path: &'t str,
    text: &'t str,
}

/// 1-based line and column (characters) of byte offset `off`.
fn line_col(text: &str, off: usize) -> (usize, usize) {
    let bytes = text.as_bytes();
    let before = bytes.get(..off.min(bytes.len())).unwrap_or(bytes);
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    let col = String::from_utf8_lossy(before.get(start..).unwrap_or(&[]))
        .chars()
        .count()
        + 1;
    (line, col)
}

impl Cx<'_> {
    fn err(&self, span: &Range<usize>, key: &str, msg: impl Into<String>) -> ScenarioError {
        let (line, col) = line_col(self.text, span.start);
        ScenarioError {
            path: self.path.to_string(),
            line,
            col,
            key: key.to_string(),
            message: msg.into(),
        }
    }

    fn line(&self, span: &Range<usize>) -> usize {
        line_col(self.text, span.start).0
    }
}

/// A table with its key path and the span that stands for it (its header, or its key).
struct Tab<'a, 'i> {
    key: String,
    span: Range<usize>,
    map: &'a DeTable<'i>,
}

impl<'a, 'i> Tab<'a, 'i> {
    fn path(&self, k: &str) -> String {
        if self.key.is_empty() {
            k.to_string()
        } else {
            format!("{}.{k}", self.key)
        }
    }

    fn get(&self, k: &str) -> Option<&'a Val<'i>> {
        self.map.get(k)
    }

    fn what(&self) -> String {
        if self.key.is_empty() {
            "at the top level".into()
        } else {
            format!("in {}", self.key)
        }
    }

    fn req(&self, cx: &Cx, k: &str) -> Res<&'a Val<'i>> {
        self.get(k).ok_or_else(|| {
            cx.err(
                &self.span,
                &self.path(k),
                format!("missing required key `{k}` {}", self.what()),
            )
        })
    }

    /// Deny unknown keys: report the first one in file order.
    fn allow(&self, cx: &Cx, allowed: &[&str], context: &str) -> Res<()> {
        let mut unknown: Vec<&Spanned<Cow<'i, str>>> = self
            .map
            .iter()
            .map(|(k, _)| k)
            .filter(|k| !allowed.contains(&k.get_ref().as_ref()))
            .collect();
        unknown.sort_by_key(|k| k.span().start);
        if let Some(k) = unknown.first() {
            let name: &str = k.get_ref();
            return Err(cx.err(
                &k.span(),
                &self.path(name),
                format!(
                    "unknown key `{name}`{context}{}; accepted keys: {}",
                    did_you_mean(name, allowed),
                    allowed.join(", ")
                ),
            ));
        }
        Ok(())
    }
}

fn found(v: &Val) -> &'static str {
    v.get_ref().type_str()
}

fn number(cx: &Cx, key: &str, v: &Val) -> Res<f64> {
    let x = match v.get_ref() {
        DeValue::Float(f) => f.as_str().parse::<f64>().ok(),
        DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
            .ok()
            .map(|n| n as f64),
        _ => {
            return Err(cx.err(
                &v.span(),
                key,
                format!("expected a number, found {}", found(v)),
            ))
        }
    };
    match x {
        Some(x) if x.is_finite() => Ok(x),
        Some(x) => Err(cx.err(
            &v.span(),
            key,
            format!("must be a finite number (got {})", compact(x)),
        )),
        None => Err(cx.err(&v.span(), key, "number out of range")),
    }
}

fn nonneg(cx: &Cx, key: &str, v: &Val) -> Res<f64> {
    let x = number(cx, key, v)?;
    if x < 0.0 {
        return Err(cx.err(
            &v.span(),
            key,
            format!("must not be negative (got {})", compact(x)),
        ));
    }
    Ok(x)
}

fn positive(cx: &Cx, key: &str, v: &Val) -> Res<f64> {
    let x = number(cx, key, v)?;
    if x <= 0.0 {
        return Err(cx.err(&v.span(), key, format!("must be > 0 (got {})", compact(x))));
    }
    Ok(x)
}

/// A number in `(0, hi]` (`unit` for the message).
fn positive_at_most(cx: &Cx, key: &str, v: &Val, hi: f64, unit: &str) -> Res<f64> {
    let x = number(cx, key, v)?;
    if !(x > 0.0 && x <= hi) {
        return Err(cx.err(
            &v.span(),
            key,
            format!("must be > 0 and at most {hi} {unit} (got {})", compact(x)),
        ));
    }
    Ok(x)
}

/// A number in `[0, hi]` (`unit` for the message).
fn nonneg_at_most(cx: &Cx, key: &str, v: &Val, hi: f64, unit: &str) -> Res<f64> {
    let x = number(cx, key, v)?;
    if !(0.0..=hi).contains(&x) {
        return Err(cx.err(
            &v.span(),
            key,
            format!(
                "must not be negative and at most {hi} {unit} (got {})",
                compact(x)
            ),
        ));
    }
    Ok(x)
}

/// A vector of three numbers, each of magnitude at most `hi` (`unit` for the message).
fn bounded3(cx: &Cx, key: &str, v: &Val, hi: f64, unit: &str) -> Res<[f64; 3]> {
    let xs = vecn::<3>(cx, key, v)?;
    for (i, (x, e)) in xs.iter().zip(array(cx, key, v)?.iter()).enumerate() {
        if x.abs() > hi {
            return Err(cx.err(
                &e.span(),
                &format!("{key}[{i}]"),
                format!("must be in [-{hi}, {hi}] {unit} (got {})", compact(*x)),
            ));
        }
    }
    Ok(xs)
}

fn string<'a>(cx: &Cx, key: &str, v: &'a Val) -> Res<&'a str> {
    match v.get_ref() {
        DeValue::String(s) => Ok(s.as_ref()),
        _ => Err(cx.err(
            &v.span(),
            key,
            format!("expected a string, found {}", found(v)),
        )),
    }
}

fn boolean(cx: &Cx, key: &str, v: &Val) -> Res<bool> {
    match v.get_ref() {
        DeValue::Boolean(b) => Ok(*b),
        _ => Err(cx.err(
            &v.span(),
            key,
            format!("expected true or false, found {}", found(v)),
        )),
    }
}

fn array<'a, 'i>(cx: &Cx, key: &str, v: &'a Val<'i>) -> Res<&'a DeArray<'i>> {
    match v.get_ref() {
        DeValue::Array(a) => Ok(a),
        _ => Err(cx.err(
            &v.span(),
            key,
            format!("expected an array, found {}", found(v)),
        )),
    }
}

fn vecn<const N: usize>(cx: &Cx, key: &str, v: &Val) -> Res<[f64; N]> {
    let a = array(cx, key, v)?;
    if a.len() != N {
        return Err(cx.err(
            &v.span(),
            key,
            format!("expected {N} numbers, found {}", a.len()),
        ));
    }
    let mut out = [0.0; N];
    for (i, (o, x)) in out.iter_mut().zip(a.iter()).enumerate() {
        *o = number(cx, &format!("{key}[{i}]"), x)?;
    }
    Ok(out)
}

fn positive3(cx: &Cx, key: &str, v: &Val, what: &str) -> Res<[f64; 3]> {
    let xs = vecn::<3>(cx, key, v)?;
    let a = array(cx, key, v)?;
    for (i, (x, e)) in xs.iter().zip(a.iter()).enumerate() {
        if *x <= 0.0 {
            return Err(cx.err(
                &e.span(),
                &format!("{key}[{i}]"),
                format!("{what} must be > 0 (got {})", compact(*x)),
            ));
        }
    }
    Ok(xs)
}

fn unit<const N: usize>(cx: &Cx, key: &str, v: &Val, what: &str) -> Res<[f64; N]> {
    let mut xs = vecn::<N>(cx, key, v)?;
    let n = xs.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !(n.is_finite() && n >= 1e-12) {
        return Err(cx.err(
            &v.span(),
            key,
            format!("a zero {what} (norm {n}) cannot be normalised"),
        ));
    }
    for x in xs.iter_mut() {
        *x /= n;
    }
    Ok(xs)
}

fn direction(cx: &Cx, key: &str, v: &Val) -> Res<[f64; 3]> {
    unit::<3>(cx, key, v, "vector")
}

fn quaternion(cx: &Cx, key: &str, v: &Val) -> Res<[f64; 4]> {
    unit::<4>(cx, key, v, "quaternion")
}

fn table<'a, 'i>(cx: &Cx, key: &str, v: &'a Val<'i>) -> Res<Tab<'a, 'i>> {
    match v.get_ref() {
        DeValue::Table(t) => Ok(Tab {
            key: key.to_string(),
            span: v.span(),
            map: t,
        }),
        _ => Err(cx.err(
            &v.span(),
            key,
            format!("expected a table ([{key}]), found {}", found(v)),
        )),
    }
}

/// An array of tables (`[[key]]` sections, or an array of inline tables).
fn tables<'a, 'i>(cx: &Cx, key: &str, v: &'a Val<'i>) -> Res<Vec<Tab<'a, 'i>>> {
    let a = match v.get_ref() {
        DeValue::Array(a) => a,
        DeValue::Table(_) => {
            return Err(cx.err(
                &v.span(),
                key,
                format!("expected an array of tables: write [[{key}]], not [{key}]"),
            ))
        }
        _ => {
            return Err(cx.err(
                &v.span(),
                key,
                format!("expected an array of tables, found {}", found(v)),
            ))
        }
    };
    a.iter()
        .enumerate()
        .map(|(i, e)| {
            let k = format!("{key}[{i}]");
            match e.get_ref() {
                DeValue::Table(t) => Ok(Tab {
                    key: k,
                    span: e.span(),
                    map: t,
                }),
                _ => Err(cx.err(
                    &e.span(),
                    &k,
                    format!("expected a table, found {}", found(e)),
                )),
            }
        })
        .collect()
}

fn name(cx: &Cx, key: &str, v: &Val) -> Res<Name> {
    let s = string(cx, key, v)?;
    Name::new(s).map_err(|e| cx.err(&v.span(), key, format!("{s:?}: {e}")))
}

/// An exact upper-case enumeration value.
fn enum_value<T>(
    cx: &Cx,
    key: &str,
    v: &Val,
    what: &str,
    parse: impl Fn(&str) -> Option<T>,
    names: &str,
) -> Res<T> {
    let s = string(cx, key, v)?;
    parse(s).ok_or_else(|| {
        let hint = if parse(&s.to_ascii_uppercase()).is_some() {
            format!(" (write it in upper case: `{}`)", s.to_ascii_uppercase())
        } else {
            String::new()
        };
        cx.err(
            &v.span(),
            key,
            format!("unknown {what} `{s}`{hint}; accepted: {names}"),
        )
    })
}

fn names_hint(name: &str, known: &[String]) -> String {
    let refs: Vec<&str> = known.iter().map(String::as_str).collect();
    let dym = closest(name, &refs)
        .map(|k| format!(" (did you mean `{k}`?)"))
        .unwrap_or_default();
    format!("{dym}; defined: {}", refs.join(", "))
}

/// For a syntax error at byte `off`: the dotted path of the key it concerns, from a best-effort parse
/// of the document — the last key starting before `off` on the same line, else the table that key is in.
fn syntax_key(text: &str, off: usize) -> Option<String> {
    fn walk(prefix: &str, table: &DeTable, off: usize, best: &mut Option<(usize, String, String)>) {
        for (k, v) in table.iter() {
            if k.get_ref().is_empty() {
                continue;
            }
            let path = if prefix.is_empty() {
                k.get_ref().to_string()
            } else {
                format!("{prefix}.{}", k.get_ref())
            };
            let start = k.span().start;
            if start <= off && best.as_ref().is_none_or(|(s, _, _)| start >= *s) {
                *best = Some((start, path.clone(), prefix.to_string()));
            }
            match v.get_ref() {
                DeValue::Table(t) => walk(&path, t, off, best),
                DeValue::Array(a) => {
                    for (i, e) in a.iter().enumerate() {
                        if let DeValue::Table(t) = e.get_ref() {
                            walk(&format!("{path}[{i}]"), t, off, best);
                        }
                    }
                }
                _ => {}
            }
        }
    }
    let (doc, _) = DeTable::parse_recoverable(text);
    let mut best = None;
    walk("", doc.get_ref(), off, &mut best);
    let (start, path, parent) = best?;
    let same_line = line_col(text, start).0 == line_col(text, off).0;
    if same_line {
        Some(path)
    } else if parent.is_empty() {
        None
    } else {
        Some(parent)
    }
}

// ---------------------------------------------------------------------------------------------------
// the schema

/// The longest scenario: a day of simulated time (691 200 rows, about 400 MB of telemetry).
pub const MAX_DURATION_S: f64 = 86_400.0;
/// Rates (deg/s) and accelerations (deg/s²) a scenario may ask of ACM or of an inertial vector: a
/// turn a second, far beyond any spacecraft's.
pub const MAX_RATE_DEG_S: f64 = 360.0;
/// The longest scenario name.
const MAX_NAME_CHARS: usize = 100;

const ROOT_KEYS: &[&str] = &[
    "name",
    "duration_s",
    "limits",
    "inertial_vector",
    "body_vector",
    "constraint",
    "acm",
    "cmt",
    "plant",
    "ground_command",
    "fault",
];

fn parse(cx: &Cx) -> Res<Scenario> {
    let root = DeTable::parse(cx.text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        let msg = format!(
            "TOML syntax error: {}",
            e.message().trim().replace('\n', "; ")
        );
        let key = syntax_key(cx.text, span.start).unwrap_or_else(|| "syntax".into());
        let mut err = cx.err(&span, &key, msg);
        if e.span().is_none() {
            err.line = 0;
            err.col = 0;
        }
        err
    })?;
    let top = Tab {
        key: String::new(),
        span: 0..0,
        map: root.get_ref(),
    };
    top.allow(cx, ROOT_KEYS, " at the top level")?;

    let name_v = top.req(cx, "name")?;
    let name = string(cx, "name", name_v)?.to_string();
    if name.trim().is_empty() {
        return Err(cx.err(&name_v.span(), "name", "must not be empty"));
    }
    if name.chars().any(char::is_control) || name.chars().count() > MAX_NAME_CHARS {
        return Err(cx.err(
            &name_v.span(),
            "name",
            format!("must be printable text of at most {MAX_NAME_CHARS} characters (no control characters such as escapes or newlines)"),
        ));
    }
    let dur_v = top.req(cx, "duration_s")?;
    let duration_s = positive_at_most(cx, "duration_s", dur_v, MAX_DURATION_S, "s")?;

    let limits = parse_limits(cx, &table(cx, "limits", top.req(cx, "limits")?)?)?;
    let inertial = parse_inertial(cx, top.req(cx, "inertial_vector")?)?;
    let body = parse_body(cx, top.req(cx, "body_vector")?)?;
    let inertial_names: Vec<String> = inertial.iter().map(|(n, _)| n.clone()).collect();
    let body_names: Vec<String> = body.iter().map(|(n, _)| n.clone()).collect();
    let constraints = match top.get("constraint") {
        Some(v) => parse_constraints(cx, v, &inertial_names, &body_names)?,
        None => Vec::new(),
    };
    let (acm_initial, segments) = parse_acm(
        cx,
        &table(cx, "acm", top.req(cx, "acm")?)?,
        &inertial,
        &body,
    )?;
    let params = match top.get("cmt") {
        Some(v) => parse_cmt(cx, &table(cx, "cmt", v)?)?,
        None => CmtParams::default(),
    };
    let plant = match top.get("plant") {
        Some(v) => Some(parse_plant(cx, &table(cx, "plant", v)?)?),
        None => None,
    };
    let ground = match top.get("ground_command") {
        Some(v) => parse_ground_commands(cx, v, duration_s)?,
        None => Vec::new(),
    };
    let faults = match top.get("fault") {
        Some(v) => parse_faults(cx, v, duration_s)?,
        None => Vec::new(),
    };
    let sc = Scenario {
        name,
        duration_s,
        limits,
        inertial,
        body,
        constraints,
        acm_initial,
        segments,
        params,
        plant,
        ground,
        faults,
        source: cx.text.to_string(),
    };
    check_services(cx, &top, &sc)?;
    Ok(sc)
}

/// The services' own checks, run here so that `validate` rejects exactly what `sim` and `run` would,
/// at the key concerned: ACM's script (each segment planned), the plant's configuration, IVP's tables.
fn check_services(cx: &Cx, top: &Tab, sc: &Scenario) -> Res<()> {
    if let Err(e) = Acm::new(sc.acm_initial, sc.segments.clone()) {
        let acm = table(cx, "acm", top.req(cx, "acm")?)?;
        let (t, key) = match e.at {
            AcmWhere::InitialAttitude => (acm, "initial_attitude"),
            AcmWhere::Segment { index, .. } => {
                let segs = tables(cx, &acm.path("segment"), acm.req(cx, "segment")?)?;
                let key = match e.field {
                    "max_rate" | "max_rate/max_accel" => "max_rate_deg_s",
                    "max_accel" => "max_accel_deg_s2",
                    "duration" => "duration_s",
                    "rate" => "rate_deg_s",
                    "accel" => "accel_deg_s2",
                    "target" if segs[index].get("target").is_none() => "target_direction",
                    other => other,
                };
                match segs.into_iter().nth(index) {
                    Some(seg) => (seg, key),
                    None => (acm, "segment"),
                }
            }
        };
        return Err(at_key(cx, &t, key, e.to_string()));
    }
    if let Some(p) = sc.plant.as_ref().filter(|p| p.enabled) {
        if let Err(e) = crate::sim::plant_config(p).validate() {
            use cmt_plant::PlantError as P;
            let key = match e {
                P::Inertia { .. } | P::InertiaTriangle { .. } => "inertia_kg_m2",
                P::Bandwidth(_) | P::TooFastForSubsteps { .. } if p.bandwidth_rad_s.is_some() => {
                    "bandwidth_rad_s"
                }
                P::Damping(_) | P::TooFastForSubsteps { .. } => "damping",
                P::TorqueLimit {
                    controller: Controller::Rwa,
                    ..
                } => "torque_limit_rwa_nm",
                P::TorqueLimit { .. } => "torque_limit_rcs_nm",
                _ => "enabled",
            };
            let t = table(cx, "plant", top.req(cx, "plant")?)?;
            return Err(at_key(cx, &t, key, e.to_string()));
        }
    }
    if let Err(e) = cmt_ivp::Ivp::new(sc.inertial.clone(), sc.body.clone()) {
        return Err(cx.err(
            &top.req(cx, "inertial_vector")?.span(),
            "inertial_vector",
            e.to_string(),
        ));
    }
    Ok(())
}

/// An error at key `key` of table `t` (at the table itself when the file leaves the key out).
fn at_key(cx: &Cx, t: &Tab, key: &str, msg: String) -> ScenarioError {
    match t.get(key) {
        Some(v) => cx.err(&v.span(), &t.path(key), msg),
        None => cx.err(&t.span, &t.path(key), msg),
    }
}

fn parse_faults(cx: &Cx, v: &Val, duration_s: f64) -> Res<Vec<TimedFault>> {
    let mut out = Vec::new();
    for t in tables(cx, "fault", v)? {
        t.allow(cx, &["t_s", "fault"], " in [[fault]]")?;
        let tv = t.req(cx, "t_s")?;
        let t_s = nonneg(cx, &t.path("t_s"), tv)?;
        if t_s > duration_s {
            return Err(cx.err(
                &tv.span(),
                &t.path("t_s"),
                format!(
                    "{} s is after the end of the scenario (duration_s = {duration_s})",
                    compact(t_s)
                ),
            ));
        }
        let fv = t.req(cx, "fault")?;
        let text = string(cx, &t.path("fault"), fv)?;
        let spec = crate::faults::parse_fault_str(text)
            .map_err(|m| cx.err(&fv.span(), &t.path("fault"), m))?;
        out.push(TimedFault {
            t_s,
            text: text.to_string(),
            spec,
        });
    }
    out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok(out)
}

fn parse_limits(cx: &Cx, t: &Tab) -> Res<Limits> {
    t.allow(cx, &["controller", "RWA", "RCS"], " in [limits]")?;
    let cv = t.req(cx, "controller")?;
    let controller = enum_value(
        cx,
        &t.path("controller"),
        cv,
        "controller",
        Controller::parse,
        &Controller::names(),
    )?;
    let mut sets = [Ellipsoids::default(); 2];
    for ((set, k), ctrl) in sets
        .iter_mut()
        .zip(["RWA", "RCS"])
        .zip([Controller::Rwa, Controller::Rcs])
    {
        let s = table(cx, &t.path(k), t.req(cx, k)?)?;
        s.allow(
            cx,
            &["rate_deg_s", "accel_deg_s2"],
            &format!(" in [limits.{k}]"),
        )?;
        let rate = positive3(
            cx,
            &s.path("rate_deg_s"),
            s.req(cx, "rate_deg_s")?,
            "rate semi-axis",
        )?;
        let accel = positive3(
            cx,
            &s.path("accel_deg_s2"),
            s.req(cx, "accel_deg_s2")?,
            "acceleration semi-axis",
        )?;
        *set = Ellipsoids {
            rate: rate.map(deg_to_rad),
            accel: accel.map(deg_to_rad),
        };
        // CMT's own range check (the one ground commands meet), at the semi-axis concerned
        if let Err(e) = validate_ellipsoids(ctrl, set) {
            if let TableError::Ellipsoid { what, axis, .. } = e {
                let key = if what == "rate" {
                    "rate_deg_s"
                } else {
                    "accel_deg_s2"
                };
                if let Some(el) = s.get(key).and_then(|v| array(cx, key, v).ok()?.get(axis)) {
                    return Err(cx.err(
                        &el.span(),
                        &format!("{}[{axis}]", s.path(key)),
                        e.to_string(),
                    ));
                }
            }
            return Err(cx.err(&s.span, &s.key, e.to_string()));
        }
    }
    let [rwa, rcs] = sets;
    let limits = Limits {
        rwa,
        rcs,
        active: controller.code(),
        _pad: 0,
    };
    validate_limits(&limits).map_err(|e| cx.err(&t.span, &t.key, e.to_string()))?;
    Ok(limits)
}

/// Check a vector name against the earlier ones of the same table.
fn unique_name(
    cx: &Cx,
    key: &str,
    v: &Val,
    seen: &mut Vec<(String, usize)>,
    what: &str,
) -> Res<String> {
    let n = name(cx, key, v)?.as_str().to_string();
    if let Some((_, line)) = seen.iter().find(|(s, _)| *s == n) {
        return Err(cx.err(
            &v.span(),
            key,
            format!("duplicate {what} name {n:?} (first defined on line {line})"),
        ));
    }
    seen.push((n.clone(), cx.line(&v.span())));
    Ok(n)
}

fn count_check(cx: &Cx, v: &Val, entries: &[Tab], key: &str, max: usize, what: &str) -> Res<()> {
    if entries.is_empty() {
        return Err(cx.err(&v.span(), key, format!("at least one {what} is required")));
    }
    if let Some(extra) = entries.get(max) {
        return Err(cx.err(
            &extra.span,
            &extra.key,
            format!("too many {what}s: at most {max} are allowed"),
        ));
    }
    Ok(())
}

fn parse_inertial(cx: &Cx, v: &Val) -> Res<Vec<(String, InertialModel)>> {
    let entries = tables(cx, "inertial_vector", v)?;
    count_check(
        cx,
        v,
        &entries,
        "inertial_vector",
        MAX_INERTIAL,
        "inertial vector",
    )?;
    let mut seen = Vec::new();
    let mut out = Vec::new();
    for t in &entries {
        t.allow(
            cx,
            &["name", "direction", "angular_velocity_deg_s", "table"],
            " in [[inertial_vector]]",
        )?;
        let n = unique_name(
            cx,
            &t.path("name"),
            t.req(cx, "name")?,
            &mut seen,
            "inertial vector",
        )?;
        let model = match (t.get("direction"), t.get("table")) {
            (Some(d), None) => {
                let dir = direction(cx, &t.path("direction"), d)?;
                let nu = match t.get("angular_velocity_deg_s") {
                    Some(w) => bounded3(
                        cx,
                        &t.path("angular_velocity_deg_s"),
                        w,
                        MAX_RATE_DEG_S,
                        "deg/s",
                    )?
                    .map(deg_to_rad),
                    None => [0.0; 3],
                };
                if nu.iter().all(|x| *x == 0.0) {
                    InertialModel::Fixed { dir }
                } else {
                    InertialModel::Rotating { dir0: dir, nu }
                }
            }
            (None, Some(tb)) => {
                if let Some(w) = t.get("angular_velocity_deg_s") {
                    return Err(cx.err(
                        &w.span(),
                        &t.path("angular_velocity_deg_s"),
                        "only allowed with `direction`; a `table` vector moves as its knots say",
                    ));
                }
                parse_knots(cx, &t.path("table"), tb)?
            }
            (Some(_), Some(tb)) => {
                return Err(cx.err(
                    &tb.span(),
                    &t.path("table"),
                    "give either `direction` or `table`, not both",
                ))
            }
            (None, None) => {
                return Err(cx.err(
                    &t.span,
                    &t.path("direction"),
                    "missing required key `direction` (or `table`)",
                ))
            }
        };
        out.push((n, model));
    }
    Ok(out)
}

fn parse_knots(cx: &Cx, key: &str, v: &Val) -> Res<InertialModel> {
    let knots = tables(cx, key, v)?;
    if knots.is_empty() {
        return Err(cx.err(&v.span(), key, "needs at least one knot"));
    }
    let mut times: Vec<f64> = Vec::new();
    let mut dirs: Vec<[f64; 3]> = Vec::new();
    for k in &knots {
        k.allow(cx, &["t_s", "direction"], " in a table knot")?;
        let tv = k.req(cx, "t_s")?;
        let t = nonneg(cx, &k.path("t_s"), tv)?;
        let dv = k.req(cx, "direction")?;
        let d = direction(cx, &k.path("direction"), dv)?;
        if let (Some(pt), Some(pd)) = (times.last(), dirs.last()) {
            if t <= *pt {
                return Err(cx.err(
                    &tv.span(),
                    &k.path("t_s"),
                    format!(
                        "knot times must increase strictly (previous knot at {} s)",
                        compact(*pt)
                    ),
                ));
            }
            let dot: f64 = pd.iter().zip(d.iter()).map(|(a, b)| a * b).sum();
            if dot <= -1.0 + 1e-12 {
                return Err(cx.err(
                    &dv.span(),
                    &k.path("direction"),
                    "opposite to the previous knot's direction: the great-circle interpolation \
                     between them is undefined (add a knot in between)",
                ));
            }
        }
        times.push(t);
        dirs.push(d);
    }
    Ok(InertialModel::Table { times, dirs })
}

fn parse_body(cx: &Cx, v: &Val) -> Res<Vec<(String, [f64; 3])>> {
    let entries = tables(cx, "body_vector", v)?;
    count_check(cx, v, &entries, "body_vector", MAX_BODY, "body vector")?;
    let mut seen = Vec::new();
    let mut out = Vec::new();
    for t in &entries {
        t.allow(cx, &["name", "direction"], " in [[body_vector]]")?;
        let n = unique_name(
            cx,
            &t.path("name"),
            t.req(cx, "name")?,
            &mut seen,
            "body vector",
        )?;
        let dir = direction(cx, &t.path("direction"), t.req(cx, "direction")?)?;
        out.push((n, dir));
    }
    Ok(out)
}

const CONSTRAINT_KEYS: &[&str] = &[
    "name",
    "celestial",
    "body",
    "half_angle_deg",
    "max_time_s",
    "decay_rate",
    "type",
    "drop_keep",
    "sun",
];

fn parse_constraints(
    cx: &Cx,
    v: &Val,
    inertial: &[String],
    body: &[String],
) -> Res<Vec<ConstraintEntry>> {
    let entries = tables(cx, "constraint", v)?;
    let names = NameLists { inertial, body };
    let mut table = Table::new();
    let mut lines: Vec<usize> = Vec::new();
    let mut out = Vec::new();
    for t in &entries {
        t.allow(cx, CONSTRAINT_KEYS, " in [[constraint]]")?;
        // where to point for a field: its value, or the entry's header when defaulted
        let at = |k: &str| (t.path(k), t.get(k).map_or(t.span.clone(), |v| v.span()));
        let nm = name(cx, &t.path("name"), t.req(cx, "name")?)?;
        let celestial = name(cx, &t.path("celestial"), t.req(cx, "celestial")?)?;
        let bd = name(cx, &t.path("body"), t.req(cx, "body")?)?;
        let half = number(cx, &t.path("half_angle_deg"), t.req(cx, "half_angle_deg")?)?;
        let opt_num =
            |k: &str| -> Res<f64> { t.get(k).map_or(Ok(0.0), |v| number(cx, &t.path(k), v)) };
        let max_time = opt_num("max_time_s")?;
        let decay = opt_num("decay_rate")?;
        let ctype = match t.get("type") {
            Some(v) => enum_value(
                cx,
                &t.path("type"),
                v,
                "constraint type",
                ConstraintType::parse,
                &ConstraintType::names(),
            )?,
            None => ConstraintType::Avoid,
        };
        let dk = match t.get("drop_keep") {
            Some(v) => enum_value(
                cx,
                &t.path("drop_keep"),
                v,
                "drop/keep",
                DropKeep::parse,
                &DropKeep::names(),
            )?,
            None => DropKeep::Keep,
        };
        let sun = match t.get("sun") {
            Some(v) => boolean(cx, &t.path("sun"), v)?,
            None => celestial.as_str() == "SUN",
        };
        let e = ConstraintEntry {
            name: nm,
            celestial,
            body: bd,
            half_angle: deg_to_rad(half),
            max_time,
            decay_rate: decay,
            ctype: ctype.code(),
            drop_keep: dk.code(),
            sun: sun as u32,
            _pad: 0,
        };
        if let Err(err) = table.add(&e, &names) {
            let field = match &err {
                TableError::Duplicate(_) | TableError::BadName("constraint") => Some("name"),
                TableError::BadName("celestial vector")
                | TableError::UnknownVector {
                    which: "inertial", ..
                } => Some("celestial"),
                TableError::BadName("body vector")
                | TableError::UnknownVector { which: "body", .. } => Some("body"),
                TableError::HalfAngle(_) | TableError::NonFinite("half angle") => {
                    Some("half_angle_deg")
                }
                TableError::Negative {
                    field: "max time", ..
                }
                | TableError::NonFinite("max time") => Some("max_time_s"),
                TableError::Negative {
                    field: "decay rate",
                    ..
                }
                | TableError::NonFinite("decay rate") => Some("decay_rate"),
                TableError::Code("constraint type", _) => Some("type"),
                TableError::Code("drop/keep", _) => Some("drop_keep"),
                TableError::Code("sun flag", _) => Some("sun"),
                _ => None,
            };
            let (key, span) = field.map_or((t.key.clone(), t.span.clone()), at);
            let extra = match &err {
                TableError::UnknownVector { which, name } => {
                    names_hint(name, if *which == "inertial" { inertial } else { body })
                }
                TableError::Duplicate(_) => {
                    let first = out
                        .iter()
                        .position(|c: &ConstraintEntry| c.name == e.name)
                        .and_then(|i| lines.get(i));
                    first.map_or(String::new(), |l| format!(" (first defined on line {l})"))
                }
                TableError::Full => {
                    format!("; a scenario has at most {MAX_CONSTRAINTS} constraints")
                }
                _ => String::new(),
            };
            return Err(cx.err(&span, &key, format!("{err}{extra}")));
        }
        lines.push(cx.line(&at("name").1));
        out.push(e);
    }
    Ok(out)
}

fn parse_acm(
    cx: &Cx,
    t: &Tab,
    inertial: &[(String, InertialModel)],
    body: &[(String, [f64; 3])],
) -> Res<([f64; 4], Vec<Segment>)> {
    t.allow(cx, &["initial_attitude", "segment"], " in [acm]")?;
    let q0 = quaternion(
        cx,
        &t.path("initial_attitude"),
        t.req(cx, "initial_attitude")?,
    )?;
    let mut segments = Vec::new();
    let Some(sv) = t.get("segment") else {
        return Ok((q0, segments));
    };
    let inertial_names: Vec<String> = inertial.iter().map(|(n, _)| n.clone()).collect();
    let body_names: Vec<String> = body.iter().map(|(n, _)| n.clone()).collect();
    for s in tables(cx, &t.path("segment"), sv)? {
        let kv = s.req(cx, "kind")?;
        let kind = string(cx, &s.path("kind"), kv)?;
        const KINDS: &[&str] = &["slew", "hold", "point", "scan"];
        let keys: &[&str] = match kind {
            "slew" => &["kind", "to", "max_rate_deg_s", "max_accel_deg_s2"],
            "hold" => &["kind", "duration_s"],
            "point" => &[
                "kind",
                "body",
                "target",
                "target_direction",
                "max_rate_deg_s",
                "max_accel_deg_s2",
            ],
            "scan" => &["kind", "rate_deg_s", "duration_s", "accel_deg_s2"],
            _ => {
                return Err(cx.err(
                    &kv.span(),
                    &s.path("kind"),
                    format!(
                        "unknown segment kind `{kind}`{}; accepted: {}",
                        did_you_mean(kind, KINDS),
                        KINDS.join(", ")
                    ),
                ))
            }
        };
        s.allow(cx, keys, &format!(" for a `{kind}` segment"))?;
        let rate = |k: &str| -> Res<f64> {
            let unit = if k.ends_with("s2") {
                "deg/s²"
            } else {
                "deg/s"
            };
            positive_at_most(cx, &s.path(k), s.req(cx, k)?, MAX_RATE_DEG_S, unit)
        };
        let nonneg_req = |k: &str| -> Res<f64> { nonneg(cx, &s.path(k), s.req(cx, k)?) };
        let seg = match kind {
            "slew" => Segment::Slew {
                to: quaternion(cx, &s.path("to"), s.req(cx, "to")?)?,
                max_rate: deg_to_rad(rate("max_rate_deg_s")?),
                max_accel: deg_to_rad(rate("max_accel_deg_s2")?),
            },
            "hold" => Segment::Hold {
                duration: nonneg_req("duration_s")?,
            },
            "point" => {
                let bv = s.req(cx, "body")?;
                let bname = string(cx, &s.path("body"), bv)?;
                let b = body
                    .iter()
                    .find(|(n, _)| n == bname)
                    .map(|(_, d)| *d)
                    .ok_or_else(|| {
                        cx.err(
                            &bv.span(),
                            &s.path("body"),
                            format!(
                                "unknown body vector {bname:?}{}",
                                names_hint(bname, &body_names)
                            ),
                        )
                    })?;
                let target = match (s.get("target"), s.get("target_direction")) {
                    (Some(tv), None) => {
                        let tname = string(cx, &s.path("target"), tv)?;
                        inertial
                            .iter()
                            .find(|(n, _)| n == tname)
                            .and_then(|(_, m)| direction_at_start(m))
                            .ok_or_else(|| {
                                cx.err(
                                    &tv.span(),
                                    &s.path("target"),
                                    format!(
                                        "unknown inertial vector {tname:?}{}",
                                        names_hint(tname, &inertial_names)
                                    ),
                                )
                            })?
                    }
                    (None, Some(dv)) => direction(cx, &s.path("target_direction"), dv)?,
                    (Some(_), Some(dv)) => {
                        return Err(cx.err(
                            &dv.span(),
                            &s.path("target_direction"),
                            "give either `target` or `target_direction`, not both",
                        ))
                    }
                    (None, None) => {
                        return Err(cx.err(
                            &s.span,
                            &s.path("target"),
                            "missing required key `target` (or `target_direction`)",
                        ))
                    }
                };
                Segment::Point {
                    body: b,
                    target,
                    max_rate: deg_to_rad(rate("max_rate_deg_s")?),
                    max_accel: deg_to_rad(rate("max_accel_deg_s2")?),
                }
            }
            _ => Segment::Scan {
                rate: bounded3(
                    cx,
                    &s.path("rate_deg_s"),
                    s.req(cx, "rate_deg_s")?,
                    MAX_RATE_DEG_S,
                    "deg/s",
                )?
                .map(deg_to_rad),
                duration: nonneg_req("duration_s")?,
                accel: match s.get("accel_deg_s2") {
                    Some(v) => deg_to_rad(nonneg_at_most(
                        cx,
                        &s.path("accel_deg_s2"),
                        v,
                        MAX_RATE_DEG_S,
                        "deg/s²",
                    )?),
                    None => 0.0,
                },
            },
        };
        segments.push(seg);
    }
    Ok((q0, segments))
}

fn parse_cmt(cx: &Cx, t: &Tab) -> Res<CmtParams> {
    let keys: Vec<&str> = ParamId::ALL.iter().map(|p| p.as_str()).collect();
    t.allow(cx, &keys, " in [cmt]")?;
    let mut pending = Vec::new();
    for id in ParamId::ALL {
        if let Some(v) = t.get(id.as_str()) {
            let x = number(cx, &t.path(id.as_str()), v)?;
            pending.push((*id, x, v));
        }
    }
    pending.sort_by_key(|(_, _, v)| v.span().start);
    // apply in whichever order succeeds: some parameters are checked against each other
    let mut p = CmtParams::default();
    loop {
        let before = pending.len();
        pending.retain(|(id, x, _)| set_param(&mut p, *id, param_to_si(*id, *x)).is_err());
        if pending.is_empty() || pending.len() == before {
            break;
        }
    }
    if let Some((id, x, v)) = pending.first() {
        let why = match set_param(&mut p, *id, param_to_si(*id, *x)) {
            Err(TableError::Param { why, .. }) => why.to_string(),
            Err(e) => e.to_string(),
            Ok(()) => String::from("rejected"),
        };
        let si = if id.as_str().ends_with("_mrad") {
            format!(" ({} rad)", compact(param_to_si(*id, *x)))
        } else {
            String::new()
        };
        return Err(cx.err(
            &v.span(),
            &t.path(id.as_str()),
            format!("{} = {}{si}: {why}", id.as_str(), compact(*x)),
        ));
    }
    Ok(p)
}

fn parse_plant(cx: &Cx, t: &Tab) -> Res<PlantSection> {
    t.allow(
        cx,
        &[
            "enabled",
            "inertia_kg_m2",
            "bandwidth_rad_s",
            "damping",
            "torque_limit_rwa_nm",
            "torque_limit_rcs_nm",
        ],
        " in [plant]",
    )?;
    let v3 = |k: &str, what: &str| -> Res<Option<[f64; 3]>> {
        t.get(k)
            .map(|v| positive3(cx, &t.path(k), v, what))
            .transpose()
    };
    let s =
        |k: &str| -> Res<Option<f64>> { t.get(k).map(|v| positive(cx, &t.path(k), v)).transpose() };
    Ok(PlantSection {
        enabled: match t.get("enabled") {
            Some(v) => boolean(cx, &t.path("enabled"), v)?,
            None => true,
        },
        inertia_kg_m2: v3("inertia_kg_m2", "principal inertia")?,
        bandwidth_rad_s: s("bandwidth_rad_s")?,
        damping: s("damping")?,
        torque_limit_rwa_nm: v3("torque_limit_rwa_nm", "torque limit")?,
        torque_limit_rcs_nm: v3("torque_limit_rcs_nm", "torque limit")?,
    })
}

fn parse_ground_commands(cx: &Cx, v: &Val, duration_s: f64) -> Res<Vec<TimedGround>> {
    let mut out = Vec::new();
    for t in tables(cx, "ground_command", v)? {
        t.allow(cx, &["t_s", "command", "expect"], " in [[ground_command]]")?;
        let tv = t.req(cx, "t_s")?;
        let t_s = nonneg(cx, &t.path("t_s"), tv)?;
        if t_s > duration_s {
            return Err(cx.err(
                &tv.span(),
                &t.path("t_s"),
                format!(
                    "{} s is after the end of the scenario (duration_s = {duration_s})",
                    compact(t_s)
                ),
            ));
        }
        let cv = t.req(cx, "command")?;
        let text = string(cx, &t.path("command"), cv)?;
        let cmd = parse_ground_str(text).map_err(|m| cx.err(&cv.span(), &t.path("command"), m))?;
        let expect = match t.get("expect") {
            Some(ev) => match string(cx, &t.path("expect"), ev)? {
                "accept" => Some(true),
                "reject" => Some(false),
                other => {
                    return Err(cx.err(
                        &ev.span(),
                        &t.path("expect"),
                        format!("unknown expectation `{other}`; accepted: accept, reject"),
                    ))
                }
            },
            None => None,
        };
        out.push(TimedGround {
            t_s,
            text: text.to_string(),
            cmd,
            expect,
            line: cx.line(&cv.span()),
        });
    }
    out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const VALID: &str = include_str!("../tests/data/valid.toml");

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + b.abs())
    }

    #[test]
    fn valid_fixture_is_read_in_si_units() {
        let s = Scenario::from_str(VALID, "valid.toml").expect("valid");
        assert_eq!(s.name, "table2-extended");
        assert_eq!(s.duration_s, 1200.0);
        assert_eq!(s.limits.active, Controller::Rcs.code());
        assert_eq!(s.limits.rwa.rate[2], 0.25f64.to_radians());
        assert_eq!(s.limits.rcs.accel[0], 0.02f64.to_radians());
        assert_eq!(s.source, VALID);

        let names: Vec<&str> = s.inertial.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["C1", "C2", "C3", "SUN"]);
        assert_eq!(
            s.inertial[0].1,
            InertialModel::Fixed {
                dir: [0.0, 0.0, 1.0]
            }
        );
        match &s.inertial[1].1 {
            InertialModel::Rotating { dir0, nu } => {
                let n = dir0.iter().map(|x| x * x).sum::<f64>().sqrt();
                assert!(close(n, 1.0));
                assert_eq!(*nu, [0.0, 0.0, 0.001f64.to_radians()]);
            }
            m => panic!("C2 should rotate, got {m:?}"),
        }
        match &s.inertial[3].1 {
            InertialModel::Table { times, dirs } => {
                assert_eq!(times, &[0.0, 600.0, 1200.0]);
                assert_eq!(dirs.len(), 3);
                for d in dirs {
                    assert!(close(d.iter().map(|x| x * x).sum::<f64>(), 1.0));
                }
            }
            m => panic!("SUN should be a table, got {m:?}"),
        }
        for (_, b) in &s.body {
            assert!(close(b.iter().map(|x| x * x).sum::<f64>(), 1.0));
        }

        assert_eq!(s.constraints.len(), 4);
        let c = &s.constraints[2];
        assert_eq!(c.name.as_str(), "C");
        assert_eq!(c.half_angle, 15f64.to_radians());
        assert_eq!((c.max_time, c.decay_rate), (50.0, 1.2));
        assert_eq!(s.constraints[0].sun, 0);
        // SUNSHADE: `sun` defaulted from the celestial name, max time and decay defaulted to 0
        let sun = &s.constraints[3];
        assert_eq!((sun.sun, sun.max_time, sun.decay_rate), (1, 0.0, 0.0));
        assert_eq!(sun.ctype, ConstraintType::Detect.code());
        assert_eq!(sun.drop_keep, DropKeep::Drop.code());
        assert_eq!(s.table().len(), 4);

        assert_eq!(s.acm_initial, [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(s.segments.len(), 5);
        match &s.segments[0] {
            Segment::Slew {
                to,
                max_rate,
                max_accel,
            } => {
                assert!(close(to.iter().map(|x| x * x).sum::<f64>(), 1.0));
                assert_eq!(*max_rate, 0.5f64.to_radians());
                assert_eq!(*max_accel, 0.01f64.to_radians());
            }
            g => panic!("{g:?}"),
        }
        assert_eq!(s.segments[1], Segment::Hold { duration: 100.0 });
        match &s.segments[2] {
            Segment::Point { body, target, .. } => {
                assert_eq!(*body, s.body[1].1);
                assert_eq!(*target, [0.0, 0.0, 1.0]);
            }
            g => panic!("{g:?}"),
        }
        match &s.segments[3] {
            Segment::Point { target, .. } => assert_eq!(*target, [1.0, 0.0, 0.0]),
            g => panic!("{g:?}"),
        }
        assert_eq!(
            s.segments[4],
            Segment::Scan {
                rate: [0.0, 0.0, 0.1f64.to_radians()],
                duration: 60.0,
                accel: 0.005f64.to_radians()
            }
        );

        assert_eq!(s.params.keep_margin, 0.3e-3);
        assert_eq!(s.params.follow_margin, 2.0e-3);
        assert_eq!(s.params.goal_margin, CmtParams::default().goal_margin);

        let p = s.plant.as_ref().expect("plant");
        assert!(p.enabled);
        assert_eq!(p.inertia_kg_m2, Some([8780.0, 9050.0, 3770.0]));
        assert_eq!(p.damping, Some(0.7));

        let times: Vec<f64> = s.ground.iter().map(|g| g.t_s).collect();
        assert_eq!(times, [200.0, 300.0, 400.0, 500.0]);
        assert_eq!(s.ground[0].expect, Some(true));
        assert_eq!(s.ground[2].expect, Some(false));
        assert_eq!(s.ground[3].expect, None);
        assert_eq!(
            s.ground[0].cmd.op,
            ipc_types::GroundOp::AddConstraint.code()
        );
        let line = s.ground[0].line;
        assert!(VALID.lines().nth(line - 1).unwrap().contains("add D"));
    }

    #[test]
    fn minimal_scenario_uses_defaults_and_toml_number_forms() {
        let text = r#"
name = "min"
duration_s = 1_200
[limits]
controller = "RWA"
[limits.RWA]
rate_deg_s = [1, 1, 0x2]
accel_deg_s2 = [1e-2, 1e-2, 1e-2]
[limits.RCS]
rate_deg_s = [1, 1, 1]
accel_deg_s2 = [1, 1, 1]
[[inertial_vector]]
name = "SUN"
direction = [2, 0, 0]
[[body_vector]]
name = "X"
direction = [0, 3, 0]
[[constraint]]
name = "S"
celestial = "SUN"
body = "X"
half_angle_deg = 30
[acm]
initial_attitude = [0, 0, 0, 2]
"#;
        let s = Scenario::from_str(text, "min.toml").expect("valid");
        assert_eq!(s.duration_s, 1200.0);
        assert_eq!(s.limits.rwa.rate[2], 2f64.to_radians());
        assert_eq!(s.body[0].1, [0.0, 1.0, 0.0]);
        assert_eq!(s.acm_initial, [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(s.constraints[0].sun, 1);
        assert_eq!(s.constraints[0].ctype, ConstraintType::Avoid.code());
        assert_eq!(s.params, CmtParams::default());
        assert!(s.plant.is_none() && s.ground.is_empty() && s.segments.is_empty());
    }

    #[test]
    fn parameters_checked_against_each_other_apply_in_any_order() {
        // raising keep above the default follow margin needs follow raised first
        let text = VALID.replace(
            "keep_margin_mrad = 0.3\nfollow_margin_mrad = 2.0",
            "keep_margin_mrad = 2.5\nfollow_margin_mrad = 3.0",
        );
        assert_ne!(text, VALID);
        let s = Scenario::from_str(&text, "p.toml").expect("valid");
        assert_eq!(s.params.keep_margin, 2.5e-3);
        assert_eq!(s.params.follow_margin, 3.0e-3);
    }

    #[test]
    fn plant_section_enabled_defaults_to_true() {
        let text = VALID.replace("enabled = true\n", "");
        let s = Scenario::from_str(&text, "p.toml").expect("valid");
        assert!(s.plant.expect("plant").enabled);
        let text = VALID.replace("enabled = true\n", "enabled = false\n");
        let s = Scenario::from_str(&text, "p.toml").expect("valid");
        assert!(!s.plant.expect("plant").enabled);
    }

    #[test]
    fn error_display_has_path_line_col_key() {
        let text = VALID.replace("half_angle_deg = 45.0", "half_angle_deg = 200.0");
        let e = Scenario::from_str(&text, "x.toml").unwrap_err();
        let line = VALID
            .lines()
            .position(|l| l == "half_angle_deg = 45.0")
            .unwrap()
            + 1;
        assert_eq!(e.line, line);
        assert_eq!(e.col, 18);
        assert_eq!(e.key, "constraint[1].half_angle_deg");
        assert!(e
            .to_string()
            .starts_with(&format!("x.toml:{line}:18: constraint[1].half_angle_deg: ")));
    }

    #[test]
    fn line_col_counts_chars_and_clamps() {
        assert_eq!(line_col("ab\ncdé f", 0), (1, 1));
        assert_eq!(line_col("ab\ncdé f", 3), (2, 1));
        assert_eq!(line_col("ab\ncdé f", 7), (2, 4));
        assert_eq!(line_col("ab", 99), (1, 3));
    }
}
