//! ACM stub: plays a scripted attitude / rate / acceleration profile (placeholder, being written).

/// One scripted ACM segment. Angles in radians, rates rad/s, accelerations rad/s² (the scenario loader
/// converts from the file's degrees). Quaternions `[q1,q2,q3,q4]`, inertial-to-body.
#[derive(Debug, Clone, PartialEq)]
pub enum Segment {
    /// Rest-to-rest eigen-axis slew to `to`, trapezoidal (or triangular) rate profile.
    Slew { to: [f64; 4], max_rate: f64, max_accel: f64 },
    /// Hold the current attitude at zero rate.
    Hold { duration: f64 },
    /// Rest-to-rest eigen-axis slew that brings body vector `body` onto inertial direction `target`
    /// (smallest rotation), trapezoidal profile.
    Point { body: [f64; 3], target: [f64; 3], max_rate: f64, max_accel: f64 },
    /// Constant body rate `rate` for `duration`; with `accel > 0` the rate ramps up and down at `accel`
    /// inside the duration, otherwise it steps (which is how a dynamic violation is provoked).
    Scan { rate: [f64; 3], duration: f64, accel: f64 },
}
