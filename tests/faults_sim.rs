//! Fault timelines in `cmt sim`: link and IVP faults act in process, deterministically, with the same
//! detection and response as in the testbed; process faults are reported as not applicable.

use cmt::scenario::Scenario;
use cmt::sim::simulate;
use serde_json::Value;
use std::path::PathBuf;

fn run_with(fault: &str, t_s: f64, tag: &str) -> (Value, Vec<Value>, String) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut text = std::fs::read_to_string(root.join("tests/data/fault_cone.toml")).unwrap();
    text.push_str(&format!("\n[[fault]]\nt_s = {t_s}\nfault = \"{fault}\"\n"));
    let sc = Scenario::from_str(&text, "fault_cone.toml").unwrap();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("fsim-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    simulate(&sc, &dir).unwrap();
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let ev: Vec<Value> = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let tel = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    (s, ev, tel)
}

fn first(ev: &[Value], pat: &str) -> Option<f64> {
    ev.iter()
        .find(|e| e["message"].as_str().unwrap_or("").contains(pat))
        .and_then(|e| e["t"].as_f64())
}

fn flagged_rows(tel: &str, bit: u32) -> usize {
    let mut l = tel.lines();
    let h: Vec<&str> = l.next().unwrap().split(',').collect();
    let i = h.iter().position(|c| *c == "flags").unwrap();
    l.filter(|r| {
        r.split(',')
            .nth(i)
            .and_then(|f| f.parse::<u32>().ok())
            .is_some_and(|f| f & bit != 0)
    })
    .count()
}

#[test]
fn corrupt_acm_is_rejected_substituted_and_harmless() {
    let (s, ev, tel) = run_with("corrupt acm nan 3", 40.0, "nan");
    assert_eq!(s["properties_ok"], true);
    let t = first(&ev, "ACM command rejected: non-finite").expect("no rejection event");
    assert!((40.0..40.2).contains(&t), "detected at {t}");
    assert_eq!(flagged_rows(&tel, 8), 3, "three substituted rows");
    assert!(s["rejoin_time_s"].is_f64());
}

#[test]
fn dropped_and_delayed_acm_are_substituted() {
    let (s, _, tel) = run_with("drop acm 5", 40.0, "drop");
    assert_eq!(s["properties_ok"], true);
    assert_eq!(flagged_rows(&tel, 8), 5);
    let (s, _, tel) = run_with("delay acm 3 4", 40.0, "delay");
    assert_eq!(s["properties_ok"], true);
    assert_eq!(
        flagged_rows(&tel, 8),
        4,
        "each delayed command arrives after its epoch"
    );
}

#[test]
fn corrupt_avoid_result_triggers_the_fallback() {
    let (s, ev, tel) = run_with("corrupt avoid_result nan 1", 30.0, "res");
    assert_eq!(s["properties_ok"], true);
    assert!(first(&ev, "avoidance result rejected").is_some());
    assert!(flagged_rows(&tel, 4) > 0, "no AVOID_FALLBACK rows");
    assert!(s["rejoin_time_s"].is_f64());
}

#[test]
fn ivp_jump_is_caught_then_resynchronised() {
    let (s, ev, _) = run_with("ivp-jump C1 3", 40.0, "jump");
    let t = first(&ev, "stale or jumped").expect("jump not detected");
    assert!((40.0..40.2).contains(&t));
    let r = first(&ev, "re-synchronised").expect("no re-sync");
    assert!((r - t - 2.0).abs() < 0.2, "re-sync after {} s", r - t);
    // the cone really moved by 3 degrees; the new geometry is then avoided
    assert!(s["constraints"]["CONE"]["min_margin_rad"].as_f64().unwrap() > -0.06);
}

#[test]
fn process_faults_are_not_applicable_in_sim_and_sim_stays_deterministic() {
    let (a, ev, tel_a) = run_with("kill avoid", 40.0, "kill-a");
    assert!(first(&ev, "not applicable in cmt sim").is_some());
    let (_, _, tel_b) = run_with("kill avoid", 40.0, "kill-b");
    assert_eq!(tel_a, tel_b);
    assert_eq!(a["properties_ok"], true);
    let (_, _, tel_c) = run_with("corrupt acm nan 3", 40.0, "nan-2");
    let (_, _, tel_d) = run_with("corrupt acm nan 3", 40.0, "nan-3");
    assert_eq!(tel_c, tel_d);
}

#[test]
fn bad_fault_text_is_bad_input_with_line() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut text = std::fs::read_to_string(root.join("tests/data/fault_cone.toml")).unwrap();
    text.push_str("\n[[fault]]\nt_s = 10\nfault = \"explode acm\"\n");
    let e = Scenario::from_str(&text, "f.toml").unwrap_err().to_string();
    assert!(e.contains("fault[0].fault") && e.contains("explode"), "{e}");
    assert!(e.starts_with("f.toml:"), "{e}");
}
