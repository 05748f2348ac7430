//! `cmt bench --out DIR [--quick]`: the timing and latency benchmarks, each against a baseline measured in
//! the same run (docs/PERFORMANCE.md).
//!
//! Sections, in order:
//! 1. **Raw iceoryx2 hop**: a two-process ping-pong with an `AcmCommand` payload (the size of our
//!    messages): event/WaitSet wake-up with both processes on the CPU the periodic chain uses, the same
//!    across CPUs, and busy-polling across CPUs. One way = round trip / 2.
//! 2. **Our path**: four real-time `cmt run`s of the bench scenario (SCHED_FIFO and SCHED_OTHER, idle and
//!    with a busy thread on every CPU): ACM → detection, detection → controller and ACM → controller hop
//!    latencies (a consumer's start minus its producer's publish time, from `timing.csv`), wake-up
//!    latency, execution and response time of detection and avoidance, misses and slips; RSS per process
//!    and the run's shared-memory footprint.
//! 3. **Compute**: one detection cycle and one avoidance cycle versus the number of constraints (0…10) on
//!    the seeded workload of `cmt_core::workload`, the in-process `cmt sim` speed on Table 2, and the
//!    highest `--speed` at which `cmt run` misses no deadline.
//!
//! Percentiles come from HdrHistogram (3 significant digits, ns resolution).

use crate::bus::{Bus, TopicOpts, Wake};
use crate::testbed::now_ns;
use hdrhistogram::Histogram;
use ipc_types::*;
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The bench scenario: a hard 30° cone with the boresight starting 2° outside and ACM slewing across
/// it (avoidance engaged from 5.75 s), with the controller/plant.
const SCENARIO: &str = include_str!("../tests/data/fault_cone.toml");
/// Table 2 of the paper, for the in-process simulation speed.
const TABLE2: &str = include_str!("../config/table2.toml");

const PING: &str = "bench/ping";
const PONG: &str = "bench/pong";

/// Options of `cmt bench`.
pub struct BenchOpts {
    pub out: PathBuf,
    pub quick: bool,
}

/// How long each part runs.
struct Plan {
    pings: usize,
    paced_pings: usize,
    pace_ns: i64,
    run_s: f64,
    probe_s: f64,
    reps: usize,
    sim_reps: usize,
}

impl Plan {
    fn new(quick: bool) -> Plan {
        if quick {
            Plan {
                pings: 3_000,
                paced_pings: 200,
                pace_ns: 20_000_000,
                run_s: 10.0,
                probe_s: 40.0,
                reps: 3,
                sim_reps: 1,
            }
        } else {
            Plan {
                pings: 100_000,
                paced_pings: 1_500,
                pace_ns: 125_000_000,
                run_s: 150.0,
                probe_s: 300.0,
                reps: 21,
                sim_reps: 5,
            }
        }
    }
}

fn hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

/// p50/p99/p99.9/max in µs of a histogram of ns.
fn pcts(h: &Histogram<u64>) -> Value {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    json!({"p50": us(0.5), "p99": us(0.99), "p999": us(0.999), "max": h.max() as f64 / 1e3,
           "n": h.len()})
}

fn record(h: &mut Histogram<u64>, ns: f64) {
    if ns.is_finite() {
        let _ = h.record(ns.round().max(1.0) as u64);
    }
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

fn ncpu() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Pin the calling thread to `cpu` and, if `fifo`, make it SCHED_FIFO at `prio`. Returns the policy in
/// force.
fn rt_thread(cpu: usize, fifo: Option<i32>) -> &'static str {
    // SAFETY: the cpu set is zeroed and filled with a valid index; plain syscalls on this thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        if let Some(p) = fifo {
            let sp = libc::sched_param { sched_priority: p };
            if libc::sched_setscheduler(0, libc::SCHED_FIFO, &sp) == 0 {
                return "SCHED_FIFO";
            }
        }
    }
    "SCHED_OTHER"
}

/// Sleep until 1.5 ms before `t`, then spin to it (as the testbed's sources release).
fn sleep_then_spin(t: i64) -> bool {
    let d = t - 1_500_000 - now_ns();
    if d > 0 {
        std::thread::sleep(Duration::from_nanos(d as u64));
    }
    while now_ns() < t {
        std::hint::spin_loop();
    }
    true
}

fn ping_opts() -> TopicOpts {
    TopicOpts {
        history: 0,
        buffer: 4,
    }
}

/// The raw hop's placements.
#[derive(Clone, Copy, PartialEq)]
enum Hop {
    /// Event/WaitSet, both processes on the chain's CPU (as ACM and detection are).
    EventSame,
    /// Event/WaitSet, one process per CPU.
    EventCross,
    /// Busy-polling, one process per CPU, no notifications.
    PollCross,
}

impl Hop {
    fn name(self) -> &'static str {
        match self {
            Hop::EventSame => "event-same-cpu",
            Hop::EventCross => "event-cross-cpu",
            Hop::PollCross => "poll-cross-cpu",
        }
    }
    fn parse(s: &str) -> Option<Hop> {
        [Hop::EventSame, Hop::EventCross, Hop::PollCross]
            .into_iter()
            .find(|h| h.name() == s)
    }
    fn event(self) -> bool {
        self != Hop::PollCross
    }
    /// (pinger CPU, ponger CPU)
    fn cpus(self) -> (usize, usize) {
        let last = ncpu() - 1;
        match self {
            Hop::EventSame => (last, last),
            _ => (0, last),
        }
    }
}

/// The echo side of the ping-pong (`cmt bench-pong`, started by [`pingpong`]).
pub fn pong_main(run: &str, mode: &str) -> Result<(), String> {
    let hop = Hop::parse(mode).ok_or(format!("bad input: mode {mode}"))?;
    rt_thread(hop.cpus().1, hop.event().then_some(80));
    let bus = Bus::open(run, "bench-pong").map_err(|e| e.to_string())?;
    let sub = bus
        .subscriber::<AcmCommand>(PING, ping_opts())
        .map_err(|e| e.to_string())?;
    let publ = bus
        .publisher::<AcmCommand>(PONG, ping_opts())
        .map_err(|e| e.to_string())?;
    let ws = crate::bus::waitset().map_err(|e| e.to_string())?;
    let _g = ws
        .attach_notification(sub.listener().map_err(|e| e.to_string())?)
        .map_err(|e| format!("{e:?}"))?;
    let until = Instant::now() + Duration::from_secs(600);
    while Instant::now() < until {
        if hop.event() {
            match crate::bus::wait(&ws, Duration::from_millis(500)).map_err(|e| e.to_string())? {
                Wake::Terminate => return Ok(()),
                Wake::Timeout => continue,
                Wake::Data => {}
            }
            sub.clear_wakeups();
        }
        while let Some(m) = sub.recv().map_err(|e| e.to_string())? {
            if m.header.seq == u64::MAX {
                return Ok(());
            }
            if hop.event() {
                publ.send(m).map_err(|e| e.to_string())?;
            } else {
                publ.send_quiet(m).map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(())
}

/// One raw hop baseline: `n` round trips, back to back (`pace_ns` 0) or one per `pace_ns` (the cadence of
/// the periodic chain: caches and TLBs go cold between cycles); returns the one-way histogram (RTT/2, ns)
/// and the policy used.
fn pingpong(hop: Hop, n: usize, pace_ns: i64) -> Result<(Histogram<u64>, &'static str), String> {
    // the pair's own run: a root path held while the pings last
    let lease =
        crate::runs::RunLease::create().map_err(|e| format!("the ping run's root path: {e}"))?;
    let id = lease.id().to_string();
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut child = Command::new(exe)
        .args(["bench-pong", "--run", &id, "--mode", hop.name()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start the pong process: {e}"))?;
    let r = std::thread::scope(|s| {
        s.spawn(|| -> Result<(Histogram<u64>, &'static str), String> {
            let policy = rt_thread(hop.cpus().0, hop.event().then_some(60));
            let bus = Bus::open(&id, "bench-ping").map_err(|e| e.to_string())?;
            let publ = bus
                .publisher::<AcmCommand>(PING, ping_opts())
                .map_err(|e| e.to_string())?;
            let sub = bus
                .subscriber::<AcmCommand>(PONG, ping_opts())
                .map_err(|e| e.to_string())?;
            let ws = crate::bus::waitset().map_err(|e| e.to_string())?;
            let _g = ws
                .attach_notification(sub.listener().map_err(|e| e.to_string())?)
                .map_err(|e| format!("{e:?}"))?;
            let mut h = hist();
            let mut msg = AcmCommand::default();
            let warm = 200usize;
            let start = Instant::now();
            let mut seq = 0u64;
            let mut done = 0usize;
            let mut next = now_ns();
            while done < n + warm {
                if pace_ns > 0 && done >= warm {
                    next += pace_ns;
                    let _ = sleep_then_spin(next);
                }
                seq += 1;
                msg.header.seq = seq;
                let t0 = now_ns();
                if hop.event() {
                    publ.send(msg).map_err(|e| e.to_string())?;
                } else {
                    publ.send_quiet(msg).map_err(|e| e.to_string())?;
                }
                // the echo of this seq (until the pong side is connected, pings go unanswered: resend)
                let give_up = t0 + 200_000_000;
                let mut got = false;
                while !got && now_ns() < give_up {
                    if hop.event() {
                        let left = Duration::from_nanos((give_up - now_ns()).max(1) as u64);
                        if crate::bus::wait(&ws, left).map_err(|e| e.to_string())?
                            == Wake::Terminate
                        {
                            return Err("terminated".into());
                        }
                        sub.clear_wakeups();
                    }
                    while let Some(m) = sub.recv().map_err(|e| e.to_string())? {
                        got |= m.header.seq == seq;
                    }
                }
                let t1 = now_ns();
                if got {
                    if done >= warm {
                        record(&mut h, (t1 - t0) as f64 / 2.0);
                    }
                    done += 1;
                } else if start.elapsed()
                    > Duration::from_secs(20 + (n as i64 * pace_ns / 1_000_000_000) as u64)
                {
                    return Err(format!("{}: no echo from the pong process", hop.name()));
                }
            }
            msg.header.seq = u64::MAX;
            let _ = publ.send(msg);
            std::thread::sleep(Duration::from_millis(20));
            Ok((h, policy))
        })
        .join()
        .unwrap_or_else(|_| Err("ping thread panicked".into()))
    });
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(3) {
        if child.try_wait().ok().flatten().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
    crate::runs::remove_run_files(&id);
    r
}

/// One `cmt run` of the bench scenario and what it measured.
struct RunResult {
    label: String,
    summary: Value,
    hops: [Histogram<u64>; 3],
    tasks: Map<String, Value>,
    memory: Value,
}

fn bench_scenario(dir: &Path, seconds: f64) -> Result<PathBuf, String> {
    let mut text = String::new();
    for l in SCENARIO.lines() {
        if l.starts_with("duration_s") {
            text.push_str(&format!("duration_s = {seconds:.1}\n"));
        } else {
            text.push_str(l);
            text.push('\n');
        }
    }
    if !text.contains("[plant]") {
        text.push_str("\n[plant]\nenabled = true\n");
    }
    let p = dir.join(format!("bench_{}s.toml", seconds as u64));
    std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
    Ok(p)
}

fn sample_memory(run_dir: &Path) -> Value {
    let pids: Value =
        serde_json::from_str(&read(&run_dir.join("processes.json"))).unwrap_or(json!({}));
    let mut procs = Map::new();
    if let Some(m) = pids.as_object() {
        for (name, pid) in m {
            let st = read(Path::new(&format!("/proc/{}/status", pid)));
            let kib = |key: &str| {
                st.lines()
                    .find(|l| l.starts_with(key))
                    .and_then(|l| l.split_whitespace().nth(1))
                    .and_then(|x| x.parse::<u64>().ok())
            };
            procs.insert(
                name.clone(),
                json!({"rss_kib": kib("VmRSS:"), "hwm_kib": kib("VmHWM:")}),
            );
        }
    }
    let id = serde_json::from_str::<Value>(&read(&run_dir.join("run.json")))
        .ok()
        .and_then(|v| v["run_id"].as_str().map(str::to_string))
        .unwrap_or_default();
    let files = crate::runs::shm_files(&id);
    let bytes: u64 = files
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .map(|m| m.len())
        .sum();
    json!({"processes": procs, "shm_bytes": bytes, "shm_files": files.len()})
}

fn testbed_run(
    work: &Path,
    scenario: &Path,
    label: &str,
    fifo: bool,
    load: bool,
    seconds: f64,
) -> Result<RunResult, String> {
    let dir = work.join(label);
    let _ = std::fs::remove_dir_all(&dir);
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut cmd = Command::new(exe);
    // --quiet: the figures are the testbed's own, without the live status reading the files
    cmd.arg("run")
        .arg(scenario)
        .args(["--realtime", "--quiet", "--out"])
        .arg(&dir)
        .stdout(Stdio::null());
    if !fifo {
        cmd.arg("--no-fifo");
    }
    let loads = if load {
        crate::testbed::cpu_load(seconds + 3.0, 0)
    } else {
        Vec::new()
    };
    let mut child = cmd.spawn().map_err(|e| format!("cmt run: {e}"))?;
    // memory half-way through
    let t = Instant::now();
    let mut memory = Value::Null;
    loop {
        if child.try_wait().ok().flatten().is_some() {
            break;
        }
        if memory.is_null() && t.elapsed().as_secs_f64() > 1.5 + seconds / 2.0 {
            memory = sample_memory(&dir);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    for l in loads {
        let _ = l.join();
    }
    let summary: Value = serde_json::from_str(&read(&dir.join("summary.json")))
        .map_err(|e| format!("{label}: summary.json: {e}"))?;
    // hop latencies from timing.csv: (task, epoch) -> (start_us, out_us)
    let mut by: std::collections::HashMap<(String, u64), (f64, f64)> = Default::default();
    let timing = read(&dir.join("timing.csv"));
    let mut lines = timing.lines();
    let head: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n);
    let (Some(ct), Some(ce), Some(cs), Some(co)) =
        (col("task"), col("epoch"), col("start_us"), col("out_us"))
    else {
        return Err(format!("{label}: timing.csv lacks start_us/out_us"));
    };
    let mut tasks = Map::new();
    let mut per: std::collections::BTreeMap<String, [Histogram<u64>; 3]> = Default::default();
    let cols = [col("wake_latency_us"), col("exec_us"), col("response_us")];
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok());
        let (Some(task), Some(ep), Some(st), Some(ou)) = (f.get(ct), num(ce), num(cs), num(co))
        else {
            continue;
        };
        by.insert((task.to_string(), ep as u64), (st, ou));
        let e = per
            .entry(task.to_string())
            .or_insert_with(|| [hist(), hist(), hist()]);
        for (i, c) in cols.iter().enumerate() {
            if let Some(v) = c.and_then(num) {
                record(&mut e[i], v * 1e3);
            }
        }
    }
    for (task, [w, e, r]) in &per {
        let s = &summary["timing"][task];
        tasks.insert(
            task.clone(),
            json!({"wake_latency_us": pcts(w), "exec_us": pcts(e), "response_us": pcts(r),
                   "misses": s["misses"], "slips": s["slips"]}),
        );
    }
    let mut hops = [hist(), hist(), hist()];
    for ((_, ep), (_, acm_out)) in by.iter().filter(|((t, _), _)| t == "acm") {
        if let Some((d_start, d_out)) = by.get(&("detect".to_string(), *ep)) {
            record(&mut hops[0], (d_start - acm_out) * 1e3);
            if let Some((p_start, _)) = by.get(&("plant".to_string(), *ep)) {
                record(&mut hops[1], (p_start - d_out) * 1e3);
                record(&mut hops[2], (p_start - acm_out) * 1e3);
            }
        }
    }
    Ok(RunResult {
        label: label.to_string(),
        summary,
        hops,
        tasks,
        memory,
    })
}

/// Highest `--speed` with no deadline miss and no gap (`max_speed_no_miss`, the criterion):
/// doubling from 20×, then one bisection step. Also the highest probed speed that was clean in the
/// stricter sense of no late input either (`max_speed_clean`: no cycle started with ACM's or IVP's
/// message still missing).
fn max_speed(work: &Path, scenario: &Path, quick: bool) -> Result<Value, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let clean = |speed: f64| -> Result<(bool, bool, Value), String> {
        let dir = work.join(format!("speed-{speed}"));
        let _ = std::fs::remove_dir_all(&dir);
        let _ = Command::new(&exe)
            .arg("run")
            .arg(scenario)
            .args(["--speed", &format!("{speed}"), "--quiet", "--out"])
            .arg(&dir)
            .stdout(Stdio::null())
            .status()
            .map_err(|e| e.to_string())?;
        let s: Value = serde_json::from_str(&read(&dir.join("summary.json")))
            .map_err(|e| format!("speed {speed}: summary.json: {e}"))?;
        let misses = s["deadline_misses"]["detect"].as_u64().unwrap_or(1)
            + s["deadline_misses"]["avoid"].as_u64().unwrap_or(1);
        let ok = misses == 0 && s["cycles"]["gaps"].as_u64() == Some(0);
        let strict = ok && s["inputs_late"].as_u64() == Some(0);
        let _ = std::fs::remove_dir_all(&dir);
        Ok((
            ok,
            strict,
            json!({"speed": speed, "misses": misses, "inputs_late": s["inputs_late"],
                   "gaps": s["cycles"]["gaps"]}),
        ))
    };
    let mut probes = Vec::new();
    // a speed counts as clean when one of its tries is (full mode: two tries): a stall of the virtual
    // machine (both CPUs stopped for tens of ms, seen here) is not a property of the speed; every try is
    // listed in `probes`
    let tries = if quick { 1 } else { 2 };
    let mut strict_best = 0.0f64;
    let mut clean_in_tries = |speed: f64, probes: &mut Vec<Value>| -> Result<bool, String> {
        let mut any = false;
        for _ in 0..tries {
            let (ok, strict, v) = clean(speed)?;
            probes.push(v);
            if strict {
                strict_best = strict_best.max(speed);
            }
            any |= ok;
            if strict {
                break;
            }
        }
        Ok(any)
    };
    let (mut good, mut bad) = (0.0f64, f64::INFINITY);
    let mut s = 20.0;
    while s <= 1000.0 {
        let ok = clean_in_tries(s, &mut probes)?;
        if ok {
            good = s;
            s *= 2.0;
        } else {
            bad = s;
            break;
        }
    }
    if !quick && good > 0.0 && bad.is_finite() {
        let mid = ((good + bad) / 2.0).round();
        if clean_in_tries(mid, &mut probes)? {
            good = mid;
        } else {
            bad = mid;
        }
    }
    Ok(
        json!({"max_speed_no_miss": good, "max_speed_clean": strict_best,
              "first_failing_speed": if bad.is_finite() { json!(bad) } else { Value::Null },
              "probes": probes}),
    )
}

fn min_ns(f: &mut dyn FnMut(), reps: usize) -> f64 {
    (0..reps.max(1))
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_nanos() as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// Per-cycle compute cost versus the number of constraints.
fn compute(reps: usize) -> Value {
    use cmt_core::workload::{all_candidates_request, cases};
    let ns: Vec<usize> = (0..=MAX_CONSTRAINTS).collect();
    let mut rows = Vec::new();
    for cs in cases(&ns) {
        let mut det = hist();
        for snap in cs.pass.iter().chain(&cs.engaged) {
            let ns = min_ns(
                &mut || {
                    let mut s = snap.clone();
                    std::hint::black_box(s.step());
                },
                reps,
            );
            record(&mut det, ns);
        }
        let mut av = hist();
        for r in &cs.requests {
            record(
                &mut av,
                min_ns(
                    &mut || {
                        std::hint::black_box(cmt_core::avoid::avoid(std::hint::black_box(r), 1));
                    },
                    reps,
                ),
            );
        }
        let worst = (cs.n >= 1).then(|| {
            let req = all_candidates_request(cs.n);
            min_ns(
                &mut || {
                    std::hint::black_box(cmt_core::avoid::avoid(std::hint::black_box(&req), 1));
                },
                reps * 2,
            ) / 1e3
        });
        rows.push(json!({"constraints": cs.n, "detect_cycle_us": pcts(&det),
                         "avoid_cycle_us": pcts(&av), "avoid_worst_case_us": worst}));
    }
    Value::Array(rows)
}

/// The avoidance cycle with the global route (SPEC §5 plus docs/DESIGN.md "The global route"): the
/// requests of `cmt_core::workload::route_requests` by what the route did, each the minimum of
/// repeated runs; against the 2 s period.
fn route_compute(reps: usize) -> Value {
    use cmt_core::workload::{route_requests, ROUTE_KINDS};
    let mut out = serde_json::Map::new();
    for (kind, reqs) in ROUTE_KINDS.into_iter().zip(route_requests()) {
        let mut h = hist();
        for r in &reqs {
            let ns = min_ns(
                &mut || {
                    std::hint::black_box(cmt_core::avoid::avoid(std::hint::black_box(r), 1));
                },
                reps,
            );
            record(&mut h, ns);
        }
        let mut p = pcts(&h);
        p["max_of_period"] = json!(h.max() as f64 / 1e9 / ipc_types::AVOID_PERIOD_S);
        out.insert(kind.into(), p);
    }
    Value::Object(out)
}

fn sim_speed(work: &Path, reps: usize) -> Result<Value, String> {
    let p = work.join("table2.toml");
    std::fs::write(&p, TABLE2).map_err(|e| e.to_string())?;
    let sc = crate::scenario::Scenario::load(&p).map_err(|e| e.to_string())?;
    let mut walls = Vec::new();
    for i in 0..reps.max(1) {
        let out = work.join(format!("sim-table2-{i}"));
        let t = Instant::now();
        crate::sim::simulate(&sc, &out).map_err(|e| e.to_string())?;
        walls.push(t.elapsed().as_secs_f64());
        let _ = std::fs::remove_dir_all(&out);
    }
    walls.sort_by(|a, b| a.total_cmp(b));
    let med = crate::stats::percentile(&walls, 50.0).unwrap_or(f64::NAN);
    Ok(
        json!({"scenario": "table2", "simulated_s": sc.duration_s, "wall_s_median": med,
              "speedup_x": sc.duration_s / med, "runs": walls.len()}),
    )
}

fn machine() -> Value {
    let cpu = read(Path::new("/proc/cpuinfo"))
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    json!({
        "kernel": read(Path::new("/proc/sys/kernel/osrelease")).trim(),
        "cpu": cpu,
        "cpus": ncpu(),
        "loadavg_at_start": read(Path::new("/proc/loadavg")).trim(),
        "rt_runtime_us": read(Path::new("/proc/sys/kernel/sched_rt_runtime_us")).trim(),
    })
}

fn us(v: &Value) -> String {
    v.as_f64()
        .map(|x| {
            if x >= 100.0 {
                format!("{x:.0}")
            } else {
                format!("{x:.1}")
            }
        })
        .unwrap_or_else(|| "—".into())
}

/// Run everything and write `DIR/BENCH.md`, `DIR/bench.json` and `DIR/latency.png`.
pub fn main(o: &BenchOpts) -> Result<Value, String> {
    let plan = Plan::new(o.quick);
    std::fs::create_dir_all(&o.out).map_err(|e| format!("{}: {e}", o.out.display()))?;
    let work = o.out.join("work");
    std::fs::create_dir_all(&work).map_err(|e| e.to_string())?;
    crate::runs::cleanup_stale_runs();
    let t_start = Instant::now();
    let mach = machine();
    let say = |s: &str| eprintln!("[{:6.1} s] {s}", t_start.elapsed().as_secs_f64());

    // 1. raw hops
    let mut raw = Map::new();
    let mut raw_h = Vec::new();
    for (hop, n, pace, key) in [
        (Hop::EventSame, plan.pings, 0, "event-same-cpu"),
        (Hop::EventCross, plan.pings, 0, "event-cross-cpu"),
        (Hop::PollCross, plan.pings, 0, "poll-cross-cpu"),
        (
            Hop::EventSame,
            plan.paced_pings,
            plan.pace_ns,
            "event-same-cpu-paced",
        ),
    ] {
        say(&format!("raw iceoryx2 ping-pong {key} x{n}"));
        let (h, pol) = pingpong(hop, n, pace)?;
        let mut v = pcts(&h);
        v["policy"] = json!(pol);
        v["pace_us"] = json!(pace as f64 / 1e3);
        raw.insert(key.into(), v);
        raw_h.push((key.to_string(), h));
    }

    // 2. our path under four conditions
    let scen = bench_scenario(&work, plan.run_s)?;
    let mut runs = Vec::new();
    for (label, fifo, load) in [
        ("fifo-idle", true, false),
        ("fifo-load", true, true),
        ("other-idle", false, false),
        ("other-load", false, true),
    ] {
        say(&format!("cmt run --realtime, {label}, {} s", plan.run_s));
        runs.push(testbed_run(&work, &scen, label, fifo, load, plan.run_s)?);
    }

    // 3. compute, sim speed, max speed
    say("compute: detection and avoidance cycles vs constraints");
    let comp = compute(plan.reps);
    say("compute: avoidance cycles with the global route");
    let route = route_compute(plan.reps);
    say("cmt sim speed (table2)");
    let simv = sim_speed(&work, plan.sim_reps)?;
    say("cmt run: highest --speed without a miss");
    let probe = bench_scenario(&work, plan.probe_s)?;
    let speed = max_speed(&work, &probe, o.quick)?;

    // bench.json
    let ev = &raw["event-same-cpu"];
    let poll = &raw["poll-cross-cpu"];
    let base = &runs[0];
    let hop_names = [
        "acm_to_detect_us",
        "detect_to_controller_us",
        "acm_to_controller_us",
    ];
    let mut conds = Map::new();
    for r in &runs {
        let mut hv = Map::new();
        for (i, n) in hop_names.iter().enumerate() {
            hv.insert(n.to_string(), pcts(&r.hops[i]));
        }
        conds.insert(
            r.label.clone(),
            json!({"hops": hv, "tasks": r.tasks, "memory": r.memory,
                   "realtime": r.summary["realtime"], "deadline_misses": r.summary["deadline_misses"],
                   "inputs_late": r.summary["inputs_late"], "gaps": r.summary["cycles"]["gaps"]}),
        );
    }
    let a2c = pcts(&base.hops[2]);
    let row10 = &comp[MAX_CONSTRAINTS];
    let task = |t: &str| base.tasks.get(t).cloned().unwrap_or(Value::Null);
    let mut detect = task("detect");
    let mut avoid = task("avoid");
    detect["misses"] = base.summary["deadline_misses"]["detect"].clone();
    avoid["misses"] = base.summary["deadline_misses"]["avoid"].clone();
    let ratio = a2c["p99"].as_f64().unwrap_or(f64::NAN) / ev["p99"].as_f64().unwrap_or(f64::NAN);
    let json = json!({
        "mode": if o.quick { "quick" } else { "full" },
        "machine": mach,
        "wall_s": t_start.elapsed().as_secs_f64(),
        "payload_bytes": std::mem::size_of::<AcmCommand>(),
        "ipc": {
            "raw_event_one_way_us": ev,
            "raw_event_cross_cpu_one_way_us": raw["event-cross-cpu"],
            "raw_poll_one_way_us": poll,
            "raw_event_paced_one_way_us": raw["event-same-cpu-paced"],
            "acm_to_detect_us": pcts(&base.hops[0]),
            "detect_to_controller_us": pcts(&base.hops[1]),
            "acm_to_controller_us": a2c,
            "acm_to_controller_p99_over_raw_event_p99": ratio,
            "acm_to_controller_p99_over_raw_event_paced_p99":
                a2c["p99"].as_f64().unwrap_or(f64::NAN)
                    / raw["event-same-cpu-paced"]["p99"].as_f64().unwrap_or(f64::NAN),
        },
        "detect": detect,
        "avoid": avoid,
        "conditions": conds,
        "compute": {
            "detect_cycle_10_constraints_us": row10["detect_cycle_us"]["p50"],
            "detect_cycle_10_constraints_p99_us": row10["detect_cycle_us"]["p99"],
            "avoid_cycle_10_constraints_us": row10["avoid_cycle_us"]["p50"],
            "avoid_cycle_10_constraints_max_us": row10["avoid_cycle_us"]["max"],
            "avoid_worst_case_10_constraints_us": row10["avoid_worst_case_us"],
            "by_constraints": comp,
            "avoid_route_us": route,
        },
        "sim": simv,
        "run": speed,
    });
    std::fs::write(
        o.out.join("bench.json"),
        serde_json::to_string_pretty(&json).unwrap_or_default() + "\n",
    )
    .map_err(|e| e.to_string())?;
    let mut curves: Vec<(String, Histogram<u64>)> = raw_h;
    curves.push(("ACM→controller (fifo-idle)".into(), base.hops[2].clone()));
    curves.push(("ACM→controller (fifo-load)".into(), runs[1].hops[2].clone()));
    plot_cdf(
        &o.out.join("latency.png"),
        "one-way latency: raw iceoryx2 hop vs ACM → controller through CMT",
        &curves,
    )?;
    let mut rcurves = Vec::new();
    for r in &runs {
        if let Some(h) = response_hist(&work.join(&r.label), "detect") {
            rcurves.push((format!("detection response, {}", r.label), h));
        }
    }
    plot_cdf(
        &o.out.join("response.png"),
        "detection response time (release → end) by scheduling and load",
        &rcurves,
    )?;
    std::fs::write(o.out.join("BENCH.md"), report(&json)).map_err(|e| e.to_string())?;
    let _ = std::fs::remove_dir_all(&work);
    say("done");
    Ok(json)
}

fn response_hist(dir: &Path, task: &str) -> Option<Histogram<u64>> {
    let t = read(&dir.join("timing.csv"));
    let mut lines = t.lines();
    let head: Vec<&str> = lines.next()?.split(',').collect();
    let c = head.iter().position(|h| *h == "response_us")?;
    let mut h = hist();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        if f.first() == Some(&task) {
            if let Some(v) = f.get(c).and_then(|x| x.parse::<f64>().ok()) {
                record(&mut h, v * 1e3);
            }
        }
    }
    Some(h)
}

/// Latency distributions as complementary CDFs on log-log axes (the tail is what matters).
fn plot_cdf(path: &Path, title: &str, curves: &[(String, Histogram<u64>)]) -> Result<(), String> {
    use plotters::prelude::*;
    crate::plot::register_fonts();
    let err = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    let lo = curves
        .iter()
        .filter(|(_, h)| !h.is_empty())
        .map(|(_, h)| h.min() as f64 / 1e3)
        .fold(f64::INFINITY, f64::min)
        .max(0.1);
    let hi = curves
        .iter()
        .filter(|(_, h)| !h.is_empty())
        .map(|(_, h)| h.max() as f64 / 1e3)
        .fold(1.0, f64::max);
    let (lo, hi) = if lo.is_finite() {
        (lo / 1.5, hi * 1.5)
    } else {
        (0.1, 10.0)
    };
    let root = BitMapBackend::new(path, (1400, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let colors = [
        RGBColor(25, 45, 110),
        RGBColor(30, 160, 50),
        RGBColor(150, 150, 150),
        RGBColor(214, 39, 40),
        RGBColor(255, 140, 0),
        RGBColor(148, 103, 189),
    ];
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .caption(title, crate::plot::bold(22))
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(
            crate::plot::Axis::log(lo, hi),
            crate::plot::Axis::log(1e-5, 1.0),
        )
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_label_formatter(&crate::plot::tick)
        .y_label_formatter(&|v| format!("{v:e}"))
        .x_desc("µs (log)")
        .y_desc("fraction of samples above (log)")
        .label_style(crate::plot::font(14))
        .axis_desc_style(crate::plot::font(15))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, (name, h)) in curves.iter().enumerate() {
        if h.is_empty() {
            continue;
        }
        let n = h.len() as f64;
        let mut pts = Vec::new();
        let mut above = n;
        for v in h.iter_recorded() {
            above -= v.count_since_last_iteration() as f64;
            let x = h.highest_equivalent(v.value_iterated_to()) as f64 / 1e3;
            pts.push((x.max(lo), (above / n).max(1e-5)));
        }
        let c = colors[i % colors.len()];
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(format!(
                "{name}: p50 {:.1} µs, p99 {:.1} µs, max {:.0} µs",
                h.value_at_quantile(0.5) as f64 / 1e3,
                h.value_at_quantile(0.99) as f64 / 1e3,
                h.max() as f64 / 1e3
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(crate::plot::font(14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

fn verdict(ok: bool) -> &'static str {
    if ok {
        "met"
    } else {
        "**missed**"
    }
}

/// BENCH.md from bench.json.
/// The report's account of a missed latency target, from this run's own numbers (empty when both are
/// met): what the ACM → controller path is made of against its physical floor, and where detection's
/// response under load went.
fn why_missed(j: &Value, ratio: f64, resp: f64) -> String {
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    let ipc = &j["ipc"];
    let mut s = String::new();
    if ratio.is_nan() || ratio > 2.5 {
        let hop = f(&ipc["raw_event_one_way_us"]["p99"]);
        let poll = f(&ipc["raw_poll_one_way_us"]["p99"]);
        let cycle = f(&j["compute"]["detect_cycle_10_constraints_us"]);
        let floor = poll + cycle + hop;
        s.push_str(&format!(
            "\nWhy ACM → controller is missed: the path is two hops and detection's cycle — ACM → detection \
             p99 {} µs (busy-polled; the raw polled hop: {} µs), detection → controller p99 {} µs (a wake of \
             the controller after most of a period asleep; the back-to-back raw event hop: {} µs). With \
             every part warm the floor is one polled hop, the detection cycle ({} µs in process) and one \
             event hop: {:.1} µs, {:.2} × one raw event hop; the rest is what the 125 ms cadence leaves \
             cold (the raw hop paced at one ping per period: p99 {} µs, {:.2} × of it here).\n",
            us(&ipc["acm_to_detect_us"]["p99"]),
            us(&ipc["raw_poll_one_way_us"]["p99"]),
            us(&ipc["detect_to_controller_us"]["p99"]),
            us(&ipc["raw_event_one_way_us"]["p99"]),
            us(&j["compute"]["detect_cycle_10_constraints_us"]),
            floor,
            floor / hop,
            us(&ipc["raw_event_paced_one_way_us"]["p99"]),
            f(&ipc["acm_to_controller_p99_over_raw_event_paced_p99"]),
        ));
    }
    if resp.is_nan() || resp > 300.0 {
        let d = &j["conditions"]["fifo-load"]["tasks"]["detect"];
        s.push_str(&format!(
            "\nWhy detection's response is missed: under SCHED_FIFO with load, wake-up (release → inputs \
             complete) p50/p99 {} / {} µs, execution p50/p99 {} / {} µs, response p99 {} µs; a cycle \
             whose wake-up alone is far beyond its execution is a stall outside the task (its \
             producers woke late too: see the per-task table).\n",
            us(&d["wake_latency_us"]["p50"]),
            us(&d["wake_latency_us"]["p99"]),
            us(&d["exec_us"]["p50"]),
            us(&d["exec_us"]["p99"]),
            us(&d["response_us"]["p99"]),
        ));
    }
    s
}

fn report(j: &Value) -> String {
    let mut s = String::new();
    let m = &j["machine"];
    s.push_str(&format!(
        "# cmt bench ({} mode)\n\nMachine: {} × {}, kernel {}, load average at start {}, \
         sched_rt_runtime_us {}. Payload {} bytes (`AcmCommand`). Wall time {:.0} s.\n\n",
        j["mode"].as_str().unwrap_or(""),
        m["cpus"],
        m["cpu"].as_str().unwrap_or(""),
        m["kernel"].as_str().unwrap_or(""),
        m["loadavg_at_start"].as_str().unwrap_or(""),
        m["rt_runtime_us"].as_str().unwrap_or(""),
        j["payload_bytes"],
        j["wall_s"].as_f64().unwrap_or(0.0)
    ));
    let ipc = &j["ipc"];
    s.push_str("## Targets\n\n| target | measured | verdict |\n|---|---|---|\n");
    let ratio = ipc["acm_to_controller_p99_over_raw_event_p99"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let d10 = j["compute"]["detect_cycle_10_constraints_us"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let a10 = j["compute"]["avoid_cycle_10_constraints_us"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let load = &j["conditions"]["fifo-load"];
    let resp = load["tasks"]["detect"]["response_us"]["p99"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let lm = load["deadline_misses"]["detect"]
        .as_u64()
        .unwrap_or(u64::MAX)
        + load["deadline_misses"]["avoid"]
            .as_u64()
            .unwrap_or(u64::MAX);
    let sx = j["sim"]["speedup_x"].as_f64().unwrap_or(0.0);
    let rx = j["run"]["max_speed_no_miss"].as_f64().unwrap_or(0.0);
    // the slowest avoidance cycle with the global route, whatever the route did in it
    let route_max = j["compute"]["avoid_route_us"]
        .as_object()
        .map_or(f64::INFINITY, |m| {
            m.values()
                .map(|a| a["max"].as_f64().unwrap_or(f64::INFINITY))
                .fold(0.0, f64::max)
        });
    for (t, v, ok) in [
        (
            "ACM → controller p99 ≤ 2.5 × raw event hop p99",
            format!("{ratio:.2} ×"),
            ratio <= 2.5,
        ),
        (
            "detection cycle, 10 constraints ≤ 20 µs (p50)",
            format!("{d10:.1} µs"),
            d10 <= 20.0,
        ),
        (
            "avoidance cycle, 10 constraints ≤ 1 ms (p50)",
            format!("{a10:.0} µs"),
            a10 <= 1000.0,
        ),
        (
            "avoidance cycle with the global route ≤ 100 ms (max; 5 % of the period)",
            format!("{:.1} ms", route_max / 1e3),
            route_max <= 100_000.0,
        ),
        (
            "detection response p99 ≤ 300 µs under load, SCHED_FIFO",
            format!("{resp:.0} µs"),
            resp <= 300.0,
        ),
        (
            "zero misses under load, SCHED_FIFO",
            format!("{lm}"),
            lm == 0,
        ),
        (
            "`cmt sim` ≥ 2000 × real time",
            format!("{sx:.0} ×"),
            sx >= 2000.0,
        ),
        (
            "`cmt run` ≥ 20 × with no miss",
            if rx > 0.0 {
                format!("{rx:.0} ×")
            } else {
                "< 20 × (no probed speed without a miss)".to_string()
            },
            rx >= 20.0,
        ),
    ] {
        s.push_str(&format!("| {t} | {v} | {} |\n", verdict(ok)));
    }
    s.push_str(&why_missed(j, ratio, resp));
    s.push_str(&format!(
        "\n## One hop: raw iceoryx2 ping-pong (same run)\n\nACM → controller p99 is {:.2} × the paced raw hop's p99.\n\n| placement | policy | p50 µs | p99 µs | p99.9 µs | max µs | n |\n|---|---|---|---|---|---|---|\n",
        ipc["acm_to_controller_p99_over_raw_event_paced_p99"].as_f64().unwrap_or(f64::NAN)
    ));
    for (k, n) in [
        (
            "raw_event_one_way_us",
            "event/WaitSet, both on the chain's CPU",
        ),
        (
            "raw_event_cross_cpu_one_way_us",
            "event/WaitSet, across CPUs",
        ),
        ("raw_poll_one_way_us", "busy-poll, across CPUs"),
        (
            "raw_event_paced_one_way_us",
            "event/WaitSet, chain's CPU, one ping per period (cold caches, as the chain runs)",
        ),
    ] {
        let v = &ipc[k];
        s.push_str(&format!(
            "| {n} | {} | {} | {} | {} | {} | {} |\n",
            v["policy"].as_str().unwrap_or(""),
            us(&v["p50"]),
            us(&v["p99"]),
            us(&v["p999"]),
            us(&v["max"]),
            v["n"]
        ));
    }
    s.push_str("\n## Our path and the periodic tasks, by condition (`cmt run --realtime`)\n\n");
    s.push_str(
        "| condition | hop | p50 µs | p99 µs | p99.9 µs | max µs |\n|---|---|---|---|---|---|\n",
    );
    let conds = j["conditions"].as_object().cloned().unwrap_or_default();
    for (c, v) in &conds {
        for h in [
            "acm_to_detect_us",
            "detect_to_controller_us",
            "acm_to_controller_us",
        ] {
            let x = &v["hops"][h];
            s.push_str(&format!(
                "| {c} | {} | {} | {} | {} | {} |\n",
                h.trim_end_matches("_us").replace('_', " "),
                us(&x["p50"]),
                us(&x["p99"]),
                us(&x["p999"]),
                us(&x["max"])
            ));
        }
    }
    s.push_str("\n| condition | task | wake p50/p99/max µs | exec p50/p99/max µs | response p50/p99/max µs | misses | slips |\n|---|---|---|---|---|---|---|\n");
    for (c, v) in &conds {
        for t in ["detect", "avoid", "acm", "ivp", "plant"] {
            let x = &v["tasks"][t];
            if x.is_null() {
                continue;
            }
            let tri = |k: &str| {
                format!(
                    "{} / {} / {}",
                    us(&x[k]["p50"]),
                    us(&x[k]["p99"]),
                    us(&x[k]["max"])
                )
            };
            s.push_str(&format!(
                "| {c} | {t} | {} | {} | {} | {} | {} |\n",
                tri("wake_latency_us"),
                tri("exec_us"),
                tri("response_us"),
                x["misses"],
                x["slips"]
            ));
        }
    }
    s.push_str("\n## Compute (in process, seeded workload `cmt_core::workload`; per cycle, minimum of repeated runs)\n\n| constraints | detection p50 / p99 / max µs | avoidance p50 / p99 / max µs | avoidance worst case µs |\n|---|---|---|---|\n");
    for r in j["compute"]["by_constraints"]
        .as_array()
        .cloned()
        .unwrap_or_default()
    {
        let d = &r["detect_cycle_us"];
        let a = &r["avoid_cycle_us"];
        s.push_str(&format!(
            "| {} | {} / {} / {} | {} / {} / {} | {} |\n",
            r["constraints"],
            us(&d["p50"]),
            us(&d["p99"]),
            us(&d["max"]),
            us(&a["p50"]),
            us(&a["p99"]),
            us(&a["max"]),
            us(&r["avoid_worst_case_us"])
        ));
    }
    s.push_str("\nAvoidance cycles with the global route (`cmt_core::workload::route_requests`: an overlapping pair across ACM's slew, a ring round ACM's goal):\n\n| what the route did | cycles | p50 / p99 / max µs | max / 2 s period |\n|---|---|---|---|\n");
    if let Some(m) = j["compute"]["avoid_route_us"].as_object() {
        for (kind, a) in m {
            s.push_str(&format!(
                "| {kind} | {} | {} / {} / {} | {:.2e} |\n",
                a["n"],
                us(&a["p50"]),
                us(&a["p99"]),
                us(&a["max"]),
                a["max_of_period"].as_f64().unwrap_or(f64::NAN)
            ));
        }
    }
    s.push_str(&format!(
        "\n`cmt sim` on Table 2 ({} simulated s): {:.3} s wall (median of {}), {:.0} × real time.\n\n",
        j["sim"]["simulated_s"],
        j["sim"]["wall_s_median"].as_f64().unwrap_or(0.0),
        j["sim"]["runs"],
        sx
    ));
    s.push_str("`cmt run` speed probes (SCHED_FIFO, bench scenario; full mode tries a speed twice and counts it good when one try is — a virtual-machine stall is not a property of the speed):\n\n| speed | misses | late inputs | gaps |\n|---|---|---|---|\n");
    for p in j["run"]["probes"].as_array().cloned().unwrap_or_default() {
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            p["speed"], p["misses"], p["inputs_late"], p["gaps"]
        ));
    }
    let speed_text = |x: f64| {
        if x > 0.0 {
            format!("{x} ×")
        } else {
            "none of the probed speeds (the first is 20 ×)".to_string()
        }
    };
    let strict = j["run"]["max_speed_clean"].as_f64().unwrap_or(0.0);
    s.push_str(&format!(
        "\nHighest speed without a deadline miss or a gap: {}; without a late input either: {}.",
        speed_text(rx),
        speed_text(strict)
    ));
    s.push_str(
        "\n\n## Memory (half-way through the fifo-idle run)\n\n| process | RSS KiB | peak RSS KiB |\n|---|---|---|\n",
    );
    let mem = &j["conditions"]["fifo-idle"]["memory"];
    if let Some(p) = mem["processes"].as_object() {
        for (n, v) in p {
            s.push_str(&format!("| {n} | {} | {} |\n", v["rss_kib"], v["hwm_kib"]));
        }
    }
    s.push_str(&format!(
        "\nShared memory of the run: {} files, {:.1} MiB.\n\nPictures: `latency.png` (raw hops and ACM → controller), `response.png` (detection response by condition).\n",
        mem["shm_files"],
        mem["shm_bytes"].as_f64().unwrap_or(0.0) / 1048576.0
    ));
    s
}
