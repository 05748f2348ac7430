//! The escape geometry detection and avoidance share (SPEC §5.3): the AVOID cones resolved for one
//! computation ([`Scene`]), a predicted path's state ([`PathState`]) stepped at 125 ms with the timed
//! accumulators, the joint escape over the near hard cones and the escape rollout that verifies it,
//! the exit-time estimates of timed cones (straight, or sliding along the hard cones that block the
//! straight exit), and detection's fallback escape.
//!
//! Detection runs the joint escape and the rollout from the end of ACM's look-ahead to see imminence
//! the closed forms of SPEC §4 miss, and flies the fallback when a result is missing; avoidance judges
//! and verifies its candidates with the same functions, so both tasks judge an escape alike.

use crate::geom::{exit_time, time_to_cover, Eval, Geo, DECEL_SAFETY};
use cmt_math::{exp_rot, step_limited, v3, Ellipsoid, Rot, Vec3};
use heapless::Vec as HVec;
use ipc_types::{
    AvoidRequest, CmtParams, ConstraintType, AVOID_PERIOD_S, DETECT_PERIOD_S, MAX_CONSTRAINTS,
};

/// One AVOID constraint resolved for this computation.
#[derive(Debug, Clone, Copy)]
pub struct Active {
    /// Index in the request's table.
    pub idx: usize,
    pub geo: Geo,
    pub timed: bool,
    pub max_time: f64,
    pub decay: f64,
    pub acm_imminent: bool,
    pub orientation: i32,
}

/// The scene of one computation, fixed throughout it: the AVOID cones whose vectors IVP knows,
/// resolved ([`Active`]), the active rate and acceleration ellipsoids, and the parameters.
pub struct Scene {
    pub active: HVec<Active, MAX_CONSTRAINTS>,
    pub rate: Ellipsoid,
    pub accel: Ellipsoid,
    pub alpha_min: f64,
    pub p: CmtParams,
}

/// A CMT state on a predicted path: attitude, rate, time since the request epoch, accumulators.
#[derive(Debug, Clone, Copy)]
pub struct PathState {
    pub r: Rot,
    pub w: Vec3,
    pub tau: f64,
    pub tacc: [f64; MAX_CONSTRAINTS],
}

impl Active {
    /// A hard AVOID cone at table slot `idx`, no latches.
    pub fn hard(idx: usize, geo: Geo) -> Active {
        Active {
            idx,
            geo,
            timed: false,
            max_time: 0.0,
            decay: 0.0,
            acm_imminent: false,
            orientation: 0,
        }
    }
}

impl Scene {
    /// A context of resolved constraints and the active ellipsoids.
    pub fn new(
        active: HVec<Active, MAX_CONSTRAINTS>,
        rate: Ellipsoid,
        accel: Ellipsoid,
        p: CmtParams,
    ) -> Scene {
        Scene {
            active,
            alpha_min: accel.min_axis(),
            rate,
            accel,
            p,
        }
    }

    /// Resolve the request: AVOID constraints whose vectors IVP knows. Returns `None` when the request
    /// is unusable (its limits are not valid ellipsoids).
    pub fn from_request(req: &AvoidRequest) -> Option<Scene> {
        let set = req.limits.active_set();
        if !set
            .rate
            .iter()
            .chain(set.accel.iter())
            .all(|x| x.is_finite() && *x > 0.0)
        {
            return None;
        }
        let rate = Ellipsoid::new(set.rate);
        let accel = Ellipsoid::new(set.accel);
        let mut active = HVec::new();
        let n = (req.n_constraints as usize).min(MAX_CONSTRAINTS);
        for i in 0..n {
            let e = &req.constraints[i];
            if ConstraintType::try_from(e.ctype) != Ok(ConstraintType::Avoid) {
                continue;
            }
            let (Some(c), Some(b)) = (
                req.vectors.find_inertial(e.celestial.as_str()),
                req.vectors.find_body(e.body.as_str()),
            ) else {
                continue;
            };
            let rt = &req.runtime[i];
            let _ = active.push(Active {
                idx: i,
                geo: Geo {
                    c: v3(&c.dir),
                    nu: v3(&c.nu),
                    b: v3(&b.dir),
                    half_angle: e.half_angle,
                },
                timed: e.max_time > 0.0,
                max_time: e.max_time,
                decay: e.decay_rate,
                acm_imminent: rt.imminent != 0,
                orientation: rt.orientation.signum(),
            });
        }
        Some(Scene::new(active, rate, accel, req.params))
    }

    /// One 125 ms step of the commanded path, with the timed accumulators (SPEC §4.2 rule applied to the
    /// CMT attitude at the start of the step, as detection does).
    pub fn step(&self, s: &PathState, a: &Vec3) -> PathState {
        self.step_by(s, a, DETECT_PERIOD_S)
    }

    /// [`Scene::step`] with a step of `dt` seconds (the escape rollout's coarser steps).
    fn step_by(&self, s: &PathState, a: &Vec3, dt: f64) -> PathState {
        let mut tacc = s.tacc;
        for c in &self.active {
            if c.timed {
                let th = c.geo.theta(&s.r, s.tau);
                tacc[c.idx] = accumulate(tacc[c.idx], th < c.geo.half_angle, c.decay, dt);
            }
        }
        let (r, w, _, _) = step_limited(&s.r, &s.w, a, dt, &self.rate, &self.accel);
        PathState {
            r,
            w,
            tau: s.tau + dt,
            tacc,
        }
    }

    /// Does state `s` keep constraint `c`? Hard cones: at least `keep_margin` outside (the stopping
    /// requirement is judged jointly for all cones by [`Scene::escape_plan`]). Timed cones: the accumulator
    /// within its limit and, at `end`, an escape started here leaves in the time that remains.
    pub(crate) fn keeps(&self, c: &Active, s: &PathState, end: bool) -> bool {
        if !c.timed {
            return c.geo.theta(&s.r, s.tau) >= c.geo.half_angle + self.p.keep_margin;
        }
        let spare = c.max_time - s.tacc[c.idx];
        if spare < 0.0 {
            return false;
        }
        if !end {
            return true;
        }
        let e = c.geo.eval(&s.r, &s.w, s.tau);
        let t_out = self.exit_time(c, &e, s);
        t_out == 0.0 || t_out <= spare - self.p.timed_margin_s
    }

    /// The escape that would be commanded from state `s`, judged jointly over the hard cones near it
    /// ([design]): two candidate directions — the sum of the near cones' escape axes weighted by the inverse
    /// square of their distance from the edge (SPEC §5.3), and a pure brake against the current rate (what
    /// works when a body vector is squeezed between cones whose axes oppose each other) — each at the
    /// largest acceleration on the ellipsoid. For each, every near cone's stopping distance is computed
    /// with the deceleration that candidate really gives along that cone's escape axis; the candidate with
    /// the largest worst-case slack (distance left beyond the stopping point) is chosen.
    /// Returns the acceleration and its worst slack, rad (`+∞` when no hard cone is near).
    pub fn escape_plan(&self, s: &PathState, extra: &[usize]) -> (Vec3, f64) {
        let mut near: HVec<(Eval, f64, bool), MAX_CONSTRAINTS> = HVec::new();
        let mut sum = Vec3::zeros();
        let mut total = 0.0;
        let at = self.cones_at(s);
        let planned = self.planned(&at, &s.w);
        for (j, (c, a)) in self.active.iter().zip(&at).enumerate() {
            let forced = extra.contains(&j);
            if !forced && planned & (1 << j) == 0 {
                continue;
            }
            let (e, d) = (a.e, a.d);
            let wgt = 1.0 / d.max(1e-4).powi(2);
            sum += e.lambda * wgt;
            total += wgt;
            let _ = near.push((e, d, !c.timed));
        }
        if near.is_empty() {
            return (Vec3::zeros(), f64::INFINITY);
        }
        // a timed cone to leave with a hard cone near
        let timed = near.iter().any(|n| n.2)
            && extra
                .iter()
                .any(|&j| self.active.get(j).is_some_and(|c| c.timed));
        let mut cands: HVec<Vec3, 3> = HVec::new();
        if total > 0.0 && sum.norm() > 1e-9 * total {
            let d = sum.normalize();
            let _ = cands.push(d * self.accel.max_along(&d));
        }
        if s.w.norm() > 1e-12 {
            let d = -s.w.normalize();
            let _ = cands.push(d * self.accel.max_along(&d));
            if timed {
                // the brake that nulls the rate over the cycle instead of reversing it
                let _ = cands.push(self.accel.limit(&(-s.w / AVOID_PERIOD_S)));
            }
        }
        // with a timed cone to leave, hard slack beyond `safe` buys nothing: among the candidates
        // that keep it, the one that leaves the timed cones fastest
        let safe = self.p.keep_margin + self.p.follow_margin;
        let t = AVOID_PERIOD_S;
        let mut best = (Vec3::zeros(), f64::NEG_INFINITY);
        let mut best_key = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for a in &cands {
            let worst = near
                .iter()
                .filter(|n| n.2)
                .map(|(e, d, _)| stopping_slack(e, *d, a))
                .fold(f64::INFINITY, f64::min);
            let key = if timed {
                let gain = near
                    .iter()
                    .filter(|n| !n.2)
                    .map(|(e, d, _)| d - e.closing * t + 0.5 * a.dot(&e.lambda) * t * t)
                    .fold(f64::INFINITY, f64::min);
                (worst.min(safe), gain)
            } else {
                (worst, 0.0)
            };
            if key > best_key {
                best_key = key;
                best = (*a, worst);
            }
        }
        if best.1 == f64::NEG_INFINITY {
            best.1 = f64::INFINITY;
        }
        best
    }

    /// The time a timed cone's body vector would still spend inside it (SPEC §4.2 estimate) at state
    /// `s`, with the exit deceleration reduced for near hard cones the exit would push toward
    /// ([design]): the part of the exit direction λ that closes on a near hard cone (negative along its
    /// escape axis) is projected out, and only what is left along λ is counted, once the body vector is
    /// inside. An exit blocked that way (less than [`EXIT_BLOCKED`] left) takes forever.
    pub(crate) fn exit_time(&self, c: &Active, e: &Eval, s: &PathState) -> f64 {
        if !e.reaches(c.geo.half_angle, self.alpha_min) {
            return 0.0;
        }
        let along = self.exit_share(c, e, s);
        let t = exit_time(
            e.theta,
            e.closing,
            c.geo.half_angle,
            e.effective_decel(self.alpha_min * along.max(EXIT_BLOCKED)),
            e.exit_rate(&self.rate),
        );
        if t > 0.0 && along < EXIT_BLOCKED {
            self.slide_exit_time(c, s)
        } else {
            t
        }
    }

    /// The share of timed cone `c`'s exit axis λ left once the components that close on near hard
    /// cones are projected out (see [`Scene::exit_time`]); 1 outside the cone.
    pub(crate) fn exit_share(&self, c: &Active, e: &Eval, s: &PathState) -> f64 {
        // only once inside: outside, the deceleration that keeps the body vector out brakes a motion
        // away from whatever lies behind it
        if e.theta >= c.geo.half_angle {
            return 1.0;
        }
        // the exit travels the depth: a hard cone within that (and its near distance) lies in its way
        let depth = c.geo.half_angle - e.theta;
        let mut d = e.lambda;
        for h in self.active.iter().filter(|h| !h.timed) {
            let eh = h.geo.eval(&s.r, &s.w, s.tau);
            if eh.theta - h.geo.half_angle > depth + near_distance(self, &eh, &s.w) {
                continue;
            }
            let k = d.dot(&eh.lambda);
            if k < 0.0 {
                d -= eh.lambda * k;
            }
        }
        d.dot(&e.lambda)
    }

    /// The time to leave timed cone `c` by sliding along the hard cones that block its direct exit
    /// ([design]): the exit path is marched in [`SLIDE_STEP`] rotations — each along the cone's escape
    /// axis λ with the components that close on touching hard cones (within [`SLIDE_NEAR`] of their
    /// keep margin) projected out, or, where nothing of λ is left (λ opposite a hard cone's, as in the
    /// neck between two tangent cones), about the blocking cone's celestial vector, which keeps that
    /// cone's separation exactly. Three paths are marched — starting each way about the nearest blocking
    /// cone, and along what is left of λ — and the quickest counts. Each path's length is then covered 1-D
    /// from the rate along its first step (reversing it first if it points back) with the smallest
    /// acceleration and the rate limit along that step. `+∞` when no path leaves within
    /// [`SLIDE_MAX_STEPS`] steps.
    pub(crate) fn slide_exit_time(&self, c: &Active, s: &PathState) -> f64 {
        let (along, t) = self.slide_dir(c, &s.r, s.tau, None);
        let mut starts: HVec<Vec3, 3> = [t, -t].into_iter().collect();
        if let Some(u) = along {
            let _ = starts.push(u);
        }
        let alpha = self.alpha_min * DECEL_SAFETY;
        let mut best = f64::INFINITY;
        for u0 in starts {
            let Some(dist) = self.slide_length(c, s, u0) else {
                continue;
            };
            let w_max = self.rate.max_along(&u0);
            let v0 = s.w.dot(&u0);
            let t = if v0 >= 0.0 {
                time_to_cover(dist, v0, alpha, w_max)
            } else {
                -v0 / alpha + time_to_cover(dist + 0.5 * v0 * v0 / alpha, 0.0, alpha, w_max)
            };
            best = best.min(t);
        }
        best
    }

    /// Length of the slide path out of timed cone `c` from `s` whose first step is `u0`, rad (see
    /// [`Scene::slide_exit_time`]); `None` when it does not leave within [`SLIDE_MAX_STEPS`].
    fn slide_length(&self, c: &Active, s: &PathState, u0: Vec3) -> Option<f64> {
        let mut r = s.r;
        let mut u = u0;
        let mut prev = c.geo.theta(&r, s.tau) - c.geo.half_angle;
        for k in 0..SLIDE_MAX_STEPS {
            if k > 0 {
                // never back along the path: where the exit axis turns back, go on about the blocking
                // cone in the sense already taken
                u = match self.slide_dir(c, &r, s.tau, Some(u)) {
                    (Some(d), _) if d.dot(&u) >= 0.0 => d,
                    (_, around) => around,
                };
            }
            r *= exp_rot(&(u * SLIDE_STEP));
            let m = c.geo.theta(&r, s.tau) - c.geo.half_angle;
            if m >= 0.0 {
                // the edge crossed within this step: interpolate
                let f = if m - prev > 0.0 {
                    -prev / (m - prev)
                } else {
                    1.0
                };
                return Some((k as f64 + f.clamp(0.0, 1.0)) * SLIDE_STEP);
            }
            prev = m;
        }
        None
    }

    /// One step's direction of the slide out of timed cone `c` at attitude `r` (see
    /// [`Scene::slide_exit_time`]): along what is left of the exit axis (`None` where less than
    /// [`EXIT_BLOCKED`] is), and about the nearest blocking cone's celestial vector; `prev` (the last
    /// step) picks the sense of the latter.
    fn slide_dir(&self, c: &Active, r: &Rot, tau: f64, prev: Option<Vec3>) -> (Option<Vec3>, Vec3) {
        let zero = Vec3::zeros();
        let e = c.geo.eval(r, &zero, tau);
        let mut d = e.lambda;
        let mut push = Vec3::zeros();
        let mut nearest: Option<(f64, Vec3)> = None;
        for h in self.active.iter().filter(|h| !h.timed) {
            let eh = h.geo.eval(r, &zero, tau);
            let m = eh.theta - h.geo.half_angle - self.p.keep_margin;
            if m > SLIDE_NEAR {
                continue;
            }
            let k = d.dot(&eh.lambda);
            if k < 0.0 {
                // close on it no nearer than the follow margin, more slowly as the path gets there
                let keep = ((m - self.p.follow_margin) / SLIDE_NEAR).clamp(0.0, 1.0);
                d -= eh.lambda * (k * (1.0 - keep));
                if nearest.is_none_or(|n| m < n.0) {
                    nearest = Some((m, eh.c_b));
                }
            }
            if m < 0.0 {
                push += eh.lambda;
            }
        }
        let t = nearest.map_or(e.circulation(&c.geo.b), |n| n.1);
        let t = match prev {
            Some(p) if p.dot(&t) < 0.0 => -t,
            _ => t,
        };
        let along = (d.norm() >= EXIT_BLOCKED).then(|| (d.normalize() + push).normalize());
        (along, (t + push).normalize())
    }

    /// Constraints in imminent violation at a state (the escape test of SPEC §5.3): timed cones that could
    /// no longer be left in time, and — when the joint escape of [`Scene::escape_plan`] would not stop
    /// outside every near hard cone with `keep_margin` to spare — the hard cones it would not save.
    pub(crate) fn imminent(&self, s: &PathState) -> HVec<usize, MAX_CONSTRAINTS> {
        let mut out = HVec::new();
        for (j, c) in self.active.iter().enumerate() {
            if c.timed && !self.keeps(c, s, true) {
                let _ = out.push(j);
            }
        }
        for j in self.jointly_unsaved(s, self.p.keep_margin) {
            let _ = out.push(j);
        }
        out
    }

    /// The hard cones (indices in `active`) that the joint escape of [`Scene::escape_plan`] from `s`
    /// would not stop outside with `margin` to spare; empty when its worst slack meets `margin`.
    pub fn jointly_unsaved(&self, s: &PathState, margin: f64) -> HVec<usize, MAX_CONSTRAINTS> {
        let mut out = HVec::new();
        let (a, worst) = self.escape_plan(s, &[]);
        if worst >= margin {
            return out;
        }
        let at = self.cones_at(s);
        let planned = self.planned(&at, &s.w);
        for (j, c) in at.iter().enumerate() {
            // only the cones the escape was planned for: a far cone the escape does not decelerate
            // has no stopping point (slack −∞) without being at risk, and naming it would make the
            // fallback escape plan for it instead of the near cone that is
            if planned & (1 << j) != 0 && stopping_slack(&c.e, c.d, &a) < margin {
                let _ = out.push(j);
            }
        }
        out
    }

    /// What keeps [`Scene::escape_rollout`] going at `p`: `None` when no cone is closed on (within its
    /// near distance, or within reach while crowded: [`Scene::crowded_reach`]) and no timed cone is
    /// occupied; otherwise the timed cones (indices in `active`) its escape is planned for — those
    /// occupied or closed on.
    pub(crate) fn rollout_set(&self, p: &PathState) -> Option<HVec<usize, MAX_CONSTRAINTS>> {
        let mut timed: HVec<usize, MAX_CONSTRAINTS> = HVec::new();
        let mut busy = false;
        // cones closed on within reach with another about count as closed on (see crowded_reach)
        let at = self.cones_at(p);
        let crowded = self.crowded_closing(&at, &p.w);
        for (j, (c, a)) in self.active.iter().zip(&at).enumerate() {
            let d = a.d;
            let closing = a.e.closing > 0.0 && (d < a.dn || crowded & (1 << j) != 0);
            if c.timed && (d < 0.0 || closing) {
                let _ = timed.push(j);
            }
            busy |= d < 0.0 && c.timed || closing;
        }
        busy.then_some(timed)
    }

    /// Verify by propagation that an escape started at `s` works ([design]): the joint escape of
    /// [`Scene::escape_plan`] (over the hard cones it plans for and the timed cones the body vector is in
    /// or closed on) is re-planned every avoidance cycle and held in between, stepped at
    /// [`ROLLOUT_DT`], until no cone is closed on and no timed cone is occupied ([`Scene::rollout_set`]),
    /// for at most [`ROLLOUT_HORIZON_S`]. Returns the index (in
    /// `active`) of the first constraint it fails: a hard cone entered (closer than `keep_margin`), or a
    /// timed cone whose accumulator passes its limit less the share `spare` of it and `timed_margin_s`.
    pub(crate) fn escape_rollout(&self, s: &PathState, spare: f64) -> Option<usize> {
        let (timed, hard) = self.rollout_run(s, spare, true);
        timed.or(hard)
    }

    /// The escape rollout of [`Scene::escape_rollout`]: the first timed cone it overruns and the first
    /// hard cone it enters (indices in `active`). It stops at a hard cone, and at a timed cone too
    /// with `stop_at_timed`; without, it goes on to see whether the hard cones are kept.
    pub(crate) fn rollout_run(
        &self,
        s: &PathState,
        spare: f64,
        stop_at_timed: bool,
    ) -> (Option<usize>, Option<usize>) {
        let mut p = *s;
        let mut t = 0.0;
        let mut overrun = None;
        let steps = (AVOID_PERIOD_S / ROLLOUT_DT).round() as usize;
        while t < ROLLOUT_HORIZON_S {
            // nothing left to escape: the escape worked
            let Some(inside) = self.rollout_set(&p) else {
                break;
            };
            let a = escape_accel(self, &p, &inside);
            for _ in 0..steps {
                p = self.step_by(&p, &a, ROLLOUT_DT);
                for (j, c) in self.active.iter().enumerate() {
                    if c.timed {
                        let limit = c.max_time * (1.0 - spare) - self.p.timed_margin_s;
                        if overrun.is_none() && p.tacc[c.idx] > limit {
                            overrun = Some(j);
                            if stop_at_timed {
                                return (overrun, None);
                            }
                        }
                    } else if c.geo.theta(&p.r, p.tau) < c.geo.half_angle + self.p.keep_margin {
                        return (overrun, Some(j));
                    }
                }
            }
            t += AVOID_PERIOD_S;
        }
        (overrun, None)
    }
}

/// Below this fraction of the exit deceleration left by near hard cones, a timed cone's exit counts as
/// blocked (see `Scene::exit_time`).
pub const EXIT_BLOCKED: f64 = 0.1;

/// Step of the slide path of [`Scene::slide_exit_time`], rad.
pub const SLIDE_STEP: f64 = 0.01;

/// Longest slide path [`Scene::slide_exit_time`] follows, in steps (1.5 rad).
pub const SLIDE_MAX_STEPS: usize = 150;

/// A hard cone within this distance of its keep margin shapes the slide path, rad.
pub const SLIDE_NEAR: f64 = 0.01;

/// Step of [`Scene::escape_rollout`], s.
pub const ROLLOUT_DT: f64 = 1.0;

/// Longest escape [`Scene::escape_rollout`] follows, s.
pub const ROLLOUT_HORIZON_S: f64 = 150.0;

/// Distance left beyond the stopping point of a hard cone under escape acceleration `a`, rad: the
/// deceleration along λ is `a·λ`, reduced by [`crate::geom::DECEL_SAFETY`] and the adverse curvature
/// terms of [`Eval::adverse_curvature`]. A closing cone that `a` does not decelerate has no stopping point (−∞); a receding one keeps
/// its distance, less the drift one cycle of acceleration toward it could cause.
fn stopping_slack(e: &Eval, d: f64, a: &Vec3) -> f64 {
    let along = a.dot(&e.lambda);
    let dec = along * crate::geom::DECEL_SAFETY + e.adverse_curvature();
    if e.closing <= 0.0 {
        if dec >= 0.0 {
            d
        } else {
            let t = AVOID_PERIOD_S;
            d - (0.5 * (-dec) * t * t + e.closing * t).max(0.0)
        }
    } else if dec <= 0.0 {
        f64::NEG_INFINITY
    } else {
        d - 0.5 * e.closing * e.closing / dec
    }
}

/// The timed accumulator rule: +Δt inside, −RΔt outside, not below 0. (Not clamped at T: an overrun must
/// show.)
#[inline]
pub fn accumulate(t: f64, inside: bool, decay: f64, dt: f64) -> f64 {
    if inside {
        t + dt
    } else {
        (t - decay * dt).max(0.0)
    }
}

/// How close to a cone edge a constraint starts to shape the path: the stopping distance at the current
/// closing rate, plus two cycles of travel at the current rate, plus a few follow margins.
pub(crate) fn near_distance(ctx: &Scene, e: &Eval, w: &Vec3) -> f64 {
    near_distance_at(ctx.alpha_min, ctx.p.follow_margin, e, w)
}

/// [`near_distance`] from its parts: the smallest acceleration and the follow margin.
pub(crate) fn near_distance_at(alpha_min: f64, follow_margin: f64, e: &Eval, w: &Vec3) -> f64 {
    e.stopping(alpha_min) + 2.0 * AVOID_PERIOD_S * w.norm() + 5.0 * follow_margin
}

/// One cone evaluated at a state: the evaluation, the distance from its edge and its near distance.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ConeAt {
    pub e: Eval,
    pub d: f64,
    pub dn: f64,
}

impl Scene {
    /// Every active cone evaluated at `s`, in `active` order.
    pub(crate) fn cones_at(&self, s: &PathState) -> HVec<ConeAt, MAX_CONSTRAINTS> {
        self.active
            .iter()
            .map(|c| {
                let e = c.geo.eval(&s.r, &s.w, s.tau);
                ConeAt {
                    e,
                    d: e.theta - c.geo.half_angle,
                    dn: near_distance(self, &e, &s.w),
                }
            })
            .collect()
    }

    /// The cones (bit j: index in `active`) closed on within reach at `s` while another cone is
    /// within reach too ([design]): reach is a cone's near distance plus ½|ω|²/α_min, how far the body
    /// vector still travels while the whole rate is stopped. With two cones about, the rate can no
    /// longer be shed along one cone's escape axis (that may lead into the other), only against the
    /// motion, so a cone further than its own near distance can already be too close: sliding along one
    /// cone's edge near the rate limit into its cusp with another, the second is beyond its near
    /// distance yet nearer than the rate takes to stop (`fixed_campaign_findings_hold` keeps such
    /// geometries).
    #[cfg(test)]
    pub(crate) fn crowded_reach(&self, s: &PathState) -> u32 {
        self.crowded_closing(&self.cones_at(s), &s.w)
    }

    /// The cones closed on within reach while another is within reach ([`Scene::crowded_reach`]),
    /// from the cones evaluated at the state, whose rate is `w`.
    fn crowded_closing(&self, at: &[ConeAt], w: &Vec3) -> u32 {
        let reach = 0.5 * w.norm_squared() / self.alpha_min;
        let (mut within, mut closing) = (0u32, 0u32);
        for (j, c) in at.iter().enumerate() {
            if c.d <= c.dn + reach {
                within |= 1 << j;
                if c.e.closing > 0.0 {
                    closing |= 1 << j;
                }
            }
        }
        if within.count_ones() >= 2 {
            closing
        } else {
            0
        }
    }

    /// The hard cones (bit j: index in `active`) the joint escape of [`Scene::escape_plan`] plans for at
    /// `s`: those within their near distance, and those of [`Scene::crowded_reach`].
    #[cfg(test)]
    pub(crate) fn planned_hard(&self, s: &PathState) -> u32 {
        self.planned(&self.cones_at(s), &s.w)
    }

    /// [`Scene::planned_hard`] from the cones evaluated at the state, whose rate is `w`.
    fn planned(&self, at: &[ConeAt], w: &Vec3) -> u32 {
        let mut out = self.crowded_closing(at, w);
        for (j, (c, a)) in self.active.iter().zip(at).enumerate() {
            if c.timed {
                out &= !(1 << j);
            } else if a.d <= a.dn {
                out |= 1 << j;
            }
        }
        out
    }
}

/// Escape (SPEC §5.3): the joint escape of [`Scene::escape_plan`] over the near hard cones and the
/// constraints `which` (e.g. timed cones that must be left now).
pub(crate) fn escape_accel(ctx: &Scene, s: &PathState, which: &[usize]) -> Vec3 {
    let (a, _) = ctx.escape_plan(s, which);
    if a.norm() > 0.0 {
        a
    } else {
        ctx.accel.limit(&(-s.w / AVOID_PERIOD_S))
    }
}

/// Detection's fallback when a result is missing (see `Detection`): escape if CMT's own state is in
/// imminent violation, otherwise null the rate as fast as the ellipsoid allows.
pub(crate) fn fallback_accel(ctx: &Scene, s: &PathState) -> Vec3 {
    let imminent = ctx.imminent(s);
    if !imminent.is_empty() {
        escape_accel(ctx, s, &imminent)
    } else {
        ctx.accel.limit(&(-s.w / DETECT_PERIOD_S))
    }
}
