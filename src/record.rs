//! The run directory (INTERFACES.md): `telemetry.csv`, `events.jsonl`, `summary.json`.
//!
//! The same [`Recorder`] is fed by `cmt sim` (in process) and by the recorder process of `cmt run`, so
//! both write identical files for identical inputs. Numbers are written in Rust's shortest round-trip
//! form; a cell that has no value (a constraint not in the table at that time) is empty; a cycle whose
//! detection telemetry never arrived is written as a `GAP` row so nothing is silently lost.

use cmt_core::geom::Geo;
use cmt_math::{angle_between, arr, propagate, propagate_n, quat, rot, to_body, v3, Ellipsoid};
use ipc_types::{
    ConstraintType, Controller, DetectTelemetry, Event, EventKind, Limits, Mode, PlantState,
    Severity, DETECT_PERIOD_S,
};
use serde_json::{json, Map, Value};
use std::fmt::Write as _;
use std::io::{BufWriter, Write};
use std::path::Path;

/// What the recorder needs to know about a constraint column.
#[derive(Debug, Clone)]
pub struct Column {
    pub name: String,
    pub half_angle: f64,
    pub max_time: f64,
    pub ctype: ConstraintType,
}

/// Static description of a run, for the header and the summary.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub scenario: String,
    pub duration_s: f64,
    pub columns: Vec<Column>,
    pub plant: bool,
    pub limits: Limits,
    /// Bound on how long CMT may stay engaged while ACM's command is legal before property 5 counts as
    /// violated, s.
    pub rejoin_bound_s: f64,
}

#[derive(Debug, Clone, Default)]
struct ConsStats {
    min_sep: f64,
    max_tacc: f64,
    /// time of demotion to DETECT, if any (separations after it do not count: the constraint is DETECT)
    demoted_at: Option<f64>,
    entered: bool,
}

/// Streams rows to `telemetry.csv` and events to `events.jsonl`, and gathers the summary.
pub struct Recorder {
    info: RunInfo,
    tel: BufWriter<std::fs::File>,
    ev: BufWriter<std::fs::File>,
    stats: Vec<ConsStats>,
    rows: u64,
    gaps: u64,
    max_rate_ratio: f64,
    max_accel_ratio: f64,
    intervals: Vec<[f64; 2]>,
    open_since: Option<f64>,
    legal_engaged_since: Option<f64>,
    rejoin_overdue: bool,
    passthrough_mismatch: u64,
    detect_cycles: u64,
    avoid_cycles: u64,
    last_t: f64,
    last_mode: Mode,
    events: u64,
    events_dropped: u64,
    deadline_misses: [u64; 2],
    line: String,
    extra: Map<String, Value>,
    last_tel: Option<DetectTelemetry>,
    transient_rows: u64,
    max_rate_ratio_transient: f64,
}

/// Keep sub-sampling between rows for hard cones closer than this to their edge, rad.
const SUBSAMPLE_BAND: f64 = 0.02;
const SUBSAMPLES: usize = 10;

impl Recorder {
    pub fn create(dir: &Path, info: RunInfo) -> std::io::Result<Recorder> {
        std::fs::create_dir_all(dir)?;
        let mut tel = BufWriter::new(std::fs::File::create(dir.join("telemetry.csv"))?);
        let ev = BufWriter::new(std::fs::File::create(dir.join("events.jsonl"))?);
        let mut h = String::from("t,mode");
        for p in ["cmt", "acm"] {
            for (k, n) in [("q", 4), ("w", 3), ("a", 3)] {
                for i in 1..=n {
                    let _ = write!(h, ",{p}_{k}{i}");
                }
            }
        }
        for c in &info.columns {
            let _ = write!(h, ",sep_{},tacc_{}", c.name, c.name);
        }
        if info.plant {
            h.push_str(
                ",plant_q1,plant_q2,plant_q3,plant_q4,plant_w1,plant_w2,plant_w3,plant_err_rad",
            );
        }
        h.push_str(",flags,controller,rate_ratio,accel_ratio,imminent,dynamic_violation,gap");
        writeln!(tel, "{h}")?;
        let stats = info
            .columns
            .iter()
            .map(|_| ConsStats {
                min_sep: f64::INFINITY,
                ..Default::default()
            })
            .collect();
        Ok(Recorder {
            info,
            tel,
            ev,
            stats,
            rows: 0,
            gaps: 0,
            max_rate_ratio: 0.0,
            max_accel_ratio: 0.0,
            intervals: Vec::new(),
            open_since: None,
            legal_engaged_since: None,
            rejoin_overdue: false,
            passthrough_mismatch: 0,
            detect_cycles: 0,
            avoid_cycles: 0,
            last_t: 0.0,
            last_mode: Mode::Pass,
            events: 0,
            events_dropped: 0,
            deadline_misses: [0, 0],
            line: String::with_capacity(1024),
            extra: Map::new(),
            last_tel: None,
            transient_rows: 0,
            max_rate_ratio_transient: 0.0,
        })
    }

    /// Add an extra top-level key to summary.json (e.g. timing, real-time setup).
    pub fn summary_extra(&mut self, key: &str, v: Value) {
        self.extra.insert(key.to_string(), v);
    }

    pub fn count_deadline_miss(&mut self, avoid: bool) {
        self.deadline_misses[avoid as usize] += 1;
    }

    /// One event.
    pub fn event(&mut self, e: &Event) -> std::io::Result<()> {
        self.events += 1;
        let kind = EventKind::try_from(e.kind)
            .map(|k| k.as_str())
            .unwrap_or("unknown");
        let sev = Severity::try_from(e.severity)
            .map(|s| s.as_str())
            .unwrap_or("UNKNOWN");
        let mut m = Map::new();
        m.insert("t".into(), json!(e.t));
        m.insert("severity".into(), json!(sev));
        m.insert("kind".into(), json!(kind));
        m.insert("message".into(), json!(e.text.as_str()));
        if e.n_names > 0 || kind == "demotion" {
            let names: Vec<&str> = e.names().iter().map(|n| n.as_str()).collect();
            m.insert("constraints".into(), json!(names));
        }
        if kind == "demotion" {
            for n in e.names() {
                if let Some(i) = self.info.columns.iter().position(|c| c.name == n.as_str()) {
                    self.stats[i].demoted_at.get_or_insert(e.t);
                }
            }
        }
        if kind == "deadline_miss" {
            // counted by the caller, who knows which task
        }
        writeln!(self.ev, "{}", Value::Object(m))
    }

    pub fn events_dropped(&mut self, n: u32) {
        self.events_dropped += n as u64;
    }

    /// One detection cycle's row. `geos` resolves each column's geometry at this epoch (for sub-sampling
    /// hard cones between rows); `None` where unknown.
    pub fn row(
        &mut self,
        tel: &DetectTelemetry,
        plant: Option<&PlantState>,
        geos: &[Option<Geo>],
        avoid_active: bool,
    ) -> std::io::Result<()> {
        self.last_tel = Some(*tel);
        // an avoidance cycle: a request released (every 16th cycle while engaged)
        if tel.cmd.flags & ipc_types::cmd_flags::ENGAGED != 0
            && tel
                .header
                .epoch
                .is_multiple_of(ipc_types::AVOID_PERIOD_CYCLES)
        {
            self.avoid_cycles += 1;
        }
        self.write_row(tel, plant, geos, avoid_active, false)
    }

    fn write_row(
        &mut self,
        tel: &DetectTelemetry,
        plant: Option<&PlantState>,
        geos: &[Option<Geo>],
        avoid_active: bool,
        gap: bool,
    ) -> std::io::Result<()> {
        self.rows += 1;
        if !gap {
            self.detect_cycles += 1;
        }
        let t = tel.header.t;
        self.last_t = t;
        let s = &tel.cmd.state;
        let mode = Mode::try_from(tel.cmd.mode).unwrap_or(Mode::Escape);
        let l = &mut self.line;
        l.clear();
        let _ = write!(l, "{t},{}", mode.as_str());
        for x in s.q.iter().chain(&s.w).chain(&s.a) {
            let _ = write!(l, ",{x}");
        }
        let a = &tel.acm;
        for x in a.q.iter().chain(&a.w).chain(&a.a) {
            let _ = write!(l, ",{x}");
        }
        let n = (tel.n_constraints as usize).min(tel.names.len());
        let rr = rot(&s.q);
        let w = v3(&s.w);
        let acc = v3(&s.a);
        for (ci, col) in self.info.columns.iter().enumerate() {
            match tel.names[..n].iter().position(|nm| nm.as_str() == col.name) {
                Some(i) => {
                    let sep = tel.sep[i];
                    let _ = write!(l, ",{sep},{}", tel.tacc[i]);
                    let st = &mut self.stats[ci];
                    let counts = st.demoted_at.is_none_or(|d| t < d);
                    let mut m = sep;
                    if col.max_time == 0.0 && sep - col.half_angle < SUBSAMPLE_BAND {
                        if let Some(Some(g)) = geos.get(i) {
                            let (mut r2, mut w2) = (rr, w);
                            let h = DETECT_PERIOD_S / SUBSAMPLES as f64;
                            for j in 1..SUBSAMPLES {
                                let (a2, b2) = propagate(&r2, &w2, &acc, h);
                                r2 = a2;
                                w2 = b2;
                                let cb = to_body(&r2, &g.c_at(j as f64 * h));
                                m = m.min(angle_between(&cb, &g.b));
                            }
                        }
                    }
                    if m.is_finite() && counts {
                        st.min_sep = st.min_sep.min(m);
                    }
                    if counts {
                        st.max_tacc = st.max_tacc.max(tel.tacc[i]);
                        if col.max_time == 0.0 && m < col.half_angle - 1e-9 {
                            st.entered = true;
                        }
                    }
                }
                None => l.push_str(",,"),
            }
        }
        if self.info.plant {
            match plant {
                Some(p) => {
                    for x in p.q.iter().chain(&p.w) {
                        let _ = write!(l, ",{x}");
                    }
                    let _ = write!(l, ",{}", p.err_angle);
                }
                None => l.push_str(",,,,,,,,"),
            }
        }
        let ctrl = Controller::try_from(tel.controller).unwrap_or(Controller::Rcs);
        let set = self.info.limits.set(ctrl);
        let _ = write!(
            l,
            ",{},{},{},{},{},{},{}",
            tel.cmd.flags,
            ctrl.as_str(),
            tel.rate_ratio,
            tel.accel_ratio,
            tel.imminent_mask,
            tel.dynamic_violation,
            gap as u8
        );
        writeln!(self.tel, "{l}")?;
        let _ = set;
        if tel.cmd.flags & ipc_types::cmd_flags::LIMITS_TRANSIENT != 0 {
            // the ellipsoids shrank under CMT (controller switch, resize): physically unavoidable while
            // the rate is brought back inside; reported apart
            self.transient_rows += 1;
            self.max_rate_ratio_transient = self.max_rate_ratio_transient.max(tel.rate_ratio);
        } else {
            self.max_rate_ratio = self.max_rate_ratio.max(tel.rate_ratio);
        }
        self.max_accel_ratio = self.max_accel_ratio.max(tel.accel_ratio);
        // property 4 judges CMT's commands; a gap row is the recorder's own extrapolation of a cycle
        // detection did not report (its CMT and ACM columns extrapolate differently by rounding)
        if !gap && mode == Mode::Pass && (s.q != a.q || s.w != a.w || s.a != a.a) {
            self.passthrough_mismatch += 1;
        }
        // avoidance intervals and the rejoin bound (property 5)
        let engaged = mode != Mode::Pass;
        match (engaged, self.open_since) {
            (true, None) => self.open_since = Some(t),
            (false, Some(t0)) => {
                self.intervals.push([t0, t]);
                self.open_since = None;
            }
            _ => {}
        }
        let acm_legal = tel.imminent_mask == 0 && tel.dynamic_violation == 0;
        if engaged && acm_legal {
            let since = *self.legal_engaged_since.get_or_insert(t);
            if t - since > self.info.rejoin_bound_s {
                self.rejoin_overdue = true;
            }
        } else {
            self.legal_engaged_since = None;
        }
        let _ = avoid_active;
        self.last_mode = mode;
        Ok(())
    }

    /// A cycle with no detection telemetry (detection skipped it, or its telemetry never arrived): the row
    /// shows what the controller flew — the last command extrapolated with its own acceleration, as the
    /// controller does — in the last mode, flagged `INPUT_SUBSTITUTED` and with `gap` = 1, so nothing is
    /// lost and nothing is invented silently.
    pub fn gap_row(&mut self, epoch: u64, plant: Option<&PlantState>) -> std::io::Result<()> {
        self.gaps += 1;
        let Some(mut t) = self.last_tel else {
            // nothing to extrapolate from: the start of the run never arrived; an all-empty row
            self.rows += 1;
            let t = epoch as f64 * DETECT_PERIOD_S;
            let ncols =
                2 + 20 + 2 * self.info.columns.len() + if self.info.plant { 8 } else { 0 } + 6;
            let mut l = format!("{t},PASS");
            for _ in 2..ncols {
                l.push(',');
            }
            l.push_str(",1");
            return writeln!(self.tel, "{l}");
        };
        let dt = (epoch as f64 - t.header.epoch as f64) * DETECT_PERIOD_S;
        {
            let s = &mut t.acm;
            let (r, w) = propagate_n(&rot(&s.q), &v3(&s.w), &v3(&s.a), dt, 2);
            s.q = quat(&r);
            s.w = arr(&w);
        }
        // CMT's command goes on as detection's own catch-up does: the rate-limited 125 ms step
        let ctrl = Controller::try_from(t.controller).unwrap_or(Controller::Rcs);
        let set = self.info.limits.set(ctrl);
        let (re, ae) = (Ellipsoid::new(set.rate), Ellipsoid::new(set.accel));
        let s = &mut t.cmd.state;
        let (mut r, mut w, a) = (rot(&s.q), v3(&s.w), v3(&s.a));
        let mut a_eff = a;
        for _ in 0..(epoch.saturating_sub(t.header.epoch)).min(1 << 16) {
            let (r2, w2, a2, _) = cmt_math::step_limited(&r, &w, &a, DETECT_PERIOD_S, &re, &ae);
            r = r2;
            w = w2;
            a_eff = a2;
        }
        let (_, _, a_next, _) = cmt_math::step_limited(&r, &w, &a, DETECT_PERIOD_S, &re, &ae);
        let _ = a_eff;
        s.q = quat(&r);
        s.w = arr(&w);
        s.a = arr(&a_next);
        t.rate_ratio = re.norm(&w);
        t.accel_ratio = ae.norm(&a_next);
        t.header = ipc_types::Header::new(epoch, t.header.seq);
        t.cmd.header = t.header;
        t.cmd.flags |= ipc_types::cmd_flags::INPUT_SUBSTITUTED;
        self.write_row(&t, plant, &[], false, true)
    }

    /// Finish: flush files and write summary.json. Returns whether SPEC §8 properties held.
    pub fn finish(mut self, dir: &Path) -> std::io::Result<bool> {
        self.tel.flush()?;
        self.ev.flush()?;
        if let Some(t0) = self.open_since {
            self.intervals.push([t0, self.info.duration_s]);
        }
        let mut cons = Map::new();
        let mut ok = true;
        for (c, st) in self.info.columns.iter().zip(&self.stats) {
            let counts = c.ctype == ConstraintType::Avoid;
            let violated = if c.max_time == 0.0 {
                st.entered
            } else {
                st.max_tacc > c.max_time + 1e-9
            };
            if counts && violated {
                ok = false;
            }
            let min_sep = if st.min_sep.is_finite() {
                json!(st.min_sep)
            } else {
                Value::Null
            };
            let margin = if st.min_sep.is_finite() {
                json!(st.min_sep - c.half_angle)
            } else {
                Value::Null
            };
            cons.insert(
                c.name.clone(),
                json!({
                    "type": c.ctype.as_str(),
                    "half_angle_rad": c.half_angle,
                    "max_time_s": c.max_time,
                    "min_separation_rad": min_sep,
                    "min_margin_rad": margin,
                    "max_time_inside_s": st.max_tacc,
                    "violated": counts && violated,
                    "rule_broken": violated,
                    "demoted_at_s": st.demoted_at,
                }),
            );
        }
        if self.max_rate_ratio > 1.0 + 1e-9 || self.max_accel_ratio > 1.0 + 1e-9 {
            ok = false;
        }
        if self.passthrough_mismatch > 0 || self.rejoin_overdue {
            ok = false;
        }
        let rejoin = if self.last_mode == Mode::Pass {
            self.intervals.last().map(|iv| iv[1])
        } else {
            None
        };
        let mut m = Map::new();
        m.insert("scenario".into(), json!(self.info.scenario));
        m.insert("duration_s".into(), json!(self.info.duration_s));
        m.insert(
            "cycles".into(),
            json!({"detect": self.detect_cycles, "avoid": self.avoid_cycles, "rows": self.rows, "gaps": self.gaps}),
        );
        m.insert("constraints".into(), Value::Object(cons));
        m.insert("max_rate_ratio".into(), json!(self.max_rate_ratio));
        m.insert("max_accel_ratio".into(), json!(self.max_accel_ratio));
        m.insert(
            "limits_transient".into(),
            json!({"rows": self.transient_rows, "max_rate_ratio": self.max_rate_ratio_transient}),
        );
        m.insert("rejoin_time_s".into(), json!(rejoin));
        m.insert("avoidance_intervals".into(), json!(self.intervals));
        m.insert(
            "deadline_misses".into(),
            json!({"detect": self.deadline_misses[0], "avoid": self.deadline_misses[1]}),
        );
        m.insert(
            "passthrough_mismatches".into(),
            json!(self.passthrough_mismatch),
        );
        m.insert("rejoin_overdue".into(), json!(self.rejoin_overdue));
        m.insert(
            "events".into(),
            json!({"written": self.events, "dropped": self.events_dropped}),
        );
        m.insert("properties_ok".into(), json!(ok));
        for (k, v) in std::mem::take(&mut self.extra) {
            m.insert(k, v);
        }
        let text =
            serde_json::to_string_pretty(&Value::Object(m)).map_err(std::io::Error::other)?;
        std::fs::write(dir.join("summary.json"), text + "\n")?;
        Ok(ok)
    }
}

/// The ellipsoid norm of a command under a limits set, for tools that recompute ratios.
pub fn ratios(limits: &Limits, ctrl: Controller, w: &[f64; 3], a: &[f64; 3]) -> (f64, f64) {
    let s = limits.set(ctrl);
    (
        Ellipsoid::new(s.rate).norm(&v3(w)),
        Ellipsoid::new(s.accel).norm(&v3(a)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{AttitudeState, Ellipsoids, Header};

    fn info() -> RunInfo {
        let d = std::f64::consts::PI / 180.0;
        let e = |r: f64, a: f64| Ellipsoids {
            rate: [r * d; 3],
            accel: [a * d; 3],
        };
        RunInfo {
            scenario: "t".into(),
            duration_s: 10.0,
            columns: Vec::new(),
            plant: false,
            limits: Limits {
                rwa: e(0.2, 0.0015),
                rcs: e(0.75, 0.02),
                active: Controller::Rcs.code(),
                _pad: 0,
            },
            rejoin_bound_s: 100.0,
        }
    }

    /// A PASS row at epoch `k` whose command is ACM's, rotating with an acceleration (so extrapolations
    /// of CMT's and ACM's columns round differently).
    fn pass_row(k: u64) -> DetectTelemetry {
        let mut t = cmt_core::detect::empty_telemetry();
        t.header = Header::new(k, k);
        let st = AttitudeState {
            q: [
                0.01,
                -0.2,
                0.03,
                (1.0f64 - 0.01 * 0.01 - 0.04 - 0.0009).sqrt(),
            ],
            w: [1.1e-4, 2.3e-4, -0.7e-4],
            a: [3.1e-6, -1.7e-6, 2.9e-6],
        };
        t.cmd.state = st;
        t.cmd.mode = Mode::Pass.code();
        t.acm = st;
        t
    }

    fn mismatches(dir: &Path) -> u64 {
        let s: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        s["passthrough_mismatches"].as_u64().unwrap()
    }

    #[test]
    fn gap_rows_do_not_count_as_passthrough_mismatches_but_real_ones_do() {
        let base = std::env::temp_dir().join(format!("cmt-rec-{}", std::process::id()));
        let dir = base.join("gap");
        let mut r = Recorder::create(&dir, info()).unwrap();
        r.row(&pass_row(0), None, &[], false).unwrap();
        for k in 1..40 {
            r.gap_row(k, None).unwrap();
        }
        r.finish(&dir).unwrap();
        assert_eq!(mismatches(&dir), 0);
        // a PASS row whose command is not ACM's is counted
        let dir = base.join("real");
        let mut r = Recorder::create(&dir, info()).unwrap();
        let mut t = pass_row(0);
        t.cmd.state.w[0] += 1e-9;
        r.row(&t, None, &[], false).unwrap();
        r.finish(&dir).unwrap();
        assert_eq!(mismatches(&dir), 1);
        let _ = std::fs::remove_dir_all(&base);
    }
}
