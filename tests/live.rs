//! The live views: `cmt run`'s status on a terminal (a redrawn block, events as they come) and on a
//! pipe (plain lines), `--quiet`, and `cmt watch` attached to a live run, replaying a finished one and
//! printing plain lines when its output is not a terminal — the screens captured through tmux. And the
//! watcher is passive: a lock-step run watched from its start writes the same files, byte for byte, as
//! one nobody watched.
//!
//! The terminal tests need tmux (`apt-get install tmux`); without it they say SKIP and pass, unless
//! `CMT_REQUIRE_TMUX=1` (set by `.ci/run`).

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{bin, root, serial};

fn tmp(name: &str) -> PathBuf {
    common::scratch(&format!("live-{name}"))
}

fn cmt(args: &[&str], dir: &Path) -> Output {
    Command::new(bin())
        .args(args)
        .arg(dir)
        .current_dir(root())
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn events(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The time of the status block's progress line, `… t 12.3 / 300.0 s …`.
fn shown_t(screen: &str) -> Option<f64> {
    screen.lines().find_map(|l| {
        let rest = &l[l.find(" · t ")? + " · t ".len()..];
        let (t, after) = rest.split_once(" / ")?;
        after.contains(" s").then(|| t.trim().parse().ok())?
    })
}

/// A tmux server of the test's own (its own socket, no user configuration), one window per command.
struct Tmux {
    socket: String,
}

impl Tmux {
    /// None (after saying SKIP) when tmux is not installed and not required.
    fn new(test: &str) -> Option<Tmux> {
        let have = Command::new("tmux")
            .arg("-V")
            .output()
            .is_ok_and(|o| o.status.success());
        if !have {
            if std::env::var("CMT_REQUIRE_TMUX").is_ok_and(|v| v == "1") {
                panic!("CMT_REQUIRE_TMUX=1 but tmux is not installed");
            }
            eprintln!("SKIP: {test}: tmux not installed (apt-get install tmux)");
            return None;
        }
        Some(Tmux {
            socket: format!("cmt-test-{}-{test}", std::process::id()),
        })
    }

    fn tmux(&self, args: &[&str]) -> Output {
        Command::new("tmux")
            .args(["-L", &self.socket, "-f", "/dev/null"])
            .args(args)
            .output()
            .unwrap()
    }

    /// Run `cmd` (a shell command, in the repository root) in a new window `name` of `w`×`h`
    /// characters; the window stays after the command, showing `EXIT=<status>`.
    fn start(&self, name: &str, cmd: &str, w: u16, h: u16) {
        let cmd = format!(
            "cd '{}' && {cmd}; echo EXIT=$?; sleep 600",
            root().display()
        );
        let (w, h) = (w.to_string(), h.to_string());
        let o = self.tmux(&[
            "new-session",
            "-d",
            "-s",
            name,
            "-x",
            &w,
            "-y",
            &h,
            "sh",
            "-c",
            &cmd,
        ]);
        assert!(o.status.success(), "tmux: {}", text(&o.stderr));
    }

    /// The visible screen of window `name` (with its scroll-back when `history`).
    fn capture(&self, name: &str, history: bool) -> String {
        let mut args = vec!["capture-pane", "-p", "-t", name];
        if history {
            args.extend(["-S", "-"]);
        }
        text(&self.tmux(&args).stdout)
    }

    fn keys(&self, name: &str, keys: &str) {
        assert!(self.tmux(&["send-keys", "-t", name, keys]).status.success());
    }

    /// Capture `name` until `pred` holds; panics with the last screen after `secs`.
    fn wait_for(&self, name: &str, secs: u64, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let s = self.capture(name, false);
            if pred(&s) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "window {name}: condition not met in {secs} s; screen:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        self.tmux(&["kill-server"]);
    }
}

/// `cmt run` on a pipe: each event as a plain line with its severity, a final status line; stdout is
/// the final message alone. `--quiet`: nothing of that.
#[test]
fn run_on_a_pipe_prints_events_and_a_final_status_line_and_quiet_prints_none() {
    let _g = serial();
    let dir = tmp("pipe");
    let o = cmt(
        &["run", "tests/data/short_cone.toml", "--lockstep", "--out"],
        &dir,
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert_eq!(
        out.trim(),
        format!(
            "run finished, properties ok; run directory {}",
            dir.display()
        )
    );
    let err = text(&o.stderr);
    let evs = events(&dir);
    assert!(evs.len() >= 3, "the cone is engaged: {evs:?}");
    for e in evs.iter().take(status_events()) {
        let line = format!(
            "{:<11}  {:<18} {}",
            e["severity"].as_str().unwrap(),
            e["kind"].as_str().unwrap(),
            e["message"].as_str().unwrap()
        );
        assert!(err.contains(&line), "no line {line:?} in:\n{err}");
    }
    let last = err.lines().rfind(|l| l.starts_with("status: ")).unwrap();
    for want in [
        "t 299.9 / 300.0 s",
        "nearest CONE ",
        "missed: none",
        "processes 7 exited",
        "finished, properties ok",
    ] {
        assert!(last.contains(want), "{want:?} not in {last:?}");
    }
    // no line is the terminal's redrawn block
    assert!(!err.contains('\x1b'), "escape sequences on a pipe:\n{err}");

    let quiet = tmp("quiet");
    let o = cmt(
        &[
            "run",
            "tests/data/short_cone.toml",
            "--lockstep",
            "--quiet",
            "--out",
        ],
        &quiet,
    );
    assert_eq!(o.status.code(), Some(0));
    let err = text(&o.stderr);
    assert!(
        !err.contains("status: ") && !err.contains("mode_change"),
        "{err}"
    );
    // a short `cmt sim` finishes before its status would show
    let o = cmt(&["sim", "tests/data/short_cone.toml", "--out"], &tmp("sim"));
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(text(&o.stderr), "");
}

/// Events printed on a pipe within one status interval.
fn status_events() -> usize {
    cmt::live::status::PLAIN_EVENTS
}

/// On a terminal (a run at speed 40): the status block is redrawn while the run goes (its time advances between two
/// screens), names the mode, the nearest cone, the deadlines and every process with its pid; events
/// are printed above it. `cmt watch` attached from another terminal shows the run live with the same
/// pids, then FINISHED.
#[test]
fn a_live_run_redraws_its_status_and_cmt_watch_attaches_to_it() {
    let _g = serial();
    let Some(tmux) = Tmux::new("live") else {
        return;
    };
    let dir = tmp("live");
    tmux.start(
        "run",
        &format!(
            "{} run tests/data/short_cone.toml --speed 40 --out {}",
            bin(),
            dir.display()
        ),
        160,
        30,
    );
    let first = tmux.wait_for("run", 30, |s| shown_t(s).is_some_and(|t| t > 10.0));
    tmux.start(
        "watch",
        &format!("{} watch {}", bin(), dir.display()),
        160,
        48,
    );
    let w = tmux.wait_for("watch", 20, |s| {
        s.contains(" LIVE ") && s.contains("supervisor")
    });
    // redrawn: within a few seconds the block shows a later time
    let t1 = shown_t(&first);
    let second = tmux.wait_for("run", 3, |s| shown_t(s) > t1);
    for want in [
        "short_cone · cmt run at 40× · t ",
        "mode ",
        "nearest AVOID CONE: margin ",
        "deadlines: detect ",
        "processes: ",
    ] {
        assert!(
            second.contains(want),
            "{want:?} not on the screen:\n{second}"
        );
    }
    let procs: BTreeMap<String, u64> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("processes.json")).unwrap())
            .unwrap();
    assert_eq!(procs.len(), 7, "{procs:?}");
    for (name, pid) in &procs {
        assert!(
            second.contains(&format!("{name} {pid} up")),
            "{name} {pid} not in the status:\n{second}"
        );
        assert!(
            w.lines()
                .any(|l| l.contains(&format!("{name} ")) && l.contains(&format!(" {pid} "))),
            "{name} {pid} not on the watch screen:\n{w}"
        );
    }
    for want in [
        "cones", "CONE", "AVOID", "30.00°", "timing", "detect", "events",
    ] {
        assert!(w.contains(want), "{want:?} not on the watch screen:\n{w}");
    }
    // at 40x a loaded machine can skip a cycle: the run then ends degraded (exit 4), which its final
    // line must say; either way the status above it is what this test is about
    let end = tmux.wait_for("run", 60, |s| s.contains("EXIT=0") || s.contains("EXIT=4"));
    let history = tmux.capture("run", true);
    if end.contains("EXIT=4") {
        assert!(history.contains("run finished DEGRADED"), "{history}");
    } else {
        assert!(history.contains("run finished, properties ok"), "{history}");
    }
    for e in events(&dir) {
        assert!(
            history.contains(e["message"].as_str().unwrap()),
            "event {e} not printed:\n{history}"
        );
    }
    tmux.wait_for("watch", 10, |s| {
        s.contains(" FINISHED ") && s.contains("t 299.9 / 300.0 s")
    });
    tmux.keys("watch", "q");
    tmux.wait_for("watch", 10, |s| s.contains("EXIT=0"));
}

/// A finished run replayed: at the chosen speed, paused with space (the time stands), faster with +,
/// to the end with e: the whole run, every event counted, the cones with the scenario's Θ.
#[test]
fn cmt_watch_replays_a_finished_run_at_a_chosen_speed() {
    let _g = serial();
    let Some(tmux) = Tmux::new("replay") else {
        return;
    };
    let dir = tmp("replay");
    let o = cmt(&["sim", "config/table2.toml", "--out"], &dir);
    assert_eq!(o.status.code(), Some(0));
    tmux.start(
        "w",
        &format!("{} watch {} --speed 50", bin(), dir.display()),
        160,
        48,
    );
    let s = tmux.wait_for("w", 20, |s| {
        s.contains(" REPLAY 50× ") && shown_t(s).is_some_and(|t| t > 5.0)
    });
    assert!(shown_t(&s).unwrap() < 1000.0, "{s}");
    tmux.keys("w", "Space");
    let paused = tmux.wait_for("w", 10, |s| s.contains(" REPLAY 50×, paused "));
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(
        shown_t(&tmux.capture("w", false)),
        shown_t(&paused),
        "time moved while paused"
    );
    tmux.keys("w", "+");
    tmux.wait_for("w", 10, |s| s.contains(" REPLAY 100×, paused "));
    tmux.keys("w", "e");
    let n = events(&dir).len();
    let want = [
        " FINISHED ".to_string(),
        "t 1199.9 / 1200.0 s".to_string(),
        format!("events ({n})"),
        "CMT rejoined ACM's command".to_string(),
        "30.00°".to_string(),
        "45.00°".to_string(),
        "15.00°".to_string(),
        "timing: cmt sim".to_string(),
        "█ ESCAPE".to_string(),
    ];
    // the whole final screen (a capture can catch the terminal between the top and the bottom of
    // one frame, so a single capture after FINISHED is not the final screen yet)
    tmux.wait_for("w", 20, |s| want.iter().all(|w| s.contains(w.as_str())));
    tmux.keys("w", "q");
    tmux.wait_for("w", 10, |s| s.contains("EXIT=0"));
}

/// `cmt watch` with its output on a pipe prints the plain status lines and ends with the replay; a
/// directory that is not a run is bad input.
#[test]
fn cmt_watch_on_a_pipe_prints_plain_lines_and_rejects_a_missing_directory() {
    let _g = serial();
    let dir = tmp("watch-pipe");
    let o = cmt(&["sim", "tests/data/short_cone.toml", "--out"], &dir);
    assert_eq!(o.status.code(), Some(0));
    let o = Command::new(bin())
        .arg("watch")
        .arg(&dir)
        .args(["--speed", "1000"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    let first = &events(&dir)[0];
    assert!(
        out.contains(first["message"].as_str().unwrap()),
        "first event not printed:\n{out}"
    );
    let last = out.lines().rfind(|l| l.starts_with("status: ")).unwrap();
    assert!(
        last.contains("t 299.9 / 300.0 s") && last.contains("finished, properties ok"),
        "{last}"
    );
    assert!(
        !last.contains("processes"),
        "a sim has no processes: {last}"
    );

    let missing = tmp("not-there");
    let o = cmt(&["watch"], &missing);
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    assert!(
        err.contains(&missing.display().to_string()) && err.contains("not a run directory"),
        "{err}"
    );
}

/// The files of a run directory, by name, without the per-process logs (they hold pids and
/// scheduling warnings).
fn run_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.ends_with(".log"))
        .map(|n| {
            let b = std::fs::read(dir.join(&n)).unwrap();
            (n, b)
        })
        .collect()
}

/// A lock-step run watched from its first row writes a `telemetry.csv` byte-identical to an unwatched
/// one (and to `cmt sim`'s), the same events, and no file more or less.
#[test]
fn watching_a_lockstep_run_changes_none_of_its_files() {
    let _g = serial();
    let Some(tmux) = Tmux::new("passive") else {
        return;
    };
    let sc = "config/table2.toml";
    let plain = tmp("unwatched");
    let o = cmt(&["run", sc, "--lockstep", "--out"], &plain);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let watched = tmp("watched");
    std::fs::create_dir_all(&watched).unwrap();
    // the watcher waits in the empty directory for the run to begin
    tmux.start(
        "w",
        &format!("{} watch {}", bin(), watched.display()),
        160,
        48,
    );
    tmux.wait_for("w", 10, |s| s.contains("waiting for a run to start in"));
    let mut run = Command::new(bin())
        .args(["run", sc, "--lockstep", "--out"])
        .arg(&watched)
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut seen_live = Vec::new();
    let status = loop {
        let s = tmux.capture("w", false);
        if s.contains(" LIVE ") {
            seen_live.extend(shown_t(&s));
        }
        if let Some(st) = run.try_wait().unwrap() {
            break st;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success());
    assert!(
        !seen_live.is_empty(),
        "the watcher never showed the run live"
    );
    let end = tmux.wait_for("w", 10, |s| s.contains(" FINISHED "));
    assert!(end.contains("t 1199.9 / 1200.0 s"), "{end}");
    let (a, b) = (run_files(&plain), run_files(&watched));
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "the same files"
    );
    for f in ["telemetry.csv", "events.jsonl"] {
        assert!(
            a[f] == b[f],
            "{f} differs between the watched and the unwatched run"
        );
    }
    let sim = tmp("passive-sim");
    assert_eq!(cmt(&["sim", sc, "--out"], &sim).status.code(), Some(0));
    assert!(
        std::fs::read(sim.join("telemetry.csv")).unwrap() == b["telemetry.csv"],
        "the watched lock-step run differs from cmt sim"
    );
    tmux.keys("w", "q");
}

/// `cmt sim` shows its status only for a run that takes over a second: a 40 000 s scenario on a pipe
/// ends with the plain status line of the finished run if it took that long, and prints nothing if
/// the machine was fast enough to finish sooner.
#[test]
#[ignore = "long: a 40 000 s scenario in cmt sim (320 000 rows)"]
fn a_long_sim_shows_its_status_once_it_takes_over_a_second() {
    let _g = serial();
    let dir = tmp("long-sim");
    std::fs::create_dir_all(&dir).unwrap();
    let base = std::fs::read_to_string(root().join("tests/data/short_cone.toml")).unwrap();
    assert!(base.contains("duration_s = 300.0"));
    let sc = dir.join("long.toml");
    std::fs::write(
        &sc,
        base.replace("duration_s = 300.0", "duration_s = 40000.0"),
    )
    .unwrap();
    let out = dir.join("run");
    let t0 = Instant::now();
    let o = Command::new(bin())
        .arg("sim")
        .arg(&sc)
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let took = t0.elapsed();
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    if took > Duration::from_millis(1500) {
        let last = err
            .lines()
            .rfind(|l| l.starts_with("status: "))
            .unwrap_or("");
        assert!(
            last.contains("t 39999.9 / 40000.0 s") && last.contains("finished, properties ok"),
            "took {took:?}; stderr:\n{err}"
        );
    } else if took < Duration::from_millis(900) {
        assert_eq!(err, "", "took {took:?}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
