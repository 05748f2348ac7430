//! Ad-hoc tools for the route planner (`cargo test --release --test route_tools tool_ -- --ignored
//! --nocapture` with the environment variables each names).

use cmt::scenario::Scenario;
use cmt::sim::Services;
use cmt_core::route::{search_level, Budget, Cone, Space, LEVELS};
use ipc_types::AvoidRequest;
use std::path::PathBuf;

/// The avoidance requests of a scenario run lock-step without faults, in order, and the time each
/// avoidance computation took, ns.
fn requests_timed(sc: &Scenario) -> Vec<(AvoidRequest, u64)> {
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
            let t0 = std::time::Instant::now();
            let res = cmt_core::avoid::avoid(&req, k);
            out.push((req, t0.elapsed().as_nanos() as u64));
            pending = Some(res);
        }
    }
    out
}

fn requests(sc: &Scenario) -> Vec<AvoidRequest> {
    requests_timed(sc).into_iter().map(|(r, _)| r).collect()
}

/// `CMT_SCENARIOS=DIR` (a campaign's `scenarios/`, or any directory of scenario files),
/// `CMT_LIMIT=N` (optional, the first N files): the time of every avoidance computation of every
/// scenario run lock-step on this thread — percentiles and the slowest requests, with what their
/// routes did. The machine's load shows in the figures: compare runs made back to back.
#[test]
#[ignore = "tool: needs CMT_SCENARIOS"]
fn tool_avoid_cycle_times() {
    let dir = PathBuf::from(std::env::var("CMT_SCENARIOS").expect("CMT_SCENARIOS"));
    let limit: usize = std::env::var("CMT_LIMIT").map_or(usize::MAX, |v| v.parse().unwrap());
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files.truncate(limit);
    let mut all: Vec<(u64, String)> = Vec::new();
    for f in &files {
        let sc = Scenario::load(f).unwrap();
        for (req, ns) in requests_timed(&sc) {
            let r = cmt_core::avoid::avoid(&req, 1).route;
            let what = format!(
                "{} t={} route {:?} work {}",
                f.file_name().unwrap().to_string_lossy(),
                req.header.t,
                ipc_types::RouteEvent::try_from(r.event),
                r.work
            );
            all.push((ns, what));
        }
    }
    all.sort_by_key(|x| x.0);
    let n = all.len();
    let pct = |p: f64| all[((p * n as f64).ceil() as usize).clamp(1, n) - 1].0 as f64 / 1e3;
    println!(
        "{} scenarios, {n} avoidance cycles: p50 {:.1} us, p99 {:.1}, p99.9 {:.1}, max {:.1}",
        files.len(),
        pct(0.5),
        pct(0.99),
        pct(0.999),
        pct(1.0)
    );
    for (ns, what) in all.iter().rev().take(10) {
        println!("  {:.1} us  {what}", *ns as f64 / 1e3);
    }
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

/// `CMT_BASE=FILE CMT_N=N` (seed 2026): the time to generate each of the first N campaign cases (the
/// route oracle included), the slowest ones, and the oracle's verdicts.
#[test]
#[ignore = "tool: needs CMT_BASE and CMT_N"]
fn tool_generation_times() {
    let path = PathBuf::from(std::env::var("CMT_BASE").expect("CMT_BASE"));
    let n: u64 = std::env::var("CMT_N").expect("CMT_N").parse().unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let sc = Scenario::from_str(&text, &path.to_string_lossy()).unwrap();
    let base = cmt::campaign::gen::Base::new(text, sc).unwrap();
    let mut times = Vec::new();
    for i in 0..n {
        let t0 = std::time::Instant::now();
        let c = cmt::campaign::gen::generate(&base, 2026, i, "x").unwrap();
        times.push((
            t0.elapsed().as_secs_f64() * 1e3,
            i,
            c.facts.family,
            c.facts.route,
        ));
    }
    let total: f64 = times.iter().map(|t| t.0).sum();
    times.sort_by(|a, b| b.0.total_cmp(&a.0));
    println!("{n} cases generated in {total:.0} ms");
    for t in times.iter().take(12) {
        println!("  {:.1} ms case {} {:?} {:?}", t.0, t.1, t.2, t.3);
    }
}

/// The time of one lattice search that spends its whole budget (the criterion bench
/// `route_search/full_budget`'s belt), for a quick look without criterion.
#[test]
#[ignore = "tool: timing"]
fn tool_full_budget_search_time() {
    use cmt_core::avoid::follow::{PLAN_BUDGET, ROUTE_CLEARANCE};
    let (belt, start, goal) = cmt_core::workload::budget_belt();
    let space = Space::new(&belt);
    for _ in 0..3 {
        let mut b = Budget::new(PLAN_BUDGET);
        let t0 = std::time::Instant::now();
        let out = search_level(&space, &start, &goal, 64, ROUTE_CLEARANCE, &mut b);
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        if let cmt_core::route::LevelOutcome::Found(p) = &out {
            let least = p
                .iter()
                .map(|r| space.clearance(r))
                .fold(f64::INFINITY, f64::min);
            println!("found {} nodes, least clearance {least}", p.len());
        }
        println!("{} units in {dt:.1} ms", b.used);
    }
}
