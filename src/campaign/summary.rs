//! The statistics of a campaign: campaign.json (without its `run_info`) from the per-case
//! [`Digest`]s, the cases whose run directories are kept, and the two files written at the end.

use std::fs;
use std::path::Path;

use serde_json::{json, Value};

use super::gen::Family;
use super::records::{run_rel, scenario_rel, CaseRecord, Digest, VIOLATION_KINDS};
use super::run::parse_shard;
use super::{io_err, oracle, report, CampaignError, Finished, FORMAT, MAX_FAILING_KEPT};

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
    pub(super) fn to_json(&self) -> Value {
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

    pub(super) fn from_json(v: &Value, dir: &Path) -> Result<Meta, CampaignError> {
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

/// What the statistics keep of the cases read so far, in index order: every digest, and the
/// violations or error of each failing case.
#[derive(Debug, Default)]
pub(super) struct Tally {
    pub digests: Vec<Digest>,
    pub failing: Vec<(u64, Vec<String>, Option<String>)>,
}

impl Tally {
    pub(super) fn with_capacity(n: usize) -> Tally {
        Tally {
            digests: Vec::with_capacity(n),
            failing: Vec::new(),
        }
    }

    pub(super) fn add(&mut self, r: &CaseRecord) {
        let d = Digest::of(r);
        if d.error || !d.ok {
            self.failing.push((
                r.index,
                r.result
                    .as_ref()
                    .map(|s| s.violations.clone())
                    .unwrap_or_default(),
                r.error.clone(),
            ));
        }
        self.digests.push(d);
    }
}

/// The cases whose run directories are kept, with the worst lists.
pub(super) struct Selection {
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
    pub(super) fn new(ds: &[Digest], keep: usize) -> Selection {
        let mut r: Vec<(u64, Option<f64>)> = ds
            .iter()
            .filter(|d| !d.error && d.engaged && (d.expect_rejoin || d.rejoined))
            .map(|d| (d.index, if d.rejoined { d.rejoin_delay_s } else { None }))
            .collect();
        let key = |x: &Option<f64>| x.unwrap_or(f64::INFINITY);
        r.sort_by(|a, b| key(&b.1).total_cmp(&key(&a.1)).then(a.0.cmp(&b.0)));
        r.truncate(keep);
        Selection {
            worst_margin: lowest(ds, |d| d.min_hard_margin, keep),
            worst_spare: lowest(ds, |d| d.min_timed_spare, keep),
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
    pub(super) fn kept(&self) -> Vec<u64> {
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

/// The `keep` cases with the smallest `value` (ties by index).
fn lowest(ds: &[Digest], value: impl Fn(&Digest) -> Option<f64>, keep: usize) -> Vec<(u64, f64)> {
    let mut v: Vec<(u64, f64)> = ds
        .iter()
        .filter_map(|d| value(d).map(|x| (d.index, x)))
        .collect();
    v.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    v.truncate(keep);
    v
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

fn count(ds: &[Digest], p: impl Fn(&Digest) -> bool) -> u64 {
    ds.iter().filter(|d| p(d)).count() as u64
}

/// campaign.json without its `run_info`: the statistics, the re-simulation check of the kept cases
/// (`mismatches`: those that differed) and the `pictures` drawn into their run directories.
pub(super) fn document(
    meta: &Meta,
    tally: &Tally,
    kept: &[u64],
    mismatches: &[u64],
    pictures: Value,
) -> Value {
    let mut doc = summarize(meta, &tally.digests, &tally.failing);
    doc["determinism"] = json!({"resimulated": kept.len(), "mismatches": mismatches});
    doc["pictures"] = pictures;
    doc
}

/// The deterministic part of campaign.json.
fn summarize(
    meta: &Meta,
    ds: &[Digest],
    records_failing: &[(u64, Vec<String>, Option<String>)],
) -> Value {
    let sel = Selection::new(ds, meta.keep);
    let kept = sel.kept();
    let mut out = meta.to_json();
    let o = out.as_object_mut().expect("object");
    o.insert(
        "cases".into(),
        json!({
            "run": ds.len() as u64,
            "properties_ok": count(ds, |d| !d.error && d.ok),
            "violating": sel.failing.len(),
            "errors": sel.errors.len(),
        }),
    );
    o.insert("violations".into(), violations(ds));
    o.insert("violating_by".into(), violating_by(ds));
    o.insert("coverage".into(), coverage(ds));
    o.insert("rejoin".into(), rejoin(ds));
    o.insert("route".into(), route_summary(ds, &sel, &kept));
    o.insert("distributions".into(), distributions(ds));
    o.insert("demotions".into(), demotions(ds));
    o.insert("worst".into(), worst(&sel, &kept));
    o.insert("failing".into(), failing(records_failing, &kept));
    o.insert("kept_run_dirs".into(), json!(kept.len()));
    out
}

/// Cases per violation kind.
fn violations(ds: &[Digest]) -> Value {
    let mut viol = serde_json::Map::new();
    for (i, k) in VIOLATION_KINDS.iter().enumerate() {
        viol.insert(k.to_string(), json!(count(ds, |d| d.kinds & (1 << i) != 0)));
    }
    Value::Object(viol)
}

/// Cases and violating cases per family, controller, ACM rates and timed cone.
fn violating_by(ds: &[Digest]) -> Value {
    let row = |of: &dyn Fn(&Digest) -> bool| {
        let violating = count(ds, |d| of(d) && !d.error && !d.ok);
        json!({"cases": count(ds, of), "violating": violating})
    };
    let mut by = serde_json::Map::new();
    for f in Family::ALL {
        by.insert(
            format!("family {}", f.as_str()),
            row(&|d| d.family == Some(f)),
        );
    }
    for (name, rwa) in [("RWA", true), ("RCS", false)] {
        by.insert(
            format!("controller {name}"),
            row(&|d| !d.error && d.rwa == rwa),
        );
    }
    for (name, beyond) in [("within", false), ("beyond", true)] {
        by.insert(
            format!("ACM rates {name} the limits"),
            row(&|d| !d.error && d.beyond == beyond),
        );
    }
    for (name, timed) in [("without", false), ("with", true)] {
        by.insert(
            format!("{name} a timed cone"),
            row(&|d| !d.error && (d.n_timed > 0) == timed),
        );
    }
    Value::Object(by)
}

/// How many cases drew each feature of the dispersion.
fn coverage(ds: &[Digest]) -> Value {
    let mut fam = serde_json::Map::new();
    for f in Family::ALL {
        fam.insert(f.as_str().into(), json!(count(ds, |d| d.family == Some(f))));
    }
    let mut cones = serde_json::Map::new();
    for k in 1..=10u8 {
        let c = count(ds, |d| !d.error && d.n_avoid == k);
        if c > 0 {
            cones.insert(k.to_string(), json!(c));
        }
    }
    let ok = |p: &dyn Fn(&Digest) -> bool| count(ds, |d| !d.error && p(d));
    json!({
        "families": fam,
        "controller": {"RWA": ok(&|d| d.rwa), "RCS": ok(&|d| !d.rwa)},
        "avoid_cones": cones,
        "with_timed_cone": ok(&|d| d.n_timed > 0),
        "with_sun_cone": ok(&|d| d.n_sun > 0),
        "with_moving_vector": ok(&|d| d.n_moving > 0),
        "acm_beyond_limits": ok(&|d| d.beyond),
        "acm_parks_inside": ok(&|d| d.parked),
        "engaged": ok(&|d| d.engaged),
        "timed_cone_entered": ok(&|d| d.timed_entered > 0),
    })
}

/// The rejoin rate over the engaged cases whose final ACM attitude is legal.
fn rejoin(ds: &[Digest]) -> Value {
    let expected = count(ds, |d| !d.error && d.engaged && d.expect_rejoin);
    let rejoined = count(ds, |d| {
        !d.error && d.engaged && d.expect_rejoin && d.rejoined
    });
    json!({
        "engaged_with_legal_final_acm": expected,
        "rejoined": rejoined,
        "rate": if expected > 0 { json!(rejoined as f64 / expected as f64) } else { Value::Null },
        "not_rejoined": expected - rejoined,
        "rejoined_while_acm_final_illegal_or_demoted":
            count(ds, |d| !d.error && d.engaged && !d.expect_rejoin && d.rejoined),
    })
}

/// Percentiles and histograms over the cases that ran.
fn distributions(ds: &[Digest]) -> Value {
    let ok_cases: Vec<&Digest> = ds.iter().filter(|d| !d.error).collect();
    let of = |x: &dyn Fn(&Digest) -> Option<f64>| -> Vec<f64> {
        ok_cases.iter().filter_map(|d| x(d)).collect()
    };
    let margins = of(&|d| d.min_hard_margin.map(|x| x * 1e3));
    let engaged_margins = of(&|d| d.min_hard_margin.filter(|_| d.engaged).map(|x| x * 1e3));
    let margin_edges = [
        0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0,
    ];
    let ratio_edges = [0.5, 0.9, 0.99, 0.999, 1.0, 1.000000001];
    json!({
        "min_hard_margin_mrad": distribution(margins, &margin_edges, "mrad"),
        "min_hard_margin_engaged_mrad": distribution(engaged_margins, &margin_edges, "mrad"),
        "timed_spare_s": distribution(of(&|d| d.min_timed_spare), &[0.0, 0.5, 1.0, 1.5, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0], "s"),
        "timed_fraction_of_T": distribution(of(&|d| d.max_timed_fraction), &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0, 1.000000001], "1"),
        "rejoin_delay_s": distribution(of(&|d| d.rejoin_delay_s), &[0.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1200.0], "s"),
        "avoidance_time_s": distribution(of(&|d| d.engaged.then_some(d.avoidance_s)), &[10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1200.0], "s"),
        "max_rate_ratio": distribution(of(&|d| Some(d.max_rate_ratio)), &ratio_edges, "1"),
        "max_accel_ratio": distribution(of(&|d| Some(d.max_accel_ratio)), &ratio_edges, "1"),
    })
}

/// Demoted constraints, and when the first demotion of a case came.
fn demotions(ds: &[Digest]) -> Value {
    let first: Vec<f64> = ds
        .iter()
        .filter(|d| !d.error)
        .filter_map(|d| d.first_demotion_s)
        .collect();
    json!({
        "cases": count(ds, |d| !d.error && d.demoted > 0),
        "constraints": ds.iter().map(|d| d.demoted as u64).sum::<u64>(),
        "first_demotion_s": distribution(first, &[120.0, 300.0, 600.0, 900.0, 1200.0, 1800.0], "s"),
    })
}

/// The worst cases per metric.
fn worst(sel: &Selection, kept: &[u64]) -> Value {
    json!({
        "min_hard_margin": sel.worst_margin.iter().map(|(i, x)| entry(*i, json!(x * 1e3), kept)).collect::<Vec<_>>(),
        "min_hard_margin_unit": "mrad",
        "timed_spare": sel.worst_spare.iter().map(|(i, x)| entry(*i, json!(x), kept)).collect::<Vec<_>>(),
        "timed_spare_unit": "s",
        "rejoin_delay": sel.worst_rejoin.iter().map(|(i, x)| entry(*i, json!(x), kept)).collect::<Vec<_>>(),
        "rejoin_delay_unit": "s after ACM's end of slew; null = never rejoined although ACM's final attitude is legal",
    })
}

/// Every failing case with its violation kinds (and error, if any).
fn failing(records_failing: &[(u64, Vec<String>, Option<String>)], kept: &[u64]) -> Value {
    json!(records_failing
        .iter()
        .map(|(i, kinds, err)| {
            let mut e = entry(*i, json!(kinds), kept);
            if let Some(err) = err {
                e["error"] = json!(err);
            }
            e
        })
        .collect::<Vec<_>>())
}

/// Write campaign.json and CAMPAIGN.md; the outcome.
pub(super) fn finish(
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

#[cfg(test)]
mod tests {
    use super::*;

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
