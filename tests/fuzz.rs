//! Bounded fuzzing of the inputs (proptest; `PROPTEST_CASES` raises the count, `.ci/run` does):
//! scenario text with numbers swapped for extremes, and ground command strings. Properties: nothing
//! panics; what the loader accepts, the services accept and `cmt sim` runs (one validation); the
//! binary exits only 0, 1, 2 or 3.

use proptest::prelude::*;
use std::path::PathBuf;
use std::process::Command;

const BASE: &str = include_str!("data/short_cone.toml");

/// Values a careless or hostile file or command puts where a number belongs.
const EXTREMES: &[&str] = &[
    "0", "-0.0", "-1", "1e308", "-1e308", "1e-320", "1e-300", "1e9", "86400", "86401", "360",
    "361", "nan", "inf", "-inf", "0.125", "\"7\"", "[]", "true", "1e6", "3",
];

/// `BASE` with some of its numbers replaced: `picks` pairs (which number, in file order; which
/// extreme); the duration is kept short so that a run stays quick.
fn mutate(picks: &[(usize, usize)]) -> String {
    let mut out = String::new();
    let mut k = 0;
    for line in BASE.lines() {
        if line.starts_with("duration_s") {
            out.push_str("duration_s = 30.0\n");
            continue;
        }
        if !line.is_ascii() || line.starts_with('#') {
            out.push_str(line);
            out.push('\n');
            continue;
        }
        // a number starts with a digit or '-' not inside a word (`accel_deg_s2` is a key)
        let b = line.as_bytes();
        let starts = |i: usize| {
            (b[i].is_ascii_digit() || b[i] == b'-')
                && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'))
        };
        let mut l = String::new();
        let mut i = 0;
        while i < b.len() {
            if !starts(i) {
                l.push(b[i] as char);
                i += 1;
                continue;
            }
            let end = (i..b.len())
                .find(|&j| !(b[j].is_ascii_alphanumeric() || b"+-.".contains(&b[j])))
                .unwrap_or(b.len());
            match picks.iter().find(|(n, _)| *n == k) {
                Some((_, x)) => l.push_str(EXTREMES[x % EXTREMES.len()]),
                None => l.push_str(&line[i..end]),
            }
            k += 1;
            i = end;
        }
        out.push_str(&l);
        out.push('\n');
    }
    out
}

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzz-{name}"));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Values of every kind, good and bad.
const VALUES: &[&str] = &[
    "10", "1e308", "-5", "nan", "inf", "0", "1e-320", "0.04", "40", "-1", "abc", "", "1,2,3",
];

/// A ground command from `picks`: a verb, its name or set, then key=value words from the verb's keys
/// with values of every kind (and now and then a stray word), so that many parse and reach CMT.
fn command(picks: &[usize]) -> String {
    use cmt::ground::VERBS;
    const NAMES: &[&str] = &["CONE", "extra", "new", "\"a b\"", "RWA", "RCS", "x"];
    const ENTRY: &[&str] = &[
        "celestial=C1",
        "celestial=MOON",
        "body=X",
        "body=Y",
        "type=DETECT",
        "type=avoid",
        "type=NONE",
        "drop_keep=DROP",
        "sun=true",
        "sun=maybe",
        "name=\"a b\"",
    ];
    const NUMERIC: &[&str] = &["half_angle_deg", "max_time_s", "decay_rate"];
    const PARAMS: &[&str] = &[
        "k_gain",
        "lookahead_s",
        "drop_timeout_s",
        "goal_margin_mrad",
        "bogus",
    ];
    let at = |i: usize, xs: &[&'static str]| xs[picks.get(i).copied().unwrap_or(0) % xs.len()];
    let verb = at(0, VERBS);
    let mut w = vec![verb.to_string(), at(1, NAMES).to_string()];
    for (i, p) in picks.iter().enumerate().skip(2) {
        let v = at(i + 1, VALUES);
        w.push(match (verb, p % 4) {
            ("ellipsoid", 0 | 1) => format!("rate_deg_s={v},{v},{v}"),
            ("ellipsoid", _) => format!("accel_deg_s2=0.02,{v},0.04"),
            ("param", _) => format!("{}={v}", at(i, PARAMS)),
            (_, 0) => at(i, ENTRY).to_string(),
            (_, 3) if p % 7 == 0 => v.to_string(),
            _ => format!("{}={v}", at(i, NUMERIC)),
        });
    }
    if verb == "controller" || verb == "remove" {
        w.truncate(2);
    }
    w.join(" ")
}

/// A few numbers of the base scenario replaced by extremes.
fn mutations() -> impl Strategy<Value = Vec<(usize, usize)>> {
    prop::collection::vec((0usize..48, 0usize..EXTREMES.len()), 1..4)
}

/// One validation, in process: a scenario the loader accepts is one the services accept and `cmt sim`
/// runs to the end; the loader and the simulation never panic. A good share of the mutants must be
/// accepted, or the property says nothing.
#[test]
fn what_the_loader_accepts_the_simulation_runs() {
    use proptest::test_runner::{Config, TestRunner};
    let mut runner = TestRunner::new(Config {
        failure_persistence: None,
        ..Config::default()
    });
    let accepted = std::cell::Cell::new(0u32);
    let cases = runner.config().cases;
    runner
        .run(&mutations(), |picks| {
            let text = mutate(&picks);
            let got = std::panic::catch_unwind(|| {
                let sc = cmt::scenario::Scenario::from_str(&text, "fuzz.toml").ok()?;
                Some(cmt::sim::simulate(&sc, &tmp("sim")).map(|o| o.cycles))
            });
            match got {
                Err(_) => prop_assert!(false, "panic on:\n{text}"),
                Ok(Some(Err(e))) => prop_assert!(false, "loaded, then sim failed: {e}\n{text}"),
                Ok(Some(Ok(_))) => accepted.set(accepted.get() + 1),
                Ok(None) => {}
            }
            Ok(())
        })
        .unwrap();
    eprintln!(
        "{} of {cases} mutants accepted and simulated",
        accepted.get()
    );
    assert!(accepted.get() * 5 >= cases, "too few mutants accepted");
}

/// Ground command strings: parsing never panics, and whatever parses, CMT answers — one reply,
/// accepted or rejected — in `cmt sim`, without a panic or an error.
#[test]
fn every_ground_command_is_answered() {
    use proptest::test_runner::{Config, TestRunner};
    let mut runner = TestRunner::new(Config {
        failure_persistence: None,
        ..Config::default()
    });
    let (parsed, accepted) = (std::cell::Cell::new(0u32), std::cell::Cell::new(0u32));
    let cases = runner.config().cases;
    let words = prop::collection::vec(0usize..1000, 2..8);
    runner
        .run(&words, |picks| {
            let cmd = command(&picks);
            let p = std::panic::catch_unwind(|| cmt::ground::parse_ground_str(&cmd));
            prop_assert!(p.is_ok(), "parse panicked on `{cmd}`");
            if p.unwrap().is_err() {
                return Ok(());
            }
            parsed.set(parsed.get() + 1);
            let text = format!(
                "{}\n[[ground_command]]\nt_s = 1.0\ncommand = {cmd:?}\n",
                mutate(&[])
            );
            let sc = cmt::scenario::Scenario::from_str(&text, "ground.toml");
            prop_assert!(
                sc.is_ok(),
                "`{cmd}` parses alone, not in a scenario: {:?}",
                sc.err()
            );
            let out = tmp("ground");
            let r = std::panic::catch_unwind(|| cmt::sim::simulate(&sc.unwrap(), &out));
            prop_assert!(matches!(r, Ok(Ok(_))), "`{cmd}`: sim failed or panicked");
            let ev = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
            let replies: Vec<&str> = ev
                .lines()
                .filter(|l| l.contains("\"t\":1.0") && l.contains("ground command"))
                .collect();
            prop_assert_eq!(replies.len(), 1, "`{}`: replies {:?}", cmd, replies);
            if replies[0].contains("command_accepted") {
                accepted.set(accepted.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    eprintln!(
        "{cases} command strings: {} parsed, {} of them accepted by CMT",
        parsed.get(),
        accepted.get()
    );
    assert!(parsed.get() * 10 >= cases, "too few commands parse");
}

proptest! {

    /// The binary: `cmt validate` exits 0 or 2, `cmt sim` 0, 1, 2 or 3 — never a panic (101).
    #[test]
    fn the_binary_exits_0_1_2_or_3(picks in mutations()) {
        let path = tmp("bin").join("mutant.toml");
        std::fs::write(&path, mutate(&picks)).unwrap();
        let bin = env!("CARGO_BIN_EXE_cmt");
        let v = Command::new(bin).arg("validate").arg(&path).output().unwrap();
        prop_assert!(matches!(v.status.code(), Some(0 | 2)), "validate: {:?}", v.status);
        let s = Command::new(bin)
            .arg("sim")
            .arg(&path)
            .arg("--out")
            .arg(tmp("bin").join("out"))
            .output()
            .unwrap();
        prop_assert!(matches!(s.status.code(), Some(0..=3)), "sim: {:?}", s.status);
        prop_assert_eq!(v.status.code() == Some(2), s.status.code() == Some(2));
    }
}
