//! Detection's predicted timed accumulator (SPEC §4.2): +Δt per cycle while ACM's predicted attitude is
//! inside, −RΔt outside, clamped to [0, T]. Detection's IVP plausibility check
//! (`Detection::vectors_consistent`): stale vectors, also slow ones, and jumps are caught; fixed,
//! rotating and tabulated vectors never are.

mod common;
use cmt_acm::{Acm, Segment};
use cmt_core::detect::{IVP_RESYNC_CYCLES, IVP_TOLERANCE, IVP_TRACK_CYCLES, IVP_TRACK_DRIFT};
use cmt_core::table::{NameLists, Table};
use cmt_core::{DetectConfig, DetectInput, DetectOutput, Detection, Monitor};
use cmt_math::{arr, exp_rot, quat, rotate_by_rate, Vec3};
use common::*;
use ipc_types::*;

#[test]
fn predicted_accumulator_is_clamped_to_zero_and_t() {
    let d = std::f64::consts::PI / 180.0;
    let world = World {
        inertial: vec![("Z".into(), Vec3::z(), Vec3::zeros())],
        body: vec![("X".into(), Vec3::x())],
    };
    // x̂ held 20° from Z (inside a 30° cone) for 40 s, slewed to 60° from Z, held there 120 s
    let inside = exp_rot(&(Vec3::y() * (-70.0 * d)));
    let outside = exp_rot(&(Vec3::y() * (-30.0 * d)));
    let acm = Acm::new(
        quat(&inside),
        vec![
            Segment::Hold { duration: 40.0 },
            Segment::Slew {
                to: quat(&outside),
                max_rate: 0.5 * d,
                max_accel: 0.02 * d,
            },
            Segment::Hold { duration: 120.0 },
        ],
    )
    .unwrap();
    // T not a multiple of 125 ms, so the clamp (not the grid) sets the top value
    let t_max = 10.05;
    let decay = 0.5;
    let mut e = entry("TD", "Z", "X", 30.0, t_max, decay);
    e.ctype = ConstraintType::Detect.code();
    let (i, b) = world.names();
    let mut table = Table::new();
    table
        .add(
            &e,
            &NameLists {
                inertial: &i,
                body: &b,
            },
        )
        .unwrap();
    let mut m = Monitor::new(
        DetectConfig {
            table,
            limits: limits_rcs(),
            params: CmtParams::default(),
        },
        acm.command(0, 0).state,
    )
    .unwrap();
    let slew_start = acm.segment_start(1).unwrap();
    let slew_end = acm.segment_start(2).unwrap();
    let n = (acm.total_duration() / DETECT_PERIOD_S) as u64;
    let mut prev = 0.0;
    let mut reached_t = false;
    let mut reached_zero_again = false;
    for k in 0..n {
        let t = k as f64 * DETECT_PERIOD_S;
        let o = m.step(k, Some(&acm.command(k, k)), Some(&world.vectors(k)), &[]);
        assert_eq!(o.cmd.mode, Mode::Pass.code(), "DETECT must never engage");
        let p = m.detect.table.slots()[0].rt.tacc_pred;
        assert!(
            (0.0..=t_max).contains(&p),
            "t = {t}: predicted accumulator {p} outside [0, T]"
        );
        if t + 4.0 < slew_start {
            // ACM's look-ahead point inside: min(prev + Δt, T)
            assert_eq!(p, (prev + DETECT_PERIOD_S).min(t_max), "t = {t}");
            reached_t |= p == t_max;
        }
        if t > slew_end {
            // outside: max(prev − RΔt, 0)
            assert_eq!(p, (prev - decay * DETECT_PERIOD_S).max(0.0), "t = {t}");
            reached_zero_again |= p == 0.0;
        }
        prev = p;
    }
    assert!(reached_t, "the clamp at T was not exercised");
    assert!(reached_zero_again, "the clamp at 0 was not exercised");
}

// ---- IVP plausibility ----------------------------------------------------------------------------------

const DEG: f64 = std::f64::consts::PI / 180.0;

/// A vector set at epoch `k`: the given inertial vectors (name, direction, rate) and body vector X.
fn vector_set(k: u64, inertial: &[(&str, Vec3, Vec3)]) -> VectorSet {
    let mut v = VectorSet {
        header: Header::new(k, k),
        ..Default::default()
    };
    for (i, (n, d, nu)) in inertial.iter().enumerate() {
        v.inertial[i] = InertialVector {
            name: name(n),
            dir: arr(&d.normalize()),
            nu: arr(nu),
        };
    }
    v.n_inertial = inertial.len() as u32;
    v.body[0] = BodyVector {
        name: name("X"),
        dir: [1.0, 0.0, 0.0],
    };
    v.n_body = 1;
    v
}

/// `v` as IVP republishes it at epoch `k` (a stale set: same vectors, new header).
fn restamp(v: &VectorSet, k: u64) -> VectorSet {
    let mut x = *v;
    x.header = Header::new(k, k);
    x
}

/// Detection with an empty constraint table behind an ACM at rest: only the vector checks act.
fn ivp_detection() -> Detection {
    Detection::new(
        DetectConfig {
            table: Table::new(),
            limits: limits_rcs(),
            params: CmtParams::default(),
        },
        acm_at_rest(0).state,
    )
    .unwrap()
}

fn acm_at_rest(k: u64) -> AcmCommand {
    ConstRate {
        r0: exp_rot(&Vec3::zeros()),
        w: Vec3::zeros(),
    }
    .at(k)
}

fn step_ivp(d: &mut Detection, k: u64, v: &VectorSet) -> DetectOutput {
    let a = acm_at_rest(k);
    d.step(&DetectInput {
        epoch: k,
        acm: Some(&a),
        vectors: Some(v),
        avoid: None,
        ground: &[],
    })
}

fn has_event(o: &DetectOutput, pat: &str) -> bool {
    o.events.iter().any(|e| e.text.as_str().contains(pat))
}

fn substituted(o: &DetectOutput) -> bool {
    o.cmd.flags & cmd_flags::INPUT_SUBSTITUTED != 0
}

/// C1 along z turning at 0.005 °/s about x (perpendicular), F fixed.
fn slow_world(k: u64) -> VectorSet {
    let t = k as f64 * DETECT_PERIOD_S;
    let nu = Vec3::x() * (0.005 * DEG);
    vector_set(
        k,
        &[
            ("C1", rotate_by_rate(&Vec3::z(), &nu, t), nu),
            ("F", Vec3::new(0.3, -0.5, 0.8), Vec3::zeros()),
        ],
    )
}

/// Smallest n ≥ 1 with `f(n)`.
fn first_n(f: impl Fn(f64) -> bool) -> u64 {
    (1..10_000).find(|&n| f(n as f64)).unwrap()
}

#[test]
fn slow_stale_vector_is_caught_within_the_derived_bound() {
    let nu = 0.005 * DEG;
    let per_cycle = nu * DETECT_PERIOD_S; // how far the stale C1 falls behind per cycle, rad
    let drift = IVP_TRACK_DRIFT * DETECT_PERIOD_S; // drift allowance per cycle since the anchoring
                                                   // too slow for the one-cycle check: without the track it would never be caught
    assert!(per_cycle < IVP_TOLERANCE);
    // Bound. Stale from epoch s, the set at s + j is j·per_cycle off its track. Caught at j = n0 after
    // an anchoring at or before s with no re-anchoring in between (the tolerance grows by `drift` per
    // cycle since the anchoring); at most n1 if the anchoring is up to IVP_TRACK_CYCLES old. The
    // periodic re-anchoring can fall on the stale set (at j0 ≤ n1 − 1: the set there passed); the error
    // then starts again from zero and is caught n0 cycles later. So at most (n1 − 1) + n0 cycles.
    let n0 = first_n(|n| per_cycle * n > IVP_TOLERANCE + drift * n);
    let n1 = first_n(|n| per_cycle * n > IVP_TOLERANCE + drift * IVP_TRACK_CYCLES as f64);
    let bound = n1 - 1 + n0;
    assert_eq!((n0, n1, bound), (10, 11, 20), "0.005 deg/s: 1.25 to 2.5 s");

    // every phase of the stale start against the re-anchoring period
    let mut base = ivp_detection();
    let first_s = 3 * IVP_TRACK_CYCLES + 7;
    for k in 0..first_s {
        let o = step_ivp(&mut base, k, &slow_world(k));
        assert!(
            !substituted(&o) && o.events.is_empty(),
            "k = {k}: {:?}",
            o.events
        );
    }
    let mut worst = 0;
    for s in first_s..first_s + IVP_TRACK_CYCLES + 1 {
        let mut d = base.clone();
        let stale = slow_world(s);
        let mut caught = None;
        for k in s..s + bound + 5 {
            let o = step_ivp(&mut d, k, &restamp(&stale, k));
            if has_event(&o, "stale or jumped") {
                assert!(substituted(&o), "s = {s}: caught at {k} but the set used");
                assert!(has_event(&o, "IVP vector C1 "), "{:?}", o.events);
                caught = Some(k - s);
                break;
            }
            assert!(
                !substituted(&o),
                "s = {s}, k = {k}: substituted without an event"
            );
        }
        let c =
            caught.unwrap_or_else(|| panic!("stale from {s} not caught in {} cycles", bound + 5));
        assert!(
            c <= bound,
            "stale from {s} caught after {c} > {bound} cycles"
        );
        worst = worst.max(c);
        step_ivp(&mut base, s, &slow_world(s));
    }
    // the bound is reached (the re-anchoring case is exercised) and no phase exceeds it
    assert_eq!(worst, bound);
}

#[test]
fn slow_stale_vector_keeps_the_resync_behaviour() {
    let mut d = ivp_detection();
    let s = 500;
    for k in 0..s {
        step_ivp(&mut d, k, &slow_world(k));
    }
    let stale = slow_world(s);
    let mut first = None;
    let mut resync = None;
    for k in s..s + 60 {
        let o = step_ivp(&mut d, k, &restamp(&stale, k));
        if has_event(&o, "stale or jumped") && first.is_none() {
            first = Some(k);
        }
        if has_event(&o, "re-synchronised") {
            resync = Some(k);
            assert!(!substituted(&o), "the re-synchronised set is used");
            break;
        }
        if first.is_some() {
            assert!(
                substituted(&o),
                "k = {k}: the last good set is extrapolated"
            );
        }
    }
    let first = first.expect("stale not caught");
    assert_eq!(resync, Some(first + IVP_RESYNC_CYCLES as u64 - 1));
}

/// A tabulated direction: constant angular velocity between knots, the rate stepping at each knot
/// (IVP's `Table` model: continuous direction, piecewise constant ν).
struct Tabulated {
    /// (t_i, direction at t_i, rate on [t_i, t_{i+1}))
    knots: Vec<(f64, Vec3, Vec3)>,
}

impl Tabulated {
    /// Knots `gaps[i % ..]` apart, the rate changing by `steps[i % ..]` (rad/s) at knot i.
    fn new(dir0: Vec3, nu0: Vec3, t_end: f64, gaps: &[f64], steps: &[Vec3]) -> Tabulated {
        let mut knots = vec![(0.0, dir0.normalize(), nu0)];
        let mut i = 0;
        while knots.last().unwrap().0 < t_end {
            let (t, d, nu) = *knots.last().unwrap();
            let t2 = t + gaps[i % gaps.len()];
            let d2 = rotate_by_rate(&d, &nu, t2 - t).normalize();
            knots.push((t2, d2, nu + steps[i % steps.len()]));
            i += 1;
        }
        Tabulated { knots }
    }

    fn at(&self, t: f64) -> (Vec3, Vec3) {
        let i = self.knots.partition_point(|k| k.0 <= t) - 1;
        let (ti, d, nu) = self.knots[i];
        (rotate_by_rate(&d, &nu, t - ti).normalize(), nu)
    }
}

#[test]
fn legitimate_vectors_are_never_flagged() {
    let t_end = 2400.0;
    // rate changes of 0.02 deg/s, the size the tolerance is meant for
    let dnu = 0.02 * DEG;
    // knot spacing off the cycle grid, on it, two knots inside one cycle, knots in consecutive cycles;
    // rate steps in changing directions (summing to zero over six knots)
    let tab = Tabulated::new(
        Vec3::new(0.2, 0.9, 0.1),
        Vec3::new(0.0, -0.1, 0.9).normalize() * (0.1 * DEG),
        t_end,
        &[7.3, 0.05, 12.0, 3.33, 0.125, 20.0, 0.9],
        &[
            Vec3::x() * dnu,
            Vec3::y() * dnu,
            -Vec3::x() * dnu,
            Vec3::z() * dnu,
            -Vec3::y() * dnu,
            -Vec3::z() * dnu,
        ],
    );
    assert!(tab.knots.len() > 300, "{} knots", tab.knots.len());
    // dense knots (every 0.93 s, off the grid) with the rate ramping up to 0.6 deg/s and down again
    // about one axis: the errors of dead-reckoning across the knots add up unless each knot
    // re-anchors the vector
    let axis = Vec3::new(1.0, 0.0, 0.2).normalize();
    let ramp: Vec<Vec3> = (0..60)
        .map(|i| axis * if i < 30 { dnu } else { -dnu })
        .collect();
    let ramped = Tabulated::new(Vec3::y(), Vec3::zeros(), t_end, &[0.93], &ramp);
    let slow = Vec3::x() * (0.005 * DEG);
    let fast = Vec3::new(0.3, 0.4, -0.2).normalize() * (0.7 * DEG);
    let world = |k: u64| {
        let t = k as f64 * DETECT_PERIOD_S;
        let (dt, nut) = tab.at(t);
        let (dr, nur) = ramped.at(t);
        vector_set(
            k,
            &[
                ("FIXED", Vec3::new(0.3, -0.5, 0.8), Vec3::zeros()),
                ("SLOW", rotate_by_rate(&Vec3::z(), &slow, t), slow),
                ("FAST", rotate_by_rate(&Vec3::y(), &fast, t), fast),
                ("TAB", dt, nut),
                ("RAMP", dr, nur),
            ],
        )
    };
    let mut d = ivp_detection();
    let n = (t_end / DETECT_PERIOD_S) as u64;
    for k in 0..n {
        let o = step_ivp(&mut d, k, &world(k));
        assert!(
            o.events.is_empty() && !substituted(&o),
            "t = {} s: {:?}",
            k as f64 * DETECT_PERIOD_S,
            o.events
                .iter()
                .map(|e| e.text.as_str().to_string())
                .collect::<Vec<_>>()
        );
    }
}

#[test]
fn jumps_are_caught_at_once() {
    let fast = Vec3::z() * (0.5 * DEG);
    let world = |k: u64| {
        let mut v = slow_world(k);
        let t = k as f64 * DETECT_PERIOD_S;
        v.inertial[2] = InertialVector {
            name: name("C2"),
            dir: arr(&rotate_by_rate(&Vec3::x(), &fast, t)),
            nu: arr(&fast),
        };
        v.n_inertial = 3;
        v
    };
    let mut base = ivp_detection();
    for k in 0..600 {
        assert!(step_ivp(&mut base, k, &world(k)).events.is_empty());
    }
    let jump = 2.0 * IVP_TOLERANCE;
    // C1 (slow) jumps sideways, C2 (fast) jumps ahead along its path
    let side = exp_rot(&(Vec3::y() * jump));
    type Jump<'a> = &'a dyn Fn(Vec3) -> Vec3;
    let cases: [(&str, usize, Jump); 2] = [
        ("C1", 0, &|d| side * d),
        ("C2", 2, &|d| rotate_by_rate(&d, &fast, jump / fast.norm())),
    ];
    for (vname, i, f) in cases {
        let mut d = base.clone();
        let s = 600;
        let jumped = |k: u64| {
            let mut v = world(k);
            v.inertial[i].dir = arr(&f(Vec3::from(v.inertial[i].dir)).normalize());
            v
        };
        let o = step_ivp(&mut d, s, &jumped(s));
        assert!(
            has_event(&o, "stale or jumped"),
            "{vname}: not caught at once"
        );
        assert!(
            has_event(&o, &format!("IVP vector {vname} ")),
            "{:?}",
            o.events
        );
        assert!(substituted(&o));
        for k in s + 1..s + IVP_RESYNC_CYCLES as u64 - 1 {
            let o = step_ivp(&mut d, k, &jumped(k));
            assert!(substituted(&o) && o.events.is_empty(), "{vname} k = {k}");
        }
        let k = s + IVP_RESYNC_CYCLES as u64 - 1;
        let o = step_ivp(&mut d, k, &jumped(k));
        assert!(has_event(&o, "re-synchronised"), "{vname}: no re-sync");
        // from then on the jumped geometry is accepted (it moves as its rates say)
        for k in k + 1..k + 3 * IVP_TRACK_CYCLES {
            let o = step_ivp(&mut d, k, &jumped(k));
            assert!(
                o.events.is_empty() && !substituted(&o),
                "{vname} k = {k}: {:?}",
                o.events
            );
        }
    }
}

#[test]
fn restored_detection_checks_ivp_identically() {
    let mut a = ivp_detection();
    // the track anchored 2 * IVP_TRACK_CYCLES, 44 cycles before the checkpoint
    let k_cp = 2 * IVP_TRACK_CYCLES + 44;
    for k in 0..k_cp {
        step_ivp(&mut a, k, &slow_world(k));
    }
    let mut b = Detection::restore(&a.checkpoint(), acm_at_rest(0).state).unwrap();
    let stale = slow_world(k_cp);
    let mut caught = None;
    let mut mid = None;
    for k in k_cp..k_cp + 80 {
        let v = restamp(&stale, k);
        let (oa, ob) = (step_ivp(&mut a, k, &v), step_ivp(&mut b, k, &v));
        assert_eq!(oa.cmd, ob.cmd, "k = {k}");
        assert_eq!(oa.events, ob.events, "k = {k}");
        if caught.is_none() && has_event(&oa, "stale or jumped") {
            caught = Some(k);
        }
        if caught.is_some_and(|c| k == c + 3) {
            // and a checkpoint in the middle of the disagreement re-synchronises at the same cycle
            mid = Some(Detection::restore(&a.checkpoint(), acm_at_rest(0).state).unwrap());
        } else if let Some(m) = mid.as_mut() {
            let om = step_ivp(m, k, &v);
            assert_eq!(oa.cmd, om.cmd, "k = {k}");
            assert_eq!(oa.events, om.events, "k = {k}");
        }
    }
    assert!(caught.is_some_and(|c| c - k_cp <= 20), "caught {caught:?}");
    // a corrupt IVP state in the checkpoint is refused
    let mut cp = a.checkpoint();
    cp.ivp_mismatch = IVP_RESYNC_CYCLES;
    assert!(Detection::restore(&cp, acm_at_rest(0).state).is_err());
    let mut cp = a.checkpoint();
    cp.ivp_track.inertial[0].dir = [f64::NAN; 3];
    assert!(Detection::restore(&cp, acm_at_rest(0).state).is_err());
}

/// The merge's coast test (`detect::coast_clear`): ACM's state coasted with zero acceleration for
/// `MERGE_COAST_S` must stay out of every hard cone with the stopping distance to spare at the end.
mod merge_coast {
    use cmt_core::detect::{coast_clear, MERGE_COAST_S};
    use cmt_core::geom::Geo;
    use cmt_math::{arr, exp_rot, propagate_n, quat, Vec3};
    use ipc_types::AttitudeState;
    use proptest::prelude::*;

    const MARGIN: f64 = 1.7e-3;
    const ALPHA: f64 = 0.35e-3;

    fn cone() -> Geo {
        Geo {
            c: Vec3::z(),
            nu: Vec3::zeros(),
            b: Vec3::x(),
            half_angle: 30f64.to_radians(),
        }
    }

    /// ACM with body x `sep` rad beyond the cone's edge, moving straight at it at `closing` rad/s
    /// (negative: away).
    fn acm(sep: f64, closing: f64) -> AttitudeState {
        let g = cone();
        // x̂ at angle θ from ẑ in the x–z plane: rotate about −y by 90° − θ
        let th = g.half_angle + sep;
        let r = exp_rot(&(Vec3::y() * -(std::f64::consts::FRAC_PI_2 - th)));
        assert!((g.theta(&r, 0.0) - th).abs() < 1e-12);
        let lambda = g.eval(&r, &Vec3::zeros(), 0.0).lambda;
        AttitudeState {
            q: quat(&r),
            w: arr(&(-lambda * closing)),
            a: [0.0; 3],
        }
    }

    #[test]
    fn a_coast_that_could_not_stop_holds_the_merge() {
        let g = [cone()];
        // 40 mrad out at 5 mrad/s: 20 mrad left after the 4 s coast, 36 mrad needed to stop
        assert!(!coast_clear(&g, &acm(0.040, 5e-3), ALPHA, MARGIN));
        // the same place at rest, moving away, or closing slowly: clear
        assert!(coast_clear(&g, &acm(0.040, 0.0), ALPHA, MARGIN));
        assert!(coast_clear(&g, &acm(0.040, -5e-3), ALPHA, MARGIN));
        assert!(coast_clear(&g, &acm(0.040, 1e-3), ALPHA, MARGIN));
        // already within the margin: never
        assert!(!coast_clear(&g, &acm(1e-3, 0.0), ALPHA, MARGIN));
        // no hard cone: always
        assert!(coast_clear(&[], &acm(0.0, 5e-3), ALPHA, MARGIN));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
        /// Whenever the test clears a merge, the coast itself, sampled at 50 ms, keeps the margin and its end
        /// can still be braked outside (1-D along the escape axis at `ALPHA`, as the stopping distance says).
        #[test]
        fn a_cleared_coast_keeps_out(
            sep in 0.0f64..0.2,
            rate in prop::array::uniform3(-8e-3f64..8e-3),
        ) {
            let mut s = acm(sep, 0.0);
            s.w = rate;
            let g = cone();
            if coast_clear(&[g], &s, ALPHA, MARGIN) {
                let (mut r, w) = (cmt_math::rot(&s.q), Vec3::from(rate));
                for k in 1..=80 {
                    r = propagate_n(&r, &w, &Vec3::zeros(), MERGE_COAST_S / 80.0, 1).0;
                    let th = g.theta(&r, 0.0);
                    // between the 0.5 s samples a grazing path dips by at most (|ω|·0.25 s)²·cot θ / 2 ≈ 1e-5 rad
                    prop_assert!(th >= g.half_angle + MARGIN - 3e-5, "sample {k}: {th}");
                }
                let e = g.eval(&r, &w, 0.0);
                prop_assert!(e.theta - e.closing.max(0.0).powi(2) / (2.0 * ALPHA) >= g.half_angle + MARGIN - 1e-9);
            }
        }
    }
}

/// Detection's joint imminence (`Detection::joint_imminent`, [design]): a body vector heading at speed
/// for the narrow corridor between two hard cones is imminent for both, though each cone alone is not —
/// stopping short of one along its own escape axis is not possible without nearing the other, and the
/// brake that serves both decelerates each only by the part of the rate that closes on it. Deliberately
/// conservative: ACM's straight pass through the corridor (5 mrad each side) would itself stay out.
#[test]
fn a_fast_approach_to_a_narrow_corridor_is_imminent_for_both_cones() {
    let half: f64 = 30.0;
    let gap = 0.005;
    // cone axes in the x–y plane, 30° + 5 mrad either side of x
    let a = half.to_radians() + gap;
    let world = World {
        inertial: vec![
            ("P".into(), Vec3::new(a.cos(), a.sin(), 0.0), Vec3::zeros()),
            ("M".into(), Vec3::new(a.cos(), -a.sin(), 0.0), Vec3::zeros()),
        ],
        body: vec![("X".into(), Vec3::x())],
    };
    // x̂ 88 mrad above the plane, moving down (about +y) at 12 mrad/s: 40 mrad above it after the 4 s
    // look-ahead, closing on each cone at 0.8 mrad/s with 6.8 mrad to go
    let acm = ConstRate {
        r0: exp_rot(&(Vec3::y() * -0.088)),
        w: Vec3::new(0.0, 0.012, 0.0),
    };
    let imminent = |entries: &[ConstraintEntry]| {
        let r = run(
            &world,
            entries,
            limits_rcs(),
            CmtParams::default(),
            &|k| acm.at(k),
            1,
        );
        r.rows[0].imminent_mask
    };
    let p = entry("KP", "P", "X", half, 0.0, 0.0);
    let m = entry("KM", "M", "X", half, 0.0, 0.0);
    assert_eq!(
        imminent(&[p]),
        0,
        "one cone alone is saved by its own escape"
    );
    assert_eq!(imminent(&[m]), 0);
    assert_eq!(imminent(&[p, m]), 0b11, "together neither is");
    // slowly (3 mrad/s) the brake suffices for both
    let slow = ConstRate {
        r0: exp_rot(&(Vec3::y() * -0.052)),
        w: Vec3::new(0.0, 0.003, 0.0),
    };
    let r = run(
        &world,
        &[p, m],
        limits_rcs(),
        CmtParams::default(),
        &|k| slow.at(k),
        1,
    );
    assert_eq!(r.rows[0].imminent_mask, 0);
}

#[test]
fn a_timed_cone_whose_exit_a_hard_cone_blocks_is_imminent_sooner() {
    // `workload::timed_lens`: x̂ 4 mrad outside a hard cone, ACM turning along that cone's edge into a
    // timed cone that overlaps it, 10 mrad ahead. The closed-form estimate (SPEC §4.2) sees the timed
    // cone alone and lets ACM go on; the escape rollout from ACM's 4 s state sees the crawl along the
    // hard edge that leaving takes, and fails: the cone it fails is declared imminent (the timed cone
    // when the rollout's escape kept the hard edge strictly; since the escape, leaving a timed cone
    // beside a hard one, prefers the exit while the hard slack exceeds `keep_margin + follow_margin`,
    // the rollout comes within `keep_margin` of the hard edge first and names the hard cone)
    let (world, entries) = cmt_core::workload::timed_lens();
    let mask = |w: f64, entries: &[ConstraintEntry]| {
        let acm = ConstRate {
            r0: exp_rot(&Vec3::zeros()),
            w: Vec3::new(0.0, 0.0, w),
        };
        run(
            &world,
            entries,
            limits_rcs(),
            CmtParams::default(),
            &|k| acm.at(k),
            1,
        )
        .rows[0]
            .imminent_mask
    };
    // 6 mrad/s: 24 mrad in 4 s, the edge passed
    assert_eq!(
        mask(0.006, &entries[1..]),
        0,
        "alone, the pass-through fits in 60 s"
    );
    let both = mask(0.006, &entries);
    assert!(
        both != 0 && both & !0b11 == 0,
        "with the hard cone it does not: {both:#b}"
    );
    // 2 mrad/s: stops short of the timed cone
    assert_eq!(mask(0.002, &entries), 0);
}

#[test]
fn a_timed_check_counts_the_budget_cmt_has_spent_not_only_acms_path() {
    // ACM at rest 0.1 rad deep in a timed cone (T 60 s): leaving from rest takes about 24 s at α_min.
    // Detection alone (both accumulators 0) lets ACM stay. After an avoidance that kept CMT inside
    // the cone for 40 s while ACM's path was elsewhere, SPEC §4.2's accumulator (along ACM's path) is
    // still 0 but the body vector has 20 s left: following ACM now would overrun, so it is imminent.
    let world = World {
        inertial: vec![("Z".into(), Vec3::z(), Vec3::zeros())],
        body: vec![("X".into(), Vec3::x())],
    };
    // a cone of half-angle π/2 − 0.2 rad about ẑ; x̂ tilted 0.3 rad toward ẑ: 0.1 rad inside
    let half = (std::f64::consts::FRAC_PI_2 - 0.2).to_degrees();
    let acm = ConstRate {
        r0: exp_rot(&(Vec3::y() * -0.3)),
        w: Vec3::zeros(),
    };
    let mut det = detection(
        &world,
        &[entry("KT", "Z", "X", half, 60.0, 0.0)],
        acm.at(0).state,
    );
    let step = |det: &mut Detection, k: u64| {
        let (a, v) = (acm.at(k), world.vectors(k));
        det.step(&DetectInput {
            epoch: k,
            acm: Some(&a),
            vectors: Some(&v),
            avoid: None,
            ground: &[],
        })
        .telemetry
        .imminent_mask
    };
    assert_eq!(
        step(&mut det, 0),
        0,
        "with the whole budget left ACM may stay"
    );
    let mut cp = det.checkpoint();
    assert!(cp.runtime[0].tacc_pred < 1.0);
    cp.runtime[0].tacc_cmt = 40.0;
    let mut spent = Detection::restore(&cp, acm.at(0).state).unwrap();
    assert_eq!(step(&mut spent, 1), 1, "20 s left cannot cover a 24 s exit");
}
