//! The Constraint Monitor (SPEC §3–5): constraint table, detection (every 125 ms) and avoidance (every 2 s).
//!
//! Both tasks are pure step functions over `ipc-types` messages: [`detect::Detection::step`] and
//! [`avoid::avoid`]. [`Monitor`] runs them lock-step in one process (the `cmt sim` transport); the
//! multi-process testbed runs the same two functions in two processes over iceoryx2.

pub mod avoid;
pub mod detect;
pub mod escape;
pub mod geom;
pub mod route;
pub mod table;
pub mod workload;

pub use detect::{DetectConfig, DetectInput, DetectOutput, Detection};

use ipc_types::{AcmCommand, AttitudeState, AvoidResult, GroundCommand, VectorSet};

/// Detection and avoidance in lock-step: each avoidance request is computed at once and its result handed
/// to detection at its apply epoch, exactly as the background task's result arrives in the testbed.
#[derive(Debug, Clone)]
pub struct Monitor {
    pub detect: Detection,
    pending: Option<AvoidResult>,
    seq: u64,
}

impl Monitor {
    pub fn new(cfg: DetectConfig, initial: AttitudeState) -> Result<Monitor, table::TableError> {
        Ok(Monitor {
            detect: Detection::new(cfg, initial)?,
            pending: None,
            seq: 0,
        })
    }

    /// One 125 ms cycle.
    pub fn step(
        &mut self,
        epoch: u64,
        acm: Option<&AcmCommand>,
        vectors: Option<&VectorSet>,
        ground: &[GroundCommand],
    ) -> DetectOutput {
        let due = match &self.pending {
            Some(r) if r.apply_epoch <= epoch => self.pending.take(),
            _ => None,
        };
        let out = self.detect.step(&DetectInput {
            epoch,
            acm,
            vectors,
            avoid: due.as_ref(),
            ground,
        });
        if let Some(req) = &out.request {
            self.seq += 1;
            self.pending = Some(avoid::avoid(req, self.seq));
        }
        out
    }
}
