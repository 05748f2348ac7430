//! The real-time setup of a service process: SCHED_FIFO at its role's priority, mlockall, CPU
//! affinity (each where permitted; a refusal is a warning in the process's log and the run goes on).

use super::RtOpts;
use crate::topology::{Cpu, Role};
use serde_json::{json, Value};

/// Online CPUs (at least 1).
pub fn online_cpus() -> usize {
    // SAFETY: sysconf is a plain query.
    unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize
}

fn warn(role: Role, what: &str, then: &str) {
    eprintln!(
        "warning: {}: {what} ({}){then}",
        role.name(),
        std::io::Error::last_os_error()
    );
}

/// SCHED_FIFO at the role's priority; the policy and priority in force.
fn fifo(role: Role) -> (&'static str, i32) {
    let prio = role.spec().priority;
    let p = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain syscall on this process with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
        ("SCHED_FIFO", prio)
    } else {
        warn(role, "SCHED_FIFO not permitted", "; running SCHED_OTHER");
        ("SCHED_OTHER", 0)
    }
}

fn mlock(role: Role) -> bool {
    // SAFETY: plain syscall.
    let ok = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0;
    if !ok {
        warn(role, "mlockall not permitted", "");
    }
    ok
}

/// Pin the process to its role's CPU; the CPU, if permitted.
fn pin(role: Role) -> Option<usize> {
    let cpu = match role.spec().cpu {
        Cpu::First => 0,
        Cpu::Last => online_cpus() - 1,
    };
    // SAFETY: the cpu set is zeroed and filled with a valid index before use.
    let r = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if r != 0 {
        warn(role, "CPU affinity not permitted", "");
    }
    (r == 0).then_some(cpu)
}

/// Apply the real-time setup where permitted; what is in force (summary.json `realtime`).
pub fn setup(role: Role, o: RtOpts) -> Value {
    let mut st = serde_json::Map::new();
    let (sched, priority) = if o.fifo {
        fifo(role)
    } else {
        ("SCHED_OTHER", 0)
    };
    st.insert("sched".into(), json!(sched));
    if o.fifo {
        st.insert("priority".into(), json!(priority));
    }
    st.insert("mlockall".into(), json!(o.mlock && mlock(role)));
    if o.affinity {
        st.insert("cpu".into(), json!(pin(role)));
    }
    Value::Object(st)
}

/// Leave SCHED_FIFO (a service whose cycles are over, before its ports and node drop).
pub fn step_down() {
    let p = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on this process with a valid parameter struct; failure changes nothing.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) };
}
