//! The misuse suite, input side: what `validate`, `sim`, `run` and ground commands accept is one
//! validation, with FILE:LINE:COL, the range, and numbers printed short; input files are regular,
//! small and printable. Each test failed on the code before the fix it guards.

mod common;
use common::{bin, cmt, root, text, tmp};
use std::io::Write;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

/// A scenario file written next to the run directories.
fn scenario_file(name: &str, text: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("misuse-inputs");
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    std::fs::File::create(&p)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    p
}

fn short_cone() -> String {
    std::fs::read_to_string(root().join("tests/data/short_cone.toml")).unwrap()
}

/// validate, sim and run share one validation: what sim or run rejects, validate rejects, with
/// FILE:LINE:COL, the allowed range, and numbers printed compactly.
#[test]
fn validate_rejects_what_sim_rejects_with_place_and_range() {
    let base = short_cone();
    let cases: Vec<(&str, String, &str, &str)> = vec![
        (
            "duration_huge",
            base.replace("duration_s = 300.0", "duration_s = 1e9"),
            "duration_s",
            "1e9",
        ),
        (
            "hold_negative_zero",
            base.replace("duration_s = 100", "duration_s = -0.0"),
            "duration_s",
            "-0",
        ),
        (
            "scan_rate_huge",
            base.replace(
                "kind = \"hold\"\nduration_s = 100",
                "kind = \"scan\"\nrate_deg_s = [1e308, 0, 0]\nduration_s = 10",
            ),
            "rate_deg_s",
            "1e308",
        ),
        (
            "plant_bandwidth",
            format!("{base}\n[plant]\nbandwidth_rad_s = 1e6\n"),
            "bandwidth_rad_s",
            "1e6",
        ),
        (
            "drop_timeout_tiny",
            format!("{base}\n[cmt]\ndrop_timeout_s = 1e-320\n"),
            "drop_timeout_s",
            "1e-320",
        ),
        (
            "ellipsoid_tiny",
            base.replace(
                "rate_deg_s = [0.75, 0.75, 1.0]",
                "rate_deg_s = [1e-300, 0.75, 1.0]",
            ),
            "rate_deg_s",
            "1e-300",
        ),
    ];
    for (name, text_, key, shown) in cases {
        assert_ne!(text_, base, "{name}: the mutation did not apply");
        let p = scenario_file(&format!("{name}.toml"), &text_);
        let v = cmt(&["validate"]).arg(&p).output().unwrap();
        let msg = text(&v);
        assert_eq!(v.status.code(), Some(2), "{name}: {msg}");
        let place = format!("{}:", p.display());
        assert!(msg.contains(&place) && msg.contains(key), "{name}: {msg}");
        let line_col = msg.split(&place).nth(1).unwrap_or("");
        assert!(
            line_col
                .split(':')
                .take(2)
                .all(|n| n.trim().parse::<u32>().is_ok_and(|n| n > 0)),
            "{name}: no LINE:COL: {msg}"
        );
        assert!(
            msg.contains(shown),
            "{name}: value not shown as {shown}: {msg}"
        );
        assert!(msg.len() < 400, "{name}: a long message: {msg}");
        let s = cmt(&["sim"])
            .arg(&p)
            .arg("--out")
            .arg(tmp(name))
            .output()
            .unwrap();
        assert_eq!(s.status.code(), Some(2), "{name}: sim: {}", text(&s));
        assert_eq!(
            text(&s),
            msg,
            "{name}: sim and validate say different things"
        );
    }
}

/// Ground commands out of range are rejected by CMT with the range (semi-axes of 1e-300 deg/s and a
/// subnormal timeout had been accepted).
#[test]
fn ground_commands_out_of_range_are_rejected_with_the_range() {
    let mut text_ = short_cone();
    for cmd in [
        "ellipsoid RCS rate_deg_s=1e-300,1e-300,1e-300 accel_deg_s2=0.02,0.02,0.04",
        "ellipsoid RWA rate_deg_s=0.2,0.2,0.25 accel_deg_s2=1e300,0.0015,0.0035",
        "param drop_timeout_s=1e-320",
    ] {
        text_ += &format!("\n[[ground_command]]\nt_s = 5.0\ncommand = \"{cmd}\"\n");
    }
    let p = scenario_file("ground_ranges.toml", &text_);
    let out = tmp("ground-ranges");
    let o = cmt(&["sim"])
        .arg(&p)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let ev = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
    let rejected: Vec<&str> = ev
        .lines()
        .filter(|l| l.contains("command_rejected") && l.contains("\"t\":5.0"))
        .collect();
    assert_eq!(rejected.len(), 3, "{ev}");
    for r in rejected {
        assert!(
            r.contains("outside") || r.contains("must be in"),
            "no range: {r}"
        );
        assert!(r.len() < 400, "long: {r}");
    }
}

/// Input files must be regular and of a sane size; names printable (an escape sequence in a name
/// reached the terminal raw; /dev/zero was read until memory ran out).
#[test]
fn input_files_are_regular_small_and_printable() {
    // bounded memory, so the old behaviour fails instead of exhausting the machine
    let limited = |path: &str| {
        Command::new("sh")
            .args([
                "-c",
                "ulimit -v 4000000; exec \"$0\" validate \"$1\"",
                bin(),
                path,
            ])
            .output()
            .unwrap()
    };
    let t = Instant::now();
    for p in ["/dev/zero", "/tmp"] {
        let o = limited(p);
        assert_eq!(o.status.code(), Some(2), "{p}: {}", text(&o));
        assert!(text(&o).contains("not a regular file"), "{p}: {}", text(&o));
    }
    assert!(t.elapsed() < Duration::from_secs(5));
    let big = scenario_file("big.toml", "");
    std::fs::OpenOptions::new()
        .write(true)
        .open(&big)
        .unwrap()
        .set_len(64 << 20)
        .unwrap();
    let o = limited(big.to_str().unwrap());
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("too large"), "{}", text(&o));
    let esc = scenario_file(
        "escape.toml",
        &short_cone().replace("name = \"short_cone\"", "name = \"\\u001b[31mred\""),
    );
    let o = cmt(&["validate"]).arg(&esc).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        !o.stdout.contains(&0x1b) && !o.stderr.contains(&0x1b),
        "an escape reached the terminal"
    );
    assert!(text(&o).contains("printable"), "{}", text(&o));
}

/// A damaged copy of a run directory: `name`, which file, how.
struct Damage {
    name: String,
    /// What the message must contain besides the file (line, column).
    says: Vec<String>,
    apply: Box<dyn Fn(&std::path::Path)>,
}

fn edit(file: &'static str, f: impl Fn(&str) -> String + 'static) -> Box<dyn Fn(&std::path::Path)> {
    Box::new(move |d| {
        let p = d.join(file);
        let t = std::fs::read_to_string(&p).unwrap_or_default();
        std::fs::write(&p, f(&t)).unwrap();
    })
}

/// Replace line `n` (1-based) of `text`.
fn line_set(text: &str, n: usize, f: impl Fn(&str) -> String) -> String {
    text.lines()
        .enumerate()
        .map(|(i, l)| if i + 1 == n { f(l) } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

/// Where `col` is in the header of a CSV text.
fn column(text: &str, col: &str) -> usize {
    let header = text.lines().next().unwrap();
    header.split(',').position(|h| h == col).unwrap()
}

/// Set the cell of `col` in line `n` of a CSV text.
fn cell_set(text: &str, n: usize, col: &str, v: &'static str) -> String {
    let i = column(text, col);
    line_set(text, n, |l| {
        let mut c: Vec<&str> = l.split(',').collect();
        c[i] = v;
        c.join(",")
    })
}

fn damages() -> Vec<Damage> {
    let d = |name: &str, says: &[&str], apply| Damage {
        name: name.to_string(),
        says: says.iter().map(|s| s.to_string()).collect(),
        apply,
    };
    let mut v = Vec::new();
    let required = [
        "t", "mode", "cmt_q1", "cmt_q2", "cmt_q3", "cmt_q4", "cmt_w1", "cmt_w2", "cmt_w3",
        "cmt_a1", "cmt_a2", "cmt_a3", "acm_q1", "acm_q2", "acm_q3", "acm_q4", "acm_w1", "acm_w2",
        "acm_w3", "acm_a1", "acm_a2", "acm_a3",
    ];
    for col in required {
        v.push(d(
            &format!("no_{col}"),
            &["telemetry.csv:1", &format!("`{col}`")],
            edit("telemetry.csv", move |t| {
                let i = column(t, col);
                t.lines()
                    .map(|l| {
                        let mut c: Vec<&str> = l.split(',').collect();
                        c.remove(i);
                        c.join(",") + "\n"
                    })
                    .collect()
            }),
        ));
    }
    for (name, line, col, val) in [
        ("nan_cell", 100, "cmt_q2", "NaN"),
        ("inf_cell", 101, "acm_w1", "inf"),
        ("huge_cell", 102, "sep_CONE", "1e300"),
        ("word_cell", 103, "cmt_a3", "fast"),
        ("bad_mode", 10, "mode", "FLY"),
        ("escape_mode", 11, "mode", "\u{1b}[31m"),
        ("time_back", 20, "t", "0.5"),
        ("time_empty", 21, "t", ""),
        ("bad_controller", 30, "controller", "XYZ"),
    ] {
        v.push(d(
            name,
            &[&format!("telemetry.csv:{line}"), &format!("`{col}`")],
            edit("telemetry.csv", move |t| cell_set(t, line, col, val)),
        ));
    }
    v.push(d(
        "garbage_row",
        &["telemetry.csv:50", "cells"],
        edit("telemetry.csv", |t| line_set(t, 50, |_| "garbage".into())),
    ));
    v.push(d(
        "truncated_last_row",
        &["telemetry.csv:2401", "cells"],
        edit("telemetry.csv", |t| t[..t.len() - 40].to_string()),
    ));
    v.push(d(
        "duplicate_column",
        &["telemetry.csv:1", "twice"],
        edit("telemetry.csv", |t| {
            line_set(t, 1, |h| h.replace("cmt_q2", "cmt_q1"))
        }),
    ));
    v.push(d(
        "empty_telemetry",
        &["telemetry.csv"],
        edit("telemetry.csv", |_| String::new()),
    ));
    v.push(d(
        "header_only",
        &["telemetry.csv", "no telemetry rows"],
        edit("telemetry.csv", |t| {
            t.lines().next().unwrap().to_string() + "\n"
        }),
    ));
    v.push(d(
        "binary_telemetry",
        &["telemetry.csv"],
        Box::new(|d: &std::path::Path| {
            std::fs::write(d.join("telemetry.csv"), [0xffu8, 0xfe, 0, 1, 2, 3]).unwrap()
        }),
    ));
    v.push(d(
        "telemetry_is_a_directory",
        &["telemetry.csv", "not a regular file"],
        Box::new(|d: &std::path::Path| {
            std::fs::remove_file(d.join("telemetry.csv")).unwrap();
            std::fs::create_dir(d.join("telemetry.csv")).unwrap();
        }),
    ));
    v.push(d(
        "summary_truncated",
        &["summary.json", "not JSON"],
        edit("summary.json", |t| t[..t.len() / 2].to_string()),
    ));
    v.push(d(
        "summary_array",
        &["summary.json"],
        edit("summary.json", |_| "[]".into()),
    ));
    v.push(d(
        "summary_duration",
        &["summary.json", "duration_s"],
        edit("summary.json", |t| {
            t.replacen("\"duration_s\": 300.0", "\"duration_s\": -5", 1)
        }),
    ));
    v.push(d(
        "events_broken_line",
        &["events.jsonl:3", "not JSON"],
        edit("events.jsonl", |t| {
            line_set(t, 3, |l| l[..l.len() / 2].to_string())
        }),
    ));
    v.push(d(
        "event_without_t",
        &["events.jsonl:2"],
        edit("events.jsonl", |t| {
            line_set(t, 2, |_| "{\"kind\":\"info\"}".into())
        }),
    ));
    v.push(d(
        "timing_without_task",
        &["timing.csv:1", "`task`"],
        edit("timing.csv", |_| "epoch,exec_us\n0,1\n".into()),
    ));
    v.push(d(
        "timing_bad_number",
        &["timing.csv:3", "`exec_us`"],
        edit("timing.csv", |_| {
            "task,wake_latency_us,exec_us,response_us\ndetect,1,2,3\ndetect,1,x,3\n".into()
        }),
    ));
    v
}

/// `cmt plot` and `cmt report` never panic on a damaged run directory: each damage (a column missing,
/// a bad row or cell, broken summary.json, events.jsonl or timing.csv) is bad input (exit 2) named by
/// file, line and column; the undamaged directory is drawn (a missing `mode` column had panicked).
#[test]
fn plot_and_report_reject_damaged_run_directories() {
    let good = tmp("damage-good");
    let o = cmt(&["sim", "tests/data/short_cone.toml", "--out"])
        .arg(&good)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let t = Instant::now();
    let cases = damages();
    for c in &cases {
        let dir = tmp(&format!("damage-{}", c.name));
        std::fs::create_dir_all(&dir).unwrap();
        for f in [
            "telemetry.csv",
            "summary.json",
            "events.jsonl",
            "scenario.toml",
        ] {
            std::fs::copy(good.join(f), dir.join(f)).unwrap();
        }
        (c.apply)(&dir);
        for what in ["plot", "report"] {
            let o = cmt(&[what]).arg(&dir).output().unwrap();
            let msg = text(&o);
            assert_eq!(o.status.code(), Some(2), "{}: cmt {what}: {msg}", c.name);
            for s in &c.says {
                assert!(
                    msg.contains(s.as_str()),
                    "{}: cmt {what}: `{s}` not in: {msg}",
                    c.name
                );
            }
            assert!(
                !msg.contains('\u{1b}'),
                "{}: an escape reached the terminal",
                c.name
            );
            assert!(msg.len() < 500, "{}: a long message: {msg}", c.name);
        }
    }
    eprintln!(
        "{} damaged directories, plot and report: {:?}",
        cases.len(),
        t.elapsed()
    );
    assert!(cases.len() >= 40);
    let o = cmt(&["report"]).arg(&good).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
}
