//! How a run is stopped before its end: the stop signals `cmt run` catches, and the note
//! (`<root>/stop.json`) in which the supervisor tells the recorder why, before it signals the services.

use super::clock::now_ns;
use super::RunConfig;
use crate::bus::Bus;
use crate::runs;
use serde_json::{json, Value};
use std::path::Path;
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};
use std::time::Duration;

/// Why the supervisor stopped a run before its end: `signal` is what stopped the run (a signal's
/// name, or "none" when the supervisor stopped it itself), `cause` says why in words.
#[derive(Debug, Clone, PartialEq)]
pub struct StopNote {
    pub signal: String,
    pub cause: String,
}

const STOP_NOTE: &str = "stop.json";

pub fn write_stop_note(run_id: &str, n: &StopNote) {
    let root = Path::new(&runs::run_root(run_id)).to_path_buf();
    let tmp = root.join("stop.json.tmp");
    let text = json!({"signal": n.signal, "cause": n.cause}).to_string();
    // without the note the recorder still stops cleanly, only with a vaguer cause
    if std::fs::write(&tmp, text).is_ok() {
        std::fs::rename(&tmp, root.join(STOP_NOTE)).ok();
    }
}

/// The recorder, asked to terminate before the run's end: the supervisor's note of why (it writes
/// it just before; a moment is allowed for it), or what the recorder can tell by itself.
pub fn read_stop_note(cfg: &RunConfig, parent: libc::pid_t) -> StopNote {
    let p = Path::new(&runs::run_root(&cfg.run_id)).join(STOP_NOTE);
    let until = now_ns() + 500_000_000;
    loop {
        if let Some(v) = std::fs::read_to_string(&p)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        {
            let s = |k: &str| v[k].as_str().unwrap_or("").to_string();
            return StopNote {
                signal: s("signal"),
                cause: s("cause"),
            };
        }
        // SAFETY: getppid has no failure mode.
        let orphaned = unsafe { libc::getppid() } != parent;
        if orphaned || now_ns() > until {
            return StopNote {
                signal: "SIGTERM".into(),
                cause: if orphaned {
                    "the supervisor (cmt run) died; its services stopped".into()
                } else {
                    "the recorder was sent SIGTERM".into()
                },
            };
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The first stop signal `cmt run` received (0: none).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// The signals that stop a run, and the handlers in place before ours (iceoryx2's), called after it.
const STOP_SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP];
static PREVIOUS_HANDLERS: [AtomicUsize; 3] = [const { AtomicUsize::new(0) }; 3];

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // async-signal-safe: atomics and the previous handler only
    STOP_SIGNAL
        .compare_exchange(0, sig, Ordering::Relaxed, Ordering::Relaxed)
        .ok();
    if let Some(i) = STOP_SIGNALS.iter().position(|s| *s == sig) {
        let prev = PREVIOUS_HANDLERS[i].load(Ordering::Relaxed);
        if prev != libc::SIG_DFL && prev != libc::SIG_IGN {
            // SAFETY: `prev` was installed without SA_SIGINFO (checked when it was saved), so it is a
            // handler taking the signal number.
            let f: extern "C" fn(libc::c_int) = unsafe { std::mem::transmute(prev) };
            f(sig);
        }
    }
}

/// Note SIGINT, SIGTERM and SIGHUP to the supervisor (see [`signal_stop_note`]), after whatever
/// handler was there (iceoryx2's), which ours then calls. Installed when `cmt run` starts, and again
/// once iceoryx2 has installed its own (it does on first use, replacing ours).
pub fn install_stop_handlers() {
    let ours = on_stop_signal as extern "C" fn(libc::c_int) as usize;
    for (i, sig) in STOP_SIGNALS.iter().enumerate() {
        // SAFETY: sigaction with a zeroed struct, our handler and an empty mask; `old` is ours.
        unsafe {
            let mut new: libc::sigaction = std::mem::zeroed();
            new.sa_sigaction = ours;
            libc::sigemptyset(&mut new.sa_mask);
            let mut old: libc::sigaction = std::mem::zeroed();
            let replaced = libc::sigaction(*sig, &new, &mut old) == 0;
            if replaced && old.sa_sigaction != ours && old.sa_flags & libc::SA_SIGINFO == 0 {
                PREVIOUS_HANDLERS[i].store(old.sa_sigaction, Ordering::Relaxed);
            }
        }
    }
}

/// [`install_stop_handlers`] again after iceoryx2 has installed its handlers (a signal it took in
/// between counts as SIGTERM: it does not say which).
pub fn catch_stop_signals(bus: &Bus) {
    if super::clock::terminating(bus) {
        STOP_SIGNAL
            .compare_exchange(0, libc::SIGTERM, Ordering::Relaxed, Ordering::Relaxed)
            .ok();
    }
    install_stop_handlers();
}

fn signal_name(sig: libc::c_int) -> String {
    match sig {
        libc::SIGINT => "SIGINT".into(),
        libc::SIGTERM => "SIGTERM".into(),
        libc::SIGHUP => "SIGHUP".into(),
        n => format!("signal {n}"),
    }
}

/// The signal number of a [`StopNote::signal`] name, if it is one.
pub fn signal_number(name: &str) -> Option<i32> {
    STOP_SIGNALS
        .iter()
        .copied()
        .find(|s| signal_name(*s) == name)
}

/// A stop signal received by `cmt run`, as the note to its services.
pub fn signal_stop_note() -> Option<StopNote> {
    match STOP_SIGNAL.load(Ordering::Relaxed) {
        0 => None,
        sig => Some(StopNote {
            signal: signal_name(sig),
            cause: format!("{} to cmt run", signal_name(sig)),
        }),
    }
}
