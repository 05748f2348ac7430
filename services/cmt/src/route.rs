//! The global route planner of the avoidance task ([design], SPEC §8.5): a route from CMT's attitude to
//! its goal that keeps every cone of a [`Space`] out, as a few waypoint attitudes joined by eigen-axis
//! arcs ("legs"), or the proof that none exists.
//!
//! **What is searched.** The cones depend only on where each protected body vector points, so the
//! free space is a region of SO(3). It is searched on a lattice of rotation vectors about the goal
//! ([`Lattice`]: node `v` is the attitude `goal · exp(v)`, `|v| ≤ π` plus a thin shell, the boundary
//! wrapped to its antipode), coarse to fine ([`LEVELS`]: spacings π/8 to π/64), by bidirectional
//! weighted A* ([`search_level`]: one search from each end, expanded in turn, each with the geodesic
//! distance to the other end as heuristic). Once a level finds a path, the finer ones are searched
//! too while the budget lasts, and the shortest route kept: a coarse lattice finds a way round early
//! but zigzags, or goes round where a finer one passes between the cones. A node is free when every cone is at least the route
//! clearance `c` away; an edge of length `L` (the lattice step, an upper bound of its attitude angle)
//! joins two free nodes whose clearances `c_a`, `c_b` satisfy `(c_a + c_b − L)/2 ≥ c` — every point
//! of the eigen-axis arc between them is then at least `c` from every cone, because a separation
//! changes no faster than the attitude turns. So every edge the search takes is free, with no
//! sampling. CMT's state and the goal are joined to the lattice nodes around them by legs checked in
//! closed form ([`Space::leg`]: the least separation of a cone along an arc is exact), the lattice path
//! is shortened to its farthest visible points (string pulling, the same check) and at most
//! [`MAX_WAYPOINTS`] are kept.
//!
//! **What it guarantees.** *Sound*: every leg of a route keeps every cone at least the route clearance
//! away, or, near CMT's state and the goal, what those attitudes themselves keep when less
//! ([`leg_threshold`]: a leg never brings a body vector more than [`LEG_EPS`] closer to a cone than the
//! nearer of its two ends is, and never into a cone both ends are outside). *Resolution-complete*: if
//! a path exists (its ends included) whose clearance is at least `c + 2.2·h` (`h` the finest spacing),
//! every point of it has a lattice node within `√3·h/2`, the nodes nearest to consecutive points are
//! lattice neighbours and their edges pass the test (`√3·h` for a step, `√3·h/2` more across the
//! wrapped boundary), so the search finds a route, within its budget. *No route* is said only on a
//! proof: [`separated`] shows on a sphere grid that some body vector alone cannot get from where CMT
//! points it to where the goal does without entering a cone (an over-approximation of the free
//! directions, so the statement holds for the continuous problem). What is neither found nor disproved
//! within the budget is *unknown*. **Deterministic**: no hash maps, total-order tie-breaks (insertion
//! order), the budget a count of work, not of time.

use cmt_math::{angle_between, error_rot, exp_rot, Rot, Vec3};
use heapless::Vec as HVec;
use ipc_types::MAX_CONSTRAINTS;
use std::collections::BinaryHeap;

/// Most waypoints a route carries between CMT's state and the goal (the goal is not one of them).
pub const MAX_WAYPOINTS: usize = ipc_types::MAX_WAYPOINTS;

/// Lattice spacings of the search, coarse to fine: π/8, π/16, π/32, π/64 rad.
pub const LEVELS: [u32; 4] = [8, 16, 32, 64];

/// Tolerance of the leg check: a leg may bring a body vector this much closer to a cone than the
/// nearer of its ends is, rad (a leg that slides along a cone's edge from a point on it passes; the
/// local laws keep their own margins).
pub const LEG_EPS: f64 = 5e-4;

/// One cone the route keeps out, in the frame the attitudes act on: celestial direction `c`
/// (inertial), protected body vector `b` (body), half-angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cone {
    pub c: Vec3,
    pub b: Vec3,
    pub half: f64,
}

/// The cones of one planning problem, grouped by body vector (each distinct body vector is turned once
/// per attitude).
#[derive(Debug, Clone, Default)]
pub struct Space {
    cones: HVec<Cone, MAX_CONSTRAINTS>,
    /// Distinct body vectors; `body_of[i]` indexes it for cone `i`.
    bodies: HVec<Vec3, MAX_CONSTRAINTS>,
    body_of: HVec<usize, MAX_CONSTRAINTS>,
}

/// Per-cone clearances at one attitude.
pub type Clear = [f64; MAX_CONSTRAINTS];

impl Space {
    pub fn new(cones: &[Cone]) -> Space {
        let mut s = Space::default();
        for c in cones.iter().take(MAX_CONSTRAINTS) {
            let k = match s.bodies.iter().position(|b| (b - c.b).norm() < 1e-12) {
                Some(k) => k,
                None => {
                    let _ = s.bodies.push(c.b);
                    s.bodies.len() - 1
                }
            };
            let _ = s.cones.push(*c);
            let _ = s.body_of.push(k);
        }
        s
    }

    pub fn cones(&self) -> &[Cone] {
        &self.cones
    }

    pub fn is_empty(&self) -> bool {
        self.cones.is_empty()
    }

    /// Separation minus half-angle of every cone at attitude `r` (body-to-inertial), rad.
    pub fn clear_each(&self, r: &Rot) -> Clear {
        let mut p: HVec<Vec3, MAX_CONSTRAINTS> = HVec::new();
        for b in &self.bodies {
            let _ = p.push(r.transform_vector(b));
        }
        let mut out = [f64::INFINITY; MAX_CONSTRAINTS];
        for (i, c) in self.cones.iter().enumerate() {
            // both unit vectors: the cosine's arc cosine (the angle is never near 0 or π where it
            // matters, at a cone's edge)
            out[i] = p[self.body_of[i]].dot(&c.c).clamp(-1.0, 1.0).acos() - c.half;
        }
        out
    }

    /// The least clearance over the cones at `r`, rad (`+∞` without cones).
    pub fn clearance(&self, r: &Rot) -> f64 {
        let e = self.clear_each(r);
        e[..self.cones.len()]
            .iter()
            .fold(f64::INFINITY, |m, x| m.min(*x))
    }

    /// Is the eigen-axis arc from `a` to `b` clear? Each cone must stay at least [`leg_threshold`] of
    /// `min(c, its clearance at a, at b)` away all along; decided exactly per cone by
    /// [`Space::closest_on_arc`]. `work` counts the cones examined.
    pub fn leg(&self, a: &Rot, b: &Rot, c: f64, work: &mut u64) -> bool {
        let (ca, cb) = (self.clear_each(a), self.clear_each(b));
        self.leg_with(a, &ca, b, &cb, c, work)
    }

    /// [`Space::leg`] with the clearances of both ends given (lower bounds serve: they only lower the
    /// thresholds).
    fn leg_with(&self, a: &Rot, ca: &Clear, b: &Rot, cb: &Clear, c: f64, work: &mut u64) -> bool {
        let (phi, u) = axis_angle(&error_rot(a, b));
        (0..self.cones.len()).all(|i| {
            *work += 1;
            self.closest_on_arc(i, a, &u, phi) >= leg_threshold(c.min(ca[i]).min(cb[i]))
        })
    }

    /// The least clearance of cone `i` along the arc `a · exp(u s)`, `s ∈ [0, φ]` (`u` a unit axis in
    /// the body axes of `a`), exactly: the body vector's inertial direction is
    /// `A + B cos s + C sin s`, so its cosine with the celestial direction is `α + R cos(s − s*)`,
    /// largest at `s*` when the arc reaches it, else at an end.
    pub fn closest_on_arc(&self, i: usize, a: &Rot, u: &Vec3, phi: f64) -> f64 {
        let cone = &self.cones[i];
        let c = a.inverse_transform_vector(&cone.c);
        let b = &cone.b;
        let along = u.dot(b);
        let alpha = c.dot(u) * along;
        let beta = c.dot(b) - alpha;
        let gamma = c.dot(&u.cross(b));
        let r = beta.hypot(gamma);
        let f = |s: f64| alpha + beta * s.cos() + gamma * s.sin();
        let peak = gamma.atan2(beta).rem_euclid(2.0 * std::f64::consts::PI);
        let best = if r > 0.0 && peak <= phi {
            alpha + r
        } else {
            f(0.0).max(f(phi))
        };
        best.clamp(-1.0, 1.0).acos() - cone.half
    }
}

/// How close to a cone a leg may come, given `m`, the least of the route clearance and the cone's
/// clearance at the leg's two ends: `m` less [`LEG_EPS`] (at most half of `m` when it is positive, so
/// a leg between two points outside a cone never enters it; an end inside — a timed cone — lets the
/// leg go no deeper than that end by more than [`LEG_EPS`]).
pub fn leg_threshold(m: f64) -> f64 {
    if m > 0.0 {
        m - LEG_EPS.min(0.5 * m)
    } else {
        m - LEG_EPS
    }
}

/// Angle and unit axis of a rotation, the angle in `[0, π]`.
pub fn axis_angle(r: &Rot) -> (f64, Vec3) {
    let q = r.quaternion();
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-15 {
        return (0.0, Vec3::x());
    }
    (2.0 * n.atan2(w), v / n)
}

/// The rotation vector of `r` (angle in `[0, π]`).
pub fn log_rot(r: &Rot) -> Vec3 {
    let (a, u) = axis_angle(r);
    u * a
}

/// One level of the lattice: rotation vectors `h·(i, j, k)` about the goal, with a shell of `√3·h/2`
/// beyond `|v| = π` so that every attitude has a node within `√3·h/2`.
#[derive(Debug, Clone, Copy)]
pub struct Lattice {
    pub h: f64,
    goal: Rot,
}

/// A lattice node's integer coordinates.
type Ijk = [i32; 3];

impl Lattice {
    pub fn new(divisions: u32, goal: Rot) -> Lattice {
        Lattice {
            h: std::f64::consts::PI / divisions as f64,
            goal,
        }
    }

    fn shell(&self) -> f64 {
        std::f64::consts::PI + self.h * 3f64.sqrt() / 2.0
    }

    fn v(&self, n: &Ijk) -> Vec3 {
        Vec3::new(n[0] as f64, n[1] as f64, n[2] as f64) * self.h
    }

    pub fn attitude(&self, n: &Ijk) -> Rot {
        self.goal * exp_rot(&self.v(n))
    }

    fn round(&self, v: &Vec3) -> Ijk {
        [
            (v.x / self.h).round() as i32,
            (v.y / self.h).round() as i32,
            (v.z / self.h).round() as i32,
        ]
    }

    /// Geodesic distance from node `n` to the goal (the heuristic).
    fn distance_to_goal(&self, n: &Ijk) -> f64 {
        let r = self.v(n).norm();
        r.min(2.0 * std::f64::consts::PI - r)
    }

    /// Neighbour of `n` at offset `d`, and an upper bound of the attitude angle between them: the
    /// lattice step (the exponential map does not lengthen paths within the shell); beyond the shell
    /// the point is wrapped to its antipodal rotation vector and rounded, which adds up to `√3·h/2`.
    fn neighbour(&self, n: &Ijk, d: &Ijk) -> (Ijk, f64) {
        let m = [n[0] + d[0], n[1] + d[1], n[2] + d[2]];
        let step = self.h * ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64).sqrt();
        let v = self.v(&m);
        let r = v.norm();
        if r <= self.shell() {
            return (m, step);
        }
        let w = v * (1.0 - 2.0 * std::f64::consts::PI / r);
        (self.round(&w), step + self.h * 3f64.sqrt() / 2.0)
    }

    /// The node nearest to attitude `r` and its neighbours in a 4×4×4 block around it.
    fn around(&self, r: &Rot) -> HVec<Ijk, 64> {
        let v = log_rot(&error_rot(&self.goal, r));
        let base = [
            (v.x / self.h).floor() as i32,
            (v.y / self.h).floor() as i32,
            (v.z / self.h).floor() as i32,
        ];
        let mut out = HVec::new();
        for i in -1..=2 {
            for j in -1..=2 {
                for k in -1..=2 {
                    let n = [base[0] + i, base[1] + j, base[2] + k];
                    if self.v(&n).norm() <= self.shell() {
                        let _ = out.push(n);
                    }
                }
            }
        }
        out
    }
}

/// The 26 lattice offsets, in a fixed order.
fn offsets() -> [Ijk; 26] {
    let mut out = [[0; 3]; 26];
    let mut k = 0;
    for i in -1..=1 {
        for j in -1..=1 {
            for l in -1..=1 {
                if (i, j, l) != (0, 0, 0) {
                    out[k] = [i, j, l];
                    k += 1;
                }
            }
        }
    }
    out
}

/// Weight on the heuristic (weighted A*: a route within this factor of the shortest on the lattice,
/// found with far fewer expansions than the shortest).
pub const HEURISTIC_WEIGHT: f64 = 1.5;

/// The work a search may do, counted ([design]: the budget is a count, so the same inputs always stop
/// at the same point): lattice expansions, and leg checks at 1/8 of a unit per cone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Budget {
    pub limit: u64,
    pub used: u64,
}

impl Budget {
    pub fn new(limit: u64) -> Budget {
        Budget { limit, used: 0 }
    }
    fn spent(&self) -> bool {
        self.used >= self.limit
    }
}

/// What one level's search came to.
#[derive(Debug, Clone, PartialEq)]
pub enum LevelOutcome {
    /// The attitudes of the lattice path, CMT's state and the goal excluded.
    Found(Vec<Rot>),
    /// Every node reachable from one of the two ends was expanded: no route at this spacing and
    /// clearance.
    Exhausted,
    /// The budget ran out first.
    OutOfBudget,
}

/// Side of a bidirectional search: from CMT's state (0) or from the goal (1).
#[derive(Debug, Clone, Copy)]
struct Side {
    g: f64,
    /// Arena index of the predecessor on this side; [`ROOT`] for a node joined to the side's root.
    parent: u32,
    closed: bool,
}

const ROOT: u32 = u32::MAX;

const FRESH: Side = Side {
    g: f64::INFINITY,
    parent: ROOT,
    closed: false,
};

#[derive(Debug, Clone, Copy)]
struct Node {
    ijk: Ijk,
    clr: f64,
    /// Attitude angle to CMT's state (the goal side's heuristic).
    to_start: f64,
    side: [Side; 2],
}

/// The nodes of one level's search: an arena and a dense index over the lattice cube (zeroed
/// lazily by the allocator; 0 means not yet seen).
struct Nodes<'a> {
    lat: Lattice,
    space: &'a Space,
    start: Rot,
    span: i32,
    index: Vec<u32>,
    arena: Vec<Node>,
}

impl<'a> Nodes<'a> {
    fn new(lat: Lattice, space: &'a Space, start: Rot) -> Nodes<'a> {
        let span = (lat.shell() / lat.h).ceil() as i32 + 1;
        let side = (2 * span + 1) as usize;
        Nodes {
            lat,
            space,
            start,
            span,
            index: vec![0; side * side * side],
            arena: Vec::new(),
        }
    }

    fn flat(&self, n: &Ijk) -> usize {
        let side = 2 * self.span + 1;
        let f = |x: i32| (x + self.span).clamp(0, side - 1) as usize;
        (f(n[0]) * side as usize + f(n[1])) * side as usize + f(n[2])
    }

    /// The arena index of node `n`, its clearance evaluated on first sight.
    fn get(&mut self, n: Ijk) -> u32 {
        let k = self.flat(&n);
        if self.index[k] == 0 {
            let r = self.lat.attitude(&n);
            self.arena.push(Node {
                ijk: n,
                clr: self.space.clearance(&r),
                to_start: cmt_math::attitude_angle(&r, &self.start),
                side: [FRESH; 2],
            });
            self.index[k] = self.arena.len() as u32;
        }
        self.index[k] - 1
    }
}

/// The open set of one side: (f bits, insertion count, arena index), smallest first. f ≥ 0, so the
/// bit patterns order as the numbers do; the insertion count breaks ties.
type Open = BinaryHeap<std::cmp::Reverse<(u64, u64, u32)>>;

/// Bidirectional weighted A* on one lattice level between `start` and `goal` with route clearance
/// `c`: one search from each end, expanded in turn, each heading for the other end; they meet at a
/// node both have expanded. A side whose open set empties has expanded every node reachable from its
/// end, so the level is exhausted after at most about twice the smaller of the two components.
pub fn search_level(
    space: &Space,
    start: &Rot,
    goal: &Rot,
    divisions: u32,
    c: f64,
    budget: &mut Budget,
) -> LevelOutcome {
    let lat = Lattice::new(divisions, *goal);
    let mut nodes = Nodes::new(lat, space, *start);
    let roots = [*start, *goal];
    let mut open: [Open; 2] = [BinaryHeap::new(), BinaryHeap::new()];
    let mut seq = 0u64;
    let mut leg_work = 0u64;
    let h = |n: &Node, side: usize| {
        let to = if side == 0 {
            lat.distance_to_goal(&n.ijk)
        } else {
            n.to_start
        };
        n.side[side].g + HEURISTIC_WEIGHT * to
    };
    // each end joins the free nodes around it by exactly checked legs
    for (side, root) in roots.iter().enumerate() {
        let root_clr = space.clear_each(root);
        for ijk in lat.around(root) {
            let i = nodes.get(ijk) as usize;
            let n = nodes.arena[i];
            let r = lat.attitude(&ijk);
            let ok = n.clr >= c
                && space.leg_with(
                    root,
                    &root_clr,
                    &r,
                    &[n.clr; MAX_CONSTRAINTS],
                    c,
                    &mut leg_work,
                );
            let g = cmt_math::attitude_angle(root, &r);
            if ok && g < n.side[side].g {
                nodes.arena[i].side[side].g = g;
                seq += 1;
                let f = h(&nodes.arena[i], side);
                open[side].push(std::cmp::Reverse((f.to_bits(), seq, i as u32)));
            }
        }
    }
    budget.used += leg_work / 8;
    let offs = offsets();
    loop {
        for side in [0, 1] {
            let Some(std::cmp::Reverse((_, _, i))) = open[side].pop() else {
                return LevelOutcome::Exhausted;
            };
            let cur = nodes.arena[i as usize];
            if cur.side[side].closed {
                continue;
            }
            budget.used += 1;
            if budget.spent() {
                return LevelOutcome::OutOfBudget;
            }
            nodes.arena[i as usize].side[side].closed = true;
            if cur.side[1 - side].closed {
                return LevelOutcome::Found(meet(&nodes, i));
            }
            for d in &offs {
                let (m, len) = lat.neighbour(&cur.ijk, d);
                let j = nodes.get(m) as usize;
                let nb = nodes.arena[j];
                let g = cur.side[side].g + len;
                let free = nb.clr >= c && (cur.clr + nb.clr - len) / 2.0 >= c;
                if free && !nb.side[side].closed && g < nb.side[side].g {
                    nodes.arena[j].side[side].g = g;
                    nodes.arena[j].side[side].parent = i;
                    seq += 1;
                    let f = h(&nodes.arena[j], side);
                    open[side].push(std::cmp::Reverse((f.to_bits(), seq, j as u32)));
                }
            }
        }
    }
}

/// The lattice path through the node where the two searches met: from the start's side to it, then
/// on to the goal's side.
fn meet(nodes: &Nodes, at: u32) -> Vec<Rot> {
    let chain = |side: usize| {
        let mut out = Vec::new();
        let mut p = nodes.arena[at as usize].side[side].parent;
        while p != ROOT {
            out.push(p);
            p = nodes.arena[p as usize].side[side].parent;
        }
        out
    };
    let mut ids = chain(0);
    ids.reverse();
    ids.push(at);
    ids.extend(chain(1));
    ids.iter()
        .map(|&k| nodes.lat.attitude(&nodes.arena[k as usize].ijk))
        .collect()
}

/// A route: the waypoints between CMT's state and the goal, at most [`MAX_WAYPOINTS`], and its length.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    pub waypoints: HVec<Rot, MAX_WAYPOINTS>,
    /// Sum of the legs' attitude angles from the state to the goal, rad (to the last waypoint kept
    /// when `partial`).
    pub length: f64,
    /// More waypoints were needed than a route carries: the last kept one does not see the goal.
    pub partial: bool,
    /// Index in [`LEVELS`] of the lattice it was found on (`None`: the goal was directly visible).
    pub level: Option<usize>,
}

/// The outcome of [`find`].
#[derive(Debug, Clone, PartialEq)]
pub enum Search {
    Found(Box<Found>),
    /// Proved: the body vector (body axes) cannot reach its goal direction ([`Space::no_route`]).
    NoRoute(Vec3),
    /// Every level exhausted its reachable nodes: no route with this clearance at the finest spacing.
    Exhausted,
    OutOfBudget,
}

/// Most cells [`separated`] may visit on its first (1°) grid (more than that grid has: that part of the
/// proof always ends); the finer grids have [`REFINE_BUDGET`].
pub const PROOF_BUDGET: u64 = 200_000;

impl Space {
    /// A body vector of this space that provably cannot get from where `from` points it to where
    /// `to` does without entering one of its cones ([`separated`], on that body vector's cones alone).
    pub fn no_route(&self, from: &Rot, to: &Rot, work: &mut u64) -> Option<Vec3> {
        for (k, b) in self.bodies.iter().enumerate() {
            let cones: HVec<Cone, MAX_CONSTRAINTS> = self
                .cones
                .iter()
                .zip(&self.body_of)
                .filter(|(_, &j)| j == k)
                .map(|(c, _)| *c)
                .collect();
            let mut budget = Budget::new(PROOF_BUDGET);
            let (p, q) = (from.transform_vector(b), to.transform_vector(b));
            let proved = separated(&cones, &p, &q, &mut budget) == Some(true);
            *work += budget.used;
            if proved {
                return Some(*b);
            }
        }
        None
    }
}

/// Plan a route from `start` to `goal` with clearance `c` ([module docs](self)): the direct leg, else
/// each lattice level in turn, coarse to fine, each path found string-pulled; from the first level
/// that finds one on, every finer level is searched too, and the shortest route is kept (a level that
/// runs out of budget or finds nothing then ends the search: the route found stands, anytime).
/// Before any route is found, after the first level that exhausts its nodes, the cones of `proof`
/// (the hard ones) are tried for a proof that no route exists ([`Space::no_route`]), which ends the
/// search.
pub fn find(
    space: &Space,
    proof: Option<&Space>,
    start: &Rot,
    goal: &Rot,
    c: f64,
    budget: &mut Budget,
) -> Search {
    let mut work = 0;
    let direct = space.leg(start, goal, c, &mut work);
    budget.used += work / 8;
    if direct {
        return Search::Found(Box::new(Found {
            waypoints: HVec::new(),
            length: cmt_math::attitude_angle(start, goal),
            partial: false,
            level: None,
        }));
    }
    let mut exhausted = true;
    let mut proof = proof;
    let mut best: Option<Box<Found>> = None;
    for (level, &div) in LEVELS.iter().enumerate() {
        match search_level(space, start, goal, div, c, budget) {
            LevelOutcome::Found(path) => {
                let mut f = pull(space, start, goal, &path, c, budget);
                f.level = Some(level);
                if best.as_ref().is_none_or(|b| shorter(&f, b)) {
                    best = Some(Box::new(f));
                }
            }
            // a route found on a coarser level stands: a finer level may only shorten it
            _ if best.is_some() => break,
            LevelOutcome::Exhausted => {
                if let Some(p) = proof.take() {
                    let mut work = 0;
                    let none = p.no_route(start, goal, &mut work);
                    budget.used += work / 8;
                    if let Some(b) = none {
                        return Search::NoRoute(b);
                    }
                }
            }
            LevelOutcome::OutOfBudget => {
                exhausted = false;
                break;
            }
        }
    }
    if let Some(mut f) = best {
        if !f.partial && !f.waypoints.is_empty() {
            tighten(space, start, goal, &mut f, c, budget);
        }
        Search::Found(f)
    } else if exhausted {
        Search::Exhausted
    } else {
        Search::OutOfBudget
    }
}

/// Is route `a` better than `b`? A complete route beats a partial one (which ends at a waypoint that
/// does not see the goal); otherwise the shorter wins.
fn shorter(a: &Found, b: &Found) -> bool {
    (a.partial, a.length) < (b.partial, b.length)
}

/// String pulling: from each chosen point, the farthest point of the lattice path (the goal first)
/// that a checked leg reaches, found by doubling the stride and then halving it. Lattice neighbours
/// always see each other (their arc is clear by the edge test), so this always ends at the goal.
fn pull(
    space: &Space,
    start: &Rot,
    goal: &Rot,
    path: &[Rot],
    c: f64,
    budget: &mut Budget,
) -> Found {
    let mut pts: Vec<Rot> = Vec::with_capacity(path.len() + 2);
    pts.push(*start);
    pts.extend_from_slice(path);
    pts.push(*goal);
    let last = pts.len() - 1;
    let mut work = 0u64;
    let sees =
        |i: usize, j: usize, work: &mut u64| j == i + 1 || space.leg(&pts[i], &pts[j], c, work);
    let mut chosen: Vec<usize> = Vec::new();
    let mut i = 0;
    while i < last {
        let j = if sees(i, last, &mut work) {
            last
        } else {
            // the farthest j seen, by galloping then bisecting (visibility along a path is not monotone,
            // so this is a good choice, not the best; every leg taken is checked)
            let (mut lo, mut stride) = (i + 1, 1);
            while lo + stride < last && sees(i, lo + stride, &mut work) {
                lo += stride;
                stride *= 2;
            }
            let mut hi = (lo + stride).min(last);
            while hi - lo > 1 {
                let mid = (lo + hi) / 2;
                if sees(i, mid, &mut work) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo
        };
        chosen.push(j);
        i = j;
    }
    budget.used += work / 8;
    let mut waypoints = HVec::new();
    let mut length = 0.0;
    let mut prev = 0;
    let mut partial = false;
    for &j in &chosen {
        if j != last && waypoints.push(pts[j]).is_err() {
            partial = true;
            break;
        }
        length += cmt_math::attitude_angle(&pts[prev], &pts[j]);
        prev = j;
    }
    Found {
        waypoints,
        length,
        partial,
        level: None,
    }
}

/// Sweeps of [`tighten`] at most, and the shortening below which a sweep ends it, rad.
pub const TIGHTEN_SWEEPS: usize = 12;
pub const TIGHTEN_GAIN: f64 = 1e-4;

/// Steps of the bisection by which [`tighten`] finds how far a waypoint may slide.
const TIGHTEN_STEPS: u32 = 6;

/// The point a fraction `t` of the way along the eigen-axis arc from `a` to `b`.
fn along(a: &Rot, b: &Rot, t: f64) -> Rot {
    let (phi, u) = axis_angle(&error_rot(a, b));
    a * cmt_math::exp_rot(&(u * (phi * t)))
}

/// Tighten a route as a string is pulled taut ([design]): each waypoint in turn slides toward the
/// midpoint of its neighbours as far as it keeps the clearance `c` and both its legs stay clear
/// (bisection on the fraction of the way), and a waypoint whose neighbours see each other is dropped; sweeps repeat while they
/// shorten the route by [`TIGHTEN_GAIN`]. String pulling leaves the waypoints at lattice nodes, up to
/// half a lattice step off the cones that shape the route; tightened, the legs run along those cones
/// at the clearance `c`. Every leg is checked as in the search, so the route stays sound; the work
/// counts against `budget` (a few hundred units).
fn tighten(space: &Space, start: &Rot, goal: &Rot, f: &mut Found, c: f64, budget: &mut Budget) {
    let mut pts: Vec<Rot> = Vec::with_capacity(f.waypoints.len() + 2);
    pts.push(*start);
    pts.extend(f.waypoints.iter().copied());
    pts.push(*goal);
    let length = |p: &[Rot]| -> f64 {
        p.windows(2)
            .map(|w| cmt_math::attitude_angle(&w[0], &w[1]))
            .sum()
    };
    let mut work = 0u64;
    let mut len = length(&pts);
    for _ in 0..TIGHTEN_SWEEPS {
        let mut i = 1;
        while i + 1 < pts.len() {
            if space.leg(&pts[i - 1], &pts[i + 1], c, &mut work) {
                pts.remove(i);
                continue;
            }
            let mid = along(&pts[i - 1], &pts[i + 1], 0.5);
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..TIGHTEN_STEPS {
                let t = 0.5 * (lo + hi);
                let p = along(&pts[i], &mid, t);
                work += space.cones().len() as u64;
                // a waypoint keeps the clearance itself (legs may come closer only near the ends)
                if space.clearance(&p) >= c
                    && space.leg(&pts[i - 1], &p, c, &mut work)
                    && space.leg(&p, &pts[i + 1], c, &mut work)
                {
                    lo = t;
                } else {
                    hi = t;
                }
            }
            if lo > 0.0 {
                pts[i] = along(&pts[i], &mid, lo);
            }
            i += 1;
        }
        let shorter = length(&pts);
        let gain = len - shorter;
        len = shorter;
        if gain < TIGHTEN_GAIN {
            break;
        }
    }
    budget.used += work / 8;
    f.waypoints = pts[1..pts.len() - 1].iter().copied().collect();
    f.length = len;
}

/// Rows of the sphere grids of [`separated`], coarse to fine: 1°, 0.5°, 0.25° cells.
pub const SPHERE_ROWS: [usize; 3] = [180, 360, 720];

/// Does a body vector, kept out of `cones` (all on that body vector; celestial directions inertial),
/// provably fail to get from inertial direction `from` to `to`? Decided on the grids of
/// [`SPHERE_ROWS`] in turn, coarse to fine, until one separates them ([`separated_on`]): a cell
/// counts as blocked only when all of it is inside one cone, so where overlapping cones wall a region
/// in, the cells straddling their overlap stay open on a coarse grid, and a finer one closes the wall.
/// The first grid may visit what `budget` allows, the finer ones together [`REFINE_BUDGET`] cells more
/// (counted in `budget.used` too). `Some(false)`: connected on every grid; `None`: a budget ran out,
/// or `from` lies in a blocked cell.
///
/// A finer grid can only help where the first one connects the ends through cells that cones cover in
/// part: when the cells wholly outside every cone connect them too (the ends' own cells admitted), a
/// free path is all but certain and the finer grids are not searched.
pub fn separated(cones: &[Cone], from: &Vec3, to: &Vec3, budget: &mut Budget) -> Option<bool> {
    let [first, finer @ ..] = SPHERE_ROWS;
    let grid = SphereGrid::new(first);
    match separated_on(&grid, cones, from, to, Cells::Covered, budget) {
        Some(false) => {}
        other => return other,
    }
    if separated_on(&grid, cones, from, to, Cells::Clear, budget) == Some(false) {
        return Some(false);
    }
    let mut refine = Budget::new(REFINE_BUDGET);
    let mut out = Some(false);
    for rows in finer {
        let grid = SphereGrid::new(rows);
        out = separated_on(&grid, cones, from, to, Cells::Covered, &mut refine);
        if out != Some(false) {
            break;
        }
    }
    budget.used += refine.used;
    out
}

/// Which cells [`separated_on`] counts as blocked.
#[derive(Clone, Copy, PartialEq)]
enum Cells {
    /// Only those wholly inside one cone (the over-approximation of the free directions: a proof).
    Covered,
    /// Every one a cone reaches into, but the ends' own cells (an under-approximation: no proof).
    Clear,
}

/// Cells the finer grids of [`separated`] may visit together: a wall of overlapping cones round a
/// region some 20° across is closed on the 0.25° grid within it (each end's side is explored in turn).
pub const REFINE_BUDGET: u64 = 40_000;

/// [`separated`] on one latitude–longitude grid of `rows` × 2·`rows` cells that over-approximates the free directions: a cell
/// counts as blocked only when its centre is deeper inside some cone than the cell's radius, so every
/// free direction lies in an unblocked cell, and cells touching at a side, a corner or a pole are
/// neighbours, so a continuous free path crosses only unblocked neighbouring cells. If the cells of
/// `from` and `to` are not connected, no path exists: `Some(true)`. `Some(false)`: connected on the
/// grid (no proof either way); `None`: the budget ran out, or `from` lies in a blocked cell. Searched
/// from both ends in turn, so a small enclosed region is proved after exploring only itself.
fn separated_on(
    grid: &SphereGrid,
    cones: &[Cone],
    from: &Vec3,
    to: &Vec3,
    cells: Cells,
    budget: &mut Budget,
) -> Option<bool> {
    let n = grid.len();
    // 0 unknown, 1 free, 2 blocked
    let mut state = vec![0u8; n];
    let (a, b) = (grid.index(from), grid.index(to));
    if cells == Cells::Clear {
        (state[a], state[b]) = (1, 1);
    }
    let free = |i: usize, state: &mut Vec<u8>| -> bool {
        if state[i] == 0 {
            let (p, r) = grid.cell(i);
            let blocked = cones.iter().any(|c| {
                let clear = angle_between(&p, &c.c) - c.half;
                match cells {
                    Cells::Covered => clear <= -r,
                    Cells::Clear => clear < r,
                }
            });
            state[i] = if blocked { 2 } else { 1 };
        }
        state[i] == 1
    };
    if !free(a, &mut state) {
        return None;
    }
    if !free(b, &mut state) {
        return Some(true);
    }
    let mut seen = vec![0u8; n];
    let mut queues = [
        std::collections::VecDeque::new(),
        std::collections::VecDeque::new(),
    ];
    seen[a] |= 1;
    seen[b] |= 2;
    queues[0].push_back(a);
    queues[1].push_back(b);
    let mut nb: Vec<usize> = Vec::new();
    loop {
        for (side, queue) in queues.iter_mut().enumerate() {
            let bit = 1u8 << side;
            let Some(i) = queue.pop_front() else {
                return Some(true);
            };
            budget.used += 1;
            if budget.spent() {
                return None;
            }
            grid.neighbours(i, &mut nb);
            for &j in &nb {
                if seen[j] & bit != 0 || !free(j, &mut state) {
                    continue;
                }
                if seen[j] != 0 {
                    return Some(false);
                }
                seen[j] |= bit;
                queue.push_back(j);
            }
        }
    }
}

/// The latitude–longitude grid of [`separated`]: `rows` bands of colatitude, `2·rows` of longitude,
/// and the two poles as cells of their own (every cell of the first and last band touches its pole).
struct SphereGrid {
    rows: usize,
    cols: usize,
}

impl SphereGrid {
    fn new(rows: usize) -> SphereGrid {
        SphereGrid {
            rows,
            cols: 2 * rows,
        }
    }
    fn len(&self) -> usize {
        self.rows * self.cols + 2
    }
    fn d(&self) -> f64 {
        std::f64::consts::PI / self.rows as f64
    }
    fn index(&self, p: &Vec3) -> usize {
        let p = p.normalize();
        let th = p.z.clamp(-1.0, 1.0).acos();
        let ph = p.y.atan2(p.x).rem_euclid(2.0 * std::f64::consts::PI);
        let r = ((th / self.d()) as usize).min(self.rows - 1);
        let c = ((ph / self.d()) as usize).min(self.cols - 1);
        r * self.cols + c
    }
    /// Centre direction and an upper bound of the angle from it to any point of cell `i`: half the
    /// colatitude band plus half the longitude band at its widest (sin of the colatitude nearest 90°).
    fn cell(&self, i: usize) -> (Vec3, f64) {
        let d = self.d();
        if i >= self.rows * self.cols {
            let z = if i == self.rows * self.cols {
                1.0
            } else {
                -1.0
            };
            return (Vec3::new(0.0, 0.0, z), 0.0);
        }
        let (r, c) = (i / self.cols, i % self.cols);
        let (t0, t1) = (r as f64 * d, (r + 1) as f64 * d);
        let th = t0 + d / 2.0;
        let ph = c as f64 * d + d / 2.0;
        let widest = if t0 <= std::f64::consts::FRAC_PI_2 && t1 >= std::f64::consts::FRAC_PI_2 {
            1.0
        } else {
            t0.sin().max(t1.sin())
        };
        let p = Vec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
        (p, d / 2.0 + widest * d / 2.0 + 1e-9)
    }
    fn neighbours(&self, i: usize, out: &mut Vec<usize>) {
        out.clear();
        let (n, s) = (self.rows * self.cols, self.rows * self.cols + 1);
        if i >= n {
            let r = if i == n { 0 } else { self.rows - 1 };
            out.extend((0..self.cols).map(|c| r * self.cols + c));
            return;
        }
        let (r, c) = ((i / self.cols) as i64, (i % self.cols) as i64);
        for dr in -1..=1i64 {
            for dc in -1..=1i64 {
                let rr = r + dr;
                if (dr, dc) == (0, 0) || rr < 0 || rr >= self.rows as i64 {
                    continue;
                }
                let cc = (c + dc).rem_euclid(self.cols as i64);
                out.push(rr as usize * self.cols + cc as usize);
            }
        }
        if r == 0 {
            out.push(n);
        }
        if r == self.rows as i64 - 1 {
            out.push(s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit(v: [f64; 3]) -> Vec3 {
        Vec3::new(v[0], v[1], v[2]).normalize()
    }

    /// Least clearance of every cone along the arc from `a` to `b`, by dense sampling.
    fn sampled(space: &Space, a: &Rot, b: &Rot, n: usize) -> Clear {
        let (phi, u) = axis_angle(&error_rot(a, b));
        let mut out = [f64::INFINITY; MAX_CONSTRAINTS];
        for k in 0..=n {
            let e = space.clear_each(&(a * exp_rot(&(u * (phi * k as f64 / n as f64)))));
            for i in 0..space.cones().len() {
                out[i] = out[i].min(e[i]);
            }
        }
        out
    }

    /// A ring of `n` cones of half-angle `half` whose centres lie `radius` from `axis`, on body vector
    /// x: it encloses the directions near `axis` when the cones overlap.
    fn ring(axis: Vec3, radius: f64, half: f64, n: usize) -> Vec<Cone> {
        let p = axis.cross(&Vec3::y()).normalize();
        (0..n)
            .map(|k| {
                let turn = exp_rot(&(axis * (2.0 * std::f64::consts::PI * k as f64 / n as f64)));
                let c = turn * (exp_rot(&(p * radius)) * axis);
                Cone {
                    c,
                    b: Vec3::x(),
                    half,
                }
            })
            .collect()
    }

    /// The attitude that points body x at `d` (the shortest rotation from x).
    fn pointing(d: &Vec3) -> Rot {
        Rot::rotation_between(&Vec3::x(), d).unwrap_or_else(Rot::identity)
    }

    #[test]
    fn a_leg_through_a_cone_is_blocked_and_one_round_it_is_clear() {
        let space = Space::new(&[Cone {
            c: Vec3::z(),
            b: Vec3::x(),
            half: 0.3,
        }]);
        let mut work = 0;
        // x from 40° on one side of the cone's axis to 40° on the other, over the pole: blocked
        let a = pointing(&unit([0.77, 0.0, 0.64]));
        let b = pointing(&unit([-0.77, 0.0, 0.64]));
        assert!(!space.leg(&a, &b, 0.01, &mut work));
        // along the equator, 60° from the cone's edge all the way: clear
        let a = pointing(&Vec3::x());
        let b = pointing(&Vec3::y());
        assert!(space.leg(&a, &b, 0.01, &mut work));
        // and clear by less than the route clearance but more than both ends have: still clear
        assert!(space.leg(&a, &b, 2.0, &mut work));
    }

    #[test]
    fn a_goal_enclosed_by_a_ring_of_cones_has_no_route_and_an_open_ring_has_one() {
        // six 9° cones 15° round the goal direction overlap (their centres are 15° apart)
        let goal_dir = Vec3::x();
        let closed = ring(goal_dir, 0.26, 0.157, 6);
        let start = pointing(&unit([0.0, 1.0, 0.3]));
        let goal = pointing(&goal_dir);
        let mut b = Budget::new(PROOF_BUDGET);
        assert_eq!(
            separated(
                &closed,
                &start.transform_vector(&Vec3::x()),
                &goal_dir,
                &mut b
            ),
            Some(true)
        );
        let space = Space::new(&closed);
        let mut budget = Budget::new(400_000);
        let out = find(&space, Some(&space), &start, &goal, 0.01, &mut budget);
        assert_eq!(out, Search::NoRoute(Vec3::x()));
        // one cone fewer leaves a gap of about 16°: a route through it
        let open = &closed[..5];
        let space = Space::new(open);
        let mut budget = Budget::new(400_000);
        let out = find(&space, Some(&space), &start, &goal, 0.01, &mut budget);
        assert!(matches!(out, Search::Found(_)), "{out:?}");
        let mut b = Budget::new(PROOF_BUDGET);
        assert_eq!(
            separated(open, &start.transform_vector(&Vec3::x()), &goal_dir, &mut b),
            Some(false)
        );
    }

    #[test]
    fn a_ring_walled_by_thin_overlaps_is_proved_closed_on_a_finer_grid() {
        // six 7.8° cones round the goal direction, neighbours overlapping by 20 mrad only: on the 1°
        // grid (cells up to 17.5 mrad from their centre) the cells across each overlap are each partly
        // outside both cones, so the wall has holes; on 0.25° it has none
        let goal_dir = Vec3::x();
        let closed = ring(goal_dir, 0.2540, 0.136, 6);
        let start = pointing(&unit([0.0, 1.0, 0.3]));
        let from = start.transform_vector(&Vec3::x());
        let mut b = Budget::new(PROOF_BUDGET);
        let grid = SphereGrid::new(SPHERE_ROWS[0]);
        let coarse = separated_on(&grid, &closed, &from, &goal_dir, Cells::Covered, &mut b);
        assert_eq!(coarse, Some(false));
        let mut b = Budget::new(PROOF_BUDGET);
        assert_eq!(separated(&closed, &from, &goal_dir, &mut b), Some(true));
        let space = Space::new(&closed);
        let mut budget = Budget::new(40_000);
        let out = find(
            &space,
            Some(&space),
            &start,
            &pointing(&goal_dir),
            0.01,
            &mut budget,
        );
        assert_eq!(out, Search::NoRoute(Vec3::x()));
    }

    #[test]
    fn tightening_runs_the_route_along_the_cone_that_shapes_it_at_the_clearance() {
        // a 23° cone on the equator between start and goal, 34° on either side of its centre
        let cone = Cone {
            c: Vec3::x(),
            b: Vec3::x(),
            half: 0.4,
        };
        let space = Space::new(&[cone]);
        let start = pointing(&unit([0.6f64.cos(), -(0.6f64.sin()), 0.05]));
        let goal = pointing(&unit([0.6f64.cos(), 0.6f64.sin(), 0.05]));
        let c = 0.01;
        let mut budget = Budget::new(40_000);
        let Search::Found(f) = find(&space, None, &start, &goal, c, &mut budget) else {
            panic!("no route round one cone");
        };
        let mut pts = vec![start];
        pts.extend(f.waypoints.iter().copied());
        pts.push(goal);
        let least = pts
            .windows(2)
            .map(|w| sampled(&space, &w[0], &w[1], 2000)[0])
            .fold(f64::INFINITY, f64::min);
        // sound (the leg check's threshold) and tight: the cone shapes the route at the clearance
        assert!(least >= c - LEG_EPS, "{least}");
        assert!(
            least < c + 1e-3,
            "the route keeps {least} rad from the cone"
        );
        // the string-pulled lattice route it tightened was longer
        let mut b = Budget::new(40_000);
        let level = f.level.expect("found on a lattice");
        let LevelOutcome::Found(path) =
            search_level(&space, &start, &goal, LEVELS[level], c, &mut b)
        else {
            panic!("level {level} finds no way");
        };
        let pulled = pull(&space, &start, &goal, &path, c, &mut b);
        assert!(
            f.length < pulled.length - 1e-3,
            "{} vs {}",
            f.length,
            pulled.length
        );
        let length: f64 = pts
            .windows(2)
            .map(|w| cmt_math::attitude_angle(&w[0], &w[1]))
            .sum();
        assert!((length - f.length).abs() < 1e-12);
    }

    #[test]
    fn a_finer_lattice_shortens_the_route_a_coarse_one_found() {
        // a wall of overlapping 5.7° cones on the meridian through x, from 8.6° to 80° of elevation
        // above and below the equator: a 17° gap at the equator, open round the poles
        let mut wall = Vec::new();
        for k in 0..9 {
            let e = 0.25 + 0.15 * k as f64;
            for sign in [1.0, -1.0] {
                wall.push(Cone {
                    c: unit([e.cos(), 0.0, sign * e.sin()]),
                    b: Vec3::x(),
                    half: 0.1,
                });
            }
        }
        let space = Space::new(&wall);
        // 25° up on either side, out of each other's sight (a great circle between them crosses the
        // meridian higher up, through the wall)
        let (ce, se) = (0.4363f64.cos(), 0.4363f64.sin());
        let start = pointing(&unit([ce * 0.94, -ce * 0.34, se]));
        let goal = pointing(&unit([ce * 0.94, ce * 0.34, se]));
        let mut budget = Budget::new(40_000);
        let Search::Found(f) = find(&space, Some(&space), &start, &goal, 0.01, &mut budget) else {
            panic!("no route through the gap");
        };
        // the coarsest lattice finds a way through the gap too, zigzagging in its 22.5° steps
        let mut b = Budget::new(40_000);
        let LevelOutcome::Found(path) =
            search_level(&space, &start, &goal, LEVELS[0], 0.01, &mut b)
        else {
            panic!("the coarsest lattice finds no way");
        };
        let coarse = pull(&space, &start, &goal, &path, 0.01, &mut b);
        assert!(
            f.length < 0.8 * coarse.length && f.length < 1.1,
            "{} rad on level {:?}, the coarsest {} rad",
            f.length,
            f.level,
            coarse.length
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

        /// The closed form of the least clearance along an arc against 4000 samples of it.
        #[test]
        fn closest_on_arc_is_the_least_of_dense_samples(
            c in prop::array::uniform3(-1.0f64..1.0),
            b in prop::array::uniform3(-1.0f64..1.0),
            half in 0.05f64..1.5,
            q in prop::array::uniform3(-3.0f64..3.0),
            u in prop::array::uniform3(-1.0f64..1.0),
            phi in 0.0f64..3.1,
        ) {
            let (c, b, u) = (Vec3::from(c), Vec3::from(b), Vec3::from(u));
            prop_assume!(c.norm() > 0.1 && b.norm() > 0.1 && u.norm() > 0.1);
            let space = Space::new(&[Cone { c: c.normalize(), b: b.normalize(), half }]);
            let a = exp_rot(&Vec3::from(q));
            let end = a * exp_rot(&(u.normalize() * phi));
            let exact = space.closest_on_arc(0, &a, &u.normalize(), phi);
            let dense = sampled(&space, &a, &end, 4000)[0];
            // the samples never go below it, and come within the spacing of it
            prop_assert!(dense >= exact - 1e-7, "{dense} < {exact}");
            prop_assert!(dense - exact <= phi / 4000.0 + 1e-7, "{dense} vs {exact}");
        }

        /// Every leg of every route found keeps every cone at least its leg threshold away (sampled
        /// densely, independently of the closed form), the waypoints at least the route clearance.
        #[test]
        fn every_leg_of_a_route_clears_every_cone(
            cones in prop::collection::vec(
                (prop::array::uniform3(-1.0f64..1.0), 0usize..3, 0.1f64..0.6), 1..6),
            bodies in prop::array::uniform3(prop::array::uniform3(-1.0f64..1.0)),
            qs in prop::array::uniform3(-3.0f64..3.0),
            qg in prop::array::uniform3(-3.0f64..3.0),
        ) {
            let bodies: Vec<Vec3> = bodies.iter().map(|b| Vec3::from(*b)).collect();
            prop_assume!(bodies.iter().all(|b| b.norm() > 0.1));
            prop_assume!(cones.iter().all(|c| Vec3::from(c.0).norm() > 0.1));
            let cs: Vec<Cone> = cones
                .iter()
                .map(|(c, k, h)| Cone { c: Vec3::from(*c).normalize(), b: bodies[*k].normalize(), half: *h })
                .collect();
            let space = Space::new(&cs);
            let (s, g) = (exp_rot(&Vec3::from(qs)), exp_rot(&Vec3::from(qg)));
            prop_assume!(space.clearance(&s) > 0.0 && space.clearance(&g) > 0.0);
            let c = 0.01;
            let mut budget = Budget::new(40_000);
            if let Search::Found(f) = find(&space, Some(&space), &s, &g, c, &mut budget) {
                let mut pts = vec![s];
                pts.extend(f.waypoints.iter().copied());
                if !f.partial {
                    pts.push(g);
                }
                for w in &f.waypoints {
                    prop_assert!(space.clearance(w) >= c, "waypoint at {}", space.clearance(w));
                }
                for leg in pts.windows(2) {
                    let least = sampled(&space, &leg[0], &leg[1], 2000);
                    let (ea, eb) = (space.clear_each(&leg[0]), space.clear_each(&leg[1]));
                    for i in 0..cs.len() {
                        let t = leg_threshold(c.min(ea[i]).min(eb[i]));
                        prop_assert!(least[i] >= t - 1e-9, "cone {i}: {} < {t}", least[i]);
                    }
                }
            }
        }
    }

    #[test]
    fn the_same_problem_gives_the_same_route_bit_for_bit_and_the_budget_cuts_it_at_the_same_point()
    {
        // five 11.5° cones 29° round the goal direction, gaps of about 9° between them
        let cones = ring(Vec3::x(), 0.5, 0.2, 5);
        let space = Space::new(&cones);
        let start = pointing(&unit([-0.2, 1.0, 0.1]));
        let goal = pointing(&unit([1.0, 0.05, 0.0]));
        let run = |limit| {
            let mut b = Budget::new(limit);
            (
                find(&space, Some(&space), &start, &goal, 0.01, &mut b),
                b.used,
            )
        };
        let (a, ua) = run(40_000);
        let (b, ub) = run(40_000);
        assert!(matches!(a, Search::Found(_)), "{a:?}");
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert_eq!(ua, ub);
        // cut short, the same point: a coarser level's route stands (anytime), or nothing yet
        for limit in [1, ua / 4, ua / 2] {
            let (x, _) = run(limit);
            let (y, _) = run(limit);
            assert_eq!(format!("{x:?}"), format!("{y:?}"));
        }
        assert_eq!(run(1).0, Search::OutOfBudget);
    }
}
