//! Avoidance (SPEC §5): one pure function of an [`AvoidRequest`], run every 2 s in the background.
//!
//! Pipeline (SPEC §5.1): a request released at epoch `k` carries CMT's commanded state at `k` and the
//! acceleration in force until `k + 16`. The result applies over `[k + 16, k + 32)`. So the computation
//! first predicts CMT's state at the apply time with exactly the 125 ms step detection will use
//! ([`cmt_math::step_limited`]), then plans from there.
//!
//! Safety structure (SPEC §5.3 [design]): a candidate acceleration is accepted only if, propagated over its
//! whole cycle at 125 ms steps, (a) every sample keeps every hard AVOID cone at least `keep_margin` away,
//! (b) no timed cone's accumulator exceeds its limit, and (c) at the end of the cycle an escape started
//! then can still stop outside every hard cone (stopping distance with `α_min`) and leave every timed cone
//! within its remaining time. Because the start of each cycle was the end of a checked one, an escape is
//! always still possible when no candidate passes. Candidates are tried in the order Clear, Circulate (at
//! decreasing speeds, then a pure brake), and Escape is the fallback.
//!
//! Avoidance keeps no state of its own: the orientation latches, the DROP/KEEP timer and the global route
//! ([`follow`]) travel in the request and come back in the result, so a restarted avoidance process
//! continues seamlessly, on the same route.

pub use crate::escape::{accumulate, Active, PathState, Scene};

use crate::escape::{escape_accel, near_distance};
use crate::geom::{Eval, Geo};
use cmt_math::{
    arr, attitude_angle, error_rot, error_vec, exp_rot, propagate_n, quat, rot, v3, Ellipsoid, Rot,
    Vec3,
};
use heapless::Vec as HVec;

pub mod follow;

use ipc_types::{
    AvoidRequest, AvoidResult, CmtParams, Header, Latch, Mode, Name, Text, AVOID_PERIOD_CYCLES,
    AVOID_PERIOD_S, MAX_CONSTRAINTS,
};

impl Scene {
    /// The scores of holding acceleration `a` over one avoidance cycle from `start` ([design]),
    /// propagated at 125 ms steps. The hard score is the least of the hard cones' distance beyond
    /// `keep_margin` over the cycle and, at its end, the slack of the escape that would then be commanded
    /// ([`Scene::escape_plan`]) beyond `keep_margin`, rad. The timed score is the least, over the timed
    /// cones, of the time left in their accumulators during the cycle and, at its end, the time left
    /// after leaving (or not entering) them by the escape of [`exit_time`] and `timed_margin_s`, s.
    pub fn score_cycle(&self, start: &PathState, a: &Vec3) -> CycleScore {
        let mut s = *start;
        let mut hard = f64::INFINITY;
        let mut timed = f64::INFINITY;
        for _ in 0..AVOID_PERIOD_CYCLES {
            s = self.step(&s, a);
            for c in &self.active {
                if c.timed {
                    timed = timed.min(c.max_time - s.tacc[c.idx]);
                } else {
                    let d = c.geo.theta(&s.r, s.tau) - c.geo.half_angle - self.p.keep_margin;
                    hard = hard.min(d);
                }
            }
        }
        let (_, slack) = self.escape_plan(&s, &[]);
        hard = hard.min(slack - self.p.keep_margin);
        for c in self.active.iter().filter(|c| c.timed) {
            let e = c.geo.eval(&s.r, &s.w, s.tau);
            let spare = c.max_time - s.tacc[c.idx] - self.p.timed_margin_s;
            timed = timed.min(spare - self.exit_time(c, &e, &s));
        }
        CycleScore { hard, timed }
    }

    /// The escape, chosen by propagation ([design]), the first of: the joint escape of
    /// [`Scene::escape_plan`] when its cycle and [`Scene::escape_rollout`] from its end pass
    /// ([`Scene::rollout_kept`]) and its timed score is met; the rollout's own first command from `s`
    /// (the joint escape over the timed cones it is in or closes on, [`escape_accel`]) when that
    /// command's cycle keeps the hard cones and the rollout passes — judged from `s` when it runs
    /// there, else from the cycle's end; otherwise the best of a wider set of accelerations on the
    /// ellipsoid — that escape, the brake against the rate, each near constraint's escape axis (timed
    /// cones included), the pairwise sums of the [`ESCAPE_PAIRS`] nearest axes, each axis with the
    /// brake, the push along the rate (through a timed cone rather than back), coasting, sliding along
    /// the nearest edges (each one's circulation vector, alone and with another near escape axis), and
    /// the caller's `tried` candidates (at most 3 + 2·10 + 6 + 32 + 5 = 66) — ranked by [`CycleScore::rank`] (hard cones first,
    /// timed cones next, then the hard margin) and verified by rollout ([`Scene::rollout_kept`]): of the
    /// [`ROLLOUT_VERIFIED`] best ranked the first whose rollout keeps every cone, else the joint escape
    /// if its rollout does, else of those the first whose rollout keeps the hard cones, else the joint
    /// escape if its rollout does, else the best ranked. So the choice's rollout never keeps less than
    /// the joint escape's. [`Scene::score_cycle`]'s closed-form estimates see one cone at a
    /// time; where the rollout and they disagree the rollout is right more often: a joint escape they
    /// judge feasible can have a rollout that enters a hard cone among several, and then so does the
    /// command.
    fn escape_search(&self, s: &PathState, extra: &[usize], tried: &[Vec3]) -> Vec3 {
        let base = escape_accel(self, s, extra);
        let j0 = self.score_cycle(s, &base);
        let v0 = self.rollout_kept(s, &base);
        if j0.timed >= 0.0 && v0.0 {
            return base;
        }
        // the escape the rollout from here follows, when its first cycle keeps the hard cones and the
        // rollout passes: judged from here when it runs from here (as a Clear or Circulate
        // candidate's rollout was judged from its end; one judged from the end of the 125 ms-stepped
        // cycle starts from a slightly different state, and the escape it re-plans can take another
        // turn), else from the cycle's end
        let set = self.rollout_set(s);
        let first = escape_accel(self, s, set.as_deref().unwrap_or_default());
        if let Some(end) = self.hold_cycle(s, &first) {
            let from_here = set.is_some() && self.escape_rollout(s, 0.0).is_none();
            if from_here || self.escape_rollout(&end, 0.0).is_none() {
                return first;
            }
        }

        // the near constraints' escape axes, nearest edge first
        let mut near: HVec<(f64, Vec3, Vec3), MAX_CONSTRAINTS> = HVec::new();
        for (j, c) in self.active.iter().enumerate() {
            let e = c.geo.eval(&s.r, &s.w, s.tau);
            let d = e.theta - c.geo.half_angle;
            if extra.contains(&j) || d < near_distance(self, &e, &s.w) {
                let _ = near.push((d, e.lambda, e.circulation(&c.geo.b)));
            }
        }
        near.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
        let axes: HVec<Vec3, MAX_CONSTRAINTS> = near.iter().map(|n| n.1).collect();
        let on = |d: Vec3| -> Option<Vec3> {
            let n = d.norm();
            (n > 1e-9).then(|| {
                let u = d / n;
                u * self.accel.max_along(&u)
            })
        };
        let brake = if s.w.norm() > 1e-12 {
            -s.w.normalize()
        } else {
            Vec3::zeros()
        };
        let mut cands: HVec<Vec3, 80> = HVec::new();
        let _ = cands.push(Vec3::zeros());
        for d in [brake, -brake] {
            if let Some(a) = on(d) {
                let _ = cands.push(a);
            }
        }
        for (i, l) in axes.iter().enumerate() {
            for d in [*l, l + brake] {
                if let Some(a) = on(d) {
                    let _ = cands.push(a);
                }
            }
            // pairs among the nearest few only (bounds the work at 10 near constraints)
            for m in axes.iter().take(ESCAPE_PAIRS).skip(i + 1) {
                if let Some(a) = on(l + m) {
                    let _ = cands.push(a);
                }
            }
        }
        // sliding along the nearest edges: each one's circulation, alone and with another's escape axis
        for (i, n) in near.iter().take(ESCAPE_PAIRS).enumerate() {
            for sign in [1.0, -1.0] {
                let slide = n.2 * sign;
                if let Some(a) = on(slide) {
                    let _ = cands.push(a);
                }
                for (k, m) in near.iter().take(ESCAPE_PAIRS).enumerate() {
                    if k != i {
                        if let Some(a) = on(m.1 + slide) {
                            let _ = cands.push(a);
                        }
                    }
                }
            }
        }
        for a in tried {
            let _ = cands.push(*a);
        }
        let mut judged: HVec<(Vec3, CycleScore), 81> = HVec::new();
        let _ = judged.push((base, j0));
        for a in &cands {
            let _ = judged.push((*a, self.score_cycle(s, a)));
        }
        // best rank first (stable: the earlier candidate wins a tie)
        judged.sort_by(|x, y| {
            y.1.rank()
                .partial_cmp(&x.1.rank())
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        // the first of: of the few best ranked, the best whose escape rollout keeps every cone; the
        // joint escape if its rollout does; of the few, the best whose rollout keeps every hard cone;
        // the joint escape if its rollout does; the best ranked
        let mut hard_kept = None;
        for (a, _) in judged.iter().take(ROLLOUT_VERIFIED) {
            let v = if *a == base {
                v0
            } else {
                self.rollout_kept(s, a)
            };
            if v.0 {
                return *a;
            }
            if v.1 && hard_kept.is_none() {
                hard_kept = Some(*a);
            }
        }
        if v0.0 {
            return base;
        }
        hard_kept.unwrap_or(if v0.1 { base } else { judged[0].0 })
    }

    /// Does holding `a` over one avoidance cycle from `start` keep every hard cone `keep_margin` away,
    /// and does the escape of [`Scene::escape_rollout`] started at the cycle's end keep the cones? Told
    /// apart: (every cone kept, every hard cone kept) — the rollout goes on past a timed overrun to see
    /// whether the hard cones are kept.
    fn rollout_kept(&self, start: &PathState, a: &Vec3) -> (bool, bool) {
        let Some(s) = self.hold_cycle(start, a) else {
            return (false, false);
        };
        let (timed, hard) = self.rollout_run(&s, 0.0, false);
        (timed.is_none() && hard.is_none(), hard.is_none())
    }

    /// The state after holding `a` over one avoidance cycle from `start`; `None` if a hard cone comes
    /// closer than `keep_margin` on the way.
    fn hold_cycle(&self, start: &PathState, a: &Vec3) -> Option<PathState> {
        let mut s = *start;
        for _ in 0..AVOID_PERIOD_CYCLES {
            s = self.step(&s, a);
            if self
                .active
                .iter()
                .any(|c| !c.timed && !self.keeps(c, &s, false))
            {
                return None;
            }
        }
        Some(s)
    }

    /// Verify a Clear or Circulate candidate (the safety structure of the module docs): held over one
    /// avoidance cycle at 125 ms steps, every sample keeps every constraint ([`Scene::keeps`]), no
    /// constraint is imminent at the cycle's end, and the escape rollout from there keeps the cones with
    /// [`ACCEPT_MARGIN`] of each timed budget to spare. Returns the state at the cycle's end, or the
    /// index (in `active`) of the first constraint that fails.
    fn verify_candidate(&self, start: &PathState, a: &Vec3) -> Result<PathState, usize> {
        let mut s = *start;
        for k in 0..AVOID_PERIOD_CYCLES {
            s = self.step(&s, a);
            let end = k + 1 == AVOID_PERIOD_CYCLES;
            for (j, c) in self.active.iter().enumerate() {
                if !self.keeps(c, &s, end) {
                    return Err(j);
                }
            }
        }
        if let Some(&j) = self.imminent(&s).first() {
            return Err(j);
        }
        if let Some(j) = self.escape_rollout(&s, ACCEPT_MARGIN) {
            return Err(j);
        }
        Ok(s)
    }
}

/// Share of each timed cone's limit the escape rollout from a Clear or Circulate candidate's end must
/// leave unused for the candidate to be accepted (see `Scene::verify_candidate`).
pub const ACCEPT_MARGIN: f64 = 0.1;

/// How many of the best ranked candidates of [`Scene::escape_search`]'s wide search are verified by
/// [`Scene::rollout_kept`], best first.
pub const ROLLOUT_VERIFIED: usize = 6;

/// How many of the nearest constraints' escape axes are also tried in pairs by [`Scene::escape_search`].
pub const ESCAPE_PAIRS: usize = 4;

/// What [`Scene::score_cycle`] found of a candidate: the hard score (rad) and the timed score (s); each is
/// met when it is not negative.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleScore {
    pub hard: f64,
    pub timed: f64,
}

impl CycleScore {
    pub fn feasible(&self) -> bool {
        self.hard >= 0.0 && self.timed >= 0.0
    }
    /// Ordering key, larger is better: the hard shortfall, then the timed shortfall, then the hard score.
    fn rank(&self) -> (f64, f64, f64) {
        (self.hard.min(0.0), self.timed.min(0.0), self.hard)
    }
}

/// Result of the goal iteration (SPEC §5.2).
#[derive(Debug, Clone, Copy)]
pub struct Goal {
    pub r: Rot,
    /// Goal rate, body axes of the goal attitude.
    pub w: Vec3,
    pub compliant: bool,
    pub iterations: usize,
    /// Length of the route beyond this attitude when it is a waypoint, rad (0 for the goal itself):
    /// the approach law brakes for the end of the route, not for each waypoint.
    pub beyond: f64,
}

/// SPEC §5.2: start at ACM's attitude; while some considered constraint is violated, rotate the goal about
/// that constraint's escape axis so its body vector lands `margin` outside the cone, the short way about
/// +λ unless that pushes an already adjusted body vector back into its cone, then the long way about −λ.
/// At most as many iterations as constraints considered.
pub(crate) fn goal_iteration(
    cons: &[(Geo, bool)],
    r_acm: &Rot,
    w_acm: &Vec3,
    tau: f64,
    margin: f64,
) -> Goal {
    let considered: HVec<&Geo, MAX_CONSTRAINTS> =
        cons.iter().filter(|(_, on)| *on).map(|(g, _)| g).collect();
    let mut g = *r_acm;
    let mut adjusted: HVec<usize, MAX_CONSTRAINTS> = HVec::new();
    let violated = |g: &Rot, i: usize| -> Option<f64> {
        let geo = considered[i];
        let th = geo.theta(g, tau);
        (th < geo.half_angle + margin * 0.5).then_some(geo.half_angle + margin - th)
    };
    let mut iterations = 0;
    for _ in 0..considered.len() {
        // the most violated considered constraint
        let worst = (0..considered.len())
            .filter_map(|i| violated(&g, i).map(|d| (i, d)))
            .fold(None, |acc: Option<(usize, f64)>, x| match acc {
                Some(a) if a.1 >= x.1 => Some(a),
                _ => Some(x),
            });
        let Some((i, _)) = worst else { break };
        iterations += 1;
        let geo = considered[i];
        let e = geo.eval(&g, &Vec3::zeros(), tau);
        let short = g * exp_rot(&(e.lambda * (geo.half_angle + margin - e.theta)));
        let long = g * exp_rot(&(-e.lambda * (geo.half_angle + margin + e.theta)));
        let pushes_back = |cand: &Rot| adjusted.iter().any(|&j| violated(cand, j).is_some());
        g = if !pushes_back(&short) || pushes_back(&long) {
            short
        } else {
            long
        };
        if !adjusted.contains(&i) {
            let _ = adjusted.push(i);
        }
    }
    let compliant = (0..considered.len()).all(|i| violated(&g, i).is_none());
    Goal {
        r: g,
        w: if adjusted.is_empty() {
            *w_acm
        } else {
            Vec3::zeros()
        },
        compliant,
        iterations,
        beyond: 0.0,
    }
}

/// SPEC §5.6: the acceleration that takes rate `w` to `w_p` in one cycle `dt`, shortened when outside
/// the ellipsoid by scaling `w_p` (keeping its direction) until the acceleration lands on the surface;
/// when no such scale exists, the acceleration itself is shortened onto the surface.
pub fn accel_command(w_p: &Vec3, w: &Vec3, dt: f64, accel: &Ellipsoid) -> Vec3 {
    let a = (w_p - w) / dt;
    if accel.contains(&a) {
        return a;
    }
    match accel.max_scale(&(w_p / dt), &(-w / dt), 0.0, 1.0) {
        Some(s) => accel.limit(&((w_p * s - w) / dt)),
        None => accel.limit(&a),
    }
}

/// The approach law of SPEC §5.5 toward goal `g`: `ω_p = ω_g + K·vec(q_g ⊗ q*)` near the goal; far from
/// it, the largest rate toward it that can still be braked to a stop at the goal. Limited to the rate
/// ellipsoid. With `approach_gain` G > 0 ([design], the final approach) the relative speed near the goal
/// is at least `G·φ`: the paper's law alone leaves an exponential tail of time constant 2/K (40 s at
/// K = 0.05 1/s) down to the merge's 0.2 mrad; G at its default damps the discrete loop critically
/// ([`ipc_types::APPROACH_GAIN`]). Returns ω_p and the goal angle.
pub fn approach_rate(
    r: &Rot,
    goal: &Goal,
    p: &CmtParams,
    rate: &Ellipsoid,
    accel: &Ellipsoid,
) -> (Vec3, f64) {
    let e = error_vec(r, &goal.r);
    let phi = attitude_angle(r, &goal.r);
    // goal rate in the current body axes
    let w_g = error_rot(r, &goal.r).transform_vector(&goal.w);
    let n = e.norm();
    let rel = if n > 1e-15 {
        let d = e / n;
        let dist = phi + goal.beyond;
        let speed = (p.k_gain * (n + 0.5 * goal.beyond))
            .max(p.approach_gain * dist)
            .min(rate.max_along(&d))
            .min((accel.max_along(&d) * dist).sqrt());
        d * speed
    } else {
        Vec3::zeros()
    };
    (rate.limit(&(w_g + rel)), phi)
}

/// Circulation orientation for a constraint: +1 when rotating about `c_b − b` moves the body vector
/// toward where the goal attitude puts it, else −1.
fn orientation(geo: &Geo, e: &Eval, r: &Rot, goal: &Rot) -> i32 {
    let v = e.circulation(&geo.b);
    let vel_i = r.transform_vector(&v.cross(&geo.b));
    let b_now = r.transform_vector(&geo.b);
    let b_goal = goal.transform_vector(&geo.b);
    if vel_i.dot(&(b_goal - b_now)) >= 0.0 {
        1
    } else {
        -1
    }
}

/// Are cones `a` and `b` one obstacle for the flow field ([design])? Two cones on the same body vector
/// whose caps overlap, or leave a gap narrower than `a`'s near distance, are passed round as their union:
/// the body vector must circulate both in the same sense about their own axes, or the two flows meet
/// head-on in a cusp of the union and hold it there, 1 mrad from both edges at almost no rate
/// (`a_cone_joining_a_latched_one_on_the_same_body_vector_takes_its_orientation`).
/// `e` is `a` evaluated at `s`.
fn joined(ctx: &Scene, a: &Active, e: &Eval, b: &Active, s: &PathState) -> bool {
    if a.idx == b.idx || (a.geo.b - b.geo.b).norm() > 1e-12 {
        return false;
    }
    let apart = a.geo.c_at(s.tau).angle(&b.geo.c_at(s.tau));
    apart < a.geo.half_angle + b.geo.half_angle + near_distance(ctx, e, &s.w)
}

/// Work area of one computation, for diagnostics and tests.
#[derive(Debug, Clone)]
pub struct Plan {
    pub mode: Mode,
    pub accel: Vec3,
    pub goal: Goal,
    pub goal_error: f64,
    /// Predicted CMT state at the apply time.
    pub start_r: Rot,
    pub start_w: Vec3,
    /// The route followed and what the local laws headed for ([`follow`]).
    pub follow: follow::Follow,
}

/// The avoidance computation (SPEC §5): request in, result out. Deterministic, no state, no I/O.
pub fn avoid(req: &AvoidRequest, seq: u64) -> AvoidResult {
    let plan = plan(req);
    let mut out = AvoidResult {
        header: Header::new(req.header.epoch, seq),
        request_epoch: req.header.epoch,
        apply_epoch: req.apply_epoch,
        ..AvoidResult::default()
    };
    let Some((plan, ctx, start)) = plan else {
        // unusable request: command zero acceleration, flagged by ESCAPE-less CIRCULATE (detection's
        // fallback logic handles the rest); keep the timer
        out.mode = Mode::Circulate.code();
        out.away_s = req.away_s;
        out.route = req.route;
        out.route.event = ipc_types::RouteEvent::None.code();
        return out;
    };
    out.accel = arr(&plan.accel);
    out.mode = plan.mode.code();
    out.goal_q = quat(&plan.goal.r);
    out.goal_w = arr(&plan.goal.w);
    out.goal_compliant = plan.goal.compliant as u32;
    out.goal_error = plan.goal_error;
    // DROP/KEEP timer (SPEC §5.9): time away from the goal, counted only while no route exists or
    // none is known (SPEC §8.5); held while a route is followed
    out.away_s = if plan.goal_error <= req.params.goal_tolerance {
        0.0
    } else if plan.follow.timer_runs() {
        req.away_s + AVOID_PERIOD_S
    } else {
        req.away_s
    };
    out.route = plan.follow.route;
    out.note = Text::new(&plan.follow.note);
    out.demote = (out.away_s >= req.params.drop_timeout_s) as u32;
    // orientation latches: latched at a constraint's first imminence (ACM path, or CMT's own state near
    // the cone), kept until avoidance ends
    let n = (req.n_constraints as usize).min(MAX_CONSTRAINTS);
    let mut lat = [0i32; MAX_CONSTRAINTS];
    for (l, rt) in lat.iter_mut().zip(&req.runtime[..n]) {
        *l = rt.orientation.signum();
    }
    latch(&ctx, &start, &plan.goal.r, &mut lat);
    for (i, o) in lat.iter().enumerate().take(n) {
        out.latches[out.n_latches as usize] = Latch {
            name: req.constraints[i].name,
            orientation: *o,
            _pad: 0,
        };
        out.n_latches += 1;
    }
    out
}

/// Latch the orientation of every constraint not latched in `lat` (by table slot) that latches now: ACM's
/// path imminent for it, or CMT's state within its near distance. Nearest first: a cone joined to one
/// latched already (or earlier in this loop) takes its orientation ([`joined`]), the others that of the
/// way toward `goal`.
fn latch(ctx: &Scene, start: &PathState, goal: &Rot, lat: &mut [i32; MAX_CONSTRAINTS]) {
    let mut now: HVec<(f64, usize, Eval), MAX_CONSTRAINTS> = HVec::new();
    for (j, c) in ctx.active.iter().enumerate() {
        if lat[c.idx] == 0 {
            let e = c.geo.eval(&start.r, &start.w, start.tau);
            let d = e.theta - c.geo.half_angle;
            if c.acm_imminent || d < near_distance(ctx, &e, &start.w) {
                let _ = now.push((d, j, e));
            }
        }
    }
    now.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (_, j, e) in &now {
        let c = &ctx.active[*j];
        let o = ctx
            .active
            .iter()
            .find(|x| lat[x.idx] != 0 && joined(ctx, c, e, x, start))
            .map(|x| lat[x.idx]);
        lat[c.idx] = o.unwrap_or_else(|| orientation(&c.geo, e, &start.r, goal));
    }
}

/// Plan one cycle; `None` if the request is unusable.
pub fn plan(req: &AvoidRequest) -> Option<(Plan, Scene, PathState)> {
    let mut ctx = Scene::from_request(req)?;
    // CMT state at the apply time, predicted with the acceleration in force (SPEC §5.1)
    let mut tacc = [0.0; MAX_CONSTRAINTS];
    for (i, t) in tacc.iter_mut().enumerate() {
        *t = req.runtime[i].tacc_cmt;
    }
    let a_now = v3(&req.cmt.a);
    let mut s = PathState {
        r: rot(&req.cmt.q),
        w: v3(&req.cmt.w),
        tau: 0.0,
        tacc,
    };
    for _ in 0..AVOID_PERIOD_CYCLES {
        s = ctx.step(&s, &a_now);
    }
    let start = s;
    // goal from ACM's command predicted to the apply time
    let (r_acm, w_acm) = propagate_n(
        &rot(&req.acm.q),
        &v3(&req.acm.w),
        &v3(&req.acm.a),
        AVOID_PERIOD_S,
        8,
    );
    let cons: HVec<(Geo, bool), MAX_CONSTRAINTS> = ctx
        .active
        .iter()
        .map(|c| (c.geo, !c.timed || c.acm_imminent))
        .collect();
    let goal = goal_iteration(&cons, &r_acm, &w_acm, start.tau, ctx.p.goal_margin);
    let fol = follow_route(&mut ctx, req, &start, &goal);
    let target = fol.target;
    let phi = attitude_angle(&start.r, &goal.r);
    let (w_p, _) = approach_rate(&start.r, &target, &ctx.p, &ctx.rate, &ctx.accel);
    let dt = AVOID_PERIOD_S;

    let mk = |mode, accel| {
        let mut follow = fol.clone();
        follow::finish(&mut follow.route, mode);
        Plan {
            mode,
            accel,
            goal,
            goal_error: phi,
            start_r: start.r,
            start_w: start.w,
            follow,
        }
    };

    let imminent = ctx.imminent(&start);
    if imminent.is_empty() {
        // Clear: the approach law, if the direct path to the goal is free of nearby cones and the cycle
        // checks out
        let a_clear = accel_command(&w_p, &start.w, dt, &ctx.accel);
        if arc_free(&ctx, &start, &target) && ctx.verify_candidate(&start, &a_clear).is_ok() {
            return Some((mk(Mode::Clear, a_clear), ctx, start));
        }
        // Circulate: follow the flow field at decreasing speeds, then a pure brake
        let speed = w_p.norm().max(1e-6);
        let mut last_fail = None;
        let mut tried: HVec<Vec3, 5> = HVec::new();
        let _ = tried.push(a_clear);
        for f in [1.0, 0.5, 0.25, 0.0] {
            let w_c = flow_rate(&ctx, &start, &target, speed * f, f > 0.0);
            let a = accel_command(&w_c, &start.w, dt, &ctx.accel);
            match ctx.verify_candidate(&start, &a) {
                Ok(_) => return Some((mk(Mode::Circulate, a), ctx, start)),
                Err(j) => last_fail = Some(j),
            }
            let _ = tried.push(a);
        }
        let which: HVec<usize, 1> = last_fail.into_iter().collect();
        let a = ctx.escape_search(&start, &which, &tried);
        return Some((mk(Mode::Escape, a), ctx, start));
    }
    let a = ctx.escape_search(&start, &imminent, &[]);
    Some((mk(Mode::Escape, a), ctx, start))
}

/// The global route ([`follow`]): the local laws head for its next waypoint (or the goal itself),
/// round the cones the way the route goes: while a route is followed, the flow field's orientations
/// are those toward that target, fresh each cycle, instead of the latches (latched toward wherever the
/// goal was at first imminence, they can send Circulate round a cone the other way).
fn follow_route(
    ctx: &mut Scene,
    req: &AvoidRequest,
    start: &PathState,
    goal: &Goal,
) -> follow::Follow {
    let names: HVec<Name, MAX_CONSTRAINTS> = req.constraints
        [..(req.n_constraints as usize).min(MAX_CONSTRAINTS)]
        .iter()
        .map(|e| e.name)
        .collect();
    let fol = follow::update(ctx, start, goal, &req.route, req.header.epoch, &names);
    if fol.following() {
        let mut lat = [0i32; MAX_CONSTRAINTS];
        latch(ctx, start, &fol.target.r, &mut lat);
        for c in ctx.active.iter_mut() {
            c.orientation = lat[c.idx];
        }
    }
    fol
}

/// Is the eigen-axis arc from the state to the goal free of the cones near the state?
fn arc_free(ctx: &Scene, s: &PathState, goal: &Goal) -> bool {
    let e = error_rot(&s.r, &goal.r);
    let phi = e.angle();
    if phi < 1e-9 {
        return true;
    }
    let axis = e.scaled_axis();
    let n = ((phi / 0.01).ceil() as usize).clamp(4, 64);
    for c in &ctx.active {
        if c.timed {
            continue;
        }
        let ev = c.geo.eval(&s.r, &s.w, s.tau);
        if ev.theta - c.geo.half_angle > near_distance(ctx, &ev, &s.w) {
            continue;
        }
        for k in 1..=n {
            let r = s.r * exp_rot(&(axis * (k as f64 / n as f64)));
            if c.geo.theta(&r, s.tau) < c.geo.half_angle + ctx.p.keep_margin {
                return false;
            }
        }
    }
    true
}

/// The flow-field rate of SPEC §5.4: the sum of the nearby constraints' circulation vectors, each signed
/// by its orientation and weighted by the inverse square of the distance from its cone edge, at `speed`;
/// plus (design) a radial term that holds the dominant cone at the follow distance, and pushes out of any
/// cone closer than that. With `tangential == false` only the radial term (a brake toward the edge).
fn flow_rate(ctx: &Scene, s: &PathState, goal: &Goal, speed: f64, tangential: bool) -> Vec3 {
    let mut flow = Vec3::zeros();
    let mut best: Option<(f64, Eval, usize)> = None;
    let mut radial = Vec3::zeros();
    let df = ctx.p.follow_margin;
    let kr = ctx.p.radial_gain;
    for (j, c) in ctx.active.iter().enumerate() {
        let e = c.geo.eval(&s.r, &s.w, s.tau);
        let d = e.theta - c.geo.half_angle;
        if c.timed && d < 0.0 {
            // inside a timed cone by the time rule: it shapes nothing until it must be left
            continue;
        }
        if d > near_distance(ctx, &e, &s.w) && !c.acm_imminent {
            continue;
        }
        let wgt = 1.0 / d.max(1e-4).powi(2);
        let o = if c.orientation != 0 {
            c.orientation
        } else {
            // not latched yet: as it will latch ([`avoid`]'s latches)
            ctx.active
                .iter()
                .find(|x| x.orientation != 0 && joined(ctx, c, &e, x, s))
                .map_or_else(|| orientation(&c.geo, &e, &s.r, &goal.r), |x| x.orientation)
        } as f64;
        flow += e.circulation(&c.geo.b) * (o * wgt);
        if d < df {
            radial += e.lambda * (kr * (df - d));
        }
        if best.as_ref().is_none_or(|b| wgt > b.0) {
            best = Some((wgt, e, j));
        }
    }
    let Some((_, e, j)) = best else {
        // nothing nearby: head for the goal
        let (w_p, _) = approach_rate(&s.r, goal, &ctx.p, &ctx.rate, &ctx.accel);
        return if tangential { w_p } else { Vec3::zeros() };
    };
    let c = &ctx.active[j];
    let d = e.theta - c.geo.half_angle;
    if d > df {
        // approach the follow distance no faster than can be braked with half the smallest acceleration
        let v_in = (ctx.alpha_min * (d - df)).sqrt();
        radial -= e.lambda * (kr * (d - df)).min(v_in);
    }
    let dir = if tangential && flow.norm() > 1e-12 {
        let f = flow.normalize();
        f * speed.min(ctx.rate.max_along(&f))
    } else {
        Vec3::zeros()
    };
    ctx.rate.limit(&(dir + radial))
}

#[cfg(test)]
mod tests;
