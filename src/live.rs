//! What a run directory says while it is being written — the model behind `cmt run`'s and `cmt sim`'s
//! live status ([`status`]) and `cmt watch` ([`watch`]).
//!
//! Everything here only reads: the run directory's files (`telemetry.csv`, `events.jsonl`,
//! `timing.csv`, `processes.json`, `run.json`, `scenario.toml`, `summary.json`) and `/proc`. The
//! recorder writes whole lines (events and timing one `write` per line, telemetry flushed at least every
//! 250 ms of wall time), so following the files sees the run as it goes without touching it: an observer
//! never changes what a run does or writes.

pub mod status;
pub mod watch;

use hdrhistogram::Histogram;
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Most bytes one [`Tail::read`] takes (the rest comes on the next).
const READ_CHUNK: usize = 4 << 20;
/// Events a [`View`] keeps for display (the counts cover all of them).
const EVENTS_KEPT: usize = 4000;
/// Points per cone a [`View`] keeps for the margin chart before halving its resolution.
const SERIES_POINTS: usize = 4096;

/// Follows a file that is appended to in whole lines: each [`read`](Tail::read) returns the complete
/// lines added since the last one. A file replaced by a new one (a new run in the directory: the
/// recorder and the supervisor create files anew) starts over from its beginning; a file cut back to a
/// line boundary (a restarted recorder resuming from its checkpoint) continues from the cut, and the rows
/// written again after it are recognised by their time (see [`View::row`]).
pub struct Tail {
    path: PathBuf,
    pos: u64,
    /// Which file was read: device, inode and creation time (an inode number alone may be reused at
    /// once by the file that replaces a removed one).
    id: Option<(u64, u64, Option<std::time::SystemTime>)>,
}

impl Tail {
    pub fn new(path: PathBuf) -> Tail {
        Tail {
            path,
            pos: 0,
            id: None,
        }
    }

    /// `(replaced, lines)`: whether the file is another one than at the last call (a new run), and the
    /// complete lines (without their newline) added since.
    pub fn read(&mut self) -> (bool, Vec<String>) {
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return (false, Vec::new());
        };
        let Ok(md) = f.metadata() else {
            return (false, Vec::new());
        };
        let mut replaced = false;
        let id = Some((md.dev(), md.ino(), md.created().ok()));
        if self.id != id {
            replaced = self.id.is_some();
            self.id = id;
            self.pos = 0;
        } else if md.len() < self.pos {
            self.pos = md.len();
        }
        let want = (md.len() - self.pos).min(READ_CHUNK as u64) as usize;
        let mut buf = vec![0u8; want];
        let got = f
            .seek(std::io::SeekFrom::Start(self.pos))
            .and_then(|_| f.read(&mut buf))
            .unwrap_or(0);
        buf.truncate(got);
        let Some(end) = buf.iter().rposition(|b| *b == b'\n') else {
            return (replaced, Vec::new());
        };
        self.pos += end as u64 + 1;
        let lines = String::from_utf8_lossy(&buf[..end])
            .split('\n')
            .map(str::to_string)
            .collect();
        (replaced, lines)
    }
}

/// One constraint column of the telemetry, with what the scenario says about it.
#[derive(Debug, Clone)]
pub struct Cone {
    pub name: String,
    /// Θ, rad (NaN when the run directory has no usable scenario.toml).
    pub half_angle: f64,
    /// T, s (0: hard).
    pub max_time: f64,
    /// `AVOID`, `DETECT`, `OFF` (`?` unknown).
    pub ctype: String,
    /// When a DROP/KEEP demotion made it DETECT (events.jsonl `demotion`).
    pub demoted_at: Option<f64>,
    /// At the last row: separation, rad, and time in the cone, s (NaN: not in the table then).
    pub sep: f64,
    pub tacc: f64,
    /// Smallest separation − Θ while AVOID, rad, and longest time inside, s, over the rows so far.
    pub min_margin: f64,
    pub max_tacc: f64,
    /// (t, separation − Θ) at a resolution of `series_step` rows (the minimum over each step).
    pub margins: Vec<(f64, f64)>,
}

impl Cone {
    /// Counts as AVOID at time `t` (not demoted by then).
    pub fn avoid_at(&self, t: f64) -> bool {
        self.ctype == "AVOID" && self.demoted_at.is_none_or(|d| t < d)
    }

    pub fn timed(&self) -> bool {
        self.max_time > 0.0
    }

    /// Separation − Θ at the last row, rad.
    pub fn margin(&self) -> f64 {
        self.sep - self.half_angle
    }
}

/// The telemetry columns a view reads, by position in the header.
#[derive(Debug, Clone, Default)]
struct Cols {
    t: usize,
    mode: usize,
    controller: Option<usize>,
    rate: Option<usize>,
    accel: Option<usize>,
    gap: Option<usize>,
    /// (sep_, tacc_) of each cone, in `View::cones` order.
    cones: Vec<(usize, Option<usize>)>,
}

/// The last telemetry row.
#[derive(Debug, Clone, Default)]
pub struct Row {
    pub t: f64,
    pub mode: String,
    pub controller: String,
    pub rate_ratio: f64,
    pub accel_ratio: f64,
    pub gap: bool,
}

/// One line of events.jsonl.
#[derive(Debug, Clone)]
pub struct Ev {
    pub t: f64,
    pub severity: String,
    pub kind: String,
    pub message: String,
}

/// Timing figures of one task, from timing.csv.
pub struct Task {
    pub name: String,
    pub cycles: u64,
    pub misses: u64,
    pub slips: u64,
    pub late: u64,
    pub dropped: u64,
    /// Response time (release to end of cycle), µs.
    pub response: Histogram<u64>,
}

impl Task {
    fn new(name: &str) -> Task {
        Task {
            name: name.to_string(),
            cycles: 0,
            misses: 0,
            slips: 0,
            late: 0,
            dropped: 0,
            // up to a minute (longer responses count as a minute), three significant figures
            response: Histogram::new_with_bounds(1, 60_000_000, 3)
                .expect("1 µs to 60 s at 3 significant figures is a valid histogram"),
        }
    }

    /// Response-time percentile, µs (NaN before the first cycle).
    pub fn response_us(&self, q: f64) -> f64 {
        if self.response.is_empty() {
            f64::NAN
        } else {
            self.response.value_at_quantile(q) as f64
        }
    }
}

/// A process of the run (processes.json) and what /proc says about it.
#[derive(Debug, Clone)]
pub struct Proc {
    pub name: String,
    pub pid: u32,
    pub state: ProcState,
    /// Restarts after a death (the supervisor's `fault` events).
    pub restarts: u32,
}

impl Proc {
    /// Its state in words; the processes of a finished run have exited (the supervisor is exiting).
    pub fn state_text(&self, finished: bool) -> &'static str {
        if finished {
            "exited"
        } else {
            self.state.as_str()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcState {
    Up,
    Stopped,
    Gone,
}

impl ProcState {
    pub fn as_str(self) -> &'static str {
        match self {
            ProcState::Up => "up",
            ProcState::Stopped => "STOPPED",
            ProcState::Gone => "gone",
        }
    }

    fn of(pid: u32) -> ProcState {
        match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
            Ok(s) => match s.rsplit(')').next().map(str::trim_start) {
                Some(r) if r.starts_with('T') || r.starts_with('t') => ProcState::Stopped,
                Some(r) if r.starts_with('Z') || r.starts_with('X') => ProcState::Gone,
                _ => ProcState::Up,
            },
            Err(_) => ProcState::Gone,
        }
    }
}

/// How a finished run ended (summary.json).
#[derive(Debug, Clone)]
pub struct Finished {
    pub properties_ok: bool,
    /// `interrupted.signal`, if the run did not reach its end.
    pub interrupted: Option<String>,
}

/// The run as its directory shows it so far.
pub struct View {
    pub dir: PathBuf,
    pub name: String,
    pub duration_s: f64,
    /// From run.json: a `cmt run` directory, its speed and clock.
    pub testbed: bool,
    pub speed: f64,
    pub lockstep: bool,
    pub cones: Vec<Cone>,
    cols: Option<Cols>,
    pub rows: u64,
    pub gaps: u64,
    pub last: Option<Row>,
    /// (t, mode) at the first row and at every change of mode.
    pub modes: Vec<(f64, String)>,
    /// The last [`EVENTS_KEPT`] events, and how many there were by severity.
    pub events: Vec<Ev>,
    pub event_counts: BTreeMap<String, u64>,
    pub tasks: Vec<Task>,
    timing_cols: Option<BTreeMap<String, usize>>,
    pub procs: Vec<Proc>,
    restarts: BTreeMap<String, u32>,
    pub finished: Option<Finished>,
    /// Rows per point of [`Cone::margins`].
    series_step: u64,
}

impl View {
    pub fn new(dir: &Path) -> View {
        View {
            dir: dir.to_path_buf(),
            name: dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            duration_s: f64::NAN,
            testbed: false,
            speed: 1.0,
            lockstep: false,
            cones: Vec::new(),
            cols: None,
            rows: 0,
            gaps: 0,
            last: None,
            modes: Vec::new(),
            events: Vec::new(),
            event_counts: BTreeMap::new(),
            tasks: Vec::new(),
            timing_cols: None,
            procs: Vec::new(),
            restarts: BTreeMap::new(),
            finished: None,
            series_step: 1,
        }
    }

    /// Read the run's description (scenario.toml, run.json): name, duration, the constraints' Θ, T
    /// and type, speed and clock. Called again when the telemetry header comes.
    fn describe(&mut self) {
        if let Ok(text) = std::fs::read_to_string(self.dir.join("scenario.toml")) {
            if let Ok(sc) = crate::scenario::Scenario::from_str(&text, "scenario.toml") {
                self.name = sc.name.clone();
                self.duration_s = sc.duration_s;
                self.cones = crate::sim::columns(&sc)
                    .into_iter()
                    .map(|c| new_cone(&c.name, c.half_angle, c.max_time, c.ctype.as_str()))
                    .collect();
            }
        }
        if let Some(v) = read_json(&self.dir.join("run.json")) {
            self.testbed = true;
            self.speed = v["speed"].as_f64().unwrap_or(1.0);
            self.lockstep = v["lockstep"].as_bool().unwrap_or(false);
        }
    }

    /// The telemetry header: which column is which; cones the scenario does not name get a column
    /// of their own with unknown Θ.
    fn header(&mut self, line: &str) {
        self.describe();
        let head: Vec<&str> = line.split(',').collect();
        let at = |n: &str| head.iter().position(|h| *h == n);
        let mut cones = Vec::new();
        let mut idx = Vec::new();
        for (i, h) in head.iter().enumerate() {
            if let Some(name) = h.strip_prefix("sep_") {
                let c = self
                    .cones
                    .iter()
                    .find(|c| c.name == name)
                    .cloned()
                    .unwrap_or_else(|| new_cone(name, f64::NAN, 0.0, "?"));
                cones.push(c);
                idx.push((i, at(&format!("tacc_{name}"))));
            }
        }
        self.cones = cones;
        self.cols = Some(Cols {
            t: at("t").unwrap_or(0),
            mode: at("mode").unwrap_or(1),
            controller: at("controller"),
            rate: at("rate_ratio"),
            accel: at("accel_ratio"),
            gap: at("gap"),
            cones: idx,
        });
    }

    /// One line of telemetry.csv (the header, or a row). A row not later than the last one is a row
    /// written again by a resumed recorder, already counted.
    pub fn telemetry_line(&mut self, line: &str) {
        if line.starts_with("t,") {
            self.header(line);
            return;
        }
        let Some(cols) = &self.cols else {
            return;
        };
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok());
        let Some(t) = num(cols.t) else {
            return;
        };
        if self.last.as_ref().is_some_and(|r| t <= r.t) {
            return;
        }
        let text = |i: Option<usize>| i.and_then(|i| f.get(i)).unwrap_or(&"").to_string();
        let row = Row {
            t,
            mode: text(Some(cols.mode)),
            controller: text(cols.controller),
            rate_ratio: cols.rate.and_then(num).unwrap_or(f64::NAN),
            accel_ratio: cols.accel.and_then(num).unwrap_or(f64::NAN),
            gap: cols.gap.and_then(num) == Some(1.0),
        };
        let idx = cols.cones.clone();
        self.rows += 1;
        self.gaps += row.gap as u64;
        if self.modes.last().is_none_or(|(_, m)| *m != row.mode) {
            self.modes.push((t, row.mode.clone()));
        }
        let fresh_point = (self.rows - 1).is_multiple_of(self.series_step);
        for (c, (si, ti)) in self.cones.iter_mut().zip(idx) {
            c.sep = num(si).unwrap_or(f64::NAN);
            c.tacc = ti.and_then(num).unwrap_or(f64::NAN);
            if c.tacc.is_finite() {
                c.max_tacc = c.max_tacc.max(c.tacc);
            }
            let m = c.margin();
            if !m.is_finite() {
                continue;
            }
            if c.avoid_at(t) {
                c.min_margin = c.min_margin.min(m);
            }
            match c.margins.last_mut() {
                Some(p) if !fresh_point => p.1 = p.1.min(m),
                _ => c.margins.push((t, m)),
            }
        }
        if self.cones.iter().any(|c| c.margins.len() > SERIES_POINTS) {
            self.series_step *= 2;
            for c in &mut self.cones {
                c.margins = c
                    .margins
                    .chunks(2)
                    .map(|p| (p[0].0, p.iter().map(|x| x.1).fold(f64::INFINITY, f64::min)))
                    .collect();
            }
        }
        self.last = Some(row);
    }

    /// One line of events.jsonl.
    pub fn event_line(&mut self, line: &str) -> Option<Ev> {
        let v: Value = serde_json::from_str(line).ok()?;
        let s = |k: &str| v[k].as_str().unwrap_or("").to_string();
        let e = Ev {
            t: v["t"].as_f64().unwrap_or(f64::NAN),
            severity: s("severity"),
            kind: s("kind"),
            message: s("message"),
        };
        if e.kind == "demotion" {
            for n in v["constraints"].as_array().into_iter().flatten() {
                if let Some(c) = self.cones.iter_mut().find(|c| Some(&*c.name) == n.as_str()) {
                    c.demoted_at.get_or_insert(e.t);
                }
            }
        }
        if let Some(name) = restarted_process(&e) {
            *self.restarts.entry(name).or_insert(0) += 1;
        }
        *self.event_counts.entry(e.severity.clone()).or_insert(0) += 1;
        self.events.push(e.clone());
        if self.events.len() > EVENTS_KEPT + EVENTS_KEPT / 4 {
            self.events.drain(..self.events.len() - EVENTS_KEPT);
        }
        Some(e)
    }

    /// One line of timing.csv (the header, or a task cycle).
    pub fn timing_line(&mut self, line: &str) {
        let f: Vec<&str> = line.split(',').collect();
        if f.first() == Some(&"task") {
            self.timing_cols = Some(
                f.iter()
                    .enumerate()
                    .map(|(i, h)| (h.to_string(), i))
                    .collect(),
            );
            return;
        }
        let Some(cols) = &self.timing_cols else {
            return;
        };
        let get = |k: &str| {
            cols.get(k)
                .and_then(|&i| f.get(i))
                .and_then(|x| x.parse::<f64>().ok())
        };
        let Some(name) = f.first() else {
            return;
        };
        let (resp, miss, slip, late, dropped) = (
            get("response_us"),
            get("deadline_miss"),
            get("slip"),
            get("input_late"),
            get("inputs_dropped"),
        );
        let i = match self.tasks.iter().position(|t| t.name == *name) {
            Some(i) => i,
            None => {
                self.tasks.push(Task::new(name));
                self.tasks.len() - 1
            }
        };
        let task = &mut self.tasks[i];
        task.cycles += 1;
        task.misses += (miss == Some(1.0)) as u64;
        task.slips += (slip == Some(1.0)) as u64;
        task.late += (late == Some(1.0)) as u64;
        task.dropped += dropped.unwrap_or(0.0) as u64;
        if let Some(r) = resp.filter(|r| r.is_finite()) {
            task.response.saturating_record(r.max(0.0).round() as u64);
        }
    }

    /// processes.json and /proc now; summary.json once it is there.
    pub fn refresh_processes(&mut self) {
        if let Some(v) = read_json(&self.dir.join("processes.json")) {
            let mut procs: Vec<Proc> = v
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(name, pid)| {
                    let pid = pid.as_u64()? as u32;
                    Some(Proc {
                        name: name.clone(),
                        pid,
                        state: ProcState::of(pid),
                        restarts: self.restarts.get(name).copied().unwrap_or(0),
                    })
                })
                .collect();
            let order = |n: &str| {
                crate::topology::Role::START
                    .iter()
                    .rev()
                    .position(|r| r.name() == n)
                    .unwrap_or(usize::MAX)
            };
            procs.sort_by_key(|p| (order(&p.name), p.name.clone()));
            self.procs = procs;
        }
        if self.finished.is_none() {
            if let Some(v) = read_json(&self.dir.join("summary.json")) {
                self.finished = Some(Finished {
                    properties_ok: v["properties_ok"].as_bool().unwrap_or(false),
                    interrupted: v["interrupted"].as_object().map(|i| {
                        i.get("signal")
                            .and_then(|s| s.as_str())
                            .unwrap_or("?")
                            .to_string()
                    }),
                });
            }
        }
    }

    /// Is a supervisor (`cmt run`) still writing the directory?
    pub fn live(&self) -> bool {
        self.finished.is_none()
            && self
                .procs
                .iter()
                .any(|p| p.name == "supervisor" && p.state != ProcState::Gone)
    }

    /// Time of the last row, s (0 before the first).
    pub fn t(&self) -> f64 {
        self.last.as_ref().map_or(0.0, |r| r.t)
    }

    /// The AVOID cone nearest to its edge at the last row, and its margin (rad).
    pub fn nearest_avoid(&self) -> Option<(&Cone, f64)> {
        let t = self.t();
        self.cones
            .iter()
            .filter(|c| c.avoid_at(t) && c.margin().is_finite())
            .map(|c| (c, c.margin()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// The hard AVOID cone that came closest to its edge so far (its `min_margin`).
    pub fn closest_hard(&self) -> Option<&Cone> {
        self.cones
            .iter()
            .filter(|c| !c.timed() && c.min_margin.is_finite())
            .min_by(|a, b| a.min_margin.total_cmp(&b.min_margin))
    }

    /// The mode at the last row and since when.
    pub fn mode_since(&self) -> Option<(&str, f64)> {
        self.modes.last().map(|(t, m)| (m.as_str(), *t))
    }
}

fn new_cone(name: &str, half_angle: f64, max_time: f64, ctype: &str) -> Cone {
    Cone {
        name: name.to_string(),
        half_angle,
        max_time,
        ctype: ctype.to_string(),
        demoted_at: None,
        sep: f64::NAN,
        tacc: f64::NAN,
        min_margin: f64::INFINITY,
        max_tacc: 0.0,
        margins: Vec::new(),
    }
}

fn read_json(p: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

/// The process a supervisor's "process NAME (pid N) died …; restarting" event names.
fn restarted_process(e: &Ev) -> Option<String> {
    if e.kind != "fault" || !e.message.ends_with("restarting") {
        return None;
    }
    let rest = e.message.strip_prefix("process ")?;
    Some(rest.split(' ').next()?.to_string())
}

/// The run directory's files followed into a [`View`]. Replaying a finished run, lines wait here until
/// the replay clock reaches their time.
pub struct Feed {
    tel: Tail,
    ev: Tail,
    tim: Tail,
    /// Lines read but not yet due: (time, line) per file.
    tel_q: std::collections::VecDeque<(f64, String)>,
    ev_q: std::collections::VecDeque<(f64, String)>,
    tim_q: std::collections::VecDeque<(f64, String)>,
    /// The last time processes.json and summary.json were read.
    refreshed: Option<std::time::Instant>,
    /// Lines the last [`pump`](Feed::pump) read from the files.
    last_read: usize,
}

impl Feed {
    pub fn new(dir: &Path) -> Feed {
        Feed {
            tel: Tail::new(dir.join("telemetry.csv")),
            ev: Tail::new(dir.join("events.jsonl")),
            tim: Tail::new(dir.join("timing.csv")),
            tel_q: Default::default(),
            ev_q: Default::default(),
            tim_q: Default::default(),
            refreshed: None,
            last_read: 0,
        }
    }

    /// Read what the files have added and apply to `view` every line up to time `until` (s of the run;
    /// infinity: everything). Returns the events applied. A file replaced by a new run starts the view
    /// afresh.
    pub fn pump(&mut self, view: &mut View, until: f64) -> Vec<Ev> {
        // processes.json and summary.json before the files: the recorder writes summary.json after its
        // last row and event, so a run seen finished here has its files complete for the reads below
        if self
            .refreshed
            .is_none_or(|r| r.elapsed() > std::time::Duration::from_millis(200))
        {
            view.refresh_processes();
            self.refreshed = Some(std::time::Instant::now());
        }
        let (r1, tel) = self.tel.read();
        let (r2, ev) = self.ev.read();
        let (r3, tim) = self.tim.read();
        self.last_read = tel.len() + ev.len() + tim.len();
        if r1 || r2 || r3 {
            *view = View::new(&view.dir);
            self.tel_q.clear();
            self.ev_q.clear();
            self.tim_q.clear();
        }
        // a header sorts before every row (time −∞); a line without a time goes with the one before
        let mut last = f64::NEG_INFINITY;
        for l in tel {
            let t = if l.starts_with("t,") {
                f64::NEG_INFINITY
            } else {
                l.split(',')
                    .next()
                    .and_then(|x| x.parse().ok())
                    .unwrap_or(last)
            };
            last = t;
            self.tel_q.push_back((t, l));
        }
        for l in ev {
            let t = serde_json::from_str::<Value>(&l)
                .ok()
                .and_then(|v| v["t"].as_f64())
                .unwrap_or(f64::NEG_INFINITY);
            self.ev_q.push_back((t, l));
        }
        let mut last = f64::NEG_INFINITY;
        for l in tim {
            let t = l
                .split(',')
                .nth(2)
                .and_then(|x| x.parse().ok())
                .unwrap_or(last);
            last = t;
            self.tim_q.push_back((t, l));
        }
        while self.tel_q.front().is_some_and(|(t, _)| *t <= until) {
            if let Some((_, l)) = self.tel_q.pop_front() {
                view.telemetry_line(&l);
            }
        }
        let mut out = Vec::new();
        while self.ev_q.front().is_some_and(|(t, _)| *t <= until) {
            if let Some(e) = self.ev_q.pop_front().and_then(|(_, l)| view.event_line(&l)) {
                out.push(e);
            }
        }
        while self.tim_q.front().is_some_and(|(t, _)| *t <= until) {
            if let Some((_, l)) = self.tim_q.pop_front() {
                view.timing_line(&l);
            }
        }
        out
    }

    /// Is anything read and not yet applied (a replay not at its end)?
    pub fn pending(&self) -> bool {
        !(self.tel_q.is_empty() && self.ev_q.is_empty() && self.tim_q.is_empty())
    }

    /// Did the last [`pump`](Feed::pump) find nothing new in the files?
    pub fn caught_up(&self) -> bool {
        self.last_read == 0
    }
}

/// Seconds as `m:ss` or `h:mm:ss`.
pub fn clock(s: f64) -> String {
    let s = s.max(0.0) as u64;
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

/// A margin in the unit that reads best: mrad below 0.1 rad, degrees above.
pub fn fmt_margin(rad: f64) -> String {
    if !rad.is_finite() {
        "–".to_string()
    } else if rad.abs() < 0.1 {
        format!("{:+.2} mrad", rad * 1e3)
    } else {
        format!("{:+.2}°", rad.to_degrees())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cmt-live-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn tail_returns_complete_lines_only_and_follows_a_cut_and_a_new_file() {
        let d = tmp("tail");
        let p = d.join("f");
        std::fs::write(&p, "a\nb\npart").unwrap();
        let mut t = Tail::new(p.clone());
        assert_eq!(t.read(), (false, vec!["a".to_string(), "b".to_string()]));
        assert_eq!(t.read(), (false, vec![]));
        std::fs::write(&p, "a\nb\npartial\nc\n").unwrap();
        // the same file rewritten in place (same inode): continues after what was read
        assert_eq!(t.read().1, vec!["partial".to_string(), "c".to_string()]);
        // cut back to a line boundary (a resumed recorder), then appended again
        let f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
        f.set_len(2).unwrap();
        drop(f);
        assert_eq!(t.read(), (false, vec![]));
        std::fs::OpenOptions::new()
            .append(true)
            .open(&p)
            .and_then(|mut f| std::io::Write::write_all(&mut f, b"b\n"))
            .unwrap();
        assert_eq!(t.read().1, vec!["b".to_string()]);
        // a new file in its place: from its beginning, flagged
        std::fs::remove_file(&p).unwrap();
        std::fs::write(&p, "x\n").unwrap();
        assert_eq!(t.read(), (true, vec!["x".to_string()]));
    }

    #[test]
    fn rows_written_again_after_a_resume_are_not_counted_twice() {
        let d = tmp("rows");
        let mut v = View::new(&d);
        v.telemetry_line("t,mode,sep_A,tacc_A,gap");
        v.telemetry_line("0,PASS,0.7,0,0");
        v.telemetry_line("0.125,ESCAPE,0.6,0,0");
        v.telemetry_line("0.125,ESCAPE,0.6,0,0");
        v.telemetry_line("0.25,ESCAPE,0.5,0,1");
        assert_eq!((v.rows, v.gaps), (3, 1));
        assert_eq!(
            v.modes,
            vec![(0.0, "PASS".into()), (0.125, "ESCAPE".into())]
        );
        // no scenario.toml: the cone is known by its column only
        assert_eq!(v.cones.len(), 1);
        assert!(v.cones[0].half_angle.is_nan());
        assert!(v.nearest_avoid().is_none());
    }

    #[test]
    fn a_demotion_ends_a_cones_avoid_margin_and_a_death_counts_a_restart() {
        let d = tmp("demote");
        std::fs::write(
            d.join("scenario.toml"),
            std::fs::read_to_string(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/short_cone.toml"),
            )
            .unwrap(),
        )
        .unwrap();
        let mut v = View::new(&d);
        v.telemetry_line("t,mode,sep_CONE,tacc_CONE,gap");
        let name = v.cones[0].name.clone();
        assert!(v.cones[0].half_angle.is_finite(), "Θ from scenario.toml");
        let theta = v.cones[0].half_angle;
        v.telemetry_line(&format!("0,PASS,{},0,0", theta + 0.01));
        let (c, m) = v.nearest_avoid().unwrap();
        assert_eq!(c.name, name);
        assert!((m - 0.01).abs() < 1e-12);
        v.event_line(&format!(
            r#"{{"t":0.1,"severity":"WARNING_HI","kind":"demotion","constraints":["{name}"],"message":"x"}}"#
        ));
        v.telemetry_line(&format!("0.125,PASS,{},0,0", theta - 0.2));
        assert!(v.nearest_avoid().is_none(), "demoted: DETECT from t = 0.1");
        assert!((v.cones[0].min_margin - 0.01).abs() < 1e-12);
        v.event_line(r#"{"t":1,"severity":"WARNING_HI","kind":"fault","message":"process detect (pid 12) died (signal: 9 (SIGKILL)); restarting"}"#);
        assert_eq!(v.restarts.get("detect"), Some(&1));
        assert_eq!(v.event_counts.get("WARNING_HI"), Some(&2));
    }

    #[test]
    fn timing_lines_count_misses_and_late_inputs_per_task() {
        let d = tmp("timing");
        let mut v = View::new(&d);
        v.timing_line("task,epoch,release_s,wake_latency_us,exec_us,response_us,deadline_miss,slip,start_us,out_us,inputs_dropped,input_late");
        v.timing_line("detect,0,0,10,50,60,0,0,0,0,0,1");
        v.timing_line("detect,1,0.125,10,50,200000,1,0,0,0,2,0");
        v.timing_line("acm,0,0,10,50,70,0,0,0,0,0,0");
        let d = &v.tasks[0];
        assert_eq!(
            (d.name.as_str(), d.cycles, d.misses, d.late, d.dropped),
            ("detect", 2, 1, 1, 2)
        );
        assert!(d.response_us(1.0) >= 199_000.0);
        assert_eq!(v.tasks[1].cycles, 1);
    }

    #[test]
    fn a_replay_applies_lines_up_to_its_clock() {
        let d = tmp("replay");
        std::fs::write(
            d.join("telemetry.csv"),
            "t,mode,gap\n0,PASS,0\n1,ESCAPE,0\n2,PASS,0\n",
        )
        .unwrap();
        std::fs::write(
            d.join("events.jsonl"),
            "{\"t\":1,\"severity\":\"ACTIVITY_HI\",\"kind\":\"mode_change\",\"message\":\"m\"}\n",
        )
        .unwrap();
        let mut f = Feed::new(&d);
        let mut v = View::new(&d);
        assert!(f.pump(&mut v, 0.5).is_empty());
        assert_eq!(v.rows, 1);
        assert!(f.pending());
        assert_eq!(f.pump(&mut v, 1.0).len(), 1);
        assert_eq!(v.mode_since(), Some(("ESCAPE", 1.0)));
        f.pump(&mut v, f64::INFINITY);
        assert_eq!(v.rows, 3);
        assert!(!f.pending());
    }
}
