// Shared helpers for the cmt-core integration tests: a tiny closed-form ACM and IVP so the tests exercise
// the monitor alone.
#![allow(dead_code)]

use cmt_core::table::{NameLists, Table};
use cmt_core::{DetectConfig, Monitor};
use cmt_math::{arr, exp_rot, quat, rot, v3, Rot, Vec3};
use ipc_types::*;

pub fn name(s: &str) -> Name {
    Name::new(s).unwrap()
}

pub fn limits_rcs() -> Limits {
    let d = std::f64::consts::PI / 180.0;
    Limits {
        rwa: Ellipsoids {
            rate: [0.20 * d, 0.20 * d, 0.25 * d],
            accel: [0.0015 * d, 0.0015 * d, 0.0035 * d],
        },
        rcs: Ellipsoids {
            rate: [0.75 * d, 0.75 * d, 1.0 * d],
            accel: [0.02 * d, 0.02 * d, 0.04 * d],
        },
        active: Controller::Rcs.code(),
        _pad: 0,
    }
}

pub struct World {
    pub inertial: Vec<(String, Vec3, Vec3)>,
    pub body: Vec<(String, Vec3)>,
}

impl World {
    pub fn vectors(&self, k: u64) -> VectorSet {
        let t = k as f64 * DETECT_PERIOD_S;
        let mut v = VectorSet {
            header: Header::new(k, k),
            ..Default::default()
        };
        for (i, (n, c, nu)) in self.inertial.iter().enumerate() {
            v.inertial[i] = InertialVector {
                name: name(n),
                dir: arr(&cmt_math::rotate_by_rate(c, nu, t).normalize()),
                nu: arr(nu),
            };
        }
        v.n_inertial = self.inertial.len() as u32;
        for (i, (n, b)) in self.body.iter().enumerate() {
            v.body[i] = BodyVector {
                name: name(n),
                dir: arr(&b.normalize()),
            };
        }
        v.n_body = self.body.len() as u32;
        v
    }

    pub fn names(&self) -> (Vec<String>, Vec<String>) {
        (
            self.inertial.iter().map(|x| x.0.clone()).collect(),
            self.body.iter().map(|x| x.0.clone()).collect(),
        )
    }
}

pub fn entry(n: &str, c: &str, b: &str, half_deg: f64, t: f64, r: f64) -> ConstraintEntry {
    ConstraintEntry {
        name: name(n),
        celestial: name(c),
        body: name(b),
        half_angle: half_deg.to_radians(),
        max_time: t,
        decay_rate: r,
        ctype: ConstraintType::Avoid.code(),
        drop_keep: DropKeep::Keep.code(),
        sun: 0,
        _pad: 0,
    }
}

/// ACM rotating at a constant body rate from r0 (rate steps at t = 0).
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
    let (i, b) = world.names();
    let nl = NameLists {
        inertial: &i,
        body: &b,
    };
    let mut table = Table::new();
    for e in entries {
        table.add(e, &nl).unwrap();
    }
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
