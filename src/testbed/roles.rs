//! The roles' adapters: each wraps its service crate's step function in a [`super::runner::Task`]
//! (the recorder, which has no cycles of its own, runs its own loop).

mod acm;
mod avoid;
mod detect;
mod ivp;
mod plant;
pub mod recorder;

use super::runner::{Ctx, ServiceError};
use crate::sim::Services;
use crate::topology::Role;

/// Run the service process of `role`.
pub fn run(role: Role, ctx: &Ctx) -> Result<(), ServiceError> {
    let r = match role {
        Role::Acm => acm::run(ctx),
        Role::Ivp => ivp::run(ctx),
        Role::Detect => detect::run(ctx),
        Role::Avoid => avoid::run(ctx),
        Role::Plant => plant::run(ctx),
        Role::Recorder => return recorder::run(ctx),
    };
    r.map_err(ServiceError::from)
}

/// The scenario's services (validated by the supervisor before any process started).
fn services(ctx: &Ctx) -> Result<Services, crate::bus::BusError> {
    Services::build(ctx.sc).map_err(|e| crate::bus::BusError(e.to_string()))
}
