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
//! # Layout
//! `run.rs` runs the first form and `merge.rs` the second; both write the lines defined in
//! `records.rs` and the statistics of `summary.rs`, which [`report`] renders as `CAMPAIGN.md`.
//! [`gen`] draws a case's scenario and [`oracle`] decides whether a route from its start attitude to
//! ACM's final attitude exists.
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
mod merge;
pub mod oracle;
mod records;
pub mod report;
mod run;
mod summary;

use std::path::{Path, PathBuf};

pub use records::{
    read_summary, CaseRecord, ConsRecord, Digest, RouteEvents, SimResult, VIOLATION_KINDS,
};
pub use run::{parse_shard, peak_rss_kib};
pub use summary::{distribution, Meta};

/// Format of campaign.json and cases.jsonl.
pub const FORMAT: &str = "cmt-campaign/1";
/// Run directories kept for at most this many failing cases.
pub const MAX_FAILING_KEPT: usize = 100;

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

/// `cmt campaign …` (both forms).
pub fn main(a: &CampaignArgs) -> Result<Finished, CampaignError> {
    if a.args.first().map(|p| p.as_os_str() == "merge") == Some(true) {
        return merge::merge(a);
    }
    run::run(a)
}
