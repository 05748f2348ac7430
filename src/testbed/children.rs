//! The supervisor's service processes: started, watched (deaths, stops), restarted, signalled,
//! stopped, and listed in `processes.json`.

use super::clock::now_ns;
use super::runner::{EXIT_IO, IO_ERROR_FILE};
use super::RunConfig;
use crate::runs;
use crate::topology::Role;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::os::fd::RawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

/// Deaths within this much wall time that make a service one that cannot be kept running.
const RESTART_WINDOW_NS: i64 = 10_000_000_000;
const MAX_RESTARTS_IN_WINDOW: usize = 5;

/// What happened to a service since the last look.
pub enum Change {
    /// It died; it is restarted next.
    Died {
        role: Role,
        pid: u32,
        status: ExitStatus,
    },
    /// It was stopped (SIGSTOP) or continued.
    Stopped { role: Role, pid: u32, stopped: bool },
}

/// The service processes of a run.
pub struct Children {
    out: PathBuf,
    /// The run's locks, inherited by every service.
    held: [RawFd; 2],
    kids: BTreeMap<Role, Child>,
    pub restarts: BTreeMap<Role, u32>,
    deaths: BTreeMap<Role, Vec<i64>>,
    stopped: BTreeMap<Role, bool>,
}

impl Children {
    /// Start every service, in [`Role::START`] order, and list them in `processes.json`.
    pub fn start(out: &Path, held: [RawFd; 2]) -> Result<Children, String> {
        let mut kids = BTreeMap::new();
        for r in Role::START {
            let c = spawn(r, out, &held).map_err(|e| format!("cannot start {}: {e}", r.name()))?;
            kids.insert(r, c);
        }
        let c = Children {
            out: out.to_path_buf(),
            held,
            kids,
            restarts: BTreeMap::new(),
            deaths: BTreeMap::new(),
            stopped: BTreeMap::new(),
        };
        c.write_processes();
        Ok(c)
    }

    /// Signal `role`'s process if it is still running; its pid if it was signalled.
    pub fn signal(&mut self, role: Role, sig: libc::c_int) -> Option<u32> {
        let c = self.kids.get_mut(&role)?;
        signal_child(c, sig).then(|| c.id())
    }

    /// SIGCONT to `role`'s process if it is still process `pid` (a restarted one was never stopped).
    pub fn continue_if(&mut self, role: Role, pid: u32) {
        if let Some(c) = self.kids.get_mut(&role).filter(|c| c.id() == pid) {
            signal_child(c, libc::SIGCONT);
        }
    }

    /// Look at every service: restart one that died (unless `finished(role, status)`: its exit is the
    /// end of its work), note one stopped or continued; `on_change` hears of each (before the
    /// restart). An error says why the run must end (a service that cannot be kept running).
    pub fn check(
        &mut self,
        cfg: &RunConfig,
        now: i64,
        restart: bool,
        finished: impl Fn(Role, ExitStatus) -> bool,
        mut on_change: impl FnMut(Change),
    ) -> Result<(), String> {
        let mut respawned = false;
        for (&role, child) in self.kids.iter_mut() {
            let pid = child.id();
            let Ok(Some(status)) = child.try_wait() else {
                let stopped = is_stopped(pid);
                if self.stopped.insert(role, stopped).unwrap_or(false) != stopped {
                    on_change(Change::Stopped { role, pid, stopped });
                }
                continue;
            };
            if finished(role, status) || !restart {
                continue;
            }
            let deaths = self.deaths.entry(role).or_default();
            if let Some(cause) = cannot_restart(cfg, role, status, deaths, now) {
                return Err(cause);
            }
            on_change(Change::Died { role, pid, status });
            if let Ok(c) = spawn(role, &self.out, &self.held) {
                *child = c;
                respawned = true;
                *self.restarts.entry(role).or_default() += 1;
            }
        }
        if respawned {
            self.write_processes();
        }
        Ok(())
    }

    /// Stop the services: the producers first, so the recorder, stopped last, has everything they
    /// published and completes the files (an interrupted run's rows end where its data ends).
    pub fn stop(&mut self) {
        let (mut rec, mut others): (Vec<_>, Vec<_>) = self
            .kids
            .iter_mut()
            .map(|(r, c)| (*r == Role::Recorder, c))
            .partition(|(r, _)| *r);
        let mut others: Vec<&mut Child> = others.iter_mut().map(|(_, c)| &mut **c).collect();
        terminate_all(&mut others, Duration::from_secs(3));
        let mut rec: Vec<&mut Child> = rec.iter_mut().map(|(_, c)| &mut **c).collect();
        terminate_all(&mut rec, Duration::from_secs(10));
    }

    /// Restarts per service, by name (summary.json `restarts`).
    pub fn restarts_by_name(&self) -> BTreeMap<String, u32> {
        self.restarts
            .iter()
            .map(|(r, n)| (r.name().to_string(), *n))
            .collect()
    }

    /// `processes.json`, replaced atomically.
    fn write_processes(&self) {
        let mut m = serde_json::Map::new();
        m.insert("supervisor".into(), json!(std::process::id()));
        for (r, c) in &self.kids {
            m.insert(r.name().into(), json!(c.id()));
        }
        let tmp = self.out.join("processes.json.tmp");
        // scripts read the file; a failed write leaves the previous list, as a failed rename does
        if std::fs::write(&tmp, Value::Object(m).to_string() + "\n").is_ok() {
            std::fs::rename(&tmp, self.out.join("processes.json")).ok();
        }
    }
}

/// Start service `role` of the run writing `dir`. The service gets its own process group (a Ctrl-C
/// at the terminal reaches the supervisor alone, which stops the services in order), SIGTERM when
/// the supervisor dies (so no service outlives its run), and the run's locks (`held`). The
/// parent-death signal follows the thread that forks: call this from the supervisor's main thread.
fn spawn(role: Role, dir: &Path, held: &[RawFd]) -> std::io::Result<Child> {
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe()?;
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join(format!("{}.log", role.name())))?;
    let parent = std::process::id() as libc::pid_t;
    let fds = held.to_vec();
    let mut cmd = Command::new(exe);
    cmd.args(["service", role.name(), "--run"])
        .arg(dir)
        .stdin(std::process::Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .process_group(0);
    // SAFETY: the closure runs between fork and exec and makes only async-signal-safe system calls
    // (fcntl, prctl, getppid) on memory allocated before the fork.
    unsafe { cmd.pre_exec(move || service_setup(parent, &fds)) };
    cmd.spawn()
}

/// In a new service process, before exec: keep the run's locks open across exec, and stop when the
/// supervisor dies (also if it died before this call).
fn service_setup(parent: libc::pid_t, held: &[RawFd]) -> std::io::Result<()> {
    for &fd in held {
        // SAFETY: clears FD_CLOEXEC on a descriptor the supervisor owns (this process's copy only).
        if unsafe { libc::fcntl(fd, libc::F_SETFD, 0) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    // SAFETY: plain prctl on this process.
    if unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: getppid has no failure mode.
    if unsafe { libc::getppid() } != parent {
        return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
    }
    Ok(())
}

/// Signal a child of ours that is still running (an exited child may have been reaped, and its pid
/// given to another process). Whether it was signalled.
fn signal_child(c: &mut Child, sig: libc::c_int) -> bool {
    if !matches!(c.try_wait(), Ok(None)) {
        return false;
    }
    // SAFETY: a signal to our own unreaped child.
    unsafe { libc::kill(c.id() as libc::pid_t, sig) == 0 }
}

/// SIGTERM to every child still running, then SIGKILL to those still running after `grace`.
fn terminate_all(kids: &mut [&mut Child], grace: Duration) {
    for c in kids.iter_mut() {
        signal_child(c, libc::SIGTERM);
    }
    let until = now_ns() + grace.as_nanos() as i64;
    for c in kids.iter_mut() {
        while matches!(c.try_wait(), Ok(None)) {
            if now_ns() > until {
                c.kill().ok();
                c.wait().ok();
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// Service `role` died (`status`) at `now`: why it must not be restarted, if so — it could not write
/// the run directory (a restart would fail the same way), or it keeps dying.
fn cannot_restart(
    cfg: &RunConfig,
    role: Role,
    status: ExitStatus,
    deaths: &mut Vec<i64>,
    now: i64,
) -> Option<String> {
    let name = role.name();
    if status.code() == Some(EXIT_IO) {
        let p = Path::new(&runs::run_root(&cfg.run_id)).join(IO_ERROR_FILE);
        let why = std::fs::read_to_string(p)
            .unwrap_or_else(|_| format!("cannot write {}", cfg.out.display()));
        return Some(format!("{name}: {why}"));
    }
    deaths.retain(|t| now - t < RESTART_WINDOW_NS);
    deaths.push(now);
    (deaths.len() > MAX_RESTARTS_IN_WINDOW).then(|| {
        format!(
            "{name} died {} times within {} s (last: {status}); not restarted again (see {})",
            deaths.len(),
            RESTART_WINDOW_NS / 1_000_000_000,
            cfg.out.join(format!("{name}.log")).display()
        )
    })
}

/// Is the process stopped (SIGSTOP)? From /proc.
fn is_stopped(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rsplit(')')
                .next()
                .map(|r| r.trim_start().starts_with('T'))
        })
        .unwrap_or(false)
}
