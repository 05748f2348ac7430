//! Avoidance, the background task: a result per request ([`cmt_core::avoid::avoid`]); a result
//! finished after its apply time is discarded here, and detection flies its fallback.

use crate::bus::{BusError, Publisher, Subscriber};
use crate::faults::FaultSpec;
use crate::testbed::clock::Pace;
use crate::testbed::ports::{LinkPublisher, WakeSource};
use crate::testbed::runner::{Ctx, Cycle, Report, Runner, Task};
use crate::topology::{self, Role};
use ipc_types::{AvoidRequest, AvoidResult, Event, EventKind, Severity};
use std::rc::Rc;

struct AvoidTask {
    requests: Rc<Subscriber<AvoidRequest>>,
    /// The newest request.
    req: Option<AvoidRequest>,
    results: LinkPublisher<AvoidResult>,
    events: Publisher<Event>,
    seq: u64,
}

impl Task for AvoidTask {
    const ROLE: Role = Role::Avoid;
    type Output = AvoidResult;

    fn wake_sources(&self) -> Vec<Rc<dyn WakeSource>> {
        vec![self.requests.clone()]
    }

    fn reoffer(&self) {
        // a restarted detection is handed the last result (it may still be due)
        self.results.update_connections();
        self.events.connect();
    }

    fn request(&mut self) -> Result<Option<(u64, u64)>, BusError> {
        self.requests.clear_wakeups();
        // only the newest request matters
        let mut newest = None;
        while let Some(r) = self.requests.recv()? {
            newest = Some(r);
        }
        if newest.is_some() {
            self.req = newest;
        }
        Ok(newest.map(|r| (r.header.epoch, r.apply_epoch)))
    }

    fn process(&mut self, _cyc: &Cycle, _pace: &mut Pace) -> Result<AvoidResult, BusError> {
        let req = self
            .req
            .ok_or(BusError("avoid: a cycle without a request".into()))?;
        self.seq += 1;
        Ok(cmt_core::avoid::avoid(&req, self.seq))
    }

    fn arm(&mut self, f: &FaultSpec, _k: u64, _out: &AvoidResult) {
        self.results.arm(f);
    }

    /// (Its timing record's output time is when the result was judged, before sending.)
    fn publish(&mut self, cyc: &Cycle, r: AvoidResult) -> Result<Report, BusError> {
        self.results.send(r, cyc.k)?;
        Ok(Report::default())
    }

    fn discard(&mut self, cyc: &Cycle, end: i64) -> Result<(), BusError> {
        self.events.send(Event::new(
            cyc.k,
            Severity::WarningHi,
            EventKind::DeadlineMiss,
            &format!(
                "avoidance result for epoch {} finished {} us after its deadline: discarded",
                cyc.due,
                (end - cyc.deadline) / 1000
            ),
        ))
    }
}

pub fn run(ctx: &Ctx) -> Result<(), BusError> {
    let requests = Rc::new(ctx.ports.subscriber(&topology::AVOID_REQUEST)?);
    let results = ctx.ports.link(&topology::AVOID_RESULT)?;
    let events = ctx.ports.publisher(&topology::EVENTS)?;
    let rt = Runner::new(ctx)?;
    let mut task = AvoidTask {
        requests,
        req: None,
        results,
        events,
        seq: 0,
    };
    rt.run(&mut task, 0)
}
