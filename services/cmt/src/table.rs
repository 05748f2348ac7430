//! The celestial constraint table (SPEC §3.2) and the commandable configuration around it: ellipsoid
//! sets (SPEC §3.3) and tuning parameters. Every change goes through a validating function that either
//! applies the change whole or returns a [`TableError`] and changes nothing.

use heapless::Vec as HVec;
use ipc_types::{
    compact, modify, CmtParams, ConstraintEntry, ConstraintType, Controller, DropKeep, Ellipsoids,
    Limits, Name, ParamId, MAX_CONSTRAINTS,
};

/// One constraint, typed and validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraint {
    pub name: Name,
    pub celestial: Name,
    pub body: Name,
    /// Θ, rad, in (0, π).
    pub half_angle: f64,
    /// T, s; 0 = hard cone.
    pub max_time: f64,
    /// R, s/s.
    pub decay_rate: f64,
    pub ctype: ConstraintType,
    pub drop_keep: DropKeep,
    /// `celestial` is the S/C-to-Sun direction.
    pub sun: bool,
}

impl Constraint {
    pub fn is_timed(&self) -> bool {
        self.max_time > 0.0
    }

    pub fn to_entry(&self) -> ConstraintEntry {
        ConstraintEntry {
            name: self.name,
            celestial: self.celestial,
            body: self.body,
            half_angle: self.half_angle,
            max_time: self.max_time,
            decay_rate: self.decay_rate,
            ctype: self.ctype.code(),
            drop_keep: self.drop_keep.code(),
            sun: self.sun as u32,
            _pad: 0,
        }
    }
}

/// Why a table, limits or parameter change was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum TableError {
    Full,
    Duplicate(String),
    NotFound(String),
    BadName(&'static str),
    UnknownVector {
        which: &'static str,
        name: String,
    },
    HalfAngle(f64),
    Negative {
        field: &'static str,
        value: f64,
    },
    NonFinite(&'static str),
    Code(&'static str, u32),
    Ellipsoid {
        set: Controller,
        what: &'static str,
        axis: usize,
        value: f64,
    },
    Param {
        param: &'static str,
        value: f64,
        why: &'static str,
    },
    EmptyMask,
    InUse(String),
}

impl core::fmt::Display for TableError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TableError::Full => write!(f, "table full: {MAX_CONSTRAINTS} constraints already"),
            TableError::Duplicate(n) => write!(f, "a constraint named {n:?} already exists"),
            TableError::NotFound(n) => write!(f, "no constraint named {n:?}"),
            TableError::BadName(w) => write!(f, "{w} name is empty or invalid"),
            TableError::UnknownVector { which, name } => {
                write!(f, "unknown {which} vector {name:?}")
            }
            TableError::HalfAngle(v) => write!(
                f,
                "half angle {} rad ({:.6} deg) is not in (0, 180) deg",
                compact(*v),
                v.to_degrees()
            ),
            TableError::Negative { field, value } => {
                write!(f, "{field} must not be negative (got {})", compact(*value))
            }
            TableError::NonFinite(w) => write!(f, "{w} is not a finite number"),
            TableError::Code(w, c) => write!(f, "invalid {w} code {c}"),
            TableError::Ellipsoid {
                set,
                what,
                axis,
                value,
            } => {
                let unit = if *what == "rate" { "deg/s" } else { "deg/s²" };
                let (lo, hi) = semi_axis_range(what);
                write!(
                    f,
                    "{set} {what} semi-axis {axis}: {} {unit} is outside [{}, {}] {unit}",
                    compact(value.to_degrees()),
                    compact(lo.to_degrees()),
                    compact(hi.to_degrees())
                )
            }
            TableError::Param { param, value, why } => {
                write!(f, "parameter {param} = {}: {why}", compact(*value))
            }
            TableError::EmptyMask => write!(f, "MODIFY names no attribute to change"),
            TableError::InUse(n) => write!(
                f,
                "constraint {n:?} is shaping the avoidance in progress; change it after CMT rejoins ACM"
            ),
        }
    }
}

impl std::error::Error for TableError {}

/// Which vector names exist (IVP's tables).
pub trait VectorNames {
    fn has_inertial(&self, name: &str) -> bool;
    fn has_body(&self, name: &str) -> bool;
}

impl VectorNames for ipc_types::VectorSet {
    fn has_inertial(&self, name: &str) -> bool {
        self.find_inertial(name).is_some()
    }
    fn has_body(&self, name: &str) -> bool {
        self.find_body(name).is_some()
    }
}

/// Name lists, for loaders that validate before IVP exists.
pub struct NameLists<'a> {
    pub inertial: &'a [String],
    pub body: &'a [String],
}

impl VectorNames for NameLists<'_> {
    fn has_inertial(&self, name: &str) -> bool {
        self.inertial.iter().any(|n| n == name)
    }
    fn has_body(&self, name: &str) -> bool {
        self.body.iter().any(|n| n == name)
    }
}

/// Check one entry against SPEC §3.2's rules (all but uniqueness and capacity).
pub fn validate_entry(
    e: &ConstraintEntry,
    names: &dyn VectorNames,
) -> Result<Constraint, TableError> {
    if e.name.is_empty() || Name::new(e.name.as_str()).is_err() {
        return Err(TableError::BadName("constraint"));
    }
    if e.celestial.is_empty() {
        return Err(TableError::BadName("celestial vector"));
    }
    if e.body.is_empty() {
        return Err(TableError::BadName("body vector"));
    }
    if !names.has_inertial(e.celestial.as_str()) {
        return Err(TableError::UnknownVector {
            which: "inertial",
            name: e.celestial.as_str().into(),
        });
    }
    if !names.has_body(e.body.as_str()) {
        return Err(TableError::UnknownVector {
            which: "body",
            name: e.body.as_str().into(),
        });
    }
    for (v, w) in [
        (e.half_angle, "half angle"),
        (e.max_time, "max time"),
        (e.decay_rate, "decay rate"),
    ] {
        if !v.is_finite() {
            return Err(TableError::NonFinite(w));
        }
    }
    if !(e.half_angle > 0.0 && e.half_angle < core::f64::consts::PI) {
        return Err(TableError::HalfAngle(e.half_angle));
    }
    if e.max_time < 0.0 {
        return Err(TableError::Negative {
            field: "max time",
            value: e.max_time,
        });
    }
    if e.decay_rate < 0.0 {
        return Err(TableError::Negative {
            field: "decay rate",
            value: e.decay_rate,
        });
    }
    let ctype = ConstraintType::try_from(e.ctype)
        .map_err(|_| TableError::Code("constraint type", e.ctype))?;
    let drop_keep =
        DropKeep::try_from(e.drop_keep).map_err(|_| TableError::Code("drop/keep", e.drop_keep))?;
    if e.sun > 1 {
        return Err(TableError::Code("sun flag", e.sun));
    }
    Ok(Constraint {
        name: e.name,
        celestial: e.celestial,
        body: e.body,
        half_angle: e.half_angle,
        max_time: e.max_time,
        decay_rate: e.decay_rate,
        ctype,
        drop_keep,
        sun: e.sun == 1,
    })
}

/// Semi-axes an ellipsoid may have, rad/s: from far below any attitude controller's rate limit to far
/// above (1e-4 to 90 deg/s); a semi-axis of 1e-300 made every rate ratio infinite.
pub const RATE_SEMI_AXIS_RAD_S: (f64, f64) = (1e-4 * DEG, 90.0 * DEG);
/// The same for acceleration semi-axes, rad/s² (1e-6 to 90 deg/s²).
pub const ACCEL_SEMI_AXIS_RAD_S2: (f64, f64) = (1e-6 * DEG, 90.0 * DEG);
const DEG: f64 = core::f64::consts::PI / 180.0;

fn semi_axis_range(what: &str) -> (f64, f64) {
    if what == "rate" {
        RATE_SEMI_AXIS_RAD_S
    } else {
        ACCEL_SEMI_AXIS_RAD_S2
    }
}

/// Check an ellipsoid set: every semi-axis finite and in its range.
pub fn validate_ellipsoids(set: Controller, e: &Ellipsoids) -> Result<(), TableError> {
    for (xs, what) in [(&e.rate, "rate"), (&e.accel, "acceleration")] {
        let (lo, hi) = semi_axis_range(what);
        for (axis, &v) in xs.iter().enumerate() {
            if !(lo..=hi).contains(&v) {
                return Err(TableError::Ellipsoid {
                    set,
                    what,
                    axis,
                    value: v,
                });
            }
        }
    }
    Ok(())
}

/// Check both sets and the active code.
pub fn validate_limits(l: &Limits) -> Result<(), TableError> {
    Controller::try_from(l.active).map_err(|_| TableError::Code("controller", l.active))?;
    validate_ellipsoids(Controller::Rwa, &l.rwa)?;
    validate_ellipsoids(Controller::Rcs, &l.rcs)
}

/// Set one parameter after checking its range; `p` is unchanged on error.
pub fn set_param(p: &mut CmtParams, id: ParamId, v: f64) -> Result<(), TableError> {
    let bad = |why| {
        Err(TableError::Param {
            param: id.as_str(),
            value: v,
            why,
        })
    };
    if !v.is_finite() {
        return bad("not a finite number");
    }
    let mut q = *p;
    match id {
        ParamId::KGain => {
            // the closed loop is stable only for 0 < KΔ < 4 (SPEC §5.5)
            if !(v > 0.0 && v * ipc_types::AVOID_PERIOD_S < 4.0) {
                return bad("must satisfy 0 < K·2 s < 4");
            }
            q.k_gain = v
        }
        ParamId::LookaheadS => {
            if !(2.0 * ipc_types::AVOID_PERIOD_S..=60.0).contains(&v) {
                return bad("must be between two avoidance cycles (4 s) and 60 s");
            }
            q.lookahead_s = v
        }
        ParamId::GoalMargin => {
            if !(v > 0.0 && v < 0.2) {
                return bad("must be in (0, 0.2) rad");
            }
            q.goal_margin = v
        }
        ParamId::KeepMargin => {
            if !(0.0..0.1).contains(&v) {
                return bad("must be in [0, 0.1) rad");
            }
            q.keep_margin = v
        }
        ParamId::FollowMargin => {
            if !(v > 0.0 && v < 0.2) {
                return bad("must be in (0, 0.2) rad");
            }
            q.follow_margin = v
        }
        ParamId::TimedMarginS => {
            if !(0.0..3600.0).contains(&v) {
                return bad("must be in [0, 3600) s");
            }
            q.timed_margin_s = v
        }
        ParamId::MergeAngle => {
            if !(v > 0.0 && v < 0.1) {
                return bad("must be in (0, 0.1) rad");
            }
            q.merge_angle = v
        }
        ParamId::GoalTolerance => {
            if !(v > 0.0 && v < 0.5) {
                return bad("must be in (0, 0.5) rad");
            }
            q.goal_tolerance = v
        }
        ParamId::DropTimeoutS => {
            // at least one cycle, at most a day (a subnormal timeout had been accepted)
            if !(ipc_types::DETECT_PERIOD_S..=86_400.0).contains(&v) {
                return bad("must be in [0.125, 86400] s");
            }
            q.drop_timeout_s = v
        }
        ParamId::RadialGain => {
            if !(v > 0.0 && v * ipc_types::AVOID_PERIOD_S < 2.0) {
                return bad("must satisfy 0 < gain·2 s < 2");
            }
            q.radial_gain = v
        }
        ParamId::ApproachGain => {
            // the discrete loop near the goal is stable only for gain·Δ/2 < 1
            if !(0.0..1.0).contains(&(v * ipc_types::AVOID_PERIOD_S / 2.0)) {
                return bad("must satisfy 0 <= gain·2 s < 2 (0: the paper's law alone)");
            }
            q.approach_gain = v
        }
        ParamId::RoutePlanner => {
            if v != 0.0 && v != 1.0 {
                return bad("must be 1 (the route planner steers) or 0 (the local laws alone)");
            }
            q.route_planner = v
        }
    }
    if q.follow_margin <= q.keep_margin {
        return bad("follow margin must exceed keep margin");
    }
    *p = q;
    Ok(())
}

/// Per-constraint run-time state kept by detection.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Runtime {
    pub tacc_cmt: f64,
    pub tacc_pred: f64,
    pub imminent: bool,
    /// DETECT violation reported (edge detection for events).
    pub detect_reported: bool,
    /// Circulation orientation, latched at first imminence during an avoidance (0 = not latched).
    pub orientation: i32,
    /// CMT's attitude is inside the cone (edge detection for timed entry/exit events).
    pub inside: bool,
}

/// A table slot: the constraint and its run-time state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slot {
    pub c: Constraint,
    pub rt: Runtime,
}

/// The constraint table: capacity [`MAX_CONSTRAINTS`], order of insertion kept.
#[derive(Debug, Clone, Default)]
pub struct Table {
    slots: HVec<Slot, MAX_CONSTRAINTS>,
}

impl Table {
    pub fn new() -> Table {
        Table::default()
    }

    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    pub fn slots_mut(&mut self) -> &mut [Slot] {
        &mut self.slots
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    pub fn find(&self, name: &str) -> Option<usize> {
        self.slots.iter().position(|s| s.c.name.as_str() == name)
    }

    pub fn get(&self, name: &str) -> Option<&Slot> {
        self.find(name).map(|i| &self.slots[i])
    }

    /// Add an entry (SPEC §3.2). Unchanged on error.
    pub fn add(&mut self, e: &ConstraintEntry, names: &dyn VectorNames) -> Result<(), TableError> {
        let c = validate_entry(e, names)?;
        if self.find(c.name.as_str()).is_some() {
            return Err(TableError::Duplicate(c.name.as_str().into()));
        }
        self.slots
            .push(Slot {
                c,
                rt: Runtime::default(),
            })
            .map_err(|_| TableError::Full)
    }

    /// Modify the attributes named by `mask` ([`modify`] bits) of constraint `target`. Unchanged on error.
    /// Changing the vectors, the angle or the time limit of an entry resets its accumulators only where
    /// the meaning changed: a new vector pair or a new T restarts its timing.
    pub fn modify(
        &mut self,
        target: &str,
        mask: u32,
        e: &ConstraintEntry,
        names: &dyn VectorNames,
    ) -> Result<(), TableError> {
        if mask & modify::ALL == 0 {
            return Err(TableError::EmptyMask);
        }
        let i = self
            .find(target)
            .ok_or_else(|| TableError::NotFound(target.into()))?;
        let mut n = self.slots[i].c.to_entry();
        let set = |bit: u32| mask & bit != 0;
        if set(modify::NAME) {
            n.name = e.name;
        }
        if set(modify::CELESTIAL) {
            n.celestial = e.celestial;
        }
        if set(modify::BODY) {
            n.body = e.body;
        }
        if set(modify::HALF_ANGLE) {
            n.half_angle = e.half_angle;
        }
        if set(modify::MAX_TIME) {
            n.max_time = e.max_time;
        }
        if set(modify::DECAY_RATE) {
            n.decay_rate = e.decay_rate;
        }
        if set(modify::TYPE) {
            n.ctype = e.ctype;
        }
        if set(modify::DROP_KEEP) {
            n.drop_keep = e.drop_keep;
        }
        if set(modify::SUN) {
            n.sun = e.sun;
        }
        let c = validate_entry(&n, names)?;
        if set(modify::NAME) && c.name.as_str() != target && self.find(c.name.as_str()).is_some() {
            return Err(TableError::Duplicate(c.name.as_str().into()));
        }
        let old = self.slots[i].c;
        let slot = &mut self.slots[i];
        slot.c = c;
        if old.celestial != c.celestial || old.body != c.body || old.max_time != c.max_time {
            slot.rt.tacc_cmt = 0.0;
            slot.rt.tacc_pred = 0.0;
        }
        slot.rt.tacc_cmt = slot.rt.tacc_cmt.min(c.max_time);
        slot.rt.tacc_pred = slot.rt.tacc_pred.min(c.max_time);
        if old.celestial != c.celestial || old.body != c.body {
            slot.rt.orientation = 0;
        }
        Ok(())
    }

    /// Remove constraint `target`. Unchanged on error.
    pub fn remove(&mut self, target: &str) -> Result<Constraint, TableError> {
        let i = self
            .find(target)
            .ok_or_else(|| TableError::NotFound(target.into()))?;
        let c = self.slots[i].c;
        let mut rest: HVec<Slot, MAX_CONSTRAINTS> = HVec::new();
        for (j, s) in self.slots.iter().enumerate() {
            if j != i {
                // capacity cannot be exceeded: we keep fewer slots than we had
                let _ = rest.push(*s);
            }
        }
        self.slots = rest;
        Ok(c)
    }

    /// Set a constraint's type directly (DROP/KEEP demotion).
    pub fn set_type(&mut self, i: usize, t: ConstraintType) {
        if let Some(s) = self.slots.get_mut(i) {
            s.c.ctype = t;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> (Vec<String>, Vec<String>) {
        (
            vec!["SUN".into(), "C1".into()],
            vec!["B1".into(), "B2".into()],
        )
    }

    fn entry(name: &str) -> ConstraintEntry {
        ConstraintEntry {
            name: Name::new(name).unwrap(),
            celestial: Name::new("SUN").unwrap(),
            body: Name::new("B1").unwrap(),
            half_angle: 0.5,
            max_time: 0.0,
            decay_rate: 0.0,
            ctype: 0,
            drop_keep: 0,
            sun: 1,
            _pad: 0,
        }
    }

    #[test]
    fn add_rejects_each_bad_entry_and_leaves_table_unchanged() {
        let (i, b) = names();
        let nl = NameLists {
            inertial: &i,
            body: &b,
        };
        let mut t = Table::new();
        t.add(&entry("A"), &nl).unwrap();
        let before = t.slots().to_vec();
        type Case = (ConstraintEntry, fn(&TableError) -> bool);
        let cases: Vec<Case> = vec![
            (entry("A"), |e| matches!(e, TableError::Duplicate(_))),
            (
                ConstraintEntry {
                    celestial: Name::new("MOON").unwrap(),
                    ..entry("X")
                },
                |e| {
                    matches!(
                        e,
                        TableError::UnknownVector {
                            which: "inertial",
                            ..
                        }
                    )
                },
            ),
            (
                ConstraintEntry {
                    body: Name::new("B9").unwrap(),
                    ..entry("X")
                },
                |e| matches!(e, TableError::UnknownVector { which: "body", .. }),
            ),
            (
                ConstraintEntry {
                    half_angle: 0.0,
                    ..entry("X")
                },
                |e| matches!(e, TableError::HalfAngle(_)),
            ),
            (
                ConstraintEntry {
                    half_angle: core::f64::consts::PI,
                    ..entry("X")
                },
                |e| matches!(e, TableError::HalfAngle(_)),
            ),
            (
                ConstraintEntry {
                    max_time: -1.0,
                    ..entry("X")
                },
                |e| matches!(e, TableError::Negative { .. }),
            ),
            (
                ConstraintEntry {
                    decay_rate: -0.1,
                    ..entry("X")
                },
                |e| matches!(e, TableError::Negative { .. }),
            ),
            (
                ConstraintEntry {
                    half_angle: f64::NAN,
                    ..entry("X")
                },
                |e| matches!(e, TableError::NonFinite(_)),
            ),
            (
                ConstraintEntry {
                    max_time: f64::INFINITY,
                    ..entry("X")
                },
                |e| matches!(e, TableError::NonFinite(_)),
            ),
            (
                ConstraintEntry {
                    ctype: 7,
                    ..entry("X")
                },
                |e| matches!(e, TableError::Code(..)),
            ),
            (
                ConstraintEntry {
                    drop_keep: 3,
                    ..entry("X")
                },
                |e| matches!(e, TableError::Code(..)),
            ),
        ];
        for (e, ok) in cases {
            let err = t.add(&e, &nl).unwrap_err();
            assert!(ok(&err), "unexpected error {err}");
            assert!(!err.to_string().is_empty());
            assert_eq!(t.slots(), &before[..]);
        }
    }

    #[test]
    fn eleventh_entry_is_rejected() {
        let (i, b) = names();
        let nl = NameLists {
            inertial: &i,
            body: &b,
        };
        let mut t = Table::new();
        for k in 0..MAX_CONSTRAINTS {
            t.add(&entry(&format!("K{k}")), &nl).unwrap();
        }
        assert_eq!(t.add(&entry("K10"), &nl), Err(TableError::Full));
        assert_eq!(t.len(), MAX_CONSTRAINTS);
    }

    #[test]
    fn modify_changes_only_masked_fields_and_checks_them() {
        let (i, b) = names();
        let nl = NameLists {
            inertial: &i,
            body: &b,
        };
        let mut t = Table::new();
        t.add(&entry("A"), &nl).unwrap();
        t.add(&entry("B"), &nl).unwrap();
        let mut e = entry("ignored");
        e.half_angle = 0.7;
        e.body = Name::new("B2").unwrap();
        t.modify("A", modify::HALF_ANGLE, &e, &nl).unwrap();
        let a = t.get("A").unwrap().c;
        assert_eq!(a.half_angle, 0.7);
        assert_eq!(a.body.as_str(), "B1");
        // rename onto an existing name is a duplicate
        e.name = Name::new("B").unwrap();
        assert!(matches!(
            t.modify("A", modify::NAME, &e, &nl),
            Err(TableError::Duplicate(_))
        ));
        // bad value through modify leaves everything unchanged
        e.half_angle = 4.0;
        let before = t.slots().to_vec();
        assert!(t.modify("A", modify::HALF_ANGLE, &e, &nl).is_err());
        assert_eq!(t.slots(), &before[..]);
        assert!(matches!(
            t.modify("Z", modify::HALF_ANGLE, &e, &nl),
            Err(TableError::NotFound(_))
        ));
        assert_eq!(t.modify("A", 0, &e, &nl), Err(TableError::EmptyMask));
    }

    #[test]
    fn remove_keeps_order() {
        let (i, b) = names();
        let nl = NameLists {
            inertial: &i,
            body: &b,
        };
        let mut t = Table::new();
        for n in ["A", "B", "C"] {
            t.add(&entry(n), &nl).unwrap();
        }
        t.remove("B").unwrap();
        let ns: Vec<&str> = t.slots().iter().map(|s| s.c.name.as_str()).collect();
        assert_eq!(ns, ["A", "C"]);
        assert!(t.remove("B").is_err());
    }

    #[test]
    fn params_and_limits_are_range_checked() {
        let mut p = CmtParams::default();
        assert!(set_param(&mut p, ParamId::KGain, 2.0).is_err()); // KΔ = 4
        assert!(set_param(&mut p, ParamId::KGain, f64::NAN).is_err());
        assert_eq!(p, CmtParams::default());
        set_param(&mut p, ParamId::KGain, 1.9).unwrap();
        assert_eq!(p.k_gain, 1.9);
        let mut l = Limits {
            rwa: Ellipsoids {
                rate: [1.0; 3],
                accel: [1.0; 3],
            },
            rcs: Ellipsoids {
                rate: [1.0; 3],
                accel: [1.0; 3],
            },
            active: 0,
            _pad: 0,
        };
        assert!(validate_limits(&l).is_ok());
        l.rcs.accel[2] = 0.0;
        assert!(matches!(
            validate_limits(&l),
            Err(TableError::Ellipsoid { .. })
        ));
        l.rcs.accel[2] = 1.0;
        l.active = 9;
        assert!(validate_limits(&l).is_err());
    }
}
