//! The live status of `cmt run` and `cmt sim` on stderr: on a terminal, a block redrawn a few times a
//! second (run time against the duration, CMT's mode, the nearest AVOID cone and its margin, each timed
//! cone's accumulator against T, deadline misses and late inputs per task, the processes) with every
//! event printed above it as it comes, coloured by severity; when stderr is not a terminal, plain lines
//! at a low rate (a status line every [`PLAIN_EVERY`], at most [`PLAIN_EVENTS`] events per such
//! interval, the rest counted), so that logs stay readable. It follows the run directory's files
//! ([`super::Feed`]) from a thread of its own and touches nothing of the run.

use super::{clock, fmt_margin, Ev, Feed, ProcState, View};
use console::{style, StyledObject};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Redraw period of the terminal block.
const REDRAW: Duration = Duration::from_millis(250);
/// Period of the plain status line when stderr is not a terminal.
pub const PLAIN_EVERY: Duration = Duration::from_secs(10);
/// Events printed per [`PLAIN_EVERY`] when stderr is not a terminal.
pub const PLAIN_EVENTS: usize = 12;

/// What the status shows.
#[derive(Debug, Clone, Copy)]
pub struct StatusOpts {
    /// Show nothing (`--quiet`).
    pub quiet: bool,
    /// Show nothing before this much wall time has passed, and nothing at all for a run that ends
    /// sooner (`cmt sim` of a scenario that takes a moment).
    pub after: Duration,
}

/// The status thread of one run; [`finish`](Status::finish) prints what is left and stops it.
pub struct Status {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Status {
    /// Follow the run directory `dir` on stderr (nothing with `quiet`).
    pub fn start(dir: &Path, opts: StatusOpts) -> Status {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = (!opts.quiet).then(|| {
            let (dir, stop) = (dir.to_path_buf(), stop.clone());
            std::thread::spawn(move || follow(dir, opts, &stop))
        });
        Status { stop, thread }
    }

    /// The run is over: show the rest of its events and its last status, then stop.
    pub fn finish(mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            if t.join().is_err() {
                eprintln!("warning: the live status thread panicked");
            }
        }
    }
}

impl Drop for Status {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
    }
}

/// Where the status goes: a terminal's redrawn block, or plain lines.
pub(super) trait Sink {
    fn events(&mut self, view: &View, evs: &[Ev]);
    fn status(&mut self, view: &View, wall: Duration);
    fn finish(&mut self, view: &View, wall: Duration);
}

fn follow(dir: PathBuf, opts: StatusOpts, stop: &AtomicBool) {
    let mut feed = Feed::new(&dir);
    let mut view = View::new(&dir);
    let started = Instant::now();
    let mut held: Vec<Ev> = Vec::new();
    let mut sink: Option<Box<dyn Sink>> = None;
    loop {
        let stopping = stop.load(Ordering::Acquire);
        let mut evs = feed.pump(&mut view, f64::INFINITY);
        if stopping {
            // the files are complete: read them to the end
            while !feed.caught_up() {
                evs.extend(feed.pump(&mut view, f64::INFINITY));
            }
            view.refresh_processes();
        }
        held.extend(evs);
        if started.elapsed() >= opts.after {
            let s = sink.get_or_insert_with(|| {
                if std::io::stderr().is_terminal() {
                    Box::new(Tty::new())
                } else {
                    Box::new(Plain::new(false))
                }
            });
            s.events(&view, &held);
            held.clear();
            if stopping {
                s.finish(&view, started.elapsed());
            } else {
                s.status(&view, started.elapsed());
            }
        }
        if stopping {
            return;
        }
        std::thread::park_timeout(REDRAW);
    }
}

/// The terminal: an indicatif bar whose message is the block, events printed above it.
struct Tty {
    bar: indicatif::ProgressBar,
}

impl Tty {
    fn new() -> Tty {
        let bar = indicatif::ProgressBar::with_draw_target(
            None,
            indicatif::ProgressDrawTarget::stderr_with_hz(8),
        );
        bar.set_style(
            indicatif::ProgressStyle::with_template("{msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        Tty { bar }
    }

    fn width() -> usize {
        console::Term::stderr().size().1.max(40) as usize
    }
}

impl Sink for Tty {
    fn events(&mut self, _view: &View, evs: &[Ev]) {
        let w = Tty::width();
        for e in evs {
            self.bar
                .println(console::truncate_str(&event_line(e, true), w, "…"));
        }
    }

    fn status(&mut self, view: &View, wall: Duration) {
        let w = Tty::width();
        let lines: Vec<String> = block(view, wall, true)
            .iter()
            .map(|l| console::truncate_str(l, w, "…").into_owned())
            .collect();
        self.bar.set_message(lines.join("\n"));
    }

    fn finish(&mut self, view: &View, wall: Duration) {
        self.status(view, wall);
        self.bar.abandon();
    }
}

/// Plain lines for a log: events up to a budget per interval, a status line per interval.
pub(super) struct Plain {
    /// Write to stdout (`cmt watch`) rather than stderr (`cmt run`, `cmt sim`).
    stdout: bool,
    last_status: Option<Instant>,
    window: Instant,
    shown: usize,
    skipped: usize,
}

impl Plain {
    pub(super) fn new(stdout: bool) -> Plain {
        Plain {
            stdout,
            last_status: None,
            window: Instant::now(),
            shown: 0,
            skipped: 0,
        }
    }
}

impl Sink for Plain {
    fn events(&mut self, _view: &View, evs: &[Ev]) {
        if self.window.elapsed() >= PLAIN_EVERY {
            self.window = Instant::now();
            self.shown = 0;
        }
        for e in evs {
            if self.shown < PLAIN_EVENTS {
                self.print(&event_line(e, false));
                self.shown += 1;
            } else {
                self.skipped += 1;
            }
        }
    }

    fn status(&mut self, view: &View, wall: Duration) {
        if view.last.is_none() || self.last_status.is_some_and(|t| t.elapsed() < PLAIN_EVERY) {
            return;
        }
        self.last_status = Some(Instant::now());
        let l = self.line(view, wall);
        self.print(&l);
    }

    fn finish(&mut self, view: &View, wall: Duration) {
        let l = self.line(view, wall);
        self.print(&l);
    }
}

impl Plain {
    fn print(&self, line: &str) {
        if self.stdout {
            println!("{line}");
        } else {
            eprintln!("{line}");
        }
    }

    /// The status on one line (with the count of events left out since the last one).
    fn line(&mut self, view: &View, wall: Duration) -> String {
        let mut l = format!("status: {}", compact(view, wall));
        if self.skipped > 0 {
            l.push_str(&format!(
                " · {} more events not shown (events.jsonl)",
                self.skipped
            ));
            self.skipped = 0;
        }
        l
    }
}

/// One event: time, severity, kind, message.
pub fn event_line(e: &Ev, color: bool) -> String {
    let sev = format!("{:<11}", e.severity);
    let sev = if color {
        severity_style(&e.severity, sev).to_string()
    } else {
        sev
    };
    format!("{:>10.3} s  {sev}  {:<18} {}", e.t, e.kind, e.message)
}

fn severity_style(sev: &str, text: String) -> StyledObject<String> {
    let s = style(text).for_stderr();
    match sev {
        "FATAL" => s.red().bold().reverse(),
        "WARNING_HI" => s.red().bold(),
        "WARNING_LO" => s.yellow(),
        "COMMAND" => s.cyan(),
        "ACTIVITY_HI" => s.green(),
        _ => s.dim(),
    }
}

fn mode_style(mode: &str, color: bool) -> String {
    if !color {
        return mode.to_string();
    }
    let s = style(mode.to_string()).for_stderr().bold();
    match mode {
        "PASS" => s.green(),
        "ESCAPE" => s.red(),
        "CIRCULATE" => s.yellow(),
        "CLEAR" => s.cyan(),
        _ => s.magenta(),
    }
    .to_string()
}

fn margin_style(rad: f64, color: bool) -> String {
    let text = fmt_margin(rad);
    if !color {
        return text;
    }
    let s = style(text).for_stderr();
    if rad < 0.0 {
        s.red().bold()
    } else if rad < 1f64.to_radians() {
        s.yellow()
    } else {
        s.green()
    }
    .to_string()
}

/// The status block, one entry per line.
pub fn block(view: &View, wall: Duration, color: bool) -> Vec<String> {
    let mut out = vec![progress_line(view, wall)];
    let Some(row) = &view.last else {
        out.push("waiting for the first telemetry row".into());
        return out;
    };
    let (mode, since) = view.mode_since().unwrap_or(("?", 0.0));
    let mut l = format!(
        "mode {} since {since:.1} s · {} · rate {:.2} · accel {:.2} of the ellipsoids",
        mode_style(mode, color),
        row.controller,
        row.rate_ratio,
        row.accel_ratio
    );
    if view.gaps > 0 {
        l.push_str(&format!(" · {} gap rows", view.gaps));
    }
    out.push(l);
    out.push(nearest_line(view, color));
    for c in view.cones.iter().filter(|c| c.timed() && c.avoid_at(row.t)) {
        let tacc = if c.tacc.is_finite() { c.tacc } else { 0.0 };
        out.push(format!(
            "timed {}: {tacc:.1} s of {:.1} s inside ({:.0} %) · most so far {:.1} s",
            c.name,
            c.max_time,
            100.0 * tacc / c.max_time,
            c.max_tacc
        ));
    }
    if view.testbed {
        out.push(deadline_line(view));
        out.push(process_line(view, color));
    }
    out
}

/// The status for a log line: time, mode, nearest cone, timed cones, misses, processes.
pub fn compact(view: &View, wall: Duration) -> String {
    let t = view.t();
    let mut l = format!(
        "t {t:.1} / {:.1} s, wall {}",
        view.duration_s,
        clock(wall.as_secs_f64())
    );
    if let Some((mode, _)) = view.mode_since() {
        l.push_str(&format!(" · {mode}"));
    }
    if let Some((c, m)) = view.nearest_avoid() {
        l.push_str(&format!(" · nearest {} {}", c.name, fmt_margin(m)));
    }
    if let Some(c) = view.closest_hard() {
        l.push_str(&format!(
            " (closest {} {})",
            c.name,
            fmt_margin(c.min_margin)
        ));
    }
    for c in view.cones.iter().filter(|c| c.timed() && c.avoid_at(t)) {
        l.push_str(&format!(
            " · {} {:.1}/{} s (most {:.1})",
            c.name,
            if c.tacc.is_finite() { c.tacc } else { 0.0 },
            crate::plot::fmt_num(c.max_time),
            c.max_tacc
        ));
    }
    if view.gaps > 0 {
        l.push_str(&format!(" · {} gap rows", view.gaps));
    }
    if view.testbed {
        let missed: Vec<String> = tasks(view)
            .iter()
            .filter(|t| t.misses + t.slips > 0)
            .map(|t| format!("{} {}", t.name, t.misses + t.slips))
            .collect();
        let late: u64 = view.tasks.iter().map(|t| t.late).sum();
        l.push_str(&format!(
            " · missed: {} · late inputs {late}",
            if missed.is_empty() {
                "none".to_string()
            } else {
                missed.join(" ")
            }
        ));
        let finished = view.finished.is_some();
        let mut states: BTreeMap<&str, usize> = BTreeMap::new();
        for p in &view.procs {
            *states.entry(p.state_text(finished)).or_default() += 1;
        }
        let states: Vec<String> = states.iter().map(|(s, n)| format!("{n} {s}")).collect();
        l.push_str(&format!(" · processes {}", states.join(", ")));
    }
    l.push_str(ending(view));
    l
}

/// How a finished run ended, as a suffix of a status line (empty while it runs).
fn ending(view: &View) -> &'static str {
    match &view.finished {
        None => "",
        Some(f) => match (&f.interrupted, f.properties_ok) {
            (Some(_), _) => " · interrupted",
            (None, true) => " · finished, properties ok",
            (None, false) => " · finished, a property was violated",
        },
    }
}

fn progress_line(view: &View, wall: Duration) -> String {
    let what = if !view.testbed {
        "cmt sim".to_string()
    } else if view.lockstep {
        "cmt run, lock-step".to_string()
    } else {
        format!("cmt run at {}×", crate::plot::fmt_num(view.speed))
    };
    let t = view.t();
    let frac = if view.duration_s > 0.0 {
        ((t + ipc_types::DETECT_PERIOD_S) / view.duration_s).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let n = (frac * 20.0).round() as usize;
    let mut l = format!(
        "{} · {what} · t {t:.1} / {:.1} s [{}{}] {:.0} % · wall {}",
        view.name,
        view.duration_s,
        "█".repeat(n),
        "░".repeat(20 - n),
        frac * 100.0,
        clock(wall.as_secs_f64())
    );
    l.push_str(ending(view));
    l
}

fn nearest_line(view: &View, color: bool) -> String {
    let mut l = match view.nearest_avoid() {
        Some((c, m)) => format!(
            "nearest AVOID {}: margin {} (separation {:.2}°, Θ {:.2}°)",
            c.name,
            margin_style(m, color),
            c.sep.to_degrees(),
            c.half_angle.to_degrees()
        ),
        None => "no AVOID cone in the table".to_string(),
    };
    if let Some(c) = view.closest_hard() {
        l.push_str(&format!(
            " · closest to a hard cone so far {} ({})",
            margin_style(c.min_margin, color),
            c.name
        ));
    }
    l
}

/// The tasks in their usual order.
pub(super) fn tasks(view: &View) -> Vec<&super::Task> {
    let mut tasks: Vec<&super::Task> = view.tasks.iter().collect();
    let order = |n: &str| {
        crate::topology::Role::TASKS
            .iter()
            .position(|r| r.name() == n)
    };
    tasks.sort_by_key(|t| order(&t.name));
    tasks
}

fn deadline_line(view: &View) -> String {
    let parts: Vec<String> = tasks(view)
        .iter()
        .map(|t| {
            let late = if t.late > 0 {
                format!(", {} late inputs", t.late)
            } else {
                String::new()
            };
            format!("{} {} missed{late}", t.name, t.misses + t.slips)
        })
        .collect();
    if parts.is_empty() {
        "deadlines: no task cycle recorded yet".into()
    } else {
        format!("deadlines: {}", parts.join(" · "))
    }
}

fn process_line(view: &View, color: bool) -> String {
    let parts: Vec<String> = view
        .procs
        .iter()
        .map(|p| {
            let state = p.state_text(view.finished.is_some());
            let st = match (p.state, color) {
                (ProcState::Stopped, true) => style(state).for_stderr().yellow().bold().to_string(),
                (ProcState::Gone, true) if view.finished.is_none() => {
                    style(state).for_stderr().red().to_string()
                }
                _ => state.to_string(),
            };
            let restarts = if p.restarts > 0 {
                format!(", {} restarts", p.restarts)
            } else {
                String::new()
            };
            format!("{} {} {st}{restarts}", p.name, p.pid)
        })
        .collect();
    format!("processes: {}", parts.join(" · "))
}
