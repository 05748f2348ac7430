//! `cmt`: the Constraint Monitor testbed command line (INTERFACES.md).
//!
//! Exit status: 0 success; 1 a run finished but violated a SPEC §8 property; 2 bad input (scenario,
//! ground command, command line); 3 internal failure (an I/O error, a service that cannot be kept
//! running); 4 `cmt run` reached its end with the properties held but degraded (gap rows, avoidance
//! results missing: summary.json `degraded`); 128 + N a run interrupted by signal N (130 SIGINT,
//! 143 SIGTERM, 129 SIGHUP; summary.json `interrupted`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use cmt::scenario::Scenario;

/// Exit status for bad input (INTERFACES.md).
const EXIT_BAD_INPUT: u8 = 2;
/// Exit status of a `cmt run` that reached its end, properties held, but degraded.
const EXIT_DEGRADED: u8 = 4;

#[derive(Debug, Parser)]
#[command(
    name = "cmt",
    version,
    about = "Cassini attitude Constraint Monitor testbed"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the whole chain in one process, lock-step and deterministic; write DIR.
    Sim {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Run directory to write (created if needed).
        #[arg(long)]
        out: PathBuf,
        /// No live status on stderr (shown only when the run takes over a second).
        #[arg(long)]
        quiet: bool,
    },
    /// The multi-process testbed: each service a separate process over iceoryx2; write DIR.
    Run {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// Run directory to write (created if needed).
        #[arg(long)]
        out: PathBuf,
        /// Run the clock N times faster than real time (deadlines scale with it).
        #[arg(long, default_value_t = 1.0, conflicts_with = "realtime")]
        speed: f64,
        /// Real time (N = 1).
        #[arg(long)]
        realtime: bool,
        /// Do not request SCHED_FIFO priorities.
        #[arg(long)]
        no_fifo: bool,
        /// Do not lock memory (mlockall).
        #[arg(long)]
        no_mlock: bool,
        /// Do not pin processes to CPUs.
        #[arg(long)]
        no_affinity: bool,
        /// Do not restart a service that dies.
        #[arg(long)]
        no_restart: bool,
        /// Lock-step clock: each cycle is released when the previous ones have been recorded, every
        /// process waits for its inputs, no deadlines; the same processes and topics reproduce `cmt sim`
        /// bit for bit whatever the machine's load (timing figures are execution times only).
        #[arg(long, conflicts_with = "realtime")]
        lockstep: bool,
        /// No live status and no events on stderr.
        #[arg(long)]
        quiet: bool,
    },
    /// A live, full-screen view of the run writing DIR, or a replay of a finished one; a passive
    /// observer (it only reads DIR). Plain status lines when stdout is not a terminal.
    Watch {
        /// Run directory of a live or finished `cmt run` (or of a `cmt sim`).
        dir: PathBuf,
        /// Replay speed of a finished run: simulated seconds per second.
        #[arg(long, default_value_t = 20.0)]
        speed: f64,
    },
    /// Send a ground command to the live run writing DIR; prints the accept/reject reply.
    Ground {
        /// Run directory of a live `cmt run`.
        dir: PathBuf,
        /// The command, e.g. `add D celestial=SUN body=B1 half_angle_deg=20` or `remove A`.
        #[arg(required = true, num_args = 1.., allow_hyphen_values = true)]
        command: Vec<String>,
    },
    /// Inject a fault into the live run writing DIR (kill, stop, overrun, drop, delay, duplicate,
    /// reorder, corrupt, ivp-stale, ivp-jump, load, clear; see docs/FAULTS.md).
    Fault {
        /// Run directory of a live `cmt run`.
        dir: PathBuf,
        /// The fault, e.g. `kill avoid`, `drop acm 5`, `corrupt ivp nan 3`.
        #[arg(required = true, num_args = 1.., allow_hyphen_values = true)]
        fault: Vec<String>,
    },
    /// The timing and latency benchmarks: raw iceoryx2 hop baselines, our ACM → controller path,
    /// periodic-task timing under SCHED_FIFO/SCHED_OTHER idle and loaded, compute cost, sim and run
    /// speed, memory; writes DIR/BENCH.md, DIR/bench.json and latency pictures.
    Bench {
        /// Directory to write.
        #[arg(long)]
        out: PathBuf,
        /// About a minute instead of the full run (over ten minutes).
        #[arg(long)]
        quick: bool,
    },
    /// The echo side of the bench's raw ping-pong (started by `cmt bench`).
    #[command(hide = true)]
    BenchPong {
        #[arg(long)]
        run: String,
        #[arg(long)]
        mode: String,
    },
    /// One testbed service process (started by `cmt run`).
    #[command(hide = true)]
    Service {
        name: String,
        #[arg(long)]
        run: PathBuf,
    },
    /// Parse and check a scenario file; exit 0, or 2 with an error naming file, line and key.
    Validate {
        /// The scenario file (TOML).
        scenario: PathBuf,
    },
    /// Monte Carlo over dispersed copies of BASE.toml; `cmt campaign merge --out DIR SHARD_DIR…` merges shards.
    Campaign(cmt::campaign::CampaignArgs),
    /// Pictures of a finished run (sky projection, S/C frame, separation, margins, rates, timing) as
    /// PNG files in DIR.
    Plot {
        /// Run directory of a finished `cmt sim` or `cmt run`.
        dir: PathBuf,
    },
    /// One self-contained DIR/report.html of a finished run (pictures drawn first if missing).
    Report {
        /// Run directory of a finished `cmt sim` or `cmt run`.
        dir: PathBuf,
    },
}

/// What a subcommand ends with.
enum Outcome {
    Ok,
    /// The run finished but a SPEC §8 property was violated.
    PropertyViolated(String),
    /// Something failed that is not the input's fault.
    Internal(String),
    /// Bad input: the message says what and where.
    BadInput(String),
    /// Another status, with the message for stderr (an interrupted or a degraded run).
    Status(u8, String),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // help and version go to stdout and succeed; usage errors are bad input
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(EXIT_BAD_INPUT)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let outcome = match cli.command {
        Command::Validate { scenario } => validate(&scenario),
        Command::Campaign(args) => campaign(&args),
        Command::Plot { dir } => plot(&dir),
        Command::Report { dir } => report(&dir),
        Command::Sim {
            scenario,
            out,
            quiet,
        } => sim(&scenario, &out, quiet),
        Command::Watch { dir, speed } => {
            match cmt::live::watch::main(&dir, cmt::live::watch::WatchOpts { speed }) {
                Ok(()) => Outcome::Ok,
                Err(e) => Outcome::BadInput(format!("error: {e}")),
            }
        }
        Command::Run {
            scenario,
            out,
            speed,
            realtime,
            no_fifo,
            no_mlock,
            no_affinity,
            no_restart,
            lockstep,
            quiet,
        } => run(
            &scenario,
            &out,
            cmt::testbed::RunOpts {
                speed: if realtime { 1.0 } else { speed },
                rt: cmt::testbed::RtOpts {
                    fifo: !no_fifo,
                    mlock: !no_mlock,
                    affinity: !no_affinity,
                },
                restart: !no_restart,
                lockstep,
                quiet,
            },
        ),
        Command::Ground { dir, command } => ground(&dir, &command),
        Command::Fault { dir, fault } => match cmt::testbed::fault(&dir, &fault) {
            Ok(m) => {
                println!("{m}");
                Outcome::Ok
            }
            Err(e) if e.starts_with("bad input: ") => {
                Outcome::BadInput(e["bad input: ".len()..].to_string())
            }
            Err(e) => Outcome::Internal(e),
        },
        Command::Service { name, run } => return cmt::testbed::service_main(&name, &run),
        Command::BenchPong { run, mode } => match cmt::bench::pong_main(&run, &mode) {
            Ok(()) => Outcome::Ok,
            Err(e) => Outcome::Internal(e),
        },
        Command::Bench { out, quick } => match cmt::bench::main(&cmt::bench::BenchOpts {
            out: out.clone(),
            quick,
        }) {
            Ok(_) => {
                println!(
                    "benchmarks written: {}/BENCH.md, {}/bench.json",
                    out.display(),
                    out.display()
                );
                Outcome::Ok
            }
            Err(e) => Outcome::Internal(e),
        },
    };
    match outcome {
        Outcome::Ok => ExitCode::SUCCESS,
        Outcome::PropertyViolated(msg) => {
            eprintln!("{msg}");
            ExitCode::from(1)
        }
        Outcome::Internal(msg) => {
            eprintln!("{msg}");
            ExitCode::from(3)
        }
        Outcome::BadInput(msg) => {
            eprintln!("{msg}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
        Outcome::Status(code, msg) => {
            eprintln!("{msg}");
            ExitCode::from(code)
        }
    }
}

fn load(path: &Path) -> Result<Scenario, Outcome> {
    Scenario::load(path).map_err(|e| Outcome::BadInput(format!("error: {e}")))
}

fn validate(path: &Path) -> Outcome {
    let s = match load(path) {
        Ok(s) => s,
        Err(o) => return o,
    };
    let controller = ipc_types::Controller::try_from(s.limits.active)
        .map(|c| c.as_str())
        .unwrap_or("?");
    println!("{}: scenario {:?} is valid", path.display(), s.name);
    println!("  duration          {} s", s.duration_s);
    println!("  controller        {controller}");
    println!(
        "  vectors           {} inertial, {} body",
        s.inertial.len(),
        s.body.len()
    );
    println!("  constraints       {}", s.constraints.len());
    println!("  segments          {}", s.segments.len());
    println!("  ground commands   {}", s.ground.len());
    println!(
        "  plant             {}",
        match &s.plant {
            Some(p) if p.enabled => "enabled",
            Some(_) => "disabled",
            None => "none",
        }
    );
    Outcome::Ok
}

/// `cmt sim` shows its live status only when the run takes longer than this.
const SIM_STATUS_AFTER: std::time::Duration = std::time::Duration::from_secs(1);

fn sim(path: &Path, out: &Path, quiet: bool) -> Outcome {
    let sc = match load(path) {
        Ok(s) => s,
        Err(o) => return o,
    };
    let _taken = match cmt::runs::claim_out_dir(out) {
        Ok(l) => l,
        Err(e) => return Outcome::BadInput(format!("error: {e}")),
    };
    let status = cmt::live::status::Status::start(
        out,
        cmt::live::status::StatusOpts {
            quiet,
            after: SIM_STATUS_AFTER,
        },
    );
    let result = cmt::sim::simulate(&sc, out);
    status.finish();
    match result {
        Ok(o) if o.properties_ok => {
            println!(
                "{}: {} cycles, properties ok; run directory {}",
                sc.name,
                o.cycles,
                out.display()
            );
            Outcome::Ok
        }
        Ok(o) => Outcome::PropertyViolated(format!(
            "{}: {} cycles; a SPEC section 8 property was violated (see {}/summary.json)",
            sc.name,
            o.cycles,
            out.display()
        )),
        Err(cmt::sim::SimError::Input(m)) => Outcome::BadInput(format!("error: {m}")),
        Err(e) => Outcome::Internal(format!("error: {e}")),
    }
}

fn run(path: &Path, out: &Path, opts: cmt::testbed::RunOpts) -> Outcome {
    let (lo, hi) = cmt::testbed::SPEED_RANGE;
    if !(opts.speed.is_finite() && opts.speed >= lo && opts.speed <= hi) {
        return Outcome::BadInput(format!(
            "error: --speed {}: must be in [{lo}, {hi}]",
            ipc_types::compact(opts.speed)
        ));
    }
    match cmt::testbed::supervise(path, out, opts) {
        Ok(v) => verdict(&v, out),
        Err(e) if e.starts_with("bad input: ") => {
            Outcome::BadInput(format!("error: {}", &e["bad input: ".len()..]))
        }
        Err(e) => Outcome::Internal(format!("error: {e}")),
    }
}

/// The final word of a `cmt run`: an interrupted run says so first (its own status), then a violated
/// property (1), then a degraded run (4, never "properties ok" alone).
fn verdict(v: &cmt::testbed::RunVerdict, out: &Path) -> Outcome {
    let dir = out.display();
    let degraded = if v.degraded.is_empty() {
        String::new()
    } else {
        format!("; degraded: {}", v.degraded.join("; "))
    };
    if let Some((signal, at_s, cause)) = &v.interrupted {
        let msg = format!(
            "run interrupted at t = {at_s} s of {} s ({cause}): files complete up to there, see \
             {dir}/summary.json `interrupted`{degraded}",
            v.duration_s
        );
        return match cmt::testbed::signal_number(signal) {
            Some(n) => Outcome::Status(128 + n as u8, msg),
            None => Outcome::Internal(format!("error: {msg}")),
        };
    }
    if !v.properties_ok {
        return Outcome::PropertyViolated(format!(
            "run finished; a SPEC section 8 property was violated (see {dir}/summary.json){degraded}"
        ));
    }
    if !v.degraded.is_empty() {
        return Outcome::Status(
            EXIT_DEGRADED,
            format!(
                "run finished DEGRADED, properties held over what was recorded{degraded} (see \
                 {dir}/summary.json `degraded`)"
            ),
        );
    }
    println!("run finished, properties ok; run directory {dir}");
    Outcome::Ok
}

fn ground(dir: &Path, words: &[String]) -> Outcome {
    match cmt::testbed::ground(dir, words) {
        Ok((true, reason)) => {
            println!("accepted: {reason}");
            Outcome::Ok
        }
        Ok((false, reason)) => {
            println!("rejected: {reason}");
            Outcome::BadInput(format!("command rejected: {reason}"))
        }
        Err(e) if e.starts_with("bad input: ") => {
            Outcome::BadInput(e["bad input: ".len()..].to_string())
        }
        Err(e) => Outcome::Internal(e),
    }
}

fn plot_error(e: cmt::plot::PlotError) -> Outcome {
    match e {
        cmt::plot::PlotError::Input(m) => Outcome::BadInput(format!("error: {m}")),
        cmt::plot::PlotError::Draw(m) => Outcome::Internal(format!("error: {m}")),
    }
}

fn plot(dir: &Path) -> Outcome {
    match cmt::plot::plot_dir(dir) {
        Ok(pics) => {
            for p in &pics {
                println!("{} ({}x{})", dir.join(&p.file).display(), p.width, p.height);
            }
            Outcome::Ok
        }
        Err(e) => plot_error(e),
    }
}

fn report(dir: &Path) -> Outcome {
    match cmt::report::report_dir(dir) {
        Ok(path) => {
            println!("{}", path.display());
            Outcome::Ok
        }
        Err(e) => plot_error(e),
    }
}

fn campaign(args: &cmt::campaign::CampaignArgs) -> Outcome {
    match cmt::campaign::main(args) {
        Ok(f) if f.errors > 0 || f.mismatches > 0 => Outcome::Internal(f.message),
        Ok(f) if f.failed > 0 => Outcome::PropertyViolated(f.message),
        Ok(f) => {
            println!("{}", f.message);
            Outcome::Ok
        }
        Err(cmt::campaign::CampaignError::BadInput(m)) => Outcome::BadInput(m),
        Err(cmt::campaign::CampaignError::Internal(m)) => Outcome::Internal(m),
    }
}
