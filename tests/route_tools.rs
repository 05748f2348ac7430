//! Ad-hoc tools for the route planner (`cargo test --release --test route_tools tool_ -- --ignored
//! --nocapture` with the environment variables each names).

use cmt::scenario::Scenario;
use cmt::sim::Services;
use cmt_core::route::{search_level, Budget, Cone, Space, LEVELS};
use ipc_types::AvoidRequest;
use std::path::PathBuf;

/// The avoidance requests of a scenario run lock-step without faults, in order.
fn requests(sc: &Scenario) -> Vec<AvoidRequest> {
    let mut sv = Services::build(sc).unwrap();
    let n = cmt::sim::cycles(sc);
    let mut out = Vec::new();
    let mut pending: Option<ipc_types::AvoidResult> = None;
    for k in 0..n {
        let acm = sv.acm.step(k);
        let v = sv.ivp.step(k);
        let due = pending.filter(|r| r.apply_epoch == k);
        let o = sv.monitor.detect.step(&cmt_core::DetectInput {
            epoch: k,
            acm: Some(&acm),
            vectors: Some(&v),
            avoid: due.as_ref(),
            ground: &[],
        });
        if let Some(req) = o.request {
            pending = Some(cmt_core::avoid::avoid(&req, k));
            out.push(req);
        }
    }
    out
}

/// `CMT_SCENARIO=FILE CMT_T=SECONDS`: each lattice level's search, with its own budget, on the
/// request released nearest that time (all AVOID cones, then the hard ones alone).
#[test]
#[ignore = "tool: needs CMT_SCENARIO and CMT_T"]
fn tool_route_levels() {
    let path = PathBuf::from(std::env::var("CMT_SCENARIO").expect("CMT_SCENARIO"));
    let t: f64 = std::env::var("CMT_T").expect("CMT_T").parse().unwrap();
    let sc = Scenario::load(&path).unwrap();
    let reqs = requests(&sc);
    let req = reqs
        .iter()
        .min_by(|a, b| (a.header.t - t).abs().total_cmp(&(b.header.t - t).abs()))
        .expect("no avoidance request");
    let (plan, ctx, start) = cmt_core::avoid::plan(req).unwrap();
    println!(
        "request at {} s: goal error {:.4} rad, route in {:?}",
        req.header.t, plan.goal_error, req.route.status
    );
    for hard_only in [false, true] {
        let cones: Vec<Cone> = ctx
            .active
            .iter()
            .filter(|c| !(hard_only && c.timed))
            .map(|c| Cone {
                c: c.geo.c_at(start.tau),
                b: c.geo.b,
                half: c.geo.half_angle,
            })
            .collect();
        let space = Space::new(&cones);
        println!(
            "{} cones; clearance at the state {:.4}, at the goal {:.4}",
            cones.len(),
            space.clearance(&start.r),
            space.clearance(&plan.goal.r)
        );
        for div in LEVELS {
            let mut b = Budget::new(1_000_000);
            let t0 = std::time::Instant::now();
            let out = search_level(&space, &start.r, &plan.goal.r, div, 0.01, &mut b);
            let what = match &out {
                cmt_core::route::LevelOutcome::Found(p) => format!("found, {} nodes", p.len()),
                o => format!("{o:?}"),
            };
            println!(
                "  pi/{div}: {what}; {} work units, {:.1} ms",
                b.used,
                t0.elapsed().as_secs_f64() * 1e3
            );
        }
    }
}
