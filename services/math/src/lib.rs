//! Attitude conventions and kinematics of SPEC §2, and the ellipsoid geometry of SPEC §3.3.
//!
//! Messages carry quaternions as `[q1, q2, q3, q4]` (vector part first, inertial-to-body, `x_b = A(q) x_i`).
//! Internally we work with the nalgebra [`Rot`] built from `Quaternion::new(q4, q1, q2, q3)`, which is the
//! **body-to-inertial** rotation (`x_i = r * x_b`). Body rates advance it as `r(t+dt) = r(t) · exp(ω dt)`.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

pub type Vec3 = Vector3<f64>;
/// Body-to-inertial rotation.
pub type Rot = UnitQuaternion<f64>;

/// Message quaternion → body-to-inertial rotation (normalised).
pub fn rot(q: &[f64; 4]) -> Rot {
    UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]))
}

/// Message quaternion → body-to-inertial rotation as it is, not renormalised: the inverse of [`quat`]
/// bit for bit, for a quaternion that came from a [`Rot`] (a checkpoint's). `None` unless it is finite
/// and of unit norm within 1e-9.
pub fn rot_exact(q: &[f64; 4]) -> Option<Rot> {
    let q = Quaternion::new(q[3], q[0], q[1], q[2]);
    let n = q.norm();
    (n.is_finite() && (n - 1.0).abs() <= 1e-9).then(|| UnitQuaternion::new_unchecked(q))
}

/// Body-to-inertial rotation → message quaternion. No sign canonicalisation: a propagated path stays
/// continuous.
pub fn quat(r: &Rot) -> [f64; 4] {
    let q = r.quaternion();
    [q.i, q.j, q.k, q.w]
}

pub fn v3(a: &[f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

pub fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Inertial vector expressed in body axes.
#[inline]
pub fn to_body(r: &Rot, v_i: &Vec3) -> Vec3 {
    r.inverse_transform_vector(v_i)
}

/// Body vector expressed in inertial axes.
#[inline]
pub fn to_inertial(r: &Rot, v_b: &Vec3) -> Vec3 {
    r.transform_vector(v_b)
}

/// The attitude matrix `A(q) = (q4² − |q_v|²) I + 2 q_v q_vᵀ − 2 q4 [q_v×]` written out as in SPEC §2
/// (independent of nalgebra's rotation code; used to cross-check it).
pub fn attitude_matrix(q: &[f64; 4]) -> Matrix3<f64> {
    let v = Vec3::new(q[0], q[1], q[2]);
    let q4 = q[3];
    let x = v.cross_matrix();
    Matrix3::identity() * (q4 * q4 - v.dot(&v)) + v * v.transpose() * 2.0 - x * (2.0 * q4)
}

/// Quaternion product in the message convention: `A(p ⊗ q) = A(p) A(q)`.
pub fn qmul(p: &[f64; 4], q: &[f64; 4]) -> [f64; 4] {
    quat(&(rot(q) * rot(p)))
}

/// Conjugate in the message convention.
pub fn qconj(q: &[f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

/// Error rotation from `r` to `g` in body axes of `r` (`δq = q_g ⊗ q*`), as a rotation.
#[inline]
pub fn error_rot(r: &Rot, g: &Rot) -> Rot {
    r.inverse() * g
}

/// `vec(q_g ⊗ q*)` with the scalar part made non-negative: `sin(φ/2)·axis` for the short way, body axes of `r`.
pub fn error_vec(r: &Rot, g: &Rot) -> Vec3 {
    let e = error_rot(r, g);
    let q = e.quaternion();
    let v = Vec3::new(q.i, q.j, q.k);
    if q.w < 0.0 {
        -v
    } else {
        v
    }
}

/// Angle between two attitudes, rad, in [0, π].
pub fn attitude_angle(r: &Rot, g: &Rot) -> f64 {
    error_rot(r, g).angle()
}

/// Angle between two vectors of any length, rad, accurate near 0 and π.
#[inline]
pub fn angle_between(a: &Vec3, b: &Vec3) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Rotate `v` about the axis `nu` (a rate vector) by the angle `|nu|·dt` (Rodrigues).
pub fn rotate_by_rate(v: &Vec3, nu: &Vec3, dt: f64) -> Vec3 {
    let n = nu.norm();
    if n == 0.0 || dt == 0.0 {
        return *v;
    }
    let k = nu / n;
    let th = n * dt;
    let (s, c) = th.sin_cos();
    v * c + k.cross(v) * s + k * (k.dot(v) * (1.0 - c))
}

/// `exp` of a body rotation vector: the rotation by `|phi|` about `phi`.
pub fn exp_rot(phi: &Vec3) -> Rot {
    UnitQuaternion::from_scaled_axis(*phi)
}

/// RK4 sub-steps per [`propagate`] call. Two steps of 62.5 ms keep the quadrature error of a 125 ms step
/// at rates below 1 rad/s far under 1e-12 rad.
pub const RK4_SUBSTEPS: usize = 2;

/// Advance attitude and body rate over `dt` with constant body acceleration `a`:
/// `ṙ = ½ r ⊗ (0, ω(t))`, `ω(t) = ω + a t`, integrated by classical RK4 (4th order).
pub fn propagate(r: &Rot, w: &Vec3, a: &Vec3, dt: f64) -> (Rot, Vec3) {
    propagate_n(r, w, a, dt, RK4_SUBSTEPS)
}

/// [`propagate`] with an explicit number of RK4 sub-steps.
pub fn propagate_n(r: &Rot, w: &Vec3, a: &Vec3, dt: f64, steps: usize) -> (Rot, Vec3) {
    let steps = steps.max(1);
    let h = dt / steps as f64;
    let mut q = *r.quaternion();
    let mut w0 = *w;
    let mut i = 0usize;
    let f = |q: &Quaternion<f64>, w: &Vec3| -> Quaternion<f64> {
        q * Quaternion::from_parts(0.0, *w) * 0.5
    };
    for _ in 0..steps {
        i += 1;
        let wm = w + a * (h * (i as f64 - 0.5));
        // the end rate is formed from the start rate in one step, so it equals `w + a·dt` exactly
        let we = if i == steps {
            w + a * dt
        } else {
            w + a * (h * i as f64)
        };
        let k1 = f(&q, &w0);
        let k2 = f(&(q + k1 * (h * 0.5)), &wm);
        let k3 = f(&(q + k2 * (h * 0.5)), &wm);
        let k4 = f(&(q + k3 * h), &we);
        q += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        q = q.normalize();
        w0 = we;
    }
    (UnitQuaternion::new_unchecked(q), w0)
}

/// Relative amount by which points put "on the surface" are moved inside, so rounding never leaves them
/// a few ulps outside (1e-12: far below any physical meaning).
pub const SURFACE_SHAVE: f64 = 1e-12;

/// A S/C-fixed ellipsoid with semi-axes `s` (all > 0): `x` is inside when `Σ (x_i/s_i)² ≤ 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid {
    pub s: Vec3,
}

impl Ellipsoid {
    pub fn new(s: [f64; 3]) -> Ellipsoid {
        Ellipsoid { s: v3(&s) }
    }

    /// The ellipsoid norm `sqrt(Σ (x_i/s_i)²)`; 1.0 on the surface.
    #[inline]
    pub fn norm(&self, x: &Vec3) -> f64 {
        x.component_div(&self.s).norm()
    }

    #[inline]
    pub fn contains(&self, x: &Vec3) -> bool {
        self.norm(x) <= 1.0
    }

    /// Largest magnitude along unit direction `d`: `1 / sqrt(Σ (d_i/s_i)²)`, shaved by [`SURFACE_SHAVE`]
    /// so that `d · max_along(d)` is inside despite rounding.
    #[inline]
    pub fn max_along(&self, d: &Vec3) -> f64 {
        let n = self.norm(d);
        if n > 0.0 {
            (1.0 - SURFACE_SHAVE) / n
        } else {
            0.0
        }
    }

    /// Smallest semi-axis.
    pub fn min_axis(&self) -> f64 {
        self.s.x.min(self.s.y).min(self.s.z)
    }

    /// `x` scaled down onto the surface (shaved by [`SURFACE_SHAVE`]) if outside; unchanged inside.
    pub fn limit(&self, x: &Vec3) -> Vec3 {
        let n = self.norm(x);
        if n > 1.0 {
            x * ((1.0 - SURFACE_SHAVE) / n)
        } else {
            *x
        }
    }

    /// The largest `s ∈ [lo, hi]` with `‖p·s + c‖ ≤ 1`, if any: the quadratic of SPEC §5.6.
    pub fn max_scale(&self, p: &Vec3, c: &Vec3, lo: f64, hi: f64) -> Option<f64> {
        let pp = p.component_div(&self.s);
        let cc = c.component_div(&self.s);
        let qa = pp.dot(&pp);
        let qb = 2.0 * pp.dot(&cc);
        let qc = cc.dot(&cc) - 1.0;
        if qa <= 0.0 {
            return if qc <= 0.0 { Some(hi) } else { None };
        }
        let disc = qb * qb - 4.0 * qa * qc;
        if disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        // numerically stable roots
        let t = -0.5 * (qb + qb.signum() * sq);
        let (mut r1, mut r2) = if t != 0.0 {
            (t / qa, qc / t)
        } else {
            (-sq / (2.0 * qa), sq / (2.0 * qa))
        };
        if r1 > r2 {
            core::mem::swap(&mut r1, &mut r2);
        }
        let s = r2.min(hi);
        if s >= r1.max(lo) {
            Some(s)
        } else {
            None
        }
    }
}

/// One 125 ms step of CMT's kinematic extrapolation (SPEC §5.7): the acceleration is limited to the
/// acceleration ellipsoid and, if the rate at the end of the step would leave the rate ellipsoid, replaced
/// by the one whose end rate is that rate pulled radially back onto the surface (so the turning part of an
/// acceleration survives at the rate limit), limited again to the acceleration ellipsoid; the end rate
/// stays inside the rate ellipsoid (the rate is linear in time
/// over the step and the ellipsoid convex, so the rate is inside all along). A rate already outside (after a
/// ground command shrank the ellipsoid) is brought back radially, as fast as `accel` allows.
/// Returns the new attitude and rate, the acceleration actually applied, and whether it was shortened.
pub fn step_limited(
    r: &Rot,
    w: &Vec3,
    a: &Vec3,
    dt: f64,
    rate: &Ellipsoid,
    accel: &Ellipsoid,
) -> (Rot, Vec3, Vec3, bool) {
    // an acceleration planned under larger limits (a controller switch, a resize) is first brought onto
    // the active acceleration ellipsoid
    let a_in = accel.limit(a);
    let a = &a_in;
    let end = w + a * dt;
    let (a_eff, clipped) = if rate.contains(&end) {
        (*a, false)
    } else if rate.contains(w) {
        // the end rate pulled radially back onto the rate surface (keeping its direction): the part of
        // the acceleration that turns the rate survives when the rate already is on the surface, where
        // scaling the whole acceleration down would leave nothing (an escape at the rate limit)
        let mut a_s = accel.limit(&((rate.limit(&end) - w) / dt));
        // the end rate is a convex combination of `w` and a surface point; a rounding error can leave it
        // just outside: shave
        let mut k = 0;
        while !rate.contains(&(w + a_s * dt)) && k < 60 {
            a_s *= 1.0 - 1e-12 * (1u64 << k.min(40)) as f64;
            k += 1;
        }
        if !rate.contains(&(w + a_s * dt)) {
            a_s = Vec3::zeros();
        }
        (a_s, true)
    } else {
        let n = rate.norm(w);
        let target = w / n;
        (accel.limit(&((target - w) / dt)), true)
    };
    let (r2, w2) = propagate(r, w, &a_eff, dt);
    (r2, w2, a_eff, clipped)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit_q(v: [f64; 4]) -> [f64; 4] {
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        [v[0] / n, v[1] / n, v[2] / n, v[3] / n]
    }

    #[test]
    fn spec_test_vector() {
        // SPEC §2: q = [0, 0, sin 45°, cos 45°] maps inertial [1,0,0] to body [0,-1,0]
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let q = [0.0, 0.0, s, s];
        let xb = attitude_matrix(&q) * Vec3::x();
        assert!((xb - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-15);
        let xb2 = to_body(&rot(&q), &Vec3::x());
        assert!((xb2 - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn error_vector_is_sin_half_axis_in_body() {
        // current: identity; goal: 60° about body z
        let r = Rot::identity();
        let g = exp_rot(&(Vec3::z() * 60f64.to_radians()));
        let e = error_vec(&r, &g);
        assert!((e - Vec3::z() * 30f64.to_radians().sin()).norm() < 1e-14);
    }

    #[test]
    fn propagation_matches_closed_form_for_constant_rate() {
        let r0 = rot(&unit_q([0.1, -0.2, 0.3, 0.9]));
        let w = Vec3::new(0.01, -0.02, 0.015);
        let (r1, w1) = propagate(&r0, &w, &Vec3::zeros(), 0.125);
        let exact = r0 * exp_rot(&(w * 0.125));
        assert!(attitude_angle(&r1, &exact) < 1e-14);
        assert_eq!(w1, w);
    }

    #[test]
    fn propagation_with_accel_is_fourth_order() {
        // fixed-axis spin-up has the closed form angle = w t + a t²/2
        let r0 = Rot::identity();
        let w = Vec3::z() * 0.02;
        let a = Vec3::z() * 0.003;
        let (r1, _) = propagate_n(&r0, &w, &a, 2.0, 16);
        let exact = exp_rot(&(Vec3::z() * (0.02 * 2.0 + 0.5 * 0.003 * 4.0)));
        assert!(attitude_angle(&r1, &exact) < 1e-14);
        // off-axis: halving the step cuts the error by ~16
        let w = Vec3::new(0.3, -0.1, 0.2);
        let a = Vec3::new(-0.05, 0.08, 0.02);
        let fine = propagate_n(&r0, &w, &a, 4.0, 4096).0;
        let e1 = attitude_angle(&propagate_n(&r0, &w, &a, 4.0, 8).0, &fine);
        let e2 = attitude_angle(&propagate_n(&r0, &w, &a, 4.0, 16).0, &fine);
        assert!(e1 > 0.0 && e2 > 0.0);
        let ratio = e1 / e2;
        assert!(ratio > 12.0 && ratio < 20.0, "ratio {ratio}");
    }

    #[test]
    fn ellipsoid_max_along_lands_on_surface() {
        let e = Ellipsoid::new([1.0, 2.0, 3.0]);
        let d = Vec3::new(1.0, 1.0, 1.0).normalize();
        let m = e.max_along(&d);
        assert!((e.norm(&(d * m)) - 1.0).abs() < 1e-11);
        assert!(e.norm(&(d * m)) <= 1.0);
        assert_eq!(e.min_axis(), 1.0);
    }

    proptest! {
        #[test]
        fn qmul_composes_like_attitude_matrices(
            a in prop::array::uniform4(-1.0f64..1.0), b in prop::array::uniform4(-1.0f64..1.0)) {
            prop_assume!(a.iter().map(|x| x*x).sum::<f64>() > 0.01);
            prop_assume!(b.iter().map(|x| x*x).sum::<f64>() > 0.01);
            let (p, q) = (unit_q(a), unit_q(b));
            let lhs = attitude_matrix(&qmul(&p, &q));
            let rhs = attitude_matrix(&p) * attitude_matrix(&q);
            prop_assert!((lhs - rhs).norm() < 1e-12);
            // and nalgebra's rotation agrees with A(q)
            let v = Vec3::new(0.3, -0.5, 0.8);
            prop_assert!((to_body(&rot(&p), &v) - attitude_matrix(&p) * v).norm() < 1e-12);
        }

        #[test]
        fn max_scale_is_on_the_surface(
            s in prop::array::uniform3(0.1f64..2.0),
            p in prop::array::uniform3(-3.0f64..3.0),
            c in prop::array::uniform3(-0.5f64..0.5)) {
            let e = Ellipsoid::new(s);
            let (p, c) = (v3(&p), v3(&c) * 0.1);
            prop_assume!(e.contains(&c));
            let k = e.max_scale(&p, &c, 0.0, 1e9).unwrap();
            let n = e.norm(&(p * k + c));
            prop_assert!((n - 1.0).abs() < 1e-9, "norm {}", n);
        }

        #[test]
        fn limited_step_keeps_rate_inside(
            w in prop::array::uniform3(-0.01f64..0.01),
            a in prop::array::uniform3(-1.0f64..1.0)) {
            let re = Ellipsoid::new([0.013, 0.013, 0.017]);
            let ae = Ellipsoid::new([1.0, 1.0, 1.0]);
            let w = re.limit(&v3(&w));
            let (_, w2, a_eff, _) = step_limited(&Rot::identity(), &w, &v3(&a), 0.125, &re, &ae);
            prop_assert!(re.norm(&w2) <= 1.0);
            prop_assert!(ae.norm(&a_eff) <= 1.0);
        }

        /// At the rate limit, an acceleration that would push the rate out still turns it: the applied
        /// acceleration keeps a positive share of the commanded one's component across the rate (an
        /// escape at the rate limit must not be reduced to nothing). The end rate is pulled radially
        /// back onto the surface, so the share is exact across the rate's direction; an earlier form of
        /// this test measured it across the surface normal instead, which on an anisotropic ellipsoid is
        /// not along the rate, and a random input (w ∥ a in the x–z plane) showed that claim false.
        #[test]
        fn limited_step_at_the_rate_limit_keeps_turning(
            w in prop::array::uniform3(-1.0f64..1.0),
            a in prop::array::uniform3(-1.0f64..1.0)) {
            let re = Ellipsoid::new([0.013, 0.013, 0.017]);
            let ae = Ellipsoid::new([3.5e-4, 3.5e-4, 7e-4]);
            let w = v3(&w);
            prop_assume!(w.norm() > 0.1);
            // on the surface (shaved inside)
            let w = w * (re.max_along(&w.normalize()) / w.norm());
            let a = ae.limit(&(v3(&a) * 7e-4));
            // the surface normal at w, and a's part across the rate
            let nrm = w.component_div(&re.s).component_div(&re.s).normalize();
            let u = w.normalize();
            let across = a - u * a.dot(&u);
            prop_assume!(a.dot(&nrm) > 0.0 && across.norm() > 0.2 * a.norm());
            let (_, w2, a_eff, clipped) = step_limited(&Rot::identity(), &w, &a, 0.125, &re, &ae);
            prop_assert!(re.contains(&w2));
            if clipped {
                prop_assert!(a_eff.dot(&across) > 0.0, "a_eff {:?} across {:?}", a_eff, across);
            }
        }
    }

    #[test]
    fn escape_at_the_rate_limit_is_not_zeroed() {
        // the state of campaign case 7353 (tests/data/campaign_findings): rate on the RCS surface,
        // escape acceleration with an outward component; before the fix the applied acceleration was 0
        let d = std::f64::consts::PI / 180.0;
        let re = Ellipsoid::new([0.75 * d, 0.75 * d, 1.0 * d]);
        let ae = Ellipsoid::new([0.02 * d, 0.02 * d, 0.04 * d]);
        let w = Vec3::new(0.011248895207, 0.0011270094395, 0.0087979295514);
        let w = w * (re.max_along(&w.normalize()) / w.norm());
        let a = Vec3::new(0.000227, -0.0001297, -0.0004626);
        let (_, w2, a_eff, clipped) = step_limited(&Rot::identity(), &w, &a, 0.125, &re, &ae);
        assert!(clipped && re.contains(&w2));
        assert!(a_eff.norm() > 0.3 * ae.limit(&a).norm(), "a_eff {a_eff:?}");
        assert!(a_eff.dot(&a) > 0.0);
    }
}
