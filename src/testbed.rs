//! `cmt run`: the multi-process testbed (SPEC §7). The same service step functions as `cmt sim`, each in
//! its own process, exchanging `ipc-types` messages over iceoryx2 ([`crate::bus`]). The process graph —
//! roles, their release rules and deadlines, the topics between them — is [`crate::topology`];
//! docs/TESTBED.md describes how a run goes.
//!
//! - [`supervisor`]: `cmt run` itself; [`children`]: its service processes; [`stop`]: how a run is
//!   stopped early.
//! - [`runner`]: one service process, the same for every role; [`roles`]: each role's adapter around
//!   its service crate's step function; [`ports`]: the topics a process opens; [`clock`]: pacing (the
//!   real-time and the lock-step clock); [`realtime`]: scheduling, memory locking, CPU affinity.
//! - [`clients`]: `cmt ground` and `cmt fault` on a live run.

mod children;
mod clients;
pub mod clock;
pub mod ports;
mod realtime;
mod roles;
pub mod runner;
mod stop;
mod supervisor;

pub use clients::{cpu_load, fault, ground};
pub use clock::now_ns;
pub use runner::service_main;
pub use stop::{signal_number, StopNote};
pub use supervisor::{supervise, RunOpts, RunVerdict};

use ipc_types::DETECT_PERIOD_S;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// `--speed` bounds: from a cycle every 12.5 s to one every 125 µs (a smaller speed had made the
/// release arithmetic produce NaN rows).
pub const SPEED_RANGE: (f64, f64) = (0.01, 1000.0);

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
    /// Lock-step clock (`--lockstep`): releases follow the data flow, no deadlines (see
    /// [`clock::Pace`]).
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
