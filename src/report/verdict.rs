//! The report's first section: the SPEC §8 properties verdict of summary.json and the checks it
//! rests on.

use std::fmt::{self, Write as _};

use serde_json::{Map, Value};

use super::html::{esc, jf, misses};
use crate::plot::fmt_num;

/// One row of the checks table.
struct Check {
    what: String,
    good: bool,
    detail: String,
}

impl Check {
    fn new(what: &str, good: bool, detail: String) -> Check {
        Check {
            what: what.into(),
            good,
            detail,
        }
    }
}

/// The verdict banner, then a table of each property's check.
pub(super) fn verdict(h: &mut String, s: &Value) -> fmt::Result {
    let ok = s.get("properties_ok").and_then(|v| v.as_bool());
    let (cls, text) = match ok {
        Some(true) => (
            "ok",
            "PROPERTIES OK: every checked SPEC §8 property held".to_string(),
        ),
        Some(false) => (
            "bad",
            "PROPERTY VIOLATED: a SPEC §8 property did not hold (see below)".to_string(),
        ),
        None => (
            "bad",
            "NO VERDICT: summary.json is missing or has no properties_ok".to_string(),
        ),
    };
    writeln!(h, "<h2 id=\"properties\">Properties</h2>")?;
    writeln!(
        h,
        "<div id=\"verdict\" class=\"verdict {cls}\" data-properties-ok=\"{}\">{}</div>",
        ok.map_or("unknown".into(), |b| b.to_string()),
        esc(&text)
    )?;
    writeln!(
        h,
        "<table id=\"property-checks\">\n<tr><th>check</th><th>result</th><th>detail</th></tr>"
    )?;
    for c in checks(s) {
        writeln!(
            h,
            "<tr><td>{}</td><td class=\"{}\">{}</td><td>{}</td></tr>",
            esc(&c.what),
            if c.good { "okc" } else { "badc" },
            match (c.good, c.what.starts_with("deadline")) {
                (true, _) => "ok",
                (false, true) => "missed",
                (false, false) => "NOT OK",
            },
            esc(&c.detail)
        )?;
    }
    writeln!(h, "</table>")
}

/// The checks of properties 1–5 from summary.json, and the deadline misses of a `cmt run`.
fn checks(s: &Value) -> Vec<Check> {
    let cons = s.get("constraints").and_then(|c| c.as_object());
    let hard = violated(cons, |t| t == 0.0);
    let timed = violated(cons, |t| t > 0.0);
    let mut checks = vec![
        cone_check(
            "1. hard AVOID cones never entered",
            &hard,
            "no hard AVOID cone entered",
            "entered",
        ),
        cone_check(
            "2. timed AVOID cones within T",
            &timed,
            "no timed limit exceeded",
            "exceeded",
        ),
    ];
    let rr = jf(s.get("max_rate_ratio")).unwrap_or(f64::NAN);
    let ar = jf(s.get("max_accel_ratio")).unwrap_or(f64::NAN);
    checks.push(Check::new(
        "3. rate and acceleration inside their ellipsoids",
        rr <= 1.0 + 1e-9 && ar <= 1.0 + 1e-9,
        format!("max rate ratio {rr}, max accel ratio {ar}"),
    ));
    let pm = jf(s.get("passthrough_mismatches")).unwrap_or(0.0);
    checks.push(Check::new(
        "4. PASS rows equal ACM's command",
        pm == 0.0,
        format!("{} mismatching rows", fmt_num(pm)),
    ));
    checks.push(rejoin_check(s));
    if let Some(d) = s.get("deadline_misses") {
        let n = jf(d.get("detect")).unwrap_or(0.0) + jf(d.get("avoid")).unwrap_or(0.0);
        checks.push(Check::new(
            "deadline misses (reported, not a §8 property)",
            n == 0.0,
            misses(d),
        ));
    }
    checks
}

/// A property of cones: good when no constraint is in `broken`, else they are listed after `verb`.
fn cone_check(what: &str, broken: &[String], fine: &str, verb: &str) -> Check {
    let detail = if broken.is_empty() {
        fine.to_string()
    } else {
        format!("{verb}: {}", broken.join(", "))
    };
    Check::new(what, broken.is_empty(), detail)
}

/// The violated constraints whose `max_time_s` (0 when absent) satisfies `rule`.
fn violated(cons: Option<&Map<String, Value>>, rule: fn(f64) -> bool) -> Vec<String> {
    cons.map(|m| {
        m.iter()
            .filter(|(_, v)| rule(jf(v.get("max_time_s")).unwrap_or(0.0)))
            .filter(|(_, v)| v.get("violated").and_then(|b| b.as_bool()) == Some(true))
            .map(|(k, _)| k.clone())
            .collect()
    })
    .unwrap_or_default()
}

/// Property 5: CMT rejoined ACM's command in bounded time once it was legal again.
fn rejoin_check(s: &Value) -> Check {
    let overdue = s.get("rejoin_overdue").and_then(|v| v.as_bool()) == Some(true);
    Check::new(
        "5. rejoin in bounded time",
        !overdue,
        match jf(s.get("rejoin_time_s")) {
            Some(t) => format!("rejoined at {} s", fmt_num(t)),
            None if overdue => "stayed engaged too long while ACM's command was legal".into(),
            None => "no rejoin recorded (never engaged, or engaged at the end)".into(),
        },
    )
}
