//! The service runner: one process of `cmt run` (`cmt service NAME --run DIR`). A role supplies its
//! step ([`Task`]: read inputs, process, publish); the runner does the rest, the same for every role —
//! the real-time setup, the release of each cycle by the role's rule ([`topology::Release`]), the wait
//! for its inputs with the warm-up before a real-time release, the faults due, the cycle's timing
//! record, and the step down from real-time priority at the end.

use super::clock::{self, now_ns, spin_window, Pace};
use super::ports::{Ports, WakeSource};
use super::realtime;
use super::{roles, RunConfig};
use crate::bus::{self, BusError, Publisher, Wake};
use crate::faults::{FaultSpec, Kind};
use crate::runs;
use crate::scenario::Scenario;
use crate::topology::{self, Deadline, Party, Release, Role};
use ipc_types::{FaultCommand, TimingRecord};
use std::path::Path;
use std::process::ExitCode;
use std::rc::Rc;
use std::time::Duration;

/// Exit status of a service that cannot write the run directory (EX_IOERR): the supervisor does not
/// restart it for that, and ends the run with the cause the service left in its root path.
pub const EXIT_IO: i32 = 74;
/// Where a service that exits with [`EXIT_IO`] leaves its message (the run directory may be full).
pub const IO_ERROR_FILE: &str = "io_error";

/// Why a service stopped before its end.
#[derive(Debug)]
pub enum ServiceError {
    /// Writing the run directory failed (the message names the file and the OS error).
    Io(String),
    Other(String),
}

impl From<BusError> for ServiceError {
    fn from(e: BusError) -> Self {
        ServiceError::Other(e.0)
    }
}

/// The recorder's file errors (they name the file, see [`crate::record::io_at`]).
pub fn io(e: std::io::Error) -> ServiceError {
    ServiceError::Io(e.to_string())
}

/// What a service process starts from.
pub struct Ctx<'a> {
    pub cfg: &'a RunConfig,
    pub sc: &'a Scenario,
    pub ports: Ports<'a>,
    /// The real-time setup in force (see [`realtime::setup`]).
    pub rt: serde_json::Value,
}

/// Entry point of `cmt service NAME --run DIR` (started by the supervisor).
pub fn service_main(name: &str, dir: &Path) -> ExitCode {
    use std::io::Write;
    let (msg, code) = match service(name, dir) {
        Ok(()) => return ExitCode::SUCCESS,
        Err(ServiceError::Io(m)) => {
            // the supervisor reads the cause from the run's root path: the log may be on the full disk
            if let Ok(cfg) = RunConfig::load(dir) {
                let p = Path::new(&runs::run_root(&cfg.run_id)).join(IO_ERROR_FILE);
                std::fs::write(p, &m).ok();
            }
            (m, EXIT_IO as u8)
        }
        Err(ServiceError::Other(m)) => (m, 3),
    };
    // stderr is the service's log, which may be what cannot be written: the exit status says enough
    writeln!(std::io::stderr(), "{name}: {msg}").ok();
    ExitCode::from(code)
}

fn service(name: &str, dir: &Path) -> Result<(), ServiceError> {
    let role = Role::from_name(name)
        .ok_or_else(|| ServiceError::Other(format!("unknown service {name:?}")))?;
    let cfg = RunConfig::load(dir).map_err(ServiceError::Other)?;
    let sc = Scenario::load(&cfg.scenario).map_err(|e| ServiceError::Other(e.to_string()))?;
    let rt = realtime::setup(role, cfg.rt);
    // what was in force goes into summary.json `realtime`; without the file that entry is missing
    std::fs::write(dir.join(format!("rt_{name}.json")), rt.to_string()).ok();
    let bus = bus::Bus::open(&cfg.run_id, &format!("{name}-{}", std::process::id()))?;
    let ctx = Ctx {
        cfg: &cfg,
        sc: &sc,
        ports: Ports::new(&bus, Party::Service(role)),
        rt,
    };
    roles::run(role, &ctx)
}

/// One cycle of a task, as the runner released it.
#[derive(Debug, Clone, Copy)]
pub struct Cycle {
    pub k: u64,
    /// Its release (CLOCK_MONOTONIC ns).
    pub rel: i64,
    /// When its work started (the inputs complete).
    pub start: i64,
    /// The epoch its output is for: `k`, or for a request the epoch its result applies at.
    pub due: u64,
    pub deadline: i64,
}

/// What a cycle's publication reports for its timing record.
#[derive(Debug, Clone, Copy, Default)]
pub struct Report {
    /// When it began publishing its primary output (none: when its step was done).
    pub out_t: Option<i64>,
    /// An input of the cycle was missing (substituted).
    pub input_late: bool,
    /// Input samples lost on the links since the last cycle (sequence gaps).
    pub dropped: u32,
}

/// A role's step, around its service crate's step function; [`Runner`] does everything else.
pub trait Task {
    const ROLE: Role;
    /// Busy-poll for the inputs around a real-time release, if on a CPU of its own.
    const BUSY_POLL: bool = false;
    /// Spin windows before the release at which the warm-up runs.
    const WARM_WINDOWS: i64 = 1;
    /// What a cycle computes, handed from [`Task::process`] to [`Task::publish`] (faults act between).
    type Output;

    /// The subscriptions whose notifications end a wait for inputs.
    fn wake_sources(&self) -> Vec<Rc<dyn WakeSource>> {
        Vec::new()
    }

    /// Read what has come; whether cycle `k`'s inputs are complete (there, or known lost).
    fn receive(&mut self, _k: u64, _clear: bool, _pace: &Pace) -> Result<bool, BusError> {
        Ok(true)
    }

    /// Shortly before a real-time release: make the cycle find its code and data in cache.
    fn warm(&mut self, _k: u64) {}

    /// Hand restarted subscribers the history they missed (while a lock-step run waits).
    fn reoffer(&self) {}

    /// For a request-driven task: the newest request that came, as (its epoch, the epoch its result
    /// is due at).
    fn request(&mut self) -> Result<Option<(u64, u64)>, BusError> {
        Ok(None)
    }

    /// The cycle's step.
    fn process(&mut self, cyc: &Cycle, pace: &mut Pace) -> Result<Self::Output, BusError>;

    /// A fault due at this cycle (its publishers' link faults, …).
    fn arm(&mut self, _f: &FaultSpec, _k: u64, _out: &Self::Output) {}

    /// Send the cycle's outputs.
    fn publish(&mut self, cyc: &Cycle, out: Self::Output) -> Result<Report, BusError>;

    /// A result finished after its deadline, not sent ([`Deadline::ApplyTime`]).
    fn discard(&mut self, _cyc: &Cycle, _end: i64) -> Result<(), BusError> {
        Ok(())
    }

    /// Cycles `k..now_k` skipped: the release was found a whole period past (no backlog).
    fn skipped(&mut self, _k: u64, _now_k: u64, _late_ns: i64) -> Result<(), BusError> {
        Ok(())
    }

    /// After the cycle's timing record.
    fn after_record(&self) -> Result<(), BusError> {
        Ok(())
    }
}

type WaitSet = iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>;

/// Attach the notifications of `sources` to `ws` (for as long as the guards live).
fn attach<'w, 's>(
    ws: &'w WaitSet,
    sources: &'s [Rc<dyn WakeSource>],
) -> Result<Vec<iceoryx2::waitset::WaitSetGuard<'w, 's, iceoryx2::prelude::ipc::Service>>, BusError>
{
    let mut guards = Vec::new();
    for s in sources {
        let g = ws.attach_notification(s.listener()?);
        guards.push(g.map_err(|e| BusError(format!("{e:?}")))?);
    }
    Ok(guards)
}

/// Faults addressed to this process: received on `cmt/fault`, handed out at their epoch.
struct FaultInbox {
    sub: bus::Subscriber<FaultCommand>,
    pending: Vec<FaultCommand>,
}

impl FaultInbox {
    /// The fault inbox of a process faults can act in (the topology's consumers of `cmt/fault`).
    fn new(ports: &Ports) -> Result<Option<FaultInbox>, BusError> {
        if !topology::FAULT.spec.to.contains(&ports.me) {
            return Ok(None);
        }
        Ok(Some(FaultInbox {
            sub: ports.subscriber(&topology::FAULT)?,
            pending: Vec::new(),
        }))
    }

    fn due(&mut self, k: u64) -> Vec<FaultSpec> {
        while let Ok(Some(f)) = self.sub.recv() {
            self.pending.push(f);
        }
        let (due, keep): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|f| f.exec_epoch <= k);
        self.pending = keep;
        due.iter().filter_map(FaultSpec::from_message).collect()
    }
}

/// Injected compute delay ("overrun TASK MS CYCLES").
#[derive(Default)]
struct Overrun {
    ms: f64,
    left: u32,
}

impl Overrun {
    fn arm(&mut self, f: &FaultSpec, role: Role) {
        if f.kind == Kind::Overrun && f.target == role.name() {
            self.ms = f.value;
            self.left = f.count.max(1);
        }
    }

    fn burn(&mut self) {
        if self.left > 0 {
            self.left -= 1;
            std::thread::sleep(Duration::from_secs_f64(self.ms / 1000.0));
        }
    }
}

/// Runs one task's cycles.
pub struct Runner<'a> {
    cfg: &'a RunConfig,
    pace: Pace<'a>,
    timing: Publisher<TimingRecord>,
    faults: Option<FaultInbox>,
    overrun: Overrun,
    /// This process has the last CPU to itself among more than one: it may busy-poll
    /// ([`Task::BUSY_POLL`]).
    own_cpu: bool,
}

impl<'a> Runner<'a> {
    /// Open the runner's ports. A task subscribes to its inputs before this: a producer re-offers its
    /// data history and then its timing records to a restarted consumer, in the order they were
    /// subscribed, so a record saying a cycle is finished is never seen before the data of that cycle.
    pub fn new(ctx: &Ctx<'a>) -> Result<Runner<'a>, BusError> {
        let n = realtime::online_cpus();
        let own_cpu = n > 1 && ctx.rt["cpu"].as_u64() == Some(n as u64 - 1);
        Ok(Runner {
            cfg: ctx.cfg,
            pace: Pace::new(&ctx.ports, ctx.cfg)?,
            timing: ctx.ports.publisher(&topology::TIMING)?,
            faults: FaultInbox::new(&ctx.ports)?,
            overrun: Overrun::default(),
            own_cpu,
        })
    }

    /// The first epoch to run (see [`Pace::start_epoch`]).
    pub fn start_epoch(&mut self) -> u64 {
        self.pace.start_epoch()
    }

    pub fn lockstep(&self) -> bool {
        self.pace.lockstep()
    }

    /// This process joined a run under way (a restart; see [`Runner::start_epoch`]).
    pub fn restarted(&self) -> bool {
        self.pace.restarted
    }

    /// Run `task` from epoch `first` to the end of the run, then step down from real-time priority
    /// before the ports drop: the controller's teardown at priority 85 on detection's CPU had made
    /// detection's last cycle 1.6–1.8 ms long.
    pub fn run<T: Task>(mut self, task: &mut T, first: u64) -> Result<(), BusError> {
        clock::announce_ready(self.cfg, T::ROLE);
        let r = match T::ROLE.spec().release {
            Release::Clock { lead_halves } => self.run_clocked(task, first, lead_halves),
            Release::Inputs {
                wait_tenths,
                skip_missed,
            } => self.run_on_inputs(task, first, wait_tenths, skip_missed),
            Release::Request => self.run_on_requests(task),
            Release::Any => Err(BusError(format!("{:?} has no cycles", T::ROLE))),
        };
        realtime::step_down();
        r
    }

    /// Stay alive, doing nothing, until the run's end (a role with nothing to do in this scenario).
    pub fn idle(self, role: Role) {
        clock::announce_ready(self.cfg, role);
        let bus = self.pace.bus();
        if self.cfg.lockstep {
            while clock::sleep_until(bus, now_ns() + 200_000_000) {}
        } else {
            clock::sleep_until(bus, self.cfg.release_ns(self.cfg.cycles));
        }
    }

    /// A source: released by its clock, `lead_halves` half periods before its epoch's release. In real
    /// time it warms up one spin window before the release.
    fn run_clocked<T: Task>(
        &mut self,
        task: &mut T,
        first: u64,
        lead_halves: i64,
    ) -> Result<(), BusError> {
        let p = self.cfg.period_ns();
        let lead = lead_halves * p / 2;
        for k in first..self.cfg.cycles {
            if !self.lockstep() {
                let warm_at = self.cfg.release_ns(k) - lead - T::WARM_WINDOWS * spin_window(p);
                if !clock::sleep_until(self.pace.bus(), warm_at) {
                    break;
                }
                self.warm(task, k);
            }
            let timing = &self.timing;
            let Some(rel) = self.pace.release(k, lead, || {
                task.reoffer();
                timing.connect();
            }) else {
                break;
            };
            let start = now_ns();
            self.cycle(task, k, rel, start, k)?;
        }
        Ok(())
    }

    /// Released by its inputs of each epoch (see [`Runner::wait_inputs`]); `skip_missed`: see
    /// [`Release::Inputs`].
    fn run_on_inputs<T: Task>(
        &mut self,
        task: &mut T,
        first: u64,
        wait_tenths: i64,
        skip_missed: bool,
    ) -> Result<(), BusError> {
        let p = self.cfg.period_ns();
        let sources = task.wake_sources();
        let ws = bus::waitset()?;
        let _attached = attach(&ws, &sources)?;
        let mut k = first;
        while k < self.cfg.cycles {
            let Some(rel) = self.pace.follow(k) else {
                break;
            };
            let wake = now_ns();
            if skip_missed && !self.lockstep() && wake > rel + p {
                k = self.skip(task, k, rel, wake)?;
                continue;
            }
            if !self.wait_inputs(task, &ws, k, rel, wait_tenths)? {
                break;
            }
            let start = now_ns();
            self.cycle(task, k, rel, start, k)?;
            k += 1;
        }
        Ok(())
    }

    /// Cycles `k..` skipped up to the current epoch: reported by the task, flagged as a slip.
    fn skip<T: Task>(
        &mut self,
        task: &mut T,
        k: u64,
        rel: i64,
        wake: i64,
    ) -> Result<u64, BusError> {
        let now_k = self.cfg.current_epoch().saturating_sub(1).max(k + 1);
        task.skipped(k, now_k, wake - rel)?;
        let p = self.cfg.period_ns();
        self.timing.send(TimingRecord {
            flags: 2,
            ..self.record(T::ROLE, k, rel, wake, wake, rel + p)
        })?;
        Ok(now_k)
    }

    /// Wait for cycle `k`'s inputs until `wait_tenths` of a period after its release: block on their
    /// notifications, or busy-poll within a spin window either side of a real-time release (a vCPU woken
    /// from idle costs about 100 µs here, a poll less than 1 µs; measured by `cmt bench`), warming up
    /// [`Task::WARM_WINDOWS`] spin windows before it. False on a termination request.
    fn wait_inputs<T: Task>(
        &mut self,
        task: &mut T,
        ws: &WaitSet,
        k: u64,
        rel: i64,
        wait_tenths: i64,
    ) -> Result<bool, BusError> {
        let deadline = self.pace.input_deadline(rel, wait_tenths);
        let spin = spin_window(self.cfg.period_ns());
        let warm_at = rel - T::WARM_WINDOWS * spin;
        let mut warmed = self.lockstep();
        let busy_poll = T::BUSY_POLL && self.own_cpu && !self.lockstep();
        loop {
            self.pace.poll_finished();
            let t = now_ns();
            let spinning = busy_poll && t >= rel - spin && t < rel + spin;
            if task.receive(k, !spinning, &self.pace)? {
                return Ok(true);
            }
            if !warmed && t >= warm_at {
                warmed = true;
                self.warm(task, k);
            }
            let now = now_ns();
            let mut left = deadline - now;
            if left <= 0 {
                return Ok(true);
            }
            if spinning {
                std::hint::spin_loop();
                continue;
            }
            if !warmed && now < warm_at {
                left = left.min(warm_at - now);
            }
            if self.lockstep() {
                // a restarted consumer is handed what it missed while the run waits
                task.reoffer();
                self.timing.connect();
                left = left.min(20_000_000);
            }
            if bus::wait(ws, Duration::from_nanos(left as u64))? == Wake::Terminate {
                return Ok(false);
            }
        }
    }

    /// A request-driven task (avoidance): a cycle per request, the newest one when several came.
    fn run_on_requests<T: Task>(&mut self, task: &mut T) -> Result<(), BusError> {
        let sources = task.wake_sources();
        let ws = bus::waitset()?;
        let _attached = attach(&ws, &sources)?;
        let last = if self.lockstep() {
            i64::MAX
        } else {
            self.cfg.release_ns(self.cfg.cycles) + 1_000_000_000
        };
        while now_ns() < last {
            let wake = bus::wait(&ws, Duration::from_millis(50))?;
            // a restarted consumer is handed the last result, events and timing records it missed
            task.reoffer();
            self.timing.connect();
            match wake {
                Wake::Terminate => break,
                Wake::Timeout => continue,
                Wake::Data => {}
            }
            let Some((k, due)) = task.request()? else {
                continue;
            };
            let start = now_ns();
            let rel = if self.lockstep() {
                start
            } else {
                self.cfg.release_ns(k)
            };
            self.cycle(task, k, rel, start, due)?;
        }
        Ok(())
    }

    fn warm<T: Task>(&mut self, task: &mut T, k: u64) {
        task.warm(k);
        self.timing.connect();
        self.timing.prepare();
    }

    /// The deadline of a cycle of epoch `k` whose result is due at epoch `due` (none in lock-step).
    fn deadline(&self, role: Role, k: u64, due: u64) -> i64 {
        self.pace.deadline(match role.spec().deadline {
            Deadline::EndOfPeriod => self.cfg.release_ns(k + 1),
            Deadline::Release => self.cfg.release_ns(k),
            Deadline::ApplyTime => self.cfg.release_ns(due),
            Deadline::None => clock::NO_DEADLINE_NS,
        })
    }

    /// Everything after the release: the step, the faults due, the outputs (a result past an apply-time
    /// deadline is discarded instead), the timing record.
    fn cycle<T: Task>(
        &mut self,
        task: &mut T,
        k: u64,
        rel: i64,
        start: i64,
        due: u64,
    ) -> Result<(), BusError> {
        let cyc = Cycle {
            k,
            rel,
            start,
            due,
            deadline: self.deadline(T::ROLE, k, due),
        };
        let out = task.process(&cyc, &mut self.pace)?;
        for f in self.faults.as_mut().map_or(Vec::new(), |i| i.due(k)) {
            self.overrun.arm(&f, T::ROLE);
            task.arm(&f, k, &out);
        }
        self.overrun.burn();
        let out_t = now_ns();
        let judged_at_end = T::ROLE.spec().deadline == Deadline::ApplyTime;
        let report = if judged_at_end && out_t > cyc.deadline {
            task.discard(&cyc, out_t)?;
            Report::default()
        } else {
            task.publish(&cyc, out)?
        };
        // a result due at its apply time is judged when it is finished, before it is sent
        let end = if judged_at_end { out_t } else { now_ns() };
        let r = self.record(T::ROLE, k, rel, start, end, cyc.deadline);
        self.timing.send(TimingRecord {
            flags: r.flags | ((report.input_late as u32) << 2),
            dropped: report.dropped,
            out_ns: report.out_t.unwrap_or(out_t) - self.cfg.t0_ns,
            ..r
        })?;
        task.after_record()
    }

    /// The timing record of a cycle (times relative to `t0`); the wake-up of a task woken by its inputs
    /// is the moment they were complete.
    fn record(
        &self,
        role: Role,
        k: u64,
        rel: i64,
        start: i64,
        end: i64,
        deadline: i64,
    ) -> TimingRecord {
        let t0 = self.cfg.t0_ns;
        TimingRecord {
            epoch: k,
            task: role.spec().task.unwrap_or(u32::MAX),
            flags: (end > deadline) as u32,
            dropped: 0,
            _pad: 0,
            release_ns: rel - t0,
            wake_ns: start.max(rel) - t0,
            start_ns: start - t0,
            end_ns: end - t0,
            deadline_ns: deadline - t0,
            out_ns: start - t0,
        }
    }
}
