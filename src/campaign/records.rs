//! What a campaign records per case: the lines of `cases.jsonl` ([`CaseRecord`], with the run's
//! [`SimResult`] read from its `summary.json`), the file names inside a campaign directory, and the
//! per-case [`Digest`] the statistics are computed from.

use std::fs;
use std::io::BufRead;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::gen::{self, Case, Family};
use super::{io_err, oracle, CampaignError};
use crate::scenario::Scenario;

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
    pub(super) fn from_case(c: &Case, scenario: String) -> CaseRecord {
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

    pub(super) fn failed_generation(
        index: u64,
        seed: u64,
        scenario: String,
        why: String,
    ) -> CaseRecord {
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

    pub(super) fn set_result(&mut self, r: SimResult) {
        self.rejoin_delay_s = match (r.engaged, r.rejoin_time_s) {
            (true, Some(t)) => Some(t - self.acm_slew_end_s),
            _ => None,
        };
        self.result = Some(r);
    }
}

// ---------------------------------------------------------------------------------------------------
// file names inside a campaign directory

fn case_name(i: u64) -> String {
    format!("case-{i:06}")
}

pub(super) fn scenario_rel(i: u64) -> String {
    format!("scenarios/{}.toml", case_name(i))
}

pub(super) fn run_rel(i: u64) -> String {
    format!("cases/{}", case_name(i))
}

/// The results of the given cases, read back from a cases.jsonl (sorted `want`).
pub(super) fn read_records_for(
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
// summary.json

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
    let cons = constraint_records(&s, sc);
    let rate = f(&s["max_rate_ratio"]).unwrap_or(f64::NAN);
    let accel = f(&s["max_accel_ratio"]).unwrap_or(f64::NAN);
    let pm = s["passthrough_mismatches"].as_u64().unwrap_or(0);
    let overdue = s["rejoin_overdue"].as_bool().unwrap_or(false);
    let intervals = avoidance_intervals(&s);
    Ok(SimResult {
        properties_ok: ok,
        violations: violations(ok, &cons, rate, accel, pm, overdue),
        engaged: !intervals.is_empty(),
        avoidance_s: intervals.iter().map(|(a, b)| b - a).sum(),
        rejoin_time_s: f(&s["rejoin_time_s"]),
        max_rate_ratio: rate,
        max_accel_ratio: accel,
        passthrough_mismatches: pm,
        rejoin_overdue: overdue,
        constraints: cons,
        route: route_events(&s["route"]),
    })
}

/// The scenario's constraints, each with what summary.json says of it.
fn constraint_records(s: &Value, sc: &Scenario) -> Vec<ConsRecord> {
    sc.constraints
        .iter()
        .map(|e| {
            let name = e.name.as_str();
            let c = &s["constraints"][name];
            ConsRecord {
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
            }
        })
        .collect()
}

/// The [`VIOLATION_KINDS`] of a run, in that order; `unclassified` when the recorder says a property
/// failed but none of the others explains it.
fn violations(
    ok: bool,
    cons: &[ConsRecord],
    rate: f64,
    accel: f64,
    passthrough_mismatches: u64,
    overdue: bool,
) -> Vec<String> {
    let mut kinds = [false; 7];
    for rec in cons.iter().filter(|c| c.violated) {
        kinds[if rec.max_time_s == 0.0 { 0 } else { 1 }] = true;
    }
    kinds[2] = rate.is_nan() || rate > 1.0 + 1e-9;
    kinds[3] = accel.is_nan() || accel > 1.0 + 1e-9;
    kinds[4] = passthrough_mismatches > 0;
    kinds[5] = overdue;
    if !ok && !kinds[..6].iter().any(|&k| k) {
        kinds[6] = true;
    }
    VIOLATION_KINDS
        .iter()
        .zip(kinds)
        .filter(|(_, k)| *k)
        .map(|(n, _)| n.to_string())
        .collect()
}

/// summary.json's `avoidance_intervals` as (start, end) pairs, s.
fn avoidance_intervals(s: &Value) -> Vec<(f64, f64)> {
    s["avoidance_intervals"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|iv| Some((f(&iv[0])?, f(&iv[1])?)))
                .collect()
        })
        .unwrap_or_default()
}

/// summary.json's `route` counters.
fn route_events(r: &Value) -> RouteEvents {
    let n = |k: &str| r[k].as_u64().unwrap_or(0) as u32;
    RouteEvents {
        planned: n("planned"),
        stalls: n("stalls"),
        no_route: n("no_route"),
        unknown: n("unknown"),
    }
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
        let mut d = Digest::of_facts(r);
        if let Some(s) = &r.result {
            d.add_result(s);
        }
        d
    }

    /// What the generator says of the case; the result fields empty.
    fn of_facts(r: &CaseRecord) -> Digest {
        Digest {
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
        }
    }

    fn add_result(&mut self, s: &SimResult) {
        self.route = s.route;
        self.ok = s.properties_ok;
        for (i, k) in VIOLATION_KINDS.iter().enumerate() {
            if s.violations.iter().any(|v| v == k) {
                self.kinds |= 1 << i;
            }
        }
        self.engaged = s.engaged;
        self.rejoined = s.rejoin_time_s.is_some();
        self.max_rate_ratio = s.max_rate_ratio;
        self.max_accel_ratio = s.max_accel_ratio;
        self.avoidance_s = s.avoidance_s;
        for c in &s.constraints {
            self.add_constraint(c);
        }
    }

    /// Demotions over every constraint; margins and time inside over the AVOID ones.
    fn add_constraint(&mut self, c: &ConsRecord) {
        if let Some(t) = c.demoted_at_s {
            self.demoted += 1;
            self.first_demotion_s = min_some(self.first_demotion_s, t);
        }
        if c.ctype != "AVOID" {
            return;
        }
        if c.max_time_s == 0.0 {
            if let Some(m) = c.min_margin_rad {
                self.min_hard_margin = min_some(self.min_hard_margin, m);
            }
        } else if c.max_time_inside_s > 0.0 {
            self.timed_entered += 1;
            self.min_timed_spare =
                min_some(self.min_timed_spare, c.max_time_s - c.max_time_inside_s);
            let fr = c.max_time_inside_s / c.max_time_s;
            self.max_timed_fraction = Some(self.max_timed_fraction.map_or(fr, |a: f64| a.max(fr)));
        }
    }
}

fn min_some(a: Option<f64>, b: f64) -> Option<f64> {
    Some(a.map_or(b, |a| a.min(b)))
}
