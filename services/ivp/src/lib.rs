//! IVP: inertial and body vector tables (placeholder, being written).

/// How an inertial direction evolves in time. Directions are unit vectors (normalised by the loader);
/// rates rad/s; times s.
#[derive(Debug, Clone, PartialEq)]
pub enum InertialModel {
    /// Constant direction.
    Fixed { dir: [f64; 3] },
    /// `dir0` at t = 0, rotating at constant angular velocity `nu` (inertial axis · rate): `ċ = ν × c`.
    Rotating { dir0: [f64; 3], nu: [f64; 3] },
    /// Tabulated directions at increasing times, interpolated at constant angular velocity between knots
    /// (great-circle), held before the first and after the last knot.
    Table { times: Vec<f64>, dirs: Vec<[f64; 3]> },
}
