//! The clients of a live run: `cmt ground DIR …` (a ground command and its reply) and `cmt fault DIR
//! …` (a fault injected from outside). Both act on a live run only.

use super::clock::now_ns;
use super::ports::Ports;
use super::RunConfig;
use crate::bus::Bus;
use crate::faults::Kind;
use crate::runs;
use crate::topology::{self, Party};
use ipc_types::*;
use serde_json::Value;
use std::path::Path;
use std::time::Duration;

/// The run writing `dir`, if it is live: `cmt ground` and `cmt fault` act on nothing else.
fn live_run(dir: &Path) -> Result<RunConfig, String> {
    let cfg = RunConfig::load(dir).map_err(|e| format!("bad input: {e}"))?;
    if !runs::is_live(&cfg.run_id) {
        return Err(format!(
            "bad input: {}: the run there is not live (it has ended); ground commands and faults act \
             on a live run only",
            dir.display()
        ));
    }
    Ok(cfg)
}

/// A client's connection to a live run.
fn join(cfg: &RunConfig, what: &str) -> Result<Bus, String> {
    Bus::open(&cfg.run_id, &format!("{what}-{}", std::process::id())).map_err(|e| e.to_string())
}

/// A service process of a live run, found by its pid in processes.json and checked to be that service
/// of that run (its command line), held through a pidfd: a pid reused by another process since is
/// never signalled.
struct OwnService {
    pid: i32,
    name: String,
    pidfd: Option<std::os::fd::OwnedFd>,
}

impl OwnService {
    fn find(dir: &Path, cfg: &RunConfig, name: &str) -> Result<OwnService, String> {
        use std::os::fd::FromRawFd;
        let p = dir.join("processes.json");
        let t =
            std::fs::read_to_string(&p).map_err(|e| format!("bad input: {}: {e}", p.display()))?;
        let v: Value =
            serde_json::from_str(&t).map_err(|e| format!("bad input: {}: {e}", p.display()))?;
        let pid = v[name]
            .as_u64()
            .and_then(|p| i32::try_from(p).ok())
            .ok_or_else(|| format!("bad input: no process {name} in {}", p.display()))?;
        // SAFETY: pidfd_open(pid, 0) returns a new descriptor or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid, 0) };
        // SAFETY: a descriptor pidfd_open just gave us, owned from here on.
        let pidfd = (fd >= 0).then(|| unsafe { std::os::fd::OwnedFd::from_raw_fd(fd as i32) });
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<String> = cmdline
            .split(|b| *b == 0)
            .skip(1)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let want = ["service", name, "--run", &cfg.out.to_string_lossy(), ""];
        if args != want {
            return Err(format!(
                "bad input: pid {pid} (`{name}` in {}) is not a process of this run",
                p.display()
            ));
        }
        let s = OwnService {
            pid,
            name: name.to_string(),
            pidfd,
        };
        // the command line read above is this process's if it is still the one the pidfd holds
        s.signal(0)?;
        Ok(s)
    }

    fn signal(&self, sig: libc::c_int) -> Result<(), String> {
        let r = match &self.pidfd {
            // SAFETY: pidfd_send_signal on a pidfd we own, no siginfo.
            Some(fd) => unsafe {
                libc::syscall(
                    libc::SYS_pidfd_send_signal,
                    std::os::fd::AsRawFd::as_raw_fd(fd),
                    sig,
                    std::ptr::null::<libc::siginfo_t>(),
                    0,
                ) as i32
            },
            // no pidfds (a kernel before 5.3): the pid, checked a moment ago
            // SAFETY: plain kill.
            None => unsafe { libc::kill(self.pid, sig) },
        };
        if r == 0 {
            Ok(())
        } else {
            Err(format!(
                "bad input: {} (pid {}) is not running any more: {}",
                self.name,
                self.pid,
                std::io::Error::last_os_error()
            ))
        }
    }
}

/// `cmt ground DIR COMMAND…`: send a ground command to the live run and wait for the reply.
pub fn ground(dir: &Path, words: &[String]) -> Result<(bool, String), String> {
    let refs: Vec<&str> = words.iter().map(String::as_str).collect();
    let mut cmd = crate::ground::parse_ground(&refs).map_err(|e| format!("bad input: {e}"))?;
    let cfg = live_run(dir)?;
    let bus = join(&cfg, "ground")?;
    let ports = Ports::new(&bus, Party::GroundClient);
    let rep = ports
        .subscriber(&topology::GROUND_REPLY)
        .map_err(|e| e.to_string())?;
    let p = ports
        .publisher(&topology::GROUND)
        .map_err(|e| e.to_string())?;
    cmd.seq = ((std::process::id() as u64) << 32) | (now_ns() as u64 & 0xffff_ffff);
    cmd.exec_epoch = 0;
    // give the new ports a moment to connect, then send
    std::thread::sleep(Duration::from_millis(50));
    p.send(cmd).map_err(|e| e.to_string())?;
    let deadline = now_ns() + 5_000_000_000 + (2.0 * DETECT_PERIOD_S * 1e9 / cfg.speed) as i64;
    while now_ns() < deadline {
        while let Ok(Some(r)) = rep.recv() {
            if r.seq == cmd.seq {
                return Ok((r.accepted == 1, r.reason.as_str().to_string()));
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Err("no reply from the constraint monitor (is the run live?)".into())
}

/// Busy-loop threads for `seconds` (wall clock) on `threads` threads (0 = one per CPU).
pub fn cpu_load(seconds: f64, threads: u32) -> Vec<std::thread::JoinHandle<()>> {
    let n = if threads == 0 {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    } else {
        threads as usize
    };
    let until = now_ns() + (seconds * 1e9) as i64;
    (0..n)
        .map(|_| {
            std::thread::spawn(move || {
                let mut x = 0u64;
                while now_ns() < until {
                    for i in 0..10_000u64 {
                        x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
                    }
                    std::hint::black_box(x);
                }
            })
        })
        .collect()
}

/// The epoch a live run is at: by the clock, or in lock-step the recorder's latest progress.
fn live_epoch(cfg: &RunConfig, ports: &Ports) -> u64 {
    if !cfg.lockstep {
        return cfg.current_epoch();
    }
    let Ok(sub) = ports.subscriber(&topology::PROGRESS) else {
        return 0;
    };
    let until = now_ns() + 300_000_000;
    let mut rows = 0;
    while now_ns() < until {
        while let Ok(Some(p)) = sub.recv() {
            rows = rows.max(p.rows);
        }
        if rows > 0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    rows
}

/// `cmt fault DIR FAULT…`: inject a fault into the live run writing DIR (syntax: [`crate::faults`]).
pub fn fault(dir: &Path, words: &[String]) -> Result<String, String> {
    let refs: Vec<&str> = words.iter().map(String::as_str).collect();
    let f = crate::faults::parse_fault(&refs).map_err(|e| format!("bad input: {e}"))?;
    let cfg = live_run(dir)?;
    let target = if matches!(f.kind, Kind::Kill | Kind::Stop) {
        Some(OwnService::find(dir, &cfg, &f.target)?)
    } else {
        None
    };
    let bus = join(&cfg, "fault")?;
    let ports = Ports::new(&bus, Party::FaultClient);
    let ev_p = ports
        .publisher(&topology::EVENTS)
        .map_err(|e| e.to_string())?;
    let k = live_epoch(&cfg, &ports);
    std::thread::sleep(Duration::from_millis(50));
    let text = format!("fault injected from outside: {}", f.describe());
    // the event is the record of the injection; the fault acts without it
    ev_p.send(Event::new(k, Severity::WarningHi, EventKind::Fault, &text))
        .ok();
    match (f.kind, &target) {
        (Kind::Kill, Some(t)) => t.signal(libc::SIGKILL)?,
        (Kind::Stop, Some(t)) => {
            t.signal(libc::SIGSTOP)?;
            std::thread::sleep(Duration::from_secs_f64(f.value));
            t.signal(libc::SIGCONT)?;
        }
        (Kind::Load, _) => {
            for h in cpu_load(f.value, f.count) {
                // a load thread only spins; one that panicked has nothing to report
                h.join().ok();
            }
        }
        _ => {
            let fp = ports
                .publisher(&topology::FAULT)
                .map_err(|e| e.to_string())?;
            std::thread::sleep(Duration::from_millis(50));
            fp.send(f.to_message(std::process::id() as u64, 0))
                .map_err(|e| e.to_string())?;
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    Ok(format!("injected at epoch {k}: {}", f.describe()))
}
