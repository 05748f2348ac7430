//! `cmt campaign` (issue 7): reproducible, shardable Monte Carlo over dispersed scenarios.
//!
//! One small campaign (N = 20) is run once and shared; the tests compare it with a second run on one
//! thread, with its two shards merged, and with `cmt sim` on its saved case files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;

const N: &str = "20";
const SEED: &str = "7";

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cmt"))
}

fn base() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/campaign/paper_like.toml")
}

fn tmp(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("campaign-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("cmt runs")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Run a campaign; it must finish (exit 0, or 1 when a case violated a property — then campaign.json
/// must say so).
fn campaign(out: &Path, extra: &[&str]) -> Value {
    let b = base();
    let mut args = vec![
        "campaign",
        b.to_str().unwrap(),
        "--n",
        N,
        "--seed",
        SEED,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = run(&args);
    let doc = read_json(&out.join("campaign.json"));
    let violating = doc["cases"]["violating"].as_u64().unwrap();
    match o.status.code() {
        Some(0) => assert_eq!(violating, 0, "{}", text(&o)),
        Some(1) => assert!(violating > 0, "{}", text(&o)),
        _ => panic!("campaign failed: {}", text(&o)),
    }
    assert_eq!(doc["errors"], Value::Null);
    assert_eq!(doc["cases"]["errors"], 0, "{}", text(&o));
    assert_eq!(
        doc["determinism"]["mismatches"],
        serde_json::json!([]),
        "{}",
        text(&o)
    );
    assert!(out.join("CAMPAIGN.md").is_file());
    doc
}

fn read_json(p: &Path) -> Value {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn without_run_info(mut v: Value) -> Value {
    v.as_object_mut().unwrap().remove("run_info");
    v
}

/// Every file under `dir` (relative path → bytes), skipping the names given.
fn files(dir: &Path, skip: &[&str]) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, d: &Path, skip: &[&str], out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().to_string_lossy().to_string();
            if skip.contains(&rel.as_str()) {
                continue;
            }
            if p.is_dir() {
                walk(root, &p, skip, out);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, skip, &mut out);
    out
}

/// The reference campaign, run once.
fn reference() -> &'static (PathBuf, Value) {
    static R: OnceLock<(PathBuf, Value)> = OnceLock::new();
    R.get_or_init(|| {
        let out = tmp("ref");
        let doc = campaign(&out, &["--jobs", "2"]);
        (out, doc)
    })
}

fn records(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("cases.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn every_kept_case_is_drawn_and_linked_from_the_report() {
    let (a, doc) = reference();
    let kept: Vec<&str> = doc["worst"]
        .as_object()
        .unwrap()
        .values()
        .flat_map(|l| l.as_array().into_iter().flatten())
        .filter_map(|e| e["run_dir"].as_str())
        .collect();
    assert!(!kept.is_empty());
    assert_eq!(doc["pictures"]["failed"], serde_json::json!([]));
    let md = std::fs::read_to_string(a.join("CAMPAIGN.md")).unwrap();
    for dir in kept {
        for f in ["separation.png", "margins.png", "dynamics.png"] {
            let p = a.join(dir).join(f);
            let png = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert_eq!(&png[1..4], b"PNG", "{}", p.display());
            assert!(
                md.contains(&format!("({dir}/{f})")),
                "CAMPAIGN.md has no link to {dir}/{f}"
            );
        }
    }
}

#[test]
#[ignore = "long: a second campaign on one thread"]
fn the_same_campaign_twice_is_identical() {
    let (a, doc_a) = reference();
    assert_eq!(doc_a["n"], 20);
    assert_eq!(doc_a["cases"]["run"], 20);
    assert_eq!(records(a).len(), 20);
    for (i, r) in records(a).iter().enumerate() {
        assert_eq!(r["index"], i as u64);
        assert!(a.join(r["scenario"].as_str().unwrap()).is_file());
    }
    let b = tmp("again");
    let doc_b = campaign(&b, &["--jobs", "1"]);
    assert_eq!(without_run_info(doc_a.clone()), without_run_info(doc_b));
    // every file but the ones with wall-clock figures is byte-identical
    let skip = ["campaign.json", "CAMPAIGN.md"];
    assert_eq!(files(a, &skip), files(&b, &skip));
}

#[test]
fn a_saved_case_reproduces_with_cmt_sim() {
    let (a, doc) = reference();
    let recs = records(a);
    // a kept case: cmt sim on its file writes the same summary.json as the kept run directory
    let worst = &doc["worst"]["min_hard_margin"][0];
    let i = worst["index"].as_u64().unwrap() as usize;
    let scen = a.join(worst["scenario"].as_str().unwrap());
    let kept = a.join(worst["run_dir"].as_str().unwrap());
    let o = run(&["validate", scen.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let out = tmp("sim-kept");
    let o = run(&[
        "sim",
        scen.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let ok = recs[i]["result"]["properties_ok"].as_bool().unwrap();
    assert_eq!(
        o.status.code(),
        Some(if ok { 0 } else { 1 }),
        "{}",
        text(&o)
    );
    assert_eq!(
        std::fs::read(out.join("summary.json")).unwrap(),
        std::fs::read(kept.join("summary.json")).unwrap()
    );
    assert_eq!(
        std::fs::read(out.join("telemetry.csv")).unwrap(),
        std::fs::read(kept.join("telemetry.csv")).unwrap()
    );
    // a case whose run directory was not kept: cmt sim gives the figures recorded in cases.jsonl
    let j = (0..recs.len())
        .find(|&j| !a.join(format!("cases/case-{j:06}")).exists())
        .expect("an unkept case");
    let scen = a.join(recs[j]["scenario"].as_str().unwrap());
    let out = tmp("sim-unkept");
    let o = run(&[
        "sim",
        scen.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = &recs[j]["result"];
    let ok = r["properties_ok"].as_bool().unwrap();
    assert_eq!(
        o.status.code(),
        Some(if ok { 0 } else { 1 }),
        "{}",
        text(&o)
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["properties_ok"], r["properties_ok"]);
    assert_eq!(s["rejoin_time_s"], r["rejoin_time_s"]);
    assert_eq!(s["max_rate_ratio"], r["max_rate_ratio"]);
    assert_eq!(s["max_accel_ratio"], r["max_accel_ratio"]);
    for c in r["constraints"].as_array().unwrap() {
        let name = c["name"].as_str().unwrap();
        let sc = &s["constraints"][name];
        assert_eq!(sc["min_margin_rad"], c["min_margin_rad"], "case {j} {name}");
        assert_eq!(
            sc["max_time_inside_s"], c["max_time_inside_s"],
            "case {j} {name}"
        );
    }
}

#[test]
#[ignore = "long: two more campaigns (the shards)"]
fn two_shards_merged_equal_the_unsharded_campaign() {
    let (a, doc_a) = reference();
    let s0 = tmp("shard0");
    let s1 = tmp("shard1");
    let d0 = campaign(&s0, &["--shard", "0/2"]);
    let d1 = campaign(&s1, &["--shard", "1/2", "--jobs", "1"]);
    assert_eq!(d0["shard"], "0/2");
    assert_eq!(d0["cases"]["run"], 10);
    assert_eq!(d1["cases"]["run"], 10);
    assert!(records(&s1)
        .iter()
        .all(|r| r["index"].as_u64().unwrap() % 2 == 1));
    let m = tmp("merged");
    // shard order on the command line does not matter
    let o = run(&[
        "campaign",
        "merge",
        "--out",
        m.to_str().unwrap(),
        s1.to_str().unwrap(),
        s0.to_str().unwrap(),
    ]);
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", text(&o));
    let dm = read_json(&m.join("campaign.json"));
    assert_eq!(without_run_info(doc_a.clone()), without_run_info(dm));
    let skip = ["campaign.json", "CAMPAIGN.md"];
    assert_eq!(files(a, &skip), files(&m, &skip));

    // an incomplete or mixed set of shards is bad input
    let o = run(&[
        "campaign",
        "merge",
        "--out",
        tmp("m1").to_str().unwrap(),
        s0.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("case 1 is in none of the shards"),
        "{}",
        text(&o)
    );
    let o = run(&[
        "campaign",
        "merge",
        "--out",
        tmp("m2").to_str().unwrap(),
        s0.to_str().unwrap(),
        s0.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("appears twice"), "{}", text(&o));
}

#[test]
fn bad_arguments_exit_2_with_a_clear_message() {
    let b = base();
    let b = b.to_str().unwrap();
    let out = tmp("bad");
    let o_ = out.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["campaign", b, "--n", "0", "--seed", "1", "--out", o_],
            "--n 0",
        ),
        (
            &[
                "campaign", b, "--n", "5", "--seed", "1", "--out", o_, "--shard", "3/2",
            ],
            "K must be less than M",
        ),
        (
            &[
                "campaign", b, "--n", "5", "--seed", "1", "--out", o_, "--shard", "1",
            ],
            "expected K/M",
        ),
        (
            &[
                "campaign",
                "no/such/base.toml",
                "--n",
                "5",
                "--seed",
                "1",
                "--out",
                o_,
            ],
            "no/such/base.toml: file: cannot read",
        ),
        (&["campaign", b, "--n", "5", "--out", o_], "missing --seed"),
        (&["campaign", b, "--seed", "1", "--out", o_], "missing --n"),
        (
            &["campaign", b, "--n", "-3", "--seed", "1", "--out", o_],
            "-3",
        ),
        (
            &[
                "campaign", b, "--n", "5", "--seed", "1", "--out", o_, "--jobs", "0",
            ],
            "--jobs 0",
        ),
        (&["campaign", "merge", "--out", o_], "no shard directories"),
        (
            &["campaign", "merge", "--out", o_, "no/such/dir"],
            "no/such/dir/campaign.json: cannot read",
        ),
    ];
    for (args, want) in cases {
        let o = run(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(want), "{args:?}: expected {want:?} in\n{err}");
    }
    // a base that is not a valid scenario: the scenario error, with file and line
    let bad_base = tmp("bad-base");
    std::fs::create_dir_all(&bad_base).unwrap();
    let p = bad_base.join("base.toml");
    std::fs::write(&p, "name = \"x\"\nduration_s = -1\n").unwrap();
    let o = run(&[
        "campaign",
        p.to_str().unwrap(),
        "--n",
        "2",
        "--seed",
        "1",
        "--out",
        o_,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("base.toml:2:"), "{}", text(&o));
}

/// `SLURM_CONF` of the single-node Slurm `scripts/slurm_local.sh up` starts (installing it if needed).
fn local_slurm() -> String {
    let o = Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm_local.sh"))
        .arg("up")
        .output()
        .unwrap();
    assert!(o.status.success(), "slurm_local.sh up: {}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    out.lines()
        .rev()
        .find_map(|l| l.strip_prefix("export SLURM_CONF="))
        .unwrap_or_else(|| panic!("no SLURM_CONF in {}", text(&o)))
        .to_string()
}

/// `scontrol show job ID` on one line per job (an array: one per task), once none is pending or
/// running; panics after `secs`.
fn wait_for_job(conf: &str, id: &str, secs: u64) -> String {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    loop {
        let o = Command::new("scontrol")
            .args(["show", "job", "-o", id])
            .env("SLURM_CONF", conf)
            .output()
            .unwrap();
        let s = String::from_utf8_lossy(&o.stdout).to_string();
        let busy = ["PENDING", "RUNNING", "CONFIGURING", "COMPLETING"]
            .iter()
            .any(|st| s.contains(&format!("JobState={st}")));
        if o.status.success() && !s.trim().is_empty() && !busy {
            return s;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "job {id} not done in {secs} s:\n{s}"
        );
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
}

/// `scripts/slurm_campaign.sh` on a real Slurm (single node, localhost), started as its documentation
/// says from another directory with relative paths: three array tasks and the merge job, whose
/// `campaign.json` equals the unsharded campaign's but for `run_info`, and whose other files are the
/// same bytes.
#[test]
#[ignore = "long: installs and starts a single-node Slurm (scripts/slurm_local.sh, needs root) and runs a campaign on it"]
fn slurm_campaign_script_in_three_shards_merges_to_the_unsharded_campaign() {
    let conf = local_slurm();
    let (a, doc_a) = reference();
    let work = tmp("slurm");
    std::fs::create_dir_all(&work).unwrap();
    std::fs::copy(base(), work.join("base.toml")).unwrap();
    let o = Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm_campaign.sh"))
        .args(["base.toml", N, SEED, "out", "3"])
        .current_dir(&work)
        .env("SLURM_CONF", &conf)
        .env("CMT", env!("CARGO_BIN_EXE_cmt"))
        .env("CPUS_PER_TASK", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "slurm_campaign.sh: {}", text(&o));
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    let job = |after: &str| {
        said.split(after)
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .map(|j| j.trim_end_matches(';').to_string())
            .unwrap_or_else(|| panic!("no job id after {after:?} in {said}"))
    };
    let (array, merge) = (job("shards as job "), job("merge as job "));
    let m = wait_for_job(&conf, &merge, 600);
    let shards = wait_for_job(&conf, &array, 10);
    let out = work.join("out");
    let logs = |f: &str| std::fs::read_to_string(out.join("logs").join(f)).unwrap_or_default();
    assert!(
        m.contains("JobState=COMPLETED"),
        "merge job: {m}\n{}",
        logs("merge.log")
    );
    assert_eq!(
        shards.matches("JobState=COMPLETED").count(),
        3,
        "array tasks: {shards}"
    );
    for k in 0..3 {
        let d = read_json(&out.join(format!("shard-{k}/campaign.json")));
        assert_eq!(
            d["shard"],
            format!("{k}/3"),
            "{}",
            logs(&format!("shard-{k}.log"))
        );
    }
    let merged = out.join("merged");
    let dm = read_json(&merged.join("campaign.json"));
    assert_eq!(without_run_info(doc_a.clone()), without_run_info(dm));
    let skip = ["campaign.json", "CAMPAIGN.md"];
    assert_eq!(files(a, &skip), files(&merged, &skip));
}
