//! `cmt run`: the multi-process testbed (SPEC §7). The same service step functions as `cmt sim`, each in
//! its own process, exchanging `ipc-types` messages over iceoryx2 (see [`crate::bus`]).
//!
//! Processes and phases inside a 125 ms cycle `k` (released at absolute times `t0 + k·P`, `P = 125 ms / speed`):
//!
//! | process | wakes on | consumes | publishes |
//! |---|---|---|---|
//! | `acm` | release `k` | — | `cmt/acm` (epoch k) |
//! | `ivp` | release `k` | — | `cmt/ivp` (epoch k) |
//! | `detect` | release `k`, then ACM + IVP of epoch k (input deadline `k·P + 0.6P`) | acm, ivp, ground, avoid results | `cmt/command`, `cmt/telemetry`, `cmt/events`, `cmt/ground_reply`, every 16th cycle while engaged `cmt/avoid_request` |
//! | `avoid` | an avoidance request (released at `16j`) | avoid request | `cmt/avoid_result` (due at `16(j+1)`, deadline = that release) |
//! | `plant` | detection's command of epoch k (deadline `k·P + 0.9P`, else extrapolate) | command | `cmt/plant` |
//! | `recorder` | any of the above | telemetry, events, plant, timing, ivp | the run directory |
//!
//! The supervisor (`cmt run` itself) starts them, keeps `processes.json` current, restarts a dead one,
//! runs iceoryx2 dead-node cleanup, sends the scenario's timed ground commands ahead of their epoch, and
//! stops everything at the end.

use crate::bus::{self, topics, Bus, BusError, TopicOpts, Wake};
use crate::record::{io_at, LineLog, Recorder, RunInfo};
use crate::runs;
use crate::scenario::Scenario;
use crate::sim::{cycles, run_info, Services};
use ipc_types::*;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::os::fd::RawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};
use std::time::Duration;

/// The service processes, in start order.
pub const SERVICES: &[&str] = &["recorder", "avoid", "plant", "detect", "ivp", "acm"];

/// `--speed` bounds: from a cycle every 12.5 s to one every 125 µs (a smaller speed had made the
/// release arithmetic produce NaN rows).
pub const SPEED_RANGE: (f64, f64) = (0.01, 1000.0);

/// Task codes of [`TimingRecord::task`].
pub const TASKS: &[&str] = &["detect", "avoid", "acm", "ivp", "plant"];

/// What every process of a run reads from `DIR/run.json`.
#[derive(Debug, Clone)]
pub struct RunConfig {
    pub run_id: String,
    pub scenario: PathBuf,
    pub out: PathBuf,
    /// CLOCK_MONOTONIC ns of epoch 0's release.
    pub t0_ns: i64,
    pub speed: f64,
    pub cycles: u64,
    pub rt: RtOpts,
    /// Lock-step clock (`--lockstep`): releases follow the data flow, no deadlines (see [`Pace`]).
    pub lockstep: bool,
}

/// Real-time setup requested.
#[derive(Debug, Clone, Copy)]
pub struct RtOpts {
    pub fifo: bool,
    pub mlock: bool,
    pub affinity: bool,
}

impl RunConfig {
    pub fn period_ns(&self) -> i64 {
        (DETECT_PERIOD_S * 1e9 / self.speed).round() as i64
    }

    pub fn release_ns(&self, k: u64) -> i64 {
        self.t0_ns + k as i64 * self.period_ns()
    }

    /// The first epoch whose release is not yet past (a restarted process resumes there).
    pub fn current_epoch(&self) -> u64 {
        let dt = now_ns() - self.t0_ns;
        if dt <= 0 {
            0
        } else {
            ((dt + self.period_ns() - 1) / self.period_ns()) as u64
        }
    }

    fn to_json(&self) -> Value {
        json!({
            "run_id": self.run_id, "scenario": self.scenario, "out": self.out, "t0_ns": self.t0_ns,
            "speed": self.speed, "cycles": self.cycles, "lockstep": self.lockstep,
            "rt": {"fifo": self.rt.fifo, "mlock": self.rt.mlock, "affinity": self.rt.affinity},
        })
    }

    pub fn load(dir: &Path) -> Result<RunConfig, String> {
        let p = dir.join("run.json");
        let text = std::fs::read_to_string(&p)
            .map_err(|e| format!("{}: cannot read ({e}); is a run live there?", p.display()))?;
        let v: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        let s = |k: &str| {
            v[k].as_str()
                .map(str::to_string)
                .ok_or(format!("{}: no {k}", p.display()))
        };
        Ok(RunConfig {
            run_id: s("run_id")?,
            scenario: PathBuf::from(s("scenario")?),
            out: PathBuf::from(s("out")?),
            t0_ns: v["t0_ns"].as_i64().ok_or("run.json: t0_ns")?,
            speed: v["speed"].as_f64().ok_or("run.json: speed")?,
            cycles: v["cycles"].as_u64().ok_or("run.json: cycles")?,
            rt: RtOpts {
                fifo: v["rt"]["fifo"].as_bool().unwrap_or(false),
                mlock: v["rt"]["mlock"].as_bool().unwrap_or(false),
                affinity: v["rt"]["affinity"].as_bool().unwrap_or(false),
            },
            lockstep: v["lockstep"].as_bool().unwrap_or(false),
        })
    }
}

/// CLOCK_MONOTONIC, ns (system-wide, so all processes of a run share it).
pub fn now_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// Sleep until an absolute CLOCK_MONOTONIC time (never accumulates drift). Returns false on a
/// termination request.
fn sleep_until(bus: &Bus, t_ns: i64) -> bool {
    loop {
        let d = t_ns - now_ns();
        if d <= 0 {
            return true;
        }
        match bus.node().wait(Duration::from_nanos(d as u64)) {
            Ok(()) => {}
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => return false,
            // SIGCONT, SIGINT and friends: re-check the clock and keep going
            Err(_) => {}
        }
    }
}

/// Cycles the sources (ACM, IVP) may run ahead of the recorder in a lock-step run.
const LOCKSTEP_LEAD: u64 = 2;
/// A lock-step run has no deadlines, but an input still missing after this much wall time is treated as
/// lost, so a dead or stopped producer cannot hang the run.
const LOCKSTEP_PATIENCE_NS: i64 = 10_000_000_000;
/// "No deadline" for timing records of a lock-step run.
const NO_DEADLINE_NS: i64 = i64::MAX / 4;

/// How a service process is released. The testbed proper releases cycle `k` at the absolute
/// CLOCK_MONOTONIC time `t0 + k·P`. A lock-step run (`cmt run --lockstep`) replaces the clock by the data
/// flow: the recorder publishes how many rows it has written (`cmt/progress`); the supervisor, once it
/// has sent every ground command and fault due by then, raises the release bound (`cmt/release`) to
/// `rows + LOCKSTEP_LEAD`; ACM and IVP release cycle `k` when the bound exceeds `k`; every other process
/// starts a cycle as soon as its inputs are there. Processes, topics and step functions are the same as
/// in real time; only the clock differs, so a lock-step run reproduces `cmt sim` bit for bit whatever
/// the machine's load.
struct Pace {
    bound: Option<bus::Subscriber<Progress>>,
    rows: u64,
    /// Lock-step: the timing records every task publishes after a cycle, and per task the number of
    /// cycles it has finished; an input whose producer has finished its cycle without it was lost (a
    /// link fault), not late, so a consumer stops waiting for it at once.
    timing: Option<bus::Subscriber<TimingRecord>>,
    finished: [u64; 5],
    /// Set by [`Pace::start_epoch`]: this process joined a run already under way (a restart).
    restarted: bool,
}

/// Mark this service's ports as created (a lock-step run is released once every service is ready, so no
/// sample is published before its subscribers exist).
fn announce_ready(cfg: &RunConfig, name: &str) {
    let _ = std::fs::write(
        Path::new(&runs::run_root(&cfg.run_id)).join(format!("ready.{name}")),
        "",
    );
}

fn all_ready(cfg: &RunConfig) -> bool {
    let root = runs::run_root(&cfg.run_id);
    SERVICES
        .iter()
        .all(|s| Path::new(&root).join(format!("ready.{s}")).exists())
}

impl Pace {
    fn new(cfg: &RunConfig, bus: &Bus) -> Result<Pace, BusError> {
        let (bound, timing) = if cfg.lockstep {
            (
                Some(bus.subscriber::<Progress>(topics::RELEASE, topic_opts(4))?),
                Some(bus.subscriber::<TimingRecord>(topics::TIMING, record_opts())?),
            )
        } else {
            (None, None)
        };
        Ok(Pace {
            bound,
            rows: 0,
            timing,
            finished: [0; 5],
            restarted: false,
        })
    }

    fn lockstep(&self) -> bool {
        self.bound.is_some()
    }

    fn poll(&mut self) {
        if let Some(sub) = &self.bound {
            sub.clear_wakeups();
            while let Ok(Some(p)) = sub.recv() {
                self.rows = self.rows.max(p.rows);
            }
        }
    }

    /// The first epoch this process runs: the wall clock's current epoch, or in lock-step the oldest
    /// epoch not yet recorded (a restarted process resumes where the run is).
    fn start_epoch(&mut self, cfg: &RunConfig) -> u64 {
        if !self.lockstep() {
            let k = cfg.current_epoch();
            self.restarted = k > 0;
            return k;
        }
        if !all_ready(cfg) {
            // the run's first start: nothing is released before every service is up
            return 0;
        }
        self.restarted = true;
        // a restart: the supervisor re-sends its bound often while the run is idle
        let until = now_ns() + 2_000_000_000;
        while now_ns() < until {
            self.poll();
            if self.rows > 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        self.rows.saturating_sub(LOCKSTEP_LEAD)
    }

    /// Wait for the release of source cycle `k`; its release time stamp, or None on a termination request.
    /// `idle` runs while waiting (a source re-offers its history to a restarted subscriber).
    fn release(&mut self, bus: &Bus, cfg: &RunConfig, k: u64, idle: impl Fn()) -> Option<i64> {
        self.release_early(bus, cfg, k, 0, idle)
    }

    /// As [`Pace::release`], `lead_ns` before cycle `k`'s release (IVP publishes an epoch's vectors half
    /// a period ahead: they are known in advance, and detection then waits for ACM alone). In lock-step a
    /// non-zero lead releases cycle `k` with cycle `k − 1`.
    fn release_early(
        &mut self,
        bus: &Bus,
        cfg: &RunConfig,
        k: u64,
        lead_ns: i64,
        idle: impl Fn(),
    ) -> Option<i64> {
        if !self.lockstep() {
            let rel = cfg.release_ns(k) - lead_ns;
            return release_precisely(bus, rel, cfg.period_ns()).then_some(rel);
        }
        let ahead = (lead_ns > 0) as u64;
        loop {
            self.poll();
            if self.rows + ahead > k {
                return Some(now_ns());
            }
            if let Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) =
                bus.node().wait(Duration::ZERO)
            {
                return None;
            }
            if let Some(sub) = &self.bound {
                sub.wait_notified(Duration::from_millis(20));
            }
            idle();
        }
    }

    /// Lock-step: read the timing records that have come (call before draining the inputs, so an input
    /// published before its producer's record is seen by the drain).
    fn poll_finished(&mut self) {
        if let Some(sub) = &self.timing {
            while let Ok(Some(t)) = sub.recv() {
                let i = (t.task as usize).min(4);
                self.finished[i] = self.finished[i].max(t.epoch + 1);
            }
        }
    }

    /// Lock-step: has `task` (a [`TASKS`] index) finished its cycle `k`?
    fn finished(&self, task: usize, k: u64) -> bool {
        self.lockstep() && self.finished[task] > k
    }

    /// Release of a data-driven cycle `k` (detection, plant): its release time without sleeping (the
    /// task blocks on its inputs' notifications, which cannot come before their producers' release), or in
    /// lock-step now. None on a termination request.
    fn follow(&self, bus: &Bus, cfg: &RunConfig, k: u64) -> Option<i64> {
        if let Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) =
            bus.node().wait(Duration::ZERO)
        {
            return None;
        }
        if self.lockstep() {
            return Some(now_ns());
        }
        Some(cfg.release_ns(k))
    }

    /// When a cycle released at `rel` stops waiting for its inputs: `tenths` of a period, or in lock-step
    /// the patience guard.
    fn input_deadline(&self, rel: i64, p: i64, tenths: i64) -> i64 {
        if self.lockstep() {
            rel + LOCKSTEP_PATIENCE_NS
        } else {
            rel + p * tenths / 10
        }
    }

    /// A cycle's deadline (end of its period), none in lock-step.
    fn deadline(&self, rel: i64, p: i64) -> i64 {
        if self.lockstep() {
            NO_DEADLINE_NS
        } else {
            rel + p
        }
    }
}

/// How long before a release a task spins or busy-polls instead of sleeping: 1.5 ms, at most an eighth
/// of the period.
fn spin_window(period_ns: i64) -> i64 {
    (period_ns / 8).min(1_500_000)
}

/// Online CPUs (at least 1).
fn online_cpus() -> usize {
    // SAFETY: sysconf is a plain query.
    unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize
}

/// Sleep until shortly before `t_ns`, then spin to it: a timer wake-up on a virtual machine can be
/// hundreds of µs late, a spin is not (the window is [`spin_window`]).
fn release_precisely(bus: &Bus, t_ns: i64, period_ns: i64) -> bool {
    let spin = spin_window(period_ns);
    if !sleep_until(bus, t_ns - spin) {
        return false;
    }
    while now_ns() < t_ns {
        std::hint::spin_loop();
    }
    true
}

/// Scheduling priorities (SCHED_FIFO) by role: detection above the controller above ACM/IVP above
/// the recorder above avoidance (SPEC §7: avoidance is the background task).
fn priority(role: &str) -> i32 {
    match role {
        // the controller preempts detection the moment its command is published (the rest of detection's
        // cycle, telemetry and checkpoint, is not on the command path)
        "plant" => 85,
        "detect" => 80,
        // at a release IVP publishes before ACM, so detection starts on ACM's command
        "ivp" => 61,
        "acm" => 60,
        "recorder" => 40,
        "avoid" => 30,
        _ => 20,
    }
}

/// Apply the real-time setup where permitted; returns what is in force (and warnings).
fn rt_setup(role: &str, o: RtOpts) -> Value {
    let mut st = serde_json::Map::new();
    if o.fifo {
        let p = libc::sched_param {
            sched_priority: priority(role),
        };
        // SAFETY: plain syscall on this process with a valid parameter struct.
        let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
        if r != 0 {
            eprintln!(
                "warning: {role}: SCHED_FIFO not permitted ({}); running SCHED_OTHER",
                std::io::Error::last_os_error()
            );
        }
        st.insert(
            "sched".into(),
            json!(if r == 0 { "SCHED_FIFO" } else { "SCHED_OTHER" }),
        );
        st.insert(
            "priority".into(),
            json!(if r == 0 { priority(role) } else { 0 }),
        );
    } else {
        st.insert("sched".into(), json!("SCHED_OTHER"));
    }
    if o.mlock {
        // SAFETY: plain syscall.
        let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if r != 0 {
            eprintln!(
                "warning: {role}: mlockall not permitted ({})",
                std::io::Error::last_os_error()
            );
        }
        st.insert("mlockall".into(), json!(r == 0));
    } else {
        st.insert("mlockall".into(), json!(false));
    }
    if o.affinity {
        let n = online_cpus();
        // detection and the controller on the last CPU; the sources (ACM, IVP), avoidance and the
        // recorder on the first: detection busy-polls for ACM's command around the release (see
        // `run_detect`), so it must not share a CPU with ACM
        let cpu = match role {
            "detect" | "plant" => n - 1,
            _ => 0,
        };
        // SAFETY: the cpu set is zeroed and filled with a valid index before use.
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r != 0 {
            eprintln!(
                "warning: {role}: CPU affinity not permitted ({})",
                std::io::Error::last_os_error()
            );
        }
        st.insert("cpu".into(), json!(if r == 0 { Some(cpu) } else { None }));
    }
    Value::Object(st)
}

#[allow(clippy::too_many_arguments)]
fn timing(
    task: usize,
    k: u64,
    rel: i64,
    wake: i64,
    start: i64,
    end: i64,
    deadline: i64,
    t0: i64,
) -> TimingRecord {
    TimingRecord {
        epoch: k,
        task: task as u32,
        flags: (end > deadline) as u32,
        dropped: 0,
        _pad: 0,
        release_ns: rel - t0,
        wake_ns: wake - t0,
        start_ns: start - t0,
        end_ns: end - t0,
        deadline_ns: deadline - t0,
        out_ns: start - t0,
    }
}

/// Counts messages lost on a link from the publisher's sequence numbers.
#[derive(Default)]
struct SeqGaps {
    last: Option<u64>,
    lost: u64,
}

impl SeqGaps {
    fn see(&mut self, seq: u64) {
        if let Some(l) = self.last {
            if seq > l + 1 {
                self.lost += seq - l - 1;
            }
        }
        if self.last.is_none_or(|l| seq > l) {
            self.last = Some(seq);
        }
    }

    fn take(&mut self) -> u32 {
        let n = self.lost.min(u32::MAX as u64) as u32;
        self.lost = 0;
        n
    }
}

/// Faults addressed to this process: received on `cmt/fault`, handed out at their epoch.
struct FaultInbox {
    sub: bus::Subscriber<FaultCommand>,
    pending: Vec<FaultCommand>,
}

impl FaultInbox {
    fn new(bus: &Bus) -> Result<FaultInbox, BusError> {
        Ok(FaultInbox {
            sub: bus.subscriber::<FaultCommand>(
                topics::FAULT,
                TopicOpts {
                    history: 0,
                    buffer: 64,
                },
            )?,
            pending: Vec::new(),
        })
    }

    fn due(&mut self, k: u64) -> Vec<crate::faults::FaultSpec> {
        while let Ok(Some(f)) = self.sub.recv() {
            self.pending.push(f);
        }
        let (due, keep): (Vec<_>, Vec<_>) = self.pending.drain(..).partition(|f| f.exec_epoch <= k);
        self.pending = keep;
        due.iter()
            .filter_map(crate::faults::FaultSpec::from_message)
            .collect()
    }
}

/// Injected compute delay ("overrun TASK MS CYCLES").
#[derive(Default)]
struct Overrun {
    ms: f64,
    left: u32,
}

impl Overrun {
    fn arm(&mut self, f: &crate::faults::FaultSpec, task: &str) {
        if f.kind == crate::faults::Kind::Overrun && f.target == task {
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

fn topic_opts(buffer: usize) -> TopicOpts {
    TopicOpts { history: 1, buffer }
}

/// Samples the recorder's topics (telemetry, events, timing, plant states, IVP vectors) keep for a late
/// subscriber: a restarted recorder rewrites the rows after its last checkpoint and whatever came while
/// it was down from them (128 cycles: 16 s at speed 1, 0.8 s at 20x).
const RECORD_HISTORY: usize = 128;

/// The recorder's topics (see [`RECORD_HISTORY`]).
fn record_opts() -> TopicOpts {
    TopicOpts {
        history: RECORD_HISTORY,
        buffer: 256,
    }
}

/// The IVP topic: read by detection and by the recorder (see [`RECORD_HISTORY`]).
fn vector_opts() -> TopicOpts {
    TopicOpts {
        history: RECORD_HISTORY,
        buffer: RECORD_HISTORY,
    }
}

/// ACM and IVP topics: a restarted detection is handed the epochs published while it was down (a
/// lock-step run has up to `LOCKSTEP_LEAD` of them in flight).
fn source_opts() -> TopicOpts {
    TopicOpts {
        history: LOCKSTEP_LEAD as usize + 2,
        buffer: 16,
    }
}

/// Exit status of a service that cannot write the run directory (EX_IOERR): the supervisor does not
/// restart it for that, and ends the run with the cause the service left in its root path.
const EXIT_IO: i32 = 74;
/// Where a service that exits with [`EXIT_IO`] leaves its message (the run directory may be full).
const IO_ERROR_FILE: &str = "io_error";

/// Why a service stopped before its end.
#[derive(Debug)]
enum ServiceError {
    /// Writing the run directory failed (the message names the file and the OS error).
    Io(String),
    Other(String),
}

impl From<BusError> for ServiceError {
    fn from(e: BusError) -> Self {
        ServiceError::Other(e.0)
    }
}

/// The recorder's file errors (they name the file, see [`io_at`]).
fn io(e: std::io::Error) -> ServiceError {
    ServiceError::Io(e.to_string())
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
    let cfg = RunConfig::load(dir).map_err(ServiceError::Other)?;
    let sc = Scenario::load(&cfg.scenario).map_err(|e| ServiceError::Other(e.to_string()))?;
    let rt = rt_setup(name, cfg.rt);
    let _ = std::fs::write(dir.join(format!("rt_{name}.json")), rt.to_string());
    let bus = Bus::open(&cfg.run_id, &format!("{name}-{}", std::process::id()))?;
    let r = match name {
        "acm" => run_acm(&cfg, &sc, &bus),
        "ivp" => run_ivp(&cfg, &sc, &bus),
        "detect" => {
            // busy-poll for the inputs around the release only on a CPU of its own (not ACM's)
            let n = online_cpus();
            let spin = !cfg.lockstep && n > 1 && rt["cpu"].as_u64() == Some(n as u64 - 1);
            run_detect(&cfg, &sc, &bus, spin)
        }
        "avoid" => run_avoid(&cfg, &bus),
        "plant" => run_plant(&cfg, &sc, &bus),
        "recorder" => return run_recorder(&cfg, &sc, &bus),
        other => return Err(ServiceError::Other(format!("unknown service {other:?}"))),
    };
    r.map_err(ServiceError::from)
}

/// A service whose cycles are over leaves SCHED_FIFO before its ports and node drop: the controller's
/// teardown at priority 85 on detection's CPU had made detection's last cycle 1.6–1.8 ms long.
fn step_down() {
    let p = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on this process with a valid parameter struct; failure changes nothing.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) };
}

fn run_acm(cfg: &RunConfig, sc: &Scenario, bus: &Bus) -> Result<(), BusError> {
    let sv = Services::build(sc).map_err(|e| BusError(e.to_string()))?;
    let out = bus.publisher::<AcmCommand>(topics::ACM, source_opts())?;
    let tim = bus.publisher::<TimingRecord>(topics::TIMING, record_opts())?;
    let mut inbox = FaultInbox::new(bus)?;
    announce_ready(cfg, "acm");
    let mut link = crate::faults::LinkFaults::<AcmCommand>::new("acm");
    let p = cfg.period_ns();
    let mut pace = Pace::new(cfg, bus)?;
    for k in pace.start_epoch(cfg)..cfg.cycles {
        // in real time the command (a function of the epoch alone) is computed and its sample loaned
        // shortly before the release, so the release sends at once from warm caches
        let mut ready = None;
        if !pace.lockstep() {
            if !sleep_until(bus, cfg.release_ns(k) - spin_window(p)) {
                break;
            }
            ready = Some(sv.acm.command(k, k + 1));
            out.prepare();
            tim.prepare();
        }
        let Some(rel) = pace.release(bus, cfg, k, || {
            out.update_connections();
            tim.connect();
        }) else {
            break;
        };
        let wake = now_ns();
        for f in inbox.due(k) {
            link.arm(&f);
        }
        let cmd = ready.unwrap_or_else(|| sv.acm.command(k, k + 1));
        let msgs = link.outgoing(cmd, k);
        let out_t = now_ns();
        for m in msgs {
            out.send(m)?;
        }
        let end = now_ns();
        tim.send(TimingRecord {
            out_ns: out_t - cfg.t0_ns,
            ..timing(2, k, rel, wake, wake, end, pace.deadline(rel, p), cfg.t0_ns)
        })?;
    }
    // before the ports drop
    step_down();
    Ok(())
}

fn run_ivp(cfg: &RunConfig, sc: &Scenario, bus: &Bus) -> Result<(), BusError> {
    let sv = Services::build(sc).map_err(|e| BusError(e.to_string()))?;
    let out = bus.publisher::<VectorSet>(topics::VECTORS, vector_opts())?;
    let tim = bus.publisher::<TimingRecord>(topics::TIMING, record_opts())?;
    let mut inbox = FaultInbox::new(bus)?;
    announce_ready(cfg, "ivp");
    let mut link = crate::faults::LinkFaults::<VectorSet>::new("ivp");
    let mut ivp_faults = crate::faults::IvpFaults::default();
    // an epoch's vectors go out half a period before its release: off the chain's critical path
    let lead = cfg.period_ns() / 2;
    let mut pace = Pace::new(cfg, bus)?;
    for k in pace.start_epoch(cfg)..cfg.cycles {
        let Some(rel) = pace.release_early(bus, cfg, k, lead, || {
            out.update_connections();
            tim.connect();
        }) else {
            break;
        };
        let wake = now_ns();
        let v = sv.ivp.vector_set(k, k + 1);
        for f in inbox.due(k) {
            link.arm(&f);
            ivp_faults.arm(&f, k, &v);
        }
        let msgs = link.outgoing(ivp_faults.apply(v, k), k);
        let out_t = now_ns();
        for m in msgs {
            out.send(m)?;
        }
        let end = now_ns();
        tim.send(TimingRecord {
            out_ns: out_t - cfg.t0_ns,
            // due by its epoch's release
            ..timing(
                3,
                k,
                rel,
                wake,
                wake,
                end,
                pace.deadline(rel, lead),
                cfg.t0_ns,
            )
        })?;
    }
    // before the ports drop
    step_down();
    Ok(())
}

/// Detection. `spin`: in real time, busy-poll for ACM's command within [`spin_window`] either side of
/// the release instead of blocking: a vCPU woken from idle costs about 100 µs here,
/// a poll less than 1 µs (measured by `cmt bench`). Only on a CPU without ACM.
fn run_detect(cfg: &RunConfig, sc: &Scenario, bus: &Bus, spin: bool) -> Result<(), BusError> {
    let sv = Services::build(sc).map_err(|e| BusError(e.to_string()))?;
    let mut det = sv.monitor.detect;
    // the inputs are subscribed before the timing records (in `Pace`): a producer re-offers both
    // histories to a restarted detection in that order, so its record of having finished a cycle is
    // never seen before the data it published in it
    let acm_s = bus.subscriber::<AcmCommand>(topics::ACM, source_opts())?;
    let ivp_s = bus.subscriber::<VectorSet>(topics::VECTORS, vector_opts())?;
    let res_s = bus.subscriber::<AvoidResult>(topics::AVOID_RESULT, topic_opts(8))?;
    let gnd_s = bus.subscriber::<GroundCommand>(
        topics::GROUND,
        TopicOpts {
            history: 0,
            buffer: 64,
        },
    )?;
    let mut pace = Pace::new(cfg, bus)?;
    let start_epoch = pace.start_epoch(cfg);
    // a restarted detection resumes from the last checkpoint its predecessor published
    let cp_p = bus.publisher::<DetectCheckpoint>(topics::CHECKPOINT, topic_opts(2))?;
    let mut resumed = None;
    if pace.restarted {
        // started mid-run: wait briefly for the supervisor's copy of the last checkpoint
        if let Ok(cp_s) =
            bus.subscriber::<DetectCheckpoint>(topics::CHECKPOINT_STORE, topic_opts(2))
        {
            let until = now_ns() + 300_000_000;
            while resumed.is_none() && now_ns() < until {
                while let Ok(Some(cp)) = cp_s.recv() {
                    resumed = Some(cp);
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
    if let Some(cp) = resumed {
        match cmt_core::Detection::restore(&cp, sv.acm.command_at(0.0)) {
            Ok(d) => det = d,
            Err(e) => eprintln!(
                "detect: checkpoint of epoch {} refused ({e}); starting fresh",
                cp.header.epoch
            ),
        }
    }
    let cmd_p = bus.publisher::<CmtCommand>(topics::COMMAND, source_opts())?;
    let tel_p = bus.publisher::<DetectTelemetry>(topics::TELEMETRY, record_opts())?;
    let ev_p = bus.publisher::<Event>(topics::EVENTS, record_opts())?;
    let req_p = bus.publisher::<AvoidRequest>(topics::AVOID_REQUEST, topic_opts(4))?;
    let rep_p = bus.publisher::<GroundReply>(
        topics::GROUND_REPLY,
        TopicOpts {
            history: 0,
            buffer: 64,
        },
    )?;
    let tim = bus.publisher::<TimingRecord>(topics::TIMING, record_opts())?;
    let ws = bus::waitset()?;
    let _g1 = ws
        .attach_notification(acm_s.listener()?)
        .map_err(|e| BusError(format!("{e:?}")))?;
    let _g2 = ws
        .attach_notification(ivp_s.listener()?)
        .map_err(|e| BusError(format!("{e:?}")))?;
    let p = cfg.period_ns();
    let mut acm_buf: BTreeMap<u64, AcmCommand> = BTreeMap::new();
    let mut ivp_buf: BTreeMap<u64, VectorSet> = BTreeMap::new();
    // the last inputs a cycle had, for the warm-up's dry step
    let (mut last_acm, mut last_vec) = (None::<AcmCommand>, None::<VectorSet>);
    let mut ground: Vec<GroundCommand> = Vec::new();
    let mut result: Option<AvoidResult> = None;
    let (mut acm_gaps, mut ivp_gaps) = (SeqGaps::default(), SeqGaps::default());
    let mut inbox = FaultInbox::new(bus)?;
    announce_ready(cfg, "detect");
    let mut overrun = Overrun::default();
    let mut cmd_link = crate::faults::LinkFaults::<CmtCommand>::new("command");
    let mut req_link = crate::faults::LinkFaults::<AvoidRequest>::new("avoid_request");
    // lock-step: a resumed detection re-runs every cycle after its checkpoint (their inputs are still
    // in the topics' history), so nothing is lost
    // whether the last avoidance request went out (a dropped one has no result to wait for)
    let mut request_out: Option<bool> = None;
    let mut k = match resumed {
        Some(cp) if pace.lockstep() => cp.header.epoch + 1,
        _ => start_epoch,
    };
    if resumed.is_none() && k > 0 {
        ev_p.send(Event::new(
            k,
            Severity::WarningHi,
            EventKind::Fault,
            "detection started mid-run without a checkpoint: state reset to the scenario's",
        ))?;
    }
    if let Some(cp) = resumed {
        ev_p.send(Event::new(
            k,
            Severity::WarningHi,
            EventKind::Fault,
            &format!(
                "detection restarted: resumed from its checkpoint of epoch {} ({} cycles lost)",
                cp.header.epoch,
                k.saturating_sub(cp.header.epoch + 1)
            ),
        ))?;
    }
    while k < cfg.cycles {
        let Some(rel) = pace.follow(bus, cfg, k) else {
            break;
        };
        let wake = now_ns();
        // no backlog: a release found already past by a whole cycle is skipped (the recorder marks the gap)
        if !pace.lockstep() && wake > rel + p {
            let now_k = cfg.current_epoch().saturating_sub(1).max(k + 1);
            let ev = Event::new(
                k,
                Severity::WarningHi,
                EventKind::DeadlineMiss,
                &format!(
                    "detection woke {} us late: cycles {k}..{now_k} skipped",
                    (wake - rel) / 1000
                ),
            );
            ev_p.send(ev)?;
            tim.send(TimingRecord {
                flags: 2,
                ..timing(0, k, rel, wake, wake, wake, rel + p, cfg.t0_ns)
            })?;
            k = now_k;
            continue;
        }
        // wait for ACM and IVP of epoch k, until the input deadline
        let input_deadline = pace.input_deadline(rel, p, 6);
        // the busy-poll window: from shortly before the release to as long after it (then block again,
        // so a missing input never holds the CPU for long)
        let spin_len = spin_window(p);
        let spin_from = rel - spin_len;
        // warm up when the window opens (spinning or not): see `warm`
        let mut warmed = pace.lockstep();
        loop {
            pace.poll_finished();
            let (acm_done, ivp_done) = (pace.finished(2, k), pace.finished(3, k));
            let t_now = now_ns();
            let spinning = spin && t_now >= spin_from && t_now < rel + spin_len;
            if !spinning {
                acm_s.clear_wakeups();
                ivp_s.clear_wakeups();
            }
            while let Some(m) = acm_s.recv()? {
                acm_gaps.see(m.header.seq);
                if m.header.epoch >= k {
                    acm_buf.insert(m.header.epoch, m);
                }
            }
            while let Some(m) = ivp_s.recv()? {
                ivp_gaps.see(m.header.seq);
                if m.header.epoch >= k {
                    ivp_buf.insert(m.header.epoch, m);
                }
            }
            if (acm_buf.contains_key(&k) || acm_done) && (ivp_buf.contains_key(&k) || ivp_done) {
                break;
            }
            if !warmed && t_now >= spin_from {
                warmed = true;
                let vec = ivp_buf.get(&k).or(last_vec.as_ref());
                warm(&det, &ipc_types_input(k, last_acm.as_ref(), vec, None, &[]));
                cmd_p.prepare();
                tel_p.prepare();
                cp_p.prepare();
                tim.prepare();
            }
            let now = now_ns();
            let left = input_deadline - now;
            if left <= 0 {
                break;
            }
            if spinning {
                std::hint::spin_loop();
                continue;
            }
            let left = if !warmed && now < spin_from {
                left.min(spin_from - now)
            } else {
                left
            };
            let left = if pace.lockstep() {
                // a restarted plant, avoidance or recorder is handed what it missed while the run waits
                cmd_p.update_connections();
                req_p.update_connections();
                tel_p.update_connections();
                tim.connect();
                left.min(20_000_000)
            } else {
                left
            };
            if bus::wait(&ws, Duration::from_nanos(left as u64))? == Wake::Terminate {
                return Ok(());
            }
        }
        let start = now_ns();
        while let Some(r) = res_s.recv()? {
            result = Some(r);
        }
        // lock-step: the result due now is waited for (in real time it is there or it missed)
        if pace.lockstep() && det.pending_result() == Some(k) && request_out != Some(false) {
            let until = now_ns() + LOCKSTEP_PATIENCE_NS;
            loop {
                // avoidance's timing record of the request's epoch: the result went out or never will
                pace.poll_finished();
                let avoid_done = pace.finished(1, k.saturating_sub(AVOID_PERIOD_CYCLES));
                while let Some(r) = res_s.recv()? {
                    result = Some(r);
                }
                if result.is_some_and(|r| r.apply_epoch >= k) || avoid_done || now_ns() >= until {
                    break;
                }
                req_p.update_connections();
                res_s.wait_notified(Duration::from_millis(20));
                res_s.clear_wakeups();
            }
        }
        while let Some(g) = gnd_s.recv()? {
            ground.push(g);
        }
        let due: Vec<GroundCommand> = ground
            .iter()
            .filter(|g| g.exec_epoch <= k)
            .copied()
            .collect();
        ground.retain(|g| g.exec_epoch > k);
        let acm = acm_buf.remove(&k);
        let vec = ivp_buf.remove(&k);
        acm_buf.retain(|e, _| *e > k);
        ivp_buf.retain(|e, _| *e > k);
        last_acm = acm.or(last_acm);
        last_vec = vec.or(last_vec);
        let avoid = result.filter(|r| r.apply_epoch == k);
        if result.is_some_and(|r| r.apply_epoch <= k) {
            result = None;
        }
        let o = det.step(&ipc_types_input(
            k,
            acm.as_ref(),
            vec.as_ref(),
            avoid.as_ref(),
            &due,
        ));
        for f in inbox.due(k) {
            overrun.arm(&f, "detect");
            cmd_link.arm(&f);
            req_link.arm(&f);
        }
        overrun.burn();
        let cmds = cmd_link.outgoing(o.cmd, k);
        let out_t = now_ns();
        for c in cmds {
            cmd_p.send(c)?;
        }
        if let Some(req) = &o.request {
            let mut out = false;
            for r in req_link.outgoing(*req, k) {
                req_p.send(r)?;
                out = true;
            }
            request_out = Some(out);
        }
        // in real time the recorder (a background consumer, woken only by telemetry) is woken after the
        // cycle: waking it on the other CPU costs about 20 µs of this cycle (measured), not its data
        if pace.lockstep() {
            tel_p.send(o.telemetry)?;
        } else {
            tel_p.send_quiet(o.telemetry)?;
        }
        // events are rare: a restarted recorder is handed their history now, not at the next event
        ev_p.connect();
        for e in &o.events {
            ev_p.send(*e)?;
        }
        for r in &o.replies {
            rep_p.send(*r)?;
        }
        cp_p.send(det.checkpoint())?;
        let end = now_ns();
        let late_inputs = (acm.is_none() || vec.is_none()) as u32;
        let dl = pace.deadline(rel, p);
        tim.send(TimingRecord {
            flags: ((end > dl) as u32) | (late_inputs << 2),
            dropped: acm_gaps.take() + ivp_gaps.take(),
            out_ns: out_t - cfg.t0_ns,
            // an event-driven task wakes when its inputs are complete
            ..timing(0, k, rel, start.max(rel), start, end, dl, cfg.t0_ns)
        })?;
        if !pace.lockstep() {
            tel_p.notify()?;
        }
        k += 1;
    }
    // before the ports drop
    step_down();
    Ok(())
}

/// Detection's warm-up, shortly before a release in real time: a dry step of a copy of the state on the
/// last inputs (the output is thrown away), so that the cycle proper finds the code, the state and the
/// allocator warm instead of evicted by 125 ms of other work; the publishers loan and touch their next
/// samples the same way ([`crate::bus::Publisher::prepare`]). It runs inside the busy-poll window,
/// before the release, where the CPU would only spin.
fn warm(det: &cmt_core::Detection, input: &cmt_core::DetectInput) {
    std::hint::black_box(det.clone().step(input));
}

fn ipc_types_input<'a>(
    epoch: u64,
    acm: Option<&'a AcmCommand>,
    vectors: Option<&'a VectorSet>,
    avoid: Option<&'a AvoidResult>,
    ground: &'a [GroundCommand],
) -> cmt_core::DetectInput<'a> {
    cmt_core::DetectInput {
        epoch,
        acm,
        vectors,
        avoid,
        ground,
    }
}

fn run_avoid(cfg: &RunConfig, bus: &Bus) -> Result<(), BusError> {
    let req_s = bus.subscriber::<AvoidRequest>(topics::AVOID_REQUEST, topic_opts(4))?;
    let res_p = bus.publisher::<AvoidResult>(topics::AVOID_RESULT, topic_opts(8))?;
    let ev_p = bus.publisher::<Event>(topics::EVENTS, record_opts())?;
    let tim = bus.publisher::<TimingRecord>(topics::TIMING, record_opts())?;
    let ws = bus::waitset()?;
    let _g = ws
        .attach_notification(req_s.listener()?)
        .map_err(|e| BusError(format!("{e:?}")))?;
    let mut seq = 0u64;
    let mut inbox = FaultInbox::new(bus)?;
    announce_ready(cfg, "avoid");
    let mut overrun = Overrun::default();
    let mut link = crate::faults::LinkFaults::<AvoidResult>::new("avoid_result");
    let last = if cfg.lockstep {
        i64::MAX
    } else {
        cfg.release_ns(cfg.cycles) + 1_000_000_000
    };
    while now_ns() < last {
        let wake = bus::wait(&ws, Duration::from_millis(50))?;
        // a restarted detection is handed the last result (it may still be due), a restarted recorder
        // the events and timing records it missed
        res_p.update_connections();
        ev_p.connect();
        tim.connect();
        match wake {
            Wake::Terminate => break,
            Wake::Timeout => continue,
            Wake::Data => {}
        }
        req_s.clear_wakeups();
        // only the newest request matters
        let mut req = None;
        while let Some(r) = req_s.recv()? {
            req = Some(r);
        }
        let Some(req) = req else { continue };
        let wake = now_ns();
        let rel = if cfg.lockstep {
            wake
        } else {
            cfg.release_ns(req.header.epoch)
        };
        seq += 1;
        let r = cmt_core::avoid::avoid(&req, seq);
        for f in inbox.due(req.header.epoch) {
            overrun.arm(&f, "avoid");
            link.arm(&f);
        }
        overrun.burn();
        let end = now_ns();
        let deadline = if cfg.lockstep {
            NO_DEADLINE_NS
        } else {
            cfg.release_ns(req.apply_epoch)
        };
        let out_t = now_ns();
        if end <= deadline {
            for m in link.outgoing(r, req.header.epoch) {
                res_p.send(m)?;
            }
        } else {
            ev_p.send(Event::new(
                req.header.epoch,
                Severity::WarningHi,
                EventKind::DeadlineMiss,
                &format!(
                    "avoidance result for epoch {} finished {} us after its deadline: discarded",
                    req.apply_epoch,
                    (end - deadline) / 1000
                ),
            ))?;
        }
        tim.send(TimingRecord {
            out_ns: out_t - cfg.t0_ns,
            ..timing(
                1,
                req.header.epoch,
                rel,
                wake,
                wake,
                end,
                deadline,
                cfg.t0_ns,
            )
        })?;
    }
    // before the ports drop
    step_down();
    Ok(())
}

fn run_plant(cfg: &RunConfig, sc: &Scenario, bus: &Bus) -> Result<(), BusError> {
    let sv = Services::build(sc).map_err(|e| BusError(e.to_string()))?;
    let cmd_s = bus.subscriber::<CmtCommand>(topics::COMMAND, source_opts())?;
    let out = bus.publisher::<PlantState>(topics::PLANT, record_opts())?;
    let tim = bus.publisher::<TimingRecord>(topics::TIMING, record_opts())?;
    announce_ready(cfg, "plant");
    let Some(mut plant) = sv.plant else {
        // no plant in this scenario: nothing to do but stay alive until the end
        if cfg.lockstep {
            while !matches!(
                bus.node().wait(Duration::from_millis(200)),
                Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
            ) {}
        } else {
            let _ = sleep_until(bus, cfg.release_ns(cfg.cycles));
        }
        return Ok(());
    };
    let mut controller = Controller::try_from(sc.limits.active).unwrap_or(Controller::Rcs);
    let mut pace = Pace::new(cfg, bus)?;
    let mut k0 = pace.start_epoch(cfg);
    // a restarted plant continues from its last published state (the supervisor keeps a copy)
    // (kept for the process's lifetime: a dropped publisher takes its unread samples with it)
    let ev_p = bus.publisher::<Event>(topics::EVENTS, record_opts())?;
    if pace.restarted {
        let store = bus.subscriber::<PlantState>(topics::PLANT_STORE, topic_opts(2))?;
        let until = now_ns() + 300_000_000;
        let mut last = None;
        while last.is_none() && now_ns() < until {
            while let Ok(Some(s)) = store.recv() {
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let text =
            match last.map(|s| (s, cmt_plant::Plant::resume(*plant.config(), &s, controller))) {
                Some((s, Ok(p))) => {
                    plant = p;
                    if pace.lockstep() {
                        // re-run every cycle after that state (their commands are in the topic's history)
                        k0 = s.header.epoch;
                    }
                    format!(
                        "plant restarted: resumed from its state of epoch {}",
                        s.header.epoch
                    )
                }
                Some((_, Err(e))) => format!(
                    "plant restarted: its last state refused ({e:?}); starting from the scenario's"
                ),
                None => "plant restarted without a stored state: starting from the scenario's"
                    .to_string(),
            };
        ev_p.send(Event::new(k0, Severity::WarningHi, EventKind::Fault, &text))?;
    }
    let ws = bus::waitset()?;
    let _g = ws
        .attach_notification(cmd_s.listener()?)
        .map_err(|e| BusError(format!("{e:?}")))?;
    let p = cfg.period_ns();
    let mut buf: BTreeMap<u64, CmtCommand> = BTreeMap::new();
    let mut gaps = SeqGaps::default();
    for k in k0..cfg.cycles {
        let Some(rel) = pace.follow(bus, cfg, k) else {
            break;
        };
        let deadline = pace.input_deadline(rel, p, 9);
        if !pace.lockstep() {
            // warm up shortly before the release: a dry run of the cycle's path (receive, a step of a
            // copy, the publisher), so the command finds caches and TLB warm (about 90 µs otherwise)
            let warm_at = rel - 2 * spin_window(p);
            if now_ns() < warm_at && !sleep_until(bus, warm_at) {
                break;
            }
            cmd_s.clear_wakeups();
            while let Some(c) = cmd_s.recv()? {
                gaps.see(c.header.seq);
                if c.header.epoch >= k {
                    buf.insert(c.header.epoch, c);
                }
            }
            std::hint::black_box(plant.clone().step_missing(k));
            out.connect();
            tim.connect();
            out.prepare();
            tim.prepare();
        }
        loop {
            pace.poll_finished();
            let detect_done = pace.finished(0, k);
            cmd_s.clear_wakeups();
            while let Some(c) = cmd_s.recv()? {
                gaps.see(c.header.seq);
                if c.header.epoch >= k {
                    buf.insert(c.header.epoch, c);
                }
            }
            if buf.contains_key(&k) || detect_done {
                break;
            }
            let left = deadline - now_ns();
            if left <= 0 {
                break;
            }
            let left = if pace.lockstep() {
                // a restarted recorder is handed what it missed while the run waits
                out.update_connections();
                tim.connect();
                left.min(20_000_000)
            } else {
                left
            };
            if bus::wait(&ws, Duration::from_nanos(left as u64))? == Wake::Terminate {
                return Ok(());
            }
        }
        ev_p.connect();
        let start = now_ns();
        let st = match buf.remove(&k) {
            Some(c) => {
                if let Some(ctrl) = controller_of(&c) {
                    controller = ctrl;
                }
                plant.step(&c, controller)
            }
            None => plant.step_missing(k),
        };
        buf.retain(|e, _| *e > k);
        let out_t = now_ns();
        out.send(st)?;
        let end = now_ns();
        tim.send(TimingRecord {
            dropped: gaps.take(),
            out_ns: out_t - cfg.t0_ns,
            ..timing(
                4,
                k,
                rel,
                start.max(rel),
                start,
                end,
                pace.deadline(rel, p),
                cfg.t0_ns,
            )
        })?;
    }
    // before the ports drop
    step_down();
    Ok(())
}

/// The controller a command is to be followed with (none for an unknown code: keep the last).
fn controller_of(c: &CmtCommand) -> Option<Controller> {
    Controller::try_from(c.controller).ok()
}

/// `timing.csv`'s header.
const TIMING_HEADER: &str = "task,epoch,release_s,wake_latency_us,exec_us,response_us,deadline_miss,slip,start_us,out_us,inputs_dropped,input_late";

/// The timing totals of the recorder: per task wake-up latency, execution and response samples (µs),
/// misses, slips, inputs dropped; inputs late overall.
struct TimingTotals {
    samples: Vec<[Vec<f64>; 3]>,
    misses: [u64; 5],
    slips: [u64; 5],
    dropped: [u64; 5],
    inputs_late: u64,
}

impl TimingTotals {
    fn new() -> TimingTotals {
        TimingTotals {
            samples: TASKS.iter().map(|_| [vec![], vec![], vec![]]).collect(),
            misses: [0; 5],
            slips: [0; 5],
            dropped: [0; 5],
            inputs_late: 0,
        }
    }

    /// Count one row of `timing.csv` (as written by [`TimingTotals::line`]); false if it is not one.
    fn add_line(&mut self, l: &str) -> bool {
        let f: Vec<&str> = l.split(',').collect();
        let Some(i) = TASKS.iter().position(|t| Some(t) == f.first()) else {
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
        let i = (t.task as usize).min(4);
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            TASKS[i],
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

/// Why the supervisor stopped a run before its end (`<root>/stop.json`, written before it signals
/// the services): `signal` is what stopped the run (a signal's name, or "none" when the supervisor
/// stopped it itself), `cause` says why in words.
#[derive(Debug, Clone, PartialEq)]
pub struct StopNote {
    pub signal: String,
    pub cause: String,
}

const STOP_NOTE: &str = "stop.json";

fn write_stop_note(run_id: &str, n: &StopNote) {
    let root = Path::new(&runs::run_root(run_id)).to_path_buf();
    let tmp = root.join("stop.json.tmp");
    let text = json!({"signal": n.signal, "cause": n.cause}).to_string();
    // without the note the recorder still stops cleanly, only with a vaguer cause
    if std::fs::write(&tmp, text).is_ok() {
        std::fs::rename(&tmp, root.join(STOP_NOTE)).ok();
    }
}

/// The recorder, asked to terminate before the run's end: the supervisor's note of why (it writes
/// it just before; a moment is allowed for it), or what the recorder can tell by itself.
fn read_stop_note(cfg: &RunConfig, parent: libc::pid_t) -> StopNote {
    let p = Path::new(&runs::run_root(&cfg.run_id)).join(STOP_NOTE);
    let until = now_ns() + 500_000_000;
    loop {
        if let Some(v) = std::fs::read_to_string(&p)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        {
            let s = |k: &str| v[k].as_str().unwrap_or("").to_string();
            return StopNote {
                signal: s("signal"),
                cause: s("cause"),
            };
        }
        // SAFETY: getppid has no failure mode.
        let orphaned = unsafe { libc::getppid() } != parent;
        if orphaned || now_ns() > until {
            return StopNote {
                signal: "SIGTERM".into(),
                cause: if orphaned {
                    "the supervisor (cmt run) died; its services stopped".into()
                } else {
                    "the recorder was sent SIGTERM".into()
                },
            };
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn run_recorder(cfg: &RunConfig, sc: &Scenario, bus: &Bus) -> Result<(), ServiceError> {
    // SAFETY: getppid has no failure mode.
    let parent = unsafe { libc::getppid() };
    let tel_s = bus.subscriber::<DetectTelemetry>(topics::TELEMETRY, record_opts())?;
    let ev_s = bus.subscriber::<Event>(topics::EVENTS, record_opts())?;
    let pl_s = bus.subscriber::<PlantState>(topics::PLANT, record_opts())?;
    let tim_s = bus.subscriber::<TimingRecord>(topics::TIMING, record_opts())?;
    let ivp_s = bus.subscriber::<VectorSet>(topics::VECTORS, vector_opts())?;
    let info: RunInfo = run_info(sc);
    let plant = info.plant;
    let (mut rec, mut tcsv, totals, restarted) = recorder_files(cfg, info)?;
    let mut totals = totals;
    let mut next = rec.rows();
    if restarted {
        let now_k = if cfg.lockstep {
            next
        } else {
            cfg.current_epoch()
        };
        rec.event(&Event::new(
            now_k,
            Severity::WarningHi,
            EventKind::Fault,
            &format!("recorder restarted: resumed from its checkpoint at row {next}"),
        ))
        .map_err(io)?;
    } else {
        rec.checkpoint(&cfg.out).map_err(io)?;
    }
    let ws = bus::waitset()?;
    let _g = ws
        .attach_notification(tel_s.listener()?)
        .map_err(|e| BusError(format!("{e:?}")))?;
    let table = Services::build(sc)
        .map_err(|e| BusError(e.to_string()))?
        .monitor
        .detect
        .table;
    let mut tel: BTreeMap<u64, DetectTelemetry> = BTreeMap::new();
    let mut pl: BTreeMap<u64, PlantState> = BTreeMap::new();
    let mut vecs: BTreeMap<u64, VectorSet> = BTreeMap::new();
    let p = cfg.period_ns();
    let mut give_up = cfg.release_ns(cfg.cycles) + 2_000_000_000 + 20 * p;
    // lock-step: the recorder's progress is the run's clock
    let prog_p = bus.publisher::<Progress>(topics::PROGRESS, topic_opts(4))?;
    let mut prog_seq = 0u64;
    let mut last_advance = now_ns();
    announce_ready(cfg, "recorder");
    if cfg.lockstep {
        give_up = last_advance + 3 * LOCKSTEP_PATIENCE_NS;
    }
    let mut terminate = false;
    // a restarted recorder is handed the topics' history by each producer's next send: it writes no
    // gap row before that has had time to come
    let hold_until = if restarted { now_ns() + 2 * p } else { 0 };
    while next < cfg.cycles {
        if bus::wait(&ws, Duration::from_nanos(p as u64))? == Wake::Terminate {
            terminate = true;
        }
        tel_s.clear_wakeups();
        while let Some(t) = tel_s.recv()? {
            if t.header.epoch >= next {
                tel.insert(t.header.epoch, t);
            } else if rec.wants_last() == Some(t.header.epoch) {
                rec.set_last(&t);
            }
        }
        while let Some(s) = pl_s.recv()? {
            pl.insert(s.header.epoch, s);
        }
        while let Some(v) = ivp_s.recv()? {
            vecs.insert(v.header.epoch, v);
        }
        while let Some(e) = ev_s.recv()? {
            rec.event(&e).map_err(io)?;
        }
        while let Some(t) = tim_s.recv()? {
            let l = TimingTotals::line(cfg, &t);
            // a record re-delivered after a restart of the recorder is already counted
            if tcsv.write(&l).map_err(io)? {
                totals.add_line(&l);
            }
        }
        let now = now_ns();
        // write every row that is complete; mark a gap once the cycle is known to be lost: in real time
        // when a later cycle's telemetry has come (detection runs its cycles in order, so a stalled one
        // that finishes late still gets its row), in lock-step after the patience. Asked to terminate
        // (the producers have stopped), it writes what has come and no row past it.
        loop {
            if next >= cfg.cycles {
                break;
            }
            let have_t = tel.contains_key(&next);
            let have_p = !plant || pl.contains_key(&(next + 1));
            let late = terminate
                || now > hold_until
                    && if cfg.lockstep {
                        now > last_advance + LOCKSTEP_PATIENCE_NS
                    } else {
                        now > cfg.release_ns(next) + 4 * p
                    };
            let later_came = tel.keys().next().is_some_and(|e| *e > next);
            let lost = if terminate {
                later_came
            } else if cfg.lockstep {
                late
            } else {
                now > hold_until && later_came
            };
            if have_t && (have_p || late) {
                let t = tel
                    .remove(&next)
                    .unwrap_or_else(cmt_core::detect::empty_telemetry);
                let g = vecs
                    .get(&next)
                    .map(|v| crate::sim::geos(&table, v))
                    .unwrap_or([None; MAX_CONSTRAINTS]);
                rec.row(&t, pl.get(&(next + 1)), &g).map_err(io)?;
            } else if !have_t && lost {
                rec.gap_row(next, pl.get(&(next + 1))).map_err(io)?;
            } else {
                break;
            }
            pl.retain(|e, _| *e > next);
            vecs.retain(|e, _| *e > next);
            next += 1;
            if next.is_multiple_of(RECORDER_CHECKPOINT_ROWS) {
                rec.checkpoint(&cfg.out).map_err(io)?;
            }
            if cfg.lockstep {
                prog_seq += 1;
                prog_p.send(Progress {
                    rows: next,
                    seq: prog_seq,
                })?;
                last_advance = now_ns();
                give_up = last_advance + 3 * LOCKSTEP_PATIENCE_NS;
            }
        }
        if now > give_up || terminate {
            break;
        }
    }
    if next < cfg.cycles && terminate {
        let note = read_stop_note(cfg, parent);
        let at_s = rec.stop_here();
        rec.summary_extra(
            "interrupted",
            json!({"at_s": at_s, "signal": note.signal, "cause": note.cause}),
        );
    } else {
        while next < cfg.cycles {
            rec.gap_row(next, pl.get(&(next + 1))).map_err(io)?;
            next += 1;
        }
    }
    recorder_summary(cfg, &mut rec, totals);
    let interrupted = next < cfg.cycles;
    let ok = rec.finish(&cfg.out).map_err(io)?;
    let done = cfg.out.join("recorder.done");
    std::fs::write(
        &done,
        match (interrupted, ok) {
            (true, _) => "interrupted\n",
            (false, true) => "ok\n",
            (false, false) => "violated\n",
        },
    )
    .map_err(|e| io(io_at(&done)(e)))?;
    Ok(())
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
    for (i, name) in TASKS.iter().enumerate() {
        let [l, e, r] = &mut samples[i];
        let summ = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let p = |q: f64| crate::stats::percentile(v, q).unwrap_or(0.0);
            json!({"p50": p(50.0), "p99": p(99.0), "p999": p(99.9), "max": p(100.0)})
        };
        timing.insert(
            name.to_string(),
            json!({"cycles": l.len(), "wake_latency_us": summ(l), "exec_us": summ(e), "response_us": summ(r),
                   "misses": misses[i], "slips": slips[i], "inputs_dropped": dropped[i]}),
        );
    }
    rec.summary_extra("timing", Value::Object(timing));
    let mut rt = serde_json::Map::new();
    for s in SERVICES {
        if let Ok(t) = std::fs::read_to_string(cfg.out.join(format!("rt_{s}.json"))) {
            if let Ok(v) = serde_json::from_str::<Value>(&t) {
                rt.insert(s.to_string(), v);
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

/// Options of `cmt run`.
pub struct RunOpts {
    pub speed: f64,
    pub rt: RtOpts,
    /// Restart a service that dies (default true).
    pub restart: bool,
    /// Lock-step clock (see [`Pace`]).
    pub lockstep: bool,
    /// No live status on stderr (`--quiet`).
    pub quiet: bool,
}

/// Start service `name` of the run writing `dir`. The service gets its own process group (a Ctrl-C
/// at the terminal reaches the supervisor alone, which stops the services in order), SIGTERM when
/// the supervisor dies (so no service outlives its run), and the run's locks (`held`). The
/// parent-death signal follows the thread that forks: call this from the supervisor's main thread.
fn spawn(name: &str, dir: &Path, held: &[RawFd]) -> std::io::Result<Child> {
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe()?;
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join(format!("{name}.log")))?;
    let parent = std::process::id() as libc::pid_t;
    let fds = held.to_vec();
    let mut cmd = Command::new(exe);
    cmd.args(["service", name, "--run"])
        .arg(dir)
        .stdin(std::process::Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .process_group(0);
    // SAFETY: the closure runs between fork and exec and makes only async-signal-safe system calls
    // (fcntl, prctl, getppid) on memory allocated before the fork.
    unsafe { cmd.pre_exec(move || service_setup(parent, &fds)) };
    cmd.spawn()
}

/// In a new service process, before exec: keep the run's locks open across exec, and stop when the
/// supervisor dies (also if it died before this call).
fn service_setup(parent: libc::pid_t, held: &[RawFd]) -> std::io::Result<()> {
    for &fd in held {
        // SAFETY: clears FD_CLOEXEC on a descriptor the supervisor owns (this process's copy only).
        if unsafe { libc::fcntl(fd, libc::F_SETFD, 0) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    // SAFETY: plain prctl on this process.
    if unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: getppid has no failure mode.
    if unsafe { libc::getppid() } != parent {
        return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
    }
    Ok(())
}

/// Signal a child of ours that is still running (an exited child may have been reaped, and its pid
/// given to another process). Whether it was signalled.
fn signal_child(c: &mut Child, sig: libc::c_int) -> bool {
    if !matches!(c.try_wait(), Ok(None)) {
        return false;
    }
    // SAFETY: a signal to our own unreaped child.
    unsafe { libc::kill(c.id() as libc::pid_t, sig) == 0 }
}

/// SIGTERM to every child still running, then SIGKILL to those still running after `grace`.
fn terminate_all(kids: &mut [&mut Child], grace: Duration) {
    for c in kids.iter_mut() {
        signal_child(c, libc::SIGTERM);
    }
    let until = now_ns() + grace.as_nanos() as i64;
    for c in kids.iter_mut() {
        while matches!(c.try_wait(), Ok(None)) {
            if now_ns() > until {
                c.kill().ok();
                c.wait().ok();
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// Stop the services: the producers first, so the recorder, stopped last, has everything they
/// published and completes the files (an interrupted run's rows end where its data ends).
fn stop_services(kids: &mut BTreeMap<String, Child>) {
    let (mut rec, mut others): (Vec<_>, Vec<_>) = kids
        .iter_mut()
        .map(|(n, c)| (n.as_str() == "recorder", c))
        .partition(|(r, _)| *r);
    let mut others: Vec<&mut Child> = others.iter_mut().map(|(_, c)| &mut **c).collect();
    terminate_all(&mut others, Duration::from_secs(3));
    let mut rec: Vec<&mut Child> = rec.iter_mut().map(|(_, c)| &mut **c).collect();
    terminate_all(&mut rec, Duration::from_secs(10));
}

/// The first stop signal `cmt run` received (0: none).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// The signals that stop a run, and the handlers in place before ours (iceoryx2's), called after it.
const STOP_SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP];
static PREVIOUS_HANDLERS: [AtomicUsize; 3] = [const { AtomicUsize::new(0) }; 3];

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // async-signal-safe: atomics and the previous handler only
    STOP_SIGNAL
        .compare_exchange(0, sig, Ordering::Relaxed, Ordering::Relaxed)
        .ok();
    if let Some(i) = STOP_SIGNALS.iter().position(|s| *s == sig) {
        let prev = PREVIOUS_HANDLERS[i].load(Ordering::Relaxed);
        if prev != libc::SIG_DFL && prev != libc::SIG_IGN {
            // SAFETY: `prev` was installed without SA_SIGINFO (checked when it was saved), so it is a
            // handler taking the signal number.
            let f: extern "C" fn(libc::c_int) = unsafe { std::mem::transmute(prev) };
            f(sig);
        }
    }
}

/// Note SIGINT, SIGTERM and SIGHUP to the supervisor (see [`signal_stop_note`]), after whatever
/// handler was there (iceoryx2's), which ours then calls. Installed when `cmt run` starts, and again
/// once iceoryx2 has installed its own (it does on first use, replacing ours).
fn install_stop_handlers() {
    let ours = on_stop_signal as extern "C" fn(libc::c_int) as usize;
    for (i, sig) in STOP_SIGNALS.iter().enumerate() {
        // SAFETY: sigaction with a zeroed struct, our handler and an empty mask; `old` is ours.
        unsafe {
            let mut new: libc::sigaction = std::mem::zeroed();
            new.sa_sigaction = ours;
            libc::sigemptyset(&mut new.sa_mask);
            let mut old: libc::sigaction = std::mem::zeroed();
            let replaced = libc::sigaction(*sig, &new, &mut old) == 0;
            if replaced && old.sa_sigaction != ours && old.sa_flags & libc::SA_SIGINFO == 0 {
                PREVIOUS_HANDLERS[i].store(old.sa_sigaction, Ordering::Relaxed);
            }
        }
    }
}

/// [`install_stop_handlers`] again after iceoryx2 has installed its handlers (a signal it took in
/// between counts as SIGTERM: it does not say which).
fn catch_stop_signals(bus: &Bus) {
    if let Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) =
        bus.node().wait(Duration::ZERO)
    {
        STOP_SIGNAL
            .compare_exchange(0, libc::SIGTERM, Ordering::Relaxed, Ordering::Relaxed)
            .ok();
    }
    install_stop_handlers();
}

fn signal_name(sig: libc::c_int) -> String {
    match sig {
        libc::SIGINT => "SIGINT".into(),
        libc::SIGTERM => "SIGTERM".into(),
        libc::SIGHUP => "SIGHUP".into(),
        n => format!("signal {n}"),
    }
}

/// The signal number of a [`StopNote::signal`] name, if it is one.
pub fn signal_number(name: &str) -> Option<i32> {
    STOP_SIGNALS
        .iter()
        .copied()
        .find(|s| signal_name(*s) == name)
}

/// A stop signal received by `cmt run`, as the note to its services.
fn signal_stop_note() -> Option<StopNote> {
    match STOP_SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        sig => Some(StopNote {
            signal: signal_name(sig),
            cause: format!("{} to cmt run", signal_name(sig)),
        }),
    }
}

/// Deaths within this much wall time that make a service one that cannot be kept running.
const RESTART_WINDOW_NS: i64 = 10_000_000_000;
const MAX_RESTARTS_IN_WINDOW: usize = 5;

/// Service `name` died (`status`) at `now`: why it must not be restarted, if so — it could not write
/// the run directory (a restart would fail the same way), or it keeps dying.
fn cannot_restart(
    cfg: &RunConfig,
    name: &str,
    status: std::process::ExitStatus,
    deaths: &mut Vec<i64>,
    now: i64,
) -> Option<String> {
    if status.code() == Some(EXIT_IO) {
        let p = Path::new(&runs::run_root(&cfg.run_id)).join(IO_ERROR_FILE);
        let why = std::fs::read_to_string(p)
            .unwrap_or_else(|_| format!("cannot write {}", cfg.out.display()));
        return Some(format!("{name}: {why}"));
    }
    deaths.retain(|t| now - t < RESTART_WINDOW_NS);
    deaths.push(now);
    (deaths.len() > MAX_RESTARTS_IN_WINDOW).then(|| {
        format!(
            "{name} died {} times within {} s (last: {status}); not restarted again (see {})",
            deaths.len(),
            RESTART_WINDOW_NS / 1_000_000_000,
            cfg.out.join(format!("{name}.log")).display()
        )
    })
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

fn write_processes(dir: &Path, kids: &BTreeMap<String, Child>) {
    let mut m = serde_json::Map::new();
    m.insert("supervisor".into(), json!(std::process::id()));
    for (n, c) in kids {
        m.insert(n.clone(), json!(c.id()));
    }
    let tmp = dir.join("processes.json.tmp");
    if std::fs::write(&tmp, Value::Object(m).to_string() + "\n").is_ok() {
        let _ = std::fs::rename(&tmp, dir.join("processes.json"));
    }
}

/// Is the process stopped (SIGSTOP)? From /proc.
fn is_stopped(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rsplit(')')
                .next()
                .map(|r| r.trim_start().starts_with('T'))
        })
        .unwrap_or(false)
}

/// The supervisor: `cmt run SCENARIO --out DIR`. Returns the process exit code (0, 1, 2, 3).
pub fn supervise(scenario: &Path, out: &Path, opts: RunOpts) -> Result<RunVerdict, String> {
    install_stop_handlers();
    let sc = Scenario::load(scenario).map_err(|e| format!("bad input: {e}"))?;
    Services::build(&sc).map_err(|e| format!("bad input: {e}"))?;
    // every file and directory the run makes is its user's alone (iceoryx2's own modes: runs.rs)
    // SAFETY: umask only changes this process's file creation mask (inherited by the services).
    unsafe { libc::umask(0o077) };
    let out_lock = runs::claim_out_dir(out).map_err(|e| format!("bad input: {e}"))?;
    let out = std::fs::canonicalize(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let scenario = std::fs::canonicalize(scenario).map_err(|e| e.to_string())?;
    let sc_copy = out.join("scenario.toml");
    std::fs::write(&sc_copy, &sc.source).map_err(|e| io_at(&sc_copy)(e).to_string())?;
    let lease = runs::RunLease::create().map_err(|e| format!("the run's root path: {e}"))?;
    let run_id = lease.id().to_string();
    // what no process holds any more: the root paths and shared memory of runs that are over
    runs::cleanup_stale_runs();
    // the services inherit the run's locks: the run is live, and its directory taken, while any lives
    let held = [lease.fd(), out_lock.fd()];
    let cfg = RunConfig {
        run_id: run_id.clone(),
        scenario,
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
    let bus = Bus::open(&run_id, "supervisor").map_err(|e| e.to_string())?;
    catch_stop_signals(&bus);
    let gnd_p = bus
        .publisher::<GroundCommand>(
            topics::GROUND,
            TopicOpts {
                history: 0,
                buffer: 64,
            },
        )
        .map_err(|e| e.to_string())?;
    let ev_p = bus
        .publisher::<Event>(topics::EVENTS, record_opts())
        .map_err(|e| e.to_string())?;
    let cp_s = bus
        .subscriber::<DetectCheckpoint>(topics::CHECKPOINT, topic_opts(4))
        .map_err(|e| e.to_string())?;
    let cp_store = bus
        .publisher::<DetectCheckpoint>(topics::CHECKPOINT_STORE, topic_opts(2))
        .map_err(|e| e.to_string())?;
    let mut last_cp: Option<DetectCheckpoint> = None;
    let pl_s = bus
        .subscriber::<PlantState>(topics::PLANT, record_opts())
        .map_err(|e| e.to_string())?;
    let pl_store = bus
        .publisher::<PlantState>(topics::PLANT_STORE, topic_opts(2))
        .map_err(|e| e.to_string())?;
    let mut last_pl: Option<PlantState> = None;
    // lock-step: where the run is (rows written), for timed ground commands, faults and restarts
    let prog_s = bus
        .subscriber::<Progress>(topics::PROGRESS, topic_opts(4))
        .map_err(|e| e.to_string())?;
    let mut rows = 0u64;
    let rel_p = bus
        .publisher::<Progress>(topics::RELEASE, topic_opts(4))
        .map_err(|e| e.to_string())?;
    let (mut bound, mut bound_seq, mut bound_sent_at) = (0u64, 0u64, 0i64);
    let fault_p = bus
        .publisher::<FaultCommand>(
            topics::FAULT,
            TopicOpts {
                history: 0,
                buffer: 64,
            },
        )
        .map_err(|e| e.to_string())?;
    // the fault timeline: process faults act at their epoch's release, the others go out ahead like
    // ground commands and act inside the publishing process at their epoch
    let mut faults: Vec<(u64, crate::faults::FaultSpec)> = sc
        .faults
        .iter()
        .map(|f| {
            let e = (f.t_s / DETECT_PERIOD_S - 1e-9).ceil().max(0.0) as u64;
            (e, f.spec.clone())
        })
        .collect();
    faults.reverse();
    let mut conts: Vec<(i64, u32, String)> = Vec::new();
    let mut loads: Vec<std::thread::JoinHandle<()>> = Vec::new();
    let mut kids: BTreeMap<String, Child> = BTreeMap::new();
    for s in SERVICES {
        let c = spawn(s, &out, &held).map_err(|e| format!("cannot start {s}: {e}"))?;
        kids.insert(s.to_string(), c);
    }
    let mut restarts: BTreeMap<String, u32> = BTreeMap::new();
    let mut deaths: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    let mut stop: Option<StopNote> = None;
    write_processes(&out, &kids);
    let status = crate::live::status::Status::start(
        &out,
        crate::live::status::StatusOpts {
            quiet: opts.quiet,
            after: Duration::ZERO,
        },
    );
    // scenario-timed ground commands: each goes out two cycles before the epoch it executes at
    let mut sched: Vec<(u64, GroundCommand)> = sc
        .ground
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let e = (g.t_s / DETECT_PERIOD_S - 1e-9).ceil().max(0.0) as u64;
            let mut c = g.cmd;
            c.seq = i as u64 + 1;
            c.exec_epoch = e;
            (e, c)
        })
        .collect();
    sched.reverse();
    let end = cfg.release_ns(cfg.cycles) + 2 * cfg.period_ns();
    let hard_end = if cfg.lockstep {
        // no faster than real time, plus start-up and patience
        now_ns() + cfg.cycles as i64 * (DETECT_PERIOD_S * 1e9) as i64 + 60_000_000_000
    } else {
        end + 10_000_000_000
    };
    let mut last_cleanup = 0i64;
    let mut stopped: BTreeMap<String, bool> = BTreeMap::new();
    loop {
        let now = now_ns();
        if let Some(n) = signal_stop_note() {
            stop = Some(n);
            break;
        }
        prog_s.clear_wakeups();
        while let Ok(Some(p)) = prog_s.recv() {
            rows = rows.max(p.rows);
        }
        // the current epoch: by the clock, or in lock-step by the recorder's progress
        let epoch_now = if cfg.lockstep {
            rows
        } else {
            cfg.current_epoch()
        };
        // lock-step: the release bound about to be published (once every service is up)
        let next_bound = if cfg.lockstep && (bound > 0 || all_ready(&cfg)) {
            (rows + LOCKSTEP_LEAD).min(cfg.cycles)
        } else {
            bound
        };
        // is epoch `e` within `lead` (ns; in lock-step 16 cycles when non-zero) of its release?
        let due = |e: u64, lead: i64| {
            if cfg.lockstep {
                e < next_bound + if lead > 0 { 16 } else { 0 }
            } else {
                now >= cfg.release_ns(e) - lead
            }
        };
        while let Some((e, c)) = sched.last().copied() {
            // well ahead of its epoch (detection holds it until then): four cycles or 200 ms
            let lead = (4 * cfg.period_ns()).max(200_000_000);
            if due(e, lead) {
                let _ = gnd_p.send(c);
                sched.pop();
            } else {
                break;
            }
        }
        // keep the latest detection checkpoint where a restarted detection finds it
        // (re-sent every poll: iceoryx2 hands history to a new subscriber on the publisher's next send)
        while let Ok(Some(cp)) = cp_s.recv() {
            last_cp = Some(cp);
        }
        if let Some(cp) = &last_cp {
            let _ = cp_store.send(*cp);
        }
        while let Ok(Some(s)) = pl_s.recv() {
            last_pl = Some(s);
        }
        if let Some(s) = &last_pl {
            let _ = pl_store.send(*s);
        }
        // a restarted recorder is handed the supervisor's events it missed
        ev_p.connect();
        while let Some((e, f)) = faults.last().cloned() {
            let lead = if f.kind.needs_processes() {
                0
            } else {
                (4 * cfg.period_ns()).max(200_000_000)
            };
            if !due(e, lead) {
                break;
            }
            faults.pop();
            let _ = ev_p.send(Event::new(
                e,
                Severity::WarningHi,
                EventKind::Fault,
                &format!("fault injected: {}", f.describe()),
            ));
            use crate::faults::Kind;
            match f.kind {
                Kind::Kill => {
                    if let Some(c) = kids.get_mut(&f.target) {
                        signal_child(c, libc::SIGKILL);
                    }
                }
                Kind::Stop => {
                    if let Some(c) = kids.get_mut(&f.target) {
                        if signal_child(c, libc::SIGSTOP) {
                            conts.push((now + (f.value * 1e9) as i64, c.id(), f.target.clone()));
                        }
                    }
                }
                Kind::Load => loads.extend(cpu_load(f.value, f.count)),
                _ => {
                    let _ = fault_p.send(f.to_message(0, e));
                }
            }
        }
        // lock-step: release the next cycles now that everything due before them has gone out
        if cfg.lockstep && (next_bound > bound || (bound > 0 && now - bound_sent_at > 20_000_000)) {
            bound = next_bound;
            bound_seq += 1;
            let _ = rel_p.send(Progress {
                rows: bound,
                seq: bound_seq,
            });
            bound_sent_at = now;
        }
        conts.retain(|(at, p, name)| {
            if now >= *at {
                // the same process only: a restarted one is not stopped
                if let Some(c) = kids.get_mut(name).filter(|c| c.id() == *p) {
                    signal_child(c, libc::SIGCONT);
                }
                false
            } else {
                true
            }
        });
        let mut changed = false;
        for (name, child) in kids.iter_mut() {
            if let Ok(Some(status)) = child.try_wait() {
                // a clean exit is a service that finished its cycles
                let finished = status.success()
                    || (!cfg.lockstep && now >= end)
                    || (name == "recorder" && out.join("recorder.done").exists())
                    || (cfg.lockstep && rows >= cfg.cycles);
                if finished || !opts.restart {
                    continue;
                }
                if let Some(cause) = cannot_restart(
                    &cfg,
                    name,
                    status,
                    deaths.entry(name.clone()).or_default(),
                    now,
                ) {
                    stop = Some(StopNote {
                        signal: "none".into(),
                        cause,
                    });
                    break;
                }
                let _ = ev_p.send(Event::new(
                    epoch_now,
                    Severity::WarningHi,
                    EventKind::Fault,
                    &format!(
                        "process {name} (pid {}) died ({status}); restarting",
                        child.id()
                    ),
                ));
                bus.cleanup_dead_nodes();
                if let Ok(c) = spawn(name, &out, &held) {
                    *child = c;
                    changed = true;
                    *restarts.entry(name.clone()).or_default() += 1;
                }
            } else {
                let st = is_stopped(child.id());
                let was = stopped.insert(name.clone(), st).unwrap_or(false);
                if st != was {
                    let _ = ev_p.send(Event::new(
                        epoch_now,
                        if st {
                            Severity::WarningHi
                        } else {
                            Severity::ActivityHi
                        },
                        EventKind::Fault,
                        &format!(
                            "process {name} (pid {}) {}",
                            child.id(),
                            if st { "stopped" } else { "continued" }
                        ),
                    ));
                }
            }
        }
        if stop.is_some() {
            break;
        }
        if changed {
            write_processes(&out, &kids);
        }
        if now - last_cleanup > 500_000_000 {
            let (n, _) = bus.cleanup_dead_nodes();
            if n > 0 {
                let _ = ev_p.send(Event::new(
                    epoch_now,
                    Severity::ActivityLo,
                    EventKind::Info,
                    &format!("dead-node cleanup removed {n} node(s)"),
                ));
            }
            last_cleanup = now;
        }
        let rec_done = std::fs::read_to_string(out.join("recorder.done")).ok();
        // a recorder that was stopped on its own (SIGTERM to it) has ended the run
        let rec_stopped = rec_done.as_deref() == Some("interrupted\n");
        if ((now >= end || cfg.lockstep) && rec_done.is_some()) || rec_stopped {
            break;
        }
        if now >= hard_end {
            stop = Some(StopNote {
                signal: "none".into(),
                cause: "the recorder had not finished well past the run's end".into(),
            });
            break;
        }
        if cfg.lockstep {
            prog_s.wait_notified(Duration::from_millis(10));
            if let Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) =
                bus.node().wait(Duration::ZERO)
            {
                break;
            }
        } else if !sleep_until(&bus, now + 10_000_000) {
            break;
        }
    }
    // a signal that ended one of the waits above
    let stop = stop.or_else(signal_stop_note);
    if let Some(n) = &stop {
        write_stop_note(&run_id, n);
    }
    for (_, p, name) in &conts {
        if let Some(c) = kids.get_mut(name).filter(|c| c.id() == *p) {
            signal_child(c, libc::SIGCONT);
        }
    }
    stop_services(&mut kids);
    for l in loads {
        let _ = l.join();
    }
    status.finish();
    drop(gnd_p);
    drop(ev_p);
    drop(bus);
    runs::remove_run_files(&run_id);
    drop(lease);
    let done = std::fs::read_to_string(out.join("recorder.done")).unwrap_or_default();
    match stop {
        _ if !done.is_empty() => finalize_summary(&out, &restarts),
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
            duration_s: sc.duration_s,
        }),
        None => Err(format!(
            "the recorder did not finish the run directory (see {})",
            out.join("recorder.log").display()
        )),
    }
}

/// The run writing `dir`, if it is live: `cmt ground` and `cmt fault` act on nothing else.
fn live_run(dir: &Path) -> Result<RunConfig, String> {
    let cfg = RunConfig::load(dir).map_err(|e| format!("bad input: {e}"))?;
    if !runs::is_live(&cfg.run_id) {
        return Err(format!(
            "bad input: {}: the run there is not live (it has ended); ground commands and faults act \
             on a live run only",
            dir.display()
        ));
    }
    Ok(cfg)
}

/// A service process of a live run, found by its pid in processes.json and checked to be that service
/// of that run (its command line), held through a pidfd: a pid reused by another process since is
/// never signalled.
struct OwnService {
    pid: i32,
    name: String,
    pidfd: Option<std::os::fd::OwnedFd>,
}

impl OwnService {
    fn find(dir: &Path, cfg: &RunConfig, name: &str) -> Result<OwnService, String> {
        use std::os::fd::FromRawFd;
        let p = dir.join("processes.json");
        let t =
            std::fs::read_to_string(&p).map_err(|e| format!("bad input: {}: {e}", p.display()))?;
        let v: Value =
            serde_json::from_str(&t).map_err(|e| format!("bad input: {}: {e}", p.display()))?;
        let pid = v[name]
            .as_u64()
            .and_then(|p| i32::try_from(p).ok())
            .ok_or_else(|| format!("bad input: no process {name} in {}", p.display()))?;
        // SAFETY: pidfd_open(pid, 0) returns a new descriptor or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid, 0) };
        // SAFETY: a descriptor pidfd_open just gave us, owned from here on.
        let pidfd = (fd >= 0).then(|| unsafe { std::os::fd::OwnedFd::from_raw_fd(fd as i32) });
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<String> = cmdline
            .split(|b| *b == 0)
            .skip(1)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let want = ["service", name, "--run", &cfg.out.to_string_lossy(), ""];
        if args != want {
            return Err(format!(
                "bad input: pid {pid} (`{name}` in {}) is not a process of this run",
                p.display()
            ));
        }
        let s = OwnService {
            pid,
            name: name.to_string(),
            pidfd,
        };
        // the command line read above is this process's if it is still the one the pidfd holds
        s.signal(0)?;
        Ok(s)
    }

    fn signal(&self, sig: libc::c_int) -> Result<(), String> {
        let r = match &self.pidfd {
            // SAFETY: pidfd_send_signal on a pidfd we own, no siginfo.
            Some(fd) => unsafe {
                libc::syscall(
                    libc::SYS_pidfd_send_signal,
                    std::os::fd::AsRawFd::as_raw_fd(fd),
                    sig,
                    std::ptr::null::<libc::siginfo_t>(),
                    0,
                ) as i32
            },
            // no pidfds (a kernel before 5.3): the pid, checked a moment ago
            // SAFETY: plain kill.
            None => unsafe { libc::kill(self.pid, sig) },
        };
        if r == 0 {
            Ok(())
        } else {
            Err(format!(
                "bad input: {} (pid {}) is not running any more: {}",
                self.name,
                self.pid,
                std::io::Error::last_os_error()
            ))
        }
    }
}

/// `cmt ground DIR COMMAND…`: send a ground command to the live run and wait for the reply.
pub fn ground(dir: &Path, words: &[String]) -> Result<(bool, String), String> {
    let refs: Vec<&str> = words.iter().map(String::as_str).collect();
    let mut cmd = crate::ground::parse_ground(&refs).map_err(|e| format!("bad input: {e}"))?;
    let cfg = live_run(dir)?;
    let bus = Bus::open(&cfg.run_id, &format!("ground-{}", std::process::id()))
        .map_err(|e| e.to_string())?;
    let rep = bus
        .subscriber::<GroundReply>(
            topics::GROUND_REPLY,
            TopicOpts {
                history: 0,
                buffer: 64,
            },
        )
        .map_err(|e| e.to_string())?;
    let p = bus
        .publisher::<GroundCommand>(
            topics::GROUND,
            TopicOpts {
                history: 0,
                buffer: 64,
            },
        )
        .map_err(|e| e.to_string())?;
    cmd.seq = ((std::process::id() as u64) << 32) | (now_ns() as u64 & 0xffff_ffff);
    cmd.exec_epoch = 0;
    // give the new ports a moment to connect, then send
    std::thread::sleep(Duration::from_millis(50));
    p.send(cmd).map_err(|e| e.to_string())?;
    let deadline = now_ns() + 5_000_000_000 + (2.0 * DETECT_PERIOD_S * 1e9 / cfg.speed) as i64;
    while now_ns() < deadline {
        while let Ok(Some(r)) = rep.recv() {
            if r.seq == cmd.seq {
                return Ok((r.accepted == 1, r.reason.as_str().to_string()));
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Err("no reply from the constraint monitor (is the run live?)".into())
}

/// Busy-loop threads for `seconds` (wall clock) on `threads` threads (0 = one per CPU).
pub fn cpu_load(seconds: f64, threads: u32) -> Vec<std::thread::JoinHandle<()>> {
    let n = if threads == 0 {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    } else {
        threads as usize
    };
    let until = now_ns() + (seconds * 1e9) as i64;
    (0..n)
        .map(|_| {
            std::thread::spawn(move || {
                let mut x = 0u64;
                while now_ns() < until {
                    for i in 0..10_000u64 {
                        x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
                    }
                    std::hint::black_box(x);
                }
            })
        })
        .collect()
}

/// The epoch a live run is at: by the clock, or in lock-step the recorder's latest progress.
fn live_epoch(cfg: &RunConfig, bus: &Bus) -> u64 {
    if !cfg.lockstep {
        return cfg.current_epoch();
    }
    let Ok(sub) = bus.subscriber::<Progress>(topics::PROGRESS, topic_opts(4)) else {
        return 0;
    };
    let until = now_ns() + 300_000_000;
    let mut rows = 0;
    while now_ns() < until {
        while let Ok(Some(p)) = sub.recv() {
            rows = rows.max(p.rows);
        }
        if rows > 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    rows
}

/// `cmt fault DIR FAULT…`: inject a fault into the live run writing DIR (syntax: [`crate::faults`]).
pub fn fault(dir: &Path, words: &[String]) -> Result<String, String> {
    use crate::faults::Kind;
    let refs: Vec<&str> = words.iter().map(String::as_str).collect();
    let f = crate::faults::parse_fault(&refs).map_err(|e| format!("bad input: {e}"))?;
    let cfg = live_run(dir)?;
    let target = if matches!(f.kind, Kind::Kill | Kind::Stop) {
        Some(OwnService::find(dir, &cfg, &f.target)?)
    } else {
        None
    };
    let bus = Bus::open(&cfg.run_id, &format!("fault-{}", std::process::id()))
        .map_err(|e| e.to_string())?;
    let ev_p = bus
        .publisher::<Event>(topics::EVENTS, record_opts())
        .map_err(|e| e.to_string())?;
    let k = live_epoch(&cfg, &bus);
    std::thread::sleep(Duration::from_millis(50));
    let _ = ev_p.send(Event::new(
        k,
        Severity::WarningHi,
        EventKind::Fault,
        &format!("fault injected from outside: {}", f.describe()),
    ));
    match (f.kind, &target) {
        (Kind::Kill, Some(t)) => t.signal(libc::SIGKILL)?,
        (Kind::Stop, Some(t)) => {
            t.signal(libc::SIGSTOP)?;
            std::thread::sleep(Duration::from_secs_f64(f.value));
            t.signal(libc::SIGCONT)?;
        }
        (Kind::Load, _) => {
            for h in cpu_load(f.value, f.count) {
                let _ = h.join();
            }
        }
        _ => {
            let fp = bus
                .publisher::<FaultCommand>(
                    topics::FAULT,
                    TopicOpts {
                        history: 0,
                        buffer: 64,
                    },
                )
                .map_err(|e| e.to_string())?;
            std::thread::sleep(Duration::from_millis(50));
            fp.send(f.to_message(std::process::id() as u64, 0))
                .map_err(|e| e.to_string())?;
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    Ok(format!("injected at epoch {k}: {}", f.describe()))
}
