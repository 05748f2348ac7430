//! Detection, every 125 ms ([`cmt_core::Detection::step`]): ACM's and IVP's samples of the epoch,
//! the avoidance result due, the ground commands due → the command to the controller, telemetry,
//! events, replies, the avoidance request every 16th cycle while engaged, and a checkpoint (a
//! restarted detection resumes from the supervisor's copy of the last one).

use crate::bus::{BusError, Publisher, Subscriber};
use crate::faults::FaultSpec;
use crate::testbed::clock::{now_ns, Pace, LOCKSTEP_PATIENCE_NS};
use crate::testbed::ports::{Input, LinkPublisher, WakeSource};
use crate::testbed::runner::{Ctx, Cycle, Report, Runner, Task};
use crate::topology::{self, Role};
use cmt_core::{DetectInput, DetectOutput, Detection};
use ipc_types::*;
use std::rc::Rc;
use std::time::Duration;

struct DetectTask {
    det: Detection,
    lockstep: bool,
    acm: Input<AcmCommand>,
    ivp: Input<VectorSet>,
    results: Subscriber<AvoidResult>,
    ground_in: Subscriber<GroundCommand>,
    cmd: LinkPublisher<CmtCommand>,
    req: LinkPublisher<AvoidRequest>,
    tel: Publisher<DetectTelemetry>,
    events: Publisher<Event>,
    replies: Publisher<GroundReply>,
    checkpoint: Publisher<DetectCheckpoint>,
    /// The last inputs a cycle had, for the warm-up's dry step.
    last_acm: Option<AcmCommand>,
    last_vec: Option<VectorSet>,
    /// Ground commands waiting for their exec epoch.
    ground: Vec<GroundCommand>,
    /// The newest avoidance result, until its apply epoch.
    result: Option<AvoidResult>,
    /// Whether the last avoidance request went out (a dropped one has no result to wait for).
    request_out: Option<bool>,
}

/// A cycle's step, and whether an input was missing (substituted).
struct Stepped {
    o: DetectOutput,
    input_late: bool,
}

fn input<'a>(
    epoch: u64,
    acm: Option<&'a AcmCommand>,
    vectors: Option<&'a VectorSet>,
    avoid: Option<&'a AvoidResult>,
    ground: &'a [GroundCommand],
) -> DetectInput<'a> {
    DetectInput {
        epoch,
        acm,
        vectors,
        avoid,
        ground,
    }
}

impl DetectTask {
    fn take_results(&mut self) -> Result<(), BusError> {
        while let Some(r) = self.results.recv()? {
            self.result = Some(r);
        }
        Ok(())
    }

    /// Lock-step: the result due at `k` is waited for (in real time it is there or it missed), until
    /// avoidance's timing record of the request's epoch says the result went out or never will.
    fn wait_result(&mut self, k: u64, pace: &mut Pace) -> Result<(), BusError> {
        let until = now_ns() + LOCKSTEP_PATIENCE_NS;
        loop {
            pace.poll_finished();
            let avoid_done = pace.finished(Role::Avoid, k.saturating_sub(AVOID_PERIOD_CYCLES));
            self.take_results()?;
            if self.result.is_some_and(|r| r.apply_epoch >= k) || avoid_done || now_ns() >= until {
                return Ok(());
            }
            self.req.update_connections();
            self.results.wait_notified(Duration::from_millis(20));
            self.results.clear_wakeups();
        }
    }

    /// The ground commands due at `k` (they come ahead of their exec epoch).
    fn ground_due(&mut self, k: u64) -> Result<Vec<GroundCommand>, BusError> {
        while let Some(g) = self.ground_in.recv()? {
            self.ground.push(g);
        }
        let due = self.ground.iter().filter(|g| g.exec_epoch <= k).copied();
        let due = due.collect();
        self.ground.retain(|g| g.exec_epoch > k);
        Ok(due)
    }
}

impl Task for DetectTask {
    const ROLE: Role = Role::Detect;
    const BUSY_POLL: bool = true;
    type Output = Stepped;

    fn wake_sources(&self) -> Vec<Rc<dyn WakeSource>> {
        vec![self.acm.wake_source(), self.ivp.wake_source()]
    }

    fn receive(&mut self, k: u64, clear: bool, pace: &Pace) -> Result<bool, BusError> {
        self.acm.drain(k, clear)?;
        self.ivp.drain(k, clear)?;
        let finished = |r, e| pace.finished(r, e);
        Ok(self.acm.complete(k, finished) && self.ivp.complete(k, finished))
    }

    /// A dry step of a copy of the state on the last inputs (the output is thrown away), so that the
    /// cycle proper finds the code, the state and the allocator warm instead of evicted by 125 ms of
    /// other work; the publishers loan and touch their next samples the same way
    /// ([`crate::bus::Publisher::prepare`]). It runs inside the busy-poll window, before the release,
    /// where the CPU would only spin.
    fn warm(&mut self, k: u64) {
        let vec = self.ivp.get(k).or(self.last_vec.as_ref());
        let dry = input(k, self.last_acm.as_ref(), vec, None, &[]);
        std::hint::black_box(self.det.clone().step(&dry));
        self.cmd.prepare();
        self.tel.prepare();
        self.checkpoint.prepare();
    }

    fn reoffer(&self) {
        // a restarted plant, avoidance or recorder is handed what it missed
        self.cmd.update_connections();
        self.req.update_connections();
        self.tel.update_connections();
    }

    fn process(&mut self, cyc: &Cycle, pace: &mut Pace) -> Result<Stepped, BusError> {
        let k = cyc.k;
        self.take_results()?;
        if self.lockstep && self.det.pending_result() == Some(k) && self.request_out != Some(false)
        {
            self.wait_result(k, pace)?;
        }
        let due = self.ground_due(k)?;
        let acm = self.acm.take(k);
        let vec = self.ivp.take(k);
        self.last_acm = acm.or(self.last_acm);
        self.last_vec = vec.or(self.last_vec);
        let avoid = self.result.filter(|r| r.apply_epoch == k);
        if self.result.is_some_and(|r| r.apply_epoch <= k) {
            self.result = None;
        }
        let o = self
            .det
            .step(&input(k, acm.as_ref(), vec.as_ref(), avoid.as_ref(), &due));
        Ok(Stepped {
            o,
            input_late: acm.is_none() || vec.is_none(),
        })
    }

    fn arm(&mut self, f: &FaultSpec, _k: u64, _out: &Stepped) {
        self.cmd.arm(f);
        self.req.arm(f);
    }

    fn publish(&mut self, cyc: &Cycle, s: Stepped) -> Result<Report, BusError> {
        let (k, o) = (cyc.k, &s.o);
        let sent = self.cmd.send(o.cmd, k)?;
        if let Some(req) = &o.request {
            self.request_out = Some(self.req.send(*req, k)?.count > 0);
        }
        // in real time the recorder (a background consumer, woken only by telemetry) is woken after the
        // cycle: waking it on the other CPU costs about 20 µs of this cycle (measured), not its data
        if self.lockstep {
            self.tel.send(o.telemetry)?;
        } else {
            self.tel.send_quiet(o.telemetry)?;
        }
        // events are rare: a restarted recorder is handed their history now, not at the next event
        self.events.connect();
        for e in &o.events {
            self.events.send(*e)?;
        }
        for r in &o.replies {
            self.replies.send(*r)?;
        }
        self.checkpoint.send(self.det.checkpoint())?;
        Ok(Report {
            out_t: Some(sent.at),
            input_late: s.input_late,
            dropped: self.acm.lost() + self.ivp.lost(),
        })
    }

    fn skipped(&mut self, k: u64, now_k: u64, late_ns: i64) -> Result<(), BusError> {
        self.events.send(Event::new(
            k,
            Severity::WarningHi,
            EventKind::DeadlineMiss,
            &format!(
                "detection woke {} us late: cycles {k}..{now_k} skipped",
                late_ns / 1000
            ),
        ))
    }

    fn after_record(&self) -> Result<(), BusError> {
        if self.lockstep {
            Ok(())
        } else {
            self.tel.notify()
        }
    }
}

/// The event of a detection that started mid-run (a restart), if it is one.
fn restart_event(k: u64, resumed: Option<&DetectCheckpoint>) -> Option<Event> {
    let text = match resumed {
        Some(cp) => format!(
            "detection restarted: resumed from its checkpoint of epoch {} ({} cycles lost)",
            cp.header.epoch,
            k.saturating_sub(cp.header.epoch + 1)
        ),
        None if k > 0 => {
            "detection started mid-run without a checkpoint: state reset to the scenario's".into()
        }
        None => return None,
    };
    Some(Event::new(k, Severity::WarningHi, EventKind::Fault, &text))
}

pub fn run(ctx: &Ctx) -> Result<(), BusError> {
    let sv = super::services(ctx)?;
    let acm = ctx.ports.input(&topology::ACM, Role::Acm)?;
    let ivp = ctx.ports.input(&topology::VECTORS, Role::Ivp)?;
    let results = ctx.ports.subscriber(&topology::AVOID_RESULT)?;
    let ground_in = ctx.ports.subscriber(&topology::GROUND)?;
    let mut rt = Runner::new(ctx)?;
    let start = rt.start_epoch();
    let checkpoint = ctx.ports.publisher(&topology::CHECKPOINT)?;
    // a restarted detection resumes from the last checkpoint its predecessor published (the
    // supervisor keeps a copy)
    let resumed = if rt.restarted() {
        ctx.ports.latest(&topology::CHECKPOINT_STORE).ok().flatten()
    } else {
        None
    };
    let mut det = sv.monitor.detect;
    if let Some(cp) = &resumed {
        match Detection::restore(cp, sv.acm.command_at(0.0)) {
            Ok(d) => det = d,
            Err(e) => eprintln!(
                "detect: checkpoint of epoch {} refused ({e}); starting fresh",
                cp.header.epoch
            ),
        }
    }
    let mut task = DetectTask {
        det,
        lockstep: rt.lockstep(),
        acm,
        ivp,
        results,
        ground_in,
        cmd: ctx.ports.link(&topology::COMMAND)?,
        req: ctx.ports.link(&topology::AVOID_REQUEST)?,
        tel: ctx.ports.publisher(&topology::TELEMETRY)?,
        events: ctx.ports.publisher(&topology::EVENTS)?,
        replies: ctx.ports.publisher(&topology::GROUND_REPLY)?,
        checkpoint,
        last_acm: None,
        last_vec: None,
        ground: Vec::new(),
        result: None,
        request_out: None,
    };
    // lock-step: a resumed detection re-runs every cycle after its checkpoint (their inputs are still
    // in the topics' history), so nothing is lost
    let first = match &resumed {
        Some(cp) if rt.lockstep() => cp.header.epoch + 1,
        _ => start,
    };
    if let Some(e) = restart_event(first, resumed.as_ref()) {
        task.events.send(e)?;
    }
    rt.run(&mut task, first)
}
