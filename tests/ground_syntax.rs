//! The ground command text syntax: every verb, every syntax error (the message names the bad word),
//! and the describe/parse round trip.

use cmt::ground::{describe, parse_ground, parse_ground_str};
use ipc_types::{modify, ConstraintType, Controller, DropKeep, GroundCommand, GroundOp, ParamId};
use proptest::prelude::*;

fn ok(text: &str) -> GroundCommand {
    parse_ground_str(text).unwrap_or_else(|e| panic!("{text:?} rejected: {e}"))
}

fn err(text: &str) -> String {
    match parse_ground_str(text) {
        Ok(c) => panic!("{text:?} accepted as {c:?}"),
        Err(e) => e,
    }
}

#[test]
fn add_with_defaults() {
    let c = ok("add A celestial=C1 body=B1 half_angle_deg=30");
    assert_eq!(c.op, GroundOp::AddConstraint.code());
    assert_eq!(c.target.as_str(), "A");
    let e = c.entry;
    assert_eq!(
        (e.name.as_str(), e.celestial.as_str(), e.body.as_str()),
        ("A", "C1", "B1")
    );
    assert_eq!(e.half_angle, 30f64.to_radians());
    assert_eq!((e.max_time, e.decay_rate), (0.0, 0.0));
    assert_eq!(e.ctype, ConstraintType::Avoid.code());
    assert_eq!(e.drop_keep, DropKeep::Keep.code());
    assert_eq!(e.sun, 0);
    assert_eq!(c.seq, 0);
    // sun defaults from the celestial name; explicit values win
    assert_eq!(
        ok("add S celestial=SUN body=B1 half_angle_deg=30")
            .entry
            .sun,
        1
    );
    assert_eq!(
        ok("add S celestial=SUN body=B1 half_angle_deg=30 sun=false")
            .entry
            .sun,
        0
    );
}

#[test]
fn add_with_every_key_in_any_order_and_case_insensitive_values() {
    let c = ok(
        "ADD T sun=True drop_keep=drop type=detect decay_rate=1.5 max_time_s=50 \
                half_angle_deg=15 body=B2 celestial=C3",
    );
    let e = c.entry;
    assert_eq!(e.half_angle, 15f64.to_radians());
    assert_eq!((e.max_time, e.decay_rate), (50.0, 1.5));
    assert_eq!(e.ctype, ConstraintType::Detect.code());
    assert_eq!(e.drop_keep, DropKeep::Drop.code());
    assert_eq!(e.sun, 1);
    assert_eq!(
        ok("add T celestial=C body=B half_angle_deg=1 type=OFF")
            .entry
            .ctype,
        2
    );
}

#[test]
fn modify_sets_mask_bits_of_the_keys_given() {
    let c = ok("modify A half_angle_deg=40 type=DETECT");
    assert_eq!(c.op, GroundOp::ModifyConstraint.code());
    assert_eq!(c.target.as_str(), "A");
    assert_eq!(c.mask, modify::HALF_ANGLE | modify::TYPE);
    assert_eq!(c.entry.half_angle, 40f64.to_radians());
    assert_eq!(c.entry.ctype, ConstraintType::Detect.code());
    let all = ok(
        "modify A name=Z celestial=C body=B half_angle_deg=1 max_time_s=2 decay_rate=3 \
                  type=AVOID drop_keep=KEEP sun=true",
    );
    assert_eq!(all.mask, modify::ALL);
    assert_eq!(all.entry.name.as_str(), "Z");
}

#[test]
fn remove_controller_ellipsoid_param() {
    let c = ok("remove A");
    assert_eq!(c.op, GroundOp::RemoveConstraint.code());
    assert_eq!(c.target.as_str(), "A");

    let c = ok("controller rwa");
    assert_eq!(c.op, GroundOp::SetController.code());
    assert_eq!(c.controller, Controller::Rwa.code());
    assert_eq!(ok("Controller RCS").controller, Controller::Rcs.code());

    let c = ok("ellipsoid RCS accel_deg_s2=0.02,0.02,0.04 rate_deg_s=0.75,0.75,1");
    assert_eq!(c.op, GroundOp::SetEllipsoid.code());
    assert_eq!(c.controller, Controller::Rcs.code());
    assert_eq!(
        c.ellipsoids.rate,
        [
            0.75f64.to_radians(),
            0.75f64.to_radians(),
            1f64.to_radians()
        ]
    );
    assert_eq!(c.ellipsoids.accel[2], 0.04f64.to_radians());

    let c = ok("param k_gain=0.1");
    assert_eq!(c.op, GroundOp::SetParam.code());
    assert_eq!(c.param, ParamId::KGain.code());
    assert_eq!(c.value, 0.1);
    let c = ok("param keep_margin_mrad=0.5");
    assert_eq!(c.param, ParamId::KeepMargin.code());
    assert_eq!(c.value, 0.5 / 1000.0);
    for id in ParamId::ALL {
        let c = ok(&format!("param {}=1", id.as_str()));
        assert_eq!(c.param, id.code());
    }
}

#[test]
fn words_and_quotes() {
    // the command line hands over words; a name may contain a space there
    let c = parse_ground(&["remove", "const 1"]).expect("ok");
    assert_eq!(c.target.as_str(), "const 1");
    assert_eq!(ok("remove \"const 1\"").target.as_str(), "const 1");
    assert_eq!(ok("modify \"a b\" name=\"c d\"").entry.name.as_str(), "c d");
    assert_eq!(ok("  remove\tA  \n").target.as_str(), "A");
    // values CMT must reject still parse: semantics are CMT's
    let c = ok("add X celestial=NOWHERE body=B1 half_angle_deg=400 max_time_s=-1 decay_rate=nan");
    assert!(c.entry.decay_rate.is_nan());
    assert_eq!(c.entry.max_time, -1.0);
    assert!(ok("param k_gain=inf").value.is_infinite());
}

#[test]
fn syntax_errors_name_the_bad_word() {
    let cases: &[(&str, &str)] = &[
        ("", "empty"),
        ("   ", "empty"),
        ("frobnicate A", "`frobnicate`"),
        ("remve A", "did you mean `remove`"),
        ("remove", "`remove` needs"),
        ("remove A B", "`B`"),
        ("remove a=b", "`a=b`"),
        ("remove \"unterminated", "unterminated"),
        ("remove \"\"", "name is empty"),
        (
            "remove abcdefghijklmnopqrstuvwxyz",
            "`abcdefghijklmnopqrstuvwxyz`",
        ),
        ("remove a/b", "`a/b`"),
        ("add", "`add` needs"),
        ("add A body=B1 half_angle_deg=30", "`celestial=`"),
        ("add A celestial=C1 half_angle_deg=30", "`body=`"),
        ("add A celestial=C1 body=B1", "`half_angle_deg=`"),
        (
            "add A celestial=C1 body=B1 half_angle_deg=thirty",
            "`half_angle_deg=thirty`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=",
            "`half_angle_deg=`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle=30",
            "did you mean `half_angle_deg`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=30 half_angle_deg=31",
            "given twice",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=30 type=SOMETIMES",
            "`type=SOMETIMES`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=30 drop_keep=MAYBE",
            "`drop_keep=MAYBE`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=30 sun=yes",
            "`sun=yes`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=30 name=B",
            "unknown key `name`",
        ),
        (
            "add A celestial=C1 body=B1 half_angle_deg=30 extra",
            "`extra`",
        ),
        (
            "add A celestial=C/1 body=B1 half_angle_deg=30",
            "`celestial=C/1`",
        ),
        ("modify", "`modify` needs"),
        ("modify A", "at least one"),
        ("modify A max_time_s=1 max_time_s=2", "`max_time_s=2`"),
        ("modify A colour=red", "`colour=red`"),
        ("controller", "`controller` needs"),
        ("controller ACS", "`ACS`"),
        ("controller RWA RCS", "`RCS`"),
        ("ellipsoid", "`ellipsoid` needs"),
        ("ellipsoid XYZ rate_deg_s=1,1,1 accel_deg_s2=1,1,1", "`XYZ`"),
        ("ellipsoid RWA rate_deg_s=1,1,1", "`accel_deg_s2=`"),
        ("ellipsoid RWA accel_deg_s2=1,1,1", "`rate_deg_s=`"),
        (
            "ellipsoid RWA rate_deg_s=1,1 accel_deg_s2=1,1,1",
            "`rate_deg_s=1,1`",
        ),
        (
            "ellipsoid RWA rate_deg_s=1,x,1 accel_deg_s2=1,1,1",
            "`rate_deg_s=1,x,1`",
        ),
        (
            "ellipsoid RWA rate_deg_s=1,1,1 accel_deg_s2=1,1,1 rate_deg_s=2,2,2",
            "given twice",
        ),
        ("param", "`param` needs"),
        ("param k_gain", "`k_gain`"),
        ("param k_gain=", "`k_gain=`"),
        ("param kgain=0.1", "did you mean `k_gain`"),
        ("param k_gain=0.1 lookahead_s=4", "`lookahead_s=4`"),
        ("param goal_margin=2", "`goal_margin=2`"),
    ];
    let mut bad = Vec::new();
    for (text, needle) in cases {
        let e = err(text);
        if !e.contains(needle) {
            bad.push(format!("{text:?}: {e:?} does not contain {needle:?}"));
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn describe_prints_the_syntax_back() {
    for text in [
        "add A celestial=C1 body=B1 half_angle_deg=30.0 max_time_s=0.0 decay_rate=0.0 type=AVOID drop_keep=KEEP sun=false",
        "modify A half_angle_deg=40.0 type=DETECT",
        "remove \"const 1\"",
        "controller RWA",
        "ellipsoid RCS rate_deg_s=0.75,0.75,1.0 accel_deg_s2=0.02,0.02,0.04",
        "param keep_margin_mrad=0.5",
        "param k_gain=0.05",
    ] {
        assert_eq!(describe(&ok(text)), text);
    }
    let bad = GroundCommand {
        op: 99,
        ..GroundCommand::default()
    };
    assert!(describe(&bad).contains("INVALID"));
}

// ---- round trip over random valid commands ----------------------------------------------------------

fn name() -> impl Strategy<Value = String> {
    prop_oneof!["[A-Za-z0-9_.-]{1,23}", "[A-Za-z0-9]{1,8} [A-Za-z0-9]{1,8}",]
}

/// A number as an operator would type it, or any finite double.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        (-100000i64..100000, 0u32..6)
            .prop_map(|(m, e)| format!("{}", m as f64 / 10f64.powi(e as i32))),
        any::<f64>()
            .prop_filter("finite", |x| x.is_finite())
            .prop_map(|x| format!("{x:e}")),
        (0.0f64..180.0).prop_map(|x| format!("{x}")),
    ]
}

fn q(s: &str) -> String {
    if s.contains(' ') {
        format!("\"{s}\"")
    } else {
        s.to_string()
    }
}

fn entry_key() -> impl Strategy<Value = (usize, String)> {
    prop_oneof![
        name().prop_map(|n| (0, format!("name={}", q(&n)))),
        name().prop_map(|n| (1, format!("celestial={}", q(&n)))),
        name().prop_map(|n| (2, format!("body={}", q(&n)))),
        number().prop_map(|x| (3, format!("half_angle_deg={x}"))),
        number().prop_map(|x| (4, format!("max_time_s={x}"))),
        number().prop_map(|x| (5, format!("decay_rate={x}"))),
        prop::sample::select(vec!["AVOID", "DETECT", "OFF", "avoid"])
            .prop_map(|t| (6, format!("type={t}"))),
        prop::sample::select(vec!["KEEP", "DROP", "keep"])
            .prop_map(|t| (7, format!("drop_keep={t}"))),
        any::<bool>().prop_map(|b| (8, format!("sun={b}"))),
    ]
}

fn command_text() -> impl Strategy<Value = String> {
    let add = (
        name(),
        name(),
        name(),
        number(),
        prop::collection::vec(entry_key(), 0..6),
    )
        .prop_map(|(n, c, b, x, extra)| {
            let mut s = format!(
                "add {} celestial={} body={} half_angle_deg={x}",
                q(&n),
                q(&c),
                q(&b)
            );
            let mut seen = vec![0, 1, 2, 3];
            for (k, w) in extra {
                if !seen.contains(&k) {
                    seen.push(k);
                    s.push(' ');
                    s.push_str(&w);
                }
            }
            s
        });
    let modify = (name(), prop::collection::vec(entry_key(), 1..9)).prop_map(|(n, keys)| {
        let mut s = format!("modify {}", q(&n));
        let mut seen = Vec::new();
        for (k, w) in keys {
            if !seen.contains(&k) {
                seen.push(k);
                s.push(' ');
                s.push_str(&w);
            }
        }
        s
    });
    let remove = name().prop_map(|n| format!("remove {}", q(&n)));
    let controller =
        prop::sample::select(vec!["RWA", "RCS", "rcs"]).prop_map(|c| format!("controller {c}"));
    let ellipsoid = (
        prop::sample::select(vec!["RWA", "RCS"]),
        prop::collection::vec(number(), 6),
    )
        .prop_map(|(c, xs)| {
            format!(
                "ellipsoid {c} rate_deg_s={},{},{} accel_deg_s2={},{},{}",
                xs[0], xs[1], xs[2], xs[3], xs[4], xs[5]
            )
        });
    let param = (prop::sample::select(ParamId::ALL.to_vec()), number())
        .prop_map(|(id, x)| format!("param {}={x}", id.as_str()));
    prop_oneof![add, modify, remove, controller, ellipsoid, param]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn describe_then_parse_is_identity(text in command_text()) {
        let c = parse_ground_str(&text).map_err(|e| TestCaseError::fail(format!("{text:?}: {e}")))?;
        let d = describe(&c);
        let back = parse_ground_str(&d).map_err(|e| TestCaseError::fail(format!("{d:?}: {e}")))?;
        prop_assert_eq!(back, c, "text {:?} described as {:?}", text, d);
        // describing is a fixed point after one round
        prop_assert_eq!(describe(&back), d);
    }

    #[test]
    fn parser_never_panics(words in prop::collection::vec("\\PC{0,12}", 0..8)) {
        let refs: Vec<&str> = words.iter().map(String::as_str).collect();
        let _ = parse_ground(&refs);
        let _ = parse_ground_str(&words.join(" "));
    }
}
