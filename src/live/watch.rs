//! `cmt watch DIR`: a full-screen view of a run directory — live while a `cmt run` writes it, or a
//! replay of a finished run at a chosen speed. The mode timeline, each cone's margin (separation − Θ)
//! against its edge, the cones' table, the timing figures per task, the event log and the processes
//! with their pids. It only reads the directory ([`super::Feed`]): watching never changes the run.
//! When stdout is not a terminal it prints the plain status lines of `cmt run` instead.

use super::status::{block, tasks, Plain, Sink};
use super::{fmt_margin, Cone, Feed, ProcState, View};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Borders, Cell, Chart, Dataset, GraphType, Paragraph, Row, Table,
};
use ratatui::Frame;
use std::io::IsTerminal;
use std::path::Path;
use std::time::{Duration, Instant};

/// Screen refresh period.
const TICK: Duration = Duration::from_millis(200);
/// How long `cmt watch` waits for a run directory to get its first file.
const WAIT_FOR_RUN: Duration = Duration::from_secs(30);

/// Options of `cmt watch`.
#[derive(Debug, Clone, Copy)]
pub struct WatchOpts {
    /// Replay speed for a finished run (simulated seconds per wall second).
    pub speed: f64,
}

/// The replay clock: simulated time shown so far; infinite while following a live run.
struct Clock {
    t: f64,
    speed: f64,
    paused: bool,
    live: bool,
    at: Instant,
}

impl Clock {
    fn now(&mut self) -> f64 {
        let dt = self.at.elapsed().as_secs_f64();
        self.at = Instant::now();
        if self.live {
            return f64::INFINITY;
        }
        if !self.paused {
            self.t += dt * self.speed;
        }
        self.t
    }
}

/// `cmt watch DIR`. Errors are bad input (not a run directory).
pub fn main(dir: &Path, opts: WatchOpts) -> Result<(), String> {
    if !(opts.speed.is_finite() && opts.speed > 0.0) {
        return Err(format!("--speed {}: must be a positive number", opts.speed));
    }
    let started = Instant::now();
    let mut said = false;
    while !["telemetry.csv", "run.json"]
        .iter()
        .any(|f| dir.join(f).exists())
    {
        if dir.is_dir() && !said {
            eprintln!("waiting for a run to start in {} …", dir.display());
            said = true;
        }
        if started.elapsed() > WAIT_FOR_RUN || !dir.is_dir() {
            return Err(format!(
                "{}: not a run directory (no telemetry.csv or run.json)",
                dir.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // a run starting writes run.json, then processes.json once its services are up
    while dir.join("run.json").exists()
        && !dir.join("processes.json").exists()
        && !dir.join("summary.json").exists()
        && started.elapsed() < WAIT_FOR_RUN
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut view = View::new(dir);
    view.refresh_processes();
    let clock = Clock {
        t: 0.0,
        speed: opts.speed,
        paused: false,
        live: view.live(),
        at: Instant::now(),
    };
    if std::io::stdout().is_terminal() {
        screen(dir, view, clock).map_err(|e| format!("terminal: {e}"))
    } else {
        plain(dir, view, clock);
        Ok(())
    }
}

/// Not a terminal: the plain status lines until the run (or the replay) ends.
fn plain(dir: &Path, mut view: View, mut clock: Clock) {
    let mut feed = Feed::new(dir);
    let mut out = Plain::new(true);
    let started = Instant::now();
    loop {
        let evs = feed.pump(&mut view, clock.now());
        out.events(&view, &evs);
        let over = if clock.live {
            !view.live() && feed.caught_up()
        } else {
            !feed.pending() && feed.caught_up()
        };
        if over {
            out.finish(&view, started.elapsed());
            return;
        }
        out.status(&view, started.elapsed());
        std::thread::sleep(TICK);
    }
}

fn screen(dir: &Path, mut view: View, mut clock: Clock) -> std::io::Result<()> {
    let mut term = ratatui::init();
    let mut feed = Feed::new(dir);
    let res = (|| loop {
        feed.pump(&mut view, clock.now());
        term.draw(|f| draw(f, &view, &clock, feed.pending()))?;
        if event::poll(TICK)? {
            if let Event::Key(k) = event::read()? {
                if k.kind != KeyEventKind::Press {
                    continue;
                }
                match k.code {
                    KeyCode::Char('q') | KeyCode::Esc => return Ok(()),
                    KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => {
                        return Ok(())
                    }
                    KeyCode::Char(' ') => clock.paused = !clock.paused,
                    KeyCode::Char('+') | KeyCode::Char('=') => clock.speed *= 2.0,
                    KeyCode::Char('-') => clock.speed = (clock.speed / 2.0).max(0.125),
                    KeyCode::Char('e') | KeyCode::End => clock.t = f64::INFINITY,
                    KeyCode::Char('r') | KeyCode::Home if !clock.live => {
                        feed = Feed::new(dir);
                        view = View::new(dir);
                        clock.t = 0.0;
                    }
                    _ => {}
                }
            }
        }
    })();
    ratatui::restore();
    res
}

fn mode_color(mode: &str) -> Color {
    match mode {
        "PASS" => Color::Green,
        "ESCAPE" => Color::Red,
        "CIRCULATE" => Color::Yellow,
        "CLEAR" => Color::Cyan,
        _ => Color::Magenta,
    }
}

/// A mode's glyph in the timeline (its height tells the modes apart without colour) and its rank
/// (a column covering several modes shows the highest).
fn mode_glyph(mode: &str) -> (char, u8) {
    match mode {
        "PASS" => ('▁', 0),
        "CLEAR" => ('▃', 1),
        "CIRCULATE" => ('▅', 2),
        "ESCAPE" => ('█', 3),
        _ => ('?', 4),
    }
}

fn severity_color(sev: &str) -> Style {
    let s = Style::default();
    match sev {
        "FATAL" => s
            .fg(Color::Red)
            .add_modifier(Modifier::BOLD | Modifier::REVERSED),
        "WARNING_HI" => s.fg(Color::Red).add_modifier(Modifier::BOLD),
        "WARNING_LO" => s.fg(Color::Yellow),
        "COMMAND" => s.fg(Color::Cyan),
        "ACTIVITY_HI" => s.fg(Color::Green),
        _ => s.add_modifier(Modifier::DIM),
    }
}

fn draw(f: &mut Frame, view: &View, clock: &Clock, pending: bool) {
    let n_cones = view.cones.len() as u16;
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(1),
            Constraint::Length(4),
            Constraint::Min(8),
            Constraint::Length(12),
            Constraint::Length(1),
        ])
        .split(f.area());
    f.render_widget(Paragraph::new(title(view, clock, pending)), rows[0]);
    timeline(f, view, rows[1]);
    let mid = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(62), Constraint::Percentage(38)])
        .split(rows[2]);
    let left = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Length(n_cones + 3), Constraint::Min(5)])
        .split(mid[0]);
    cones(f, view, left[0]);
    margins(f, view, left[1]);
    timing(f, view, mid[1]);
    let bottom = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(62), Constraint::Percentage(38)])
        .split(rows[3]);
    events(f, view, bottom[0]);
    processes(f, view, bottom[1]);
    let keys = if clock.live {
        " q quit"
    } else {
        " q quit · space pause · + / - replay speed · e end · r restart"
    };
    f.render_widget(
        Paragraph::new(keys).style(Style::default().add_modifier(Modifier::DIM)),
        rows[4],
    );
}

fn title(view: &View, clock: &Clock, pending: bool) -> Line<'static> {
    let state = if clock.live && view.finished.is_none() {
        Span::styled(" LIVE ", Style::default().fg(Color::Black).bg(Color::Green))
    } else if !clock.live && pending {
        let p = if clock.paused { ", paused" } else { "" };
        Span::styled(
            format!(" REPLAY {}×{p} ", crate::plot::fmt_num(clock.speed)),
            Style::default().fg(Color::Black).bg(Color::Yellow),
        )
    } else {
        Span::styled(
            " FINISHED ",
            Style::default().fg(Color::Black).bg(Color::Gray),
        )
    };
    let head = block(view, Duration::ZERO, false)
        .into_iter()
        .next()
        .unwrap_or_default();
    // the progress line without its wall clock, which is the status's, not the watcher's
    let head = head.split(" · wall ").next().unwrap_or("").to_string();
    Line::from(vec![
        Span::styled(" cmt watch ", Style::default().add_modifier(Modifier::BOLD)),
        state,
        Span::raw(format!(" {head}")),
    ])
}

/// One glyph per column: the highest-ranked mode in its stretch of time; nothing past the last row.
fn timeline_cells(view: &View, width: usize) -> Vec<Option<&str>> {
    let end = view.t() + ipc_types::DETECT_PERIOD_S;
    let dur = if view.duration_s.is_finite() {
        view.duration_s.max(end)
    } else {
        end
    };
    let mut cells: Vec<Option<&str>> = vec![None; width];
    if view.modes.is_empty() || width == 0 {
        return cells;
    }
    let col = |t: f64| ((t / dur * width as f64) as usize).min(width - 1);
    for (i, (t0, m)) in view.modes.iter().enumerate() {
        let t1 = view.modes.get(i + 1).map_or(end, |x| x.0);
        let (a, b) = (col(*t0), col((t1 - 1e-9).max(*t0)));
        for c in &mut cells[a..=b] {
            if c.is_none_or(|old| mode_glyph(old).1 < mode_glyph(m).1) {
                *c = Some(m);
            }
        }
    }
    cells
}

fn timeline(f: &mut Frame, view: &View, area: Rect) {
    let w = area.width.saturating_sub(2) as usize;
    let bar: Vec<Span> = timeline_cells(view, w)
        .into_iter()
        .map(|m| match m {
            Some(m) => Span::styled(
                mode_glyph(m).0.to_string(),
                Style::default().fg(mode_color(m)),
            ),
            None => Span::styled("·", Style::default().add_modifier(Modifier::DIM)),
        })
        .collect();
    let mut legend: Vec<Span> = Vec::new();
    for m in ["PASS", "CLEAR", "CIRCULATE", "ESCAPE"] {
        legend.push(Span::styled(
            format!("{} {m}  ", mode_glyph(m).0),
            Style::default().fg(mode_color(m)),
        ));
    }
    legend.push(Span::raw(format!(
        "  0 … {} s",
        crate::plot::fmt_num(view.duration_s)
    )));
    let block = Block::default().borders(Borders::ALL).title(" mode ");
    f.render_widget(
        Paragraph::new(vec![Line::from(bar), Line::from(legend)]).block(block),
        area,
    );
}

fn cone_row(c: &Cone, t: f64) -> Row<'static> {
    let ctype = if c.ctype == "AVOID" && !c.avoid_at(t) {
        "DETECT (demoted)".to_string()
    } else {
        c.ctype.clone()
    };
    let deg = |x: f64| {
        if x.is_finite() {
            format!("{:.2}°", x.to_degrees())
        } else {
            "–".into()
        }
    };
    let m = c.margin();
    let mstyle = if !c.avoid_at(t) || !m.is_finite() {
        Style::default()
    } else if m < 0.0 {
        Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
    } else if m < 1f64.to_radians() {
        Style::default().fg(Color::Yellow)
    } else {
        Style::default().fg(Color::Green)
    };
    let inside = if c.timed() {
        let tacc = if c.tacc.is_finite() { c.tacc } else { 0.0 };
        format!("{tacc:.1} / {:.0} s", c.max_time)
    } else {
        "hard".into()
    };
    Row::new(vec![
        Cell::from(c.name.clone()),
        Cell::from(ctype),
        Cell::from(deg(c.half_angle)),
        Cell::from(deg(c.sep)),
        Cell::from(fmt_margin(m)).style(mstyle),
        Cell::from(fmt_margin(c.min_margin)),
        Cell::from(inside),
    ])
}

/// A bordered table with a bold header row and columns of the given widths.
fn table<'a>(
    rows: Vec<Row<'a>>,
    widths: &[u16],
    header: &[&'a str],
    title: impl Into<Line<'a>>,
) -> Table<'a> {
    Table::new(rows, widths.iter().map(|w| Constraint::Length(*w)))
        .header(Row::new(header.to_vec()).style(Style::default().add_modifier(Modifier::BOLD)))
        .block(Block::default().borders(Borders::ALL).title(title))
}

fn cones(f: &mut Frame, view: &View, area: Rect) {
    let t = view.t();
    let rows: Vec<Row> = view.cones.iter().map(|c| cone_row(c, t)).collect();
    f.render_widget(
        table(
            rows,
            &[10, 16, 8, 10, 13, 13, 13],
            &[
                "cone",
                "type",
                "Θ",
                "separation",
                "margin",
                "closest",
                "inside / T",
            ],
            " cones ",
        ),
        area,
    );
}

const CONE_COLORS: [Color; 6] = [
    Color::LightBlue,
    Color::LightMagenta,
    Color::LightYellow,
    Color::LightCyan,
    Color::LightGreen,
    Color::LightRed,
];

/// Separation − Θ of every cone with a known Θ, in degrees, against the edge (0).
fn margins(f: &mut Frame, view: &View, area: Rect) {
    let series: Vec<(&Cone, Vec<(f64, f64)>)> = view
        .cones
        .iter()
        .filter(|c| c.half_angle.is_finite() && !c.margins.is_empty())
        .map(|c| {
            let pts = c
                .margins
                .iter()
                .map(|(t, m)| (*t, m.to_degrees()))
                .collect();
            (c, pts)
        })
        .collect();
    let lo = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|x| x.1))
        .fold(-1.0f64, f64::min)
        .floor();
    let hi = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|x| x.1))
        .fold(5.0f64, f64::max)
        .min(30.0)
        .ceil();
    let dur = if view.duration_s.is_finite() {
        view.duration_s
    } else {
        view.t().max(1.0)
    };
    let edge = [(0.0, 0.0), (dur, 0.0)];
    let mut sets = vec![Dataset::default()
        .name("edge")
        .marker(symbols::Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(Color::DarkGray))
        .data(&edge)];
    for (i, (c, pts)) in series.iter().enumerate() {
        sets.push(
            Dataset::default()
                .name(format!("{} ({})", c.name, c.ctype))
                .marker(symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(CONE_COLORS[i % CONE_COLORS.len()]))
                .data(pts),
        );
    }
    let label = |x: f64| Span::raw(crate::plot::fmt_num(x));
    let chart = Chart::new(sets)
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title(" margin: separation − Θ (°) "),
        )
        .x_axis(Axis::default().bounds([0.0, dur]).labels(vec![
            label(0.0),
            label(dur / 2.0),
            label(dur),
        ]))
        .y_axis(Axis::default().bounds([lo, hi]).labels(vec![
            label(lo),
            label((lo + hi) / 2.0),
            label(hi),
        ]))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)));
    f.render_widget(chart, area);
}

fn timing(f: &mut Frame, view: &View, area: Rect) {
    let us = |x: f64| {
        if x.is_finite() {
            format!("{x:.0}")
        } else {
            "–".into()
        }
    };
    let rows: Vec<Row> = tasks(view)
        .iter()
        .map(|t| {
            let bad = t.misses + t.slips > 0;
            Row::new(vec![
                t.name.clone(),
                t.cycles.to_string(),
                (t.misses + t.slips).to_string(),
                t.late.to_string(),
                us(t.response_us(0.5)),
                us(t.response_us(0.99)),
                us(t.response_us(1.0)),
            ])
            .style(if bad {
                Style::default().fg(Color::Red)
            } else {
                Style::default()
            })
        })
        .collect();
    let title = if !view.testbed {
        " timing: cmt sim (one process, no deadlines) ".to_string()
    } else if view.lockstep {
        " timing: lock-step (no deadlines), response µs ".to_string()
    } else {
        " timing: response µs ".to_string()
    };
    f.render_widget(
        table(
            rows,
            &[7, 7, 5, 5, 7, 7, 8],
            &["task", "cycles", "miss", "late", "p50", "p99", "max"],
            title,
        ),
        area,
    );
}

fn events(f: &mut Frame, view: &View, area: Rect) {
    let h = area.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = view.events[view.events.len().saturating_sub(h)..]
        .iter()
        .map(|e| {
            Line::from(vec![
                Span::raw(format!("{:>9.3} ", e.t)),
                Span::styled(format!("{:<11} ", e.severity), severity_color(&e.severity)),
                Span::raw(format!("{:<17} {}", e.kind, e.message)),
            ])
        })
        .collect();
    let total: u64 = view.event_counts.values().sum();
    let block = Block::default()
        .borders(Borders::ALL)
        .title(format!(" events ({total}) "));
    f.render_widget(Paragraph::new(lines).block(block), area);
}

fn processes(f: &mut Frame, view: &View, area: Rect) {
    let rows: Vec<Row> = view
        .procs
        .iter()
        .map(|p| {
            let st = match p.state {
                ProcState::Up => Style::default().fg(Color::Green),
                ProcState::Stopped => Style::default()
                    .fg(Color::Yellow)
                    .add_modifier(Modifier::BOLD),
                ProcState::Gone => Style::default().fg(Color::DarkGray),
            };
            Row::new(vec![
                Cell::from(p.name.clone()),
                Cell::from(p.pid.to_string()),
                Cell::from(p.state_text(view.finished.is_some())).style(st),
                Cell::from(p.restarts.to_string()),
            ])
        })
        .collect();
    let title = if view.testbed {
        format!(" processes · {} gap rows ", view.gaps)
    } else {
        " processes: none (cmt sim) ".into()
    };
    f.render_widget(
        table(
            rows,
            &[11, 9, 8, 9],
            &["process", "pid", "state", "restarts"],
            title,
        ),
        area,
    );
}
