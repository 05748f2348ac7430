//! Every record the Constraint Monitor testbed services exchange.
//!
//! All message types are fixed-size, `#[repr(C)]` and `ZeroCopySend`, so the very same values travel
//! through a function call in `cmt sim` and through iceoryx2 shared memory in `cmt run`. Type names are
//! versioned (`cmt.<Type>.v1`): a layout change bumps the version so old and new processes refuse to
//! connect instead of misreading each other.
//!
//! Enumerations travel as `u32` codes; the typed enums below convert with `TryFrom<u32>` so that a
//! corrupted code is an error, never undefined behaviour.
//!
//! Units: radians, seconds, rad/s, rad/s² everywhere. Quaternions are `[q1, q2, q3, q4]`, vector part
//! first, inertial-to-body (SPEC §2).

use iceoryx2::prelude::*;

mod num;
pub use num::{compact, Compact};

/// Detection (control) period, seconds.
pub const DETECT_PERIOD_S: f64 = 0.125;
/// Avoidance period in detection cycles (2 s).
pub const AVOID_PERIOD_CYCLES: u64 = 16;
/// Avoidance period, seconds.
pub const AVOID_PERIOD_S: f64 = DETECT_PERIOD_S * AVOID_PERIOD_CYCLES as f64;
/// Capacity of the celestial constraint table (SPEC §3.2).
pub const MAX_CONSTRAINTS: usize = 10;
/// Most waypoints of a route between CMT's state and its goal (the goal is not one of them).
pub const MAX_WAYPOINTS: usize = 8;
/// Capacity of the inertial vector table.
pub const MAX_INERTIAL: usize = 16;
/// Capacity of the body vector table.
pub const MAX_BODY: usize = 16;
/// Longest name, bytes (UTF-8).
pub const NAME_CAP: usize = 23;
/// Longest free text in a message, bytes.
pub const TEXT_CAP: usize = 238;

/// A short fixed-capacity UTF-8 name.
#[derive(Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend)]
#[type_name("cmt.Name.v1")]
#[repr(C)]
pub struct Name {
    len: u8,
    bytes: [u8; NAME_CAP],
}

/// Why a string cannot be a [`Name`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NameError {
    Empty,
    TooLong(usize),
    BadChar(char),
}

impl core::fmt::Display for NameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            NameError::Empty => write!(f, "name is empty"),
            NameError::TooLong(n) => {
                write!(f, "name is {n} bytes long, at most {NAME_CAP} allowed")
            }
            NameError::BadChar(c) => write!(
                f,
                "name contains {c:?}; allowed are letters, digits, '_', '-', '.' and ' '"
            ),
        }
    }
}

impl std::error::Error for NameError {}

impl Name {
    pub const EMPTY: Name = Name {
        len: 0,
        bytes: [0; NAME_CAP],
    };

    /// A name from a string: 1..=23 bytes of letters, digits, `_ - . ` (space).
    pub fn new(s: &str) -> Result<Name, NameError> {
        if s.is_empty() {
            return Err(NameError::Empty);
        }
        if s.len() > NAME_CAP {
            return Err(NameError::TooLong(s.len()));
        }
        if let Some(c) = s
            .chars()
            .find(|c| !(c.is_alphanumeric() || matches!(c, '_' | '-' | '.' | ' ')))
        {
            return Err(NameError::BadChar(c));
        }
        let mut bytes = [0u8; NAME_CAP];
        bytes[..s.len()].copy_from_slice(s.as_bytes());
        Ok(Name {
            len: s.len() as u8,
            bytes,
        })
    }

    /// The text; a corrupted name (bad length or UTF-8) reads as `""` rather than panicking.
    pub fn as_str(&self) -> &str {
        let n = (self.len as usize).min(NAME_CAP);
        core::str::from_utf8(&self.bytes[..n]).unwrap_or("")
    }

    pub fn is_empty(&self) -> bool {
        self.as_str().is_empty()
    }
}

impl Default for Name {
    fn default() -> Self {
        Name::EMPTY
    }
}

impl core::fmt::Debug for Name {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl core::fmt::Display for Name {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Fixed-capacity free text (reasons, event messages). Longer input is cut at a char boundary.
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("cmt.Text.v1")]
#[repr(C)]
pub struct Text {
    len: u16,
    bytes: [u8; TEXT_CAP],
}

impl Text {
    pub const EMPTY: Text = Text {
        len: 0,
        bytes: [0; TEXT_CAP],
    };

    pub fn new(s: &str) -> Text {
        let mut n = s.len().min(TEXT_CAP);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        let mut bytes = [0u8; TEXT_CAP];
        bytes[..n].copy_from_slice(&s.as_bytes()[..n]);
        Text {
            len: n as u16,
            bytes,
        }
    }

    pub fn as_str(&self) -> &str {
        let n = (self.len as usize).min(TEXT_CAP);
        core::str::from_utf8(&self.bytes[..n]).unwrap_or("")
    }
}

impl Default for Text {
    fn default() -> Self {
        Text::EMPTY
    }
}

impl core::fmt::Debug for Text {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// Error for an out-of-range enumeration code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BadCode {
    pub what: &'static str,
    pub code: u32,
}

impl core::fmt::Display for BadCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "invalid {} code {}", self.what, self.code)
    }
}

impl std::error::Error for BadCode {}

macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident, $what:literal { $($(#[$vm:meta])* $v:ident = $c:literal => $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name { $($(#[$vm])* $v = $c),+ }
        impl $name {
            /// All values, in code order.
            pub const ALL: &'static [$name] = &[$($name::$v),+];
            /// The code carried in messages.
            pub const fn code(self) -> u32 { self as u32 }
            /// The name used in files and telemetry.
            pub const fn as_str(self) -> &'static str { match self { $($name::$v => $s),+ } }
            /// Parse the file/telemetry name (exact, upper case).
            pub fn parse(s: &str) -> Option<$name> { match s { $($s => Some($name::$v),)+ _ => None } }
            /// The accepted names, for error messages.
            pub fn names() -> String { [$($s),+].join(", ") }
        }
        impl TryFrom<u32> for $name {
            type Error = BadCode;
            fn try_from(c: u32) -> Result<Self, BadCode> {
                match c { $($c => Ok($name::$v),)+ _ => Err(BadCode { what: $what, code: c }) }
            }
        }
        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result { f.write_str(self.as_str()) }
        }
    };
}

code_enum!(
    /// What CMT does with a celestial constraint (SPEC §3.2, §4.4).
    ConstraintType, "constraint type" { Avoid = 0 => "AVOID", Detect = 1 => "DETECT", Off = 2 => "OFF" }
);
code_enum!(
    /// Demotion rule after the goal timeout (SPEC §5.9).
    DropKeep, "drop/keep" { Keep = 0 => "KEEP", Drop = 1 => "DROP" }
);
code_enum!(
    /// Active controller and so the active ellipsoid set (SPEC §3.3).
    Controller, "controller" { Rwa = 0 => "RWA", Rcs = 1 => "RCS" }
);
code_enum!(
    /// CMT mode reported every cycle.
    Mode, "mode" { Pass = 0 => "PASS", Escape = 1 => "ESCAPE", Circulate = 2 => "CIRCULATE", Clear = 3 => "CLEAR" }
);
code_enum!(
    /// Event severities (F Prime vocabulary).
    Severity, "severity" {
        Diagnostic = 0 => "DIAGNOSTIC", ActivityLo = 1 => "ACTIVITY_LO", ActivityHi = 2 => "ACTIVITY_HI",
        WarningLo = 3 => "WARNING_LO", WarningHi = 4 => "WARNING_HI", Command = 5 => "COMMAND", Fatal = 6 => "FATAL"
    }
);
code_enum!(
    /// Event kinds (the `kind` field of events.jsonl).
    EventKind, "event kind" {
        ModeChange = 0 => "mode_change", Imminent = 1 => "imminent", DetectViolation = 2 => "detect_violation",
        Demotion = 3 => "demotion", DeadlineMiss = 4 => "deadline_miss", Fault = 5 => "fault",
        CommandAccepted = 6 => "command_accepted", CommandRejected = 7 => "command_rejected",
        Engaged = 8 => "avoidance_engaged", Rejoined = 9 => "rejoined", MessageRejected = 10 => "message_rejected",
        ControllerSwitch = 11 => "controller_switch", GoalNotCompliant = 12 => "goal_not_compliant",
        TimedEntry = 13 => "timed_entry", TimedExit = 14 => "timed_exit", Info = 15 => "info",
        RoutePlanned = 16 => "route_planned", Stall = 17 => "stall", NoRoute = 18 => "no_route",
        RouteUnknown = 19 => "route_unknown"
    }
);
code_enum!(
    /// What avoidance knows of the way to its goal ([`Route`]).
    RouteStatus, "route status" {
        None = 0 => "none", Planned = 1 => "planned", NoRoute = 2 => "no_route", Unknown = 3 => "unknown"
    }
);
code_enum!(
    /// What a result's route did this cycle (detection turns it into an event).
    RouteEvent, "route event" {
        None = 0 => "none", Planned = 1 => "planned", Stall = 2 => "stall", NoRoute = 3 => "no_route",
        Unknown = 4 => "unknown"
    }
);
code_enum!(
    /// Ground command opcodes.
    GroundOp, "ground command" {
        AddConstraint = 1 => "ADD", ModifyConstraint = 2 => "MODIFY", RemoveConstraint = 3 => "REMOVE",
        SetController = 4 => "CONTROLLER", SetEllipsoid = 5 => "ELLIPSOID", SetParam = 6 => "PARAM"
    }
);

/// Every periodic message starts with this: the cycle (epoch) it belongs to and a per-publisher sequence
/// number, so receivers can reject stale or future data and count gaps.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Header.v1")]
#[repr(C)]
pub struct Header {
    /// Detection cycle number `k`; the epoch time is `k * DETECT_PERIOD_S`.
    pub epoch: u64,
    /// Publisher sequence number, +1 per message.
    pub seq: u64,
    /// Simulated time of the epoch, s.
    pub t: f64,
}

impl Header {
    pub fn new(epoch: u64, seq: u64) -> Header {
        Header {
            epoch,
            seq,
            t: epoch as f64 * DETECT_PERIOD_S,
        }
    }
}

/// Why a received message was rejected.
#[derive(Debug, Clone, PartialEq)]
pub enum MsgError {
    NonFinite(&'static str),
    NotUnit(&'static str, f64),
    Epoch { expected: u64, got: u64 },
    Count(&'static str, u32),
    Code(BadCode),
    Name(&'static str),
}

impl core::fmt::Display for MsgError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MsgError::NonFinite(w) => write!(f, "non-finite number in {w}"),
            MsgError::NotUnit(w, n) => write!(f, "{w} is not unit length (norm {n})"),
            MsgError::Epoch { expected, got } => {
                write!(f, "epoch {got} where {expected} was expected")
            }
            MsgError::Count(w, n) => write!(f, "{w} count {n} exceeds capacity"),
            MsgError::Code(c) => write!(f, "{c}"),
            MsgError::Name(w) => write!(f, "empty or corrupt name in {w}"),
        }
    }
}

impl std::error::Error for MsgError {}

/// Tolerance on unit norms of received quaternions and directions.
pub const UNIT_TOL: f64 = 1e-6;

fn finite(xs: &[f64], what: &'static str) -> Result<(), MsgError> {
    if xs.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(MsgError::NonFinite(what))
    }
}

fn unit(xs: &[f64], what: &'static str) -> Result<(), MsgError> {
    finite(xs, what)?;
    let n = xs.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (n - 1.0).abs() <= UNIT_TOL {
        Ok(())
    } else {
        Err(MsgError::NotUnit(what, n))
    }
}

/// Attitude command: attitude, body rate, body acceleration (ACM → CMT and CMT → controller share the
/// state layout).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.AttitudeState.v1")]
#[repr(C)]
pub struct AttitudeState {
    /// `[q1, q2, q3, q4]`, inertial-to-body.
    pub q: [f64; 4],
    /// Body rate, rad/s.
    pub w: [f64; 3],
    /// Body acceleration, rad/s².
    pub a: [f64; 3],
}

impl AttitudeState {
    pub fn validate(&self, what: &'static str) -> Result<(), MsgError> {
        unit(&self.q, what)?;
        finite(&self.w, what)?;
        finite(&self.a, what)
    }
}

/// The Attitude Commander's command for one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.AcmCommand.v1")]
#[repr(C)]
pub struct AcmCommand {
    pub header: Header,
    pub state: AttitudeState,
    /// Index of the scripted segment being played (past the last: the count, holding).
    pub segment: u32,
    pub _pad: u32,
}

impl AcmCommand {
    pub fn validate(&self, expected_epoch: u64) -> Result<(), MsgError> {
        if self.header.epoch != expected_epoch {
            return Err(MsgError::Epoch {
                expected: expected_epoch,
                got: self.header.epoch,
            });
        }
        self.state.validate("ACM command")
    }
}

/// One inertial vector at an epoch: unit direction and its angular velocity (`ċ = ν × c`), inertial.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.InertialVector.v1")]
#[repr(C)]
pub struct InertialVector {
    pub name: Name,
    pub dir: [f64; 3],
    pub nu: [f64; 3],
}

/// One body-fixed unit vector.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.BodyVector.v1")]
#[repr(C)]
pub struct BodyVector {
    pub name: Name,
    pub dir: [f64; 3],
}

/// IVP's output for one epoch: every inertial vector propagated to the epoch, and the body table.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cmt.VectorSet.v1")]
#[repr(C)]
pub struct VectorSet {
    pub header: Header,
    pub n_inertial: u32,
    pub n_body: u32,
    pub inertial: [InertialVector; MAX_INERTIAL],
    pub body: [BodyVector; MAX_BODY],
}

impl Default for VectorSet {
    fn default() -> Self {
        VectorSet {
            header: Header::default(),
            n_inertial: 0,
            n_body: 0,
            inertial: [InertialVector::default(); MAX_INERTIAL],
            body: [BodyVector::default(); MAX_BODY],
        }
    }
}

impl VectorSet {
    pub fn inertial(&self) -> &[InertialVector] {
        &self.inertial[..(self.n_inertial as usize).min(MAX_INERTIAL)]
    }
    pub fn body(&self) -> &[BodyVector] {
        &self.body[..(self.n_body as usize).min(MAX_BODY)]
    }
    pub fn find_inertial(&self, name: &str) -> Option<&InertialVector> {
        self.inertial().iter().find(|v| v.name.as_str() == name)
    }
    pub fn find_body(&self, name: &str) -> Option<&BodyVector> {
        self.body().iter().find(|v| v.name.as_str() == name)
    }
    pub fn validate(&self, expected_epoch: u64) -> Result<(), MsgError> {
        if self.header.epoch != expected_epoch {
            return Err(MsgError::Epoch {
                expected: expected_epoch,
                got: self.header.epoch,
            });
        }
        if self.n_inertial as usize > MAX_INERTIAL {
            return Err(MsgError::Count("inertial vector", self.n_inertial));
        }
        if self.n_body as usize > MAX_BODY {
            return Err(MsgError::Count("body vector", self.n_body));
        }
        for v in self.inertial() {
            if v.name.is_empty() {
                return Err(MsgError::Name("inertial vector"));
            }
            unit(&v.dir, "inertial vector direction")?;
            finite(&v.nu, "inertial vector rate")?;
        }
        for v in self.body() {
            if v.name.is_empty() {
                return Err(MsgError::Name("body vector"));
            }
            unit(&v.dir, "body vector direction")?;
        }
        Ok(())
    }
}

/// One celestial constraint (SPEC §3.2), as carried in messages.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.ConstraintEntry.v1")]
#[repr(C)]
pub struct ConstraintEntry {
    pub name: Name,
    /// Inertial vector name (C).
    pub celestial: Name,
    /// Body vector name (B).
    pub body: Name,
    /// Θ, rad.
    pub half_angle: f64,
    /// T, s; 0 = hard cone.
    pub max_time: f64,
    /// R, s/s.
    pub decay_rate: f64,
    /// [`ConstraintType`] code.
    pub ctype: u32,
    /// [`DropKeep`] code.
    pub drop_keep: u32,
    /// 1 when `celestial` is the S/C-to-Sun direction.
    pub sun: u32,
    pub _pad: u32,
}

/// Rate and acceleration ellipsoid semi-axes, S/C frame (rad/s, rad/s²).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Ellipsoids.v1")]
#[repr(C)]
pub struct Ellipsoids {
    pub rate: [f64; 3],
    pub accel: [f64; 3],
}

/// Both ellipsoid sets and which controller is active.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Limits.v1")]
#[repr(C)]
pub struct Limits {
    pub rwa: Ellipsoids,
    pub rcs: Ellipsoids,
    /// [`Controller`] code.
    pub active: u32,
    pub _pad: u32,
}

impl Limits {
    /// The active ellipsoid set (RCS for a corrupt code: the larger set never under-reports).
    pub fn active_set(&self) -> &Ellipsoids {
        match Controller::try_from(self.active) {
            Ok(Controller::Rwa) => &self.rwa,
            _ => &self.rcs,
        }
    }
    pub fn set(&self, c: Controller) -> &Ellipsoids {
        match c {
            Controller::Rwa => &self.rwa,
            Controller::Rcs => &self.rcs,
        }
    }
    pub fn set_mut(&mut self, c: Controller) -> &mut Ellipsoids {
        match c {
            Controller::Rwa => &mut self.rwa,
            Controller::Rcs => &mut self.rcs,
        }
    }
}

/// CMT tuning parameters; all commandable (`[cmt]` in the scenario, `PARAM` ground command).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cmt.CmtParams.v2")]
#[repr(C)]
pub struct CmtParams {
    /// Approach-law gain K, 1/s (Cassini 0.05).
    pub k_gain: f64,
    /// Detection look-ahead on ACM's path, s (SPEC §4.1: 4 s).
    pub lookahead_s: f64,
    /// Margin by which the goal iteration places a body vector outside its cone, rad.
    pub goal_margin: f64,
    /// Margin kept from hard cone edges by avoidance's path checks, rad.
    pub keep_margin: f64,
    /// Distance from the cone edge that Circulate follows, rad.
    pub follow_margin: f64,
    /// Spare time kept in timed cones, s.
    pub timed_margin_s: f64,
    /// Attitude error below which CMT may merge with ACM, rad.
    pub merge_angle: f64,
    /// Goal error below which the goal counts as reached (DROP/KEEP timer), rad.
    pub goal_tolerance: f64,
    /// Time away from the goal before DROP/KEEP demotion, s (SPEC §5.9).
    pub drop_timeout_s: f64,
    /// Gain of Circulate's radial term that holds the follow distance, 1/s.
    pub radial_gain: f64,
    /// Gain of the final approach on the attitude error, 1/s (v2): the approach speed near the goal is
    /// at least this times the error angle, on top of the paper's `k_gain` law; 0 keeps the paper's
    /// law alone.
    pub approach_gain: f64,
    /// 1: the global route planner steers avoidance; 0: the local laws alone, as in the paper (v2).
    pub route_planner: f64,
}

/// Default final-approach gain, 1/s: with the 2 s avoidance cycle the discrete loop near the goal has
/// poles `z² − (1 − g) z + g` with `g = approach_gain·Δ/2`, a double real pole at `g = 3 − 2√2` (critical
/// damping: the error falls by 0.414 per cycle without overshoot).
pub const APPROACH_GAIN: f64 = 3.0 - 2.0 * std::f64::consts::SQRT_2;

impl Default for CmtParams {
    fn default() -> Self {
        CmtParams {
            k_gain: 0.05,
            lookahead_s: 4.0,
            goal_margin: 2.0e-3,
            keep_margin: 2.0e-4,
            follow_margin: 1.5e-3,
            timed_margin_s: 1.0,
            merge_angle: 2.0e-4,
            goal_tolerance: 1.0e-3,
            drop_timeout_s: 1800.0,
            radial_gain: 0.1,
            approach_gain: APPROACH_GAIN,
            route_planner: 1.0,
        }
    }
}

code_enum!(
    /// Identifies one [`CmtParams`] field in a `PARAM` ground command. The names are the `[cmt]` keys of
    /// the scenario file (`_mrad` keys are milliradians there and in the ground command text); the value in
    /// a [`GroundCommand`] is always SI (rad, s).
    ParamId, "parameter" {
        KGain = 0 => "k_gain", LookaheadS = 1 => "lookahead_s", GoalMargin = 2 => "goal_margin_mrad",
        KeepMargin = 3 => "keep_margin_mrad", FollowMargin = 4 => "follow_margin_mrad",
        TimedMarginS = 5 => "timed_margin_s", MergeAngle = 6 => "merge_angle_mrad",
        GoalTolerance = 7 => "goal_tolerance_mrad", DropTimeoutS = 8 => "drop_timeout_s",
        RadialGain = 9 => "radial_gain", ApproachGain = 10 => "approach_gain",
        RoutePlanner = 11 => "route_planner"
    }
);

/// Field mask bits of a MODIFY command: which attributes of `entry` replace the existing ones.
pub mod modify {
    pub const NAME: u32 = 1 << 0;
    pub const CELESTIAL: u32 = 1 << 1;
    pub const BODY: u32 = 1 << 2;
    pub const HALF_ANGLE: u32 = 1 << 3;
    pub const MAX_TIME: u32 = 1 << 4;
    pub const DECAY_RATE: u32 = 1 << 5;
    pub const TYPE: u32 = 1 << 6;
    pub const DROP_KEEP: u32 = 1 << 7;
    pub const SUN: u32 = 1 << 8;
    pub const ALL: u32 = (1 << 9) - 1;
}

/// A ground command to the constraint monitor.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.GroundCommand.v1")]
#[repr(C)]
pub struct GroundCommand {
    /// Sender's id for matching the reply (unique per sender and command).
    pub seq: u64,
    /// Epoch at which to execute; 0 = at the next cycle. Scenario-timed commands carry their epoch so
    /// that `sim` and `run` execute them in the same cycle.
    pub exec_epoch: u64,
    /// [`GroundOp`] code.
    pub op: u32,
    /// MODIFY: [`modify`] bits.
    pub mask: u32,
    /// MODIFY / REMOVE: the constraint addressed.
    pub target: Name,
    /// ADD: the new entry; MODIFY: the new values of the masked fields.
    pub entry: ConstraintEntry,
    /// CONTROLLER / ELLIPSOID: [`Controller`] code.
    pub controller: u32,
    /// PARAM: [`ParamId`] code.
    pub param: u32,
    /// ELLIPSOID: new semi-axes.
    pub ellipsoids: Ellipsoids,
    /// PARAM: new value.
    pub value: f64,
}

/// The reply to a ground command.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.GroundReply.v1")]
#[repr(C)]
pub struct GroundReply {
    pub seq: u64,
    /// Epoch at which the command was executed.
    pub epoch: u64,
    pub accepted: u32,
    pub _pad: u32,
    pub reason: Text,
}

/// Per-constraint state carried from detection to avoidance and back.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.ConstraintRuntime.v1")]
#[repr(C)]
pub struct ConstraintRuntime {
    /// Time-in-cone accumulator on CMT's commanded attitude, s (what the timed rule is judged on).
    pub tacc_cmt: f64,
    /// Time-in-cone accumulator on ACM's predicted attitude, s (detection's decision).
    pub tacc_pred: f64,
    /// 1 when detection declared ACM's path imminent for this constraint this cycle.
    pub imminent: u32,
    /// Circulation orientation latched at first imminence: +1, -1, or 0 not yet latched.
    pub orientation: i32,
}

/// The global route avoidance follows and the state of its progress watch ([design]): it travels from
/// each avoidance result to the next request, as the latches and the DROP/KEEP timer do, so avoidance
/// keeps no state of its own and a restarted avoidance process continues on the same route.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Route.v2")]
#[repr(C)]
pub struct Route {
    /// [`RouteStatus`] code.
    pub status: u32,
    /// Waypoints between CMT and the goal (the goal itself is not one).
    pub n_waypoints: u32,
    /// Index of the waypoint being followed; `n_waypoints`: the goal itself.
    pub next: u32,
    /// [`RouteEvent`] code of the result that carries it.
    pub event: u32,
    /// Waypoint attitudes, inertial-to-body.
    pub waypoints: [[f64; 4]; MAX_WAYPOINTS],
    /// The goal the route ends at (the goal of the computation that carries it), inertial-to-body.
    pub goal_q: [f64; 4],
    /// Fingerprint of the cones planned around (table slots, vectors, sizes, types).
    pub cones: u64,
    /// Epoch of the computation that planned it.
    pub planned_epoch: u64,
    /// Length of the route from the waypoint followed to the goal, rad.
    pub tail: f64,
    /// Route left from CMT's predicted state: the angle to the waypoint followed plus `tail`, rad.
    pub left: f64,
    /// Least `left` since the progress watch was last reset, and the epoch it was reached.
    pub best_left: f64,
    pub best_epoch: u64,
    /// CLEAR <-> CIRCULATE alternations, decaying with the chatter time constant.
    pub chatter: f64,
    /// [`Mode`] code of the last result.
    pub last_mode: u32,
    /// Stalls since the route last made progress.
    pub stalls: u32,
    /// Work units the last plan took, and the lattice level its route was found on (0 = direct).
    pub work: u32,
    pub level: u32,
    /// Timed cones the route may pass through, within their remaining time (bit `i`: table slot
    /// `i`); the route's legs keep every other AVOID cone out.
    pub timed_passable: u32,
    /// 1 when planned with the narrow clearance (no route was found with the route clearance); its
    /// legs are followed and repaired with that clearance.
    pub narrow: u32,
}

/// Detection → avoidance: everything one avoidance computation needs (avoidance keeps no state).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cmt.AvoidRequest.v3")]
#[repr(C)]
pub struct AvoidRequest {
    /// Epoch of release.
    pub header: Header,
    /// Epoch at which the result will be applied (release + 16).
    pub apply_epoch: u64,
    /// CMT commanded state at release; `a` is the acceleration in force until the apply epoch.
    pub cmt: AttitudeState,
    /// ACM's command at release.
    pub acm: AttitudeState,
    pub vectors: VectorSet,
    pub n_constraints: u32,
    pub _pad: u32,
    pub constraints: [ConstraintEntry; MAX_CONSTRAINTS],
    pub runtime: [ConstraintRuntime; MAX_CONSTRAINTS],
    pub limits: Limits,
    pub params: CmtParams,
    /// Time CMT has been away from its goal, s (DROP/KEEP timer).
    pub away_s: f64,
    /// 1 when ACM's command is dynamically unrealizable this cycle.
    pub dynamic_violation: u32,
    pub _pad2: u32,
    /// The route of the last result (v2).
    pub route: Route,
}

/// Orientation latch for one constraint, by name (the table may change while a result is in flight).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Latch.v1")]
#[repr(C)]
pub struct Latch {
    pub name: Name,
    pub orientation: i32,
    pub _pad: u32,
}

/// Avoidance → detection: one acceleration command for the 2 s interval starting at `apply_epoch`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.AvoidResult.v3")]
#[repr(C)]
pub struct AvoidResult {
    pub header: Header,
    pub request_epoch: u64,
    pub apply_epoch: u64,
    /// Body acceleration command, rad/s².
    pub accel: [f64; 3],
    /// [`Mode`] code (never PASS).
    pub mode: u32,
    /// 1 when the goal iteration ended with a compliant goal.
    pub goal_compliant: u32,
    /// Goal attitude and rate used.
    pub goal_q: [f64; 4],
    pub goal_w: [f64; 3],
    /// Angle from the predicted CMT attitude to the goal, rad.
    pub goal_error: f64,
    pub n_latches: u32,
    /// 1 when the DROP/KEEP timeout expired: detection demotes.
    pub demote: u32,
    pub latches: [Latch; MAX_CONSTRAINTS],
    /// Updated away-from-goal timer, s.
    pub away_s: f64,
    /// The route, updated (v2).
    pub route: Route,
    /// What the route's event says (v2).
    pub note: Text,
}

impl AvoidResult {
    pub fn validate(&self, expected_apply_epoch: u64) -> Result<(), MsgError> {
        if self.apply_epoch != expected_apply_epoch {
            return Err(MsgError::Epoch {
                expected: expected_apply_epoch,
                got: self.apply_epoch,
            });
        }
        finite(&self.accel, "avoidance acceleration")?;
        finite(&self.goal_q, "avoidance goal")?;
        finite(&[self.away_s, self.goal_error], "avoidance result")?;
        self.route.validate()?;
        Mode::try_from(self.mode).map_err(MsgError::Code)?;
        if self.n_latches as usize > MAX_CONSTRAINTS {
            return Err(MsgError::Count("latch", self.n_latches));
        }
        Ok(())
    }
}

impl Route {
    /// Codes in range, counts within capacity, numbers finite, waypoints and goal unit quaternions.
    pub fn validate(&self) -> Result<(), MsgError> {
        RouteStatus::try_from(self.status).map_err(MsgError::Code)?;
        RouteEvent::try_from(self.event).map_err(MsgError::Code)?;
        if self.n_waypoints as usize > MAX_WAYPOINTS {
            return Err(MsgError::Count("waypoint", self.n_waypoints));
        }
        if self.next > self.n_waypoints {
            return Err(MsgError::Count("route waypoint index", self.next));
        }
        finite(
            &[self.tail, self.left, self.best_left, self.chatter],
            "route",
        )?;
        if self.status == RouteStatus::None.code() {
            return Ok(());
        }
        unit(&self.goal_q, "route goal")?;
        for w in &self.waypoints[..self.n_waypoints as usize] {
            unit(w, "route waypoint")?;
        }
        Ok(())
    }
}

/// Flags of [`CmtCommand`].
pub mod cmd_flags {
    /// Avoidance engaged: the command is CMT's own, not ACM's.
    pub const ENGAGED: u32 = 1 << 0;
    /// The acceleration of this cycle was shortened so the rate stays inside the rate ellipsoid.
    pub const RATE_CLIPPED: u32 = 1 << 1;
    /// The expected avoidance result was late or invalid; the safe fallback was applied.
    pub const AVOID_FALLBACK: u32 = 1 << 2;
    /// ACM's command (or IVP's vectors) for this epoch was missing or invalid; CMT extrapolated.
    pub const INPUT_SUBSTITUTED: u32 = 1 << 3;
    /// First cycle after merging back to ACM.
    pub const MERGED: u32 = 1 << 4;
    /// The rate is outside the (just shrunk) active rate ellipsoid and being brought back inside.
    pub const LIMITS_TRANSIENT: u32 = 1 << 5;
}

/// CMT → controller: the command for one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.CmtCommand.v2")]
#[repr(C)]
pub struct CmtCommand {
    pub header: Header,
    pub state: AttitudeState,
    /// [`Mode`] code.
    pub mode: u32,
    /// [`cmd_flags`] bits.
    pub flags: u32,
    /// [`Controller`] code in force (the controller follows this command with that controller's limits).
    pub controller: u32,
    pub _pad: u32,
}

/// Controller/plant state for one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.PlantState.v1")]
#[repr(C)]
pub struct PlantState {
    pub header: Header,
    /// Plant attitude, inertial-to-body.
    pub q: [f64; 4],
    /// Plant body rate, rad/s.
    pub w: [f64; 3],
    /// Commanded control torque, N·m.
    pub torque: [f64; 3],
    /// Attitude tracking error (angle between command and plant), rad.
    pub err_angle: f64,
    /// Rate tracking error norm, rad/s.
    pub err_rate: f64,
    /// 1 when the torque limit was reached on some axis.
    pub saturated: u32,
    /// 1 when the controller extrapolated a missing command.
    pub extrapolated: u32,
}

/// Detection's per-cycle telemetry: what the recorder writes as one row.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cmt.DetectTelemetry.v3")]
#[repr(C)]
pub struct DetectTelemetry {
    pub header: Header,
    pub cmd: CmtCommand,
    pub acm: AttitudeState,
    pub n_constraints: u32,
    /// Bit i: constraint i imminent on ACM's predicted path.
    pub imminent_mask: u32,
    pub names: [Name; MAX_CONSTRAINTS],
    /// Separation of each constraint's body vector from its celestial vector at CMT's attitude, rad.
    pub sep: [f64; MAX_CONSTRAINTS],
    /// CMT-attitude accumulator, s.
    pub tacc: [f64; MAX_CONSTRAINTS],
    /// [`Controller`] code in force.
    pub controller: u32,
    /// 1 when ACM's command is not realizable this cycle.
    pub dynamic_violation: u32,
    /// Rate and acceleration ellipsoid norms of the command (1.0 = surface).
    pub rate_ratio: f64,
    pub accel_ratio: f64,
    /// While engaged: angle from CMT's command to its goal, rad; NaN passing ACM through (v2).
    pub goal_err: f64,
    /// While engaged: what is left of the route to the goal, rad; NaN without a route (v2).
    pub route_left: f64,
    /// While engaged: waypoints still ahead before the goal (0: heading for the goal); −1 without a
    /// route (v2).
    pub route_wp: i32,
    /// [`RouteStatus`] code of the route detection follows (`none` while passing ACM through) (v3).
    pub route_status: u32,
}

/// Everything detection needs to resume after a restart, published every cycle (history 1) so a
/// restarted detection process continues where the killed one stopped.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cmt.DetectCheckpoint.v4")]
#[repr(C)]
pub struct DetectCheckpoint {
    /// Epoch of the last cycle stepped.
    pub header: Header,
    pub n_constraints: u32,
    /// [`Mode`] code.
    pub mode: u32,
    pub constraints: [ConstraintEntry; MAX_CONSTRAINTS],
    pub runtime: [ConstraintRuntime; MAX_CONSTRAINTS],
    /// Per constraint: bit 0 DETECT violation reported, bit 1 CMT attitude inside.
    pub runtime_flags: [u32; MAX_CONSTRAINTS],
    pub limits: Limits,
    pub params: CmtParams,
    /// Bit 0 engaged, 1 fallback, 2 `out` valid, 3 `next` valid, 4 `pending` valid, 5 dynamic reported,
    /// 6 `last_acm` valid, 7 `last_vectors` valid, 8 `ivp_track` valid.
    pub flags: u32,
    pub _pad: u32,
    pub out: AttitudeState,
    pub next_q: [f64; 4],
    pub next_w: [f64; 3],
    pub a_cmd: [f64; 3],
    pub pending: u64,
    pub away_s: f64,
    pub seq: u64,
    pub results_applied: u64,
    pub fallbacks: u64,
    pub last_acm: AcmCommand,
    pub last_vectors: VectorSet,
    /// Consecutive cycles IVP's vectors have disagreed with their rates (v2).
    pub ivp_mismatch: u32,
    pub _pad2: u32,
    /// Epoch at which detection's IVP track was last anchored on an accepted set (v2).
    pub ivp_anchor: u64,
    /// Detection's IVP track: each inertial vector dead-reckoned by its published rate, at the epoch of
    /// the last accepted set (v2; valid when `flags` bit 8 is set).
    pub ivp_track: VectorSet,
    /// The route of the last avoidance result (v3).
    pub route: Route,
}

/// A fault to inject (test equipment, not flight: see the `cmt` crate's `faults` module).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.FaultCommand.v1")]
#[repr(C)]
pub struct FaultCommand {
    pub seq: u64,
    /// Epoch at which to inject; 0 = now.
    pub exec_epoch: u64,
    pub kind: u32,
    pub count: u32,
    pub mode: u32,
    pub _pad: u32,
    /// Service, task, link or vector name.
    pub target: Name,
    pub value: f64,
}

/// An event (events.jsonl row).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Event.v1")]
#[repr(C)]
pub struct Event {
    pub t: f64,
    pub epoch: u64,
    /// [`Severity`] code.
    pub severity: u32,
    /// [`EventKind`] code.
    pub kind: u32,
    /// Constraints concerned (demotion lists them).
    pub n_names: u32,
    pub _pad: u32,
    pub names: [Name; MAX_CONSTRAINTS],
    pub text: Text,
}

impl Event {
    pub fn new(epoch: u64, severity: Severity, kind: EventKind, text: &str) -> Event {
        Event {
            t: epoch as f64 * DETECT_PERIOD_S,
            epoch,
            severity: severity.code(),
            kind: kind.code(),
            n_names: 0,
            _pad: 0,
            names: [Name::EMPTY; MAX_CONSTRAINTS],
            text: Text::new(text),
        }
    }

    pub fn with_names<'a>(mut self, names: impl IntoIterator<Item = &'a Name>) -> Event {
        for n in names.into_iter().take(MAX_CONSTRAINTS) {
            self.names[self.n_names as usize] = *n;
            self.n_names += 1;
        }
        self
    }

    pub fn names(&self) -> &[Name] {
        &self.names[..(self.n_names as usize).min(MAX_CONSTRAINTS)]
    }
}

/// Timing of one task cycle (cFS scheduler / F Prime rate-group vocabulary), ns since the run epoch.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.TimingRecord.v2")]
#[repr(C)]
pub struct TimingRecord {
    pub epoch: u64,
    /// Task code: 0 detect, 1 avoid, 2 acm, 3 ivp, 4 plant.
    pub task: u32,
    /// Bit 0: this cycle missed its deadline; bit 1: it slipped (released while the last still ran, so
    /// cycles were skipped); bit 2: an input of its epoch was late (substituted).
    pub flags: u32,
    /// Messages lost on this task's inputs since its previous cycle (publisher sequence gaps).
    pub dropped: u32,
    pub _pad: u32,
    pub release_ns: i64,
    pub wake_ns: i64,
    pub start_ns: i64,
    pub end_ns: i64,
    pub deadline_ns: i64,
    /// When the task started publishing its primary output (ACM command, vectors, CMT command, result,
    /// plant state): hop latencies are a consumer's `start_ns` minus its producer's `out_ns`.
    pub out_ns: i64,
}

/// Lock-step pacing of a testbed run (`cmt run --lockstep`): the recorder publishes how many telemetry
/// rows it has written, and the sources (ACM, IVP) release cycle `k` only once row `k - LEAD` is written,
/// so the clock is the data flow itself rather than CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cmt.Progress.v1")]
#[repr(C)]
pub struct Progress {
    /// Rows written so far: every epoch below this one is complete.
    pub rows: u64,
    pub seq: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_reject_bad_input() {
        let n = Name::new("SUN").unwrap();
        assert_eq!(n.as_str(), "SUN");
        assert_eq!(Name::new(""), Err(NameError::Empty));
        assert!(matches!(
            Name::new("abcdefghijklmnopqrstuvwxyz"),
            Err(NameError::TooLong(26))
        ));
        assert_eq!(Name::new("a\"b"), Err(NameError::BadChar('"')));
    }

    #[test]
    fn corrupt_name_reads_empty_not_panic() {
        let mut n = Name::new("ok").unwrap();
        n.len = 200;
        // length beyond capacity is clipped; the zero padding is valid UTF-8
        assert_eq!(n.as_str().trim_end_matches('\0'), "ok");
        n.bytes[0] = 0xff;
        assert_eq!(n.as_str(), "");
    }

    #[test]
    fn text_cuts_at_char_boundary() {
        let s = "é".repeat(200);
        let t = Text::new(&s);
        assert!(t.as_str().len() <= TEXT_CAP);
        assert!(t.as_str().chars().all(|c| c == 'é'));
    }

    #[test]
    fn codes_round_trip_and_reject_unknown() {
        for m in Mode::ALL {
            assert_eq!(Mode::try_from(m.code()), Ok(*m));
            assert_eq!(Mode::parse(m.as_str()), Some(*m));
        }
        assert!(Mode::try_from(17).is_err());
        assert_eq!(ConstraintType::parse("avoid"), None);
    }

    #[test]
    fn validation_catches_corruption() {
        let mut c = AcmCommand {
            header: Header::new(5, 5),
            state: AttitudeState {
                q: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(c.validate(5).is_ok());
        assert!(matches!(c.validate(6), Err(MsgError::Epoch { .. })));
        c.state.q = [0.0, 0.0, 0.0, 1.1];
        assert!(matches!(c.validate(5), Err(MsgError::NotUnit(..))));
        c.state.q = [0.0, 0.0, 0.0, 1.0];
        c.state.w[1] = f64::NAN;
        assert!(matches!(c.validate(5), Err(MsgError::NonFinite(..))));
    }
}
