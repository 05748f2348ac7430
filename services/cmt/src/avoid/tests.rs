//! Unit tests of avoidance against analytic results: the accumulator rule, the ellipsoid clipping of
//! SPEC §5.6, the stability boundary of the approach law (SPEC §5.5) and the goal iteration (SPEC §5.2).

use super::*;
use crate::escape::*;
use crate::geom::{exit_time, time_to_cover};
use cmt_math::{angle_between, step_limited, to_body, to_inertial};
use ipc_types::{
    AttitudeState, ConstraintRuntime, Controller, Ellipsoids, Limits, VectorSet, AVOID_PERIOD_S,
    DETECT_PERIOD_S,
};
use proptest::prelude::*;

const DT: f64 = DETECT_PERIOD_S;

// ---------------------------------------------------------------------------------------------------
// accumulator (SPEC §4.2)

#[test]
fn accumulate_adds_inside_decays_outside_and_stops_at_zero() {
    // inside: +Δt; outside: −RΔt (all exact in binary)
    assert_eq!(accumulate(1.0, true, 0.5, DT), 1.125);
    assert_eq!(accumulate(1.0, false, 0.5, DT), 0.9375);
    // the decay never goes below zero
    assert_eq!(accumulate(0.03, false, 0.5, DT), 0.0);
    assert_eq!(accumulate(0.0, false, 2.0, DT), 0.0);
    assert_eq!(accumulate(0.0, false, 0.0, DT), 0.0);
    // R = 0: no credit back
    assert_eq!(accumulate(7.0, false, 0.0, DT), 7.0);
    // deliberately not clamped at T (an overrun of the CMT accumulator must show in telemetry; the
    // predicted accumulator is clamped to [0, T] by detection, see tests/detection_unit.rs)
    assert_eq!(accumulate(40.0, true, 1.0, DT), 40.125);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Against the closed-form rule over a random inside/outside history: never negative, +Δt inside,
    /// max(0, t − RΔt) outside.
    #[test]
    fn accumulate_matches_rule_over_random_history(
        inside in prop::collection::vec(any::<bool>(), 1..400),
        decay in 0.0f64..3.0,
        t0 in 0.0f64..50.0,
    ) {
        let mut t = t0;
        for &i in &inside {
            let next = accumulate(t, i, decay, DT);
            prop_assert!(next >= 0.0);
            if i {
                prop_assert_eq!(next, t + DT);
            } else {
                prop_assert_eq!(next, (t - decay * DT).max(0.0));
                prop_assert!(next <= t);
            }
            t = next;
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// acceleration command (SPEC §5.6)

#[test]
fn accel_command_analytic_cases() {
    let unit = Ellipsoid::new([1.0, 1.0, 1.0]);
    // inside: returned unchanged
    let a = accel_command(&Vec3::new(0.2, 0.0, 0.0), &Vec3::zeros(), 2.0, &unit);
    assert_eq!(a, Vec3::new(0.1, 0.0, 0.0));
    // from rest toward ω_p = 10 x̂ over Δ = 2 s: α would be 5 x̂; ω_p is scaled by s = 0.2 so α = x̂
    let a = accel_command(&Vec3::new(10.0, 0.0, 0.0), &Vec3::zeros(), 2.0, &unit);
    assert!((a - Vec3::x()).norm() < 1e-11, "{a:?}");
    // non-zero current rate: w = ŷ, ω_p = 4 x̂, Δ = 1: |s·4x̂ − ŷ| = 1 only at s = 0 -> α = −ŷ,
    // the rate comes to rest (parallel to ω_p, trivially)
    let a = accel_command(&Vec3::new(4.0, 0.0, 0.0), &Vec3::y(), 1.0, &unit);
    assert!((a + Vec3::y()).norm() < 1e-11, "{a:?}");
    // no scale exists: w = 10 ŷ is too far from the line of ω_p; α itself is shortened
    let w = Vec3::new(0.0, 10.0, 0.0);
    let wp = Vec3::new(1.0, 0.0, 0.0);
    let a = accel_command(&wp, &w, 1.0, &unit);
    let raw = (wp - w).normalize();
    assert!((a - raw).norm() < 1e-11, "{a:?}");
    // anisotropic ellipsoid: from rest toward 1 rad/s about z with A_z = 0.04: α_z = 0.04 (on surface)
    let e = Ellipsoid::new([0.02, 0.02, 0.04]);
    let a = accel_command(&Vec3::new(0.0, 0.0, 1.0), &Vec3::zeros(), 2.0, &e);
    assert!((a - Vec3::new(0.0, 0.0, 0.04)).norm() < 1e-13, "{a:?}");
}

/// Does the segment `{(s ω_p − w)/Δ : s ∈ [0, 1]}` meet the ellipsoid, and where is its closest point?
/// (Independent of `Ellipsoid::max_scale`: the minimum of a convex quadratic on an interval.)
fn segment_min(e: &Ellipsoid, w_p: &Vec3, w: &Vec3, dt: f64) -> (f64, f64) {
    let p = (w_p / dt).component_div(&e.s);
    let c = (-w / dt).component_div(&e.s);
    let pp = p.dot(&p);
    let s = if pp > 0.0 {
        (-p.dot(&c) / pp).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (s, (p * s + c).norm())
}

fn vec3_in(r: f64) -> impl Strategy<Value = Vec3> {
    prop::array::uniform3(-r..r).prop_map(|a| Vec3::new(a[0], a[1], a[2]))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, ..ProptestConfig::default() })]

    /// SPEC §5.6: unclipped commands are exact; clipped ones land on the ellipsoid surface; when a scale
    /// of ω_p exists the new rate w + αΔ keeps ω_p's direction (and is no longer than ω_p), else α keeps
    /// its own direction.
    #[test]
    fn accel_command_clips_onto_the_surface(
        axes in prop::array::uniform3(0.01f64..1.0),
        w_p in vec3_in(2.0),
        w in vec3_in(1.0),
        dt in prop_oneof![Just(AVOID_PERIOD_S), 0.1f64..4.0],
    ) {
        let e = Ellipsoid::new(axes);
        let raw = (w_p - w) / dt;
        let a = accel_command(&w_p, &w, dt, &e);
        let n = e.norm(&a);
        prop_assert!(n <= 1.0 + 1e-12, "outside: norm {}", n);
        if e.contains(&raw) {
            prop_assert_eq!(a, raw);
            return Ok(());
        }
        prop_assert!((n - 1.0).abs() < 1e-9, "clipped but not on the surface: norm {}", n);
        let (s_min, d_min) = segment_min(&e, &w_p, &w, dt);
        let w_new = w + a * dt;
        // rounding scale: the rates involved
        let tol = 1e-9 * (w_p.norm() + w.norm() + a.norm() * dt);
        if d_min < 1.0 - 1e-9 {
            // the "scale ω_p" branch: w + αΔ = s·ω_p, s ∈ [0, 1), the largest such s
            let u = w_p.normalize();
            prop_assert!(w_new.cross(&u).norm() <= tol,
                "new rate {:?} not parallel to ω_p {:?} (off-axis {:e})", w_new, w_p, w_new.cross(&u).norm());
            let s = w_new.dot(&w_p) / w_p.norm_squared();
            prop_assert!((-1e-9..1.0).contains(&s), "scale {} outside [0, 1)", s);
            prop_assert!(s >= s_min - 1e-9, "scale {} is not the largest (closest point at {})", s, s_min);
            prop_assert!(w_new.norm() <= w_p.norm() + tol);
        } else if d_min > 1.0 + 1e-9 {
            // no scale exists: α itself is shortened onto the surface
            let k = a.dot(&raw) / raw.norm_squared();
            prop_assert!(k > 0.0 && k < 1.0, "factor {}", k);
            prop_assert!((a - raw * k).norm() <= 1e-12 * raw.norm(), "α {:?} not along {:?}", a, raw);
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// approach law in closed loop (SPEC §5.5)

/// Ellipsoids so large that nothing clips.
fn huge_limits() -> Limits {
    let set = Ellipsoids {
        rate: [1e3; 3],
        accel: [1e4; 3],
    };
    Limits {
        rwa: set,
        rcs: set,
        active: Controller::Rcs.code(),
        _pad: 0,
    }
}

/// Run avoidance (no constraints, so Clear with the approach law every cycle) in closed loop toward a fixed
/// goal at rest, mirroring the detection pipeline: the request released at epoch `k` carries CMT's state
/// at `k` and the acceleration in force until `k + 16`; detection propagates 16 steps of 125 ms with that
/// acceleration ([`step_limited`]), then switches to the result. Returns the goal error after every cycle.
fn approach_loop(k_gain: f64, phi0: f64, cycles: usize) -> Vec<f64> {
    // the paper's law alone
    approach_loop_with(k_gain, 0.0, phi0, cycles)
}

/// [`approach_loop`] with the final-approach gain `approach_gain` on top of the paper's law.
fn approach_loop_with(k_gain: f64, approach_gain: f64, phi0: f64, cycles: usize) -> Vec<f64> {
    let limits = huge_limits();
    let rate = Ellipsoid::new(limits.rcs.rate);
    let accel = Ellipsoid::new(limits.rcs.accel);
    // CmtParams built directly: table::set_param refuses K with KΔ ≥ 4
    let params = CmtParams {
        k_gain,
        approach_gain,
        ..CmtParams::default()
    };
    let goal = exp_rot(&Vec3::new(0.4, -1.1, 0.3));
    let axis = Vec3::new(0.3, -0.2, 0.5).normalize();
    let mut r = goal * exp_rot(&(axis * phi0));
    let mut w = Vec3::zeros();
    let mut a = Vec3::zeros();
    let mut errs = Vec::with_capacity(cycles);
    for n in 0..cycles {
        let k = n as u64 * AVOID_PERIOD_CYCLES;
        let req = AvoidRequest {
            header: Header::new(k, n as u64),
            apply_epoch: k + AVOID_PERIOD_CYCLES,
            cmt: AttitudeState {
                q: quat(&r),
                w: arr(&w),
                a: arr(&a),
            },
            acm: AttitudeState {
                q: quat(&goal),
                w: [0.0; 3],
                a: [0.0; 3],
            },
            vectors: VectorSet::default(),
            n_constraints: 0,
            _pad: 0,
            constraints: [Default::default(); MAX_CONSTRAINTS],
            runtime: [ConstraintRuntime::default(); MAX_CONSTRAINTS],
            limits,
            params,
            away_s: 0.0,
            dynamic_violation: 0,
            _pad2: 0,
            route: Default::default(),
        };
        let res = avoid(&req, n as u64 + 1);
        assert_eq!(res.mode, Mode::Clear.code(), "cycle {n}: not Clear");
        for _ in 0..AVOID_PERIOD_CYCLES {
            let (r2, w2, _, clipped) = step_limited(&r, &w, &a, DT, &rate, &accel);
            assert!(!clipped, "cycle {n}: rate clipped");
            r = r2;
            w = w2;
        }
        let a_next = v3(&res.accel);
        assert!(accel.norm(&a_next) < 1.0, "cycle {n}: acceleration clipped");
        a = a_next;
        errs.push(attitude_angle(&r, &goal));
    }
    errs
}

/// Largest error in `errs[i..i + 10]`: the error oscillates (complex poles), this is its envelope.
fn envelope(errs: &[f64], i: usize) -> f64 {
    errs[i..i + 10].iter().copied().fold(0.0, f64::max)
}

/// Near the goal, vec(q_g ⊗ q*) ≈ φ/2, so with x the error angle and constant acceleration over Δ the
/// loop is x' = (1 − KΔ/4) x − (Δ/2) ω, ω' = (K/2) x, with poles z² − (1 − KΔ/4) z + KΔ/4 = 0: complex,
/// of modulus sqrt(KΔ/4), stable iff 0 < KΔ < 4. Both sides of the boundary, and the measured
/// per-cycle growth rate against ln sqrt(KΔ/4).
#[test]
fn approach_law_stable_below_k_delta_4_unstable_above() {
    let cycles = 400;
    for (kd, phi0) in [(3.8, 1e-2), (4.2, 1e-6)] {
        let k_gain = kd / AVOID_PERIOD_S;
        let errs = approach_loop(k_gain, phi0, cycles);
        let (i0, i1) = (50, cycles - 10);
        let (e0, e1) = (envelope(&errs, i0), envelope(&errs, i1));
        let measured = (e1 / e0).ln() / (i1 - i0) as f64;
        let analytic = (kd / 4.0f64).sqrt().ln();
        eprintln!(
            "KΔ = {kd}: error {phi0:e} -> {:e} after {cycles} cycles; growth/cycle {measured:.5} \
             (analytic {analytic:.5})",
            errs[cycles - 1]
        );
        if kd < 4.0 {
            assert!(
                e1 < 1e-4 * phi0,
                "KΔ = {kd} should converge: envelope {e1:e} from {phi0:e}"
            );
        } else {
            assert!(
                e1 > 1e3 * phi0 && e1 < 0.1,
                "KΔ = {kd} should diverge: envelope {e1:e} from {phi0:e}"
            );
        }
        assert!(
            (measured - analytic).abs() < 2e-3,
            "KΔ = {kd}: growth per cycle {measured} vs analytic {analytic}"
        );
    }
}

/// The Cassini gain KΔ = 0.1: the loop settles without overshoot problems (poles real, 0.9747/0.0253).
#[test]
fn approach_law_cassini_gain_converges() {
    let errs = approach_loop(0.05, 1e-2, 300);
    assert!(errs[299] < 1e-5, "error {:e}", errs[299]);
    // monotone after the first cycle (real, positive dominant pole)
    for w in errs[1..].windows(2) {
        assert!(w[1] <= w[0] + 1e-15, "{w:?}");
    }
}

/// The final approach ([design]): with the speed `G·φ` near the goal the loop is
/// x' = (1 − g) x − (Δ/2) ω, ω' = G x with g = GΔ/2, poles z² − (1 − g) z + g = 0. At the default
/// G = 3 − 2√2 1/s the two poles meet at z = (1 − g)/2 ≈ 0.414: the error falls monotonically by about
/// that per cycle (times the (1 + n) of a double pole), ten times faster than the paper's law alone
/// (KΔ = 0.1).
#[test]
fn final_approach_is_critically_damped_at_its_default_gain() {
    let g = ipc_types::APPROACH_GAIN * AVOID_PERIOD_S / 2.0;
    let z = (1.0 - g) / 2.0;
    assert!(
        ((1.0 - g).powi(2) - 4.0 * g).abs() < 1e-12,
        "not a double pole"
    );
    let errs = approach_loop_with(0.05, ipc_types::APPROACH_GAIN, 1e-2, 30);
    for w in errs[1..].windows(2) {
        assert!(w[1] <= w[0], "overshoot: {w:?}");
    }
    // (n + 1) z^n: the ratio over cycles 10 -> 20 is 21/11 z^10
    let measured = errs[20] / errs[10];
    let analytic = 21.0 / 11.0 * z.powi(10);
    assert!(
        (measured / analytic - 1.0).abs() < 0.1,
        "ratio {measured:e} vs {analytic:e}"
    );
    // 10 mrad down to the merge's 0.2 mrad: 7 cycles, against 75 for the paper's law alone
    let paper = approach_loop(0.05, 1e-2, 300);
    let cycles_to = |e: &[f64]| e.iter().position(|x| *x < 2e-4).unwrap();
    assert!(cycles_to(&errs) <= 8, "{}", cycles_to(&errs));
    assert!(cycles_to(&paper) > 70, "{}", cycles_to(&paper));
}

/// Both sides of the final approach's stability boundary g = GΔ/2 = 1 (complex poles of modulus √g).
#[test]
fn final_approach_stable_below_g_1_unstable_above() {
    for (g, phi0) in [(0.95, 1e-2), (1.05, 1e-6)] {
        let gain = 2.0 * g / AVOID_PERIOD_S;
        let errs = approach_loop_with(0.05, gain, phi0, 400);
        let e1 = envelope(&errs, 390);
        if g < 1.0 {
            assert!(e1 < 1e-4 * phi0, "g = {g}: envelope {e1:e}");
        } else {
            assert!(e1 > 1e3 * phi0, "g = {g}: envelope {e1:e}");
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// goal iteration (SPEC §5.2)

const MARGIN: f64 = 2e-3;

pub(super) fn geo(c: Vec3, b: Vec3, half: f64) -> Geo {
    Geo {
        c: c.normalize(),
        nu: Vec3::zeros(),
        b: b.normalize(),
        half_angle: half,
    }
}

fn sep(g: &Geo, r: &Rot) -> f64 {
    angle_between(&to_body(r, &g.c), &g.b)
}

fn deg(x: f64) -> f64 {
    x.to_radians()
}

#[test]
fn goal_iteration_leaves_a_compliant_goal_unchanged() {
    let r = exp_rot(&Vec3::new(0.2, 0.1, -0.4));
    let w = Vec3::new(1e-3, -2e-3, 5e-4);
    // b at 40°, 31° and 30.1° + ... from cones of 30°: all outside by more than margin/2
    let b = Vec3::x();
    let mk = |ang: f64, half: f64| {
        // celestial vector at `ang` from the inertial image of b
        let bi = to_inertial(&r, &b);
        let c = exp_rot(&(Vec3::z().cross(&bi).normalize() * ang)).transform_vector(&bi);
        geo(c, b, half)
    };
    let cons = [
        (mk(deg(40.0), deg(30.0)), true),
        (mk(deg(30.0) + MARGIN, deg(30.0)), true),
        (mk(deg(10.0), deg(20.0)), false), // violated but not considered (timed, ACM not imminent)
    ];
    let g = goal_iteration(&cons, &r, &w, 0.0, MARGIN);
    assert_eq!(g.r, r);
    assert_eq!(
        g.w, w,
        "goal rate must be ACM's when the goal is ACM's attitude"
    );
    assert!(g.compliant);
    assert_eq!(g.iterations, 0);
}

#[test]
fn goal_iteration_puts_offending_body_vectors_just_outside() {
    // two constraints whose adjustments do not disturb each other, so both end exactly at Θ + margin:
    // b1 = x̂ is 12° from c1 in the x-y plane (violated by 18° + m, adjusted first, about λ1 ∥ ẑ = b2,
    // which keeps b2's separation); c2 is placed 5° from b2 = ẑ (violated by 15° + m) such that after
    // that first rotation it lies in the body y-z plane, so λ2 ∥ x̂ = b1 keeps b1's separation.
    let r = Rot::identity();
    let a = deg(12.0);
    let c1 = Vec3::new(a.cos(), a.sin(), 0.0);
    let g1 = geo(c1, Vec3::x(), deg(30.0));
    let e1 = g1.eval(&r, &Vec3::zeros(), 0.0);
    assert!(e1.lambda.cross(&Vec3::z()).norm() < 1e-15);
    let r1 = exp_rot(&(e1.lambda * (deg(30.0) + MARGIN - a)));
    let b = deg(5.0);
    let c2 = r1.transform_vector(&Vec3::new(0.0, b.sin(), b.cos()));
    let g2 = geo(c2, Vec3::z(), deg(20.0));
    assert!((sep(&g2, &r) - b).abs() < 1e-12);
    let g = goal_iteration(
        &[(g1, true), (g2, true)],
        &r,
        &Vec3::new(0.01, 0.0, 0.0),
        0.0,
        MARGIN,
    );
    assert_eq!(g.iterations, 2);
    assert!(g.compliant);
    assert_eq!(g.w, Vec3::zeros(), "goal rate is zero for an adjusted goal");
    for (gg, h) in [(g1, 30.0), (g2, 20.0)] {
        let s = sep(&gg, &g.r);
        assert!(
            (s - (deg(h) + MARGIN)).abs() < 1e-9,
            "separation {s} vs Θ + margin {}",
            deg(h) + MARGIN
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// One cone, random geometry: an offending goal ends at Θ + margin exactly (rotation about λ moves b
    /// straight away from c), the short way; a compliant one is untouched.
    #[test]
    fn goal_iteration_single_cone(
        q in prop::array::uniform3(-3.0f64..3.0),
        c in prop::array::uniform3(-1.0f64..1.0),
        b in prop::array::uniform3(-1.0f64..1.0),
        half in 0.1f64..1.5,
    ) {
        let (c, b) = (v3(&c), v3(&b));
        prop_assume!(c.norm() > 0.1 && b.norm() > 0.1);
        let r = exp_rot(&v3(&q));
        let g0 = geo(c, b, half);
        let th0 = sep(&g0, &r);
        prop_assume!((th0 - (half + MARGIN * 0.5)).abs() > 1e-9 && th0 > 1e-6);
        let g = goal_iteration(&[(g0, true)], &r, &Vec3::zeros(), 0.0, MARGIN);
        prop_assert!(g.compliant);
        if th0 >= half + MARGIN * 0.5 {
            prop_assert_eq!(g.r, r);
            prop_assert_eq!(g.iterations, 0);
        } else {
            let s = sep(&g0, &g.r);
            prop_assert!((s - (half + MARGIN)).abs() < 1e-9, "separation {} vs {}", s, half + MARGIN);
            prop_assert_eq!(g.iterations, 1);
            // the short way: the goal moved by Θ + margin − θ
            let moved = attitude_angle(&r, &g.r);
            prop_assert!((moved - (half + MARGIN - th0)).abs() < 1e-9, "moved {}", moved);
        }
    }
}

#[test]
fn goal_iteration_overlapping_cones_takes_the_long_way_not_back_into_the_first() {
    // one body vector b = x̂ (identity attitude: body = inertial). Cone 1: Θ1 = 30° about c1 = x̂ rotated
    // by −10° in the x-z plane; cone 2: Θ2 = 20° about c2 at 40° from c1 on the far side of b, so the
    // cones overlap (30 + 20 > 40). b is 10° from c1 (most violated) and 30° from c2.
    let r = Rot::identity();
    let b = Vec3::x();
    let rot_y = |ang: f64| exp_rot(&(Vec3::y() * ang)).transform_vector(&Vec3::x());
    let c1 = rot_y(deg(10.0));
    let c2 = rot_y(deg(-30.0));
    let (h1, h2) = (deg(30.0), deg(20.0));
    let g1 = geo(c1, b, h1);
    let g2 = geo(c2, b, h2);
    assert!((angle_between(&c1, &c2) - deg(40.0)).abs() < 1e-12);

    // iteration 1 (cone 1, short way) lands b at 30° + m from c1, i.e. 10° − m from c2: inside cone 2;
    // iteration 2: the short way out of cone 2 (away from c2) would put b back inside cone 1, so the
    // long way about −λ2 is taken: b passes c2 and ends 20° + m from c2 on the far side.
    let g = goal_iteration(&[(g1, true), (g2, true)], &r, &Vec3::zeros(), 0.0, MARGIN);
    let (s1, s2) = (sep(&g1, &g.r), sep(&g2, &g.r));
    assert!(g.compliant, "separations {s1} {s2}");
    assert_eq!(g.iterations, 2);
    assert!(
        s1 >= h1 + MARGIN,
        "first body vector pushed back: {s1} < {}",
        h1 + MARGIN
    );
    assert!((s2 - (h2 + MARGIN)).abs() < 1e-9, "cone 2 separation {s2}");
    assert!(
        (s1 - (deg(60.0) + MARGIN)).abs() < 1e-9,
        "cone 1 separation {s1}"
    );

    // the geometry really needs the long way: the short way out of cone 2 re-enters cone 1
    let after1 =
        r * exp_rot(&(g1.eval(&r, &Vec3::zeros(), 0.0).lambda * (h1 + MARGIN - deg(10.0))));
    assert!(
        sep(&g2, &after1) < h2,
        "test geometry: after the first step b must be in cone 2"
    );
    let e2 = g2.eval(&after1, &Vec3::zeros(), 0.0);
    let short = after1 * exp_rot(&(e2.lambda * (h2 + MARGIN - e2.theta)));
    assert!(
        sep(&g1, &short) < h1,
        "test geometry: the short way must re-enter cone 1"
    );
}

// ---------------------------------------------------------------------------------------------------
// escape judged by propagation ([design], `Scene::score_cycle`, `Scene::escape_search`)

/// RCS ellipsoids of SPEC §3.3, rad/s and rad/s².
fn rcs() -> (Ellipsoid, Ellipsoid) {
    let d = std::f64::consts::PI / 180.0;
    (
        Ellipsoid::new([0.75 * d, 0.75 * d, 1.0 * d]),
        Ellipsoid::new([0.02 * d, 0.02 * d, 0.04 * d]),
    )
}

pub(super) fn ctx_of(cones: &[(Geo, f64)]) -> Scene {
    let (rate, accel) = rcs();
    let mut active = HVec::new();
    for (i, (g, t)) in cones.iter().enumerate() {
        let _ = active.push(Active {
            idx: i,
            geo: *g,
            timed: *t > 0.0,
            max_time: *t,
            decay: 1.0,
            acm_imminent: false,
            orientation: 0,
        });
    }
    Scene {
        active,
        alpha_min: accel.min_axis(),
        rate,
        accel,
        p: CmtParams::default(),
    }
}

fn at_rest(r: Rot, w: Vec3) -> PathState {
    PathState {
        r,
        w,
        tau: 0.0,
        tacc: [0.0; MAX_CONSTRAINTS],
    }
}

/// The unit vector `th` rad from inertial z toward x (the plane of the escape-search test geometries).
fn from_z(th: f64) -> Vec3 {
    Vec3::new(th.sin(), 0.0, th.cos())
}

/// A body vector `d` rad outside a cone of half-angle `half` about inertial z, closing at `closing`
/// rad/s along the escape axis (identity attitude).
fn closing_case(half: f64, d: f64, closing: f64) -> (Geo, PathState, Vec3) {
    let th = half + d;
    let b = from_z(th);
    let g = geo(Vec3::z(), b, half);
    let e = g.eval(&Rot::identity(), &Vec3::zeros(), 0.0);
    // closing rate (ν − ω)·λ: a rate along −λ closes
    let s = at_rest(Rot::identity(), -e.lambda * closing);
    (g, s, e.lambda)
}

#[test]
fn judge_scores_coasting_into_a_hard_cone_short_and_braking_met() {
    // 20 mrad out, closing at 0.6 °/s: coasting crosses the edge within the cycle
    let (g, s, _) = closing_case(0.5, 0.02, 0.6 * std::f64::consts::PI / 180.0);
    let ctx = ctx_of(&[(g, 0.0)]);
    let coast = ctx.score_cycle(&s, &Vec3::zeros());
    assert!(coast.hard < 0.0, "{coast:?}");
    assert_eq!(coast.timed, f64::INFINITY);
    // the hard score is no better than the last sample's distance beyond keep_margin
    let mut p = s;
    for _ in 0..AVOID_PERIOD_CYCLES {
        p = ctx.step(&p, &Vec3::zeros());
    }
    let last = g.theta(&p.r, p.tau) - 0.5 - ctx.p.keep_margin;
    assert!(coast.hard <= last + 1e-15, "{} > {last}", coast.hard);
    // far out (0.3 rad), the full escape along λ keeps the cone: met
    let (g, s, lambda2) = closing_case(0.5, 0.3, 0.6 * std::f64::consts::PI / 180.0);
    let ctx = ctx_of(&[(g, 0.0)]);
    let a = lambda2 * ctx.accel.max_along(&lambda2);
    let j = ctx.score_cycle(&s, &a);
    assert!(j.feasible(), "{j:?}");
    // and it ranks above coasting toward the cone
    assert!(j.rank() > ctx.score_cycle(&s, &Vec3::zeros()).rank());
}

#[test]
fn judge_timed_score_counts_the_accumulator_and_the_exit() {
    // inside a timed cone (30 mrad in, at rest), 0.5 s of a 40 s budget left: coasting stays in and
    // overruns during the cycle (2 s); a cone with the whole budget left is met
    let half: f64 = 0.4;
    let th = half - 0.03;
    let b = from_z(th);
    let g = geo(Vec3::z(), b, half);
    let ctx = ctx_of(&[(g, 40.0)]);
    let mut s = at_rest(Rot::identity(), Vec3::zeros());
    s.tacc[0] = 39.5;
    let j = ctx.score_cycle(&s, &Vec3::zeros());
    assert!(j.timed < 0.0, "{j:?}");
    assert_eq!(j.hard, f64::INFINITY);
    // 1.5 s over at the end of the cycle, less the timed margin and the time it still takes to leave
    assert!(j.timed <= 40.0 - 41.5 - ctx.p.timed_margin_s - 1.0, "{j:?}");
    s.tacc[0] = 0.0;
    let j = ctx.score_cycle(&s, &Vec3::zeros());
    assert!(j.feasible(), "{j:?}");
}

#[test]
fn the_escape_leaves_a_timed_cone_the_weighted_escape_axis_ignores() {
    // b 5 mrad outside a hard cone about z, receding from it at 0.2 °/s toward a timed cone 20 mrad
    // ahead (same plane) whose budget has 2 s left after this cycle's decay: the weighted sum of the
    // escape axes, 16:1 to the nearer hard cone, pushes along its λ and into the timed cone; braking
    // stops short of it (18 mrad). The joint escape (which, leaving a timed cone with a hard cone
    // near, prefers among the candidates that keep the hard cone the one that gains most on the timed
    // cone) and the escape search both keep it
    let d2r = std::f64::consts::PI / 180.0;
    let (hard, s, lambda) = closing_case(0.5, 0.005, -0.2 * d2r);
    let th: f64 = 0.505 + 0.3 + 0.02;
    let timed = geo(from_z(th), hard.b, 0.3);
    assert!((timed.theta(&Rot::identity(), 0.0) - 0.32).abs() < 1e-12);
    let ctx = ctx_of(&[(hard, 0.0), (timed, 40.0)]);
    let mut s = s;
    s.tacc[1] = 39.0;
    let axis = ctx.score_cycle(&s, &(lambda * ctx.accel.max_along(&lambda)));
    assert!(
        axis.timed < 0.0,
        "the axis already keeps the timed cone: {axis:?}"
    );
    for a in [
        escape_accel(&ctx, &s, &[1]),
        ctx.escape_search(&s, &[1], &[]),
    ] {
        let j = ctx.score_cycle(&s, &a);
        assert!(j.feasible(), "{a:?}: {j:?}");
        assert!(ctx.accel.norm(&a) <= 1.0 + 1e-9);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    /// Over random geometry (1–4 cones, hard or timed, on one or two body vectors) and random states:
    /// the search's choice lies in the acceleration ellipsoid; it is the static joint escape when that
    /// meets its timed score and its rollout keeps every cone, else the rollout's own first command
    /// when that command's cycle keeps the hard cones and the rollout passes (from the state, when it
    /// runs there, else from the cycle's end); otherwise its rollout keeps every cone whenever the static
    /// escape's does, every hard cone whenever the static escape's does, and where it keeps no hard
    /// cone it ranks no lower than the static escape.
    #[test]
    fn escape_search_never_ranks_below_the_static_escape(
        n in 1usize..5,
        seeds in prop::collection::vec((vec3_in(1.0), 0.1f64..0.8, 0.0f64..1.0, 0usize..2), 4),
        bodies in prop::collection::vec(vec3_in(1.0), 2),
        q in prop::array::uniform4(-1.0f64..1.0),
        w in vec3_in(0.012),
        tacc in 0.0f64..60.0,
    ) {
        prop_assume!(bodies.iter().all(|b| b.norm() > 0.1));
        prop_assume!(seeds.iter().all(|s| s.0.norm() > 0.1));
        prop_assume!(q.iter().map(|x| x * x).sum::<f64>() > 0.01);
        let cones: Vec<(Geo, f64)> = seeds[..n]
            .iter()
            .map(|(c, half, t, bi)| {
                let timed = if *t > 0.6 { 20.0 + 60.0 * t } else { 0.0 };
                (geo(c.normalize(), bodies[*bi].normalize(), *half), timed)
            })
            .collect();
        let ctx = ctx_of(&cones);
        let mut s = at_rest(rot(&q), ctx.rate.limit(&w));
        for (i, (_, t)) in cones.iter().enumerate() {
            if *t > 0.0 {
                s.tacc[i] = tacc.min(*t);
            }
        }
        let extra: Vec<usize> = (0..n).filter(|&i| cones[i].1 > 0.0).take(1).collect();
        let base = escape_accel(&ctx, &s, &extra);
        let jb = ctx.score_cycle(&s, &base);
        let chosen = ctx.escape_search(&s, &extra, &[]);
        let jc = ctx.score_cycle(&s, &chosen);
        prop_assert!(ctx.accel.norm(&chosen) <= 1.0 + 1e-9, "{:?}", chosen);
        let first = escape_accel(&ctx, &s, &ctx.rollout_set(&s).unwrap_or_default());
        let (vb, vc) = (ctx.rollout_kept(&s, &base), ctx.rollout_kept(&s, &chosen));
        if jb.timed >= 0.0 && vb.0 {
            prop_assert_eq!(chosen, base);
        } else if ctx.hold_cycle(&s, &first).is_some_and(|end| {
            ctx.rollout_set(&s).is_some() && ctx.escape_rollout(&s, 0.0).is_none()
                || ctx.escape_rollout(&end, 0.0).is_none()
        }) {
            prop_assert_eq!(chosen, first);
        } else {
            prop_assert!(vc.0 || !vb.0, "base keeps every cone, the choice not: {:?}", chosen);
            prop_assert!(vc.1 || !vb.1, "base keeps the hard cones, the choice not: {:?}", chosen);
            if !vc.1 {
                prop_assert!(jc.rank() >= jb.rank(), "{:?} below {:?}", jc, jb);
            }
        }
    }
}

/// b 20 mrad inside a 0.3 rad timed cone about z, at rest (identity attitude): the half-angle, b's
/// separation, b, the cone, the state and the cone evaluated there.
fn twenty_mrad_inside_at_rest() -> (f64, f64, Vec3, Geo, PathState, Eval) {
    let half: f64 = 0.3;
    let th = half - 0.02;
    let b = from_z(th);
    let timed = geo(Vec3::z(), b, half);
    let s = at_rest(Rot::identity(), Vec3::zeros());
    let e = timed.eval(&Rot::identity(), &Vec3::zeros(), 0.0);
    (half, th, b, timed, s, e)
}

#[test]
fn timed_exit_toward_a_near_hard_cone_is_blocked() {
    // b 20 mrad inside a timed cone about z, at rest: its exit (about λ) moves b away from z; a hard cone
    // placed on that side, 5 mrad beyond b's exit point, makes the exit close on it
    let (half, th, b, timed, s, e) = twenty_mrad_inside_at_rest();
    let alone = ctx_of(&[(timed, 60.0)]);
    let t_free = alone.exit_time(&alone.active[0], &e, &s);
    assert!(t_free.is_finite() && t_free > 0.0, "{t_free}");
    // the free estimate is the SPEC §4.2 one
    let plain = exit_time(
        e.theta,
        e.closing,
        half,
        e.effective_decel(alone.alpha_min),
        e.exit_rate(&alone.rate),
    );
    assert_eq!(t_free, plain);
    // hard cone beyond b in the exit direction, its edge 5 mrad from b
    let c_h = from_z(th + 0.005 + 0.2);
    let hard = geo(c_h, b, 0.2);
    let blocked = ctx_of(&[(timed, 60.0), (hard, 0.0)]);
    let t = blocked.exit_time(&blocked.active[0], &e, &s);
    // the straight exit is blocked: the estimate is the slide around the hard cone, a longer way out
    assert_eq!(t, blocked.slide_exit_time(&blocked.active[0], &s));
    assert!(t.is_finite() && t > t_free, "{t} vs {t_free}");
    // the same hard cone on the far side (behind b) does not block
    let c_b = from_z(th - 0.005 - 0.2 - 2.0 * half);
    let behind = geo(c_b, b, 0.2);
    let ok = ctx_of(&[(timed, 60.0), (behind, 0.0)]);
    assert_eq!(ok.exit_time(&ok.active[0], &e, &s), t_free);
}

#[test]
fn timed_exit_from_the_neck_of_tangent_cones_slides_along_the_hard_edge() {
    // a timed cone about z (0.3 rad) and a hard cone (0.6 rad) whose edges meet 0.5 mrad apart on the
    // x side; b 1 mrad inside the timed cone at the neck: its exit axis points straight at the hard cone
    let (half_t, half_h) = (0.3, 0.6);
    let b = from_z(half_t - 0.001);
    let timed = geo(Vec3::z(), b, half_t);
    let hard = geo(from_z(half_t + half_h + 0.0005), b, half_h);
    let cx = ctx_of(&[(timed, 60.0), (hard, 0.0)]);
    let id = Rot::identity();
    let e_t = timed.eval(&id, &Vec3::zeros(), 0.0);
    let e_h = hard.eval(&id, &Vec3::zeros(), 0.0);
    assert!(e_t.lambda.dot(&e_h.lambda) < -0.999);
    let rest = at_rest(id, Vec3::zeros());
    let t_rest = cx.exit_time(&cx.active[0], &e_t, &rest);
    // leaving takes longer than the 1 mrad straight out (which would enter the hard cone), but not
    // longer than crossing the whole timed cone
    let alpha = cx.alpha_min * crate::geom::DECEL_SAFETY;
    let straight = time_to_cover(0.001, 0.0, alpha, cx.rate.max_along(&e_t.lambda));
    let across = time_to_cover(2.0 * half_t, 0.0, alpha, cx.rate.min_axis());
    assert!(
        t_rest > straight && t_rest < across,
        "{straight} < {t_rest} < {across}"
    );
    // moving along the neck (about the hard cone's axis, which keeps its separation) is a head start,
    // either way
    let along = e_h.c_b;
    for sense in [1.0, -1.0] {
        let w = along * (sense * 2e-3);
        let s = at_rest(id, w);
        let e = timed.eval(&id, &w, 0.0);
        let t = cx.exit_time(&cx.active[0], &e, &s);
        assert!(t < 0.8 * t_rest, "sense {sense}: {t} vs at rest {t_rest}");
    }
}

#[test]
fn a_hard_cone_across_the_exit_path_blocks_it_though_not_near() {
    // b 20 mrad inside a timed cone about z, at rest: the exit travels 20 mrad. A hard cone whose edge
    // is 15 mrad beyond b on that side is farther than its near distance at rest (5 follow margins,
    // 7.5 mrad) but lies across the exit; one 40 mrad beyond does not
    let (_, th, b, timed, s, e) = twenty_mrad_inside_at_rest();
    let across = geo(from_z(th + 0.015 + 0.2), b, 0.2);
    let cx = ctx_of(&[(timed, 60.0), (across, 0.0)]);
    let eh = across.eval(&Rot::identity(), &Vec3::zeros(), 0.0);
    assert!(eh.theta - 0.2 > near_distance(&cx, &eh, &Vec3::zeros()));
    assert!(cx.exit_share(&cx.active[0], &e, &s) < EXIT_BLOCKED);
    let beyond = geo(from_z(th + 0.04 + 0.2), b, 0.2);
    let cf = ctx_of(&[(timed, 60.0), (beyond, 0.0)]);
    assert_eq!(cf.exit_share(&cf.active[0], &e, &s), 1.0);
}

#[test]
fn escape_rollout_follows_a_body_vector_into_a_timed_cone_it_cannot_stop_short_of() {
    // 2 mrad outside a 0.4 rad timed cone, closing at 0.3 °/s with RCS (0.02 °/s²): braking goes ~39 mrad
    // in and out again in about half a minute. The rollout must follow it though nothing is inside yet
    // and no hard cone is near (it used to stop there and pass): a 10 s budget fails, 200 s keeps
    let d2r = std::f64::consts::PI / 180.0;
    let (g, s, _) = closing_case(0.4, 0.002, 0.3 * d2r);
    let short = ctx_of(&[(g, 10.0)]);
    assert_eq!(short.rollout_set(&s).as_deref(), Some(&[0][..]));
    assert_eq!(short.escape_rollout(&s, 0.0), Some(0));
    let long = ctx_of(&[(g, 200.0)]);
    assert_eq!(long.escape_rollout(&s, 0.0), None);
    // receding, the same cone keeps nothing going
    let (_, away, _) = closing_case(0.4, 0.002, -0.3 * d2r);
    assert!(short.rollout_set(&away).is_none());
    assert_eq!(short.escape_rollout(&away, 0.0), None);
}

#[test]
fn a_clear_or_circulate_command_must_leave_the_accept_margin_of_a_timed_cone_unused() {
    // the same pass-through: the smallest budget the escape keeps is refused with the margin that
    // Scene::verify_candidate asks of Clear and Circulate, and a budget ~ 1/(1 − ACCEPT_MARGIN) larger is not
    let d2r = std::f64::consts::PI / 180.0;
    let (g, s, _) = closing_case(0.4, 0.002, 0.3 * d2r);
    let keeps = |t: f64, spare: f64| ctx_of(&[(g, t)]).escape_rollout(&s, spare).is_none();
    let tmin = (1..=200)
        .map(f64::from)
        .find(|&t| keeps(t, 0.0))
        .expect("some budget keeps");
    assert!(tmin > 10.0, "{tmin}");
    assert!(!keeps(tmin, ACCEPT_MARGIN));
    assert!(keeps(
        (tmin / (1.0 - ACCEPT_MARGIN)).ceil() + 1.0,
        ACCEPT_MARGIN
    ));
    // the margin only ever asks for more
    for t in (1..=200).map(f64::from) {
        assert!(!keeps(t, ACCEPT_MARGIN) || keeps(t, 0.0), "{t}");
    }
}

#[test]
fn leaving_a_timed_cone_toward_a_near_hard_cone_nulls_the_rate_instead_of_turning_it_round() {
    // in one plane: b 0.3 mrad inside a timed cone whose exit points at a hard cone
    // 5 mrad away, leaving toward it at 0.3 mrad/s. The full brake the hard cone alone asks for turns
    // the motion round within the cycle and carries b back in (0.7 mrad/s of RCS braking over 2 s);
    // alternating with the exit every cycle, that was a limit cycle on the timed cone's edge, 69.4 s
    // of 67 spent inside
    let v = 0.3e-3;
    let (hard, s, _) = closing_case(0.5, 0.005, v);
    let timed = geo(from_z(0.505 + 0.3 - 0.0003), hard.b, 0.3);
    let ctx = ctx_of(&[(hard, 0.0), (timed, 60.0)]);
    let e0 = timed.eval(&s.r, &s.w, s.tau);
    assert!(
        e0.theta < 0.3 && e0.closing < 0.0,
        "inside and leaving: {e0:?}"
    );
    let (a, slack) = ctx.escape_plan(&s, &[1]);
    assert!(slack >= ctx.p.keep_margin + ctx.p.follow_margin, "{slack}");
    let mut p = s;
    for _ in 0..AVOID_PERIOD_CYCLES {
        p = ctx.step(&p, &a);
    }
    let e1 = timed.eval(&p.r, &p.w, p.tau);
    // not turned back into the timed cone, no deeper in it, the hard cone kept
    assert!(e1.closing <= 1e-9, "turned round: {e1:?}");
    assert!(e1.theta >= e0.theta, "{} < {}", e1.theta, e0.theta);
    assert!(hard.theta(&p.r, p.tau) > 0.5 + ctx.p.keep_margin);
    // with no timed cone to leave, the same state gets the full brake (SPEC §5.6)
    let (a_h, _) = ctx.escape_plan(&s, &[]);
    assert!((ctx.accel.norm(&a_h) - 1.0).abs() < 1e-9, "{a_h:?}");
}

/// RWA ellipsoids of SPEC §3.3, rad/s and rad/s².
fn rwa() -> (Ellipsoid, Ellipsoid) {
    let d = std::f64::consts::PI / 180.0;
    (
        Ellipsoid::new([0.2 * d, 0.2 * d, 0.25 * d]),
        Ellipsoid::new([0.0015 * d, 0.0015 * d, 0.0035 * d]),
    )
}

/// The cusp of two hard cones in small (finding `case-001624`): b slides along a hard cone's edge
/// (2 mrad out, rotating about the cone's axis) at `v` rad/s with RWA limits (its smallest
/// acceleration on every axis) toward a second hard cone whose edge is `m` rad from b; the context
/// and the state.
fn sliding_into_a_cusp(v: f64, m: f64) -> (Scene, PathState) {
    let (out, az) = (0.3f64, 0.6f64);
    let b = from_z(0.502);
    let a_cone = geo(Vec3::z(), b, 0.5);
    let s = at_rest(Rot::identity(), Vec3::z() * v);
    // the second cone's axis 0.3 rad farther from z than b and 0.6 rad round in azimuth, on the side
    // b's path closes on
    let ahead = [az, -az]
        .into_iter()
        .map(|psi| {
            let (st, ct) = ((0.502f64 + out).sin(), (0.502f64 + out).cos());
            Vec3::new(st * psi.cos(), st * psi.sin(), ct)
        })
        .find(|c| geo(*c, b, 0.1).eval(&s.r, &s.w, 0.0).closing > 0.0)
        .expect("one side closes");
    let sep = geo(ahead, b, 0.1).theta(&s.r, 0.0);
    let b_cone = geo(ahead, b, sep - m);
    let (rate, _) = rwa();
    let d = std::f64::consts::PI / 180.0;
    let accel = Ellipsoid::new([0.0015 * d; 3]);
    let mut ctx = ctx_of(&[(a_cone, 0.0), (b_cone, 0.0)]);
    ctx.rate = rate;
    ctx.accel = accel;
    ctx.alpha_min = accel.min_axis();
    (ctx, s)
}

#[test]
fn a_cone_ahead_in_a_cusp_is_planned_for_beyond_its_own_near_distance() {
    // 3 mrad/s (near the RWA rate limit) along the first cone's edge, the second cone's edge 60 mrad
    // ahead: beyond its own near distance (which reckons with braking its closing rate along its own
    // escape axis at α_min), yet the whole rate must be shed against the motion — the first cone
    // forbids turning toward it — and that takes ~170 mrad of path
    let (ctx, s) = sliding_into_a_cusp(3e-3, 0.06);
    let e = ctx.active[1].geo.eval(&s.r, &s.w, 0.0);
    let d = e.theta - ctx.active[1].geo.half_angle;
    assert!(
        e.closing > 0.0 && d > near_distance(&ctx, &e, &s.w),
        "{d} {e:?}"
    );
    assert_ne!(ctx.crowded_reach(&s) & 0b10, 0);
    assert_eq!(ctx.planned_hard(&s), 0b11);
    // the joint escape cannot stop short of it: it is named imminent, and the escape rollout (which
    // plans for it too) enters it
    assert!(ctx.jointly_unsaved(&s, ctx.p.keep_margin).contains(&1));
    assert_eq!(ctx.escape_rollout(&s, 0.0), Some(1));
    // not in reach at a third of the rate, nor with the first cone far away: then only near cones count
    let (slow, s3) = sliding_into_a_cusp(1e-3, 0.06);
    assert_eq!(slow.crowded_reach(&s3) & 0b10, 0);
    assert_eq!(slow.planned_hard(&s3), 0b01);
    assert!(slow.jointly_unsaved(&s3, slow.p.keep_margin).is_empty());
    let (mut lone, _) = sliding_into_a_cusp(3e-3, 0.06);
    lone.active[0].geo.half_angle = 0.3;
    assert_eq!(lone.planned_hard(&s), 0);
    assert!(lone.jointly_unsaved(&s, lone.p.keep_margin).is_empty());
}

// ---------------------------------------------------------------------------------------------------
// orientation latches (SPEC §5.4)

/// A request with CMT at rest at the identity attitude and two hard cones on body vector x̂: A (30°)
/// about `c_a`, latched `o_a`, and B (45°) about `c_b`, not latched yet; ACM (the goal) at `goal`.
fn two_cone_request(c_a: Vec3, c_b: Vec3, o_a: i32, goal: Rot) -> AvoidRequest {
    use crate::workload::{entry, limits_rcs, World};
    let world = World {
        inertial: vec![
            ("CA".into(), c_a, Vec3::zeros()),
            ("CB".into(), c_b, Vec3::zeros()),
        ],
        body: vec![("X".into(), Vec3::x())],
    };
    let k = 16 * 10;
    let at_rest = AttitudeState {
        q: [0.0, 0.0, 0.0, 1.0],
        w: [0.0; 3],
        a: [0.0; 3],
    };
    let mut req = AvoidRequest {
        header: Header::new(k, 1),
        apply_epoch: k + AVOID_PERIOD_CYCLES,
        cmt: at_rest,
        acm: AttitudeState {
            q: quat(&goal),
            ..at_rest
        },
        vectors: world.vectors(k),
        n_constraints: 2,
        _pad: 0,
        constraints: [Default::default(); MAX_CONSTRAINTS],
        runtime: [ConstraintRuntime::default(); MAX_CONSTRAINTS],
        limits: limits_rcs(),
        params: CmtParams::default(),
        away_s: 0.0,
        dynamic_violation: 0,
        _pad2: 0,
        route: Default::default(),
    };
    req.constraints[0] = entry("A", "CA", "X", 30.0, 0.0, 0.0);
    req.constraints[1] = entry("B", "CB", "X", 45.0, 0.0, 0.0);
    req.runtime[0].orientation = o_a;
    req
}

/// The orientation the goal alone would give cone `i` of `req` at its start state.
fn goal_orientation(req: &AvoidRequest, i: usize) -> i32 {
    let (plan, ctx, s) = plan(req).unwrap();
    let c = ctx.active.iter().find(|c| c.idx == i).unwrap();
    let e = c.geo.eval(&s.r, &s.w, s.tau);
    orientation(&c.geo, &e, &s.r, &plan.goal.r)
}

#[test]
fn a_cone_joining_a_latched_one_on_the_same_body_vector_takes_its_orientation() {
    // x̂ 0.5 mrad outside B; A's cap overlaps B's (axes 60° apart, half-angles 30° and 45°), 75° from x̂;
    // the goal 170° round z, beyond both
    let az = |a: f64| Vec3::new(deg(a).cos(), deg(a).sin(), 0.0);
    let c_b = az(45.0 + 0.0005f64.to_degrees());
    let goal = exp_rot(&(Vec3::z() * deg(170.0)));
    let g = goal_orientation(&two_cone_request(az(105.0), c_b, 1, goal), 1);
    // A latched against what the goal alone would give B: B takes A's sense, A keeps it
    let res = avoid(&two_cone_request(az(105.0), c_b, -g, goal), 1);
    assert_eq!(res.latches[1].orientation, -g, "B follows A, not the goal");
    assert_eq!(res.latches[0].orientation, -g, "A keeps its latch");
    // A far across the sky (a 90° gap between the caps): B latches on its own, toward the goal
    let g = goal_orientation(&two_cone_request(az(-120.0), c_b, 1, goal), 1);
    for o_a in [1, -1] {
        let res = avoid(&two_cone_request(az(-120.0), c_b, o_a, goal), 1);
        assert_eq!(
            res.latches[1].orientation, g,
            "far cones latch on their own"
        );
    }
}
