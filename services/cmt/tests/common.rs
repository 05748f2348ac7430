// Shared helpers for the cmt-core integration tests: a tiny closed-form ACM and IVP so the tests exercise
// the monitor alone.
#![allow(dead_code)]

use cmt_core::{DetectConfig, Detection, Monitor};
use cmt_math::{arr, exp_rot, quat, rot, v3, Rot, Vec3};
use ipc_types::*;

// the seeded benchmark workload defines the same closed-form IVP and table helpers
#[allow(unused_imports)]
pub use cmt_core::workload::{entry, limits_rcs, name, World};

pub struct ConstRate {
    pub r0: Rot,
    pub w: Vec3,
}

impl ConstRate {
    pub fn at(&self, k: u64) -> AcmCommand {
        let t = k as f64 * DETECT_PERIOD_S;
        AcmCommand {
            header: Header::new(k, k),
            state: AttitudeState {
                q: quat(&(self.r0 * exp_rot(&(self.w * t)))),
                w: arr(&self.w),
                a: [0.0; 3],
            },
            segment: 0,
            _pad: 0,
        }
    }
}

pub trait HoldAfter {
    fn with_rate_zero_after(self, k: u64, k_stop: u64) -> Self;
}

impl HoldAfter for AcmCommand {
    /// From `k_stop` on: hold the attitude reached, at rest, stamped with epoch `k`.
    fn with_rate_zero_after(mut self, k: u64, k_stop: u64) -> Self {
        if k >= k_stop {
            self.state.w = [0.0; 3];
        }
        self.header = Header::new(k, k);
        self
    }
}

pub struct Run {
    pub rows: Vec<ipc_types::DetectTelemetry>,
    pub events: Vec<Event>,
}

pub fn run(
    world: &World,
    entries: &[ConstraintEntry],
    limits: Limits,
    params: CmtParams,
    acm: &dyn Fn(u64) -> AcmCommand,
    cycles: u64,
) -> Run {
    let table = cmt_core::workload::table_of(world, entries);
    let a0 = acm(0);
    let mut m = Monitor::new(
        DetectConfig {
            table,
            limits,
            params,
        },
        a0.state,
    )
    .unwrap();
    let mut rows = Vec::new();
    let mut events = Vec::new();
    for k in 0..cycles {
        let a = acm(k);
        let v = world.vectors(k);
        let o = m.step(k, Some(&a), Some(&v), &[]);
        rows.push(o.telemetry);
        events.extend(o.events.iter().copied());
    }
    Run { rows, events }
}

/// Minimum separation of body vector `b` from celestial `c(t)` over the run, sampled between rows.
pub fn min_sep_between(run: &Run, c: &dyn Fn(f64) -> Vec3, b: &Vec3, sub: usize) -> f64 {
    let mut m = f64::INFINITY;
    for row in &run.rows {
        let s = &row.cmd.state;
        let (mut r, mut w) = (rot(&s.q), v3(&s.w));
        let a = v3(&s.a);
        let t0 = row.header.t;
        for j in 0..sub {
            let t = t0 + j as f64 * DETECT_PERIOD_S / sub as f64;
            let cb = cmt_math::to_body(&r, &c(t));
            m = m.min(cmt_math::angle_between(&cb, b));
            let (r2, w2) = cmt_math::propagate(&r, &w, &a, DETECT_PERIOD_S / sub as f64);
            r = r2;
            w = w2;
        }
    }
    m
}

/// A detection task of `entries` over `world`'s names (RCS limits, default parameters), starting at
/// `initial`.
pub fn detection(world: &World, entries: &[ConstraintEntry], initial: AttitudeState) -> Detection {
    let table = cmt_core::workload::table_of(world, entries);
    Detection::new(
        DetectConfig {
            table,
            limits: limits_rcs(),
            params: CmtParams::default(),
        },
        initial,
    )
    .unwrap()
}
