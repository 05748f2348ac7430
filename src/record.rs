//! The run directory (INTERFACES.md): `telemetry.csv`, `events.jsonl`, `summary.json`.
//!
//! The same [`Recorder`] is fed by `cmt sim` (in process) and by the recorder process of `cmt run`, so
//! both write identical files for identical inputs. Numbers are written in Rust's shortest round-trip
//! form; a cell that has no value (a constraint not in the table at that time) is empty; a cycle whose
//! detection telemetry never arrived is written as a `GAP` row so nothing is silently lost.

use cmt_core::geom::Geo;
use cmt_math::{angle_between, arr, propagate, propagate_n, quat, rot, to_body, v3, Ellipsoid};
use ipc_types::{
    ConstraintType, Controller, DetectTelemetry, Event, EventKind, Limits, Mode, PlantState,
    Severity, DETECT_PERIOD_S,
};
use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::{BufRead, BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

/// File a restartable recorder keeps its running totals in (see [`Recorder::checkpoint`]).
pub const STATE_FILE: &str = "recorder.state.json";
/// Lines at the end of a reopened [`LineLog`] that a re-delivery (topic history) may repeat.
const REPLAY_WINDOW: usize = 4096;

/// An I/O error with the file it concerns (`DIR/telemetry.csv: No space left on device (os error 28)`).
pub fn io_at(path: &Path) -> impl Fn(std::io::Error) -> std::io::Error + '_ {
    move |e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

/// A file of lines that survives its writer being killed: every line goes out in one `write` (nothing
/// buffered in the process), a reopened log drops an unfinished last line, and a line re-delivered
/// after a restart (a topic's history repeats what the killed writer had already written) is written
/// once: the last [`REPLAY_WINDOW`] lines of the file are remembered and a line equal to one of them
/// consumes it instead of being written again.
pub struct LineLog {
    f: std::fs::File,
    path: PathBuf,
    seen: HashMap<String, u32>,
    buf: String,
}

impl LineLog {
    /// A new, empty file (truncating one that exists).
    pub fn create(path: &Path) -> std::io::Result<LineLog> {
        Ok(LineLog {
            f: fresh_file(path).map_err(io_at(path))?,
            path: path.to_path_buf(),
            seen: HashMap::new(),
            buf: String::new(),
        })
    }

    /// Reopen a log a killed writer left: its complete lines are returned (and remembered for
    /// de-duplication); an unfinished last line is cut off.
    pub fn reopen(path: &Path) -> std::io::Result<(LineLog, Vec<String>)> {
        Self::reopen_lines(path).map_err(io_at(path))
    }

    fn reopen_lines(path: &Path) -> std::io::Result<(LineLog, Vec<String>)> {
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)?;
        let mut lines = Vec::new();
        let mut complete = 0u64;
        {
            let mut r = std::io::BufReader::new(&mut f);
            let mut l = String::new();
            loop {
                l.clear();
                let n = r.read_line(&mut l)?;
                if n == 0 || !l.ends_with('\n') {
                    break;
                }
                complete += n as u64;
                lines.push(l.trim_end_matches('\n').to_string());
            }
        }
        f.set_len(complete)?;
        f.seek(std::io::SeekFrom::End(0))?;
        let mut seen = HashMap::new();
        for l in &lines[lines.len().saturating_sub(REPLAY_WINDOW)..] {
            *seen.entry(l.clone()).or_insert(0) += 1;
        }
        Ok((
            LineLog {
                f,
                path: path.to_path_buf(),
                seen,
                buf: String::new(),
            },
            lines,
        ))
    }

    /// Append one line (without its newline). False when it was a re-delivery of a line already there.
    pub fn write(&mut self, line: &str) -> std::io::Result<bool> {
        if let Some(n) = self.seen.get_mut(line) {
            *n -= 1;
            if *n == 0 {
                self.seen.remove(line);
            }
            return Ok(false);
        }
        self.buf.clear();
        self.buf.push_str(line);
        self.buf.push('\n');
        self.f
            .write_all(self.buf.as_bytes())
            .map_err(io_at(&self.path))?;
        Ok(true)
    }
}

/// The recorder's running totals at a row boundary, with the length of `telemetry.csv` then
/// ([`STATE_FILE`]; floats as their IEEE-754 bits, so a resumed run sums exactly as an uninterrupted one).
#[derive(Serialize, Deserialize)]
struct Saved {
    version: u32,
    columns: Vec<String>,
    telemetry_bytes: u64,
    rows: u64,
    gaps: u64,
    detect_cycles: u64,
    avoid_cycles: u64,
    passthrough_mismatch: u64,
    transient_rows: u64,
    events_dropped: u64,
    rejoin_overdue: bool,
    last_mode: u32,
    min_sep: Vec<u64>,
    max_tacc: Vec<u64>,
    entered: Vec<bool>,
    max_rate_ratio: u64,
    max_accel_ratio: u64,
    max_rate_ratio_transient: u64,
    last_t: u64,
    intervals: Vec<[u64; 2]>,
    open_since: Option<u64>,
    legal_engaged_since: Option<u64>,
    /// Epoch of the last detection telemetry (what a gap row extrapolates from), if any.
    last_tel_epoch: Option<u64>,
}

/// What the recorder needs to know about a constraint column.
#[derive(Debug, Clone)]
pub struct Column {
    pub name: String,
    pub half_angle: f64,
    pub max_time: f64,
    pub ctype: ConstraintType,
}

/// Static description of a run, for the header and the summary.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub scenario: String,
    pub duration_s: f64,
    pub columns: Vec<Column>,
    pub plant: bool,
    pub limits: Limits,
    /// Bound on how long CMT may stay engaged while ACM's command is legal before property 5 counts as
    /// violated, s.
    pub rejoin_bound_s: f64,
}

#[derive(Debug, Clone, Default)]
struct ConsStats {
    min_sep: f64,
    max_tacc: f64,
    /// time of demotion to DETECT, if any (separations after it do not count: the constraint is DETECT)
    demoted_at: Option<f64>,
    entered: bool,
}

/// Streams rows to `telemetry.csv` and events to `events.jsonl`, and gathers the summary.
pub struct Recorder {
    info: RunInfo,
    tel: BufWriter<std::fs::File>,
    tel_path: PathBuf,
    ev: LineLog,
    stats: Vec<ConsStats>,
    rows: u64,
    gaps: u64,
    max_rate_ratio: f64,
    max_accel_ratio: f64,
    intervals: Vec<[f64; 2]>,
    open_since: Option<f64>,
    legal_engaged_since: Option<f64>,
    rejoin_overdue: bool,
    passthrough_mismatch: u64,
    detect_cycles: u64,
    avoid_cycles: u64,
    last_t: f64,
    last_mode: Mode,
    events: u64,
    events_dropped: u64,
    deadline_misses: [u64; 2],
    /// Route events: route_planned, stall, no_route, route_unknown.
    route_events: [u64; 4],
    line: String,
    extra: Map<String, Value>,
    last_tel: Option<DetectTelemetry>,
    transient_rows: u64,
    max_rate_ratio_transient: f64,
    /// Resumed: the epoch of the telemetry last row extrapolates from (see [`Recorder::wants_last`]).
    wants_last: Option<u64>,
    /// Avoidance results detection found missing or invalid at their apply epoch.
    results_missing: u64,
    /// The run was stopped before its end, at this scenario time (see [`Recorder::stop_here`]).
    stopped_at: Option<f64>,
    /// When `telemetry.csv` was last flushed.
    flushed: std::time::Instant,
}

/// Wall time after which rows written are flushed to `telemetry.csv` (checked every 8 rows).
const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_millis(250);

/// A file created anew: an existing one is removed first, so that a reader following the old one (by
/// its inode) sees that it was replaced rather than cut short.
fn fresh_file(path: &Path) -> std::io::Result<std::fs::File> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
        _ => {}
    }
    std::fs::File::create(path)
}

/// Keep sub-sampling between rows for hard cones closer than this to their edge, rad.
const SUBSAMPLE_BAND: f64 = 0.02;

/// The route events counted in summary.json's `route`.
const ROUTE_EVENTS: [&str; 4] = ["route_planned", "stall", "no_route", "route_unknown"];
const SUBSAMPLES: usize = 10;

impl Recorder {
    pub fn create(dir: &Path, info: RunInfo) -> std::io::Result<Recorder> {
        std::fs::create_dir_all(dir).map_err(io_at(dir))?;
        let tel_path = dir.join("telemetry.csv");
        let mut tel = BufWriter::new(fresh_file(&tel_path).map_err(io_at(&tel_path))?);
        let mut h = String::from("t,mode");
        for p in ["cmt", "acm"] {
            for (k, n) in [("q", 4), ("w", 3), ("a", 3)] {
                for i in 1..=n {
                    let _ = write!(h, ",{p}_{k}{i}");
                }
            }
        }
        for c in &info.columns {
            let _ = write!(h, ",sep_{},tacc_{}", c.name, c.name);
        }
        if info.plant {
            h.push_str(
                ",plant_q1,plant_q2,plant_q3,plant_q4,plant_w1,plant_w2,plant_w3,plant_err_rad",
            );
        }
        h.push_str(",flags,controller,rate_ratio,accel_ratio,imminent,dynamic_violation,gap");
        h.push_str(",goal_err,route_left,route_wp");
        writeln!(tel, "{h}").map_err(io_at(&tel_path))?;
        let ev = LineLog::create(&dir.join("events.jsonl"))?;
        Ok(Recorder::new(info, tel, tel_path, ev))
    }

    fn new(
        info: RunInfo,
        tel: BufWriter<std::fs::File>,
        tel_path: PathBuf,
        ev: LineLog,
    ) -> Recorder {
        let stats = info
            .columns
            .iter()
            .map(|_| ConsStats {
                min_sep: f64::INFINITY,
                ..Default::default()
            })
            .collect();
        Recorder {
            info,
            tel,
            tel_path,
            ev,
            stats,
            rows: 0,
            gaps: 0,
            max_rate_ratio: 0.0,
            max_accel_ratio: 0.0,
            intervals: Vec::new(),
            open_since: None,
            legal_engaged_since: None,
            rejoin_overdue: false,
            passthrough_mismatch: 0,
            detect_cycles: 0,
            avoid_cycles: 0,
            last_t: 0.0,
            last_mode: Mode::Pass,
            events: 0,
            events_dropped: 0,
            deadline_misses: [0, 0],
            route_events: [0; 4],
            line: String::with_capacity(1024),
            extra: Map::new(),
            last_tel: None,
            transient_rows: 0,
            max_rate_ratio_transient: 0.0,
            wants_last: None,
            results_missing: 0,
            stopped_at: None,
            flushed: std::time::Instant::now(),
        }
    }

    /// Rows written so far (the next row is for this epoch).
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Save the running totals and the length of `telemetry.csv` ([`STATE_FILE`], replaced atomically),
    /// so that a recorder killed after this point can be [`resume`](Recorder::resume)d here. Events are
    /// not part of it: `events.jsonl` is written line by line and re-read on resume.
    pub fn checkpoint(&mut self, dir: &Path) -> std::io::Result<()> {
        self.tel.flush().map_err(io_at(&self.tel_path))?;
        let telemetry_bytes = self
            .tel
            .get_mut()
            .stream_position()
            .map_err(io_at(&self.tel_path))?;
        let b = f64::to_bits;
        let st = Saved {
            version: 1,
            columns: self.info.columns.iter().map(|c| c.name.clone()).collect(),
            telemetry_bytes,
            rows: self.rows,
            gaps: self.gaps,
            detect_cycles: self.detect_cycles,
            avoid_cycles: self.avoid_cycles,
            passthrough_mismatch: self.passthrough_mismatch,
            transient_rows: self.transient_rows,
            events_dropped: self.events_dropped,
            rejoin_overdue: self.rejoin_overdue,
            last_mode: self.last_mode.code(),
            min_sep: self.stats.iter().map(|c| b(c.min_sep)).collect(),
            max_tacc: self.stats.iter().map(|c| b(c.max_tacc)).collect(),
            entered: self.stats.iter().map(|c| c.entered).collect(),
            max_rate_ratio: b(self.max_rate_ratio),
            max_accel_ratio: b(self.max_accel_ratio),
            max_rate_ratio_transient: b(self.max_rate_ratio_transient),
            last_t: b(self.last_t),
            intervals: self.intervals.iter().map(|[x, y]| [b(*x), b(*y)]).collect(),
            open_since: self.open_since.map(b),
            legal_engaged_since: self.legal_engaged_since.map(b),
            last_tel_epoch: self.last_tel.map(|t| t.header.epoch),
        };
        let text = serde_json::to_string(&st).map_err(std::io::Error::other)?;
        let tmp = dir.join(format!("{STATE_FILE}.tmp"));
        std::fs::write(&tmp, text + "\n").map_err(io_at(&tmp))?;
        std::fs::rename(&tmp, dir.join(STATE_FILE)).map_err(io_at(&tmp))
    }

    /// Continue the run directory a killed recorder left: `telemetry.csv` is cut back to the last
    /// [`checkpoint`](Recorder::checkpoint) and the totals restored from it; `events.jsonl` is reopened
    /// (an unfinished last line dropped) and its events counted again. `Ok(None)` when there is no
    /// checkpoint (the recorder was never started in this directory); an error when there is one that
    /// does not fit (another scenario's, or damaged) — the files are then left as they are.
    pub fn resume(dir: &Path, info: RunInfo) -> std::io::Result<Option<Recorder>> {
        let path = dir.join(STATE_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e),
        };
        let bad = |why: String| std::io::Error::other(format!("{}: {why}", path.display()));
        let st: Saved = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let names: Vec<String> = info.columns.iter().map(|c| c.name.clone()).collect();
        let n = names.len();
        if st.version != 1
            || st.columns != names
            || st.min_sep.len() != n
            || st.max_tacc.len() != n
            || st.entered.len() != n
        {
            return Err(bad(
                "saved for another scenario or another version of the recorder".into(),
            ));
        }
        let tel_path = dir.join("telemetry.csv");
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(&tel_path)
            .map_err(io_at(&tel_path))?;
        if f.metadata().map_err(io_at(&tel_path))?.len() < st.telemetry_bytes {
            return Err(bad(format!(
                "telemetry.csv is shorter than the {} bytes saved",
                st.telemetry_bytes
            )));
        }
        let last_mode = Mode::try_from(st.last_mode)
            .map_err(|_| bad(format!("unknown mode code {}", st.last_mode)))?;
        f.set_len(st.telemetry_bytes).map_err(io_at(&tel_path))?;
        f.seek(std::io::SeekFrom::End(0))
            .map_err(io_at(&tel_path))?;
        let (ev, lines) = LineLog::reopen(&dir.join("events.jsonl"))?;
        let mut r = Recorder::new(info, BufWriter::new(f), tel_path, ev);
        let x = f64::from_bits;
        r.rows = st.rows;
        r.gaps = st.gaps;
        r.detect_cycles = st.detect_cycles;
        r.avoid_cycles = st.avoid_cycles;
        r.passthrough_mismatch = st.passthrough_mismatch;
        r.transient_rows = st.transient_rows;
        r.events_dropped = st.events_dropped;
        r.rejoin_overdue = st.rejoin_overdue;
        r.last_mode = last_mode;
        for (i, c) in r.stats.iter_mut().enumerate() {
            c.min_sep = x(st.min_sep[i]);
            c.max_tacc = x(st.max_tacc[i]);
            c.entered = st.entered[i];
        }
        r.max_rate_ratio = x(st.max_rate_ratio);
        r.max_accel_ratio = x(st.max_accel_ratio);
        r.max_rate_ratio_transient = x(st.max_rate_ratio_transient);
        r.last_t = x(st.last_t);
        r.intervals = st.intervals.iter().map(|[a, b]| [x(*a), x(*b)]).collect();
        r.open_since = st.open_since.map(x);
        r.legal_engaged_since = st.legal_engaged_since.map(x);
        r.wants_last = st.last_tel_epoch;
        for l in &lines {
            // a line that does not parse was not written by a recorder: left in place, not counted
            if let Ok(v) = serde_json::from_str::<Value>(l) {
                let names: Vec<&str> = v["constraints"]
                    .as_array()
                    .map(|a| a.iter().filter_map(|n| n.as_str()).collect())
                    .unwrap_or_default();
                r.absorb(
                    v["kind"].as_str().unwrap_or(""),
                    v["t"].as_f64().unwrap_or(0.0),
                    &names,
                    v["message"].as_str().unwrap_or(""),
                );
            }
        }
        Ok(Some(r))
    }

    /// The epoch of the detection telemetry a resumed recorder still needs: the last one before its
    /// checkpoint, which a gap row extrapolates from (it comes again with the topic's history; until
    /// it does, a gap row is written empty).
    pub fn wants_last(&self) -> Option<u64> {
        self.wants_last.filter(|_| self.last_tel.is_none())
    }

    /// Hand a resumed recorder the telemetry [`wants_last`](Recorder::wants_last) asks for.
    pub fn set_last(&mut self, tel: &DetectTelemetry) {
        if self.wants_last() == Some(tel.header.epoch) {
            self.last_tel = Some(*tel);
        }
    }

    /// Add an extra top-level key to summary.json (e.g. timing, real-time setup).
    pub fn summary_extra(&mut self, key: &str, v: Value) {
        self.extra.insert(key.to_string(), v);
    }

    /// What an event written changes in the summary: the count, a demotion's time, a deadline miss
    /// (a message starting with "avoidance" is avoidance's, any other detection's).
    fn absorb(&mut self, kind: &str, t: f64, names: &[&str], message: &str) {
        self.events += 1;
        if kind == "demotion" {
            for n in names {
                if let Some(i) = self.info.columns.iter().position(|c| c.name == *n) {
                    self.stats[i].demoted_at.get_or_insert(t);
                }
            }
        }
        if kind == "deadline_miss" {
            self.deadline_misses[message.starts_with("avoidance") as usize] += 1;
            // detection's reports of a result it did not get (avoidance's own "finished … after its
            // deadline: discarded" is followed by one of these)
            if ["missing", "rejected", "due in a skipped cycle"]
                .iter()
                .any(|w| message.starts_with(&format!("avoidance result {w}")))
            {
                self.results_missing += 1;
            }
        }
        if let Some(i) = ROUTE_EVENTS.iter().position(|k| *k == kind) {
            self.route_events[i] += 1;
        }
    }

    /// Avoidance results detection found missing or invalid at their apply epoch (so far).
    pub fn results_missing(&self) -> u64 {
        self.results_missing
    }

    /// The run stops here, before its end: [`finish`](Recorder::finish) closes an avoidance still in
    /// progress at the last row instead of the scenario's end.
    pub fn stop_here(&mut self) -> f64 {
        let at = self.rows as f64 * DETECT_PERIOD_S;
        self.stopped_at = Some(at);
        at
    }

    /// One event (written at once; one that is a re-delivery of a line already written is skipped).
    pub fn event(&mut self, e: &Event) -> std::io::Result<()> {
        let kind = EventKind::try_from(e.kind)
            .map(|k| k.as_str())
            .unwrap_or("unknown");
        let sev = Severity::try_from(e.severity)
            .map(|s| s.as_str())
            .unwrap_or("UNKNOWN");
        let mut m = Map::new();
        m.insert("t".into(), json!(e.t));
        m.insert("severity".into(), json!(sev));
        m.insert("kind".into(), json!(kind));
        m.insert("message".into(), json!(e.text.as_str()));
        let names: Vec<&str> = e.names().iter().map(|n| n.as_str()).collect();
        if e.n_names > 0 || kind == "demotion" {
            m.insert("constraints".into(), json!(names));
        }
        if self.ev.write(&Value::Object(m).to_string())? {
            self.absorb(kind, e.t, &names, e.text.as_str());
        }
        Ok(())
    }

    pub fn events_dropped(&mut self, n: u32) {
        self.events_dropped += n as u64;
    }

    /// One detection cycle's row. `geos` resolves each column's geometry at this epoch (for sub-sampling
    /// hard cones between rows); `None` where unknown.
    pub fn row(
        &mut self,
        tel: &DetectTelemetry,
        plant: Option<&PlantState>,
        geos: &[Option<Geo>],
    ) -> std::io::Result<()> {
        self.last_tel = Some(*tel);
        // an avoidance cycle: a request released (every 16th cycle while engaged)
        if tel.cmd.flags & ipc_types::cmd_flags::ENGAGED != 0
            && tel
                .header
                .epoch
                .is_multiple_of(ipc_types::AVOID_PERIOD_CYCLES)
        {
            self.avoid_cycles += 1;
        }
        self.write_row(tel, plant, geos, false)
    }

    fn write_row(
        &mut self,
        tel: &DetectTelemetry,
        plant: Option<&PlantState>,
        geos: &[Option<Geo>],
        gap: bool,
    ) -> std::io::Result<()> {
        self.rows += 1;
        if !gap {
            self.detect_cycles += 1;
        }
        let t = tel.header.t;
        self.last_t = t;
        let s = &tel.cmd.state;
        let mode = Mode::try_from(tel.cmd.mode).unwrap_or(Mode::Escape);
        let l = &mut self.line;
        l.clear();
        let _ = write!(l, "{t},{}", mode.as_str());
        for x in s.q.iter().chain(&s.w).chain(&s.a) {
            let _ = write!(l, ",{x}");
        }
        let a = &tel.acm;
        for x in a.q.iter().chain(&a.w).chain(&a.a) {
            let _ = write!(l, ",{x}");
        }
        let n = (tel.n_constraints as usize).min(tel.names.len());
        let rr = rot(&s.q);
        let w = v3(&s.w);
        let acc = v3(&s.a);
        for (ci, col) in self.info.columns.iter().enumerate() {
            match tel.names[..n].iter().position(|nm| nm.as_str() == col.name) {
                Some(i) => {
                    let sep = tel.sep[i];
                    let _ = write!(l, ",{sep},{}", tel.tacc[i]);
                    let st = &mut self.stats[ci];
                    let counts = st.demoted_at.is_none_or(|d| t < d);
                    let mut m = sep;
                    if col.max_time == 0.0 && sep - col.half_angle < SUBSAMPLE_BAND {
                        if let Some(Some(g)) = geos.get(i) {
                            let (mut r2, mut w2) = (rr, w);
                            let h = DETECT_PERIOD_S / SUBSAMPLES as f64;
                            for j in 1..SUBSAMPLES {
                                let (a2, b2) = propagate(&r2, &w2, &acc, h);
                                r2 = a2;
                                w2 = b2;
                                let cb = to_body(&r2, &g.c_at(j as f64 * h));
                                m = m.min(angle_between(&cb, &g.b));
                            }
                        }
                    }
                    if m.is_finite() && counts {
                        st.min_sep = st.min_sep.min(m);
                    }
                    if counts {
                        st.max_tacc = st.max_tacc.max(tel.tacc[i]);
                        if col.max_time == 0.0 && m < col.half_angle - 1e-9 {
                            st.entered = true;
                        }
                    }
                }
                None => l.push_str(",,"),
            }
        }
        if self.info.plant {
            match plant {
                Some(p) => {
                    for x in p.q.iter().chain(&p.w) {
                        let _ = write!(l, ",{x}");
                    }
                    let _ = write!(l, ",{}", p.err_angle);
                }
                None => l.push_str(",,,,,,,,"),
            }
        }
        let ctrl = Controller::try_from(tel.controller).unwrap_or(Controller::Rcs);
        let _ = write!(
            l,
            ",{},{},{},{},{},{},{}",
            tel.cmd.flags,
            ctrl.as_str(),
            tel.rate_ratio,
            tel.accel_ratio,
            tel.imminent_mask,
            tel.dynamic_violation,
            gap as u8
        );
        // the route columns: empty while passing ACM through, or without a route
        for x in [tel.goal_err, tel.route_left] {
            if x.is_finite() {
                let _ = write!(l, ",{x}");
            } else {
                l.push(',');
            }
        }
        if tel.route_wp >= 0 {
            let _ = write!(l, ",{}", tel.route_wp);
        } else {
            l.push(',');
        }
        writeln!(self.tel, "{l}").map_err(io_at(&self.tel_path))?;
        // whoever follows the file (cmt watch, the live status) sees the rows within a fraction of a
        // second of wall time; the bytes are the same whenever they are flushed
        if self.rows.is_multiple_of(8) && self.flushed.elapsed() >= FLUSH_EVERY {
            self.tel.flush().map_err(io_at(&self.tel_path))?;
            self.flushed = std::time::Instant::now();
        }
        if tel.cmd.flags & ipc_types::cmd_flags::LIMITS_TRANSIENT != 0 {
            // the ellipsoids shrank under CMT (controller switch, resize): physically unavoidable while
            // the rate is brought back inside; reported apart
            self.transient_rows += 1;
            self.max_rate_ratio_transient = self.max_rate_ratio_transient.max(tel.rate_ratio);
        } else {
            self.max_rate_ratio = self.max_rate_ratio.max(tel.rate_ratio);
        }
        self.max_accel_ratio = self.max_accel_ratio.max(tel.accel_ratio);
        // property 4 judges CMT's commands; a gap row is the recorder's own extrapolation of a cycle
        // detection did not report (its CMT and ACM columns extrapolate differently by rounding)
        if !gap && mode == Mode::Pass && (s.q != a.q || s.w != a.w || s.a != a.a) {
            self.passthrough_mismatch += 1;
        }
        // avoidance intervals and the rejoin bound (property 5)
        let engaged = mode != Mode::Pass;
        match (engaged, self.open_since) {
            (true, None) => self.open_since = Some(t),
            (false, Some(t0)) => {
                self.intervals.push([t0, t]);
                self.open_since = None;
            }
            _ => {}
        }
        // SPEC §8.5 bounds the rejoin wherever a route exists: time in which avoidance has proved
        // that none does (DROP/KEEP's case) does not count, and the bound starts afresh after it
        let acm_legal = tel.imminent_mask == 0 && tel.dynamic_violation == 0;
        let no_route = tel.route_status == ipc_types::RouteStatus::NoRoute.code();
        if engaged && acm_legal && !no_route {
            let since = *self.legal_engaged_since.get_or_insert(t);
            if t - since > self.info.rejoin_bound_s {
                self.rejoin_overdue = true;
            }
        } else {
            self.legal_engaged_since = None;
        }
        self.last_mode = mode;
        Ok(())
    }

    /// A cycle with no detection telemetry (detection skipped it, or its telemetry never arrived): the row
    /// shows what the controller flew — the last command extrapolated with its own acceleration, as the
    /// controller does — in the last mode, flagged `INPUT_SUBSTITUTED` and with `gap` = 1, so nothing is
    /// lost and nothing is invented silently.
    pub fn gap_row(&mut self, epoch: u64, plant: Option<&PlantState>) -> std::io::Result<()> {
        self.gaps += 1;
        let Some(mut t) = self.last_tel else {
            // nothing to extrapolate from: the start of the run never arrived; an all-empty row
            self.rows += 1;
            let t = epoch as f64 * DETECT_PERIOD_S;
            let ncols =
                2 + 20 + 2 * self.info.columns.len() + if self.info.plant { 8 } else { 0 } + 6;
            let mut l = format!("{t},PASS");
            for _ in 2..ncols {
                l.push(',');
            }
            l.push_str(",1,,,");
            return writeln!(self.tel, "{l}").map_err(io_at(&self.tel_path));
        };
        let dt = (epoch as f64 - t.header.epoch as f64) * DETECT_PERIOD_S;
        {
            let s = &mut t.acm;
            let (r, w) = propagate_n(&rot(&s.q), &v3(&s.w), &v3(&s.a), dt, 2);
            s.q = quat(&r);
            s.w = arr(&w);
        }
        // CMT's command goes on as detection's own catch-up does: the rate-limited 125 ms step
        let ctrl = Controller::try_from(t.controller).unwrap_or(Controller::Rcs);
        let set = self.info.limits.set(ctrl);
        let (re, ae) = (Ellipsoid::new(set.rate), Ellipsoid::new(set.accel));
        let s = &mut t.cmd.state;
        let (mut r, mut w, a) = (rot(&s.q), v3(&s.w), v3(&s.a));
        for _ in 0..(epoch.saturating_sub(t.header.epoch)).min(1 << 16) {
            let (r2, w2, _, _) = cmt_math::step_limited(&r, &w, &a, DETECT_PERIOD_S, &re, &ae);
            r = r2;
            w = w2;
        }
        let (_, _, a_next, _) = cmt_math::step_limited(&r, &w, &a, DETECT_PERIOD_S, &re, &ae);
        s.q = quat(&r);
        s.w = arr(&w);
        s.a = arr(&a_next);
        t.rate_ratio = re.norm(&w);
        t.accel_ratio = ae.norm(&a_next);
        t.header = ipc_types::Header::new(epoch, t.header.seq);
        t.cmd.header = t.header;
        t.cmd.flags |= ipc_types::cmd_flags::INPUT_SUBSTITUTED;
        self.write_row(&t, plant, &[], true)
    }

    /// Finish: flush files and write summary.json. Returns whether SPEC §8 properties held.
    pub fn finish(mut self, dir: &Path) -> std::io::Result<bool> {
        self.tel.flush().map_err(io_at(&self.tel_path))?;
        if let Some(t0) = self.open_since {
            self.intervals
                .push([t0, self.stopped_at.unwrap_or(self.info.duration_s)]);
        }
        let mut cons = Map::new();
        let mut ok = true;
        for (c, st) in self.info.columns.iter().zip(&self.stats) {
            let counts = c.ctype == ConstraintType::Avoid;
            let violated = if c.max_time == 0.0 {
                st.entered
            } else {
                st.max_tacc > c.max_time + 1e-9
            };
            if counts && violated {
                ok = false;
            }
            let min_sep = if st.min_sep.is_finite() {
                json!(st.min_sep)
            } else {
                Value::Null
            };
            let margin = if st.min_sep.is_finite() {
                json!(st.min_sep - c.half_angle)
            } else {
                Value::Null
            };
            cons.insert(
                c.name.clone(),
                json!({
                    "type": c.ctype.as_str(),
                    "half_angle_rad": c.half_angle,
                    "max_time_s": c.max_time,
                    "min_separation_rad": min_sep,
                    "min_margin_rad": margin,
                    "max_time_inside_s": st.max_tacc,
                    "violated": counts && violated,
                    "rule_broken": violated,
                    "demoted_at_s": st.demoted_at,
                }),
            );
        }
        if self.max_rate_ratio > 1.0 + 1e-9 || self.max_accel_ratio > 1.0 + 1e-9 {
            ok = false;
        }
        if self.passthrough_mismatch > 0 || self.rejoin_overdue {
            ok = false;
        }
        let rejoin = if self.last_mode == Mode::Pass {
            self.intervals.last().map(|iv| iv[1])
        } else {
            None
        };
        let mut m = Map::new();
        m.insert("scenario".into(), json!(self.info.scenario));
        m.insert("duration_s".into(), json!(self.info.duration_s));
        m.insert(
            "cycles".into(),
            json!({"detect": self.detect_cycles, "avoid": self.avoid_cycles, "rows": self.rows, "gaps": self.gaps}),
        );
        m.insert("constraints".into(), Value::Object(cons));
        m.insert("max_rate_ratio".into(), json!(self.max_rate_ratio));
        m.insert("max_accel_ratio".into(), json!(self.max_accel_ratio));
        m.insert(
            "limits_transient".into(),
            json!({"rows": self.transient_rows, "max_rate_ratio": self.max_rate_ratio_transient}),
        );
        m.insert("rejoin_time_s".into(), json!(rejoin));
        m.insert("avoidance_intervals".into(), json!(self.intervals));
        m.insert(
            "deadline_misses".into(),
            json!({"detect": self.deadline_misses[0], "avoid": self.deadline_misses[1]}),
        );
        m.insert(
            "passthrough_mismatches".into(),
            json!(self.passthrough_mismatch),
        );
        m.insert("rejoin_overdue".into(), json!(self.rejoin_overdue));
        let [planned, stalls, no_route, unknown] = self.route_events;
        m.insert(
            "route".into(),
            json!({"planned": planned, "stalls": stalls, "no_route": no_route, "unknown": unknown}),
        );
        m.insert(
            "events".into(),
            json!({"written": self.events, "dropped": self.events_dropped}),
        );
        m.insert("properties_ok".into(), json!(ok));
        for (k, v) in std::mem::take(&mut self.extra) {
            m.insert(k, v);
        }
        let text =
            serde_json::to_string_pretty(&Value::Object(m)).map_err(std::io::Error::other)?;
        let path = dir.join("summary.json");
        std::fs::write(&path, text + "\n").map_err(io_at(&path))?;
        Ok(ok)
    }
}

/// The ellipsoid norm of a command under a limits set, for tools that recompute ratios.
pub fn ratios(limits: &Limits, ctrl: Controller, w: &[f64; 3], a: &[f64; 3]) -> (f64, f64) {
    let s = limits.set(ctrl);
    (
        Ellipsoid::new(s.rate).norm(&v3(w)),
        Ellipsoid::new(s.accel).norm(&v3(a)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{AttitudeState, Ellipsoids, Header, Name, RouteStatus};

    fn info() -> RunInfo {
        let d = std::f64::consts::PI / 180.0;
        let e = |r: f64, a: f64| Ellipsoids {
            rate: [r * d; 3],
            accel: [a * d; 3],
        };
        RunInfo {
            scenario: "t".into(),
            duration_s: 10.0,
            columns: Vec::new(),
            plant: false,
            limits: Limits {
                rwa: e(0.2, 0.0015),
                rcs: e(0.75, 0.02),
                active: Controller::Rcs.code(),
                _pad: 0,
            },
            rejoin_bound_s: 100.0,
        }
    }

    /// A PASS row at epoch `k` whose command is ACM's, rotating with an acceleration (so extrapolations
    /// of CMT's and ACM's columns round differently).
    fn pass_row(k: u64) -> DetectTelemetry {
        let mut t = cmt_core::detect::empty_telemetry();
        t.header = Header::new(k, k);
        let st = AttitudeState {
            q: [
                0.01,
                -0.2,
                0.03,
                (1.0f64 - 0.01 * 0.01 - 0.04 - 0.0009).sqrt(),
            ],
            w: [1.1e-4, 2.3e-4, -0.7e-4],
            a: [3.1e-6, -1.7e-6, 2.9e-6],
        };
        t.cmd.state = st;
        t.cmd.mode = Mode::Pass.code();
        t.acm = st;
        t
    }

    fn mismatches(dir: &Path) -> u64 {
        let s: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        s["passthrough_mismatches"].as_u64().unwrap()
    }

    #[test]
    fn gap_rows_do_not_count_as_passthrough_mismatches_but_real_ones_do() {
        let base = std::env::temp_dir().join(format!("cmt-rec-{}", std::process::id()));
        let dir = base.join("gap");
        let mut r = Recorder::create(&dir, info()).unwrap();
        r.row(&pass_row(0), None, &[]).unwrap();
        for k in 1..40 {
            r.gap_row(k, None).unwrap();
        }
        r.finish(&dir).unwrap();
        assert_eq!(mismatches(&dir), 0);
        // a PASS row whose command is not ACM's is counted
        let dir = base.join("real");
        let mut r = Recorder::create(&dir, info()).unwrap();
        let mut t = pass_row(0);
        t.cmd.state.w[0] += 1e-9;
        r.row(&t, None, &[]).unwrap();
        r.finish(&dir).unwrap();
        assert_eq!(mismatches(&dir), 1);
        let _ = std::fs::remove_dir_all(&base);
    }

    /// The recorder's rejoin bound (SPEC §8.5) over `n` engaged rows with ACM legal, the route in
    /// `status` during rows `[k0, k1)` and planned elsewhere.
    fn overdue_with(n: u64, status: RouteStatus, k0: u64, k1: u64) -> bool {
        let base = std::env::temp_dir().join(format!("cmt-rec-od-{}", std::process::id()));
        let dir = base.join(format!("{}-{k0}-{k1}", status.code()));
        let mut info = info();
        info.duration_s = n as f64 * DETECT_PERIOD_S;
        let mut r = Recorder::create(&dir, info).unwrap();
        for k in 0..n {
            let mut t = pass_row(k);
            t.cmd.mode = Mode::Circulate.code();
            t.route_status = if (k0..k1).contains(&k) {
                status.code()
            } else {
                RouteStatus::Planned.code()
            };
            r.row(&t, None, &[]).unwrap();
        }
        r.finish(&dir).unwrap();
        let s: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        s["rejoin_overdue"].as_bool().unwrap()
    }

    #[test]
    fn the_rejoin_bound_skips_time_in_which_no_route_is_proved_and_only_that() {
        // bound 100 s = 800 rows; 1000 engaged rows with ACM legal
        assert!(overdue_with(1000, RouteStatus::Planned, 0, 0));
        assert!(
            overdue_with(1000, RouteStatus::Unknown, 0, 1000),
            "unknown is no proof"
        );
        assert!(!overdue_with(1000, RouteStatus::NoRoute, 0, 1000));
        // a proof in the middle splits the time: 500 + 400 rows, each under the bound
        assert!(!overdue_with(1000, RouteStatus::NoRoute, 500, 600));
        // ... but not when a stretch after it is longer than the bound
        assert!(overdue_with(1000, RouteStatus::NoRoute, 50, 100));
    }

    fn columns() -> Vec<Column> {
        vec![
            Column {
                name: "SUN".into(),
                half_angle: 0.3,
                max_time: 0.0,
                ctype: ConstraintType::Avoid,
            },
            Column {
                name: "T".into(),
                half_angle: 0.2,
                max_time: 5.0,
                ctype: ConstraintType::Avoid,
            },
        ]
    }

    /// Row `k` of a run that engages, changes its separations and accumulators, and rejoins.
    fn varied_row(k: u64) -> DetectTelemetry {
        let mut t = pass_row(k);
        t.header.t = k as f64 * DETECT_PERIOD_S;
        t.n_constraints = 2;
        t.names[0] = Name::new("SUN").unwrap();
        t.names[1] = Name::new("T").unwrap();
        let x = k as f64;
        t.sep[0] = 0.31 + 0.05 * (0.13 * x).sin();
        t.sep[1] = 0.25 + 0.1 * (0.07 * x).cos();
        t.tacc[1] = if (30..60).contains(&k) {
            (k - 30) as f64 * 0.125
        } else {
            0.0
        };
        t.rate_ratio = 0.5 + 0.4 * (0.05 * x).sin().abs();
        t.accel_ratio = 0.3 + 0.6 * (0.11 * x).cos().abs();
        if (20..70).contains(&k) {
            t.cmd.mode = Mode::Escape.code();
            t.cmd.flags = ipc_types::cmd_flags::ENGAGED;
            t.cmd.state.w[0] += 1e-6 * x;
            t.imminent_mask = (k < 50) as u32;
        }
        t
    }

    fn events_at(k: u64) -> Vec<Event> {
        let mut v = Vec::new();
        if k.is_multiple_of(9) {
            v.push(Event::new(k, Severity::ActivityLo, EventKind::Info, "tick"));
        }
        if k == 40 {
            v.push(
                Event::new(k, Severity::WarningHi, EventKind::Demotion, "demoted")
                    .with_names([&Name::new("T").unwrap()]),
            );
        }
        if k == 33 || k == 45 {
            v.push(Event::new(
                k,
                Severity::WarningHi,
                EventKind::DeadlineMiss,
                "avoidance result missing at its apply epoch",
            ));
        }
        v
    }

    fn info_with_columns() -> RunInfo {
        RunInfo {
            columns: columns(),
            duration_s: 100.0 * DETECT_PERIOD_S,
            ..info()
        }
    }

    /// Feed rows `from..to` and their events, checkpointing every 8 rows as the recorder process does.
    fn feed(r: &mut Recorder, dir: &Path, from: u64, to: u64) {
        for k in from..to {
            for e in events_at(k) {
                r.event(&e).unwrap();
            }
            if k % 17 == 5 {
                r.gap_row(k, None).unwrap();
            } else {
                r.row(&varied_row(k), None, &[]).unwrap();
            }
            if (k + 1) % 8 == 0 {
                r.checkpoint(dir).unwrap();
            }
        }
    }

    #[test]
    fn a_killed_recorder_resumes_to_the_same_files_as_an_uninterrupted_one() {
        let base = std::env::temp_dir().join(format!("cmt-rec-resume-{}", std::process::id()));
        let whole = base.join("whole");
        let mut r = Recorder::create(&whole, info_with_columns()).unwrap();
        feed(&mut r, &whole, 0, 100);
        r.finish(&whole).unwrap();
        let want_tel = std::fs::read(whole.join("telemetry.csv")).unwrap();
        let want_sum = std::fs::read_to_string(whole.join("summary.json")).unwrap();
        let want_ev = std::fs::read(whole.join("events.jsonl")).unwrap();
        // killed at several points, inside and outside the engaged interval and the demotion
        for kill_at in [3u64, 21, 37, 44, 63, 99] {
            let dir = base.join(format!("killed{kill_at}"));
            let mut r = Recorder::create(&dir, info_with_columns()).unwrap();
            r.checkpoint(&dir).unwrap();
            feed(&mut r, &dir, 0, kill_at);
            // SIGKILL: nothing buffered in the process reaches the files, nothing is finished
            std::mem::forget(r);
            let mut r = Recorder::resume(&dir, info_with_columns())
                .unwrap()
                .expect("a checkpoint");
            let from = r.rows();
            assert_eq!(from, kill_at / 8 * 8, "resumes at the last checkpoint");
            // the telemetry of the last real row comes again with the topic's history
            if let Some(e) = r.wants_last() {
                r.set_last(&varied_row(e));
            }
            // the topics' history hands the restarted recorder events it had written before the kill
            // (older than its checkpoint, and since) and the rows since its checkpoint
            for k in from.saturating_sub(20)..from {
                for e in events_at(k) {
                    r.event(&e).unwrap();
                }
            }
            feed(&mut r, &dir, from, 100);
            r.finish(&dir).unwrap();
            assert_eq!(
                std::fs::read(dir.join("telemetry.csv")).unwrap(),
                want_tel,
                "telemetry after a kill at row {kill_at}"
            );
            assert_eq!(
                std::fs::read_to_string(dir.join("summary.json")).unwrap(),
                want_sum,
                "summary after a kill at row {kill_at}"
            );
            assert_eq!(
                std::fs::read(dir.join("events.jsonl")).unwrap(),
                want_ev,
                "events after a kill at row {kill_at}"
            );
        }
        // the run exercised what is restored: an interval, a demotion, misses, gaps, a timed cone
        let s: Value = serde_json::from_str(&want_sum).unwrap();
        assert_eq!(s["avoidance_intervals"].as_array().unwrap().len(), 1);
        assert_eq!(s["deadline_misses"]["avoid"], 2);
        assert!(s["cycles"]["gaps"].as_u64().unwrap() >= 5);
        assert!(s["constraints"]["T"]["demoted_at_s"].as_f64().is_some());
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn a_checkpoint_of_another_scenario_is_refused_and_changes_nothing() {
        let dir = std::env::temp_dir().join(format!("cmt-rec-refuse-{}", std::process::id()));
        let mut r = Recorder::create(&dir, info_with_columns()).unwrap();
        feed(&mut r, &dir, 0, 16);
        std::mem::forget(r);
        let before = std::fs::read(dir.join("telemetry.csv")).unwrap();
        let other = RunInfo {
            columns: columns()[..1].to_vec(),
            ..info_with_columns()
        };
        let e = Recorder::resume(&dir, other).err().expect("refused");
        assert!(e.to_string().contains(STATE_FILE), "{e}");
        assert_eq!(std::fs::read(dir.join("telemetry.csv")).unwrap(), before);
        // no checkpoint at all: nothing to resume
        std::fs::remove_file(dir.join(STATE_FILE)).unwrap();
        assert!(Recorder::resume(&dir, info_with_columns())
            .unwrap()
            .is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_reopened_line_log_drops_an_unfinished_line_and_writes_a_redelivered_one_once() {
        let dir = std::env::temp_dir().join(format!("cmt-linelog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("log");
        std::fs::write(&p, "a\nb\nb\nc\nunfinish").unwrap();
        let (mut log, lines) = LineLog::reopen(&p).unwrap();
        assert_eq!(lines, ["a", "b", "b", "c"]);
        // history re-delivers b, b, c (already there) and then the new d, b
        let wrote: Vec<bool> = ["b", "b", "c", "d", "b"]
            .iter()
            .map(|l| log.write(l).unwrap())
            .collect();
        assert_eq!(wrote, [false, false, false, true, true]);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "a\nb\nb\nc\nd\nb\n");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
