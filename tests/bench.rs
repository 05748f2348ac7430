//! `cmt bench --quick` produces a well-formed report: every key of bench.json that scripts rely on, with
//! numbers that are finite and ordered (p50 ≤ p99 ≤ max), a BENCH.md with its tables and the pictures.
//! Nothing here judges the timing itself: benchmarks are not timed tests.

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

fn num(v: &Value, path: &str) -> f64 {
    let mut x = v;
    for k in path.split('.') {
        x = &x[k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("bench.json: {path} is not a number: {x}"))
}

#[test]
#[ignore = "long: cmt bench --quick takes about a minute"]
fn quick_bench_writes_a_well_formed_report() {
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bench-quick");
    let _ = std::fs::remove_dir_all(&out);
    let st = Command::new(env!("CARGO_BIN_EXE_cmt"))
        .args(["bench", "--quick", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert_eq!(st.code(), Some(0), "cmt bench --quick failed");
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    assert_eq!(j["mode"], "quick");
    for h in [
        "ipc.raw_event_one_way_us",
        "ipc.raw_poll_one_way_us",
        "ipc.raw_event_paced_one_way_us",
        "ipc.acm_to_controller_us",
        "ipc.acm_to_detect_us",
        "ipc.detect_to_controller_us",
    ] {
        let (p50, p99) = (num(&j, &format!("{h}.p50")), num(&j, &format!("{h}.p99")));
        let max = num(&j, &format!("{h}.max"));
        assert!(
            p50 > 0.0 && p50 <= p99 && p99 <= max,
            "{h}: {p50} {p99} {max}"
        );
    }
    num(&j, "ipc.acm_to_controller_us.p999");
    for t in ["detect", "avoid"] {
        for m in ["wake_latency_us", "exec_us", "response_us"] {
            for q in ["p50", "p99", "max"] {
                let v = num(&j, &format!("{t}.{m}.{q}"));
                assert!(v.is_finite() && v >= 0.0, "{t}.{m}.{q} = {v}");
            }
        }
        assert!(j[t]["misses"].as_u64().is_some(), "{t}.misses");
    }
    let d10 = num(&j, "compute.detect_cycle_10_constraints_us");
    let a10 = num(&j, "compute.avoid_cycle_10_constraints_us");
    assert!(d10 > 0.0 && a10 > 0.0);
    // eleven rows (0..=10 constraints), detection cost not decreasing from 0 to 10 constraints
    let rows = j["compute"]["by_constraints"].as_array().unwrap();
    assert_eq!(rows.len(), 11);
    assert!(
        rows[10]["detect_cycle_us"]["p50"].as_f64().unwrap()
            >= rows[0]["detect_cycle_us"]["p50"].as_f64().unwrap()
    );
    // the avoidance cycle with the global route: every kind of route cycle measured, and the
    // slowest well inside the 2 s period (a search is bounded by its work budget)
    for kind in ["plan", "no_route", "follow"] {
        let a = &j["compute"]["avoid_route_us"][kind];
        assert!(a["n"].as_u64().unwrap_or(0) >= 1, "no {kind} cycle: {a}");
        let (p50, max) = (a["p50"].as_f64().unwrap(), a["max"].as_f64().unwrap());
        assert!(0.0 < p50 && p50 <= max, "{kind}: {a}");
        assert!(a["max_of_period"].as_f64().unwrap() < 0.05, "{kind}: {a}");
    }
    assert!(num(&j, "sim.speedup_x") > 1.0);
    let ms = num(&j, "run.max_speed_no_miss");
    assert!(ms == 0.0 || ms >= 20.0, "max speed {ms}");
    // the stricter speed (no late input either) is one of the probed speeds no higher than it
    let strict = num(&j, "run.max_speed_clean");
    assert!(
        strict <= ms,
        "clean speed {strict} above the no-miss speed {ms}"
    );
    let probed: Vec<f64> = j["run"]["probes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["speed"].as_f64().unwrap())
        .collect();
    assert!(
        strict == 0.0 || probed.contains(&strict),
        "{strict} not probed"
    );
    // the four conditions, with the scheduling actually in force and memory sampled
    for c in ["fifo-idle", "fifo-load", "other-idle", "other-load"] {
        let x = &j["conditions"][c];
        assert!(
            x["tasks"]["detect"]["response_us"]["p99"].is_number(),
            "{c}"
        );
        assert!(x["realtime"]["detect"]["sched"].is_string(), "{c}");
    }
    assert_eq!(
        j["conditions"]["other-idle"]["realtime"]["detect"]["sched"],
        "SCHED_OTHER"
    );
    let mem = &j["conditions"]["fifo-idle"]["memory"];
    assert!(mem["shm_bytes"].as_u64().unwrap() > 0);
    assert!(mem["processes"]["detect"]["rss_kib"].as_u64().unwrap() > 0);
    let md = std::fs::read_to_string(out.join("BENCH.md")).unwrap();
    for s in [
        "## Targets",
        "## One hop",
        "## Our path",
        "## Compute",
        "## Memory",
        "kernel",
    ] {
        assert!(md.contains(s), "BENCH.md lacks {s}");
    }
    // a missed latency target comes with the report's account of it, a met one without
    let ratio = num(&j, "ipc.acm_to_controller_p99_over_raw_event_p99");
    assert_eq!(
        md.contains("Why ACM → controller is missed"),
        ratio > 2.5,
        "ratio {ratio}"
    );
    let resp = num(&j, "conditions.fifo-load.tasks.detect.response_us.p99");
    assert_eq!(
        md.contains("Why detection's response is missed"),
        resp > 300.0,
        "response p99 {resp}"
    );
    for p in ["latency.png", "response.png"] {
        let d = cmt::plot::png_dimensions(&out.join(p));
        assert!(d.is_some_and(|(w, h)| w > 100 && h > 100), "{p}: {d:?}");
    }
    // the scratch runs are removed
    assert!(!out.join("work").exists());
}
