//! The campaign's route oracle: does a route exist from a case's start attitude to ACM's final
//! attitude that keeps every AVOID cone out? Decided independently of the planner in
//! `cmt_core::route` (another grid, another search, no string pulling), so that "should rejoin" is a
//! fact about the geometry, not the planner's opinion.
//!
//! - **exists**: a best-first search from both ends connects them through grid nodes and edges
//!   that keep every AVOID cone, timed ones included, at least [`ORACLE_CLEARANCE`] away (a route that
//!   keeps the timed cones out certainly keeps them within their limits). When every AVOID cone is on
//!   one body vector the search is on the sphere of that body vector's directions (any path of it is
//!   a path of the attitude: the twist is free); otherwise on SO(3), gridded as that sphere times a
//!   twist angle about the body vector.
//! - **none**: a body vector cannot get from its start direction to its goal direction even with the
//!   timed cones ignored, on a sphere grid that over-approximates its free directions (a cell is
//!   blocked only when all of it lies inside a hard cone). Said only when no celestial vector moves.
//! - otherwise **undecided** (a narrower passage, or one only through timed cones).
//!
//! Both ends join the grid by arcs sampled every [`ARC_STEP`] that keep each cone at least the smaller
//! of the clearance and the end's own away. Moving celestial vectors count at every position they take
//! during the run: each cone is sampled along its path every [`SWEEP_STEP`] and its clearance reduced
//! by half that step.

use cmt_ivp::Ivp;
use cmt_math::{angle_between, exp_rot, rot, Rot, Vec3};
use ipc_types::ConstraintType;

use crate::scenario::Scenario;

/// Clearance of the routes the oracle vouches for, rad.
pub const ORACLE_CLEARANCE: f64 = 0.03;
/// Cells per cube face edge of the sphere grids: 0.5° for a single body vector, 3° for SO(3).
pub const SPHERE_CELLS: usize = 180;
pub const SO3_CELLS: usize = 30;
/// Twist bins of the SO(3) grid (3°).
pub const TWIST_BINS: usize = 120;
/// Sample step of the arcs joining the ends to the grid, rad.
pub const ARC_STEP: f64 = 0.002;
/// Step at which a moving celestial vector's path is sampled, rad.
pub const SWEEP_STEP: f64 = 0.01;

/// What the oracle decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// A route with the oracle's clearance; its length along the grid path, rad.
    Exists {
        length: f64,
    },
    None,
    Undecided,
}

impl Verdict {
    pub fn as_str(&self) -> &'static str {
        match self {
            Verdict::Exists { .. } => "exists",
            Verdict::None => "none",
            Verdict::Undecided => "undecided",
        }
    }
}

/// A cone as the oracle sees it: the celestial directions it takes during the run, the body vector
/// and the half-angle plus the sweep allowance.
#[derive(Debug, Clone)]
pub struct Cone {
    cs: Vec<Vec3>,
    b: Vec3,
    half: f64,
    timed: bool,
}

impl Cone {
    /// A cone about a fixed celestial direction `c` (inertial) on body vector `b`.
    pub fn fixed(c: Vec3, b: Vec3, half: f64, timed: bool) -> Cone {
        Cone {
            cs: vec![c.normalize()],
            b: b.normalize(),
            half,
            timed,
        }
    }

    /// Clearance of inertial direction `p` of the body vector, rad.
    fn clear(&self, p: &Vec3) -> f64 {
        self.cs
            .iter()
            .map(|c| angle_between(p, c))
            .fold(f64::INFINITY, f64::min)
            - self.half
    }
}

/// The AVOID cones of a scenario over `[0, t_end]`.
fn cones(sc: &Scenario, t_end: f64) -> Result<Vec<Cone>, String> {
    let ivp = Ivp::new(sc.inertial.clone(), sc.body.clone()).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    for c in &sc.constraints {
        if c.ctype != ConstraintType::Avoid.code() {
            continue;
        }
        let b = ivp.body(c.body.as_str()).map_err(|e| e.to_string())?;
        let (c0, nu) = ivp
            .inertial_at(c.celestial.as_str(), 0.0)
            .map_err(|e| e.to_string())?;
        let moving = nu.norm() > 0.0;
        let mut cs = vec![c0];
        let mut slack = 0.0;
        if moving {
            let n = ((nu.norm() * t_end / SWEEP_STEP).ceil() as usize).max(1);
            for k in 1..=n {
                let (ck, _) = ivp
                    .inertial_at(c.celestial.as_str(), t_end * k as f64 / n as f64)
                    .map_err(|e| e.to_string())?;
                cs.push(ck);
            }
            slack = 0.5 * nu.norm() * t_end / n as f64;
        }
        out.push(Cone {
            cs,
            b,
            half: c.half_angle + slack,
            timed: c.max_time > 0.0,
        });
    }
    Ok(out)
}

/// The least clearance over `cones` of attitude `r` (body-to-inertial), rad.
fn least_clearance(cones: &[&Cone], r: &Rot) -> f64 {
    cones
        .iter()
        .map(|c| c.clear(&r.transform_vector(&c.b)))
        .fold(f64::INFINITY, f64::min)
}

/// Does the eigen-axis arc from `a` to `b` keep each cone at least `min(c, its clearance at the end
/// it leaves from)` away? Sampled every [`ARC_STEP`], each sample required to exceed that by half the
/// step.
fn arc_clear(cones: &[&Cone], a: &Rot, b: &Rot, c: f64) -> bool {
    let e = a.inverse() * b;
    let (phi, axis) = match e.axis_angle() {
        Some((ax, ang)) => (ang, ax.into_inner()),
        None => return true,
    };
    let n = ((phi / ARC_STEP).ceil() as usize).max(1);
    cones.iter().all(|cone| {
        let need = c
            .min(cone.clear(&a.transform_vector(&cone.b)))
            .min(cone.clear(&b.transform_vector(&cone.b)));
        (0..=n).all(|k| {
            let r = a * exp_rot(&(axis * (phi * k as f64 / n as f64)));
            cone.clear(&r.transform_vector(&cone.b)) >= need - 0.5 * ARC_STEP - 1e-9
        })
    })
}

/// An equiangular cube-sphere grid: 6 faces of `n` × `n` cells, edges on great circles.
struct Sphere {
    n: usize,
}

impl Sphere {
    fn len(&self) -> usize {
        6 * self.n * self.n
    }
    fn face_axes(f: usize) -> (Vec3, Vec3, Vec3) {
        let e = [Vec3::x(), Vec3::y(), Vec3::z()];
        let (k, s) = (f / 2, if f.is_multiple_of(2) { 1.0 } else { -1.0 });
        (e[k] * s, e[(k + 1) % 3], e[(k + 2) % 3])
    }
    fn locate(&self, p: &Vec3) -> usize {
        let a = p.abs();
        let k = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let f = 2 * k + (p[k] < 0.0) as usize;
        let (_, u, v) = Sphere::face_axes(f);
        let m = p[k].abs();
        let q = std::f64::consts::FRAC_PI_4;
        let idx =
            |x: f64| ((((x / m).atan() + q) / (2.0 * q) * self.n as f64) as usize).min(self.n - 1);
        (f * self.n + idx(p.dot(&u))) * self.n + idx(p.dot(&v))
    }
    fn point(&self, f: usize, x: f64, y: f64) -> Vec3 {
        let (w, u, v) = Sphere::face_axes(f);
        let q = std::f64::consts::FRAC_PI_4;
        let t = |s: f64| (s / self.n as f64 * 2.0 * q - q).tan();
        (w + u * t(x) + v * t(y)).normalize()
    }
    fn centre(&self, i: usize) -> Vec3 {
        let (f, r) = (i / (self.n * self.n), i % (self.n * self.n));
        self.point(f, (r / self.n) as f64 + 0.5, (r % self.n) as f64 + 0.5)
    }
    /// Centre direction of cell `i` and the largest angle from it to the cell's corners (the cell is
    /// geodesically convex, so to any of its points).
    fn cell(&self, i: usize) -> (Vec3, f64) {
        let (f, r) = (i / (self.n * self.n), i % (self.n * self.n));
        let (x, y) = ((r / self.n) as f64, (r % self.n) as f64);
        let c = self.point(f, x + 0.5, y + 0.5);
        let rad = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
            .iter()
            .map(|(dx, dy)| angle_between(&c, &self.point(f, x + dx, y + dy)))
            .fold(0.0, f64::max);
        (c, rad)
    }
    /// The cells touching cell `i` (found by stepping one cell across each side and corner).
    fn neighbours(&self, i: usize, out: &mut Vec<usize>) {
        out.clear();
        let (f, r) = (i / (self.n * self.n), i % (self.n * self.n));
        let (x, y) = ((r / self.n) as f64, (r % self.n) as f64);
        for dx in [-1.0, 0.0, 1.0] {
            for dy in [-1.0, 0.0, 1.0] {
                if (dx, dy) == (0.0, 0.0) {
                    continue;
                }
                let j = self.locate(&self.point(f, x + 0.5 + dx, y + 0.5 + dy));
                if j != i && !out.contains(&j) {
                    out.push(j);
                }
            }
        }
    }
}

/// Best-first search from both ends at once over nodes `0..n`, each side expanding next the node
/// whose `key(node, side)` (its distance to the other end) is least: `free(i)` says whether a node may
/// be used, `edge(i, j)` whether two neighbours are joined, `starts[s]` the nodes each end joins.
/// Returns the node path when the two searches meet, `None` when one side runs out of nodes (every
/// node reachable from that end expanded).
fn meet(
    n: usize,
    starts: [Vec<usize>; 2],
    neighbours: &mut dyn FnMut(usize, &mut Vec<usize>),
    free: &mut dyn FnMut(usize) -> bool,
    edge: &mut dyn FnMut(usize, usize) -> bool,
    key: &mut dyn FnMut(usize, usize) -> f64,
) -> Option<Vec<usize>> {
    use std::cmp::Reverse;
    let mut from = vec![[u32::MAX; 2]; n];
    let mut seen = vec![0u8; n];
    let mut q: [std::collections::BinaryHeap<Reverse<(u64, u32)>>; 2] = Default::default();
    for (s, st) in starts.iter().enumerate() {
        for &i in st {
            if seen[i] & (1 << s) == 0 && free(i) {
                if seen[i] != 0 {
                    return Some(vec![i]);
                }
                seen[i] |= 1 << s;
                q[s].push(Reverse((key(i, s).to_bits(), i as u32)));
            }
        }
    }
    let mut nb = Vec::new();
    // the path through the node `m` where the searches met: start side to it, then to the goal side
    let path = |from: &Vec<[u32; 2]>, m: usize| {
        let walk = |mut i: usize, s: usize| {
            let mut v = vec![i];
            while from[i][s] != u32::MAX {
                i = from[i][s] as usize;
                v.push(i);
            }
            v
        };
        let mut p = walk(m, 0);
        p.reverse();
        p.extend(walk(m, 1).into_iter().skip(1));
        p
    };
    loop {
        for s in [0, 1] {
            let Reverse((_, i)) = q[s].pop()?;
            let i = i as usize;
            neighbours(i, &mut nb);
            for &j in &nb {
                if seen[j] & (1 << s) != 0 || !free(j) || !edge(i, j) {
                    continue;
                }
                from[j][s] = i as u32;
                if seen[j] != 0 {
                    return Some(path(&from, j));
                }
                seen[j] |= 1 << s;
                q[s].push(Reverse((key(j, s).to_bits(), j as u32)));
            }
        }
    }
}

/// The oracle's verdict for a scenario: from ACM's initial attitude to its final one, over the run.
pub fn verdict(sc: &Scenario, goal: &Rot) -> Result<Verdict, String> {
    let all = cones(sc, sc.duration_s)?;
    if all.is_empty() {
        return Ok(Verdict::Exists {
            length: cmt_math::attitude_angle(&rot(&sc.acm_initial), goal),
        });
    }
    let start = rot(&sc.acm_initial);
    if let Some(length) = route(&all, &start, goal, ORACLE_CLEARANCE) {
        return Ok(Verdict::Exists { length });
    }
    let moving = sc
        .inertial
        .iter()
        .any(|(_, m)| !matches!(m, cmt_ivp::InertialModel::Fixed { .. }));
    if !moving && blocked(&all, &start, goal) {
        return Ok(Verdict::None);
    }
    Ok(Verdict::Undecided)
}

/// A route from `start` to `goal` that keeps every cone at least `clearance` away (module docs), and
/// its length; `None` when the oracle finds none (which proves nothing).
pub fn route(cones: &[Cone], start: &Rot, goal: &Rot, clearance: f64) -> Option<f64> {
    let refs: Vec<&Cone> = cones.iter().collect();
    if cones.iter().all(|c| (c.b - cones[0].b).norm() < 1e-12) {
        sphere_route(&refs, start, goal, clearance)
    } else {
        so3_route(&refs, start, goal, clearance)
    }
}

/// A route on the sphere of the one body vector's directions; its length.
fn sphere_route(cones: &[&Cone], start: &Rot, goal: &Rot, clearance: f64) -> Option<f64> {
    let g = Sphere { n: SPHERE_CELLS };
    let b = cones[0].b;
    let (p0, p1) = (start.transform_vector(&b), goal.transform_vector(&b));
    let clr = |p: &Vec3| {
        cones
            .iter()
            .map(|c| c.clear(p))
            .fold(f64::INFINITY, f64::min)
    };
    // each cell's centre and clearance, on first use
    let memo = std::cell::RefCell::new(vec![(Vec3::zeros(), f64::NAN); g.len()]);
    let cell = |i: usize| {
        let known = memo.borrow()[i];
        if !known.1.is_nan() {
            return known;
        }
        let c = g.cell(i).0;
        let v = (c, clr(&c));
        memo.borrow_mut()[i] = v;
        v
    };
    // an end joins its cell and that cell's neighbours by a sampled great-circle arc
    let joins = |p: &Vec3| -> Vec<usize> {
        let mut nb = Vec::new();
        let home = g.locate(p);
        g.neighbours(home, &mut nb);
        nb.push(home);
        let to = |q: &Vec3| Rot::rotation_between(p, q).unwrap_or_else(Rot::identity);
        let here = Rot::identity();
        nb.into_iter()
            .filter(|&j| {
                let there = to(&cell(j).0);
                // the arc from p to the cell's centre, as the rotation that carries p there
                arc_clear_dirs(cones, &here, &there, p, clearance)
            })
            .collect()
    };
    let starts = [joins(&p0), joins(&p1)];
    let path = meet(
        g.len(),
        starts,
        &mut |i, out| g.neighbours(i, out),
        &mut |i| cell(i).1 >= clearance,
        &mut |i, j| {
            let ((a, ca), (b, cb)) = (cell(i), cell(j));
            (ca + cb - angle_between(&a, &b)) / 2.0 >= clearance
        },
        &mut |i, s| angle_between(&cell(i).0, if s == 0 { &p1 } else { &p0 }),
    )?;
    let mut length =
        angle_between(&p0, &cell(path[0]).0) + angle_between(&p1, &cell(path[path.len() - 1]).0);
    for w in path.windows(2) {
        length += angle_between(&cell(w[0]).0, &cell(w[1]).0);
    }
    Some(length)
}

/// [`arc_clear`] for a body vector's direction `p` moved by the rotations `a` → `b` (inertial).
fn arc_clear_dirs(cones: &[&Cone], a: &Rot, b: &Rot, p: &Vec3, c: f64) -> bool {
    // the body vector is `p` itself here: rotate each cone's body vector onto p for the check
    let moved: Vec<Cone> = cones
        .iter()
        .map(|k| Cone {
            cs: k.cs.clone(),
            b: *p,
            half: k.half,
            timed: k.timed,
        })
        .collect();
    let refs: Vec<&Cone> = moved.iter().collect();
    arc_clear(&refs, a, b, c)
}

/// The SO(3) grid: the first cone's body vector's direction (cube-sphere cell) times a twist about
/// it. Node attitude: the twist about the cell's centre after the shortest rotation carrying the body
/// vector there.
struct So3 {
    sphere: Sphere,
    b: Vec3,
    centres: Vec<Vec3>,
}

impl So3 {
    fn len(&self) -> usize {
        self.sphere.len() * TWIST_BINS
    }
    fn attitude(&self, i: usize) -> Rot {
        let (cell, k) = (i / TWIST_BINS, i % TWIST_BINS);
        let p = self.centres[cell];
        let base = Rot::rotation_between(&self.b, &p).unwrap_or_else(|| {
            // the antipode: half a turn about any axis perpendicular to b
            let ax = if self.b.x.abs() < 0.9 {
                Vec3::x()
            } else {
                Vec3::y()
            };
            exp_rot(&(self.b.cross(&ax).normalize() * std::f64::consts::PI))
        });
        let psi = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / TWIST_BINS as f64;
        exp_rot(&(p * psi)) * base
    }
    /// The nodes near attitude `r`: its cell and the cell's neighbours, each at the two twists nearest
    /// to `r`'s about the cell's centre.
    fn near(&self, r: &Rot, out: &mut Vec<usize>) {
        out.clear();
        let home = self.sphere.locate(&r.transform_vector(&self.b));
        let mut cells = Vec::new();
        self.sphere.neighbours(home, &mut cells);
        cells.push(home);
        for cell in cells {
            let base = self.attitude(cell * TWIST_BINS);
            // the twist about the cell's centre that brings the base node nearest to r
            let d = r * base.inverse();
            let p = self.centres[cell];
            let (ang, ax) = match d.axis_angle() {
                Some((ax, a)) => (a, ax.into_inner()),
                None => (0.0, p),
            };
            let psi = (ang * ax.dot(&p)).rem_euclid(2.0 * std::f64::consts::PI);
            let k = (psi / (2.0 * std::f64::consts::PI) * TWIST_BINS as f64) as usize;
            for dk in [0, 1, TWIST_BINS - 1] {
                out.push(cell * TWIST_BINS + (k + dk) % TWIST_BINS);
            }
        }
    }
}

/// A route on SO(3); its length.
fn so3_route(cones: &[&Cone], start: &Rot, goal: &Rot, clearance: f64) -> Option<f64> {
    let sphere = Sphere { n: SO3_CELLS };
    let centres = (0..sphere.len()).map(|i| sphere.cell(i).0).collect();
    let g = So3 {
        sphere,
        b: cones[0].b,
        centres,
    };
    let step = 2.5 * std::f64::consts::FRAC_PI_2 / SO3_CELLS as f64;
    let memo = std::cell::RefCell::new(vec![f64::NAN; g.len()]);
    let clr = |i: usize| {
        let known = memo.borrow()[i];
        if !known.is_nan() {
            return known;
        }
        let c = least_clearance(cones, &g.attitude(i));
        memo.borrow_mut()[i] = c;
        c
    };
    let joins = |r: &Rot| -> Vec<usize> {
        let mut v = Vec::new();
        g.near(r, &mut v);
        v.retain(|&j| arc_clear(cones, r, &g.attitude(j), clearance));
        v
    };
    let starts = [joins(start), joins(goal)];
    let path = meet(
        g.len(),
        starts,
        &mut |i, out| {
            g.near(&g.attitude(i), out);
            out.retain(|&j| j != i);
        },
        &mut |i| clr(i) >= clearance,
        &mut |i, j| {
            let d = cmt_math::attitude_angle(&g.attitude(i), &g.attitude(j));
            d <= step && (clr(i) + clr(j) - d) / 2.0 >= clearance
        },
        &mut |i, s| cmt_math::attitude_angle(&g.attitude(i), if s == 0 { goal } else { start }),
    )?;
    let (a, z) = (g.attitude(path[0]), g.attitude(path[path.len() - 1]));
    let mut length = cmt_math::attitude_angle(start, &a) + cmt_math::attitude_angle(&z, goal);
    for w in path.windows(2) {
        length += cmt_math::attitude_angle(&g.attitude(w[0]), &g.attitude(w[1]));
    }
    Some(length)
}

/// Is some body vector, with the timed cones ignored, unable to reach its goal direction? On its
/// sphere grid a cell is blocked only when all of it is inside one hard cone (its centre deeper than
/// the cell's radius); cells touching at a side or a corner are neighbours. Not connecting the two
/// directions' cells proves that no route exists.
pub fn blocked(all: &[Cone], start: &Rot, goal: &Rot) -> bool {
    let g = Sphere { n: SPHERE_CELLS };
    let mut bodies: Vec<Vec3> = Vec::new();
    for c in all.iter().filter(|c| !c.timed) {
        if !bodies.iter().any(|b| (b - c.b).norm() < 1e-12) {
            bodies.push(c.b);
        }
    }
    bodies.iter().any(|b| {
        let on: Vec<&Cone> = all
            .iter()
            .filter(|c| !c.timed && (c.b - b).norm() < 1e-12)
            .collect();
        let (p0, p1) = (start.transform_vector(b), goal.transform_vector(b));
        let open = |i: usize| {
            let (p, r) = g.cell(i);
            on.iter().all(|c| c.clear(&p) > -r)
        };
        let (a, z) = (g.locate(&p0), g.locate(&p1));
        meet(
            g.len(),
            [vec![a], vec![z]],
            &mut |i, out| g.neighbours(i, out),
            &mut |i| open(i),
            &mut |_, _| true,
            &mut |i, s| angle_between(&g.centre(i), if s == 0 { &p1 } else { &p0 }),
        )
        .is_none()
    })
}
