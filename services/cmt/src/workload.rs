//! Seeded benchmark workloads: real detection cycles and avoidance requests recorded from lock-step runs
//! over a fixed random geometry, shared by the criterion benches (`benches/cycles.rs`) and `cmt bench`.
//!
//! Geometry: constraint 0 is a hard 30° cone that ACM's slew crosses; constraints 1..9 are random but
//! seeded (fixed seed, so every run measures the same inputs): odd indices timed, even hard; half angles
//! 5°–40°; celestial vectors fixed or slowly moving; each cone at least 5° away from its body vector at the
//! initial attitude. The table with N constraints is the first N of the ten. With N = 0 there is no cone,
//! so the engaged trace comes from a dynamically unrealizable ACM command (rate beyond the RCS ellipsoid).
//! [`all_candidates_request`] is the worst case for avoidance: every candidate checked and rejected.

use crate::avoid::{avoid, plan, PathState, Scene};
use crate::geom::exit_time;
use crate::table::{NameLists, Table};
use crate::{DetectConfig, DetectInput, DetectOutput, Detection};
use cmt_math::{arr, exp_rot, quat, Rot, Vec3};
use ipc_types::*;

/// The constraint counts the benches sweep by default.
pub const NS: [usize; 5] = [0, 1, 2, 5, 10];
const SEED: u64 = 0x00C0_FFEE_CA55_1717;

// ---------------------------------------------------------------------------------------------------
// Helpers.

pub fn name(s: &str) -> Name {
    Name::new(s).unwrap()
}

pub fn limits_rcs() -> Limits {
    let d = std::f64::consts::PI / 180.0;
    Limits {
        rwa: Ellipsoids {
            rate: [0.20 * d, 0.20 * d, 0.25 * d],
            accel: [0.0015 * d, 0.0015 * d, 0.0035 * d],
        },
        rcs: Ellipsoids {
            rate: [0.75 * d, 0.75 * d, 1.0 * d],
            accel: [0.02 * d, 0.02 * d, 0.04 * d],
        },
        active: Controller::Rcs.code(),
        _pad: 0,
    }
}

pub struct World {
    pub inertial: Vec<(String, Vec3, Vec3)>,
    pub body: Vec<(String, Vec3)>,
}

impl World {
    pub fn vectors(&self, k: u64) -> VectorSet {
        let t = k as f64 * DETECT_PERIOD_S;
        let mut v = VectorSet {
            header: Header::new(k, k),
            ..Default::default()
        };
        for (i, (n, c, nu)) in self.inertial.iter().enumerate() {
            v.inertial[i] = InertialVector {
                name: name(n),
                dir: arr(&cmt_math::rotate_by_rate(c, nu, t).normalize()),
                nu: arr(nu),
            };
        }
        v.n_inertial = self.inertial.len() as u32;
        for (i, (n, b)) in self.body.iter().enumerate() {
            v.body[i] = BodyVector {
                name: name(n),
                dir: arr(&b.normalize()),
            };
        }
        v.n_body = self.body.len() as u32;
        v
    }

    pub fn names(&self) -> (Vec<String>, Vec<String>) {
        (
            self.inertial.iter().map(|x| x.0.clone()).collect(),
            self.body.iter().map(|x| x.0.clone()).collect(),
        )
    }
}

pub fn entry(n: &str, c: &str, b: &str, half_deg: f64, t: f64, r: f64) -> ConstraintEntry {
    ConstraintEntry {
        name: name(n),
        celestial: name(c),
        body: name(b),
        half_angle: half_deg.to_radians(),
        max_time: t,
        decay_rate: r,
        ctype: ConstraintType::Avoid.code(),
        drop_keep: DropKeep::Keep.code(),
        sun: 0,
        _pad: 0,
    }
}

/// ACM rotating at a constant body rate from r0, holding (at rest) from cycle `k_stop` on.
pub struct ConstRate {
    r0: Rot,
    pub w: Vec3,
    pub k_stop: u64,
}

impl ConstRate {
    pub fn new(r0: Rot, w: Vec3, k_stop: u64) -> ConstRate {
        ConstRate { r0, w, k_stop }
    }

    pub fn at(&self, k: u64) -> AcmCommand {
        let t = k.min(self.k_stop) as f64 * DETECT_PERIOD_S;
        let w = if k >= self.k_stop {
            [0.0; 3]
        } else {
            arr(&self.w)
        };
        AcmCommand {
            header: Header::new(k, k),
            state: AttitudeState {
                q: quat(&(self.r0 * exp_rot(&(self.w * t)))),
                w,
                a: [0.0; 3],
            },
            segment: 0,
            _pad: 0,
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Seeded geometry.

/// SplitMix64: a tiny deterministic generator (no `rand` dependency).
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    pub fn unit(&mut self) -> Vec3 {
        loop {
            let v = Vec3::new(
                self.uniform(-1.0, 1.0),
                self.uniform(-1.0, 1.0),
                self.uniform(-1.0, 1.0),
            );
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return v / n;
            }
        }
    }
}

pub fn deg(x: f64) -> f64 {
    x.to_radians()
}

/// The initial attitude of every run (as in `tests/single_cone.rs`).
pub fn r0() -> Rot {
    exp_rot(&(Vec3::y() * deg(-20.0)))
}

/// Ten constraints: the crossed hard cone, then nine seeded random ones (odd indices timed). Each has its
/// own celestial vector C<i> and body vector B<i>.
pub fn geometry() -> (World, Vec<ConstraintEntry>) {
    let mut rng = Rng(SEED);
    let mut world = World {
        inertial: vec![("C0".into(), Vec3::z(), Vec3::zeros())],
        body: vec![("B0".into(), Vec3::x())],
    };
    let mut entries = vec![entry("K0", "C0", "B0", 30.0, 0.0, 0.0)];
    let r0 = r0();
    for i in 1..MAX_CONSTRAINTS {
        loop {
            let c = rng.unit();
            let b = rng.unit();
            let half = rng.uniform(5.0, 40.0);
            // a third of the celestial vectors move (up to 0.01 deg/s)
            let nu = if rng.uniform(0.0, 1.0) < 1.0 / 3.0 {
                rng.unit() * deg(rng.uniform(0.001, 0.01))
            } else {
                Vec3::zeros()
            };
            let timed = i % 2 == 1;
            let (t, rate) = if timed {
                (rng.uniform(60.0, 180.0), rng.uniform(0.5, 1.0))
            } else {
                (0.0, 0.0)
            };
            // legal start: the body vector at least 5 deg outside the cone at the initial attitude
            let sep = cmt_math::angle_between(&cmt_math::to_body(&r0, &c), &b);
            if sep < deg(half + 5.0) {
                continue;
            }
            world.inertial.push((format!("C{i}"), c, nu));
            world.body.push((format!("B{i}"), b));
            entries.push(entry(
                &format!("K{i}"),
                &format!("C{i}"),
                &format!("B{i}"),
                half,
                t,
                rate,
            ));
            break;
        }
    }
    (world, entries)
}

/// A timed cone whose exit a hard cone blocks: body vector X = x̂ 4 mrad outside hard cone KH (0.5 rad
/// about inertial z), and timed cone KT (0.3 rad, 60 s, R = 1) overlapping it, centred 0.75 rad from z,
/// its edge 10 mrad ahead of X along X's path when the spacecraft turns about +z (which keeps KH's
/// separation). Braking short of KT's centre leaves X inside KT, and the way out along KT's escape axis
/// leads into KH. Entries: [KH, KT].
pub fn timed_lens() -> (World, Vec<ConstraintEntry>) {
    let th_b: f64 = 0.504;
    let half_t: f64 = 0.3;
    let colat_t: f64 = 0.75;
    let b = Vec3::new(th_b.sin(), 0.0, th_b.cos());
    let ahead = 0.01 / th_b.sin();
    let p = Vec3::new(
        th_b.sin() * ahead.cos(),
        th_b.sin() * ahead.sin(),
        th_b.cos(),
    );
    let axis = |phi: f64| {
        Vec3::new(
            colat_t.sin() * phi.cos(),
            colat_t.sin() * phi.sin(),
            colat_t.cos(),
        )
    };
    // KT's azimuth that puts p on its edge with the cone beyond p (bisection on the separation)
    let (mut lo, mut hi) = (ahead, ahead + 1.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if p.dot(&axis(mid)).acos() < half_t {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let world = World {
        inertial: vec![
            ("H".into(), Vec3::z(), Vec3::zeros()),
            ("T".into(), axis(lo), Vec3::zeros()),
        ],
        body: vec![("X".into(), b)],
    };
    let entries = vec![
        entry("KH", "H", "X", 0.5f64.to_degrees(), 0.0, 0.0),
        entry("KT", "T", "X", half_t.to_degrees(), 60.0, 1.0),
    ];
    (world, entries)
}

/// The route workloads of the criterion group `avoid_route`, each with ACM's slew and the cycles to
/// record: two overlapping hard cones on body vector X across ACM's 138° slew about z at 0.5°/s (a
/// route round their union is planned, cut short, extended and followed: `config/route_overlap_pair`'s
/// pair), and a ring of six overlapping 9° cones 15° round ACM's goal direction for X (no route: the
/// planner's proof; `config/dropkeep_ring`'s ring), ACM slewing X into it from 60° away.
pub fn route_workloads() -> [(&'static str, World, Vec<ConstraintEntry>, ConstRate, u64); 2] {
    let azel = |az: f64, el: f64| {
        Vec3::new(
            deg(el).cos() * deg(az).cos(),
            deg(el).cos() * deg(az).sin(),
            deg(el).sin(),
        )
    };
    let pair = World {
        inertial: vec![
            ("C1".into(), azel(62.7, -8.3), Vec3::zeros()),
            ("C2".into(), azel(33.7, -23.3), Vec3::zeros()),
        ],
        body: vec![("X".into(), Vec3::x())],
    };
    let pair_cones = vec![
        entry("K1", "C1", "X", 24.7, 0.0, 0.0),
        entry("K2", "C2", "X", 19.8, 0.0, 0.0),
    ];
    let slew = ConstRate::new(Rot::identity(), Vec3::z() * deg(0.5), 8 * 276);
    let mut ring = World {
        inertial: Vec::new(),
        body: vec![("X".into(), Vec3::x())],
    };
    let mut ring_cones = Vec::new();
    for k in 0..6 {
        let (az, el) = (
            15.0 * (60.0 * k as f64).to_radians().cos(),
            15.0 * (60.0 * k as f64).to_radians().sin(),
        );
        ring.inertial
            .push((format!("S{k}"), azel(az, el), Vec3::zeros()));
        ring_cones.push(entry(
            &format!("R{k}"),
            &format!("S{k}"),
            "X",
            9.0,
            0.0,
            0.0,
        ));
    }
    let into = ConstRate::new(
        exp_rot(&(Vec3::z() * deg(60.0))),
        Vec3::z() * deg(-0.5),
        8 * 120,
    );
    [
        ("pair", pair, pair_cones, slew, 8 * 500),
        ("ring", ring, ring_cones, into, 8 * 400),
    ]
}

// ---------------------------------------------------------------------------------------------------
// Lock-step run that records what the benches replay.

/// Detection's state before one cycle, and that cycle's inputs.
#[derive(Clone)]
pub struct Snap {
    pub det: Detection,
    pub epoch: u64,
    pub acm: AcmCommand,
    pub vectors: VectorSet,
    pub avoid: Option<AvoidResult>,
}

impl Snap {
    pub fn step(&mut self) -> DetectOutput {
        self.det.step(&DetectInput {
            epoch: self.epoch,
            acm: Some(&self.acm),
            vectors: Some(&self.vectors),
            avoid: self.avoid.as_ref(),
            ground: &[],
        })
    }
}

#[derive(Default)]
pub struct Trace {
    pub pass: Vec<Snap>,
    pub engaged: Vec<Snap>,
    pub release: Vec<Snap>,
    pub requests: Vec<AvoidRequest>,
}

/// What the global route did in an avoidance cycle of the route workloads: a route planned,
/// re-planned or extended (a stall's re-plan included); the planner's proof that none exists; a
/// planned route followed with nothing planned.
pub const ROUTE_KINDS: [&str; 3] = ["plan", "no_route", "follow"];

/// The avoidance requests of [`route_workloads`], by [`ROUTE_KINDS`] (what the route did when each
/// was answered); cycles with no route planned and none proved absent are left out.
pub fn route_requests() -> [Vec<AvoidRequest>; 3] {
    let mut kinds: [Vec<AvoidRequest>; 3] = Default::default();
    for (_, world, entries, acm, cycles) in route_workloads() {
        for r in record(&world, &entries, &acm, cycles).requests {
            let route = avoid(&r, 1).route;
            let k = match RouteEvent::try_from(route.event) {
                Ok(RouteEvent::Planned | RouteEvent::Stall) => 0,
                Ok(RouteEvent::NoRoute) => 1,
                _ if route.status == RouteStatus::Planned.code() => 2,
                _ => continue,
            };
            kinds[k].push(r);
        }
    }
    kinds
}

pub const MAX_SNAPS: usize = 1024;

/// The constraint table of `entries` over `world`'s names (entries the workloads know to be valid).
pub fn table_of(world: &World, entries: &[ConstraintEntry]) -> Table {
    let (i, b) = world.names();
    let nl = NameLists {
        inertial: &i,
        body: &b,
    };
    let mut table = Table::new();
    for e in entries {
        table.add(e, &nl).unwrap();
    }
    table
}

/// The most one lattice search can cost: a belt of ten overlapping 22° cones round the equator for
/// body vector x, the start pointing x north and the goal south, so both ends' components are half
/// the sphere's directions times every twist. (cones, start, goal)
pub fn budget_belt() -> (Vec<crate::route::Cone>, Rot, Rot) {
    let belt = (0..10)
        .map(|k| crate::route::Cone {
            c: exp_rot(&(Vec3::z() * (k as f64 * std::f64::consts::PI / 5.0))) * Vec3::x(),
            b: Vec3::x(),
            half: 22f64.to_radians(),
        })
        .collect();
    (
        belt,
        Rot::rotation_between(&Vec3::x(), &Vec3::z()).unwrap(),
        Rot::rotation_between(&Vec3::x(), &-Vec3::z()).unwrap(),
    )
}

/// Run detection and avoidance lock-step exactly as `Monitor::step` does, recording snapshots.
pub fn record(world: &World, entries: &[ConstraintEntry], acm: &ConstRate, cycles: u64) -> Trace {
    let table = table_of(world, entries);
    let mut det = Detection::new(
        DetectConfig {
            table,
            limits: limits_rcs(),
            params: CmtParams::default(),
        },
        acm.at(0).state,
    )
    .unwrap();
    let mut pending: Option<AvoidResult> = None;
    let mut seq = 0;
    let mut tr = Trace::default();
    for k in 0..cycles {
        let due = match &pending {
            Some(r) if r.apply_epoch <= k => pending.take(),
            _ => None,
        };
        let snap = Snap {
            det: det.clone(),
            epoch: k,
            acm: acm.at(k),
            vectors: world.vectors(k),
            avoid: due,
        };
        let o = det.step(&DetectInput {
            epoch: k,
            acm: Some(&snap.acm),
            vectors: Some(&snap.vectors),
            avoid: snap.avoid.as_ref(),
            ground: &[],
        });
        let engaged = o.cmd.flags & cmd_flags::ENGAGED != 0;
        if let Some(req) = &o.request {
            seq += 1;
            pending = Some(avoid(req, seq));
            tr.requests.push(*req);
            if tr.release.len() < MAX_SNAPS {
                tr.release.push(snap.clone());
            }
        }
        if engaged {
            if tr.engaged.len() < MAX_SNAPS {
                tr.engaged.push(snap);
            }
        } else if tr.pass.len() < MAX_SNAPS {
            tr.pass.push(snap);
        }
    }
    tr
}

pub struct Case {
    pub n: usize,
    pub pass: Vec<Snap>,
    pub engaged: Vec<Snap>,
    pub release: Vec<Snap>,
    pub requests: Vec<AvoidRequest>,
}

/// The recorded workload for each constraint count in `ns` (each ≤ 10).
pub fn cases(ns: &[usize]) -> Vec<Case> {
    let (world, all) = geometry();
    let d = deg(1.0);
    ns.iter()
        .map(|&n| {
            let entries = &all[..n];
            // PASS: ACM holds at the initial attitude
            let hold = ConstRate {
                r0: r0(),
                w: Vec3::zeros(),
                k_stop: 0,
            };
            let pass = record(&world, entries, &hold, MAX_SNAPS as u64).pass;
            assert_eq!(pass.len(), MAX_SNAPS, "N={n}: hold run engaged");
            // engaged: the slew across cone 0; without cones, a rate beyond the RCS ellipsoid
            let slew = if n == 0 {
                ConstRate {
                    r0: r0(),
                    w: Vec3::new(0.0, -d, 0.0),
                    k_stop: u64::MAX,
                }
            } else {
                ConstRate {
                    r0: r0(),
                    w: Vec3::new(0.0, -0.5 * d, 0.0),
                    k_stop: 8 * 280,
                }
            };
            let tr = record(&world, entries, &slew, 8 * 1000);
            assert!(
                tr.engaged.len() >= 256 && tr.requests.len() >= 16,
                "N={n}: only {} engaged cycles, {} requests",
                tr.engaged.len(),
                tr.requests.len()
            );
            Case {
                n,
                pass,
                engaged: tr.engaged,
                release: tr.release,
                requests: tr.requests,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------------
// Avoidance plan classification.

/// Replica of avoidance's escape test (`Scene::imminent`, crate-private in escape.rs): is some constraint
/// imminent at state `s`? A timed cone is when it could no longer be left in time; the hard cones are
/// when the joint escape of `Scene::escape_plan` would not stop outside them with `keep_margin` to spare.
pub fn imminent_at(ctx: &Scene, s: &PathState) -> bool {
    let timed = ctx.active.iter().filter(|c| c.timed).any(|c| {
        let spare = c.max_time - s.tacc[c.idx];
        if spare < 0.0 {
            return true;
        }
        let e = c.geo.eval(&s.r, &s.w, s.tau);
        let t_out = exit_time(
            e.theta,
            e.closing,
            c.geo.half_angle,
            e.effective_decel(ctx.alpha_min),
            ctx.rate.max_along(&e.lambda),
        );
        !(t_out == 0.0 || t_out <= spare - ctx.p.timed_margin_s)
    });
    timed || ctx.escape_plan(s, &[]).1 < ctx.p.keep_margin
}

/// "CLEAR", "CIRCULATE", "ESCAPE(imminent)" (no candidate tried) or "ESCAPE(all rejected)" (every
/// candidate checked and rejected).
pub fn classify(req: &AvoidRequest) -> &'static str {
    let Some((p, ctx, start)) = plan(req) else {
        return "unusable";
    };
    match p.mode {
        Mode::Clear => "CLEAR",
        Mode::Circulate => "CIRCULATE",
        Mode::Escape if imminent_at(&ctx, &start) => "ESCAPE(imminent)",
        Mode::Escape => "ESCAPE(all rejected)",
        Mode::Pass => "PASS?",
    }
}

/// The worst-case request with `n` constraints (module docs): CMT at rest at the identity attitude,
/// 5° deep in a timed 20° cone (constraint n−1) with just enough time left to leave it from the apply
/// time; ACM (the goal) at the same attitude, so no candidate moves toward the exit fast enough.
pub fn all_candidates_request(n: usize) -> AvoidRequest {
    assert!(n >= 1);
    let mut rng = Rng(SEED ^ 0xA5A5);
    let mut inertial = Vec::new();
    let mut body = Vec::new();
    let mut entries = Vec::new();
    // the others: random, hard and timed, far (>= 10 deg) from their cones
    for i in 0..n - 1 {
        loop {
            let c = rng.unit();
            let b = rng.unit();
            let half = rng.uniform(5.0, 40.0);
            let sep = cmt_math::angle_between(&c, &b);
            if sep < deg(half + 10.0) {
                continue;
            }
            let nu = if i % 3 == 2 {
                rng.unit() * deg(0.005)
            } else {
                Vec3::zeros()
            };
            let timed = i % 2 == 1;
            inertial.push((format!("C{i}"), c, nu));
            body.push((format!("B{i}"), b));
            entries.push(entry(
                &format!("K{i}"),
                &format!("C{i}"),
                &format!("B{i}"),
                half,
                if timed { 120.0 } else { 0.0 },
                if timed { 1.0 } else { 0.0 },
            ));
            break;
        }
    }
    // the trap: body vector 15 deg from the celestial vector, cone 20 deg, timed 100 s
    let t = n - 1;
    inertial.push((format!("C{t}"), Vec3::z(), Vec3::zeros()));
    body.push((
        format!("B{t}"),
        Vec3::new(deg(15.0).sin(), 0.0, deg(15.0).cos()),
    ));
    entries.push(entry(
        &format!("K{t}"),
        &format!("C{t}"),
        &format!("B{t}"),
        20.0,
        100.0,
        1.0,
    ));
    let world = World { inertial, body };
    let at_rest = AttitudeState {
        q: [0.0, 0.0, 0.0, 1.0],
        w: [0.0; 3],
        a: [0.0; 3],
    };
    let k = 16 * 100;
    let mut req = AvoidRequest {
        header: Header::new(k, 1),
        apply_epoch: k + AVOID_PERIOD_CYCLES,
        cmt: at_rest,
        acm: at_rest,
        vectors: world.vectors(k),
        n_constraints: n as u32,
        _pad: 0,
        constraints: [ConstraintEntry::default(); MAX_CONSTRAINTS],
        runtime: [ConstraintRuntime::default(); MAX_CONSTRAINTS],
        limits: limits_rcs(),
        params: CmtParams::default(),
        away_s: 10.0,
        dynamic_violation: 0,
        _pad2: 0,
        route: Default::default(),
    };
    for (i, e) in entries.iter().enumerate() {
        req.constraints[i] = *e;
    }
    // exit time from rest, 5 deg deep (RCS, x-y axis accel 0.02 deg/s^2): about 22.7 s. At the apply time
    // (2 s inside later) leave 24 s spare: not imminent (22.7 <= 24 - 1 s margin), but after one more
    // cycle at rest only 22 s remain (22.7 > 22 - 1).
    req.runtime[t].tacc_cmt = 100.0 - 26.0;
    req
}
