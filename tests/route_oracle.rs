//! The route planner of the avoidance task (`cmt_core::route`) against the campaign's independent
//! route oracle (`cmt::campaign::oracle`) over random geometry: wherever the oracle finds a route with
//! the clearance the planner's resolution guarantees, the planner finds one; wherever the planner
//! proves that none exists, the oracle finds none either; and where the oracle proves none, the
//! planner finds none.

use cmt::campaign::oracle;
use cmt_core::route::{self, Budget, Search, Space};
use cmt_math::{exp_rot, Rot, Vec3};
use proptest::prelude::*;

/// The route clearance the avoidance task plans with, and the clearance at which the planner's
/// finest lattice (π/64) guarantees to find a route (route.rs module docs: c + 2.2·h).
const C: f64 = cmt_core::avoid::follow::ROUTE_CLEARANCE;
const GUARANTEED: f64 = C + 2.2 * std::f64::consts::PI / 64.0;

/// A geometry: cones (celestial direction, body vector index, half-angle), up to three body vectors,
/// start and goal attitudes. The celestial directions are offsets (rotation vectors) from the point
/// halfway between where the start and the goal point the cone's body vector, so that the cones
/// crowd the way between them.
type Geometry = (
    Vec<([f64; 3], usize, f64)>,
    [[f64; 3]; 3],
    [f64; 3],
    [f64; 3],
);

fn geometry() -> impl Strategy<Value = Geometry> {
    (
        prop::collection::vec(
            (prop::array::uniform3(-0.6f64..0.6), 0usize..3, 0.15f64..0.8),
            1..9,
        ),
        prop::array::uniform3(prop::array::uniform3(-1.0f64..1.0)),
        prop::array::uniform3(-3.0f64..3.0),
        prop::array::uniform3(-3.0f64..3.0),
    )
}

struct Problem {
    planner: Space,
    oracle: Vec<oracle::Cone>,
    start: Rot,
    goal: Rot,
}

fn problem(
    cones: &[([f64; 3], usize, f64)],
    bodies: &[[f64; 3]; 3],
    one_body: bool,
    qs: [f64; 3],
    qg: [f64; 3],
) -> Option<Problem> {
    let b: Vec<Vec3> = bodies.iter().map(|b| Vec3::from(*b)).collect();
    if b.iter().any(|b| b.norm() < 0.1) {
        return None;
    }
    let pick = |k: usize| b[if one_body { 0 } else { k }].normalize();
    let (start, goal) = (exp_rot(&Vec3::from(qs)), exp_rot(&Vec3::from(qg)));
    let centre = |c: &[f64; 3], k: usize| {
        let mid = (start.transform_vector(&pick(k)) + goal.transform_vector(&pick(k))).normalize();
        exp_rot(&Vec3::from(*c)) * mid
    };
    let planner = Space::new(
        &cones
            .iter()
            .map(|(c, k, h)| route::Cone {
                c: centre(c, *k),
                b: pick(*k),
                half: *h,
            })
            .collect::<Vec<_>>(),
    );
    let oracle = cones
        .iter()
        .map(|(c, k, h)| oracle::Cone::fixed(centre(c, *k), pick(*k), *h, false))
        .collect();
    // both ends outside every cone by the guaranteed clearance
    (planner.clearance(&start) >= GUARANTEED && planner.clearance(&goal) >= GUARANTEED).then_some(
        Problem {
            planner,
            oracle,
            start,
            goal,
        },
    )
}

/// The planner on a problem, with a budget large enough for its finest level.
fn plan(p: &Problem) -> Search {
    let mut budget = Budget::new(400_000);
    route::find(
        &p.planner,
        Some(&p.planner),
        &p.start,
        &p.goal,
        C,
        &mut budget,
    )
}

fn check(p: &Problem) -> Result<(), TestCaseError> {
    let planned = plan(p);
    if oracle::route(&p.oracle, &p.start, &p.goal, GUARANTEED).is_some() {
        prop_assert!(
            matches!(planned, Search::Found(_)),
            "the oracle finds a route with clearance {GUARANTEED}, the planner: {planned:?}"
        );
    }
    let none = oracle::blocked(&p.oracle, &p.start, &p.goal);
    if matches!(planned, Search::NoRoute(_)) {
        prop_assert!(none, "the planner proves no route, the oracle does not");
    }
    if none {
        prop_assert!(
            !matches!(planned, Search::Found(_)),
            "the oracle proves no route, the planner found one"
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// Every cone on one body vector (the oracle searches the sphere of its directions).
    #[test]
    fn planner_agrees_with_the_oracle_on_one_body_vector(g in geometry()) {
        let Some(p) = problem(&g.0, &g.1, true, g.2, g.3) else { return Ok(()) };
        check(&p)?;
    }

    /// Cones on up to three body vectors (the oracle searches SO(3)).
    #[test]
    fn planner_agrees_with_the_oracle_on_several_body_vectors(g in geometry()) {
        let Some(p) = problem(&g.0, &g.1, false, g.2, g.3) else { return Ok(()) };
        check(&p)?;
    }
}

/// How the planner and the oracle compare over 3000 random geometries of each kind: the direct leg
/// clear; a route with the guaranteed clearance; one with the oracle's campaign clearance only; none;
/// undecided; and the disagreements (the planner missing a route the oracle finds at the campaign's
/// clearance, finding one where the oracle proves none, or proving none where the oracle does not).
#[test]
#[ignore = "tool: statistics (no environment needed)"]
fn tool_planner_against_oracle_statistics() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut st: std::collections::BTreeMap<(bool, &str), u32> = Default::default();
    for one in [true, false] {
        for _ in 0..3000 {
            let g = geometry().new_tree(&mut runner).unwrap().current();
            let Some(p) = problem(&g.0, &g.1, one, g.2, g.3) else {
                continue;
            };
            let mut work = 0;
            let mut add = |k| *st.entry((one, k)).or_insert(0) += 1;
            if p.planner.leg(&p.start, &p.goal, C, &mut work) {
                add("direct");
                continue;
            }
            let planned = plan(&p);
            let found = matches!(planned, Search::Found(_));
            let wide = oracle::route(&p.oracle, &p.start, &p.goal, GUARANTEED).is_some();
            let exists = oracle::route(&p.oracle, &p.start, &p.goal, oracle::ORACLE_CLEARANCE);
            let none = oracle::blocked(&p.oracle, &p.start, &p.goal);
            add(match (wide, exists.is_some(), none) {
                (true, _, _) => "guaranteed clearance",
                (_, true, _) => "campaign clearance only",
                (_, _, true) => "none",
                _ => "undecided",
            });
            if exists.is_some() && !found {
                add("DISAGREE: oracle route, planner none");
            }
            if none && found {
                add("DISAGREE: oracle proves none, planner found");
            }
            if matches!(planned, Search::NoRoute(_)) && !none {
                add("DISAGREE: planner proves none, oracle not");
            }
        }
    }
    for ((one, k), n) in &st {
        println!("{:>14} {k}: {n}", if *one { "one body" } else { "several" });
    }
}

/// The oracle on the config scenarios: the three the local laws alone stall in have a route;
/// `dropkeep_ring`'s goal, enclosed by the ring of cones, has none.
#[test]
fn the_oracle_on_the_config_scenarios() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config");
    for (name, want) in [
        ("route_overlap_pair", "exists"),
        ("route_sun_timed", "exists"),
        ("route_three_timed", "exists"),
        ("table2", "exists"),
        ("dropkeep_ring", "none"),
    ] {
        let sc = cmt::scenario::Scenario::load(&root.join(format!("{name}.toml"))).unwrap();
        let acm = cmt_acm::Acm::new(sc.acm_initial, sc.segments.clone()).unwrap();
        let goal = cmt_math::rot(&acm.final_q());
        let v = oracle::verdict(&sc, &goal).unwrap();
        assert_eq!(v.as_str(), want, "{name}: {v:?}");
    }
}
