//! The recorder: writes the run directory from the telemetry, events, plant states, IVP vectors and
//! timing records that come ([`crate::record::Recorder::row`]); in lock-step its progress is the run's
//! clock. A restarted recorder resumes its own files from its last checkpoint.

use crate::bus::{self, BusError, Publisher, Subscriber, Wake};
use crate::inbox::{EpochInbox, Epoched};
use crate::record::{io_at, LineLog, Recorder, RunInfo};
use crate::sim::{run_info, Services};
use crate::testbed::clock::{self, now_ns, LOCKSTEP_PATIENCE_NS};
use crate::testbed::runner::{io, Ctx, ServiceError};
use crate::testbed::stop::read_stop_note;
use crate::testbed::RunConfig;
use crate::topology::{self, Role};
use cmt_core::table::Table;
use ipc_types::*;
use serde_json::{json, Value};
use std::time::Duration;

/// `timing.csv`'s header.
const TIMING_HEADER: &str = "task,epoch,release_s,wake_latency_us,exec_us,response_us,deadline_miss,slip,start_us,out_us,inputs_dropped,input_late";

const TASKS: usize = Role::TASKS.len();

/// The timing totals of the recorder: per task wake-up latency, execution and response samples (µs),
/// misses, slips, inputs dropped; inputs late overall.
struct TimingTotals {
    samples: Vec<[Vec<f64>; 3]>,
    misses: [u64; TASKS],
    slips: [u64; TASKS],
    dropped: [u64; TASKS],
    inputs_late: u64,
}

impl TimingTotals {
    fn new() -> TimingTotals {
        TimingTotals {
            samples: Role::TASKS
                .iter()
                .map(|_| [vec![], vec![], vec![]])
                .collect(),
            misses: [0; TASKS],
            slips: [0; TASKS],
            dropped: [0; TASKS],
            inputs_late: 0,
        }
    }

    /// Count one row of `timing.csv` (as written by [`TimingTotals::line`]); false if it is not one.
    fn add_line(&mut self, l: &str) -> bool {
        let f: Vec<&str> = l.split(',').collect();
        let Some(i) = Role::TASKS
            .iter()
            .position(|t| Some(&t.name()) == f.first())
        else {
            return false;
        };
        let num = |j: usize| f.get(j).and_then(|x| x.parse::<f64>().ok());
        let (Some(lat), Some(exec), Some(resp)) = (num(3), num(4), num(5)) else {
            return false;
        };
        let flag = |j: usize| f.get(j).is_some_and(|x| *x == "1");
        self.samples[i][0].push(lat);
        self.samples[i][1].push(exec);
        self.samples[i][2].push(resp);
        self.misses[i] += flag(6) as u64;
        self.slips[i] += flag(7) as u64;
        self.dropped[i] += num(10).unwrap_or(0.0) as u64;
        self.inputs_late += flag(11) as u64;
        true
    }

    /// The `timing.csv` row of a record.
    fn line(cfg: &RunConfig, t: &TimingRecord) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            Role::of_task(t.task).name(),
            t.epoch,
            t.release_ns as f64 / 1e9 * cfg.speed,
            (t.wake_ns - t.release_ns) as f64 / 1e3,
            (t.end_ns - t.start_ns) as f64 / 1e3,
            (t.end_ns - t.release_ns) as f64 / 1e3,
            t.flags & 1,
            (t.flags >> 1) & 1,
            t.start_ns as f64 / 1e3,
            t.out_ns as f64 / 1e3,
            t.dropped,
            (t.flags >> 2) & 1
        )
    }
}

/// Rows between the recorder's checkpoints (a restarted recorder rewrites at most this many, from the
/// topics' history).
const RECORDER_CHECKPOINT_ROWS: u64 = 8;

/// Open the recorder's files: a restarted recorder continues the files its predecessor left (from its
/// last checkpoint), a first one creates them. Also the timing totals so far, and whether it resumed.
fn recorder_files(
    cfg: &RunConfig,
    info: RunInfo,
) -> Result<(Recorder, LineLog, TimingTotals, bool), ServiceError> {
    let mut totals = TimingTotals::new();
    let timing_csv = cfg.out.join("timing.csv");
    match Recorder::resume(&cfg.out, info.clone()).map_err(io)? {
        Some(r) => {
            let (log, lines) = LineLog::reopen(&timing_csv).map_err(io)?;
            for l in lines.iter().skip(1) {
                totals.add_line(l);
            }
            Ok((r, log, totals, true))
        }
        None => {
            let r = Recorder::create(&cfg.out, info).map_err(io)?;
            let mut log = LineLog::create(&timing_csv).map_err(io)?;
            log.write(TIMING_HEADER).map_err(io)?;
            Ok((r, log, totals, false))
        }
    }
}

/// The recorder's subscriptions.
struct Inputs {
    tel: Subscriber<DetectTelemetry>,
    events: Subscriber<Event>,
    plant: Subscriber<PlantState>,
    timing: Subscriber<TimingRecord>,
    ivp: Subscriber<VectorSet>,
}

/// The recorder at work: its files, what has come for the rows not yet written, where it is.
struct Recording<'a> {
    cfg: &'a RunConfig,
    rec: Recorder,
    timing_csv: LineLog,
    totals: TimingTotals,
    /// The run has a plant: a row waits for its state.
    plant: bool,
    table: Table,
    tel: EpochInbox<DetectTelemetry>,
    states: EpochInbox<PlantState>,
    vectors: EpochInbox<VectorSet>,
    /// The next row to write.
    next: u64,
    /// Lock-step: the recorder's progress is the run's clock.
    progress: Publisher<Progress>,
    progress_seq: u64,
    last_advance: i64,
    /// No gap row before this (a restarted recorder is handed the topics' history by each producer's
    /// next send).
    hold_until: i64,
    /// Asked to terminate (the producers have stopped): it writes what has come and no row past it.
    terminate: bool,
}

impl Recording<'_> {
    /// Take in what has come.
    fn drain(&mut self, i: &Inputs) -> Result<(), ServiceError> {
        i.tel.clear_wakeups();
        while let Some(t) = i.tel.recv()? {
            if t.epoch() >= self.next {
                self.tel.put(t);
            } else if self.rec.wants_last() == Some(t.epoch()) {
                self.rec.set_last(&t);
            }
        }
        while let Some(s) = i.plant.recv()? {
            self.states.put(s);
        }
        while let Some(v) = i.ivp.recv()? {
            self.vectors.put(v);
        }
        while let Some(e) = i.events.recv()? {
            self.rec.event(&e).map_err(io)?;
        }
        while let Some(t) = i.timing.recv()? {
            let l = TimingTotals::line(self.cfg, &t);
            // a record re-delivered after a restart of the recorder is already counted
            if self.timing_csv.write(&l).map_err(io)? {
                self.totals.add_line(&l);
            }
        }
        Ok(())
    }

    /// Write every row that is complete; mark a gap once the cycle is known to be lost: in real time
    /// when a later cycle's telemetry has come (detection runs its cycles in order, so a stalled one
    /// that finishes late still gets its row), in lock-step after the patience.
    fn write_rows(&mut self, now: i64) -> Result<(), ServiceError> {
        let (cfg, p) = (self.cfg, self.cfg.period_ns());
        while self.next < cfg.cycles {
            let next = self.next;
            let have_t = self.tel.has(next);
            let have_p = !self.plant || self.states.has(next + 1);
            let late = self.terminate
                || now > self.hold_until
                    && if cfg.lockstep {
                        now > self.last_advance + LOCKSTEP_PATIENCE_NS
                    } else {
                        now > cfg.release_ns(next) + 4 * p
                    };
            let later_came = self.tel.first_epoch().is_some_and(|e| e > next);
            let lost = if self.terminate {
                later_came
            } else if cfg.lockstep {
                late
            } else {
                now > self.hold_until && later_came
            };
            let state = self.states.get(next + 1);
            if have_t && (have_p || late) {
                let t = self
                    .tel
                    .take(next)
                    .unwrap_or_else(cmt_core::detect::empty_telemetry);
                let g = self
                    .vectors
                    .get(next)
                    .map(|v| crate::sim::geos(&self.table, v))
                    .unwrap_or([None; MAX_CONSTRAINTS]);
                self.rec.row(&t, state, &g).map_err(io)?;
            } else if !have_t && lost {
                self.rec.gap_row(next, state).map_err(io)?;
            } else {
                break;
            }
            self.advance()?;
        }
        Ok(())
    }

    /// Past row `next`: forget what it used, checkpoint every few rows, and in lock-step tell the run.
    fn advance(&mut self) -> Result<(), ServiceError> {
        self.states.forget_through(self.next);
        self.vectors.forget_through(self.next);
        self.next += 1;
        if self.next.is_multiple_of(RECORDER_CHECKPOINT_ROWS) {
            self.rec.checkpoint(&self.cfg.out).map_err(io)?;
        }
        if self.cfg.lockstep {
            self.progress_seq += 1;
            self.progress.send(Progress {
                rows: self.next,
                seq: self.progress_seq,
            })?;
            self.last_advance = now_ns();
        }
        Ok(())
    }

    /// The rows of a run that reached its end (gap rows for whatever never came), or the interruption.
    fn finish(mut self, parent: libc::pid_t) -> Result<(), ServiceError> {
        let cfg = self.cfg;
        if self.next < cfg.cycles && self.terminate {
            let note = read_stop_note(cfg, parent);
            let at_s = self.rec.stop_here();
            self.rec.summary_extra(
                "interrupted",
                json!({"at_s": at_s, "signal": note.signal, "cause": note.cause}),
            );
        } else {
            while self.next < cfg.cycles {
                let state = self.states.get(self.next + 1);
                self.rec.gap_row(self.next, state).map_err(io)?;
                self.next += 1;
            }
        }
        recorder_summary(cfg, &mut self.rec, self.totals);
        let interrupted = self.next < cfg.cycles;
        let ok = self.rec.finish(&cfg.out).map_err(io)?;
        let done = cfg.out.join("recorder.done");
        std::fs::write(
            &done,
            match (interrupted, ok) {
                (true, _) => "interrupted\n",
                (false, true) => "ok\n",
                (false, false) => "violated\n",
            },
        )
        .map_err(|e| io(io_at(&done)(e)))
    }
}

fn subscribe(ctx: &Ctx) -> Result<Inputs, BusError> {
    Ok(Inputs {
        tel: ctx.ports.subscriber(&topology::TELEMETRY)?,
        events: ctx.ports.subscriber(&topology::EVENTS)?,
        plant: ctx.ports.subscriber(&topology::PLANT)?,
        timing: ctx.ports.subscriber(&topology::TIMING)?,
        ivp: ctx.ports.subscriber(&topology::VECTORS)?,
    })
}

/// Open the run directory's files (or resume them, saying so in an event) and what the rows need.
fn open<'a>(ctx: &Ctx<'a>) -> Result<Recording<'a>, ServiceError> {
    let cfg = ctx.cfg;
    let info: RunInfo = run_info(ctx.sc);
    let plant = info.plant;
    let (mut rec, timing_csv, totals, restarted) = recorder_files(cfg, info)?;
    if restarted {
        let now_k = if cfg.lockstep {
            rec.rows()
        } else {
            cfg.current_epoch()
        };
        let text = format!(
            "recorder restarted: resumed from its checkpoint at row {}",
            rec.rows()
        );
        rec.event(&Event::new(
            now_k,
            Severity::WarningHi,
            EventKind::Fault,
            &text,
        ))
        .map_err(io)?;
    } else {
        rec.checkpoint(&cfg.out).map_err(io)?;
    }
    let table = Services::build(ctx.sc)
        .map_err(|e| BusError(e.to_string()))?
        .monitor
        .detect
        .table;
    Ok(Recording {
        cfg,
        next: rec.rows(),
        rec,
        timing_csv,
        totals,
        plant,
        table,
        tel: EpochInbox::default(),
        states: EpochInbox::default(),
        vectors: EpochInbox::default(),
        progress: ctx.ports.publisher(&topology::PROGRESS)?,
        progress_seq: 0,
        last_advance: now_ns(),
        hold_until: if restarted {
            now_ns() + 2 * cfg.period_ns()
        } else {
            0
        },
        terminate: false,
    })
}

pub fn run(ctx: &Ctx) -> Result<(), ServiceError> {
    let cfg = ctx.cfg;
    // SAFETY: getppid has no failure mode.
    let parent = unsafe { libc::getppid() };
    let inputs = subscribe(ctx)?;
    let mut r = open(ctx)?;
    let ws = bus::waitset()?;
    let _tel_wakes = ws
        .attach_notification(inputs.tel.listener()?)
        .map_err(|e| BusError(format!("{e:?}")))?;
    clock::announce_ready(cfg, Role::Recorder);
    let p = cfg.period_ns();
    // give up on a run whose data stopped coming (in lock-step: for three times the patience)
    let give_up = |r: &Recording| {
        if cfg.lockstep {
            r.last_advance + 3 * LOCKSTEP_PATIENCE_NS
        } else {
            cfg.release_ns(cfg.cycles) + 2_000_000_000 + 20 * p
        }
    };
    while r.next < cfg.cycles {
        if bus::wait(&ws, Duration::from_nanos(p as u64))? == Wake::Terminate {
            r.terminate = true;
        }
        r.drain(&inputs)?;
        let now = now_ns();
        r.write_rows(now)?;
        if now > give_up(&r) || r.terminate {
            break;
        }
    }
    r.finish(parent)
}

/// The testbed's own sections of summary.json: timing per task, scheduling in force, the clock.
fn recorder_summary(cfg: &RunConfig, rec: &mut Recorder, totals: TimingTotals) {
    let mut timing = serde_json::Map::new();
    let TimingTotals {
        mut samples,
        misses,
        slips,
        dropped,
        inputs_late,
    } = totals;
    for (i, role) in Role::TASKS.iter().enumerate() {
        let [l, e, r] = &mut samples[i];
        let summ = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let p = |q: f64| crate::stats::percentile(v, q).unwrap_or(0.0);
            json!({"p50": p(50.0), "p99": p(99.0), "p999": p(99.9), "max": p(100.0)})
        };
        timing.insert(
            role.name().to_string(),
            json!({"cycles": l.len(), "wake_latency_us": summ(l), "exec_us": summ(e), "response_us": summ(r),
                   "misses": misses[i], "slips": slips[i], "inputs_dropped": dropped[i]}),
        );
    }
    rec.summary_extra("timing", Value::Object(timing));
    let mut rt = serde_json::Map::new();
    for s in Role::START {
        if let Ok(t) = std::fs::read_to_string(cfg.out.join(format!("rt_{}.json", s.name()))) {
            if let Ok(v) = serde_json::from_str::<Value>(&t) {
                rt.insert(s.name().to_string(), v);
            }
        }
    }
    rec.summary_extra("realtime", Value::Object(rt));
    rec.summary_extra("transport", json!("iceoryx2"));
    rec.summary_extra(
        "clock",
        json!(if cfg.lockstep {
            "lockstep"
        } else {
            "monotonic"
        }),
    );
    rec.summary_extra("inputs_late", json!(inputs_late));
    rec.summary_extra("speed", json!(cfg.speed));
    rec.summary_extra(
        "detect_task_misses",
        json!({"detect": misses[0] + slips[0], "avoid": misses[1]}),
    );
    rec.summary_extra("avoid_results_missing", json!(rec.results_missing()));
}
