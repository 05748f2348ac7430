//! The supervisor, `cmt run` itself: prepares the run (its identity, run directory, `run.json`),
//! starts the services, and until the end keeps the run going — the scenario's timed ground commands
//! and faults sent ahead of their epoch, the copies of state a restarted service resumes from, in
//! lock-step the release bound, restarts of dead services, dead-node cleanup — then stops the
//! services and completes `summary.json`.

use super::children::{Change, Children};
use super::clock::{self, all_ready, now_ns, sleep_until};
use super::ports::Ports;
use super::stop::{self, signal_stop_note, StopNote};
use super::{clients::cpu_load, RtOpts, RunConfig};
use crate::bus::{Bus, BusError, Publisher, Subscriber};
use crate::faults::{FaultSpec, Kind};
use crate::live::status::{Status, StatusOpts};
use crate::record::io_at;
use crate::runs;
use crate::scenario::Scenario;
use crate::sim::{cycles, Services};
use crate::topology::{self, Edge, Party, Role, LOCKSTEP_LEAD};
use iceoryx2::prelude::ZeroCopySend;
use ipc_types::*;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::Path;
use std::time::Duration;

/// Options of `cmt run`.
pub struct RunOpts {
    pub speed: f64,
    pub rt: RtOpts,
    /// Restart a service that dies (default true).
    pub restart: bool,
    /// Lock-step clock (see [`super::clock::Pace`]).
    pub lockstep: bool,
    /// No live status on stderr (`--quiet`).
    pub quiet: bool,
}

/// How a `cmt run` ended (from its summary.json, which [`finalize_summary`] completed).
#[derive(Debug, Clone)]
pub struct RunVerdict {
    pub properties_ok: bool,
    /// The run stopped before its end: `(signal, at_s, cause)` of summary.json `interrupted`.
    pub interrupted: Option<(String, f64, String)>,
    /// What the run did not deliver (summary.json `degraded.reasons`); empty when nothing.
    pub degraded: Vec<String>,
    pub duration_s: f64,
}

/// The supervisor: `cmt run SCENARIO --out DIR`.
pub fn supervise(scenario: &Path, out: &Path, opts: RunOpts) -> Result<RunVerdict, String> {
    stop::install_stop_handlers();
    let sc = Scenario::load(scenario).map_err(|e| format!("bad input: {e}"))?;
    Services::build(&sc).map_err(|e| format!("bad input: {e}"))?;
    // every file and directory the run makes is its user's alone (iceoryx2's own modes: runs.rs)
    // SAFETY: umask only changes this process's file creation mask (inherited by the services).
    unsafe { libc::umask(0o077) };
    let out_lock = runs::claim_out_dir(out).map_err(|e| format!("bad input: {e}"))?;
    let out = std::fs::canonicalize(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let sc_copy = out.join("scenario.toml");
    std::fs::write(&sc_copy, &sc.source).map_err(|e| io_at(&sc_copy)(e).to_string())?;
    let lease = runs::RunLease::create().map_err(|e| format!("the run's root path: {e}"))?;
    // what no process holds any more: the root paths and shared memory of runs that are over
    runs::cleanup_stale_runs();
    let cfg = RunConfig {
        run_id: lease.id().to_string(),
        scenario: std::fs::canonicalize(scenario).map_err(|e| e.to_string())?,
        out: out.clone(),
        t0_ns: now_ns() + 1_500_000_000,
        speed: opts.speed,
        cycles: cycles(&sc),
        rt: opts.rt,
        lockstep: opts.lockstep,
    };
    let run_json = out.join("run.json");
    std::fs::write(&run_json, cfg.to_json().to_string())
        .map_err(|e| io_at(&run_json)(e).to_string())?;
    let bus = Bus::open(&cfg.run_id, "supervisor").map_err(|e| e.to_string())?;
    stop::catch_stop_signals(&bus);
    let mut sup = Supervisor::new(&cfg, &bus, &sc).map_err(|e| e.to_string())?;
    // the services inherit the run's locks: the run is live, and its directory taken, while any lives
    let mut kids = Children::start(&out, [lease.fd(), out_lock.fd()])?;
    let status = Status::start(
        &out,
        StatusOpts {
            quiet: opts.quiet,
            after: Duration::ZERO,
        },
    );
    // a signal that ended one of its waits stops the run too
    let stop = sup.watch(&mut kids, opts.restart).or_else(signal_stop_note);
    sup.shut_down(&mut kids, stop.as_ref());
    status.finish();
    drop(sup);
    drop(bus);
    runs::remove_run_files(&cfg.run_id);
    drop(lease);
    verdict(&out, stop, &kids, sc.duration_s)
}

/// The run's verdict once its services are stopped.
fn verdict(
    out: &Path,
    stop: Option<StopNote>,
    kids: &Children,
    duration_s: f64,
) -> Result<RunVerdict, String> {
    let done = std::fs::read_to_string(out.join("recorder.done")).unwrap_or_default();
    match stop {
        _ if !done.is_empty() => finalize_summary(out, &kids.restarts_by_name()),
        Some(n) if n.signal == "none" => Err(format!("{}; the run was stopped", n.cause)),
        // a signal so early that the recorder had not started: no run files to speak of
        Some(n) => Ok(RunVerdict {
            properties_ok: false,
            interrupted: Some((
                n.signal,
                0.0,
                format!("{}, before the recorder had started; no summary", n.cause),
            )),
            degraded: Vec::new(),
            duration_s,
        }),
        None => Err(format!(
            "the recorder did not finish the run directory (see {})",
            out.join("recorder.log").display()
        )),
    }
}

/// The epoch a scenario time falls in (the first release at or after it).
fn epoch_at(t_s: f64) -> u64 {
    (t_s / DETECT_PERIOD_S - 1e-9).ceil().max(0.0) as u64
}

/// The latest sample of a topic, re-published where a restarted service finds it (its own publisher
/// died with it). Re-sent every poll: iceoryx2 hands history to a new subscriber on the publisher's
/// next send.
struct Store<T: ZeroCopySend + Copy + Debug + 'static> {
    from: Subscriber<T>,
    to: Publisher<T>,
    last: Option<T>,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Store<T> {
    fn new(ports: &Ports, from: &Edge<T>, to: &Edge<T>) -> Result<Store<T>, BusError> {
        Ok(Store {
            from: ports.subscriber(from)?,
            to: ports.publisher(to)?,
            last: None,
        })
    }

    fn keep(&mut self) {
        while let Ok(Some(x)) = self.from.recv() {
            self.last = Some(x);
        }
        if let Some(x) = self.last {
            // a failed send is retried at the next poll
            self.to.send(x).ok();
        }
    }
}

/// The supervisor's ports and timelines.
struct Supervisor<'a> {
    cfg: &'a RunConfig,
    bus: &'a Bus,
    ground: Publisher<GroundCommand>,
    events: Publisher<Event>,
    checkpoints: Store<DetectCheckpoint>,
    plant_states: Store<PlantState>,
    /// Lock-step: where the run is (rows written), for timed ground commands, faults and restarts.
    progress: Subscriber<Progress>,
    rows: u64,
    release: Publisher<Progress>,
    /// Lock-step: the release bound published, its sequence number, when it was last sent.
    bound: (u64, u64, i64),
    faults: Publisher<FaultCommand>,
    /// The scenario's timed ground commands and faults, by epoch, the next one last.
    ground_timeline: Vec<(u64, GroundCommand)>,
    fault_timeline: Vec<(u64, FaultSpec)>,
    /// Stopped services to continue: (when, pid, which).
    to_continue: Vec<(i64, u32, Role)>,
    loads: Vec<std::thread::JoinHandle<()>>,
    last_cleanup: i64,
}

impl<'a> Supervisor<'a> {
    fn new(cfg: &'a RunConfig, bus: &'a Bus, sc: &Scenario) -> Result<Supervisor<'a>, BusError> {
        let ports = Ports::new(bus, Party::Supervisor);
        let mut ground_timeline: Vec<(u64, GroundCommand)> = sc
            .ground
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let e = epoch_at(g.t_s);
                let mut c = g.cmd;
                c.seq = i as u64 + 1;
                c.exec_epoch = e;
                (e, c)
            })
            .collect();
        ground_timeline.reverse();
        // process faults act at their epoch's release, the others go out ahead like ground commands
        // and act inside the publishing process at their epoch
        let mut fault_timeline: Vec<(u64, FaultSpec)> = sc
            .faults
            .iter()
            .map(|f| (epoch_at(f.t_s), f.spec.clone()))
            .collect();
        fault_timeline.reverse();
        Ok(Supervisor {
            cfg,
            bus,
            ground: ports.publisher(&topology::GROUND)?,
            events: ports.publisher(&topology::EVENTS)?,
            checkpoints: Store::new(&ports, &topology::CHECKPOINT, &topology::CHECKPOINT_STORE)?,
            plant_states: Store::new(&ports, &topology::PLANT, &topology::PLANT_STORE)?,
            progress: ports.subscriber(&topology::PROGRESS)?,
            rows: 0,
            release: ports.publisher(&topology::RELEASE)?,
            bound: (0, 0, 0),
            faults: ports.publisher(&topology::FAULT)?,
            ground_timeline,
            fault_timeline,
            to_continue: Vec::new(),
            loads: Vec::new(),
            last_cleanup: 0,
        })
    }

    /// An event of the supervisor's (best effort: a failed send must not stop the run).
    fn event(&self, k: u64, sev: Severity, kind: EventKind, text: &str) {
        self.events.send(Event::new(k, sev, kind, text)).ok();
    }

    /// How far ahead of its epoch a ground command or a link fault goes out (detection and the
    /// publishers hold it until then): four cycles or 200 ms.
    fn ahead_ns(&self) -> i64 {
        (4 * self.cfg.period_ns()).max(200_000_000)
    }

    /// Is epoch `e` within `lead` (ns; in lock-step 16 cycles when non-zero) of its release, given the
    /// release bound about to be published?
    fn due(&self, e: u64, lead: i64, now: i64, next_bound: u64) -> bool {
        if self.cfg.lockstep {
            e < next_bound + if lead > 0 { 16 } else { 0 }
        } else {
            now >= self.cfg.release_ns(e) - lead
        }
    }

    /// Poll every 10 ms until the recorder has finished the run; a note of why the run had to stop
    /// before, if it did.
    fn watch(&mut self, kids: &mut Children, restart: bool) -> Option<StopNote> {
        let cfg = self.cfg;
        let end = cfg.release_ns(cfg.cycles) + 2 * cfg.period_ns();
        let hard_end = if cfg.lockstep {
            // no faster than real time, plus start-up and patience
            now_ns() + cfg.cycles as i64 * (DETECT_PERIOD_S * 1e9) as i64 + 60_000_000_000
        } else {
            end + 10_000_000_000
        };
        loop {
            let now = now_ns();
            if let Some(n) = signal_stop_note() {
                return Some(n);
            }
            self.progress.clear_wakeups();
            while let Ok(Some(p)) = self.progress.recv() {
                self.rows = self.rows.max(p.rows);
            }
            let epoch_now = self.epoch_now();
            let next_bound = self.next_bound();
            self.send_ground(now, next_bound);
            self.checkpoints.keep();
            self.plant_states.keep();
            // a restarted recorder is handed the supervisor's events it missed
            self.events.connect();
            self.act_faults(now, next_bound, kids);
            self.raise_bound(now, next_bound);
            self.continue_stopped(now, kids);
            if let Err(cause) = self.check_children(now, epoch_now, end, kids, restart) {
                return Some(StopNote {
                    signal: "none".into(),
                    cause,
                });
            }
            self.cleanup(now, epoch_now);
            match self.finished(now, end, hard_end) {
                Some(note) => return note,
                None if !self.pause(now) => return None,
                None => {}
            }
        }
    }

    /// The current epoch: by the clock, or in lock-step by the recorder's progress.
    fn epoch_now(&self) -> u64 {
        if self.cfg.lockstep {
            self.rows
        } else {
            self.cfg.current_epoch()
        }
    }

    /// Lock-step: the release bound about to be published (once every service is up).
    fn next_bound(&self) -> u64 {
        let bound = self.bound.0;
        if self.cfg.lockstep && (bound > 0 || all_ready(self.cfg)) {
            (self.rows + LOCKSTEP_LEAD).min(self.cfg.cycles)
        } else {
            bound
        }
    }

    fn send_ground(&mut self, now: i64, next_bound: u64) {
        while let Some((e, c)) = self.ground_timeline.last().copied() {
            if !self.due(e, self.ahead_ns(), now, next_bound) {
                break;
            }
            // detection rejects nothing for being early; a failed send shows as a missing reply
            self.ground.send(c).ok();
            self.ground_timeline.pop();
        }
    }

    fn act_faults(&mut self, now: i64, next_bound: u64, kids: &mut Children) {
        while let Some((e, f)) = self.fault_timeline.last().cloned() {
            let lead = if f.kind.needs_processes() {
                0
            } else {
                self.ahead_ns()
            };
            if !self.due(e, lead, now, next_bound) {
                break;
            }
            self.fault_timeline.pop();
            let text = format!("fault injected: {}", f.describe());
            self.event(e, Severity::WarningHi, EventKind::Fault, &text);
            let target = Role::from_name(&f.target);
            match (f.kind, target) {
                (Kind::Kill, Some(r)) => {
                    kids.signal(r, libc::SIGKILL);
                }
                (Kind::Stop, Some(r)) => {
                    if let Some(pid) = kids.signal(r, libc::SIGSTOP) {
                        self.to_continue
                            .push((now + (f.value * 1e9) as i64, pid, r));
                    }
                }
                (Kind::Kill | Kind::Stop, None) => {}
                (Kind::Load, _) => self.loads.extend(cpu_load(f.value, f.count)),
                _ => {
                    // a failed send: the fault does not act, and its event says it was injected
                    self.faults.send(f.to_message(0, e)).ok();
                }
            }
        }
    }

    /// Lock-step: release the next cycles now that everything due before them has gone out (re-sent
    /// every 20 ms, for a restarted source).
    fn raise_bound(&mut self, now: i64, next_bound: u64) {
        let (bound, seq, sent_at) = self.bound;
        if self.cfg.lockstep && (next_bound > bound || (bound > 0 && now - sent_at > 20_000_000)) {
            let p = Progress {
                rows: next_bound,
                seq: seq + 1,
            };
            // a failed send is retried 20 ms later
            self.release.send(p).ok();
            self.bound = (next_bound, seq + 1, now);
        }
    }

    fn continue_stopped(&mut self, now: i64, kids: &mut Children) {
        self.to_continue.retain(|&(at, pid, role)| {
            if now >= at {
                // the same process only: a restarted one is not stopped
                kids.continue_if(role, pid);
                false
            } else {
                true
            }
        });
    }

    /// Restart the services that died before their end; why the run must stop, if it must.
    fn check_children(
        &mut self,
        now: i64,
        k: u64,
        end: i64,
        kids: &mut Children,
        restart: bool,
    ) -> Result<(), String> {
        let (cfg, rows) = (self.cfg, self.rows);
        let recorder_done = cfg.out.join("recorder.done");
        // a clean exit is a service that finished its cycles
        let finished = |role: Role, status: std::process::ExitStatus| {
            status.success()
                || (!cfg.lockstep && now >= end)
                || (role == Role::Recorder && recorder_done.exists())
                || (cfg.lockstep && rows >= cfg.cycles)
        };
        kids.check(cfg, now, restart, finished, |c| match c {
            Change::Died { role, pid, status } => {
                let text = format!(
                    "process {} (pid {pid}) died ({status}); restarting",
                    role.name()
                );
                self.event(k, Severity::WarningHi, EventKind::Fault, &text);
                self.bus.cleanup_dead_nodes();
            }
            Change::Stopped { role, pid, stopped } => {
                let (sev, what) = if stopped {
                    (Severity::WarningHi, "stopped")
                } else {
                    (Severity::ActivityHi, "continued")
                };
                let text = format!("process {} (pid {pid}) {what}", role.name());
                self.event(k, sev, EventKind::Fault, &text);
            }
        })
    }

    /// iceoryx2 dead-node cleanup every 0.5 s.
    fn cleanup(&mut self, now: i64, k: u64) {
        if now - self.last_cleanup > 500_000_000 {
            let (n, _) = self.bus.cleanup_dead_nodes();
            if n > 0 {
                let text = format!("dead-node cleanup removed {n} node(s)");
                self.event(k, Severity::ActivityLo, EventKind::Info, &text);
            }
            self.last_cleanup = now;
        }
    }

    /// Has the run ended: `Some(None)` when the recorder has finished the files, `Some(note)` when it
    /// must stop without them.
    fn finished(&self, now: i64, end: i64, hard_end: i64) -> Option<Option<StopNote>> {
        let rec_done = std::fs::read_to_string(self.cfg.out.join("recorder.done")).ok();
        // a recorder that was stopped on its own (SIGTERM to it) has ended the run
        let rec_stopped = rec_done.as_deref() == Some("interrupted\n");
        if ((now >= end || self.cfg.lockstep) && rec_done.is_some()) || rec_stopped {
            return Some(None);
        }
        (now >= hard_end).then(|| {
            Some(StopNote {
                signal: "none".into(),
                cause: "the recorder had not finished well past the run's end".into(),
            })
        })
    }

    /// Wait for the next poll (in lock-step, the recorder's next progress or 10 ms); false on a
    /// termination request.
    fn pause(&self, now: i64) -> bool {
        if self.cfg.lockstep {
            self.progress.wait_notified(Duration::from_millis(10));
            !clock::terminating(self.bus)
        } else {
            sleep_until(self.bus, now + 10_000_000)
        }
    }

    /// Stop the run: the note of why for the recorder, stopped services continued, the services
    /// stopped in order, the load threads joined.
    fn shut_down(&mut self, kids: &mut Children, stop: Option<&StopNote>) {
        if let Some(n) = stop {
            stop::write_stop_note(&self.cfg.run_id, n);
        }
        for &(_, pid, role) in &self.to_continue {
            kids.continue_if(role, pid);
        }
        kids.stop();
        for l in self.loads.drain(..) {
            // a load thread only spins; one that panicked has nothing to report
            l.join().ok();
        }
    }
}

/// Complete the recorder's summary.json with what the supervisor knows — `restarts` (per service) —
/// and `degraded` when the run did not deliver all its data: gap rows, avoidance results missing,
/// events dropped. Replaced atomically. Returns the verdict.
fn finalize_summary(out: &Path, restarts: &BTreeMap<String, u32>) -> Result<RunVerdict, String> {
    let path = out.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|e| io_at(&path)(e).to_string())?;
    let mut s: Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let n = |v: &Value| v.as_u64().unwrap_or(0);
    let (rows, gaps) = (n(&s["cycles"]["rows"]), n(&s["cycles"]["gaps"]));
    let missing = n(&s["avoid_results_missing"]);
    let dropped = n(&s["events"]["dropped"]);
    let mut reasons = Vec::new();
    if gaps > 0 {
        reasons.push(format!(
            "{gaps} of {rows} rows are gap rows (cycles without detection's telemetry)"
        ));
    }
    if missing > 0 {
        reasons.push(format!(
            "{missing} avoidance results missing or rejected at their apply epoch (detection's \
             fallback flew instead)"
        ));
    }
    if dropped > 0 {
        reasons.push(format!("{dropped} events dropped"));
    }
    s["restarts"] = json!(restarts);
    if !reasons.is_empty() {
        s["degraded"] = json!({"gap_rows": gaps, "avoid_results_missing": missing,
                               "events_dropped": dropped, "reasons": reasons});
    }
    let tmp = out.join("summary.json.tmp");
    let text = serde_json::to_string_pretty(&s).map_err(|e| e.to_string())? + "\n";
    std::fs::write(&tmp, text).map_err(|e| io_at(&tmp)(e).to_string())?;
    std::fs::rename(&tmp, &path).map_err(|e| io_at(&path)(e).to_string())?;
    let i = &s["interrupted"];
    Ok(RunVerdict {
        properties_ok: s["properties_ok"].as_bool().unwrap_or(false),
        interrupted: i.is_object().then(|| {
            let st = |k: &str| i[k].as_str().unwrap_or("").to_string();
            (st("signal"), i["at_s"].as_f64().unwrap_or(0.0), st("cause"))
        }),
        degraded: reasons,
        duration_s: s["duration_s"].as_f64().unwrap_or(0.0),
    })
}
