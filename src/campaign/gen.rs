//! Dispersion: one deterministic, legal scenario per (campaign seed, case index).
//!
//! # Random stream
//! Each case has its own generator, so a case does not depend on any other case, on the number of
//! threads or on sharding: the **case seed** is `mix(seed, index)` (two SplitMix64 rounds, see
//! [`case_seed`]), and the 32-byte key of a [`ChaCha8Rng`] is four SplitMix64 outputs of the case seed.
//! Only `next_u64` of the ChaCha8 stream is used (ChaCha8 is a fixed algorithm; rand_chacha documents its
//! output as value-stable), and every distribution is built here from it — nothing depends on the
//! distributions of the `rand` crate, which may change between versions. A unit test pins the first
//! outputs. Trigonometry comes from the platform's libm, so bit-identical scenario files are promised on
//! one platform; the saved scenario files themselves reproduce a case anywhere.
//!
//! # What is dispersed ([`DISPERSION`] = `paper-like/2`)
//! A case picks a **family** (weights in [`FAMILY_WEIGHTS`]) modelled on the geometries of the paper
//! (SPEC §6), then draws geometry until the case is legal (at most [`MAX_ATTEMPTS`] draws):
//!
//! | family | what |
//! |---|---|
//! | `base` | the base scenario itself, perturbed: every inertial and body vector turned by up to 3°, Θ ×[0.9, 1.1], T and R ×[0.8, 1.2], start and slew targets turned by up to 3°, slew rates and accelerations ×[0.5, 2], the controller swapped in 30 % (to RWA only if no segment of the base turns more than 90°); its other sections (ground commands, faults, …) copied |
//! | `single` | SPEC §6: one cone (Θ 10–50°, hard or timed T 20–120 s, R 0.2–3 s/s) crossed by the slewed boresight (60 %), with the goal inside it ("park", 25 %), or just missed (15 %) |
//! | `overlap` | Table 2: two overlapping hard cones on one body vector across its path, a timed cone on a second body vector (80 %), sometimes a Sun cone elsewhere |
//! | `shared` | Tables 4/6: one (Sun-like) inertial vector with two wide cones (Θ 45–95° and 5–30° wider) on two body vectors 25–60° apart; the wider one timed in half the cases |
//! | `stall` | the geometries a local law stalls in, across the first slew of body vector B1: two or three overlapping hard cones; a hard cone overlapping a timed one; a ring of 4–6 small cones, closed or with a gap, round a point of the path or ACM's goal; a narrow corridor between two cones; then more cones near the path, 3–5 in all (docs/CAMPAIGN.md) |
//! | `random` | 1–4 cones on 1–3 body vectors and 1–4 inertial vectors (a `SUN` among them in 60 %), each placed near the path (65 %) or anywhere; 30 % timed; 10 % DETECT or OFF; DROP in 30 %; one or two slews |
//!
//! Common to the generated families: controller RWA in 35 % of the cases (else RCS), the base's two
//! ellipsoid sets; start attitude uniformly random; slews of 20°–170° (RCS) or 20°–90° (RWA, so that CMT's
//! own slew fits the rejoin bound); ACM's slew rate and acceleration within the active ellipsoid along
//! the slew axis (0.3–0.95 of it, 65 %) or beyond it (1.1–3×, rate, acceleration or both, 35 %); one
//! non-Sun inertial vector rotating at 0.002–0.02 °/s in 20–25 % of the cases; `drop_timeout_s`
//! shortened to 120–600 s in 10 % (to exercise DROP/KEEP); `[cmt]` and `[plant]` copied from the base.
//!
//! # Legality ([`check`])
//! A draw is accepted only when, at t = 0 with ACM at rest, every AVOID cone (hard or timed) is at
//! least [`START_MARGIN_DEG`] outside its edge (the 4 s look-ahead of a still S/C covers at most a few
//! hundredths of a degree at these rates). Fixed cones around a legal start always leave a legal region
//! (the start itself); moving vectors are slow (≤ 0.02 °/s) against the slowest controller (RWA 0.2 °/s).
//! The duration is ACM's script, or the same script flown at the smallest semi-axes of the active
//! ellipsoids if that is longer, plus [`SETTLE_S`], rounded up to 10 s (at least the base's for `base`).

use cmt_acm::{Acm, Segment};
use cmt_ivp::Ivp;
use cmt_math::{angle_between, exp_rot, quat, rot, to_body, to_inertial, v3, Ellipsoid, Rot, Vec3};
use ipc_types::{ConstraintType, Controller, Limits};
use nalgebra::{Quaternion, Unit, UnitQuaternion};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use std::fmt::Write as _;

use crate::scenario::Scenario;

/// Name and version of the dispersion; recorded in campaign.json and in every case file. Change it
/// whenever the generated cases change.
pub const DISPERSION: &str = "paper-like/2";
/// Every AVOID cone is at least this far outside its edge at the start, deg.
pub const START_MARGIN_DEG: f64 = 3.0;
/// Time after ACM's script (or CMT's own slower slew) for avoidance to finish and rejoin, s.
pub const SETTLE_S: f64 = 600.0;
/// Draws per case before giving up (the `base` family falls back to `random` after half of them).
pub const MAX_ATTEMPTS: u32 = 200;
/// The longest the oracle's route may take at the slowest rate, s: the recorder's rejoin bound (1200 s
/// engaged while ACM's command is legal) less the time to engage, go round and settle (a draw whose
/// route takes longer could not keep SPEC §8.5's bound, as a slew too long for RWA could not).
pub const ROUTE_FIT_S: f64 = 900.0;
/// Times a case's duration is lengthened for the oracle's route before the case is given up.
pub const MAX_EXTENSIONS: usize = 4;
/// ACM's goal counts as legal (a rejoin is expected) when every AVOID cone stays this far outside, deg.
pub const GOAL_MARGIN_DEG: f64 = 0.5;

/// Case families and their weights (‰ of the cases).
pub const FAMILY_WEIGHTS: [(Family, u64); 6] = [
    (Family::Base, 120),
    (Family::Single, 160),
    (Family::Overlap, 160),
    (Family::Shared, 120),
    (Family::Random, 240),
    (Family::Stall, 200),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Family {
    Base,
    Single,
    Overlap,
    Shared,
    Random,
    Stall,
}

impl Family {
    pub const ALL: [Family; 6] = [
        Family::Base,
        Family::Single,
        Family::Overlap,
        Family::Shared,
        Family::Random,
        Family::Stall,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Family::Base => "base",
            Family::Single => "single",
            Family::Overlap => "overlap",
            Family::Shared => "shared",
            Family::Random => "random",
            Family::Stall => "stall",
        }
    }
    pub fn parse(s: &str) -> Option<Family> {
        Family::ALL.into_iter().find(|f| f.as_str() == s)
    }
}

// ---------------------------------------------------------------------------------------------------
// random stream

/// One SplitMix64 step (Steele, Lea & Flood 2014): advances `state` and returns the next output.
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of case `index` of a campaign seeded with `seed`.
pub fn case_seed(seed: u64, index: u64) -> u64 {
    let mut s = seed;
    let a = splitmix64(&mut s);
    let mut t = a ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03);
    splitmix64(&mut t)
}

/// The random stream of one case and the few distributions the dispersion needs.
pub struct CaseRng(ChaCha8Rng);

impl CaseRng {
    pub fn new(case_seed: u64) -> CaseRng {
        let mut key = [0u8; 32];
        let mut s = case_seed;
        for chunk in key.chunks_exact_mut(8) {
            chunk.copy_from_slice(&splitmix64(&mut s).to_le_bytes());
        }
        CaseRng(ChaCha8Rng::from_seed(key))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1), 53 bits.
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform in [lo, hi] degrees, returned in radians.
    fn deg(&mut self, lo: f64, hi: f64) -> f64 {
        self.range(lo, hi).to_radians()
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }

    /// Uniform integer in [lo, hi] (the modulo bias is below 1e-17 for these ranges).
    pub fn int(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next_u64() % (hi - lo + 1)
    }

    /// Uniform on the unit sphere.
    pub fn unit(&mut self) -> Vec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f64::consts::TAU);
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }

    /// Uniform on SO(3) (Shoemake).
    pub fn rotation(&mut self) -> Rot {
        let (u1, u2, u3) = (self.f64(), self.f64(), self.f64());
        let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
        let t = std::f64::consts::TAU;
        UnitQuaternion::from_quaternion(Quaternion::new(
            b * (t * u3).cos(),
            a * (t * u2).sin(),
            a * (t * u2).cos(),
            b * (t * u3).sin(),
        ))
    }

    /// A unit vector perpendicular to unit `v`, uniform around it.
    pub fn perp(&mut self, v: &Vec3) -> Vec3 {
        loop {
            let u = self.unit();
            let w = u - v * u.dot(v);
            if w.norm() > 1e-3 {
                return w.normalize();
            }
        }
    }

    /// Unit `v` turned by `angle` toward a random direction.
    pub fn offset(&mut self, v: &Vec3, angle: f64) -> Vec3 {
        let axis = Unit::new_normalize(v.cross(&self.perp(v)));
        (UnitQuaternion::from_axis_angle(&axis, angle) * v).normalize()
    }

    /// A rotation by up to `max` rad about a random axis.
    pub fn small_rotation(&mut self, max: f64) -> Rot {
        let axis = Unit::new_normalize(self.unit());
        let a = self.range(0.0, max);
        UnitQuaternion::from_axis_angle(&axis, a)
    }

    fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[self.int(0, xs.len() as u64 - 1) as usize]
    }
}

// ---------------------------------------------------------------------------------------------------
// the base

/// What the dispersion takes from the base scenario.
pub struct Base {
    /// The base file's text.
    pub text: String,
    pub scenario: Scenario,
    /// The base parsed as plain TOML (for copying sections through and perturbing the `base` family).
    pub raw: toml::Table,
    /// `None` when the `base` family can perturb this base; else why not (the family is then replaced by
    /// `random`).
    pub base_family_unsupported: Option<String>,
    /// FNV-1a 64 of the text.
    pub hash: u64,
    /// The largest rotation of one ACM segment of the base, rad (the `base` family switches a base to
    /// RWA only when this is at most the RWA slew limit).
    pub max_slew_rad: f64,
}

/// The largest rotation ACM makes in one segment of a scenario, rad.
fn max_segment_rotation(sc: &Scenario) -> f64 {
    let Ok(acm) = Acm::new(sc.acm_initial, sc.segments.clone()) else {
        return 0.0;
    };
    let starts: Vec<f64> = (0..sc.segments.len())
        .filter_map(|i| acm.segment_start(i))
        .chain([acm.total_duration()])
        .collect();
    starts
        .windows(2)
        .map(|w| {
            cmt_math::attitude_angle(&rot(&acm.command_at(w[0]).q), &rot(&acm.command_at(w[1]).q))
        })
        .fold(0.0, f64::max)
}

/// FNV-1a, 64 bit.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

impl Base {
    pub fn new(text: String, scenario: Scenario) -> Result<Base, String> {
        let raw: toml::Table = text
            .parse()
            .map_err(|e| format!("cannot read the base as TOML: {e}"))?;
        let hash = fnv1a64(text.as_bytes());
        let max_slew_rad = max_segment_rotation(&scenario);
        let mut b = Base {
            text,
            scenario,
            raw,
            base_family_unsupported: None,
            hash,
            max_slew_rad,
        };
        b.base_family_unsupported = b.check_base_family().err();
        Ok(b)
    }

    /// Can the `base` family perturb this base and still find a legal start?
    fn check_base_family(&self) -> Result<(), String> {
        let sc = &self.scenario;
        if !sc
            .constraints
            .iter()
            .any(|c| c.ctype == ConstraintType::Avoid.code())
        {
            return Err("the base has no AVOID constraint".into());
        }
        let m = start_margins(sc).map_err(|e| format!("base: {e}"))?;
        if let Some((name, x)) = m
            .iter()
            .find(|(_, x)| *x < 2.0 * START_MARGIN_DEG.to_radians())
        {
            return Err(format!(
                "the base starts {:.2}° from the edge of AVOID cone {name}, less than the {}° \
                 a perturbed start needs",
                x.to_degrees(),
                2.0 * START_MARGIN_DEG
            ));
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------------
// drafts and the writer

struct InertialDraft {
    name: String,
    dir: Vec3,
    /// deg/s, inertial axis × rate
    nu_deg_s: Option<Vec3>,
    /// knots `(t_s, direction)` for a tabulated vector
    table: Option<Vec<(toml::Value, Vec3)>>,
}

struct ConsDraft {
    name: String,
    celestial: String,
    body: String,
    half_angle_deg: f64,
    max_time_s: f64,
    decay_rate: f64,
    ctype: String,
    drop_keep: String,
    sun: Option<bool>,
}

impl ConsDraft {
    fn hard(name: &str, celestial: &str, body: &str, theta: f64) -> ConsDraft {
        ConsDraft {
            name: name.into(),
            celestial: celestial.into(),
            body: body.into(),
            half_angle_deg: theta.to_degrees(),
            max_time_s: 0.0,
            decay_rate: 0.0,
            ctype: "AVOID".into(),
            drop_keep: "KEEP".into(),
            sun: None,
        }
    }
    fn timed(mut self, t: f64, r: f64) -> ConsDraft {
        self.max_time_s = t;
        self.decay_rate = r;
        self
    }
}

struct Draft {
    family: Family,
    controller: Controller,
    inertial: Vec<InertialDraft>,
    body: Vec<(String, Vec3)>,
    cons: Vec<ConsDraft>,
    q0: Rot,
    /// each segment's keys (written `kind` first)
    segments: Vec<toml::Table>,
    /// `[cmt] drop_timeout_s` override
    drop_timeout_s: Option<f64>,
    /// the `base` family copies every other section of the base too
    copy_all: bool,
    acm_beyond_limits: bool,
}

fn toml_string(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            '\t' => o.push_str("\\t"),
            '\r' => o.push_str("\\r"),
            c if (c as u32) < 0x20 || c as u32 == 0x7f => {
                let _ = write!(o, "\\u{:04X}", c as u32);
            }
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

/// Shortest round-trip form, always a TOML float (`30.0`, `1e-7`).
fn fmt_f(x: f64) -> String {
    format!("{x:?}")
}

fn fmt_v(v: &Vec3) -> String {
    format!("[{}, {}, {}]", fmt_f(v.x), fmt_f(v.y), fmt_f(v.z))
}

fn fmt_q(r: &Rot) -> String {
    let q = quat(r);
    format!(
        "[{}, {}, {}, {}]",
        fmt_f(q[0]),
        fmt_f(q[1]),
        fmt_f(q[2]),
        fmt_f(q[3])
    )
}

fn fmt_key(k: &str) -> String {
    if !k.is_empty()
        && k.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        k.to_string()
    } else {
        toml_string(k)
    }
}

/// An inline TOML value.
fn fmt_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => toml_string(s),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => fmt_f(*f),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => d.to_string(),
        toml::Value::Array(a) => {
            let items: Vec<String> = a.iter().map(fmt_value).collect();
            format!("[{}]", items.join(", "))
        }
        toml::Value::Table(t) => {
            let items: Vec<String> = t
                .iter()
                .map(|(k, v)| format!("{} = {}", fmt_key(k), fmt_value(v)))
                .collect();
            format!("{{ {} }}", items.join(", "))
        }
    }
}

fn vec_value(v: &Vec3) -> toml::Value {
    toml::Value::Array(vec![v.x.into(), v.y.into(), v.z.into()])
}

fn quat_value(r: &Rot) -> toml::Value {
    toml::Value::Array(quat(r).iter().map(|x| toml::Value::Float(*x)).collect())
}

fn num(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn num_array<const N: usize>(v: Option<&toml::Value>) -> Option<[f64; N]> {
    let a = v?.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = num(x)?;
    }
    Some(out)
}

fn unit3(v: Option<&toml::Value>) -> Option<Vec3> {
    let a = num_array::<3>(v)?;
    let x = v3(&a);
    (x.norm() > 0.0).then(|| x.normalize())
}

/// Header comment lines of a case file.
pub struct CaseHeader<'a> {
    pub index: u64,
    pub seed: u64,
    pub case_seed: u64,
    pub base_name: &'a str,
    pub base_hash: u64,
}

fn write_case(d: &Draft, base: &Base, name: &str, duration_s: f64, h: &CaseHeader) -> String {
    let mut o = String::with_capacity(4096);
    let _ = writeln!(
        o,
        "# cmt campaign case {} (dispersion {DISPERSION}, family {:?})",
        h.index,
        d.family.as_str()
    );
    let _ = writeln!(
        o,
        "# base scenario {:?} (FNV-1a 64 of its text {:016x})",
        h.base_name, h.base_hash
    );
    let _ = writeln!(
        o,
        "# campaign seed {}, case index {}: case seed 0x{:016x} (ChaCha8Rng keyed by SplitMix64 of it)",
        h.seed, h.index, h.case_seed
    );
    let _ = writeln!(o, "# reproduce: cmt sim THIS_FILE --out DIR");
    let _ = writeln!(o, "name = {}", toml_string(name));
    let _ = writeln!(o, "duration_s = {}", fmt_f(duration_s));

    // limits: the base's two sets, exactly as written there
    let _ = writeln!(o, "\n[limits]\ncontroller = \"{}\"", d.controller.as_str());
    let lim = base.raw.get("limits").and_then(|v| v.as_table());
    for set in ["RWA", "RCS"] {
        let _ = writeln!(o, "[limits.{set}]");
        let t = lim.and_then(|l| l.get(set)).and_then(|v| v.as_table());
        for k in ["rate_deg_s", "accel_deg_s2"] {
            if let Some(v) = t.and_then(|t| t.get(k)) {
                let _ = writeln!(o, "{k} = {}", fmt_value(v));
            }
        }
    }
    for v in &d.inertial {
        let _ = writeln!(o, "\n[[inertial_vector]]\nname = {}", toml_string(&v.name));
        match &v.table {
            Some(knots) => {
                let items: Vec<String> = knots
                    .iter()
                    .map(|(t, dir)| {
                        format!("{{ t_s = {}, direction = {} }}", fmt_value(t), fmt_v(dir))
                    })
                    .collect();
                let _ = writeln!(o, "table = [{}]", items.join(", "));
            }
            None => {
                let _ = writeln!(o, "direction = {}", fmt_v(&v.dir));
                if let Some(nu) = &v.nu_deg_s {
                    let _ = writeln!(o, "angular_velocity_deg_s = {}", fmt_v(nu));
                }
            }
        }
    }
    for (n, b) in &d.body {
        let _ = writeln!(
            o,
            "\n[[body_vector]]\nname = {}\ndirection = {}",
            toml_string(n),
            fmt_v(b)
        );
    }
    for c in &d.cons {
        let _ = writeln!(o, "\n[[constraint]]\nname = {}", toml_string(&c.name));
        let _ = writeln!(o, "celestial = {}", toml_string(&c.celestial));
        let _ = writeln!(o, "body = {}", toml_string(&c.body));
        let _ = writeln!(o, "half_angle_deg = {}", fmt_f(c.half_angle_deg));
        let _ = writeln!(o, "max_time_s = {}", fmt_f(c.max_time_s));
        let _ = writeln!(o, "decay_rate = {}", fmt_f(c.decay_rate));
        let _ = writeln!(o, "type = {}", toml_string(&c.ctype));
        let _ = writeln!(o, "drop_keep = {}", toml_string(&c.drop_keep));
        if let Some(s) = c.sun {
            let _ = writeln!(o, "sun = {s}");
        }
    }
    let _ = writeln!(o, "\n[acm]\ninitial_attitude = {}", fmt_q(&d.q0));
    for s in &d.segments {
        let _ = writeln!(o, "\n[[acm.segment]]");
        if let Some(k) = s.get("kind") {
            let _ = writeln!(o, "kind = {}", fmt_value(k));
        }
        for (k, v) in s.iter().filter(|(k, _)| k.as_str() != "kind") {
            let _ = writeln!(o, "{} = {}", fmt_key(k), fmt_value(v));
        }
    }
    // sections copied from the base: [cmt] and [plant] always, every other one for the `base` family
    let owned = [
        "name",
        "duration_s",
        "limits",
        "inertial_vector",
        "body_vector",
        "constraint",
        "acm",
    ];
    let mut extra = toml::Table::new();
    for (k, v) in &base.raw {
        if owned.contains(&k.as_str()) {
            continue;
        }
        if d.copy_all || k == "cmt" || k == "plant" {
            extra.insert(k.clone(), v.clone());
        }
    }
    if let Some(t) = d.drop_timeout_s {
        let cmt = extra
            .entry("cmt")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(c) = cmt.as_table_mut() {
            c.insert("drop_timeout_s".into(), toml::Value::Float(t));
        }
    }
    for (k, v) in &extra {
        let mut one = toml::Table::new();
        one.insert(k.clone(), v.clone());
        if let Ok(s) = toml::to_string(&one) {
            let _ = write!(o, "\n{s}");
        }
    }
    o
}

// ---------------------------------------------------------------------------------------------------
// geometry helpers

/// One eigen-axis slew of a draft: `to = from · exp(axis · angle)`.
#[derive(Clone, Copy)]
struct Slew {
    from: Rot,
    axis: Vec3,
    angle: f64,
}

impl Slew {
    fn at(&self, f: f64) -> Rot {
        self.from * exp_rot(&(self.axis * (self.angle * f)))
    }
    fn to(&self) -> Rot {
        self.at(1.0)
    }
    /// Inertial direction of body vector `b` at fraction `f` of the slew.
    fn point(&self, b: &Vec3, f: f64) -> Vec3 {
        to_inertial(&self.at(f), b)
    }
}

struct Ctx<'a> {
    base: &'a Base,
    limits: Limits,
}

impl Ctx<'_> {
    fn controller(&self, rng: &mut CaseRng) -> Controller {
        if rng.chance(0.35) {
            Controller::Rwa
        } else {
            Controller::Rcs
        }
    }

    fn max_slew(&self, c: Controller) -> f64 {
        match c {
            Controller::Rwa => 90f64.to_radians(),
            Controller::Rcs => 170f64.to_radians(),
        }
    }

    /// A slew segment along `s` with ACM rate and acceleration within (65 %) or beyond (35 %) the
    /// active ellipsoids along the slew axis. Returns the segment and whether it is beyond.
    fn slew_segment(&self, rng: &mut CaseRng, c: Controller, s: &Slew) -> (toml::Table, bool) {
        let set = self.limits.set(c);
        let wl = Ellipsoid::new(set.rate).max_along(&s.axis);
        let al = Ellipsoid::new(set.accel).max_along(&s.axis);
        let within = |rng: &mut CaseRng| rng.range(0.3, 0.95);
        let beyond = |rng: &mut CaseRng| rng.range(1.1, 3.0);
        let (fw, fa, out) = if rng.chance(0.65) {
            (within(rng), within(rng), false)
        } else {
            match rng.int(0, 2) {
                0 => (beyond(rng), within(rng), true),
                1 => (within(rng), beyond(rng), true),
                _ => (beyond(rng), beyond(rng), true),
            }
        };
        let mut t = toml::Table::new();
        t.insert("kind".into(), "slew".into());
        t.insert("to".into(), quat_value(&s.to()));
        t.insert(
            "max_rate_deg_s".into(),
            toml::Value::Float((wl * fw).to_degrees()),
        );
        t.insert(
            "max_accel_deg_s2".into(),
            toml::Value::Float((al * fa).to_degrees()),
        );
        (t, out)
    }

    fn drop_timeout(&self, rng: &mut CaseRng) -> Option<f64> {
        rng.chance(0.1).then(|| rng.range(120.0, 600.0).round())
    }
}

fn hold(duration: f64) -> toml::Table {
    let mut t = toml::Table::new();
    t.insert("kind".into(), "hold".into());
    t.insert("duration_s".into(), toml::Value::Float(duration));
    t
}

/// Separation − Θ at the start (ACM's initial attitude, t = 0) of every AVOID constraint, rad.
pub fn start_margins(sc: &Scenario) -> Result<Vec<(String, f64)>, String> {
    let ivp = Ivp::new(sc.inertial.clone(), sc.body.clone()).map_err(|e| e.to_string())?;
    let r0 = rot(&sc.acm_initial);
    let mut out = Vec::new();
    for c in &sc.constraints {
        if c.ctype != ConstraintType::Avoid.code() {
            continue;
        }
        let (cv, _) = ivp
            .inertial_at(c.celestial.as_str(), 0.0)
            .map_err(|e| e.to_string())?;
        let b = ivp.body(c.body.as_str()).map_err(|e| e.to_string())?;
        out.push((
            c.name.as_str().to_string(),
            angle_between(&to_body(&r0, &cv), &b) - c.half_angle,
        ));
    }
    Ok(out)
}

/// Facts about an accepted case.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseFacts {
    pub family: Family,
    pub controller: Controller,
    pub n_avoid: u32,
    pub n_timed: u32,
    pub n_sun: u32,
    pub n_moving: u32,
    pub acm_beyond_limits: bool,
    /// ACM's final attitude has a body vector inside an AVOID cone when its last slew ends.
    pub parked_inside: bool,
    /// ACM's final attitude stays [`GOAL_MARGIN_DEG`] outside every AVOID cone from the end of its last
    /// slew to the end of the run: CMT is expected to rejoin.
    pub expect_rejoin: bool,
    /// When ACM's last slew (or scan) ends; ACM holds from then on, s.
    pub acm_slew_end_s: f64,
    pub duration_s: f64,
    pub attempts: u32,
    /// The route oracle's verdict ([`super::oracle`]) when a rejoin is expected: from the start
    /// attitude to ACM's final one, every AVOID cone kept out.
    pub route: Option<super::oracle::Verdict>,
}

/// End of the last moving segment of ACM's script, s.
fn slew_end(acm: &Acm, segments: &[Segment]) -> f64 {
    let last_moving = segments
        .iter()
        .enumerate()
        .filter(|(i, s)| !matches!(s, Segment::Hold { .. }) && acm.segment_start(*i).is_some())
        .map(|(i, _)| i)
        .next_back();
    match last_moving {
        None => 0.0,
        Some(i) => (i + 1..segments.len())
            .find_map(|j| acm.segment_start(j))
            .unwrap_or_else(|| acm.total_duration()),
    }
}

/// The duration a case gets: ACM's script, or the script at the smallest semi-axes of the active
/// ellipsoids if longer, plus [`SETTLE_S`], rounded up to 10 s.
fn duration_for(sc: &Scenario) -> Result<f64, String> {
    let set = sc.limits.active_set();
    let (wmin, amin) = (
        Ellipsoid::new(set.rate).min_axis(),
        Ellipsoid::new(set.accel).min_axis(),
    );
    let limited: Vec<Segment> = sc
        .segments
        .iter()
        .map(|s| match s.clone() {
            Segment::Slew {
                to,
                max_rate,
                max_accel,
            } => Segment::Slew {
                to,
                max_rate: max_rate.min(wmin),
                max_accel: max_accel.min(amin),
            },
            Segment::Point {
                body,
                target,
                max_rate,
                max_accel,
            } => Segment::Point {
                body,
                target,
                max_rate: max_rate.min(wmin),
                max_accel: max_accel.min(amin),
            },
            other => other,
        })
        .collect();
    let a = Acm::new(sc.acm_initial, sc.segments.clone()).map_err(|e| e.to_string())?;
    let b = Acm::new(sc.acm_initial, limited).map_err(|e| e.to_string())?;
    let t = a.total_duration().max(b.total_duration()) + SETTLE_S;
    Ok((t / 10.0).ceil() * 10.0)
}

/// Check a parsed case: every AVOID cone [`START_MARGIN_DEG`] outside at the start. Returns the facts,
/// or why the draw is rejected.
fn check(sc: &Scenario) -> Result<CaseFacts, String> {
    let margin = START_MARGIN_DEG.to_radians();
    for (name, m) in start_margins(sc)? {
        if m < margin {
            return Err(format!(
                "starts {:.2}° from the edge of {name}",
                m.to_degrees()
            ));
        }
    }
    let ivp = Ivp::new(sc.inertial.clone(), sc.body.clone()).map_err(|e| e.to_string())?;
    let acm = Acm::new(sc.acm_initial, sc.segments.clone()).map_err(|e| e.to_string())?;
    let t_end = slew_end(&acm, &sc.segments);
    let rg = rot(&acm.final_q());
    let mut expect_rejoin = true;
    let mut parked_inside = false;
    let (mut n_avoid, mut n_timed, mut n_sun) = (0, 0, 0);
    for c in &sc.constraints {
        if c.ctype != ConstraintType::Avoid.code() {
            continue;
        }
        n_avoid += 1;
        n_timed += (c.max_time > 0.0) as u32;
        n_sun += (c.sun != 0) as u32;
        let b = ivp.body(c.body.as_str()).map_err(|e| e.to_string())?;
        let mut t = t_end;
        loop {
            let (cv, _) = ivp
                .inertial_at(c.celestial.as_str(), t)
                .map_err(|e| e.to_string())?;
            let sep = angle_between(&to_body(&rg, &cv), &b);
            if t == t_end && sep < c.half_angle {
                parked_inside = true;
            }
            if sep < c.half_angle + GOAL_MARGIN_DEG.to_radians() {
                expect_rejoin = false;
            }
            if t >= sc.duration_s {
                break;
            }
            t = (t + 10.0).min(sc.duration_s);
        }
    }
    let n_moving = sc
        .inertial
        .iter()
        .filter(|(_, m)| !matches!(m, cmt_ivp::InertialModel::Fixed { .. }))
        .count() as u32;
    Ok(CaseFacts {
        family: Family::Random,
        controller: Controller::try_from(sc.limits.active).unwrap_or(Controller::Rcs),
        n_avoid,
        n_timed,
        n_sun,
        n_moving,
        acm_beyond_limits: false,
        parked_inside,
        expect_rejoin,
        acm_slew_end_s: t_end,
        duration_s: sc.duration_s,
        attempts: 0,
        route: if expect_rejoin {
            Some(super::oracle::verdict(sc, &rg)?)
        } else {
            None
        },
    })
}

// ---------------------------------------------------------------------------------------------------
// the families

/// A random slew of 20° up to the controller's maximum from `from`.
fn random_slew(rng: &mut CaseRng, from: Rot, max: f64, min_deg: f64) -> Slew {
    Slew {
        from,
        axis: rng.unit(),
        angle: rng.range(min_deg.to_radians(), max),
    }
}

/// A hard cone or, with probability `p_timed`, a timed one; Θ in degrees from the given ranges.
fn cone(
    rng: &mut CaseRng,
    name: &str,
    cel: &str,
    body: &str,
    hard_deg: (f64, f64),
    timed_deg: (f64, f64),
    p_timed: f64,
) -> ConsDraft {
    if rng.chance(p_timed) {
        let th = rng.deg(timed_deg.0, timed_deg.1);
        let t = rng.range(20.0, 150.0).round();
        let r = (rng.range(0.1, 3.0) * 100.0).round() / 100.0;
        ConsDraft::hard(name, cel, body, th).timed(t, r)
    } else {
        ConsDraft::hard(name, cel, body, rng.deg(hard_deg.0, hard_deg.1))
    }
}

/// Make one non-Sun inertial vector move at 0.002–0.02 °/s along a great circle.
fn maybe_move(rng: &mut CaseRng, d: &mut Draft, p: f64) {
    if !rng.chance(p) {
        return;
    }
    let candidates: Vec<usize> = (0..d.inertial.len())
        .filter(|&i| d.inertial[i].name != "SUN" && d.inertial[i].table.is_none())
        .collect();
    if candidates.is_empty() {
        return;
    }
    let i = *rng.pick(&candidates);
    let axis = rng.perp(&d.inertial[i].dir);
    let rate = rng.range(0.002, 0.02);
    d.inertial[i].nu_deg_s = Some(axis * rate);
}

fn fixed(name: &str, dir: Vec3) -> InertialDraft {
    InertialDraft {
        name: name.into(),
        dir,
        nu_deg_s: None,
        table: None,
    }
}

fn new_draft(family: Family, controller: Controller, q0: Rot) -> Draft {
    Draft {
        family,
        controller,
        inertial: Vec::new(),
        body: Vec::new(),
        cons: Vec::new(),
        q0,
        segments: Vec::new(),
        drop_timeout_s: None,
        copy_all: false,
        acm_beyond_limits: false,
    }
}

/// Separation − Θ at the start attitude `r0` of a cone about inertial `c` on body vector `b`.
fn start_sep(r0: &Rot, c: &Vec3, b: &Vec3) -> f64 {
    angle_between(&to_body(r0, c), b)
}

fn gen_single(rng: &mut CaseRng, cx: &Ctx) -> Draft {
    let ctrl = cx.controller(rng);
    let r0 = rng.rotation();
    let s = random_slew(rng, r0, cx.max_slew(ctrl), 40.0);
    let x = if rng.chance(0.3) {
        Vec3::x()
    } else {
        rng.unit()
    };
    let cel = if rng.chance(0.5) { "SUN" } else { "C1" };
    let mut c = cone(rng, "CONE", cel, "X", (10.0, 50.0), (10.0, 50.0), 0.4);
    if c.max_time_s > 0.0 {
        c.max_time_s = rng.range(20.0, 120.0).round();
        c.decay_rate = (rng.range(0.2, 3.0) * 100.0).round() / 100.0;
    }
    let th = c.half_angle_deg.to_radians();
    let margin = START_MARGIN_DEG.to_radians() + 0.2f64.to_radians();
    let u = rng.f64();
    let mut dir = rng.unit();
    for _ in 0..50 {
        dir = if u < 0.6 {
            let f = rng.range(0.3, 0.7);
            let a = rng.range(0.0, 0.8) * th;
            rng.offset(&s.point(&x, f), a)
        } else if u < 0.85 {
            let a = rng.range(0.0, 0.7) * th;
            rng.offset(&s.point(&x, 1.0), a)
        } else {
            let f = rng.range(0.2, 0.8);
            let a = th + rng.deg(1.0, 15.0);
            rng.offset(&s.point(&x, f), a)
        };
        if start_sep(&r0, &dir, &x) >= th + margin {
            break;
        }
    }
    let mut d = new_draft(Family::Single, ctrl, r0);
    d.inertial.push(fixed(cel, dir));
    d.body.push(("X".into(), x));
    if rng.chance(0.3) {
        c.drop_keep = "DROP".into();
    }
    d.cons.push(c);
    let (seg, beyond) = cx.slew_segment(rng, ctrl, &s);
    d.segments.push(seg);
    d.acm_beyond_limits = beyond;
    maybe_move(rng, &mut d, 0.2);
    d.drop_timeout_s = cx.drop_timeout(rng);
    d
}

fn gen_overlap(rng: &mut CaseRng, cx: &Ctx) -> Draft {
    let ctrl = cx.controller(rng);
    let r0 = rng.rotation();
    let s = random_slew(rng, r0, cx.max_slew(ctrl), 60.0);
    let b1 = rng.unit();
    let a = rng.deg(20.0, 90.0);
    let b2 = rng.offset(&b1, a);
    let tha = rng.deg(20.0, 40.0);
    let thb = rng.deg(25.0, 50.0);
    let margin = START_MARGIN_DEG.to_radians() + 0.2f64.to_radians();
    let (mut c1, mut c2) = (rng.unit(), rng.unit());
    for _ in 0..50 {
        let (f, a) = (rng.range(0.35, 0.65), rng.range(0.0, 0.5) * tha);
        c1 = rng.offset(&s.point(&b1, f), a);
        let lo = (thb - tha).abs() + 2f64.to_radians();
        let gamma = rng.range(lo.max(0.4 * (tha + thb)), 0.9 * (tha + thb));
        c2 = rng.offset(&c1, gamma);
        if start_sep(&r0, &c1, &b1) >= tha + margin && start_sep(&r0, &c2, &b1) >= thb + margin {
            break;
        }
    }
    let n1 = if rng.chance(0.3) { "SUN" } else { "C1" };
    let mut d = new_draft(Family::Overlap, ctrl, r0);
    d.inertial.push(fixed(n1, c1));
    d.inertial.push(fixed("C2", c2));
    d.body.push(("B1".into(), b1));
    d.body.push(("B2".into(), b2));
    d.cons.push(ConsDraft::hard("A", n1, "B1", tha));
    d.cons.push(ConsDraft::hard("B", "C2", "B1", thb));
    if rng.chance(0.8) {
        let thc = rng.deg(10.0, 25.0);
        let mut c3 = rng.unit();
        for _ in 0..50 {
            let (f, a) = (rng.range(0.2, 0.8), rng.range(0.0, 0.6) * thc);
            c3 = rng.offset(&s.point(&b2, f), a);
            if start_sep(&r0, &c3, &b2) >= thc + margin {
                break;
            }
        }
        d.inertial.push(fixed("C3", c3));
        let t = rng.range(30.0, 100.0).round();
        let r = (rng.range(0.5, 2.0) * 100.0).round() / 100.0;
        d.cons
            .push(ConsDraft::hard("C", "C3", "B2", thc).timed(t, r));
    }
    if n1 != "SUN" && rng.chance(0.3) {
        let b3 = rng.unit();
        let th = rng.deg(15.0, 40.0);
        let mut sun = rng.unit();
        for _ in 0..50 {
            sun = rng.unit();
            if start_sep(&r0, &sun, &b3) >= th + margin {
                break;
            }
        }
        d.inertial.push(fixed("SUN", sun));
        d.body.push(("B3".into(), b3));
        let mut c = ConsDraft::hard("S", "SUN", "B3", th);
        if rng.chance(0.5) {
            c.drop_keep = "DROP".into();
        }
        d.cons.push(c);
    }
    let (seg, beyond) = cx.slew_segment(rng, ctrl, &s);
    d.segments.push(seg);
    d.segments.push(hold(100.0));
    d.acm_beyond_limits = beyond;
    maybe_move(rng, &mut d, 0.2);
    d.drop_timeout_s = cx.drop_timeout(rng);
    d
}

fn gen_shared(rng: &mut CaseRng, cx: &Ctx) -> Draft {
    let ctrl = cx.controller(rng);
    let beta = rng.deg(25.0, 60.0);
    let b1 = rng.unit();
    let b2 = rng.offset(&b1, beta);
    let tha = rng.deg(45.0, 95.0);
    let thb = (tha + rng.deg(5.0, 30.0)).min((180.0f64 - 10.0).to_radians() - beta / 2.0);
    let margin = START_MARGIN_DEG.to_radians() + 0.2f64.to_radians();
    let legal =
        |cb: &Vec3, m: f64| angle_between(cb, &b1) >= tha + m && angle_between(cb, &b2) >= thb + m;
    // the Sun in body axes at the start: legal with margin (rejection sampling; the legal region is
    // at least a 10° cap around −(b1 + b2))
    let mut cb0 = -(b1 + b2).normalize();
    for _ in 0..200 {
        let c = rng.unit();
        if legal(&c, margin) {
            cb0 = c;
            break;
        }
    }
    let sun = rng.unit();
    // r0 maps body cb0 onto inertial `sun`, with a random roll about it
    let align = |rng: &mut CaseRng, cb: &Vec3| -> Rot {
        let r = UnitQuaternion::rotation_between(cb, &sun).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(rng.perp(cb)),
                std::f64::consts::PI,
            )
        });
        let roll = UnitQuaternion::from_axis_angle(
            &Unit::new_normalize(*cb),
            rng.range(0.0, std::f64::consts::TAU),
        );
        r * roll
    };
    let r0 = align(rng, &cb0);
    // the goal: the Sun legal at the goal (70 %) or inside a cone (30 %)
    let park = rng.chance(0.3);
    let mut rg = r0;
    for _ in 0..200 {
        let cbg = if park {
            let (b, th) = if rng.chance(0.5) {
                (b1, tha)
            } else {
                (b2, thb)
            };
            let a = rng.range(0.3, 0.9) * th;
            rng.offset(&b, a)
        } else {
            let c = rng.unit();
            if !legal(&c, 1f64.to_radians()) {
                continue;
            }
            c
        };
        let g = align(rng, &cbg);
        let ang = (r0.inverse() * g).angle();
        if ang >= 30f64.to_radians() && ang <= cx.max_slew(ctrl) {
            rg = g;
            break;
        }
    }
    let e = r0.inverse() * rg;
    let (axis, angle) = match e.axis_angle() {
        Some((a, ang)) => (a.into_inner(), ang),
        None => (Vec3::x(), 0.0),
    };
    let s = Slew {
        from: r0,
        axis,
        angle,
    };
    let name = if rng.chance(0.6) { "SUN" } else { "C1" };
    let mut d = new_draft(Family::Shared, ctrl, r0);
    d.inertial.push(fixed(name, sun));
    d.body.push(("B1".into(), b1));
    d.body.push(("B2".into(), b2));
    d.cons.push(ConsDraft::hard("A", name, "B1", tha));
    let mut cb = ConsDraft::hard("B", name, "B2", thb);
    if rng.chance(0.5) {
        cb = cb.timed(
            rng.range(60.0, 150.0).round(),
            (rng.range(0.5, 2.0) * 100.0).round() / 100.0,
        );
    }
    if rng.chance(0.3) {
        cb.drop_keep = "DROP".into();
    }
    d.cons.push(cb);
    let (seg, beyond) = cx.slew_segment(rng, ctrl, &s);
    d.segments.push(seg);
    d.segments.push(hold(100.0));
    d.acm_beyond_limits = beyond;
    d.drop_timeout_s = cx.drop_timeout(rng);
    d
}

/// One slew from `r0` of at least `min_deg`, and with probability `p_second` a second one (at least
/// 20°) from where it ends.
fn slews(rng: &mut CaseRng, r0: Rot, max: f64, min_deg: f64, p_second: f64) -> Vec<Slew> {
    let mut out = vec![random_slew(rng, r0, max, min_deg)];
    if rng.chance(p_second) {
        let from = out[0].to();
        out.push(random_slew(rng, from, max, 20.0));
    }
    out
}

/// ACM's script of slews: each a segment ([`Ctx::slew_segment`]), a 30–120 s hold between two; and
/// whether some slew is beyond the limits.
fn push_slews(rng: &mut CaseRng, cx: &Ctx, d: &mut Draft, slews: &[Slew]) {
    let mut beyond = false;
    for (i, s) in slews.iter().enumerate() {
        if i > 0 {
            d.segments.push(hold(rng.range(30.0, 120.0).round()));
        }
        let (seg, b) = cx.slew_segment(rng, d.controller, s);
        beyond |= b;
        d.segments.push(seg);
    }
    d.acm_beyond_limits = beyond;
}

fn gen_random(rng: &mut CaseRng, cx: &Ctx) -> Draft {
    let ctrl = cx.controller(rng);
    let r0 = rng.rotation();
    let max = cx.max_slew(ctrl);
    let slews = slews(rng, r0, max, 20.0, 0.3);
    let nc = rng.int(1, 4) as usize;
    let nb = rng.int(1, nc.min(3) as u64) as usize;
    let bodies: Vec<(String, Vec3)> = (0..nb)
        .map(|i| (format!("B{}", i + 1), rng.unit()))
        .collect();
    let sun_first = rng.chance(0.6);
    let margin = START_MARGIN_DEG.to_radians() + 0.2f64.to_radians();
    let mut d = new_draft(Family::Random, ctrl, r0);
    let mut n_avoid = 0;
    for j in 0..nc {
        let (bname, b) = rng.pick(&bodies).clone();
        // reuse an existing inertial vector (shared celestial, Table 4 style) or a new one
        let reuse = !d.inertial.is_empty() && rng.chance(0.3);
        let mut c = cone(rng, "", "", &bname, (10.0, 45.0), (8.0, 30.0), 0.3);
        if c.max_time_s == 0.0 && rng.chance(0.15) {
            c.half_angle_deg = rng.range(45.0, 80.0);
        }
        let th = c.half_angle_deg.to_radians();
        let cel = if reuse {
            let i = rng.int(0, d.inertial.len() as u64 - 1) as usize;
            let cv = d.inertial[i].dir;
            // shrink the cone if the start is too close
            let sep = start_sep(&r0, &cv, &b);
            if sep < th + margin {
                let th2 = sep - margin;
                if th2 < 5f64.to_radians() {
                    continue;
                }
                c.half_angle_deg = th2.to_degrees();
            }
            d.inertial[i].name.clone()
        } else {
            let name = if j == 0 && sun_first {
                "SUN".to_string()
            } else {
                format!("C{}", d.inertial.len() + 1)
            };
            let near = rng.chance(0.65);
            let s = *rng.pick(&slews);
            let mut dir = rng.unit();
            for _ in 0..50 {
                dir = if near {
                    let f = if rng.chance(0.12) {
                        1.0
                    } else {
                        rng.range(0.1, 0.9)
                    };
                    let a = rng.range(0.0, 1.3) * th;
                    rng.offset(&s.point(&b, f), a)
                } else {
                    rng.unit()
                };
                if start_sep(&r0, &dir, &b) >= th + margin {
                    break;
                }
            }
            d.inertial.push(fixed(&name, dir));
            name
        };
        c.name = format!("K{}", j + 1);
        c.celestial = cel;
        let u = rng.f64();
        if n_avoid > 0 && u < 0.05 {
            c.ctype = "DETECT".into();
        } else if n_avoid > 0 && u < 0.10 {
            c.ctype = "OFF".into();
        } else {
            n_avoid += 1;
        }
        if rng.chance(0.3) {
            c.drop_keep = "DROP".into();
        }
        d.cons.push(c);
    }
    // body vectors actually used, in order
    for (n, b) in &bodies {
        if d.cons.iter().any(|c| &c.body == n) {
            d.body.push((n.clone(), *b));
        }
    }
    push_slews(rng, cx, &mut d, &slews);
    maybe_move(rng, &mut d, 0.25);
    d.drop_timeout_s = cx.drop_timeout(rng);
    d
}

/// The geometries a local law can stall in (issue: always find the way back), each across the first
/// of one or two slews of body vector B1: two or three overlapping hard cones (0); a hard cone, the
/// Sun's in 60 %, overlapping a timed one (1); a ring of four to six small cones round a point of the
/// path, closed or with one gap, or (a quarter of the rings) round ACM's goal (2); two cones with a
/// 1–6° corridor between them (3). Then cones up to three to five in all, on B1 or a second body
/// vector, near the path.
fn gen_stall(rng: &mut CaseRng, cx: &Ctx) -> Draft {
    let ctrl = cx.controller(rng);
    let r0 = rng.rotation();
    let slews = slews(rng, r0, cx.max_slew(ctrl), 50.0, 0.4);
    let b1 = if rng.chance(0.3) {
        Vec3::x()
    } else {
        rng.unit()
    };
    let mid = slews[0].point(&b1, rng.range(0.35, 0.65));
    let mut d = new_draft(Family::Stall, ctrl, r0);
    d.body.push(("B1".into(), b1));
    let add = |d: &mut Draft, cel: &str, dir: Vec3, c: ConsDraft| {
        if !d.inertial.iter().any(|v| v.name == cel) {
            d.inertial.push(fixed(cel, dir));
        }
        let mut c = c;
        c.name = format!("K{}", d.cons.len() + 1);
        c.celestial = cel.into();
        d.cons.push(c);
    };
    let name = |d: &Draft| format!("C{}", d.inertial.len() + 1);
    match rng.int(0, 3) {
        0 => {
            let n = rng.int(2, 3);
            let a0 = rng.deg(0.0, 8.0);
            let mut c = rng.offset(&mid, a0);
            let mut th = rng.deg(15.0, 35.0);
            for _ in 0..n {
                let cel = name(&d);
                add(&mut d, &cel, c, ConsDraft::hard("", "", "B1", th));
                let th2 = rng.deg(12.0, 35.0);
                let gamma = rng.range(0.5, 0.9) * (th + th2);
                c = rng.offset(&c, gamma);
                th = th2;
            }
        }
        1 => {
            let th_h = rng.deg(15.0, 35.0);
            let th_t = rng.deg(12.0, 30.0);
            let a0 = rng.deg(0.0, 8.0);
            let c_h = rng.offset(&mid, a0);
            let gamma = rng.range(0.4, 0.9) * (th_h + th_t);
            let c_t = rng.offset(&c_h, gamma);
            let cel = if rng.chance(0.6) {
                "SUN".to_string()
            } else {
                name(&d)
            };
            add(&mut d, &cel, c_h, ConsDraft::hard("", "", "B1", th_h));
            let t = rng.range(40.0, 150.0).round();
            let r = (rng.range(0.2, 2.0) * 100.0).round() / 100.0;
            let cel = name(&d);
            add(
                &mut d,
                &cel,
                c_t,
                ConsDraft::hard("", "", "B1", th_t).timed(t, r),
            );
        }
        2 => {
            let k = rng.int(4, 6) as usize;
            let th = rng.deg(6.0, 12.0);
            // cone centres 2ρ·sin(π/k) apart on a circle of radius ρ: overlapping below 2Θ
            let spacing = 2.0 * th * rng.range(0.75, 0.95);
            let rho = (spacing / (2.0 * (std::f64::consts::PI / k as f64).sin())).min(1.2);
            let centre = if rng.chance(0.25) {
                slews[slews.len() - 1].point(&b1, 1.0)
            } else {
                mid
            };
            let gap = rng.chance(0.5).then(|| rng.int(0, k as u64 - 1) as usize);
            let p = rng.perp(&centre);
            for j in (0..k).filter(|j| Some(*j) != gap) {
                let turn = exp_rot(&(centre * (2.0 * std::f64::consts::PI * j as f64 / k as f64)));
                let c = turn * (exp_rot(&(p * rho)) * centre);
                let cel = name(&d);
                add(&mut d, &cel, c, ConsDraft::hard("", "", "B1", th));
            }
        }
        _ => {
            let (tha, thb) = (rng.deg(12.0, 35.0), rng.deg(12.0, 35.0));
            let gap = rng.deg(1.0, 6.0);
            let ax = rng.perp(&mid);
            let a = exp_rot(&(ax * (tha + 0.5 * gap + rng.deg(-3.0, 3.0)))) * mid;
            let b = exp_rot(&(ax * -(thb + 0.5 * gap))) * mid;
            for (c, th) in [(a, tha), (b, thb)] {
                let cel = name(&d);
                add(&mut d, &cel, c, ConsDraft::hard("", "", "B1", th));
            }
        }
    }
    // more cones, up to three to five in all, near the path: on B1, or on a second body vector
    let total = rng.int(3, 5) as usize;
    let b2 = rng.unit();
    while d.cons.len() < total {
        let (bn, b) = if rng.chance(0.4) {
            ("B2", b2)
        } else {
            ("B1", b1)
        };
        let c = cone(rng, "", "", bn, (10.0, 30.0), (8.0, 25.0), 0.3);
        let s = *rng.pick(&slews);
        let (f, a) = (rng.range(0.1, 0.9), rng.range(0.0, 1.3));
        let dir = rng.offset(&s.point(&b, f), a * c.half_angle_deg.to_radians());
        let cel = name(&d);
        add(&mut d, &cel, dir, c);
        if bn == "B2" && !d.body.iter().any(|(n, _)| n == "B2") {
            d.body.push(("B2".into(), b2));
        }
    }
    for c in d.cons.iter_mut() {
        if rng.chance(0.3) {
            c.drop_keep = "DROP".into();
        }
    }
    push_slews(rng, cx, &mut d, &slews);
    d.segments.push(hold(100.0));
    maybe_move(rng, &mut d, 0.15);
    d.drop_timeout_s = cx.drop_timeout(rng);
    d
}

/// The base scenario perturbed (see the module docs); `None` if the base's file cannot be read back.
fn gen_base(rng: &mut CaseRng, cx: &Ctx) -> Option<Draft> {
    let raw = &cx.base.raw;
    let sc = &cx.base.scenario;
    let base_ctrl = Controller::try_from(sc.limits.active).unwrap_or(Controller::Rcs);
    // swap the controller in 30 %; to RWA only when the base's slews fit RWA's slew limit
    let other = match base_ctrl {
        Controller::Rwa => Controller::Rcs,
        Controller::Rcs => Controller::Rwa,
    };
    let swap = rng.chance(0.3);
    let ctrl = if swap && (other == Controller::Rcs || cx.base.max_slew_rad <= cx.max_slew(other)) {
        other
    } else {
        base_ctrl
    };
    let three = 3f64.to_radians();
    let acm = raw.get("acm")?.as_table()?;
    let q0 = rot(&num_array::<4>(acm.get("initial_attitude"))?) * rng.small_rotation(three);
    let mut d = new_draft(Family::Base, ctrl, q0);
    d.copy_all = true;
    for v in raw.get("inertial_vector")?.as_array()? {
        let t = v.as_table()?;
        let name = t.get("name")?.as_str()?.to_string();
        let r = rng.small_rotation(three);
        if let Some(knots) = t.get("table").and_then(|k| k.as_array()) {
            let mut out = Vec::new();
            for k in knots {
                let k = k.as_table()?;
                out.push((k.get("t_s")?.clone(), r * unit3(k.get("direction"))?));
            }
            d.inertial.push(InertialDraft {
                name,
                dir: out.first()?.1,
                nu_deg_s: None,
                table: Some(out),
            });
        } else {
            let dir = r * unit3(t.get("direction"))?;
            let nu = num_array::<3>(t.get("angular_velocity_deg_s")).map(|a| r * v3(&a));
            d.inertial.push(InertialDraft {
                name,
                dir,
                nu_deg_s: nu,
                table: None,
            });
        }
    }
    for v in raw.get("body_vector")?.as_array()? {
        let t = v.as_table()?;
        let name = t.get("name")?.as_str()?.to_string();
        let b0 = unit3(t.get("direction"))?;
        let b = rng.small_rotation(three) * b0;
        d.body.push((name, b));
    }
    if let Some(cons) = raw.get("constraint").and_then(|c| c.as_array()) {
        for v in cons {
            let t = v.as_table()?;
            let s =
                |k: &str, def: &str| t.get(k).and_then(|x| x.as_str()).unwrap_or(def).to_string();
            let th = num(t.get("half_angle_deg")?)? * rng.range(0.9, 1.1);
            let mt = t.get("max_time_s").and_then(num).unwrap_or(0.0);
            let dr = t.get("decay_rate").and_then(num).unwrap_or(0.0);
            let (mt, dr) = if mt > 0.0 {
                (mt * rng.range(0.8, 1.2), dr * rng.range(0.8, 1.2))
            } else {
                (0.0, dr)
            };
            d.cons.push(ConsDraft {
                name: s("name", ""),
                celestial: s("celestial", ""),
                body: s("body", ""),
                half_angle_deg: th.min(179.0),
                max_time_s: mt,
                decay_rate: dr,
                ctype: s("type", "AVOID"),
                drop_keep: s("drop_keep", "KEEP"),
                sun: t.get("sun").and_then(|x| x.as_bool()),
            });
        }
    }
    let mut beyond = false;
    if let Some(segs) = acm.get("segment").and_then(|s| s.as_array()) {
        for v in segs {
            let mut t = v.as_table()?.clone();
            let kind = t.get("kind")?.as_str()?.to_string();
            if kind == "slew" {
                let to = rot(&num_array::<4>(t.get("to"))?) * rng.small_rotation(three);
                t.insert("to".into(), quat_value(&to));
            }
            if let Some(dir) = unit3(t.get("target_direction")) {
                t.insert(
                    "target_direction".into(),
                    vec_value(&(rng.small_rotation(three) * dir)),
                );
            }
            if kind == "slew" || kind == "point" {
                let set = cx.limits.set(ctrl);
                for (k, lim) in [
                    ("max_rate_deg_s", Ellipsoid::new(set.rate).min_axis()),
                    ("max_accel_deg_s2", Ellipsoid::new(set.accel).min_axis()),
                ] {
                    let x = num(t.get(k)?)? * rng.range(0.5, 2.0);
                    beyond |= x.to_radians() > lim;
                    t.insert(k.into(), toml::Value::Float(x));
                }
            }
            d.segments.push(t);
        }
    }
    d.acm_beyond_limits = beyond;
    Some(d)
}

// ---------------------------------------------------------------------------------------------------
// the case

/// One generated case: its file text, the scenario read back from that text (what is simulated, so
/// that `cmt sim` on the file is the same run), and its facts.
pub struct Case {
    pub index: u64,
    pub case_seed: u64,
    pub text: String,
    pub scenario: Scenario,
    pub facts: CaseFacts,
}

/// The family of a case (first draw of its stream).
fn pick_family(rng: &mut CaseRng, base: &Base) -> Family {
    let total: u64 = FAMILY_WEIGHTS.iter().map(|(_, w)| w).sum();
    let mut x = rng.int(0, total - 1);
    let mut f = Family::Random;
    for (fam, w) in FAMILY_WEIGHTS {
        if x < w {
            f = fam;
            break;
        }
        x -= w;
    }
    if f == Family::Base && base.base_family_unsupported.is_some() {
        Family::Random
    } else {
        f
    }
}

/// Generate case `index` of the campaign `seed` over `base`. `path` names the file in messages.
pub fn generate(base: &Base, seed: u64, index: u64, path: &str) -> Result<Case, String> {
    let cs = case_seed(seed, index);
    let mut rng = CaseRng::new(cs);
    let cx = Ctx {
        base,
        limits: base.scenario.limits,
    };
    let mut family = pick_family(&mut rng, base);
    let header = CaseHeader {
        index,
        seed,
        case_seed: cs,
        base_name: &base.scenario.name,
        base_hash: base.hash,
    };
    let name = format!("{}-case-{index:06}", base.scenario.name);
    let mut last_reason = String::new();
    for attempt in 1..=MAX_ATTEMPTS {
        if family == Family::Base && attempt > MAX_ATTEMPTS / 2 {
            family = Family::Random;
        }
        let draft = match family {
            Family::Base => match gen_base(&mut rng, &cx) {
                Some(d) => d,
                None => {
                    family = Family::Random;
                    continue;
                }
            },
            Family::Single => gen_single(&mut rng, &cx),
            Family::Overlap => gen_overlap(&mut rng, &cx),
            Family::Shared => gen_shared(&mut rng, &cx),
            Family::Random => gen_random(&mut rng, &cx),
            Family::Stall => gen_stall(&mut rng, &cx),
        };
        if !draft.cons.iter().any(|c| c.ctype == "AVOID") {
            last_reason = "no AVOID constraint".into();
            continue;
        }
        let text0 = write_case(&draft, base, &name, 1000.0, &header);
        let sc0 = Scenario::from_str(&text0, path)
            .map_err(|e| format!("internal: a generated scenario does not load: {e}\n{text0}"))?;
        let mut dur = duration_for(&sc0)?;
        if family == Family::Base {
            dur = dur.max(base.scenario.duration_s);
        }
        let text = write_case(&draft, base, &name, dur, &header);
        let sc = Scenario::from_str(&text, path)
            .map_err(|e| format!("internal: a generated scenario does not load: {e}\n{text}"))?;
        let checked = check(&sc).and_then(|mut facts| {
            // time for CMT to fly the oracle's route at the slowest rate after ACM's slew, and to
            // settle (a longer run sweeps moving cones further: the route is found again)
            let (mut text, mut sc) = (text, sc);
            for _ in 0..MAX_EXTENSIONS {
                let Some(super::oracle::Verdict::Exists { length }) = facts.route else {
                    return Ok((facts, text, sc));
                };
                let w_min = Ellipsoid::new(sc.limits.active_set().rate).min_axis();
                if length / w_min > ROUTE_FIT_S {
                    return Err(format!(
                        "the oracle's route takes {:.0} s at the slowest rate",
                        length / w_min
                    ));
                }
                let need =
                    ((facts.acm_slew_end_s + length / w_min + SETTLE_S) / 10.0).ceil() * 10.0;
                if need <= sc.duration_s {
                    return Ok((facts, text, sc));
                }
                text = write_case(&draft, base, &name, need, &header);
                sc = Scenario::from_str(&text, path).map_err(|e| {
                    format!("internal: a generated scenario does not load: {e}\n{text}")
                })?;
                facts = check(&sc)?;
            }
            Err("the oracle's route does not fit the run".to_string())
        });
        match checked {
            Ok((mut facts, text, sc)) => {
                facts.family = family;
                facts.acm_beyond_limits = draft.acm_beyond_limits;
                facts.attempts = attempt;
                return Ok(Case {
                    index,
                    case_seed: cs,
                    text,
                    scenario: sc,
                    facts,
                });
            }
            Err(why) => last_reason = why,
        }
    }
    Err(format!(
        "no legal draw in {MAX_ATTEMPTS} attempts (last: {last_reason})"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_is_pinned() {
        // If this fails, the random stream changed (rand_chacha, the seeding or the mixing): every
        // campaign's cases would change. Bump DISPERSION and update the constants deliberately.
        let mut r = CaseRng::new(case_seed(1, 2));
        let xs = [r.next_u64(), r.next_u64(), r.next_u64()];
        let mut z = 0u64;
        assert_eq!(
            splitmix64(&mut z),
            0xe220_a839_7b1d_cdaf,
            "SplitMix64 reference value"
        );
        assert_eq!(case_seed(0, 0), CASE_SEED_0_0, "case seed");
        assert_eq!(xs, PINNED, "ChaCha8 stream");
    }

    const PINNED: [u64; 3] = [
        0x2587_0a66_3d35_bb6e,
        0xb7b4_de08_3ee9_2b14,
        0x4e17_f8a1_578f_31ec,
    ];
    const CASE_SEED_0_0: u64 = 0xa706_dd2f_4d19_7e6f;

    fn paper_like() -> Base {
        let text = include_str!("../../config/campaign/paper_like.toml");
        let sc = Scenario::from_str(text, "paper_like.toml").expect("base is valid");
        Base::new(text.to_string(), sc).expect("base")
    }

    #[test]
    fn generated_cases_are_legal_reproducible_and_cover_the_dispersion() {
        let base = paper_like();
        assert_eq!(base.base_family_unsupported, None);
        let mut fams = std::collections::BTreeMap::new();
        let (mut rwa, mut rcs, mut beyond, mut moving, mut timed, mut park, mut sun) =
            (0, 0, 0, 0, 0, 0, 0);
        let mut cones = [0u32; 11];
        let mut verdicts = std::collections::BTreeMap::new();
        for i in 0..600 {
            let c = generate(&base, 11, i, "case.toml").expect("a legal case");
            // the text is the case: it reads back to the scenario that is simulated
            assert_eq!(
                Scenario::from_str(&c.text, "case.toml").unwrap(),
                c.scenario
            );
            // the same (seed, index) gives the same file, another index another one
            assert_eq!(generate(&base, 11, i, "case.toml").unwrap().text, c.text);
            for (name, m) in start_margins(&c.scenario).unwrap() {
                assert!(
                    m >= START_MARGIN_DEG.to_radians() - 1e-12,
                    "case {i}: {name} starts {m} rad from its edge"
                );
            }
            let f = &c.facts;
            assert!(c.scenario.duration_s >= f.acm_slew_end_s + SETTLE_S);
            for (_, m) in &c.scenario.inertial {
                if let cmt_ivp::InertialModel::Rotating { nu, .. } = m {
                    assert!(
                        v3(nu).norm() <= 0.02f64.to_radians() * (1.0 + 1e-9),
                        "case {i}"
                    );
                }
            }
            if f.family == Family::Stall {
                assert!(
                    (3..=6).contains(&f.n_avoid) && c.scenario.constraints.len() <= 6,
                    "case {i}: {} AVOID cones",
                    f.n_avoid
                );
            } else if f.family != Family::Base {
                assert!(
                    (1..=4).contains(&f.n_avoid),
                    "case {i}: {} AVOID cones",
                    f.n_avoid
                );
                assert!(c.scenario.constraints.len() <= 4);
            }
            // the oracle is asked exactly when a rejoin is expected; a route it finds fits the run
            assert_eq!(f.route.is_some(), f.expect_rejoin, "case {i}");
            if let Some(super::super::oracle::Verdict::Exists { length }) = f.route {
                let w_min = Ellipsoid::new(c.scenario.limits.active_set().rate).min_axis();
                assert!(c.scenario.duration_s >= f.acm_slew_end_s + length / w_min + SETTLE_S);
                assert!(length / w_min <= ROUTE_FIT_S, "case {i}");
            }
            *verdicts.entry(f.route.map(|v| v.as_str())).or_insert(0) += 1;
            if f.controller == Controller::Rwa {
                assert!(
                    max_segment_rotation(&c.scenario) <= 90f64.to_radians() + 1e-9,
                    "case {i}"
                );
            }
            *fams.entry(f.family).or_insert(0) += 1;
            match f.controller {
                Controller::Rwa => rwa += 1,
                Controller::Rcs => rcs += 1,
            }
            beyond += f.acm_beyond_limits as u32;
            moving += (f.n_moving > 0) as u32;
            timed += (f.n_timed > 0) as u32;
            park += f.parked_inside as u32;
            sun += (f.n_sun > 0) as u32;
            cones[f.n_avoid as usize] += 1;
        }
        assert_eq!(fams.len(), Family::ALL.len(), "{fams:?}");
        for x in [rwa, rcs, beyond, moving, timed, park, sun] {
            assert!(x >= 30, "rwa {rwa} rcs {rcs} beyond {beyond} moving {moving} timed {timed} park {park} sun {sun}");
        }
        assert!(cones[1..=4].iter().all(|&n| n >= 20), "{cones:?}");
        // the oracle finds routes, proves some absent, and leaves some undecided
        eprintln!("oracle verdicts: {verdicts:?}");
        for v in ["exists", "none", "undecided"] {
            assert!(
                verdicts.get(&Some(v)).is_some_and(|&n| n > 0),
                "{verdicts:?}"
            );
        }
    }

    #[test]
    fn distributions_stay_in_range() {
        let mut r = CaseRng::new(7);
        for _ in 0..10_000 {
            let x = r.f64();
            assert!((0.0..1.0).contains(&x));
            let k = r.int(1, 4);
            assert!((1..=4).contains(&k));
            let u = r.unit();
            assert!((u.norm() - 1.0).abs() < 1e-12);
            let p = r.perp(&u);
            assert!(p.dot(&u).abs() < 1e-12 && (p.norm() - 1.0).abs() < 1e-12);
            let o = r.offset(&u, 0.3);
            assert!((angle_between(&o, &u) - 0.3).abs() < 1e-9);
        }
    }

    #[test]
    fn fnv_reference_values() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn toml_formatting_reads_back() {
        for x in [
            0.0,
            -0.0,
            1.0,
            30.0,
            1e-7,
            1.234_567_890_123_456_7e-5,
            1e20,
            -2.5,
        ] {
            let t: toml::Table = format!("x = {}", fmt_f(x)).parse().unwrap();
            assert_eq!(t["x"].as_float(), Some(x), "{x}");
        }
        assert_eq!(toml_string("a\"b\\c"), r#""a\"b\\c""#);
    }
}
