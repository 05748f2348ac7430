mod common;
use cmt_math::{exp_rot, Ellipsoid, Vec3};
use common::*;
use ipc_types::*;

#[test]
fn slew_across_hard_cone_never_enters_and_rejoins() {
    let d = std::f64::consts::PI / 180.0;
    let world = World {
        inertial: vec![("Z".into(), Vec3::z(), Vec3::zeros())],
        body: vec![("X".into(), Vec3::x())],
    };
    let r0 = exp_rot(&(Vec3::y() * (-20.0 * d)));
    let acm = ConstRate {
        r0,
        w: Vec3::new(0.0, -0.5 * d, 0.0),
    };
    let run = run(
        &world,
        &[entry("K", "Z", "X", 30.0, 0.0, 0.0)],
        limits_rcs(),
        CmtParams::default(),
        &|k| acm.at(k.min(8 * 280)).with_rate_zero_after(k, 8 * 280),
        8 * 1000,
    );
    let m = min_sep_between(&run, &|_| Vec3::z(), &Vec3::x(), 10);
    let modes: Vec<u32> = run.rows.iter().map(|r| r.cmd.mode).collect();
    let n_av = modes.iter().filter(|&&m| m != 0).count();
    eprintln!(
        "min margin {:.3} mrad, avoiding cycles {}",
        (m - 30.0 * d) * 1e3,
        n_av
    );
    for e in &run.events {
        eprintln!(
            "{:8.3} {:?} {}",
            e.t,
            EventKind::try_from(e.kind).unwrap(),
            e.text.as_str()
        );
    }
    let l = limits_rcs();
    let re = Ellipsoid::new(l.rcs.rate);
    let ae = Ellipsoid::new(l.rcs.accel);
    let mr = run
        .rows
        .iter()
        .map(|r| re.norm(&cmt_math::v3(&r.cmd.state.w)))
        .fold(0.0, f64::max);
    let ma = run
        .rows
        .iter()
        .map(|r| ae.norm(&cmt_math::v3(&r.cmd.state.a)))
        .fold(0.0, f64::max);
    eprintln!("rate ratio {mr} accel ratio {ma}");
    assert!(
        m >= 30.0 * d - 1e-6,
        "cone entered: margin {} mrad",
        (m - 30.0 * d) * 1e3
    );
    assert!(mr <= 1.0 + 1e-9 && ma <= 1.0 + 1e-9);
    assert!(n_av > 0);
    assert_eq!(
        run.rows.last().unwrap().cmd.mode,
        Mode::Pass.code(),
        "did not rejoin"
    );
}
