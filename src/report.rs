//! `cmt report DIR`: one self-contained `DIR/report.html` of a finished run.
//!
//! The page has no external resources (no CSS, JavaScript, fonts or images from anywhere else): the
//! pictures of [`crate::plot`] are embedded as base64 `data:image/png` URIs (drawn first if any is
//! missing), the style sheet and a small script are inline. From the top: the SPEC §8 properties verdict
//! and what it rests on, the run summary, the constraint table, task timing (`cmt run`), the pictures,
//! the events of `events.jsonl`, and every field of `summary.json`.
//!
//! The inline script only checks the page itself: once loaded it sets `#selfcheck` to
//! `images decoded: N/N` with `data-status="ok"` when every `<img>` decoded (`naturalWidth > 0`) and no
//! script or resource error was seen, else `data-status="fail"` with the reason, and it mirrors the
//! status into the attribute `data-selfcheck` of `<body>`. The test (`tests/plot.rs`) reads that back
//! from the DOM a headless browser dumps.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use serde_json::Value;

use crate::plot::{self, fmt_num, PlotError, Run};

/// Most events listed in the table (the rest are counted).
const MAX_EVENTS: usize = 5000;

/// Write `DIR/report.html`; returns its path.
pub fn report_dir(dir: &Path) -> Result<PathBuf, PlotError> {
    plot::register_fonts();
    let run = Run::load(dir)?;
    let files = plot::expected_files(&run);
    // draw the pictures when one is missing, unreadable or older than the telemetry (a re-run into
    // the same directory)
    let mtime = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let tel_time = mtime(&dir.join("telemetry.csv"));
    let missing = files.iter().any(|f| {
        let p = dir.join(f);
        plot::png_dimensions(&p).is_none() || mtime(&p) < tel_time
    });
    let titles: Vec<(String, String)> = if missing {
        plot::plot_run(&run)?
            .into_iter()
            .map(|p| (p.file, p.title))
            .collect()
    } else {
        files.iter().map(|f| (f.clone(), caption_for(f))).collect()
    };
    let html = render(&run, &titles, &run.events)?;
    let out = dir.join("report.html");
    std::fs::write(&out, html)
        .map_err(|e| PlotError::Draw(format!("{}: cannot write: {e}", out.display())))?;
    Ok(out)
}

fn caption_for(file: &str) -> String {
    let stem = file.trim_end_matches(".png");
    if let Some(b) = stem.strip_prefix("sky_") {
        format!("body vector {b} on the celestial sphere")
    } else if let Some(c) = stem.strip_prefix("scframe_") {
        format!("constraint {c}: celestial vector in S/C axes")
    } else {
        match stem {
            "separation" => "angle between ACM's and CMT's attitude, mode timeline".into(),
            "margins" => "constraint margins and timed accumulators".into(),
            "dynamics" => "rate and acceleration ellipsoid norms".into(),
            "timing" => "task timing histograms".into(),
            _ => stem.to_string(),
        }
    }
}

/// HTML-escape text.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

fn jf(v: Option<&Value>) -> Option<f64> {
    v.and_then(|v| v.as_f64())
}

fn show(v: Option<&Value>) -> String {
    match v {
        None | Some(Value::Null) => "–".into(),
        Some(Value::Number(n)) => n.as_f64().map_or_else(|| n.to_string(), fmt_num),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Bool(b)) => b.to_string(),
        Some(v) => v.to_string(),
    }
}

const STYLE: &str = "
body{font-family:'DejaVu Sans',Verdana,Arial,sans-serif;margin:24px auto;max-width:1560px;padding:0 16px;color:#111;background:#fff}
h1{font-size:26px;margin:0 0 12px} h2{font-size:20px;margin:28px 0 8px;border-bottom:1px solid #ccc;padding-bottom:4px}
table{border-collapse:collapse;margin:6px 0 12px;font-size:14px}
th,td{border:1px solid #bbb;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#eef0f5} td.num{text-align:right;font-variant-numeric:tabular-nums}
.verdict{padding:12px 16px;border-radius:6px;font-size:20px;font-weight:bold;margin:8px 0}
.ok{background:#dff3e0;border:2px solid #2e8b3a;color:#14501c}
.bad{background:#fbe0e0;border:2px solid #c62828;color:#7a0f0f}
td.okc{color:#14501c;font-weight:bold} td.badc{color:#b71c1c;font-weight:bold}
figure{margin:12px 0 24px} figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:14px;color:#333;margin-top:4px}
tr.WARNING_HI td,tr.FATAL td{background:#fdecea} tr.WARNING_LO td{background:#fff8e1}
.small{font-size:13px;color:#444} nav a{margin-right:14px}
";

const SCRIPT: &str = r#"
(function(){
  var errors=[];
  window.addEventListener('error',function(e){
    var t=e.target;
    errors.push(t&&t.tagName?('failed to load '+t.tagName.toLowerCase()):String(e.message||'error'));
  },true);
  function check(){
    var imgs=Array.prototype.slice.call(document.images);
    var good=imgs.filter(function(i){return i.complete&&i.naturalWidth>0;});
    var el=document.getElementById('selfcheck');
    var ok=good.length===imgs.length&&errors.length===0;
    el.textContent='images decoded: '+good.length+'/'+imgs.length+(errors.length?('; errors: '+errors.join(', ')):'');
    el.setAttribute('data-status',ok?'ok':'fail');
    document.body.setAttribute('data-selfcheck',ok?'ok':'fail');
  }
  if(document.readyState==='complete'){check();}else{window.addEventListener('load',check);}
})();
"#;

fn render(run: &Run, pics: &[(String, String)], events: &[Value]) -> Result<String, PlotError> {
    let s = run.summary.clone().unwrap_or(Value::Null);
    let name = esc(&run.name);
    let mut h = String::with_capacity(1 << 20);
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>CMT run report: {name}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
    );
    let _ = writeln!(h, "<h1>CMT run report: {name}</h1>");
    let _ = writeln!(
        h,
        "<p class=\"small\">Run directory <code>{}</code>. Generated by <code>cmt report</code>; \
         every picture and table below is embedded in this file.</p>",
        esc(&run.dir.display().to_string())
    );
    let _ = writeln!(
        h,
        "<nav class=\"small\"><a href=\"#properties\">properties</a><a href=\"#summary\">summary</a>\
         <a href=\"#constraints\">constraints</a>{}<a href=\"#pictures\">pictures</a>\
         <a href=\"#events\">events</a><a href=\"#summary-json\">summary.json</a></nav>",
        if s.get("timing").is_some() {
            "<a href=\"#timing\">timing</a>"
        } else {
            ""
        }
    );

    // ---- verdict
    verdict(&mut h, run, &s);

    // ---- summary
    let _ = writeln!(h, "<h2 id=\"summary-h\">Summary</h2>");
    let _ = writeln!(h, "<table id=\"summary\">");
    let row = |h: &mut String, k: &str, v: String| {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    };
    row(&mut h, "scenario", show(s.get("scenario")));
    row(
        &mut h,
        "duration",
        format!("{} s", show(s.get("duration_s"))),
    );
    if let Some(c) = s.get("cycles") {
        row(
            &mut h,
            "cycles",
            format!(
                "detect {}, avoid {}, rows {}, gaps {}",
                show(c.get("detect")),
                show(c.get("avoid")),
                show(c.get("rows")),
                show(c.get("gaps"))
            ),
        );
    }
    // ratios at full precision: the property is "at most 1 (+1e-9 rounding)"
    let raw = |v: Option<&Value>| v.map_or("–".to_string(), |v| v.to_string());
    row(&mut h, "max rate ratio", raw(s.get("max_rate_ratio")));
    row(&mut h, "max accel ratio", raw(s.get("max_accel_ratio")));
    row(
        &mut h,
        "rejoin time",
        match jf(s.get("rejoin_time_s")) {
            Some(t) => format!("{} s", fmt_num(t)),
            None => "– (never engaged, or still engaged at the end)".into(),
        },
    );
    let ivs = s
        .get("avoidance_intervals")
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
        .unwrap_or_else(|| "–".into());
    row(&mut h, "avoidance intervals", ivs);
    if let Some(d) = s.get("deadline_misses") {
        row(
            &mut h,
            "deadline misses",
            format!(
                "detect {}, avoid {}",
                show(d.get("detect")),
                show(d.get("avoid"))
            ),
        );
    }
    row(
        &mut h,
        "passthrough mismatches",
        show(s.get("passthrough_mismatches")),
    );
    row(&mut h, "transport", show(s.get("transport")));
    if s.get("speed").is_some() {
        row(&mut h, "speed", format!("{}×", show(s.get("speed"))));
    }
    if let Some(e) = s.get("events") {
        row(
            &mut h,
            "events",
            format!(
                "{} written, {} dropped",
                show(e.get("written")),
                show(e.get("dropped"))
            ),
        );
    }
    let _ = writeln!(h, "</table>");

    // ---- constraints
    let _ = writeln!(h, "<h2 id=\"constraints-h\">Constraints</h2>");
    let _ = writeln!(
        h,
        "<table id=\"constraints\">\n<tr><th>name</th><th>celestial</th><th>body</th><th>type</th>\
         <th>Θ (deg)</th><th>T (s)</th><th>min separation (deg)</th><th>min margin (mrad)</th>\
         <th>max time inside (s)</th><th>demoted at (s)</th><th>rule broken</th><th>violated</th></tr>"
    );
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
        let info = run.cons.iter().find(|c| &c.name == n);
        let e = sc_cons.and_then(|m| m.get(n));
        let g = |k: &str| e.and_then(|e| e.get(k));
        let theta = jf(g("half_angle_rad")).or(info.map(|c| c.half_angle));
        let violated = g("violated").and_then(|v| v.as_bool());
        let broken = g("rule_broken").and_then(|v| v.as_bool());
        let cls = |b: Option<bool>| match b {
            Some(true) => "badc",
            Some(false) => "okc",
            None => "",
        };
        let _ = writeln!(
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
        );
    }
    let _ = writeln!(h, "</table>");

    // ---- timing
    if let Some(t) = s.get("timing").and_then(|t| t.as_object()) {
        let _ = writeln!(h, "<h2 id=\"timing-h\">Task timing (µs)</h2>");
        let _ = writeln!(
            h,
            "<table id=\"timing\">\n<tr><th>task</th><th>cycles</th><th>misses</th><th>slips</th>\
             <th>wake p50</th><th>wake p99</th><th>wake max</th><th>exec p50</th><th>exec p99</th>\
             <th>exec max</th><th>response p50</th><th>response p99</th><th>response p99.9</th>\
             <th>response max</th></tr>"
        );
        for (task, v) in t {
            let p = |m: &str, q: &str| show(v.get(m).and_then(|m| m.get(q)));
            let _ = writeln!(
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
            );
        }
        let _ = writeln!(h, "</table>");
    }

    // ---- pictures
    let _ = writeln!(h, "<h2 id=\"pictures\">Pictures</h2>");
    if let Some(n) = &run.scenario_note {
        let _ = writeln!(
            h,
            "<p class=\"small\">Sky and S/C-frame pictures skipped: {}</p>",
            esc(n)
        );
    }
    for (file, title) in pics {
        let path = run.dir.join(file);
        let bytes = std::fs::read(&path)
            .map_err(|e| PlotError::Draw(format!("{}: cannot read: {e}", path.display())))?;
        let (w, hh) = plot::png_dimensions(&path).unwrap_or((0, 0));
        let b64 = base64::engine::general_purpose::STANDARD.encode(&bytes);
        let _ = writeln!(
            h,
            "<figure id=\"fig-{}\"><img src=\"data:image/png;base64,{b64}\" width=\"{w}\" height=\"{hh}\" \
             alt=\"{}\"><figcaption>{} (<code>{}</code>)</figcaption></figure>",
            esc(file.trim_end_matches(".png")),
            esc(title),
            esc(title),
            esc(file)
        );
    }

    // ---- events
    let _ = writeln!(h, "<h2 id=\"events\">Events ({})</h2>", events.len());
    let _ = writeln!(
        h,
        "<table id=\"events-table\">\n<tr><th>t (s)</th><th>severity</th><th>kind</th>\
         <th>constraints</th><th>message</th></tr>"
    );
    for e in events.iter().take(MAX_EVENTS) {
        match e {
            Value::Object(_) => {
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
                let _ = writeln!(
                    h,
                    "<tr class=\"{}\"><td class=\"num\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    esc(sev),
                    show(e.get("t")),
                    esc(sev),
                    esc(&show(e.get("kind"))),
                    esc(&cons),
                    esc(e.get("message").and_then(|v| v.as_str()).unwrap_or(""))
                );
            }
            other => {
                let _ = writeln!(
                    h,
                    "<tr><td colspan=\"5\">unparsed line: {}</td></tr>",
                    esc(&other.to_string())
                );
            }
        }
    }
    let _ = writeln!(h, "</table>");
    if events.len() > MAX_EVENTS {
        let _ = writeln!(
            h,
            "<p class=\"small\">{} more events in events.jsonl not listed.</p>",
            events.len() - MAX_EVENTS
        );
    }

    // ---- all summary fields
    let _ = writeln!(h, "<h2 id=\"summary-json\">summary.json, every field</h2>");
    let _ = writeln!(h, "<div id=\"summary-all\">");
    json_table(&mut h, &s);
    let _ = writeln!(h, "</div>");

    let _ = writeln!(
        h,
        "<p class=\"small\">Self-check: <span id=\"selfcheck\" data-status=\"pending\">not run \
         (scripts disabled)</span></p>"
    );
    let _ = write!(h, "<script>{SCRIPT}</script>\n</body>\n</html>\n");
    Ok(h)
}

fn verdict(h: &mut String, run: &Run, s: &Value) {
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
    let _ = writeln!(h, "<h2 id=\"properties\">Properties</h2>");
    let _ = writeln!(
        h,
        "<div id=\"verdict\" class=\"verdict {cls}\" data-properties-ok=\"{}\">{}</div>",
        ok.map_or("unknown".into(), |b| b.to_string()),
        esc(&text)
    );
    let mut checks: Vec<(String, bool, String)> = Vec::new();
    let cons = s.get("constraints").and_then(|c| c.as_object());
    let avoid_hard: Vec<String> = cons
        .map(|m| {
            m.iter()
                .filter(|(_, v)| jf(v.get("max_time_s")).unwrap_or(0.0) == 0.0)
                .filter(|(_, v)| v.get("violated").and_then(|b| b.as_bool()) == Some(true))
                .map(|(k, _)| k.clone())
                .collect()
        })
        .unwrap_or_default();
    checks.push((
        "1. hard AVOID cones never entered".into(),
        avoid_hard.is_empty(),
        if avoid_hard.is_empty() {
            "no hard AVOID cone entered".into()
        } else {
            format!("entered: {}", avoid_hard.join(", "))
        },
    ));
    let timed_bad: Vec<String> = cons
        .map(|m| {
            m.iter()
                .filter(|(_, v)| jf(v.get("max_time_s")).unwrap_or(0.0) > 0.0)
                .filter(|(_, v)| v.get("violated").and_then(|b| b.as_bool()) == Some(true))
                .map(|(k, _)| k.clone())
                .collect()
        })
        .unwrap_or_default();
    checks.push((
        "2. timed AVOID cones within T".into(),
        timed_bad.is_empty(),
        if timed_bad.is_empty() {
            "no timed limit exceeded".into()
        } else {
            format!("exceeded: {}", timed_bad.join(", "))
        },
    ));
    let rr = jf(s.get("max_rate_ratio")).unwrap_or(f64::NAN);
    let ar = jf(s.get("max_accel_ratio")).unwrap_or(f64::NAN);
    checks.push((
        "3. rate and acceleration inside their ellipsoids".into(),
        rr <= 1.0 + 1e-9 && ar <= 1.0 + 1e-9,
        format!("max rate ratio {rr}, max accel ratio {ar}"),
    ));
    let pm = jf(s.get("passthrough_mismatches")).unwrap_or(0.0);
    checks.push((
        "4. PASS rows equal ACM's command".into(),
        pm == 0.0,
        format!("{} mismatching rows", fmt_num(pm)),
    ));
    let overdue = s.get("rejoin_overdue").and_then(|v| v.as_bool()) == Some(true);
    checks.push((
        "5. rejoin in bounded time".into(),
        !overdue,
        match jf(s.get("rejoin_time_s")) {
            Some(t) => format!("rejoined at {} s", fmt_num(t)),
            None if overdue => "stayed engaged too long while ACM's command was legal".into(),
            None => "no rejoin recorded (never engaged, or engaged at the end)".into(),
        },
    ));
    if let Some(d) = s.get("deadline_misses") {
        let n = jf(d.get("detect")).unwrap_or(0.0) + jf(d.get("avoid")).unwrap_or(0.0);
        checks.push((
            "deadline misses (reported, not a §8 property)".into(),
            n == 0.0,
            format!(
                "detect {}, avoid {}",
                show(d.get("detect")),
                show(d.get("avoid"))
            ),
        ));
    }
    let _ = writeln!(
        h,
        "<table id=\"property-checks\">\n<tr><th>check</th><th>result</th><th>detail</th></tr>"
    );
    for (what, good, detail) in &checks {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td class=\"{}\">{}</td><td>{}</td></tr>",
            esc(what),
            if *good { "okc" } else { "badc" },
            match (*good, what.starts_with("deadline")) {
                (true, _) => "ok",
                (false, true) => "missed",
                (false, false) => "NOT OK",
            },
            esc(detail)
        );
    }
    let _ = writeln!(h, "</table>");
    let _ = run;
}

/// Render any JSON value as nested tables.
fn json_table(h: &mut String, v: &Value) {
    match v {
        Value::Object(m) if !m.is_empty() => {
            let _ = writeln!(h, "<table>");
            for (k, x) in m {
                let _ = write!(h, "<tr><th>{}</th><td>", esc(k));
                json_table(h, x);
                let _ = writeln!(h, "</td></tr>");
            }
            let _ = writeln!(h, "</table>");
        }
        Value::Array(a) if !a.is_empty() && a.iter().any(|x| x.is_object() || x.is_array()) => {
            if a.iter().all(|x| x.is_array() || !x.is_object()) && a.len() <= 200 {
                let items: Vec<String> = a.iter().map(|x| esc(&x.to_string())).collect();
                let _ = write!(h, "{}", items.join("<br>"));
            } else {
                let _ = writeln!(h, "<table>");
                for (i, x) in a.iter().enumerate() {
                    let _ = write!(h, "<tr><th>{i}</th><td>");
                    json_table(h, x);
                    let _ = writeln!(h, "</td></tr>");
                }
                let _ = writeln!(h, "</table>");
            }
        }
        other => {
            let _ = write!(h, "{}", esc(&show(Some(other))));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_html() {
        assert_eq!(
            esc("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
    }
}
