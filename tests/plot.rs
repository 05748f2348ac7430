//! `cmt plot` and `cmt report` end to end: every picture of a small `cmt sim` run (and the timing
//! histograms of a small `cmt run`) is a real PNG of the size stated; the report is one self-contained
//! HTML file that a headless Chromium loads with every embedded image decoded.
//!
//! The browser test needs `chromium` (Debian package `chromium`); without it the test prints
//! `SKIP: …` and passes, unless `CMT_REQUIRE_CHROMIUM=1` is set (CI installs chromium and sets it).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_cmt")
}

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("plot-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn sim(scenario: &str, out: &Path) {
    let o = Command::new(bin())
        .args(["sim", scenario, "--out"])
        .arg(out)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "cmt sim {scenario}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Run `cmt plot DIR`; the pictures it reports as `PATH (WxH)`.
fn plot(dir: &Path) -> Vec<(PathBuf, u32, u32)> {
    let o = Command::new(bin()).arg("plot").arg(dir).output().unwrap();
    assert!(
        o.status.success(),
        "cmt plot: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let (p, size) = l.rsplit_once(" (").expect("PATH (WxH)");
            let (w, h) = size.trim_end_matches(')').split_once('x').unwrap();
            (PathBuf::from(p), w.parse().unwrap(), h.parse().unwrap())
        })
        .collect()
}

/// Width and height from the PNG signature and IHDR chunk; panics if the file is not a PNG.
fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(b.len() > 33, "{}: too short for a PNG", path.display());
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{}: no PNG signature",
        path.display()
    );
    assert_eq!(
        u32::from_be_bytes([b[8], b[9], b[10], b[11]]),
        13,
        "IHDR length"
    );
    assert_eq!(
        &b[12..16],
        b"IHDR",
        "{}: first chunk not IHDR",
        path.display()
    );
    assert!(
        b.windows(4).any(|w| w == b"IDAT") && b.ends_with(&[0xae, 0x42, 0x60, 0x82]),
        "{}: no image data or no IEND",
        path.display()
    );
    (
        u32::from_be_bytes([b[16], b[17], b[18], b[19]]),
        u32::from_be_bytes([b[20], b[21], b[22], b[23]]),
    )
}

fn names(pics: &[(PathBuf, u32, u32)]) -> Vec<String> {
    pics.iter()
        .map(|p| p.0.file_name().unwrap().to_string_lossy().into_owned())
        .collect()
}

fn check_pictures(pics: &[(PathBuf, u32, u32)]) {
    for (p, w, h) in pics {
        assert_eq!(png_size(p), (*w, *h), "{}: IHDR size", p.display());
        assert!(*w >= 800 && *h >= 600, "{}: {w}x{h} too small", p.display());
        // a picture with axes, text and data compresses to far more than a blank canvas
        let len = std::fs::metadata(p).unwrap().len();
        assert!(len > 20_000, "{}: only {len} bytes", p.display());
    }
}

#[test]
fn every_picture_of_a_sim_run_is_a_png_of_the_stated_size() {
    let dir = tmp("sim");
    sim("tests/data/short_cone.toml", &dir);
    let pics = plot(&dir);
    let n = names(&pics);
    for want in [
        "sky_X.png",
        "scframe_CONE.png",
        "scframe_extra.png",
        "separation.png",
        "margins.png",
        "dynamics.png",
    ] {
        assert!(n.contains(&want.to_string()), "{want} missing from {n:?}");
    }
    assert!(
        !n.contains(&"timing.png".to_string()),
        "timing.png without timing.csv"
    );
    check_pictures(&pics);
    // the library reports the same files and sizes
    let lib = cmt::plot::plot_dir(&dir).unwrap();
    assert_eq!(lib.len(), pics.len());
    for p in &lib {
        assert_eq!(
            png_size(&dir.join(&p.file)),
            (p.width, p.height),
            "{}",
            p.file
        );
        assert!(
            p.title.contains("short_cone"),
            "title names the scenario: {}",
            p.title
        );
    }
}

#[test]
fn pictures_without_a_scenario_copy_skip_only_the_geometry() {
    let dir = tmp("noscenario");
    sim("tests/data/short_cone.toml", &dir);
    std::fs::remove_file(dir.join("scenario.toml")).unwrap();
    let pics = plot(&dir);
    let n = names(&pics);
    assert_eq!(n, ["separation.png", "margins.png", "dynamics.png"]);
    check_pictures(&pics);
}

#[test]
fn plot_and_report_reject_a_directory_without_telemetry() {
    let dir = tmp("empty");
    std::fs::create_dir_all(&dir).unwrap();
    for cmd in ["plot", "report"] {
        let o = Command::new(bin()).arg(cmd).arg(&dir).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "cmt {cmd} on an empty dir");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("telemetry.csv"),
            "message names the file: {err}"
        );
    }
}

#[test]
fn timing_histograms_of_a_testbed_run() {
    let dir = tmp("run");
    let o = Command::new(bin())
        .args([
            "run",
            "tests/data/realtime_short.toml",
            "--speed",
            "20",
            "--out",
        ])
        .arg(&dir)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        dir.join("timing.csv").exists(),
        "cmt run wrote no timing.csv (exit {:?}): {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    let pics = plot(&dir);
    let n = names(&pics);
    assert!(n.contains(&"timing.png".to_string()), "{n:?}");
    assert!(n.contains(&"sky_X.png".to_string()), "{n:?}");
    check_pictures(&pics);
}

/// A headless browser on PATH (or `$CHROMIUM`).
fn find_chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    for d in std::env::split_paths(&path) {
        for name in ["chromium", "chromium-browser"] {
            let p = d.join(name);
            if p.is_file() {
                return Some(p);
            }
        }
    }
    None
}

/// `cmt report` of a sim run into `tmp(tag)`, checked without a browser: every picture embedded,
/// nothing fetched, the sections there. Returns the report's path and its number of images.
fn self_contained_report(tag: &str) -> (PathBuf, usize) {
    let dir = tmp(tag);
    sim("tests/data/short_cone.toml", &dir);
    // no `cmt plot` first: the report draws the missing pictures itself
    let o = Command::new(bin())
        .arg("report")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "cmt report: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let report = dir.join("report.html");
    let html = std::fs::read_to_string(&report).unwrap();
    let pngs: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    assert!(pngs.len() >= 6, "pictures drawn: {pngs:?}");
    let imgs = html.matches("<img ").count();
    assert_eq!(imgs, pngs.len(), "one <img> per picture");
    assert_eq!(
        html.matches("src=\"data:image/png;base64,").count(),
        imgs,
        "every image embedded"
    );
    // nothing fetched from anywhere
    for bad in [
        "http://",
        "https://",
        "<link",
        "@import",
        "url(",
        "src=\"/",
        "src=\"file:",
    ] {
        assert!(!html.contains(bad), "report references {bad:?}");
    }
    assert!(html.contains("<title>CMT run report: short_cone</title>"));
    for id in [
        "id=\"verdict\"",
        "id=\"summary\"",
        "id=\"constraints\"",
        "id=\"events-table\"",
    ] {
        assert!(html.contains(id), "{id} missing");
    }
    assert!(html.contains("data-properties-ok=\"true\""));
    (report, imgs)
}

#[test]
fn report_is_self_contained() {
    self_contained_report("report");
}

#[test]
#[ignore = "long: starts a headless browser"]
fn report_loads_in_a_headless_browser() {
    let (report, imgs) = self_contained_report("report-browser");
    let Some(chromium) = find_chromium() else {
        if std::env::var("CMT_REQUIRE_CHROMIUM").is_ok_and(|v| v == "1") {
            panic!("CMT_REQUIRE_CHROMIUM=1 but no chromium on PATH");
        }
        eprintln!(
            "SKIP: report_loads_in_a_headless_browser: chromium not installed (apt-get install \
             chromium); the static checks passed"
        );
        return;
    };
    let profile = tmp("chromium-profile");
    std::fs::create_dir_all(&profile).unwrap();
    let url = format!("file://{}", report.canonicalize().unwrap().display());
    let child = Command::new(&chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--dump-dom")
        .arg(&url)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", chromium.display()));
    // read the (large) DOM while waiting, with a time limit
    let pid = child.id() as libc::pid_t;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    let out = match rx.recv_timeout(Duration::from_secs(120)) {
        Ok(o) => o.unwrap(),
        Err(_) => {
            // SAFETY: kill(2) on the pid of the child this test started
            unsafe { libc::kill(pid, libc::SIGKILL) };
            panic!("chromium did not finish within 120 s");
        }
    };
    let dom = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && dom.contains("</html>"),
        "chromium exit {:?}, no DOM; stderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(dom.contains("<title>CMT run report: short_cone</title>"));
    for id in [
        "id=\"summary\"",
        "id=\"constraints\"",
        "id=\"events-table\"",
    ] {
        assert!(dom.contains(id), "{id} missing from the loaded DOM");
    }
    // the page's own check ran: every image decoded, no script or resource error
    let want = format!("images decoded: {imgs}/{imgs}");
    assert!(
        dom.contains("data-selfcheck=\"ok\"") && dom.contains(&want),
        "self-check failed: {}",
        dom.lines()
            .find(|l| l.contains("selfcheck"))
            .unwrap_or("(no self-check element)")
    );
}
