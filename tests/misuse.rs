//! The misuse suite: `cmt run` used as a careless or hostile user would — signals, a killed supervisor,
//! concurrent runs and cleanups, a finished run's pids reused, two runs into one directory, another
//! local user, a full disk. Each test states what must hold; each failed on the code before the fix it
//! guards (a run never claims success it did not have, never loses or exposes data, never acts on a
//! process that is not its own).

mod common;
use common::{bin, cmt, root, text, tmp};
use serde_json::Value;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The runs are timing-sensitive: one test at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// `cmt run SCENARIO --out DIR EXTRA…`, output captured.
fn start(scenario: &str, out: &Path, extra: &[&str]) -> Child {
    cmt(&["run", scenario, "--out"])
        .arg(out)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Wait for a child at most `limit`; kill it (and fail) past that.
fn finish(mut c: Child, limit: Duration, what: &str) -> Output {
    let t = Instant::now();
    while c.try_wait().unwrap().is_none() {
        if t.elapsed() > limit {
            c.kill().ok();
            let o = c.wait_with_output().unwrap();
            panic!(
                "{what}: still running after {limit:?}: {}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    c.wait_with_output().unwrap()
}

fn json(path: &Path) -> Value {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The run's processes.json once every service is in it.
fn processes(dir: &Path) -> Value {
    let t = Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(dir.join("processes.json")) {
            if let Ok(v) = serde_json::from_str::<Value>(&s) {
                if v.get("acm").is_some() {
                    return v;
                }
            }
        }
        assert!(t.elapsed() < Duration::from_secs(20), "no processes.json");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn alive(pid: u64) -> bool {
    // a zombie (exited, not yet reaped) is not alive
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.rsplit(')')
                .next()
                .unwrap_or("")
                .trim_start()
                .starts_with('Z')
        })
        .unwrap_or(false)
}

fn kill(pid: u64, sig: &str) {
    let st = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success(), "kill {sig} {pid}");
}

fn service_pids(p: &Value) -> Vec<u64> {
    p.as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.as_str() != "supervisor")
        .filter_map(|(_, v)| v.as_u64())
        .collect()
}

fn run_id(dir: &Path) -> String {
    json(&dir.join("run.json"))["run_id"]
        .as_str()
        .unwrap()
        .to_string()
}

fn shm_files(id: &str) -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(&format!("cmt_{id}_"))
        })
        .map(|e| e.path())
        .collect()
}

/// This user's run root paths (`/tmp/cmt-iox2-<uid>/`).
fn run_base() -> PathBuf {
    // SAFETY: geteuid has no failure mode.
    PathBuf::from(format!("/tmp/cmt-iox2-{}", unsafe { libc::geteuid() }))
}

/// Data rows of a telemetry file.
fn rows(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("telemetry.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(str::to_string)
        .collect()
}

/// What an interrupted run must leave: the exit status of its signal, a message saying so (never
/// "properties ok"), `summary.json` `interrupted` naming the signal at the time its rows end, whole
/// files, no process and no shared memory left.
fn check_interrupted(o: &Output, dir: &Path, pids: &[u64], id: &str, signal: &str, code: i32) {
    let msg = text(o);
    assert_eq!(o.status.code(), Some(code), "{msg}");
    assert!(msg.contains("interrupted") && msg.contains(signal), "{msg}");
    assert!(!msg.contains("properties ok"), "{msg}");
    let s = json(&dir.join("summary.json"));
    let n = s["cycles"]["rows"].as_u64().unwrap();
    assert_eq!(s["interrupted"]["signal"], signal, "{:#}", s["interrupted"]);
    assert_eq!(
        s["interrupted"]["at_s"].as_f64(),
        Some(n as f64 * 0.125),
        "the rows end where the run was stopped"
    );
    assert!(n > 0 && n < 2400, "{n} rows: not an interrupted run");
    let tel = rows(dir);
    assert_eq!(
        tel.len() as u64,
        n,
        "telemetry.csv has every row the summary counts"
    );
    let gaps = tel.iter().filter(|l| l.ends_with(",1")).count();
    assert!(gaps < 16, "{gaps} gap rows: the stop was not clean");
    let ev = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    for l in ev.lines() {
        serde_json::from_str::<Value>(l).unwrap_or_else(|e| panic!("events.jsonl: {e}: {l}"));
    }
    for p in pids {
        assert!(!alive(*p), "service pid {p} outlived the run");
    }
    assert!(shm_files(id).is_empty(), "shared memory left behind");
}

/// SIGINT and SIGTERM to `cmt run`: the services stop, the files are complete up to the stop, and the
/// run says it was interrupted, with the shell's status for the signal (130, 143).
#[test]
fn a_signal_stops_a_run_cleanly_and_the_run_says_so() {
    let _g = serial();
    for (sig, name, code) in [("-INT", "SIGINT", 130), ("-TERM", "SIGTERM", 143)] {
        let dir = tmp(&format!("signal-{name}"));
        let c = start("tests/data/short_cone.toml", &dir, &["--speed", "20"]);
        let p = processes(&dir);
        let id = run_id(&dir);
        std::thread::sleep(Duration::from_millis(2500));
        kill(c.id() as u64, sig);
        let o = finish(c, Duration::from_secs(10), name);
        check_interrupted(&o, &dir, &service_pids(&p), &id, name, code);
    }
}

/// SIGKILL of the supervisor: its services notice (parent-death signal) and stop within a few
/// cycles; the recorder completes its files and says the run was interrupted.
#[test]
fn a_killed_supervisor_takes_its_services_with_it() {
    let _g = serial();
    let dir = tmp("supervisor-killed");
    let c = start("tests/data/short_cone.toml", &dir, &["--speed", "20"]);
    let p = processes(&dir);
    std::thread::sleep(Duration::from_millis(2500));
    kill(c.id() as u64, "-KILL");
    let o = finish(c, Duration::from_secs(5), "supervisor");
    assert_eq!(o.status.code(), None, "killed by a signal");
    let t = Instant::now();
    let pids = service_pids(&p);
    while pids.iter().any(|p| alive(*p)) {
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "services still running 5 s after their supervisor died: {:?}",
            pids.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let n = stopped_because(&dir, "supervisor");
    assert!(n < 2400, "{n} rows: the services ran on");
}

/// The rows of a run stopped before its end, checked: summary.json `interrupted.cause` says `why`,
/// and telemetry.csv has every row the summary counts.
fn stopped_because(dir: &Path, why: &str) -> u64 {
    let s = json(&dir.join("summary.json"));
    let cause = s["interrupted"]["cause"].as_str().unwrap_or("");
    assert!(cause.contains(why), "{:#}", s["interrupted"]);
    let n = s["cycles"]["rows"].as_u64().unwrap();
    assert_eq!(rows(dir).len() as u64, n);
    n
}

/// `base` (a scenario of the repository) with a `[[fault]]` timeline appended, written into `dir`.
fn with_faults(dir: &Path, base: &str, faults: &[(f64, &str)]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let mut text_ = std::fs::read_to_string(root().join(base)).unwrap();
    for (t, f) in faults {
        text_ += &format!("\n[[fault]]\nt_s = {t:?}\nfault = {f:?}\n");
    }
    let p = dir.join("with_faults.toml");
    std::fs::write(&p, text_).unwrap();
    p
}

/// A service that keeps dying (here detection, killed 8 times in well under 10 s of wall time) is not
/// restarted for ever: the run stops with exit 3 and says which service and why, its files complete to
/// the stop (a detection unable to start had been restarted 731 times, the run "properties ok").
#[test]
fn a_service_that_keeps_dying_ends_the_run_with_the_cause() {
    let _g = serial();
    let dir = tmp("keeps-dying");
    let kills: Vec<(f64, &str)> = (0..8)
        .map(|i| (30.0 + 4.0 * i as f64, "kill detect"))
        .collect();
    let sc = with_faults(&dir, "tests/data/short_cone.toml", &kills);
    let out = dir.join("run");
    let o = finish(
        start(sc.to_str().unwrap(), &out, &["--speed", "20"]),
        Duration::from_secs(30),
        "run",
    );
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(3), "{msg}");
    assert!(
        msg.contains("detect died 6 times") && msg.contains("detect.log"),
        "{msg}"
    );
    assert!(!msg.contains("properties ok"), "{msg}");
    stopped_because(&out, "detect died");
}

/// A scenario whose avoidance results go missing (a dropped link, as when a run's shared memory is
/// removed under it): the run reaches its end with properties held, but it is degraded, and says so —
/// `summary.json` `degraded`, the message, and exit status 4 instead of 0.
#[test]
fn a_degraded_run_says_so_and_does_not_exit_0() {
    let _g = serial();
    let dir = tmp("degraded");
    let sc = with_faults(
        &dir,
        "tests/data/fault_cone.toml",
        &[(30.0, "drop avoid_result 3")],
    );
    let out = dir.join("run");
    let c = start(sc.to_str().unwrap(), &out, &["--lockstep"]);
    let o = finish(c, Duration::from_secs(60), "degraded run");
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(4), "{msg}");
    assert!(msg.contains("degraded"), "{msg}");
    let s = json(&out.join("summary.json"));
    assert_eq!(s["properties_ok"], true);
    let d = &s["degraded"];
    assert!(
        d["avoid_results_missing"].as_u64().unwrap_or(0) >= 3,
        "{d:#}"
    );
    assert!(
        d["reasons"].as_array().is_some_and(|r| !r.is_empty()),
        "{d:#}"
    );
}

/// Stale-run cleanup decides by the lock a run holds, never by its name: run root paths whose ids
/// would have been read as a dead pid (the id's clock part below 0x10000000), held by a live process,
/// keep their files while 8 lock-step runs start and stop at random around them; a released one is
/// cleaned up, with its shared memory. (The held decoys have no /dev/shm file: a cmt built before
/// this fix, running elsewhere on the machine, would remove it by its name.)
/// Every lock-step run loses nothing: a finished one equals `cmt sim` byte for byte, an interrupted
/// one is a prefix of it.
#[test]
fn concurrent_starts_and_cleanups_lose_nothing() {
    let _g = serial();
    let sc = "config/table2.toml";
    let sim_dir = tmp("conc-sim");
    let st = cmt(&["sim", sc, "--out"]).arg(&sim_dir).status().unwrap();
    assert!(st.success());
    let want = rows(&sim_dir);
    // decoys: live-looking runs with ids in the padding-bug range, held by this process
    let base = run_base();
    std::fs::create_dir_all(&base).unwrap();
    let mut decoys = Vec::new();
    for i in 0..3u32 {
        // an id whose first digits, parsed the old way, name a pid that does not exist
        let id = format!("{:x}{:07x}", 0x003f_fff0 + i, 0x00ab_cde0 + i);
        let dir = base.join(&id);
        std::fs::create_dir_all(&dir).unwrap();
        let lock = std::fs::File::create(dir.join("live.lock")).unwrap();
        // SAFETY: flock on a descriptor we own.
        assert_eq!(
            unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&lock), libc::LOCK_SH) },
            0
        );
        let data = dir.join("data");
        std::fs::write(&data, b"decoy").unwrap();
        decoys.push((id, dir, data, lock));
    }
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand = move |n: u64| {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 33) % n
    };
    let mut runs = Vec::new();
    for i in 0..8 {
        let dir = tmp(&format!("conc-{i}"));
        let c = start(sc, &dir, &["--lockstep"]);
        // stop about half of them after a random delay (a lone lock-step run of table2 takes 2 s)
        let stop = (rand(2) == 0).then(|| Duration::from_millis(300 + rand(2000)));
        runs.push((dir, c, stop, Instant::now()));
        std::thread::sleep(Duration::from_millis(rand(400)));
    }
    let mut done = Vec::new();
    while let Some((dir, mut c, stop, t0)) = runs.pop() {
        if let Some(s) = stop {
            if t0.elapsed() >= s {
                kill(c.id() as u64, "-TERM");
                let o = finish(c, Duration::from_secs(20), "stopped run");
                done.push((dir, o, true));
                continue;
            }
        }
        if c.try_wait().unwrap().is_some() {
            done.push((dir, finish(c, Duration::from_secs(1), "run"), false));
            continue;
        }
        runs.insert(0, (dir, c, stop, t0));
        std::thread::sleep(Duration::from_millis(20));
    }
    for (id, _, data, _) in &decoys {
        assert!(data.exists(), "decoy {id} of a live holder was removed");
    }
    let interrupted = done
        .iter()
        .filter(|(_, o, _)| o.status.code() == Some(143))
        .count();
    eprintln!(
        "{} runs: {interrupted} interrupted, the others finished",
        done.len()
    );
    assert!(
        interrupted >= 1 && interrupted < done.len(),
        "both kinds of end wanted"
    );
    for (dir, o, stopped) in &done {
        if !dir.join("telemetry.csv").exists() {
            // stopped within moments of its start: it must say so
            assert!(
                o.status.code() == Some(143) && text(o).contains("before the recorder had started"),
                "{}: no telemetry: {:?} {}",
                dir.display(),
                o.status,
                text(o)
            );
            continue;
        }
        let got = rows(dir);
        match o.status.code() {
            Some(0) => assert_eq!(got, want, "{}: differs from cmt sim", dir.display()),
            Some(143) if *stopped => {
                assert!(got.len() < want.len());
                for (a, b) in got.iter().zip(&want) {
                    assert!(
                        a == b || a.ends_with(",1"),
                        "{}: row differs: {a}",
                        dir.display()
                    );
                }
            }
            _ => panic!("{}: {:?} {}", dir.display(), o.status, text(o)),
        }
    }
    // released decoys are stale: the next start removes them
    let (id, dir, _, lock) = decoys.pop().unwrap();
    let shm = PathBuf::from(format!("/dev/shm/cmt_{id}_decoy"));
    std::fs::write(&shm, b"decoy").unwrap();
    drop(lock);
    let o = finish(
        start(sc, &tmp("conc-last"), &["--lockstep"]),
        Duration::from_secs(30),
        "last run",
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert!(!dir.exists() && !shm.exists(), "stale decoy {id} kept");
    for (_, dir, _, _) in &decoys {
        std::fs::remove_dir_all(dir).ok();
    }
}

/// `cmt fault` and `cmt ground` act only on a live run's own processes: a finished run is refused
/// (exit 2, at once), and a pid in processes.json that is not one of the run's services is never
/// signalled (it could be anything after a pid was reused).
#[test]
fn fault_and_ground_act_only_on_a_live_runs_own_processes() {
    let _g = serial();
    let dir = tmp("pid-reuse");
    let o = finish(
        start("tests/data/short_cone.toml", &dir, &["--lockstep"]),
        Duration::from_secs(30),
        "lockstep run",
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let mut bystander = Command::new("sleep").arg("60").spawn().unwrap();
    let forge = |dir: &Path, pid: u32| {
        let mut p = json(&dir.join("processes.json"));
        p["acm"] = Value::from(pid);
        std::fs::write(dir.join("processes.json"), p.to_string()).unwrap();
    };
    // `cmt VERB DIR ARGS…` must be refused as bad input, saying `why`
    let refused = |verb: &str, dir: &Path, args: &[&str], why: &str| {
        let o = cmt(&[verb]).arg(dir).args(args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains(why), "{}", text(&o));
    };
    forge(&dir, bystander.id());
    let t = Instant::now();
    refused("fault", &dir, &["kill", "acm"], "not live");
    refused("ground", &dir, &["remove", "CONE"], "not live");
    assert!(
        t.elapsed() < Duration::from_secs(3),
        "refusals took {:?}",
        t.elapsed()
    );
    assert!(
        bystander.try_wait().unwrap().is_none(),
        "a finished run's fault killed a bystander"
    );
    // a live run whose processes.json names a bystander
    let live = tmp("pid-forged");
    let c = start("tests/data/short_cone.toml", &live, &["--speed", "20"]);
    processes(&live);
    forge(&live, bystander.id());
    refused(
        "fault",
        &live,
        &["kill", "acm"],
        "not a process of this run",
    );
    assert!(
        bystander.try_wait().unwrap().is_none(),
        "a live run's fault killed a bystander"
    );
    bystander.kill().ok();
    bystander.wait().ok();
    let o = finish(c, Duration::from_secs(40), "live run");
    assert!(matches!(o.status.code(), Some(0 | 4)), "{}", text(&o));
}

/// One output directory, one run: a second `cmt run` or `cmt sim` into a directory being written is
/// refused (exit 2) and the first run's files are whole; files an earlier run left that this one
/// would not write (pictures, report) are removed; an `--out` that is a file is bad input.
#[test]
fn one_output_directory_takes_one_run() {
    let _g = serial();
    let dir = tmp("one-dir");
    let first = start("tests/data/short_cone.toml", &dir, &["--speed", "20"]);
    processes(&dir);
    let t = Instant::now();
    let second = finish(
        start("tests/data/short_cone.toml", &dir, &["--speed", "20"]),
        Duration::from_secs(10),
        "second run",
    );
    assert_eq!(second.status.code(), Some(2), "{}", text(&second));
    assert!(
        text(&second).contains(&dir.display().to_string()),
        "{}",
        text(&second)
    );
    let sim = cmt(&["sim", "tests/data/short_cone.toml", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(sim.status.code(), Some(2), "{}", text(&sim));
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "refusals took {:?}",
        t.elapsed()
    );
    let o = finish(first, Duration::from_secs(40), "first run");
    assert!(matches!(o.status.code(), Some(0 | 4)), "{}", text(&o));
    for f in [
        "telemetry.csv",
        "events.jsonl",
        "timing.csv",
        "summary.json",
    ] {
        assert!(
            dir.join(f).exists(),
            "{f} missing after a second run was refused"
        );
    }
    assert_eq!(rows(&dir).len(), 2400);
    // an earlier run's pictures and report do not survive into the next run's directory
    for f in ["report.html", "separation.png", "sky_X.png"] {
        std::fs::write(dir.join(f), b"stale").unwrap();
    }
    std::fs::write(dir.join("notes.txt"), b"mine").unwrap();
    let sim = cmt(&["sim", "tests/data/short_cone.toml", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(sim.status.code(), Some(0), "{}", text(&sim));
    for f in ["report.html", "separation.png", "sky_X.png", "timing.csv"] {
        assert!(!dir.join(f).exists(), "stale {f} kept");
    }
    assert!(
        dir.join("notes.txt").exists(),
        "a file cmt does not write was removed"
    );
    // --out naming a file
    let file = dir.join("notes.txt");
    for args in [
        vec!["sim", "tests/data/short_cone.toml"],
        vec!["run", "tests/data/short_cone.toml", "--lockstep"],
    ] {
        let o = cmt(&args).arg("--out").arg(&file).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(text(&o).contains("not a directory"), "{}", text(&o));
    }
}

/// Is `setpriv` usable to become `nobody` (root only)?
fn can_drop_to_nobody() -> bool {
    Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "true"])
        .status()
        .is_ok_and(|s| s.success())
}

/// Every file and directory under `dirs` (and the given files), as (path, is_dir).
fn tree(dirs: &[PathBuf], files: &[PathBuf]) -> Vec<(PathBuf, bool)> {
    let mut out: Vec<(PathBuf, bool)> = files.iter().map(|f| (f.clone(), false)).collect();
    let mut stack: Vec<PathBuf> = dirs.to_vec();
    while let Some(d) = stack.pop() {
        out.push((d.clone(), true));
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            match e.file_type() {
                Ok(t) if t.is_dir() => stack.push(p),
                _ => out.push((p, false)),
            }
        }
    }
    out
}

/// Another local user can read, write or list none of a run's files: shared memory, the iceoryx2
/// root path, the run directory. Tried as `nobody` (setpriv) while the run is live; the run is
/// unaffected.
#[test]
fn no_file_of_a_run_is_open_to_another_user() {
    let _g = serial();
    if !can_drop_to_nobody() {
        eprintln!("SKIPPED: setpriv cannot switch to nobody here (needs root)");
        return;
    }
    let parent = tmp("perm");
    std::fs::create_dir_all(&parent).unwrap();
    // the parent is open to all, so only the run's own modes protect it
    std::fs::set_permissions(&parent, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let dir = parent.join("run");
    let c = start("tests/data/short_cone.toml", &dir, &["--speed", "20"]);
    processes(&dir);
    std::thread::sleep(Duration::from_millis(1500));
    let id = run_id(&dir);
    let files = tree(&[run_base().join(&id), dir.clone()], &shm_files(&id));
    assert!(files.len() > 40, "{} files", files.len());
    let mut listing = String::new();
    for (p, _) in &files {
        let m = std::fs::symlink_metadata(p).unwrap();
        listing += &format!("{:o} {}\n", m.mode() & 0o7777, p.display());
    }
    eprintln!("{listing}");
    let script = "for f in \"$@\"; do \
        if [ -d \"$f\" ]; then ls \"$f\" >/dev/null 2>&1 && echo \"LISTED $f\"; \
        else (exec 3<\"$f\") 2>/dev/null && echo \"READ $f\"; \
        (exec 3<>\"$f\") 2>/dev/null && echo \"OPENED-RW $f\"; fi; done";
    let o = Command::new("setpriv")
        .args([
            "--reuid=65534",
            "--regid=65534",
            "--clear-groups",
            "sh",
            "-c",
            script,
            "sh",
        ])
        .args(files.iter().map(|(p, _)| p.as_os_str()))
        .output()
        .unwrap();
    let got = String::from_utf8_lossy(&o.stdout).to_string();
    // the run directory itself may be listed only if the user made it so; here cmt made it
    assert!(
        got.trim().is_empty(),
        "another user reached run files:\n{got}"
    );
    let g = Command::new("setpriv")
        .args([
            "--reuid=65534",
            "--regid=65534",
            "--clear-groups",
            bin(),
            "ground",
        ])
        .arg(&dir)
        .args(["remove", "CONE"])
        .output()
        .unwrap();
    assert_eq!(g.status.code(), Some(2), "{}", text(&g));
    let o = finish(c, Duration::from_secs(40), "run");
    assert!(matches!(o.status.code(), Some(0 | 4)), "{}", text(&o));
    assert_eq!(json(&dir.join("summary.json"))["properties_ok"], true);
}

/// A tmpfs of `mb` MiB mounted at `dir` (unmounted on drop); None, with the reason printed, where
/// mounting is refused.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, mb: u32) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).unwrap();
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mb}m"), "tmpfs"])
            .arg(dir)
            .output()
            .ok()?;
        if !o.status.success() {
            eprintln!(
                "SKIPPED: mount -t tmpfs refused ({}): needs root",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return None;
        }
        Some(Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        Command::new("umount").arg(&self.0).status().ok();
    }
}

/// A full disk: the recorder reports the OS error and the file, is not restarted for it, and the
/// run ends promptly with exit 3 and that cause; `cmt sim` names the file too. The 2 MiB tmpfs is
/// filled but for 300 kB, so that it is full a few seconds into the run.
#[test]
fn a_full_disk_ends_the_run_promptly_naming_the_cause() {
    let _g = serial();
    let Some(fs) = Tmpfs::mount(&tmp("full-disk"), 2) else {
        return;
    };
    std::fs::write(fs.0.join("filler"), vec![0u8; (2 << 20) - 300_000]).unwrap();
    let dir = fs.0.join("run");
    let t = Instant::now();
    let o = finish(
        start("config/table2.toml", &dir, &["--speed", "20"]),
        Duration::from_secs(60),
        "run on a full disk",
    );
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(3), "{msg}");
    assert!(msg.contains("No space left on device"), "{msg}");
    assert!(
        msg.contains(&dir.display().to_string()),
        "the file is named: {msg}"
    );
    assert!(!msg.contains("properties ok"), "{msg}");
    assert!(
        t.elapsed() < Duration::from_secs(12),
        "took {:?}",
        t.elapsed()
    );
    std::fs::remove_dir_all(&dir).unwrap();
    let sim = cmt(&["sim", "config/table2.toml", "--out"])
        .arg(fs.0.join("sim"))
        .output()
        .unwrap();
    let msg = text(&sim);
    assert_eq!(sim.status.code(), Some(3), "{msg}");
    assert!(
        msg.contains("No space left on device") && msg.contains("telemetry.csv"),
        "{msg}"
    );
}

/// `--speed` outside its range is bad input, with the range in the message (a tiny speed made NaN
/// telemetry and a "properties ok" exit 0).
#[test]
fn speed_outside_its_range_is_bad_input() {
    for s in ["1e-12", "1e-9", "0", "-1", "nan", "inf", "1e4"] {
        let speed = format!("--speed={s}");
        let o = finish(
            cmt(&["run", "tests/data/short_cone.toml", &speed, "--out"])
                .arg(tmp("speed"))
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
            Duration::from_secs(10),
            s,
        );
        let msg = text(&o);
        assert_eq!(o.status.code(), Some(2), "--speed {s}: {msg}");
        assert!(msg.contains("[0.01, 1000]"), "--speed {s}: {msg}");
    }
}
