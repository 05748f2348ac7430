//! Following the global route ([design]): when to plan it ([`crate::route`]), which waypoint the local
//! laws head for, the progress watch (stalls and mode chatter) and what the DROP/KEEP timer may do.
//! Everything it needs between cycles is in the [`Route`] that travels in the request and the result.

use super::{Goal, PathState, Scene, ACCEPT_MARGIN};
use crate::geom::{time_to_cover, DECEL_SAFETY};
use crate::route::{self, Budget, Cone, Search, Space};
use cmt_math::{attitude_angle, quat, rot, Rot};
use heapless::Vec as HVec;
use ipc_types::{Mode, Name, Route, RouteEvent, RouteStatus, AVOID_PERIOD_CYCLES, MAX_CONSTRAINTS};

/// Route clearance: every leg of a route keeps every cone this far away (less near CMT's state and the
/// goal when they are nearer), rad.
pub const ROUTE_CLEARANCE: f64 = 0.01;

/// Work one search may do, in [`Budget`] units (lattice expansions; each cone a leg check examines
/// counts 1/8); a plan makes at most two searches (around every AVOID cone, around the hard ones).
pub const PLAN_BUDGET: u64 = 40_000;

/// A route through timed cones (within their remaining time) is taken instead of one that keeps them
/// out when it is shorter by this factor.
pub const TIMED_SHORTCUT: f64 = 1.3;

/// A plan may pass a timed cone only when the time it needs inside is at most this share of the time
/// left; the route followed is re-planned once it needs more than all of it (the gap between the two
/// keeps a route planned at the limit from being re-planned the next cycle).
pub const PASS_SHARE: f64 = 0.8;

/// When no route is found at the finest lattice spacing with the route clearance, a search with this
/// share of it looks for the passages narrower than twice the clearance.
pub const NARROW_FACTOR: f64 = 0.25;

/// A waypoint this close to the predicted state counts as reached, rad.
pub const SWITCH_DIST: f64 = 0.005;

/// The route makes progress when what is left of it falls by this much below its least so far, rad
/// (or by [`PROGRESS_FRACTION`] of it, whichever is more).
pub const PROGRESS_MIN: f64 = 0.002;
pub const PROGRESS_FRACTION: f64 = 0.01;

/// No progress for this long while the goal stands still is a stall, s.
pub const STALL_S: f64 = 120.0;

/// Time constant of the chatter count, s, and the count (CLEAR <-> CIRCULATE alternations) that,
/// without progress for [`CHATTER_QUIET_S`], is a stall.
pub const CHATTER_TAU_S: f64 = 30.0;
pub const CHATTER_LIMIT: f64 = 4.0;
pub const CHATTER_QUIET_S: f64 = 30.0;

/// Stalls without progress after which the route is given up (status unknown: the DROP/KEEP timer
/// runs); each replans with a wider clearance.
pub const MAX_STALLS: u32 = 3;

/// A goal that moved less than this since the last cycle stands still for the progress watch, rad.
pub const GOAL_STILL: f64 = 1e-3;

/// A route whose status is no route or unknown is looked for again after this long, s, while the goal
/// or the cones move, or when the search ran out of budget.
pub const RETRY_S: f64 = 60.0;

/// What following the route decided for this cycle.
#[derive(Debug, Clone)]
pub struct Follow {
    pub route: Route,
    /// What the local laws head for: the waypoint followed, or the goal itself.
    pub target: Goal,
    /// The event's text (empty without one).
    pub note: String,
}

impl Follow {
    /// Following a planned route (to a waypoint, or on its last leg to the goal)?
    pub fn following(&self) -> bool {
        self.route.status == RouteStatus::Planned.code()
    }

    /// May the DROP/KEEP timer count? Only where no route exists or none is known (SPEC §8.5).
    pub fn timer_runs(&self) -> bool {
        self.route.status != RouteStatus::Planned.code()
    }
}

fn t_of(epoch: u64) -> f64 {
    epoch as f64 * ipc_types::DETECT_PERIOD_S
}

/// Bit of table slot `idx` in a route's timed-cone masks.
fn bit(idx: usize) -> u32 {
    1 << idx
}

/// Every timed AVOID cone (bits by table slot).
fn timed_mask(ctx: &Scene) -> u32 {
    ctx.active
        .iter()
        .filter(|c| c.timed)
        .fold(0, |m, c| m | bit(c.idx))
}

/// The cones at the state's epoch: every AVOID cone but the timed ones of `passable`.
fn around_all_but(ctx: &Scene, s: &PathState, passable: u32) -> Space {
    let cones: HVec<Cone, MAX_CONSTRAINTS> = ctx
        .active
        .iter()
        .filter(|c| !(c.timed && passable & bit(c.idx) != 0))
        .map(|c| Cone {
            c: c.geo.c_at(s.tau),
            b: c.geo.b,
            half: c.geo.half_angle,
        })
        .collect();
    Space::new(&cones)
}

/// Fingerprint of the cones planned around: slot, body vector, celestial rate, size and type of each
/// (the celestial directions themselves move; the legs are re-checked against them every cycle).
fn fingerprint(ctx: &Scene) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |x: u64| {
        for k in 0..8 {
            h = (h ^ ((x >> (8 * k)) & 0xff)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for c in &ctx.active {
        eat(c.idx as u64);
        for x in [
            c.geo.b.x, c.geo.b.y, c.geo.b.z, c.geo.nu.x, c.geo.nu.y, c.geo.nu.z,
        ] {
            eat(x.to_bits());
        }
        eat(c.geo.half_angle.to_bits());
        eat(c.max_time.to_bits());
    }
    h
}

/// The clearance a route's legs are followed and repaired with, rad.
fn clearance_of(r: &Route) -> f64 {
    if r.narrow != 0 {
        ROUTE_CLEARANCE * NARROW_FACTOR
    } else {
        ROUTE_CLEARANCE
    }
}

/// The waypoint attitudes of a route and its goal.
fn points(r: &Route) -> HVec<Rot, { route::MAX_WAYPOINTS + 1 }> {
    let mut out: HVec<Rot, { route::MAX_WAYPOINTS + 1 }> = r.waypoints[..r.n_waypoints as usize]
        .iter()
        .map(rot)
        .collect();
    let _ = out.push(rot(&r.goal_q));
    out
}

/// A route's points: `start`, the waypoints, `goal`.
fn with_ends(
    start: &Rot,
    waypoints: &[Rot],
    goal: &Rot,
) -> HVec<Rot, { route::MAX_WAYPOINTS + 2 }> {
    core::iter::once(*start)
        .chain(waypoints.iter().copied())
        .chain(core::iter::once(*goal))
        .collect()
}

/// Length of the route from point `from` (an index of [`points`]) to the goal, rad.
fn tail(pts: &[Rot], from: usize) -> f64 {
    pts.windows(2)
        .skip(from)
        .map(|w| attitude_angle(&w[0], &w[1]))
        .sum()
}

/// Do the route's legs from the waypoint followed on still clear the cones (moving celestial vectors,
/// a goal that moved)?
fn still_clear(space: &Space, r: &Route, work: &mut u64) -> bool {
    let c = clearance_of(r);
    points(r)
        .windows(2)
        .skip(r.next as usize)
        .all(|w| space.leg(&w[0], &w[1], c, work))
}

/// This cycle's route: planned, re-planned, advanced or kept (module docs), and the target of the
/// local laws.
pub fn update(
    ctx: &Scene,
    start: &PathState,
    goal: &Goal,
    prev: &Route,
    epoch: u64,
    names: &[Name],
) -> Follow {
    if ctx.p.route_planner == 0.0 {
        // the local laws alone, toward the goal itself, and the DROP/KEEP timer as in the paper
        return Follow {
            route: Route::default(),
            target: *goal,
            note: String::new(),
        };
    }
    let all = around_all_but(ctx, start, 0);
    let hard = around_all_but(ctx, start, timed_mask(ctx));
    let cx = PlanCx {
        ctx,
        start,
        goal,
        all: &all,
        hard: &hard,
        epoch,
        fp: fingerprint(ctx),
        names,
    };
    let mut r = *prev;
    r.event = RouteEvent::None.code();
    r.goal_q = quat(&goal.r);
    let mut note = String::new();
    // what would be left of the route from this state had the goal stood still: the progress watch
    // counts CMT's own progress, not the goal's drift
    let still = left_as_planned(&cx, prev);
    if let Some(why) = cx.replan_reason(prev, &mut r, &mut note) {
        cx.plan(&mut r, 0, &why, &mut note);
    }
    advance(&cx.space_of(&r), start, &mut r);
    let drift = still.map_or(0.0, |l| r.left - l);
    if let Some(why) = stalled(&mut r, epoch, drift, ctx.p.goal_tolerance) {
        cx.after_stall(&mut r, &why, &mut note);
    }
    let target = if r.status == RouteStatus::Planned.code() && r.next < r.n_waypoints {
        Goal {
            r: rot(&r.waypoints[r.next as usize]),
            w: cmt_math::Vec3::zeros(),
            compliant: true,
            iterations: 0,
            beyond: r.tail,
        }
    } else {
        *goal
    };
    Follow {
        route: r,
        target,
        note,
    }
}

/// What would be left of the previous cycle's route, to its own goal, from CMT's state now (`None`
/// without a planned route).
fn left_as_planned(cx: &PlanCx, prev: &Route) -> Option<f64> {
    (prev.status == RouteStatus::Planned.code()).then(|| {
        let mut r = *prev;
        advance(&cx.space_of(prev), cx.start, &mut r);
        r.left
    })
}

/// How far the goal moved since the route's last cycle, rad (0 before the first).
fn goal_moved(prev: &Route, goal: &Goal) -> f64 {
    if prev.status == RouteStatus::None.code() {
        0.0
    } else {
        attitude_angle(&rot(&prev.goal_q), &goal.r)
    }
}

impl PlanCx<'_> {
    /// Why the route must be planned afresh this cycle, if it must: avoidance just engaged, the
    /// constraints changed, a planned route lost its clearance (moving celestial vectors) or the goal
    /// moved off it beyond [`repair`]; no route or none known, and it is time to look again. A goal
    /// that moved along a planned route updates `r` here (cut short, or extended).
    fn replan_reason(&self, prev: &Route, r: &mut Route, note: &mut String) -> Option<String> {
        let moved = goal_moved(prev, self.goal);
        let moving = self.ctx.active.iter().any(|c| c.geo.nu.norm() > 0.0);
        let since_plan = t_of(self.epoch.saturating_sub(prev.planned_epoch));
        match RouteStatus::try_from(prev.status).unwrap_or(RouteStatus::None) {
            RouteStatus::None => Some("avoidance engaged".into()),
            _ if prev.cones != self.fp => Some("the constraints changed".into()),
            RouteStatus::Planned => {
                let space = self.space_of(r);
                let mut work = 0;
                if moving && !still_clear(&space, prev, &mut work) {
                    Some("the route lost its clearance".into())
                } else if moved > 0.0 && !self.follow_goal(&space, r, note) {
                    Some("the goal moved off the route".into())
                } else {
                    self.pass_overruns(r)
                }
            }
            // no route, or none known: looked for again now and then while something moves, or
            // after the search ran out of budget (not after the route was given up for stalls)
            status => (since_plan >= RETRY_S
                && prev.stalls <= MAX_STALLS
                && (status == RouteStatus::Unknown || moving || moved > GOAL_STILL))
                .then(|| "looking again".into()),
        }
    }

    /// The goal moved along a planned route: cut the route short where the new goal is in sight, or
    /// else extend it — so that the side of the cones it was planned on holds while ACM's slew carries
    /// the goal round them — unless a fresh plan is shorter by more than [`KEEP_SIDE`]. `false` when
    /// neither works.
    fn follow_goal(&self, space: &Space, r: &mut Route, note: &mut String) -> bool {
        let mut ext = *r;
        let mut ext_note = String::new();
        match repair(space, self.start, &mut ext, &mut ext_note) {
            Repair::InSight => {
                *r = ext;
                true
            }
            Repair::Extended => {
                let mut fresh = *r;
                let mut fresh_note = String::new();
                self.plan(
                    &mut fresh,
                    0,
                    "the goal moved off the route",
                    &mut fresh_note,
                );
                let planned = fresh.status == RouteStatus::Planned.code();
                let (l_fresh, l_ext) = (
                    length_from(&fresh, self.start),
                    length_from(&ext, self.start),
                );
                if planned && l_fresh * KEEP_SIDE < l_ext {
                    (*r, *note) = (fresh, fresh_note);
                } else {
                    (*r, *note) = (ext, ext_note);
                }
                true
            }
            Repair::Failed => false,
        }
    }

    /// A stall: re-plan with a wider clearance, or, after [`MAX_STALLS`] without progress, give the
    /// route up (no route known: the DROP/KEEP timer runs).
    fn after_stall(&self, r: &mut Route, why: &str, note: &mut String) {
        r.stalls += 1;
        r.event = RouteEvent::Stall.code();
        if r.stalls > MAX_STALLS {
            r.status = RouteStatus::Unknown.code();
            *note = format!(
                "{why}; {MAX_STALLS} re-plans made no progress: no route known, the DROP/KEEP timer runs"
            );
            return;
        }
        let stalls = r.stalls;
        self.plan(r, stalls, why, note);
        r.stalls = stalls;
        r.event = RouteEvent::Stall.code();
        *note = format!("stall: {why}; re-planned: {note}");
        advance(&self.space_of(r), self.start, r);
    }

    /// The cones a planned route was planned around: every AVOID cone but the timed ones it may pass.
    fn space_of(&self, r: &Route) -> Space {
        if r.timed_passable == 0 {
            self.all.clone()
        } else {
            around_all_but(self.ctx, self.start, r.timed_passable)
        }
    }

    /// Does what is left of a route through timed cones (the legs from CMT's state on, after any
    /// repair) still fit each cone's time left? If not, why it is planned afresh.
    fn pass_overruns(&self, r: &Route) -> Option<String> {
        if r.timed_passable == 0 {
            return None;
        }
        let pts = points(r);
        let rest: HVec<Rot, { route::MAX_WAYPOINTS + 2 }> = core::iter::once(self.start.r)
            .chain(pts[r.next as usize..].iter().copied())
            .collect();
        self.timed_fits(&rest, r.timed_passable, 1.0)
            .err()
            .map(|e| format!("the route no longer fits its timed cones: {e}"))
    }
}

/// The goal moved: keep the route up to the first of CMT's state and the waypoints ahead from which the
/// new goal is in sight; or, when it is in sight of none, extend the route from its last waypoint
/// with a route planned from there (so that a goal moving round the cones, as ACM's slew carries it,
/// keeps the route on the side it was planned on). `false` when neither works: plan afresh.
fn repair(space: &Space, start: &PathState, r: &mut Route, note: &mut String) -> Repair {
    let goal = rot(&r.goal_q);
    let mut work = 0;
    let next = r.next as usize;
    let ahead: HVec<Rot, { route::MAX_WAYPOINTS + 1 }> = core::iter::once(start.r)
        .chain(r.waypoints[next..r.n_waypoints as usize].iter().map(rot))
        .collect();
    if let Some(j) = ahead
        .iter()
        .position(|p| space.leg(p, &goal, clearance_of(r), &mut work))
    {
        // in sight of the state (j = 0: straight for the goal) or of waypoint next + j − 1
        r.n_waypoints = (next + j) as u32;
        return Repair::InSight;
    }
    let from = ahead[ahead.len() - 1];
    let mut budget = Budget::new(PLAN_BUDGET);
    let Search::Found(f) = route::find(space, None, &from, &goal, clearance_of(r), &mut budget)
    else {
        return Repair::Failed;
    };
    let n = r.n_waypoints as usize;
    if f.partial || n + f.waypoints.len() > route::MAX_WAYPOINTS {
        return Repair::Failed;
    }
    for (w, q) in r.waypoints[n..].iter_mut().zip(&f.waypoints) {
        *w = quat(q);
    }
    r.n_waypoints += f.waypoints.len() as u32;
    r.work = budget.used.min(u32::MAX as u64) as u32;
    r.event = RouteEvent::Planned.code();
    *note = format!(
        "route extended (the goal moved): {} waypoint(s) added, {:.3} rad from the last, {} work units",
        f.waypoints.len(),
        f.length,
        r.work
    );
    Repair::Extended
}

/// What [`repair`] did.
enum Repair {
    InSight,
    Extended,
    Failed,
}

/// A fresh plan replaces an extended route only when it is shorter by more than this factor (the
/// side of the cones the route was planned on is kept while the goal moves round them).
pub const KEEP_SIDE: f64 = 1.25;

/// Length of a planned route from CMT's state to its goal, rad.
fn length_from(r: &Route, start: &PathState) -> f64 {
    let pts = points(r);
    let k = r.next as usize;
    attitude_angle(&start.r, &pts[k]) + tail(&pts, k)
}

/// Advance the waypoint followed while it is reached, or the point after it is directly visible from
/// the state; and update what is left of the route.
fn advance(space: &Space, start: &PathState, r: &mut Route) {
    if r.status != RouteStatus::Planned.code() {
        r.left = attitude_angle(&start.r, &rot(&r.goal_q));
        r.tail = 0.0;
        return;
    }
    let pts = points(r);
    let mut work = 0;
    while (r.next as usize) < pts.len() - 1 {
        let k = r.next as usize;
        let reached = attitude_angle(&start.r, &pts[k]) < SWITCH_DIST;
        if reached || space.leg(&start.r, &pts[k + 1], clearance_of(r), &mut work) {
            r.next += 1;
        } else {
            break;
        }
    }
    let k = r.next as usize;
    r.tail = tail(&pts, k);
    r.left = attitude_angle(&start.r, &pts[k]) + r.tail;
}

/// The progress watch: a stall is no progress for [`STALL_S`], or mode chatter without progress for
/// [`CHATTER_QUIET_S`], while the goal is more than `reached` (the goal tolerance) away. Progress is
/// CMT's own: the least route left so far moves with `drift`, what the goal's motion (and the
/// route's repair that follows it) added to the route this cycle, so a CMT held at the cones' edges
/// while ACM's slew carries the goal on is seen stalled, and one that keeps up with a goal running
/// away is not. Returns why, and resets the watch.
fn stalled(r: &mut Route, epoch: u64, drift: f64, reached: f64) -> Option<String> {
    if r.status != RouteStatus::Planned.code() {
        return None;
    }
    r.best_left += drift;
    let fresh = r.event == RouteEvent::Planned.code() || r.best_epoch == 0;
    if fresh || r.left <= reached {
        r.best_left = r.left;
        r.best_epoch = epoch;
        return None;
    }
    if r.left < r.best_left - PROGRESS_MIN.max(PROGRESS_FRACTION * r.best_left) {
        r.best_left = r.left;
        r.best_epoch = epoch;
        r.stalls = 0;
        return None;
    }
    let quiet = t_of(epoch.saturating_sub(r.best_epoch));
    let why = if quiet >= STALL_S {
        format!(
            "no progress for {quiet:.0} s ({:.4} rad of route left, least {:.4})",
            r.left, r.best_left
        )
    } else if r.chatter >= CHATTER_LIMIT && quiet >= CHATTER_QUIET_S {
        format!(
            "modes chatter ({:.1} CLEAR/CIRCULATE alternations in {CHATTER_TAU_S} s) without progress for {quiet:.0} s",
            r.chatter
        )
    } else {
        return None;
    };
    r.best_left = r.left;
    r.best_epoch = epoch;
    r.chatter = 0.0;
    Some(why)
}

/// What planning needs besides the route it writes.
struct PlanCx<'a> {
    ctx: &'a Scene,
    start: &'a PathState,
    goal: &'a Goal,
    all: &'a Space,
    hard: &'a Space,
    epoch: u64,
    fp: u64,
    names: &'a [Name],
}

impl PlanCx<'_> {
    /// Plan a route into `r` ([`PlanCx::search`]) and say what came of it in `note`: the route, the
    /// proof that none exists, or "unknown". `stalls` widens the clearance.
    fn plan(&self, r: &mut Route, stalls: u32, why: &str, note: &mut String) {
        let c = ROUTE_CLEARANCE * (1 + 2 * stalls) as f64;
        let mut budget = Budget::new(PLAN_BUDGET);
        *r = Route {
            goal_q: quat(&self.goal.r),
            planned_epoch: self.epoch,
            cones: self.fp,
            last_mode: r.last_mode,
            chatter: r.chatter,
            ..Route::default()
        };
        note.clear();
        let (first, outcome) = self.search(r, c, &mut budget, note);
        match outcome {
            Search::Found(f) => self.record_route(r, &f, why, &budget, note),
            _ => self.record_none(r, &first, why, &mut budget, note),
        }
    }

    /// The searches of a plan ([`crate::route::find`]): around every AVOID cone; around the hard cones
    /// alone, taken when the former fails or is longer by [`TIMED_SHORTCUT`] and the time it spends
    /// in each timed cone fits [`PASS_SHARE`] of what is left of that cone's limit
    /// ([`PlanCx::timed_fits`], its verdict in `note` when it does not); failing both at the finest
    /// spacing, around every cone with [`NARROW_FACTOR`] of the clearance. Returns the first search's
    /// outcome and the plan's; sets the route's timed mask and narrow flag.
    fn search(
        &self,
        r: &mut Route,
        c: f64,
        budget: &mut Budget,
        note: &mut String,
    ) -> (Search, Search) {
        let (s, g) = (&self.start.r, &self.goal.r);
        let first = route::find(self.all, Some(self.hard), s, g, c, budget);
        let mut outcome = first.clone();
        let timed = timed_mask(self.ctx);
        if !matches!(first, Search::NoRoute(_)) && timed != 0 {
            let mut b2 = Budget::new(PLAN_BUDGET);
            if let Search::Found(f) = route::find(self.hard, None, s, g, c, &mut b2) {
                let better = match &first {
                    Search::Found(f1) => f.length * TIMED_SHORTCUT < f1.length,
                    _ => true,
                };
                if better {
                    match self.timed_fits(&with_ends(s, &f.waypoints, g), timed, PASS_SHARE) {
                        Ok(()) => {
                            r.timed_passable = timed;
                            outcome = Search::Found(f);
                        }
                        Err(e) => *note = e,
                    }
                }
            }
            budget.used += b2.used;
        }
        if matches!(outcome, Search::Exhausted) {
            // a passage narrower than twice the clearance is invisible to the lattice: look for it
            // with a narrower one
            let mut b3 = Budget::new(PLAN_BUDGET);
            let narrow = route::find(self.all, None, s, g, c * NARROW_FACTOR, &mut b3);
            budget.used += b3.used;
            if matches!(narrow, Search::Found(_)) {
                r.narrow = 1;
                outcome = narrow;
            }
        }
        (first, outcome)
    }

    /// A route found: into `r`, and its event's text.
    fn record_route(
        &self,
        r: &mut Route,
        f: &route::Found,
        why: &str,
        budget: &Budget,
        note: &mut String,
    ) {
        r.work = budget.used.min(u32::MAX as u64) as u32;
        r.status = RouteStatus::Planned.code();
        r.event = RouteEvent::Planned.code();
        r.n_waypoints = f.waypoints.len() as u32;
        for (w, q) in r.waypoints.iter_mut().zip(&f.waypoints) {
            *w = quat(q);
        }
        r.level = f.level.map_or(0, |l| l as u32 + 1);
        let kept = if f.partial {
            " to the last one kept"
        } else {
            ""
        };
        let how = if r.timed_passable != 0 {
            ", through timed cones within their time"
        } else if r.narrow != 0 {
            ", with the narrow clearance"
        } else {
            ""
        };
        *note = format!(
            "route planned ({why}): {} waypoint(s), {:.3} rad{kept}{how}, {} work units",
            f.waypoints.len(),
            f.length,
            r.work
        );
    }

    /// No route found: the proof that none exists (tried here when the first search ran out of
    /// budget before it had the proof), or the route is unknown; into `r`, and the event's text
    /// (`note` may hold why a route through timed cones was not taken).
    fn record_none(
        &self,
        r: &mut Route,
        first: &Search,
        why: &str,
        budget: &mut Budget,
        note: &mut String,
    ) {
        let (s, g) = (&self.start.r, &self.goal.r);
        // the proof was tried after the first exhausted level; a search that ran out of budget first
        // has not had it
        let proof = match first {
            Search::NoRoute(b) => Some(*b),
            Search::Exhausted => None,
            _ => {
                let mut work = 0;
                let b = self.hard.no_route(s, g, &mut work);
                budget.used += work / 8;
                b
            }
        };
        r.work = budget.used.min(u32::MAX as u64) as u32;
        if let Some(b) = proof {
            let names = self.names_on(&b);
            r.status = RouteStatus::NoRoute.code();
            r.event = RouteEvent::NoRoute.code();
            *note = format!(
                "no route to the goal exists ({why}): a body vector cannot get from where it points \
                 to where the goal points it without entering {names}; the DROP/KEEP timer runs"
            );
            return;
        }
        r.status = RouteStatus::Unknown.code();
        r.event = RouteEvent::Unknown.code();
        let what = if matches!(first, Search::Exhausted) {
            "no route found at the finest spacing"
        } else {
            "the planning budget ran out"
        };
        let more = if note.is_empty() {
            String::new()
        } else {
            format!("; {note}")
        };
        *note = format!(
            "route unknown ({why}): {what}{more}; the local laws as before, the DROP/KEEP timer runs"
        );
    }

    fn name(&self, idx: usize) -> &str {
        self.names.get(idx).map_or("?", |n| n.as_str())
    }

    /// Does a route through the points `pts` spend in each timed cone of `passable` no more than `share`
    /// of what is left of its limit, less the acceptance share and `timed_margin_s`? The time inside is
    /// the length of the route inside the cone (sampled every 5 mrad) covered from rest at the smallest
    /// acceleration, up to the smallest rate; the accumulator is taken as it is now (no credit back
    /// while outside).
    fn timed_fits(&self, pts: &[Rot], passable: u32, share: f64) -> Result<(), String> {
        let (ctx, start) = (self.ctx, self.start);
        let alpha = ctx.alpha_min * DECEL_SAFETY;
        let w_max = ctx.rate.min_axis();
        for c in ctx
            .active
            .iter()
            .filter(|c| c.timed && passable & bit(c.idx) != 0)
        {
            let mut inside = 0.0;
            for w in pts.windows(2) {
                let (phi, u) = route::axis_angle(&cmt_math::error_rot(&w[0], &w[1]));
                let n = (phi / 0.005).ceil().max(1.0) as usize;
                for k in 0..n {
                    let r = w[0] * cmt_math::exp_rot(&(u * (phi * (k as f64 + 0.5) / n as f64)));
                    if c.geo.theta(&r, start.tau) < c.geo.half_angle {
                        inside += phi / n as f64;
                    }
                }
            }
            if inside == 0.0 {
                continue;
            }
            let need = time_to_cover(inside, 0.0, alpha, w_max);
            let left = share
                * ((c.max_time - start.tacc[c.idx]) * (1.0 - ACCEPT_MARGIN) - ctx.p.timed_margin_s);
            if need > left {
                return Err(format!(
                    "a route through timed cone {} would spend about {need:.0} s inside, with {left:.0} s to spare",
                    self.name(c.idx)
                ));
            }
        }
        Ok(())
    }

    /// The names of the hard cones on body vector `b`, for the event.
    fn names_on(&self, b: &cmt_math::Vec3) -> String {
        let names: Vec<&str> = self
            .ctx
            .active
            .iter()
            .filter(|x| !x.timed && (x.geo.b - b).norm() < 1e-12)
            .map(|x| self.name(x.idx))
            .collect();
        names.join(", ")
    }
}

/// After the mode is chosen: the chatter count (CLEAR <-> CIRCULATE alternations, decaying) and the
/// last mode.
pub fn finish(r: &mut Route, mode: Mode) {
    let decay = (-(AVOID_PERIOD_CYCLES as f64 * ipc_types::DETECT_PERIOD_S) / CHATTER_TAU_S).exp();
    let swap = |m: u32| m == Mode::Clear.code() || m == Mode::Circulate.code();
    let alternated = swap(r.last_mode) && swap(mode.code()) && r.last_mode != mode.code();
    r.chatter = r.chatter * decay + if alternated { 1.0 } else { 0.0 };
    r.last_mode = mode.code();
}

#[cfg(test)]
mod tests {
    use super::*;

    const CYCLE: u64 = AVOID_PERIOD_CYCLES;

    fn planned(left: f64, at: u64) -> Route {
        Route {
            status: RouteStatus::Planned.code(),
            left,
            best_left: left,
            best_epoch: at,
            ..Route::default()
        }
    }

    #[test]
    fn no_progress_for_the_window_is_a_stall_and_progress_resets_the_watch() {
        let window = (STALL_S / 2.0) as u64; // avoidance cycles in STALL_S
        let mut r = planned(1.0, CYCLE);
        for k in 2..=window {
            assert!(stalled(&mut r, k * CYCLE, 0.0, 1e-3).is_none(), "cycle {k}");
        }
        assert!(stalled(&mut r, (window + 1) * CYCLE, 0.0, 1e-3).is_some());
        // the watch restarted there; steady progress never stalls
        let mut r = planned(1.0, CYCLE);
        for k in 2..=3 * window {
            r.left = 1.0 - 0.01 * k as f64;
            assert!(stalled(&mut r, k * CYCLE, 0.0, 1e-3).is_none(), "cycle {k}");
        }
        // nor does CMT keeping up with a goal that runs away as fast (ACM's slew): the route left
        // stands still, but CMT covers what the goal's drift adds
        let mut r = planned(1.0, CYCLE);
        for k in 2..=3 * window {
            assert!(
                stalled(&mut r, k * CYCLE, 0.01, 1e-3).is_none(),
                "cycle {k}"
            );
        }
        // nor resting at a goal reached
        let mut r = planned(5e-4, CYCLE);
        for k in 2..=3 * window {
            assert!(stalled(&mut r, k * CYCLE, 0.0, 1e-3).is_none());
        }
    }

    #[test]
    fn a_cmt_held_while_the_goal_drifts_away_is_stalled() {
        // CMT held at the cones' edges while ACM's slew carries the goal on: what is left grows by
        // exactly the drift every cycle; the watch must not take the moving goal for a reason to wait
        let window = (STALL_S / 2.0) as u64;
        let mut r = planned(1.0, CYCLE);
        let mut at = None;
        for k in 2..=2 * window {
            r.left += 0.01;
            if stalled(&mut r, k * CYCLE, 0.01, 1e-3).is_some() {
                at = Some(k);
                break;
            }
        }
        assert_eq!(at, Some(window + 1));
        // a goal drifting toward a CMT that stands still is no progress of CMT's either
        let mut r = planned(1.0, CYCLE);
        let mut at = None;
        for k in 2..=2 * window {
            r.left -= 0.005;
            if stalled(&mut r, k * CYCLE, -0.005, 1e-3).is_some() {
                at = Some(k);
                break;
            }
        }
        assert_eq!(at, Some(window + 1));
    }

    // --- timed passes: the geometry is one 0.4 rad timed cone K (table slot 0) about inertial
    // (cos 0.5, sin 0.5, 0); the body vector is body x, and attitude θ is the rotation by θ about z.
    // CMT starts inside K at θ = 0.2, the goal is at θ = 1.2: straight through K is 1.0 rad, round
    // it more than 1.3 times that, so a plan passes K when its time allows.

    use crate::avoid::tests::{ctx_of, geo};
    use crate::geom::Geo;
    use cmt_math::Vec3;

    const K_TIME: f64 = 600.0;
    const GAP_WIDE_DEG: f64 = 90.0;
    const GAP_NARROW_DEG: f64 = 72.0;

    fn about_z(th: f64) -> Rot {
        cmt_math::exp_rot(&(Vec3::z() * th))
    }

    fn timed_ctx() -> Scene {
        let c = Vec3::new(0.5f64.cos(), 0.5f64.sin(), 0.0);
        ctx_of(&[(geo(c, Vec3::x(), 0.4), K_TIME)])
    }

    /// A goal at rest at attitude `r`.
    fn goal_at(r: Rot) -> Goal {
        Goal {
            r,
            w: Vec3::zeros(),
            compliant: true,
            iterations: 0,
            beyond: 0.0,
        }
    }

    fn inside_k(tacc: f64) -> PathState {
        let mut t = [0.0; MAX_CONSTRAINTS];
        t[0] = tacc;
        PathState {
            r: about_z(0.2),
            w: cmt_math::Vec3::zeros(),
            tau: 0.0,
            tacc: t,
        }
    }

    fn goal_beyond_k() -> Goal {
        goal_at(about_z(1.2))
    }

    fn names() -> [Name; 1] {
        [Name::new("K").unwrap()]
    }

    /// Least clearance of K along a route from `s`, sampled every milliradian.
    fn least_k_clearance(r: &Route, s: &PathState) -> f64 {
        let ctx = timed_ctx();
        let k = &ctx.active[0].geo;
        let mut pts = vec![s.r];
        pts.extend(points(r).iter().copied());
        let mut least = f64::INFINITY;
        for w in pts.windows(2) {
            let n = (attitude_angle(&w[0], &w[1]) / 1e-3).ceil().max(1.0) as usize;
            for i in 0..=n {
                let (phi, u) = route::axis_angle(&cmt_math::error_rot(&w[0], &w[1]));
                let p = w[0] * cmt_math::exp_rot(&(u * (phi * i as f64 / n as f64)));
                least = least.min(k.theta(&p, 0.0) - k.half_angle);
            }
        }
        least
    }

    #[test]
    fn a_pass_that_no_longer_fits_the_time_left_is_planned_afresh() {
        let ctx = timed_ctx();
        let follow = |s: &PathState, prev: &Route, epoch: u64| {
            update(&ctx, s, &goal_beyond_k(), prev, epoch, &names())
        };
        let fresh = inside_k(0.0);
        let first = follow(&fresh, &Route::default(), CYCLE);
        assert_eq!(first.route.timed_passable, 1, "{}", first.note);
        // the same state with K's time nearly spent: what is left of the pass does not fit
        let spent = inside_k(K_TIME - 5.0);
        let next = follow(&spent, &first.route, 2 * CYCLE);
        assert!(next.note.contains("no longer fits"), "{}", next.note);
        assert_eq!(next.route.timed_passable, 0, "{}", next.note);
        assert_eq!(
            next.route.status,
            RouteStatus::Planned.code(),
            "{}",
            next.note
        );
        // the first route went through K; the new one leaves it the short way and goes round
        assert!(least_k_clearance(&first.route, &fresh) < -0.3);
        let depth = timed_ctx().active[0].geo.theta(&spent.r, 0.0) - 0.4;
        assert!(least_k_clearance(&next.route, &spent) >= depth - route::LEG_EPS - 1e-9);
        // a plan takes a pass only within PASS_SHARE of the time left: with the time the pass
        // needs between that share and all of it, a fresh plan keeps K out, a route already
        // passing it goes on
        let need = {
            let pts = with_ends(&fresh.r, &[], &goal_beyond_k().r);
            let cx_all = around_all_but(&ctx, &fresh, 0);
            let cx_hard = around_all_but(&ctx, &fresh, timed_mask(&ctx));
            let cx = PlanCx {
                ctx: &ctx,
                start: &fresh,
                goal: &goal_beyond_k(),
                all: &cx_all,
                hard: &cx_hard,
                epoch: CYCLE,
                fp: fingerprint(&ctx),
                names: &names(),
            };
            // the smallest accumulator at which the straight pass no longer fits all of the time left
            let (mut lo, mut hi) = (0.0, K_TIME);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                let st = inside_k(mid);
                let cx = PlanCx { start: &st, ..cx };
                if cx.timed_fits(&pts, 1, 1.0).is_ok() {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            K_TIME - lo
        };
        let between = inside_k(K_TIME - need / (0.5 * (1.0 + PASS_SHARE)));
        let kept = follow(&between, &first.route, 2 * CYCLE);
        assert_eq!(kept.route.timed_passable, 1, "{}", kept.note);
        assert_eq!(kept.route.event, RouteEvent::None.code(), "{}", kept.note);
        let planned = follow(&between, &Route::default(), CYCLE);
        assert_eq!(planned.route.timed_passable, 0, "{}", planned.note);
    }

    /// Six hard 9.2° cones about inertial x, 17.2° from it: neighbours overlap, but for a gap of
    /// `gap_deg` of arc between the last and the first. Body vector x; the goal points it at x. The
    /// widest gap the route clearance misses is about 72° (scanned in 4° steps: 72° only with the
    /// narrow clearance, 64–68° with neither, 60° proved closed).
    fn ring_with_gap(gap_deg: f64) -> Scene {
        let d = std::f64::consts::PI / 180.0;
        let (radius, half) = (0.3, 0.16);
        let step = (360.0 - gap_deg) / 5.0;
        let cones: Vec<(Geo, f64)> = (0..6)
            .map(|k| {
                let turn = cmt_math::exp_rot(&(Vec3::x() * (k as f64 * step * d)));
                let mut g = geo(
                    turn * (cmt_math::exp_rot(&(Vec3::z() * radius)) * Vec3::x()),
                    Vec3::x(),
                    half,
                );
                // turning very slowly about the ring's axis: the legs are re-checked every
                // cycle, as for any moving cone
                g.nu = Vec3::x() * 1e-9;
                (g, 0.0)
            })
            .collect();
        ctx_of(&cones)
    }

    #[test]
    fn a_passage_too_narrow_for_the_route_clearance_is_found_with_the_narrow_one() {
        let names: Vec<Name> = (0..6)
            .map(|k| Name::new(&format!("R{k}")).unwrap())
            .collect();
        let goal = goal_at(Rot::identity());
        // body x from 40° away, on the side of the gap
        let start = PathState {
            r: cmt_math::exp_rot(&(Vec3::new(0.0, 0.3, -1.0).normalize() * 0.7)),
            w: Vec3::zeros(),
            tau: 0.0,
            tacc: [0.0; MAX_CONSTRAINTS],
        };
        let plan = |gap: f64| {
            let ctx = ring_with_gap(gap);
            update(&ctx, &start, &goal, &Route::default(), CYCLE, &names)
        };
        let wide = plan(GAP_WIDE_DEG);
        assert_eq!(
            wide.route.status,
            RouteStatus::Planned.code(),
            "{}",
            wide.note
        );
        assert_eq!(wide.route.narrow, 0, "{}", wide.note);
        let narrow = plan(GAP_NARROW_DEG);
        assert_eq!(
            narrow.route.status,
            RouteStatus::Planned.code(),
            "{}",
            narrow.note
        );
        assert_eq!(narrow.route.narrow, 1, "{}", narrow.note);
        // its legs keep every cone at least the narrow clearance away (the leg check's threshold)
        let ctx = ring_with_gap(GAP_NARROW_DEG);
        let space = around_all_but(&ctx, &start, 0);
        let mut pts = vec![start.r];
        pts.extend(points(&narrow.route).iter().copied());
        let mut work = 0;
        for w in pts.windows(2) {
            assert!(space.leg(&w[0], &w[1], ROUTE_CLEARANCE * NARROW_FACTOR, &mut work));
        }
        // and the next cycle follows it rather than re-planning
        let next = update(&ctx, &start, &goal, &narrow.route, 2 * CYCLE, &names);
        assert_eq!(next.route.event, RouteEvent::None.code(), "{}", next.note);
    }

    #[test]
    fn clear_circulate_chatter_without_progress_is_a_stall_sooner() {
        let mut r = planned(1.0, CYCLE);
        let quiet = (CHATTER_QUIET_S / 2.0) as u64;
        let mut stall_at = None;
        for k in 2..=quiet + 5 {
            finish(
                &mut r,
                if k % 2 == 0 {
                    Mode::Clear
                } else {
                    Mode::Circulate
                },
            );
            if stalled(&mut r, k * CYCLE, 0.0, 1e-3).is_some() {
                stall_at = Some(k);
                break;
            }
        }
        let k = stall_at.expect("no stall");
        assert!(
            k > quiet && (k as f64) * 2.0 < STALL_S,
            "stall at cycle {k}"
        );
        // Escape between them is not the alternation watched
        let mut r = planned(1.0, CYCLE);
        for k in 2..=quiet + 5 {
            finish(
                &mut r,
                if k % 2 == 0 {
                    Mode::Escape
                } else {
                    Mode::Circulate
                },
            );
        }
        assert!(r.chatter < CHATTER_LIMIT, "{}", r.chatter);
    }
}
