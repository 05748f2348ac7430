//! The Constraint Monitor (SPEC §3–5): constraint table, detection (every 125 ms) and avoidance (every 2 s).

pub mod table;
