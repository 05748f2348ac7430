//! Fault injection (one syntax for the scenario's `[[fault]]` timeline and `cmt fault DIR …`).
//!
//! ```text
//! kill SERVICE                      SIGKILL (the supervisor restarts it)
//! stop SERVICE SECONDS              SIGSTOP, then SIGCONT after SECONDS (wall clock)
//! overrun TASK MS [CYCLES]          add MS of compute to each of the next CYCLES cycles (default 1) of detect or avoid
//! drop LINK [COUNT]                 the publisher drops its next COUNT messages (default 1)
//! delay LINK CYCLES [COUNT]         holds its next COUNT messages for CYCLES cycles
//! duplicate LINK [COUNT]            sends each of its next COUNT messages twice
//! reorder LINK [COUNT]              swaps its next COUNT messages pairwise
//! corrupt LINK MODE [COUNT]         MODE: nan | nonunit | past | future (epoch)
//! ivp-stale SECONDS                 IVP keeps publishing the vectors of the fault's start, re-stamped
//! ivp-jump VECTOR DEGREES           IVP's direction of VECTOR jumps by DEGREES from then on
//! load SECONDS [THREADS]            busy loops on THREADS threads (default: every CPU)
//! clear                             cancel the link and IVP faults in force
//! ```
//! SERVICE: acm, ivp, detect, avoid, plant, recorder. LINK (named by its publisher): acm, ivp, command
//! (detection → controller), avoid_request, avoid_result (the names are the topology's:
//! [`topology::service_names`], [`topology::fault_links`]).
//!
//! `cmt sim` applies the link and IVP faults in process, deterministically, at the same point of the
//! cycle as the testbed; process faults (kill, stop, overrun, load) need processes and are reported as not
//! applicable there.

use crate::topology;
use cmt_math::{arr, exp_rot, v3, Vec3};
use ipc_types::*;

/// Fault kinds (the `kind` code of a [`FaultCommand`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Kill = 1,
    Stop = 2,
    Overrun = 3,
    Drop = 4,
    Delay = 5,
    Duplicate = 6,
    Reorder = 7,
    Corrupt = 8,
    IvpStale = 9,
    IvpJump = 10,
    Load = 11,
    Clear = 12,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Kill => "kill",
            Kind::Stop => "stop",
            Kind::Overrun => "overrun",
            Kind::Drop => "drop",
            Kind::Delay => "delay",
            Kind::Duplicate => "duplicate",
            Kind::Reorder => "reorder",
            Kind::Corrupt => "corrupt",
            Kind::IvpStale => "ivp-stale",
            Kind::IvpJump => "ivp-jump",
            Kind::Load => "load",
            Kind::Clear => "clear",
        }
    }

    fn from_code(c: u32) -> Option<Kind> {
        use Kind::*;
        [
            Kill, Stop, Overrun, Drop, Delay, Duplicate, Reorder, Corrupt, IvpStale, IvpJump, Load,
            Clear,
        ]
        .into_iter()
        .find(|k| *k as u32 == c)
    }

    /// Faults that act on processes (not applicable in `cmt sim`).
    pub fn needs_processes(self) -> bool {
        matches!(self, Kind::Kill | Kind::Stop | Kind::Overrun | Kind::Load)
    }
}

/// Corruption modes.
pub const CORRUPT_MODES: &[&str] = &["nan", "nonunit", "past", "future"];

/// A parsed fault.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultSpec {
    pub kind: Kind,
    /// Service, task, link or vector name.
    pub target: String,
    pub count: u32,
    /// Seconds (stop, ivp-stale, load), milliseconds (overrun), cycles (delay), degrees (ivp-jump).
    pub value: f64,
    /// Corruption mode index into [`CORRUPT_MODES`].
    pub mode: u32,
}

fn num(w: Option<&&str>, what: &str) -> Result<f64, String> {
    let w = w.ok_or_else(|| format!("missing {what}"))?;
    let v: f64 = w
        .parse()
        .map_err(|_| format!("{what} `{w}` is not a number"))?;
    if !v.is_finite() || v < 0.0 {
        return Err(format!("{what} `{w}` must be a finite number ≥ 0"));
    }
    Ok(v)
}

fn count(w: Option<&&str>) -> Result<u32, String> {
    match w {
        None => Ok(1),
        Some(w) => w
            .parse::<u32>()
            .ok()
            .filter(|n| *n > 0)
            .ok_or_else(|| format!("count `{w}` must be a whole number ≥ 1")),
    }
}

fn one_of(w: Option<&&str>, what: &str, set: &[&str]) -> Result<String, String> {
    let w = w.ok_or_else(|| format!("missing {what} (one of {})", set.join(", ")))?;
    if set.contains(w) {
        Ok(w.to_string())
    } else {
        Err(format!("unknown {what} `{w}`; one of {}", set.join(", ")))
    }
}

/// Parse `kill avoid`, `drop acm 5`, … (module docs).
pub fn parse_fault(words: &[&str]) -> Result<FaultSpec, String> {
    let verb = words.first().ok_or("empty fault")?.to_ascii_lowercase();
    let a = &words[1..];
    let (services, links) = (topology::service_names(), topology::fault_links());
    let spec = |kind, target: String, count, value, mode| FaultSpec {
        kind,
        target,
        count,
        value,
        mode,
    };
    let max_args = |n: usize| {
        if a.len() > n {
            Err(format!(
                "`{verb}` takes at most {n} arguments, got {}: `{}`",
                a.len(),
                a[n]
            ))
        } else {
            Ok(())
        }
    };
    let s = match verb.as_str() {
        "kill" => {
            max_args(1)?;
            spec(Kind::Kill, one_of(a.first(), "service", &services)?, 1, 0.0, 0)
        }
        "stop" => {
            max_args(2)?;
            spec(Kind::Stop, one_of(a.first(), "service", &services)?, 1, num(a.get(1), "seconds")?, 0)
        }
        "overrun" => {
            max_args(3)?;
            let t = one_of(a.first(), "task", &["detect", "avoid"])?;
            spec(Kind::Overrun, t, count(a.get(2))?, num(a.get(1), "milliseconds")?, 0)
        }
        "drop" | "duplicate" | "reorder" => {
            max_args(2)?;
            let kind = match verb.as_str() {
                "drop" => Kind::Drop,
                "duplicate" => Kind::Duplicate,
                _ => Kind::Reorder,
            };
            spec(kind, one_of(a.first(), "link", &links)?, count(a.get(1))?, 0.0, 0)
        }
        "delay" => {
            max_args(3)?;
            let l = one_of(a.first(), "link", &links)?;
            let c = num(a.get(1), "cycles")?;
            if c.fract() != 0.0 || c < 1.0 {
                return Err(format!("cycles `{}` must be a whole number ≥ 1", a[1]));
            }
            spec(Kind::Delay, l, count(a.get(2))?, c, 0)
        }
        "corrupt" => {
            max_args(3)?;
            let l = one_of(a.first(), "link", &links)?;
            let m = one_of(a.get(1), "mode", CORRUPT_MODES)?;
            let mode = CORRUPT_MODES.iter().position(|x| *x == m).unwrap_or(0) as u32;
            spec(Kind::Corrupt, l, count(a.get(2))?, 0.0, mode)
        }
        "ivp-stale" => {
            max_args(1)?;
            spec(Kind::IvpStale, "ivp".into(), 1, num(a.first(), "seconds")?, 0)
        }
        "ivp-jump" => {
            max_args(2)?;
            let v = a.first().ok_or("missing vector name")?;
            Name::new(v).map_err(|e| format!("vector `{v}`: {e}"))?;
            spec(Kind::IvpJump, v.to_string(), 1, num(a.get(1), "degrees")?, 0)
        }
        "load" => {
            max_args(2)?;
            spec(Kind::Load, "cpu".into(), count(a.get(1)).unwrap_or(0), num(a.first(), "seconds")?, 0)
        }
        "clear" => {
            max_args(0)?;
            spec(Kind::Clear, String::new(), 1, 0.0, 0)
        }
        other => {
            return Err(format!(
                "unknown fault `{other}`; one of kill, stop, overrun, drop, delay, duplicate, reorder, corrupt, ivp-stale, ivp-jump, load, clear"
            ))
        }
    };
    Ok(s)
}

pub fn parse_fault_str(text: &str) -> Result<FaultSpec, String> {
    let w: Vec<&str> = text.split_whitespace().collect();
    parse_fault(&w)
}

impl FaultSpec {
    pub fn to_message(&self, seq: u64, exec_epoch: u64) -> FaultCommand {
        FaultCommand {
            seq,
            exec_epoch,
            kind: self.kind as u32,
            count: self.count,
            mode: self.mode,
            _pad: 0,
            target: Name::new(&self.target).unwrap_or(Name::EMPTY),
            value: self.value,
        }
    }

    pub fn from_message(m: &FaultCommand) -> Option<FaultSpec> {
        Some(FaultSpec {
            kind: Kind::from_code(m.kind)?,
            target: m.target.as_str().to_string(),
            count: m.count,
            value: if m.value.is_finite() {
                m.value
            } else {
                return None;
            },
            mode: m.mode,
        })
    }

    pub fn describe(&self) -> String {
        match self.kind {
            Kind::Kill => format!("kill {}", self.target),
            Kind::Stop => format!("stop {} {} s", self.target, self.value),
            Kind::Overrun => format!("overrun {} {} ms x{}", self.target, self.value, self.count),
            Kind::Delay => format!(
                "delay {} by {} cycles x{}",
                self.target, self.value, self.count
            ),
            Kind::Corrupt => format!(
                "corrupt {} ({}) x{}",
                self.target,
                CORRUPT_MODES.get(self.mode as usize).unwrap_or(&"?"),
                self.count
            ),
            Kind::IvpStale => format!("ivp-stale {} s", self.value),
            Kind::IvpJump => format!("ivp-jump {} {} deg", self.target, self.value),
            Kind::Load => format!("load {} s", self.value),
            Kind::Clear => "clear".into(),
            k => format!("{} {} x{}", k.name(), self.target, self.count),
        }
    }
}

/// Messages a link fault can act on.
pub trait Faultable: Copy {
    fn header_mut(&mut self) -> &mut Header;
    /// Make the payload invalid in the given mode (0 NaN, 1 non-unit quaternion/direction).
    fn corrupt_payload(&mut self, mode: u32);
}

impl Faultable for AcmCommand {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn corrupt_payload(&mut self, mode: u32) {
        if mode == 0 {
            self.state.w[0] = f64::NAN;
        } else {
            self.state.q = self.state.q.map(|x| x * 1.1);
        }
    }
}

impl Faultable for VectorSet {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn corrupt_payload(&mut self, mode: u32) {
        if let Some(v) = self.inertial.first_mut() {
            if mode == 0 {
                v.dir[0] = f64::NAN;
            } else {
                v.dir = v.dir.map(|x| x * 1.1);
            }
        }
    }
}

impl Faultable for CmtCommand {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn corrupt_payload(&mut self, mode: u32) {
        if mode == 0 {
            self.state.a[1] = f64::NAN;
        } else {
            self.state.q = self.state.q.map(|x| x * 1.1);
        }
    }
}

impl Faultable for AvoidResult {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn corrupt_payload(&mut self, mode: u32) {
        if mode == 0 {
            self.accel[2] = f64::NAN;
        } else {
            self.mode = 77;
        }
    }
}

impl Faultable for AvoidRequest {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn corrupt_payload(&mut self, mode: u32) {
        if mode == 0 {
            self.cmt.w[0] = f64::NAN;
        } else {
            self.cmt.q = self.cmt.q.map(|x| x * 1.1);
        }
    }
}

/// An active link fault.
#[derive(Debug, Clone)]
struct Active {
    kind: Kind,
    remaining: u32,
    value: f64,
    mode: u32,
}

/// The link faults of one publisher, and what they hold back.
pub struct LinkFaults<T> {
    link: &'static str,
    active: Vec<Active>,
    /// Held messages: (release epoch, message).
    held: Vec<(u64, T)>,
    /// A message waiting to be swapped with the next one.
    swap: Option<T>,
    /// Injections and their effects so far (for events).
    pub log: Vec<String>,
}

impl<T: Faultable> LinkFaults<T> {
    pub fn new(link: &'static str) -> LinkFaults<T> {
        LinkFaults {
            link,
            active: Vec::new(),
            held: Vec::new(),
            swap: None,
            log: Vec::new(),
        }
    }

    /// Arm a fault if it concerns this link. Returns whether it did.
    pub fn arm(&mut self, f: &FaultSpec) -> bool {
        if f.kind == Kind::Clear {
            self.active.clear();
            return true;
        }
        let link_kind = matches!(
            f.kind,
            Kind::Drop | Kind::Delay | Kind::Duplicate | Kind::Reorder | Kind::Corrupt
        );
        if !link_kind || f.target != self.link {
            return false;
        }
        self.active.push(Active {
            kind: f.kind,
            remaining: f.count.max(1),
            value: f.value,
            mode: f.mode,
        });
        true
    }

    /// What to send at epoch `k` instead of `msg`: zero, one or more messages (held ones released).
    pub fn outgoing(&mut self, msg: T, k: u64) -> Vec<T> {
        let mut out: Vec<T> = Vec::new();
        let mut m = Some(msg);
        if let Some(a) = self.active.iter_mut().find(|a| a.remaining > 0) {
            a.remaining -= 1;
            let Some(mut x) = m.take() else { return out };
            match a.kind {
                Kind::Drop => {}
                Kind::Delay => self.held.push((k + a.value as u64, x)),
                Kind::Duplicate => {
                    out.push(x);
                    out.push(x);
                }
                Kind::Reorder => match self.swap.take() {
                    None => self.swap = Some(x),
                    Some(prev) => {
                        out.push(x);
                        out.push(prev);
                    }
                },
                Kind::Corrupt => {
                    match a.mode {
                        2 => x.header_mut().epoch = x.header_mut().epoch.saturating_sub(3),
                        3 => x.header_mut().epoch += 3,
                        md => x.corrupt_payload(md),
                    }
                    out.push(x);
                }
                _ => out.push(x),
            }
        }
        if let Some(x) = m {
            out.push(x);
        }
        self.active.retain(|a| a.remaining > 0);
        // a reorder whose partner never came is released with the next cycle
        if self.active.iter().all(|a| a.kind != Kind::Reorder) {
            if let Some(p) = self.swap.take() {
                out.push(p);
            }
        }
        let (due, keep): (Vec<_>, Vec<_>) = self.held.drain(..).partition(|(e, _)| *e <= k);
        self.held = keep;
        out.extend(due.into_iter().map(|(_, x)| x));
        out
    }
}

/// IVP faults: stale vectors and jumps.
#[derive(Debug, Default, Clone)]
pub struct IvpFaults {
    stale: Option<(VectorSet, u64)>,
    jumps: Vec<(String, f64)>,
}

impl IvpFaults {
    pub fn arm(&mut self, f: &FaultSpec, k: u64, current: &VectorSet) -> bool {
        match f.kind {
            Kind::IvpStale => {
                let until = k + (f.value / DETECT_PERIOD_S).round() as u64;
                self.stale = Some((*current, until));
                true
            }
            Kind::IvpJump => {
                self.jumps.push((f.target.clone(), f.value.to_radians()));
                true
            }
            Kind::Clear => {
                self.stale = None;
                self.jumps.clear();
                true
            }
            _ => false,
        }
    }

    pub fn apply(&mut self, mut v: VectorSet, k: u64) -> VectorSet {
        if let Some((old, until)) = &self.stale {
            if k < *until {
                let h = v.header;
                v = *old;
                v.header = h;
            } else {
                self.stale = None;
            }
        }
        for (name, ang) in &self.jumps {
            let n = v.n_inertial as usize;
            for iv in v.inertial.iter_mut().take(n) {
                if iv.name.as_str() == name {
                    let d = v3(&iv.dir);
                    let helper = if d.x.abs() < 0.9 {
                        Vec3::x()
                    } else {
                        Vec3::y()
                    };
                    let axis = d.cross(&helper).normalize();
                    iv.dir = arr(&(exp_rot(&(axis * *ang)) * d).normalize());
                }
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn acm(k: u64) -> AcmCommand {
        AcmCommand {
            header: Header::new(k, k),
            state: AttitudeState {
                q: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            },
            ..Default::default()
        }
    }

    #[test]
    fn parse_each_fault_and_reject_bad_words() {
        for (t, k) in [
            ("kill avoid", Kind::Kill),
            ("stop plant 2", Kind::Stop),
            ("overrun avoid 3000", Kind::Overrun),
            ("drop acm 5", Kind::Drop),
            ("delay ivp 3 2", Kind::Delay),
            ("duplicate command", Kind::Duplicate),
            ("reorder avoid_result 2", Kind::Reorder),
            ("corrupt acm nan 3", Kind::Corrupt),
            ("ivp-stale 10", Kind::IvpStale),
            ("ivp-jump SUN 5", Kind::IvpJump),
            ("load 5", Kind::Load),
            ("clear", Kind::Clear),
        ] {
            let f = parse_fault_str(t).unwrap();
            assert_eq!(f.kind, k, "{t}");
            assert_eq!(FaultSpec::from_message(&f.to_message(1, 0)), Some(f));
        }
        for (t, word) in [
            ("kill nosuch", "nosuch"),
            ("drop acm 0", "0"),
            ("delay acm 1.5", "1.5"),
            ("corrupt acm weird", "weird"),
            ("stop plant -1", "-1"),
            ("explode", "explode"),
            ("kill avoid extra", "extra"),
        ] {
            let e = parse_fault_str(t).unwrap_err();
            assert!(e.contains(word), "{t}: {e}");
        }
    }

    #[test]
    fn link_faults_drop_delay_duplicate_reorder_corrupt() {
        let f = |t: &str| parse_fault_str(t).unwrap();
        let mut l = LinkFaults::<AcmCommand>::new("acm");
        assert!(!l.arm(&f("drop ivp 2")));
        assert!(l.arm(&f("drop acm 2")));
        assert!(l.outgoing(acm(1), 1).is_empty());
        assert!(l.outgoing(acm(2), 2).is_empty());
        assert_eq!(l.outgoing(acm(3), 3).len(), 1);
        l.arm(&f("delay acm 2"));
        assert!(l.outgoing(acm(4), 4).is_empty());
        assert_eq!(l.outgoing(acm(5), 5).len(), 1);
        let out = l.outgoing(acm(6), 6);
        assert_eq!(
            out.iter().map(|m| m.header.epoch).collect::<Vec<_>>(),
            [6, 4]
        );
        l.arm(&f("duplicate acm"));
        assert_eq!(l.outgoing(acm(7), 7).len(), 2);
        l.arm(&f("reorder acm 2"));
        assert!(l.outgoing(acm(8), 8).is_empty());
        let out = l.outgoing(acm(9), 9);
        assert_eq!(
            out.iter().map(|m| m.header.epoch).collect::<Vec<_>>(),
            [9, 8]
        );
        l.arm(&f("corrupt acm future"));
        assert_eq!(l.outgoing(acm(10), 10)[0].header.epoch, 13);
        l.arm(&f("corrupt acm nan"));
        assert!(l.outgoing(acm(11), 11)[0].validate(11).is_err());
        l.arm(&f("corrupt acm nonunit"));
        assert!(l.outgoing(acm(12), 12)[0].validate(12).is_err());
    }
}
