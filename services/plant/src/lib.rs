//! Controller and rigid-body plant that follow CMT's command (SPEC §1, §3.3, §7).
//!
//! **Plant.** A rigid body with principal inertia `J = diag(J₁, J₂, J₃)` (default: Cassini at launch,
//! (8780, 9050, 3770) kg·m²), attitude `r` (nalgebra body-to-inertial, see [`cmt_math`]) and body rate
//! `ω`:
//!
//! ```text
//! J ω̇ = u − ω × (J ω),     ṙ = ½ r ⊗ (0, ω)
//! ```
//!
//! integrated by classical RK4 with the control torque `u` held over each sub-step (the controller runs
//! `substeps` times per 125 ms cycle, 200 Hz by default).
//!
//! **Controller.** A PD attitude controller with acceleration feed-forward and gyroscopic compensation:
//!
//! ```text
//! u = J (α_ref + K_p θ_err + K_d (ω_ref − ω)) + ω × (J ω),   K_p = bw²,  K_d = 2 ζ bw
//! ```
//!
//! with `θ_err = 2 vec(q_ref ⊗ q*)` (short way, plant body axes). The reference `(r_ref, ω_ref)` is CMT's
//! command of the cycle propagated with its own acceleration ([`cmt_math::propagate`]) to each sub-step, so
//! a plant sitting on the command stays on it (the feed-forward makes the closed loop exact up to the
//! integration error). `ω_ref` and `α_ref` are expressed in the reference body frame; they are rotated into
//! the plant's body frame before use. Each torque component is saturated at the active controller's limit
//! (reaction wheels or thrusters); the loop is then linear only while unsaturated.
//!
//! The error reported at the end of a cycle is between the plant and the command propagated to the end
//! of the cycle, i.e. the reference the plant is chasing at that instant.
//!
//! **Time stamps.** [`Plant::step`] for the command of epoch `k` advances the plant from `t = k·125 ms`
//! to `(k+1)·125 ms`; the returned [`PlantState`] describes that end time, so its header carries epoch
//! `k + 1`.

use cmt_math::{arr, attitude_angle, error_rot, error_vec, propagate, quat, rot, v3, Rot, Vec3};
use ipc_types::{
    compact, AttitudeState, CmtCommand, Controller, Header, PlantState, DETECT_PERIOD_S,
};
use nalgebra::{Quaternion, UnitQuaternion};

/// Largest accepted number of sub-steps per cycle.
pub const MAX_SUBSTEPS: u32 = 100_000;
/// Largest accepted `bw · max(1, 2ζ) · Δt_substep`: keeps the sampled PD loop well inside its
/// stability region (a digital loop needs to sample much faster than its bandwidth).
pub const MAX_GAIN_STEP: f64 = 0.2;

/// Controller and plant parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantConfig {
    /// Principal moments of inertia, kg·m².
    pub inertia: [f64; 3],
    /// Closed-loop bandwidth, rad/s.
    pub bandwidth: f64,
    /// Closed-loop damping ratio ζ.
    pub damping: f64,
    /// Per-axis torque limit with reaction wheels, N·m.
    pub torque_limit_rwa: [f64; 3],
    /// Per-axis torque limit with thrusters, N·m.
    pub torque_limit_rcs: [f64; 3],
    /// Controller/integration sub-steps per 125 ms cycle.
    pub substeps: u32,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            inertia: [8780.0, 9050.0, 3770.0],
            bandwidth: 0.2,
            damping: 0.8,
            torque_limit_rwa: [0.5; 3],
            torque_limit_rcs: [15.0; 3],
            substeps: 25,
        }
    }
}

/// Why a plant configuration or initial state was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantError {
    /// `inertia[axis]` is not a positive finite number.
    Inertia {
        axis: usize,
        value: f64,
    },
    /// The moments violate the triangle inequality `J_i ≤ J_j + J_k` of a real rigid body.
    InertiaTriangle {
        inertia: [f64; 3],
    },
    Bandwidth(f64),
    Damping(f64),
    TorqueLimit {
        controller: Controller,
        axis: usize,
        value: f64,
    },
    Substeps(u32),
    /// `bandwidth`/`damping` too high for the sub-step: the sampled loop would be unstable.
    TooFastForSubsteps {
        bandwidth: f64,
        damping: f64,
        substeps: u32,
    },
    /// Initial attitude non-finite or of zero length.
    InitialAttitude,
    /// Initial rate not finite.
    InitialRate,
}

impl core::fmt::Display for PlantError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use PlantError::*;
        match self {
            Inertia { axis, value } => {
                write!(
                    f,
                    "plant inertia[{axis}] = {} kg·m², must be positive and finite",
                    compact(*value)
                )
            }
            InertiaTriangle { inertia } => write!(
                f,
                "plant inertia {inertia:?} violates J_i ≤ J_j + J_k: not a rigid body"
            ),
            Bandwidth(v) => write!(
                f,
                "plant bandwidth = {} rad/s, must be positive and finite",
                compact(*v)
            ),
            Damping(v) => write!(
                f,
                "plant damping = {}, must be positive and finite",
                compact(*v)
            ),
            TorqueLimit {
                controller,
                axis,
                value,
            } => write!(
                f,
                "plant torque_limit_{}[{axis}] = {} N·m, must be positive and finite",
                controller.as_str().to_lowercase(),
                compact(*value)
            ),
            Substeps(n) => write!(f, "plant substeps = {n}, must be 1..={MAX_SUBSTEPS}"),
            TooFastForSubsteps {
                bandwidth,
                damping,
                substeps,
            } => write!(
                f,
                "plant bandwidth {} rad/s with damping {} is too high for {substeps} substeps per \
                 cycle (bandwidth·max(1, 2·damping)·step must be ≤ {MAX_GAIN_STEP})",
                compact(*bandwidth),
                compact(*damping)
            ),
            InitialAttitude => write!(f, "plant initial attitude is non-finite or zero"),
            InitialRate => write!(f, "plant initial rate is not finite"),
        }
    }
}

impl std::error::Error for PlantError {}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

impl PlantConfig {
    /// Check every field; see [`PlantError`].
    pub fn validate(&self) -> Result<(), PlantError> {
        for (axis, &value) in self.inertia.iter().enumerate() {
            if !positive(value) {
                return Err(PlantError::Inertia { axis, value });
            }
        }
        let [a, b, c] = self.inertia;
        if a > b + c || b > a + c || c > a + b {
            return Err(PlantError::InertiaTriangle {
                inertia: self.inertia,
            });
        }
        if !positive(self.bandwidth) {
            return Err(PlantError::Bandwidth(self.bandwidth));
        }
        if !positive(self.damping) {
            return Err(PlantError::Damping(self.damping));
        }
        for (controller, lim) in [
            (Controller::Rwa, &self.torque_limit_rwa),
            (Controller::Rcs, &self.torque_limit_rcs),
        ] {
            for (axis, &value) in lim.iter().enumerate() {
                if !positive(value) {
                    return Err(PlantError::TorqueLimit {
                        controller,
                        axis,
                        value,
                    });
                }
            }
        }
        if !(1..=MAX_SUBSTEPS).contains(&self.substeps) {
            return Err(PlantError::Substeps(self.substeps));
        }
        let dt = DETECT_PERIOD_S / self.substeps as f64;
        if self.bandwidth * (2.0 * self.damping).max(1.0) * dt > MAX_GAIN_STEP {
            return Err(PlantError::TooFastForSubsteps {
                bandwidth: self.bandwidth,
                damping: self.damping,
                substeps: self.substeps,
            });
        }
        Ok(())
    }

    fn limit(&self, c: Controller) -> Vec3 {
        v3(match c {
            Controller::Rwa => &self.torque_limit_rwa,
            Controller::Rcs => &self.torque_limit_rcs,
        })
    }
}

/// A command held by the controller: attitude, body rate and acceleration at the start of a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cmd {
    r: Rot,
    w: Vec3,
    a: Vec3,
}

/// One classical RK4 step of the rigid body under constant body torque `u`.
fn rk4(r: &Rot, w: &Vec3, j: &Vec3, u: &Vec3, dt: f64) -> (Rot, Vec3) {
    let f = |q: &Quaternion<f64>, w: &Vec3| {
        (
            q * Quaternion::from_parts(0.0, *w) * 0.5,
            (u - w.cross(&j.component_mul(w))).component_div(j),
        )
    };
    let q = *r.quaternion();
    let (k1q, k1w) = f(&q, w);
    let (k2q, k2w) = f(&(q + k1q * (dt / 2.0)), &(w + k1w * (dt / 2.0)));
    let (k3q, k3w) = f(&(q + k2q * (dt / 2.0)), &(w + k2w * (dt / 2.0)));
    let (k4q, k4w) = f(&(q + k3q * dt), &(w + k3w * dt));
    let q = q + (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (dt / 6.0);
    let w = w + (k1w + k2w * 2.0 + k3w * 2.0 + k4w) * (dt / 6.0);
    (UnitQuaternion::from_quaternion(q), w)
}

/// The controller and rigid-body plant; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    cfg: PlantConfig,
    j: Vec3,
    kp: f64,
    kd: f64,
    r: Rot,
    w: Vec3,
    /// The command of the last cycle (a received one or an extrapolation); before the first cycle, the
    /// initial state, which then stands for the first cycle's command.
    last: Cmd,
    /// No cycle run yet: `last` is already the current cycle's command, not the previous one.
    fresh: bool,
    /// Controller of the last cycle, used by [`Plant::step_missing`].
    controller: Controller,
    torque: Vec3,
    seq: u64,
}

impl Plant {
    /// A plant at attitude `q0` (`[q1..q4]` inertial-to-body, normalised) and body rate `w0`. Until a
    /// command arrives, the "last command" is this initial state at zero acceleration.
    pub fn new(cfg: PlantConfig, q0: [f64; 4], w0: [f64; 3]) -> Result<Plant, PlantError> {
        cfg.validate()?;
        let n = q0.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(1e-9..f64::INFINITY).contains(&n) {
            return Err(PlantError::InitialAttitude);
        }
        if !w0.iter().all(|x| x.is_finite()) {
            return Err(PlantError::InitialRate);
        }
        let (r, w) = (rot(&q0.map(|x| x / n)), v3(&w0));
        Ok(Plant {
            cfg,
            j: v3(&cfg.inertia),
            kp: cfg.bandwidth * cfg.bandwidth,
            kd: 2.0 * cfg.damping * cfg.bandwidth,
            r,
            w,
            last: Cmd {
                r,
                w,
                a: Vec3::zeros(),
            },
            fresh: true,
            controller: Controller::Rwa,
            torque: Vec3::zeros(),
            seq: 0,
        })
    }

    /// A plant resuming from a state it published (a restarted controller/plant process): the attitude
    /// and rate exactly as published (no re-normalisation), the published sequence number, and the
    /// published state standing for the last command until a new one arrives.
    pub fn resume(
        cfg: PlantConfig,
        s: &PlantState,
        controller: Controller,
    ) -> Result<Plant, PlantError> {
        let mut p = Plant::new(cfg, s.q, s.w)?;
        p.r = Rot::new_unchecked(Quaternion::new(s.q[3], s.q[0], s.q[1], s.q[2]));
        p.w = v3(&s.w);
        p.last.r = p.r;
        p.fresh = false;
        p.controller = controller;
        p.torque = v3(&s.torque);
        p.seq = s.header.seq;
        Ok(p)
    }

    /// One 125 ms cycle following `cmd` (the command for `cmd.header.epoch`) with `controller`'s torque
    /// limits. A command that fails [`AttitudeState::validate`] is not used: the last command is
    /// extrapolated instead, as in [`Plant::step_missing`], and the state is flagged `extrapolated`.
    pub fn step(&mut self, cmd: &CmtCommand, controller: Controller) -> PlantState {
        self.controller = controller;
        if cmd.state.validate("CMT command").is_err() {
            return self.step_missing(cmd.header.epoch);
        }
        let s = &cmd.state;
        self.last = Cmd {
            r: rot(&s.q),
            w: v3(&s.w),
            a: v3(&s.a),
        };
        self.cycle(cmd.header.epoch, false)
    }

    /// One cycle without a command for `epoch`: the last command is propagated by one cycle with its
    /// acceleration and followed as if received (with the last controller, RWA before any). Repeated
    /// calls keep extrapolating. Before any cycle, the initial state (zero acceleration) is followed.
    pub fn step_missing(&mut self, epoch: u64) -> PlantState {
        if !self.fresh {
            let c = self.last;
            let (r, w) = propagate(&c.r, &c.w, &c.a, DETECT_PERIOD_S);
            self.last = Cmd { r, w, a: c.a };
        }
        self.cycle(epoch, true)
    }

    /// Plant attitude, `[q1..q4]` inertial-to-body.
    pub fn q(&self) -> [f64; 4] {
        quat(&self.r)
    }

    /// Plant body rate, rad/s.
    pub fn w(&self) -> [f64; 3] {
        arr(&self.w)
    }

    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// The command the plant followed in the last cycle (start-of-cycle values).
    pub fn last_command(&self) -> AttitudeState {
        AttitudeState {
            q: quat(&self.last.r),
            w: arr(&self.last.w),
            a: arr(&self.last.a),
        }
    }

    /// Control torque for the reference `(rr, wr, a)` (reference body axes), saturated at `lim`.
    fn control(&self, rr: &Rot, wr: &Vec3, a: &Vec3, lim: &Vec3) -> (Vec3, bool) {
        // reference body → plant body
        let e = error_rot(&self.r, rr);
        let theta = error_vec(&self.r, rr) * 2.0;
        let (w_ref, a_ref) = (e * wr, e * a);
        let w = self.w;
        let u = self
            .j
            .component_mul(&(a_ref + theta * self.kp + (w_ref - w) * self.kd))
            + w.cross(&self.j.component_mul(&w));
        let sat = u.iter().zip(lim.iter()).any(|(x, l)| x.abs() > *l);
        (u.zip_map(lim, |x, l| x.clamp(-l, l)), sat)
    }

    fn cycle(&mut self, epoch: u64, extrapolated: bool) -> PlantState {
        let n = self.cfg.substeps;
        let dt = DETECT_PERIOD_S / n as f64;
        let lim = self.cfg.limit(self.controller);
        let Cmd {
            r: mut rr,
            w: mut wr,
            a,
        } = self.last;
        let mut saturated = false;
        self.fresh = false;
        for _ in 0..n {
            let (u, sat) = self.control(&rr, &wr, &a, &lim);
            saturated |= sat;
            self.torque = u;
            (self.r, self.w) = rk4(&self.r, &self.w, &self.j, &u, dt);
            (rr, wr) = propagate(&rr, &wr, &a, dt);
        }
        let w_ref = error_rot(&self.r, &rr) * wr;
        self.seq += 1;
        PlantState {
            header: Header::new(epoch.saturating_add(1), self.seq),
            q: self.q(),
            w: self.w(),
            torque: arr(&self.torque),
            err_angle: attitude_angle(&self.r, &rr),
            err_rate: (w_ref - self.w).norm(),
            saturated: saturated as u32,
            extrapolated: extrapolated as u32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmt_math::{exp_rot, to_inertial};

    const H: f64 = DETECT_PERIOD_S;

    fn cmd(epoch: u64, r: &Rot, w: &Vec3, a: &Vec3) -> CmtCommand {
        CmtCommand {
            header: Header::new(epoch, epoch),
            state: AttitudeState {
                q: quat(r),
                w: arr(w),
                a: arr(a),
            },
            ..Default::default()
        }
    }

    fn q0() -> Rot {
        rot(&[0.1, -0.3, 0.2, 0.9])
    }

    #[test]
    fn follows_a_constant_rate_command() {
        let (r0, w) = (q0(), Vec3::new(0.002, -0.001, 0.003));
        let mut p = Plant::new(PlantConfig::default(), quat(&r0), arr(&w)).unwrap();
        let mut worst = 0.0f64;
        for k in 0..400 {
            let r = r0 * exp_rot(&(w * (k as f64 * H)));
            let s = p.step(&cmd(k, &r, &w, &Vec3::zeros()), Controller::Rwa);
            assert_eq!(
                (s.header.epoch, s.header.seq, s.extrapolated),
                (k + 1, k + 1, 0)
            );
            assert_eq!(s.saturated, 0);
            worst = worst.max(s.err_angle);
            assert!(s.err_rate < 1e-9);
        }
        assert!(worst < 1e-6, "worst error {worst}");
        // a missing command is extrapolated exactly for constant rate
        let s = p.step_missing(400);
        assert_eq!(s.extrapolated, 1);
        assert!(s.err_angle < 1e-6);
        let expect = r0 * exp_rot(&(w * (401.0 * H)));
        assert!(attitude_angle(&rot(&s.q), &expect) < 1e-6);
    }

    #[test]
    fn follows_a_constant_acceleration_command() {
        let (r0, w0, a) = (
            q0(),
            Vec3::new(0.001, 0.0, -0.002),
            Vec3::new(1e-5, -2e-5, 1e-5),
        );
        let mut p = Plant::new(PlantConfig::default(), quat(&r0), arr(&w0)).unwrap();
        let (mut r, mut w) = (r0, w0);
        for k in 0..200 {
            let s = p.step(&cmd(k, &r, &w, &a), Controller::Rcs);
            (r, w) = propagate(&r, &w, &a, H);
            assert!(s.err_angle < 1e-6, "epoch {k}: {}", s.err_angle);
        }
    }

    #[test]
    fn small_step_converges_without_divergence() {
        let cfg = PlantConfig::default();
        let theta0 = 1e-3;
        let start = exp_rot(&(Vec3::new(1.0, -2.0, 0.5).normalize() * theta0));
        let mut p = Plant::new(cfg, quat(&start), [0.0; 3]).unwrap();
        let target = Rot::identity();
        let settle = 5.0 / (cfg.damping * cfg.bandwidth); // 31.25 s
        let n = (2.0 * settle / H) as u64;
        let mut errs = vec![];
        for k in 0..n {
            let s = p.step(
                &cmd(k, &target, &Vec3::zeros(), &Vec3::zeros()),
                Controller::Rcs,
            );
            assert_eq!(s.saturated, 0);
            errs.push((k as f64 * H + H, s.err_angle));
        }
        assert!(errs.iter().all(|&(_, e)| e <= theta0 * 1.001), "error grew");
        let at = |t: f64| errs.iter().find(|&&(tk, _)| tk >= t).unwrap().1;
        // underdamped second order: envelope e^{-ζ bw t}/sqrt(1-ζ²) ≈ 1.1 % at the settling time
        assert!(at(settle) < 0.02 * theta0, "{}", at(settle));
        assert!(errs.last().unwrap().1 < 3e-4 * theta0);
    }

    #[test]
    fn torque_saturation_is_reported_and_respected() {
        let cfg = PlantConfig::default();
        let start = exp_rot(&(Vec3::new(0.3, 1.0, -0.2).normalize() * 0.2));
        let mut p = Plant::new(cfg, quat(&start), [0.0; 3]).unwrap();
        let id = Rot::identity();
        let mut any = false;
        for k in 0..40 {
            let s = p.step(
                &cmd(k, &id, &Vec3::zeros(), &Vec3::zeros()),
                Controller::Rwa,
            );
            any |= s.saturated == 1;
            assert!(s.torque.iter().all(|u| u.abs() <= 0.5));
        }
        assert!(any);
        // a 0.02 rad error with thrusters is within their limits, not the wheels'
        let small = exp_rot(&(Vec3::new(0.3, 1.0, -0.2).normalize() * 0.02));
        let mut p = Plant::new(cfg, quat(&small), [0.0; 3]).unwrap();
        let s = p.step(
            &cmd(0, &id, &Vec3::zeros(), &Vec3::zeros()),
            Controller::Rcs,
        );
        assert_eq!(s.saturated, 0);
        assert!(s.torque.iter().any(|u| u.abs() > 0.5));
        // a saturated large step still converges, slowly, without diverging
        let mut p = Plant::new(cfg, quat(&start), [0.0; 3]).unwrap();
        let mut last = f64::INFINITY;
        for k in 0..(600.0 / H) as u64 {
            last = p
                .step(
                    &cmd(k, &id, &Vec3::zeros(), &Vec3::zeros()),
                    Controller::Rwa,
                )
                .err_angle;
            assert!(last < 0.21);
        }
        assert!(last < 1e-3, "{last}");
    }

    #[test]
    fn free_body_conserves_angular_momentum_and_energy() {
        let j = Vec3::new(8780.0, 9050.0, 3770.0);
        let (mut r, mut w) = (q0(), Vec3::new(0.05, 0.01, -0.08));
        let h0 = to_inertial(&r, &j.component_mul(&w));
        let e0 = w.dot(&j.component_mul(&w));
        for _ in 0..(600.0 / 0.005) as usize {
            (r, w) = rk4(&r, &w, &j, &Vec3::zeros(), 0.005);
        }
        let h = to_inertial(&r, &j.component_mul(&w));
        assert!(
            (h - h0).norm() < 1e-9 * h0.norm(),
            "{}",
            (h - h0).norm() / h0.norm()
        );
        assert!((w.dot(&j.component_mul(&w)) - e0).abs() < 1e-9 * e0);
        // it really tumbled: the body rate moved
        assert!((w - Vec3::new(0.05, 0.01, -0.08)).norm() > 1e-3);
    }

    #[test]
    fn invalid_command_is_replaced_by_extrapolation() {
        let w = [0.0, 0.0, 0.01];
        let mut p = Plant::new(PlantConfig::default(), [0.0, 0.0, 0.0, 1.0], w).unwrap();
        let mut c = cmd(0, &Rot::identity(), &v3(&w), &Vec3::zeros());
        c.state.q[3] = f64::NAN;
        let s = p.step(&c, Controller::Rwa);
        assert_eq!(s.extrapolated, 1);
        // before any command the initial state is followed; then it is extrapolated cycle by cycle
        assert!(s.err_angle < 1e-9);
        assert_eq!(p.last_command().q, [0.0, 0.0, 0.0, 1.0]);
        let s = p.step_missing(1);
        assert_eq!((s.extrapolated, s.header.epoch), (1, 2));
        assert!(s.err_angle < 1e-9);
        let expect = exp_rot(&(Vec3::z() * 0.01 * H));
        assert!(attitude_angle(&rot(&p.last_command().q), &expect) < 1e-12);
        assert!(attitude_angle(&rot(&s.q), &exp_rot(&(Vec3::z() * 0.02 * H))) < 1e-9);
    }

    #[test]
    fn bad_config_and_state_are_rejected() {
        let d = PlantConfig::default();
        assert_eq!(d.validate(), Ok(()));
        let cases: Vec<(PlantConfig, &str)> = vec![
            (
                PlantConfig {
                    inertia: [0.0, 1.0, 1.0],
                    ..d
                },
                "inertia[0] = 0",
            ),
            (
                PlantConfig {
                    inertia: [1.0, f64::NAN, 1.0],
                    ..d
                },
                "inertia[1] = NaN",
            ),
            (
                PlantConfig {
                    inertia: [1.0, 1.0, 3.0],
                    ..d
                },
                "violates",
            ),
            (
                PlantConfig {
                    bandwidth: -0.1,
                    ..d
                },
                "bandwidth = -0.1",
            ),
            (
                PlantConfig {
                    bandwidth: f64::INFINITY,
                    ..d
                },
                "bandwidth = inf",
            ),
            (PlantConfig { damping: 0.0, ..d }, "damping = 0"),
            (
                PlantConfig {
                    torque_limit_rwa: [0.5, 0.0, 0.5],
                    ..d
                },
                "torque_limit_rwa[1]",
            ),
            (
                PlantConfig {
                    torque_limit_rcs: [15.0, 15.0, f64::NAN],
                    ..d
                },
                "torque_limit_rcs[2]",
            ),
            (PlantConfig { substeps: 0, ..d }, "substeps = 0"),
            (
                PlantConfig {
                    bandwidth: 50.0,
                    ..d
                },
                "too high for 25 substeps",
            ),
        ];
        for (cfg, want) in cases {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.contains(want), "{msg:?} lacks {want:?}");
            assert!(Plant::new(cfg, [0.0, 0.0, 0.0, 1.0], [0.0; 3]).is_err());
        }
        assert_eq!(
            Plant::new(d, [0.0; 4], [0.0; 3]),
            Err(PlantError::InitialAttitude)
        );
        assert_eq!(
            Plant::new(d, [0.0, 0.0, f64::INFINITY, 1.0], [0.0; 3]),
            Err(PlantError::InitialAttitude)
        );
        assert_eq!(
            Plant::new(d, [0.0, 0.0, 0.0, 1.0], [0.0, f64::NAN, 0.0]),
            Err(PlantError::InitialRate)
        );
        // an unnormalised initial quaternion is normalised
        let p = Plant::new(d, [0.0, 0.0, 0.0, 2.0], [0.0; 3]).unwrap();
        assert_eq!(p.q(), [0.0, 0.0, 0.0, 1.0]);
    }
}
