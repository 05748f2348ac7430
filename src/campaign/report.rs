//! `CAMPAIGN.md`: campaign.json as tables.

use serde_json::Value;
use std::fmt::Write as _;

fn cell(v: &Value) -> String {
    match v {
        Value::Null => "–".into(),
        Value::Number(n) => match n.as_f64() {
            Some(x) if n.is_f64() => {
                if x == 0.0 || (x.abs() >= 0.01 && x.abs() < 1e6) {
                    format!("{x:.3}")
                } else {
                    format!("{x:.3e}")
                }
            }
            _ => n.to_string(),
        },
        Value::String(s) => s.clone(),
        Value::Bool(b) => b.to_string(),
        other => other.to_string(),
    }
}

fn table(o: &mut String, head: &[&str], rows: &[Vec<String>]) {
    let _ = writeln!(o, "| {} |", head.join(" | "));
    let _ = writeln!(o, "|{}", "---|".repeat(head.len()));
    for r in rows {
        let _ = writeln!(o, "| {} |", r.join(" | "));
    }
    o.push('\n');
}

fn kv_rows(v: &Value) -> Vec<Vec<String>> {
    v.as_object()
        .map(|m| {
            m.iter()
                .map(|(k, x)| vec![format!("`{k}`"), cell(x)])
                .collect()
        })
        .unwrap_or_default()
}

const DISTS: [(&str, &str); 8] = [
    (
        "min_hard_margin_mrad",
        "smallest margin to a hard AVOID cone's edge per case (separation − Θ, mrad; every case with a hard cone)",
    ),
    (
        "min_hard_margin_engaged_mrad",
        "the same over the cases where avoidance engaged",
    ),
    (
        "timed_spare_s",
        "least spare time in an entered timed AVOID cone per case (T − time inside, s)",
    ),
    (
        "timed_fraction_of_T",
        "largest time inside / T of an entered timed cone per case",
    ),
    (
        "rejoin_delay_s",
        "rejoin time − ACM's end of slew, s (cases that engaged and rejoined)",
    ),
    ("avoidance_time_s", "time avoidance was engaged, s (engaged cases)"),
    ("max_rate_ratio", "largest rate-ellipsoid norm of CMT's command (1 = on the surface)"),
    ("max_accel_ratio", "largest acceleration-ellipsoid norm of CMT's command"),
];

/// The markdown report of a campaign.json document.
pub fn markdown(doc: &Value) -> String {
    let mut o = String::new();
    let shard = doc["shard"]
        .as_str()
        .map(|s| format!(", shard {s}"))
        .unwrap_or_default();
    let _ = writeln!(
        o,
        "# Campaign over `{}`: {} cases, seed {}{shard}\n",
        cell(&doc["base"]["name"]),
        doc["cases"]["run"],
        doc["seed"]
    );
    let _ = writeln!(
        o,
        "Dispersion `{}`, base scenario `{}` (FNV-1a 64 of its text `{}`), N = {}. Written by \
         `cmt campaign` (see `docs/CAMPAIGN.md`); every number here is in `campaign.json`, one record per \
         case in `cases.jsonl`, every case's scenario in `scenarios/`.\n",
        cell(&doc["dispersion"]),
        cell(&doc["base"]["name"]),
        cell(&doc["base"]["fnv1a64"]),
        doc["n"]
    );
    let c = &doc["cases"];
    let _ = writeln!(o, "## Result\n");
    table(
        &mut o,
        &["", "cases"],
        &[
            vec!["run".into(), cell(&c["run"])],
            vec![
                "kept every SPEC §8 property".into(),
                cell(&c["properties_ok"]),
            ],
            vec![
                "**violated a property**".into(),
                format!("**{}**", cell(&c["violating"])),
            ],
            vec![
                "could not be generated or simulated".into(),
                cell(&c["errors"]),
            ],
            vec![
                "kept cases that differed when simulated again".into(),
                doc["determinism"]["mismatches"]
                    .as_array()
                    .map_or("–".into(), |a| a.len().to_string()),
            ],
        ],
    );
    let _ = writeln!(o, "## Property violations by kind (must all be 0)\n");
    table(&mut o, &["kind", "cases"], &kv_rows(&doc["violations"]));
    let _ = writeln!(o, "Violating cases by kind of case:\n");
    let rows: Vec<Vec<String>> = doc["violating_by"]
        .as_object()
        .into_iter()
        .flatten()
        .map(|(k, v)| vec![k.clone(), cell(&v["cases"]), cell(&v["violating"])])
        .collect();
    table(&mut o, &["cases", "run", "violating"], &rows);
    let _ = writeln!(o, "## Coverage\n");
    let cov = &doc["coverage"];
    let mut rows = Vec::new();
    for (k, v) in cov.as_object().into_iter().flatten() {
        match v {
            Value::Object(m) => {
                let parts: Vec<String> =
                    m.iter().map(|(a, b)| format!("{a}: {}", cell(b))).collect();
                rows.push(vec![format!("`{k}`"), parts.join(", ")]);
            }
            x => rows.push(vec![format!("`{k}`"), cell(x)]),
        }
    }
    table(&mut o, &["", "cases"], &rows);
    let _ = writeln!(o, "## Rejoin\n");
    table(&mut o, &["", ""], &kv_rows(&doc["rejoin"]));
    route_section(&mut o, doc);
    let _ = writeln!(o, "## Distributions\n");
    let head = [
        "metric", "count", "min", "p1", "p5", "p25", "p50", "p75", "p90", "p95", "p99", "max",
        "mean",
    ];
    let mut rows = Vec::new();
    let d = &doc["distributions"];
    let mut all: Vec<(&str, &Value)> = DISTS.iter().map(|(k, _)| (*k, &d[*k])).collect();
    all.push(("first_demotion_s", &doc["demotions"]["first_demotion_s"]));
    for (k, v) in &all {
        let mut r = vec![format!("`{k}`"), cell(&v["count"])];
        for p in [
            "min", "p1", "p5", "p25", "p50", "p75", "p90", "p95", "p99", "max", "mean",
        ] {
            r.push(cell(&v[p]));
        }
        rows.push(r);
    }
    table(&mut o, &head, &rows);
    for (k, what) in DISTS {
        let _ = writeln!(o, "- `{k}`: {what}");
    }
    let _ = writeln!(
        o,
        "- `first_demotion_s`: time of the first DROP/KEEP demotion (cases with one)\n"
    );
    let _ = writeln!(o, "### Histograms\n");
    for (k, v) in &all {
        let bins = v["histogram"]["bins"].as_array();
        let counts = v["histogram"]["counts"].as_array();
        if let (Some(b), Some(n)) = (bins, counts) {
            let _ = writeln!(o, "`{k}` ({}):\n", cell(&v["unit"]));
            let rows: Vec<Vec<String>> = b
                .iter()
                .zip(n)
                .filter(|(_, n)| n.as_u64() != Some(0))
                .map(|(b, n)| vec![cell(b), cell(n)])
                .collect();
            table(&mut o, &["bin", "cases"], &rows);
        }
    }
    let _ = writeln!(o, "## DROP/KEEP demotions\n");
    let dm = &doc["demotions"];
    table(
        &mut o,
        &["", ""],
        &[
            vec!["cases with a demotion".into(), cell(&dm["cases"])],
            vec!["constraints demoted".into(), cell(&dm["constraints"])],
        ],
    );
    let _ = writeln!(o, "## Worst cases\n");
    let _ = writeln!(
        o,
        "Scenario files and kept run directories are relative to this directory. Reproduce a case with \
         `cmt sim scenarios/case-IIIIII.toml --out /tmp/case`, check it independently with \
         `python3 ../shared/tools/check_run.py scenarios/case-IIIIII.toml cases/case-IIIIII` (path to the \
         checker from the repository), and draw it with `cmt plot cases/case-IIIIII` (PNG files in the run \
         directory) or `cmt report cases/case-IIIIII`.\n"
    );
    let w = &doc["worst"];
    for (k, title, unit) in [
        (
            "min_hard_margin",
            "Smallest hard-cone margin",
            "margin, mrad",
        ),
        (
            "timed_spare",
            "Least spare time in a timed cone",
            "spare, s",
        ),
        (
            "rejoin_delay",
            "Slowest rejoin after ACM's end of slew",
            "delay, s (– = never)",
        ),
    ] {
        let _ = writeln!(o, "### {title}\n");
        let list = w[k].as_array().cloned().unwrap_or_default();
        let rows: Vec<Vec<String>> = list
            .iter()
            .map(|e| {
                vec![
                    e["index"].to_string(),
                    cell(&e["value"]),
                    format!("[{0}]({0})", cell(&e["scenario"])),
                    cell(&e["run_dir"]),
                    pictures(doc, e),
                ]
            })
            .collect();
        if rows.is_empty() {
            let _ = writeln!(o, "(none)\n");
        } else {
            table(
                &mut o,
                &["case", unit, "scenario", "run dir", "pictures"],
                &rows,
            );
            worst_picture(&mut o, doc, &list[0]);
        }
    }
    let fails = doc["failing"].as_array().cloned().unwrap_or_default();
    let _ = writeln!(o, "## Failing cases\n");
    if fails.is_empty() {
        let _ = writeln!(o, "None.\n");
    } else {
        let rows: Vec<Vec<String>> = fails
            .iter()
            .map(|e| {
                let kinds: Vec<String> = e["value"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(cell)
                    .collect();
                vec![
                    e["index"].to_string(),
                    if kinds.is_empty() {
                        cell(&e["error"])
                    } else {
                        kinds.join(", ")
                    },
                    format!("[{0}]({0})", cell(&e["scenario"])),
                    cell(&e["run_dir"]),
                    pictures(doc, e),
                ]
            })
            .collect();
        table(
            &mut o,
            &[
                "case",
                "violations / error",
                "scenario",
                "run dir",
                "pictures",
            ],
            &rows,
        );
        worst_picture(&mut o, doc, &fails[0]);
    }
    let _ = writeln!(o, "## Run\n");
    let ri = &doc["run_info"];
    let mut rows = Vec::new();
    for (k, v) in ri.as_object().into_iter().flatten() {
        if k == "merged_from" {
            rows.push(vec![
                format!("`{k}`"),
                format!("{} shard(s)", v.as_array().map_or(0, |a| a.len())),
            ]);
        } else {
            rows.push(vec![format!("`{k}`"), cell(v)]);
        }
    }
    table(&mut o, &["", ""], &rows);
    o
}

/// The route section: the oracle's verdicts over the cases that expect a rejoin, what became of the
/// engaged ones by verdict, the cases where a route exists and CMT did not rejoin (the target is
/// none) with their pictures, and how often the planner knew no route.
fn route_section(o: &mut String, doc: &Value) {
    let r = &doc["route"];
    let _ = writeln!(o, "## Routes (the oracle, `docs/CAMPAIGN.md`)\n");
    let _ = writeln!(
        o,
        "Cases whose ACM's final attitude is legal, by the route oracle's verdict (clearance {} rad); \
         engaged: avoidance engaged; rejoined: CMT rejoined ACM by the end; demoted: DROP/KEEP demoted \
         a constraint.\n",
        cell(&r["oracle"]["clearance_rad"])
    );
    let rows: Vec<Vec<String>> = [
        ("exists", "a route exists: should rejoin"),
        ("none", "no route exists: DROP/KEEP expected"),
        (
            "undecided",
            "undecided (a narrower passage, or only through timed cones)",
        ),
    ]
    .iter()
    .map(|(k, what)| {
        let v = &r[*k];
        vec![
            what.to_string(),
            cell(&r["oracle"][*k]),
            cell(&v["engaged"]),
            cell(&v["rejoined"]),
            cell(&v["demoted"]),
        ]
    })
    .collect();
    table(
        o,
        &["verdict", "cases", "engaged", "rejoined", "demoted"],
        &rows,
    );
    let _ = writeln!(
        o,
        "**Route exists but not rejoined: {}** (target 0).\n",
        cell(&r["not_rejoined_with_route"])
    );
    let list = r["not_rejoined_with_route_cases"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    if !list.is_empty() {
        let rows: Vec<Vec<String>> = list
            .iter()
            .map(|e| {
                vec![
                    e["index"].to_string(),
                    format!("[{0}]({0})", cell(&e["scenario"])),
                    cell(&e["run_dir"]),
                    pictures(doc, e),
                ]
            })
            .collect();
        table(o, &["case", "scenario", "run dir", "pictures"], &rows);
        worst_picture(o, doc, &list[0]);
    }
    let _ = writeln!(
        o,
        "The planner over every case (summary.json `route` of each run):\n"
    );
    table(o, &["", "cases / events"], &kv_rows(&r["planner"]));
}

/// Whether the pictures of a listed case's kept run directory were drawn (`pictures` in
/// campaign.json): its run directory, if so.
fn drawn<'a>(doc: &Value, e: &'a Value) -> Option<&'a str> {
    let dir = e["run_dir"].as_str()?;
    let failed = doc["pictures"]["failed"]
        .as_array()
        .is_some_and(|f| f.iter().any(|x| x["index"] == e["index"]));
    (!failed && doc["pictures"]["files"].is_array()).then_some(dir)
}

/// Links to the standard pictures of a listed case (`cmt plot`'s separation, margins, dynamics).
fn pictures(doc: &Value, e: &Value) -> String {
    let Some(dir) = drawn(doc, e) else {
        return "–".into();
    };
    doc["pictures"]["files"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|f| f.as_str())
        .map(|f| format!("[{}]({dir}/{f})", f.trim_end_matches(".png")))
        .collect::<Vec<_>>()
        .join(" · ")
}

/// The margins picture of a list's first (worst) case, shown under its table.
fn worst_picture(o: &mut String, doc: &Value, e: &Value) {
    if let Some(dir) = drawn(doc, e) {
        let _ = writeln!(o, "![case {} margins]({dir}/margins.png)\n", e["index"]);
    }
}
