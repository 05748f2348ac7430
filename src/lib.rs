//! cmt: the Constraint Monitor testbed (scenario files, ground command syntax, the `cmt` CLI).

pub mod bench;
pub mod bus;
pub mod campaign;
pub mod faults;
pub mod ground;
pub mod inbox;
pub mod live;
pub mod plot;
pub mod record;
pub mod report;
pub mod runs;
pub mod scenario;
pub mod sim;
pub mod stats;
pub mod testbed;
pub mod topology;
