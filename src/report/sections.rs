//! The report's sections after the verdict: the run summary, the constraints, task timing, the
//! pictures, the events and every field of summary.json.

use std::fmt::{self, Write as _};

use serde_json::Value;

use super::html::{esc, jf, json_table, misses, show};
use crate::plot::{fmt_num, Run};

/// Most events listed in the table (the rest are counted).
const MAX_EVENTS: usize = 5000;

/// A picture as the page embeds it.
pub(super) struct Figure {
    pub(super) file: String,
    pub(super) title: String,
    pub(super) width: u32,
    pub(super) height: u32,
    /// The PNG file, base64.
    pub(super) base64: String,
}

/// The summary table: the run's figures from summary.json.
pub(super) fn summary(h: &mut String, s: &Value) -> fmt::Result {
    writeln!(h, "<h2 id=\"summary-h\">Summary</h2>")?;
    writeln!(h, "<table id=\"summary\">")?;
    let mut rows = vec![
        ("scenario", show(s.get("scenario"))),
        ("duration", format!("{} s", show(s.get("duration_s")))),
    ];
    if let Some(c) = s.get("cycles") {
        rows.push((
            "cycles",
            format!(
                "detect {}, avoid {}, rows {}, gaps {}",
                show(c.get("detect")),
                show(c.get("avoid")),
                show(c.get("rows")),
                show(c.get("gaps"))
            ),
        ));
    }
    // ratios at full precision: the property is "at most 1 (+1e-9 rounding)"
    let raw = |v: Option<&Value>| v.map_or("–".to_string(), |v| v.to_string());
    rows.push(("max rate ratio", raw(s.get("max_rate_ratio"))));
    rows.push(("max accel ratio", raw(s.get("max_accel_ratio"))));
    rows.push((
        "rejoin time",
        match jf(s.get("rejoin_time_s")) {
            Some(t) => format!("{} s", fmt_num(t)),
            None => "– (never engaged, or still engaged at the end)".into(),
        },
    ));
    rows.push(("avoidance intervals", intervals(s)));
    rows.extend(testbed_rows(s));
    for (k, v) in rows {
        writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v))?;
    }
    writeln!(h, "</table>")
}

/// The avoidance intervals, `a – b s` each.
fn intervals(s: &Value) -> String {
    s.get("avoidance_intervals")
        .and_then(|v| v.as_array())
        .map(|a| {
            if a.is_empty() {
                "none".to_string()
            } else {
                a.iter()
                    .map(|iv| format!("{} – {} s", show(iv.get(0)), show(iv.get(1))))
                    .collect::<Vec<_>>()
                    .join("; ")
            }
        })
        .unwrap_or_else(|| "–".into())
}

/// The summary rows after the intervals: deadline misses (`cmt run`), pass-through mismatches,
/// transport, speed (`cmt run`), events.
fn testbed_rows(s: &Value) -> Vec<(&'static str, String)> {
    let mut rows = Vec::new();
    if let Some(d) = s.get("deadline_misses") {
        rows.push(("deadline misses", misses(d)));
    }
    rows.push((
        "passthrough mismatches",
        show(s.get("passthrough_mismatches")),
    ));
    rows.push(("transport", show(s.get("transport"))));
    if s.get("speed").is_some() {
        rows.push(("speed", format!("{}×", show(s.get("speed")))));
    }
    if let Some(e) = s.get("events") {
        rows.push((
            "events",
            format!(
                "{} written, {} dropped",
                show(e.get("written")),
                show(e.get("dropped"))
            ),
        ));
    }
    rows
}

/// The constraints table: the telemetry's constraints, then any more summary.json names.
pub(super) fn constraints(h: &mut String, run: &Run, s: &Value) -> fmt::Result {
    writeln!(h, "<h2 id=\"constraints-h\">Constraints</h2>")?;
    writeln!(
        h,
        "<table id=\"constraints\">\n<tr><th>name</th><th>celestial</th><th>body</th><th>type</th>\
         <th>Θ (deg)</th><th>T (s)</th><th>min separation (deg)</th><th>min margin (mrad)</th>\
         <th>max time inside (s)</th><th>demoted at (s)</th><th>rule broken</th><th>violated</th></tr>"
    )?;
    let sc_cons = s.get("constraints").and_then(|c| c.as_object());
    let mut names: Vec<String> = run.cons.iter().map(|c| c.name.clone()).collect();
    if let Some(m) = sc_cons {
        for k in m.keys() {
            if !names.contains(k) {
                names.push(k.clone());
            }
        }
    }
    for n in &names {
        constraint_row(h, run, n, sc_cons.and_then(|m| m.get(n)))?;
    }
    writeln!(h, "</table>")
}

/// One constraint's row: what the pictures know of it, and its entry `e` of summary.json.
fn constraint_row(h: &mut String, run: &Run, n: &str, e: Option<&Value>) -> fmt::Result {
    let info = run.cons.iter().find(|c| c.name == n);
    let g = |k: &str| e.and_then(|e| e.get(k));
    let theta = jf(g("half_angle_rad")).or(info.map(|c| c.half_angle));
    let violated = g("violated").and_then(|v| v.as_bool());
    let broken = g("rule_broken").and_then(|v| v.as_bool());
    let cls = |b: Option<bool>| match b {
        Some(true) => "badc",
        Some(false) => "okc",
        None => "",
    };
    writeln!(
        h,
        "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"num\">{}</td>\
         <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
         <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"{}\">{}</td>\
         <td class=\"{}\">{}</td></tr>",
        esc(n),
        esc(info.and_then(|c| c.celestial.as_deref()).unwrap_or("?")),
        esc(info.and_then(|c| c.body.as_deref()).unwrap_or("?")),
        esc(&g("type")
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .or(info.map(|c| c.ctype.clone()))
            .unwrap_or_default()),
        theta.map_or("–".into(), |t| fmt_num(t.to_degrees())),
        match jf(g("max_time_s")).or(info.map(|c| c.max_time)) {
            Some(t) if t > 0.0 => fmt_num(t),
            Some(_) => "hard".into(),
            None => "–".into(),
        },
        jf(g("min_separation_rad")).map_or("–".into(), |x| fmt_num(x.to_degrees())),
        jf(g("min_margin_rad")).map_or("–".into(), |x| format!("{:+.3}", x * 1e3)),
        show(g("max_time_inside_s")),
        show(g("demoted_at_s")),
        cls(broken),
        broken.map_or("–".into(), |b| if b { "yes" } else { "no" }.to_string()),
        cls(violated),
        violated.map_or("–".into(), |b| if b { "VIOLATED" } else { "no" }
            .to_string()),
    )
}

/// The task timing table of a `cmt run` (nothing for `cmt sim`).
pub(super) fn timing(h: &mut String, s: &Value) -> fmt::Result {
    let Some(t) = s.get("timing").and_then(|t| t.as_object()) else {
        return Ok(());
    };
    writeln!(h, "<h2 id=\"timing-h\">Task timing (µs)</h2>")?;
    writeln!(
        h,
        "<table id=\"timing\">\n<tr><th>task</th><th>cycles</th><th>misses</th><th>slips</th>\
         <th>wake p50</th><th>wake p99</th><th>wake max</th><th>exec p50</th><th>exec p99</th>\
         <th>exec max</th><th>response p50</th><th>response p99</th><th>response p99.9</th>\
         <th>response max</th></tr>"
    )?;
    for (task, v) in t {
        let p = |m: &str, q: &str| show(v.get(m).and_then(|m| m.get(q)));
        writeln!(
            h,
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td></tr>",
            esc(task),
            show(v.get("cycles")),
            show(v.get("misses")),
            show(v.get("slips")),
            p("wake_latency_us", "p50"),
            p("wake_latency_us", "p99"),
            p("wake_latency_us", "max"),
            p("exec_us", "p50"),
            p("exec_us", "p99"),
            p("exec_us", "max"),
            p("response_us", "p50"),
            p("response_us", "p99"),
            p("response_us", "p999"),
            p("response_us", "max"),
        )?;
    }
    writeln!(h, "</table>")
}

/// The pictures, embedded.
pub(super) fn pictures(h: &mut String, run: &Run, figures: &[Figure]) -> fmt::Result {
    writeln!(h, "<h2 id=\"pictures\">Pictures</h2>")?;
    if let Some(n) = &run.scenario_note {
        writeln!(
            h,
            "<p class=\"small\">Sky and S/C-frame pictures skipped: {}</p>",
            esc(n)
        )?;
    }
    for f in figures {
        writeln!(
            h,
            "<figure id=\"fig-{}\"><img src=\"data:image/png;base64,{}\" width=\"{}\" height=\"{}\" \
             alt=\"{}\"><figcaption>{} (<code>{}</code>)</figcaption></figure>",
            esc(f.file.trim_end_matches(".png")),
            f.base64,
            f.width,
            f.height,
            esc(&f.title),
            esc(&f.title),
            esc(&f.file)
        )?;
    }
    Ok(())
}

/// The events of events.jsonl, at most [`MAX_EVENTS`] of them.
pub(super) fn events(h: &mut String, events: &[Value]) -> fmt::Result {
    writeln!(h, "<h2 id=\"events\">Events ({})</h2>", events.len())?;
    writeln!(
        h,
        "<table id=\"events-table\">\n<tr><th>t (s)</th><th>severity</th><th>kind</th>\
         <th>constraints</th><th>message</th></tr>"
    )?;
    for e in events.iter().take(MAX_EVENTS) {
        event_row(h, e)?;
    }
    writeln!(h, "</table>")?;
    if events.len() > MAX_EVENTS {
        writeln!(
            h,
            "<p class=\"small\">{} more events in events.jsonl not listed.</p>",
            events.len() - MAX_EVENTS
        )?;
    }
    Ok(())
}

/// One event's row, coloured by its severity.
fn event_row(h: &mut String, e: &Value) -> fmt::Result {
    if !e.is_object() {
        return writeln!(
            h,
            "<tr><td colspan=\"5\">unparsed line: {}</td></tr>",
            esc(&e.to_string())
        );
    }
    let sev = e.get("severity").and_then(|v| v.as_str()).unwrap_or("");
    let cons = e
        .get("constraints")
        .and_then(|v| v.as_array())
        .map(|a| {
            a.iter()
                .map(|x| x.as_str().map_or_else(|| x.to_string(), str::to_string))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default();
    writeln!(
        h,
        "<tr class=\"{}\"><td class=\"num\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
        esc(sev),
        show(e.get("t")),
        esc(sev),
        esc(&show(e.get("kind"))),
        esc(&cons),
        esc(e.get("message").and_then(|v| v.as_str()).unwrap_or(""))
    )
}

/// Every field of summary.json, as nested tables.
pub(super) fn all_fields(h: &mut String, s: &Value) -> fmt::Result {
    writeln!(h, "<h2 id=\"summary-json\">summary.json, every field</h2>")?;
    writeln!(h, "<div id=\"summary-all\">")?;
    json_table(h, s)?;
    writeln!(h, "</div>")
}
