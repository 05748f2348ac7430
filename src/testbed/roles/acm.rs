//! ACM: the commanded attitude profile, one command per epoch ([`cmt_acm::Acm::command`]).

use crate::bus::BusError;
use crate::faults::FaultSpec;
use crate::testbed::clock::Pace;
use crate::testbed::ports::LinkPublisher;
use crate::testbed::runner::{Ctx, Cycle, Report, Runner, Task};
use crate::topology::{self, Role};
use cmt_acm::Acm;
use ipc_types::AcmCommand;

struct AcmTask {
    acm: Acm,
    out: LinkPublisher<AcmCommand>,
    /// In real time the command (a function of the epoch alone) is computed during the warm-up, shortly
    /// before the release, so the release sends at once from warm caches.
    ready: Option<AcmCommand>,
}

impl Task for AcmTask {
    const ROLE: Role = Role::Acm;
    type Output = AcmCommand;

    fn warm(&mut self, k: u64) {
        self.ready = Some(self.acm.command(k, k + 1));
        self.out.prepare();
    }

    fn reoffer(&self) {
        self.out.update_connections();
    }

    fn process(&mut self, cyc: &Cycle, _pace: &mut Pace) -> Result<AcmCommand, BusError> {
        let k = cyc.k;
        Ok(self
            .ready
            .take()
            .unwrap_or_else(|| self.acm.command(k, k + 1)))
    }

    fn arm(&mut self, f: &FaultSpec, _k: u64, _out: &AcmCommand) {
        self.out.arm(f);
    }

    fn publish(&mut self, cyc: &Cycle, cmd: AcmCommand) -> Result<Report, BusError> {
        let sent = self.out.send(cmd, cyc.k)?;
        Ok(Report {
            out_t: Some(sent.at),
            ..Report::default()
        })
    }
}

pub fn run(ctx: &Ctx) -> Result<(), BusError> {
    let out = ctx.ports.link(&topology::ACM)?;
    let mut rt = Runner::new(ctx)?;
    let first = rt.start_epoch();
    let mut task = AcmTask {
        acm: super::services(ctx)?.acm,
        out,
        ready: None,
    };
    rt.run(&mut task, first)
}
