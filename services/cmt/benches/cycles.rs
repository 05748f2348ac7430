//! Compute cost of one detection cycle (`Detection::step`, 125 ms task) and one avoidance cycle
//! (`avoid::avoid`, 2 s task) versus the number of AVOID constraints (0, 1, 2, 5, 10).
//!
//! Run: `cargo bench -p cmt-core --bench cycles` (HTML-free criterion; results under
//! `target/criterion/`). Targets (project issue): detection ≤ 20 µs and avoidance ≤ 1 ms with 10
//! constraints.
//!
//! Geometry: constraint 0 is a hard 30° cone that ACM's slew crosses (as in `tests/single_cone.rs`);
//! constraints 1..9 are random but seeded (fixed seed, so every run benches the same inputs): odd indices
//! timed, even hard; half angles 5°–40°; celestial vectors fixed or slowly moving; each cone at least 5°
//! away from its body vector at the initial attitude. The table with N constraints is the first N of the
//! ten. With N = 0 there is no cone, so the engaged trace comes from a dynamically unrealizable ACM command
//! (rate beyond the RCS ellipsoid) instead.
//!
//! Inputs are real, not synthetic: a lock-step run (the same sequence as `Monitor::step`) records a
//! snapshot of the detection state and the inputs of every cycle, and every avoidance request released.
//!
//! Before the benchmarks, a pre-pass prints the per-cycle cost percentiles of every recorded detection
//! cycle and every captured avoidance request (each the minimum of repeated runs, which is robust to other
//! load on a shared machine).
//!
//! Benchmarks (each over N = 0, 1, 2, 5, 10):
//! - `detect_pass/N`: ACM holding at the initial attitude, never engaged (every cone evaluated in full:
//!   the crossing test sees no crossing, so it never stops early).
//! - `detect_engaged/N`: every cycle of the engaged phase, round-robin (1 in 16 also applies an avoidance
//!   result and releases a request).
//! - `detect_engaged_release/N`: only the engaged cycles that apply a result and release a request (the
//!   most expensive detection cycles).
//! - `avoid_engaged/N`: every avoidance request of the engaged run, round-robin.
//! - `avoid_slowest_captured/N`: the captured request that took longest in a timing pre-pass (minimum
//!   of 41 runs per request); the pre-pass also prints the percentiles of the per-request cost.
//! - `avoid_route/{plan,no_route,follow}`: the avoidance cycles of two route workloads
//!   (`workload::route_workloads`: an overlapping pair across ACM's slew, a ring round ACM's goal) in
//!   which a route was planned, re-planned or extended; the planner proved that no route exists; a
//!   planned route was followed without planning.
//! - `route_search/full_budget`: one lattice search that spends its whole budget (a belt of cones
//!   between the two ends): the most one search costs.
//! - `avoid_all_candidates/N` (N ≥ 1): a hand-built request in which no constraint is imminent at the
//!   apply time yet every candidate (Clear, Circulate ×3, brake) is checked over all 16 steps and rejected
//!   at the last one, so Escape is chosen (no candidate reaches the escape rollout, and the escape
//!   search stops at the joint escape when it meets both scores; a cycle whose accepted candidates fail
//!   only in the rollout, or whose escape search judges all its candidates, does more). The timed cone that
//!   traps the candidates is last in the table, so every step of every check evaluates all N constraints.
//!   Checked at start-up (the bench panics if the plan is not that).

use std::hint::black_box;
use std::time::{Duration, Instant};

use cmt_core::avoid::avoid;
use cmt_core::avoid::follow::{PLAN_BUDGET, ROUTE_CLEARANCE};
use cmt_core::route::{search_level, Budget, LevelOutcome, Space};
use cmt_core::workload::{
    all_candidates_request, budget_belt, cases, classify, record, route_requests, timed_lens,
    ConstRate, Snap, NS, ROUTE_KINDS,
};
use cmt_math::{Rot, Vec3};
use criterion::measurement::WallTime;
use criterion::{
    criterion_group, criterion_main, BatchSize, BenchmarkGroup, BenchmarkId, Criterion,
};
use ipc_types::AvoidRequest;

// ---------------------------------------------------------------------------------------------------

fn min_ns(f: &mut dyn FnMut(), reps: usize) -> f64 {
    (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_nanos() as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// One detection cycle from each recorded snapshot in turn (a fresh clone per iteration), as benchmark
/// `id` of group `g`.
fn bench_snaps(g: &mut BenchmarkGroup<WallTime>, id: usize, snaps: &[Snap], batch: BatchSize) {
    let mut i = 0usize;
    g.bench_function(BenchmarkId::from_parameter(id), |b| {
        b.iter_batched_ref(
            || {
                let s = snaps[i % snaps.len()].clone();
                i += 1;
                s
            },
            |s| {
                let o = s.step();
                black_box(&o);
                o.cmd
            },
            batch,
        )
    });
}

fn benches(c: &mut Criterion) {
    let cases = cases(&NS);

    // what the engaged runs asked of avoidance
    for cs in &cases {
        let mut counts: Vec<(&str, usize)> = Vec::new();
        for r in &cs.requests {
            let k = classify(r);
            match counts.iter_mut().find(|x| x.0 == k) {
                Some(x) => x.1 += 1,
                None => counts.push((k, 1)),
            }
        }
        eprintln!(
            "N={:2}: {} PASS snapshots, {} engaged, {} release; {} avoidance requests: {:?}",
            cs.n,
            cs.pass.len(),
            cs.engaged.len(),
            cs.release.len(),
            cs.requests.len(),
            counts
        );
    }

    // per-cycle detection cost over the recorded cycles (minimum of repeated runs of each cycle: the least
    // disturbed by other load on the machine), and its percentiles
    for cs in &cases {
        for (set, snaps) in [
            ("pass", &cs.pass),
            ("engaged", &cs.engaged),
            ("engaged_release", &cs.release),
        ] {
            let mut costs: Vec<f64> = snaps
                .iter()
                .map(|snap| {
                    (0..21)
                        .map(|_| {
                            let mut s = snap.clone();
                            let t0 = Instant::now();
                            let o = s.step();
                            let dt = t0.elapsed().as_nanos() as f64;
                            black_box(&o);
                            dt
                        })
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            costs.sort_by(|a, b| a.partial_cmp(b).unwrap());
            let pct = |p: f64| costs[((costs.len() - 1) as f64 * p).round() as usize] / 1e3;
            eprintln!(
                "N={:2}: per-cycle detection cost, {set}, over {} cycles (min of 21 runs each): \
                 p50 {:.2} us, p90 {:.2} us, p99 {:.2} us, max {:.2} us",
                cs.n,
                costs.len(),
                pct(0.5),
                pct(0.9),
                pct(0.99),
                pct(1.0),
            );
        }
    }

    let batch = BatchSize::NumIterations(64);
    for (group, pick) in [
        ("detect_pass", 0usize),
        ("detect_engaged", 1),
        ("detect_engaged_release", 2),
    ] {
        let mut g = c.benchmark_group(group);
        for cs in &cases {
            let snaps = match pick {
                0 => &cs.pass,
                1 => &cs.engaged,
                _ => &cs.release,
            };
            bench_snaps(&mut g, cs.n, snaps, batch);
        }
        g.finish();
    }

    // detection while ACM's path is in a timed cone whose exit a hard cone blocks: the escape rollout
    // from ACM's 4 s state runs every cycle
    let (world, entries) = timed_lens();
    let acm = ConstRate::new(Rot::identity(), Vec3::new(0.0, 0.0, 0.006), u64::MAX);
    let lens = record(&world, &entries, &acm, 8 * 60).engaged;
    assert!(lens.len() >= 64, "only {} engaged cycles", lens.len());
    let mut g = c.benchmark_group("detect_timed_rollout");
    bench_snaps(&mut g, entries.len(), &lens, batch);
    g.finish();

    let mut g = c.benchmark_group("avoid_engaged");
    for cs in &cases {
        let mut i = 0usize;
        g.bench_function(BenchmarkId::from_parameter(cs.n), |b| {
            b.iter(|| {
                let r = &cs.requests[i % cs.requests.len()];
                i += 1;
                avoid(black_box(r), 1)
            })
        });
    }
    g.finish();

    // per-request cost over the captured requests (minimum of repeated runs: the least disturbed by other
    // load), its percentiles, and the slowest request
    let mut g = c.benchmark_group("avoid_slowest_captured");
    for cs in &cases {
        let mut costs: Vec<(f64, usize)> = cs
            .requests
            .iter()
            .enumerate()
            .map(|(j, r)| {
                let ns = min_ns(
                    &mut || {
                        black_box(avoid(black_box(r), 1));
                    },
                    41,
                );
                (ns, j)
            })
            .collect();
        costs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let pct = |p: f64| costs[((costs.len() - 1) as f64 * p).round() as usize].0 / 1e3;
        let (worst_ns, worst) = *costs.last().unwrap();
        let slowest = &cs.requests[worst];
        eprintln!(
            "N={:2}: per-request avoidance cost over {} captured requests (min of 41 runs each): \
             p50 {:.1} us, p90 {:.1} us, p99 {:.1} us, max {:.1} us (epoch {}, {})",
            cs.n,
            costs.len(),
            pct(0.5),
            pct(0.9),
            pct(0.99),
            worst_ns / 1e3,
            slowest.header.epoch,
            classify(slowest),
        );
        g.bench_function(BenchmarkId::from_parameter(cs.n), |b| {
            b.iter(|| avoid(black_box(slowest), 1))
        });
    }
    g.finish();

    avoid_route(c);

    let mut g = c.benchmark_group("avoid_all_candidates");
    for &n in NS.iter().filter(|&&n| n >= 1) {
        let req = all_candidates_request(n);
        let kind = classify(&req);
        assert_eq!(
            kind, "ESCAPE(all rejected)",
            "N={n}: worst-case request is {kind}"
        );
        g.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter(|| avoid(black_box(&req), 1))
        });
    }
    g.finish();
}

/// The avoidance cycles of the route workloads (`workload::route_requests`), by what the route did in them:
/// `plan` (a route planned, re-planned or extended), `no_route` (the planner's proof that none
/// exists), `follow` (a planned route followed, nothing planned). Percentiles over the captured
/// requests of each kind (minimum of 21 runs each), then each kind round-robin.
fn avoid_route(c: &mut Criterion) {
    let kinds: Vec<(&str, Vec<AvoidRequest>)> =
        ROUTE_KINDS.into_iter().zip(route_requests()).collect();
    let mut g = c.benchmark_group("avoid_route");
    for (kind, reqs) in &kinds {
        assert!(!reqs.is_empty(), "no {kind} request in the route workloads");
        let mut costs: Vec<f64> = reqs
            .iter()
            .map(|r| {
                min_ns(
                    &mut || {
                        black_box(avoid(black_box(r), 1));
                    },
                    21,
                )
            })
            .collect();
        costs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let pct = |p: f64| costs[((costs.len() - 1) as f64 * p).round() as usize] / 1e3;
        eprintln!(
            "avoid_route/{kind}: {} requests (min of 21 runs each): p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            costs.len(),
            pct(0.5),
            pct(0.99),
            pct(1.0)
        );
        let mut i = 0usize;
        g.bench_function(BenchmarkId::from_parameter(kind), |b| {
            b.iter(|| {
                let r = &reqs[i % reqs.len()];
                i += 1;
                avoid(black_box(r), 1)
            })
        });
    }
    g.finish();
    route_search_budget(c);
}

/// One lattice search that spends its whole budget ([`PLAN_BUDGET`] units at π/64) on
/// `workload::budget_belt`: the most a search can cost; a plan makes at most two, a cycle at most
/// three (docs/DESIGN.md).
fn route_search_budget(c: &mut Criterion) {
    let (belt, start, goal) = budget_belt();
    let space = Space::new(&belt);
    let run = || {
        let mut b = Budget::new(PLAN_BUDGET);
        let out = search_level(&space, &start, &goal, 64, ROUTE_CLEARANCE, &mut b);
        (out, b.used)
    };
    let (out, used) = run();
    assert_eq!(
        out,
        LevelOutcome::OutOfBudget,
        "the belt search must spend its budget"
    );
    eprintln!("route_search/full_budget: {used} work units");
    let mut g = c.benchmark_group("route_search");
    g.sample_size(10);
    g.bench_function("full_budget", |b| b.iter(|| black_box(run())));
    g.finish();
}

criterion_group! {
    name = cycles;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(5))
        .sample_size(100);
    targets = benches
}
criterion_main!(cycles);
