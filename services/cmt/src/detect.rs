//! Detection (SPEC §4) and the 125 ms side of avoidance (SPEC §5.1, §5.7, §5.8): one step per control
//! cycle. Owns the constraint table, the limits and the parameters, executes ground commands, and decides
//! what goes to the controller.
//!
//! Order inside a cycle `k` (fixed, so `cmt sim` and `cmt run` agree bit for bit), one phase function
//! each, called by [`Detection::step`] in this order:
//! 1. IVP's vectors for epoch `k` are validated (a missing, invalid or implausible set is replaced by the
//!    last good one extrapolated by one cycle, and flagged) — first, because ground commands are
//!    checked against IVP's names;
//! 2. ground commands received for this epoch are executed (each replied to);
//! 3. ACM's command for epoch `k` is validated (a missing or invalid one is replaced by the last good one
//!    extrapolated, and flagged);
//! 4. ACM's command is checked: celestial constraints 4 s ahead, timed accumulators, dynamic limits;
//! 5. if avoidance is engaged, CMT's own state is the previous command propagated by one cycle and the
//!    avoidance result due at `k` is applied (or the fallback taken, if it is missing); if not,
//!    avoidance engages when ACM's command is bad (first imminence, or not realizable);
//! 6. the coast guard: while coasting to the first result, a coast that would leave a cone unstoppable
//!    hands over to the fallback;
//! 7. on the fallback, its acceleration for this cycle;
//! 8. merge (SPEC §5.8): engaged with ACM's command good again, CMT rejoins it when close enough;
//! 9. the command is formed;
//! 10. CMT-attitude accumulators and separations are updated;
//! 11. every 16th cycle while engaged, an avoidance request is released, its result due at `k + 16`;
//! 12. the command and telemetry are sent.
//!
//! The engagement is a state machine (`Engagement`): idle (PASS) or engaged, with what only exists
//! while engaged — the mode, CMT's own state, the acceleration in force and what sets it (coast,
//! result or fallback), the result pending, the DROP/KEEP timer and the route.

use crate::escape::{accumulate, near_distance_at, Active, PathState, Scene};
use crate::geom::{exit_time, Eval, Geo};
use crate::table::{set_param, validate_ellipsoids, Constraint, Slot, Table, TableError};
use cmt_math::{
    arr, attitude_angle, propagate_n, quat, rot, step_limited, v3, Ellipsoid, Rot, Vec3,
};
use heapless::Vec as HVec;
use ipc_types::{
    cmd_flags, AcmCommand, AttitudeState, AvoidRequest, AvoidResult, CmtCommand, CmtParams,
    ConstraintRuntime, ConstraintType, Controller, DetectTelemetry, DropKeep, Event, EventKind,
    GroundCommand, GroundOp, GroundReply, Header, Limits, Mode, Name, ParamId, Route, RouteEvent,
    RouteStatus, Severity, Text, VectorSet, AVOID_PERIOD_CYCLES, DETECT_PERIOD_S, MAX_CONSTRAINTS,
};

/// Tolerance on ellipsoid norms of ACM's command (rounding only).
const DYN_TOL: f64 = 1e-12;
/// Most events one cycle can report; more are counted in `events_dropped`.
pub const MAX_EVENTS_PER_CYCLE: usize = 24;
/// Largest disagreement, rad, between a received inertial vector and the last accepted set rotated by its
/// rate (table vectors change rate at knots: 0.02 °/s of rate change over a cycle is 4e-5 rad); also the
/// base tolerance of the comparison with the IVP track.
pub const IVP_TOLERANCE: f64 = 1e-4;
/// Cycles a disagreement must persist before IVP's new vectors are accepted (2 s).
pub const IVP_RESYNC_CYCLES: u32 = 16;
/// The IVP track is re-anchored on the accepted set at the first accepted cycle at least this many
/// cycles after its last anchoring (16 s). A stale vector is caught if it moves by more than the
/// tolerance within this window: |ν| above about 7e-6 rad/s (0.0004 °/s).
pub const IVP_TRACK_CYCLES: u64 = 8 * IVP_RESYNC_CYCLES as u64;
/// Allowance, rad per second since the track's anchoring, for what the constant-rate model does not
/// describe (rounding of IVP's and detection's propagations: far below this).
pub const IVP_TRACK_DRIFT: f64 = 1e-6;
/// Most ground commands executed per cycle.
pub const MAX_GROUND_PER_CYCLE: usize = 8;

/// The commandable configuration.
#[derive(Debug, Clone)]
pub struct DetectConfig {
    pub table: Table,
    pub limits: Limits,
    pub params: CmtParams,
}

/// Inputs of one cycle.
#[derive(Debug, Clone, Copy)]
pub struct DetectInput<'a> {
    pub epoch: u64,
    pub acm: Option<&'a AcmCommand>,
    pub vectors: Option<&'a VectorSet>,
    /// The avoidance result received since the last cycle, if any.
    pub avoid: Option<&'a AvoidResult>,
    pub ground: &'a [GroundCommand],
}

/// Outputs of one cycle.
#[derive(Debug, Clone)]
pub struct DetectOutput {
    pub cmd: CmtCommand,
    pub telemetry: DetectTelemetry,
    pub request: Option<AvoidRequest>,
    pub replies: HVec<GroundReply, MAX_GROUND_PER_CYCLE>,
    pub events: HVec<Event, MAX_EVENTS_PER_CYCLE>,
    pub events_dropped: u32,
}

impl DetectOutput {
    fn event(&mut self, e: Event) {
        if self.events.push(e).is_err() {
            self.events_dropped += 1;
        }
    }
}

/// Detection state.
#[derive(Debug, Clone)]
pub struct Detection {
    pub table: Table,
    pub limits: Limits,
    pub params: CmtParams,
    /// Whether avoidance is engaged, with what exists only while it is.
    engagement: Engagement,
    /// Last command sent.
    out: Option<AttitudeState>,
    dyn_reported: bool,
    last_acm: Option<AcmCommand>,
    last_vectors: Option<VectorSet>,
    /// Epoch of the last cycle stepped.
    last_epoch: Option<u64>,
    /// Consecutive cycles IVP's vectors disagreed with their own rates.
    ivp_mismatch: u32,
    /// The IVP track ([`Detection::vectors_consistent`]): the last accepted set with each inertial
    /// direction replaced by its dead-reckoned one (unchanged rate since the vector's anchoring); its
    /// epoch is that of the last accepted set.
    ivp_track: Option<VectorSet>,
    /// Epoch at which the whole track was last anchored on an accepted set.
    ivp_anchor: u64,
    seq: u64,
    initial: AttitudeState,
    /// Avoidance results applied, fallbacks taken.
    pub results_applied: u64,
    pub fallbacks: u64,
}

/// The engagement state machine. `Idle` passes ACM's command through (mode PASS); phase 5 of
/// [`Detection::step`] engages when ACM's command is bad, and the merge of phase 8 returns to `Idle`.
/// The orientation latches of the constraints the engagement steers round live in the table's runtime
/// (they travel in every request) and are cleared on the return to `Idle`.
// inline, not boxed: the 125 ms cycle allocates nothing
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Engagement {
    Idle,
    Engaged(Engaged),
}

/// What exists only while avoidance is engaged.
#[derive(Debug, Clone)]
struct Engaged {
    /// ESCAPE, CIRCULATE or CLEAR: the mode of the last avoidance result, or of the engagement.
    mode: Mode,
    /// CMT's commanded state at the next epoch (the last command propagated by one cycle): the state
    /// the next cycle starts from.
    next: (Rot, Vec3),
    /// Acceleration in force: the last result's, zero while coasting, or the fallback's.
    a_cmd: Vec3,
    /// Epoch at which the outstanding avoidance result is due.
    pending: Option<u64>,
    /// What sets `a_cmd`.
    drive: Drive,
    /// The DROP/KEEP timer of the last result (sent back with every request).
    away_s: f64,
    /// The route of the last avoidance result (sent back with every request).
    route: Route,
}

/// What sets the acceleration in force while engaged.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Drive {
    /// Zero acceleration toward the first avoidance result (SPEC §5.1), watched by the coast guard
    /// ([`Detection::coast_unsafe`]).
    Coast,
    /// The last avoidance result applied.
    Result,
    /// Detection's fallback ([`Detection::fallback_accel`]), re-evaluated every cycle until a valid
    /// result is applied. `first_missed`: it replaced the coast because the first result was missing,
    /// invalid or due in a skipped cycle (the checkpoint's coasting bit stays set until a result is
    /// applied); not after the coast guard, nor after a result.
    Fallback { first_missed: bool },
}

impl Drive {
    /// The fallback after a result was missed.
    fn missed(self) -> Drive {
        Drive::Fallback {
            first_missed: matches!(self, Drive::Coast | Drive::Fallback { first_missed: true }),
        }
    }

    /// The checkpoint's `(fallback, coasting)` bits.
    fn bits(self) -> (bool, bool) {
        match self {
            Drive::Coast => (false, true),
            Drive::Result => (false, false),
            Drive::Fallback { first_missed } => (true, first_missed),
        }
    }

    fn from_bits(fallback: bool, coasting: bool) -> Drive {
        match (fallback, coasting) {
            (false, true) => Drive::Coast,
            (false, false) => Drive::Result,
            (true, first_missed) => Drive::Fallback { first_missed },
        }
    }
}

/// Per-constraint evaluation of one cycle.
#[derive(Debug, Clone, Copy, Default)]
struct ConsEval {
    geo: Option<Geo>,
    imminent: bool,
    /// A timed cone's budget spent by the end of the look-ahead if CMT followed ACM's path from now,
    /// s ([`carried_tacc`]).
    carried: f64,
}

/// What phase 4 found of ACM's command.
struct AcmCheck {
    evals: [ConsEval; MAX_CONSTRAINTS],
    /// Some AVOID constraint is imminent on ACM's path.
    any_imminent: bool,
    /// ACM's rate or acceleration is outside the active ellipsoids.
    dynamic: bool,
}

impl AcmCheck {
    /// ACM's command may not be passed through.
    fn bad(&self) -> bool {
        self.any_imminent || self.dynamic
    }
}

/// The active ellipsoids of one cycle: rate, acceleration.
type RateAccel = (Ellipsoid, Ellipsoid);

impl Detection {
    /// A detection task with a validated configuration. `initial` is the attitude assumed before the
    /// first ACM command arrives.
    pub fn new(cfg: DetectConfig, initial: AttitudeState) -> Result<Detection, TableError> {
        crate::table::validate_limits(&cfg.limits)?;
        Ok(Detection {
            table: cfg.table,
            limits: cfg.limits,
            params: cfg.params,
            engagement: Engagement::Idle,
            out: None,
            dyn_reported: false,
            last_acm: None,
            last_vectors: None,
            last_epoch: None,
            ivp_mismatch: 0,
            ivp_track: None,
            ivp_anchor: 0,
            seq: 0,
            initial,
            results_applied: 0,
            fallbacks: 0,
        })
    }

    pub fn mode(&self) -> Mode {
        match &self.engagement {
            Engagement::Idle => Mode::Pass,
            Engagement::Engaged(e) => e.mode,
        }
    }

    pub fn engaged(&self) -> bool {
        matches!(self.engagement, Engagement::Engaged(_))
    }

    fn ellipsoids(&self) -> (Ellipsoid, Ellipsoid) {
        let s = self.limits.active_set();
        (Ellipsoid::new(s.rate), Ellipsoid::new(s.accel))
    }

    /// Execute one ground command; the configuration is unchanged on rejection.
    pub fn execute(&mut self, cmd: &GroundCommand, vectors: &VectorSet) -> Result<String, String> {
        let op = GroundOp::try_from(cmd.op).map_err(|e| e.to_string())?;
        let r: Result<String, TableError> = match op {
            GroundOp::AddConstraint => self
                .table
                .add(&cmd.entry, vectors)
                .map(|_| format!("added constraint {}", cmd.entry.name)),
            GroundOp::ModifyConstraint => (if cmd.mask
                & (ipc_types::modify::TYPE
                    | ipc_types::modify::CELESTIAL
                    | ipc_types::modify::BODY
                    | ipc_types::modify::HALF_ANGLE
                    | ipc_types::modify::MAX_TIME)
                != 0
            {
                self.in_use(cmd.target.as_str())
            } else {
                Ok(())
            })
            .and_then(|_| {
                self.table
                    .modify(cmd.target.as_str(), cmd.mask, &cmd.entry, vectors)
            })
            .map(|_| format!("modified constraint {}", cmd.target)),
            GroundOp::RemoveConstraint => self
                .in_use(cmd.target.as_str())
                .and_then(|_| self.table.remove(cmd.target.as_str()))
                .map(|c| format!("removed constraint {}", c.name)),
            GroundOp::SetController => Controller::try_from(cmd.controller)
                .map_err(|_| TableError::Code("controller", cmd.controller))
                .map(|c| {
                    self.limits.active = c.code();
                    format!("controller {c} active")
                }),
            GroundOp::SetEllipsoid => Controller::try_from(cmd.controller)
                .map_err(|_| TableError::Code("controller", cmd.controller))
                .and_then(|c| {
                    validate_ellipsoids(c, &cmd.ellipsoids)?;
                    *self.limits.set_mut(c) = cmd.ellipsoids;
                    Ok(format!("{c} ellipsoids set"))
                }),
            GroundOp::SetParam => ParamId::try_from(cmd.param)
                .map_err(|_| TableError::Code("parameter", cmd.param))
                .and_then(|p| {
                    set_param(&mut self.params, p, cmd.value)?;
                    Ok(format!("{p} set"))
                }),
        };
        r.map(|s| format!("{s} ({} constraints in the table)", self.table.len()))
            .map_err(|e| e.to_string())
    }

    /// [design] A constraint the avoidance in progress is steering around (ACM's path imminent for it, or
    /// its circulation orientation latched) may not be removed, re-pointed, resized or retyped until the
    /// avoidance ends: pulling it away mid-manoeuvre could leave CMT on a path planned around a cone that
    /// no longer exists, or drop the only reason it is not on ACM's illegal one.
    fn in_use(&self, name: &str) -> Result<(), TableError> {
        match self.table.get(name) {
            Some(s)
                if self.engaged()
                    && s.c.ctype == ConstraintType::Avoid
                    && (s.rt.imminent || s.rt.orientation != 0) =>
            {
                Err(TableError::InUse(name.to_string()))
            }
            _ => Ok(()),
        }
    }

    /// IVP plausibility ([design]). Two checks on every received set; a vector failing either is a
    /// disagreement:
    ///
    /// 1. **one cycle**: every inertial vector must be where the last accepted set, rotated by its own
    ///    rate, says it is, within [`IVP_TOLERANCE`]. Catches a jump, and a stale set of a vector moving
    ///    faster than the tolerance per cycle (about 0.046 °/s).
    /// 2. **track**: every inertial vector must be where its published rate has carried it since its
    ///    direction was last taken from IVP. The track is the last accepted set with each direction
    ///    dead-reckoned: on every accepted cycle a vector whose rate is bit-for-bit the one it was
    ///    propagated with keeps its dead-reckoned direction, one whose rate changed (a table knot) is
    ///    re-anchored on the received direction; the whole track is re-anchored on the accepted set every
    ///    [`IVP_TRACK_CYCLES`] (at the first accepted cycle that old) and on a re-sync. That period is
    ///    much longer than the re-sync's: a re-anchoring on a stale set restarts its error from zero, so
    ///    the window bounds the slowest vector whose staleness can be seen. The tolerance is
    ///    [`IVP_TOLERANCE`] + [`IVP_TRACK_DRIFT`] × (time since the anchoring) + |Δν| × (time since the
    ///    last accepted set), Δν being the change of the published rate: a rate change inside that interval
    ///    moves the vector off the track by at most |Δν| times its length. A stale set repeats its
    ///    direction *and* its rate, so its error against the track grows as |ν⊥| t while the tolerance
    ///    grows only by the drift allowance: a vector slower than the one-cycle check can see is caught once it has moved more
    ///    than about [`IVP_TOLERANCE`], after n cycles with n |ν⊥| Δt > the tolerance, or, if the
    ///    periodic re-anchoring falls on a stale set first, at most n − 1 cycles later than that
    ///    (0.005 °/s: after 10 or 11 cycles, at most 20 = 2.5 s; `tests/detection_unit.rs` derives the
    ///    bound and checks it for every phase of the re-anchoring).
    ///    Legitimate vectors are never flagged: a fixed or constant-rate one follows its track exactly (up
    ///    to rounding), a tabulated one is re-anchored at each knot, off the track by at most |Δν| Δt
    ///    there, which the tolerance of that cycle covers. An IVP whose rates jittered from cycle to
    ///    cycle would be re-anchored every cycle (no false alarm), and its stale sets, frozen copies
    ///    rate included, would still be caught. (Several knots inside one IVP outage, with rate changes
    ///    that cancel, are covered no better than by check 1.)
    ///
    /// On a disagreement detection keeps extrapolating the last good set; a disagreement that persists
    /// for [`IVP_RESYNC_CYCLES`] is taken as real (a new table) and accepted, and the track re-anchored.
    fn vectors_consistent(&mut self, v: &VectorSet, k: u64, o: &mut DetectOutput) -> bool {
        let Some(last) = self.last_vectors.as_ref() else {
            self.update_track(v, k, true);
            return true;
        };
        let expect = extrapolate_vectors(Some(last), k);
        let track = self.ivp_track.as_ref().map(|t| {
            let since_accepted = k.saturating_sub(t.header.epoch) as f64 * DETECT_PERIOD_S;
            (extrapolate_vectors(Some(t), k), since_accepted)
        });
        let since_anchor = k.saturating_sub(self.ivp_anchor) as f64 * DETECT_PERIOD_S;
        let drift = IVP_TRACK_DRIFT * since_anchor;
        let mut jumped: Option<(f64, Name)> = None;
        let mut off_track: Option<(f64, Name)> = None;
        for iv in v.inertial() {
            let d = v3(&iv.dir);
            if let Some(e) = expect.find_inertial(iv.name.as_str()) {
                let a = cmt_math::angle_between(&d, &v3(&e.dir));
                if a > IVP_TOLERANCE && jumped.is_none_or(|w| a > w.0) {
                    jumped = Some((a, iv.name));
                }
            }
            if let Some((t, since_accepted)) = &track {
                if let Some(e) = t.find_inertial(iv.name.as_str()) {
                    let a = cmt_math::angle_between(&d, &v3(&e.dir));
                    let dnu = (v3(&iv.nu) - v3(&e.nu)).norm();
                    let tol = IVP_TOLERANCE + drift + dnu * since_accepted;
                    if a > tol && off_track.is_none_or(|w| a > w.0) {
                        off_track = Some((a, iv.name));
                    }
                }
            }
        }
        let (a, name, text) = match (jumped, off_track) {
            (Some((a, name)), _) => (
                a,
                name,
                format!(
                    "IVP vector {name} is {a:.6} rad from where its rate puts it (stale or jumped): extrapolating the last good set"
                ),
            ),
            (None, Some((a, name))) => (
                a,
                name,
                format!(
                    "IVP vector {name} is {a:.6} rad from where its rate has carried it since it was last anchored (stale or jumped): extrapolating the last good set"
                ),
            ),
            (None, None) => {
                self.ivp_mismatch = 0;
                self.update_track(v, k, false);
                return true;
            }
        };
        self.ivp_mismatch += 1;
        if self.ivp_mismatch == 1 {
            o.event(
                Event::new(k, Severity::WarningHi, EventKind::MessageRejected, &text)
                    .with_names([]),
            );
        }
        if self.ivp_mismatch >= IVP_RESYNC_CYCLES {
            self.ivp_mismatch = 0;
            o.event(Event::new(
                k,
                Severity::WarningHi,
                EventKind::Info,
                &format!("IVP vector {name} re-synchronised after {IVP_RESYNC_CYCLES} disagreeing cycles ({a:.6} rad)"),
            ));
            self.update_track(v, k, true);
            return true;
        }
        false
    }

    /// The track after accepting `v` at epoch `k` ([`Detection::vectors_consistent`]): `v` with the
    /// dead-reckoned direction of every vector whose rate is unchanged, or `v` itself (a new anchoring)
    /// when `anchor` is set, there is no track yet, or the anchoring is [`IVP_TRACK_CYCLES`] old.
    fn update_track(&mut self, v: &VectorSet, k: u64, anchor: bool) {
        let mut new = *v;
        match self.ivp_track.as_ref() {
            Some(t) if !anchor && k.saturating_sub(self.ivp_anchor) < IVP_TRACK_CYCLES => {
                let t = extrapolate_vectors(Some(t), k);
                let n = (new.n_inertial as usize).min(new.inertial.len());
                for iv in new.inertial.iter_mut().take(n) {
                    if let Some(e) = t.find_inertial(iv.name.as_str()) {
                        if e.nu == iv.nu {
                            iv.dir = e.dir;
                        }
                    }
                }
            }
            _ => self.ivp_anchor = k,
        }
        self.ivp_track = Some(new);
    }

    /// One detection cycle: the phases of the module doc, in its order.
    pub fn step(&mut self, inp: &DetectInput) -> DetectOutput {
        let k = inp.epoch;
        self.seq += 1;
        let mut o = DetectOutput {
            cmd: CmtCommand::default(),
            telemetry: empty_telemetry(),
            request: None,
            replies: HVec::new(),
            events: HVec::new(),
            events_dropped: 0,
        };
        // 1.–3. inputs
        let (vectors, mut flags) = self.accept_vectors(inp.vectors, k, &mut o);
        self.execute_ground(inp.ground, &vectors, k, &mut o);
        let (acm, acm_flags) = self.accept_acm(inp.acm, k, &mut o);
        flags |= acm_flags;
        // 4. ACM's command checked (after the ground commands: they may change the limits)
        let ellipsoids = self.ellipsoids();
        let check = self.check_acm(&acm, &vectors, ellipsoids, k, &mut o);
        // 5. CMT's own state and the result due, or engagement
        let prev_mode = self.mode();
        if self.engaged() {
            self.advance(inp.avoid, k, ellipsoids, &mut o);
        } else if check.bad() {
            self.engage(&acm, &check, ellipsoids, k, &mut o);
        }
        // 6.–8. the coast guard, the fallback, the merge
        self.coast_guard(&check.evals, k, ellipsoids.1, &mut o);
        flags |= self.fallback(&acm, &vectors, k);
        flags |= self.merge(&acm, &check, ellipsoids.1.min_axis(), k, &mut o);
        // 9. the command
        let (out, command_flags) = self.command(&acm, ellipsoids);
        flags |= command_flags;
        if self.mode() != prev_mode {
            o.event(Event::new(
                k,
                Severity::ActivityHi,
                EventKind::ModeChange,
                &format!("mode {prev_mode} -> {}", self.mode()),
            ));
        }
        // 10. CMT-attitude accumulators and separations
        let mut tel = self.update_cmt_attitude(&out, &check.evals, k, &mut o);
        // 11. avoidance release
        o.request = self.release(k, &out, &acm, &vectors, check.dynamic);
        // 12. the command and telemetry sent
        o.cmd = CmtCommand {
            header: Header::new(k, self.seq),
            state: out,
            mode: self.mode().code(),
            flags,
            controller: self.limits.active,
            _pad: 0,
        };
        self.fill_telemetry(&mut tel, &o.cmd, &acm, check.dynamic, ellipsoids);
        o.telemetry = tel;
        self.out = Some(out);
        self.last_epoch = Some(k);
        o
    }

    /// Phase 1: IVP's vectors for epoch `k`; a missing, invalid or implausible set
    /// ([`Detection::vectors_consistent`]) is replaced by the last good one extrapolated, and flagged.
    fn accept_vectors(
        &mut self,
        v: Option<&VectorSet>,
        k: u64,
        o: &mut DetectOutput,
    ) -> (VectorSet, u32) {
        match v.map(|v| (v, v.validate(k))) {
            Some((v, Ok(()))) if self.vectors_consistent(v, k, o) => {
                self.last_vectors = Some(*v);
                (*v, 0)
            }
            other => {
                if let Some((_, Err(e))) = other {
                    o.event(Event::new(
                        k,
                        Severity::WarningLo,
                        EventKind::MessageRejected,
                        &format!("IVP vectors rejected: {e}"),
                    ));
                }
                let v = extrapolate_vectors(self.last_vectors.as_ref(), k);
                self.last_vectors = Some(v);
                (v, cmd_flags::INPUT_SUBSTITUTED)
            }
        }
    }

    /// Phase 2: the ground commands of this epoch executed in order (checked against this cycle's
    /// vectors), each replied to and reported.
    fn execute_ground(
        &mut self,
        ground: &[GroundCommand],
        vectors: &VectorSet,
        k: u64,
        o: &mut DetectOutput,
    ) {
        for g in ground.iter().take(MAX_GROUND_PER_CYCLE) {
            let res = self.execute(g, vectors);
            let (acc, text) = match &res {
                Ok(s) => (1, s.clone()),
                Err(s) => (0, s.clone()),
            };
            let _ = o.replies.push(GroundReply {
                seq: g.seq,
                epoch: k,
                accepted: acc,
                _pad: 0,
                reason: Text::new(&text),
            });
            o.event(Event::new(
                k,
                if acc == 1 {
                    Severity::Command
                } else {
                    Severity::WarningLo
                },
                if acc == 1 {
                    EventKind::CommandAccepted
                } else {
                    EventKind::CommandRejected
                },
                &format!("ground command {}: {text}", g.seq),
            ));
        }
    }

    /// Phase 3: ACM's command for epoch `k`; a missing or invalid one is replaced by the last good one
    /// extrapolated with its own acceleration (or the initial attitude before the first), and flagged.
    fn accept_acm(
        &mut self,
        acm: Option<&AcmCommand>,
        k: u64,
        o: &mut DetectOutput,
    ) -> (AttitudeState, u32) {
        match acm.map(|a| (a, a.validate(k))) {
            Some((a, Ok(()))) => {
                self.last_acm = Some(*a);
                (a.state, 0)
            }
            other => {
                if let Some((_, Err(e))) = other {
                    o.event(Event::new(
                        k,
                        Severity::WarningLo,
                        EventKind::MessageRejected,
                        &format!("ACM command rejected: {e}"),
                    ));
                }
                let s = match &self.last_acm {
                    Some(a) => extrapolate(&a.state, (k.saturating_sub(a.header.epoch)) as f64),
                    None => self.initial,
                };
                (s, cmd_flags::INPUT_SUBSTITUTED)
            }
        }
    }

    /// Phase 4: ACM's command checked: each constraint's geometry resolved, the celestial and timed
    /// constraints 4 s ahead ([`Detection::mark_imminent`]), the dynamic limits.
    fn check_acm(
        &mut self,
        acm: &AttitudeState,
        vectors: &VectorSet,
        (rate_e, accel_e): RateAccel,
        k: u64,
        o: &mut DetectOutput,
    ) -> AcmCheck {
        let samples = acm_samples(acm, self.params.lookahead_s);
        let mut evals = [ConsEval::default(); MAX_CONSTRAINTS];
        for (i, slot) in self.table.slots().iter().enumerate() {
            let c = &slot.c;
            if let (Some(ci), Some(bv)) = (
                vectors.find_inertial(c.celestial.as_str()),
                vectors.find_body(c.body.as_str()),
            ) {
                let geo = Geo {
                    c: v3(&ci.dir),
                    nu: v3(&ci.nu),
                    b: v3(&bv.dir),
                    half_angle: c.half_angle,
                };
                evals[i].geo = Some(geo);
                if c.is_timed() {
                    evals[i].carried =
                        carried_tacc(slot.rt.tacc_cmt, &geo, &samples, self.params.lookahead_s, c);
                }
            }
        }
        let any_imminent = self.mark_imminent(&mut evals, &samples, (rate_e, accel_e), k, o);
        let next_rate = v3(&acm.w) + v3(&acm.a) * DETECT_PERIOD_S;
        let dynamic = accel_e.norm(&v3(&acm.a)) > 1.0 + DYN_TOL
            || rate_e.norm(&v3(&acm.w)) > 1.0 + DYN_TOL
            || rate_e.norm(&next_rate) > 1.0 + DYN_TOL;
        if dynamic && !self.dyn_reported {
            o.event(Event::new(
                k,
                Severity::WarningLo,
                EventKind::Imminent,
                "dynamic: ACM's rate or acceleration outside the active ellipsoids",
            ));
        }
        self.dyn_reported = dynamic;
        AcmCheck {
            evals,
            any_imminent,
            dynamic,
        }
    }

    /// Phase 4, the constraints: each one's imminence on ACM's sampled path decided (the closed forms
    /// of SPEC §4, the joint and rollout tests), recorded in the table and `evals`, and reported when
    /// it starts. Returns whether some AVOID constraint is imminent.
    fn mark_imminent(
        &mut self,
        evals: &mut [ConsEval; MAX_CONSTRAINTS],
        samples: &[(Rot, Vec3); 5],
        (rate_e, accel_e): RateAccel,
        k: u64,
        o: &mut DetectOutput,
    ) -> bool {
        let end = samples[samples.len() - 1];
        let joint = self.joint_imminent(evals, end, rate_e, accel_e);
        let roll = self.rollout_imminent(evals, end, rate_e, accel_e);
        let p = &self.params;
        let alpha_min = accel_e.min_axis();
        let mut any_imminent = false;
        for (i, slot) in self.table.slots_mut().iter_mut().enumerate() {
            let c = slot.c;
            let Some(geo) = evals[i].geo else {
                continue;
            };
            if c.ctype == ConstraintType::Off {
                slot.rt.imminent = false;
                continue;
            }
            let (r_l, w_l) = end;
            let e_l = geo.eval(&r_l, &w_l, p.lookahead_s);
            let imminent = if !c.is_timed() {
                hard_imminent(&geo, &c, samples, &e_l, p, alpha_min)
                    || joint & (1 << i) != 0
                    || roll & (1 << i) != 0
            } else {
                slot.rt.tacc_pred = accumulate(
                    slot.rt.tacc_pred,
                    e_l.theta < c.half_angle,
                    c.decay_rate,
                    DETECT_PERIOD_S,
                )
                .min(c.max_time);
                let used = slot.rt.tacc_pred.max(evals[i].carried);
                timed_imminent(&c, &e_l, used, p, alpha_min, &rate_e) || roll & (1 << i) != 0
            };
            if imminent && !slot.rt.imminent {
                let kind = if c.ctype == ConstraintType::Avoid {
                    EventKind::Imminent
                } else {
                    EventKind::DetectViolation
                };
                o.event(
                    Event::new(
                        k,
                        Severity::WarningLo,
                        kind,
                        &format!(
                            "{} {}: ACM's path within {:.4} rad of the cone in {} s",
                            c.ctype,
                            c.name,
                            e_l.theta - c.half_angle,
                            p.lookahead_s
                        ),
                    )
                    .with_names([&c.name]),
                );
            }
            slot.rt.imminent = imminent;
            evals[i].imminent = imminent;
            if imminent && c.ctype == ConstraintType::Avoid {
                any_imminent = true;
            }
        }
        any_imminent
    }

    /// Phase 5, engaged: CMT's own state at `k` (the previous command propagated by one cycle, and by
    /// the acceleration in force over cycles never stepped), then the avoidance result due at `k`
    /// applied, or the fallback taken when it is missing, invalid or was due in a skipped cycle.
    fn advance(
        &mut self,
        avoid: Option<&AvoidResult>,
        k: u64,
        (rate_e, accel_e): RateAccel,
        o: &mut DetectOutput,
    ) {
        let Engagement::Engaged(e) = &mut self.engagement else {
            return;
        };
        // cycles that were never stepped (a slip in the testbed, or a restart from a checkpoint):
        // CMT's commanded path went on with the acceleration in force; a result due in between is lost
        let missed = self
            .last_epoch
            .map_or(0, |l| k.saturating_sub(l + 1))
            .min(1 << 20);
        for _ in 0..missed {
            let (r, w) = e.next;
            let (r2, w2, _, _) = step_limited(&r, &w, &e.a_cmd, DETECT_PERIOD_S, &rate_e, &accel_e);
            e.next = (r2, w2);
        }
        if e.pending.is_some_and(|p| p < k) {
            e.pending = None;
            e.drive = e.drive.missed();
            self.fallbacks += 1;
            o.event(Event::new(
                k,
                Severity::WarningHi,
                EventKind::DeadlineMiss,
                "avoidance result due in a skipped cycle: fallback until the next result",
            ));
        }
        if e.pending == Some(k) {
            e.pending = None;
            match avoid.map(|r| (r, r.validate(k))) {
                Some((r, Ok(()))) => self.apply_result(r, k, o),
                other => {
                    let why = match other {
                        Some((_, Err(err))) => format!("avoidance result rejected: {err}"),
                        _ => "avoidance result missing at its apply epoch".to_string(),
                    };
                    o.event(Event::new(
                        k,
                        Severity::WarningHi,
                        EventKind::DeadlineMiss,
                        &why,
                    ));
                    e.drive = e.drive.missed();
                    self.fallbacks += 1;
                }
            }
        } else if let Some(r) = avoid {
            o.event(Event::new(
                k,
                Severity::WarningLo,
                EventKind::MessageRejected,
                &format!(
                    "avoidance result for epoch {} discarded (none due now)",
                    r.apply_epoch
                ),
            ));
        }
    }

    /// Phase 5, not engaged and ACM's command bad: engage. CMT continues from its last command,
    /// propagated one cycle, coasting with zero acceleration until the first avoidance result
    /// (SPEC §5.1).
    fn engage(
        &mut self,
        acm: &AttitudeState,
        check: &AcmCheck,
        (rate_e, accel_e): RateAccel,
        k: u64,
        o: &mut DetectOutput,
    ) {
        let next = match &self.out {
            Some(p) => {
                let (r, w, _, _) = step_limited(
                    &rot(&p.q),
                    &v3(&p.w),
                    &v3(&p.a),
                    DETECT_PERIOD_S,
                    &rate_e,
                    &accel_e,
                );
                (r, w)
            }
            None => (rot(&acm.q), rate_e.limit(&v3(&acm.w))),
        };
        self.engagement = Engagement::Engaged(Engaged {
            mode: if check.any_imminent {
                Mode::Escape
            } else {
                Mode::Clear
            },
            next,
            a_cmd: Vec3::zeros(),
            pending: None,
            drive: Drive::Coast,
            away_s: 0.0,
            route: Route::default(),
        });
        let names: HVec<Name, MAX_CONSTRAINTS> = self
            .table
            .slots()
            .iter()
            .filter(|s| s.rt.imminent && s.c.ctype == ConstraintType::Avoid)
            .map(|s| s.c.name)
            .collect();
        o.event(
            Event::new(
                k,
                Severity::WarningHi,
                EventKind::Engaged,
                if check.dynamic && !check.any_imminent {
                    "avoidance engaged: ACM command not realizable"
                } else {
                    "avoidance engaged: imminent violation of an AVOID constraint"
                },
            )
            .with_names(names.iter()),
        );
    }

    /// Phase 6, the coast guard ([design]): coasting on to the first result must leave CMT able to
    /// stop; where it would not ([`Detection::coast_unsafe`]), detection's fallback takes over until
    /// the result.
    fn coast_guard(
        &mut self,
        evals: &[ConsEval],
        k: u64,
        accel_e: Ellipsoid,
        o: &mut DetectOutput,
    ) {
        let Engagement::Engaged(e) = &self.engagement else {
            return;
        };
        if e.drive != Drive::Coast {
            return;
        }
        let apply = e
            .pending
            .unwrap_or(k.next_multiple_of(AVOID_PERIOD_CYCLES) + AVOID_PERIOD_CYCLES);
        let l = apply.saturating_sub(k) as f64 * DETECT_PERIOD_S;
        let Some(i) = self.coast_unsafe(evals, e.next, l, accel_e) else {
            return;
        };
        if let Engagement::Engaged(e) = &mut self.engagement {
            e.drive = Drive::Fallback {
                first_missed: false,
            };
        }
        let name = self.table.slots()[i].c.name;
        o.event(
            Event::new(
                k,
                Severity::WarningHi,
                EventKind::Imminent,
                &format!(
                    "coast guard: coasting {l} s to the first avoidance result would \
                     leave {name} unstoppable; detection's escape until the result"
                ),
            )
            .with_names([&name]),
        );
    }

    /// Phase 7: on the fallback, its acceleration for this cycle ([`Detection::fallback_accel`]).
    /// Returns the command's flag.
    fn fallback(&mut self, acm: &AttitudeState, vectors: &VectorSet, k: u64) -> u32 {
        let Engagement::Engaged(e) = &self.engagement else {
            return 0;
        };
        if !matches!(e.drive, Drive::Fallback { .. }) {
            return 0;
        }
        let a = self.fallback_accel(e, acm, vectors, k);
        if let Engagement::Engaged(e) = &mut self.engagement {
            e.a_cmd = a;
        }
        cmd_flags::AVOID_FALLBACK
    }

    /// Phase 8, the merge (SPEC §5.8): engaged with ACM's command good again, CMT rejoins it when
    /// close in attitude and rate and a re-engagement would still stop outside every hard AVOID cone
    /// ([`coast_clear`]). Returns the command's flag.
    fn merge(
        &mut self,
        acm: &AttitudeState,
        check: &AcmCheck,
        alpha_min: f64,
        k: u64,
        o: &mut DetectOutput,
    ) -> u32 {
        let Engagement::Engaged(e) = &self.engagement else {
            return 0;
        };
        if check.bad() {
            return 0;
        }
        let (r, w) = e.next;
        let close_att = attitude_angle(&r, &rot(&acm.q)) <= self.params.merge_angle;
        let close_rate = (v3(&acm.w) - w).norm() <= alpha_min * DETECT_PERIOD_S;
        if !(close_att && close_rate && self.merge_coast_clear(&check.evals, acm, alpha_min)) {
            return 0;
        }
        self.disengage();
        o.event(Event::new(
            k,
            Severity::ActivityHi,
            EventKind::Rejoined,
            "CMT rejoined ACM's command",
        ));
        cmd_flags::MERGED
    }

    /// Phase 9, the command: engaged, CMT's state stepped with the acceleration in force (limited to
    /// the ellipsoids), which gives the next cycle's state; otherwise ACM's command. Returns it and
    /// its flags.
    fn command(
        &mut self,
        acm: &AttitudeState,
        (rate_e, accel_e): RateAccel,
    ) -> (AttitudeState, u32) {
        let Engagement::Engaged(e) = &mut self.engagement else {
            return (*acm, 0);
        };
        let (r, w) = e.next;
        let (r2, w2, a_eff, clipped) =
            step_limited(&r, &w, &e.a_cmd, DETECT_PERIOD_S, &rate_e, &accel_e);
        e.next = (r2, w2);
        let mut flags = cmd_flags::ENGAGED;
        if clipped {
            flags |= cmd_flags::RATE_CLIPPED;
        }
        if rate_e.norm(&w) > 1.0 + DYN_TOL {
            // only after the ellipsoids shrank under CMT (controller switch, ground resize): the rate
            // is being brought back inside as fast as the new acceleration ellipsoid allows
            flags |= cmd_flags::LIMITS_TRANSIENT;
        }
        let out = AttitudeState {
            q: quat(&r),
            w: arr(&w),
            a: arr(&a_eff),
        };
        (out, flags)
    }

    /// Phase 10: the timed accumulators and the separations of CMT's command `out`, with the timed
    /// entries and exits reported. Returns the telemetry's per-constraint part.
    fn update_cmt_attitude(
        &mut self,
        out: &AttitudeState,
        evals: &[ConsEval],
        k: u64,
        o: &mut DetectOutput,
    ) -> DetectTelemetry {
        let r_out = rot(&out.q);
        let n = self.table.len();
        let mut tel = empty_telemetry();
        for (i, slot) in self.table.slots_mut().iter_mut().enumerate() {
            tel.names[i] = slot.c.name;
            let Some(geo) = evals[i].geo else {
                tel.sep[i] = f64::NAN;
                tel.tacc[i] = slot.rt.tacc_cmt;
                continue;
            };
            let th = geo.theta(&r_out, 0.0);
            tel.sep[i] = th;
            let inside = th < slot.c.half_angle;
            if slot.c.is_timed() {
                slot.rt.tacc_cmt =
                    accumulate(slot.rt.tacc_cmt, inside, slot.c.decay_rate, DETECT_PERIOD_S);
                if inside != slot.rt.inside && slot.c.ctype != ConstraintType::Off {
                    o.event(timed_event(k, slot, inside));
                }
            }
            slot.rt.inside = inside;
            tel.tacc[i] = slot.rt.tacc_cmt;
            if evals[i].imminent {
                tel.imminent_mask |= 1 << i;
            }
        }
        tel.n_constraints = n as u32;
        tel
    }

    /// Phase 11: every 16th cycle while engaged, the avoidance request, its result due at `k + 16`.
    fn release(
        &mut self,
        k: u64,
        out: &AttitudeState,
        acm: &AttitudeState,
        vectors: &VectorSet,
        dynamic: bool,
    ) -> Option<AvoidRequest> {
        let Engagement::Engaged(e) = &self.engagement else {
            return None;
        };
        if !k.is_multiple_of(AVOID_PERIOD_CYCLES) {
            return None;
        }
        let req = self.request(e, k, out, acm, vectors, dynamic);
        if let Engagement::Engaged(e) = &mut self.engagement {
            e.pending = Some(k + AVOID_PERIOD_CYCLES);
        }
        Some(req)
    }

    /// Phase 12: the telemetry's header, command, ACM's command, limits and route progress.
    fn fill_telemetry(
        &self,
        tel: &mut DetectTelemetry,
        cmd: &CmtCommand,
        acm: &AttitudeState,
        dynamic: bool,
        (rate_e, accel_e): RateAccel,
    ) {
        tel.header = Header::new(cmd.header.epoch, self.seq);
        tel.cmd = *cmd;
        tel.acm = *acm;
        tel.controller = self.limits.active;
        tel.dynamic_violation = dynamic as u32;
        tel.rate_ratio = rate_e.norm(&v3(&cmd.state.w));
        tel.accel_ratio = accel_e.norm(&v3(&cmd.state.a));
        if let Engagement::Engaged(e) = &self.engagement {
            route_telemetry(&e.route, &rot(&cmd.state.q), tel);
        }
    }

    fn disengage(&mut self) {
        self.engagement = Engagement::Idle;
        for s in self.table.slots_mut() {
            s.rt.orientation = 0;
        }
    }

    /// Apply a valid avoidance result due now: its acceleration, mode, latches, DROP/KEEP timer and
    /// route, with its events; a demotion when its timer ran out.
    fn apply_result(&mut self, r: &AvoidResult, k: u64, o: &mut DetectOutput) {
        let Engagement::Engaged(e) = &mut self.engagement else {
            return;
        };
        e.drive = Drive::Result;
        self.results_applied += 1;
        e.a_cmd = v3(&r.accel);
        // the result's mode is valid (checked by validate); PASS is not a mode avoidance can choose
        e.mode = match Mode::try_from(r.mode) {
            Ok(Mode::Pass) | Err(_) => Mode::Escape,
            Ok(m) => m,
        };
        for l in &r.latches[..(r.n_latches as usize).min(MAX_CONSTRAINTS)] {
            if let Some(i) = self.table.find(l.name.as_str()) {
                let s = &mut self.table.slots_mut()[i];
                if s.rt.orientation == 0 {
                    s.rt.orientation = l.orientation.signum();
                }
            }
        }
        e.away_s = r.away_s;
        e.route = r.route;
        route_event(r, k, o);
        if r.goal_compliant == 0 {
            o.event(Event::new(
                k,
                Severity::WarningLo,
                EventKind::GoalNotCompliant,
                "goal iteration ended with a non-compliant goal",
            ));
        }
        if r.demote != 0 {
            demote(&mut self.table, e, k, o);
        }
    }

    fn request(
        &self,
        e: &Engaged,
        k: u64,
        out: &AttitudeState,
        acm: &AttitudeState,
        vectors: &VectorSet,
        dynamic: bool,
    ) -> AvoidRequest {
        let mut req = AvoidRequest {
            header: Header::new(k, self.seq),
            apply_epoch: k + AVOID_PERIOD_CYCLES,
            cmt: AttitudeState {
                q: out.q,
                w: out.w,
                a: arr(&e.a_cmd),
            },
            acm: *acm,
            vectors: *vectors,
            n_constraints: self.table.len() as u32,
            _pad: 0,
            constraints: [Default::default(); MAX_CONSTRAINTS],
            runtime: [ConstraintRuntime::default(); MAX_CONSTRAINTS],
            limits: self.limits,
            params: self.params,
            away_s: e.away_s,
            dynamic_violation: dynamic as u32,
            _pad2: 0,
            route: e.route,
        };
        for (i, s) in self.table.slots().iter().enumerate() {
            req.constraints[i] = s.c.to_entry();
            req.runtime[i] = ConstraintRuntime {
                tacc_cmt: s.rt.tacc_cmt,
                tacc_pred: s.rt.tacc_pred,
                imminent: s.rt.imminent as u32,
                orientation: s.rt.orientation,
            };
        }
        req
    }

    /// The coast guard ([design], SPEC §5.1): on engagement CMT coasts at zero acceleration until the
    /// first avoidance result, `l` s from the state `(r, w)` of this cycle, while detection judged ACM's
    /// path, which may be decelerating; coasting closes faster. The first hard AVOID cone (slot) that
    /// the coast itself brings within `keep_margin` of its edge, or from whose state at the result no
    /// brake with the acceleration ellipsoid's full extent along the cone's escape axis stops
    /// `keep_margin` outside it. Detection's imminence test, with `α_min` and its margins, leaves room
    /// for the coast in all but such cases (campaign and property runs: see docs/DESIGN.md).
    fn coast_unsafe(
        &self,
        evals: &[ConsEval],
        (r, w): (Rot, Vec3),
        l: f64,
        accel: Ellipsoid,
    ) -> Option<usize> {
        let keep = self.params.keep_margin;
        let coast = AttitudeState {
            q: quat(&r),
            w: arr(&w),
            a: [0.0; 3],
        };
        let path = acm_samples(&coast, l);
        let (r_l, _) = path[4];
        self.hard_cones(evals)
            .find(|(_, g)| {
                let e = g.eval(&r_l, &w, l);
                let touched =
                    (1..5).any(|j| g.theta(&path[j].0, l * j as f64 / 4.0) < g.half_angle + keep);
                touched || e.theta < g.half_angle + e.stopping(accel.max_along(&e.lambda)) + keep
            })
            .map(|(i, _)| i)
    }

    /// The safe response when avoidance's result is late or invalid while engaged (issue: deadline
    /// policy): escape if a cone is imminent for CMT's own state, otherwise null the rate and hold.
    /// Re-evaluated every cycle until a valid result arrives.
    fn fallback_accel(
        &self,
        e: &Engaged,
        acm: &AttitudeState,
        vectors: &VectorSet,
        k: u64,
    ) -> Vec3 {
        let (r, w) = e.next;
        let out = AttitudeState {
            q: quat(&r),
            w: arr(&w),
            a: arr(&e.a_cmd),
        };
        let req = self.request(e, k, &out, acm, vectors, false);
        let Some(ctx) = Scene::from_request(&req) else {
            return Vec3::zeros();
        };
        let s = PathState {
            r,
            w,
            tau: 0.0,
            tacc: req.runtime.map(|x| x.tacc_cmt),
        };
        crate::escape::fallback_accel(&ctx, &s)
    }
}

impl Detection {
    /// This cycle's hard AVOID constraints whose vectors IVP knows: (slot, geometry).
    fn hard_cones<'a>(&'a self, evals: &'a [ConsEval]) -> impl Iterator<Item = (usize, Geo)> + 'a {
        self.table
            .slots()
            .iter()
            .zip(evals)
            .enumerate()
            .filter(|(_, (slot, _))| slot.c.ctype == ConstraintType::Avoid && !slot.c.is_timed())
            .filter_map(|(i, (_, ev))| ev.geo.map(|g| (i, g)))
    }

    /// The hard AVOID cones (bit i: slot i) whose imminence only shows jointly ([design]): at the end of
    /// ACM's 4 s path, the joint escape of [`Scene::escape_plan`] over the near hard cones would not stop
    /// outside all of them with the keep and follow margins to spare ([`Scene::jointly_unsaved`]).
    /// The per-cone test (stopping distance along each cone's own escape axis) misses a body vector
    /// heading for the narrow gap between two cones, where stopping short of one pushes it into the
    /// other; a gap of a few mrad is enough for that (`fixed_campaign_findings_hold` keeps such a
    /// geometry).
    fn joint_imminent(
        &self,
        evals: &[ConsEval],
        (r, w): (Rot, Vec3),
        rate: Ellipsoid,
        accel: Ellipsoid,
    ) -> u32 {
        let active: HVec<Active, MAX_CONSTRAINTS> = self
            .hard_cones(evals)
            .map(|(i, g)| Active::hard(i, g))
            .collect();
        if active.len() < 2 {
            return 0;
        }
        let ctx = Scene::new(active, rate, accel, self.params);
        let s = PathState {
            r,
            w,
            tau: self.params.lookahead_s,
            tacc: [0.0; MAX_CONSTRAINTS],
        };
        let margin = self.params.keep_margin + self.params.follow_margin;
        ctx.jointly_unsaved(&s, margin)
            .iter()
            .fold(0, |m, &j| m | 1 << ctx.active[j].idx)
    }

    /// The AVOID cones (bit i: slot i) an escape started at the end of ACM's 4 s path would not keep
    /// ([design]): avoidance's escape of [`Scene::escape_rollout`] is followed from ACM's state there (over
    /// every AVOID cone, with the accumulators predicted on ACM's path as of the previous cycle) and
    /// the cone it fails — a hard cone entered, a timed cone overrun — is imminent. It runs when that
    /// state is inside a timed cone or closing on one within its near distance, or closing on a hard
    /// cone within its near distance with another cone within reach (its near distance plus the
    /// distance the rate takes to stop at the smallest acceleration); one cone alone is the closed-form
    /// tests' case. The closed forms of SPEC §4 see one cone and a straight exit; they know neither the
    /// cones that slow an exit or take a share of the escape nor the time it takes to turn the rate
    /// round: a timed cone whose exit a hard cone blocks
    /// (`a_timed_cone_whose_exit_a_hard_cone_blocks_is_imminent_sooner`), or two hard cones on two
    /// body vectors whose escapes conflict.
    fn rollout_imminent(
        &self,
        evals: &[ConsEval],
        (r, w): (Rot, Vec3),
        rate: Ellipsoid,
        accel: Ellipsoid,
    ) -> u32 {
        let tau = self.params.lookahead_s;
        let avoid = |slot: &&Slot| slot.c.ctype == ConstraintType::Avoid;
        // the cheap test first: is any timed cone occupied or closed on within its near distance?
        let alpha_min = accel.min_axis();
        // how far any body vector can still travel while the rate is stopped
        let reach = 0.5 * w.norm_squared() / alpha_min;
        let (mut timed, mut closing, mut near) = (false, false, 0);
        for (slot, ev) in self.table.slots().iter().zip(evals) {
            let (true, Some(geo)) = (avoid(&slot), ev.geo) else {
                continue;
            };
            let e = geo.eval(&r, &w, tau);
            let d = e.theta - geo.half_angle;
            let dn = near_distance_at(alpha_min, self.params.follow_margin, &e, &w);
            let closes = e.closing > 0.0 && d < dn;
            if slot.c.is_timed() {
                timed |= d < 0.0 || closes;
            } else {
                closing |= closes;
            }
            near += (d < dn + reach) as usize;
        }
        if !(timed || (closing && near >= 2)) {
            return 0;
        }
        let mut active: HVec<Active, MAX_CONSTRAINTS> = HVec::new();
        let mut tacc = [0.0; MAX_CONSTRAINTS];
        for (i, (slot, ev)) in self.table.slots().iter().zip(evals).enumerate() {
            let (true, Some(geo)) = (avoid(&slot), ev.geo) else {
                continue;
            };
            tacc[i] = slot.rt.tacc_pred.max(ev.carried);
            let _ = active.push(Active {
                timed: slot.c.is_timed(),
                max_time: slot.c.max_time,
                decay: slot.c.decay_rate,
                ..Active::hard(i, geo)
            });
        }
        let ctx = Scene::new(active, rate, accel, self.params);
        let s = PathState { r, w, tau, tacc };
        match ctx.escape_rollout(&s, 0.0) {
            Some(j) => 1 << ctx.active[j].idx,
            _ => 0,
        }
    }

    /// Would a re-engagement right after a merge still stop outside every hard AVOID cone? See
    /// [`coast_clear`].
    fn merge_coast_clear(&self, evals: &[ConsEval], acm: &AttitudeState, alpha_min: f64) -> bool {
        let hard: HVec<Geo, MAX_CONSTRAINTS> = self.hard_cones(evals).map(|(_, g)| g).collect();
        let margin = self.params.keep_margin + self.params.follow_margin;
        coast_clear(&hard, acm, alpha_min, margin)
    }
}

/// Is a hard constraint imminent on ACM's sampled path by the closed forms of SPEC §4.1: a sample
/// inside the cone, or at the end of the look-ahead (`e_l`) closer than the stopping distance at
/// `alpha_min` plus the margins?
fn hard_imminent(
    geo: &Geo,
    c: &Constraint,
    samples: &[(Rot, Vec3); 5],
    e_l: &Eval,
    p: &CmtParams,
    alpha_min: f64,
) -> bool {
    let lookahead = p.lookahead_s;
    let crossed = samples
        .iter()
        .enumerate()
        .any(|(j, (r, _))| geo.theta(r, lookahead * j as f64 / 4.0) < c.half_angle);
    // [design] margin: the cone edge kept by avoidance, the follow distance, and one cycle of closing
    // (imminence is only seen at 125 ms granularity)
    let margin = p.keep_margin + p.follow_margin + e_l.closing.max(0.0) * DETECT_PERIOD_S;
    crossed || e_l.theta < c.half_angle + e_l.stopping(alpha_min) + margin
}

/// Is a timed constraint imminent by SPEC §4.2: at the end of the look-ahead (`e_l`), the time its
/// body vector would still spend inside exceeds the budget left after `used` s and the timed margin?
fn timed_imminent(
    c: &Constraint,
    e_l: &Eval,
    used: f64,
    p: &CmtParams,
    alpha_min: f64,
    rate_e: &Ellipsoid,
) -> bool {
    let t_out = if !e_l.reaches(c.half_angle, alpha_min) {
        0.0
    } else {
        exit_time(
            e_l.theta,
            e_l.closing,
            c.half_angle,
            e_l.effective_decel(alpha_min),
            e_l.exit_rate(rate_e),
        )
    };
    t_out > 0.0 && t_out > c.max_time - used - p.timed_margin_s
}

/// The event of CMT's attitude entering or leaving a timed cone.
fn timed_event(k: u64, slot: &Slot, inside: bool) -> Event {
    Event::new(
        k,
        Severity::ActivityLo,
        if inside {
            EventKind::TimedEntry
        } else {
            EventKind::TimedExit
        },
        &format!(
            "{} timed cone {}: accumulator {:.3} s of {} s",
            if inside { "entered" } else { "left" },
            slot.c.name,
            slot.rt.tacc_cmt,
            slot.c.max_time
        ),
    )
    .with_names([&slot.c.name])
}

/// The event of a result's route (planned, stall, no route, unknown), with avoidance's note.
fn route_event(r: &AvoidResult, k: u64, o: &mut DetectOutput) {
    let (sev, kind) = match RouteEvent::try_from(r.route.event) {
        Ok(RouteEvent::Planned) => (Severity::ActivityHi, EventKind::RoutePlanned),
        Ok(RouteEvent::Stall) => (Severity::WarningLo, EventKind::Stall),
        Ok(RouteEvent::NoRoute) => (Severity::WarningHi, EventKind::NoRoute),
        Ok(RouteEvent::Unknown) => (Severity::WarningLo, EventKind::RouteUnknown),
        _ => return,
    };
    o.event(Event::new(k, sev, kind, r.note.as_str()));
}

/// SPEC §5.9: demote to DETECT every AVOID constraint whose celestial vector is not the Sun, and every
/// Sun constraint marked DROP; the DROP/KEEP timer restarts.
fn demote(table: &mut Table, e: &mut Engaged, k: u64, o: &mut DetectOutput) {
    let mut names: HVec<Name, MAX_CONSTRAINTS> = HVec::new();
    for i in 0..table.len() {
        let c = table.slots()[i].c;
        if c.ctype == ConstraintType::Avoid && (!c.sun || c.drop_keep == DropKeep::Drop) {
            table.set_type(i, ConstraintType::Detect);
            let _ = names.push(c.name);
        }
    }
    e.away_s = 0.0;
    if !names.is_empty() {
        o.event(
            Event::new(
                k,
                Severity::WarningHi,
                EventKind::Demotion,
                if e.route.status == RouteStatus::NoRoute.code() {
                    "goal not reached within the DROP/KEEP timeout and no route to it exists \
                     with these constraints: demoted to DETECT"
                } else {
                    "goal not reached within the DROP/KEEP timeout and no route to it is \
                     known: constraints demoted to DETECT"
                },
            )
            .with_names(names.iter()),
        );
    }
}

/// Goal error and route progress of CMT's command `r` this cycle, from the route of the last result:
/// the angle to its goal, and the angle to the waypoint followed plus the route beyond it.
fn route_telemetry(rt: &Route, r: &Rot, tel: &mut DetectTelemetry) {
    tel.route_status = rt.status;
    if rt.status == RouteStatus::None.code() {
        return;
    }
    tel.goal_err = attitude_angle(r, &rot(&rt.goal_q));
    if rt.status == RouteStatus::Planned.code() {
        let target = match rt.waypoints.get(rt.next as usize) {
            Some(w) if rt.next < rt.n_waypoints => rot(w),
            _ => rot(&rt.goal_q),
        };
        tel.route_left = attitude_angle(r, &target) + rt.tail;
        tel.route_wp = (rt.n_waypoints - rt.next) as i32;
    }
}

/// The merge's coast test ([design], SPEC §5.8): on engagement CMT coasts with zero acceleration until
/// the first avoidance result (SPEC §5.1), which takes up to [`MERGE_COAST_S`]; ACM's path may be legal
/// only with ACM's own acceleration (a slew braking beside a cone). So a merge also waits until ACM's
/// state, coasted that long at its rate (sampled every 0.5 s from now), keeps `margin` from every cone in `hard`,
/// with the stopping distance at `alpha_min` to spare at its end. A merge without it can be followed a
/// few cycles later by the next imminence (ACM's 4 s path grazing the edge), and the coast to the
/// first result would then carry CMT into the cone.
pub fn coast_clear(hard: &[Geo], acm: &AttitudeState, alpha_min: f64, margin: f64) -> bool {
    let n = (MERGE_COAST_S / COAST_SAMPLE_S) as usize;
    let w = v3(&acm.w);
    let mut r = rot(&acm.q);
    let mut path: HVec<Rot, 17> = [r].into_iter().collect();
    for _ in 0..n {
        r = propagate_n(&r, &w, &Vec3::zeros(), COAST_SAMPLE_S, 1).0;
        let _ = path.push(r);
    }
    hard.iter().all(|geo| {
        let clear = path
            .iter()
            .enumerate()
            .all(|(j, r)| geo.theta(r, COAST_SAMPLE_S * j as f64) >= geo.half_angle + margin);
        let end = geo.eval(&r, &w, MERGE_COAST_S);
        clear && end.theta >= geo.half_angle + end.stopping(alpha_min) + margin
    })
}

/// Sample step of [`coast_clear`], s.
const COAST_SAMPLE_S: f64 = 0.5;

/// How long a re-engagement coasts at most before the first avoidance result, s (see
/// [`coast_clear`]): up to one avoidance period waiting for the next request, one for the result.
pub const MERGE_COAST_S: f64 = 2.0 * ipc_types::AVOID_PERIOD_S;

/// ACM's path sampled at 0, L/4, …, L with its constant acceleration (SPEC §4.1); with zero
/// acceleration, the coast guard's path ([`Detection::coast_unsafe`]).
fn acm_samples(acm: &AttitudeState, lookahead: f64) -> [(Rot, Vec3); 5] {
    let mut r = rot(&acm.q);
    let mut w = v3(&acm.w);
    let a = v3(&acm.a);
    let mut out = [(r, w); 5];
    for s in out.iter_mut().skip(1) {
        let (r2, w2) = propagate_n(&r, &w, &a, lookahead / 4.0, 2);
        r = r2;
        w = w2;
        *s = (r, w);
    }
    out
}

/// CMT's accumulator of a timed cone carried along ACM's sampled path to the end of the look-ahead
/// ([design]), each sample interval counted inside when either end is: the budget a rejoin or a
/// pass-through would have spent by then. SPEC §4.2's predicted accumulator runs along ACM's path
/// alone; while avoidance is engaged the two attitudes part and it can fall far below what CMT's body
/// vector has really spent, so the timed check counts the larger of the two.
fn carried_tacc(
    tacc_cmt: f64,
    geo: &Geo,
    samples: &[(Rot, Vec3)],
    lookahead: f64,
    c: &Constraint,
) -> f64 {
    let dt = lookahead / (samples.len() - 1) as f64;
    let inside = |j: usize| geo.theta(&samples[j].0, dt * j as f64) < c.half_angle;
    (1..samples.len())
        .fold(tacc_cmt, |t, j| {
            accumulate(t, inside(j - 1) || inside(j), c.decay_rate, dt)
        })
        .min(c.max_time)
}

/// A state extrapolated by `cycles` detection cycles with its own acceleration.
fn extrapolate(s: &AttitudeState, cycles: f64) -> AttitudeState {
    let dt = cycles * DETECT_PERIOD_S;
    let (r, w) = propagate_n(&rot(&s.q), &v3(&s.w), &v3(&s.a), dt, 2);
    AttitudeState {
        q: quat(&r),
        w: arr(&w),
        a: s.a,
    }
}

/// The last good vector set, each inertial vector rotated by its rate to epoch `k`.
fn extrapolate_vectors(last: Option<&VectorSet>, k: u64) -> VectorSet {
    let Some(v) = last else {
        return VectorSet {
            header: Header::new(k, 0),
            ..VectorSet::default()
        };
    };
    let mut out = *v;
    let dt = (k as f64 - v.header.epoch as f64) * DETECT_PERIOD_S;
    let n = out.n_inertial as usize;
    for iv in out.inertial.iter_mut().take(n) {
        let d = cmt_math::rotate_by_rate(&v3(&iv.dir), &v3(&iv.nu), dt).normalize();
        iv.dir = arr(&d);
    }
    out.header = Header::new(k, v.header.seq);
    out
}

/// A telemetry record with nothing in it (no constraints, zero state).
pub fn empty_telemetry() -> DetectTelemetry {
    DetectTelemetry {
        header: Header::default(),
        cmd: CmtCommand::default(),
        acm: AttitudeState::default(),
        n_constraints: 0,
        imminent_mask: 0,
        names: [Name::EMPTY; MAX_CONSTRAINTS],
        sep: [0.0; MAX_CONSTRAINTS],
        tacc: [0.0; MAX_CONSTRAINTS],
        controller: 0,
        dynamic_violation: 0,
        rate_ratio: 0.0,
        accel_ratio: 0.0,
        goal_err: f64::NAN,
        route_left: f64::NAN,
        route_wp: -1,
        route_status: 0,
    }
}

impl Detection {
    /// The epoch at which the outstanding avoidance result is due, if one is.
    pub fn pending_result(&self) -> Option<u64> {
        match &self.engagement {
            Engagement::Engaged(e) => e.pending,
            Engagement::Idle => None,
        }
    }

    /// The state to resume from after a restart ([`Detection::restore`]). While not engaged, the
    /// engagement's fields are zero (PASS, no predicted state, no result pending, no route).
    pub fn checkpoint(&self) -> ipc_types::DetectCheckpoint {
        use ipc_types::DetectCheckpoint;
        let e = match &self.engagement {
            Engagement::Engaged(e) => Some(e),
            Engagement::Idle => None,
        };
        let next = e.map(|e| e.next);
        let pending = e.and_then(|e| e.pending);
        let (fallback, coasting) = e.map_or((false, false), |e| e.drive.bits());
        let mut cp = DetectCheckpoint {
            header: Header::new(self.last_epoch.unwrap_or(0), self.seq),
            n_constraints: self.table.len() as u32,
            mode: self.mode().code(),
            constraints: [Default::default(); MAX_CONSTRAINTS],
            runtime: [ConstraintRuntime::default(); MAX_CONSTRAINTS],
            runtime_flags: [0; MAX_CONSTRAINTS],
            limits: self.limits,
            params: self.params,
            flags: 0,
            _pad: 0,
            out: self.out.unwrap_or_default(),
            next_q: next.map_or([0.0, 0.0, 0.0, 1.0], |(r, _)| quat(&r)),
            next_w: next.map_or([0.0; 3], |(_, w)| arr(&w)),
            a_cmd: e.map_or([0.0; 3], |e| arr(&e.a_cmd)),
            pending: pending.unwrap_or(0),
            away_s: e.map_or(0.0, |e| e.away_s),
            seq: self.seq,
            results_applied: self.results_applied,
            fallbacks: self.fallbacks,
            last_acm: self.last_acm.unwrap_or_default(),
            last_vectors: self.last_vectors.unwrap_or_default(),
            ivp_mismatch: self.ivp_mismatch,
            _pad2: 0,
            ivp_anchor: self.ivp_anchor,
            ivp_track: self.ivp_track.unwrap_or_default(),
            route: e.map_or(Route::default(), |e| e.route),
        };
        for (i, s) in self.table.slots().iter().enumerate() {
            cp.constraints[i] = s.c.to_entry();
            cp.runtime[i] = ConstraintRuntime {
                tacc_cmt: s.rt.tacc_cmt,
                tacc_pred: s.rt.tacc_pred,
                imminent: s.rt.imminent as u32,
                orientation: s.rt.orientation,
            };
            cp.runtime_flags[i] = s.rt.detect_reported as u32 | (s.rt.inside as u32) << 1;
        }
        let bits = [
            e.is_some(),
            fallback,
            self.out.is_some(),
            next.is_some(),
            pending.is_some(),
            self.dyn_reported,
            self.last_acm.is_some(),
            self.last_vectors.is_some(),
            self.ivp_track.is_some(),
            coasting,
        ];
        for (b, on) in bits.iter().enumerate() {
            cp.flags |= (*on as u32) << b;
        }
        cp
    }

    /// Resume from a checkpoint. The checkpoint is validated like any message: a corrupt one is an error
    /// and the caller starts fresh instead. Corrupt includes an engagement state no detection can be
    /// in: engaged in PASS or without a predicted state; not engaged with any of the engagement's
    /// fields set.
    pub fn restore(
        cp: &ipc_types::DetectCheckpoint,
        initial: AttitudeState,
    ) -> Result<Detection, String> {
        crate::table::validate_limits(&cp.limits).map_err(|e| e.to_string())?;
        let mut d = Detection::new(
            DetectConfig {
                table: Table::new(),
                limits: cp.limits,
                params: cp.params,
            },
            initial,
        )
        .map_err(|e| e.to_string())?;
        let n = cp.n_constraints as usize;
        if n > MAX_CONSTRAINTS {
            return Err(format!("checkpoint has {n} constraints"));
        }
        // vector names are not re-checked here: the entries were validated when they were added
        struct Any;
        impl crate::table::VectorNames for Any {
            fn has_inertial(&self, _: &str) -> bool {
                true
            }
            fn has_body(&self, _: &str) -> bool {
                true
            }
        }
        for i in 0..n {
            d.table
                .add(&cp.constraints[i], &Any)
                .map_err(|e| e.to_string())?;
            let rt = &mut d.table.slots_mut()[i].rt;
            rt.tacc_cmt = cp.runtime[i].tacc_cmt;
            rt.tacc_pred = cp.runtime[i].tacc_pred;
            rt.imminent = cp.runtime[i].imminent != 0;
            rt.orientation = cp.runtime[i].orientation.signum();
            rt.detect_reported = cp.runtime_flags[i] & 1 != 0;
            rt.inside = cp.runtime_flags[i] & 2 != 0;
        }
        let bit = |b: u32| cp.flags & (1 << b) != 0;
        cp.out
            .validate("checkpoint command")
            .map_err(|e| e.to_string())?;
        let mode = Mode::try_from(cp.mode).map_err(|e| e.to_string())?;
        cp.route
            .validate()
            .map_err(|e| format!("checkpoint route: {e}"))?;
        d.engagement = restore_engagement(cp, mode)?;
        d.out = bit(2).then_some(cp.out);
        d.dyn_reported = bit(5);
        d.last_acm = bit(6).then_some(cp.last_acm);
        d.last_vectors = bit(7).then_some(cp.last_vectors);
        if cp.ivp_mismatch >= IVP_RESYNC_CYCLES {
            return Err(format!(
                "checkpoint has {} disagreeing IVP cycles",
                cp.ivp_mismatch
            ));
        }
        d.ivp_mismatch = cp.ivp_mismatch;
        if bit(8) {
            let t = &cp.ivp_track;
            t.validate(t.header.epoch)
                .map_err(|e| format!("checkpoint IVP track: {e}"))?;
            if t.header.epoch > cp.header.epoch || cp.ivp_anchor > t.header.epoch {
                return Err(format!(
                    "checkpoint IVP track at epoch {} anchored at {} (checkpoint epoch {})",
                    t.header.epoch, cp.ivp_anchor, cp.header.epoch
                ));
            }
            d.ivp_track = Some(*t);
        }
        d.ivp_anchor = cp.ivp_anchor;
        d.seq = cp.seq;
        d.results_applied = cp.results_applied;
        d.fallbacks = cp.fallbacks;
        d.last_epoch = Some(cp.header.epoch);
        Ok(d)
    }
}

/// The engagement state of a checkpoint ([`Detection::restore`]), its route already validated.
fn restore_engagement(cp: &ipc_types::DetectCheckpoint, mode: Mode) -> Result<Engagement, String> {
    let bit = |b: u32| cp.flags & (1 << b) != 0;
    let (engaged, fallback, has_next, pending, coasting) = (bit(0), bit(1), bit(3), bit(4), bit(9));
    if !engaged {
        let idle = mode == Mode::Pass
            && !(fallback || has_next || pending || coasting)
            && cp.a_cmd == [0.0; 3]
            && cp.away_s == 0.0
            && cp.route == Route::default();
        return if idle {
            Ok(Engagement::Idle)
        } else {
            Err("checkpoint not engaged, with an engagement's state".to_string())
        };
    }
    if mode == Mode::Pass || !has_next {
        return Err("checkpoint engaged in PASS or without a predicted state".to_string());
    }
    // exactly as checkpointed: renormalising moves the last bit of some quaternions
    let r = cmt_math::rot_exact(&cp.next_q)
        .ok_or_else(|| format!("checkpoint next_q {:?} is not a unit quaternion", cp.next_q))?;
    let w = v3(&cp.next_w);
    if !w.iter().all(|x| x.is_finite()) {
        return Err(format!("checkpoint next_w {:?} is not finite", cp.next_w));
    }
    Ok(Engagement::Engaged(Engaged {
        mode,
        next: (r, w),
        a_cmd: v3(&cp.a_cmd),
        pending: pending.then_some(cp.pending),
        drive: Drive::from_bits(fallback, coasting),
        away_s: cp.away_s,
        route: cp.route,
    }))
}
