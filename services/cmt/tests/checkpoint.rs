//! A detection restored from its checkpoint continues exactly as the original, even across skipped
//! cycles (a restarted process resumes later than it stopped).
mod common;
use cmt_core::table::{NameLists, Table};
use cmt_core::{avoid, DetectConfig, DetectInput, Detection};
use cmt_math::{exp_rot, Vec3};
use common::*;
use ipc_types::*;

fn setup() -> (World, ConstRate, Detection) {
    let d = std::f64::consts::PI / 180.0;
    let world = World {
        inertial: vec![("Z".into(), Vec3::z(), Vec3::zeros())],
        body: vec![("X".into(), Vec3::x())],
    };
    let acm = ConstRate {
        r0: exp_rot(&(Vec3::y() * (-20.0 * d))),
        w: Vec3::new(0.0, -0.5 * d, 0.0),
    };
    let det = detection(
        &world,
        &[entry("K", "Z", "X", 30.0, 0.0, 0.0)],
        acm.at(0).state,
    );
    (world, acm, det)
}

/// Step detection + avoidance over epochs `ks`, returning the commands.
fn drive(
    det: &mut Detection,
    world: &World,
    acm: &ConstRate,
    ks: impl Iterator<Item = u64>,
    pending: &mut Option<AvoidResult>,
) -> Vec<CmtCommand> {
    drive_by(det, world, &|k| acm.at(k), ks, pending)
}

/// [`drive`] with ACM's command a function of the epoch.
fn drive_by(
    det: &mut Detection,
    world: &World,
    acm: &dyn Fn(u64) -> AcmCommand,
    ks: impl Iterator<Item = u64>,
    pending: &mut Option<AvoidResult>,
) -> Vec<CmtCommand> {
    let mut out = Vec::new();
    for k in ks {
        let a = acm(k);
        let v = world.vectors(k);
        let due = pending.filter(|r| r.apply_epoch == k);
        let o = det.step(&DetectInput {
            epoch: k,
            acm: Some(&a),
            vectors: Some(&v),
            avoid: due.as_ref(),
            ground: &[],
        });
        if let Some(req) = &o.request {
            *pending = Some(avoid::avoid(req, k));
        }
        out.push(o.cmd);
    }
    out
}

#[test]
fn restored_detection_continues_identically() {
    let (world, acm, mut a) = setup();
    let mut pa = None;
    // well into the avoidance
    drive(&mut a, &world, &acm, 0..8 * 90, &mut pa);
    assert!(a.engaged(), "avoidance should be engaged by now");
    let cp = a.checkpoint();
    let mut b = Detection::restore(&cp, acm.at(0).state).unwrap();
    let mut pb = pa;
    let xa = drive(&mut a, &world, &acm, 8 * 90..8 * 200, &mut pa);
    let xb = drive(&mut b, &world, &acm, 8 * 90..8 * 200, &mut pb);
    assert_eq!(xa, xb);
}

/// Restoring is exact: at every cycle of an engagement, the checkpoint of the restored detection equals
/// the checkpoint it was restored from, bit for bit (the predicted state's attitude was renormalised on
/// the way in, which moves the last bit of some quaternions: a restarted process then drifted from the
/// one it replaced).
#[test]
fn a_checkpoint_restores_bit_for_bit() {
    let (world, acm, mut a) = setup();
    let mut pa = None;
    drive(&mut a, &world, &acm, 0..8 * 90, &mut pa);
    assert!(a.engaged());
    for k in 8 * 90..8 * 200 {
        drive(&mut a, &world, &acm, k..k + 1, &mut pa);
        let cp = a.checkpoint();
        let back = Detection::restore(&cp, acm.at(0).state)
            .unwrap()
            .checkpoint();
        assert!(
            back == cp,
            "epoch {k}: {:?} restored as {:?}",
            cp.next_q,
            back.next_q
        );
    }
}

#[test]
fn skipped_cycles_keep_the_commanded_path() {
    let (world, acm, mut a) = setup();
    let mut pa = None;
    drive(&mut a, &world, &acm, 0..8 * 90 + 3, &mut pa);
    assert!(a.engaged());
    let mut b = Detection::restore(&a.checkpoint(), acm.at(0).state).unwrap();
    let mut pb = pa;
    // a steps every cycle; b misses 5 cycles (no result is due in between)
    let k0 = 8 * 90 + 3;
    let xa = drive(&mut a, &world, &acm, k0..k0 + 10, &mut pa);
    let xb = drive(&mut b, &world, &acm, k0 + 5..k0 + 10, &mut pb);
    for (x, y) in xa[5..].iter().zip(&xb) {
        assert_eq!(x.state.q, y.state.q);
        assert_eq!(x.state.w, y.state.w);
    }
}

#[test]
fn corrupt_checkpoint_is_refused() {
    let (world, acm, mut a) = setup();
    let mut pa = None;
    drive(&mut a, &world, &acm, 0..100, &mut pa);
    let mut cp = a.checkpoint();
    cp.n_constraints = 99;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    let mut cp = a.checkpoint();
    cp.mode = 42;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    let mut cp = a.checkpoint();
    cp.out.q = [f64::NAN; 4];
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    // engaged: the predicted state is checkpointed, and must be a unit quaternion
    drive(&mut a, &world, &acm, 100..8 * 90, &mut pa);
    let mut cp = a.checkpoint();
    assert!(Detection::restore(&cp, acm.at(0).state).is_ok());
    cp.next_q = [0.0, 0.0, 2.0, 0.0];
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
}

/// The engagement state of a checkpoint must be one a detection can be in: engaged (flag bit 0) with
/// a predicted state (bit 3) and a mode other than PASS, or not engaged with none of the engagement's
/// fields set.
#[test]
fn an_impossible_engagement_state_is_refused() {
    let (world, acm, mut a) = setup();
    let mut pa = None;
    drive(&mut a, &world, &acm, 0..100, &mut pa);
    assert!(!a.engaged());
    let idle = a.checkpoint();
    assert!(Detection::restore(&idle, acm.at(0).state).is_ok());
    let mut cp = idle;
    cp.mode = 1;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    let mut cp = idle;
    cp.flags |= 1 << 4;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    let mut cp = idle;
    cp.away_s = 2.0;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    drive(&mut a, &world, &acm, 100..8 * 90, &mut pa);
    assert!(a.engaged());
    let engaged = a.checkpoint();
    assert!(Detection::restore(&engaged, acm.at(0).state).is_ok());
    let mut cp = engaged;
    cp.flags &= !(1 << 3);
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    let mut cp = engaged;
    cp.mode = 0;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
    let mut cp = engaged;
    cp.flags &= !1;
    assert!(Detection::restore(&cp, acm.at(0).state).is_err());
}

/// Two overlapping hard cones on one body vector across ACM's slew (138° about z at 0.5°/s, then a
/// hold): the goal lies beyond the union, and CMT follows a waypoint of its route round it. Detection
/// checkpointed there and restored continues with the same route and the same commands; avoidance itself
/// keeps nothing (each result is computed from its request alone).
#[test]
fn restored_detection_continues_on_the_same_route() {
    let d = std::f64::consts::PI / 180.0;
    let azel = |az: f64, el: f64| {
        Vec3::new(
            (el * d).cos() * (az * d).cos(),
            (el * d).cos() * (az * d).sin(),
            (el * d).sin(),
        )
    };
    let world = World {
        inertial: vec![
            ("C1".into(), azel(62.7, -8.3), Vec3::zeros()),
            ("C2".into(), azel(33.7, -23.3), Vec3::zeros()),
        ],
        body: vec![("X".into(), Vec3::x())],
    };
    let (i, b) = world.names();
    let names = NameLists {
        inertial: &i,
        body: &b,
    };
    let mut table = Table::new();
    for e in [
        entry("K1", "C1", "X", 24.7, 0.0, 0.0),
        entry("K2", "C2", "X", 19.8, 0.0, 0.0),
    ] {
        table.add(&e, &names).unwrap();
    }
    let (rate, stop) = (0.5 * d, 138.0 * d);
    let acm = move |k: u64| {
        let t = k as f64 * DETECT_PERIOD_S;
        let moving = t * rate < stop;
        AcmCommand {
            header: Header::new(k, k),
            state: AttitudeState {
                q: cmt_math::quat(&exp_rot(&(Vec3::z() * (t * rate).min(stop)))),
                w: if moving { [0.0, 0.0, rate] } else { [0.0; 3] },
                a: [0.0; 3],
            },
            segment: 0,
            _pad: 0,
        }
    };
    let mut a = Detection::new(
        DetectConfig {
            table,
            limits: limits_rcs(),
            params: CmtParams::default(),
        },
        acm(0).state,
    )
    .unwrap();
    let mut pa = None;
    // run until CMT follows a waypoint (not the goal itself), then a little further into the cycle
    let mut k = 0;
    while k < 8 * 400 {
        drive_by(&mut a, &world, &acm, k..k + 16, &mut pa);
        k += 16;
        let r = a.checkpoint().route;
        if r.status == RouteStatus::Planned.code() && r.next < r.n_waypoints {
            break;
        }
    }
    let cp = a.checkpoint();
    assert!(
        a.engaged() && cp.route.next < cp.route.n_waypoints,
        "no waypoint followed by {k}: {:?}",
        cp.route
    );
    drive_by(&mut a, &world, &acm, k..k + 5, &mut pa);
    let cp = a.checkpoint();
    let mut b = Detection::restore(&cp, acm(0).state).unwrap();
    assert_eq!(b.checkpoint().route, cp.route);
    let mut pb = pa;
    let xa = drive_by(&mut a, &world, &acm, k + 5..8 * 500, &mut pa);
    let xb = drive_by(&mut b, &world, &acm, k + 5..8 * 500, &mut pb);
    assert_eq!(xa, xb);
    // and the route was followed to a rejoin
    assert!(!a.engaged(), "not rejoined by 500 s");
}
