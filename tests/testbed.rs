//! The multi-process testbed (`cmt run`) end to end: byte-identical to `cmt sim` under the lock-step
//! clock (also with every service killed and link faults), identical at speed 20 when no deadline is
//! missed and every miss accounted for otherwise,
//! parallel runs do not collide, a killed service is restarted, a stopped one is reported, ground
//! commands on a live run are accepted or rejected with the table unchanged.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

mod common;
use common::{bin, root, scratch as tmp, serial};

fn sim(scenario: &str, out: &Path) {
    let st = Command::new(bin())
        .args(["sim", scenario, "--out"])
        .arg(out)
        .current_dir(root())
        .status()
        .unwrap();
    assert!(st.success());
}

fn start_run(scenario: &str, out: &Path, speed: &str) -> Child {
    Command::new(bin())
        .args(["run", scenario, "--speed", speed, "--out"])
        .arg(out)
        .current_dir(root())
        .spawn()
        .unwrap()
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// The CMT command columns and the mode of every row.
fn command_columns(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let idx: Vec<usize> = head
        .iter()
        .enumerate()
        .filter(|(_, h)| **h == "mode" || h.starts_with("cmt_"))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(idx.len(), 11);
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            idx.iter().map(|&i| f[i].to_string()).collect()
        })
        .collect()
}

/// A run that reached its end exits 0, or 4 exactly when it was degraded (summary.json `degraded`:
/// gap rows, avoidance results missing), which a loaded machine or an injected fault can make it.
fn assert_reached_its_end(st: std::process::ExitStatus, dir: &Path, what: &str) {
    let degraded = summary(dir).get("degraded").is_some();
    assert_eq!(st.code(), Some(if degraded { 4 } else { 0 }), "{what}");
}

fn misses(s: &Value) -> u64 {
    s["deadline_misses"]["detect"].as_u64().unwrap()
        + s["deadline_misses"]["avoid"].as_u64().unwrap()
}

fn pids(dir: &Path) -> Value {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Ok(t) = std::fs::read_to_string(dir.join("processes.json")) {
            if let Ok(v) = serde_json::from_str::<Value>(&t) {
                return v;
            }
        }
        assert!(Instant::now() < deadline, "no processes.json");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn signal(pid: u64, sig: &str) {
    let st = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success());
}

fn start_lockstep(scenario: &str, out: &Path) -> Child {
    Command::new(bin())
        .args(["run", scenario, "--lockstep", "--out"])
        .arg(out)
        .current_dir(root())
        .spawn()
        .unwrap()
}

/// The scenario's stem and fresh sim/run directories for it, named `<tag>-sim-<stem>`, `<tag>-run-<stem>`.
fn sim_and_run_dirs(sc: &str, tag: &str) -> (String, PathBuf, PathBuf) {
    let name = Path::new(sc)
        .file_stem()
        .unwrap()
        .to_string_lossy()
        .to_string();
    let s_dir = tmp(&format!("{tag}-sim-{name}"));
    let r_dir = tmp(&format!("{tag}-run-{name}"));
    (name, s_dir, r_dir)
}

fn sorted_events(dir: &Path, keep: impl Fn(&Value) -> bool) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    let mut v: Vec<String> = text
        .lines()
        .filter(|l| keep(&serde_json::from_str::<Value>(l).unwrap()))
        .map(str::to_string)
        .collect();
    v.sort();
    v
}

/// The lock-step clock: the same processes and topics, released by the data flow instead of the
/// clock, reproduce `cmt sim` byte for byte — also with every service killed once and link faults
/// (tests/data/lockstep_faults.toml): restarted detection resumes from its checkpoint, the plant from
/// its stored state, the sources republish, and a message a link fault withheld is known to be lost.
#[test]
fn lockstep_run_equals_sim_byte_for_byte() {
    let _g = serial();
    for sc in [
        "tests/data/short_cone.toml",
        "tests/data/short_dynamic.toml",
        "tests/data/lockstep_faults.toml",
        "tests/data/lockstep_route.toml",
    ] {
        let (name, s_dir, r_dir) = sim_and_run_dirs(sc, "ls");
        sim(sc, &s_dir);
        let st = start_lockstep(sc, &r_dir).wait().unwrap();
        assert_eq!(st.code(), Some(0), "{sc}: cmt run --lockstep failed");
        let a = std::fs::read(s_dir.join("telemetry.csv")).unwrap();
        let b = std::fs::read(r_dir.join("telemetry.csv")).unwrap();
        assert!(a == b, "{sc}: lock-step telemetry differs from sim");
        let s = summary(&r_dir);
        assert_eq!(s["clock"], "lockstep");
        assert_eq!(s["cycles"], summary(&s_dir)["cycles"], "{sc}");
        // the same events, apart from the process faults only a testbed has
        let algo = |e: &Value| e["kind"] != "fault";
        assert_eq!(
            sorted_events(&s_dir, algo),
            sorted_events(&r_dir, algo),
            "{sc}: events differ"
        );
        if name == "lockstep_faults" {
            let ev = std::fs::read_to_string(r_dir.join("events.jsonl")).unwrap();
            for p in ["avoid", "detect", "plant", "ivp", "acm"] {
                assert!(ev.contains(&format!("process {p} (pid")), "{p}: no restart");
            }
            assert!(ev.contains("detection restarted: resumed from its checkpoint"));
            assert!(ev.contains("plant restarted: resumed from its state"));
        }
        if name == "lockstep_route" {
            // both killed while a waypoint of the route was followed
            let ev = std::fs::read_to_string(r_dir.join("events.jsonl")).unwrap();
            for p in ["avoid", "detect"] {
                assert!(ev.contains(&format!("process {p} (pid")), "{p}: no restart");
            }
            assert!(ev.contains("detection restarted: resumed from its checkpoint"));
        }
    }
}

/// At speed 20 a cycle is 6.25 ms: on a shared machine a deadline may be missed. A run without a miss
/// equals `cmt sim`; a run with misses must account for every one of them (a deadline-miss event per
/// miss, a marked gap row for every skipped detection cycle, a row for every cycle) — both can fail.
#[test]
#[ignore = "long: two scenarios at speed 20 in real time"]
fn run_at_speed_20_equals_sim_or_accounts_for_its_misses() {
    let _g = serial();
    for sc in [
        "tests/data/short_cone.toml",
        "tests/data/short_dynamic.toml",
    ] {
        let (_, s_dir, r_dir) = sim_and_run_dirs(sc, "eq");
        sim(sc, &s_dir);
        let st = start_run(sc, &r_dir, "20").wait().unwrap();
        assert_reached_its_end(st, &r_dir, &format!("{sc}: cmt run failed"));
        let s = summary(&r_dir);
        let cycles = summary(&s_dir)["cycles"]["rows"].clone();
        assert_eq!(s["cycles"]["rows"], cycles, "{sc}: a row for every cycle");
        assert_eq!(s["clock"], "monotonic");
        let gaps = s["cycles"]["gaps"].as_u64().unwrap();
        if misses(&s) == 0 && s["inputs_late"] == 0 && gaps == 0 {
            assert_eq!(
                command_columns(&s_dir),
                command_columns(&r_dir),
                "{sc}: run and sim differ"
            );
        } else {
            eprintln!(
                "{sc}: {} misses, {} late inputs, {gaps} gaps on this machine: checking they are accounted for",
                misses(&s),
                s["inputs_late"]
            );
            // every skipped detection cycle is reported ("cycles a..b skipped") and is a gap row
            let ev = std::fs::read_to_string(r_dir.join("events.jsonl")).unwrap();
            let skipped: u64 = ev
                .lines()
                .filter_map(|l| {
                    let m = serde_json::from_str::<Value>(l).unwrap()["message"]
                        .as_str()?
                        .to_string();
                    let r = m
                        .split("cycles ")
                        .nth(1)?
                        .split(" skipped")
                        .next()?
                        .to_string();
                    let (a, b) = r.split_once("..")?;
                    Some(b.parse::<u64>().ok()? - a.parse::<u64>().ok()?)
                })
                .sum();
            assert_eq!(skipped, gaps, "{sc}: skipped cycles reported vs gap rows");
            let tel = std::fs::read_to_string(r_dir.join("telemetry.csv")).unwrap();
            let mut lines = tel.lines();
            let gi = lines
                .next()
                .unwrap()
                .split(',')
                .position(|h| h == "gap")
                .unwrap();
            let marked = lines.filter(|l| l.split(',').nth(gi) == Some("1")).count() as u64;
            assert_eq!(marked, gaps, "{sc}: gap rows marked");
            // timing.csv flags the same misses the summary counts
            let timing = std::fs::read_to_string(r_dir.join("timing.csv")).unwrap();
            let flagged = |task: &str| {
                timing
                    .lines()
                    .skip(1)
                    .filter(|l| {
                        let f: Vec<&str> = l.split(',').collect();
                        f[0] == task && (f[6] == "1" || f[7] == "1")
                    })
                    .count() as u64
            };
            let t = &s["timing"];
            for task in ["detect", "avoid"] {
                assert_eq!(
                    flagged(task),
                    t[task]["misses"].as_u64().unwrap() + t[task]["slips"].as_u64().unwrap(),
                    "{sc}: {task} misses in timing.csv vs summary"
                );
            }
        }
        // timing is reported for both tasks
        for t in ["detect", "avoid"] {
            assert!(
                s["timing"][t]["cycles"].as_u64().unwrap() > 0,
                "{t}: no timing"
            );
            assert!(s["timing"][t]["response_us"]["p99"].as_f64().unwrap() > 0.0);
        }
        assert!(r_dir.join("timing.csv").exists());
    }
}

#[test]
#[ignore = "long: two runs at once in real time"]
fn parallel_runs_do_not_collide() {
    let _g = serial();
    let sc = "tests/data/short_dynamic.toml";
    let s_dir = tmp("par-sim");
    sim(sc, &s_dir);
    let dirs: Vec<PathBuf> = (0..2).map(|i| tmp(&format!("par-run-{i}"))).collect();
    let mut kids: Vec<Child> = dirs.iter().map(|d| start_run(sc, d, "10")).collect();
    for (k, d) in kids.iter_mut().zip(&dirs) {
        assert_reached_its_end(k.wait().unwrap(), d, "parallel run");
    }
    let want = command_columns(&s_dir);
    for d in &dirs {
        let s = summary(d);
        // a late input is substituted (extrapolated), which changes the commands from then on
        if misses(&s) == 0 && s["inputs_late"] == 0 {
            assert_eq!(
                command_columns(d),
                want,
                "{}: differs from sim",
                d.display()
            );
        }
        assert_eq!(s["properties_ok"], true);
        // each run saw only its own services: exactly one row per cycle
        assert_eq!(s["cycles"]["rows"], 1600);
    }
    let r0 = std::fs::read_to_string(dirs[0].join("run.json")).unwrap();
    let r1 = std::fs::read_to_string(dirs[1].join("run.json")).unwrap();
    let id = |t: &str| serde_json::from_str::<Value>(t).unwrap()["run_id"].clone();
    assert_ne!(id(&r0), id(&r1));
}

#[test]
#[ignore = "long: a real-time run with faults and ground commands from outside"]
fn live_run_faults_and_ground_commands() {
    let _g = serial();
    let sc = "tests/data/short_cone.toml";
    let dir = tmp("live");
    let mut run = start_run(sc, &dir, "10");
    let p0 = pids(&dir);
    // past the scenario's own ground commands (t = 20 s and 21 s at 10x, after 1.5 s of start-up)
    std::thread::sleep(Duration::from_secs(4));
    // ground commands: accepted, then a duplicate rejected, then an unknown vector rejected
    let g = |args: &[&str]| {
        Command::new(bin())
            .arg("ground")
            .arg(&dir)
            .args(args)
            .output()
            .unwrap()
    };
    let ok = g(&[
        "add",
        "live",
        "celestial=C1",
        "body=X",
        "half_angle_deg=5",
        "type=DETECT",
    ]);
    let ok_text = String::from_utf8_lossy(&ok.stdout).to_string();
    assert_eq!(ok.status.code(), Some(0), "{ok_text}");
    assert!(ok_text.contains("accepted"));
    let dup = g(&["add", "live", "celestial=C1", "body=X", "half_angle_deg=7"]);
    assert_eq!(dup.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&dup.stdout).contains("already exists"));
    let unk = g(&[
        "add",
        "other",
        "celestial=MOON",
        "body=X",
        "half_angle_deg=7",
    ]);
    assert_eq!(unk.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&unk.stdout).contains("MOON"));
    // the table is unchanged by the rejections: removing `live` reports the same count as before it
    let rm = g(&["remove", "live"]);
    let rm_text = String::from_utf8_lossy(&rm.stdout).to_string();
    assert_eq!(rm.status.code(), Some(0), "{rm_text}");
    let count = |t: &str| -> usize {
        t.split('(')
            .nth(1)
            .and_then(|x| x.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or(usize::MAX)
    };
    assert_eq!(
        count(&rm_text) + 1,
        count(&ok_text),
        "{ok_text} / {rm_text}"
    );
    // SIGSTOP/SIGCONT of the plant: reported, the others keep running
    let plant = p0["plant"].as_u64().unwrap();
    signal(plant, "-STOP");
    std::thread::sleep(Duration::from_millis(1500));
    signal(plant, "-CONT");
    // SIGKILL of avoidance: restarted, processes.json updated
    let avoid = p0["avoid"].as_u64().unwrap();
    signal(avoid, "-KILL");
    let t = Instant::now();
    loop {
        let p = pids(&dir);
        if p["avoid"].as_u64() != Some(avoid) {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "avoid not restarted");
        std::thread::sleep(Duration::from_millis(50));
    }
    let st = run.wait().unwrap();
    assert_reached_its_end(st, &dir, "run failed after the faults");
    let ev = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(
        ev.contains("plant") && ev.contains("stopped") && ev.contains("continued"),
        "stop not reported"
    );
    assert!(
        ev.contains("process avoid") && ev.contains("restarting"),
        "restart not reported"
    );
    let s = summary(&dir);
    assert_eq!(s["properties_ok"], true);
    // every cycle has its row; a cycle detection had to skip (woke more than a period late on this
    // shared machine) is a marked gap row, never a missing one
    assert_eq!(s["cycles"]["rows"], 2400);
    assert!(
        s["cycles"]["gaps"].as_u64().unwrap() <= 48,
        "{:#}",
        s["cycles"]
    );
    let log = std::fs::read_to_string(dir.join("avoid.log")).unwrap_or_default();
    assert!(
        !log.to_lowercase().contains("stale"),
        "stale-resource errors: {log}"
    );
}
