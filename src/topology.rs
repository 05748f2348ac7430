//! The process graph of the testbed, in one place: the roles (each a service process of `cmt run`,
//! with its step function, scheduling priority, CPU, release rule and deadline) and the edges between
//! them (topic, message type, producers, consumers, history, buffer).
//!
//! `cmt run` starts one process per [`Role`] (in [`Role::START`] order) and every port a process opens
//! is an [`Edge`] of this table, checked against its producers or consumers
//! (`crate::testbed::ports`); `cmt sim` runs the same step functions in one process, in
//! [`Role::CYCLE`] order. The tables of docs/TESTBED.md are generated from here
//! ([`process_table`], [`topic_table`]; a unit test keeps them in step).
//!
//! Epoch `k` is released at `t0 + k·P`, `P = 125 ms / speed`.

use ipc_types::{
    AcmCommand, AvoidRequest, AvoidResult, CmtCommand, DetectCheckpoint, DetectTelemetry, Event,
    FaultCommand, GroundCommand, GroundReply, PlantState, Progress, TimingRecord, VectorSet,
};
use std::marker::PhantomData;

/// A service process of the testbed. Declared in the order of the names, so that whatever is kept
/// by role (the supervisor's processes, their restarts) is visited in the order of `processes.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    Acm,
    Avoid,
    Detect,
    Ivp,
    Plant,
    Recorder,
}

/// Where a role runs when CPU affinity is requested.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cpu {
    /// CPU 0, shared by the sources, avoidance and the recorder.
    First,
    /// The last CPU, detection's and the controller's: detection busy-polls for ACM's command around
    /// the release, so it must not share a CPU with ACM.
    Last,
}

/// What starts a role's cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Release {
    /// Its own clock at `k·P − lead_halves·P/2` (in lock-step: the supervisor's release bound; a
    /// non-zero lead releases epoch `k` together with `k − 1`).
    Clock { lead_halves: i64 },
    /// Its inputs of epoch `k`, waited for until `k·P + wait_tenths·P/10` at most. `skip_missed`: in
    /// real time, a release found a whole period past skips to the current epoch (no backlog).
    Inputs { wait_tenths: i64, skip_missed: bool },
    /// A request, released at `16j·P`.
    Request,
    /// Whatever comes (it writes the run directory).
    Any,
}

/// When a role's cycle is due.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deadline {
    /// The end of its period, `(k+1)·P`: a late output still goes out, counted as a miss.
    EndOfPeriod,
    /// Its epoch's release, `k·P` (a source that publishes ahead).
    Release,
    /// The apply time of its result, `16(j+1)·P`: a result finished later is discarded.
    ApplyTime,
    /// None.
    None,
}

/// What the topology says about a role.
#[derive(Debug, Clone, Copy)]
pub struct RoleSpec {
    /// The process name (`cmt service NAME`, `processes.json` keys, `DIR/NAME.log`).
    pub name: &'static str,
    /// The service crate's step function the process runs.
    pub step: &'static str,
    /// Code of its timing records (`TimingRecord::task`, `timing.csv` `task`); none for the recorder.
    pub task: Option<u32>,
    /// SCHED_FIFO priority requested.
    pub priority: i32,
    pub cpu: Cpu,
    pub release: Release,
    pub deadline: Deadline,
}

impl Role {
    /// Every role, in the order of one cycle's data flow (the order `cmt sim` runs them in).
    pub const CYCLE: [Role; 6] = [
        Role::Acm,
        Role::Ivp,
        Role::Detect,
        Role::Avoid,
        Role::Plant,
        Role::Recorder,
    ];

    /// Start order of `cmt run`: consumers first, so every sample has its subscriber.
    pub const START: [Role; 6] = [
        Role::Recorder,
        Role::Avoid,
        Role::Plant,
        Role::Detect,
        Role::Ivp,
        Role::Acm,
    ];

    /// The roles that publish timing records, by task code.
    pub const TASKS: [Role; 5] = [Role::Detect, Role::Avoid, Role::Acm, Role::Ivp, Role::Plant];

    pub const fn spec(self) -> RoleSpec {
        match self {
            Role::Acm => RoleSpec {
                name: "acm",
                step: "cmt_acm::Acm::command",
                task: Some(2),
                priority: 60,
                cpu: Cpu::First,
                release: Release::Clock { lead_halves: 0 },
                deadline: Deadline::EndOfPeriod,
            },
            // publishes an epoch's vectors (ephemerides, known in advance) half a period ahead, so at
            // the release detection waits for ACM alone; one priority above ACM for the same reason
            Role::Ivp => RoleSpec {
                name: "ivp",
                step: "cmt_ivp::Ivp::vector_set",
                task: Some(3),
                priority: 61,
                cpu: Cpu::First,
                release: Release::Clock { lead_halves: 1 },
                deadline: Deadline::Release,
            },
            Role::Detect => RoleSpec {
                name: "detect",
                step: "cmt_core::Detection::step",
                task: Some(0),
                priority: 80,
                cpu: Cpu::Last,
                release: Release::Inputs {
                    wait_tenths: 6,
                    skip_missed: true,
                },
                deadline: Deadline::EndOfPeriod,
            },
            // SPEC §7: avoidance is the background task
            Role::Avoid => RoleSpec {
                name: "avoid",
                step: "cmt_core::avoid::avoid",
                task: Some(1),
                priority: 30,
                cpu: Cpu::First,
                release: Release::Request,
                deadline: Deadline::ApplyTime,
            },
            // the controller preempts detection the moment its command is published (the rest of
            // detection's cycle, telemetry and checkpoint, is not on the command path)
            Role::Plant => RoleSpec {
                name: "plant",
                step: "cmt_plant::Plant::step",
                task: Some(4),
                priority: 85,
                cpu: Cpu::Last,
                release: Release::Inputs {
                    wait_tenths: 9,
                    skip_missed: false,
                },
                deadline: Deadline::EndOfPeriod,
            },
            Role::Recorder => RoleSpec {
                name: "recorder",
                step: "crate::record::Recorder::row",
                task: None,
                priority: 40,
                cpu: Cpu::First,
                release: Release::Any,
                deadline: Deadline::None,
            },
        }
    }

    pub const fn name(self) -> &'static str {
        self.spec().name
    }

    pub fn from_name(name: &str) -> Option<Role> {
        Role::CYCLE.into_iter().find(|r| r.name() == name)
    }

    /// The role whose timing records carry task code `code` (an unknown code counts as the last).
    pub fn of_task(code: u32) -> Role {
        Role::TASKS[(code as usize).min(Role::TASKS.len() - 1)]
    }

    /// Index into [`Role::TASKS`] (a role without timing records: none).
    pub fn task_index(self) -> Option<usize> {
        self.spec().task.map(|t| t as usize)
    }
}

/// Who opens a port: a service process, or one of the processes around them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Party {
    Service(Role),
    /// `cmt run` itself: starts, restarts and stops the services, sends the timed ground commands and
    /// faults, keeps copies of the state a restarted service resumes from.
    Supervisor,
    /// `cmt ground DIR …`.
    GroundClient,
    /// `cmt fault DIR …`.
    FaultClient,
}

impl Party {
    pub fn name(self) -> &'static str {
        match self {
            Party::Service(r) => r.name(),
            Party::Supervisor => "supervisor",
            Party::GroundClient => "cmt ground",
            Party::FaultClient => "cmt fault",
        }
    }
}

/// What an edge carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Traffic {
    /// The chain's data (the process table shows these).
    Data,
    /// Timing records, faults, the lock-step clock, the stores restarted services resume from.
    Control,
}

/// One topic of the graph, untyped (see [`Edge`]).
#[derive(Debug, Clone, Copy)]
pub struct EdgeSpec {
    pub topic: &'static str,
    /// The `ipc-types` message type.
    pub message: &'static str,
    pub from: &'static [Party],
    pub to: &'static [Party],
    /// Samples a late-joining subscriber receives.
    pub history: usize,
    /// Samples each subscriber can hold unread.
    pub buffer: usize,
    pub traffic: Traffic,
    /// Which epoch a sample belongs to, in words.
    pub epoch: &'static str,
    /// The name link faults give it (`drop LINK`, …), if they can act on it.
    pub link: Option<&'static str>,
}

/// A topic and its message type: a process can only open it with that type.
#[derive(Debug)]
pub struct Edge<T> {
    pub spec: EdgeSpec,
    message: PhantomData<fn() -> T>,
}

impl<T> Edge<T> {
    const fn new(spec: EdgeSpec) -> Edge<T> {
        Edge {
            spec,
            message: PhantomData,
        }
    }
}

/// Samples the recorder's topics (telemetry, events, timing, plant states, IVP vectors) keep for a late
/// subscriber: a restarted recorder rewrites the rows after its last checkpoint and whatever came while
/// it was down from them (128 cycles: 16 s at speed 1, 0.8 s at 20x).
pub const RECORD_HISTORY: usize = 128;

/// Cycles the sources (ACM, IVP) may run ahead of the recorder in a lock-step run.
pub const LOCKSTEP_LEAD: u64 = 2;

/// ACM, IVP and command topics: a restarted consumer is handed the epochs published while it was down
/// (a lock-step run has up to [`LOCKSTEP_LEAD`] of them in flight).
const SOURCE_HISTORY: usize = LOCKSTEP_LEAD as usize + 2;

use Party::Service as S;
use Party::{FaultClient, GroundClient, Supervisor};
use Role::*;

/// The lock-step processes that follow the release bound and the timing records (see
/// `crate::testbed::clock::Pace`).
const PACED: &[Party] = &[S(Acm), S(Ivp), S(Detect), S(Plant)];

macro_rules! edges {
    ($($(#[$doc:meta])* $name:ident: $ty:ty = { $($field:ident: $val:expr),* $(,)? })*) => {
        $($(#[$doc])* pub const $name: Edge<$ty> =
            Edge::new(EdgeSpec { message: stringify!($ty), $($field: $val),* });)*
        /// Every edge, in the order of the tables.
        pub const EDGES: &[&EdgeSpec] = &[$(&$name.spec),*];
    };
}

edges! {
    ACM: AcmCommand = {
        topic: "cmt/acm", from: &[S(Acm)], to: &[S(Detect)],
        history: SOURCE_HISTORY, buffer: 16, traffic: Traffic::Data, epoch: "k", link: Some("acm"),
    }
    /// Read by detection and by the recorder (see [`RECORD_HISTORY`]).
    VECTORS: VectorSet = {
        topic: "cmt/ivp", from: &[S(Ivp)], to: &[S(Detect), S(Recorder)],
        history: RECORD_HISTORY, buffer: RECORD_HISTORY, traffic: Traffic::Data,
        epoch: "k, published at `k·P − P/2`", link: Some("ivp"),
    }
    COMMAND: CmtCommand = {
        topic: "cmt/command", from: &[S(Detect)], to: &[S(Plant)],
        history: SOURCE_HISTORY, buffer: 16, traffic: Traffic::Data, epoch: "k", link: Some("command"),
    }
    TELEMETRY: DetectTelemetry = {
        topic: "cmt/telemetry", from: &[S(Detect)], to: &[S(Recorder)],
        history: RECORD_HISTORY, buffer: 256, traffic: Traffic::Data, epoch: "k", link: None,
    }
    EVENTS: Event = {
        topic: "cmt/events",
        from: &[S(Detect), S(Avoid), S(Plant), Supervisor, FaultClient], to: &[S(Recorder)],
        history: RECORD_HISTORY, buffer: 256, traffic: Traffic::Data, epoch: "when it happened",
        link: None,
    }
    AVOID_REQUEST: AvoidRequest = {
        topic: "cmt/avoid_request", from: &[S(Detect)], to: &[S(Avoid)],
        history: 1, buffer: 4, traffic: Traffic::Data, epoch: "16j, while engaged",
        link: Some("avoid_request"),
    }
    AVOID_RESULT: AvoidResult = {
        topic: "cmt/avoid_result", from: &[S(Avoid)], to: &[S(Detect)],
        history: 1, buffer: 8, traffic: Traffic::Data, epoch: "applied at 16(j+1)",
        link: Some("avoid_result"),
    }
    PLANT: PlantState = {
        topic: "cmt/plant", from: &[S(Plant)], to: &[S(Recorder), Supervisor],
        history: RECORD_HISTORY, buffer: 256, traffic: Traffic::Data, epoch: "state at k+1",
        link: None,
    }
    GROUND: GroundCommand = {
        topic: "cmt/ground", from: &[Supervisor, GroundClient], to: &[S(Detect)],
        history: 0, buffer: 64, traffic: Traffic::Data, epoch: "executed at its exec epoch",
        link: None,
    }
    GROUND_REPLY: GroundReply = {
        topic: "cmt/ground_reply", from: &[S(Detect)], to: &[GroundClient],
        history: 0, buffer: 64, traffic: Traffic::Data, epoch: "the command's", link: None,
    }
    /// Every task's record of each cycle, sent after the cycle's outputs: in lock-step a consumer
    /// knows from it that an input it still waits for was lost, not late.
    TIMING: TimingRecord = {
        topic: "cmt/timing", from: &[S(Acm), S(Ivp), S(Detect), S(Avoid), S(Plant)],
        to: &[S(Recorder), S(Acm), S(Ivp), S(Detect), S(Plant)],
        history: RECORD_HISTORY, buffer: 256, traffic: Traffic::Control, epoch: "k", link: None,
    }
    CHECKPOINT: DetectCheckpoint = {
        topic: "cmt/detect_checkpoint", from: &[S(Detect)], to: &[Supervisor],
        history: 1, buffer: 4, traffic: Traffic::Control, epoch: "k", link: None,
    }
    /// The supervisor's copy of the latest checkpoint (it outlives a killed detection's publisher).
    CHECKPOINT_STORE: DetectCheckpoint = {
        topic: "cmt/detect_checkpoint_store", from: &[Supervisor], to: &[S(Detect)],
        history: 1, buffer: 2, traffic: Traffic::Control, epoch: "the latest", link: None,
    }
    /// The supervisor's copy of the latest plant state (for a restarted plant).
    PLANT_STORE: PlantState = {
        topic: "cmt/plant_store", from: &[Supervisor], to: &[S(Plant)],
        history: 1, buffer: 2, traffic: Traffic::Control, epoch: "the latest", link: None,
    }
    /// The faults that act inside a process (overrun, link and IVP faults), to the processes they
    /// can act in.
    FAULT: FaultCommand = {
        topic: "cmt/fault", from: &[Supervisor, FaultClient],
        to: &[S(Acm), S(Ivp), S(Detect), S(Avoid)],
        history: 0, buffer: 64, traffic: Traffic::Control, epoch: "acts at its exec epoch",
        link: None,
    }
    /// Lock-step runs: rows the recorder has written (paces ACM and IVP).
    PROGRESS: Progress = {
        topic: "cmt/progress", from: &[S(Recorder)], to: &[Supervisor, FaultClient],
        history: 1, buffer: 4, traffic: Traffic::Control, epoch: "rows written", link: None,
    }
    /// Lock-step runs: the supervisor's release bound (ACM and IVP run every epoch below it).
    RELEASE: Progress = {
        topic: "cmt/release", from: &[Supervisor], to: PACED,
        history: 1, buffer: 4, traffic: Traffic::Control, epoch: "epochs released", link: None,
    }
}

/// The names link faults give the edges they can act on (`drop LINK`, …), in table order.
pub fn fault_links() -> Vec<&'static str> {
    EDGES.iter().filter_map(|e| e.link).collect()
}

/// The process names, in [`Role::CYCLE`] order.
pub fn service_names() -> Vec<&'static str> {
    Role::CYCLE.iter().map(|r| r.name()).collect()
}

impl Release {
    fn describe(self) -> String {
        match self {
            Release::Clock { lead_halves: 0 } => "its clock at `k·P`".into(),
            Release::Clock { lead_halves: 1 } => "its clock at `k·P − P/2`".into(),
            Release::Clock { lead_halves: n } => format!("its clock at `k·P − {n}·P/2`"),
            Release::Inputs { wait_tenths, .. } => {
                format!("its inputs of epoch k (waits at most until `k·P + 0.{wait_tenths}P`)")
            }
            Release::Request => "a request (released at `16j·P`)".into(),
            Release::Any => "whatever comes".into(),
        }
    }
}

impl Deadline {
    fn describe(self) -> &'static str {
        match self {
            Deadline::EndOfPeriod => "`(k+1)·P`",
            Deadline::Release => "`k·P`",
            Deadline::ApplyTime => "`16(j+1)·P`, the apply time (a later result is discarded)",
            Deadline::None => "—",
        }
    }
}

fn topics_of(p: Party, produced: bool) -> String {
    let t: Vec<String> = EDGES
        .iter()
        .filter(|e| e.traffic == Traffic::Data)
        .filter(|e| if produced { e.from } else { e.to }.contains(&p))
        .map(|e| format!("`{}` ({})", e.topic, e.epoch))
        .collect();
    if t.is_empty() {
        "—".into()
    } else {
        t.join(", ")
    }
}

/// The process table of docs/TESTBED.md (data topics only; every topic is in [`topic_table`]).
pub fn process_table() -> String {
    let mut s = String::from(
        "| process | step function | priority, CPU | released by | consumes (topic, epoch) | publishes (topic, epoch) | deadline |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for r in Role::CYCLE {
        let x = r.spec();
        let cpu = match x.cpu {
            Cpu::First => "first",
            Cpu::Last => "last",
        };
        s += &format!(
            "| `{}` | `{}` | {}, {cpu} | {} | {} | {} | {} |\n",
            x.name,
            x.step,
            x.priority,
            x.release.describe(),
            topics_of(S(r), false),
            topics_of(S(r), true),
            x.deadline.describe(),
        );
    }
    s + &format!(
        "| supervisor (`cmt run`) | — | —, — | a 10 ms poll | {} | {} | — |\n",
        topics_of(Supervisor, false),
        topics_of(Supervisor, true)
    )
}

/// The topic table of docs/TESTBED.md: every edge.
pub fn topic_table() -> String {
    let names = |ps: &[Party]| ps.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ");
    let mut s = String::from(
        "| topic | message | from | to | history | buffer | link fault name |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for e in EDGES {
        s += &format!(
            "| `{}` | `{}` | {} | {} | {} | {} | {} |\n",
            e.topic,
            e.message,
            names(e.from),
            names(e.to),
            e.history,
            e.buffer,
            e.link.map_or("—".to_string(), |l| format!("`{l}`")),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/TESTBED.md shows the tables this module generates. To refresh them after a change here:
    /// `CMT_BLESS=1 cargo test -p cmt --lib topology`.
    #[test]
    fn testbed_doc_tables_are_the_topology() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/TESTBED.md");
        let mut doc = std::fs::read_to_string(&path).unwrap();
        let mut stale = Vec::new();
        for (tag, table) in [("processes", process_table()), ("topics", topic_table())] {
            let (open, close) = (
                format!("<!-- topology:{tag} -->\n"),
                format!("<!-- /topology:{tag} -->"),
            );
            let a = doc.find(&open).unwrap_or_else(|| panic!("no {open:?}")) + open.len();
            let b = a + doc[a..]
                .find(&close)
                .unwrap_or_else(|| panic!("no {close:?}"));
            if doc[a..b] != table {
                stale.push(tag);
                doc.replace_range(a..b, &table);
            }
        }
        if !stale.is_empty() && std::env::var_os("CMT_BLESS").is_some() {
            std::fs::write(&path, &doc).unwrap();
        } else {
            assert!(
                stale.is_empty(),
                "docs/TESTBED.md: the {stale:?} table(s) differ from src/topology.rs; \
                 CMT_BLESS=1 cargo test -p cmt --lib topology rewrites them"
            );
        }
    }

    #[test]
    fn task_codes_index_the_task_list() {
        for (i, r) in Role::TASKS.iter().enumerate() {
            assert_eq!(r.task_index(), Some(i), "{r:?}");
        }
        let with_codes = Role::CYCLE.iter().filter(|r| r.spec().task.is_some());
        assert_eq!(with_codes.count(), Role::TASKS.len());
        assert_eq!(Role::of_task(99), Role::Plant);
    }

    /// Every consumer of a data edge is started before its producer, except detection, which starts
    /// after avoidance (the result it consumes is one avoidance computes from detection's request).
    #[test]
    fn start_order_puts_consumers_first() {
        let pos = |r: Role| Role::START.iter().position(|x| *x == r).unwrap();
        for e in EDGES.iter().filter(|e| e.traffic == Traffic::Data) {
            if e.topic == AVOID_RESULT.spec.topic {
                continue;
            }
            for (f, t) in e.from.iter().flat_map(|f| e.to.iter().map(move |t| (f, t))) {
                if let (S(a), S(b)) = (f, t) {
                    assert!(pos(*b) < pos(*a), "{}: {b:?} starts after {a:?}", e.topic);
                }
            }
        }
        let (mut started, mut cycle) = (Role::START, Role::CYCLE);
        started.sort();
        cycle.sort();
        assert_eq!(started, cycle, "every role is started once");
        let mut names: Vec<&str> = cycle.iter().map(|r| r.name()).collect();
        names.sort();
        assert_eq!(names, cycle.map(|r| r.name()), "declared in name order");
        for role in Role::CYCLE {
            assert_eq!(Role::from_name(role.name()), Some(role));
        }
    }

    /// The cycle order is a data-flow order: within a cycle, every consumer of a data edge between two
    /// roles runs after its producer, except the edges that carry a later epoch (the avoidance result,
    /// applied 16 cycles on).
    #[test]
    fn cycle_order_follows_the_data_edges() {
        let pos = |r: Role| Role::CYCLE.iter().position(|x| *x == r).unwrap();
        for e in EDGES.iter().filter(|e| e.traffic == Traffic::Data) {
            if e.topic == AVOID_RESULT.spec.topic {
                continue;
            }
            for f in e.from {
                for t in e.to {
                    if let (S(a), S(b)) = (f, t) {
                        assert!(pos(*a) < pos(*b), "{}: {a:?} → {b:?}", e.topic);
                    }
                }
            }
        }
    }

    #[test]
    fn topics_are_unique_and_every_role_takes_part() {
        let mut topics: Vec<&str> = EDGES.iter().map(|e| e.topic).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), EDGES.len());
        for r in Role::CYCLE {
            assert!(EDGES.iter().any(|e| e.from.contains(&S(r))), "{r:?}");
        }
        assert_eq!(
            fault_links(),
            ["acm", "ivp", "command", "avoid_request", "avoid_result"]
        );
    }
}
