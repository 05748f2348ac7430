//! Every `config/` scenario runs in process; its SPEC §8 properties and its paper-like figures are
//! asserted, the output is bit-identical on a second run, and the independent checker
//! (`../shared/tools/check_run.py`, when present with python3) agrees.

use cmt::scenario::Scenario;
use cmt::sim::simulate;
use rayon::prelude::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn run(name: &str) -> (PathBuf, Value, String) {
    let sc = Scenario::load(&root().join("config").join(format!("{name}.toml"))).unwrap();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("scen-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    let out = simulate(&sc, &dir).unwrap();
    assert!(
        out.unexpected_replies.is_empty(),
        "{:?}",
        out.unexpected_replies
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    (dir, summary, events)
}

fn margin_mrad(s: &Value, c: &str) -> f64 {
    s["constraints"][c]["min_margin_rad"].as_f64().unwrap() * 1e3
}

fn time_inside(s: &Value, c: &str) -> f64 {
    s["constraints"][c]["max_time_inside_s"].as_f64().unwrap()
}

fn checker(scenario: &str, dir: &Path, extra: &[&str]) {
    let tool = root().join("../shared/tools/check_run.py");
    if !tool.exists() {
        eprintln!("independent checker not present; skipped");
        return;
    }
    let Ok(out) = Command::new("python3")
        .arg(&tool)
        .arg(root().join("config").join(format!("{scenario}.toml")))
        .arg(dir)
        .args(extra)
        .output()
    else {
        eprintln!("python3 not available; independent check skipped");
        return;
    };
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "check_run.py failed on {scenario}:\n{text}"
    );
    assert!(
        text.lines().last().unwrap_or("").starts_with("OK"),
        "{text}"
    );
}

/// Properties hold, the run rejoined (or not, as expected), and the checker agrees.
fn common(name: &str, rejoins: bool) -> (PathBuf, Value, String) {
    let (dir, s, ev) = run(name);
    assert_eq!(s["properties_ok"], Value::Bool(true), "{name}: {s:#}");
    assert!(s["max_rate_ratio"].as_f64().unwrap() <= 1.0 + 1e-9);
    assert!(s["max_accel_ratio"].as_f64().unwrap() <= 1.0 + 1e-9);
    assert_eq!(s["passthrough_mismatches"], 0);
    assert_eq!(
        s["rejoin_time_s"].is_f64(),
        rejoins,
        "{name}: rejoin {}",
        s["rejoin_time_s"]
    );
    checker(name, &dir, if rejoins { &["--rejoin"] } else { &[] });
    // the paper's engagements leave room for the zero-acceleration wait: the coast guard (which ends
    // it early only where the first result could no longer stop) has nothing to do in them
    assert!(!ev.contains("coast guard"), "{name}: the coast guard fired");
    (dir, s, ev)
}

#[test]
fn single_cone_slew_hard() {
    let (_, s, _) = common("single_cone_slew", true);
    let m = margin_mrad(&s, "CONE");
    // never entered, and hugged: the paper's margins are fractions of a mrad
    assert!((0.0..5.0).contains(&m), "margin {m} mrad");
    assert!(s["avoidance_intervals"].as_array().unwrap().len() == 1);
}

#[test]
fn single_cone_slew_timed() {
    let (_, s, _) = common("single_cone_slew_timed", true);
    let t = time_inside(&s, "CONE");
    // entered, used most of the 40 s, never more (paper: 36 s)
    assert!(t > 30.0 && t <= 40.0, "time inside {t}");
    assert!(
        margin_mrad(&s, "CONE") < 0.0,
        "the timed cone should be entered"
    );
}

#[test]
fn single_cone_park_rests_just_outside() {
    let (dir, s, _) = common("single_cone_park", false);
    let m = margin_mrad(&s, "CONE");
    assert!((0.0..5.0).contains(&m), "margin {m}");
    // at rest at the end, just outside: the last row's separation is Θ + goal margin (2 mrad)
    let tel = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    let head: Vec<&str> = tel.lines().next().unwrap().split(',').collect();
    let last: Vec<&str> = tel.lines().last().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let sep: f64 = last[col("sep_CONE")].parse().unwrap();
    let w: f64 = (1..=3)
        .map(|i| {
            last[col(&format!("cmt_w{i}"))]
                .parse::<f64>()
                .unwrap()
                .powi(2)
        })
        .sum::<f64>()
        .sqrt();
    assert!(
        (sep - 30f64.to_radians() - 2e-3).abs() < 5e-4,
        "rest separation {sep}"
    );
    assert!(w < 1e-5, "not at rest: {w}");
}

#[test]
fn single_cone_park_timed_leaves_in_time() {
    let (_, s, ev) = common("single_cone_park_timed", false);
    let t = time_inside(&s, "CONE");
    assert!(t > 30.0 && t <= 40.0, "time inside {t}");
    assert!(ev.contains("\"timed_exit\""));
}

#[test]
fn table2() {
    let (_, s, ev) = common("table2", true);
    let (a, b) = (margin_mrad(&s, "A"), margin_mrad(&s, "B"));
    // paper: 0.3 mrad from A, 18.3 from B, never inside; 47 of 50 s in C; merge ~750 s. The route goes
    // round A on the side away from B and through C within its time; tightened, it runs along B at
    // about the route clearance (10 mrad): the cones that shape the path keep tight margins
    assert!((0.0..5.0).contains(&a), "A margin {a}");
    assert!((0.0..20.0).contains(&b), "B margin {b}");
    let c = time_inside(&s, "C");
    assert!(c <= 50.0 - 1.0, "C time {c}");
    let rejoin = s["rejoin_time_s"].as_f64().unwrap();
    assert!(rejoin < 750.0, "rejoin {rejoin}");
    assert!(ev.contains("\"route_planned\""));
}

/// The events of one kind, parsed.
fn events_of(ev: &str, kind: &str) -> Vec<Value> {
    ev.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|e| e["kind"] == kind)
        .collect()
}

/// A scenario the local laws alone hover in (CLEAR/CIRCULATE chatter next to overlapping cones, or in
/// and out of a timed cone) until the DROP/KEEP timer demotes: with the route it rejoins, with no
/// demotion and no stall, within a bound far below the timeout.
fn rejoins_by_route(name: &str, bound_s: f64) {
    let (dir, s, ev) = common(name, true);
    route_columns_follow_the_route(&dir);
    let rejoin = s["rejoin_time_s"].as_f64().unwrap();
    assert!(rejoin < bound_s, "{name}: rejoin {rejoin}");
    assert!(events_of(&ev, "demotion").is_empty(), "{name} demoted");
    assert!(events_of(&ev, "stall").is_empty(), "{name} stalled");
    assert!(
        !events_of(&ev, "route_planned").is_empty(),
        "{name}: no route"
    );
    for c in s["constraints"].as_object().unwrap().values() {
        assert_eq!(c["violated"], Value::Bool(false));
    }
}

/// The route columns, last in telemetry.csv: empty while passing ACM through; while engaged, from the
/// first avoidance result on, the goal error, what is left of the route (never less than the goal
/// error: the route is never shorter than the direct arc) and the waypoints ahead, some row heading for
/// a waypoint.
fn route_columns_follow_the_route(dir: &Path) {
    let text = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        head[head.len() - 3..],
        ["goal_err", "route_left", "route_wp"]
    );
    let mode = head.iter().position(|c| *c == "mode").unwrap();
    let (mut via_waypoint, mut routed) = (0, false);
    for l in lines {
        let row: Vec<&str> = l.split(',').collect();
        let last = &row[row.len() - 3..];
        if row[mode] == "PASS" {
            assert_eq!(last, ["", "", ""], "{l}");
            routed = false;
            continue;
        }
        // the coast to the first result has no route yet
        if !routed && last[0].is_empty() {
            continue;
        }
        routed = true;
        let (err, left): (f64, f64) = (last[0].parse().unwrap(), last[1].parse().unwrap());
        assert!(left >= err - 1e-12, "route left {left} < goal error {err}");
        via_waypoint += (last[2].parse::<u32>().unwrap() > 0) as u32;
    }
    assert!(via_waypoint > 0, "no row heading for a waypoint");
}

#[test]
fn route_overlap_pair_rejoins_round_the_union() {
    rejoins_by_route("route_overlap_pair", 600.0);
}

#[test]
fn route_sun_timed_rejoins_without_demotion() {
    rejoins_by_route("route_sun_timed", 600.0);
}

#[test]
fn route_three_timed_rejoins_without_demotion() {
    rejoins_by_route("route_three_timed", 600.0);
}

#[test]
fn table4() {
    let (_, s, _) = common("table4", true);
    let b = margin_mrad(&s, "B");
    assert!((0.0..5.0).contains(&b), "B margin {b}");
    assert!(margin_mrad(&s, "A") >= 0.0);
}

#[test]
fn table6() {
    let (_, s, _) = common("table6", true);
    let t = time_inside(&s, "B");
    // paper: entered and left with 1.25 s to spare
    assert!(t > 100.0 && t <= 110.0, "B time {t}");
}

#[test]
fn table1_mix_detect_and_off_only_report() {
    let (_, s, ev) = common("table1_mix", true);
    assert!((0.0..5.0).contains(&margin_mrad(&s, "const 1")));
    // DETECT constraints are reported, OFF never is
    assert!(ev.contains("\"detect_violation\""), "no DETECT report");
    assert!(ev
        .lines()
        .filter(|l| l.contains("detect_violation"))
        .all(|l| !l.contains("const 3")));
    assert_eq!(s["constraints"]["const 2"]["violated"], false);
}

#[test]
fn dynamic_only_stays_in_ellipsoids_and_rejoins() {
    let (_, s, ev) = common("dynamic_only", true);
    assert!(ev.contains("not realizable") || ev.contains("dynamic"));
    assert!(
        s["max_rate_ratio"].as_f64().unwrap() > 0.99,
        "limits not used"
    );
}

#[test]
fn dropkeep_ring_demotes_then_rejoins() {
    let (_, s, ev) = common("dropkeep_ring", true);
    let dem: Vec<&str> = ev.lines().filter(|l| l.contains("\"demotion\"")).collect();
    assert_eq!(dem.len(), 1, "{dem:?}");
    let e: Value = serde_json::from_str(dem[0]).unwrap();
    let names: Vec<&str> = e["constraints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for k in 1..=6 {
        assert!(names.contains(&format!("ring{k}").as_str()));
    }
    assert!(names.contains(&"sun_drop") && !names.contains(&"sun_keep"));
    assert_eq!(e["severity"], "WARNING_HI");
    // the timer ran because no route exists, and the events say so
    let why = e["message"].as_str().unwrap();
    assert!(why.contains("no route to it exists"), "{why}");
    let none = events_of(&ev, "no_route");
    assert!(!none.is_empty(), "no no_route event");
    assert!(
        none[0]["message"].as_str().unwrap().contains("ring1"),
        "{}",
        none[0]
    );
    assert!(none[0]["t"].as_f64() < e["t"].as_f64());
    // no ring cone entered before the demotion
    for k in 1..=6 {
        assert!(margin_mrad(&s, &format!("ring{k}")) >= 0.0);
    }
}

#[test]
fn moving_celestial_is_dodged() {
    let (_, s, _) = common("moving_celestial", true);
    let m = margin_mrad(&s, "comet_x");
    assert!((0.0..10.0).contains(&m), "margin {m}");
}

#[test]
fn same_scenario_same_bytes() {
    let sc = Scenario::load(&root().join("config/table2.toml")).unwrap();
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let (a, b) = (base.join("det-a"), base.join("det-b"));
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
    simulate(&sc, &a).unwrap();
    simulate(&sc, &b).unwrap();
    for f in ["telemetry.csv", "summary.json", "events.jsonl"] {
        let x = std::fs::read(a.join(f)).unwrap();
        let y = std::fs::read(b.join(f)).unwrap();
        assert!(x == y, "{f} differs between two runs");
    }
}

#[test]
fn cli_sim_exit_codes() {
    let bin = env!("CARGO_BIN_EXE_cmt");
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli-sim");
    let ok = Command::new(bin)
        .args(["sim", "config/single_cone_slew.toml", "--out"])
        .arg(&dir)
        .current_dir(root())
        .status()
        .unwrap();
    assert_eq!(ok.code(), Some(0));
    for f in ["telemetry.csv", "summary.json", "events.jsonl"] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let bad = Command::new(bin)
        .args(["sim", "config/does_not_exist.toml", "--out"])
        .arg(&dir)
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("does_not_exist.toml"));
}

/// Every campaign finding kept in `tests/data/campaign_findings` (cases that once violated a SPEC §8
/// property; its README says what each one was and what fixed it) now keeps every property, and the
/// independent checker agrees. A new finding is added to the folder while open, so this test lists the
/// fixed ones by name rather than globbing the folder.
#[test]
#[ignore = "long: 28 campaign cases with the independent checker"]
fn fixed_campaign_findings_hold() {
    // the checker (python) takes most of the time: the cases in parallel
    [
        "case-000001",
        "case-000004",
        "case-000028",
        "case-000104",
        "case-000134",
        "case-000486",
        "case-000708",
        "case-000766",
        "case-000805",
        "case-000816",
        "case-000828",
        "case-001135",
        "case-001241",
        "case-001593",
        "case-001624",
        "case-001747",
        "case-002138",
        "case-002680",
        "case-002968",
        "case-003102",
        "case-003477",
        "case-004137",
        "case-004921",
        "case-005857",
        "case-005882",
        "case-006959",
        "case-007353",
        "case-008178",
        "p2-case-000457",
        "p2-case-002012",
        "p2-case-003556",
        "p2-case-004490",
        "p2-case-004528",
        "p2-case-005619",
        "p2-case-006608",
        "p2-case-006932",
        "p2-case-008333",
        "p2-case-008425",
        "p2-case-008690",
        "p2-case-009154",
        "p2-case-009259",
    ]
    .par_iter()
    .for_each(|&case| {
        let path = root()
            .join("tests/data/campaign_findings")
            .join(format!("{case}.toml"));
        let sc = Scenario::load(&path).unwrap();
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("finding-{case}"));
        let _ = std::fs::remove_dir_all(&dir);
        let out = simulate(&sc, &dir).unwrap();
        let s: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert!(out.properties_ok, "{case}: {s:#}");
        for (name, c) in s["constraints"].as_object().unwrap() {
            assert_eq!(c["violated"], false, "{case}: {name} violated");
        }
        // the liveness findings (SPEC §8.5): stalls in a cusp that never (or too late) rejoined ACM
        if [
            "case-000004",
            "case-003477",
            "p2-case-003556",
            "p2-case-004490",
            "p2-case-004528",
            "p2-case-005619",
            "p2-case-008425",
            "p2-case-008690",
            "p2-case-009259",
        ]
        .contains(&case)
        {
            assert!(
                s["rejoin_time_s"].is_f64(),
                "{case}: did not rejoin ACM by the end of the run"
            );
        }
        let tool = root().join("../shared/tools/check_run.py");
        if tool.exists() {
            if let Ok(o) = Command::new("python3")
                .arg(&tool)
                .arg(&path)
                .arg(&dir)
                .output()
            {
                assert!(
                    o.status.success(),
                    "{case}: check_run.py: {}",
                    String::from_utf8_lossy(&o.stdout)
                );
            }
        }
    });
}
