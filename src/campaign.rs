//! `cmt campaign`: Monte Carlo over dispersed copies of a base scenario (issue 7).
//!
//! ```text
//! cmt campaign BASE.toml --n N --seed S --out DIR [--jobs J] [--shard K/M] [--keep K] [--scratch DIR]
//! cmt campaign merge --out DIR SHARD_DIR…
//! ```
//!
//! The first form generates cases `0..N` (or, with `--shard K/M`, the cases `i` with `i mod M = K`,
//! `0 ≤ K < M`), each a scenario drawn from `(S, i)` alone by [`gen`] and written to
//! `DIR/scenarios/case-IIIIII.toml`, runs them in process with [`crate::sim::simulate`] on `J` threads
//! (default: every core) and writes `DIR/cases.jsonl` (one [`CaseRecord`] per line, in index order),
//! `DIR/campaign.json` and `DIR/CAMPAIGN.md`. The second form (detected when the first positional is
//! the literal word `merge`; a base file really called `merge` is written `./merge`) checks that the
//! shard directories belong to one campaign (same base text, dispersion, seed and N) and together hold
//! every case exactly once, and writes the same three files for the whole campaign to `DIR`, copying the
//! scenario files and kept run directories. The merged `campaign.json` equals the unsharded one except
//! for its `run_info` key.
//!
//! # Memory and disk
//! Telemetry is never kept in memory: each case is simulated into a per-thread scratch directory
//! (`DIR/.scratch/wT`, or under `--scratch`, e.g. node-local disk; reused from case to case and removed at
//! the end) and only its `summary.json` is read. Cases run in ordered batches of 64 per thread, so full
//! records are held for one batch only and `cases.jsonl` is streamed in index order; for exact
//! percentiles a ~100-byte digest per case stays in memory (1 MB per 10 000 cases). Run directories are
//! kept (`DIR/cases/case-IIIIII/`) only for failing cases (the first 100) and the `--keep` worst per
//! metric (smallest hard-cone margin, least spare time in a timed cone, slowest or missing rejoin): they
//! are simulated again at the end from their saved scenario files, exactly as `cmt sim FILE` would,
//! and the run must equal the campaign's record of it (`determinism` in campaign.json).
//!
//! # Determinism
//! The same base text, N and seed give byte-identical `cases.jsonl`, scenario files and
//! `campaign.json` apart from `run_info` (wall-clock time, throughput, peak RSS, paths, thread count),
//! for any `--jobs` and any sharding.
//!
//! Exit status: 0 every case kept every SPEC §8 property; 1 a case violated one; 2 bad arguments or
//! base; 3 a case could not be generated or simulated, or a re-simulation differed.

pub mod gen;
pub mod oracle;
pub mod report;

use std::fs;
use std::io::{BufRead, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::scenario::Scenario;
use gen::{Base, Case, Family};

/// Format of campaign.json and cases.jsonl.
pub const FORMAT: &str = "cmt-campaign/1";
/// Run directories kept for at most this many failing cases.
pub const MAX_FAILING_KEPT: usize = 100;
/// Cases per thread per ordered batch.
const BATCH_PER_THREAD: usize = 64;

/// Arguments of `cmt campaign` (see the module docs).
#[derive(Debug, Clone, clap::Args)]
pub struct CampaignArgs {
    /// BASE.toml — or the word `merge` followed by the shard directories to merge
    #[arg(required = true, num_args = 1.., value_name = "BASE.toml | merge SHARD_DIR")]
    pub args: Vec<PathBuf>,
    /// Number of cases (indices 0..N)
    #[arg(long, value_name = "N")]
    pub n: Option<u64>,
    /// Campaign seed: case i is drawn from (S, i) alone
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Output directory (created if needed)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Threads (default: every core)
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// Run only the cases i with i mod M = K (0 <= K < M)
    #[arg(long, value_name = "K/M")]
    pub shard: Option<String>,
    /// Keep run directories of the K worst cases per metric
    #[arg(long, value_name = "K", default_value_t = 10)]
    pub keep: usize,
    /// Scratch directory for the per-thread run directories (default DIR/.scratch)
    #[arg(long, value_name = "DIR")]
    pub scratch: Option<PathBuf>,
}

/// Why a campaign could not run.
#[derive(Debug, Clone, PartialEq)]
pub enum CampaignError {
    /// Bad arguments, base file or shard directories (exit 2).
    BadInput(String),
    /// Anything else (exit 3).
    Internal(String),
}

impl std::fmt::Display for CampaignError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CampaignError::BadInput(s) | CampaignError::Internal(s) => f.write_str(s),
        }
    }
}

fn bad<T>(msg: impl Into<String>) -> Result<T, CampaignError> {
    Err(CampaignError::BadInput(msg.into()))
}

fn io_err(what: &str, p: &Path, e: std::io::Error) -> CampaignError {
    CampaignError::Internal(format!("{what} {}: {e}", p.display()))
}

/// A finished campaign.
#[derive(Debug, Clone)]
pub struct Finished {
    pub cases: u64,
    pub failed: u64,
    pub errors: u64,
    /// Re-simulations of kept cases that differed from their record.
    pub mismatches: u64,
    /// One paragraph for the terminal.
    pub message: String,
}

// ---------------------------------------------------------------------------------------------------
// records

/// The violation kinds counted per case (SPEC §8 properties 1–5 as the recorder judges them).
pub const VIOLATION_KINDS: [&str; 7] = [
    "hard_cone_entry",
    "timed_overrun",
    "rate_exceedance",
    "accel_exceedance",
    "passthrough_mismatch",
    "rejoin_overdue",
    "unclassified",
];

/// One constraint of a case's run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConsRecord {
    pub name: String,
    /// `AVOID`, `DETECT` or `OFF` at the start.
    #[serde(rename = "type")]
    pub ctype: String,
    pub half_angle_rad: f64,
    /// 0 = hard cone.
    pub max_time_s: f64,
    /// Minimum separation − Θ while AVOID (before any demotion), rad; `null` if never sampled.
    pub min_margin_rad: Option<f64>,
    pub max_time_inside_s: f64,
    pub violated: bool,
    pub demoted_at_s: Option<f64>,
}

/// What a case's `summary.json` says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimResult {
    pub properties_ok: bool,
    /// Kinds from [`VIOLATION_KINDS`].
    pub violations: Vec<String>,
    /// Avoidance engaged at least once.
    pub engaged: bool,
    /// Total time engaged, s.
    pub avoidance_s: f64,
    pub rejoin_time_s: Option<f64>,
    pub max_rate_ratio: f64,
    pub max_accel_ratio: f64,
    pub passthrough_mismatches: u64,
    pub rejoin_overdue: bool,
    pub constraints: Vec<ConsRecord>,
    /// The route events of the run (summary.json `route`).
    #[serde(default)]
    pub route: RouteEvents,
}

/// How often the route planner planned, saw a stall, proved that no route exists, or knew none.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RouteEvents {
    pub planned: u32,
    pub stalls: u32,
    pub no_route: u32,
    pub unknown: u32,
}

/// One line of `cases.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseRecord {
    pub index: u64,
    /// `0x…`, the seed of the case's own stream.
    pub case_seed: String,
    /// Relative to the campaign directory.
    pub scenario: String,
    pub family: String,
    pub controller: String,
    pub n_avoid: u32,
    pub n_timed: u32,
    pub n_sun: u32,
    pub n_moving: u32,
    pub acm_beyond_limits: bool,
    pub parked_inside: bool,
    pub expect_rejoin: bool,
    pub duration_s: f64,
    pub acm_slew_end_s: f64,
    pub attempts: u32,
    /// The route oracle's verdict when a rejoin is expected (`exists`, `none`, `undecided`), and the
    /// length of the route it found, rad.
    pub route_oracle: Option<String>,
    pub route_length_rad: Option<f64>,
    /// Generation or simulation failure (the case counts as an error, not as a property violation).
    pub error: Option<String>,
    pub result: Option<SimResult>,
    /// `rejoin_time_s − acm_slew_end_s`, when avoidance engaged and CMT rejoined.
    pub rejoin_delay_s: Option<f64>,
}

impl CaseRecord {
    fn from_case(c: &Case, scenario: String) -> CaseRecord {
        let f = &c.facts;
        CaseRecord {
            index: c.index,
            case_seed: format!("0x{:016x}", c.case_seed),
            scenario,
            family: f.family.as_str().into(),
            controller: f.controller.as_str().into(),
            n_avoid: f.n_avoid,
            n_timed: f.n_timed,
            n_sun: f.n_sun,
            n_moving: f.n_moving,
            acm_beyond_limits: f.acm_beyond_limits,
            parked_inside: f.parked_inside,
            expect_rejoin: f.expect_rejoin,
            duration_s: f.duration_s,
            acm_slew_end_s: f.acm_slew_end_s,
            attempts: f.attempts,
            route_oracle: f.route.map(|v| v.as_str().to_string()),
            route_length_rad: match f.route {
                Some(oracle::Verdict::Exists { length }) => Some(length),
                _ => None,
            },
            error: None,
            result: None,
            rejoin_delay_s: None,
        }
    }

    fn failed_generation(index: u64, seed: u64, scenario: String, why: String) -> CaseRecord {
        CaseRecord {
            index,
            case_seed: format!("0x{:016x}", gen::case_seed(seed, index)),
            scenario,
            family: String::new(),
            controller: String::new(),
            n_avoid: 0,
            n_timed: 0,
            n_sun: 0,
            n_moving: 0,
            acm_beyond_limits: false,
            parked_inside: false,
            expect_rejoin: false,
            duration_s: 0.0,
            acm_slew_end_s: 0.0,
            attempts: 0,
            route_oracle: None,
            route_length_rad: None,
            error: Some(format!("generation: {why}")),
            result: None,
            rejoin_delay_s: None,
        }
    }

    fn set_result(&mut self, r: SimResult) {
        self.rejoin_delay_s = match (r.engaged, r.rejoin_time_s) {
            (true, Some(t)) => Some(t - self.acm_slew_end_s),
            _ => None,
        };
        self.result = Some(r);
    }
}

fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// Read a run directory's `summary.json` into a [`SimResult`]; constraints in scenario order.
pub fn read_summary(dir: &Path, sc: &Scenario) -> Result<SimResult, String> {
    let p = dir.join("summary.json");
    let text = fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
    let s: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
    let ok = s["properties_ok"]
        .as_bool()
        .ok_or_else(|| format!("{}: no properties_ok", p.display()))?;
    let mut cons = Vec::new();
    let mut kinds = [false; 7];
    for e in &sc.constraints {
        let name = e.name.as_str();
        let c = &s["constraints"][name];
        let rec = ConsRecord {
            name: name.to_string(),
            ctype: ipc_types::ConstraintType::try_from(e.ctype)
                .map(|t| t.as_str())
                .unwrap_or("?")
                .to_string(),
            half_angle_rad: e.half_angle,
            max_time_s: e.max_time,
            min_margin_rad: f(&c["min_margin_rad"]),
            max_time_inside_s: f(&c["max_time_inside_s"]).unwrap_or(0.0),
            violated: c["violated"].as_bool().unwrap_or(false),
            demoted_at_s: f(&c["demoted_at_s"]),
        };
        if rec.violated {
            kinds[if rec.max_time_s == 0.0 { 0 } else { 1 }] = true;
        }
        cons.push(rec);
    }
    let rate = f(&s["max_rate_ratio"]).unwrap_or(f64::NAN);
    let accel = f(&s["max_accel_ratio"]).unwrap_or(f64::NAN);
    kinds[2] = rate.is_nan() || rate > 1.0 + 1e-9;
    kinds[3] = accel.is_nan() || accel > 1.0 + 1e-9;
    let pm = s["passthrough_mismatches"].as_u64().unwrap_or(0);
    kinds[4] = pm > 0;
    let overdue = s["rejoin_overdue"].as_bool().unwrap_or(false);
    kinds[5] = overdue;
    if !ok && !kinds[..6].iter().any(|&k| k) {
        kinds[6] = true;
    }
    let intervals: Vec<(f64, f64)> = s["avoidance_intervals"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|iv| Some((f(&iv[0])?, f(&iv[1])?)))
                .collect()
        })
        .unwrap_or_default();
    Ok(SimResult {
        properties_ok: ok,
        violations: VIOLATION_KINDS
            .iter()
            .zip(kinds)
            .filter(|(_, k)| *k)
            .map(|(n, _)| n.to_string())
            .collect(),
        engaged: !intervals.is_empty(),
        avoidance_s: intervals.iter().map(|(a, b)| b - a).sum(),
        rejoin_time_s: f(&s["rejoin_time_s"]),
        max_rate_ratio: rate,
        max_accel_ratio: accel,
        passthrough_mismatches: pm,
        rejoin_overdue: overdue,
        constraints: cons,
        route: RouteEvents {
            planned: s["route"]["planned"].as_u64().unwrap_or(0) as u32,
            stalls: s["route"]["stalls"].as_u64().unwrap_or(0) as u32,
            no_route: s["route"]["no_route"].as_u64().unwrap_or(0) as u32,
            unknown: s["route"]["unknown"].as_u64().unwrap_or(0) as u32,
        },
    })
}

// ---------------------------------------------------------------------------------------------------
// the per-case digest (what the statistics need)

/// The numbers of one case the statistics use (~100 bytes).
#[derive(Debug, Clone, PartialEq)]
pub struct Digest {
    pub index: u64,
    pub error: bool,
    pub ok: bool,
    /// bit i: [`VIOLATION_KINDS`]\[i\]
    pub kinds: u8,
    pub family: Option<Family>,
    pub rwa: bool,
    pub n_avoid: u8,
    pub n_timed: u8,
    pub n_moving: u8,
    pub n_sun: u8,
    pub beyond: bool,
    pub parked: bool,
    pub expect_rejoin: bool,
    pub engaged: bool,
    pub rejoined: bool,
    pub rejoin_delay_s: Option<f64>,
    /// over AVOID hard cones
    pub min_hard_margin: Option<f64>,
    /// over AVOID timed cones that were entered: least `T − time inside`, and most `time inside / T`
    pub min_timed_spare: Option<f64>,
    pub max_timed_fraction: Option<f64>,
    pub timed_entered: u8,
    pub demoted: u8,
    pub first_demotion_s: Option<f64>,
    pub max_rate_ratio: f64,
    pub max_accel_ratio: f64,
    pub avoidance_s: f64,
    /// The route oracle's verdict: `Some(true)` a route exists, `Some(false)` none, `None` undecided
    /// or not asked (no rejoin expected).
    pub route_exists: Option<bool>,
    pub route: RouteEvents,
}

impl Digest {
    pub fn of(r: &CaseRecord) -> Digest {
        let mut d = Digest {
            index: r.index,
            error: r.error.is_some() || r.result.is_none(),
            ok: false,
            kinds: 0,
            family: Family::parse(&r.family),
            rwa: r.controller == "RWA",
            n_avoid: r.n_avoid as u8,
            n_timed: r.n_timed as u8,
            n_moving: r.n_moving as u8,
            n_sun: r.n_sun as u8,
            beyond: r.acm_beyond_limits,
            parked: r.parked_inside,
            expect_rejoin: r.expect_rejoin,
            engaged: false,
            rejoined: false,
            rejoin_delay_s: r.rejoin_delay_s,
            min_hard_margin: None,
            min_timed_spare: None,
            max_timed_fraction: None,
            timed_entered: 0,
            demoted: 0,
            first_demotion_s: None,
            max_rate_ratio: 0.0,
            max_accel_ratio: 0.0,
            avoidance_s: 0.0,
            route_exists: match r.route_oracle.as_deref() {
                Some("exists") => Some(true),
                Some("none") => Some(false),
                _ => None,
            },
            route: RouteEvents::default(),
        };
        let Some(s) = &r.result else { return d };
        d.route = s.route;
        d.ok = s.properties_ok;
        for (i, k) in VIOLATION_KINDS.iter().enumerate() {
            if s.violations.iter().any(|v| v == k) {
                d.kinds |= 1 << i;
            }
        }
        d.engaged = s.engaged;
        d.rejoined = s.rejoin_time_s.is_some();
        d.max_rate_ratio = s.max_rate_ratio;
        d.max_accel_ratio = s.max_accel_ratio;
        d.avoidance_s = s.avoidance_s;
        let minopt = |a: Option<f64>, b: f64| Some(a.map_or(b, |a| a.min(b)));
        for c in &s.constraints {
            if let Some(t) = c.demoted_at_s {
                d.demoted += 1;
                d.first_demotion_s = minopt(d.first_demotion_s, t);
            }
            if c.ctype != "AVOID" {
                continue;
            }
            if c.max_time_s == 0.0 {
                if let Some(m) = c.min_margin_rad {
                    d.min_hard_margin = minopt(d.min_hard_margin, m);
                }
            } else if c.max_time_inside_s > 0.0 {
                d.timed_entered += 1;
                d.min_timed_spare = minopt(d.min_timed_spare, c.max_time_s - c.max_time_inside_s);
                let fr = c.max_time_inside_s / c.max_time_s;
                d.max_timed_fraction = Some(d.max_timed_fraction.map_or(fr, |a: f64| a.max(fr)));
            }
        }
        d
    }
}

// ---------------------------------------------------------------------------------------------------
// statistics

/// Nearest-rank percentiles, mean and a histogram of `xs` over `edges` (bins `< e0`, `[e_i, e_i+1)`,
/// `≥ e_last`).
pub fn distribution(mut xs: Vec<f64>, edges: &[f64], unit: &str) -> Value {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    let pct = |p: f64| crate::stats::percentile(&xs, p).map_or(Value::Null, |x| json!(x));
    let mut counts = vec![0u64; edges.len() + 1];
    for x in &xs {
        let i = edges.partition_point(|e| e <= x);
        counts[i] += 1;
    }
    let mut labels = Vec::new();
    for i in 0..=edges.len() {
        labels.push(match i {
            0 => format!("< {}", edges[0]),
            i if i == edges.len() => format!(">= {}", edges[i - 1]),
            i => format!("[{}, {})", edges[i - 1], edges[i]),
        });
    }
    json!({
        "unit": unit,
        "count": n,
        "min": pct(0.0),
        "p1": pct(1.0),
        "p5": pct(5.0),
        "p25": pct(25.0),
        "p50": pct(50.0),
        "p75": pct(75.0),
        "p90": pct(90.0),
        "p95": pct(95.0),
        "p99": pct(99.0),
        "max": if n > 0 { json!(xs[n - 1]) } else { Value::Null },
        "mean": if n > 0 { json!(xs.iter().sum::<f64>() / n as f64) } else { Value::Null },
        "histogram": {"bins": labels, "counts": counts},
    })
}

/// Identity of a campaign (what shards must agree on).
#[derive(Debug, Clone, PartialEq)]
pub struct Meta {
    pub base_name: String,
    pub base_hash: u64,
    pub dispersion: String,
    pub seed: u64,
    pub n: u64,
    pub shard: Option<(u64, u64)>,
    pub keep: usize,
}

impl Meta {
    fn to_json(&self) -> Value {
        json!({
            "format": FORMAT,
            "base": {"name": self.base_name, "fnv1a64": format!("{:016x}", self.base_hash)},
            "dispersion": self.dispersion,
            "seed": self.seed,
            "n": self.n,
            "shard": self.shard.map(|(k, m)| format!("{k}/{m}")),
            "keep": self.keep,
        })
    }

    fn from_json(v: &Value, dir: &Path) -> Result<Meta, CampaignError> {
        let what = |k: &str| {
            CampaignError::BadInput(format!(
                "{}: campaign.json has no valid `{k}` (not a `cmt campaign` directory?)",
                dir.display()
            ))
        };
        if v["format"].as_str() != Some(FORMAT) {
            return Err(what("format"));
        }
        let shard = match &v["shard"] {
            Value::Null => None,
            Value::String(s) => Some(parse_shard(s).map_err(|_| what("shard"))?),
            _ => return Err(what("shard")),
        };
        Ok(Meta {
            base_name: v["base"]["name"]
                .as_str()
                .ok_or_else(|| what("base.name"))?
                .into(),
            base_hash: v["base"]["fnv1a64"]
                .as_str()
                .and_then(|h| u64::from_str_radix(h, 16).ok())
                .ok_or_else(|| what("base.fnv1a64"))?,
            dispersion: v["dispersion"]
                .as_str()
                .ok_or_else(|| what("dispersion"))?
                .into(),
            seed: v["seed"].as_u64().ok_or_else(|| what("seed"))?,
            n: v["n"].as_u64().ok_or_else(|| what("n"))?,
            shard,
            keep: v["keep"].as_u64().ok_or_else(|| what("keep"))? as usize,
        })
    }
}

fn case_name(i: u64) -> String {
    format!("case-{i:06}")
}

fn scenario_rel(i: u64) -> String {
    format!("scenarios/{}.toml", case_name(i))
}

fn run_rel(i: u64) -> String {
    format!("cases/{}", case_name(i))
}

/// The cases whose run directories are kept, with the worst lists.
struct Selection {
    worst_margin: Vec<(u64, f64)>,
    worst_spare: Vec<(u64, f64)>,
    /// (index, delay; `None` = expected but never rejoined)
    worst_rejoin: Vec<(u64, Option<f64>)>,
    failing: Vec<u64>,
    errors: Vec<u64>,
    /// A route exists (the oracle) but CMT did not rejoin.
    stranded: Vec<u64>,
}

impl Selection {
    fn new(ds: &[Digest], keep: usize) -> Selection {
        let mut m: Vec<(u64, f64)> = ds
            .iter()
            .filter_map(|d| d.min_hard_margin.map(|x| (d.index, x)))
            .collect();
        m.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        m.truncate(keep);
        let mut s: Vec<(u64, f64)> = ds
            .iter()
            .filter_map(|d| d.min_timed_spare.map(|x| (d.index, x)))
            .collect();
        s.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        s.truncate(keep);
        let mut r: Vec<(u64, Option<f64>)> = ds
            .iter()
            .filter(|d| !d.error && d.engaged && (d.expect_rejoin || d.rejoined))
            .map(|d| (d.index, if d.rejoined { d.rejoin_delay_s } else { None }))
            .collect();
        let key = |x: &Option<f64>| x.unwrap_or(f64::INFINITY);
        r.sort_by(|a, b| key(&b.1).total_cmp(&key(&a.1)).then(a.0.cmp(&b.0)));
        r.truncate(keep);
        Selection {
            worst_margin: m,
            worst_spare: s,
            worst_rejoin: r,
            failing: ds
                .iter()
                .filter(|d| !d.error && !d.ok)
                .map(|d| d.index)
                .collect(),
            errors: ds.iter().filter(|d| d.error).map(|d| d.index).collect(),
            stranded: ds.iter().filter(|d| stranded(d)).map(|d| d.index).collect(),
        }
    }

    /// Indices whose run directories are kept, ascending, unique.
    fn kept(&self) -> Vec<u64> {
        let mut k: Vec<u64> = self
            .worst_margin
            .iter()
            .map(|x| x.0)
            .chain(self.worst_spare.iter().map(|x| x.0))
            .chain(self.worst_rejoin.iter().map(|x| x.0))
            .chain(self.failing.iter().take(MAX_FAILING_KEPT).copied())
            .chain(self.stranded.iter().take(MAX_FAILING_KEPT).copied())
            .collect();
        k.sort_unstable();
        k.dedup();
        k
    }
}

/// A case where a route exists (the oracle says so) but CMT, engaged, did not rejoin.
fn stranded(d: &Digest) -> bool {
    !d.error && d.engaged && d.route_exists == Some(true) && !d.rejoined
}

/// The route section of campaign.json: the oracle's verdicts over the cases that expect a rejoin,
/// what became of the engaged ones, and how often the planner knew no route.
fn route_summary(ds: &[Digest], sel: &Selection, kept: &[u64]) -> Value {
    let count = |p: &dyn Fn(&Digest) -> bool| ds.iter().filter(|d| !d.error && p(d)).count() as u64;
    let engaged = |d: &Digest| d.engaged && d.expect_rejoin;
    let verdict = |v: Option<bool>| {
        json!({
            "engaged": count(&|d| engaged(d) && d.route_exists == v),
            "rejoined": count(&|d| engaged(d) && d.route_exists == v && d.rejoined),
            "demoted": count(&|d| engaged(d) && d.route_exists == v && d.demoted > 0),
        })
    };
    json!({
        "oracle": {
            "exists": count(&|d| d.expect_rejoin && d.route_exists == Some(true)),
            "none": count(&|d| d.expect_rejoin && d.route_exists == Some(false)),
            "undecided": count(&|d| d.expect_rejoin && d.route_exists.is_none()),
            "clearance_rad": oracle::ORACLE_CLEARANCE,
        },
        "exists": verdict(Some(true)),
        "none": verdict(Some(false)),
        "undecided": verdict(None),
        "not_rejoined_with_route": sel.stranded.len(),
        "not_rejoined_with_route_cases": sel.stranded.iter().map(|i| entry(*i, Value::Null, kept)).collect::<Vec<_>>(),
        "planner": {
            "cases_planned": count(&|d| d.route.planned > 0),
            "cases_with_stall": count(&|d| d.route.stalls > 0),
            "cases_with_no_route": count(&|d| d.route.no_route > 0),
            "cases_with_unknown": count(&|d| d.route.unknown > 0),
            "plans": ds.iter().map(|d| d.route.planned as u64).sum::<u64>(),
            "unknown_events": ds.iter().map(|d| d.route.unknown as u64).sum::<u64>(),
        },
    })
}

fn entry(i: u64, value: Value, kept: &[u64]) -> Value {
    json!({
        "index": i,
        "scenario": scenario_rel(i),
        "value": value,
        "run_dir": if kept.binary_search(&i).is_ok() { json!(run_rel(i)) } else { Value::Null },
    })
}

/// The deterministic part of campaign.json.
fn summarize(
    meta: &Meta,
    ds: &[Digest],
    records_failing: &[(u64, Vec<String>, Option<String>)],
) -> Value {
    let sel = Selection::new(ds, meta.keep);
    let kept = sel.kept();
    let n = ds.len() as u64;
    let count = |p: &dyn Fn(&Digest) -> bool| ds.iter().filter(|d| p(d)).count() as u64;
    let mut viol = serde_json::Map::new();
    for (i, k) in VIOLATION_KINDS.iter().enumerate() {
        viol.insert(
            k.to_string(),
            json!(count(&|d: &Digest| d.kinds & (1 << i) != 0)),
        );
    }
    let mut fam = serde_json::Map::new();
    for f in Family::ALL {
        fam.insert(
            f.as_str().into(),
            json!(count(&|d: &Digest| d.family == Some(f))),
        );
    }
    let mut cones = serde_json::Map::new();
    for k in 1..=10u8 {
        let c = count(&|d: &Digest| !d.error && d.n_avoid == k);
        if c > 0 {
            cones.insert(k.to_string(), json!(c));
        }
    }
    let ok_cases: Vec<&Digest> = ds.iter().filter(|d| !d.error).collect();
    let expected = count(&|d: &Digest| !d.error && d.engaged && d.expect_rejoin);
    let rejoined_expected =
        count(&|d: &Digest| !d.error && d.engaged && d.expect_rejoin && d.rejoined);
    let margins: Vec<f64> = ok_cases
        .iter()
        .filter_map(|d| d.min_hard_margin)
        .map(|x| x * 1e3)
        .collect();
    let engaged_margins: Vec<f64> = ok_cases
        .iter()
        .filter(|d| d.engaged)
        .filter_map(|d| d.min_hard_margin)
        .map(|x| x * 1e3)
        .collect();
    let spares: Vec<f64> = ok_cases.iter().filter_map(|d| d.min_timed_spare).collect();
    let fractions: Vec<f64> = ok_cases
        .iter()
        .filter_map(|d| d.max_timed_fraction)
        .collect();
    let delays: Vec<f64> = ok_cases.iter().filter_map(|d| d.rejoin_delay_s).collect();
    let demo_t: Vec<f64> = ok_cases.iter().filter_map(|d| d.first_demotion_s).collect();
    let rate: Vec<f64> = ok_cases.iter().map(|d| d.max_rate_ratio).collect();
    let accel: Vec<f64> = ok_cases.iter().map(|d| d.max_accel_ratio).collect();
    let avoid_t: Vec<f64> = ok_cases
        .iter()
        .filter(|d| d.engaged)
        .map(|d| d.avoidance_s)
        .collect();
    let ratio_edges = [0.5, 0.9, 0.99, 0.999, 1.0, 1.000000001];
    let mut out = meta.to_json();
    let o = out.as_object_mut().expect("object");
    o.insert(
        "cases".into(),
        json!({
            "run": n,
            "properties_ok": count(&|d: &Digest| !d.error && d.ok),
            "violating": sel.failing.len(),
            "errors": sel.errors.len(),
        }),
    );
    o.insert("violations".into(), Value::Object(viol));
    let mut by = serde_json::Map::new();
    for f in Family::ALL {
        let of = |d: &Digest| d.family == Some(f);
        by.insert(
            format!("family {}", f.as_str()),
            json!({"cases": count(&|d: &Digest| of(d)),
                   "violating": count(&|d: &Digest| of(d) && !d.error && !d.ok)}),
        );
    }
    for (name, rwa) in [("RWA", true), ("RCS", false)] {
        let of = |d: &Digest| !d.error && d.rwa == rwa;
        by.insert(
            format!("controller {name}"),
            json!({"cases": count(&|d: &Digest| of(d)), "violating": count(&|d: &Digest| of(d) && !d.ok)}),
        );
    }
    for (name, beyond) in [("within", false), ("beyond", true)] {
        let of = |d: &Digest| !d.error && d.beyond == beyond;
        by.insert(
            format!("ACM rates {name} the limits"),
            json!({"cases": count(&|d: &Digest| of(d)), "violating": count(&|d: &Digest| of(d) && !d.ok)}),
        );
    }
    for (name, timed) in [("without", false), ("with", true)] {
        let of = |d: &Digest| !d.error && (d.n_timed > 0) == timed;
        by.insert(
            format!("{name} a timed cone"),
            json!({"cases": count(&|d: &Digest| of(d)), "violating": count(&|d: &Digest| of(d) && !d.ok)}),
        );
    }
    o.insert("violating_by".into(), Value::Object(by));
    o.insert(
        "coverage".into(),
        json!({
            "families": fam,
            "controller": {"RWA": count(&|d: &Digest| !d.error && d.rwa),
                           "RCS": count(&|d: &Digest| !d.error && !d.rwa)},
            "avoid_cones": cones,
            "with_timed_cone": count(&|d: &Digest| !d.error && d.n_timed > 0),
            "with_sun_cone": count(&|d: &Digest| !d.error && d.n_sun > 0),
            "with_moving_vector": count(&|d: &Digest| !d.error && d.n_moving > 0),
            "acm_beyond_limits": count(&|d: &Digest| !d.error && d.beyond),
            "acm_parks_inside": count(&|d: &Digest| !d.error && d.parked),
            "engaged": count(&|d: &Digest| !d.error && d.engaged),
            "timed_cone_entered": count(&|d: &Digest| !d.error && d.timed_entered > 0),
        }),
    );
    o.insert(
        "rejoin".into(),
        json!({
            "engaged_with_legal_final_acm": expected,
            "rejoined": rejoined_expected,
            "rate": if expected > 0 { json!(rejoined_expected as f64 / expected as f64) } else { Value::Null },
            "not_rejoined": expected - rejoined_expected,
            "rejoined_while_acm_final_illegal_or_demoted":
                count(&|d: &Digest| !d.error && d.engaged && !d.expect_rejoin && d.rejoined),
        }),
    );
    o.insert("route".into(), route_summary(ds, &sel, &kept));
    o.insert(
        "distributions".into(),
        json!({
            "min_hard_margin_mrad": distribution(margins, &[0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0], "mrad"),
            "min_hard_margin_engaged_mrad": distribution(engaged_margins, &[0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0], "mrad"),
            "timed_spare_s": distribution(spares, &[0.0, 0.5, 1.0, 1.5, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0], "s"),
            "timed_fraction_of_T": distribution(fractions, &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0, 1.000000001], "1"),
            "rejoin_delay_s": distribution(delays, &[0.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1200.0], "s"),
            "avoidance_time_s": distribution(avoid_t, &[10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1200.0], "s"),
            "max_rate_ratio": distribution(rate, &ratio_edges, "1"),
            "max_accel_ratio": distribution(accel, &ratio_edges, "1"),
        }),
    );
    o.insert(
        "demotions".into(),
        json!({
            "cases": count(&|d: &Digest| !d.error && d.demoted > 0),
            "constraints": ds.iter().map(|d| d.demoted as u64).sum::<u64>(),
            "first_demotion_s": distribution(demo_t, &[120.0, 300.0, 600.0, 900.0, 1200.0, 1800.0], "s"),
        }),
    );
    o.insert(
        "worst".into(),
        json!({
            "min_hard_margin": sel.worst_margin.iter().map(|(i, x)| entry(*i, json!(x * 1e3), &kept)).collect::<Vec<_>>(),
            "min_hard_margin_unit": "mrad",
            "timed_spare": sel.worst_spare.iter().map(|(i, x)| entry(*i, json!(x), &kept)).collect::<Vec<_>>(),
            "timed_spare_unit": "s",
            "rejoin_delay": sel.worst_rejoin.iter().map(|(i, x)| entry(*i, json!(x), &kept)).collect::<Vec<_>>(),
            "rejoin_delay_unit": "s after ACM's end of slew; null = never rejoined although ACM's final attitude is legal",
        }),
    );
    o.insert(
        "failing".into(),
        json!(records_failing
            .iter()
            .map(|(i, kinds, err)| {
                let mut e = entry(*i, json!(kinds), &kept);
                if let Some(err) = err {
                    e["error"] = json!(err);
                }
                e
            })
            .collect::<Vec<_>>()),
    );
    o.insert("kept_run_dirs".into(), json!(kept.len()));
    out
}

// ---------------------------------------------------------------------------------------------------
// running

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
fn clean_out(out: &Path) -> Result<(), CampaignError> {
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
fn resimulate(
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

/// `cmt campaign …` (both forms).
pub fn main(a: &CampaignArgs) -> Result<Finished, CampaignError> {
    if a.args.first().map(|p| p.as_os_str() == "merge") == Some(true) {
        return merge(a);
    }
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
    let base_path = &a.args[0];
    let text = fs::read_to_string(base_path).map_err(|e| {
        CampaignError::BadInput(format!("{}: file: cannot read: {e}", base_path.display()))
    })?;
    let scenario = Scenario::from_str(&text, &base_path.display().to_string())
        .map_err(|e| CampaignError::BadInput(format!("error: base scenario: {e}")))?;
    let base = Base::new(text, scenario)
        .map_err(|e| CampaignError::BadInput(format!("{}: {e}", base_path.display())))?;
    run(a, &base, base_path, n, seed, shard, jobs)
}

#[allow(clippy::too_many_arguments)]
fn run(
    a: &CampaignArgs,
    base: &Base,
    base_path: &Path,
    n: u64,
    seed: u64,
    shard: Option<(u64, u64)>,
    jobs: usize,
) -> Result<Finished, CampaignError> {
    let t0 = Instant::now();
    let started = now_unix_s();
    let load_start = load_average();
    let out = &a.out;
    fs::create_dir_all(out.join("scenarios")).map_err(|e| io_err("cannot create", out, e))?;
    clean_out(out)?;
    let scratch = a.scratch.clone().unwrap_or_else(|| out.join(".scratch"));
    let scratch = if a.scratch.is_some() {
        scratch.join(format!("cmt-campaign-{}", std::process::id()))
    } else {
        scratch
    };
    fs::create_dir_all(&scratch).map_err(|e| io_err("cannot create", &scratch, e))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| CampaignError::Internal(format!("thread pool: {e}")))?;
    let (k, m) = shard.unwrap_or((0, 1));
    let count = if n > k { (n - k).div_ceil(m) } else { 0 };
    let meta = Meta {
        base_name: base.scenario.name.clone(),
        base_hash: base.hash,
        dispersion: gen::DISPERSION.into(),
        seed,
        n,
        shard,
        keep: a.keep,
    };
    let cases_path = out.join("cases.jsonl");
    let mut lines = BufWriter::new(
        fs::File::create(&cases_path).map_err(|e| io_err("cannot create", &cases_path, e))?,
    );
    let pb = progress(count);
    let lp = LogProgress {
        total: count,
        done: AtomicU64::new(0),
        start: Instant::now(),
        hidden: pb.is_hidden(),
    };
    if lp.hidden {
        eprintln!(
            "campaign: {count} cases of {} (seed {seed}{}) on {jobs} threads",
            base_path.display(),
            shard
                .map(|(k, m)| format!(", shard {k}/{m}"))
                .unwrap_or_default()
        );
    }
    let cx = RunCx {
        base,
        seed,
        out,
        scratch: &scratch,
    };
    let mut digests = Vec::with_capacity(count as usize);
    let mut failing = Vec::new();
    let batch = (BATCH_PER_THREAD * jobs) as u64;
    let mut pos = 0u64;
    while pos < count {
        let hi = (pos + batch).min(count);
        let recs: Vec<CaseRecord> = pool.install(|| {
            (pos..hi)
                .into_par_iter()
                .map(|p| {
                    let r = run_case(&cx, k + p * m);
                    pb.inc(1);
                    lp.inc();
                    r
                })
                .collect()
        });
        for r in recs {
            let line =
                serde_json::to_string(&r).map_err(|e| CampaignError::Internal(e.to_string()))?;
            writeln!(lines, "{line}").map_err(|e| io_err("cannot write", &cases_path, e))?;
            // statistics from the line as written, exactly as a merge reads it back
            let back: CaseRecord =
                serde_json::from_str(&line).map_err(|e| CampaignError::Internal(e.to_string()))?;
            let d = Digest::of(&back);
            if d.error || !d.ok {
                failing.push((
                    back.index,
                    back.result
                        .as_ref()
                        .map(|s| s.violations.clone())
                        .unwrap_or_default(),
                    back.error.clone(),
                ));
            }
            digests.push(d);
        }
        pos = hi;
    }
    pb.finish_and_clear();
    lines
        .flush()
        .map_err(|e| io_err("cannot write", &cases_path, e))?;
    drop(lines);
    let run_wall = t0.elapsed().as_secs_f64();
    // kept run directories: simulate again from the saved files and compare with the records
    let sel = Selection::new(&digests, a.keep);
    let kept = sel.kept();
    let kept_records = read_records_for(&cases_path, &kept)?;
    let t1 = Instant::now();
    let mismatches = pool.install(|| resimulate(out, &kept, &kept_records))?;
    let resim_wall = t1.elapsed().as_secs_f64();
    let _ = fs::remove_dir_all(&scratch);
    let undrawn = pool.install(|| draw_kept(out, &kept));
    let mut doc = summarize(&meta, &digests, &failing);
    doc["determinism"] = json!({"resimulated": kept.len(), "mismatches": mismatches});
    doc["pictures"] = pictures_doc(&kept, &undrawn);
    let run_info = json!({
        "started_unix_s": started,
        "wall_s": t0.elapsed().as_secs_f64(),
        "cases_wall_s": run_wall,
        "resimulate_wall_s": resim_wall,
        "cases_per_s": count as f64 / run_wall.max(1e-9),
        "jobs": jobs,
        "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "load_average_1min": {"start": load_start, "end": load_average()},
        "peak_rss_kib": peak_rss_kib(),
        "base_path": base_path.display().to_string(),
        "out": out.display().to_string(),
        "cmt_version": env!("CARGO_PKG_VERSION"),
    });
    doc["run_info"] = run_info;
    finish(out, &doc, &digests, mismatches.len() as u64)
}

/// Write campaign.json and CAMPAIGN.md; the outcome.
fn finish(
    out: &Path,
    doc: &Value,
    ds: &[Digest],
    mismatches: u64,
) -> Result<Finished, CampaignError> {
    let p = out.join("campaign.json");
    let text =
        serde_json::to_string_pretty(doc).map_err(|e| CampaignError::Internal(e.to_string()))?;
    fs::write(&p, text + "\n").map_err(|e| io_err("cannot write", &p, e))?;
    let p = out.join("CAMPAIGN.md");
    fs::write(&p, report::markdown(doc)).map_err(|e| io_err("cannot write", &p, e))?;
    let failed = ds.iter().filter(|d| !d.error && !d.ok).count() as u64;
    let errors = ds.iter().filter(|d| d.error).count() as u64;
    let v = &doc["violations"];
    let kinds: Vec<String> = VIOLATION_KINDS
        .iter()
        .map(|k| format!("{k} {}", v[*k]))
        .collect();
    let mut message = format!(
        "{} cases: {} kept every property, {failed} violated one, {errors} errors; violations: {}; \
         rejoin rate {}; {:.1} cases/s; {}",
        ds.len(),
        ds.len() as u64 - failed - errors,
        kinds.join(", "),
        doc["rejoin"]["rate"],
        doc["run_info"]["cases_per_s"].as_f64().unwrap_or(0.0),
        out.join("CAMPAIGN.md").display(),
    );
    if mismatches > 0 {
        message.push_str(&format!(
            "; {mismatches} kept case(s) gave a different result when simulated again (see determinism in campaign.json)"
        ));
    }
    Ok(Finished {
        cases: ds.len() as u64,
        failed,
        errors,
        mismatches,
        message,
    })
}

/// The results of the given cases, read back from a cases.jsonl (sorted `want`).
fn read_records_for(
    path: &Path,
    want: &[u64],
) -> Result<Vec<(u64, Option<SimResult>)>, CampaignError> {
    let f = fs::File::open(path).map_err(|e| io_err("cannot read", path, e))?;
    let mut out = Vec::new();
    for line in std::io::BufReader::new(f).lines() {
        let line = line.map_err(|e| io_err("cannot read", path, e))?;
        let r: CaseRecord = serde_json::from_str(&line)
            .map_err(|e| CampaignError::Internal(format!("{}: {e}", path.display())))?;
        if want.binary_search(&r.index).is_ok() {
            out.push((r.index, r.result));
        }
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------------
// merging

struct ShardReader {
    dir: PathBuf,
    lines: std::io::Lines<std::io::BufReader<fs::File>>,
    head: Option<(u64, String)>,
}

impl ShardReader {
    fn advance(&mut self) -> Result<(), CampaignError> {
        self.head = match self.lines.next() {
            None => None,
            Some(Err(e)) => return Err(io_err("cannot read", &self.dir.join("cases.jsonl"), e)),
            Some(Ok(l)) => {
                let v: Value = serde_json::from_str(&l).map_err(|e| {
                    CampaignError::BadInput(format!("{}/cases.jsonl: {e}", self.dir.display()))
                })?;
                let i = v["index"].as_u64().ok_or_else(|| {
                    CampaignError::BadInput(format!(
                        "{}/cases.jsonl: a line without index",
                        self.dir.display()
                    ))
                })?;
                Some((i, l))
            }
        };
        Ok(())
    }
}

fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    fs::create_dir_all(to)?;
    for e in fs::read_dir(from)? {
        let e = e?;
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()))?;
        } else {
            fs::copy(&p, to.join(e.file_name()))?;
        }
    }
    Ok(())
}

fn merge(a: &CampaignArgs) -> Result<Finished, CampaignError> {
    let t0 = Instant::now();
    let shards = &a.args[1..];
    if shards.is_empty() {
        return bad("cmt campaign merge: no shard directories given (cmt campaign merge --out DIR SHARD_DIR…)");
    }
    for (flag, given) in [
        ("--n", a.n.is_some()),
        ("--seed", a.seed.is_some()),
        ("--shard", a.shard.is_some()),
        ("--scratch", a.scratch.is_some()),
    ] {
        if given {
            return bad(format!(
                "cmt campaign merge: {flag} does not apply (the shards' campaign.json says it)"
            ));
        }
    }
    let out = &a.out;
    fs::create_dir_all(out.join("scenarios")).map_err(|e| io_err("cannot create", out, e))?;
    let out_c = fs::canonicalize(out).map_err(|e| io_err("cannot resolve", out, e))?;
    let mut metas = Vec::new();
    let mut infos = Vec::new();
    let mut shard_mismatches: Vec<u64> = Vec::new();
    for d in shards {
        let p = d.join("campaign.json");
        let text = fs::read_to_string(&p).map_err(|e| {
            CampaignError::BadInput(format!(
                "{}: cannot read ({e}); not a campaign directory?",
                p.display()
            ))
        })?;
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| CampaignError::BadInput(format!("{}: {e}", p.display())))?;
        let m = Meta::from_json(&v, d)?;
        if fs::canonicalize(d).ok().as_ref() == Some(&out_c) {
            return bad(format!(
                "cmt campaign merge: --out {} is one of the shard directories; merge into a new directory",
                out.display()
            ));
        }
        if let Some(first) = metas.first() {
            let f: &Meta = first;
            if (f.base_hash, &f.dispersion, f.seed, f.n, f.keep)
                != (m.base_hash, &m.dispersion, m.seed, m.n, m.keep)
            {
                return bad(format!(
                    "cmt campaign merge: {} is not from the same campaign as {} (base {:016x} vs {:016x}, \
                     dispersion {} vs {}, seed {} vs {}, n {} vs {}, keep {} vs {})",
                    d.display(),
                    shards[0].display(),
                    m.base_hash,
                    f.base_hash,
                    m.dispersion,
                    f.dispersion,
                    m.seed,
                    f.seed,
                    m.n,
                    f.n,
                    m.keep,
                    f.keep
                ));
            }
        }
        shard_mismatches.extend(
            v["determinism"]["mismatches"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|x| x.as_u64()),
        );
        infos.push(
            json!({"dir": d.display().to_string(), "shard": v["shard"], "run_info": v["run_info"]}),
        );
        metas.push(m);
    }
    let mut meta = metas[0].clone();
    meta.shard = None;
    clean_out(out)?;
    // k-way merge of the shards' cases.jsonl (each sorted by index)
    let mut readers = Vec::new();
    for d in shards {
        let p = d.join("cases.jsonl");
        let f = fs::File::open(&p)
            .map_err(|e| CampaignError::BadInput(format!("{}: cannot read ({e})", p.display())))?;
        let mut r = ShardReader {
            dir: d.clone(),
            lines: std::io::BufReader::new(f).lines(),
            head: None,
        };
        r.advance()?;
        readers.push(r);
    }
    let cases_path = out.join("cases.jsonl");
    let mut w = BufWriter::new(
        fs::File::create(&cases_path).map_err(|e| io_err("cannot create", &cases_path, e))?,
    );
    let mut digests = Vec::with_capacity(meta.n as usize);
    let mut failing = Vec::new();
    let mut source_of = Vec::with_capacity(meta.n as usize);
    let mut expect = 0u64;
    while let Some(ri) = (0..readers.len())
        .filter(|&i| readers[i].head.is_some())
        .min_by_key(|&i| readers[i].head.as_ref().map(|h| h.0))
    {
        let (idx, line) = readers[ri].head.take().expect("head");
        if idx != expect {
            return bad(if idx < expect {
                format!(
                    "cmt campaign merge: case {idx} appears twice (again in {})",
                    readers[ri].dir.display()
                )
            } else {
                format!(
                    "cmt campaign merge: case {expect} is in none of the shards given (next is {idx}); \
                     are all M shards there?"
                )
            });
        }
        expect += 1;
        writeln!(w, "{line}").map_err(|e| io_err("cannot write", &cases_path, e))?;
        let r: CaseRecord = serde_json::from_str(&line).map_err(|e| {
            CampaignError::BadInput(format!(
                "{}/cases.jsonl: case {idx}: {e}",
                readers[ri].dir.display()
            ))
        })?;
        let d = Digest::of(&r);
        if d.error || !d.ok {
            failing.push((
                r.index,
                r.result
                    .as_ref()
                    .map(|s| s.violations.clone())
                    .unwrap_or_default(),
                r.error.clone(),
            ));
        }
        digests.push(d);
        source_of.push(ri as u8);
        readers[ri].advance()?;
    }
    if expect != meta.n {
        return bad(format!(
            "cmt campaign merge: the shards hold cases 0..{expect} of {}; case {expect} and later are missing",
            meta.n
        ));
    }
    w.flush()
        .map_err(|e| io_err("cannot write", &cases_path, e))?;
    drop(w);
    // scenario files
    for d in shards {
        let sd = d.join("scenarios");
        let rd = fs::read_dir(&sd)
            .map_err(|e| CampaignError::BadInput(format!("{}: {e}", sd.display())))?;
        for e in rd.flatten() {
            let name = e.file_name();
            if name.to_string_lossy().starts_with("case-") {
                let to = out.join("scenarios").join(&name);
                fs::copy(e.path(), &to).map_err(|er| io_err("cannot copy to", &to, er))?;
            }
        }
    }
    // kept run directories: copied from the shard that has them, else simulated again
    let sel = Selection::new(&digests, meta.keep);
    let kept = sel.kept();
    let mut missing = Vec::new();
    for &i in &kept {
        let from = shards[source_of[i as usize] as usize].join(run_rel(i));
        let to = out.join(run_rel(i));
        if from.join("summary.json").exists() {
            copy_dir(&from, &to).map_err(|e| io_err("cannot copy", &from, e))?;
        } else {
            missing.push(i);
        }
    }
    // a shard's own re-simulation found these different; keep reporting the ones still kept
    let mut mismatches: Vec<u64> = shard_mismatches
        .into_iter()
        .filter(|i| kept.binary_search(i).is_ok())
        .collect();
    if !missing.is_empty() {
        let recs = read_records_for(&cases_path, &missing)?;
        mismatches.extend(resimulate(out, &missing, &recs)?);
    }
    mismatches.sort_unstable();
    mismatches.dedup();
    let undrawn = draw_kept(out, &kept);
    let mut doc = summarize(&meta, &digests, &failing);
    doc["determinism"] = json!({"resimulated": kept.len(), "mismatches": mismatches});
    doc["pictures"] = pictures_doc(&kept, &undrawn);
    let total_cases_wall: f64 = infos
        .iter()
        .filter_map(|i| i["run_info"]["cases_wall_s"].as_f64())
        .sum();
    doc["run_info"] = json!({
        "merged_from": infos,
        "merge_wall_s": t0.elapsed().as_secs_f64(),
        "cases_per_s": if total_cases_wall > 0.0 { json!(meta.n as f64 / total_cases_wall) } else { Value::Null },
        "cases_per_s_note": "cases / sum of the shards' case wall times (per-process throughput)",
        "peak_rss_kib": infos.iter().filter_map(|i| i["run_info"]["peak_rss_kib"].as_u64()).max(),
        "out": out.display().to_string(),
        "cmt_version": env!("CARGO_PKG_VERSION"),
    });
    finish(out, &doc, &digests, mismatches.len() as u64)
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

    #[test]
    fn percentiles_are_nearest_rank() {
        let xs: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        let d = distribution(xs, &[10.0, 50.0], "1");
        assert_eq!(d["min"], json!(1.0));
        assert_eq!(d["p1"], json!(1.0));
        assert_eq!(d["p50"], json!(50.0));
        assert_eq!(d["p95"], json!(95.0));
        assert_eq!(d["max"], json!(100.0));
        assert_eq!(d["histogram"]["counts"], json!([9, 40, 51]));
        let e = distribution(vec![], &[1.0], "1");
        assert_eq!(e["count"], json!(0));
        assert!(e["p50"].is_null());
    }
}
