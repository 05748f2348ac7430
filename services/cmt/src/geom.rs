//! Constraint geometry shared by detection and avoidance: separation, escape axis, closing rate,
//! stopping distance (SPEC §4.1), the timed-cone exit-time estimate (SPEC §4.2), the Q-space form
//! (SPEC §5.4) and the circulation vector.

use cmt_math::{angle_between, rotate_by_rate, to_body, Ellipsoid, Rot, Vec3};

/// A constraint resolved against IVP's vectors at one epoch: the celestial direction and its angular
/// velocity (inertial), and the body vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geo {
    pub c: Vec3,
    pub nu: Vec3,
    pub b: Vec3,
    /// Θ, rad.
    pub half_angle: f64,
}

impl Geo {
    /// Celestial direction `tau` seconds after the epoch (rotation about ν: exact for fixed and
    /// constant-rate vectors, first order across a table knot).
    #[inline]
    pub fn c_at(&self, tau: f64) -> Vec3 {
        rotate_by_rate(&self.c, &self.nu, tau)
    }

    /// Evaluate at attitude `r`, body rate `w`, `tau` seconds after the epoch.
    #[inline]
    pub fn eval(&self, r: &Rot, w: &Vec3, tau: f64) -> Eval {
        let c_b = to_body(r, &self.c_at(tau));
        let nu_b = to_body(r, &self.nu);
        let theta = angle_between(&c_b, &self.b);
        let lambda = escape_axis(&c_b, &self.b);
        let rel = nu_b - w;
        Eval {
            theta,
            lambda,
            closing: rel.dot(&lambda),
            tangential: rel.cross(&c_b).dot(&lambda),
            spin: rel.dot(&c_b),
            c_b,
            w: *w,
            nu_b,
        }
    }

    /// Separation only (cheaper).
    #[inline]
    pub fn theta(&self, r: &Rot, tau: f64) -> f64 {
        angle_between(&to_body(r, &self.c_at(tau)), &self.b)
    }
}

/// A constraint evaluated at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eval {
    /// Separation θ = angle(b, c), rad.
    pub theta: f64,
    /// Escape axis λ = unit(c × b), body axes: rotating about +λ moves b straight away from c.
    pub lambda: Vec3,
    /// Closing rate ω_c = (ν − ω)·λ, rad/s; > 0 closing.
    pub closing: f64,
    /// Speed of the celestial vector around the body vector (along λ, preserving θ to first order),
    /// rad/s.
    pub tangential: f64,
    /// Relative rate (ν − ω) about the celestial vector itself, rad/s: it curves the celestial vector's
    /// path (in body axes) off the great circle, toward or away from the body vector.
    pub spin: f64,
    /// Celestial vector in body axes.
    pub c_b: Vec3,
    /// The body rate and the celestial vector's angular velocity (body axes) evaluated at.
    pub w: Vec3,
    pub nu_b: Vec3,
}

impl Eval {
    /// Stopping distance δ = ½ ω_c² / α for a closing rate, else 0 (SPEC §4.1), with α made
    /// conservative by [`effective_decel`] — and never more than ½ |ν − ω|² / (α·[`DECEL_SAFETY`])
    /// ([design]): braking the whole relative rate stops the pair within that, whatever the geometry.
    /// Beyond 90° the great-circle term of [`Eval::adverse_curvature`] grows as cot θ and drives the
    /// effective deceleration along λ to its 5 % floor near the antipode; a body vector 2 rad outside
    /// a 60° cone was declared imminent that way.
    #[inline]
    pub fn stopping(&self, alpha: f64) -> f64 {
        let along = stopping_distance(self.closing, self.effective_decel(alpha));
        if self.closing <= 0.0 {
            return along;
        }
        let whole = 0.5 * (self.nu_b - self.w).norm_squared() / (alpha * DECEL_SAFETY);
        along.min(whole)
    }

    /// Does braking at `alpha` still carry the body vector into a cone of half-angle `half` (inside
    /// already, or the capped [`Eval::stopping`] distance reaching its edge)? A cone it does not reach
    /// is not entered, whatever the exit-time estimate of a straight 1-D exit would say.
    #[inline]
    pub fn reaches(&self, half: f64, alpha: f64) -> bool {
        self.theta - self.stopping(alpha) < half
    }

    /// The deceleration the separation really sees when `alpha` is applied along λ ([design]): with a
    /// body acceleration α and the relative rate u = ν − ω, the separation obeys
    /// `θ̈ = α·λ + cot θ · v_t² + (u·c) · v_t` (`v_t` = [`Eval::tangential`], `u·c` = [`Eval::spin`]).
    /// The adverse part of the two rate terms ([`Eval::adverse_curvature`]) is subtracted. A further
    /// [`DECEL_SAFETY`] factor covers the escape axis turning while the body-fixed acceleration is held
    /// over a cycle.
    #[inline]
    pub fn effective_decel(&self, alpha: f64) -> f64 {
        ((alpha + self.adverse_curvature()) * DECEL_SAFETY).max(alpha * 0.05)
    }

    /// The part of `θ̈` due to the rate alone that pulls the body vector toward the celestial vector
    /// (≤ 0), rad/s²: the great-circle term `cot θ · v_t²` (adverse beyond 90°) and the off-great-circle
    /// term `(u·c) · v_t` of a relative rate with a component about the celestial vector.
    #[inline]
    pub fn adverse_curvature(&self) -> f64 {
        let geodesic =
            (self.theta.cos() / self.theta.sin().max(1e-6)).min(0.0) * self.tangential.powi(2);
        geodesic + (self.spin * self.tangential).min(0.0)
    }

    /// The largest rate at which an escape along λ can open the separation, rad/s ([design], the `w_max`
    /// of [`exit_time`]): an acceleration along λ leaves the rate's component perpendicular to λ as it
    /// is, so only what that component leaves of the rate ellipsoid is available along λ; the celestial
    /// vector's own motion along λ is subtracted. 0 when nothing is left.
    pub fn exit_rate(&self, rate: &Ellipsoid) -> f64 {
        let w_perp = self.w - self.lambda * self.w.dot(&self.lambda);
        let s = rate
            .max_scale(&self.lambda, &w_perp, 0.0, f64::INFINITY)
            .unwrap_or(0.0);
        (s - self.nu_b.dot(&self.lambda)).max(0.0)
    }

    /// Circulation vector `c_b − b` normalised (SPEC §5.4): rotating about it keeps θ to first order.
    pub fn circulation(&self, b: &Vec3) -> Vec3 {
        let v = self.c_b - b;
        let n = v.norm();
        if n > 1e-12 {
            v / n
        } else {
            self.c_b
        }
    }
}

/// Fraction of the nominal escape deceleration counted on in stopping distances and exit times.
pub const DECEL_SAFETY: f64 = 0.97;

/// δ = ½ ω_c² / α for ω_c > 0, else 0.
#[inline]
pub fn stopping_distance(closing: f64, alpha: f64) -> f64 {
    if closing > 0.0 {
        0.5 * closing * closing / alpha
    } else {
        0.0
    }
}

/// λ = unit(c × b); when c ∥ b any axis ⟂ b serves (deterministic choice).
#[inline]
pub fn escape_axis(c: &Vec3, b: &Vec3) -> Vec3 {
    let x = c.cross(b);
    let n = x.norm();
    if n > 1e-12 {
        x / n
    } else {
        let helper = if b.x.abs() < 0.9 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        b.cross(&helper).normalize()
    }
}

/// Conservative estimate of the time a body vector spends inside a cone of half-angle `big_theta` if the
/// escape acceleration `alpha` is applied from now on (SPEC §4.2): the motion along λ is treated as 1-D —
/// decelerate the closing rate to zero, then accelerate back out with the rate capped at `w_max`.
/// Returns 0 when the cone is not entered.
pub fn exit_time(theta: f64, closing: f64, big_theta: f64, alpha: f64, w_max: f64) -> f64 {
    let inside = theta < big_theta;
    if closing > 0.0 {
        let t_stop = closing / alpha;
        let th_min = theta - 0.5 * closing * closing / alpha;
        if th_min >= big_theta {
            return 0.0;
        }
        let d = big_theta - th_min;
        let t_in_decel = if inside {
            t_stop
        } else {
            (2.0 * d / alpha).sqrt()
        };
        t_in_decel + time_to_cover(d, 0.0, alpha, w_max)
    } else if inside {
        time_to_cover(big_theta - theta, -closing, alpha, w_max)
    } else {
        0.0
    }
}

/// Time to cover distance `d` starting at speed `v0 ≥ 0`, accelerating at `alpha` up to `w_max`.
pub fn time_to_cover(d: f64, v0: f64, alpha: f64, w_max: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    let v0 = v0.min(w_max.max(v0));
    if v0 >= w_max {
        return d / v0;
    }
    let d_acc = (w_max * w_max - v0 * v0) / (2.0 * alpha);
    if d <= d_acc {
        ((v0 * v0 + 2.0 * alpha * d).sqrt() - v0) / alpha
    } else {
        (w_max - v0) / alpha + (d - d_acc) / w_max
    }
}

/// The Q-space quadratic form of SPEC §5.4 at Rodrigues parameters ε: `εᵀUε + 2vᵀε + w`, which equals
/// `(cos θ − cos Θ)/q4²`; the attitude complies iff it is negative.
///
/// The conventions of the form (Rodrigues parameters of the inertial-to-body quaternion) are checked
/// against the direct angle test in the unit tests.
pub fn q_space_form(eps: &Vec3, c: &Vec3, b: &Vec3, big_theta: f64) -> f64 {
    let cb = c.dot(b);
    let cos_t = big_theta.cos();
    let u = c * b.transpose() + b * c.transpose() - nalgebra::Matrix3::identity() * (cb + cos_t);
    let v = b.cross(c);
    (eps.transpose() * u * eps)[(0, 0)] + 2.0 * v.dot(eps) + (cb - cos_t)
}

/// Largest rate along `d` (unit) in ellipsoid `e`.
#[inline]
pub fn max_along(e: &Ellipsoid, d: &Vec3) -> f64 {
    e.max_along(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmt_math::{exp_rot, rot, Ellipsoid, Vec3};
    use proptest::prelude::*;

    #[test]
    fn stopping_distance_is_half_w2_over_a() {
        assert_eq!(stopping_distance(0.02, 0.001), 0.5 * 0.0004 / 0.001);
        assert_eq!(stopping_distance(-0.02, 0.001), 0.0);
        assert_eq!(stopping_distance(0.0, 0.001), 0.0);
    }

    #[test]
    fn stopping_is_capped_near_the_antipode_by_braking_the_whole_rate() {
        // b 0.04 rad from the antipode of c, the pair turning at 5.8 mrad/s, 5 of it round the
        // separation's circle and 3 closing: cot θ·v_t² far exceeds α, and the estimate along
        // λ alone (α_eff at its 5 % floor) is far beyond what braking the whole rate needs
        let th: f64 = 3.1;
        let g = Geo {
            c: Vec3::new(th.cos(), th.sin(), 0.0),
            nu: Vec3::zeros(),
            b: Vec3::x(),
            half_angle: 1.0,
        };
        let r = Rot::identity();
        let alpha = 3.5e-4;
        let lambda = g.eval(&r, &Vec3::zeros(), 0.0).lambda;
        let across = lambda.cross(&Vec3::x()).normalize();
        let w = -lambda * 3e-3 + across * 5e-3;
        let e = g.eval(&r, &w, 0.0);
        assert!(e.closing > 0.0 && e.tangential.abs() > 4e-3, "{e:?}");
        let along = stopping_distance(e.closing, e.effective_decel(alpha));
        let cap = 0.5 * w.norm_squared() / (alpha * DECEL_SAFETY);
        assert!(along > 2.0 * cap, "{along} vs {cap}");
        assert_eq!(e.stopping(alpha), cap);
        // where the curvature term does not raise it (θ < 90°) the SPEC §4.1 estimate stands
        let near = Geo {
            c: Vec3::new(0.5f64.cos(), 0.5f64.sin(), 0.0),
            ..g
        };
        let l = near.eval(&r, &Vec3::zeros(), 0.0).lambda;
        let w = -l * 3e-3 + l.cross(&Vec3::x()).normalize() * 5e-3;
        let e = near.eval(&r, &w, 0.0);
        assert!(e.closing > 0.0 && e.adverse_curvature() == 0.0, "{e:?}");
        assert_eq!(
            e.stopping(alpha),
            stopping_distance(e.closing, e.effective_decel(alpha))
        );
    }

    #[test]
    fn rotation_about_lambda_moves_b_straight_away() {
        let g = Geo {
            c: Vec3::z(),
            nu: Vec3::zeros(),
            b: Vec3::new(0.3, 0.2, 0.9).normalize(),
            half_angle: 0.3,
        };
        let r = Rot::identity();
        let e = g.eval(&r, &Vec3::zeros(), 0.0);
        let d = 1e-4;
        let r2 = r * exp_rot(&(e.lambda * d));
        let th2 = g.theta(&r2, 0.0);
        assert!((th2 - e.theta - d).abs() < 1e-10);
        // and the closing rate of a S/C rate +λ is -1 (moving away)
        let e2 = g.eval(&r, &e.lambda, 0.0);
        assert!((e2.closing + 1.0).abs() < 1e-12);
    }

    #[test]
    fn closing_rate_matches_finite_difference_with_moving_celestial() {
        let g = Geo {
            c: Vec3::new(0.1, 0.2, 1.0).normalize(),
            nu: Vec3::new(0.0, 0.003, 0.001),
            b: Vec3::new(0.5, -0.1, 0.8).normalize(),
            half_angle: 0.3,
        };
        let r = rot(&[0.1, 0.2, -0.1, 0.97]);
        let w = Vec3::new(0.002, -0.004, 0.001);
        let e = g.eval(&r, &w, 0.0);
        let h = 1e-3;
        let (r2, _) = cmt_math::propagate(&r, &w, &Vec3::zeros(), h);
        let fd = (g.theta(&r2, h) - e.theta) / h;
        assert!(
            (fd + e.closing).abs() < 1e-7,
            "dθ/dt {fd} vs -ω_c {}",
            -e.closing
        );
    }

    #[test]
    fn exit_rate_is_what_the_perpendicular_rate_leaves() {
        let rate = Ellipsoid::new([1.0, 1.0, 1.0]);
        let g = Geo {
            c: Vec3::z(),
            nu: Vec3::zeros(),
            b: Vec3::x(),
            half_angle: 0.3,
        };
        // λ = unit(c × b) = ŷ
        let e = g.eval(&Rot::identity(), &Vec3::zeros(), 0.0);
        assert!((e.lambda - Vec3::y()).norm() < 1e-15);
        assert!((e.exit_rate(&rate) - 1.0).abs() < 1e-11);
        // a perpendicular rate of 0.6 leaves 0.8 along λ, whatever the rate along λ already is
        for w_l in [-0.5, 0.0, 0.3] {
            let e = g.eval(&Rot::identity(), &Vec3::new(0.6, w_l, 0.0), 0.0);
            assert!((e.exit_rate(&rate) - 0.8).abs() < 1e-11, "{w_l}");
        }
        // a perpendicular rate on the surface leaves nothing
        let e = g.eval(&Rot::identity(), &Vec3::new(0.0, 0.0, 1.0), 0.0);
        assert!(e.exit_rate(&rate) < 1e-5);
        // the celestial vector's own motion along λ is subtracted
        let g2 = Geo {
            nu: Vec3::y() * 0.1,
            ..g
        };
        let e = g2.eval(&Rot::identity(), &Vec3::zeros(), 0.0);
        assert!((e.exit_rate(&rate) - 0.9).abs() < 1e-11);
    }

    #[test]
    fn exit_time_cases() {
        let (th, a, w) = (0.5, 1e-3, 0.01);
        // moving away outside: never enters
        assert_eq!(exit_time(0.6, -0.01, th, a, w), 0.0);
        // closing but stops outside
        assert_eq!(exit_time(0.6, 0.01, th, a, w), 0.0); // δ = 0.05 < 0.1
                                                         // closing and penetrates by d: time in = 2 sqrt(2d/a) (no rate cap reached)
        let d = 0.5 * 0.01f64.powi(2) / a - 0.05; // δ − (θ − Θ)
        let t = exit_time(0.55, 0.01, th, a, 1.0);
        assert!((t - 2.0 * (2.0 * d / a).sqrt()).abs() < 1e-9);
        // inside at rest: time out from rest
        let t = exit_time(0.49, 0.0, th, a, 1.0);
        assert!((t - (2.0 * 0.01 / a).sqrt()).abs() < 1e-12);
        // rate cap lengthens the time
        assert!(exit_time(0.3, 0.0, th, a, 0.001) > exit_time(0.3, 0.0, th, a, 1.0));
    }

    proptest! {
        #[test]
        fn q_space_form_equals_angle_test(
            q in prop::array::uniform4(-1.0f64..1.0),
            c in prop::array::uniform3(-1.0f64..1.0),
            b in prop::array::uniform3(-1.0f64..1.0),
            th in 0.05f64..3.0) {
            let nq = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            prop_assume!(nq > 0.1 && (q[3] / nq).abs() > 0.05);
            let q = [q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq];
            let c = Vec3::new(c[0], c[1], c[2]);
            let b = Vec3::new(b[0], b[1], b[2]);
            prop_assume!(c.norm() > 0.1 && b.norm() > 0.1);
            let (c, b) = (c.normalize(), b.normalize());
            let eps = Vec3::new(q[0], q[1], q[2]) / q[3];
            let form = q_space_form(&eps, &c, &b, th);
            let cos_theta = to_body(&rot(&q), &c).dot(&b);
            let expect = (cos_theta - th.cos()) / (q[3] * q[3]);
            prop_assert!((form - expect).abs() < 1e-9 * (1.0 + expect.abs()), "{form} vs {expect}");
        }

        /// The second derivative of the separation behind [`Eval::effective_decel`]:
        /// `θ̈ = α·λ + cot θ · v_t² + (u·c) · v_t` (fixed celestial vector), against a central
        /// difference of the propagated attitude.
        #[test]
        fn separation_second_derivative_matches_the_model(
            q in prop::array::uniform3(-3.0f64..3.0),
            c in prop::array::uniform3(-1.0f64..1.0),
            b in prop::array::uniform3(-1.0f64..1.0),
            w in prop::array::uniform3(-0.03f64..0.03),
            a in prop::array::uniform3(-1e-3f64..1e-3)) {
            let (c, b) = (Vec3::new(c[0], c[1], c[2]), Vec3::new(b[0], b[1], b[2]));
            prop_assume!(c.norm() > 0.1 && b.norm() > 0.1);
            let g = Geo { c: c.normalize(), nu: Vec3::zeros(), b: b.normalize(), half_angle: 0.3 };
            let r = exp_rot(&Vec3::new(q[0], q[1], q[2]));
            let (w, a) = (Vec3::new(w[0], w[1], w[2]), Vec3::new(a[0], a[1], a[2]));
            let e = g.eval(&r, &w, 0.0);
            prop_assume!(e.theta > 0.1 && e.theta < 3.0);
            let h = 1e-3;
            let th = |dt: f64| g.theta(&cmt_math::propagate_n(&r, &w, &a, dt, 8).0, 0.0);
            let fd = (th(h) - 2.0 * e.theta + th(-h)) / (h * h);
            let model = a.dot(&e.lambda)
                + e.theta.cos() / e.theta.sin() * e.tangential.powi(2)
                + e.spin * e.tangential;
            prop_assert!((fd - model).abs() < 1e-7, "finite difference {fd:e} vs model {model:e}");
            prop_assert!(e.adverse_curvature() <= 0.0);
        }

        #[test]
        fn exit_time_upper_bounds_1d_simulation(
            theta in 0.0f64..1.0, closing in -0.02f64..0.02, big in 0.1f64..0.9,
            alpha in 1e-4f64..1e-2, wmax in 1e-3f64..0.05) {
            // simulate the 1-D escape finely and compare
            let est = exit_time(theta, closing, big, alpha, wmax);
            let (mut x, mut v, dt) = (theta, -closing, 1e-3);
            let mut t_in = 0.0;
            for _ in 0..2_000_000 {
                if x < big { t_in += dt; }
                if v >= 0.0 && x >= big { break; }
                v = (v + alpha * dt).min(wmax.max(-closing));
                x += v * dt;
            }
            prop_assert!(t_in <= est + 0.01, "sim {t_in} > est {est}");
        }
    }
}
