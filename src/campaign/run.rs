//! The first form, `cmt campaign BASE.toml --n N --seed S --out DIR …`: check the arguments, generate
//! and simulate the cases in ordered batches on a thread pool, streaming `cases.jsonl`, then simulate
//! the kept cases again into their run directories and draw them. Also the steps a merge shares:
//! cleaning the output directory, re-simulating and drawing kept cases.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde_json::{json, Value};

use super::gen::{self, Base};
use super::records::{
    read_records_for, read_summary, run_rel, scenario_rel, CaseRecord, SimResult,
};
use super::summary::{document, finish, Meta, Selection, Tally};
use super::{bad, io_err, CampaignArgs, CampaignError, Finished};
use crate::scenario::Scenario;

/// Cases per thread per ordered batch.
const BATCH_PER_THREAD: usize = 64;

/// The first form's numbers, checked.
struct Plan {
    n: u64,
    seed: u64,
    shard: Option<(u64, u64)>,
    jobs: usize,
}

impl Plan {
    fn of(a: &CampaignArgs) -> Result<Plan, CampaignError> {
        if a.args.len() != 1 {
            return bad(format!(
                "cmt campaign: expected one BASE.toml, got {} arguments ({}); to merge shards write \
                 `cmt campaign merge --out DIR SHARD_DIR…`",
                a.args.len(),
                a.args
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            ));
        }
        let n = match a.n {
            None => return bad("cmt campaign: missing --n N (the number of cases)"),
            Some(0) => return bad("--n 0: a campaign needs at least one case"),
            Some(n) => n,
        };
        let Some(seed) = a.seed else {
            return bad("cmt campaign: missing --seed S (the campaign seed; the same seed gives the same cases)");
        };
        let shard = match &a.shard {
            Some(s) => Some(parse_shard(s).map_err(CampaignError::BadInput)?),
            None => None,
        };
        let jobs = match a.jobs {
            Some(0) => return bad("--jobs 0: at least one thread is needed"),
            Some(j) => j,
            None => std::thread::available_parallelism().map_or(1, |n| n.get()),
        };
        Ok(Plan {
            n,
            seed,
            shard,
            jobs,
        })
    }

    /// The cases this run simulates, `(k, m, count)`: the indices `k + p·m` for `p` in `0..count`.
    fn cases(&self) -> (u64, u64, u64) {
        let (k, m) = self.shard.unwrap_or((0, 1));
        let count = if self.n > k {
            (self.n - k).div_ceil(m)
        } else {
            0
        };
        (k, m, count)
    }
}

/// `cmt campaign BASE.toml …`.
pub(super) fn run(a: &CampaignArgs) -> Result<Finished, CampaignError> {
    let plan = Plan::of(a)?;
    let base_path = &a.args[0];
    let base = load_base(base_path)?;
    execute(a, &base, base_path, &plan)
}

/// Read the base scenario and check that it can be dispersed.
fn load_base(base_path: &Path) -> Result<Base, CampaignError> {
    let text = fs::read_to_string(base_path).map_err(|e| {
        CampaignError::BadInput(format!("{}: file: cannot read: {e}", base_path.display()))
    })?;
    let scenario = Scenario::from_str(&text, &base_path.display().to_string())
        .map_err(|e| CampaignError::BadInput(format!("error: base scenario: {e}")))?;
    Base::new(text, scenario)
        .map_err(|e| CampaignError::BadInput(format!("{}: {e}", base_path.display())))
}

/// When the run started, and the load then (for `run_info`).
struct Start {
    instant: Instant,
    unix_s: u64,
    load: Option<f64>,
}

fn execute(
    a: &CampaignArgs,
    base: &Base,
    base_path: &Path,
    plan: &Plan,
) -> Result<Finished, CampaignError> {
    let start = Start {
        instant: Instant::now(),
        unix_s: now_unix_s(),
        load: load_average(),
    };
    let out = &a.out;
    fs::create_dir_all(out.join("scenarios")).map_err(|e| io_err("cannot create", out, e))?;
    clean_out(out)?;
    let scratch = scratch_dir(a)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.jobs)
        .build()
        .map_err(|e| CampaignError::Internal(format!("thread pool: {e}")))?;
    let meta = Meta {
        base_name: base.scenario.name.clone(),
        base_hash: base.hash,
        dispersion: gen::DISPERSION.into(),
        seed: plan.seed,
        n: plan.n,
        shard: plan.shard,
        keep: a.keep,
    };
    let cx = RunCx {
        base,
        seed: plan.seed,
        out,
        scratch: &scratch,
    };
    let tally = run_cases(&cx, &pool, plan, base_path)?;
    let run_wall = start.instant.elapsed().as_secs_f64();
    // kept run directories: simulate again from the saved files and compare with the records
    let kept = Selection::new(&tally.digests, a.keep).kept();
    let kept_records = read_records_for(&out.join("cases.jsonl"), &kept)?;
    let t1 = Instant::now();
    let mismatches = pool.install(|| resimulate(out, &kept, &kept_records))?;
    let resim_wall = t1.elapsed().as_secs_f64();
    let _ = fs::remove_dir_all(&scratch);
    let pictures = pool.install(|| draw_pictures(out, &kept));
    let mut doc = document(&meta, &tally, &kept, &mismatches, pictures);
    doc["run_info"] = run_info(&start, run_wall, resim_wall, plan, base_path, out);
    finish(out, &doc, &tally.digests, mismatches.len() as u64)
}

/// The root of the per-thread run directories: `DIR/.scratch`, or one of this process's own under
/// `--scratch`.
fn scratch_dir(a: &CampaignArgs) -> Result<PathBuf, CampaignError> {
    let scratch = match &a.scratch {
        Some(s) => s.join(format!("cmt-campaign-{}", std::process::id())),
        None => a.out.join(".scratch"),
    };
    fs::create_dir_all(&scratch).map_err(|e| io_err("cannot create", &scratch, e))?;
    Ok(scratch)
}

/// Run the cases in ordered batches, streaming `cases.jsonl`; the tally of the lines written.
fn run_cases(
    cx: &RunCx,
    pool: &rayon::ThreadPool,
    plan: &Plan,
    base_path: &Path,
) -> Result<Tally, CampaignError> {
    let (k, m, count) = plan.cases();
    let cases_path = cx.out.join("cases.jsonl");
    let mut lines = BufWriter::new(
        fs::File::create(&cases_path).map_err(|e| io_err("cannot create", &cases_path, e))?,
    );
    let (pb, lp) = start_progress(plan, base_path);
    let mut tally = Tally::with_capacity(count as usize);
    let batch = (BATCH_PER_THREAD * plan.jobs) as u64;
    let mut pos = 0u64;
    while pos < count {
        let hi = (pos + batch).min(count);
        let recs: Vec<CaseRecord> = pool.install(|| {
            (pos..hi)
                .into_par_iter()
                .map(|p| {
                    let r = run_case(cx, k + p * m);
                    pb.inc(1);
                    lp.inc();
                    r
                })
                .collect()
        });
        for r in &recs {
            write_record(&mut lines, &cases_path, r, &mut tally)?;
        }
        pos = hi;
    }
    pb.finish_and_clear();
    lines
        .flush()
        .map_err(|e| io_err("cannot write", &cases_path, e))?;
    Ok(tally)
}

/// Append a record to `cases.jsonl`, and tally it from the line as written, exactly as a merge reads
/// it back.
fn write_record(
    lines: &mut impl Write,
    path: &Path,
    r: &CaseRecord,
    tally: &mut Tally,
) -> Result<(), CampaignError> {
    let line = serde_json::to_string(r).map_err(|e| CampaignError::Internal(e.to_string()))?;
    writeln!(lines, "{line}").map_err(|e| io_err("cannot write", path, e))?;
    let back: CaseRecord =
        serde_json::from_str(&line).map_err(|e| CampaignError::Internal(e.to_string()))?;
    tally.add(&back);
    Ok(())
}

/// The progress bar and its log-line twin; when the bar is hidden, a first line saying what runs.
fn start_progress(plan: &Plan, base_path: &Path) -> (indicatif::ProgressBar, LogProgress) {
    let (_, _, count) = plan.cases();
    let pb = progress(count);
    let lp = LogProgress {
        total: count,
        done: AtomicU64::new(0),
        start: Instant::now(),
        hidden: pb.is_hidden(),
    };
    if lp.hidden {
        let (seed, jobs) = (plan.seed, plan.jobs);
        eprintln!(
            "campaign: {count} cases of {} (seed {seed}{}) on {jobs} threads",
            base_path.display(),
            plan.shard
                .map(|(k, m)| format!(", shard {k}/{m}"))
                .unwrap_or_default()
        );
    }
    (pb, lp)
}

/// campaign.json's `run_info`: the figures that differ from run to run.
fn run_info(
    start: &Start,
    run_wall: f64,
    resim_wall: f64,
    plan: &Plan,
    base_path: &Path,
    out: &Path,
) -> Value {
    let (_, _, count) = plan.cases();
    json!({
        "started_unix_s": start.unix_s,
        "wall_s": start.instant.elapsed().as_secs_f64(),
        "cases_wall_s": run_wall,
        "resimulate_wall_s": resim_wall,
        "cases_per_s": count as f64 / run_wall.max(1e-9),
        "jobs": plan.jobs,
        "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "load_average_1min": {"start": start.load, "end": load_average()},
        "peak_rss_kib": peak_rss_kib(),
        "base_path": base_path.display().to_string(),
        "out": out.display().to_string(),
        "cmt_version": env!("CARGO_PKG_VERSION"),
    })
}

/// Parse `K/M` (0 ≤ K < M).
pub fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let (k, m) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard {s}: expected K/M, e.g. 0/4"))?;
    let k: u64 = k
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s}: K must be a whole number"))?;
    let m: u64 = m
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s}: M must be a whole number"))?;
    if m == 0 {
        return Err(format!("--shard {s}: M must be at least 1"));
    }
    if k >= m {
        return Err(format!(
            "--shard {s}: K must be less than M (shards are numbered 0 to M-1; case i belongs to \
             shard i mod M)"
        ));
    }
    Ok((k, m))
}

/// Peak resident set size of this process, KiB.
pub fn peak_rss_kib() -> Option<u64> {
    // SAFETY: getrusage only writes the struct we pass.
    unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        if libc::getrusage(libc::RUSAGE_SELF, &mut u) == 0 {
            Some(u.ru_maxrss as u64)
        } else {
            None
        }
    }
}

/// Remove what an earlier campaign left in `out` (only the campaign's own file names).
pub(super) fn clean_out(out: &Path) -> Result<(), CampaignError> {
    for f in ["campaign.json", "CAMPAIGN.md", "cases.jsonl"] {
        let p = out.join(f);
        if p.exists() {
            fs::remove_file(&p).map_err(|e| io_err("cannot remove", &p, e))?;
        }
    }
    for (sub, dirs) in [("scenarios", false), ("cases", true)] {
        let d = out.join(sub);
        let Ok(rd) = fs::read_dir(&d) else { continue };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if !name.starts_with("case-") {
                continue;
            }
            let p = e.path();
            let r = if dirs && p.is_dir() {
                fs::remove_dir_all(&p)
            } else if !dirs && name.ends_with(".toml") {
                fs::remove_file(&p)
            } else {
                Ok(())
            };
            r.map_err(|e| io_err("cannot remove", &p, e))?;
        }
    }
    Ok(())
}

fn progress(len: u64) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::with_draw_target(
        Some(len),
        indicatif::ProgressDrawTarget::stderr(),
    );
    if let Ok(st) = indicatif::ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} cases, {per_sec}, ETA {eta}",
    ) {
        pb.set_style(st);
    }
    pb
}

/// Progress for logs: when the bar is hidden (stderr not a terminal), a line every 10 %.
struct LogProgress {
    total: u64,
    done: AtomicU64,
    start: Instant,
    hidden: bool,
}

impl LogProgress {
    fn inc(&self) {
        let d = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if !self.hidden || self.total < 10 {
            return;
        }
        let step = self.total.div_ceil(10);
        if d.is_multiple_of(step) || d == self.total {
            let el = self.start.elapsed().as_secs_f64();
            let rate = d as f64 / el.max(1e-9);
            let eta = (self.total - d) as f64 / rate.max(1e-9);
            eprintln!(
                "campaign: {d}/{} cases, {rate:.1} cases/s, elapsed {el:.0} s, ETA {eta:.0} s",
                self.total
            );
        }
    }
}

struct RunCx<'a> {
    base: &'a Base,
    seed: u64,
    out: &'a Path,
    scratch: &'a Path,
}

fn run_case(cx: &RunCx, index: u64) -> CaseRecord {
    let rel = scenario_rel(index);
    let case = match gen::generate(cx.base, cx.seed, index, &rel) {
        Ok(c) => c,
        Err(e) => return CaseRecord::failed_generation(index, cx.seed, rel, e),
    };
    let mut rec = CaseRecord::from_case(&case, rel.clone());
    let path = cx.out.join(&rel);
    if let Err(e) = fs::write(&path, &case.text) {
        rec.error = Some(format!("cannot write {}: {e}", path.display()));
        return rec;
    }
    let w = rayon::current_thread_index().unwrap_or(0);
    let dir = cx.scratch.join(format!("w{w}"));
    match crate::sim::simulate(&case.scenario, &dir) {
        Ok(_) => match read_summary(&dir, &case.scenario) {
            Ok(r) => rec.set_result(r),
            Err(e) => rec.error = Some(format!("simulation: {e}")),
        },
        Err(e) => rec.error = Some(format!("simulation: {e}")),
    }
    rec
}

/// Simulate the kept cases again from their saved files into `DIR/cases/`, and compare with their
/// records. Returns the indices that differ.
pub(super) fn resimulate(
    out: &Path,
    kept: &[u64],
    records: &[(u64, Option<SimResult>)],
) -> Result<Vec<u64>, CampaignError> {
    let res: Vec<Result<Option<u64>, CampaignError>> = kept
        .par_iter()
        .map(|&i| {
            let p = out.join(scenario_rel(i));
            let sc = Scenario::load(&p).map_err(|e| CampaignError::Internal(e.to_string()))?;
            let dir = out.join(run_rel(i));
            crate::sim::simulate(&sc, &dir)
                .map_err(|e| CampaignError::Internal(format!("{}: {e}", p.display())))?;
            let r = read_summary(&dir, &sc).map_err(CampaignError::Internal)?;
            let want = records
                .iter()
                .find(|(j, _)| *j == i)
                .and_then(|(_, r)| r.as_ref());
            Ok((want != Some(&r)).then_some(i))
        })
        .collect();
    let mut bad = Vec::new();
    for r in res {
        if let Some(i) = r? {
            bad.push(i);
        }
    }
    Ok(bad)
}

/// Draw the pictures of `cmt plot` into every kept run directory (`DIR/cases/case-IIIIII/`), so the
/// report's worst and failing cases can be looked at. A run directory that cannot be drawn is named in
/// the result (case index, message); the campaign goes on.
fn draw_kept(out: &Path, kept: &[u64]) -> Vec<(u64, String)> {
    let res: Vec<Option<(u64, String)>> = kept
        .par_iter()
        .map(|&i| {
            crate::plot::plot_dir(&out.join(run_rel(i)))
                .err()
                .map(|e| (i, e.to_string()))
        })
        .collect();
    res.into_iter().flatten().collect()
}

/// `campaign.json`'s record of the pictures drawn by [`draw_kept`].
fn pictures_doc(kept: &[u64], failed: &[(u64, String)]) -> Value {
    json!({
        "drawn": kept.len() - failed.len(),
        "files": crate::plot::STANDARD_PICTURES,
        "failed": failed.iter().map(|(i, m)| json!({"index": i, "error": m})).collect::<Vec<_>>(),
    })
}

/// Draw every kept run directory ([`draw_kept`]); campaign.json's `pictures`.
pub(super) fn draw_pictures(out: &Path, kept: &[u64]) -> Value {
    pictures_doc(kept, &draw_kept(out, kept))
}

/// The 1-minute load average (Linux), to read throughput figures against.
fn load_average() -> Option<f64> {
    fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn now_unix_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_syntax() {
        assert_eq!(parse_shard("0/1"), Ok((0, 1)));
        assert_eq!(parse_shard("3/4"), Ok((3, 4)));
        assert!(parse_shard("3/2")
            .unwrap_err()
            .contains("K must be less than M"));
        assert!(parse_shard("1/0").unwrap_err().contains("at least 1"));
        assert!(parse_shard("x/2").is_err());
        assert!(parse_shard("2").is_err());
    }
}
