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
    let (i, b) = world.names();
    let mut table = Table::new();
    table
        .add(
            &entry("K", "Z", "X", 30.0, 0.0, 0.0),
            &NameLists {
                inertial: &i,
                body: &b,
            },
        )
        .unwrap();
    let det = Detection::new(
        DetectConfig {
            table,
            limits: limits_rcs(),
            params: CmtParams::default(),
        },
        acm.at(0).state,
    )
    .unwrap();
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
    let mut out = Vec::new();
    for k in ks {
        let a = acm.at(k);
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
}
