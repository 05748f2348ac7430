//! Run identity and ownership: who a run's files belong to and whether the run is live.
//!
//! - A run id is 16 hex digits, always: the supervisor's pid (8) and 32 random bits (8). Nothing ever
//!   parses it; it only has to be unique and unguessable (another user cannot prepare files under a name
//!   a future run will use).
//! - Every run's iceoryx2 root path is `<base>/<id>/`, `<base>` being `/tmp/cmt-iox2-<uid>/`: created
//!   mode 0700, and refused if it is a symbolic link, belongs to another user or is open to others.
//! - Liveness is a lock the run holds, never a name or a pid: `<root>/live.lock` is `flock`ed (shared)
//!   by the supervisor, and every service inherits that open file, so the lock is held while any
//!   process of the run lives. A run is live exactly when an exclusive lock on it cannot be taken.
//! - [`cleanup_stale_runs`] removes the root path and shared-memory files (`/dev/shm/cmt_<id>_…`) of a
//!   run only while it holds that exclusive lock itself, so it can never remove a live run's files.
//! - An output directory is written by one `cmt sim`/`cmt run` at a time: [`OutLock`] holds an
//!   exclusive `flock` on the directory itself (inherited by the services as well).

use std::fs::File;
use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The lock file in a run's root path.
const LIVE_LOCK: &str = "live.lock";
/// A root path without its lock file is one being created; after this long it is a leftover.
const UNLOCKED_ROOT_GRACE_S: u64 = 60;

fn euid() -> u32 {
    // SAFETY: geteuid has no failure mode.
    unsafe { libc::geteuid() }
}

/// Where this user's run root paths live.
pub fn base_dir() -> PathBuf {
    PathBuf::from(format!("/tmp/cmt-iox2-{}", euid()))
}

/// Root path of a run's iceoryx2 resources (with a trailing slash, as iceoryx2 wants it).
pub fn run_root(run_id: &str) -> String {
    format!("{}/{run_id}/", base_dir().display())
}

/// The base directory, created if missing; an error if it is not ours alone.
fn ensure_base() -> io::Result<PathBuf> {
    let base = base_dir();
    match std::fs::DirBuilder::new().mode(0o700).create(&base) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io::Error::new(e.kind(), format!("{}: {e}", base.display()))),
    }
    let m = std::fs::symlink_metadata(&base)?;
    let bad = |why: String| {
        Err(io::Error::new(
            io::ErrorKind::PermissionDenied,
            format!("{}: {why}; remove it", base.display()),
        ))
    };
    if !m.file_type().is_dir() {
        return bad("not a directory".into());
    }
    if m.uid() != euid() {
        return bad(format!("belongs to uid {}, not to this user", m.uid()));
    }
    if m.mode() & 0o077 != 0 {
        std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o700))?;
    }
    Ok(base)
}

/// 32 bits from the kernel's random source.
fn random_u32() -> u32 {
    let mut b = [0u8; 4];
    // SAFETY: getrandom writes at most 4 bytes into the buffer we own.
    let n = unsafe { libc::getrandom(b.as_mut_ptr().cast(), 4, 0) };
    if n == 4 {
        u32::from_ne_bytes(b)
    } else {
        // no getrandom: the clock's low bits (the pid keeps the id unique among live runs)
        crate::testbed::now_ns() as u32
    }
}

/// A fresh run id: 16 hex digits.
pub fn new_run_id() -> String {
    format!("{:08x}{:08x}", std::process::id(), random_u32())
}

/// `flock` without blocking; `Ok(false)` when another open file holds a conflicting lock.
fn try_flock(f: &File, op: libc::c_int) -> io::Result<bool> {
    // SAFETY: flock on a descriptor we own.
    if unsafe { libc::flock(f.as_raw_fd(), op | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(e)
    }
}

/// A run's hold on its identity: the root path exists and its lock is held while this (or a process
/// that inherited [`RunLease::fd`]) lives.
pub struct RunLease {
    id: String,
    lock: File,
}

impl RunLease {
    /// A new run: a fresh id, its root path (mode 0700) and its lock, held. The lock file is locked
    /// before it gets its name, so no cleanup ever sees a new run's root path unlocked.
    pub fn create() -> io::Result<RunLease> {
        let base = ensure_base()?;
        loop {
            let id = new_run_id();
            let root = base.join(&id);
            match std::fs::DirBuilder::new().mode(0o700).create(&root) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(io::Error::new(e.kind(), format!("{}: {e}", root.display()))),
            }
            let tmp = root.join(".live.lock.new");
            let lock = std::fs::OpenOptions::new()
                .create_new(true)
                .write(true)
                .mode(0o600)
                .open(&tmp)?;
            if !try_flock(&lock, libc::LOCK_SH)? {
                return Err(io::Error::other(format!(
                    "{}: locked by another",
                    tmp.display()
                )));
            }
            std::fs::rename(&tmp, root.join(LIVE_LOCK))?;
            return Ok(RunLease { id, lock });
        }
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    /// The lock's descriptor, for processes of the run to inherit.
    pub fn fd(&self) -> RawFd {
        self.lock.as_raw_fd()
    }
}

/// Is run `run_id` live (some process of it still holds its lock)?
pub fn is_live(run_id: &str) -> bool {
    let Ok(f) = File::open(Path::new(&run_root(run_id)).join(LIVE_LOCK)) else {
        return false;
    };
    // an exclusive lock we could take is released when `f` closes
    !try_flock(&f, libc::LOCK_EX).unwrap_or(false)
}

/// The run's files in /dev/shm (iceoryx2 names them `<prefix><hash>…`, the prefix being `cmt_<run id>_`).
pub fn shm_files(run_id: &str) -> Vec<PathBuf> {
    let prefix = format!("cmt_{run_id}_");
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// Make the run's shared-memory files private to this user: iceoryx2 0.10 creates its node-counter
/// segment (`…global_mgmt`) readable and writable by everyone, the others 0600.
pub fn restrict_shm_files(run_id: &str) {
    for f in shm_files(run_id) {
        if let Ok(m) = std::fs::symlink_metadata(&f) {
            if m.uid() == euid() && m.mode() & 0o077 != 0 {
                // best effort: a file removed meanwhile needs nothing
                std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).ok();
            }
        }
    }
}

/// Delete a finished run's shared-memory files, then its root path (iceoryx2 removes what its live
/// nodes own, this catches what killed processes left). Best effort: what is already gone is fine.
pub fn remove_run_files(run_id: &str) {
    for f in shm_files(run_id) {
        std::fs::remove_file(f).ok();
    }
    std::fs::remove_dir_all(run_root(run_id)).ok();
}

/// Is this root path a leftover: its lock can be taken (held in the returned file while removing), or
/// it never got a lock file and is older than the creation grace.
fn stale_root(root: &Path) -> Option<Option<File>> {
    match File::open(root.join(LIVE_LOCK)) {
        Ok(f) => try_flock(&f, libc::LOCK_EX)
            .ok()
            .filter(|got| *got)
            .map(|_| Some(f)),
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            let age = std::fs::metadata(root)
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())?;
            (age.as_secs() > UNLOCKED_ROOT_GRACE_S).then_some(None)
        }
        Err(_) => None,
    }
}

/// Remove the root paths and shared-memory files of this user's runs that no process holds any more.
pub fn cleanup_stale_runs() {
    let Ok(rd) = std::fs::read_dir(base_dir()) else {
        return;
    };
    for e in rd.flatten() {
        let id = e.file_name().to_string_lossy().to_string();
        if let Some(held) = stale_root(&e.path()) {
            remove_run_files(&id);
            drop(held);
        }
    }
}

/// One writer per output directory: an exclusive `flock` on the directory, held while this lives (and
/// by the processes that inherit [`OutLock::fd`]).
pub struct OutLock {
    dir: File,
}

impl OutLock {
    /// Lock `dir` (which must exist); an error naming the directory when another run holds it.
    pub fn acquire(dir: &Path) -> Result<OutLock, String> {
        let f = File::open(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        match try_flock(&f, libc::LOCK_EX) {
            Ok(true) => Ok(OutLock { dir: f }),
            Ok(false) => Err(format!(
                "{}: another cmt run or cmt sim is writing this directory; wait for it to end or \
                 choose another --out",
                dir.display()
            )),
            Err(e) => Err(format!("{}: cannot lock: {e}", dir.display())),
        }
    }

    pub fn fd(&self) -> RawFd {
        self.dir.as_raw_fd()
    }
}

/// Is `name` a file `cmt sim`, `cmt run`, `cmt plot` or `cmt report` writes into a run directory?
fn is_cmt_output(name: &str) -> bool {
    const FILES: &[&str] = &[
        "telemetry.csv",
        "events.jsonl",
        "summary.json",
        "summary.json.tmp",
        "scenario.toml",
        "timing.csv",
        "processes.json",
        "processes.json.tmp",
        "run.json",
        "recorder.done",
        crate::record::STATE_FILE,
        "recorder.state.json.tmp",
        "report.html",
        "timing.png",
    ];
    let picture = |prefix: &str| name.starts_with(prefix) && name.ends_with(".png");
    FILES.contains(&name)
        || crate::plot::STANDARD_PICTURES.contains(&name)
        || picture("sky_")
        || picture("scframe_")
        || (name.starts_with("rt_") && name.ends_with(".json"))
        || crate::topology::Role::CYCLE
            .iter()
            .any(|r| name.strip_suffix(".log") == Some(r.name()))
}

/// Take `dir` for one run: created if missing (`--out` naming something that is not a directory is
/// refused), locked ([`OutLock`]), and emptied of the files an earlier run, picture or report left
/// there, so that nothing in it is from another run. Files cmt does not write are left alone.
pub fn claim_out_dir(dir: &Path) -> Result<OutLock, String> {
    let shown = dir.display();
    if dir.exists() && !dir.is_dir() {
        return Err(format!("--out {shown}: not a directory"));
    }
    std::fs::create_dir_all(dir).map_err(|e| format!("--out {shown}: {e}"))?;
    let lock = OutLock::acquire(dir)?;
    let rd = std::fs::read_dir(dir).map_err(|e| format!("--out {shown}: {e}"))?;
    for e in rd.flatten() {
        let is_file = e.file_type().is_ok_and(|t| t.is_file());
        if is_file && is_cmt_output(&e.file_name().to_string_lossy()) {
            std::fs::remove_file(e.path()).map_err(|err| {
                format!(
                    "{}: cannot remove an earlier run's file: {err}",
                    e.path().display()
                )
            })?;
        }
    }
    Ok(lock)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_have_one_format() {
        for _ in 0..64 {
            let id = new_run_id();
            assert_eq!(id.len(), 16, "{id}");
            assert!(id.bytes().all(|b| b.is_ascii_hexdigit()), "{id}");
            assert!(id.starts_with(&format!("{:08x}", std::process::id())));
        }
    }

    #[test]
    fn a_lease_is_live_until_dropped_and_only_then_cleaned_up() {
        let lease = RunLease::create().unwrap();
        let id = lease.id().to_string();
        let root = PathBuf::from(run_root(&id));
        assert!(is_live(&id));
        let meta = std::fs::metadata(&root).unwrap();
        assert_eq!(meta.mode() & 0o777, 0o700);
        cleanup_stale_runs();
        assert!(root.exists(), "a live run's root was removed");
        drop(lease);
        assert!(!is_live(&id));
        cleanup_stale_runs();
        assert!(!root.exists(), "a dead run's root was kept");
    }

    #[test]
    fn an_output_directory_takes_one_writer() {
        let d = std::env::temp_dir().join(format!("cmt-outlock-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let first = OutLock::acquire(&d).unwrap();
        let second = OutLock::acquire(&d);
        assert!(second.is_err_and(|e| e.contains("another cmt run")));
        drop(first);
        assert!(OutLock::acquire(&d).is_ok());
        std::fs::remove_dir_all(&d).ok();
    }
}
