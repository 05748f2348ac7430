//! IVP: the inertial and body vectors of each epoch ([`cmt_ivp::Ivp::vector_set`]), published half a
//! period ahead (they are ephemerides, known in advance), with the IVP faults (stale, jump).

use crate::bus::BusError;
use crate::faults::{FaultSpec, IvpFaults};
use crate::testbed::clock::Pace;
use crate::testbed::ports::LinkPublisher;
use crate::testbed::runner::{Ctx, Cycle, Report, Runner, Task};
use crate::topology::{self, Role};
use cmt_ivp::Ivp;
use ipc_types::VectorSet;

struct IvpTask {
    ivp: Ivp,
    out: LinkPublisher<VectorSet>,
    faults: IvpFaults,
}

impl Task for IvpTask {
    const ROLE: Role = Role::Ivp;
    type Output = VectorSet;

    fn reoffer(&self) {
        self.out.update_connections();
    }

    fn process(&mut self, cyc: &Cycle, _pace: &mut Pace) -> Result<VectorSet, BusError> {
        Ok(self.ivp.vector_set(cyc.k, cyc.k + 1))
    }

    fn arm(&mut self, f: &FaultSpec, k: u64, v: &VectorSet) {
        self.out.arm(f);
        self.faults.arm(f, k, v);
    }

    fn publish(&mut self, cyc: &Cycle, v: VectorSet) -> Result<Report, BusError> {
        let v = self.faults.apply(v, cyc.k);
        let sent = self.out.send(v, cyc.k)?;
        Ok(Report {
            out_t: Some(sent.at),
            ..Report::default()
        })
    }
}

pub fn run(ctx: &Ctx) -> Result<(), BusError> {
    let out = ctx.ports.link(&topology::VECTORS)?;
    let mut rt = Runner::new(ctx)?;
    let first = rt.start_epoch();
    let mut task = IvpTask {
        ivp: super::services(ctx)?.ivp,
        out,
        faults: IvpFaults::default(),
    };
    rt.run(&mut task, first)
}
