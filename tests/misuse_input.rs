//! The misuse suite, input side: what `validate`, `sim`, `run` and ground commands accept is one
//! validation, with FILE:LINE:COL, the range, and numbers printed short; input files are regular,
//! small and printable. Each test failed on the code before the fix it guards.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_cmt")
}

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("misuse-{name}"));
    std::fs::remove_dir_all(&d).ok();
    d
}

fn cmt(args: &[&str]) -> Command {
    let mut c = Command::new(bin());
    c.args(args).current_dir(root());
    c
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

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
