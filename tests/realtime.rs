//! A real-time `cmt run` (≥ 30 s at --realtime): wake-up latency and response percentiles of detection
//! and avoidance are reported, and no deadline is missed on an idle machine (the 125 ms and 2 s budgets
//! are three orders of magnitude above the measured response times).

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

#[test]
#[ignore = "long: 30 s in real time"]
fn realtime_run_reports_timing_and_misses_nothing() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("realtime");
    let _ = std::fs::remove_dir_all(&out);
    let st = Command::new(env!("CARGO_BIN_EXE_cmt"))
        .args([
            "run",
            "tests/data/realtime_short.toml",
            "--realtime",
            "--out",
        ])
        .arg(&out)
        .current_dir(&root)
        .status()
        .unwrap();
    assert_eq!(st.code(), Some(0));
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    eprintln!("timing: {:#}", s["timing"]);
    eprintln!("realtime: {:#}", s["realtime"]);
    for t in ["detect", "avoid"] {
        let x = &s["timing"][t];
        assert!(x["cycles"].as_u64().unwrap() >= if t == "detect" { 300 } else { 10 });
        for k in ["wake_latency_us", "response_us"] {
            let p50 = x[k]["p50"].as_f64().unwrap();
            let p99 = x[k]["p99"].as_f64().unwrap();
            assert!(p50 > 0.0 && p99 >= p50, "{t}.{k}: {x:#}");
        }
    }
    assert_eq!(s["deadline_misses"]["detect"], 0);
    assert_eq!(s["deadline_misses"]["avoid"], 0);
    assert_eq!(s["cycles"]["gaps"], 0);
    assert_eq!(s["properties_ok"], true);
}
