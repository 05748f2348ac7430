//! ACM stub: plays a scripted attitude / rate / acceleration profile (SPEC §1, §7).
//!
//! A script is an initial attitude and a list of [`Segment`]s played back to back. Every segment is a
//! **fixed-axis rotation** from its start attitude `r₀` (nalgebra body-to-inertial, see [`cmt_math`]):
//!
//! ```text
//! r(τ) = r₀ · exp(e · s(τ)),   ω(τ) = ṡ(τ) e,   α(τ) = s̈(τ) e      (body axes, τ = t − t₀)
//! ```
//!
//! with a unit body axis `e` and a scalar angle profile `s(τ)`: trapezoidal (accelerate, coast,
//! decelerate) or triangular for slews, a ramped or stepped constant rate for scans, zero for holds.
//! Because the axis is fixed, the closed form above is exact, and `q`, `ω` and `α` are mutually
//! consistent. [`Acm::command_at`] is a pure function of time; [`Acm::step`] wraps it in the
//! [`ipc_types::AcmCommand`] message.
//!
//! Segments chain: each starts at the attitude where the previous one ended, at rest. (A `Scan` with
//! `accel == 0` ends with its rate still on; the next segment starts from the attitude reached and its
//! rate steps to the next profile.) After the last segment the final attitude is held at zero rate.
//!
//! **Design choice — profiles on the 125 ms grid.** Downstream code (CMT detection, the controller)
//! propagates a command between samples with constant acceleration. That is only exact if the
//! acceleration never changes inside a control cycle, so every switching instant is put on an epoch:
//! segment durations and the phases of every profile are whole numbers of
//! [`ipc_types::DETECT_PERIOD_S`]. Hold and Scan durations are rounded **up** to whole cycles. A slew's
//! accelerate and coast phases are rounded up to whole cycles and its acceleration and peak rate are then
//! lowered so that the profile covers exactly the slew angle; the limits `max_rate` and `max_accel` are
//! never exceeded, the slew just takes up to two cycles longer than the ideal continuous profile. A
//! ramped Scan lowers its ramp acceleration the same way; when the duration is too short to reach `rate`
//! the peak rate is lowered instead (triangular scan). As a consequence, with `t = k · 125 ms`,
//! `cmt_math::propagate(q_k, ω_k, α_k, 125 ms)` reproduces `q_{k+1}` to rounding error.
//!
//! At the instants where `s̈` jumps, the value of the interval that starts there is reported (at a
//! segment boundary: the next segment's start values).

use cmt_math::{
    angle_between, arr, error_rot, error_vec, exp_rot, quat, rot, to_body, v3, Rot, Vec3,
};
use ipc_types::{compact, AcmCommand, AttitudeState, Header, DETECT_PERIOD_S};

/// One scripted ACM segment. Angles in radians, rates rad/s, accelerations rad/s² (the scenario loader
/// converts from the file's degrees). Quaternions `[q1,q2,q3,q4]`, inertial-to-body.
#[derive(Debug, Clone, PartialEq)]
pub enum Segment {
    /// Rest-to-rest eigen-axis slew to `to`, trapezoidal (or triangular) rate profile.
    Slew {
        to: [f64; 4],
        max_rate: f64,
        max_accel: f64,
    },
    /// Hold the current attitude at zero rate.
    Hold { duration: f64 },
    /// Rest-to-rest eigen-axis slew that brings body vector `body` onto inertial direction `target`
    /// (smallest rotation), trapezoidal profile.
    Point {
        body: [f64; 3],
        target: [f64; 3],
        max_rate: f64,
        max_accel: f64,
    },
    /// Constant body rate `rate` for `duration`; with `accel > 0` the rate ramps up and down at `accel`
    /// inside the duration, otherwise it steps (which is how a dynamic violation is provoked).
    Scan {
        rate: [f64; 3],
        duration: f64,
        accel: f64,
    },
}

impl Segment {
    /// The segment kind, as in scenario files and error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Segment::Slew { .. } => "Slew",
            Segment::Hold { .. } => "Hold",
            Segment::Point { .. } => "Point",
            Segment::Scan { .. } => "Scan",
        }
    }
}

/// Control period, s.
const H: f64 = DETECT_PERIOD_S;
/// Longest script, control cycles (~4000 years): keeps every time exact in `f64`.
pub const MAX_CYCLES: u64 = 1 << 40;
/// Quaternions and vectors shorter than this are rejected as zero.
pub const MIN_NORM: f64 = 1e-9;
/// Slews (and Point rotations) smaller than this, rad, are "already there": zero duration. It is far
/// below any meaningful attitude error, but above the rounding left by chaining segments.
pub const MIN_SLEW_ANGLE: f64 = 1e-14;

/// Where a script error is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Where {
    InitialAttitude,
    Segment { index: usize, kind: &'static str },
}

/// What is wrong with a field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Problem {
    NonFinite,
    NotPositive(f64),
    Negative(f64),
    /// A quaternion or direction of (near) zero length.
    Zero,
    /// The script would exceed [`MAX_CYCLES`]; the value is the duration in s (may be infinite).
    TooLong(f64),
}

/// A rejected ACM script: which segment, which field, what is wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcmError {
    pub at: Where,
    pub field: &'static str,
    pub problem: Problem,
}

impl core::fmt::Display for AcmError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.at {
            Where::InitialAttitude => write!(f, "ACM initial attitude: ")?,
            Where::Segment { index, kind } => write!(f, "ACM segment {index} ({kind}): ")?,
        }
        let n = self.field;
        match self.problem {
            Problem::NonFinite => write!(f, "{n} is not finite"),
            Problem::NotPositive(v) => write!(f, "{n} must be positive, got {}", compact(v)),
            Problem::Negative(v) => write!(f, "{n} must not be negative, got {}", compact(v)),
            Problem::Zero => write!(f, "{n} has zero length"),
            Problem::TooLong(s) => write!(
                f,
                "{n} makes the script {} s long, more than {MAX_CYCLES} control cycles",
                compact(s)
            ),
        }
    }
}

impl std::error::Error for AcmError {}

/// Scalar angle profile, all phase lengths whole control cycles: accelerate at `acc` for `t_a`, coast
/// at `v` for `t_c`, decelerate at `acc` for `t_a`; covers `dist`. A stepped scan has `t_a = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    acc: f64,
    v: f64,
    t_a: f64,
    t_c: f64,
    dist: f64,
}

impl Profile {
    fn hold(duration: f64) -> Profile {
        Profile {
            acc: 0.0,
            v: 0.0,
            t_a: 0.0,
            t_c: duration,
            dist: 0.0,
        }
    }

    fn duration(&self) -> f64 {
        2.0 * self.t_a + self.t_c
    }

    /// `(s, ṡ, s̈)` at `τ ∈ [0, duration)`; the interval starting at `τ` decides `s̈`.
    fn eval(&self, tau: f64) -> (f64, f64, f64) {
        let Profile {
            acc,
            v,
            t_a,
            t_c,
            dist,
        } = *self;
        let end = self.duration();
        if tau < t_a {
            (0.5 * acc * tau * tau, acc * tau, acc)
        } else if tau < t_a + t_c {
            (0.5 * v * t_a + v * (tau - t_a), v, 0.0)
        } else if tau < end {
            let r = end - tau;
            (dist - 0.5 * acc * r * r, acc * r, -acc)
        } else {
            (dist, 0.0, 0.0)
        }
    }

    /// Rest-to-rest profile over `phi ≥ 0` with `ṡ ≤ vmax`, `|s̈| ≤ amax`, on the cycle grid.
    fn slew(phi: f64, vmax: f64, amax: f64) -> Option<Profile> {
        if phi <= MIN_SLEW_ANGLE {
            return Some(Profile::hold(0.0));
        }
        // ideal accelerate time, rounded up to whole cycles
        let n_a = cycles((vmax / amax).min((phi / amax).sqrt()))?.max(1);
        let t_a = n_a as f64 * H;
        // shortest total that keeps both limits with this t_a, rounded up
        let need = (phi / (amax * t_a)).max(phi / vmax) - t_a;
        let n_c0 = cycles(need.max(0.0))?;
        let mut prof = Profile::hold(0.0);
        // rounding can put a limit one ulp over: then one more coast cycle (at most a few rounds)
        for n_c in n_c0..n_c0 + 8 {
            let t_c = n_c as f64 * H;
            let v = phi / (t_a + t_c);
            prof = Profile {
                acc: v / t_a,
                v,
                t_a,
                t_c,
                dist: phi,
            };
            if prof.v <= vmax && prof.acc <= amax {
                break;
            }
        }
        Some(prof)
    }

    /// Scan at `rate` for `n_d` cycles, ramped at most at `accel` (0: stepped).
    fn scan(rate: f64, n_d: u64, accel: f64) -> Profile {
        let dur = n_d as f64 * H;
        if rate == 0.0 {
            return Profile::hold(dur);
        }
        if accel == 0.0 {
            return Profile {
                acc: 0.0,
                v: rate,
                t_a: 0.0,
                t_c: dur,
                dist: rate * dur,
            };
        }
        let n_r = cycles(rate / accel).unwrap_or(u64::MAX).max(1);
        let (n_r, acc, v) = if n_r <= n_d / 2 {
            (n_r, rate / (n_r as f64 * H), rate)
        } else {
            // too short to reach `rate`: ramp at `accel` for half the duration
            let n_r = n_d / 2;
            (n_r, accel, accel * n_r as f64 * H)
        };
        if n_r == 0 {
            return Profile::hold(dur); // a one-cycle ramped scan has no room to move
        }
        let t_a = n_r as f64 * H;
        let t_c = dur - 2.0 * t_a;
        Profile {
            acc,
            v,
            t_a,
            t_c,
            dist: v * (t_a + t_c),
        }
    }
}

/// Whole cycles covering `s ≥ 0` seconds, `None` beyond [`MAX_CYCLES`] (or NaN).
fn cycles(s: f64) -> Option<u64> {
    let n = (s / H).ceil();
    (n <= MAX_CYCLES as f64).then_some(n as u64)
}

/// Whole cycles for a scripted duration: rounded up, but a duration within 1e-9 of a whole number of
/// cycles (decimal input such as `0.1 * 30`) is not pushed to the next one.
fn duration_cycles(s: f64) -> Option<u64> {
    cycles(s - 1e-9 * H).map(|n| n.max(1))
}

/// One planned segment: `r(τ) = r0 · exp(axis · s(τ))` from cycle `start` for `n` cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plan {
    index: u32,
    start: u64,
    n: u64,
    r0: Rot,
    axis: Vec3,
    prof: Profile,
}

impl Plan {
    fn t0(&self) -> f64 {
        self.start as f64 * H
    }

    fn end_rot(&self) -> Rot {
        self.r0 * exp_rot(&(self.axis * self.prof.dist))
    }

    fn state(&self, tau: f64) -> AttitudeState {
        let (s, sd, sdd) = self.prof.eval(tau);
        AttitudeState {
            q: quat(&(self.r0 * exp_rot(&(self.axis * s)))),
            w: arr(&(self.axis * sd)),
            a: arr(&(self.axis * sdd)),
        }
    }
}

/// The scripted attitude commander; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct Acm {
    initial: Rot,
    /// Segments of non-zero duration, in time order.
    plans: Vec<Plan>,
    n_segments: u32,
    total: u64,
    final_rot: Rot,
    seq: u64,
}

fn finite(xs: &[f64], at: Where, field: &'static str) -> Result<(), AcmError> {
    if xs.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(AcmError {
            at,
            field,
            problem: Problem::NonFinite,
        })
    }
}

fn positive(x: f64, at: Where, field: &'static str) -> Result<(), AcmError> {
    finite(&[x], at, field)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(AcmError {
            at,
            field,
            problem: Problem::NotPositive(x),
        })
    }
}

fn unit3(x: &[f64; 3], at: Where, field: &'static str) -> Result<Vec3, AcmError> {
    finite(x, at, field)?;
    let v = v3(x);
    let n = v.norm();
    if (MIN_NORM..f64::INFINITY).contains(&n) {
        Ok(v / n)
    } else {
        Err(AcmError {
            at,
            field,
            problem: Problem::Zero,
        })
    }
}

fn unit_rot(q: &[f64; 4], at: Where, field: &'static str) -> Result<Rot, AcmError> {
    finite(q, at, field)?;
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (MIN_NORM..f64::INFINITY).contains(&n) {
        Ok(rot(&q.map(|x| x / n)))
    } else {
        Err(AcmError {
            at,
            field,
            problem: Problem::Zero,
        })
    }
}

/// Eigen-axis `(axis, angle)` from `r0` to `g`, body axes, the short way (`angle ∈ [0, π]`), accurate for
/// small angles (atan2, not acos).
fn eigen_axis(r0: &Rot, g: &Rot) -> (Vec3, f64) {
    let v = error_vec(r0, g);
    let w = error_rot(r0, g).quaternion().w.abs();
    let s = v.norm();
    if s == 0.0 {
        (Vec3::zeros(), 0.0)
    } else {
        (v / s, 2.0 * s.atan2(w))
    }
}

/// Smallest rotation (body axis, angle) taking unit body vector `b` onto unit body vector `t`.
fn align_axis(b: &Vec3, t: &Vec3) -> (Vec3, f64) {
    let x = b.cross(t);
    let s = x.norm();
    let angle = angle_between(b, t);
    if s > 1e-12 {
        (x / s, angle)
    } else if b.dot(t) > 0.0 {
        (Vec3::zeros(), 0.0)
    } else {
        // antipodal: any axis perpendicular to b, taken from the coordinate axis least aligned with b
        let i = b.iamin();
        let perp = b.cross(&Vec3::ith(i, 1.0)).normalize();
        (perp, core::f64::consts::PI)
    }
}

impl Acm {
    /// Validate the script and plan every segment (start time, start attitude, profile).
    pub fn new(initial_q: [f64; 4], segments: Vec<Segment>) -> Result<Acm, AcmError> {
        let initial = unit_rot(&initial_q, Where::InitialAttitude, "initial_q")?;
        let mut plans = Vec::with_capacity(segments.len());
        let (mut r0, mut start) = (initial, 0u64);
        for (index, seg) in segments.iter().enumerate() {
            let at = Where::Segment {
                index,
                kind: seg.kind(),
            };
            let too_long = |field, s: f64| AcmError {
                at,
                field,
                problem: Problem::TooLong(s),
            };
            let (axis, prof, field) = match seg {
                Segment::Slew {
                    to,
                    max_rate,
                    max_accel,
                } => {
                    let g = unit_rot(to, at, "to")?;
                    positive(*max_rate, at, "max_rate")?;
                    positive(*max_accel, at, "max_accel")?;
                    let (axis, phi) = eigen_axis(&r0, &g);
                    let prof = Profile::slew(phi, *max_rate, *max_accel)
                        .ok_or_else(|| too_long("max_rate/max_accel", f64::INFINITY))?;
                    (axis, prof, "max_rate/max_accel")
                }
                Segment::Point {
                    body,
                    target,
                    max_rate,
                    max_accel,
                } => {
                    let b = unit3(body, at, "body")?;
                    let t = unit3(target, at, "target")?;
                    positive(*max_rate, at, "max_rate")?;
                    positive(*max_accel, at, "max_accel")?;
                    let (axis, phi) = align_axis(&b, &to_body(&r0, &t));
                    let prof = Profile::slew(phi, *max_rate, *max_accel)
                        .ok_or_else(|| too_long("max_rate/max_accel", f64::INFINITY))?;
                    (axis, prof, "max_rate/max_accel")
                }
                Segment::Hold { duration } => {
                    positive(*duration, at, "duration")?;
                    let n = duration_cycles(*duration)
                        .ok_or_else(|| too_long("duration", *duration))?;
                    (Vec3::zeros(), Profile::hold(n as f64 * H), "duration")
                }
                Segment::Scan {
                    rate,
                    duration,
                    accel,
                } => {
                    finite(rate, at, "rate")?;
                    positive(*duration, at, "duration")?;
                    finite(&[*accel], at, "accel")?;
                    if *accel < 0.0 {
                        return Err(AcmError {
                            at,
                            field: "accel",
                            problem: Problem::Negative(*accel),
                        });
                    }
                    let w = v3(rate);
                    finite(&[w.norm()], at, "rate")?;
                    let n = duration_cycles(*duration)
                        .ok_or_else(|| too_long("duration", *duration))?;
                    let prof = Profile::scan(w.norm(), n, *accel);
                    let axis = if w.norm() > 0.0 { w.normalize() } else { w };
                    (axis, prof, "duration")
                }
            };
            // phases are whole cycles, so this is an exact integer
            let n = (prof.duration() / H).round() as u64;
            if n > MAX_CYCLES - start {
                return Err(too_long(field, (start + n) as f64 * H));
            }
            if n == 0 {
                continue; // nothing to do (already there): never reported as the active segment
            }
            let plan = Plan {
                index: index as u32,
                start,
                n,
                r0,
                axis,
                prof,
            };
            r0 = plan.end_rot();
            start += n;
            plans.push(plan);
        }
        Ok(Acm {
            initial,
            plans,
            n_segments: segments.len() as u32,
            total: start,
            final_rot: r0,
            seq: 0,
        })
    }

    /// The active plan at `t` and the time into it; `Err(true)` past the end, `Err(false)` before the
    /// start (t < 0 or NaN).
    fn locate(&self, t: f64) -> Result<(&Plan, f64), bool> {
        if t.is_nan() || t < 0.0 {
            return Err(false);
        }
        let k = self.plans.partition_point(|p| p.t0() <= t);
        match k.checked_sub(1).map(|i| &self.plans[i]) {
            Some(p) if t < (p.start + p.n) as f64 * H => Ok((p, t - p.t0())),
            _ => Err(true),
        }
    }

    /// Commanded attitude (inertial-to-body `[q1..q4]`), body rate and body acceleration at `t` (s).
    /// Before t = 0 (or for NaN) the initial attitude at rest; after the end, the final attitude at rest.
    pub fn command_at(&self, t: f64) -> AttitudeState {
        let rest = |r: &Rot| AttitudeState {
            q: quat(r),
            ..Default::default()
        };
        match self.locate(t) {
            Ok((p, tau)) => p.state(tau),
            Err(false) => rest(&self.initial),
            Err(true) => rest(&self.final_rot),
        }
    }

    /// Index of the segment being played at `t`; the number of segments once past the end. Segments
    /// of zero duration (a slew to where the S/C already is) are never active.
    pub fn segment_at(&self, t: f64) -> u32 {
        match self.locate(t) {
            Ok((p, _)) => p.index,
            Err(false) => self.plans.first().map_or(self.n_segments, |p| p.index),
            Err(true) => self.n_segments,
        }
    }

    /// Start time of segment `index`, s (`None` for a zero-duration segment or an index out of range).
    pub fn segment_start(&self, index: usize) -> Option<f64> {
        self.plans
            .iter()
            .find(|p| p.index as usize == index)
            .map(Plan::t0)
    }

    /// Length of the script, s (a whole number of control cycles).
    pub fn total_duration(&self) -> f64 {
        self.total as f64 * H
    }

    /// The attitude held after the last segment, `[q1..q4]` inertial-to-body.
    pub fn final_q(&self) -> [f64; 4] {
        quat(&self.final_rot)
    }

    /// The command for `epoch` (t = epoch · 125 ms) with an explicit sequence number; pure.
    pub fn command(&self, epoch: u64, seq: u64) -> AcmCommand {
        let header = Header::new(epoch, seq);
        AcmCommand {
            header,
            state: self.command_at(header.t),
            segment: self.segment_at(header.t),
            _pad: 0,
        }
    }

    /// One publication; the sequence number counts calls from 1.
    pub fn step(&mut self, epoch: u64) -> AcmCommand {
        self.seq += 1;
        self.command(epoch, self.seq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmt_math::{attitude_angle, propagate};
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    const ID: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

    fn unit_q(v: [f64; 4]) -> [f64; 4] {
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.map(|x| x / n)
    }

    fn q_about(axis: Vec3, angle: f64) -> [f64; 4] {
        quat(&exp_rot(&(axis.normalize() * angle)))
    }

    fn slew(to: [f64; 4], max_rate: f64, max_accel: f64) -> Segment {
        Segment::Slew {
            to,
            max_rate,
            max_accel,
        }
    }

    /// Every epoch: limits, and propagate(q_k, w_k, a_k) reproduces q_{k+1}.
    fn check_epochs(acm: &Acm, max_rate: f64, max_accel: f64) {
        let n = (acm.total_duration() / H) as u64 + 2;
        let mut worst = 0.0f64;
        for k in 0..n {
            let s = acm.command_at(k as f64 * H);
            let next = acm.command_at((k + 1) as f64 * H);
            assert!(s.validate("acm").is_ok());
            assert!(v3(&s.w).norm() <= max_rate * (1.0 + 1e-12), "rate at {k}");
            assert!(v3(&s.a).norm() <= max_accel * (1.0 + 1e-12), "accel at {k}");
            let (r1, _) = propagate(&rot(&s.q), &v3(&s.w), &v3(&s.a), H);
            worst = worst.max(attitude_angle(&r1, &rot(&next.q)));
        }
        assert!(worst < 1e-12, "propagation mismatch {worst}");
    }

    #[test]
    fn slew_ends_on_target_at_rest() {
        let to = unit_q([0.3, -0.5, 0.2, 0.6]);
        let (v, a) = (0.2f64.to_radians(), 0.0015f64.to_radians());
        let acm = Acm::new(ID, vec![slew(to, v, a)]).unwrap();
        let t_end = acm.total_duration();
        for t in [t_end, t_end + 0.125, t_end + 1e6] {
            let s = acm.command_at(t);
            assert!(attitude_angle(&rot(&s.q), &rot(&to)) < 1e-12);
            assert_eq!((s.w, s.a), ([0.0; 3], [0.0; 3]));
        }
        // one cycle before the end: decelerating, rate + accel·h = 0
        let s = acm.command_at(t_end - H);
        assert!((v3(&s.w) + v3(&s.a) * H).norm() < 1e-15);
        // trapezoid: the coast phase is at max rate (within the grid rounding)
        let peak = (0..(t_end / H) as u64)
            .map(|k| v3(&acm.command_at(k as f64 * H).w).norm())
            .fold(0.0, f64::max);
        assert!(peak <= v && peak > 0.99 * v, "peak {peak}");
        // ideal duration φ/v + v/a, plus at most two cycles of grid rounding
        let phi = attitude_angle(&Rot::identity(), &rot(&to));
        let ideal = phi / v + v / a;
        assert!(
            t_end >= ideal - 1e-9 && t_end <= ideal + 2.0 * H,
            "{t_end} vs {ideal}"
        );
        check_epochs(&acm, v, a);
        assert_eq!(acm.segment_at(0.0), 0);
        assert_eq!(acm.segment_at(t_end), 1);
    }

    #[test]
    fn short_slew_is_triangular() {
        let (v, a) = (0.01, 0.001);
        // φ = 0.01 rad < v²/a = 0.1 rad
        let acm = Acm::new(ID, vec![slew(q_about(Vec3::y(), 0.01), v, a)]).unwrap();
        let n = (acm.total_duration() / H) as u64;
        let acc: Vec<f64> = (0..n).map(|k| acm.command_at(k as f64 * H).a[1]).collect();
        // accelerate, then decelerate, no coast
        assert!(acc.iter().all(|&x| x != 0.0));
        assert!(acc[..(n / 2) as usize].iter().all(|&x| x > 0.0));
        assert!(acc[(n / 2) as usize..].iter().all(|&x| x < 0.0));
        let peak = v3(&acm.command_at(acm.total_duration() / 2.0).w).norm();
        assert!(
            peak < v && (peak - (0.01f64 * a).sqrt()).abs() < 0.05 * peak,
            "{peak}"
        );
        check_epochs(&acm, v, a);
    }

    #[test]
    fn slew_takes_the_short_way() {
        // 270° about z is 90° the other way; a negated quaternion is the same attitude
        let to = q_about(Vec3::z(), 1.5 * PI).map(|x| -x);
        let acm = Acm::new(ID, vec![slew(to, 0.05, 0.01)]).unwrap();
        let mid = acm.command_at(acm.total_duration() / 2.0);
        assert!(mid.w[2] < 0.0);
        let angle = attitude_angle(&Rot::identity(), &rot(&mid.q));
        assert!((angle - FRAC_PI_2 / 2.0).abs() < 1e-12);
    }

    #[test]
    fn point_aligns_body_vector_with_target() {
        let start = unit_q([0.1, 0.2, -0.3, 0.9]);
        for (body, target) in [
            ([1.0, 0.0, 0.0], [0.2, -0.4, 0.9]),
            ([0.0, 0.0, 2.0], [0.0, 0.0, 1.0]),
            // antipodal in the start attitude: a π slew about some perpendicular axis
            (
                [1.0, 0.0, 0.0],
                arr(&-cmt_math::to_inertial(&rot(&start), &Vec3::x())),
            ),
        ] {
            let seg = Segment::Point {
                body,
                target,
                max_rate: 0.02,
                max_accel: 0.002,
            };
            let acm = Acm::new(start, vec![seg]).unwrap();
            let end = rot(&acm.command_at(acm.total_duration()).q);
            let b_i = cmt_math::to_inertial(&end, &v3(&body));
            assert!(angle_between(&b_i, &v3(&target)) < 1e-9);
            check_epochs(&acm, 0.02, 0.002);
        }
    }

    #[test]
    fn scan_angle_matches_closed_form() {
        let rate = Vec3::new(0.001, -0.002, 0.0005);
        let w = rate.norm();
        let r0 = unit_q([0.4, 0.1, 0.0, 0.8]);
        // stepped: angle = w·D; ramped: trapezoid area = v·(D − t_ramp)
        for (accel, dur) in [(0.0, 30.0), (1e-4, 60.0), (1e-4, 20.0)] {
            let seg = Segment::Scan {
                rate: arr(&rate),
                duration: dur,
                accel,
            };
            let acm = Acm::new(r0, vec![seg]).unwrap();
            assert_eq!(acm.total_duration(), dur);
            let end = rot(&acm.command_at(dur).q);
            let expect = if accel == 0.0 {
                w * dur
            } else {
                let n_r = (w / accel / H).ceil();
                if 2.0 * n_r * H <= dur {
                    w * (dur - n_r * H)
                } else {
                    let t_r = (dur / H / 2.0).floor() * H;
                    accel * t_r * (dur - t_r)
                }
            };
            let exact = rot(&r0) * exp_rot(&(rate.normalize() * expect));
            assert!(attitude_angle(&end, &exact) < 1e-12, "accel {accel}");
            check_epochs(&acm, w, if accel == 0.0 { 0.0 } else { accel });
            // stepped scan: rate on from the first sample to the last
            if accel == 0.0 {
                assert_eq!(v3(&acm.command_at(0.0).w), rate);
                assert!((v3(&acm.command_at(dur - H).w) - rate).norm() < 1e-18);
                assert_eq!(acm.command_at(dur).w, [0.0; 3]);
            }
        }
    }

    #[test]
    fn script_chains_segments_and_rounds_to_cycles() {
        let segs = vec![
            Segment::Hold { duration: 1.01 },
            Segment::Hold {
                duration: 0.1 * 30.0,
            }, // 3.0000000000000004: stays 24 cycles
            slew(q_about(Vec3::x(), 0.3), 0.02, 0.004),
            Segment::Scan {
                rate: [0.0, 0.0, 0.01],
                duration: 5.0,
                accel: 0.0,
            },
            slew(q_about(Vec3::x(), 0.3), 0.02, 0.004),
            slew(q_about(Vec3::x(), 0.3), 0.02, 0.004), // already there: zero length
            Segment::Point {
                body: [0.0, 0.0, 1.0],
                target: [1.0, 0.0, 0.0],
                max_rate: 0.02,
                max_accel: 0.004,
            },
        ];
        let mut acm = Acm::new(ID, segs).unwrap();
        // the first hold is rounded up to 1.125 s, the second is 3 s
        assert_eq!(acm.segment_start(1), Some(1.125));
        assert_eq!(acm.segment_start(2), Some(4.125));
        assert_eq!(acm.segment_start(5), None);
        let s2 = acm.segment_start(3).unwrap();
        let s3 = acm.segment_start(4).unwrap();
        assert_eq!(s3 - s2, 5.0);
        // after the scan's rate step, the slew back starts at rest from where the scan stopped
        let c = acm.command_at(s3);
        assert_eq!(c.w, [0.0; 3]);
        let scanned = rot(&q_about(Vec3::x(), 0.3)) * exp_rot(&(Vec3::z() * 0.05));
        assert!(attitude_angle(&rot(&c.q), &scanned) < 1e-12);
        assert_eq!(acm.segment_at(s3 - 1e-9), 3);
        assert_eq!(acm.segment_at(acm.segment_start(6).unwrap()), 6);
        check_epochs(&acm, 0.02, 0.004);
        // the message: header, segment, sequence
        let m = acm.step(40);
        assert_eq!(m.validate(40), Ok(()));
        assert_eq!(
            (m.header.seq, m.header.t, m.segment),
            (1, 5.0, acm.segment_at(5.0))
        );
        let last = (acm.total_duration() / H) as u64;
        let m = acm.step(last);
        assert_eq!((m.header.seq, m.segment), (2, 7));
        assert_eq!(m.state.q, acm.final_q());
        // before the start and for NaN: initial attitude at rest
        assert_eq!(acm.command_at(-1.0).q, ID);
        assert_eq!(acm.command_at(f64::NAN).q, ID);
    }

    #[test]
    fn empty_script_holds_the_initial_attitude() {
        let acm = Acm::new([0.0, 0.0, 0.0, 2.0], vec![]).unwrap();
        assert_eq!(acm.total_duration(), 0.0);
        let c = acm.command(3, 1);
        assert_eq!((c.state.q, c.segment), (ID, 0));
    }

    #[test]
    fn bad_scripts_are_rejected_with_a_reason() {
        let ok = slew(ID, 0.1, 0.01);
        let cases: Vec<(Result<Acm, AcmError>, &str)> = vec![
            (
                Acm::new([0.0; 4], vec![]),
                "initial attitude: initial_q has zero length",
            ),
            (
                Acm::new([f64::NAN, 0.0, 0.0, 1.0], vec![]),
                "initial_q is not finite",
            ),
            (
                Acm::new(ID, vec![slew([0.0; 4], 0.1, 0.1)]),
                "segment 0 (Slew): to has zero",
            ),
            (
                Acm::new(ID, vec![ok.clone(), slew(ID, 0.0, 0.1)]),
                "segment 1 (Slew): max_rate must be positive",
            ),
            (
                Acm::new(ID, vec![slew(ID, 0.1, -1.0)]),
                "max_accel must be positive, got -1",
            ),
            (
                Acm::new(ID, vec![slew(ID, f64::INFINITY, 0.1)]),
                "max_rate is not finite",
            ),
            (
                Acm::new(ID, vec![Segment::Hold { duration: 0.0 }]),
                "(Hold): duration must be positive",
            ),
            (
                Acm::new(ID, vec![Segment::Hold { duration: f64::NAN }]),
                "duration is not finite",
            ),
            (
                Acm::new(ID, vec![Segment::Hold { duration: 1e300 }]),
                "more than",
            ),
            (
                Acm::new(ID, vec![slew(q_about(Vec3::x(), 1.0), 1e-300, 1e-300)]),
                "(Slew): max_rate/max_accel makes the script",
            ),
            (
                Acm::new(
                    ID,
                    vec![Segment::Point {
                        body: [0.0; 3],
                        target: [1.0, 0.0, 0.0],
                        max_rate: 0.1,
                        max_accel: 0.1,
                    }],
                ),
                "(Point): body has zero length",
            ),
            (
                Acm::new(
                    ID,
                    vec![Segment::Point {
                        body: [1.0, 0.0, 0.0],
                        target: [0.0, f64::NAN, 0.0],
                        max_rate: 0.1,
                        max_accel: 0.1,
                    }],
                ),
                "target is not finite",
            ),
            (
                Acm::new(
                    ID,
                    vec![Segment::Scan {
                        rate: [0.0, f64::NAN, 0.0],
                        duration: 1.0,
                        accel: 0.0,
                    }],
                ),
                "(Scan): rate is not finite",
            ),
            (
                Acm::new(
                    ID,
                    vec![Segment::Scan {
                        rate: [0.1, 0.0, 0.0],
                        duration: 1.0,
                        accel: -0.1,
                    }],
                ),
                "accel must not be negative",
            ),
        ];
        for (r, want) in cases {
            let msg = r.unwrap_err().to_string();
            assert!(msg.contains(want), "{msg:?} lacks {want:?}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn random_slews_end_on_target_within_limits(
            a in prop::array::uniform4(-1.0f64..1.0),
            b in prop::array::uniform4(-1.0f64..1.0),
            v in 0.002f64..0.05,
            acc in 1e-4f64..0.02,
            frac in prop::collection::vec(0.0f64..1.0, 20)) {
            prop_assume!(a.iter().map(|x| x * x).sum::<f64>() > 0.01);
            prop_assume!(b.iter().map(|x| x * x).sum::<f64>() > 0.01);
            let (q0, q1) = (unit_q(a), unit_q(b));
            let acm = Acm::new(q0, vec![slew(q1, v, acc)]).unwrap();
            let t_end = acm.total_duration();
            let end = acm.command_at(t_end);
            prop_assert!(attitude_angle(&rot(&end.q), &rot(&q1)) < 1e-12);
            prop_assert_eq!(end.w, [0.0; 3]);
            // limits at arbitrary times (not only epochs), and q, w, a consistent over one cycle
            for f in frac {
                let t = (f * t_end / H).floor() * H;
                let s = acm.command_at(f * t_end);
                prop_assert!(v3(&s.w).norm() <= v * (1.0 + 1e-12));
                prop_assert!(v3(&s.a).norm() <= acc * (1.0 + 1e-12));
                let s = acm.command_at(t);
                let (r1, w1) = propagate(&rot(&s.q), &v3(&s.w), &v3(&s.a), H);
                let next = acm.command_at(t + H);
                prop_assert!(attitude_angle(&r1, &rot(&next.q)) < 1e-9);
                prop_assert!((w1 - v3(&next.w)).norm() < 1e-12);
            }
        }

        #[test]
        fn random_points_align_within_limits(
            a in prop::array::uniform4(-1.0f64..1.0),
            body in prop::array::uniform3(-1.0f64..1.0),
            target in prop::array::uniform3(-1.0f64..1.0),
            v in 0.002f64..0.05,
            acc in 1e-4f64..0.02) {
            prop_assume!(a.iter().map(|x| x * x).sum::<f64>() > 0.01);
            prop_assume!(v3(&body).norm() > 0.1 && v3(&target).norm() > 0.1);
            let seg = Segment::Point { body, target, max_rate: v, max_accel: acc };
            let acm = Acm::new(unit_q(a), vec![seg]).unwrap();
            let end = acm.command_at(acm.total_duration());
            let b_i = cmt_math::to_inertial(&rot(&end.q), &v3(&body));
            prop_assert!(angle_between(&b_i, &v3(&target)) < 1e-9);
            prop_assert_eq!(end.w, [0.0; 3]);
            let mid = acm.command_at((acm.total_duration() / 2.0 / H).floor() * H);
            prop_assert!(v3(&mid.w).norm() <= v * (1.0 + 1e-12));
            prop_assert!(v3(&mid.a).norm() <= acc * (1.0 + 1e-12));
        }
    }
}
