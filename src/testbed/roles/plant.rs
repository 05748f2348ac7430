//! The controller and plant: follows each of detection's commands ([`cmt_plant::Plant::step`]), or
//! extrapolates the last one when a command is missing; a restarted plant resumes from the
//! supervisor's copy of its last state.

use crate::bus::{BusError, Publisher};
use crate::testbed::clock::{now_ns, Pace};
use crate::testbed::ports::{Input, WakeSource};
use crate::testbed::runner::{Ctx, Cycle, Report, Runner, Task};
use crate::topology::{self, Role};
use cmt_plant::Plant;
use ipc_types::{CmtCommand, Controller, Event, EventKind, PlantState, Severity};
use std::rc::Rc;

struct PlantTask {
    plant: Plant,
    /// The controller in force: the one the last command named.
    controller: Controller,
    commands: Input<CmtCommand>,
    out: Publisher<PlantState>,
    events: Publisher<Event>,
}

impl Task for PlantTask {
    const ROLE: Role = Role::Plant;
    /// A dry run of the cycle's path (receive, a step of a copy, the publisher) two spin windows
    /// before the release, so the command finds caches and TLB warm (about 90 µs otherwise).
    const WARM_WINDOWS: i64 = 2;
    type Output = PlantState;

    fn wake_sources(&self) -> Vec<Rc<dyn WakeSource>> {
        vec![self.commands.wake_source()]
    }

    fn receive(&mut self, k: u64, clear: bool, pace: &Pace) -> Result<bool, BusError> {
        self.commands.drain(k, clear)?;
        Ok(self.commands.complete(k, |r, e| pace.finished(r, e)))
    }

    fn warm(&mut self, k: u64) {
        std::hint::black_box(self.plant.clone().step_missing(k));
        self.out.connect();
        self.out.prepare();
    }

    fn reoffer(&self) {
        self.out.update_connections();
    }

    fn process(&mut self, cyc: &Cycle, _pace: &mut Pace) -> Result<PlantState, BusError> {
        Ok(match self.commands.take(cyc.k) {
            Some(c) => {
                // a command naming no known controller keeps the last
                if let Ok(ctrl) = Controller::try_from(c.controller) {
                    self.controller = ctrl;
                }
                self.plant.step(&c, self.controller)
            }
            None => self.plant.step_missing(cyc.k),
        })
    }

    fn publish(&mut self, _cyc: &Cycle, st: PlantState) -> Result<Report, BusError> {
        let out_t = now_ns();
        self.out.send(st)?;
        Ok(Report {
            out_t: Some(out_t),
            input_late: false,
            dropped: self.commands.lost(),
        })
    }

    /// Events are rare (a restart): a restarted recorder is handed their history now, off the
    /// command's path.
    fn after_record(&self) -> Result<(), BusError> {
        self.events.connect();
        Ok(())
    }
}

/// A restarted plant continues from its last published state; the epoch to run from, and the event
/// that says so.
fn resume(task: &mut PlantTask, ctx: &Ctx, rt: &Runner, k0: u64) -> Result<u64, BusError> {
    let mut k = k0;
    let last = ctx.ports.latest(&topology::PLANT_STORE)?;
    let text = match last.map(|s| (s, Plant::resume(*task.plant.config(), &s, task.controller))) {
        Some((s, Ok(p))) => {
            task.plant = p;
            if rt.lockstep() {
                // re-run every cycle after that state (their commands are in the topic's history)
                k = s.header.epoch;
            }
            format!(
                "plant restarted: resumed from its state of epoch {}",
                s.header.epoch
            )
        }
        Some((_, Err(e))) => {
            format!("plant restarted: its last state refused ({e:?}); starting from the scenario's")
        }
        None => "plant restarted without a stored state: starting from the scenario's".to_string(),
    };
    task.events
        .send(Event::new(k, Severity::WarningHi, EventKind::Fault, &text))?;
    Ok(k)
}

pub fn run(ctx: &Ctx) -> Result<(), BusError> {
    let commands = ctx.ports.input(&topology::COMMAND, Role::Detect)?;
    let out = ctx.ports.publisher(&topology::PLANT)?;
    let mut rt = Runner::new(ctx)?;
    let Some(plant) = super::services(ctx)?.plant else {
        // no plant in this scenario: nothing to do but stay alive until the end
        rt.idle(Role::Plant);
        return Ok(());
    };
    let first = rt.start_epoch();
    let mut task = PlantTask {
        plant,
        controller: Controller::try_from(ctx.sc.limits.active).unwrap_or(Controller::Rcs),
        commands,
        out,
        // kept for the process's lifetime: a dropped publisher takes its unread samples with it
        events: ctx.ports.publisher(&topology::EVENTS)?,
    };
    let first = if rt.restarted() {
        resume(&mut task, ctx, &rt, first)?
    } else {
        first
    };
    rt.run(&mut task, first)
}
