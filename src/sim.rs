//! `cmt sim`: the whole chain in one process, lock-step, deterministic (INTERFACES.md).
//!
//! Per cycle `k`, the timed ground commands and faults due, then the roles of [`crate::topology`] in
//! its cycle order ([`Role::CYCLE`]), each taking its inputs from, and publishing to, in-process links
//! in place of the testbed's topics: ACM and IVP publish epoch `k`; detection steps on them (with the
//! avoidance result due at `k`); avoidance computes any request released at `k` (its result is held
//! until its apply epoch); the controller and plant follow detection's command for `k`; the recorder
//! writes the row. Link faults act on the same links, at the same point, as in the testbed.

use crate::faults::{FaultSpec, Faultable, IvpFaults, LinkFaults};
use crate::inbox::{EpochInbox, Epoched};
use crate::record::{Column, Recorder, RunInfo};
use crate::scenario::{PlantSection, Scenario};
use crate::topology::{self, Edge, Role};
use cmt_acm::Acm;
use cmt_core::geom::Geo;
use cmt_core::table::Table;
use cmt_core::{DetectConfig, DetectInput, DetectOutput, Monitor};
use cmt_ivp::Ivp;
use cmt_math::v3;
use cmt_plant::{Plant, PlantConfig};
use ipc_types::{
    AcmCommand, AvoidRequest, AvoidResult, CmtCommand, Controller, Event, EventKind, GroundCommand,
    PlantState, Severity, VectorSet, DETECT_PERIOD_S, MAX_CONSTRAINTS,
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

/// A link of the chain in process: its publisher's faults, then its consumer's epoch inbox.
struct Link<T> {
    faults: LinkFaults<T>,
    inbox: EpochInbox<T>,
}

impl<T: Faultable + Epoched> Link<T> {
    fn new(e: &Edge<T>) -> Link<T> {
        Link {
            faults: LinkFaults::new(e.spec.link.unwrap_or(e.spec.topic)),
            inbox: EpochInbox::default(),
        }
    }

    /// Epoch `k`'s message through the link's faults (a sample for an epoch already run is of no use).
    fn send(&mut self, m: T, k: u64) {
        for x in self.faults.outgoing(m, k) {
            self.inbox.put_from(x, k);
        }
    }
}

/// The scenario's timed ground commands and faults, and the replies the scenario expects.
struct Timeline<'a> {
    sc: &'a Scenario,
    next_ground: usize,
    next_fault: usize,
    /// Commands sent and not yet answered: (seq, expected acceptance, text).
    pending_expect: Vec<(u64, Option<bool>, String)>,
    /// Replies that differed from the scenario's `expect`.
    unexpected: Vec<String>,
}

impl Timeline<'_> {
    /// The ground commands due at `k` (at most a cycle's worth; the rest wait for the next cycle).
    fn ground_due(&mut self, k: u64) -> heapless::Vec<GroundCommand, 8> {
        let t = k as f64 * DETECT_PERIOD_S;
        let ground = &self.sc.ground;
        let mut due = heapless::Vec::new();
        while self.next_ground < ground.len() && ground[self.next_ground].t_s <= t + 1e-9 {
            let g = &ground[self.next_ground];
            let mut cmd = g.cmd;
            cmd.seq = self.next_ground as u64 + 1;
            if due.push(cmd).is_err() {
                break;
            }
            self.pending_expect
                .push((cmd.seq, g.expect, g.text.clone()));
            self.next_ground += 1;
        }
        due
    }

    /// The faults due at `k`: armed on the chain where they act, each reported as an event.
    fn faults_due(&mut self, k: u64, chain: &mut Chain, rec: &mut Recorder) -> std::io::Result<()> {
        let t = k as f64 * DETECT_PERIOD_S;
        let faults = &self.sc.faults;
        while self.next_fault < faults.len() && faults[self.next_fault].t_s <= t + 1e-9 {
            let f = &faults[self.next_fault].spec;
            self.next_fault += 1;
            let armed = f.kind.needs_processes() || chain.arm(f, k);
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
        Ok(())
    }

    /// Compare detection's replies with what the scenario expects of them.
    fn check_replies(&mut self, k: u64, o: &DetectOutput) {
        let t = k as f64 * DETECT_PERIOD_S;
        for r in &o.replies {
            let Some(pos) = self.pending_expect.iter().position(|p| p.0 == r.seq) else {
                continue;
            };
            let (_, expect, text) = self.pending_expect.remove(pos);
            let accepted = r.accepted == 1;
            if expect.is_some_and(|e| e != accepted) {
                self.unexpected.push(format!(
                    "t={t}: `{text}` was {} ({}), expected {}",
                    if accepted { "accepted" } else { "rejected" },
                    r.reason.as_str(),
                    if accepted { "reject" } else { "accept" }
                ));
            }
        }
    }
}

/// The chain of one run: the services, and the links between them (the topology's edges, in
/// process). Each role's step takes its inputs from its links and publishes to them.
struct Chain {
    sv: Services,
    acm: Link<AcmCommand>,
    ivp: Link<VectorSet>,
    ivp_faults: IvpFaults,
    cmd: Link<CmtCommand>,
    req: LinkFaults<AvoidRequest>,
    res: LinkFaults<AvoidResult>,
    /// Avoidance results by the epoch they apply at.
    results: EpochInbox<AvoidResult>,
    avoid_seq: u64,
    /// The controller the plant follows: the one the last command named.
    controller: Controller,
}

/// What the roles of one cycle hand on within it.
#[derive(Default)]
struct Cycle {
    /// IVP's vectors of the epoch, as detection received them.
    vectors: Option<VectorSet>,
    detected: Option<DetectOutput>,
    /// Avoidance requests released this cycle, as they left the link.
    requests: Vec<AvoidRequest>,
    plant: Option<PlantState>,
}

impl Chain {
    fn new(sv: Services) -> Chain {
        let controller =
            Controller::try_from(sv.monitor.detect.limits.active).unwrap_or(Controller::Rcs);
        let link = |e: &topology::EdgeSpec| e.link.unwrap_or(e.topic);
        Chain {
            sv,
            acm: Link::new(&topology::ACM),
            ivp: Link::new(&topology::VECTORS),
            ivp_faults: IvpFaults::default(),
            cmd: Link::new(&topology::COMMAND),
            req: LinkFaults::new(link(&topology::AVOID_REQUEST.spec)),
            res: LinkFaults::new(link(&topology::AVOID_RESULT.spec)),
            results: EpochInbox::default(),
            avoid_seq: 0,
            controller,
        }
    }

    /// Arm a fault on the links (or IVP) it concerns; whether any.
    fn arm(&mut self, f: &FaultSpec, k: u64) -> bool {
        self.acm.faults.arm(f)
            | self.ivp.faults.arm(f)
            | self.cmd.faults.arm(f)
            | self.req.arm(f)
            | self.res.arm(f)
            || self.ivp_faults.arm(f, k, &self.sv.ivp.vector_set(k, 0))
    }

    fn acm(&mut self, k: u64) {
        let m = self.sv.acm.step(k);
        self.acm.send(m, k);
    }

    fn ivp(&mut self, k: u64) {
        let v = self.ivp_faults.apply(self.sv.ivp.step(k), k);
        self.ivp.send(v, k);
    }

    fn detect(&mut self, k: u64, ground: &[GroundCommand], cy: &mut Cycle) {
        let acm = self.acm.inbox.take(k);
        cy.vectors = self.ivp.inbox.take(k);
        let avoid = self.results.take(k);
        let o = self.sv.monitor.detect.step(&DetectInput {
            epoch: k,
            acm: acm.as_ref(),
            vectors: cy.vectors.as_ref(),
            avoid: avoid.as_ref(),
            ground,
        });
        if let Some(req) = &o.request {
            cy.requests = self.req.outgoing(*req, k);
        }
        self.cmd.send(o.cmd, k);
        cy.detected = Some(o);
    }

    fn avoid(&mut self, k: u64, cy: &Cycle) {
        for r in &cy.requests {
            self.avoid_seq += 1;
            let res = cmt_core::avoid::avoid(r, self.avoid_seq);
            for x in self.res.outgoing(res, k) {
                self.results.put_at(x.apply_epoch, x);
            }
        }
    }

    /// The controller follows the command with the controller it names (the same rule as the
    /// testbed's plant process: nothing but the command crosses the link).
    fn plant(&mut self, k: u64, cy: &mut Cycle) {
        let cmd = self.cmd.inbox.take(k);
        let controller = &mut self.controller;
        cy.plant = self.sv.plant.as_mut().map(|p| match &cmd {
            Some(c) => {
                if let Ok(ctrl) = Controller::try_from(c.controller) {
                    *controller = ctrl;
                }
                p.step(c, *controller)
            }
            None => p.step_missing(k),
        });
    }

    /// The row of cycle `k` and its events (a cycle without detection's output is a gap row, as in
    /// the testbed).
    fn record(&self, k: u64, cy: &Cycle, rec: &mut Recorder) -> std::io::Result<()> {
        let Some(o) = &cy.detected else {
            return rec.gap_row(k, cy.plant.as_ref());
        };
        let vectors = cy.vectors.unwrap_or_else(|| self.sv.ivp.vector_set(k, 0));
        let g = geos(&self.sv.monitor.detect.table, &vectors);
        rec.row(&o.telemetry, cy.plant.as_ref(), &g)?;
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
        Ok(())
    }
}

/// Run a scenario in one process and write the run directory.
pub fn simulate(sc: &Scenario, out: &Path) -> Result<SimOutcome, SimError> {
    let mut chain = Chain::new(Services::build(sc)?);
    let mut rec = Recorder::create(out, run_info(sc))?;
    let copy = out.join("scenario.toml");
    std::fs::write(&copy, &sc.source).map_err(crate::record::io_at(&copy))?;
    let n = cycles(sc);
    let mut timeline = Timeline {
        sc,
        next_ground: 0,
        next_fault: 0,
        pending_expect: Vec::new(),
        unexpected: Vec::new(),
    };
    for k in 0..n {
        let due = timeline.ground_due(k);
        // the fault timeline: link and IVP faults act here exactly as in the testbed's publishers
        timeline.faults_due(k, &mut chain, &mut rec)?;
        let mut cy = Cycle::default();
        for role in Role::CYCLE {
            match role {
                Role::Acm => chain.acm(k),
                Role::Ivp => chain.ivp(k),
                Role::Detect => chain.detect(k, &due, &mut cy),
                Role::Avoid => chain.avoid(k, &cy),
                Role::Plant => chain.plant(k, &mut cy),
                Role::Recorder => chain.record(k, &cy, &mut rec)?,
            }
        }
        if let Some(o) = &cy.detected {
            timeline.check_replies(k, o);
        }
    }
    let unexpected = timeline.unexpected;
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
