//! `cmt sim`: the whole chain in one process, lock-step, deterministic (INTERFACES.md).
//!
//! Per cycle `k`, in the fixed order the testbed also keeps: timed ground commands due → ACM publishes
//! epoch `k` → IVP publishes epoch `k` → detection (with the avoidance result due at `k`) → avoidance
//! computes any request released at `k` (its result is held until its apply epoch) → the controller and
//! plant consume detection's command for epoch `k` → the recorder writes the row.

use crate::faults::LinkFaults;
use crate::record::{Column, Recorder, RunInfo};
use crate::scenario::{PlantSection, Scenario};
use cmt_acm::Acm;
use cmt_core::geom::Geo;
use cmt_core::table::Table;
use cmt_core::{DetectConfig, Monitor};
use cmt_ivp::Ivp;
use cmt_math::v3;
use cmt_plant::{Plant, PlantConfig};
use ipc_types::{
    Controller, Event, EventKind, GroundCommand, Severity, VectorSet, DETECT_PERIOD_S,
    MAX_CONSTRAINTS,
};
use std::path::Path;

/// Why a simulation could not run (bad input: exit 2; I/O: internal failure).
#[derive(Debug)]
pub enum SimError {
    Input(String),
    Io(std::io::Error),
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Input(s) => f.write_str(s),
            SimError::Io(e) => write!(f, "I/O error: {e}"),
        }
    }
}

impl From<std::io::Error> for SimError {
    fn from(e: std::io::Error) -> Self {
        SimError::Io(e)
    }
}

/// What a finished simulation reports.
#[derive(Debug, Clone)]
pub struct SimOutcome {
    pub properties_ok: bool,
    pub cycles: u64,
    /// Ground commands whose reply differed from the scenario's `expect`.
    pub unexpected_replies: Vec<String>,
}

/// The controller/plant configuration of a scenario.
pub fn plant_config(p: &PlantSection) -> PlantConfig {
    let mut c = PlantConfig::default();
    if let Some(x) = p.inertia_kg_m2 {
        c.inertia = x;
    }
    if let Some(x) = p.bandwidth_rad_s {
        c.bandwidth = x;
    }
    if let Some(x) = p.damping {
        c.damping = x;
    }
    if let Some(x) = p.torque_limit_rwa_nm {
        c.torque_limit_rwa = x;
    }
    if let Some(x) = p.torque_limit_rcs_nm {
        c.torque_limit_rcs = x;
    }
    c
}

/// The services of one run, built from a scenario (shared by `sim` and the testbed processes).
pub struct Services {
    pub acm: Acm,
    pub ivp: Ivp,
    pub monitor: Monitor,
    pub plant: Option<Plant>,
}

impl Services {
    pub fn build(sc: &Scenario) -> Result<Services, SimError> {
        let acm = Acm::new(sc.acm_initial, sc.segments.clone())
            .map_err(|e| SimError::Input(format!("{}: acm: {e}", sc.name)))?;
        let ivp = Ivp::new(sc.inertial.clone(), sc.body.clone())
            .map_err(|e| SimError::Input(format!("{}: vectors: {e}", sc.name)))?;
        let a0 = acm.command_at(0.0);
        let monitor = Monitor::new(
            DetectConfig {
                table: sc.table(),
                limits: sc.limits,
                params: sc.params,
            },
            a0,
        )
        .map_err(|e| SimError::Input(format!("{}: limits: {e}", sc.name)))?;
        let plant = match &sc.plant {
            Some(p) if p.enabled => Some(
                Plant::new(plant_config(p), a0.q, a0.w)
                    .map_err(|e| SimError::Input(format!("{}: plant: {e}", sc.name)))?,
            ),
            _ => None,
        };
        Ok(Services {
            acm,
            ivp,
            monitor,
            plant,
        })
    }
}

/// Number of detection cycles of a scenario: one row per 125 ms, `t = 0 … duration − 0.125`.
pub fn cycles(sc: &Scenario) -> u64 {
    (sc.duration_s / DETECT_PERIOD_S).round().max(1.0) as u64
}

/// Telemetry columns: the constraints at start, then any a timed ground command adds.
pub fn columns(sc: &Scenario) -> Vec<Column> {
    let mut cols: Vec<Column> = sc
        .constraints
        .iter()
        .map(|e| Column {
            name: e.name.as_str().to_string(),
            half_angle: e.half_angle,
            max_time: e.max_time,
            ctype: ipc_types::ConstraintType::try_from(e.ctype)
                .unwrap_or(ipc_types::ConstraintType::Avoid),
        })
        .collect();
    for g in &sc.ground {
        if g.cmd.op == ipc_types::GroundOp::AddConstraint.code()
            && !cols.iter().any(|c| c.name == g.cmd.entry.name.as_str())
        {
            cols.push(Column {
                name: g.cmd.entry.name.as_str().to_string(),
                half_angle: g.cmd.entry.half_angle,
                max_time: g.cmd.entry.max_time,
                ctype: ipc_types::ConstraintType::try_from(g.cmd.entry.ctype)
                    .unwrap_or(ipc_types::ConstraintType::Avoid),
            });
        }
    }
    cols
}

/// Resolve each table entry's geometry at an epoch (for the recorder's sub-sampling).
pub fn geos(table: &Table, v: &VectorSet) -> [Option<Geo>; MAX_CONSTRAINTS] {
    let mut out = [None; MAX_CONSTRAINTS];
    for (i, s) in table.slots().iter().enumerate() {
        if let (Some(c), Some(b)) = (
            v.find_inertial(s.c.celestial.as_str()),
            v.find_body(s.c.body.as_str()),
        ) {
            out[i] = Some(Geo {
                c: v3(&c.dir),
                nu: v3(&c.nu),
                b: v3(&b.dir),
                half_angle: s.c.half_angle,
            });
        }
    }
    out
}

pub fn run_info(sc: &Scenario) -> RunInfo {
    RunInfo {
        scenario: sc.name.clone(),
        duration_s: sc.duration_s,
        columns: columns(sc),
        plant: sc.plant.as_ref().is_some_and(|p| p.enabled),
        limits: sc.limits,
        rejoin_bound_s: 1200.0,
    }
}

/// The links of the chain, each with its publisher's faults.
struct SimLinks {
    acm: LinkFaults<ipc_types::AcmCommand>,
    ivp: LinkFaults<VectorSet>,
    cmd: LinkFaults<ipc_types::CmtCommand>,
    req: LinkFaults<ipc_types::AvoidRequest>,
    res: LinkFaults<ipc_types::AvoidResult>,
}

impl Default for SimLinks {
    fn default() -> Self {
        SimLinks {
            acm: LinkFaults::new("acm"),
            ivp: LinkFaults::new("ivp"),
            cmd: LinkFaults::new("command"),
            req: LinkFaults::new("avoid_request"),
            res: LinkFaults::new("avoid_result"),
        }
    }
}

/// Run a scenario in one process and write the run directory.
pub fn simulate(sc: &Scenario, out: &Path) -> Result<SimOutcome, SimError> {
    let mut sv = Services::build(sc)?;
    let mut rec = Recorder::create(out, run_info(sc))?;
    let copy = out.join("scenario.toml");
    std::fs::write(&copy, &sc.source).map_err(crate::record::io_at(&copy))?;
    let n = cycles(sc);
    let mut next_ground = 0usize;
    let mut unexpected = Vec::new();
    let mut pending_expect: Vec<(u64, Option<bool>, String)> = Vec::new();
    let mut next_fault = 0usize;
    let mut fl = SimLinks::default();
    let mut ivp_faults = crate::faults::IvpFaults::default();
    let mut acm_in = std::collections::BTreeMap::new();
    let mut ivp_in = std::collections::BTreeMap::new();
    let mut cmd_in = std::collections::BTreeMap::new();
    let mut ctrl_in_force =
        Controller::try_from(sv.monitor.detect.limits.active).unwrap_or(Controller::Rcs);
    let mut results: Vec<ipc_types::AvoidResult> = Vec::new();
    let mut avoid_seq = 0u64;
    for k in 0..n {
        let t = k as f64 * DETECT_PERIOD_S;
        let mut due: heapless::Vec<GroundCommand, 8> = heapless::Vec::new();
        while next_ground < sc.ground.len() && sc.ground[next_ground].t_s <= t + 1e-9 {
            let g = &sc.ground[next_ground];
            let mut cmd = g.cmd;
            cmd.seq = next_ground as u64 + 1;
            if due.push(cmd).is_err() {
                break;
            }
            pending_expect.push((cmd.seq, g.expect, g.text.clone()));
            next_ground += 1;
        }
        // the fault timeline: link and IVP faults act here exactly as in the testbed's publishers
        while next_fault < sc.faults.len() && sc.faults[next_fault].t_s <= t + 1e-9 {
            let f = &sc.faults[next_fault].spec;
            next_fault += 1;
            let armed = f.kind.needs_processes()
                || fl.acm.arm(f) | fl.ivp.arm(f) | fl.cmd.arm(f) | fl.req.arm(f) | fl.res.arm(f)
                || ivp_faults.arm(f, k, &sv.ivp.vector_set(k, 0));
            let text = if f.kind.needs_processes() {
                format!(
                    "fault {} not applicable in cmt sim (needs processes)",
                    f.describe()
                )
            } else if armed {
                format!("fault injected: {}", f.describe())
            } else {
                format!("fault {} concerns nothing in cmt sim", f.describe())
            };
            rec.event(&Event::new(k, Severity::WarningHi, EventKind::Fault, &text))?;
        }
        for m in fl.acm.outgoing(sv.acm.step(k), k) {
            if m.header.epoch >= k {
                acm_in.insert(m.header.epoch, m);
            }
        }
        let v = ivp_faults.apply(sv.ivp.step(k), k);
        for m in fl.ivp.outgoing(v, k) {
            if m.header.epoch >= k {
                ivp_in.insert(m.header.epoch, m);
            }
        }
        let acm = acm_in.remove(&k);
        let vectors_in = ivp_in.remove(&k);
        let due_result = results
            .iter()
            .rposition(|r| r.apply_epoch == k)
            .map(|i| results[i]);
        results.retain(|r| r.apply_epoch > k);
        let o = sv.monitor.detect.step(&cmt_core::DetectInput {
            epoch: k,
            acm: acm.as_ref(),
            vectors: vectors_in.as_ref(),
            avoid: due_result.as_ref(),
            ground: &due,
        });
        if let Some(req) = &o.request {
            for r in fl.req.outgoing(*req, k) {
                avoid_seq += 1;
                let res = cmt_core::avoid::avoid(&r, avoid_seq);
                results.extend(fl.res.outgoing(res, k));
            }
        }
        let vectors = vectors_in.unwrap_or_else(|| sv.ivp.vector_set(k, 0));
        for r in &o.replies {
            if let Some(pos) = pending_expect.iter().position(|p| p.0 == r.seq) {
                let (_, expect, text) = pending_expect.remove(pos);
                if let Some(e) = expect {
                    if e != (r.accepted == 1) {
                        unexpected.push(format!(
                            "t={t}: `{text}` was {} ({}), expected {}",
                            if r.accepted == 1 {
                                "accepted"
                            } else {
                                "rejected"
                            },
                            r.reason.as_str(),
                            if e { "accept" } else { "reject" }
                        ));
                    }
                }
            }
        }
        for c in fl.cmd.outgoing(o.cmd, k) {
            if c.header.epoch >= k {
                cmd_in.insert(c.header.epoch, c);
            }
        }
        let cmd = cmd_in.remove(&k);
        // the controller follows the command with the controller it names (the same rule as the
        // testbed's plant process: nothing but the command crosses the link)
        let plant_state = sv.plant.as_mut().map(|p| match &cmd {
            Some(c) => {
                if let Ok(ctrl) = Controller::try_from(c.controller) {
                    ctrl_in_force = ctrl;
                }
                p.step(c, ctrl_in_force)
            }
            None => p.step_missing(k),
        });
        let g = geos(&sv.monitor.detect.table, &vectors);
        rec.row(&o.telemetry, plant_state.as_ref(), &g)?;
        for e in &o.events {
            rec.event(e)?;
        }
        if o.events_dropped > 0 {
            rec.events_dropped(o.events_dropped);
            rec.event(&Event::new(
                k,
                Severity::WarningLo,
                EventKind::Info,
                &format!("{} events of this cycle were dropped", o.events_dropped),
            ))?;
        }
    }
    for u in &unexpected {
        rec.event(&Event::new(
            n.saturating_sub(1),
            Severity::WarningHi,
            EventKind::Info,
            &format!("unexpected ground reply: {u}"),
        ))?;
    }
    rec.summary_extra("transport", serde_json::json!("sim"));
    rec.summary_extra(
        "unexpected_ground_replies",
        serde_json::json!(unexpected.clone()),
    );
    let ok = rec.finish(out)?;
    Ok(SimOutcome {
        properties_ok: ok,
        cycles: n,
        unexpected_replies: unexpected,
    })
}
