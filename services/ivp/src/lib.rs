//! IVP, the Inertial Vector Propagator (SPEC §3.1): the named inertial and body vector tables.
//!
//! * **Inertial vectors** are unit directions that may move. Each [`InertialModel`] yields, at any time
//!   `t`, the direction `c(t)` and its angular velocity `ν(t)` (inertial axes, `ċ = ν × c`):
//!   - `Fixed`: constant `c`, `ν = 0`;
//!   - `Rotating`: `c(t) = rotate(c₀, ν t)` about the constant axis `ν` ([`cmt_math::rotate_by_rate`]);
//!   - `Table`: knots `(t_k, c_k)`; between two knots the direction turns along the great circle at
//!     constant angular velocity `ν_k = axis·angle/Δt` with `axis = unit(c_k × c_{k+1})`, so knots are hit
//!     exactly and `ν` is piecewise constant (it jumps at the knots). Before the first and at/after the last
//!     knot the direction is held (`ν = 0`). At an interior knot the interval that starts there is used.
//! * **Body vectors** are S/C-fixed unit directions, not propagated.
//!
//! Everything is checked once, at construction ([`Ivp::new`]): names, duplicates, capacity, finite
//! numbers, non-zero directions (normalised, so the loader may pass vectors that are only unit to a few
//! decimals), strictly increasing table times and no antipodal consecutive knots (their great circle is not
//! defined). After that, evaluation cannot fail except for an unknown name or a non-finite time.
//!
//! The crate is a pure, deterministic library: [`Ivp::step`] turns an epoch into the
//! [`ipc_types::VectorSet`] message that the IVP process publishes, or that the lock-step simulator passes
//! by function call.

use cmt_math::{angle_between, arr, rotate_by_rate, v3, Vec3};
use ipc_types::{
    BodyVector, Header, InertialVector, Name, NameError, VectorSet, MAX_BODY, MAX_INERTIAL,
};

/// How an inertial direction evolves in time. Directions are unit vectors (normalised by the loader);
/// rates rad/s; times s.
#[derive(Debug, Clone, PartialEq)]
pub enum InertialModel {
    /// Constant direction.
    Fixed { dir: [f64; 3] },
    /// `dir0` at t = 0, rotating at constant angular velocity `nu` (inertial axis · rate): `ċ = ν × c`.
    Rotating { dir0: [f64; 3], nu: [f64; 3] },
    /// Tabulated directions at increasing times, interpolated at constant angular velocity between knots
    /// (great-circle), held before the first and after the last knot.
    Table {
        times: Vec<f64>,
        dirs: Vec<[f64; 3]>,
    },
}

/// Directions shorter than this are rejected as zero.
pub const MIN_DIR_NORM: f64 = 1e-9;
/// Consecutive table knots closer than this to antipodal (rad from π) are rejected: the interpolating
/// great circle is undefined or numerically meaningless.
pub const ANTIPODAL_TOL: f64 = 1e-6;

/// Which table a name belongs to (for error messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    Inertial,
    Body,
}

impl core::fmt::Display for Table {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Table::Inertial => "inertial",
            Table::Body => "body",
        })
    }
}

/// Why an IVP table or query was rejected. Every variant names the vector concerned.
#[derive(Debug, Clone, PartialEq)]
pub enum IvpError {
    /// The name is not a valid [`Name`].
    BadName {
        table: Table,
        name: String,
        err: NameError,
    },
    Duplicate {
        table: Table,
        name: String,
    },
    TooMany {
        table: Table,
        count: usize,
        max: usize,
    },
    /// A direction with a non-finite component (`what` says which one, e.g. `dir0` or `dirs[2]`).
    NonFiniteDir {
        table: Table,
        name: String,
        what: String,
    },
    /// A direction shorter than [`MIN_DIR_NORM`].
    ZeroDir {
        table: Table,
        name: String,
        what: String,
    },
    NonFiniteRate {
        name: String,
    },
    EmptyTable {
        name: String,
    },
    LengthMismatch {
        name: String,
        times: usize,
        dirs: usize,
    },
    NonFiniteTime {
        name: String,
        index: usize,
    },
    /// `times[index]` is not greater than `times[index - 1]`.
    NotIncreasing {
        name: String,
        index: usize,
    },
    /// Knots `index` and `index + 1` are (nearly) antipodal.
    Antipodal {
        name: String,
        index: usize,
    },
    UnknownInertial(String),
    UnknownBody(String),
    /// A query at a non-finite time.
    BadTime(f64),
}

impl core::fmt::Display for IvpError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use IvpError::*;
        match self {
            BadName { table, name, err } => write!(f, "{table} vector name {name:?}: {err}"),
            Duplicate { table, name } => write!(f, "{table} vector {name:?} is defined twice"),
            TooMany { table, count, max } => {
                write!(f, "{count} {table} vectors given, at most {max} allowed")
            }
            NonFiniteDir { table, name, what } => {
                write!(f, "{table} vector {name:?}: {what} has a non-finite component")
            }
            ZeroDir { table, name, what } => {
                write!(f, "{table} vector {name:?}: {what} is zero (no direction)")
            }
            NonFiniteRate { name } => write!(f, "inertial vector {name:?}: rate nu is not finite"),
            EmptyTable { name } => write!(f, "inertial vector {name:?}: table has no knots"),
            LengthMismatch { name, times, dirs } => write!(
                f,
                "inertial vector {name:?}: table has {times} times but {dirs} directions"
            ),
            NonFiniteTime { name, index } => {
                write!(f, "inertial vector {name:?}: times[{index}] is not finite")
            }
            NotIncreasing { name, index } => write!(
                f,
                "inertial vector {name:?}: times[{index}] does not increase strictly"
            ),
            Antipodal { name, index } => write!(
                f,
                "inertial vector {name:?}: knots {index} and {} are antipodal, interpolation undefined",
                index + 1
            ),
            UnknownInertial(n) => write!(f, "unknown inertial vector {n:?}"),
            UnknownBody(n) => write!(f, "unknown body vector {n:?}"),
            BadTime(t) => write!(f, "inertial vector queried at non-finite time {t}"),
        }
    }
}

impl std::error::Error for IvpError {}

/// Validated, normalised form of an [`InertialModel`].
#[derive(Debug, Clone, PartialEq)]
enum Model {
    Fixed(Vec3),
    Rotating {
        dir0: Vec3,
        nu: Vec3,
    },
    /// `nus[k]` is the angular velocity on `[times[k], times[k+1])`.
    Table {
        times: Vec<f64>,
        dirs: Vec<Vec3>,
        nus: Vec<Vec3>,
    },
}

impl Model {
    fn eval(&self, t: f64) -> (Vec3, Vec3) {
        match self {
            Model::Fixed(d) => (*d, Vec3::zeros()),
            Model::Rotating { dir0, nu } => (rotate_by_rate(dir0, nu, t), *nu),
            Model::Table { times, dirs, nus } => {
                // number of knots at or before t; 0 = before the first knot
                let k = times.partition_point(|&tk| tk <= t);
                if k == 0 {
                    (dirs[0], Vec3::zeros())
                } else if k == times.len() {
                    (dirs[k - 1], Vec3::zeros())
                } else {
                    let i = k - 1;
                    (rotate_by_rate(&dirs[i], &nus[i], t - times[i]), nus[i])
                }
            }
        }
    }
}

fn unit_dir(d: &[f64; 3], table: Table, name: &str, what: &str) -> Result<Vec3, IvpError> {
    let v = v3(d);
    if !v.iter().all(|x| x.is_finite()) {
        return Err(IvpError::NonFiniteDir {
            table,
            name: name.into(),
            what: what.into(),
        });
    }
    let n = v.norm();
    // the norm of finite components can still overflow
    if !(MIN_DIR_NORM..f64::INFINITY).contains(&n) {
        return Err(IvpError::ZeroDir {
            table,
            name: name.into(),
            what: what.into(),
        });
    }
    Ok(v / n)
}

fn check_name(table: Table, name: &str, seen: &[Name]) -> Result<Name, IvpError> {
    let n = Name::new(name).map_err(|err| IvpError::BadName {
        table,
        name: name.into(),
        err,
    })?;
    if seen.contains(&n) {
        return Err(IvpError::Duplicate {
            table,
            name: name.into(),
        });
    }
    Ok(n)
}

fn build_model(name: &str, m: &InertialModel) -> Result<Model, IvpError> {
    Ok(match m {
        InertialModel::Fixed { dir } => Model::Fixed(unit_dir(dir, Table::Inertial, name, "dir")?),
        InertialModel::Rotating { dir0, nu } => {
            let dir0 = unit_dir(dir0, Table::Inertial, name, "dir0")?;
            let nu = v3(nu);
            if !nu.iter().all(|x| x.is_finite()) {
                return Err(IvpError::NonFiniteRate { name: name.into() });
            }
            Model::Rotating { dir0, nu }
        }
        InertialModel::Table { times, dirs } => {
            if times.is_empty() && dirs.is_empty() {
                return Err(IvpError::EmptyTable { name: name.into() });
            }
            if times.len() != dirs.len() {
                return Err(IvpError::LengthMismatch {
                    name: name.into(),
                    times: times.len(),
                    dirs: dirs.len(),
                });
            }
            for (i, t) in times.iter().enumerate() {
                if !t.is_finite() {
                    return Err(IvpError::NonFiniteTime {
                        name: name.into(),
                        index: i,
                    });
                }
                if i > 0 && *t <= times[i - 1] {
                    return Err(IvpError::NotIncreasing {
                        name: name.into(),
                        index: i,
                    });
                }
            }
            let dirs = dirs
                .iter()
                .enumerate()
                .map(|(i, d)| unit_dir(d, Table::Inertial, name, &format!("dirs[{i}]")))
                .collect::<Result<Vec<_>, _>>()?;
            let mut nus = Vec::with_capacity(dirs.len().saturating_sub(1));
            for (i, w) in dirs.windows(2).enumerate() {
                let (a, b) = (w[0], w[1]);
                let angle = angle_between(&a, &b);
                if angle > core::f64::consts::PI - ANTIPODAL_TOL {
                    return Err(IvpError::Antipodal {
                        name: name.into(),
                        index: i,
                    });
                }
                let x = a.cross(&b);
                let s = x.norm();
                let dt = times[i + 1] - times[i];
                // axis·angle/Δt, written so that identical knots give ν = 0 without dividing by zero
                nus.push(if s > 0.0 {
                    x * (angle / s / dt)
                } else {
                    Vec3::zeros()
                });
            }
            Model::Table {
                times: times.clone(),
                dirs,
                nus,
            }
        }
    })
}

/// The inertial and body vector tables; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct Ivp {
    inertial: Vec<(Name, Model)>,
    body: Vec<(Name, Vec3)>,
    seq: u64,
}

impl Ivp {
    /// Validate and build the tables (names unique within each table; the two tables have separate
    /// name spaces).
    pub fn new(
        inertial: Vec<(String, InertialModel)>,
        body: Vec<(String, [f64; 3])>,
    ) -> Result<Ivp, IvpError> {
        if inertial.len() > MAX_INERTIAL {
            return Err(IvpError::TooMany {
                table: Table::Inertial,
                count: inertial.len(),
                max: MAX_INERTIAL,
            });
        }
        if body.len() > MAX_BODY {
            return Err(IvpError::TooMany {
                table: Table::Body,
                count: body.len(),
                max: MAX_BODY,
            });
        }
        let mut names = Vec::with_capacity(inertial.len());
        let mut models = Vec::with_capacity(inertial.len());
        for (name, m) in &inertial {
            let n = check_name(Table::Inertial, name, &names)?;
            models.push((n, build_model(name, m)?));
            names.push(n);
        }
        let mut names = Vec::with_capacity(body.len());
        let mut bodies = Vec::with_capacity(body.len());
        for (name, d) in &body {
            let n = check_name(Table::Body, name, &names)?;
            bodies.push((n, unit_dir(d, Table::Body, name, "dir")?));
            names.push(n);
        }
        Ok(Ivp {
            inertial: models,
            body: bodies,
            seq: 0,
        })
    }

    /// Direction (unit) and angular velocity `ν` (`ċ = ν × c`), inertial axes, of inertial vector `name` at
    /// time `t` (s).
    pub fn inertial_at(&self, name: &str, t: f64) -> Result<(Vec3, Vec3), IvpError> {
        if !t.is_finite() {
            return Err(IvpError::BadTime(t));
        }
        self.inertial
            .iter()
            .find(|(n, _)| n.as_str() == name)
            .map(|(_, m)| m.eval(t))
            .ok_or_else(|| IvpError::UnknownInertial(name.into()))
    }

    /// Unit direction of body vector `name`, body axes.
    pub fn body(&self, name: &str) -> Result<Vec3, IvpError> {
        self.body
            .iter()
            .find(|(n, _)| n.as_str() == name)
            .map(|(_, d)| *d)
            .ok_or_else(|| IvpError::UnknownBody(name.into()))
    }

    /// Names of the inertial vectors, in table order.
    pub fn inertial_names(&self) -> impl Iterator<Item = &str> {
        self.inertial.iter().map(|(n, _)| n.as_str())
    }

    /// Names of the body vectors, in table order.
    pub fn body_names(&self) -> impl Iterator<Item = &str> {
        self.body.iter().map(|(n, _)| n.as_str())
    }

    /// The message for `epoch` (t = epoch · 125 ms) with an explicit sequence number; pure.
    pub fn vector_set(&self, epoch: u64, seq: u64) -> VectorSet {
        let header = Header::new(epoch, seq);
        let mut vs = VectorSet {
            header,
            n_inertial: self.inertial.len() as u32,
            n_body: self.body.len() as u32,
            ..Default::default()
        };
        for (slot, (name, m)) in vs.inertial.iter_mut().zip(&self.inertial) {
            let (dir, nu) = m.eval(header.t);
            *slot = InertialVector {
                name: *name,
                dir: arr(&dir),
                nu: arr(&nu),
            };
        }
        for (slot, (name, d)) in vs.body.iter_mut().zip(&self.body) {
            *slot = BodyVector {
                name: *name,
                dir: arr(d),
            };
        }
        vs
    }

    /// One publication: every vector at t = epoch · [`ipc_types::DETECT_PERIOD_S`]; the sequence number counts calls
    /// from 1 (0 in a default message means "never published").
    pub fn step(&mut self, epoch: u64) -> VectorSet {
        self.seq += 1;
        self.vector_set(epoch, self.seq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::DETECT_PERIOD_S;
    use proptest::prelude::*;

    fn s(x: &str) -> String {
        x.to_string()
    }

    fn sample() -> Ivp {
        Ivp::new(
            vec![
                (
                    s("SUN"),
                    InertialModel::Fixed {
                        dir: [0.0, 0.0, 2.0],
                    },
                ),
                (
                    s("EARTH"),
                    InertialModel::Rotating {
                        dir0: [1.0, 0.0, 0.0],
                        nu: [0.0, 0.3, 0.4],
                    },
                ),
                (
                    s("RING"),
                    InertialModel::Table {
                        times: vec![0.0, 10.0, 25.0],
                        dirs: vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.6, 0.8]],
                    },
                ),
            ],
            vec![(s("B1"), [0.0, 3.0, 4.0]), (s("X"), [1.0, 0.0, 0.0])],
        )
        .unwrap()
    }

    #[test]
    fn rotating_matches_closed_form_and_stays_unit() {
        let ivp = sample();
        let nu = Vec3::new(0.0, 0.3, 0.4);
        let (w, k) = (nu.norm(), nu.normalize());
        let c0 = Vec3::x();
        for &t in &[0.0, 0.125, 1.0, 7.3, 1000.0, -3.0] {
            let (c, n) = ivp.inertial_at("EARTH", t).unwrap();
            // Rodrigues written out independently
            let th = w * t;
            let exact = c0 * th.cos() + k.cross(&c0) * th.sin() + k * k.dot(&c0) * (1.0 - th.cos());
            assert!((c - exact).norm() < 1e-12, "t {t}");
            assert!((c.norm() - 1.0).abs() < 1e-14);
            assert_eq!(n, nu);
        }
    }

    #[test]
    fn derivative_matches_nu_cross_c_for_all_models() {
        let ivp = sample();
        let h = 1e-5;
        for name in ["SUN", "EARTH", "RING"] {
            for &t in &[0.5, 3.0, 12.0, 24.0, 40.0] {
                let (c, nu) = ivp.inertial_at(name, t).unwrap();
                let cp = ivp.inertial_at(name, t + h).unwrap().0;
                let cm = ivp.inertial_at(name, t - h).unwrap().0;
                let fd = (cp - cm) / (2.0 * h);
                assert!(
                    (fd - nu.cross(&c)).norm() < 1e-8,
                    "{name} at {t}: {fd} vs {}",
                    nu.cross(&c)
                );
            }
        }
        // the fixed vector is normalised and still
        let (c, nu) = ivp.inertial_at("SUN", 5.0).unwrap();
        assert_eq!((c, nu), (Vec3::z(), Vec3::zeros()));
    }

    #[test]
    fn table_hits_knots_and_holds_outside() {
        let ivp = sample();
        let knots = [
            (0.0, Vec3::x()),
            (10.0, Vec3::y()),
            (25.0, Vec3::new(0.0, 0.6, 0.8)),
        ];
        for (t, d) in knots {
            assert!((ivp.inertial_at("RING", t).unwrap().0 - d).norm() < 1e-15);
            // approached from the left the interpolation also lands on the knot
            let (c, nu) = ivp.inertial_at("RING", t - 1e-9).unwrap();
            if t > 0.0 {
                assert!((rotate_by_rate(&c, &nu, 1e-9) - d).norm() < 1e-12);
            }
        }
        // halfway along the first arc: 45° between x and y, at 90°/10 s
        let (c, nu) = ivp.inertial_at("RING", 5.0).unwrap();
        let r = std::f64::consts::FRAC_1_SQRT_2;
        assert!((c - Vec3::new(r, r, 0.0)).norm() < 1e-14);
        assert!((nu - Vec3::z() * (std::f64::consts::FRAC_PI_2 / 10.0)).norm() < 1e-15);
        for t in [-100.0, -1e-9] {
            assert_eq!(
                ivp.inertial_at("RING", t).unwrap(),
                (Vec3::x(), Vec3::zeros())
            );
        }
        for t in [25.0, 26.0, 1e9] {
            let (c, nu) = ivp.inertial_at("RING", t).unwrap();
            assert_eq!(nu, Vec3::zeros());
            assert!((c - knots[2].1).norm() < 1e-15);
        }
    }

    #[test]
    fn single_knot_table_holds_everywhere() {
        let ivp = Ivp::new(
            vec![(
                s("C"),
                InertialModel::Table {
                    times: vec![3.0],
                    dirs: vec![[0.0, 1.0, 0.0]],
                },
            )],
            vec![],
        )
        .unwrap();
        for t in [-1.0, 3.0, 4.0] {
            assert_eq!(ivp.inertial_at("C", t).unwrap(), (Vec3::y(), Vec3::zeros()));
        }
    }

    #[test]
    fn unknown_names_and_bad_times_are_errors() {
        let ivp = sample();
        assert_eq!(
            ivp.inertial_at("MOON", 0.0),
            Err(IvpError::UnknownInertial(s("MOON")))
        );
        // a body name is not an inertial name, and vice versa
        assert!(matches!(
            ivp.inertial_at("B1", 0.0),
            Err(IvpError::UnknownInertial(_))
        ));
        assert_eq!(ivp.body("SUN"), Err(IvpError::UnknownBody(s("SUN"))));
        assert!(matches!(
            ivp.inertial_at("SUN", f64::NAN),
            Err(IvpError::BadTime(_))
        ));
        assert!((ivp.body("B1").unwrap() - Vec3::new(0.0, 0.6, 0.8)).norm() < 1e-15);
        let msg = ivp.body("NOPE").unwrap_err().to_string();
        assert!(msg.contains("NOPE"), "{msg}");
    }

    fn err(inertial: Vec<(String, InertialModel)>, body: Vec<(String, [f64; 3])>) -> IvpError {
        Ivp::new(inertial, body).unwrap_err()
    }

    fn table(times: Vec<f64>, dirs: Vec<[f64; 3]>) -> Vec<(String, InertialModel)> {
        vec![(s("T"), InertialModel::Table { times, dirs })]
    }

    #[test]
    fn constructor_rejects_every_bad_input() {
        let fixed = |d: [f64; 3]| InertialModel::Fixed { dir: d };
        let x = [1.0, 0.0, 0.0];
        let cases: Vec<(IvpError, &str)> = vec![
            (err(vec![(s(""), fixed(x))], vec![]), "empty"),
            (err(vec![(s("a\"b"), fixed(x))], vec![]), "a\\\"b"),
            (
                err(vec![], vec![(s(&"N".repeat(30)), x)]),
                "body vector name",
            ),
            (
                err(vec![(s("A"), fixed(x)), (s("A"), fixed(x))], vec![]),
                "\"A\" is defined twice",
            ),
            (
                err(vec![], vec![(s("B"), x), (s("B"), x)]),
                "body vector \"B\"",
            ),
            (
                err(
                    (0..17).map(|i| (format!("V{i}"), fixed(x))).collect(),
                    vec![],
                ),
                "17 inertial vectors",
            ),
            (
                err(vec![], (0..17).map(|i| (format!("V{i}"), x)).collect()),
                "17 body",
            ),
            (
                err(vec![(s("Z"), fixed([0.0; 3]))], vec![]),
                "\"Z\": dir is zero",
            ),
            (
                err(vec![], vec![(s("BZ"), [0.0, 1e-12, 0.0])]),
                "\"BZ\": dir is zero",
            ),
            (
                err(vec![(s("N"), fixed([f64::NAN, 0.0, 1.0]))], vec![]),
                "\"N\": dir has a non-finite",
            ),
            (
                err(vec![(s("I"), fixed([f64::INFINITY, 0.0, 1.0]))], vec![]),
                "non-finite",
            ),
            (
                err(
                    vec![(
                        s("R"),
                        InertialModel::Rotating {
                            dir0: x,
                            nu: [0.0, f64::NAN, 0.0],
                        },
                    )],
                    vec![],
                ),
                "\"R\": rate nu",
            ),
            (
                err(
                    vec![(
                        s("R0"),
                        InertialModel::Rotating {
                            dir0: [0.0; 3],
                            nu: [0.0; 3],
                        },
                    )],
                    vec![],
                ),
                "dir0 is zero",
            ),
            (err(table(vec![], vec![]), vec![]), "no knots"),
            (
                err(table(vec![0.0, 1.0], vec![x]), vec![]),
                "2 times but 1 directions",
            ),
            (
                err(table(vec![0.0, f64::NAN], vec![x, x]), vec![]),
                "times[1] is not finite",
            ),
            (
                err(table(vec![0.0, 0.0], vec![x, x]), vec![]),
                "times[1] does not increase",
            ),
            (
                err(table(vec![1.0, 0.5], vec![x, x]), vec![]),
                "times[1] does not increase",
            ),
            (
                err(table(vec![0.0, 1.0], vec![x, [0.0, 0.0, 0.0]]), vec![]),
                "dirs[1] is zero",
            ),
            (
                err(
                    table(
                        vec![0.0, 1.0, 2.0],
                        vec![x, [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]],
                    ),
                    vec![],
                ),
                "knots 1 and 2 are antipodal",
            ),
            (
                err(table(vec![0.0, 1.0], vec![x, [-1.0, 1e-9, 0.0]]), vec![]),
                "antipodal",
            ),
        ];
        for (e, want) in cases {
            let msg = e.to_string();
            assert!(msg.contains(want), "{msg:?} lacks {want:?}");
        }
        // capacity exactly reached is fine; repeated identical knots are fine (ν = 0)
        assert!(Ivp::new(
            (0..16).map(|i| (format!("V{i}"), fixed(x))).collect(),
            vec![]
        )
        .is_ok());
        let ivp = Ivp::new(table(vec![0.0, 1.0], vec![x, x]), vec![]).unwrap();
        assert_eq!(
            ivp.inertial_at("T", 0.5).unwrap(),
            (Vec3::x(), Vec3::zeros())
        );
    }

    #[test]
    fn vector_set_is_valid_and_counts_sequence() {
        let mut ivp = sample();
        let a = ivp.step(8);
        let b = ivp.step(9);
        assert_eq!(a.validate(8), Ok(()));
        assert_eq!(b.validate(9), Ok(()));
        assert_eq!((a.header.seq, b.header.seq), (1, 2));
        assert_eq!(a.header.t, 1.0);
        assert_eq!((a.n_inertial, a.n_body), (3, 2));
        let e = b.find_inertial("EARTH").unwrap();
        let (c, nu) = ivp.inertial_at("EARTH", 9.0 * DETECT_PERIOD_S).unwrap();
        assert_eq!((v3(&e.dir), v3(&e.nu)), (c, nu));
        assert_eq!(v3(&b.find_body("B1").unwrap().dir), ivp.body("B1").unwrap());
        assert_eq!(
            ivp.inertial_names().collect::<Vec<_>>(),
            ["SUN", "EARTH", "RING"]
        );
        assert_eq!(ivp.body_names().collect::<Vec<_>>(), ["B1", "X"]);
    }

    proptest! {
        #[test]
        fn table_interpolation_is_unit_and_continuous(
            d in prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), 2..6),
            t in -5.0f64..60.0) {
            prop_assume!(d.iter().all(|v| v3(v).norm() > 0.1));
            let times: Vec<f64> = (0..d.len()).map(|i| i as f64 * 10.0).collect();
            let Ok(ivp) = Ivp::new(table(times, d), vec![]) else { return Ok(()) };
            let (c, nu) = ivp.inertial_at("T", t).unwrap();
            prop_assert!((c.norm() - 1.0).abs() < 1e-12);
            // continuity: a tiny step moves the direction by at most |ν|·h (plus rounding)
            let (c2, _) = ivp.inertial_at("T", t + 1e-7).unwrap();
            prop_assert!((c2 - c).norm() <= nu.norm().max(1.0) * 1e-7 * 1.01 + 1e-12);
        }
    }
}
