//! The second form, `cmt campaign merge --out DIR SHARD_DIR…`: check that the shard directories
//! belong to one campaign and together hold every case exactly once, merge their `cases.jsonl` in
//! index order, copy the scenario files and kept run directories (simulating again the ones a shard
//! did not keep), and write the same campaign.json and CAMPAIGN.md as an unsharded run.

use std::fs;
use std::io::{BufRead, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{json, Value};

use super::records::{read_records_for, run_rel, CaseRecord};
use super::run::{clean_out, draw_pictures, resimulate};
use super::summary::{document, finish, Meta, Selection, Tally};
use super::{bad, io_err, CampaignArgs, CampaignError, Finished};

pub(super) fn merge(a: &CampaignArgs) -> Result<Finished, CampaignError> {
    let t0 = Instant::now();
    let shards = &a.args[1..];
    check_args(a, shards)?;
    let out = &a.out;
    fs::create_dir_all(out.join("scenarios")).map_err(|e| io_err("cannot create", out, e))?;
    let docs = read_shard_docs(shards, out)?;
    let mut meta = docs.meta.clone();
    meta.shard = None;
    clean_out(out)?;
    let (tally, source_of) = merge_cases(shards, out, meta.n)?;
    copy_scenarios(shards, out)?;
    let kept = Selection::new(&tally.digests, meta.keep).kept();
    let mismatches = kept_run_dirs(shards, out, &kept, &source_of, docs.mismatches)?;
    let pictures = draw_pictures(out, &kept);
    let mut doc = document(&meta, &tally, &kept, &mismatches, pictures);
    doc["run_info"] = run_info(&docs.infos, t0, meta.n, out);
    finish(out, &doc, &tally.digests, mismatches.len() as u64)
}

/// Shard directories are given, and none of the first form's campaign flags.
fn check_args(a: &CampaignArgs, shards: &[PathBuf]) -> Result<(), CampaignError> {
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
    Ok(())
}

/// What the shards' campaign.json say.
struct ShardDocs {
    /// The campaign, as the first shard names it (every shard agrees).
    meta: Meta,
    /// Each shard's directory, shard and run_info.
    infos: Vec<Value>,
    /// The cases a shard's own re-simulation found different.
    mismatches: Vec<u64>,
}

/// Read every shard's campaign.json and check that they are one campaign's and that `out` is none
/// of them.
fn read_shard_docs(shards: &[PathBuf], out: &Path) -> Result<ShardDocs, CampaignError> {
    let out_c = fs::canonicalize(out).map_err(|e| io_err("cannot resolve", out, e))?;
    let mut first: Option<Meta> = None;
    let mut infos = Vec::new();
    let mut mismatches: Vec<u64> = Vec::new();
    for d in shards {
        let (v, m) = read_shard_doc(d)?;
        if fs::canonicalize(d).ok().as_ref() == Some(&out_c) {
            return bad(format!(
                "cmt campaign merge: --out {} is one of the shard directories; merge into a new directory",
                out.display()
            ));
        }
        if let Some(f) = &first {
            same_campaign(f, &m, d, &shards[0])?;
        }
        mismatches.extend(
            v["determinism"]["mismatches"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|x| x.as_u64()),
        );
        infos.push(
            json!({"dir": d.display().to_string(), "shard": v["shard"], "run_info": v["run_info"]}),
        );
        first.get_or_insert(m);
    }
    Ok(ShardDocs {
        meta: first.expect("at least one shard"),
        infos,
        mismatches,
    })
}

/// A shard's campaign.json, and the campaign it names.
fn read_shard_doc(d: &Path) -> Result<(Value, Meta), CampaignError> {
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
    Ok((v, m))
}

/// Shard `d` (campaign `m`) is of the same campaign as the first shard (`f`, in `first_dir`).
fn same_campaign(f: &Meta, m: &Meta, d: &Path, first_dir: &Path) -> Result<(), CampaignError> {
    if (f.base_hash, &f.dispersion, f.seed, f.n, f.keep)
        == (m.base_hash, &m.dispersion, m.seed, m.n, m.keep)
    {
        return Ok(());
    }
    bad(format!(
        "cmt campaign merge: {} is not from the same campaign as {} (base {:016x} vs {:016x}, \
         dispersion {} vs {}, seed {} vs {}, n {} vs {}, keep {} vs {})",
        d.display(),
        first_dir.display(),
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
    ))
}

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

/// A k-way merge of the shards' cases.jsonl (each sorted by index) into `out/cases.jsonl`, checking
/// that they hold cases `0..n` exactly once; the tally, and the shard each case came from.
fn merge_cases(shards: &[PathBuf], out: &Path, n: u64) -> Result<(Tally, Vec<u8>), CampaignError> {
    let mut readers = open_readers(shards)?;
    let cases_path = out.join("cases.jsonl");
    let mut w = BufWriter::new(
        fs::File::create(&cases_path).map_err(|e| io_err("cannot create", &cases_path, e))?,
    );
    let mut tally = Tally::with_capacity(n as usize);
    let mut source_of = Vec::with_capacity(n as usize);
    let mut expect = 0u64;
    while let Some(ri) = (0..readers.len())
        .filter(|&i| readers[i].head.is_some())
        .min_by_key(|&i| readers[i].head.as_ref().map(|h| h.0))
    {
        let (idx, line) = readers[ri].head.take().expect("head");
        check_next(idx, expect, &readers[ri].dir)?;
        expect += 1;
        writeln!(w, "{line}").map_err(|e| io_err("cannot write", &cases_path, e))?;
        let r: CaseRecord = serde_json::from_str(&line).map_err(|e| {
            CampaignError::BadInput(format!(
                "{}/cases.jsonl: case {idx}: {e}",
                readers[ri].dir.display()
            ))
        })?;
        tally.add(&r);
        source_of.push(ri as u8);
        readers[ri].advance()?;
    }
    if expect != n {
        return bad(format!(
            "cmt campaign merge: the shards hold cases 0..{expect} of {n}; case {expect} and later are missing"
        ));
    }
    w.flush()
        .map_err(|e| io_err("cannot write", &cases_path, e))?;
    Ok((tally, source_of))
}

fn open_readers(shards: &[PathBuf]) -> Result<Vec<ShardReader>, CampaignError> {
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
    Ok(readers)
}

/// The smallest index left in the shards (`idx`, in shard `dir`) is the next case, `expect`.
fn check_next(idx: u64, expect: u64, dir: &Path) -> Result<(), CampaignError> {
    if idx == expect {
        return Ok(());
    }
    bad(if idx < expect {
        format!(
            "cmt campaign merge: case {idx} appears twice (again in {})",
            dir.display()
        )
    } else {
        format!(
            "cmt campaign merge: case {expect} is in none of the shards given (next is {idx}); \
             are all M shards there?"
        )
    })
}

fn copy_scenarios(shards: &[PathBuf], out: &Path) -> Result<(), CampaignError> {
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
    Ok(())
}

/// The kept run directories: copied from the shard that has them, else simulated again. Returns
/// the kept cases whose re-simulation (here or in their shard) differed from their record.
fn kept_run_dirs(
    shards: &[PathBuf],
    out: &Path,
    kept: &[u64],
    source_of: &[u8],
    shard_mismatches: Vec<u64>,
) -> Result<Vec<u64>, CampaignError> {
    let mut missing = Vec::new();
    for &i in kept {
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
        let recs = read_records_for(&out.join("cases.jsonl"), &missing)?;
        mismatches.extend(resimulate(out, &missing, &recs)?);
    }
    mismatches.sort_unstable();
    mismatches.dedup();
    Ok(mismatches)
}

/// campaign.json's `run_info` for a merge: the shards' own, and the merge's figures.
fn run_info(infos: &[Value], t0: Instant, n: u64, out: &Path) -> Value {
    let total_cases_wall: f64 = infos
        .iter()
        .filter_map(|i| i["run_info"]["cases_wall_s"].as_f64())
        .sum();
    json!({
        "merged_from": infos,
        "merge_wall_s": t0.elapsed().as_secs_f64(),
        "cases_per_s": if total_cases_wall > 0.0 { json!(n as f64 / total_cases_wall) } else { Value::Null },
        "cases_per_s_note": "cases / sum of the shards' case wall times (per-process throughput)",
        "peak_rss_kib": infos.iter().filter_map(|i| i["run_info"]["peak_rss_kib"].as_u64()).max(),
        "out": out.display().to_string(),
        "cmt_version": env!("CARGO_PKG_VERSION"),
    })
}
