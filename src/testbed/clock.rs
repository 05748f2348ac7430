//! Pacing: the run's clock (CLOCK_MONOTONIC releases at `t0 + k·P`) and the lock-step clock that
//! replaces it (`cmt run --lockstep`).

use super::ports::Ports;
use super::RunConfig;
use crate::bus::{self, Bus};
use crate::runs;
use crate::topology::{self, Role, LOCKSTEP_LEAD};
use ipc_types::{Progress, TimingRecord};
use std::path::Path;
use std::time::Duration;

/// A lock-step run has no deadlines, but an input still missing after this much wall time is treated as
/// lost, so a dead or stopped producer cannot hang the run.
pub const LOCKSTEP_PATIENCE_NS: i64 = 10_000_000_000;
/// "No deadline" for timing records of a lock-step run.
pub const NO_DEADLINE_NS: i64 = i64::MAX / 4;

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

/// Has this process been asked to terminate (SIGTERM, SIGINT)?
pub fn terminating(bus: &Bus) -> bool {
    matches!(
        bus.node().wait(Duration::ZERO),
        Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
    )
}

/// Sleep until an absolute CLOCK_MONOTONIC time (never accumulates drift). Returns false on a
/// termination request.
pub fn sleep_until(bus: &Bus, t_ns: i64) -> bool {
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

/// How long before a release a task spins or busy-polls instead of sleeping: 1.5 ms, at most an eighth
/// of the period.
pub fn spin_window(period_ns: i64) -> i64 {
    (period_ns / 8).min(1_500_000)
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

/// Mark this service's ports as created (a lock-step run is released once every service is ready, so no
/// sample is published before its subscribers exist).
pub fn announce_ready(cfg: &RunConfig, role: Role) {
    let p = Path::new(&runs::run_root(&cfg.run_id)).join(format!("ready.{}", role.name()));
    // without the mark a lock-step run is not released: the supervisor reports the run as stuck
    std::fs::write(p, "").ok();
}

pub fn all_ready(cfg: &RunConfig) -> bool {
    let root = runs::run_root(&cfg.run_id);
    Role::START.iter().all(|r| {
        Path::new(&root)
            .join(format!("ready.{}", r.name()))
            .exists()
    })
}

/// How a service process is released. The testbed proper releases cycle `k` at the absolute
/// CLOCK_MONOTONIC time `t0 + k·P`. A lock-step run (`cmt run --lockstep`) replaces the clock by the data
/// flow: the recorder publishes how many rows it has written (`cmt/progress`); the supervisor, once it
/// has sent every ground command and fault due by then, raises the release bound (`cmt/release`) to
/// `rows + LOCKSTEP_LEAD`; ACM and IVP release cycle `k` when the bound exceeds `k`; every other process
/// starts a cycle as soon as its inputs are there. Processes, topics and step functions are the same as
/// in real time; only the clock differs, so a lock-step run reproduces `cmt sim` bit for bit whatever
/// the machine's load.
pub struct Pace<'a> {
    cfg: &'a RunConfig,
    bus: &'a Bus,
    /// Lock-step: the release bound (for the processes the topology has follow it).
    bound: Option<bus::Subscriber<Progress>>,
    rows: u64,
    /// Lock-step: the timing records every task publishes after a cycle, and per task the number of
    /// cycles it has finished; an input whose producer has finished its cycle without it was lost (a
    /// link fault), not late, so a consumer stops waiting for it at once.
    timing: Option<bus::Subscriber<TimingRecord>>,
    finished: [u64; Role::TASKS.len()],
    /// Set by [`Pace::start_epoch`]: this process joined a run already under way (a restart).
    pub restarted: bool,
}

impl<'a> Pace<'a> {
    pub fn new(ports: &Ports<'a>, cfg: &'a RunConfig) -> Result<Pace<'a>, bus::BusError> {
        let paced = topology::RELEASE.spec.to.contains(&ports.me);
        let (bound, timing) = if cfg.lockstep && paced {
            (
                Some(ports.subscriber(&topology::RELEASE)?),
                Some(ports.subscriber(&topology::TIMING)?),
            )
        } else {
            (None, None)
        };
        Ok(Pace {
            cfg,
            bus: ports.bus,
            bound,
            rows: 0,
            timing,
            finished: [0; Role::TASKS.len()],
            restarted: false,
        })
    }

    pub fn lockstep(&self) -> bool {
        self.cfg.lockstep
    }

    pub fn bus(&self) -> &'a Bus {
        self.bus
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
    pub fn start_epoch(&mut self) -> u64 {
        if !self.lockstep() {
            let k = self.cfg.current_epoch();
            self.restarted = k > 0;
            return k;
        }
        if !all_ready(self.cfg) {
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

    /// Wait for the release of source cycle `k`, `lead_ns` before its epoch's (IVP publishes an epoch's
    /// vectors half a period ahead); its release time stamp, or None on a termination request. In
    /// lock-step a non-zero lead releases cycle `k` with cycle `k − 1`, and `idle` runs while waiting
    /// (a source re-offers its history to a restarted subscriber).
    pub fn release(&mut self, k: u64, lead_ns: i64, idle: impl Fn()) -> Option<i64> {
        if !self.lockstep() {
            let rel = self.cfg.release_ns(k) - lead_ns;
            return release_precisely(self.bus, rel, self.cfg.period_ns()).then_some(rel);
        }
        let ahead = (lead_ns > 0) as u64;
        loop {
            self.poll();
            if self.rows + ahead > k {
                return Some(now_ns());
            }
            if terminating(self.bus) {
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
    pub fn poll_finished(&mut self) {
        if let Some(sub) = &self.timing {
            while let Ok(Some(t)) = sub.recv() {
                if let Some(i) = Role::of_task(t.task).task_index() {
                    self.finished[i] = self.finished[i].max(t.epoch + 1);
                }
            }
        }
    }

    /// Lock-step: has `role` finished its cycle `k`?
    pub fn finished(&self, role: Role, k: u64) -> bool {
        self.lockstep() && role.task_index().is_some_and(|i| self.finished[i] > k)
    }

    /// Release of a data-driven cycle `k` (detection, plant): its release time without sleeping (the
    /// task blocks on its inputs' notifications, which cannot come before their producers' release), or in
    /// lock-step now. None on a termination request.
    pub fn follow(&self, k: u64) -> Option<i64> {
        if terminating(self.bus) {
            return None;
        }
        if self.lockstep() {
            return Some(now_ns());
        }
        Some(self.cfg.release_ns(k))
    }

    /// When a cycle released at `rel` stops waiting for its inputs: `tenths` of a period, or in lock-step
    /// the patience guard.
    pub fn input_deadline(&self, rel: i64, tenths: i64) -> i64 {
        if self.lockstep() {
            rel + LOCKSTEP_PATIENCE_NS
        } else {
            rel + self.cfg.period_ns() * tenths / 10
        }
    }

    /// The real-time deadline `t` (none in lock-step).
    pub fn deadline(&self, t: i64) -> i64 {
        if self.lockstep() {
            NO_DEADLINE_NS
        } else {
            t
        }
    }
}
