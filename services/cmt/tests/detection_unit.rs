//! Detection's predicted timed accumulator (SPEC §4.2): +Δt per cycle while ACM's predicted attitude is
//! inside, −RΔt outside, clamped to [0, T].

mod common;
use cmt_acm::{Acm, Segment};
use cmt_core::table::{NameLists, Table};
use cmt_core::{DetectConfig, Monitor};
use cmt_math::{exp_rot, quat, Vec3};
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
